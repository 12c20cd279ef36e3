"""Scan registration with open3d ICP: pairwise alignment and scan-to-map odometry.

Both return motions in the convention of :mod:`stages.baselines.motion`: a transform that maps
points of the earlier scan into the sensor frame of the later one. The ICP itself is in
:mod:`stages.geometry.registration`.
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING

import numpy as np

from stages.geometry.ego_warp import transform_points
from stages.geometry.registration import (
    RegistrationConfig,
    register,
    register_point_to_plane,
    target_with_normals,
)

if TYPE_CHECKING:
    from stages.geometry.open3d_runtime import o3d


class IcpConfig(RegistrationConfig):
    """ICP settings shared by Align-ICP and Est-Ego."""

    map_frames: int = 5
    """Est-Ego: how many previous registered scans form the local map."""


def pairwise_motions(scans: list[np.ndarray], config: IcpConfig) -> np.ndarray:
    """ICP motion between each pair of adjacent scans (each (K_i,3)) -> (M-1,4,4).

    Motion k maps scan k into the frame of scan k+1; each registration starts from the previous
    pair's estimate (identity for the first).
    """
    motions = []
    guess = np.eye(4)
    for earlier, later in itertools.pairwise(scans):
        guess = register(earlier, later, config, guess)
        motions.append(guess)
    return np.stack(motions)


def _local_map(scans: list[np.ndarray], poses: list[np.ndarray], config: IcpConfig) -> o3d.geometry.PointCloud:
    """The last ``map_frames`` scans in odometry coordinates, down-sampled, with normals."""
    recent = range(max(0, len(poses) - config.map_frames), len(poses))
    return target_with_normals(np.concatenate([transform_points(scans[i], poses[i]) for i in recent]), config)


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
