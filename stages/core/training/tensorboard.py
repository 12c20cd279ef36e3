"""Live TensorBoard event files of a training run, in the store's ``_logs/<stage>/<version>/`` folder.

Why there: event files hold wall-clock times, so they must not be part of a versioned payload (reruns
of a stage give the same bytes); the training's scratch folder is removed once its model is published;
and ``_``-folders of a store root are the store's own (beside ``_scratch``, ``_aliases``, ``_raw``), never
artifacts. A store that is not local keeps them in the local temporary folder, as it does its scratch.

Only rank 0 writes (the values it logs are already averaged over the ranks). A resumed run drops the
events a crashed run wrote after its last checkpoint (TensorBoard's ``purge_step``), so the curves are
those of the steps that made the model. Logging reads numbers only: it changes no weight and no version.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from tqdm import tqdm

from stages.core.store import ArtifactStore

LOGS = "_logs"


def tensorboard_dir(store: ArtifactStore, workdir: str) -> str:
    """The event folder of the training whose work folder is ``workdir`` (``store.scratch_dir(stage,
    version)``): ``<root>/_logs/<stage>/<version>``, or the same under the temporary folder for a store
    that is not local."""
    stage, key = Path(workdir).parent.name, Path(workdir).name
    if store.is_local:
        base = f"{store.root}/{LOGS}"
    else:
        base = os.path.join(tempfile.gettempdir(), "spf2-logs", hashlib.sha256(store.uri.encode()).hexdigest()[:8])
    return os.path.join(base, stage, key)


class ScalarLog:
    """Scalars of one training process as TensorBoard events; does nothing without a folder (ranks > 0).

    Use as a context manager around the training: it closes the event file at the end.
    """

    def __init__(self, folder: str | None) -> None:
        self.folder = folder
        self._writer: Any = None
        if folder is not None:
            tqdm.write(f"TensorBoard logs: {folder}; watch with `tensorboard --logdir {folder}`", file=sys.stderr)

    def add(self, values: Mapping[str, float], step: int) -> None:
        """Write every ``tag: value`` at ``step``. The first call opens the event file and drops any events
        at or after ``step`` that an earlier, crashed run left in the folder."""
        if self.folder is None:
            return
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(self.folder, purge_step=step, flush_secs=10)
        for tag, value in values.items():
            self._writer.add_scalar(tag, float(value), step)

    def flush(self) -> None:
        """Make what was added visible to a running TensorBoard now."""
        if self._writer is not None:
            self._writer.flush()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
