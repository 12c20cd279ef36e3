"""Compute resources: the Dask client for data-parallel stages and the torch device."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, TypeVar

from pydantic import Field
from tqdm import tqdm

from stages.core.config import StageParams

if TYPE_CHECKING:
    from dask.distributed import Client

log = logging.getLogger(__name__)

KEEP_GLIBC_MALLOC_DEFAULTS = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
"""Dask config that spawns LocalCluster workers without Dask's ``MALLOC_TRIM_THRESHOLD_=65536``.

Setting that variable turns off glibc's dynamic mmap threshold, so every array over 128 KiB is a
fresh mmap whose pages the kernel faults in and zeroes again: a 40-frame HDL-64 ingest task took
1.64-1.72 s with it and 1.21-1.39 s without (one process, same work). Dask sets it to hand memory
back in long-lived workers; ours live for one stage.
"""
ItemT = TypeVar("ItemT")
ResultT = TypeVar("ResultT")


@contextlib.contextmanager
def dask_client(address: str | None = None, n_workers: int | None = None, processes: bool = True) -> Iterator[Client]:
    """Connect to the scheduler at ``address``, or start a LocalCluster for the duration of the block.

    ``n_workers`` defaults to the number of CPU cores (one thread each); ``processes=False`` runs the
    workers as threads in this process (needed for in-memory stores such as ``memory://``).
    Dask is imported here, not at module level: a command that finds everything cached never pays for it.
    """
    from dask.distributed import Client, LocalCluster

    if address:
        with Client(address) as client:
            yield client
        return
    import dask

    workers = n_workers or max(1, os.cpu_count() or 1)
    with dask.config.set(KEEP_GLIBC_MALLOC_DEFAULTS), _children_ignore_ctrl_c():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes, dashboard_address=":0")
    with cluster, Client(cluster) as client:
        log.info("started a local Dask cluster with %d workers", workers)
        yield client


@contextlib.contextmanager
def _children_ignore_ctrl_c() -> Iterator[None]:
    """Ignore SIGINT in this process for the block, so the processes it starts ignore it for good.

    Ctrl-C in a terminal signals every process of the foreground group, the LocalCluster's worker
    processes too; each would print a traceback. They inherit an ignored SIGINT (Python keeps it
    ignored at start-up), and this process, once the block ends, handles Ctrl-C and closes the
    cluster, which stops them. A Ctrl-C while the cluster starts (a second or two) is lost. Nothing
    changes outside the main thread, where Python cannot set signal handlers. Dying with this process
    needs nothing more: Dask's worker processes exit when their parent's pipe closes, also on kill -9.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class DaskParams(StageParams):
    """Base of the parameters of a data-parallel stage: where its Dask tasks run.

    None of these fields is part of the artifact version (the same work gives the same bytes on any
    cluster). A stage whose workers are heavy (each holds a model) lowers the ``workers`` default.
    """

    dask_address: str | None = Field(default=None, exclude=True)
    """Scheduler address; None starts a LocalCluster. Not part of the version."""
    workers: int = Field(default=2, ge=1, exclude=True)
    """LocalCluster workers. Not part of the version."""
    processes: bool = Field(default=True, exclude=True)
    """LocalCluster worker processes (False: threads in this process, for in-memory stores)."""

    def dask_client(self) -> contextlib.AbstractContextManager[Client]:
        """The Dask client of these settings (see :func:`dask_client`), for a ``with`` block."""
        return dask_client(self.dask_address, self.workers, self.processes)


def each_result(
    client: Client, task: Callable[[ItemT], ResultT], items: Sequence[ItemT], desc: str, unit: str = "shard"
) -> Iterator[tuple[int, ResultT]]:
    """Run ``task(item)`` for every item as one Dask task each; yield (position of the item, its result)
    in completion order, with a progress bar.

    Each result is released on the cluster once the caller has taken it, so at most the finished but
    not yet taken results are held. A task's exception is raised here.
    """
    from dask.distributed import as_completed

    futures = [client.submit(task, item, pure=False) for item in items]
    position = {future.key: i for i, future in enumerate(futures)}
    for future in tqdm(as_completed(futures), total=len(futures), desc=desc, unit=unit):
        yield position[future.key], future.result()
        future.release()


def torch_device(prefer: str = "auto") -> str:
    """``cuda`` when asked for or available under ``auto``, else ``cpu``."""
    import torch

    if prefer == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return prefer
