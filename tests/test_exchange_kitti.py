"""KITTI exchange round trip: forecast scans out as velodyne files, an "external" detector (`spf2 detect
--scans`) on them, its label files back in as a detections artifact, and SPF2 tracked on it scores the
same AADE as the in-pipeline path (detect stage on the forecasts artifact) on the same forecasts."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from spf2_cli import one_line_error, run_spf2

from flows.commands.evaluate_tracking import CAMERA_AXES
from flows.detect_folder import detect_folder
from flows.kitti_exchange import NOMINAL_CALIB, export_scans, import_detections, read_detections_file
from schemas.detections import DETECTIONS_FILE
from schemas.meta import DetectionsMeta
from schemas.reports import MethodTrajectoryScores
from schemas.trajectories import GROUND_TRUTH_FILE, PREDICTIONS_FILE, SEQUENCE_TRACKS_FILE
from stages.baselines.stage import BaselineParams, run_baseline
from stages.core.datasets import load_dataset
from stages.core.sequences import BOX_COLUMNS
from stages.core.store import ArtifactStore
from stages.detect.stage import DetectParams, run_detect
from stages.evaluate.trajectory_metrics import evaluate_trajectories
from stages.exchange.scans import read_manifest
from stages.ingest.stage import IngestParams, run_ingest
from stages.simulate.config import preset_params
from stages.simulate.stage import run_simulate
from stages.track.kitti import camera_to_velo, read_calib, read_tracks
from stages.track.stage import TrackParams, run_track
from stages.trajectories.stage import TrajectoryForecastParams, run_forecast_tracks

PAST, FUTURE, STRIDE, FRAMES = 4, 3, 4, 16
TRACK = TrackParams(past=PAST, future=FUTURE, stride=STRIDE, future_detections="forecasts")


def spf2_aade(store: ArtifactStore, dataset: str, real: str, forecast: str) -> MethodTrajectoryScores:
    """Track past real + forecast detections, read the tracked trajectories off and score them."""
    tracks = run_track(store, TRACK, dataset, real, forecast)
    art = run_forecast_tracks(store, TrajectoryForecastParams(forecaster="tracked"), tracks.version)
    report = evaluate_trajectories(art.read_table(GROUND_TRUTH_FILE), {"spf2": art.read_table(PREDICTIONS_FILE)})
    return report.methods["spf2"]


def sorted_labels(path) -> tuple[list[str], np.ndarray]:
    """The types and boxes (B, 7) of a label file with scores, sorted by type and position."""
    types, boxes, _ = read_detections_file(path, CAMERA_AXES)
    order = sorted(range(len(types)), key=lambda i: (types[i], *np.round(boxes[i, :3], 1)))
    return [types[i] for i in order], boxes[order].reshape(-1, 7)


def external(tmp, store: ArtifactStore, scans: str, name: str) -> tuple[str, object]:
    """Export `scans`, run `spf2 detect --scans` on the velodyne files, import its labels -> (version, export dir),
    each step a command line run."""
    export, labels, root = tmp / f"export-{name}", tmp / f"labels-{name}", store.root
    done = run_spf2("export", "forecasts", scans, "--format", "kitti", "--out", export, "--store", root)
    assert done.returncode == 0, done.stderr
    done = run_spf2("detect", "--model", "clustering", "--scans", export / "velodyne", "--calib", export / "calib.txt",
                    "--out", labels, "--store", root)
    assert done.returncode == 0, done.stderr
    done = run_spf2("import", "detections", labels, "--format", "kitti-object", "--export", export,
                    "--detector", "clustering (external)", "--store", root)
    assert done.returncode == 0, done.stderr
    return done.stdout.split()[-1], export


def external_in_process(tmp, store: ArtifactStore, scans: str, name: str) -> tuple[str, object]:
    """The same as `external` through the functions the commands call (saves three process starts)."""
    export, labels = tmp / f"export-{name}", tmp / f"labels-{name}"
    export_scans(store, scans, export)
    detect_folder(store, "clustering", export / "velodyne", labels, export / "calib.txt")
    return import_detections(store, labels, export, "clustering (external)").version, export


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A simulated tiny drive of 16 frames, Identity forecasts of it, and both detection paths."""
    tmp = tmp_path_factory.mktemp("exchange")
    store = ArtifactStore(str(tmp / "store"))
    run_simulate(preset_params("tiny").model_copy(update={"drives": 1, "frames_per_drive": FRAMES}), str(tmp / "raw"),
                 n_workers=1, processes=False)
    dataset = run_ingest(store, IngestParams(source="kitti-raw", path=str(tmp / "raw"), preset="tiny-32x512",
                                             processes=False)).version
    forecasts = run_baseline(store, BaselineParams(method="identity", past=PAST, future=FUTURE, stride=STRIDE,
                                                   processes=False, workers=1), dataset).version
    inside = {kind: run_detect(store, DetectParams(processes=False), "clustering", ref).version
              for kind, ref in (("real", dataset), ("forecast", forecasts))}
    outside = {"real": external_in_process(tmp, store, dataset, "real"),
               "forecast": external(tmp, store, forecasts, "forecast")}
    return tmp, store, dataset, forecasts, inside, outside


def test_external_detections_on_exported_forecasts_give_the_pipelines_aade(world):
    _, store, dataset, forecasts, inside, outside = world
    manifest = read_manifest(outside["forecast"][1] / "manifest.json")
    assert (manifest.artifact, manifest.stage, manifest.dataset, manifest.method) == (forecasts, "forecast", dataset,
                                                                                       "Identity")
    assert len(manifest.scans) == 9 and [s.step for s in manifest.scans[:3]] == [1, 2, 3]  # origins 3, 7, 11
    first = manifest.scans[0]
    scan = np.fromfile(outside["forecast"][1] / "velodyne" / f"{first.name}.bin", np.float32).reshape(-1, 4)
    assert (first.origin_frame, first.frame) == (3, 4) and len(scan) > 1000 and (scan[:, 3] == 0).all()
    real = read_manifest(outside["real"][1] / "manifest.json")
    assert (real.stage, real.artifact, len(real.scans), real.scans[5].frame, real.scans[5].step) == (
        "dataset", dataset, FRAMES, 5, 0)
    points = load_dataset(store, dataset).sequences[0].read_table("points.parquet", filters=[("frame", "==", 5)])
    np.testing.assert_array_equal(np.fromfile(outside["real"][1] / "velodyne" / "000005.bin", np.float32).reshape(-1, 4),
                                  np.stack([points.column(c).to_numpy() for c in ("x", "y", "z", "intensity")], 1))
    imported = store.get(outside["forecast"][0])
    meta = imported.read_meta(DetectionsMeta)
    assert (meta.scans, meta.forecasts, meta.dataset, meta.detector) == ("forecast", forecasts, dataset,
                                                                         "clustering (external)")
    assert imported.inputs == [forecasts]
    ours = store.get(inside["forecast"]).read_table(DETECTIONS_FILE)
    theirs = imported.read_table(DETECTIONS_FILE)
    assert theirs.num_rows == ours.num_rows == meta.rows > 20
    for column in ("sequence", "frame", "origin_frame", "step", "category"):
        assert theirs.column(column).to_pylist() == ours.column(column).to_pylist()
    # the label files keep 2 decimals (camera frame): centres, sizes and headings agree to 1 cm / 0.01 rad
    boxes = [np.stack([t.column(c).to_numpy() for c in BOX_COLUMNS], 1) for t in (ours, theirs)]
    np.testing.assert_allclose(boxes[1], boxes[0], atol=0.011)
    pipeline = spf2_aade(store, dataset, inside["real"], inside["forecast"])
    exchanged = spf2_aade(store, dataset, outside["real"][0], outside["forecast"][0])
    print(f"AADE in-pipeline {pipeline.aade:.4f}, exchanged {exchanged.aade:.4f}; "
          f"AFDE {pipeline.afde:.4f}, {exchanged.afde:.4f}; max recall {pipeline.max_recall:.3f}")
    assert pipeline.num_gt == exchanged.num_gt > 10
    assert exchanged.max_recall == pipeline.max_recall > 0.3
    assert exchanged.aade == pytest.approx(pipeline.aade, abs=0.01)
    assert exchanged.afde == pytest.approx(pipeline.afde, abs=0.01)


def test_exported_detections_are_the_label_files_of_the_external_run(world):
    tmp, store, _, _, inside, _ = world
    out = tmp / "exported-detections"
    done = run_spf2("export", "detections", inside["forecast"], "--format", "kitti", "--out", out,
                    "--store", store.root)
    assert done.returncode == 0, done.stderr
    manifest = read_manifest(out / "manifest.json")
    assert manifest.detections == inside["forecast"] and (out / "calib.txt").read_text() == NOMINAL_CALIB
    labels = tmp / "labels-forecast"
    assert sorted(p.name for p in (out / "label_2").iterdir()) == sorted(p.name for p in labels.iterdir())
    for scan in manifest.scans:  # the same boxes the detector wrote on the exported scans, to 2 decimals
        ours, theirs = (sorted_labels(folder / f"{scan.name}.txt") for folder in (out / "label_2", labels))
        assert ours[0] == theirs[0]
        np.testing.assert_allclose(ours[1], theirs[1], atol=0.011)


def test_exported_tracks_read_back_as_kitti_tracking_results(world):
    tmp, store, dataset, _, inside, _ = world
    tracks = run_track(store, TRACK, dataset, inside["real"], inside["forecast"])
    out = tmp / "exported-tracks"
    done = run_spf2("export", "tracks", tracks.version, "--format", "kitti", "--out", out, "--store", store.root)
    assert done.returncode == 0, done.stderr
    table = tracks.read_table(SEQUENCE_TRACKS_FILE)
    name = table.column("sequence")[0].as_py()
    back = read_tracks(out / f"{name}.txt")
    boxes = camera_to_velo(back.camera_boxes, read_calib(out / "calib" / f"{name}.txt"))
    order = np.lexsort((table.column("track_id").to_numpy(), table.column("frame").to_numpy()))
    assert back.frames.tolist() == table.column("frame").to_numpy()[order].tolist() and len(order) > 20
    assert back.track_ids.tolist() == table.column("track_id").to_numpy()[order].tolist()
    expected = np.stack([table.column(c).to_numpy() for c in BOX_COLUMNS], 1)[order]
    np.testing.assert_allclose(boxes, expected, atol=1e-3)


def test_bad_label_files_are_one_line_errors(world):
    tmp, store, _, _, _, outside = world
    export = outside["forecast"][1]
    labels = tmp / "bad-labels"
    shutil.copytree(tmp / "labels-forecast", labels)
    extra = labels / "999999.txt"
    extra.write_text("")
    line = one_line_error(run_spf2("import", "detections", labels, "--export", export, "--store", store.root))
    assert f"{extra}: no scan '999999' in the manifest {export / 'manifest.json'}" in line
    extra.unlink()
    victim = next(p for p in sorted(labels.iterdir()) if p.read_text())
    rows = victim.read_text().splitlines()
    victim.write_text("\n".join([rows[0], " ".join(rows[1].split()[:-1]) if len(rows) > 1 else "Car 0 0"]) + "\n")
    line = one_line_error(run_spf2("import", "detections", labels, "--export", export, "--store", store.root))
    assert f"{victim}:2: expected 16 values (type truncated" in line
    victim.unlink()
    line = one_line_error(run_spf2("import", "detections", labels, "--export", export, "--store", store.root))
    assert f"no label file for 1 of the 9 exported scans, first {victim.name}" in line
    line = one_line_error(run_spf2("export", "forecasts", outside["forecast"][0], "--out", tmp / "x", "--store",
                                   store.root))
    assert "is neither a forecasts nor a dataset artifact" in line
    line = one_line_error(run_spf2("export", "forecasts", store.get(outside["forecast"][0]).inputs[0], "--out",
                                   export, "--store", store.root))
    assert f"{export}: --out is a folder with files in it" in line
    line = one_line_error(run_spf2("export", "detections", outside["forecast"][0], "--format", "nuscenes",
                                   "--nuscenes-root", tmp, "--out", tmp / "d.json", "--store", store.root))
    assert "are of forecast scans, one set per origin for each frame: choose the forecast step with --step K" in line
