"""Child processes that never outlive the command that started them.

A training run is a tree: the ``spf2`` command starts torchrun, torchrun starts one worker per rank.
Three rules keep that tree from leaking orphans that train on into the scratch folder:

- `run_child` starts a child in its own process group, with ``SPF2_PARENT_PID`` set to this process,
  and kills that group when this process is interrupted (Ctrl-C, SIGTERM, any exception).
- A child calls `die_with_parent` first thing (``python -m stages.core.processes MODULE ...`` does it
  for torchrun; the worker launch modules do it themselves): on Linux the kernel then SIGKILLs it the
  moment its parent exits, also when the parent was killed with ``kill -9``. If the parent is already
  gone by then (it died while the child was starting), the child exits at once. A watchdog thread
  that polls the parent's pid covers systems without ``prctl``.
- `raise_on_sigterm` turns SIGTERM into the `Terminated` exception, so the command unwinds like on
  Ctrl-C (children stopped, temporary folders removed, Dask cluster and Prefect server closed).

Killing a child with SIGKILL loses nothing: checkpoints are written to a temporary file and renamed.
A caveat of ``PR_SET_PDEATHSIG``: it fires when the *thread* that started the child ends, so start
children from a thread that lives at least as long as they do (the main thread, or a task's thread).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import runpy
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from types import FrameType
from typing import NoReturn

PARENT_PID_ENV = "SPF2_PARENT_PID"
"""Environment variable naming the pid a child expects as its parent (set by `run_child`)."""
PR_SET_PDEATHSIG = 1
"""The ``prctl`` option: signal this process when its parent exits (linux/prctl.h)."""
WATCH_INTERVAL_S = 0.5
"""Seconds between two looks of the watchdog thread at the parent's pid."""
EXIT_ORPHANED = 1
"""Exit code of a child that finds its parent gone."""
EXIT_TERMINATED = 128 + signal.SIGTERM
"""Exit code of a command stopped by SIGTERM (143, as a shell reports it)."""


class Terminated(BaseException):
    """Raised in the main thread when the process gets SIGTERM (after `raise_on_sigterm`).

    A ``BaseException`` like ``KeyboardInterrupt``, so ``except Exception`` blocks do not swallow it.
    """


def _raise_terminated(signum: int, frame: FrameType | None) -> NoReturn:
    raise Terminated(f"got signal {signum}")


def raise_on_sigterm() -> None:
    """From now on SIGTERM raises `Terminated` in the main thread (nothing when called from another thread,
    where Python cannot install signal handlers)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)


def _set_parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send `sig` to this process when its parent exits; False where there is no prctl."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0) == 0


def _watch_parent(parent: int) -> None:
    """Start a daemon thread that ends this process as soon as its parent is no longer `parent`."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(WATCH_INTERVAL_S)
        os._exit(EXIT_ORPHANED)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def die_with_parent() -> None:
    """Make this process end when its parent does: SIGKILL from the kernel on Linux, else a watchdog thread.

    Exits at once when ``SPF2_PARENT_PID`` names a parent that is already gone (it died before this
    call). Call it first thing in a child process.
    """
    if not _set_parent_death_signal(signal.SIGKILL):
        _watch_parent(os.getppid())
    expected = os.environ.get(PARENT_PID_ENV)
    if expected and int(expected) != os.getppid():
        os._exit(EXIT_ORPHANED)


def run_child(command: Sequence[str], pass_fds: Sequence[int] = ()) -> int:
    """Run `command` in its own process group until it exits; returns its exit code.

    The child gets ``SPF2_PARENT_PID`` (this process) and the file descriptors `pass_fds` (e.g. a lock
    that must stay held while it lives). If waiting is interrupted (KeyboardInterrupt, `Terminated`,
    any exception) the child's process group is killed and reaped before the exception goes on.
    Ctrl-C in a terminal reaches only this process: the child's own group is not the foreground one.
    """
    env = {**os.environ, PARENT_PID_ENV: str(os.getpid())}
    child = subprocess.Popen(list(command), env=env, start_new_session=True, pass_fds=tuple(pass_fds))
    try:
        return child.wait()
    finally:
        _kill_group(child)


def _kill_group(child: subprocess.Popen[bytes]) -> None:
    """SIGKILL the process group led by `child` if it still runs, and reap `child`."""
    if child.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGKILL)
        child.wait()


def main(argv: list[str]) -> None:
    """``python -m stages.core.processes MODULE ARGS``: `die_with_parent`, then run ``python -m MODULE
    ARGS`` in this process, its own children expecting this process as their parent."""
    die_with_parent()
    os.environ[PARENT_PID_ENV] = str(os.getpid())
    module, *args = argv
    sys.argv = [module, *args]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
