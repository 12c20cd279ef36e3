"""Scan metrics against brute force and known shifts; aggregation into Table 1 by hand."""

import itertools

import numpy as np
import pandas as pd
import pytest
import torch

from stages.evaluate.scan_metrics import frame_metrics, row_seed
from stages.evaluate.table1 import findings, setting_records, step_records, table1, table_markdown
from stages.geometry.emd import EMD_POINTS


def brute_cd(pred: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    d2 = torch.cdist(torch.from_numpy(pred), torch.from_numpy(true)).square()
    forward, backward = d2.min(dim=1).values, d2.min(dim=0).values
    return float(forward.mean() + backward.mean()), float(forward.sum() + backward.sum())


def brute_emd(a: np.ndarray, b: np.ndarray) -> float:
    dist = np.linalg.norm(a[:, None] - b[None], axis=2)
    return min(dist[np.arange(len(a)), list(p)].mean() for p in itertools.permutations(range(len(b))))


@pytest.mark.parametrize("n", [3, 6])
def test_frame_metrics_match_brute_force_on_small_clouds(n: int) -> None:
    rng = np.random.default_rng(n)
    pred, true = rng.normal(size=(n, 3)) * 4, rng.normal(size=(n, 3)) * 4
    values = frame_metrics(pred, true)
    cd, cd_sum = brute_cd(pred, true)
    assert values["cd"] == pytest.approx(cd, rel=1e-12)
    assert values["cd_sum"] == pytest.approx(cd_sum, rel=1e-12)
    assert values["emd"] == pytest.approx(brute_emd(pred, true), rel=1e-12)


def test_known_shift_gives_cd_two_d_squared_and_emd_d() -> None:
    grid = np.stack(np.meshgrid(np.arange(16.0), np.arange(16.0), np.arange(8.0)), -1).reshape(-1, 3)
    assert len(grid) == EMD_POINTS  # the EMD of whole clouds (larger ones are subsampled independently)
    d = np.array([0.1, 0.2, -0.2])  # |d| = 0.3, smaller than half the 1 m spacing
    values = frame_metrics(grid + d, grid)
    assert values["cd"] == pytest.approx(2 * 0.09, rel=1e-9)
    assert values["cd_sum"] == pytest.approx(2 * 0.09 * len(grid), rel=1e-9)
    assert values["emd"] == pytest.approx(0.3, rel=1e-9)


def test_row_seed_is_stable_and_distinct() -> None:
    assert row_seed(0, "a", 4, 1) == row_seed(0, "a", 4, 1)
    assert len({row_seed(0, "a", 4, s) for s in range(1, 11)}) == 10


def frames_frame() -> pd.DataFrame:
    """Hand-made scores: a 3-step 0.1 s forecast of Identity and SPFNet-RM, two windows each."""
    rows = []
    for method, forecast, base in (("Identity", "f1", 1.0), ("SPFNet-RM", "f2", 0.5)):
        for window in range(2):
            for step in (1, 2, 3):
                cd = base * step + window
                rows.append({"method": method, "forecast": forecast, "sequence": "s", "origin_frame": window, "step": step,
                                 "frame": window + step, "seconds": 0.1 * step, "cd": cd, "cd_sum": 10 * cd, "emd": cd / 2,
                                 "pred_points": 5, "true_points": 5})
    rows[0].update(cd=np.nan, cd_sum=np.nan, emd=np.nan)  # one empty prediction
    return pd.DataFrame(rows)


def test_step_and_setting_aggregation_by_hand() -> None:
    frames = frames_frame()
    steps = {(r["method"], r["step"]): r for r in step_records(frames)}
    assert steps[("Identity", 1)]["cd"] == pytest.approx(2.0)  # window 0 is empty, window 1: 1 + 1
    assert steps[("Identity", 1)]["frames"] == 1 and steps[("Identity", 1)]["empty"] == 1
    assert steps[("SPFNet-RM", 2)]["cd"] == pytest.approx((1.0 + 2.0) / 2)
    assert set(steps[("SPFNet-RM", 2)]) >= {"method", "step", "seconds", "cd", "cd_sum", "emd", "frames"}
    settings = {(r.setting, r.method): r for r in setting_records(frames, (0.2,), "toy")}
    # 0.2 s = steps 1 and 2: SPFNet cds 0.5, 1.0, 1.5, 2.0
    assert settings[("toy-0.2s", "SPFNet-RM")].cd == pytest.approx(1.25)
    assert settings[("toy-avg", "SPFNet-RM")].cd == pytest.approx((0.5 + 1 + 1.5 + 1.5 + 2 + 2.5) / 6)
    # Identity's step-1 frame of window 0 is empty: one frame fewer scored, counted as empty, at 0.3 s
    identity = settings[("toy-avg", "Identity")]
    assert (identity.horizon, identity.frames, identity.empty) == (pytest.approx(0.3), 5, 1)
    table = table1(list(settings.values()))
    assert list(table.columns) == ["setting", "metric", "Identity", "SPFNet-RM"]
    markdown = table_markdown(table)
    assert "**1.250**" in markdown
    lines = findings(list(settings.values()))
    assert any("SPFNet-RM beats every baseline on CD" in line for line in lines)


def test_a_forecast_that_does_not_reach_a_horizon_is_left_out() -> None:
    settings = setting_records(frames_frame(), (1.0,), "toy")
    assert {r.setting for r in settings} == {"toy-avg"}
