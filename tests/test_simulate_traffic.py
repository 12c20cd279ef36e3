"""Streets and traffic: lane geometry, smooth bounded motion, no interpenetration, realistic sizes."""

from __future__ import annotations

import numpy as np
import pytest

from stages.simulate.config import StreetParams, preset_params
from stages.simulate.drive import build_world
from stages.simulate.roads import Path, lane_offset, plan_route, road_half_width
from stages.simulate.scene import CAR_HEIGHT, CAR_LENGTH, CAR_WIDTH
from stages.simulate.traffic import rect_overlap


@pytest.fixture(scope="module")
def worlds():
    """Three 12-second tiny worlds (120 frames at 10 Hz)."""
    params = preset_params("tiny").model_copy(update={"frames_per_drive": 120})
    return [build_world(params, n) for n in (1, 2, 3)]


def test_rect_overlap_hand_cases():
    half = np.array([2.0, 1.0])
    assert rect_overlap(np.zeros(2), 0.0, half, np.array([3.9, 0.0]), 0.0, half)
    assert not rect_overlap(np.zeros(2), 0.0, half, np.array([4.1, 0.0]), 0.0, half)
    assert not rect_overlap(np.zeros(2), 0.0, half, np.array([0.0, 2.1]), 0.0, half)
    # rotated by 90 degrees, a box 3.05 m away along x reaches 2 + 1 = 3 m: apart
    assert not rect_overlap(np.zeros(2), 0.0, half, np.array([3.05, 0.0]), np.pi / 2, half)
    # at 45 degrees its corner reaches (2 + 1) / sqrt(2) + 2 = 4.12 m along x
    assert rect_overlap(np.zeros(2), 0.0, half, np.array([4.0, 0.0]), np.pi / 4, half)


def test_route_follows_lanes_and_changes_lane():
    streets = StreetParams()
    rng = np.random.default_rng(1)  # this seed goes straight at the first junction
    path = plan_route(streets, rng, (0, 0), 0, 0.0, 0, 60.0, lane_change_probability=1.0)
    first_block = path.xy[(path.xy[:, 0] > 0) & (path.xy[:, 0] < 70)]
    lateral = -first_block[:, 1]  # eastbound traffic drives right of y = 0, at negative y
    assert lateral.min() == pytest.approx(lane_offset(streets, 0), abs=1e-6)
    assert lateral.max() == pytest.approx(lane_offset(streets, 1), abs=1e-6)
    assert np.all(np.diff(path.s) > 0) and np.max(np.diff(path.s)) < 0.3
    assert np.max(np.abs(path.curvature)) < 1.0 / 6.0 + 1e-3


def test_speed_limit_brakes_into_turns_and_stops_at_the_end():
    arc = np.linspace(0, np.pi / 2, 200)
    xy = np.concatenate([np.c_[np.linspace(-200, 0, 800), np.full(800, -6.0)],
                         np.c_[6 * np.sin(arc), -6 * np.cos(arc)][1:], np.c_[np.full(800, 6.0), np.linspace(0, 100, 800)][1:]])
    path = Path.from_points(xy)
    limit = path.speed_limit(15.0)
    assert limit[0] == pytest.approx(15.0)
    in_turn = (path.xy[:, 0] > 0.5) & (path.xy[:, 1] < -0.5)
    assert limit[in_turn].max() <= np.sqrt(2.0 * 6.0) * 1.01  # 2 m/s^2 lateral on a 6 m radius
    assert limit[-1] == 0.0
    assert np.max(-np.diff(limit ** 2) / np.diff(path.s)) <= 2 * 1.5 + 1e-6  # brakes at <= 1.5 m/s^2


def _car_indices(world):
    return [i for i, a in enumerate(world.traffic.agents) if a.category == "Car"]


def test_motion_is_smooth(worlds):
    for world in worlds:
        m, dt = world.traffic.motion, world.times[1] - world.times[0]
        accel = np.diff(m.v, axis=1) / dt
        assert np.all(accel >= -6.0 - 1e-6) and np.all(accel <= 2.0 + 1e-6)
        velocity = np.diff(m.xy, axis=1) / dt
        accel_vec = np.linalg.norm(np.diff(velocity, axis=1) / dt, axis=-1)
        assert accel_vec.max() < 8.0, "position jumps: acceleration above 8 m/s^2"
        yaw_rate = np.abs(np.diff(m.yaw, axis=1)) / dt
        assert yaw_rate.max() < 1.0, "yaw rate above 1 rad/s"
        assert np.all(m.v >= 0) and np.all(m.v <= 14.5)


def test_traffic_brakes_turns_and_moves(worlds):
    braked = turned = moved = 0
    for world in worlds:
        m, dt = world.traffic.motion, world.times[1] - world.times[0]
        for i in _car_indices(world):
            accel = np.diff(m.v[i]) / dt
            braked += bool(accel.min() < -0.5)
            turned += bool(abs(m.yaw[i, -1] - m.yaw[i, 0]) > np.pi / 3)
            moved += bool(m.s[i, -1] - m.s[i, 0] > 30.0)
    assert braked >= 3 and turned >= 1 and moved >= 10


def test_no_interpenetration(worlds):
    for world in worlds:
        agents, m = world.traffic.agents, world.traffic.motion
        half = [a.size[:2] / 2 for a in agents]
        for i in range(len(agents)):
            for j in range(i + 1, len(agents)):
                assert not rect_overlap(m.xy[i], m.yaw[i], half[i], m.xy[j], m.yaw[j], half[j]).any(), (i, j)
            for car in world.static.parked:
                assert not rect_overlap(m.xy[i], m.yaw[i], half[i], car.xy, np.float64(car.yaw), car.size[:2] / 2).any()


def test_sizes_are_realistic(worlds):
    for world in worlds:
        sizes = [a.size for a in world.traffic.agents[1:] if a.category == "Car"] + [c.size for c in world.static.parked]
        sizes = np.array(sizes)
        assert len(sizes) > 10
        for k, (lo, hi) in enumerate((CAR_LENGTH, CAR_WIDTH, CAR_HEIGHT)):
            assert np.all((sizes[:, k] >= lo) & (sizes[:, k] <= hi))
        peds = np.array([a.size for a in world.traffic.agents if a.category == "Pedestrian"])
        assert len(peds) > 0 and np.all((peds[:, 2] >= 1.5) & (peds[:, 2] <= 1.9))


def test_pedestrians_stay_on_sidewalks(worlds):
    streets = preset_params("tiny").streets
    rh, sw = road_half_width(streets), streets.sidewalk_width
    for world in worlds:
        m = world.traffic.motion
        for i, agent in enumerate(world.traffic.agents):
            if agent.category != "Pedestrian":
                continue
            assert agent.base_z == streets.curb_height
            offset = np.abs(m.xy[i] - np.round(m.xy[i] / streets.block_size) * streets.block_size)
            to_street = offset.min(axis=1)  # distance to the nearest street centre line
            assert np.all((to_street >= rh + 1.0) & (to_street <= rh + sw - 0.5))
