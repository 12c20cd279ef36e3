"""Tracking metrics on hand-built cases: CLEAR-MOT counts, MOTP as mean 3D IoU, sAMOTA / AMOTA / AMOTP."""

from __future__ import annotations

import pytest

from stages.evaluate.tracking_metrics import TrackedBoxes, evaluate_tracking

CAR = [0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0]


def _at(x: float, y: float) -> list[float]:
    return [x, y, *CAR[2:]]


def _gt(frames: int) -> TrackedBoxes:
    """Two cars, 10 m apart, standing still for `frames` frames (ids 7 and 8)."""
    rows = [(f, i, _at(10.0 * k, 0.0)) for f in range(frames) for k, i in enumerate((7, 8))]
    return TrackedBoxes.of([r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows])


def test_perfect_tracks():
    gt = _gt(3)
    report = evaluate_tracking({"s": (gt, gt)})
    mot = report["clear_mot"]
    assert (mot["mota"], mot["motp"], mot["idsw"], mot["fp"], mot["fn"]) == (1.0, 1.0, 0, 0, 0)
    assert report["samota"] == pytest.approx(1.0) and report["amota"] == pytest.approx(1.0)
    assert report["amotp"] == pytest.approx(1.0)


def test_identity_switch_miss_false_positive_and_motp():
    gt = _gt(3)
    # car 7: id 1 in frames 0-1, id 3 in frame 2 (one switch); car 8: shifted 1 m along its length in
    # frame 0 (IoU 3/5), 3.5 m in frame 1 (IoU 1/15 < 0.25: a miss and a false positive), gone in frame 2
    hyp = TrackedBoxes.of(
        [0, 1, 2, 0, 1],
        [1, 1, 3, 2, 2],
        [_at(0, 0), _at(0, 0), _at(0, 0), _at(11.0, 0), _at(13.5, 0)],
    )
    mot = evaluate_tracking({"s": (gt, hyp)})["clear_mot"]
    assert (mot["idsw"], mot["fp"], mot["fn"], mot["num_gt"], mot["num_matches"]) == (1, 1, 2, 6, 4)
    assert mot["mota"] == pytest.approx(1 - (2 + 1 + 1) / 6)
    assert mot["motp"] == pytest.approx((1 + 1 + 1 + 0.6) / 4)


def test_amota_over_score_thresholds_by_hand():
    # one car over 4 frames tracked with falling scores, plus a confident false positive in frame 0
    gt = TrackedBoxes.of(range(4), [1] * 4, [_at(0, 0)] * 4)
    hyp = TrackedBoxes.of([0, 1, 2, 3, 0], [1, 1, 1, 1, 9], [_at(0, 0)] * 4 + [_at(30, 0)],
                        [0.9, 0.8, 0.7, 0.6, 0.95])
    report = evaluate_tracking({"s": (gt, hyp)}, num_recalls=4)
    # recall 1/4 .. 1 at thresholds 0.9 .. 0.6: FN 3, 2, 1, 0 and the FP every time
    # sMOTA_r = 1 - (FN + FP - (1 - r) 4) / (4 r): 0, 1/2, 2/3, 3/4; MOTA_r = 0, 1/4, 1/2, 3/4
    assert [c[1] for c in report["curve"]] == pytest.approx([0.9, 0.8, 0.7, 0.6])
    assert report["samota"] == pytest.approx((0 + 0.5 + 2 / 3 + 0.75) / 4)
    assert report["amota"] == pytest.approx((0 + 0.25 + 0.5 + 0.75) / 4)
    assert report["amotp"] == pytest.approx(1.0)


def test_unreached_recall_levels_add_zero():
    # the tracker finds half of the ground truth: levels above recall 1/2 add nothing
    gt = _gt(2)
    hyp = TrackedBoxes.of([0, 1], [1, 1], [_at(0, 0)] * 2)
    report = evaluate_tracking({"a": (gt, hyp), "b": (gt, hyp)}, num_recalls=4)
    assert len(report["curve"]) == 2
    assert report["clear_mot"]["recall"] == pytest.approx(0.5)
    # r = 1/4: FN 4 of 8 -> sMOTA 1 - (4 - 6) / 2 clipped to 1; r = 1/2: 1 - (4 - 4) / 4 = 1
    assert report["samota"] == pytest.approx(2 / 4)
    assert report["amota"] == pytest.approx(2 * 0.5 / 4)


def test_kitti_tracking_files_through_the_cli(tmp_path):
    import json

    import typer
    from typer.testing import CliRunner

    from flows.commands.evaluate_tracking import register

    (tmp_path / "gt").mkdir()
    (tmp_path / "res").mkdir()
    # camera frame: h w l x y z ry; car 1 at z = 10 m, car 2 at z = 20 m, 3 frames; DontCare skipped
    labels = [f"{f} {i} Car 0 0 0 0 0 10 10 1.5 1.8 4.0 {x} 1.7 {z} 0" for f in range(3)
              for i, x, z in ((1, 0.0, 10.0), (2, 3.0, 20.0))]
    labels.append("0 -1 DontCare -1 -1 -10 0 0 5 5 -1 -1 -1 -1000 -1000 -1000 -10")
    (tmp_path / "gt" / "0000.txt").write_text("\n".join(labels) + "\n")
    # results: car 1 exact (score 0.9); car 2 shifted 1 m along its length (x in camera = l axis at ry 0)
    # -> IoU 3/5, in frames 0 and 1 only (score 0.5); a false positive in frame 2
    results = [f"{f} 5 Car 0 0 0 0 0 10 10 1.5 1.8 4.0 0.0 1.7 10.0 0 0.9" for f in range(3)]
    results += [f"{f} 6 Car 0 0 0 0 0 10 10 1.5 1.8 4.0 4.0 1.7 20.0 0 0.5" for f in range(2)]
    results.append("2 7 Car 0 0 0 0 0 10 10 1.5 1.8 4.0 -20.0 1.7 40.0 0 0.2")
    (tmp_path / "res" / "0000.txt").write_text("\n".join(results) + "\n")
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop() -> None:
        """Keeps typer in multi-command mode."""

    out = tmp_path / "tracking.json"
    args = ["tracking", "--gt", str(tmp_path / "gt"), "--results", str(tmp_path / "res"), "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    car = json.loads(out.read_text())["methods"]["results"]["Car"]
    mot = car["clear_mot"]
    assert (mot["num_gt"], mot["num_matches"], mot["fn"], mot["fp"], mot["idsw"]) == (6, 5, 1, 1, 0)
    assert mot["mota"] == pytest.approx(1 - 2 / 6)
    assert mot["motp"] == pytest.approx((3 * 1.0 + 2 * 0.6) / 5)
    (tmp_path / "res" / "0000.txt").unlink()
    missing = CliRunner().invoke(app, args)
    assert missing.exit_code != 0 and "0000.txt" in str(missing.exception)
