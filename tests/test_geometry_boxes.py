"""Box corners, rotated BEV / 3D IoU (hand-computed cases and a sampling check) and frame transforms."""

import numpy as np
import pytest

from stages.geometry.boxes import (
    bev_corners,
    bev_intersection_pairs,
    box_corners,
    iou_3d,
    iou_bev,
    relative_pose,
    transform_boxes,
    wrap_angle,
)


def box(x=0.0, y=0.0, z=0.0, l=4.0, w=2.0, h=2.0, yaw=0.0):
    return np.array([[x, y, z, l, w, h, yaw]])


def test_corners_of_rotated_box():
    corners = bev_corners(box(1.0, 2.0, l=4.0, w=2.0, yaw=np.pi / 2))[0]
    expected = np.array([[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]])
    np.testing.assert_allclose(corners, expected, atol=1e-12)
    c3 = box_corners(box(z=1.0, h=2.0))[0]
    np.testing.assert_allclose(c3[:4, 2], 0.0)
    np.testing.assert_allclose(c3[4:, 2], 2.0)


def test_iou_hand_computed_cases():
    a = box()
    assert iou_3d(a, a)[0, 0] == pytest.approx(1.0, abs=1e-12)
    # shifted 1 m along x: overlap 3 x 2 of 8 + 8 - 6
    assert iou_bev(a, box(x=1.0))[0, 0] == pytest.approx(6 / 10, abs=1e-12)
    # crossed at 90 degrees: overlap 2 x 2
    assert iou_bev(a, box(yaw=np.pi / 2))[0, 0] == pytest.approx(4 / 12, abs=1e-12)
    # square rotated 45 degrees inside a square: intersection is an octagon
    s = box(l=2.0, w=2.0)
    r = box(l=2.0, w=2.0, yaw=np.pi / 4)
    octagon = 8 * (np.sqrt(2) - 1)  # area of the regular octagon of inradius 1
    assert bev_intersection_pairs(s, r)[0] == pytest.approx(octagon, abs=1e-12)
    # half height overlap in z halves the intersection volume
    assert iou_3d(a, box(z=1.0))[0, 0] == pytest.approx(8 / (16 + 16 - 8), abs=1e-12)
    # far apart and heading flip (same box) cases
    assert iou_3d(a, box(x=50.0))[0, 0] == 0.0
    assert iou_3d(a, box(yaw=np.pi))[0, 0] == pytest.approx(1.0, abs=1e-12)


def test_iou_matches_point_sampling():
    rng = np.random.default_rng(3)
    n = 12
    a = np.c_[rng.uniform(-2, 2, (n, 3)), rng.uniform(1, 4, (n, 3)), rng.uniform(-np.pi, np.pi, n)]
    b = np.c_[rng.uniform(-2, 2, (n, 3)), rng.uniform(1, 4, (n, 3)), rng.uniform(-np.pi, np.pi, n)]
    inter = bev_intersection_pairs(a, b)
    grid = np.stack(np.meshgrid(np.linspace(-6, 6, 601), np.linspace(-6, 6, 601)), -1).reshape(-1, 2)
    cell = (12 / 600) ** 2
    for k in range(n):
        inside = [_inside(grid, bb[k]) for bb in (a, b)]
        assert inter[k] == pytest.approx((inside[0] & inside[1]).sum() * cell, abs=0.15)
    matrix = iou_bev(a, b)
    assert matrix.shape == (n, n)
    np.testing.assert_allclose(np.diag(matrix), inter / (a[:, 3] * a[:, 4] + b[:, 3] * b[:, 4] - inter))


def _inside(points, b):
    c, s = np.cos(b[6]), np.sin(b[6])
    d = points - b[:2]
    u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return (np.abs(u) <= b[3] / 2) & (np.abs(v) <= b[4] / 2)


def test_empty_inputs():
    assert iou_3d(np.zeros((0, 7)), box()).shape == (0, 1)
    assert iou_bev(box(), np.zeros((0, 7))).shape == (1, 0)
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        iou_3d(np.zeros((2, 6)), box())


def test_transform_round_trip_between_frames():
    def pose(yaw, t):
        p = np.eye(4)
        p[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        p[:3, 3] = t
        return p

    pose_a, pose_b = pose(0.3, [10.0, -2.0, 0.5]), pose(-1.1, [3.0, 4.0, 0.0])
    boxes = np.array([[5.0, 1.0, 0.2, 4.0, 1.8, 1.5, 0.4], [-3.0, 7.0, -0.1, 3.5, 1.7, 1.4, -2.9]])
    in_b = transform_boxes(boxes, relative_pose(pose_a, pose_b))
    # world positions agree
    world_a = boxes[:, :3] @ pose_a[:3, :3].T + pose_a[:3, 3]
    world_b = in_b[:, :3] @ pose_b[:3, :3].T + pose_b[:3, 3]
    np.testing.assert_allclose(world_a, world_b, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(in_b[:, 6] - boxes[:, 6] - (0.3 + 1.1)), 0.0, atol=1e-12)
    back = transform_boxes(in_b, relative_pose(pose_b, pose_a))
    np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(back[:, 6] - boxes[:, 6]), 0.0, atol=1e-12)
