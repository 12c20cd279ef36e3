"""Ray casting: hand-computed hits, conservative culling, and agreement with open3d's mesh ray caster."""

from __future__ import annotations

import numpy as np
import pytest
from simulate_meshes import open3d_ranges

from stages.simulate.config import SENSOR_PROFILES, hdl64_elevations_deg
from stages.simulate.raycast import (
    GROUND_HIT,
    NO_HIT,
    Primitives,
    boxes,
    cast_scan,
    cylinders,
    ray_directions,
    spheres,
)


def _single_ray(prims: Primitives, origin, direction) -> float:
    """Distance along one ray (a 1x1 'scan' pointing along `direction` from `origin`)."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    az, el = np.arctan2(d[1], d[0]), np.arcsin(d[2])
    pose = np.eye(4)
    pose[:3, 3] = origin
    # rotate the sensor so its single ray (azimuth pi for W=1, elevation 0) points along d
    yaw = az - np.pi
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[np.cos(el), 0, np.sin(el)], [0, 1, 0], [-np.sin(el), 0, np.cos(el)]])
    pose[:3, :3] = rz @ ry
    dirs = ray_directions(np.array([0.0]), 1)
    ranges, _, _ = cast_scan(prims, pose, dirs, np.array([0.0]), 500.0)
    return float(ranges[0, 0])


def test_hand_computed_hits():
    box = boxes(np.array([[10.0, 0.0, 1.0]]), np.array([[2.0, 4.0, 2.0]]), np.array([0.0]), np.array([0.5]))
    assert _single_ray(box, [0, 0, 1], [1, 0, 0]) == pytest.approx(9.0)
    rotated = boxes(np.array([[10.0, 0.0, 1.0]]), np.array([[2.0, 2.0, 2.0]]), np.array([np.pi / 4]), np.array([0.5]))
    assert _single_ray(rotated, [0, 0, 1], [1, 0, 0]) == pytest.approx(10.0 - np.sqrt(2.0))
    cyl = cylinders(np.array([[5.0, 5.0]]), np.array([0.0]), np.array([3.0]), np.array([1.0]), np.array([0.5]))
    assert _single_ray(cyl, [0, 5, 1], [1, 0, 0]) == pytest.approx(4.0)
    # from above, the ray enters through the top cap at z = 3
    assert _single_ray(cyl, [5, 5, 10], [0.01, 0, -1]) == pytest.approx(7.0 * np.sqrt(1 + 1e-4), rel=1e-9)
    sph = spheres(np.array([[0.0, 20.0, 2.0]]), np.array([3.0]), np.array([0.5]))
    assert _single_ray(sph, [0, 0, 2], [0, 1, 0]) == pytest.approx(17.0)
    assert _single_ray(sph, [0, 0, 2], [0, -1, 0]) == np.inf
    ground = Primitives.concat([box])
    # a ray 30 degrees down from 1.73 m meets the ground at 1.73 / sin(30 deg) = 3.46 m
    assert _single_ray(ground, [0, 0, 1.73], [-np.cos(np.pi / 6), 0, -np.sin(np.pi / 6)]) == pytest.approx(3.46)


def test_hdl64_elevations_match_the_real_sensor():
    el = np.array(hdl64_elevations_deg())
    assert len(el) == 64 and el[0] == pytest.approx(2.0) and el[-1] == pytest.approx(-24.8)
    spacing = -np.diff(el)
    assert spacing[:31] == pytest.approx(np.full(31, 1 / 3), abs=2e-3)  # upper block: 1/3 degree
    assert spacing[32:].min() > 0.5  # lower block: about 1/2 degree
    assert np.all(spacing > 0)


def _random_scene(rng: np.random.Generator) -> Primitives:
    n = 60
    b = boxes(np.c_[rng.uniform(-40, 40, (n, 2)), rng.uniform(0.5, 3, n)], rng.uniform(0.5, 8, (n, 3)),
              rng.uniform(-np.pi, np.pi, n), rng.uniform(0.1, 0.9, n))
    c = cylinders(rng.uniform(-40, 40, (20, 2)), np.zeros(20), rng.uniform(2, 8, 20), rng.uniform(0.1, 1.0, 20),
                  np.full(20, 0.4))
    s = spheres(np.c_[rng.uniform(-40, 40, (20, 2)), rng.uniform(2, 6, 20)], rng.uniform(0.5, 3, 20), np.full(20, 0.2))
    return Primitives.concat([b, c, s])


def _tilted_pose(rng: np.random.Generator) -> np.ndarray:
    a, b, c = rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-np.pi, np.pi)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = rz @ ry @ rx
    pose[:3, 3] = [rng.uniform(-3, 3), rng.uniform(-3, 3), 1.73]
    return pose


def test_scan_matches_open3d_mesh_ray_casting():
    rng = np.random.default_rng(7)
    prims = _random_scene(rng)
    sensor = SENSOR_PROFILES["tiny"]
    dirs = ray_directions(sensor.elevations_deg, sensor.azimuth_steps)
    pose = _tilted_pose(rng)
    ranges, hit, _ = cast_scan(prims, pose, dirs, np.array(sensor.elevations_deg), 1e4)
    reference = open3d_ranges(prims, pose[:3, 3], dirs.reshape(-1, 3) @ pose[:3, :3].T).reshape(ranges.shape)
    both = np.isfinite(ranges) & np.isfinite(reference)
    assert np.mean(np.isfinite(ranges) == np.isfinite(reference)) > 0.999
    close = np.abs(ranges[both] - reference[both]) < 5e-3
    assert close.mean() > 0.998, f"{(~close).sum()} of {both.sum()} rays disagree"
    assert set(np.unique(hit)) >= {GROUND_HIT} and NO_HIT in hit


def test_culling_is_exact():
    """The footprint culling never loses a hit: same result as testing every ray against every primitive."""
    rng = np.random.default_rng(3)
    prims = _random_scene(rng)
    sensor = SENSOR_PROFILES["hdl64"]
    dirs = ray_directions(sensor.elevations_deg, 400)
    elevations = np.array(sensor.elevations_deg)
    for _ in range(3):
        pose = _tilted_pose(rng)
        ranges, hit, touched = cast_scan(prims, pose, dirs, elevations, 1e4)
        brute, brute_hit, brute_touched = cast_scan(prims, pose, dirs, elevations, 1e4, cull=False)
        assert np.array_equal(hit, brute_hit)
        assert np.array_equal(ranges, brute)
        assert np.array_equal(touched, brute_touched)
