"""The KITTI object protocol on a hand-built case whose AP R11 / R40 per difficulty is worked out below,
and `spf2 evaluate detections` (the printed layout, bad input)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from spf2_cli import one_line_error, run_spf2

from flows.commands.evaluate_detections import evaluate_kitti_objects
from stages.evaluate.kitti_detection import sample_thresholds

SIZE = "1.50 1.60 3.90"  # h w l (m)


def _line(kind: str, truncated: float, occluded: int, bbox: tuple, x: float, z: float, alpha: float = 0.0,
          score: float | None = None) -> str:
    """A KITTI object label line of a car-sized box with bottom centre (x, 1.6, z) in the camera frame."""
    line = f"{kind} {truncated} {occluded} {alpha} {' '.join(map(str, bbox))} {SIZE} {x} 1.6 {z} 0.0"
    return line if score is None else f"{line} {score}"


# images: true boxes, then detections (d1 .. d8 and the four cars of image 3)
A, V = ((100, 100, 200, 160), -5, 20), ((300, 100, 400, 160), 3, 20)  # a car (60 px) and a Van beside it
B, C = ((100, 100, 150, 130), -5, 30), ((300, 100, 400, 150), 5, 30)  # B: truncated 0.4, occluded 2 -> Hard only
E, F = ((100, 100, 200, 145), -5, 25), ((300, 100, 360, 135), 5, 25)  # F: occluded 1, 35 px -> not Easy
G = [((100 + 150 * k, 100, 200 + 150 * k, 150), -12 + 6 * k, 20) for k in range(4)]
DONTCARE = "DontCare -1 -1 -10 500 100 600 200 -1 -1 -1 -1000 -1000 -1000 -10"
LABELS = {
    "000000": [_line("Car", 0, 0, *A), _line("Van", 0, 0, *V), DONTCARE],
    "000001": [_line("Car", 0.4, 2, *B), _line("Car", 0, 0, *C)],
    "000002": [_line("Car", 0, 0, *E), _line("Car", 0, 1, *F)],
    "000003": [_line("Car", 0, 0, *g) for g in G],
}
RESULTS = {
    "000000": [_line("Car", -1, -1, *A, score=0.9),  # d1: true positive
               _line("Car", -1, -1, *V, score=0.8),  # d2 on the Van: ignored
               _line("Car", -1, -1, (510, 110, 590, 190), 10, 40, score=0.7)],  # d3 in DontCare (bbox only)
    "000001": [_line("Car", -1, -1, *B, score=0.6),  # d4, a tie of three at 0.6
               _line("Car", -1, -1, *C, alpha=math.pi / 2, score=0.6),  # d5: orientation similarity 1/2
               _line("Car", -1, -1, (600, 100, 700, 145), 15, 30, score=0.6),  # d6: false positive
               _line("Car", -1, -1, (800, 100, 830, 120), -15, 30, score=0.95)],  # d7: 20 px, ignored
    "000002": [_line("Car", -1, -1, *F, score=0.5)],  # d8; E is missed
    "000003": [_line("Car", -1, -1, *g, score=0.8) for g in G],  # a tie of four at 0.8
}


def _write(folder, files):
    folder.mkdir()
    for name, lines in files.items():
        (folder / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return folder


@pytest.fixture
def folders(tmp_path):
    return _write(tmp_path / "gt", LABELS), _write(tmp_path / "results", RESULTS)


def _r40(values):
    """AP R40 (percent) of precisions at the sample positions 0, 1, .. (the rest 0), made monotone."""
    prec = np.zeros(41)
    prec[: len(values)] = values
    return 100 * np.maximum.accumulate(prec[::-1])[::-1][1:].sum() / 40


# Scored (valid) cars: Easy A C E G1-4 (7), Moderate + F (8), Hard + B (9). Few true boxes: every true
# positive's score is a threshold. Easy: .9 .8 .8 .8 .8 .6 with precision 1 (d2 on the Van and the 20 px d7
# ignored) and at .6 6/7 (d6; d3 in DontCare is no FP in bbox, and d4 on the ignored B is ignored), BEV/3D
# 6/8 (d3 counts). Moderate adds .5 (F by d8): at .6 6/7, at .5 7/8. Hard: .6 twice (B by d4 and C), .5.
# AOS: d5's similarity is 1/2, the others 1.
EXPECTED_R40 = {
    "bbox": [_r40([1] * 5 + [6 / 7]), _r40([1] * 5 + [6 / 7, 7 / 8]), _r40([1] * 5 + [7 / 8, 7 / 8, 8 / 9])],
    "bev": [_r40([1] * 5 + [6 / 8]), _r40([1] * 5 + [6 / 8, 7 / 9]), _r40([1] * 5 + [7 / 9, 7 / 9, 8 / 10])],
    "aos": [_r40([1] * 5 + [5.5 / 7]), _r40([1] * 5 + [5.5 / 7, 6.5 / 8]),
            _r40([1] * 5 + [6.5 / 8, 6.5 / 8, 7.5 / 9])],
}


def test_hand_built_case_r40_and_r11(folders):
    report = evaluate_kitti_objects(*folders, None, None)
    assert report["metrics"] == ["bbox", "bev", "3d"] and report["aos"] is True
    strict, loose = report["classes"]["Car"]
    assert strict["overlaps"] == {"bbox": 0.7, "bev": 0.7, "3d": 0.7}
    assert loose["overlaps"] == {"bbox": 0.7, "bev": 0.5, "3d": 0.5}
    assert strict["num_gt"] == [7, 8, 9]
    # the worked numbers: 12.14 14.38 16.67 (bbox), 11.88 13.89 16.00 (BEV, 3D), 11.96 14.06 16.25 (AOS)
    assert EXPECTED_R40["bbox"] == pytest.approx([100 * (4 + 6 / 7) / 40, 14.375, 100 * (4 + 8 / 3) / 40])
    for row in (strict, loose):
        for metric, expected in (*EXPECTED_R40.items(), ("3d", EXPECTED_R40["bev"])):
            assert row["R40"][metric] == pytest.approx(expected, abs=0.01)
            # R11 reads positions 0, 4, 8, ..: 1, 1, then past the last threshold
            assert row["R11"][metric] == pytest.approx([100 * 2 / 11] * 3, abs=0.01)


def test_thresholds_sample_41_recall_positions():
    # 80 true positives of 80 true boxes: the first score, then the scores at recall 2/80, 4/80, .. 80/80
    scores = np.linspace(1.0, 0.21, 80)
    assert sample_thresholds(scores[::-1], 80).tolist() == [scores[0], *scores[1::2]]
    # few true boxes: every true positive's score
    assert sample_thresholds(np.array([0.5, 0.9, 0.9]), 4).tolist() == [0.9, 0.9, 0.5]


def test_cli_prints_openpcdet_layout_and_writes_json(folders, tmp_path):
    out = tmp_path / "report" / "kitti.json"
    result = run_spf2("evaluate", "detections", "--gt", folders[0], "--results", folders[1], "--out", out)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    start = lines.index("Car AP@0.70, 0.70, 0.70:")
    assert lines[start + 1: start + 6] == [
        "bbox AP:18.1818, 18.1818, 18.1818",
        "bev  AP:18.1818, 18.1818, 18.1818",
        "3d   AP:18.1818, 18.1818, 18.1818",
        "aos  AP:18.18, 18.18, 18.18",
        "Car AP_R40@0.70, 0.70, 0.70:",
    ]
    assert lines[start + 6: start + 10] == [
        "bbox AP:12.1429, 14.3750, 16.6667",
        "bev  AP:11.8750, 13.8889, 16.0000",
        "3d   AP:11.8750, 13.8889, 16.0000",
        "aos  AP:11.96, 14.06, 16.25",
    ]
    assert "Car AP_R40@0.70, 0.50, 0.50:" in lines and lines[-1] == str(out)
    assert json.loads(out.read_text())["classes"]["Car"][0]["R40"]["bbox"][1] == pytest.approx(14.375)


def test_cli_results_without_3d_boxes_score_bbox_only(folders):
    path = folders[1] / "000002.txt"
    path.write_text(path.read_text().replace(SIZE, "-1 -1 -1"))
    result = run_spf2("evaluate", "detections", "--gt", folders[0], "--results", folders[1])
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[0] == "not scored (bev, 3d): the results lack 3D boxes"
    assert "bbox AP:12.1429, 14.3750, 16.6667" in result.stdout and "bev  AP" not in result.stdout


def test_cli_malformed_label_line_names_file_and_line(folders):
    path = folders[0] / "000001.txt"
    path.write_text(path.read_text() + "Car 0 0 0 1 2 3\n")
    line = one_line_error(run_spf2("evaluate", "detections", "--gt", folders[0], "--results", folders[1]))
    columns = "type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry"
    assert line == f"error: {path}:3: expected 15 values ({columns}), got 7"


def test_cli_missing_result_file_and_unknown_split_id(folders, tmp_path):
    (folders[1] / "000003.txt").unlink()
    line = one_line_error(run_spf2("evaluate", "detections", "--gt", folders[0], "--results", folders[1]))
    assert line.startswith(f"error: {folders[1] / '000003.txt'}: no result file for image 000003")
    split = tmp_path / "val.txt"
    split.write_text("000000\n000009\n")
    line = one_line_error(run_spf2("evaluate", "detections", "--gt", folders[0], "--results", folders[1],
                                   "--split", split))
    assert line == f"error: {split}:2: no label file {folders[0] / '000009'}.txt"
