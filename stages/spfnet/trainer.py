"""One SPFNet training process: `TrainingRun` holds the model, optimiser, scheduler and position, and
`train_worker` is the body every torchrun process runs.

Rank 0 checkpoints to the work folder every K steps and at each epoch end (after validation), and
a new run in the same folder resumes exactly from the last checkpoint (model, optimiser, scheduler,
grad scaler, RNG states of every rank, and the position inside the epoch). At the end every rank
takes part in the final validation and rank 0 writes the result files (model, curve, metrics).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from stages.core.datasets import DatasetView, load_dataset
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.core.training.checkpoint import save_atomic
from stages.core.training.curves import CURVE_FILE, curve_csv
from stages.core.training.distributed import ProcessContext, all_reduce_sum, init_process
from stages.core.training.prefetch import prefetched
from stages.core.training.run import ResumableRun, amp_dtype, autocast, lr_factor, wrap_for_processes
from stages.core.training.sampler import EpochSampler
from stages.core.training.split import split_by_sequence
from stages.core.training.tensorboard import ScalarLog, tensorboard_dir
from stages.geometry.distances import chamfer_batch
from stages.geometry.rangemap import unproject_torch
from stages.spfnet.checkpoint import MODEL_FILE, model_payload
from stages.spfnet.config import TrainParams
from stages.spfnet.curves import CURVE_FIELDS, curve_png
from stages.spfnet.data import Batch, FrameSource, WindowSet
from stages.spfnet.ego import EgoBases
from stages.spfnet.losses import LossTerms, point_losses, range_losses, select_clouds
from stages.spfnet.models import build_model
from stages.spfnet.streaming import stream_sequences

log = logging.getLogger(__name__)

RESULT_DIR = "result"
RESULT_FILES = ("model.pt", CURVE_FILE, "curve.png", "metrics.json")

def search_threads() -> int:
    """Threads of the loss's KD-tree searches: this process's share of the node's cores, at least torch's threads.

    The searches run between the forward and the backward pass, while torch's own threads wait, so
    they may use every core given to this process (the cores it may run on / LOCAL_WORLD_SIZE).
    """
    cores = len(os.sched_getaffinity(0)) // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, torch.get_num_threads(), cores)


def _tensor_batch(batch: Batch, device: torch.device) -> dict[str, Any]:
    """The numpy `Batch` as tensors on `device` (clouds as lists of (T, 3) tensors)."""
    def put(a: np.ndarray | None) -> torch.Tensor | None:
        return None if a is None else torch.from_numpy(a).to(device, non_blocking=True)

    return {
        "past_range": put(batch.past_range),
        "future_range": put(batch.future_range),
        "future_mask": put(batch.future_mask),
        "past_points": put(batch.past_points),
        "past_valid": put(batch.past_valid),
        "base_range": put(batch.base_range),
        "base_mask": put(batch.base_mask),
        "future_points": [put(p) for p in batch.future_points],
        "last_points": [put(p) for p in batch.last_points],
    }


class TrainingRun(ResumableRun):
    """State and steps of one (possibly distributed) training run; every process builds one.

    open_sequences: how the dataset's sequences are read; the default streams them from Parquet
    (memory flat in dataset size); `stages.spfnet.data.read_sequence_arrays` loads them whole (the
    in-memory baseline of benchmarks/memory.py). log_dir: where rank 0 writes TensorBoard events (per step
    the objective, its terms and the learning rate; per epoch the validation CD of SPFNet and Identity's,
    and the ego-residual model's base); None writes none.
    """

    def __init__(
        self,
        store: ArtifactStore,
        dataset_version: str,
        params: TrainParams,
        workdir: str,
        ctx: ProcessContext,
        open_sequences: Callable[[DatasetView], Sequence[FrameSource]] = stream_sequences,
        log_dir: str | None = None,
    ) -> None:
        self.params, self.workdir, self.ctx = params, workdir, ctx
        self.log_dir = log_dir
        self.references: dict[str, float] | None = None
        """Validation CD of Identity (and of the ego-residual base), scored once by a logging run."""
        self.future = params.window.future
        self.workers = search_threads()
        torch.manual_seed(params.optim.seed)
        np.random.seed(params.optim.seed)
        dataset = load_dataset(store, dataset_version)
        self.spec = dataset.spec
        sequences = open_sequences(dataset)
        train_names, val_names = split_by_sequence(
            [s.name for s in sequences], params.window.val_fraction, params.optim.seed
        )
        ego = EgoBases.estimate(sequences, self.spec, params.window, params.model) \
            if params.model.output == "ego-residual" else None
        self.train_set = WindowSet([s for s in sequences if s.name in train_names], params.window,
                                   params.window.stride, ego)
        self.val_set = WindowSet([s for s in sequences if s.name in val_names], params.window,
                                 params.window.val_stride, ego)
        if len(self.val_set) == 0:
            raise InputError(f"validation sequences {val_names} hold no window of {params.window.past}+{self.future} frames")
        self.sampler = EpochSampler(
            len(self.train_set), params.optim.batch_size, ctx.world, ctx.rank, params.optim.seed
        )
        self.model = wrap_for_processes(build_model(params.model, (self.spec.height, self.spec.width)), ctx)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=params.optim.lr, betas=params.optim.betas)
        total_steps = params.optim.epochs * self.sampler.steps_per_epoch
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lr_factor(params.optim.lr_schedule, total_steps)
        )
        self.amp_dtype = amp_dtype(ctx.device, params.optim.amp)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.epochs, self.checkpoint_every = params.optim.epochs, params.optim.checkpoint_every_steps
        self.init_position(4)  # objective, chamfer, l1, bce (+ step count)
        self.started = time.monotonic()
        self.board = ScalarLog(log_dir if ctx.is_main else None)

    def _autocast(self) -> contextlib.AbstractContextManager:
        return autocast(self.amp_dtype)

    # ---- training ----------------------------------------------------------------------------
    def range_forward(self, tb: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """The range model on a tensor batch: (range (B, N, H, W) m, mask logits (B, N, H, W))."""
        return self.model(tb["past_range"], self.future, tb["base_range"], tb["base_mask"])

    def losses(self, tb: dict[str, Any]) -> LossTerms:
        """Forward pass and objective of one local batch."""
        with self._autocast():
            if self.params.model.kind == "range":
                pred_range, mask_logits = self.range_forward(tb)
            else:
                pred_points = self.model(tb["past_points"], tb["past_valid"], self.future)
        if self.params.model.kind == "range":
            return range_losses(
                pred_range, mask_logits, tb["future_range"], tb["future_mask"], tb["future_points"],
                self.spec, self.params.optim, self.workers,
            )
        return point_losses(pred_points, tb["future_points"], self.params.optim, self.workers)

    def step(self, indices: list[int], batch: Batch | None = None) -> np.ndarray:
        """One optimiser step on this rank's windows; returns the rank-averaged [objective, cd, l1, bce].

        batch: the windows `indices` already loaded (by the prefetching loop), else read here.
        """
        self.model.train()
        batch = self.train_set.batch(indices, self.params.model) if batch is None else batch
        tb = _tensor_batch(batch, self.ctx.device)
        terms = self.losses(tb)
        lr = self.optimizer.param_groups[0]["lr"]
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(terms.total).backward()
        if self.params.optim.grad_clip is not None:
            self.scaler.unscale_(self.optimizer)
            nn.utils.clip_grad_norm_(self.model.parameters(), self.params.optim.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        logged = torch.stack([terms.total.detach(), terms.chamfer, terms.l1, terms.bce]).float()
        means = (all_reduce_sum(logged) / self.ctx.world).cpu().numpy()
        self.board.add({"train/loss": means[0], "train/chamfer": means[1], "train/l1": means[2],
                        "train/bce": means[3], "train/lr": lr}, self.global_step + 1)
        return means

    def load_batch(self, indices: list[int]) -> Batch:
        return self.train_set.batch(indices, self.params.model)

    def postfix(self, logged: np.ndarray) -> dict[str, str]:
        return {"loss": f"{logged[0]:.3f}", "cd": f"{logged[1]:.3f}"}

    def end_epoch(self) -> None:
        """Validate, append the curve row, log the validation CDs, move to the next epoch and checkpoint.

        With a log_dir the first validation of this process also scores Identity (and the ego-residual
        base), which do not change as the model trains: their CD is logged beside SPFNet's every epoch."""
        val = self.evaluate(identity=self.log_dir is not None and self.references is None)
        if self.references is None and "identity_val_cd" in val:
            self.references = {tag: val[key] for tag, key in
                               (("val/identity_cd", "identity_val_cd"), ("val/ego_base_cd", "ego_base_val_cd"))
                               if key in val}
        self.board.add({"val/cd": val["val_cd"], **(self.references or {})}, self.global_step)
        self.board.flush()
        means = self.epoch_means()
        self.curve.append({
            "epoch": self.epoch + 1, "global_step": self.global_step, "lr": self.scheduler.get_last_lr()[0],
            "train_loss": means[0], "train_chamfer": means[1], "train_l1": means[2],
            "train_bce": means[3], "val_cd": val["val_cd"],
        })
        if self.ctx.is_main:
            log.info("epoch %d: train loss %.4f, val CD %.4f m^2, %.0f s since the start", self.epoch + 1, means[0],
                     val["val_cd"], time.monotonic() - self.started)
        self.finish_epoch()

    # ---- validation --------------------------------------------------------------------------
    def predicted_clouds(self, tb: dict[str, Any]) -> tuple[list[torch.Tensor], int]:
        """The B * N predicted future clouds of a batch, and how many were empty (origin used instead)."""
        with torch.no_grad(), self._autocast():
            if self.params.model.kind == "point":
                points = self.model(tb["past_points"], tb["past_valid"], self.future).float()
                return list(points.reshape(-1, points.shape[-2], 3)), 0
            pred_range, mask_logits = self.range_forward(tb)
        height, width = pred_range.shape[-2:]
        xyz = unproject_torch(pred_range.float().clamp(min=0).reshape(-1, height, width), self.spec)
        clouds, _ = select_clouds(xyz, mask_logits.float().reshape(-1, height, width), self.params.optim.mask_threshold)
        empty = sum(1 for c in clouds if len(c) == 0)
        origin = torch.zeros(1, 3, device=xyz.device)
        return [c if len(c) else origin for c in clouds], empty

    def base_clouds(self, tb: dict[str, Any]) -> list[torch.Tensor]:
        """The B * N base clouds of an ego-residual batch (its zero-correction forecast), origin if empty."""
        height, width = tb["base_range"].shape[-2:]
        xyz = unproject_torch(tb["base_range"].reshape(-1, height, width), self.spec)
        clouds = [x[m] for x, m in zip(xyz, tb["base_mask"].reshape(-1, height, width), strict=True)]
        origin = torch.zeros(1, 3, device=xyz.device)
        return [c if len(c) else origin for c in clouds]

    def evaluate(self, identity: bool) -> dict[str, Any]:
        """Validation CD (mean form, m^2) of SPFNet (and of Identity, and of the ego-residual model's base
        maps: Align-ICP with the cached motions), per future step and overall."""
        self.model.eval()
        local = self.params.optim.batch_size // self.ctx.world
        mine = list(range(self.ctx.rank, len(self.val_set), self.ctx.world))
        with_base = identity and self.params.model.output == "ego-residual"
        sums = torch.zeros(4, self.future, dtype=torch.float64)  # model cd, identity cd, base cd, windows
        empty = torch.zeros(1, dtype=torch.float64)
        chunks = [mine[start : start + local] for start in range(0, len(mine), local)]
        for indices, batch in prefetched(chunks, lambda chunk: self.val_set.batch(chunk, self.params.model)):
            tb = _tensor_batch(batch, self.ctx.device)
            clouds, n_empty = self.predicted_clouds(tb)
            with torch.no_grad():
                cd = chamfer_batch(clouds, tb["future_points"], "mean", self.workers).reshape(-1, self.future)
                sums[0] += cd.double().cpu().sum(0)
                if identity:
                    repeated = [p for p in tb["last_points"] for _ in range(self.future)]
                    ident = chamfer_batch(repeated, tb["future_points"], "mean", self.workers)
                    sums[1] += ident.reshape(-1, self.future).double().cpu().sum(0)
                if with_base:
                    base = chamfer_batch(self.base_clouds(tb), tb["future_points"], "mean", self.workers)
                    sums[2] += base.reshape(-1, self.future).double().cpu().sum(0)
            sums[3] += len(indices)
            empty += n_empty
        sums, empty = all_reduce_sum(sums.to(self.ctx.device)).cpu(), all_reduce_sum(empty.to(self.ctx.device)).cpu()
        per_step = (sums[0] / sums[3]).tolist()
        result = {"val_cd": float(np.mean(per_step)), "val_cd_per_step": per_step, "val_windows": int(sums[3, 0]),
                  "empty_predictions": int(empty.item())}
        if identity:
            ident_steps = (sums[1] / sums[3]).tolist()
            result |= {"identity_val_cd": float(np.mean(ident_steps)), "identity_val_cd_per_step": ident_steps}
        if with_base:
            base_steps = (sums[2] / sums[3]).tolist()
            result |= {"ego_base_val_cd": float(np.mean(base_steps)), "ego_base_val_cd_per_step": base_steps}
        return result

    # ---- result ------------------------------------------------------------------------------
    def write_result(self, folder: str) -> None:
        """Final validation (all ranks), then rank 0 writes the artifact's files to `folder`, metrics last."""
        metrics = self.evaluate(identity=True)
        if not self.ctx.is_main:
            return
        os.makedirs(folder, exist_ok=True)
        save_atomic(model_payload(self.core, self.params, self.spec), os.path.join(folder, MODEL_FILE))
        with open(os.path.join(folder, CURVE_FILE), "wb") as f:
            f.write(curve_csv(self.curve, CURVE_FIELDS))
        with open(os.path.join(folder, "curve.png"), "wb") as f:
            f.write(curve_png(self.curve, metrics["identity_val_cd"]))
        metrics |= {
            "train_windows": len(self.train_set), "steps": self.global_step, "epochs": self.epoch,
            **self.run_facts(),
            "chamfer": "mean over predicted points + mean over true points of squared NN distance (m^2), "
                       "truth = raw future scan",
        }
        with open(os.path.join(folder, "metrics.json.tmp"), "w") as f:
            json.dump(metrics, f, indent=2)
        os.replace(os.path.join(folder, "metrics.json.tmp"), os.path.join(folder, "metrics.json"))


def train_worker(
    store: ArtifactStore,
    dataset_version: str,
    params: TrainParams,
    workdir: str,
    threads: int | None = None,
    prefer_cuda: bool = True,
) -> None:
    """Body of every training process: train (resuming from `workdir`), then rank 0 writes `workdir/result`.

    threads: torch intra-op threads of this process (None keeps torch's default).
    """
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads or previous_threads)
    ctx = init_process(prefer_cuda)
    try:
        run = TrainingRun(store, dataset_version, params, workdir, ctx, log_dir=tensorboard_dir(store, workdir))
        with run.board:
            run.train()
            run.write_result(os.path.join(workdir, RESULT_DIR))
    finally:
        torch.set_num_threads(previous_threads)
        if ctx.world > 1:
            torch.distributed.destroy_process_group()
