"""The ground of one LiDAR scan: a RANSAC plane through the points below the sensor, and which points lie on it.

Shared by the clustering detector (ground removal before clustering) and the ground-filled ego warp of the
SPFNet base (`stages.geometry.ego_warp`, where only ground pixels of the last scan may fill a warp's holes).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class GroundConfig(BaseModel):
    """The ground plane fit and which points are ground (the clustering detector's defaults)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    below: float = Field(0.5, ge=0)
    """Only points at least this far below the sensor (m) take part in the plane fit."""
    distance: float = Field(0.25, gt=0)
    """RANSAC inlier distance (m); points this close to the plane, or under it, are ground."""
    iterations: int = Field(200, ge=1)
    """RANSAC iterations."""
    seed: int = 0
    """Seed of open3d's RANSAC."""


def ground_plane(points: np.ndarray, below: float, distance: float, iterations: int, seed: int) -> np.ndarray:
    """RANSAC ground plane of points (P, 3) metres -> (a, b, c, d) with a x + b y + c z + d = 0, c > 0, unit normal.

    Only points at least ``below`` metres under the sensor take part; RANSAC inliers lie within ``distance``
    of the plane (open3d ``segment_plane``, ``iterations`` trials, seeded). Falls back to the horizontal plane
    through the lowest points when fewer than 10 candidates exist.
    """
    candidates = points[points[:, 2] < -below]
    if len(candidates) < 10:
        low = np.percentile(points[:, 2], 5) if len(points) else 0.0
        return np.array([0.0, 0.0, 1.0, -low])
    from stages.geometry.open3d_runtime import o3d

    o3d.utility.random.seed(seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(candidates.astype(np.float64)))
    plane, _ = cloud.segment_plane(distance, 3, iterations)
    plane = np.asarray(plane, dtype=np.float64)
    plane /= np.linalg.norm(plane[:3])
    return plane if plane[2] > 0 else -plane


def height_above(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Signed distance (P,) of points (P, 3) above the plane (a, b, c, d), metres."""
    return points[:, :3] @ plane[:3] + plane[3]


def ground_mask(points: np.ndarray, config: GroundConfig) -> np.ndarray:
    """(K,) bool: True for the points (K, 3) metres within ``config.distance`` of the ground plane or under it."""
    plane = ground_plane(points, config.below, config.distance, config.iterations, config.seed)
    return height_above(points, plane) <= config.distance
