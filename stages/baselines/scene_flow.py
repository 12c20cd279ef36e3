"""Scene flow between the last two past scans, after ego compensation, extrapolated point by point.

Two estimators of the per-point motion (metres per frame, in the sensor frame of the last scan):

- ``cluster``: remove the ground plane (RANSAC), cluster the rest (DBSCAN); each cluster's planar
  rigid motion is ICP of its points onto the ego-compensated previous scan's off-ground points,
  kept only when it clearly improves the fit; ground and other clusters are static. A point of cluster c at future step s is at ``D^s F_c^s p``.
- ``nn``: each point's displacement from its nearest neighbour in the ego-compensated previous
  scan, median-smoothed over its k nearest points, zero below the noise floor; ``D^s (p + s r)``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from stages.baselines.icp import IcpConfig
from stages.geometry.ego_warp import motion_powers, transform_points
from stages.geometry.registration import register_point_to_point

if TYPE_CHECKING:
    from scipy.spatial import cKDTree


class SceneFlowConfig(BaseModel):
    """Scene-flow settings."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    estimator: Literal["cluster", "nn"] = "cluster"
    """Per-cluster ICP flow or per-point nearest-neighbour flow."""
    max_flow: float = 2.0
    """Largest plausible motion of a point between two frames (m)."""
    min_flow: float = 0.1
    """Motions below this (m per frame) are noise: the point is static."""
    ground_threshold: float = 0.2
    """RANSAC inlier distance (m) of the ground plane."""
    cluster_eps: float = 0.8
    """DBSCAN neighbourhood radius (m)."""
    cluster_min_points: int = 10
    """DBSCAN minimum points of a cluster."""
    smooth_k: int = 8
    """``nn``: neighbours of the median smoothing."""
    seed: int = 0
    """Seed of the RANSAC ground fit."""


def _non_ground(points: np.ndarray, config: SceneFlowConfig) -> np.ndarray:
    """(K,) bool: True for points off the dominant (ground) plane."""
    if len(points) < 3:
        return np.zeros(len(points), dtype=bool)
    from stages.geometry.open3d_runtime import o3d

    o3d.utility.random.seed(config.seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, inliers = cloud.segment_plane(config.ground_threshold, 3, 200)
    keep = np.ones(len(points), dtype=bool)
    keep[np.asarray(inliers, dtype=np.int64)] = False
    return keep


def planar(motion: np.ndarray) -> np.ndarray:
    """The part of a rigid motion (4,4) that a ground vehicle can do: yaw and x/y translation."""
    yaw = np.arctan2(motion[1, 0], motion[0, 0])
    flat = np.eye(4)
    flat[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    flat[:2, 3] = motion[:2, 3]
    return flat


def _cluster_motion(
    members: np.ndarray, previous: np.ndarray, tree: cKDTree, config: SceneFlowConfig, icp: IcpConfig
) -> np.ndarray | None:
    """Planar motion (4,4) of one cluster (C,3) from the previous frame, or None when it is static.

    ICP of the cluster onto the nearby previous points; the motion counts only when it moves the
    cluster by at least ``min_flow`` and cuts its mean nearest-neighbour residual by a third.
    """
    near = tree.query_ball_point(members, config.max_flow)
    target_idx = np.unique(np.concatenate([np.asarray(n, dtype=np.int64) for n in near]))
    if len(target_idx) < config.cluster_min_points:
        return None
    target = previous[target_idx]
    from scipy.spatial import cKDTree

    back = planar(register_point_to_point(members, target, icp))
    motion = np.linalg.inv(back)
    local = cKDTree(target)
    before = local.query(members)[0].mean()
    after = local.query(transform_points(members, back))[0].mean()
    moved = np.linalg.norm(motion[:3, 3])
    if config.min_flow <= moved <= config.max_flow and after < RESIDUAL_GAIN * before:
        return motion
    return None


RESIDUAL_GAIN = 2.0 / 3.0
"""A cluster's motion must shrink its mean residual to this fraction of the static residual."""


def cluster_motions(
    last: np.ndarray, previous: np.ndarray, config: SceneFlowConfig, icp: IcpConfig
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Label each point of ``last`` (K,3) with a moving cluster (-1 = static) and return their motions.

    ``previous`` (L,3) is the ego-compensated previous scan (in the frame of ``last``). Ground points
    of both scans are left out. Returns labels (K,) int and one (4,4) planar motion per moving
    cluster, taking it from the previous frame to now.
    """
    from scipy.spatial import cKDTree

    from stages.geometry.open3d_runtime import o3d

    labels = np.full(len(last), -1, dtype=np.int64)
    moving = np.flatnonzero(_non_ground(last, config))
    previous = previous[_non_ground(previous, config)]
    if len(moving) == 0 or len(previous) == 0:
        return labels, []
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(last[moving]))
    found = np.asarray(cloud.cluster_dbscan(config.cluster_eps, config.cluster_min_points))
    tree = cKDTree(previous)
    object_icp = icp.model_copy(update={"voxel": 0.0, "max_distance": config.max_flow})
    motions: list[np.ndarray] = []
    for cluster in range(int(found.max()) + 1 if len(found) else 0):
        members = moving[found == cluster]
        motion = _cluster_motion(last[members], previous, tree, config, object_icp)
        if motion is not None:
            labels[members] = len(motions)
            motions.append(motion)
    return labels, motions


def nn_flow(last: np.ndarray, previous: np.ndarray, config: SceneFlowConfig) -> np.ndarray:
    """Per-point flow (K,3) m/frame of ``last`` from nearest neighbours in compensated ``previous``."""
    from scipy.spatial import cKDTree

    distance, index = cKDTree(previous).query(last, k=1)
    raw = last - previous[index]
    raw[distance > config.max_flow] = 0.0
    k = min(config.smooth_k, len(last))
    _, neighbours = cKDTree(last).query(last, k=k)
    smooth = np.median(raw[neighbours.reshape(len(last), k)], axis=1)
    smooth[np.linalg.norm(smooth, axis=1) < config.min_flow] = 0.0
    return smooth


def extrapolate_flow(
    last: np.ndarray,
    previous: np.ndarray,
    ego: np.ndarray,
    steps: int,
    config: SceneFlowConfig,
    icp: IcpConfig,
) -> list[np.ndarray]:
    """Future clouds (steps x (K,3)) in the future sensor frames from the last two past scans.

    ``ego`` (4,4) maps the previous scan's frame to the last one's; future frames follow ``ego^s``.
    """
    compensated = transform_points(previous, ego)
    egos = motion_powers(ego, steps)
    if config.estimator == "nn":
        flow = nn_flow(last, compensated, config)
        return [transform_points(last + (s + 1) * flow, egos[s]) for s in range(steps)]
    labels, motions = cluster_motions(last, compensated, config, icp)
    clouds = []
    for s in range(steps):
        moved = np.asarray(last, dtype=np.float64).copy()
        for cluster, motion in enumerate(motions):
            members = labels == cluster
            moved[members] = transform_points(last[members], np.linalg.matrix_power(motion, s + 1))
        clouds.append(transform_points(moved, egos[s]))
    return clouds
