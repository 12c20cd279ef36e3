"""Thread counts of a run: part of its preset, set before any work, hashed into the trained models' versions.

Float results depend on how reductions are split over threads: one epoch of `tiny` SPFNet on 2 drives
gives validation CD 0.6010514 at 2 torch threads and 0.6010517 at 1, and over hundreds of steps such
differences grow into different weights. So an end-to-end preset names its thread counts, the flow sets
them in its own process and, through the environment, in every process it starts (Dask workers, torchrun
workers read ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and ``NUMBA_NUM_THREADS``
when they start), and the trainers that take a torch thread count (SPFNet, the detector and its
fine-tuning) fold it into their artifact's version (:func:`threads_key`), so a model trained at another
count is another artifact. The trajectory LSTMs train in the flow's own process at its torch count.
"""

from __future__ import annotations

import os

from pydantic import Field

from stages.core.config import StageParams

ENV_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


class ThreadCounts(StageParams):
    """Threads per process of each library."""

    torch: int = Field(2, ge=1)
    """torch intra-op threads of the trainers (the flow's own process; torchrun workers get it as --threads)."""
    numba: int = Field(1, ge=1)
    """numba threads (the ray caster, range-map projection)."""
    blas: int = Field(1, ge=1)
    """OpenMP / BLAS threads of every other library, and of the processes the run starts (Dask workers)."""


def apply_threads(threads: ThreadCounts) -> None:
    """Set the counts in this process and in the environment its children inherit; also make torch use
    deterministic algorithms where it has them (warning, not failing, where it has none)."""
    for name in ENV_VARIABLES:
        os.environ[name] = str(threads.blas)
    _numba_threads(threads.numba)
    import torch
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads.blas)
    torch.set_num_threads(threads.torch)
    torch.use_deterministic_algorithms(True, warn_only=True)


def _numba_threads(count: int) -> None:
    """Use ``count`` numba threads here and in the children (``NUMBA_NUM_THREADS``).

    numba re-reads its environment before every compilation and refuses a ``NUMBA_NUM_THREADS`` that differs
    from the size of a thread pool it has launched, so the variable must agree with numba's own config: it is
    reloaded while no pool runs; once one runs, the variable keeps the pool's size and only the active count
    (at most the pool's) changes.
    """
    import numba
    from numba.np.ufunc import parallel

    if not parallel._is_initialized:
        os.environ["NUMBA_NUM_THREADS"] = str(count)
        numba.config.reload_config()
    numba.set_num_threads(min(count, numba.config.NUMBA_NUM_THREADS))


def threads_key(torch_threads: int | None) -> str | None:
    """The version key of a training run at ``torch_threads`` threads per process (None: the process's
    default, unkeyed, as before thread counts were part of a preset)."""
    return None if torch_threads is None else f"torch_threads={torch_threads}"
