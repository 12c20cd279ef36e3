"""A real Dask cluster for tests: one ``dask scheduler`` and N ``dask worker`` processes on this host.

This is what a user starts on a cluster (README, "When you outgrow one machine"): a scheduler on a free
port that writes its address to a scheduler file, and workers that each run as their own OS process
tree (nanny + one worker process of one thread), importing the project from the repository root.
`dask_cluster` yields the scheduler address once every worker has registered and stops them all when
the block ends, also when the test fails: each is its own process group, signalled with SIGTERM and
then SIGKILL. Each runs the real ``dask`` CLI (``python -m dask``, what ``.venv/bin/dask`` runs) under
``python -m stages.core.processes``, so the kernel kills it if the test process dies, even by kill -9.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from spf2_cli import ROOT, cli_env

START_TIMEOUT_S = 120.0
"""Bound on the wait for the scheduler file and for every worker to register (a loaded machine is slow)."""
STOP_TIMEOUT_S = 30.0
"""Seconds a process group gets to exit after SIGTERM before it is killed."""


def dask_command(*args: str) -> list[str]:
    """The argv of ``dask ARGS`` run so that it dies with this process (stages.core.processes)."""
    return [sys.executable, "-m", "stages.core.processes", "dask", *args]


def _start(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    """Start `argv` in the repository root, in its own process group, output to the file `log`."""
    with open(log, "wb") as out:
        return subprocess.Popen(argv, cwd=ROOT, env=cli_env(), stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)


def _stop(process: subprocess.Popen[bytes]) -> None:
    """SIGTERM the process group of `process`, SIGKILL it after STOP_TIMEOUT_S, and reap `process`."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, sig)
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            continue
        # the leader is gone; anything left in its group (a worker process) gets SIGKILL
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        return
    process.wait()


def _tail(log: Path, lines: int = 30) -> str:
    return "\n".join(log.read_text(errors="replace").splitlines()[-lines:]) if log.exists() else "(no log)"


@contextlib.contextmanager
def dask_cluster(folder: Path, workers: int = 2) -> Iterator[str]:
    """Run a scheduler and `workers` workers (``--nworkers 1 --nthreads 1`` each) for the block; yields
    the scheduler's address (``tcp://127.0.0.1:PORT``, a port the scheduler picked). Logs and worker
    folders go to `folder`."""
    from dask.distributed import Client

    folder.mkdir(parents=True, exist_ok=True)
    scheduler_file = folder / "scheduler.json"
    started: list[tuple[subprocess.Popen[bytes], Path]] = []
    try:
        log = folder / "scheduler.log"
        scheduler = _start(dask_command("scheduler", "--host", "127.0.0.1", "--port", "0",
                                        "--dashboard-address", "127.0.0.1:0",
                                        "--scheduler-file", str(scheduler_file)), log)
        started.append((scheduler, log))
        deadline = time.monotonic() + START_TIMEOUT_S
        while not _scheduler_address(scheduler_file):
            assert scheduler.poll() is None, f"dask scheduler exited with {scheduler.returncode}:\n{_tail(log)}"
            assert time.monotonic() < deadline, f"no scheduler file after {START_TIMEOUT_S} s:\n{_tail(log)}"
            time.sleep(0.2)
        for i in range(workers):
            log = folder / f"worker-{i}.log"
            worker = _start(dask_command("worker", "--scheduler-file", str(scheduler_file), "--host", "127.0.0.1",
                                         "--nworkers", "1", "--nthreads", "1", "--name", f"worker-{i}",
                                         "--no-dashboard", "--death-timeout", "60",
                                         "--local-directory", str(folder / f"worker-{i}")), log)
            started.append((worker, log))
        with Client(scheduler_file=str(scheduler_file), timeout="60s") as client:
            try:
                client.wait_for_workers(workers, timeout=START_TIMEOUT_S)
            except TimeoutError as exc:
                logs = "\n".join(f"--- {log.name}\n{_tail(log)}" for _, log in started)
                raise AssertionError(f"{workers} Dask workers did not register:\n{logs}") from exc
            address = client.scheduler.address
        yield address
    finally:
        for process, _ in reversed(started):  # workers first, then the scheduler
            _stop(process)


def _scheduler_address(path: Path) -> str | None:
    """The address in the scheduler file, None while it is not (completely) written."""
    try:
        return json.loads(path.read_text())["address"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return None
