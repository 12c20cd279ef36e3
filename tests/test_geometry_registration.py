"""Registration is repeatable to the bit: point-to-plane ICP of two real KITTI scans gives the same
transform every time (open3d runs single-threaded, stages.geometry.open3d_runtime). And on a spinning
LiDAR's rings the point-to-point objective is pulled toward zero translation, the point-to-plane one is not."""

from __future__ import annotations

import numpy as np
import pytest
from real_data import REAL, needs

from stages.geometry.registration import (
    RegistrationConfig,
    register,
    register_point_to_plane,
    register_point_to_point,
    target_with_normals,
)
from stages.ingest.folder import read_scan_file

SCANS = REAL / "kitti_odometry_scans"


@needs(SCANS / "000000.bin", SCANS / "000001.bin")
def test_point_to_plane_icp_of_real_scans_gives_the_same_bytes_every_run() -> None:
    source = read_scan_file(SCANS / "000001.bin")[:, :3]
    target = read_scan_file(SCANS / "000000.bin")[:, :3]
    config = RegistrationConfig()
    results = []
    for _ in range(4):  # with open3d's thread pool these differed in the last bits on most runs
        coarse = register_point_to_point(source, target, config)
        results.append(register_point_to_plane(source, target_with_normals(target, config), config, coarse))
    assert all(r.tobytes() == results[0].tobytes() for r in results[1:])
    rotation = results[0][:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-9)
    step = np.linalg.norm(results[0][:3, 3])
    assert 0.1 < step < 2.0  # KITTI odometry 00 between frames 0 and 1 (10 Hz): the car moves ~1 m or less


def _ring_scan(sensor_x: float) -> np.ndarray:
    """A 32-ring, 512-column spinning LiDAR at (sensor_x, 0, 0) in a street, (K, 3) metres in its own frame.

    Ray-cast by hand: flat ground 1.73 m below the sensor, facades at y = +-8 m (7 m long, 3 m gaps), and
    1 m-wide posts every 3 m at y = +-5 m whose faces look along the street (they fix the translation)."""
    elevation = np.radians(np.linspace(-25.0, 3.0, 32))[:, None]
    azimuth = np.radians(np.arange(512) * 360.0 / 512)[None, :]
    rays = np.stack(np.broadcast_arrays(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                        np.sin(elevation)), -1).reshape(-1, 3)
    hit = np.full(len(rays), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        ground = -1.73 / rays[:, 2]
        hit = np.where(rays[:, 2] < 0, ground, hit)
        for side in (-8.0, 8.0):
            wall = side / rays[:, 1]
            on = (wall > 0) & (np.mod(sensor_x + wall * rays[:, 0], 10.0) < 7.0) & (np.abs(wall * rays[:, 2]) < 4.0)
            hit = np.where(on & (wall < hit), wall, hit)
        for post_x in np.arange(-40.0, 60.0, 3.0):
            face = (post_x - sensor_x) / rays[:, 0]
            on = (face > 0) & (np.abs(np.abs(face * rays[:, 1]) - 5.0) < 0.5) & (face * rays[:, 2] > -1.73)
            hit = np.where(on & (face < hit), face, hit)
    keep = hit < 60.0
    return rays[keep] * hit[keep, None]


def test_point_to_plane_recovers_the_ego_translation_that_point_to_point_underestimates() -> None:
    # the sensor drives 0.6 m along x between the scans (6 m/s at 10 Hz): the first scan's points map into the
    # second's frame by x - 0.6. The ground rings sit at the same radii around the sensor in both scans, so
    # matching points to points pulls the estimate toward no motion; matching them to planes does not.
    earlier, later = _ring_scan(0.0), _ring_scan(0.6)
    point = register(earlier, later, RegistrationConfig(objective="point-to-point"))
    plane = register(earlier, later, RegistrationConfig(objective="point-to-plane"))
    assert register(earlier, later, RegistrationConfig()).tobytes() == point.tobytes()  # the default is the paper's
    assert -plane[0, 3] == pytest.approx(0.6, rel=0.05) and abs(plane[1, 3]) < 0.02 and abs(plane[2, 3]) < 0.02
    assert -point[0, 3] < 0.8 * 0.6  # measured: 0.366 m, 39% short
