"""3D boxes: corners, rotated bird's-eye-view and 3D IoU, and transforms between sensor frames.

A box is a row (x, y, z, l, w, h, yaw): centre (z is the box CENTRE), length along the heading,
width, height, heading about +z; metres and radians, in some sensor frame. Arrays of boxes are
float64 of shape (N, 7).

The IoU is exact for rotated rectangles and fully vectorized: for every candidate pair the
intersection polygon is the convex set of (corners of A inside B) + (corners of B inside A) +
(edge/edge crossings); its vertices are ordered by angle around their mean and the area comes from
the shoelace formula. Pairs whose circumscribed circles do not touch are skipped.
"""

from __future__ import annotations

import numpy as np

BOX_DIM = 7
_EPS = 1e-9
# corner signs (length, width) in counter-clockwise order
_CORNER_SIGNS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
_NEXT_CORNER = np.array([1, 2, 3, 0])
_NEXT_VERTEX = np.r_[1:24, 0]  # 24 candidate vertices of an intersection polygon, cyclic


def check_boxes(boxes: np.ndarray, name: str = "boxes") -> np.ndarray:
    """Return `boxes` as a float64 (N, 7) array; raise ValueError naming `name` if the shape is wrong."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, BOX_DIM)
    if arr.ndim != 2 or arr.shape[1] != BOX_DIM:
        raise ValueError(f"{name}: expected shape (N, 7) (x, y, z, l, w, h, yaw), got {arr.shape}")
    return arr


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles (radians) into [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """Ground-plane corners of boxes (N, 7) -> (N, 4, 2), counter-clockwise, metres."""
    boxes = check_boxes(boxes)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    dl = _CORNER_SIGNS[None, :, 0] * boxes[:, 3:4]  # (N, 4) offsets along the heading
    dw = _CORNER_SIGNS[None, :, 1] * boxes[:, 4:5]  # (N, 4) offsets across it
    x = boxes[:, 0:1] + c[:, None] * dl - s[:, None] * dw
    y = boxes[:, 1:2] + s[:, None] * dl + c[:, None] * dw
    return np.stack([x, y], axis=-1)


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """3D corners of boxes (N, 7) -> (N, 8, 3): four bottom corners (counter-clockwise), then four top."""
    boxes = check_boxes(boxes)
    bev = bev_corners(boxes)
    bottom = (boxes[:, 2] - boxes[:, 5] / 2.0)[:, None, None] * np.ones((1, 4, 1))
    top = (boxes[:, 2] + boxes[:, 5] / 2.0)[:, None, None] * np.ones((1, 4, 1))
    return np.concatenate([np.concatenate([bev, bottom], -1), np.concatenate([bev, top], -1)], axis=1)


def _inside(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Mask of points (P, K, 2) inside the ground rectangles of boxes (P, 7) -> (P, K) bool."""
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    dx = points[..., 0] - boxes[:, 0:1]
    dy = points[..., 1] - boxes[:, 1:2]
    u = c * dx + s * dy
    v = -s * dx + c * dy
    tol = _EPS * (1.0 + boxes[:, 3:4])
    return (np.abs(u) <= boxes[:, 3:4] / 2.0 + tol) & (np.abs(v) <= boxes[:, 4:5] / 2.0 + tol)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """z component of the cross product of 2-vectors (..., 2) x (..., 2) -> (...)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def bev_intersection_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Ground-plane intersection area of paired boxes (P, 7) and (P, 7) -> (P,) square metres."""
    boxes_a, boxes_b = check_boxes(boxes_a, "boxes_a"), check_boxes(boxes_b, "boxes_b")
    num = boxes_a.shape[0]
    if num == 0:
        return np.zeros(0)
    ca, cb = bev_corners(boxes_a), bev_corners(boxes_b)  # (P, 4, 2)
    in_a = _inside(cb, boxes_a)  # corners of B inside A: (P, 4)
    in_b = _inside(ca, boxes_b)
    # edges p + t r (of A) and q + u s (of B), all 4 x 4 combinations: (P, 4, 4, 2)
    p = ca[:, :, None, :]
    r = (ca[:, _NEXT_CORNER] - ca)[:, :, None, :]
    q = cb[:, None, :, :]
    s = (cb[:, _NEXT_CORNER] - cb)[:, None, :, :]
    denom = _cross(r, s)
    qp = q - p
    ok = np.abs(denom) > _EPS
    safe = np.where(ok, denom, 1.0)
    t = _cross(qp, s) / safe
    u = _cross(qp, r) / safe
    hit = ok & (t >= -_EPS) & (t <= 1 + _EPS) & (u >= -_EPS) & (u <= 1 + _EPS)
    crossings = (p + t[..., None] * r).reshape(num, 16, 2)
    points = np.concatenate([ca, cb, crossings], axis=1)  # (P, 24, 2)
    valid = np.concatenate([in_b, in_a, hit.reshape(num, 16)], axis=1)  # (P, 24)
    count = valid.sum(axis=1)
    centre = (points * valid[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = points - centre[:, None, :]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1)
    rel = rel[np.arange(num)[:, None], order]
    # vertices past the valid ones repeat the first one: they add nothing to the shoelace sum
    slot = np.arange(points.shape[1])[None, :]
    rel = np.where((slot < count[:, None])[..., None], rel, rel[:, :1, :])
    area = 0.5 * np.abs(_cross(rel, rel[:, _NEXT_VERTEX]).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def _candidate_pairs(boxes_a: np.ndarray, boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) whose circumscribed ground circles overlap: two (P,) int arrays."""
    radius_a = 0.5 * np.hypot(boxes_a[:, 3], boxes_a[:, 4])
    radius_b = 0.5 * np.hypot(boxes_b[:, 3], boxes_b[:, 4])
    dist2 = (boxes_a[:, None, 0] - boxes_b[None, :, 0]) ** 2 + (
        boxes_a[:, None, 1] - boxes_b[None, :, 1]
    ) ** 2
    return np.nonzero(dist2 < (radius_a[:, None] + radius_b[None, :]) ** 2)


def _overlap_matrices(boxes_a: np.ndarray, boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BEV intersection (N, M), z overlap (N, M) and candidate mask, computing only touching pairs."""
    area = np.zeros((boxes_a.shape[0], boxes_b.shape[0]))
    zlap = np.zeros_like(area)
    i, j = _candidate_pairs(boxes_a, boxes_b)
    if i.size:
        a, b = boxes_a[i], boxes_b[j]
        area[i, j] = bev_intersection_pairs(a, b)
        top = np.minimum(a[:, 2] + a[:, 5] / 2.0, b[:, 2] + b[:, 5] / 2.0)
        bottom = np.maximum(a[:, 2] - a[:, 5] / 2.0, b[:, 2] - b[:, 5] / 2.0)
        zlap[i, j] = np.maximum(top - bottom, 0.0)
    return area, zlap, area > 0


def iou_bev(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Rotated bird's-eye-view IoU of boxes (N, 7) against (M, 7) -> (N, M) in [0, 1]."""
    boxes_a, boxes_b = check_boxes(boxes_a, "boxes_a"), check_boxes(boxes_b, "boxes_b")
    inter, _, _ = _overlap_matrices(boxes_a, boxes_b)
    area_a = boxes_a[:, 3] * boxes_a[:, 4]
    area_b = boxes_b[:, 3] * boxes_b[:, 4]
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Rotated 3D IoU (yaw about +z) of boxes (N, 7) against (M, 7) -> (N, M) in [0, 1]."""
    boxes_a, boxes_b = check_boxes(boxes_a, "boxes_a"), check_boxes(boxes_b, "boxes_b")
    area, zlap, _ = _overlap_matrices(boxes_a, boxes_b)
    inter = area * zlap
    vol_a = boxes_a[:, 3] * boxes_a[:, 4] * boxes_a[:, 5]
    vol_b = boxes_b[:, 3] * boxes_b[:, 4] * boxes_b[:, 5]
    union = vol_a[:, None] + vol_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def relative_pose(pose_from: np.ndarray, pose_to: np.ndarray) -> np.ndarray:
    """4x4 transform taking sensor-frame coordinates of `pose_from` into the sensor frame of `pose_to`.

    Both poses map their sensor frame to the world (4x4, row-major, metres): result = inv(to) @ from.
    """
    return np.linalg.solve(np.asarray(pose_to, dtype=np.float64), np.asarray(pose_from, dtype=np.float64))


def transform_boxes(boxes: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a rigid 4x4 transform to boxes (N, 7) -> (N, 7).

    Centres are transformed exactly; the heading is the transformed heading vector projected onto
    the ground plane (exact for rotations about z); sizes are unchanged.
    """
    boxes = check_boxes(boxes)
    transform = np.asarray(transform, dtype=np.float64)
    rot, trans = transform[:3, :3], transform[:3, 3]
    out = boxes.copy()
    out[:, 0:3] = boxes[:, 0:3] @ rot.T + trans
    heading = np.stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), np.zeros(len(boxes))], axis=1) @ rot.T
    out[:, 6] = np.arctan2(heading[:, 1], heading[:, 0])
    return out


def boxes_to_frame(boxes: np.ndarray, poses: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
    """Move boxes (N, 7), each in the sensor frame of its own pose (N, 4, 4), into the frame of target_pose.

    Boxes sharing a pose are transformed together; result (N, 7).
    """
    boxes = check_boxes(boxes)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    out = boxes.copy()
    if boxes.shape[0] == 0:
        return out
    unique, inverse = np.unique(poses.reshape(len(poses), 16), axis=0, return_inverse=True)
    for k, pose in enumerate(unique.reshape(-1, 4, 4)):
        sel = inverse.reshape(-1) == k
        out[sel] = transform_boxes(boxes[sel], relative_pose(pose, target_pose))
    return out
