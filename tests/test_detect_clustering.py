"""The label-free clustering detector: rectangle fits on known geometry, and the cars of a simulated scan."""

from __future__ import annotations

import numpy as np
import pytest

from stages.detect.clustering import (
    ClusteringConfig,
    ClusteringDetector,
    classify,
    fit_rectangle,
    grow_away_from_sensor,
)
from stages.geometry.boxes import iou_3d
from stages.simulate.config import preset_params
from stages.simulate.drive import build_world, labelled_objects, render_scan

FRAME = 10


def _l_shape(cx: float, cy: float, length: float, width: float, yaw: float, step: float = 0.1) -> np.ndarray:
    """Points (P, 2) on two adjacent sides of a rectangle (what a LiDAR sees of a car's corner)."""
    along = np.arange(-length / 2, length / 2 + 1e-9, step)
    across = np.arange(-width / 2, width / 2 + 1e-9, step)
    local = np.r_[np.c_[along, np.full_like(along, -width / 2)], np.c_[np.full_like(across, -length / 2), across]]
    c, s = np.cos(yaw), np.sin(yaw)
    return local @ np.array([[c, s], [-s, c]]) + [cx, cy]


@pytest.mark.parametrize("method", ["l-shape", "min-area"])
def test_rectangle_fit_recovers_a_rotated_rectangle(method):
    rect = fit_rectangle(_l_shape(10.0, 5.0, 4.0, 1.8, np.deg2rad(30.0)), method, step_deg=1.0)
    np.testing.assert_allclose(rect[:4], [10.0, 5.0, 4.0, 1.8], atol=0.02)
    assert rect[4] == pytest.approx(np.deg2rad(30.0), abs=1e-6)


def test_growing_keeps_the_side_that_faces_the_sensor():
    # a 2 m x 1 m footprint at x = 10 m, heading +x: the sensor (origin) sees its -x end
    grown = grow_away_from_sensor(np.array([10.0, 0.0, 2.0, 1.0, 0.0]), (4.0, 1.8))
    np.testing.assert_allclose(grown, [11.0, 0.0, 4.0, 1.8, 0.0], atol=1e-12)
    # the near end stays at x = 9 m: 11 - 4 / 2
    assert grown[0] - grown[2] / 2 == pytest.approx(9.0)


def test_a_thin_face_square_to_the_line_of_sight_is_a_car_rear():
    config = ClusteringConfig()
    # 1.6 m wide, 0.1 m deep, 25 m straight ahead, face across the line of sight
    rule, rect = classify(1.5, np.array([25.0, 0.0, 1.6, 0.1, np.pi / 2]), config)
    assert rule.name == "Car"
    np.testing.assert_allclose(rect, [25.0, 0.0, 0.1, 1.6, 0.0], atol=1e-12)
    # the same face seen along its length (the sensor looks along the face) is no car rear
    assert classify(1.5, np.array([25.0, 0.0, 1.6, 0.1, 0.0]), config)[0].name == "Cyclist"
    # too tall for any class (a wall)
    assert classify(3.5, np.array([25.0, 0.0, 4.0, 0.3, 0.0]), config) is None


def _cars_and_detections(drive: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame FRAME of a tiny drive: (cars with >= 20 points within 40 m (C, 7), every car seen (A, 7),
    car detections (D, 7)), all in the sensor frame."""
    params = preset_params("tiny")
    world = build_world(params, drive)
    points, owner, _ = render_scan(world, FRAME, params.sensor, np.random.default_rng(0))
    inv = np.linalg.inv(world.velo_poses[FRAME])
    cars, all_cars = [], []
    for obj in labelled_objects(world):
        centre = inv[:3, :3] @ obj.centers[FRAME] + inv[:3, 3]
        heading = inv[:3, :3] @ [np.cos(obj.yaws[FRAME]), np.sin(obj.yaws[FRAME]), 0.0]
        seen = int((owner == obj.track_id).sum())
        box = np.r_[centre, obj.size, np.arctan2(heading[1], heading[0])]
        if obj.category == "Car" and seen > 0:
            all_cars.append(box)
        if obj.category == "Car" and seen >= 20 and np.hypot(*centre[:2]) < 40.0:
            cars.append(box)
    found = ClusteringDetector().detect(points)
    assert ((found.scores > 0) & (found.scores < 1)).all()
    return np.array(cars), np.array(all_cars), found.boxes[np.array(found.categories) == "Car"]


def test_clustering_detector_boxes_the_cars_of_simulated_scans():
    best, false = [], 0
    for drive in range(3):
        cars, all_cars, boxes = _cars_and_detections(drive)
        best += list(iou_3d(cars, boxes).max(axis=1))
        near = np.hypot(boxes[:, 0], boxes[:, 1]) < 40.0
        false += int((near & (iou_3d(all_cars, boxes).max(axis=0) < 0.1)).sum())
    best = np.array(best)
    assert best.size >= 6  # parked and moving cars in view
    # most cars are boxed well (7 of 10 at IoU >= 0.5 on the traffic simulator once hand-versioned "2");
    # partly hidden moving ones (a rear seen end-on) at least overlap, as the false-car rule below counts it
    assert (best >= 0.5).mean() >= 0.6 and best.min() >= 0.1, best
    assert false <= 6  # at most two false cars per scan within 40 m (bushes and fences of the cluttered scenes: 5 in 3 scans)
