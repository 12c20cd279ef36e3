"""Detector training, fine-tuning on forecasts and the detections stage, on small labelled scenes:
artifacts, cache hits, crash + exact resume, torchrun DDP, forecast pairing, errors."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from detect_scenes import make_scene_dataset
from training_crash import REPO, assert_same_weights, kill_at_checkpoint, result_weights

from schemas.detections import DETECTIONS_FILE
from schemas.forecasts import forecasts_table, shard_name
from schemas.meta import DetectionsMeta, ForecastsMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.sequences import sequence_boxes
from stages.core.store import Artifact, ArtifactStore
from stages.core.training.checkpoint import load_checkpoint
from stages.core.training.launch import NodeLaunch, torchrun_command
from stages.detect.clustering import ClusteringConfig
from stages.detect.config import DetectorConfig, FinetuneParams, GridConfig, NetworkConfig, TrainingJob
from stages.detect.data import dataset_sequences, forecast_scans, real_scans
from stages.detect.model import load_detector
from stages.detect.presets import get_preset
from stages.detect.stage import DetectParams, run_detect
from stages.detect.train import run_finetune_detector, run_train_detector
from stages.detect.trainer import RESULT_DIR, train_worker
from stages.geometry.rangemap import project

FORECAST_SPEC = RangeMapSpec(name="scene-64x1024", height=64, width=1024, elev_min_deg=-32.0, elev_max_deg=4.0)
MICRO_MODEL = DetectorConfig(
    grid=GridConfig(x_range=(-16.0, 16.0), y_range=(-16.0, 16.0), z_range=(-3.0, 1.0), pillar_size=0.5),
    network=NetworkConfig(pillar_channels=8, layer_strides=(2, 2), layer_channels=(8, 16), layer_convs=(0, 1),
                          upsample_strides=(1, 2), upsample_channels=(8, 8), head_channels=8, bn_momentum=0.1),
)


def micro_params(epochs: int, batch_size: int = 2, every: int = 50):
    params = get_preset("tiny", epochs=epochs, batch_size=batch_size, checkpoint_every_steps=every)
    return params.model_copy(update={"preset": "micro", "model": MICRO_MODEL})


class ForecastToy(StageParams):
    dataset: str
    future: int


def perfect_forecasts(store: ArtifactStore, dataset: Artifact, future: int = 2) -> Artifact:
    """A forecasts artifact whose forecast k of origin t0 is the true scan t0 + k as a range map."""
    def build(writer) -> None:
        total = 0
        for index, (name, sequence) in enumerate(sorted(dataset_sequences(store, dataset.version).items())):
            scans = {s.frame: s.points for s in real_scans(sequence)}
            origins = [t for t in sorted(scans) if t + future in scans and t >= 1]
            rows = [(t, k) for t in origins for k in range(1, future + 1)]
            maps = [project(scans[t + k], FORECAST_SPEC) for t, k in rows]
            total += len(rows)
            writer.write_table(shard_name(index), forecasts_table(
                FORECAST_SPEC, name, [t for t, _ in rows], [k for _, k in rows],
                [t + k for t, k in rows], [0.1 * k for _, k in rows], "Perfect",
                np.stack([m[0] for m in maps]), np.stack([m[1] for m in maps])))
        writer.write_meta(ForecastsMeta(method="Perfect", dataset=dataset.version, range_spec=FORECAST_SPEC,
                                        past=1, future=future, windows=total // future, rows=total))

    return store.run_stage("forecast", "toy", ForecastToy(dataset=dataset.version, future=future), [dataset.version],
                           build)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> ArtifactStore:
    return ArtifactStore(str(tmp_path_factory.mktemp("store")))


@pytest.fixture(scope="module")
def dataset(store: ArtifactStore) -> Artifact:
    """3 sequences of 6 scenes: with val_fraction 0.3, 2 train (12 scans, 6 steps of 2) and 1 validation."""
    return make_scene_dataset(store, sequences=3, frames=6, seed=4)


@pytest.fixture(scope="module")
def detector(store: ArtifactStore, dataset: Artifact) -> Artifact:
    return run_train_detector(store, micro_params(epochs=1), dataset.version, threads=1)


def test_train_detector_publishes_a_model_and_is_a_cache_hit(store: ArtifactStore, dataset: Artifact,
                                                             detector: Artifact) -> None:
    assert detector.stage == "train-detector" and detector.inputs == [dataset.version]
    assert set(detector.files) >= {"model.pt", "config.json", "curve.csv", "metrics.json"}
    metrics = detector.read_json("metrics.json")
    assert metrics["train_scans"] == 12 and metrics["val_scans"] == 6 and metrics["steps"] == 6
    assert metrics["torch_threads"] == 1
    assert len(metrics["val_sequences"]) == 1 and detector.meta["metrics"]["val_loss"] == metrics["val_loss"]
    assert detector.meta["scans"] == "real" and detector.meta["parent"] is None
    assert np.isfinite(metrics["val_loss"])
    curve = detector.read_bytes("curve.csv").decode().splitlines()
    assert curve[0].startswith("epoch,global_step,lr,train_loss") and len(curve) == 2
    loaded = load_detector(detector)
    assert loaded.params == micro_params(epochs=1)
    again = run_train_detector(store, micro_params(epochs=1), dataset.version, threads=1)
    assert again.version == detector.version


def test_killed_mid_epoch_resumes_to_the_same_final_weights(store: ArtifactStore, dataset: Artifact,
                                                           tmp_path) -> None:
    job = TrainingJob(params=micro_params(epochs=2, every=1), dataset=dataset.version)
    straight, crashed = str(tmp_path / "straight"), str(tmp_path / "crashed")
    os.makedirs(straight), os.makedirs(crashed)
    job_file = os.path.join(crashed, "job.json")
    with open(job_file, "w") as f:
        f.write(job.model_dump_json())
    command = [sys.executable, "-m", "stages.detect.launch", "--store", store.uri, "--job", job_file,
               "--workdir", crashed, "--threads", "1"]
    position = kill_at_checkpoint(command, crashed, lambda position: position[2] >= 2)
    assert position[2] >= 2  # killed after at least two steps
    assert not os.path.exists(os.path.join(crashed, RESULT_DIR))
    train_worker(store, job, crashed, threads=1)  # resumes
    train_worker(store, job, straight, threads=1)
    assert_same_weights(result_weights(crashed, RESULT_DIR), result_weights(straight, RESULT_DIR))


def test_two_gloo_processes_match_one_process(store: ArtifactStore, dataset: Artifact, tmp_path) -> None:
    job = TrainingJob(params=micro_params(epochs=1, batch_size=12), dataset=dataset.version)  # one step of 12
    single, double = str(tmp_path / "one"), str(tmp_path / "two")
    os.makedirs(single), os.makedirs(double)
    train_worker(store, job, single, threads=1)
    job_file = os.path.join(double, "job.json")
    with open(job_file, "w") as f:
        f.write(job.model_dump_json())
    args = ["--store", store.uri, "--job", job_file, "--workdir", double, "--threads", "1"]
    subprocess.run(torchrun_command("stages.detect.launch", args, 2, NodeLaunch()), check=True, cwd=REPO,
                   capture_output=True)
    one, two = load_checkpoint(single), load_checkpoint(double)
    assert one["position"] == two["position"] == (1, 0, 1) and two["world"] == 2
    for index, state in one["optimizer"]["state"].items():
        grad_one, grad_two = state["exp_avg"], two["optimizer"]["state"][index]["exp_avg"]
        assert ((grad_one - grad_two).norm() / grad_one.norm().clamp(min=1e-12)).item() < 1e-3, f"gradient {index}"


def test_forecast_scans_pair_with_the_boxes_of_their_own_frame(store: ArtifactStore, dataset: Artifact) -> None:
    forecasts = perfect_forecasts(store, dataset)
    sequences = dataset_sequences(store, dataset.version)
    boxes = {name: sequence_boxes(art, name) for name, art in sequences.items()}
    scans = forecast_scans(forecasts, boxes, steps=(2,))
    assert scans and {s.step for s in scans} == {2}
    for scan in scans[:4]:
        assert scan.frame == scan.origin_frame + 2
        truth = boxes[scan.sequence]
        np.testing.assert_array_equal(scan.boxes, truth.boxes[truth.frames == scan.frame])
    strided = forecast_scans(forecasts, boxes, steps=(1,), origin_stride=2)
    assert len(strided) == (len(scans) + 1) // 2 or len(strided) < len(scans)


def test_finetune_starts_from_the_detector_and_uses_only_its_training_drives(
    store: ArtifactStore, dataset: Artifact, detector: Artifact
) -> None:
    forecasts = perfect_forecasts(store, dataset)
    tuned = run_finetune_detector(store, FinetuneParams(epochs=1, batch_size=2, lr=1e-4), detector.version,
                                  forecasts.version, threads=1)
    assert tuned.stage == "finetune-detector" and sorted(tuned.inputs) == sorted([detector.version, forecasts.version])
    assert tuned.meta["parent"] == detector.version and tuned.meta["forecasts"] == forecasts.version
    assert tuned.meta["scans"] == "forecast"
    assert tuned.read_json("metrics.json")["train_sequences"] == detector.read_json("metrics.json")["train_sequences"]
    base, fine = load_detector(detector), load_detector(tuned)
    assert fine.params.preset == "micro-finetuned" and fine.params.model == base.params.model
    changed = [k for k, v in base.net.state_dict().items() if not torch.equal(v, fine.net.state_dict()[k])]
    assert changed  # trained on, not a copy
    other = make_scene_dataset(store, sequences=2, frames=4, seed=9)
    with pytest.raises(InputError, match="not training drives"):
        run_finetune_detector(store, FinetuneParams(epochs=1), detector.version,
                              perfect_forecasts(store, other).version, threads=1)


def test_detections_on_real_and_forecast_scans(store: ArtifactStore, dataset: Artifact, detector: Artifact) -> None:
    params = DetectParams(frames_per_shard=4, processes=False)
    real = run_detect(store, params, detector.version, dataset.version)
    table = real.read_table(DETECTIONS_FILE)
    assert real.stage == "detections" and sorted(real.inputs) == sorted([dataset.version, detector.version])
    assert real.meta["scans"] == "real" and real.meta["model"] == detector.version
    assert real.meta["detector"] == "CenterPoint-pillars (micro)"
    assert len({(s, f) for s, f in zip(table.column("sequence").to_pylist(), table.column("frame").to_pylist(),
                                        strict=True)}) <= 18
    assert table.num_rows == real.meta["rows"]
    assert (table.column("step").to_numpy() == 0).all()
    np.testing.assert_array_equal(table.column("origin_frame").to_numpy(), table.column("frame").to_numpy())
    assert run_detect(store, params, detector.version, dataset.version).version == real.version
    forecasts = perfect_forecasts(store, dataset)
    on_forecasts = run_detect(store, params.model_copy(update={"steps": (2,)}), detector.version, forecasts.version)
    ftable = on_forecasts.read_table(DETECTIONS_FILE)
    assert on_forecasts.meta["scans"] == "forecast" and on_forecasts.meta["dataset"] == dataset.version
    assert on_forecasts.meta["forecasts"] == forecasts.version
    if ftable.num_rows:
        assert (ftable.column("step").to_numpy() == 2).all()
        np.testing.assert_array_equal(ftable.column("frame").to_numpy(), ftable.column("origin_frame").to_numpy() + 2)


def test_detect_refuses_what_is_not_a_detector_or_scans(store: ArtifactStore, dataset: Artifact,
                                                        detector: Artifact) -> None:
    params = DetectParams(processes=False)
    with pytest.raises(InputError, match="not a trained detector"):
        run_detect(store, params, dataset.version, dataset.version)
    with pytest.raises(InputError, match="neither a dataset nor a forecasts"):
        run_detect(store, params, detector.version, detector.version)


def test_the_clustering_detector_plugs_into_the_detections_stage(store: ArtifactStore, dataset: Artifact) -> None:
    found = run_detect(store, DetectParams(frames_per_shard=6, processes=False), "clustering", dataset.version)
    meta = found.read_meta(DetectionsMeta)
    assert (meta.detector, meta.model, meta.scans) == ("clustering", None, "real")
    table = found.read_table(DETECTIONS_FILE)
    assert table.num_rows == meta.rows and table.num_rows > 0
    assert set(table.column("category").to_pylist()) <= {"Car", "Pedestrian", "Cyclist"}
    tighter = ClusteringConfig(eps=0.5)
    other = run_detect(store, DetectParams(frames_per_shard=6, processes=False), "clustering", dataset.version,
                       config=tighter)
    assert other.version != found.version  # the config is part of the version
