"""nuScenes results JSON from the pipeline's detections and tracks, on the real Lyft tables in the nuScenes
schema (../shared/fixtures/real/lyft_nuscenes_schema): sample tokens from the metadata, boxes in the global
frame, files the nuscenes-devkit loads, and the devkit's own evaluators on ground truth given as results.

The fixture's LiDAR files are absent, so its dataset is published from what the nuScenes reader gathers at
discovery (poses, timestamps, boxes: what ingest writes, without points). The devkit's evaluators cannot
run on the fixture as it is: its split is no nuScenes split, its Lyft categories (``car``) map to no
nuScenes detection class, and its one sample's scene, sample and annotation links (first/last sample,
prev/next) point at records it does not hold. `evaluable_copy` fixes exactly these in a copy.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from real_data import REAL, require
from spf2_cli import one_line_error, run_spf2

from schemas.detections import DETECTIONS_FILE, detections_table
from schemas.meta import DetectionsMeta, TracksMeta
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import boxes_table, frames_table, points_table
from schemas.trajectories import SEQUENCE_TRACKS_FILE
from stages.core.config import StageParams
from stages.core.datasets import SequenceTables, publish_dataset, publish_sequence
from stages.core.store import ArtifactStore
from stages.ingest.nuscenes import discover_nuscenes

LYFT = REAL / "lyft_nuscenes_schema" / "v1.01-train"
VERSION = "v1.01-train"
SPLIT = "spf2-fixture"
SPEC = RangeMapSpec(name="toy", height=2, width=4, elev_min_deg=-30.0, elev_max_deg=10.0)
LYFT_TO_NUSCENES = {"car": "vehicle.car", "pedestrian": "human.pedestrian.adult", "bicycle": "vehicle.bicycle",
                    "motorcycle": "vehicle.motorcycle", "bus": "vehicle.bus.rigid", "truck": "vehicle.truck",
                    "other_vehicle": "vehicle.construction", "emergency_vehicle": "vehicle.emergency.police",
                    "animal": "animal"}


class FixtureParams(StageParams):
    name: str


def evaluable_copy(tmp) -> object:
    """The fixture's tables copied, cut to a self-consistent one-sample scene the evaluators accept: nuScenes
    category names, no dangling links, no Lyft attributes (not nuScenes ones), and a custom split of the scene."""
    root = tmp / "nuscenes"
    shutil.copytree(LYFT, root)
    for path in (root, *root.rglob("*")):  # the fixture is read-only
        path.chmod(0o755 if path.is_dir() else 0o644)
    tables = root / VERSION

    def load(name: str) -> list[dict]:
        return json.loads((tables / f"{name}.json").read_text())

    def save(name: str, rows: list[dict]) -> None:
        (tables / f"{name}.json").write_text(json.dumps(rows))

    save("category", [{**c, "name": LYFT_TO_NUSCENES[c["name"]]} for c in load("category")])
    save("sample_annotation", [{**a, "prev": "", "next": "", "attribute_tokens": []} for a in load("sample_annotation")])
    samples = load("sample")
    save("sample", [{**s, "prev": "", "next": ""} for s in samples])
    scenes = load("scene")
    save("scene", [{**s, "first_sample_token": samples[0]["token"], "last_sample_token": samples[0]["token"],
                    "nbr_samples": 1} for s in scenes])
    (tables / "splits.json").write_text(json.dumps({SPLIT: [s["name"] for s in scenes]}))
    return root


def publish_fixture(store: ArtifactStore, root) -> tuple[str, object]:
    """The dataset of the nuScenes tables under `root` (frames and boxes from the reader, no points) -> (version, reader)."""
    reader = discover_nuscenes(root)[0]
    boxes = reader.read_boxes()

    def tables() -> SequenceTables:
        count = reader.num_frames
        return SequenceTables(
            frames=frames_table(SPEC, reader.name, np.arange(count), reader.timestamps, reader.poses,
                                np.zeros((count, 2, 4)), np.zeros((count, 2, 4), bool), np.zeros(count)),
            points=points_table(reader.name, np.zeros(0, np.int32), np.zeros((0, 4), np.float32)),
            boxes=boxes_table(reader.name, boxes.frame, boxes.track_id, boxes.category, boxes.boxes),
        )

    sequence = publish_sequence(store, "fixture", FixtureParams(name=str(root)), reader.name, tables)
    return publish_dataset(store, "fixture", FixtureParams(name=str(root)), [sequence]).version, reader


def truth_as_detections(store: ArtifactStore, dataset: str, reader) -> str:
    """A detections artifact holding the dataset's true boxes (score 0.9), as a detector would write it."""
    boxes = reader.read_boxes()

    def build(writer) -> None:
        writer.write_table(DETECTIONS_FILE, detections_table(reader.name, boxes.frame, list(boxes.category),
                                                             boxes.boxes, np.full(len(boxes), 0.9)))
        writer.write_meta(DetectionsMeta(detector="truth", dataset=dataset, scans="real", rows=len(boxes)))

    return store.run_stage("detections", "fixture", FixtureParams(name=dataset), [dataset], build).version


def truth_as_tracks(store: ArtifactStore, dataset: str, reader) -> str:
    """A track artifact whose whole-sequence tracks are the true boxes with their instance ids."""
    boxes = reader.read_boxes()

    def build(writer) -> None:
        writer.write_table(SEQUENCE_TRACKS_FILE, boxes_table(reader.name, boxes.frame, boxes.track_id,
                                                             boxes.category, boxes.boxes, np.full(len(boxes), 0.9)))
        writer.write_meta(TracksMeta(dataset=dataset, detections="truth", oracle=True, num_samples=0))

    return store.run_stage("track", "fixture", FixtureParams(name=dataset), [dataset], build).version


@pytest.fixture()
def fixture_store(tmp_path):
    require(LYFT)
    return ArtifactStore(str(tmp_path / "store"))


def test_detections_json_loads_in_the_devkit_with_global_boxes(fixture_store, tmp_path):
    from nuscenes.eval.common.loaders import load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox

    dataset, reader = publish_fixture(fixture_store, LYFT)
    detections = truth_as_detections(fixture_store, dataset, reader)
    out = tmp_path / "results" / "detections.json"
    done = run_spf2("export", "detections", detections, "--format", "nuscenes", "--nuscenes-root", LYFT, "--out", out,
                    "--store", fixture_store.root)
    assert done.returncode == 0, done.stderr
    assert "4 boxes in 1 samples; left out: 0 not on a keyframe" in done.stdout
    boxes, meta = load_prediction(str(out), 500, DetectionBox)
    sample = json.loads((LYFT / VERSION / "sample.json").read_text())[0]["token"]
    assert boxes.sample_tokens == [sample] and meta["use_lidar"] is True and meta["use_camera"] is False
    truth = {a["translation"][0]: a for a in json.loads((LYFT / VERSION / "sample_annotation.json").read_text())}
    for box in boxes[sample]:  # back in the global frame: the annotation's own centre, size and heading
        ann = truth[min(truth, key=lambda x: abs(x - box.translation[0]))]
        np.testing.assert_allclose(box.translation, ann["translation"], atol=1e-6)
        np.testing.assert_allclose(box.size, ann["size"], atol=1e-9)
        w, z = ann["rotation"][0], ann["rotation"][3]
        yaw = 2 * np.arctan2(z, w)
        assert abs(np.angle(np.exp(1j * (2 * np.arctan2(box.rotation[3], box.rotation[0]) - yaw)))) < 2e-3
        assert (box.detection_name, box.detection_score, box.velocity) == ("car", pytest.approx(0.9), (0.0, 0.0))


def test_devkit_detection_eval_scores_truth_as_results_perfectly(fixture_store, tmp_path):
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    from nuscenes.nuscenes import NuScenes

    root = evaluable_copy(tmp_path)
    dataset, reader = publish_fixture(fixture_store, root)
    out = tmp_path / "detections.json"
    done = run_spf2("export", "detections", truth_as_detections(fixture_store, dataset, reader), "--format",
                    "nuscenes", "--nuscenes-root", root, "--out", out, "--store", fixture_store.root)
    assert done.returncode == 0, done.stderr
    nusc = NuScenes(version=VERSION, dataroot=str(root), verbose=False)
    evaluation = DetectionEval(nusc, config_factory("detection_cvpr_2019"), str(out), SPLIT, str(tmp_path / "eval"),
                               verbose=False)
    metrics = evaluation.evaluate()[0].serialize()
    print({k: metrics[k] for k in ("mean_ap", "nd_score", "tp_errors")})
    # every true car found at every distance threshold; the other 9 classes have no box here, AP 0
    assert metrics["mean_dist_aps"]["car"] == pytest.approx(1.0) and metrics["mean_ap"] == pytest.approx(0.1)
    assert metrics["label_tp_errors"]["car"]["trans_err"] < 1e-6 and metrics["label_tp_errors"]["car"]["scale_err"] < 1e-6
    assert metrics["label_tp_errors"]["car"]["orient_err"] < 2e-3


def test_tracks_json_and_devkit_tracking_eval(fixture_store, tmp_path):
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.loaders import load_prediction
    from nuscenes.eval.tracking.data_classes import TrackingBox
    from nuscenes.eval.tracking.evaluate import TrackingEval

    root = evaluable_copy(tmp_path)
    dataset, reader = publish_fixture(fixture_store, root)
    out = tmp_path / "tracks.json"
    done = run_spf2("export", "tracks", truth_as_tracks(fixture_store, dataset, reader), "--format", "nuscenes",
                    "--nuscenes-root", root, "--out", out, "--store", fixture_store.root)
    assert done.returncode == 0, done.stderr
    config = config_factory("tracking_nips_2019")  # the devkit learns its tracking class names from the config
    boxes, _ = load_prediction(str(out), 500, TrackingBox)
    (sample,) = boxes.sample_tokens
    assert sorted(b.tracking_id for b in boxes[sample]) == [f"{reader.name}:{i}" for i in range(4)]
    assert {b.tracking_name for b in boxes[sample]} == {"car"}
    evaluation = TrackingEval(config, str(out), SPLIT, str(tmp_path / "eval"),
                              verbose=False, nusc_version=VERSION, nusc_dataroot=str(root))
    metrics = evaluation.evaluate()[0].serialize()
    print({k: metrics["label_metrics"][k]["car"] for k in ("amota", "mota", "recall", "ids")})
    car = {name: metrics["label_metrics"][name]["car"] for name in ("amota", "mota", "recall", "ids")}
    assert car == {"amota": 1.0, "mota": 1.0, "recall": 1.0, "ids": 0}


def test_bad_nuscenes_exports_are_one_line_errors(fixture_store, tmp_path):
    dataset, reader = publish_fixture(fixture_store, LYFT)
    detections = truth_as_detections(fixture_store, dataset, reader)
    args = ("export", "detections", detections, "--format", "nuscenes", "--out", tmp_path / "d.json", "--store",
            fixture_store.root)
    assert "--format nuscenes needs --nuscenes-root DIR" in one_line_error(run_spf2(*args))
    line = one_line_error(run_spf2(*args, "--nuscenes-root", REAL / "kitti_raw_meta"))
    assert "expected one nuScenes version folder with scene.json, found none" in line
    line = one_line_error(run_spf2(*args, "--nuscenes-root", LYFT, "--step", "1"))
    assert "--step is only for detections of forecast scans" in line
