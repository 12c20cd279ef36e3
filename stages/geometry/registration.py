"""Scan registration with open3d ICP (point-to-point and point-to-plane), shared by the stages that
estimate motion from scans (the Align-ICP / Est-Ego / SceneFlow baselines, ego motion of forecasts).

A registration returns the rigid 4x4 transform that maps source points onto the target.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from stages.geometry.open3d_runtime import o3d


class RegistrationConfig(BaseModel):
    """ICP settings."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    voxel: float = 0.3
    """Voxel size (m) of the down-sampled clouds fed to ICP."""
    max_distance: float = 1.5
    """Largest correspondence distance (m)."""
    iterations: int = 50
    """ICP iterations per registration."""
    normal_radius: float = 1.0
    """Radius (m) of the neighbourhood for target normals (point-to-plane)."""
    objective: Literal["point-to-point", "point-to-plane"] = "point-to-point"
    """What `register` minimises: squared point distances (Besl & McKay, the paper's ICP) or squared distances
    to the target's tangent planes. On sparse spinning-LiDAR scans the point-to-point objective is pulled toward
    zero translation: the ground rings lie at the same radii around the sensor in every scan, so they match
    themselves (README: point-to-point underestimates the ego translation by about a fifth on `bench-world`)."""


def to_cloud(points: np.ndarray, voxel: float) -> o3d.geometry.PointCloud:
    """(K,3) points -> voxel-down-sampled open3d cloud."""
    from stages.geometry.open3d_runtime import o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)[:, :3]))
    return cloud.voxel_down_sample(voxel) if voxel > 0 else cloud


def target_with_normals(points: np.ndarray, config: RegistrationConfig) -> o3d.geometry.PointCloud:
    """(K,3) points -> down-sampled cloud with normals, the target of point-to-plane ICP."""
    from stages.geometry.open3d_runtime import o3d

    cloud = to_cloud(points, config.voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius, max_nn=30))
    return cloud


def register_point_to_point(
    source: np.ndarray, target: np.ndarray, config: RegistrationConfig, init: np.ndarray | None = None
) -> np.ndarray:
    """Point-to-point ICP (Besl & McKay): transform (4,4) taking source (K,3) onto target (L,3)."""
    from stages.geometry.open3d_runtime import o3d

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
    source: np.ndarray, target: o3d.geometry.PointCloud, config: RegistrationConfig, init: np.ndarray
) -> np.ndarray:
    """Point-to-plane ICP of source (K,3) onto a target cloud that has normals -> (4,4)."""
    from stages.geometry.open3d_runtime import o3d

    result = o3d.pipelines.registration.registration_icp(
        to_cloud(source, config.voxel),
        target,
        config.max_distance,
        init,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.iterations),
    )
    return np.asarray(result.transformation)


def register(source: np.ndarray, target: np.ndarray, config: RegistrationConfig, init: np.ndarray | None = None
             ) -> np.ndarray:
    """ICP of source (K,3) onto target (L,3) with ``config.objective`` -> transform (4,4) taking source onto target."""
    if config.objective == "point-to-plane":
        return register_point_to_plane(source, target_with_normals(target, config), config,
                                       np.eye(4) if init is None else init)
    return register_point_to_point(source, target, config, init)
