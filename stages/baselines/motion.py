"""Rigid ego motion between frames: relative motions, their average, and warping scans by them.

A frame-to-frame motion ``D_k`` (4x4) maps points in the sensor frame of past frame k-1 to the
sensor frame of frame k: ``D_k = inv(pose_k) @ pose_{k-1}`` for sensor->world poses. For a static
world under constant ego velocity, a point ``p`` of the last past scan appears at ``D^s p`` in
future step s. Averaging motions, their powers and warping points live in stages.geometry.ego_warp
(SPFNet's ego-compensated output uses them too).
"""

from __future__ import annotations

import numpy as np


def relative_motions(poses: np.ndarray) -> np.ndarray:
    """Frame-to-frame motions of consecutive sensor->world poses (M,4,4) -> (M-1,4,4)."""
    poses = np.asarray(poses, dtype=np.float64)
    return np.linalg.inv(poses[1:]) @ poses[:-1]


def rigid_log_mean(first_to_last: np.ndarray, intervals: int) -> np.ndarray:
    """The constant per-frame motion whose ``intervals``-th power is ``first_to_last`` (4,4).

    Rotation: the rotation vector divided by ``intervals``; translation: solved from the geometric
    series so that applying the result ``intervals`` times reproduces ``first_to_last`` exactly.
    """
    from scipy.spatial.transform import Rotation

    rotvec = Rotation.from_matrix(first_to_last[:3, :3]).as_rotvec() / intervals
    step_rot = Rotation.from_rotvec(rotvec).as_matrix()
    series = sum(np.linalg.matrix_power(step_rot, k) for k in range(intervals))
    motion = np.eye(4)
    motion[:3, :3] = step_rot
    motion[:3, 3] = np.linalg.solve(series, first_to_last[:3, 3])
    return motion
