"""Interrupting a training command: kill -9 of the parent, Ctrl-C and SIGTERM stop every process of the
run (torchrun and its workers) and a rerun resumes; a corrupt or planted checkpoint is set aside with
one warning and never runs code; the work-folder lock outlives the parent only with its children.

The trainings run the real ``spf2 train`` command on a micro dataset (2 toy drives of 14 16 x 128
scans: 2 steps of batch 2 per epoch), the `tiny` preset, one torch thread per process.
"""

from __future__ import annotations

import fcntl
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import torch
from scan_world import make_dataset, make_sequence
from spf2_cli import run_spf2, start_spf2

from schemas.rangemap_spec import RangeMapSpec
from stages.core.code_identity import code_identity
from stages.core.store import ArtifactStore, compute_version
from stages.core.threads import threads_key
from stages.core.training.checkpoint import (
    CHECKPOINT_NAME,
    PREVIOUS_NAME,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from stages.core.training.launch import exclusive_workdir
from stages.spfnet.presets import get_preset
from stages.spfnet.train import STAGE

MICRO_SPEC = RangeMapSpec(name="micro-16x128", height=16, width=128, elev_min_deg=-25.0, elev_max_deg=3.0)
BATCH = 2
GONE_WITHIN_S = 10.0
"""Every process of an interrupted run must have exited this many seconds after the interrupt."""
START_TIMEOUT_S = 300.0
"""Bound on the wait for a training's first checkpoint (a busy machine is slow; not a timing test)."""


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> ArtifactStore:
    return ArtifactStore(str(tmp_path_factory.mktemp("store")))


@pytest.fixture(scope="module")
def dataset(store: ArtifactStore) -> str:
    """2 drives of 14 scans: windows of 5 + 5 frames, 2 training steps of batch 2 per epoch."""
    drives = [make_sequence(store, MICRO_SPEC, f"toy_{i}", frames=14, speed=speed, object_speed=3.0, seed=1 + i)
              for i, speed in enumerate((6.0, 10.0))]
    return make_dataset(store, MICRO_SPEC, drives).version


def train_args(store: ArtifactStore, dataset: str, epochs: int, nproc: int) -> list[str]:
    """``spf2 train`` of the tiny preset for `epochs` epochs in `nproc` processes."""
    return ["train", "--preset", "tiny", "--dataset", dataset, "--store", store.uri, "--nproc", str(nproc),
            "--epochs", str(epochs), "--batch-size", str(BATCH), "--threads", "1"]


def scratch_folder(store: ArtifactStore, dataset: str, epochs: int) -> str:
    """The work folder (checkpoints) of `train_args(..., epochs, ...)`."""
    params = get_preset("tiny", epochs=epochs, batch_size=BATCH)
    code = code_identity("stages.spfnet.train")
    return store.scratch_dir(STAGE, compute_version(STAGE, code, params, [dataset], threads_key(1)))


def start_until_checkpoint(args: list[str], folder: str) -> tuple[subprocess.Popen[str], list[psutil.Process]]:
    """Start ``spf2 ARGS`` and wait until its first checkpoint is in `folder`; the process and all of its
    descendants (torchrun and the workers) at that moment."""
    process = start_spf2(*args)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not os.path.exists(os.path.join(folder, CHECKPOINT_NAME)):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, f"no checkpoint in {folder}"
        time.sleep(0.1)
    return process, psutil.Process(process.pid).children(recursive=True)


def _alive(process: psutil.Process) -> bool:
    try:
        return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def assert_all_gone(processes: list[psutil.Process]) -> None:
    """Every process of `processes` exits within GONE_WITHIN_S seconds."""
    deadline = time.monotonic() + GONE_WITHIN_S
    while any(map(_alive, processes)) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [" ".join(p.cmdline()[:4]) for p in processes if _alive(p)]
    assert not left, f"still running {GONE_WITHIN_S} s after the interrupt: {left}"


def assert_torchrun_and_workers(processes: list[psutil.Process]) -> None:
    """`processes` holds torchrun and its 2 training workers."""
    commands = [" ".join(p.cmdline()) for p in processes]
    assert sum("torch.distributed.run" in c for c in commands) == 1, commands
    assert sum("stages.spfnet.launch" in c and "torch.distributed.run" not in c for c in commands) == 2, commands


def test_kill_9_of_the_parent_stops_torchrun_and_workers_and_the_rerun_resumes(store, dataset):
    epochs = 8
    args = train_args(store, dataset, epochs, nproc=2)
    folder = scratch_folder(store, dataset, epochs)
    process, children = start_until_checkpoint(args, folder)
    assert_torchrun_and_workers(children)
    os.kill(process.pid, signal.SIGKILL)
    process.communicate()
    assert_all_gone(children)
    saved = torch.load(os.path.join(folder, CHECKPOINT_NAME), weights_only=True)["position"]
    assert saved[0] < epochs  # killed before the end

    rerun = run_spf2(*args)
    assert rerun.returncode == 0, rerun.stderr
    assert "resumed at epoch" in rerun.stderr, rerun.stderr
    assert "Traceback" not in rerun.stderr
    model = store.get(rerun.stdout.split()[-1])
    assert len(model.read_bytes("curve.csv").decode().splitlines()) == 1 + epochs


@pytest.mark.parametrize(("sig", "code", "line"), [(signal.SIGINT, 130, "interrupted"),
                                                   (signal.SIGTERM, 143, "terminated")])
def test_ctrl_c_and_sigterm_stop_everything_with_one_line(store, dataset, sig, code, line):
    epochs = 20 + int(sig)  # a model version, so a work folder, of its own per signal
    process, children = start_until_checkpoint(train_args(store, dataset, epochs, nproc=2),
                                               scratch_folder(store, dataset, epochs))
    assert_torchrun_and_workers(children)
    os.killpg(process.pid, sig)  # what Ctrl-C in a terminal does: the signal to the foreground group
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == code, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr and "SignalException" not in stderr, stderr
    assert stderr.rstrip().endswith(line), stderr
    assert sum(text.strip().endswith(line) for text in stderr.splitlines()) == 1, stderr
    assert_all_gone(children)


class PlantedPayload:
    """Unpickling this creates the file `marker`: what a planted checkpoint could do with a plain load."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_planted_checkpoint_never_runs_and_the_run_starts_over(store, dataset, tmp_path):
    epochs = 1
    folder = scratch_folder(store, dataset, epochs)
    marker = tmp_path / "payload-ran"
    torch.save({"model": PlantedPayload(str(marker))}, os.path.join(folder, CHECKPOINT_NAME))
    result = run_spf2(*train_args(store, dataset, epochs, nproc=1))
    assert result.returncode == 0, result.stderr
    assert not marker.exists()
    warnings = [text for text in result.stderr.splitlines() if "unreadable checkpoint" in text]
    assert len(warnings) == 1 and os.path.join(folder, CHECKPOINT_NAME) in warnings[0], result.stderr
    assert "set aside as" in warnings[0] and "Traceback" not in result.stderr
    model = store.get(result.stdout.split()[-1])
    assert len(model.read_bytes("curve.csv").decode().splitlines()) == 1 + epochs  # trained from scratch


def test_a_corrupt_checkpoint_is_set_aside_and_the_previous_one_resumed(tmp_path: Path, caplog):
    folder = str(tmp_path)
    save_checkpoint({"position": (0, 1, 1)}, folder)
    save_checkpoint({"position": (0, 2, 2)}, folder)
    assert load_checkpoint(folder)["position"] == (0, 2, 2)
    (tmp_path / CHECKPOINT_NAME).write_bytes(b"half a checkpoint")  # e.g. a full disk
    with caplog.at_level(logging.WARNING):
        assert load_checkpoint(folder)["position"] == (0, 1, 1)
    assert len(caplog.records) == 1 and str(tmp_path / CHECKPOINT_NAME) in caplog.records[0].getMessage()
    assert not (tmp_path / CHECKPOINT_NAME).exists()
    assert len(list(tmp_path.glob(f"{CHECKPOINT_NAME}.corrupt-*"))) == 1
    (tmp_path / PREVIOUS_NAME).write_bytes(b"")
    assert load_checkpoint(folder) is None  # nothing good left: start over


def test_rng_states_survive_a_weights_only_round_trip(tmp_path: Path):
    import random

    import numpy as np

    random.seed(3), np.random.seed(3), torch.manual_seed(3)
    path = tmp_path / "rng.pt"
    torch.save(rng_state(), path)
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    set_rng_state(torch.load(path, weights_only=True))
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected


def _locked(path: str) -> bool:
    """Whether another open file holds the flock of `path`."""
    fd = os.open(path, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def test_the_work_folder_lock_lives_exactly_as_long_as_a_child_given_it(tmp_path: Path):
    folder = str(tmp_path / "work")
    with exclusive_workdir(folder) as fd:
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], pass_fds=[fd])
    assert os.path.isdir(folder) and _locked(folder + ".lock")  # the parent let go, the child holds it
    child.kill()
    child.wait()
    assert not _locked(folder + ".lock")
