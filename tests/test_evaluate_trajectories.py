"""End-to-end trajectory evaluation: hand-computed cases to 1e-9, gating, errors, properties, CLI, stage."""

import functools
import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from typer.testing import CliRunner

from flows.commands.evaluate_trajectories import register
from schemas.trajectories import GROUND_TRUTH_FILE, PREDICTIONS_FILE, trajectories_table
from stages.core.errors import InputError
from stages.core.reports import TRAJECTORY_REPORT_FILE, trajectory_report
from stages.core.store import ArtifactStore
from stages.evaluate.trajectory_metrics import evaluate_trajectories, match_sample
from stages.evaluate.trajectory_report import (
    TrajectoryEvalParams,
    run_evaluate_trajectories,
    shared_ground_truth,
)

N = 2


def gt_table(rows):
    """rows: (sample, track, step, x, y)."""
    s, t, k, x, y = zip(*rows)
    return trajectories_table(N, s, np.array(t), np.array(k), np.c_[x, y])


def pred_table(rows, num_steps=N):
    """rows: (sample, track, mode, [(x, y) per step])."""
    out = [(s, t, m, step + 1, *xy) for s, t, m, traj in rows for step, xy in enumerate(traj)]
    s, t, m, k, x, y = zip(*out)
    return trajectories_table(num_steps, s, np.array(t), np.array(k), np.c_[x, y], modes=np.array(m))


GT = gt_table(
    [
        ("s1", 1, 1, 0.0, 0.0),
        ("s1", 1, 2, 1.0, 0.0),
        ("s1", 2, 1, 10.0, 0.0),
        ("s1", 2, 2, 11.0, 0.0),
        ("s2", 3, 1, 0.0, 5.0),  # leaves the scene: step 2 missing
        ("s2", 4, 1, 20.0, 20.0),
        ("s2", 4, 2, 21.0, 20.0),
    ]
)
# method A, deterministic: ADE 1.0 / FDE 1.0, ADE 1.5 / FDE 2.5, ADE 0.2 / FDE 0.2 (GT 3 at step 1 only)
PRED_A = pred_table(
    [
        ("s1", 7, 0, [(0.0, 1.0), (1.0, 1.0)]),
        ("s1", 8, 0, [(10.0, 0.5), (11.0, 2.5)]),
        ("s2", 9, 0, [(0.0, 5.2), (100.0, 100.0)]),
    ]
)
# method B, two modes: mode 0 ADE 2.25 FDE 1.5; mode 1 ADE 1.25 FDE 2.0 -> minADE 1.25, minFDE 1.5;
# plus a far-off false positive in s2
PRED_B = pred_table(
    [
        ("s1", 1, 0, [(0.0, 3.0), (1.0, 1.5)]),
        ("s1", 1, 1, [(0.0, 0.5), (1.0, -2.0)]),
        ("s2", 5, 0, [(500.0, 500.0), (501.0, 500.0)]),
        ("s2", 5, 1, [(500.0, 500.0), (501.0, 500.0)]),
    ]
)


def test_hand_computed_two_methods_four_recall_levels():
    report = evaluate_trajectories(GT, {"A": PRED_A, "B": PRED_B}, num_recalls=4, max_ade=4.0)
    a, b = report.methods["A"], report.methods["B"]
    assert report.common_recall == pytest.approx(0.25, abs=1e-12)
    assert a.num_gt == b.num_gt == 4
    assert a.num_true_positives == 3 and b.num_true_positives == 1
    assert a.max_recall == pytest.approx(0.75, abs=1e-12)
    assert b.max_recall == pytest.approx(0.25, abs=1e-12)
    expected_a = [[0.25, 0.2, 0.2], [0.5, 0.6, 0.6], [0.75, 0.9, 3.7 / 3]]
    np.testing.assert_allclose(a.curve, expected_a, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.curve, [[0.25, 1.25, 1.5]], rtol=0, atol=1e-9)
    # integrated only up to the common recall 0.25: the first level
    assert a.aade == pytest.approx(0.2, abs=1e-9) and a.afde == pytest.approx(0.2, abs=1e-9)
    assert b.aade == pytest.approx(1.25, abs=1e-9) and b.afde == pytest.approx(1.5, abs=1e-9)
    assert list(report.methods) == ["A", "B"] and a.matched_share is None  # attribution is the stage's


def test_forty_recall_levels_and_single_method():
    report = evaluate_trajectories(GT, {"A": PRED_A}, num_recalls=40)
    a = report.methods["A"]
    # k = ceil(l * 4 / 40): levels 1-10 use 1 pair, 11-20 two, 21-30 three; 31-40 unreachable
    curve = np.array(a.curve)
    assert curve.shape == (30, 3)
    np.testing.assert_allclose(curve[:, 0], np.arange(1, 31) / 40, atol=1e-12)
    np.testing.assert_allclose(curve[:, 1], np.repeat([0.2, 0.6, 0.9], 10), atol=1e-9)
    assert report.common_recall == pytest.approx(0.75)
    assert a.aade == pytest.approx((0.2 + 0.6 + 0.9) / 3, abs=1e-9)
    assert a.afde == pytest.approx((0.2 + 0.6 + 3.7 / 3) / 3, abs=1e-9)


def test_gating_happens_before_the_assignment():
    ade = np.array([[1.0, 3.0], [5.0, 10.0]])
    rows, cols = match_sample(ade, max_ade=4.0)
    # ungated Hungarian would pick (0, 1) + (1, 0) (cost 8) and keep only the ADE-3 pair
    assert list(zip(rows, cols)) == [(0, 0)]


def test_max_ade_threshold_drops_pairs():
    report = evaluate_trajectories(GT, {"A": PRED_A}, num_recalls=4, max_ade=1.2)
    assert report.methods["A"].num_true_positives == 2  # the ADE-1.5 pair is rejected


def test_prediction_missing_a_step_is_refused():
    bad = pred_table([("s1", 7, 0, [(0.0, 1.0), (1.0, 1.0)]), ("s1", 8, 0, [(10.0, 0.5)])])
    with pytest.raises(InputError, match=r"track 8 mode 0 misses steps \[2\]"):
        evaluate_trajectories(GT, {"A": bad}, sources={"A": "a.parquet"})
    with pytest.raises(InputError, match="a.parquet"):
        evaluate_trajectories(GT, {"A": bad}, sources={"A": "a.parquet"})


def test_duplicates_and_bad_steps_are_refused():
    dup = gt_table([("s1", 1, 1, 0.0, 0.0), ("s1", 1, 1, 1.0, 0.0)])
    with pytest.raises(InputError, match="appears twice"):
        evaluate_trajectories(dup, {"A": PRED_A})
    out_of_range = pred_table([("s1", 7, 0, [(0.0, 1.0), (1.0, 1.0), (2.0, 1.0)])], num_steps=3)
    with pytest.raises(InputError, match="num_steps=3"):
        evaluate_trajectories(GT, {"A": out_of_range})


def test_no_common_level_gives_null_aade():
    none = pred_table([("s1", 1, 0, [(90.0, 0.0), (91.0, 0.0)])])
    report = evaluate_trajectories(GT, {"A": PRED_A, "none": none}, num_recalls=4)
    assert report.common_recall == 0.0
    assert report.methods["A"].aade is None and report.methods["none"].curve == []


trajectory = st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=3, max_size=3)


@settings(max_examples=25, deadline=None)
@given(
    objects=st.lists(
        st.tuples(st.sampled_from(["a", "b", "c"]), trajectory, st.integers(1, 3)), min_size=1, max_size=6
    ),
    far=st.tuples(st.floats(200, 1e4), st.floats(200, 1e4)),
)
def test_properties_perfect_prediction_and_far_false_positive(objects, far):
    gt_rows, pred_rows = [], []
    for k, (sample, traj, length) in enumerate(objects):
        gt_rows += [(sample, k, step + 1, *traj[step]) for step in range(length)]  # GT may stop early
        pred_rows.append((sample, 100 + k, 0, traj))
    gt = trajectories_table(
        3, *zip(*[(r[0], r[1], r[2]) for r in gt_rows]), np.array([r[3:] for r in gt_rows])
    )
    perfect = _pred3(pred_rows)
    report = evaluate_trajectories(gt, {"perfect": perfect}, num_recalls=40)
    m = report.methods["perfect"]
    assert m.max_recall == 1.0 and m.aade == 0.0 and m.afde == 0.0
    # a far-off false positive in every sample changes nothing
    extra = pred_rows + [(s, 999, 0, [far, far, far]) for s in {o[0] for o in objects}]
    again = evaluate_trajectories(gt, {"perfect": _pred3(extra)}, num_recalls=40)
    assert again == report


def _pred3(rows):
    out = [(s, t, m, step + 1, *xy) for s, t, m, traj in rows for step, xy in enumerate(traj)]
    s, t, m, k, x, y = zip(*out)
    return trajectories_table(3, s, np.array(t), np.array(k), np.c_[x, y], modes=np.array(m))


def test_cli_writes_json_and_plot(tmp_path):
    pq.write_table(GT, tmp_path / "gt.parquet")
    pq.write_table(PRED_A, tmp_path / "a.parquet")
    pq.write_table(PRED_B, tmp_path / "b.parquet")
    evaluate_app = typer.Typer()
    register(evaluate_app)

    @evaluate_app.command("noop")
    def noop() -> None:  # a second command keeps typer in multi-command mode
        """Nothing."""

    out = tmp_path / "report.json"
    result = CliRunner().invoke(
        evaluate_app,
        [
            "trajectories",
            "--gt",
            str(tmp_path / "gt.parquet"),
            "--pred",
            f"A={tmp_path / 'a.parquet'}",
            "--pred",
            f"B={tmp_path / 'b.parquet'}",
            "--num-recalls",
            "4",
            "--max-ade",
            "4.0",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert result.output.strip().splitlines()[-1] == str(out)
    report = json.loads(out.read_text())
    assert report["methods"]["B"]["aade"] == pytest.approx(1.25, abs=1e-9)
    # the file's keys in field order; files outside the store are never attributed (no matched_share)
    assert list(report) == ["common_recall", "methods"] and list(report["methods"]) == ["A", "B"]
    assert list(report["methods"]["A"]) == ["aade", "afde", "max_recall", "num_gt", "num_true_positives", "curve"]
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = CliRunner().invoke(
        evaluate_app,
        ["trajectories", "--gt", str(tmp_path / "gt.parquet"), "--pred", "nofile", "--out", str(out)],
    )
    assert bad.exit_code == 2
    assert "expected NAME=FILE, got 'nofile'" in bad.output


class _Fixture(BaseModel):
    name: str


def fixture_artifact(store, name, files):
    """An artifact of stage `fixture` holding the given tables ({file name: table})."""

    def build(w):
        for fname, table in files.items():
            w.write_table(fname, table)

    return store.run_stage("fixture", "1", _Fixture(name=name), [], build)


def test_stage_entry_reads_artifacts(tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    make = functools.partial(fixture_artifact, store)
    gt_art = make("gt", {GROUND_TRUTH_FILE: GT, PREDICTIONS_FILE: PRED_A})
    b_art = make("b", {PREDICTIONS_FILE: PRED_B})
    params = TrajectoryEvalParams(num_recalls=4)
    art = run_evaluate_trajectories(store, params, gt_art.version, {"A": gt_art.version, "B": b_art.version})
    report = trajectory_report(art)
    assert report.methods["A"].aade == pytest.approx(0.2, abs=1e-9)
    # the artifacts hold no tracks: nothing to attribute, written as null
    assert [m.matched_share for m in report.methods.values()] == [None, None]
    assert b'"matched_share": null' in art.read_bytes(TRAJECTORY_REPORT_FILE)
    assert art.read_bytes("ade_over_recall.png")[:4] == b"\x89PNG"
    again = run_evaluate_trajectories(
        store, params, gt_art.version, {"A": gt_art.version, "B": b_art.version}
    )
    assert again.version == art.version
    with pytest.raises(InputError, match="gt_trajectories.parquet"):
        run_evaluate_trajectories(store, params, b_art.version, {"A": gt_art.version})


def test_the_ground_truth_is_the_first_methods_and_must_be_shared(tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    make = functools.partial(fixture_artifact, store)
    a = make("a", {GROUND_TRUTH_FILE: GT, PREDICTIONS_FILE: PRED_A})
    b = make("b", {GROUND_TRUTH_FILE: GT, PREDICTIONS_FILE: PRED_B})
    # the same rows written with other schema metadata: other bytes, the same ground truth
    noted = GT.replace_schema_metadata({**GT.schema.metadata, b"note": b"copied"})
    c = make("c", {GROUND_TRUTH_FILE: noted, PREDICTIONS_FILE: PRED_B})
    assert c.manifest.files[0].sha256 != a.manifest.files[0].sha256
    assert shared_ground_truth(store, {"A": a.version, "B": b.version, "C": c.version}) == a.version
    assert shared_ground_truth(store, {"C": c.version, "A": a.version}) == c.version
    moved = gt_table([("s1", 1, 1, 0.0, 0.0), ("s1", 1, 2, 1.0, 0.5)])
    d = make("d", {GROUND_TRUTH_FILE: moved, PREDICTIONS_FILE: PRED_A})
    with pytest.raises(InputError, match=rf"method 'D' \(fixture/{d.version}\) has another ground truth"
                                         rf" than 'A' \(fixture/{a.version}\)"):
        shared_ground_truth(store, {"A": a.version, "B": b.version, "D": d.version})
    bare = make("bare", {PREDICTIONS_FILE: PRED_A})
    with pytest.raises(InputError, match=rf"method 'E': artifact fixture/{bare.version} has no gt_trajectories"):
        shared_ground_truth(store, {"A": a.version, "E": bare.version})
    with pytest.raises(InputError, match="no prediction artifacts"):
        shared_ground_truth(store, {})


def test_cli_options_left_out_take_the_stage_defaults(tmp_path):
    """No --num-recalls / --max-ade: the TrajectoryEvalParams defaults (L = 40 levels), stated once, in the stage."""
    perfect = gt_table([("s1", 1, 1, 0.0, 0.0), ("s1", 1, 2, 1.0, 0.0), ("s1", 2, 1, 5.0, 5.0), ("s1", 2, 2, 6.0, 5.0)])
    pq.write_table(perfect, tmp_path / "gt.parquet")
    pq.write_table(pred_table([("s1", 1, 0, [(0.0, 0.0), (1.0, 0.0)]), ("s1", 2, 0, [(5.0, 5.0), (6.0, 5.0)])]),
                   tmp_path / "p.parquet")
    evaluate_app = typer.Typer()
    register(evaluate_app)

    @evaluate_app.command("noop")
    def noop() -> None:  # a second command keeps typer in multi-command mode
        """Nothing."""

    out = tmp_path / "report.json"
    args = ["trajectories", "--gt", str(tmp_path / "gt.parquet"), "--pred", f"P={tmp_path / 'p.parquet'}",
            "--out", str(out)]
    result = CliRunner().invoke(evaluate_app, args)
    assert result.exit_code == 0, result.output
    curve = json.loads(out.read_text())["methods"]["P"]["curve"]
    assert len(curve) == TrajectoryEvalParams().num_recalls == 40
    assert curve[0][0] == pytest.approx(1 / 40) and curve[-1][0] == pytest.approx(1.0)
    assert CliRunner().invoke(evaluate_app, [*args, "--num-recalls", "8"]).exit_code == 0
    assert len(json.loads(out.read_text())["methods"]["P"]["curve"]) == 8
    assert "the stage's" in CliRunner().invoke(evaluate_app, ["trajectories", "--help"]).output
