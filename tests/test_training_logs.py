"""Live TensorBoard logs of SPFNet and detector training: the scalars each writes, read back with
TensorBoard's own reader, outside every artifact, and the same weights as a run without logs."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from detect_scenes import make_scene_dataset
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from test_detect_train import micro_params
from test_spfnet_train import MICRO_SPEC, small_params, toy_dataset
from training_crash import assert_same_weights, result_weights

from stages.core.store import ArtifactStore
from stages.core.training.distributed import ProcessContext
from stages.core.training.tensorboard import ScalarLog, tensorboard_dir
from stages.detect.config import TrainingJob
from stages.detect.trainer import RESULT_DIR as DETECTOR_RESULT_DIR
from stages.detect.trainer import train_worker as train_detector_worker
from stages.spfnet.trainer import RESULT_DIR, TrainingRun, train_worker


def scalars(folder: str) -> dict[str, list[tuple[int, float]]]:
    """Every scalar tag of the event files in ``folder`` as [(step, value)], as TensorBoard reads them."""
    events = EventAccumulator(folder)
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> ArtifactStore:
    return ArtifactStore(str(tmp_path_factory.mktemp("store")))


def test_spfnet_training_logs_its_scalars_and_trains_the_same_weights(store, tmp_path, capsys) -> None:
    dataset = toy_dataset(store, MICRO_SPEC, frames=7, seed=1)  # 4 windows: one step of batch 4 per epoch
    params = small_params(epochs=2)
    logged, quiet = str(tmp_path / "train" / "logged"), str(tmp_path / "train" / "quiet")
    os.makedirs(logged), os.makedirs(quiet)
    train_worker(store, dataset, params, logged, threads=1)
    folder = tensorboard_dir(store, logged)
    assert folder == f"{store.root}/_logs/train/logged" and not folder.startswith(logged)
    assert f"TensorBoard logs: {folder}; watch with `tensorboard --logdir {folder}`" in capsys.readouterr().err
    logs = scalars(folder)
    assert set(logs) == {"train/loss", "train/chamfer", "train/l1", "train/bce", "train/lr", "val/cd",
                         "val/identity_cd"}
    assert [step for step, _ in logs["train/loss"]] == [1, 2] and [step for step, _ in logs["val/cd"]] == [1, 2]
    assert [lr for _, lr in logs["train/lr"]] == pytest.approx([1e-3, 5e-4])  # cosine over 2 steps
    loss, chamfer, l1, bce = (logs[f"train/{name}"][0][1] for name in ("loss", "chamfer", "l1", "bce"))
    # the objective sums the N future frames' terms, which are logged as per-frame means
    terms = chamfer + params.optim.lambda1 * l1 + params.optim.lambda2 * bce
    assert loss == pytest.approx(params.window.future * terms, rel=1e-5)
    metrics = json.loads(Path(logged, RESULT_DIR, "metrics.json").read_text())
    assert [v for _, v in logs["val/identity_cd"]] == pytest.approx([metrics["identity_val_cd"]] * 2, rel=1e-6)
    assert logs["val/cd"][-1][1] == pytest.approx(metrics["val_cd"], rel=1e-6)
    # the same training without logs (a TrainingRun without log_dir) ends at bit-identical weights
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = TrainingRun(store, dataset, params, quiet, ProcessContext(0, 1, 0, torch.device("cpu")))
        run.train()
        run.write_result(os.path.join(quiet, RESULT_DIR))
    finally:
        torch.set_num_threads(previous)
    assert not os.path.exists(tensorboard_dir(store, quiet))
    assert_same_weights(result_weights(logged, RESULT_DIR), result_weights(quiet, RESULT_DIR))


def test_detector_training_logs_its_loss_terms_and_validation(store, tmp_path) -> None:
    dataset = make_scene_dataset(store, sequences=3, frames=6, seed=4)  # 2 training drives: 6 steps of 2
    workdir = str(tmp_path / "train-detector" / "run")
    os.makedirs(workdir)
    train_detector_worker(store, TrainingJob(params=micro_params(epochs=1), dataset=dataset.version), workdir, threads=1)
    logs = scalars(tensorboard_dir(store, workdir))
    assert set(logs) == {"train/loss", "train/heatmap", "train/regression", "train/lr", "val/loss", "val/heatmap",
                         "val/regression"}
    assert [step for step, _ in logs["train/loss"]] == [1, 2, 3, 4, 5, 6] and logs["val/loss"][0][0] == 6
    curve = Path(workdir, DETECTOR_RESULT_DIR, "curve.csv").read_text().splitlines()
    row = dict(zip(curve[0].split(","), curve[1].split(","), strict=True))
    assert logs["val/loss"][0][1] == pytest.approx(float(row["val_loss"]), rel=1e-6)
    assert logs["train/lr"][0][1] == pytest.approx(micro_params(epochs=1).optim.lr)


def test_a_resumed_run_drops_the_events_a_crash_left_after_its_checkpoint(tmp_path) -> None:
    folder = str(tmp_path / "logs")
    with ScalarLog(folder) as crashed:
        for step in range(1, 6):
            crashed.add({"train/loss": 10.0 + step}, step)
    with ScalarLog(folder) as resumed:  # resumed from the checkpoint after step 2
        for step in (3, 4):
            resumed.add({"train/loss": float(step)}, step)
    assert scalars(folder)["train/loss"] == [(1, 11.0), (2, 12.0), (3, 3.0), (4, 4.0)]
