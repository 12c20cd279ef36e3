"""Scan registration with open3d ICP: pairwise alignment and scan-to-map odometry.

Both return motions in the convention of :mod:`stages.baselines.motion`: a transform that maps
points of the earlier scan into the sensor frame of the later one.
"""

from __future__ import annotations

import itertools

import numpy as np
import open3d as o3d
from pydantic import BaseModel, ConfigDict

from stages.baselines.motion import transform_points


class IcpConfig(BaseModel):
    """ICP settings shared by Align-ICP and Est-Ego."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel: float = 0.3
    """Voxel size (m) of the down-sampled clouds fed to ICP."""
    max_distance: float = 1.5
    """Largest correspondence distance (m)."""
    iterations: int = 50
    """ICP iterations per registration."""
    normal_radius: float = 1.0
    """Radius (m) of the neighbourhood for target normals (point-to-plane)."""
    map_frames: int = 5
    """Est-Ego: how many previous registered scans form the local map."""


def to_cloud(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    """(K,3) points -> voxel-down-sampled open3d cloud."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    return cloud.voxel_down_sample(voxel) if voxel > 0 else cloud


def register_point_to_point(
    source: np.ndarray, target: np.ndarray, config: IcpConfig, init: np.ndarray | None = None
) -> np.ndarray:
    """Point-to-point ICP (Besl & McKay): transform (4,4) taking source (K,3) onto target (L,3)."""
    result = o3d.pipelines.registration.registration_icp(
        to_cloud(source, config.voxel),
        to_cloud(target, config.voxel),
        config.max_distance,
        np.eye(4) if init is None else init,
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.iterations),
    )
    return np.asarray(result.transformation)


def register_point_to_plane(
    source: np.ndarray, target: o3d.geometry.PointCloud, config: IcpConfig, init: np.ndarray
) -> np.ndarray:
    """Point-to-plane ICP of source (K,3) onto a target cloud that has normals -> (4,4)."""
    result = o3d.pipelines.registration.registration_icp(
        to_cloud(source, config.voxel),
        target,
        config.max_distance,
        init,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.iterations),
    )
    return np.asarray(result.transformation)


def pairwise_motions(scans: list[np.ndarray], config: IcpConfig) -> np.ndarray:
    """ICP motion between each pair of adjacent scans (each (K_i,3)) -> (M-1,4,4).

    Motion k maps scan k into the frame of scan k+1; each registration starts from the previous
    pair's estimate (identity for the first).
    """
    motions = []
    guess = np.eye(4)
    for earlier, later in itertools.pairwise(scans):
        guess = register_point_to_point(earlier, later, config, guess)
        motions.append(guess)
    return np.stack(motions)


def _local_map(scans: list[np.ndarray], poses: list[np.ndarray], config: IcpConfig) -> o3d.geometry.PointCloud:
    """The last ``map_frames`` scans in odometry coordinates, down-sampled, with normals."""
    recent = range(max(0, len(poses) - config.map_frames), len(poses))
    points = np.concatenate([transform_points(scans[i], poses[i]) for i in recent])
    cloud = to_cloud(points, config.voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius, max_nn=30))
    return cloud


def scan_odometry(scans: list[np.ndarray], config: IcpConfig) -> np.ndarray:
    """Scan-to-map odometry: poses (M,4,4) of each scan in the frame of the first (pose 0 = identity).

    Each new scan is registered point-to-plane against a local map of the previous scans, starting
    from a constant-velocity prediction of its pose.
    """
    poses = [np.eye(4)]
    for k in range(1, len(scans)):
        velocity = np.linalg.inv(poses[-2]) @ poses[-1] if k >= 2 else np.eye(4)
        guess = poses[-1] @ velocity
        target = _local_map(scans[:k], poses, config)
        poses.append(register_point_to_plane(scans[k], target, config, guess))
    return np.stack(poses)
