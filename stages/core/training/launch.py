"""Starting training processes: in this process, or under torchrun on one node or many.

Every trainer has a `launch` module (``python -m stages.<job>.launch``) that torchrun starts once
per process; `torchrun_command` builds that command line and `run_torchrun` runs it. torchrun and
its workers die with the command that started them (`stages.core.processes`), and `exclusive_workdir`
makes sure only one training at a time runs in a work folder.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TypeVar

from pydantic import BaseModel

from stages.core.errors import InputError
from stages.core.processes import run_child
from stages.core.store import Artifact, ArtifactStore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NodeLaunch:
    """Where this node sits in a multi-node torchrun job (all nodes run the same command)."""

    nnodes: int = 1
    node_rank: int = 0
    master_addr: str = "127.0.0.1"
    master_port: int = 29500


def torchrun_command(module: str, args: list[str], nproc: int, node: NodeLaunch) -> list[str]:
    """The torchrun command line that runs ``python -m module args`` in `nproc` processes on this node.

    torchrun runs under ``python -m stages.core.processes``, so it dies with the process that starts it.
    """
    if node.nnodes == 1:
        where = ["--standalone"]
    else:
        where = [f"--nnodes={node.nnodes}", f"--node_rank={node.node_rank}",
                 f"--master_addr={node.master_addr}", f"--master_port={node.master_port}"]
    return [sys.executable, "-m", "stages.core.processes", "torch.distributed.run", *where,
            f"--nproc_per_node={nproc}", "-m", module, *args]


ModelT = TypeVar("ModelT", bound=BaseModel)


def parse_process_args(description: str, argv: list[str] | None, **options: str) -> argparse.Namespace:
    """The arguments of one training process started by torchrun, and INFO logging for it.

    Every process gets ``--store`` (the artifact store URI every process sees), ``--workdir`` (checkpoint
    and result folder, used by rank 0) and ``--threads`` (torch threads, optional); ``options`` adds the
    trainer's own required ones (name -> help), e.g. ``job="JSON file of the TrainingJob"``.
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--store", required=True, help="artifact store URI seen by every process")
    for name, help_text in options.items():
        parser.add_argument(f"--{name}", required=True, help=help_text)
    parser.add_argument("--workdir", required=True, help="checkpoint and result folder (used by rank 0)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads of this process")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    return args


def read_json_model(path: str, kind: type[ModelT]) -> ModelT:
    """The pydantic model ``kind`` saved as JSON in the file ``path`` (the job or params of a process)."""
    with open(path) as f:
        return kind.model_validate_json(f.read())


def run_torchrun(command: list[str], workdir_lock: int) -> None:
    """Run a torchrun command; RuntimeError naming it when it fails.

    ``workdir_lock`` is the file descriptor `exclusive_workdir` yields: torchrun holds it too, so the
    work folder stays locked while torchrun lives, even if this process is killed. Interrupting this
    process (Ctrl-C, SIGTERM) kills torchrun, and its workers die with it.
    """
    code = run_child(command, pass_fds=[workdir_lock])
    if code != 0:
        raise RuntimeError(f"torchrun training failed with exit code {code}: {' '.join(command)}")


@contextlib.contextmanager
def exclusive_workdir(workdir: str) -> Iterator[int]:
    """Hold the lock of the training work folder `workdir` for the block; yields the lock's file descriptor.

    The lock is an ``flock`` on ``<workdir>.lock`` (beside the folder, so removing the folder keeps it):
    it belongs to the open file, so it is held as long as this process or any child given the
    descriptor (`run_torchrun`) lives, and the kernel releases it when they are all gone, also after
    ``kill -9``. A second training of the same folder waits here (logging once) until the first ends,
    so two trainings never write checkpoints into one folder. The folder is (re)created once locked.
    """
    fd = os.open(workdir.rstrip("/") + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.warning("%s: another training runs in this folder; waiting until it ends", workdir)
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.makedirs(workdir, exist_ok=True)
        yield fd
    finally:
        os.close(fd)


def check_processes(nproc: int, node: NodeLaunch, global_batch: int, store_uri: str) -> None:
    """InputError when the process layout cannot run: nproc < 1, more processes than GPUs, a batch
    that does not split evenly, or a multi-process run on an in-memory store."""
    if nproc < 1:
        raise InputError(f"--nproc must be >= 1, got {nproc}")
    if nproc > 1:
        import torch  # only here: a cache hit of a one-process run never imports torch

        if torch.cuda.is_available() and nproc > torch.cuda.device_count():
            raise InputError(f"--nproc {nproc} exceeds the {torch.cuda.device_count()} GPUs of this node")
    if global_batch % (nproc * node.nnodes):
        raise InputError(
            f"batch size {global_batch} is not divisible by the {nproc * node.nnodes} training processes"
        )
    if (nproc > 1 or node.nnodes > 1) and store_uri.startswith("memory://"):
        raise InputError("distributed training needs a store that every process can see, not memory://")


def follow_node0(store: ArtifactStore, stage: str, version: str, node_rank: int, launch: Callable[[str], None],
                 timeout_s: float = 600.0) -> Artifact:
    """A non-zero node of a multi-node run: run its processes (``launch(workdir)``), then wait for node 0 to
    publish ``stage/version`` in the shared store.

    The node's work folder is its own, ``<version>-node<rank>`` (only global rank 0, on node 0, checkpoints),
    removed when its processes end: on a store every node mounts the scratch folder is shared, and waiting
    there for node 0's lock would never end, since node 0's torchrun waits for this node.
    """
    if not store.exists(stage, version):
        workdir = store.scratch_dir(stage, f"{version}-node{node_rank}")
        launch(workdir)
        shutil.rmtree(workdir, ignore_errors=True)
    deadline = time.monotonic() + timeout_s
    while not store.exists(stage, version):
        if time.monotonic() > deadline:
            raise RuntimeError(f"node {node_rank}: node 0 did not publish {stage}/{version} in {timeout_s} s")
        time.sleep(2.0)
    return store.get(version)
