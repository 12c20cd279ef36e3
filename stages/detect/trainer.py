"""One detector training process: `DetectorRun` (a `ResumableRun`) and `train_worker`, the body every
torchrun process runs, for pre-training on real scans and fine-tuning on forecast scans alike.

Rank 0 checkpoints to the work folder every K steps and at each epoch end (after validation); a new
run in the same folder resumes exactly (stages.core.training.run). Augmentations are drawn per
sample from (seed, epoch, index), so they too are the same after a resume. At the end every rank
takes part in the final validation and rank 0 writes model.pt, curve.csv and metrics.json.
"""

from __future__ import annotations

import json
import logging
import os
import time

import numpy as np
import torch
from torch import nn

from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.core.training.checkpoint import save_atomic
from stages.core.training.curves import CURVE_FILE, curve_csv
from stages.core.training.distributed import ProcessContext, all_reduce_sum, init_process
from stages.core.training.run import ResumableRun, amp_dtype, autocast, lr_factor, wrap_for_processes
from stages.core.training.sampler import EpochSampler
from stages.core.training.split import split_by_sequence
from stages.core.training.tensorboard import ScalarLog, tensorboard_dir
from stages.detect.config import TrainingJob
from stages.detect.data import (
    LabelledScan,
    ScanSet,
    TensorBatch,
    dataset_sequences,
    forecast_scans,
    real_scans,
    sequence_boxes,
)
from stages.detect.losses import detection_loss, target_counts
from stages.detect.model import MODEL_FILE, load_detector, model_payload
from stages.detect.network import PillarDetectorNet

log = logging.getLogger(__name__)

RESULT_DIR = "result"
RESULT_FILES = (MODEL_FILE, CURVE_FILE, "metrics.json")
CURVE_FIELDS = ("epoch", "global_step", "lr", "train_loss", "train_heatmap", "train_regression",
                "val_loss", "val_heatmap", "val_regression")


def load_job_scans(store: ArtifactStore, job: TrainingJob) -> tuple[list[LabelledScan], list[LabelledScan]]:
    """(training, validation) labelled scans of a job: split by sequence, or by frame (data.val_every)."""
    params = job.params
    sequences = dataset_sequences(store, job.dataset)
    if job.forecasts is None:
        scans = [s for name in sorted(sequences) for s in real_scans(sequences[name], params.data.frame_stride)]
    else:
        boxes = {name: sequence_boxes(artifact, name) for name, artifact in sequences.items()}
        scans = forecast_scans(store.get(job.forecasts), boxes, job.steps, job.origin_stride)
    if params.data.val_every is not None:
        train, val = split_frames(scans, params.data.val_every)
        train_names = val_names = sorted(sequences)
    else:
        train_names, val_names = split_by_sequence(list(sequences), params.data.val_fraction, params.optim.seed)
        train = [s for s in scans if s.sequence in train_names]
        val = [s for s in scans if s.sequence in val_names]
    if not train or not val:
        raise InputError(
            f"no {'training' if not train else 'validation'} scans: training sequences {train_names}, "
            f"validation sequences {val_names}, scans from {job.forecasts or job.dataset}"
        )
    return train, val


def split_frames(scans: list[LabelledScan], every: int) -> tuple[list[LabelledScan], list[LabelledScan]]:
    """(training, validation): the every-th, 2 every-th, ... scan of each sequence (in the given order)
    validates, the others train."""
    seen: dict[str, int] = {}
    train, val = [], []
    for scan in scans:
        position = seen.get(scan.sequence, 0) + 1
        seen[scan.sequence] = position
        (val if position % every == 0 else train).append(scan)
    return train, val


class DetectorRun(ResumableRun):
    """State and steps of one (possibly distributed) detector training run; every process builds one.

    log_dir: where rank 0 writes TensorBoard events (per step the loss, its heatmap and regression terms
    and the learning rate; per epoch the validation terms); None writes none.
    """

    def __init__(self, store: ArtifactStore, job: TrainingJob, workdir: str, ctx: ProcessContext,
                 log_dir: str | None = None) -> None:
        self.job, self.params, self.workdir, self.ctx = job, job.params, workdir, ctx
        optim = self.params.optim
        torch.manual_seed(optim.seed)
        np.random.seed(optim.seed)
        train, val = load_job_scans(store, job)
        self.train_set, self.val_set = ScanSet(train, self.params.model), ScanSet(val, self.params.model)
        self.sampler = EpochSampler(len(self.train_set), optim.batch_size, ctx.world, ctx.rank, optim.seed)
        net = PillarDetectorNet(self.params.model)
        if job.init_model is not None:
            net.load_state_dict(load_detector(store.get(job.init_model)).net.state_dict())
        self.model = wrap_for_processes(net, ctx)
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
        total_steps = optim.epochs * self.sampler.steps_per_epoch
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lr_factor(optim.lr_schedule, total_steps))
        self.amp_dtype = amp_dtype(ctx.device, optim.amp)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.epochs, self.checkpoint_every = optim.epochs, optim.checkpoint_every_steps
        self.init_position(3)  # loss, heatmap, regression (+ step count)
        self.started = time.monotonic()
        self.board = ScalarLog(log_dir if ctx.is_main else None)

    def load_batch(self, indices: list[int]) -> TensorBatch:
        """The augmented training scans `indices` of the current epoch, with their targets."""
        optim = self.params.optim
        return self.train_set.batch(indices, self.ctx.device, optim.augment, optim.seed, self.epoch)

    def step(self, indices: list[int], batch: TensorBatch | None = None) -> np.ndarray:
        """One optimiser step on this rank's scans (`batch`: them from `load_batch`); returns the
        rank-averaged [loss, heatmap, regression]."""
        self.model.train()
        optim = self.params.optim
        tb = self.load_batch(indices) if batch is None else batch
        with autocast(self.amp_dtype):
            maps = self.model(tb.points)
        counts = all_reduce_sum(target_counts(tb.heatmap, tb.mask)) / self.ctx.world  # mean over processes
        loss = detection_loss(maps, tb.heatmap, tb.index, tb.regression, tb.mask, self.params.model.target, counts)
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss.total).backward()
        if optim.grad_clip is not None:
            self.scaler.unscale_(self.optimizer)
            nn.utils.clip_grad_norm_(self.model.parameters(), optim.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        logged = torch.stack([loss.total.detach(), loss.heatmap.detach(), loss.regression.detach()]).float()
        means = (all_reduce_sum(logged) / self.ctx.world).cpu().numpy()
        self.board.add({"train/loss": means[0], "train/heatmap": means[1], "train/regression": means[2],
                        "train/lr": lr}, self.global_step + 1)
        return means

    def end_epoch(self) -> None:
        """Validate, append the curve row, log the validation terms, move to the next epoch and checkpoint."""
        val = self.evaluate()
        self.board.add({"val/loss": val["val_loss"], "val/heatmap": val["val_heatmap"],
                        "val/regression": val["val_regression"]}, self.global_step)
        self.board.flush()
        means = self.epoch_means()
        self.curve.append({
            "epoch": self.epoch + 1, "global_step": self.global_step, "lr": self.scheduler.get_last_lr()[0],
            "train_loss": means[0], "train_heatmap": means[1], "train_regression": means[2],
            **val,
        })
        if self.ctx.is_main:
            log.info("epoch %d: train loss %.4f, val loss %.4f, %.0f s since the start", self.epoch + 1, means[0],
                     val["val_loss"], time.monotonic() - self.started)
        self.finish_epoch()

    def evaluate(self) -> dict[str, float]:
        """Mean validation objective (no augmentation) over the validation scans of all ranks."""
        self.model.eval()
        local = max(1, self.params.optim.batch_size // self.ctx.world)
        mine = list(range(self.ctx.rank, len(self.val_set), self.ctx.world))
        sums = torch.zeros(4, dtype=torch.float64)  # loss, heatmap, regression (scan-weighted), scans
        for start in range(0, len(mine), local):
            indices = mine[start : start + local]
            tb = self.val_set.batch(indices, self.ctx.device)
            with torch.no_grad(), autocast(self.amp_dtype):
                maps = self.model(tb.points)
            loss = detection_loss(maps, tb.heatmap, tb.index, tb.regression, tb.mask, self.params.model.target)
            terms = torch.stack([loss.total, loss.heatmap, loss.regression]).double().cpu() * len(indices)
            sums += torch.cat([terms, torch.tensor([float(len(indices))], dtype=torch.float64)])
        sums = all_reduce_sum(sums.to(self.ctx.device)).cpu()
        means = (sums[:3] / sums[3].clamp(min=1)).tolist()
        return {"val_loss": means[0], "val_heatmap": means[1], "val_regression": means[2]}

    def write_result(self, folder: str) -> None:
        """Final validation (all ranks), then rank 0 writes the artifact's files to `folder`, metrics last."""
        metrics = self.evaluate()
        if not self.ctx.is_main:
            return
        os.makedirs(folder, exist_ok=True)
        save_atomic(model_payload(self.core, self.params), os.path.join(folder, MODEL_FILE))
        with open(os.path.join(folder, CURVE_FILE), "wb") as f:
            f.write(curve_csv(self.curve, CURVE_FIELDS))
        metrics |= {
            "train_scans": len(self.train_set), "val_scans": len(self.val_set),
            "train_sequences": sorted({s.sequence for s in self.train_set.scans}),
            "val_sequences": sorted({s.sequence for s in self.val_set.scans}),
            "steps": self.global_step, "epochs": self.epoch, **self.run_facts(),
        }
        with open(os.path.join(folder, "metrics.json.tmp"), "w") as f:
            json.dump(metrics, f, indent=2)
        os.replace(os.path.join(folder, "metrics.json.tmp"), os.path.join(folder, "metrics.json"))


def train_worker(
    store: ArtifactStore, job: TrainingJob, workdir: str, threads: int | None = None, prefer_cuda: bool = True
) -> None:
    """Body of every training process: train (resuming from `workdir`), then rank 0 writes `workdir/result`."""
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads or previous_threads)
    ctx = init_process(prefer_cuda)
    try:
        run = DetectorRun(store, job, workdir, ctx, log_dir=tensorboard_dir(store, workdir))
        with run.board:
            run.train()
            run.write_result(os.path.join(workdir, RESULT_DIR))
    finally:
        torch.set_num_threads(previous_threads)
        if ctx.world > 1:
            torch.distributed.destroy_process_group()
