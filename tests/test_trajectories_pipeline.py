"""Detect-then-forecast on a synthetic drive: track stage, forecasters (CV, LSTM, stochastic), evaluation."""

import numpy as np
import pytest

from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import boxes_table, frames_table, points_table
from schemas.trajectories import GROUND_TRUTH_FILE, PAST_TRACKS_FILE, PREDICTIONS_FILE
from stages.core.config import StageParams
from stages.core.datasets import SequenceTables, publish_dataset, publish_sequence
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.evaluate.trajectory_metrics import evaluate_trajectories
from stages.track import kitti
from stages.track.stage import ORACLE_LABEL, TrackParams, run_track
from stages.trajectories.forecasters import constant_velocity, fill_past
from stages.trajectories.lstm_config import TrainConfig
from stages.trajectories.stage import TrajectoryForecastParams, detect_then_forecast_runs, run_forecast_tracks
from stages.trajectories.train import TrainForecasterParams, run_train_trajectory_forecaster

SPEC = RangeMapSpec(name="toy", height=2, width=4, elev_min_deg=-10.0, elev_max_deg=10.0)
FRAMES = 40
DT = 0.1


class ToyParams(StageParams):
    name: str
    seed: int


def world_objects(f):
    """World boxes at frame f: (track_id, category, x, y, yaw), 10 Hz."""
    t = f * DT
    objs = [
        (1, "Car", 5.0 + 12.0 * t, 3.5, 0.0),  # ahead, faster than ego
        (2, "Car", 30.0, -4.0, 0.3),  # parked
        (3, "Car", 60.0 - 8.0 * t, -3.5, np.pi),  # oncoming
        (4, "Pedestrian", 20.0, 6.0 + 1.0 * t, np.pi / 2),  # not a car: ignored
    ]
    if f < 25:
        objs.append((5, "Car", 15.0 + 10.0 * t, 7.0, 0.0))  # leaves the scene at frame 25
    return objs


def ego_pose(f):
    """Ego drives along +x at 10 m/s, turning slowly."""
    yaw = 0.02 * f
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:3, 3] = [10.0 * f * DT, 0.02 * f * f * DT, 1.7]
    return pose


def sensor_boxes(f, noise=0.0, rng=None):
    inv = np.linalg.inv(ego_pose(f))
    rows = []
    for tid, cat, x, y, yaw in world_objects(f):
        p = inv @ [x, y, 0.8, 1.0]
        heading = inv[:2, :2] @ [np.cos(yaw), np.sin(yaw)]
        size = (4.0, 1.8, 1.6) if cat == "Car" else (0.6, 0.6, 1.7)
        jitter = rng.normal(0, noise, 2) if noise else np.zeros(2)
        rows.append(
            (tid, cat, [p[0] + jitter[0], p[1] + jitter[1], p[2], *size, np.arctan2(heading[1], heading[0])])
        )
    return rows


def make_world(store, name="toy0"):
    def tables():
        frames = np.arange(FRAMES)
        poses = np.stack([ego_pose(f) for f in frames])
        rows = [(f, tid, cat, b) for f in frames for tid, cat, b in sensor_boxes(f)]
        return SequenceTables(
            frames=frames_table(
                SPEC,
                name,
                frames,
                frames * DT,
                poses,
                np.zeros((FRAMES, 2, 4)),
                np.zeros((FRAMES, 2, 4), bool),
                np.zeros(FRAMES),
            ),
            points=points_table(name, np.zeros(0, np.int32), np.zeros((0, 4), np.float32)),
            boxes=boxes_table(
                name,
                [r[0] for r in rows],
                [r[1] for r in rows],
                [r[2] for r in rows],
                np.array([r[3] for r in rows]),
            ),
        )

    seq = publish_sequence(store, "toy", ToyParams(name=name, seed=0), name, tables)
    return publish_dataset(store, "toy", ToyParams(name=name, seed=0), [seq])


def make_detections(store, name="toy0", seed=1):
    """A detector-like artifact: noisy car boxes, a missed detection and a false positive."""
    rng = np.random.default_rng(seed)

    def build(w):
        rows = []
        for f in range(FRAMES):
            for tid, cat, b in sensor_boxes(f, noise=0.1, rng=rng):
                if not (tid == 1 and f == 17):
                    rows.append((f, cat, b, 0.9))
            rows.append((f, "Car", [rng.uniform(-40, 40), rng.uniform(-40, 40), 0.8, 4, 1.8, 1.6, 0.0], 0.3))
        w.write_table(
            "detections.parquet",
            boxes_table(
                name,
                [r[0] for r in rows],
                np.full(len(rows), -1),
                [r[1] for r in rows],
                np.array([r[2] for r in rows]),
                np.array([r[3] for r in rows]),
            ),
        )

    return store.run_stage("detect", "toy", ToyParams(name=name, seed=seed), [], build)


@pytest.fixture()
def world(tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    return store, make_world(store)


TRACK = TrackParams(past=6, future=8, stride=3)


def test_oracle_constant_velocity_is_nearly_perfect(world):
    store, dataset = world
    tracks = run_track(store, TRACK.model_copy(update={"detections": "oracle"}), dataset.version, None)
    art = run_forecast_tracks(store, detect_then_forecast_runs("lstm", "stochastic")["CV"].params, tracks.version)
    assert art.meta["oracle"] is True and art.meta["detections"] == ORACLE_LABEL
    gt = art.read_table(GROUND_TRUTH_FILE)
    pred = art.read_table(PREDICTIONS_FILE)
    report = evaluate_trajectories(gt, {"cv": pred})
    m = report.methods["cv"]
    # the object that leaves at frame 25 gives GT with missing steps; cars only (4 ids at most)
    assert set(gt.column("track_id").to_pylist()) == {1, 2, 3, 5}
    samples = set(gt.column("sample").to_pylist())
    assert len(samples) == len(range(0, FRAMES - 14 + 1, 3))
    assert m.max_recall == 1.0
    assert m.aade < 0.05 and m.afde < 0.1  # constant velocity objects, exact boxes


def test_detections_artifact_with_noise_and_false_positives(world):
    store, dataset = world
    dets = make_detections(store)
    tracks = run_track(store, TRACK, dataset.version, dets.version)
    past = tracks.read_table(PAST_TRACKS_FILE)
    assert set(past.column("category").to_pylist()) == {"Car"}
    assert min(past.column("step").to_pylist()) >= -5 and max(past.column("step").to_pylist()) == 0
    art = run_forecast_tracks(store, TrajectoryForecastParams(), tracks.version)
    report = evaluate_trajectories(
        art.read_table(GROUND_TRUTH_FILE), {"cv": art.read_table(PREDICTIONS_FILE)}
    )
    m = report.methods["cv"]
    assert m.max_recall > 0.9
    assert m.aade < 0.5
    again = run_track(store, TRACK, dataset.version, dets.version)
    assert again.version == tracks.version
    with pytest.raises(InputError, match="detections artifact"):
        run_track(store, TRACK, dataset.version, None)


def test_lstm_deterministic_and_stochastic_forecasters(world):
    store, dataset = world
    small = {
        "past": 6,
        "future": 8,
        "stride": 1,
        "embed": 8,
        "hidden": 16,
        "noise_dim": 4,
        "train": TrainConfig(epochs=3, batch_size=64),
    }
    det = run_train_trajectory_forecaster(store, TrainForecasterParams(**small), dataset.version)
    sto = run_train_trajectory_forecaster(
        store, TrainForecasterParams(**small, stochastic=True), dataset.version
    )
    assert det.meta["num_examples"] > 20 and len(det.read_json("history.json")["train_ade"]) == 3
    tracks = run_track(store, TRACK.model_copy(update={"detections": "oracle"}), dataset.version)
    runs = detect_then_forecast_runs(det.version, sto.version)
    assert list(runs) == ["CV", "LSTM", "S-LSTM", "S-LSTM K=20"]
    assert runs["CV"].params.forecaster == "constant-velocity" and runs["CV"].model_version is None
    preds = {}
    for name, key in [("lstm", "LSTM"), ("sgan-1", "S-LSTM"), ("sgan-20", "S-LSTM K=20")]:
        art = run_forecast_tracks(store, runs[key].params, tracks.version, runs[key].model_version)
        preds[name] = art.read_table(PREDICTIONS_FILE)
        gt = art.read_table(GROUND_TRUTH_FILE)
    modes = np.array(preds["sgan-20"].column("mode").to_pylist())
    assert set(modes) == set(range(20))
    xy = np.c_[preds["sgan-20"].column("x").to_numpy(), preds["sgan-20"].column("y").to_numpy()]
    assert np.ptp(xy[modes == 0] - xy[modes == 1]) > 0  # modes differ
    report = evaluate_trajectories(gt, preds)
    assert set(report.methods) == {"lstm", "sgan-1", "sgan-20"}
    assert report.methods["sgan-20"].num_true_positives >= report.methods["sgan-1"].num_true_positives - 2
    with pytest.raises(InputError, match="model_version"):
        run_forecast_tracks(store, TrajectoryForecastParams(forecaster="lstm"), tracks.version)


def test_constant_velocity_and_fill_past_by_hand():
    xy = np.array([[[0.0, 0.0], [9.0, 9.0], [2.0, 1.0], [3.0, 1.5]]])
    valid = np.array([[True, False, True, True]])
    filled = fill_past(xy, valid)
    np.testing.assert_allclose(filled[0, 1], [1.0, 0.5])
    out = constant_velocity(xy, valid, num_steps=2, fit_frames=2)
    np.testing.assert_allclose(out[0, 0], [[4.0, 2.0], [5.0, 2.5]], atol=1e-12)
    single = constant_velocity(xy, np.array([[False, False, False, True]]), num_steps=2)
    np.testing.assert_allclose(single[0, 0], [[3.0, 1.5], [3.0, 1.5]])


def write_kitti_world(folder, name="toy0"):
    """KITTI tracking files of the toy world: calib, detections (15 columns) and labels (17 columns)."""
    for sub in ("calib", "det", "label"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    # the usual KITTI axes: camera x = -velo y, camera y = -velo z, camera z = velo x; 0.27 m offset
    (folder / "calib" / f"{name}.txt").write_text(
        "R_rect 1 0 0 0 1 0 0 0 1\nTr_velo_cam 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n"
    )
    calib = kitti.read_calib(folder / "calib" / f"{name}.txt")
    det_lines, label_lines = [], []
    for f in range(FRAMES):
        for tid, cat, b in sensor_boxes(f):
            if cat != "Car":
                continue
            h, w, l, x, y, z, ry = kitti.velo_to_camera(np.array([b]), calib)[0]
            det_lines.append(f"{f},2,10,20,30,40,0.95,{h},{w},{l},{x},{y},{z},{ry},0.0")
            label_lines.append(f"{f} {tid} Car 0 0 0.0 10 20 30 40 {h} {w} {l} {x} {y} {z} {ry}")
    (folder / "det" / f"{name}.txt").write_text("\n".join(det_lines) + "\n")
    (folder / "label" / f"{name}.txt").write_text("\n".join(label_lines) + "\n")


def test_kitti_tracking_detections_and_labels(world, tmp_path):
    store, dataset = world
    write_kitti_world(tmp_path / "kitti")
    params = TRACK.model_copy(
        update={
            "detections": "kitti-tracking",
            "kitti_detections_dir": str(tmp_path / "kitti" / "det"),
            "kitti_calib_dir": str(tmp_path / "kitti" / "calib"),
            "kitti_labels_dir": str(tmp_path / "kitti" / "label"),
        }
    )
    art = run_forecast_tracks(store, TrajectoryForecastParams(), run_track(store, params, dataset.version).version)
    reference = run_track(store, TRACK.model_copy(update={"detections": "oracle"}), dataset.version)
    gt_kitti, gt_boxes = art.read_table(GROUND_TRUTH_FILE), reference.read_table(GROUND_TRUTH_FILE)
    # the labels give the same ground truth as the dataset's boxes (through calib and back)
    assert gt_kitti.num_rows == gt_boxes.num_rows
    np.testing.assert_allclose(gt_kitti.column("x").to_numpy(), gt_boxes.column("x").to_numpy(), atol=1e-6)
    report = evaluate_trajectories(gt_kitti, {"cv": art.read_table(PREDICTIONS_FILE)})
    assert report.methods["cv"].max_recall == 1.0 and report.methods["cv"].aade < 0.05
    missing = params.model_copy(update={"kitti_names": {"toy0": "0042"}})
    with pytest.raises(InputError, match=r"0042\.txt"):
        run_track(store, missing, dataset.version)
