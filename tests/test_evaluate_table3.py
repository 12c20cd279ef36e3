"""The Table 3 analogue and its verdict on a hand-made trajectory report."""

from schemas.reports import MethodTrajectoryScores, TrajectoryReport
from stages.evaluate.table3 import TrajectoryMethod, table3_markdown, verdict


def _m(aade, afde, recall=0.9, matched_share=None):
    """Scores of one method over 100 ground-truth trajectories (its curve plays no part in the table)."""
    return MethodTrajectoryScores(aade=aade, afde=afde, max_recall=recall, num_gt=100,
                                  num_true_positives=round(100 * recall), curve=[], matched_share=matched_share)


REPORT = TrajectoryReport(
    common_recall=0.5,
    methods={
        "spf2-est": _m(0.30, 0.50),
        "spf2-oracle": _m(0.25, 0.40),
        "cv": _m(0.40, 0.80),
        "slstm": _m(0.60, 1.00),
        "slstm20": _m(0.20, 0.30),
        "oracle-cv": _m(0.01, 0.02, 1.0),
    },
)
METHODS = {
    "spf2-est": TrajectoryMethod(row="SPF2 (ego: estimated)", pipeline="forecast-then-detect", detector="d",
                                 headline=True),
    "spf2-oracle": TrajectoryMethod(row="SPF2 (ego: oracle)", pipeline="forecast-then-detect", detector="d"),
    "cv": TrajectoryMethod(row="CV", pipeline="detect-then-forecast", detector="d"),
    "slstm": TrajectoryMethod(row="S-LSTM", pipeline="detect-then-forecast", detector="d"),
    "slstm20": TrajectoryMethod(row="S-LSTM", pipeline="detect-then-forecast", detector="d", samples=20),
    "oracle-cv": TrajectoryMethod(row="oracle tracks + CV", pipeline="oracle boxes", detector="ground-truth boxes"),
}


def test_rows_put_k1_and_k20_side_by_side():
    table = table3_markdown(REPORT, METHODS)
    assert "| detect-then-forecast | d | S-LSTM | 0.600 | 0.200 | 1.000 | 0.300 | 0.900 |" in table
    assert "| forecast-then-detect | d | SPF2 (ego: estimated) | 0.300 | - | 0.500 | - | 0.900 |" in table
    assert table.count("| S-LSTM |") == 1 and "common recall 0.500" in table


def test_verdict_names_the_winner_and_the_margin():
    text = verdict(REPORT, METHODS)
    # K = 1: best detect-then-forecast is CV (0.40 / 0.80): SPF2 is 25% / 38% lower
    assert "K = 1 (CV: AADE 0.400 m, AFDE 0.800 m), SPF2 (forecast-then-detect) wins" in text
    assert "AADE 0.300 m (25% lower) and AFDE 0.500 m (38% lower)" in text
    # K = 20: S-LSTM with 20 samples (0.20 / 0.30) beats it: 50% / 67% higher
    assert "K = 20 (S-LSTM: AADE 0.200 m, AFDE 0.300 m), detect-then-forecast wins" in text
    assert "AADE 0.300 m (50% higher) and AFDE 0.500 m (67% higher)" in text
    # the oracle rows never enter the comparison
    assert "oracle" not in text


def test_two_detectors_under_one_forecaster_are_two_rows_with_their_own_numbers():
    report = TrajectoryReport(common_recall=0.3, methods={"learned": _m(0.30, 0.34, 0.33),
                                                          "clustering": _m(0.29, 0.39, 0.49)})
    methods = {
        "learned": TrajectoryMethod(row="SPF2 (ego: estimated)", pipeline="forecast-then-detect", detector="learned",
                                    headline=True),
        "clustering": TrajectoryMethod(row="SPF2 (ego: estimated)", pipeline="forecast-then-detect",
                                       detector="clustering"),
    }
    table = table3_markdown(report, methods)
    assert "| forecast-then-detect | learned | SPF2 (ego: estimated) | 0.300 | - | 0.340 | - | 0.330 |" in table
    assert "| forecast-then-detect | clustering | SPF2 (ego: estimated) | 0.290 | - | 0.390 | - | 0.490 |" in table


def test_matched_shares_and_the_tracker_only_control():
    report = TrajectoryReport(common_recall=0.5, methods={
        "spf2": _m(0.30, 0.50, matched_share=[0.9, 0.456, 0.0]),
        "control": _m(0.40, 0.60, matched_share=[0.0, 0.0, 0.0]),
        "cv": _m(0.35, 0.55),
    })
    methods = {
        "spf2": TrajectoryMethod(row="SPF2", pipeline="forecast-then-detect", detector="d", headline=True),
        "control": TrajectoryMethod(row="tracker only", pipeline="tracker only", detector="d"),
        "cv": TrajectoryMethod(row="CV", pipeline="detect-then-forecast", detector="d"),
    }
    table = table3_markdown(report, methods)
    assert "| SPF2 | 0.300 | - | 0.500 | - | 0.900 | 90 46 0 |" in table
    assert "| CV | 0.350 | - | 0.550 | - | 0.900 | - |" in table
    # (0.40 - 0.30) / 0.40 = 25% lower than the control
    assert "tracker-only control (tracker only: AADE 0.400 m), the forecasts' detections lower SPF2's AADE by 25%" in (
        verdict(report, methods))
