"""Rigid ego motion between frames: relative motions, their average, and warping scans by them.

A frame-to-frame motion ``D_k`` (4x4) maps points in the sensor frame of past frame k-1 to the
sensor frame of frame k: ``D_k = inv(pose_k) @ pose_{k-1}`` for sensor->world poses. For a static
world under constant ego velocity, a point ``p`` of the last past scan appears at ``D^s p`` in
future step s.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def relative_motions(poses: np.ndarray) -> np.ndarray:
    """Frame-to-frame motions of consecutive sensor->world poses (M,4,4) -> (M-1,4,4)."""
    poses = np.asarray(poses, dtype=np.float64)
    return np.linalg.inv(poses[1:]) @ poses[:-1]


def average_motion(motions: np.ndarray) -> np.ndarray:
    """Average of rigid motions (K,4,4): chordal mean rotation, mean translation -> (4,4)."""
    motions = np.asarray(motions, dtype=np.float64)
    average = np.eye(4)
    average[:3, :3] = Rotation.from_matrix(motions[:, :3, :3]).mean().as_matrix()
    average[:3, 3] = motions[:, :3, 3].mean(axis=0)
    return average


def motion_powers(motion: np.ndarray, steps: int) -> np.ndarray:
    """(steps,4,4): motion^1 .. motion^steps, the constant-velocity warps to future steps 1..N."""
    powers = np.empty((steps, 4, 4))
    current = np.eye(4)
    for s in range(steps):
        current = motion @ current
        powers[s] = current
    return powers


def transform_points(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a rigid transform (4,4) to points (K,3) -> (K,3) float64."""
    points = np.asarray(points, dtype=np.float64)
    return points @ transform[:3, :3].T + transform[:3, 3]


def rigid_log_mean(first_to_last: np.ndarray, intervals: int) -> np.ndarray:
    """The constant per-frame motion whose ``intervals``-th power is ``first_to_last`` (4,4).

    Rotation: the rotation vector divided by ``intervals``; translation: solved from the geometric
    series so that applying the result ``intervals`` times reproduces ``first_to_last`` exactly.
    """
    rotvec = Rotation.from_matrix(first_to_last[:3, :3]).as_rotvec() / intervals
    step_rot = Rotation.from_rotvec(rotvec).as_matrix()
    series = sum(np.linalg.matrix_power(step_rot, k) for k in range(intervals))
    motion = np.eye(4)
    motion[:3, :3] = step_rot
    motion[:3, 3] = np.linalg.solve(series, first_to_last[:3, 3])
    return motion
