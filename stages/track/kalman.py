"""Constant-velocity Kalman filter over 3D boxes, batched across tracks (plain numpy).

State per track (10,): x, y, z, yaw, l, w, h, vx, vy, vz (metres, radians, metres per frame).
Measurement (7,): x, y, z, yaw, l, w, h. Noise levels follow AB3DMOT: initial covariance 10 on the
observed part and 10,000 on the unobserved velocities, process noise 1 (0.01 on velocities),
measurement noise 1.
"""

from __future__ import annotations

import numpy as np

from stages.geometry.boxes import wrap_angle

STATE_DIM = 10
MEAS_DIM = 7
# box (x, y, z, l, w, h, yaw) <-> measurement (x, y, z, yaw, l, w, h)
BOX_TO_MEAS = np.array([0, 1, 2, 6, 3, 4, 5])
MEAS_TO_BOX = np.array([0, 1, 2, 4, 5, 6, 3])

F = np.eye(STATE_DIM)
F[0, 7] = F[1, 8] = F[2, 9] = 1.0
P0 = np.diag([10.0] * MEAS_DIM + [10_000.0] * 3)
Q = np.diag([1.0] * MEAS_DIM + [0.01] * 3)
R = np.eye(MEAS_DIM)


def init_states(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """New tracks from boxes (K, 7) -> states (K, 10) with zero velocity and covariances (K, 10, 10)."""
    x = np.zeros((boxes.shape[0], STATE_DIM))
    x[:, :MEAS_DIM] = boxes[:, BOX_TO_MEAS]
    return x, np.repeat(P0[None], boxes.shape[0], axis=0)


def predict(x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One constant-velocity step: states (T, 10), covariances (T, 10, 10) -> predicted (same shapes)."""
    x = x @ F.T
    x[:, 3] = wrap_angle(x[:, 3])
    return x, F @ p @ F.T + Q


def align_heading(state_yaw: np.ndarray, meas_yaw: np.ndarray) -> np.ndarray:
    """Flip state headings (K,) by pi where the measured heading (K,) points the other way.

    Returns the state heading unwrapped next to the measurement (|meas - result| <= pi/2), so the
    innovation is acute and a detector's 180-degree heading flip does not drag the filter around.
    """
    delta = wrap_angle(meas_yaw - state_yaw)
    flip = np.abs(delta) > np.pi / 2
    delta = np.where(flip, wrap_angle(delta - np.pi), delta)
    return meas_yaw - delta


def update(x: np.ndarray, p: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update of states (K, 10), covariances (K, 10, 10) with measured boxes z (K, 7) in box order.

    Uses the Joseph form for the covariance; headings are aligned first and wrapped after.
    """
    meas = z[:, BOX_TO_MEAS]
    x = x.copy()
    x[:, 3] = align_heading(x[:, 3], meas[:, 3])
    innov = meas - x[:, :MEAS_DIM]
    s = p[:, :MEAS_DIM, :MEAS_DIM] + R  # H P H^T + R: (K, 7, 7)
    pht = p[:, :, :MEAS_DIM]  # P H^T: (K, 10, 7)
    gain = np.linalg.solve(s, pht.transpose(0, 2, 1)).transpose(0, 2, 1)  # symmetric S: (K, 10, 7)
    x = x + np.einsum("kij,kj->ki", gain, innov)
    x[:, 3] = wrap_angle(x[:, 3])
    ikh = np.repeat(np.eye(STATE_DIM)[None], x.shape[0], axis=0)
    ikh[:, :, :MEAS_DIM] -= gain
    p = ikh @ p @ ikh.transpose(0, 2, 1) + gain @ R @ gain.transpose(0, 2, 1)
    return x, p


def state_boxes(x: np.ndarray) -> np.ndarray:
    """Boxes (T, 7) in (x, y, z, l, w, h, yaw) order from states (T, 10)."""
    return x[:, :MEAS_DIM][:, MEAS_TO_BOX]
