"""The front page over seeds on hand-made evaluations: mean ± std (ddof 1) and the two-standard-error verdict."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from schemas.reports import (
    CategoryTracking,
    ClearMot,
    DetectionApRow,
    MethodTrajectoryScores,
    SettingRecord,
    TrackingReport,
    TrajectoryReport,
)
from stages.core.config import StageParams
from stages.core.reports import (
    SETTINGS_FILE,
    settings_json,
    write_detection_ap,
    write_tracking_report,
    write_trajectory_report,
)
from stages.core.store import ArtifactStore, ArtifactWriter
from stages.evaluate.seeds_report import SeedsReportParams, cell, comparison, mean_std, run_evaluate_seeds
from stages.evaluate.table3 import TrajectoryMethod

SPF2 = [0.30, 0.32, 0.28]
CV = [0.40, 0.41, 0.39]
CONTROL = [0.31, 0.29, 0.33]
METHODS = {
    "spf2": TrajectoryMethod(row="SPF2", pipeline="forecast-then-detect", detector="d", headline=True),
    "cv": TrajectoryMethod(row="CV", pipeline="detect-then-forecast", detector="d"),
    "control": TrajectoryMethod(row="tracker only", pipeline="tracker only", detector="d"),
}


class Seed(StageParams):
    seed: int
    kind: str


def setting(method: str, cd: float, emd: float) -> SettingRecord:
    """A tiny-0.5s cell of 10 scored frames."""
    return SettingRecord(setting="tiny-0.5s", horizon=0.5, method=method, forecast=f"{method}-forecast", cd=cd,
                         cd_sum=2 * cd, emd=emd, frames=10, empty=0)


def scores(aade: float, afde: float, matched_share: list[float] | None) -> MethodTrajectoryScores:
    """Scores of one method over 10 ground-truth trajectories, all matched."""
    return MethodTrajectoryScores(aade=aade, afde=afde, max_recall=1.0, num_gt=10, num_true_positives=10,
                                  curve=[(1.0, aade, afde)], matched_share=matched_share)


def scans_report(seed: int) -> Callable[[ArtifactWriter], None]:
    records = [setting("Identity", 0.631, 1.675), setting("SPFNet-RM", 0.60 + 0.01 * seed, 1.6)]
    return lambda w: w.write_bytes(SETTINGS_FILE, settings_json(records))


def trajectories_report(seed: int) -> Callable[[ArtifactWriter], None]:
    report = TrajectoryReport(common_recall=0.3 + 0.01 * seed, methods={
        "spf2": scores(SPF2[seed], 0.5, [1.0, 0.5 - 0.1 * seed]),
        "cv": scores(CV[seed], 0.6, None),
        "control": scores(CONTROL[seed], 0.55, [0.0, 0.0]),
    })
    return lambda w: write_trajectory_report(w, report)


def detection_report(seed: int) -> Callable[[ArtifactWriter], None]:
    rows = [DetectionApRow(label="clustering: real scans", detector="clustering", scans="real scans", step="all",
                           category="Car", iou=0.5, ap_bev=75.5, ap_3d=70.0, num_gt=20, num_det=30 + seed)]
    return lambda w: write_detection_ap(w, rows, "")


def tracking_report(seed: int) -> Callable[[ArtifactWriter], None]:
    mot = ClearMot(mota=0.4, motp=0.7, recall=0.8, precision=0.6, idsw=0, fp=4, fn=2, num_gt=10, num_matches=8)
    car = CategoryTracking(clear_mot=mot, samota=0.5 + 0.01 * seed, amota=0.1, amotp=0.6, curve=[], min_iou=0.25,
                           num_recalls=40)
    report = TrackingReport(min_iou=0.25, num_recalls=40, x_range=(-40.0, 40.0), y_range=(-40.0, 40.0), min_points=5,
                            methods={"clustering": {"Car": car}})
    return lambda w: write_tracking_report(w, report, "")


def evaluations(store: ArtifactStore, seed: int) -> dict[str, str]:
    """The four evaluations of one seed, each an artifact holding only its report, written by the stages'
    writers."""
    builds = {"scans": scans_report(seed), "trajectories": trajectories_report(seed),
              "detection": detection_report(seed), "tracking": tracking_report(seed)}
    return {kind: store.run_stage(f"evaluate-{kind}", "test", Seed(seed=seed, kind=kind), [], build).version
            for kind, build in builds.items()}


def test_mean_std_and_the_two_standard_error_rule() -> None:
    assert mean_std(SPF2) == pytest.approx((0.30, 0.02))
    assert cell(SPF2) == "0.300 ± 0.020" and cell([None, None]) == "-"
    assert cell([None, 0.1, None]) == "0.100 (seed 1 only)"  # a reference row trained with one seed
    # CV: difference -0.10, standard error sqrt((0.02^2 + 0.01^2) / 3) = 0.0129: a difference
    diff, significant = comparison(SPF2, CV)
    assert diff == pytest.approx(-0.10) and significant
    # control: difference -0.01, standard error sqrt(2 * 0.02^2 / 3) = 0.0163: within two of them
    diff, significant = comparison(SPF2, CONTROL)
    assert diff == pytest.approx(-0.01) and not significant


def test_front_page_over_three_seeds(tmp_path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    runs = [evaluations(store, seed) for seed in range(3)]
    page = run_evaluate_seeds(store, SeedsReportParams(title="tiny", seeds=(0, 1, 2), methods=METHODS), runs)
    text = page.read_bytes("README.md").decode()
    assert "# tiny: end-to-end results over 3 training seeds (0, 1, 2)" in text
    assert "| tiny-0.5s | CD (m^2) | 0.631 ± 0.000 | 0.610 ± 0.010 |" in text
    # AADE 0.300 ± 0.020, AFDE 0.500 ± 0.000; matched at step 2: mean of 50, 40, 30 %
    assert "| forecast-then-detect | d | SPF2 | 0.300 ± 0.020 | 0.500 ± 0.000 | - | - | 100 40 |" in text
    assert "| detect-then-forecast | d | CV | 0.400 ± 0.010 | 0.600 ± 0.000 | - | - | - |" in text
    assert "common recall (0.300, 0.310, 0.320)" in text
    assert "SPF2 [d]: AADE 0.300 ± 0.020 m (seeds: 0.300, 0.320, 0.280)" in text
    assert "(CV: 0.400 ± 0.010 m): SPF2 is lower by 0.100 m" in text
    assert "(tracker only: 0.310 ± 0.020 m): no difference at this spread" in text
    assert "| clustering: real scans | real scans | all | Car | 0.5 | 75.5 ± 0.0 | 70.0 ± 0.0 |" in text
    assert "| clustering | Car | 0.510 ± 0.010 | 0.100 ± 0.000 | 0.400 ± 0.000 |" in text
    assert "[seed 2](seed-2/README.md)" in text
