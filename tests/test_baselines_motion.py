"""Ego-motion baselines: motion algebra against hand-built trajectories, ICP against ground truth."""

import numpy as np
import pytest
from scan_world import STATIC_BOXES, cast_scan, sensor_poses
from scipy.spatial.transform import Rotation

from stages.baselines.icp import IcpConfig, pairwise_motions, scan_odometry
from stages.baselines.methods import MethodConfig, forecast_scans
from stages.baselines.motion import relative_motions, rigid_log_mean
from stages.baselines.scene_flow import SceneFlowConfig, cluster_motions
from stages.core.errors import InputError
from stages.geometry.ego_warp import average_motion, motion_powers, transform_points
from stages.geometry.rangemap import get_preset

SPEC = get_preset("tiny-32x512")


def rigid(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    m[:3, 3] = t
    return m


def test_relative_motion_of_a_constant_velocity_drive_is_constant_and_exact() -> None:
    poses = sensor_poses(6, 0.1, speed=10.0, yaw_rate=0.5)
    motions = relative_motions(poses)
    assert np.allclose(motions, motions[0], atol=1e-12)
    # a static world point seen from frame 5 is where D^2 takes it from frame 3
    world = np.array([[12.0, -3.0, 0.5]])
    in3 = transform_points(world, np.linalg.inv(poses[3]))
    in5 = transform_points(world, np.linalg.inv(poses[5]))
    assert np.allclose(transform_points(in3, motion_powers(average_motion(motions), 2)[1]), in5, atol=1e-9)


def test_average_motion_of_two_hand_made_motions() -> None:
    avg = average_motion(np.stack([rigid(0.1, (1.0, 0, 0)), rigid(0.3, (3.0, 2.0, 0))]))
    assert np.allclose(avg, rigid(0.2, (2.0, 1.0, 0.0)), atol=1e-12)


def test_rigid_log_mean_reproduces_the_total_motion() -> None:
    step = rigid(0.07, (0.9, 0.1, 0.02))
    total = np.linalg.matrix_power(step, 4)
    assert np.allclose(rigid_log_mean(total, 4), step, atol=1e-12)
    assert np.allclose(motion_powers(step, 3)[2], np.linalg.matrix_power(step, 3))


@pytest.fixture(scope="module")
def street_scans() -> tuple[list[np.ndarray], np.ndarray]:
    poses = sensor_poses(4, 0.1, speed=10.0, yaw_rate=0.3)
    rng = np.random.default_rng(0)
    return [cast_scan(p, STATIC_BOXES, SPEC, rng) for p in poses], poses


def test_icp_recovers_ground_truth_motion(street_scans) -> None:
    scans, poses = street_scans
    truth = relative_motions(poses)
    estimated = pairwise_motions(scans, IcpConfig())
    assert np.abs(estimated[:, :3, 3] - truth[:, :3, 3]).max() < 0.1
    odometry = scan_odometry(scans, IcpConfig())
    gt_odometry = np.linalg.inv(poses[0]) @ poses
    assert np.abs(odometry[:, :3, 3] - gt_odometry[:, :3, 3]).max() < 0.15


def test_every_baseline_returns_n_clouds_and_gt_ego_is_exact_for_static_points(street_scans) -> None:
    scans, poses = street_scans
    config = MethodConfig()
    for method in ("identity", "gt-ego", "align-icp", "est-ego", "sceneflow"):
        clouds = forecast_scans(method, scans[:3], poses[:3], 2, config)
        assert len(clouds) == 2 and all(c.shape == scans[2].shape for c in clouds)
    gt = forecast_scans("gt-ego", scans[:3], poses[:3], 1, config)[0]
    expected = transform_points(scans[2], np.linalg.inv(poses[3]) @ poses[2])
    assert np.allclose(gt, expected, atol=1e-6)


def test_cluster_flow_finds_the_moving_car() -> None:
    car = np.array([[10.0, -2.0, 0.0, 14.0, -0.2, 1.6]])
    pose = sensor_poses(1, 0.1, 0.0, 0.0)[0]
    rng = np.random.default_rng(1)
    previous = cast_scan(pose, np.vstack([STATIC_BOXES, car]), SPEC, rng)
    last = cast_scan(pose, np.vstack([STATIC_BOXES, car + [0.6, 0, 0, 0.6, 0, 0]]), SPEC, rng)
    _labels, motions = cluster_motions(last, previous, SceneFlowConfig(), IcpConfig())
    shifts = [m[:3, 3] for m in motions]
    assert any(abs(s[0] - 0.6) < 0.15 and abs(s[1]) < 0.1 for s in shifts)


def test_bad_baseline_input_raises() -> None:
    scan = np.ones((5, 3))
    with pytest.raises(InputError, match="unknown baseline"):
        forecast_scans("nope", [scan], np.eye(4)[None], 1, MethodConfig())
    with pytest.raises(InputError, match="at least 2 past frames"):
        forecast_scans("gt-ego", [scan], np.eye(4)[None], 1, MethodConfig())
    with pytest.raises(InputError, match="no points"):
        forecast_scans("identity", [np.zeros((0, 3))], np.eye(4)[None], 1, MethodConfig())
