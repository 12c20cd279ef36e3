"""The SPF baselines of the paper's Table 1, each a function from M past scans to N future scans.

Every forecaster takes the past raw scans (M clouds, each (K_i,3) metres in its own sensor frame),
the past sensor->world poses (M,4,4) and the number of future steps N, and returns N clouds, each in
the sensor frame of its future frame (predicted where the method estimates the ego motion):

- Identity: the last past scan, repeated.
- GT-Ego: the average ground-truth motion between adjacent past frames warps the last scan.
- Align-ICP: the same with each adjacent motion estimated by point-to-point ICP.
- Est-Ego: scan-to-map point-to-plane ICP odometry over all past scans (constant-velocity initial
  guesses); the per-frame motion is the constant velocity that reproduces the estimated
  first-to-last motion; it warps the last scan.
- SceneFlow: per-cluster (or per-point) flow between the last two scans after ICP (or ground-truth)
  ego compensation, extrapolated point by point (:mod:`stages.baselines.scene_flow`).

Not in the paper:

- Align-ICP (plane): Align-ICP with point-to-plane ICP. The paper's ICP is point-to-point (Besl & McKay), which
  spinning-LiDAR ground rings pull toward zero translation (`stages.geometry.registration`).
- Range-map methods (`RANGE_MAP_METHODS`), which the forecast stage builds: a forecaster's clouds projected, each
  step's empty pixels then filled from the last scan's range map: Align-ICP+fill (every pixel of it,
  `stages.geometry.ego_warp.filled_from_last`; the untrained start of the `ego-residual` SPFNet with
  ``ego_base = "warp-fill"``), Align-ICP (plane)+fill, and Align-ICP (plane)+ground fill (only its ground
  pixels, so no car is copied where it was; the start with ``ego_base = "warp-fill-ground"`` and a
  point-to-plane ``ego_icp``). A learned model's gain over its own start is then a row of Table 1.

One oracle is not in the paper and is never a headline: True-Ego warps the last scan by the TRUE future
ego motion of the future poses (perfect ego compensation of a world frozen at t0). It bounds what ego
motion alone can explain: a scene where it does not beat Identity does not reward motion. Oracles read
the future poses; their labels say "oracle" (`ORACLE_LABELS`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict

from stages.baselines.icp import IcpConfig, pairwise_motions, scan_odometry
from stages.baselines.motion import relative_motions, rigid_log_mean
from stages.baselines.scene_flow import SceneFlowConfig, extrapolate_flow
from stages.core.errors import InputError
from stages.geometry.ego_warp import Fill, average_motion, motion_powers, transform_points
from stages.geometry.ground import GroundConfig

Method = Literal["identity", "gt-ego", "align-icp", "est-ego", "sceneflow", "align-icp-plane", "align-icp-fill",
                 "align-icp-plane-fill", "align-icp-plane-ground", "true-ego"]

LABELS: dict[str, str] = {
    "identity": "Identity",
    "gt-ego": "GT-Ego",
    "align-icp": "Align-ICP",
    "est-ego": "Est-Ego",
    "sceneflow": "SceneFlow",
    "align-icp-plane": "Align-ICP (plane)",
    "align-icp-fill": "Align-ICP+fill",
    "align-icp-plane-fill": "Align-ICP (plane)+fill",
    "align-icp-plane-ground": "Align-ICP (plane)+ground fill",
    "true-ego": "True-Ego (oracle)",
}
ORACLE_LABELS: tuple[str, ...] = ("True-Ego (oracle)",)
"""Labels of the methods that see the future (reports list them apart and never rank them)."""


class MethodConfig(BaseModel):
    """Settings of the estimating baselines."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    icp: IcpConfig = IcpConfig()
    scene_flow: SceneFlowConfig = SceneFlowConfig()
    sceneflow_ego: Literal["icp", "gt"] = "icp"
    """SceneFlow's ego compensation: ICP between the last two scans, or the ground-truth poses."""
    ground: GroundConfig = GroundConfig()
    """The ground fill (Align-ICP (plane)+ground fill): which of the last scan's pixels are ground."""


Forecaster = Callable[[list[np.ndarray], np.ndarray, int, MethodConfig], list[np.ndarray]]
Oracle = Callable[[list[np.ndarray], np.ndarray, np.ndarray, MethodConfig], list[np.ndarray]]


def warp(last: np.ndarray, motion: np.ndarray, steps: int) -> list[np.ndarray]:
    """The last scan (K,3) moved by motion^s for s = 1..steps (constant ego velocity)."""
    return [transform_points(last, power) for power in motion_powers(motion, steps)]


def identity(scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig) -> list[np.ndarray]:
    """Identity: the last past scan for every future step."""
    return [np.asarray(scans[-1], dtype=np.float64)] * steps


def gt_ego(scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig) -> list[np.ndarray]:
    """GT-Ego: average ground-truth motion of adjacent past frames applied to the last scan."""
    return warp(scans[-1], average_motion(relative_motions(poses)), steps)


def align_icp(scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig) -> list[np.ndarray]:
    """Align-ICP: average of ICP motions between adjacent past scans applied to the last scan."""
    return warp(scans[-1], average_motion(pairwise_motions(scans, config.icp)), steps)


def align_icp_plane(scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig
                    ) -> list[np.ndarray]:
    """Align-ICP (plane): Align-ICP with point-to-plane ICP between adjacent past scans."""
    plane = config.icp.model_copy(update={"objective": "point-to-plane"})
    return align_icp(scans, poses, steps, config.model_copy(update={"icp": plane}))


def est_ego(scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig) -> list[np.ndarray]:
    """Est-Ego: constant velocity of the scan-to-map ICP odometry over all past scans."""
    odometry = scan_odometry(scans, config.icp)
    first_to_last = np.linalg.inv(odometry[-1]) @ odometry[0]
    return warp(scans[-1], rigid_log_mean(first_to_last, len(scans) - 1), steps)


def scene_flow(scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig) -> list[np.ndarray]:
    """SceneFlow: ego-compensated flow between the last two past scans, extrapolated per point."""
    if config.sceneflow_ego == "gt":
        ego = relative_motions(poses[-2:])[0]
    else:
        ego = pairwise_motions(scans[-2:], config.icp)[0]
    return extrapolate_flow(
        np.asarray(scans[-1], np.float64), np.asarray(scans[-2], np.float64), ego, steps, config.scene_flow, config.icp
    )


FORECASTERS: dict[str, Forecaster] = {
    "identity": identity,
    "gt-ego": gt_ego,
    "align-icp": align_icp,
    "est-ego": est_ego,
    "sceneflow": scene_flow,
    "align-icp-plane": align_icp_plane,
}


def true_ego(scans: list[np.ndarray], poses: np.ndarray, future_poses: np.ndarray,
             config: MethodConfig) -> list[np.ndarray]:
    """True-Ego (oracle): the last scan moved into each future sensor frame by the true ego motion,
    inv(future_pose_s) @ last_pose, for the future sensor->world poses (N,4,4)."""
    last_pose = np.asarray(poses[-1], dtype=np.float64)
    return [transform_points(scans[-1], np.linalg.inv(future) @ last_pose) for future in future_poses]


ORACLES: dict[str, Oracle] = {"true-ego": true_ego}


class RangeMapMethod(NamedTuple):
    """A baseline made on the range map: ``forecaster``'s clouds projected, each step's empty pixels then filled
    from the last scan's range map (``fill`` "all": every pixel of it; "ground": its ground pixels)."""

    forecaster: str
    fill: Fill


RANGE_MAP_METHODS: dict[str, RangeMapMethod] = {
    "align-icp-fill": RangeMapMethod("align-icp", "all"),
    "align-icp-plane-fill": RangeMapMethod("align-icp-plane", "all"),
    "align-icp-plane-ground": RangeMapMethod("align-icp-plane", "ground"),
}
"""Baselines made on the range map by the forecast stage (`stages.baselines.stage.window_maps`)."""
METHODS: tuple[str, ...] = (*FORECASTERS, *RANGE_MAP_METHODS, *ORACLES)
"""Every baseline name: the paper's five forecasters, the range-map ones, then the oracles."""


def forecast_scans(
    method: str, scans: list[np.ndarray], poses: np.ndarray, steps: int, config: MethodConfig,
    future_poses: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Run baseline ``method`` on M past scans and poses (M,4,4); returns ``steps`` clouds (K_s,3).

    ``future_poses`` (steps,4,4), the sensor->world poses of the future frames, are read by the oracles
    only (required for them)."""
    if method not in FORECASTERS and method not in ORACLES:
        raise InputError(f"unknown baseline {method!r} for clouds; known: {', '.join((*FORECASTERS, *ORACLES))}")
    if method in ORACLES:
        if future_poses is None or len(future_poses) != steps:
            raise InputError(f"oracle {method!r} needs the {steps} future poses")
        if len(scans) == 0 or len(scans[-1]) == 0:
            raise InputError(f"oracle {method!r}: the last past scan has no points")
        return ORACLES[method](scans, poses, np.asarray(future_poses, dtype=np.float64), config)
    if method != "identity" and len(scans) < 2:
        raise InputError(f"baseline {method!r} estimates motion and needs at least 2 past frames, got {len(scans)}")
    if any(len(scan) == 0 for scan in scans):
        raise InputError(f"baseline {method!r}: a past scan has no points")
    return FORECASTERS[method](scans, poses, steps, config)
