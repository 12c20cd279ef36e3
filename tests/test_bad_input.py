"""Bad input to the newer commands (`detect`, `train-detector`, `evaluate tracking`) and to the KITTI text
readers, through the real command line: one ``error:`` line naming the file, line or option, exit 2,
nothing written. Also the bounds on valid but large input (a very dense scan for the clustering detector)
and atomic, uniquely named output files of `spf2 detect --scans`."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from detect_scenes import GROUND_Z, SPEC, SceneParams, ground_points, object_points
from real_data import require
from spf2_cli import one_line_error, run_spf2, start_spf2
from test_ingest_readers_kitti import META, SCANS, TRACKLET_SAMPLE, build_drive
from test_track_kitti import write_calib

from flows.detect_folder import _write_atomically
from schemas.detections import DETECTIONS_FILE
from schemas.tables import boxes_table, frames_table, points_table
from stages.core.datasets import SequenceTables, load_dataset, publish_dataset, publish_sequence
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.detect.clustering import ClusteringConfig, ClusteringDetector, thin_out
from stages.detect.data import require_boxes

NOT_UTF8 = b"\xe9"  # Latin-1 e-acute: not a UTF-8 byte on its own


def _corrupt(path: Path, offset: int = 3) -> None:
    """Put a byte that is not UTF-8 into the text file `path` at `offset` (replacing a link by a copy)."""
    data = path.read_bytes()
    path.unlink()
    path.write_bytes(data[:offset] + NOT_UTF8 + data[offset + 1 :])


# --- spf2 train-detector ---------------------------------------------------------------------------------


def _unlabelled_dataset(store: ArtifactStore, categories: list[str]) -> str:
    """A dataset of one sequence of two ground-only scans with one box per category given."""
    name = "unlabelled"

    def tables() -> SequenceTables:
        xyz = ground_points(np.random.default_rng(0))
        index = np.arange(2)
        boxes = np.tile([10.0, 0.0, -1.0, 4.0, 1.8, 1.5, 0.0], (len(categories), 1))
        return SequenceTables(
            frames=frames_table(SPEC, name, index, index * 0.1, np.tile(np.eye(4), (2, 1, 1)),
                                np.zeros((2, 2, 4)), np.zeros((2, 2, 4), bool), np.zeros(2)),
            points=points_table(name, np.repeat(index, len(xyz)), np.c_[np.r_[xyz, xyz], np.zeros(2 * len(xyz))]),
            boxes=boxes_table(name, np.zeros(len(categories)), np.arange(len(categories)), categories, boxes),
        )

    params = SceneParams(name=name, seed=len(categories), frames=2)
    sequence = publish_sequence(store, "scene", params, name, tables)
    return publish_dataset(store, "scene", params, [sequence]).version


def test_train_detector_refuses_a_dataset_without_boxes_before_training(tmp_path: Path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = _unlabelled_dataset(store, [])
    line = one_line_error(run_spf2("train-detector", "--dataset", dataset, "--preset", "tiny", "--store", store.uri))
    assert line.startswith(f"error: dataset {dataset}: no boxes of the detector's categories (Car, Pedestrian, Cyclist)")
    assert "boxes: none at all" in line
    assert not (tmp_path / "store" / "train-detector").exists()
    # boxes, but none of a class the detector learns, are refused the same way
    with pytest.raises(InputError, match=r"no boxes of the detector's categories .*\(boxes: 1 Van\)"):
        require_boxes(load_dataset(store, _unlabelled_dataset(store, ["Van"])), ("Car", "Pedestrian", "Cyclist"))


# --- spf2 evaluate tracking -------------------------------------------------------------------------------

LABEL = "0 1 Car 0 0 0 100 100 200 200 1.5 1.8 4.2 1.0 1.5 10.0 0"
"""One KITTI tracking label line: frame id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry."""


def _tracking_folders(tmp_path: Path, results: list[str]) -> tuple[Path, Path]:
    """gt/0000.txt with LABEL, res/0000.txt with `results`."""
    gt, res = tmp_path / "gt", tmp_path / "res"
    gt.mkdir()
    res.mkdir()
    (gt / "0000.txt").write_text(LABEL + "\n")
    (res / "0000.txt").write_text("\n".join(results) + "\n")
    return gt, res


@pytest.mark.parametrize(
    ("results", "message"),
    [
        ([f"{LABEL} 0.9", f"{LABEL} 0.8"], ":2: frame 0 has track id 1 twice (also on line 1)"),
        ([LABEL.replace("0 1 Car", "0.5 1 Car") + " 0.9"], ":1: frame must be a non-negative integer, got 0.5"),
        ([LABEL.replace("0 1 Car", "0 1.5 Car") + " 0.9"], ":1: track id must be a non-negative integer, got 1.5"),
        ([LABEL.replace("1.5 1.8 4.2", "0 1.8 4.2") + " 0.9"], ":1: box size h, w, l must be positive"),
        ([LABEL.replace("1.5 1.8 4.2", "1.5 -1.8 4.2") + " 0.9"], ":1: box size h, w, l must be positive"),
        ([LABEL.replace("10.0 0", "1e30 0") + " 0.9"], ":1: box centre [1.0, 1.5, 1e+30]"),
        ([f"{LABEL} 0.9", LABEL.replace("0 1 Car", "1 1 Car")], ":2: 17 values but earlier lines have 18"),
    ],
)
def test_evaluate_tracking_refuses_a_bad_result_line(tmp_path: Path, results: list[str], message: str) -> None:
    gt, res = _tracking_folders(tmp_path, results)
    out = tmp_path / "r.json"
    line = one_line_error(run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", out))
    assert line.startswith(f"error: {res / '0000.txt'}{message}"), line
    assert not out.exists()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--min-iou", "2"], "min_iou (--min-iou): Input should be less than or equal to 1 (got 2.0)"),
        (["--min-iou", "0"], "min_iou (--min-iou): Input should be greater than 0 (got 0.0)"),
        (["--num-recalls", "0"], "num_recalls (--num-recalls): Input should be greater than or equal to 1 (got 0)"),
        (["--category", "car"], "gt: no ground-truth boxes of --category car (the label files have: Car)"),
    ],
)
def test_evaluate_tracking_refuses_a_bad_option(tmp_path: Path, options: list[str], message: str) -> None:
    gt, res = _tracking_folders(tmp_path, [f"{LABEL} 0.9"])
    out = tmp_path / "r.json"
    line = one_line_error(run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", out, *options))
    assert message in line
    assert not out.exists()


def test_evaluate_tracking_checks_out_before_scoring(tmp_path: Path) -> None:
    gt, res = _tracking_folders(tmp_path, [f"{LABEL} 0.9"])
    line = one_line_error(run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", gt))
    assert line == f"error: {gt}: --out is a folder; give the path of the JSON report"


# --- non-UTF-8 KITTI text files ---------------------------------------------------------------------------


def test_non_utf8_tracking_label_and_detection_files_name_file_and_line(tmp_path: Path) -> None:
    gt, res = _tracking_folders(tmp_path, [f"{LABEL} 0.9"])
    (gt / "0000.txt").write_bytes(f"{LABEL}\n".encode() + LABEL.encode().replace(b"Car", b"C" + NOT_UTF8 + b"r"))
    line = one_line_error(run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", tmp_path / "r.json"))
    assert line.startswith(f"error: {gt / '0000.txt'}:2: not UTF-8 text (byte 0xe9 at offset ")
    det, calib = tmp_path / "det", tmp_path / "calib"
    det.mkdir()
    calib.mkdir()
    (det / "0000.txt").write_bytes(b"0,2,100,150,200,220,0.9,1.5,1.6,3.9," + NOT_UTF8 + b"\n")
    write_calib(calib / "0000.txt")
    line = one_line_error(run_spf2("track", "--detections", det, "--calib", calib, "--out", tmp_path / "out"))
    assert line.startswith(f"error: {det / '0000.txt'}:1: not UTF-8 text")


def test_non_utf8_calib_names_file_and_line(tmp_path: Path, scans: Path) -> None:
    calib = write_calib(tmp_path / "calib.txt")
    _corrupt(calib, offset=len(calib.read_text().splitlines()[0]) + 2)  # on line 2
    line = one_line_error(run_spf2("detect", "--model", "clustering", "--scans", scans, "--out", tmp_path / "out",
                                   "--calib", calib, "--store", tmp_path / "store"))
    assert line.startswith(f"error: {calib}:2: not UTF-8 text")
    assert not (tmp_path / "out").exists()


def test_non_utf8_raw_drive_files_name_the_file(tmp_path: Path) -> None:
    """One ingest of three drives, each with one corrupt text file: every reason is in the one line."""
    require(META, TRACKLET_SAMPLE, *SCANS)
    first = build_drive(tmp_path / "raw")
    drives = {name: first.with_name(f"2011_09_26_drive_000{n}_sync")
              for n, name in enumerate(("oxts", "timestamps", "tracklets"), start=2)}
    for drive in drives.values():
        shutil.copytree(first, drive, symlinks=True)
    shutil.rmtree(first)
    corrupt = {"oxts": drives["oxts"] / "oxts" / "data" / "0000000002.txt",
               "timestamps": drives["timestamps"] / "velodyne_points" / "timestamps.txt",
               "tracklets": drives["tracklets"] / "tracklet_labels.xml"}
    for path in corrupt.values():
        _corrupt(path, offset=60)
    result = run_spf2("ingest", "--source", "kitti-raw", "--path", tmp_path / "raw",
                      "--preset", "tiny-32x512", "--store", tmp_path / "store")
    line = one_line_error(result)
    assert "INFO distributed" not in result.stderr  # Dask's own INFO logs (and its shutdown tracebacks) need -v
    assert "every sequence is bad" in line
    assert f"{corrupt['oxts']}:1: not UTF-8 text (byte 0xe9 at offset 60)" in line
    assert f"{corrupt['timestamps']}:3: not UTF-8 text" in line  # 30 characters a line
    assert f"{corrupt['tracklets']}: malformed XML" in line


# --- spf2 detect --scans ----------------------------------------------------------------------------------


def _detect(scans: Path, out: Path, store: Path, *options: str) -> str:
    """The error line of `spf2 detect --model clustering --scans SCANS --out OUT` with `options`."""
    return one_line_error(run_spf2("detect", "--model", "clustering", "--scans", scans, "--out", out,
                                   "--store", store, *options))


def _text_of_numbers() -> str:
    """Points written as text, 24 characters (a whole number of 16-byte records) a line."""
    return "".join(f"{0.1 * i:9.3f} 1.00 2.00 0.5\n" for i in range(100))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (_text_of_numbers().encode(), "a text file, not binary float32 points"),
        (np.array([[1.0, 2.0, np.nan, 0.0], [1.0, 2.0, 3.0, 0.0]], np.float32).tobytes(), "NaN or infinite"),
        (np.array([[1.0, 2.0, 1e30, 0.0], [1.0, 2.0, 3.0, 0.0]], np.float32).tobytes(),
         "1 of 2 points lie beyond the plausible range of 1000 m"),
        (b"\x00" * 20, "not a multiple of the point size 16"),
    ],
)
def test_detect_refuses_a_scan_that_is_not_float32_points(tmp_path: Path, scans: Path, content: bytes,
                                                         message: str) -> None:
    (scans / "000001.bin").write_bytes(content)
    line = _detect(scans, tmp_path / "out", tmp_path / "store")
    assert line.startswith(f"error: {scans / '000001.bin'}: ") and message in line
    assert not (tmp_path / "out").exists()


def test_detect_max_range_is_an_option(tmp_path: Path, scans: Path) -> None:
    line = _detect(scans, tmp_path / "out", tmp_path / "store", "--max-range", "10")
    assert "lie beyond the plausible range of 10 m" in line
    assert "--max-range must be a positive number" in _detect(scans, tmp_path / "out", tmp_path / "store",
                                                               "--max-range", "0")


def test_detect_refuses_bad_options_before_any_work(tmp_path: Path, scans: Path) -> None:
    """A bad scan is in the folder too: each option error comes first, so nothing was read or run."""
    (scans / "000001.bin").write_bytes(b"\x00" * 20)
    store = tmp_path / "store"
    store.mkdir()
    line = one_line_error(run_spf2("detect", "--model", "a*", "--scans", scans, "--out", tmp_path / "out",
                                   "--store", store))
    assert "'a*'" in line
    assert "batch_size (--batch-size): Input should be greater than or equal to 1 (got 0)" in _detect(
        scans, tmp_path / "out", store, "--batch-size", "0")
    a_file = tmp_path / "results.txt"
    a_file.write_text("keep me\n")
    assert _detect(scans, a_file, store) == f"error: {a_file}: --out is an existing file, not a folder"
    assert _detect(scans, a_file / "sub", store) == f"error: {a_file / 'sub'}: --out cannot be created: {a_file} is a file"
    assert a_file.read_text() == "keep me\n"
    line = one_line_error(run_spf2("detect", "--model", "clustering", "--artifact", "abc", "--out", tmp_path / "o",
                                   "--plot", "--store", store))
    assert line == "error: --out, --plot: only used with --scans (--artifact writes a detections artifact)"


def test_detect_refuses_an_out_folder_inside_the_store(tmp_path: Path, scans: Path) -> None:
    store = tmp_path / "store"
    artifact = store / "dataset" / "0123456789abcdef"
    artifact.mkdir(parents=True)
    (artifact / "_MANIFEST.json").write_text("{}")
    for out in (artifact, store, store / "new"):
        line = _detect(scans, out, store)
        assert line == f"error: {out}: --out is inside the artifact store {store}; write the results elsewhere"
    assert sorted(p.name for p in artifact.iterdir()) == ["_MANIFEST.json"]
    assert not (store / "new").exists()


def test_two_identical_detect_runs_at_once_both_write_whole_files(tmp_path: Path, scans: Path) -> None:
    out = tmp_path / "out"
    args = ("detect", "--model", "clustering", "--scans", scans, "--out", out, "--store", tmp_path / "store")
    runs = [start_spf2(*args) for _ in range(2)]
    for run in runs:
        _, stderr = run.communicate(timeout=300)
        assert run.returncode == 0, stderr
    assert pq.read_table(out / DETECTIONS_FILE).num_rows >= 0
    assert sorted(p.name for p in out.iterdir()) == [DETECTIONS_FILE, "scans.json"]


def test_each_write_has_a_temporary_file_of_its_own(tmp_path: Path) -> None:
    used = []

    def write(tmp: Path) -> None:
        assert not tmp.exists() and tmp.parent == tmp_path
        used.append(tmp)
        tmp.write_text("x")

    for _ in range(2):
        _write_atomically(tmp_path / "a.txt", write)
    assert used[0] != used[1] and (tmp_path / "a.txt").read_text() == "x"

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        _write_atomically(tmp_path / "b.txt", fail)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


# --- the clustering detector on a very dense scan ---------------------------------------------------------


def test_a_dense_scan_is_clustered_on_at_most_max_points_voxel_centroids() -> None:
    rng = np.random.default_rng(0)
    # the faces of a car 10 m ahead, densely sampled, on a dense flat ground
    car = object_points(np.array([10.0, 0.0, GROUND_Z + 0.75, 4.2, 1.8, 1.5, 0.0]), rng, density=6000.0)
    radius, angle = np.sqrt(rng.uniform(9.0, 900.0, 40_000)), rng.uniform(-np.pi, np.pi, 40_000)
    ground = np.c_[radius * np.cos(angle), radius * np.sin(angle), np.full(40_000, GROUND_Z)]
    kept, counts = thin_out(car, ClusteringConfig(max_points=1_000))
    assert len(kept) <= 1_000 < len(car) and counts.sum() == len(car)
    assert (kept.min(axis=0) >= car.min(axis=0) - 1e-9).all() and (kept.max(axis=0) <= car.max(axis=0) + 1e-9).all()
    same, ones = thin_out(car, ClusteringConfig())  # below max_points: the points themselves
    assert same is car and (ones == 1).all()
    scan = np.c_[np.r_[ground, car], np.zeros(len(ground) + len(car))]
    full, thinned = (ClusteringDetector(ClusteringConfig(max_points=m)).detect(scan) for m in (100_000, 1_000))
    assert full.categories == thinned.categories == ["Car"]
    np.testing.assert_allclose(thinned.boxes[0, :6], full.boxes[0, :6], atol=0.15)
    assert thinned.scores[0] == pytest.approx(full.scores[0], abs=1e-3)  # the score counts the scan's points
