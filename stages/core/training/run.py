"""`ResumableRun`: the epoch loop, checkpoints and exact resume that every trainer shares.

A subclass builds the model (DDP-wrapped when distributed), optimiser, LR scheduler, grad scaler
and an `EpochSampler`, and implements `step` (one optimiser step on this rank's sample indices,
returning the rank-averaged logged values) and `end_epoch` (validate, append a curve row, then call
`finish_epoch`). Rank 0 checkpoints to the work folder every K steps and at each epoch end, and a
new run in the same folder resumes exactly: model, optimiser, scheduler, grad scaler, the RNG
states of every rank, the position inside the epoch, the curve and the epoch's running sums.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from stages.core.training.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from stages.core.training.distributed import (
    ProcessContext,
    broadcast_object,
    gather_objects,
    synced_batchnorm,
)
from stages.core.training.prefetch import prefetched
from stages.core.training.sampler import EpochSampler

log = logging.getLogger(__name__)


def wrap_for_processes(model: nn.Module, ctx: ProcessContext) -> nn.Module:
    """`model` on this process's device; with synchronised batch norm and DDP when world > 1."""
    if ctx.world > 1:
        model = synced_batchnorm(model)
    model.to(ctx.device)
    if ctx.world == 1:
        return model
    device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=device_ids)


class ResumableRun:
    """Position, curve and checkpoint logic of one (possibly distributed) training run.

    Subclasses set in `__init__`: ctx, workdir, model, optimizer, scheduler, scaler, amp_dtype, sampler
    (EpochSampler), epochs, checkpoint_every, and call `init_position(num_logged)` where
    num_logged is the length of what `step` returns.
    """

    ctx: ProcessContext
    workdir: str
    model: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: Any
    scaler: torch.amp.GradScaler
    amp_dtype: torch.dtype | None
    sampler: EpochSampler
    epochs: int
    checkpoint_every: int

    def init_position(self, num_logged: int) -> None:
        """Start at epoch 0 with an empty curve; epoch_sums holds num_logged sums and a step count."""
        self.epoch, self.step_in_epoch, self.global_step = 0, 0, 0
        self.curve: list[dict[str, float]] = []
        self.epoch_sums = np.zeros(num_logged + 1)

    def run_facts(self) -> dict[str, Any]:
        """How this run computed, for its metrics.json: process count, device, torch threads (torch's float
        results depend on the thread count, so a model reproduces at the same count) and autocast dtype."""
        return {
            "processes": self.ctx.world, "device": self.ctx.device.type, "torch_threads": torch.get_num_threads(),
            "amp": str(self.amp_dtype).replace("torch.", "") if self.amp_dtype else "off",
        }

    @property
    def core(self) -> nn.Module:
        """The model without its DDP wrapper."""
        return self.model.module if isinstance(self.model, DistributedDataParallel) else self.model

    # ---- checkpoints -------------------------------------------------------------------------
    def state(self, rng_states: list[Any]) -> dict[str, Any]:
        return {
            "model": self.core.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "position": (self.epoch, self.step_in_epoch, self.global_step),
            "curve": self.curve,
            "epoch_sums": self.epoch_sums.tolist(),
            "rng": rng_states,
            "world": self.ctx.world,
        }

    def save(self) -> None:
        """Checkpoint (collective: every rank must call it at the same point)."""
        rng_states = gather_objects(rng_state(), self.ctx)
        if self.ctx.is_main:
            save_checkpoint(self.state(rng_states or []), self.workdir)

    def resume(self) -> bool:
        """Load the last checkpoint of the work folder (read by rank 0, sent to all); False if none."""
        state = broadcast_object(load_checkpoint(self.workdir) if self.ctx.is_main else None, self.ctx)
        if state is None:
            return False
        self.core.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.scaler.load_state_dict(state["scaler"])
        self.epoch, self.step_in_epoch, self.global_step = state["position"]
        self.curve, self.epoch_sums = list(state["curve"]), np.array(state["epoch_sums"])
        if state["world"] == self.ctx.world:
            set_rng_state(state["rng"][self.ctx.rank])
        log.info("resumed at epoch %d step %d", self.epoch, self.step_in_epoch)
        return True

    # ---- the loop ----------------------------------------------------------------------------
    def load_batch(self, indices: list[int]) -> Any:
        """This rank's batch of samples `indices` (loaded on a background thread during the previous step)."""
        raise NotImplementedError

    def step(self, indices: list[int], batch: Any = None) -> np.ndarray:
        """One optimiser step on this rank's samples (`batch`: them loaded by `load_batch`); the
        rank-averaged logged values (first: the loss)."""
        raise NotImplementedError

    def end_epoch(self) -> None:
        """Validate and append the curve row, then call `finish_epoch`."""
        raise NotImplementedError

    def postfix(self, logged: np.ndarray) -> dict[str, str]:
        """Progress-bar fields for one step's logged values."""
        return {"loss": f"{logged[0]:.3f}"}

    def run_epoch(self) -> None:
        """Train the rest of the current epoch, checkpointing every K steps, then `end_epoch`."""
        bar = tqdm(
            total=self.sampler.steps_per_epoch, initial=self.step_in_epoch, disable=not self.ctx.is_main,
            desc=f"epoch {self.epoch + 1}/{self.epochs}", unit="step", leave=False,
        )
        batches = self.sampler.local_batches(self.epoch, self.step_in_epoch)
        for (step, indices), batch in prefetched(batches, lambda item: self.load_batch(item[1])):
            logged = self.step(indices, batch)
            self.epoch_sums += np.append(logged, 1.0)
            self.step_in_epoch, self.global_step = step + 1, self.global_step + 1
            bar.update(1)
            bar.set_postfix(self.postfix(logged))
            if self.global_step % self.checkpoint_every == 0 and self.step_in_epoch < self.sampler.steps_per_epoch:
                self.save()
        bar.close()
        self.end_epoch()

    def epoch_means(self) -> list[float]:
        """Mean of each logged value over the steps of the current epoch."""
        return (self.epoch_sums[:-1] / max(float(self.epoch_sums[-1]), 1.0)).tolist()

    def finish_epoch(self) -> None:
        """Move to the next epoch and checkpoint (collective)."""
        self.epoch, self.step_in_epoch = self.epoch + 1, 0
        self.epoch_sums = np.zeros_like(self.epoch_sums)
        self.save()

    def train(self) -> None:
        """Resume if a checkpoint exists, then train the remaining epochs."""
        self.resume()
        while self.epoch < self.epochs:
            self.run_epoch()


def lr_factor(schedule: str, total_steps: int) -> Callable[[int], float]:
    """LambdaLR factor of step: `constant` 1, or `cosine` decay from 1 to 0 over `total_steps`."""
    if schedule == "constant":
        return lambda step: 1.0
    if schedule != "cosine":
        raise ValueError(f"unknown LR schedule {schedule!r} (constant, cosine)")
    return lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total_steps) / max(1, total_steps)))


def amp_dtype(device: torch.device, enabled: bool) -> torch.dtype | None:
    """Mixed-precision dtype on GPU (bfloat16 where supported, else float16), None on CPU or when off."""
    if device.type != "cuda" or not enabled:
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


def autocast(dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    """CUDA autocast to `dtype`, or nothing when None."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type="cuda", dtype=dtype)
