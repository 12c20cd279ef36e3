"""Training checkpoints for exact resume: atomic files and the random-number states of a process.

A checkpoint is one ``torch.save`` file holding whatever state a trainer gives (model, optimiser,
scheduler, grad scaler, position, curve, RNG states of every process). It is written to a temporary
file in the same folder and renamed over the previous one, so a crash at any moment leaves either
the old or the new checkpoint, never a torn one. `save_checkpoint` keeps the one before as ``prev.pt``.

Loading never runs code: ``torch.load(weights_only=True)`` accepts only tensors and plain containers,
so `rng_state` stores the RNG states as lists and tensors. A checkpoint that does not load (torn by
a full disk, planted, from an older format) is named in one warning, renamed to
``<name>.corrupt-<UTC stamp>`` and skipped: the run resumes from the previous one, or starts over.
"""

from __future__ import annotations

import logging
import os
import random
import time
import uuid
from typing import Any

import numpy as np
import torch

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "last.pt"
"""The newest checkpoint of a work folder."""
PREVIOUS_NAME = "prev.pt"
"""The checkpoint before it, the fallback when the newest does not load."""


def save_atomic(obj: Any, path: str) -> None:
    """torch.save `obj` to `path` via a temporary sibling, fsync and rename."""
    tmp = f"{path}.tmp-{uuid.uuid4().hex[:8]}"
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_checkpoint(state: dict[str, Any], folder: str) -> None:
    """Save `state` as the newest checkpoint of `folder`; the newest before it becomes ``prev.pt``."""
    last = os.path.join(folder, CHECKPOINT_NAME)
    if os.path.exists(last):
        os.replace(last, os.path.join(folder, PREVIOUS_NAME))
    save_atomic(state, last)


def load_checkpoint(folder: str) -> dict[str, Any] | None:
    """The newest checkpoint of `folder` that loads (``last.pt``, else ``prev.pt``), or None when none does.

    A file that does not load is set aside with one warning naming it (see the module docstring).
    """
    for name in (CHECKPOINT_NAME, PREVIOUS_NAME):
        path = os.path.join(folder, name)
        if os.path.exists(path):
            state = _load_or_set_aside(path)
            if state is not None:
                return state
    return None


def _load_or_set_aside(path: str) -> dict[str, Any] | None:
    """The checkpoint in `path` (tensors and plain containers only), or None after renaming a bad one."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(state, dict):
            raise TypeError(f"holds a {type(state).__name__}, not a checkpoint dict")
        return state
    except Exception as exc:  # noqa: BLE001 - whatever fails to load, this file is not resumed from
        aside = f"{path}.corrupt-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"
        os.replace(path, aside)
        reason = " ".join(str(exc).split())[:200]
        log.warning("%s: unreadable checkpoint (%s: %s); set aside as %s", path, type(exc).__name__, reason, aside)
        return None


def rng_state() -> dict[str, Any]:
    """The random-number states of python, numpy, torch (CPU and current CUDA device), as lists and
    tensors (what a ``weights_only`` load accepts)."""
    version, internal, gauss = random.getstate()
    kind, keys, pos, has_gauss, cached_gaussian = np.random.get_state()
    state: dict[str, Any] = {
        "python": [version, list(internal), gauss],
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, cached_gaussian],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore states saved by `rng_state`."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    kind, keys, pos, has_gauss, cached_gaussian = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached_gaussian))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"])
