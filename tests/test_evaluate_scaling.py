"""The scaling report (CD, EMD, SPF2 AADE / AFDE per size over seeds) and the promotion rule, on hand-made scores."""

from __future__ import annotations

import uuid

import pytest
from scan_world import make_dataset, make_sequence

from schemas.reports import MethodTrajectoryScores, SettingRecord, TrajectoryReport
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.reports import SETTINGS_FILE, settings_json, write_trajectory_report
from stages.core.store import ArtifactStore
from stages.evaluate.promotion import PipelineScores, PromotionRule, single_method_cd, trajectory_scores
from stages.evaluate.scaling_report import (
    ScalingReportParams,
    average_scores,
    run_evaluate_scaling,
    spf2_method,
)
from stages.geometry.rangemap import get_preset


class _Eval(StageParams):
    name: str


def fake_evaluation(store: ArtifactStore, name: str, records: list[SettingRecord]) -> str:
    """A scan-evaluation-shaped artifact holding only its settings, as the scan evaluation writes them."""
    return store.run_stage("evaluate-scans", "1", _Eval(name=name), [],
                           lambda w: w.write_bytes(SETTINGS_FILE, settings_json(records))).version


def fake_trajectories(store: ArtifactStore, name: str, methods: dict[str, tuple[float | None, float | None]],
                      recall: float = 0.5) -> str:
    """A trajectory-evaluation-shaped artifact: {method: (AADE, AFDE)} at common recall ``recall`` (of 10
    ground-truth trajectories)."""
    report = TrajectoryReport(common_recall=recall, methods={
        m: MethodTrajectoryScores(aade=a, afde=f, max_recall=recall, num_gt=10, num_true_positives=round(10 * recall),
                                  curve=[]) for m, (a, f) in methods.items()})
    return store.run_stage("evaluate-trajectories", "1", _Eval(name=name), [],
                           lambda w: write_trajectory_report(w, report)).version


def record(setting: str, method: str, cd: float | None, emd: float | None, frames: int = 10) -> SettingRecord:
    return SettingRecord(setting=setting, horizon=0.5, method=method, forecast=f"{method}-forecast", cd=cd,
                         cd_sum=None if cd is None else 2 * cd, emd=emd, frames=frames, empty=0)


def scores(cd: float, aade: float | None) -> PipelineScores:
    return PipelineScores(cd=cd, aade=aade, afde=None if aade is None else 2 * aade)


def test_promotion_rule_needs_aade_lower_and_cd_within_the_tolerance():
    rule = PromotionRule()
    assert (rule.cd_tolerance, rule.aade_margin) == (0.05, 0.0)
    first = rule.decide("new", scores(1.0, None), None, None)
    assert first.promote and "no current pipeline" in first.reason
    same = rule.decide("old", scores(1.0, 1.0), "old", scores(1.0, 1.0))
    assert not same.promote and same.reason == "kept old: the candidate is the current pipeline"
    better = rule.decide("new", scores(1.04, 0.9), "old", scores(1.0, 1.0))
    assert better.promote and "SPF2 AADE 0.900 m against 1.000 m" in better.reason
    worse_cd = rule.decide("new", scores(1.06, 0.5), "old", scores(1.0, 1.0))
    assert not worse_cd.promote and "more than 5% worse" in worse_cd.reason
    same_aade = rule.decide("new", scores(0.5, 1.0), "old", scores(1.0, 1.0))
    assert not same_aade.promote and "is not lower" in same_aade.reason
    unmeasured = rule.decide("new", scores(0.5, None), "old", scores(1.0, None))
    assert not unmeasured.promote and "not measurable" in unmeasured.reason
    assert not PromotionRule(aade_margin=0.2).decide("new", scores(1.0, 0.9), "old", scores(1.0, 1.0)).promote


def test_scaling_report_gives_each_size_mean_and_spread_over_seeds(tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    spec = get_preset("tiny-32x512")
    subsets = [make_dataset(store, spec, [make_sequence(store, spec, f"d{i}", frames=3) for i in range(n)]).version
               for n in (1, 2)]
    identity = fake_evaluation(store, "identity", [record("d-avg", "Identity", 1.0, 1.8)])
    scans = [[fake_evaluation(store, f"s{seed}n{n}", [record("d-0.5s", "SPFNet-RM", 9.0, 9.0),
                                                      record("d-avg", "SPFNet-RM", cd, 1.5)])
              for n, cd in ((1, 0.8 + seed / 10), (2, 0.6 + seed / 10))] for seed in (0, 1)]
    trajectories = [fake_trajectories(store, f"t{seed}", {spf2_method(1): (2.0 + seed, 4.0), spf2_method(2): (1.0 + seed, 2.0),
                                                          "DtF CV": (1.5, 3.0)}) for seed in (0, 1)]
    params = ScalingReportParams(title="study", drives=(1, 2), seeds=(0, 1), labelled_drives=1, references=("DtF CV",),
                                 detector="clustering", budget="1 epoch")
    report = run_evaluate_scaling(store, params, subsets, identity, scans, trajectories)
    rows = report.read_json("scaling.json")["rows"]
    assert [(r["method"], r["drives"]) for r in rows] == [("SPF2", 1), ("SPF2", 2), ("Identity", None), ("DtF CV", None)]
    one, two, ident, cv = rows
    assert two["hours"] == pytest.approx(2 * 3 * 0.1 / 3600) and one["hours"] == pytest.approx(3 * 0.1 / 3600)
    assert two["per_seed"]["1"] == {"cd": pytest.approx(0.7), "emd": 1.5, "aade": 2.0, "afde": 2.0}
    assert two["stats"]["cd"]["mean"] == pytest.approx(0.65) and two["stats"]["cd"]["std"] == pytest.approx(0.0707, abs=1e-4)
    assert two["stats"]["aade"] == {"mean": 1.5, "std": pytest.approx(0.7071, abs=1e-4), "n": 2}
    assert ident["stats"]["cd"]["mean"] == 1.0 and ident["stats"]["aade"]["mean"] is None
    assert cv["stats"]["aade"]["mean"] == 1.5 and cv["stats"]["cd"]["mean"] is None
    page = report.read_bytes("README.md").decode()
    assert "| SPF2 (SPFNet) | 2 | 0.000167 | 0.6500 ± 0.0707 | 1.5000 ± 0.0000 | 1.500 ± 0.707 | 2.000 ± 0.000 |" in page
    assert "| DtF CV (reference) | - | - | - | - | 1.500 ± 0.000 | 3.000 ± 0.000 |" in page
    assert "| SPF2 (SPFNet) | 1 | 1 | 0.9000 | 1.5000 | 3.000 | 4.000 |" in page  # seed 1, one drive
    assert "![CD, EMD, SPF2 AADE and AFDE over training drives](scaling.png)" in page
    assert ("**Closing note.** SPF2 AADE went from 2.500 with 1 training drives to 1.500 with 2 (-1.000 m): no "
            "difference at this spread") in page
    assert "Budget: 1 epoch." in page
    assert report.read_bytes("scaling.png")[:4] == b"\x89PNG"
    assert average_scores(store.get(scans[0][0])) == {"SPFNet-RM": {"cd": 0.8, "emd": 1.5, "frames": 10}}
    with pytest.raises(InputError, match="trajectories: 1 evaluations for 2 seeds"):
        run_evaluate_scaling(store, params, subsets, identity, scans, trajectories[:1])
    with pytest.raises(InputError, match=r"has no methods \['DtF LSTM'\]"):
        run_evaluate_scaling(store, params.model_copy(update={"references": ("DtF CV", "DtF LSTM")}), subsets, identity,
                             scans, trajectories)


def test_promotion_readers_take_one_method_and_name_a_missing_one():
    store = ArtifactStore(f"memory://scaling-{uuid.uuid4().hex}")
    two = fake_evaluation(store, "two", [record("d-avg", "SPFNet-RM", 0.8, 1.5), record("d-avg", "Identity", 1.0, 1.8)])
    with pytest.raises(InputError, match="expected one method"):
        single_method_cd(store.get(two))
    only = fake_evaluation(store, "only", [record("d-avg", "SPFNet-RM", 0.75, 1.4)])
    assert single_method_cd(store.get(only)) == 0.75
    joint = store.get(fake_trajectories(store, "joint", {"candidate": (1.0, 2.0)}))
    assert trajectory_scores(joint, "candidate") == (1.0, 2.0)
    with pytest.raises(InputError, match="has no method 'current'"):
        trajectory_scores(joint, "current")


def test_promotion_readers_name_an_evaluation_of_the_wrong_kind():
    store = ArtifactStore(f"memory://scaling-{uuid.uuid4().hex}")
    scans = store.get(fake_evaluation(store, "scans", [record("d-avg", "SPFNet-RM", 0.75, 1.4)]))
    joint = store.get(fake_trajectories(store, "joint", {"candidate": (1.0, 2.0)}))
    with pytest.raises(InputError) as wrong:
        single_method_cd(joint)
    assert str(wrong.value) == f"artifact evaluate-trajectories/{joint.version} is not a scan evaluation (no settings.json)"
    with pytest.raises(InputError) as wrong:
        trajectory_scores(scans, "candidate")
    assert str(wrong.value) == (f"artifact evaluate-scans/{scans.version} is not a trajectory evaluation "
                                "(no trajectory_metrics.json)")
