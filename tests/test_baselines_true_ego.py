"""The True-Ego oracle: the last scan moved by the true future ego motion, against known geometry; reports
list it as an oracle and never rank it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from schemas.reports import SettingRecord
from stages.baselines.methods import LABELS, METHODS, ORACLE_LABELS, MethodConfig, forecast_scans
from stages.core.errors import InputError
from stages.evaluate.table1 import findings, method_order, table1, table_markdown
from stages.geometry.ego_warp import transform_points


def pose(yaw: float, pitch: float, t: tuple[float, float, float]) -> np.ndarray:
    """A sensor->world pose from yaw and pitch (rad) and a position (m)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("zy", [yaw, pitch]).as_matrix()
    m[:3, 3] = t
    return m


WORLD = np.random.default_rng(0).uniform([-30, -30, -1], [30, 30, 5], (500, 3))
"""A static world of points (m)."""


def scans_of(poses: np.ndarray) -> list[np.ndarray]:
    """The static world seen from each sensor->world pose (no sampling: every point in every scan)."""
    return [transform_points(WORLD, np.linalg.inv(p)) for p in poses]


def test_true_ego_reproduces_the_future_scans_of_a_static_world_under_any_motion() -> None:
    # accelerating, turning and pitching: no constant velocity, so GT-Ego cannot be exact
    poses = np.stack([pose(0.02 * k * k, 0.01 * np.sin(k), (0.3 * k * k, 0.1 * k, 1.7 + 0.02 * k))
                      for k in range(8)])
    scans = scans_of(poses)
    clouds = forecast_scans("true-ego", scans[:4], poses[:4], 4, MethodConfig(), future_poses=poses[4:])
    for cloud, truth in zip(clouds, scans[4:], strict=True):
        assert np.allclose(cloud, truth, atol=1e-9)
    gt_ego = forecast_scans("gt-ego", scans[:4], poses[:4], 4, MethodConfig())
    assert np.abs(gt_ego[-1] - scans[-1]).max() > 0.5


def test_true_ego_equals_gt_ego_at_constant_velocity() -> None:
    step = pose(0.05, 0.0, (1.0, 0.1, 0.0))
    poses = np.stack([np.linalg.matrix_power(step, k) for k in range(6)])
    scans = scans_of(poses)
    true_ego = forecast_scans("true-ego", scans[:3], poses[:3], 3, MethodConfig(), future_poses=poses[3:])
    gt_ego = forecast_scans("gt-ego", scans[:3], poses[:3], 3, MethodConfig())
    for a, b in zip(true_ego, gt_ego, strict=True):
        assert np.allclose(a, b, atol=1e-9)


def test_true_ego_needs_the_future_poses() -> None:
    poses = np.stack([pose(0.0, 0.0, (k, 0.0, 0.0)) for k in range(3)])
    with pytest.raises(InputError, match="future poses"):
        forecast_scans("true-ego", scans_of(poses), poses, 2, MethodConfig())
    with pytest.raises(InputError, match="future poses"):
        forecast_scans("true-ego", scans_of(poses), poses, 2, MethodConfig(), future_poses=poses[:1])


def test_true_ego_is_a_named_oracle_after_the_paper_baselines() -> None:
    assert METHODS[-1] == "true-ego" and "oracle" in LABELS["true-ego"]
    assert LABELS["true-ego"] in ORACLE_LABELS
    order = method_order(["SPFNet", LABELS["true-ego"], "GT-Ego", "Identity"])
    assert order == ["Identity", "GT-Ego", LABELS["true-ego"], "SPFNet"]


def test_reports_never_rank_the_oracle() -> None:
    oracle = LABELS["true-ego"]
    settings = [SettingRecord(setting="toy-1s", horizon=1.0, method=m, forecast=f"{m} forecast", cd=cd, cd_sum=100 * cd,
                              emd=emd, frames=10, empty=0)
                for m, cd, emd in (("Identity", 2.0, 1.0), ("SPFNet", 1.5, 0.9), (oracle, 0.5, 0.2))]
    markdown = table_markdown(table1(settings))
    assert "**1.500**" in markdown and "**0.500**" not in markdown  # SPFNet is the best non-oracle
    lines = findings(settings)
    assert any("SPFNet beats every baseline on CD" in line for line in lines)
    assert not any(line.startswith(oracle) for line in lines)
