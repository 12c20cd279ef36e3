"""The KITTI tracking protocol (TrackEval): HOTA / DetA / AssA and CLEAR-MOT on hand-built sequences, the
KITTI ignore rules, and `spf2 evaluate tracking --protocol kitti`."""

from __future__ import annotations

import json
import math

import pytest
from spf2_cli import one_line_error, run_spf2

from stages.core.errors import InputError
from stages.evaluate.kitti_tracking import kitti_tracking_metrics


def _row(frame: int, track: int, kind: str, bbox: tuple, x: float, truncated: int = 0,
         score: float | None = None) -> str:
    """A KITTI tracking line of a car-sized box at (x, 1.6, 20) m in the camera frame (score: a result)."""
    line = f"{frame} {track} {kind} {truncated} 0 0.0 {' '.join(map(str, bbox))} 1.5 1.6 3.9 {x} 1.6 20.0 0.0"
    return line if score is None else f"{line} {score}"


CAR, OTHER = (100, 100, 200, 160), (300, 100, 400, 160)


def _write(folder, name, lines):
    folder.mkdir(exist_ok=True)
    (folder / name).write_text("\n".join(lines) + "\n")
    return folder / name


def _score(tmp_path, gt_lines, result_lines):
    gt = _write(tmp_path / "gt", "0000.txt", gt_lines)
    res = _write(tmp_path / "res", "0000.txt", result_lines)
    return kitti_tracking_metrics({"0000": gt}, {"0000": res}, ("Car",))["Car"]


def test_perfect_tracks_score_one(tmp_path):
    gt = [_row(f, i, "Car", box, x) for f in range(3) for i, (box, x) in enumerate(((CAR, -5.0), (OTHER, 5.0)))]
    res = [f"{line} 0.9" for line in gt]
    k = _score(tmp_path, gt, res)
    assert (k["hota"], k["deta"], k["assa"], k["loca"], k["mota"], k["motp"], k["idf1"]) == pytest.approx((1,) * 7)
    assert (k["idsw"], k["fp"], k["fn"], k["num_gt"], k["mt"]) == (0, 0, 0, 6, 2)


def test_one_identity_switch(tmp_path):
    # one car over 4 frames, tracked as id 5 then id 6: every frame detected (DetA 1), each id covers
    # half of the car's frames (AssA = 2 / (4 + 2 - 2) = 1/2), HOTA = sqrt(DetA AssA); MOTA = 1 - 1/4;
    # IDF1 = 2 IDTP / (2 IDTP + IDFP + IDFN) = 4 / 8
    gt = [_row(f, 0, "Car", CAR, -5.0) for f in range(4)]
    res = [_row(f, 5 if f < 2 else 6, "Car", CAR, -5.0, score=0.9) for f in range(4)]
    k = _score(tmp_path, gt, res)
    assert (k["deta"], k["assa"], k["hota"]) == pytest.approx((1.0, 0.5, math.sqrt(0.5)))
    assert (k["mota"], k["idsw"], k["idf1"]) == pytest.approx((0.75, 1, 0.5))


IGNORED_GT = [
    _row(0, 1, "Van", OTHER, 2.0),
    "0 -1 DontCare -1 -1 -10 500 100 700 250 -1 -1 -1 -1000 -1000 -1000 -10",
    _row(0, 2, "Car", (800, 100, 900, 160), 8.0, truncated=1),
]
IGNORED_RESULTS = [
    _row(0, 1, "Car", OTHER, 2.0, score=0.8),  # on the Van
    _row(0, 2, "Car", (520, 110, 600, 200), 14.0, score=0.8),  # inside the DontCare region
    _row(0, 3, "Car", (800, 100, 900, 160), 8.0, score=0.8),  # on the truncated car
    _row(0, 4, "Car", (1000, 100, 1050, 120), 20.0, score=0.8),  # 20 px high, unmatched
]


def _ignore_case(tmp_path):
    """One car over 2 frames tracked perfectly, and in frame 0 four tracker boxes the KITTI rules remove."""
    gt = [_row(f, 0, "Car", CAR, -4.0) for f in range(2)] + IGNORED_GT
    res = [_row(f, 0, "Car", CAR, -4.0, score=0.9) for f in range(2)] + IGNORED_RESULTS
    return _write(tmp_path / "gt", "0000.txt", gt).parent, _write(tmp_path / "res", "0000.txt", res).parent


def test_kitti_ignore_rules_remove_boxes_on_van_dontcare_truncated_and_low(tmp_path):
    gt, res = _ignore_case(tmp_path)
    k = kitti_tracking_metrics({"0000": gt / "0000.txt"}, {"0000": res / "0000.txt"}, ("Car",))["Car"]
    assert (k["fp"], k["fn"], k["num_gt"]) == (0, 0, 2)
    assert (k["hota"], k["mota"]) == pytest.approx((1.0, 1.0))


def test_cli_kitti_protocol_adds_rows_and_keeps_the_default_ones(tmp_path):
    gt, res = _ignore_case(tmp_path)
    plain, kitti = tmp_path / "plain.json", tmp_path / "kitti.json"
    default = run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", plain)
    added = run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", kitti, "--protocol", "kitti")
    assert default.returncode == 0 and added.returncode == 0, (default.stderr, added.stderr)
    # the 3D rows have no ignore rules: the boxes on the Van, in DontCare and the low one are false
    # positives there (the truncated car is a true box of the 3D rows)
    first = default.stdout.splitlines()[0]
    assert first.startswith("Car: sAMOTA") and first.endswith("IDSW 0 FP 3 FN 0")
    assert added.stdout.splitlines() == [first, added.stdout.splitlines()[1], str(kitti)]
    assert added.stdout.splitlines()[1] == (
        "Car (KITTI, 2D): HOTA 1.0000 DetA 1.0000 AssA 1.0000 LocA 1.0000 MOTA 1.0000 MOTP 1.0000 IDSW 0 FP 0 "
        "FN 0 IDF1 1.0000 MT 1 ML 0")
    plain_report, kitti_report = json.loads(plain.read_text()), json.loads(kitti.read_text())
    assert "kitti" not in plain_report and kitti_report.pop("kitti")["methods"]["results"]["Car"]["hota"] == 1.0
    assert kitti_report == plain_report


def test_cli_kitti_protocol_refuses_a_class_the_benchmark_does_not_score(tmp_path):
    gt, res = _ignore_case(tmp_path)
    out = tmp_path / "r.json"
    line = one_line_error(run_spf2("evaluate", "tracking", "--gt", gt, "--results", res, "--out", out,
                                   "--protocol", "kitti", "--category", "Cyclist"))
    assert line == "error: --protocol kitti scores Car and Pedestrian only (got --category Cyclist)"


def test_unknown_type_names_file_and_line(tmp_path):
    gt, res = _ignore_case(tmp_path)
    path = res / "0000.txt"
    path.write_text(path.read_text() + _row(1, 9, "Bus", OTHER, 30.0, score=0.5) + "\n")
    with pytest.raises(InputError, match=rf"^{path}:7: unknown KITTI tracking type Bus \(known: car, van"):
        kitti_tracking_metrics({"0000": gt / "0000.txt"}, {"0000": path}, ("Car",))
