"""The terrain world (`bench-world`): the ray caster meets the height field exactly, the car body takes the
road's pitch and roll, everything stands on the ground, and the ego keeps moving."""

from __future__ import annotations

import numpy as np
import pytest

from stages.geometry.poses import rpy_to_rotation
from stages.simulate.config import StreetParams, TerrainParams, preset_params
from stages.simulate.drive import build_world, dynamic_primitives, labelled_objects
from stages.simulate.kitti_format import VELO_HEIGHT
from stages.simulate.raycast import GROUND_HIT, Primitives, boxes, cast_scan, ray_directions
from stages.simulate.terrain import WHEELBASE, Terrain, build_terrain, distance_to_street_lines_of, drape

STREETS = StreetParams(grid_half_size=2, lanes_per_direction=1, parking_width=2.2, sidewalk_width=3.5)
NOTHING = Primitives(np.zeros(0, np.int8), np.zeros((0, 7)), np.zeros(0, np.float32))


@pytest.fixture(scope="module")
def terrain() -> Terrain:
    """A rough, steep terrain (6% grades, 3 cm roughness) so that the marching is put to the test."""
    params = TerrainParams(grade=0.06, roughness_m=0.03)
    return build_terrain(params, STREETS, np.random.default_rng(3))


def sensor_pose(terrain: Terrain, xy: tuple[float, float], yaw: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rpy_to_rotation(0.01, -0.02, yaw)[0]
    pose[:2, 3] = xy
    pose[2, 3] = float(terrain.height(np.array(xy))) + VELO_HEIGHT
    return pose


def test_every_ground_return_lies_on_the_height_field(terrain: Terrain) -> None:
    elevations = np.linspace(2.0, -24.8, 32)
    dirs = ray_directions(elevations, 256)
    pose = sensor_pose(terrain, (3.0, 40.0), 0.3)  # beside a curb, within a block's reach
    ranges, hit, _ = cast_scan(NOTHING, pose, dirs, elevations, 80.0, terrain=terrain)
    ground = hit == GROUND_HIT
    assert ground.mean() > 0.5
    points = pose[:3, 3] + (dirs @ pose[:3, :3].T)[ground] * ranges[ground][:, None]
    gap = np.abs(points[:, 2] - terrain.height(points[:, :2]))
    # exact to the bisection tolerance, except on the curb's riser (where the height jumps)
    riser = np.abs(distance_to_street_lines_of(terrain.block_size, points[:, :2]) - terrain.road_half_width) < 1e-3
    assert np.all(gap[~riser] < 1e-3)
    assert np.all(points[riser, 2] <= terrain.height(points[riser, :2]) + 1e-3)


def test_marching_finds_the_first_crossing_of_a_dense_walk(terrain: Terrain) -> None:
    elevations = np.linspace(-1.0, -24.8, 24)
    dirs = ray_directions(elevations, 64)
    pose = sensor_pose(terrain, (-20.0, 4.0), 2.0)
    ranges, _, _ = cast_scan(NOTHING, pose, dirs, elevations, 80.0, terrain=terrain)
    world_dirs = (dirs @ pose[:3, :3].T).reshape(-1, 3)
    t = np.arange(0.0, 80.0, 0.005)
    for d, r in zip(world_dirs[::7], ranges.reshape(-1)[::7], strict=True):
        walk = pose[:3, 3] + t[:, None] * d
        below = np.flatnonzero(walk[:, 2] <= terrain.height(walk[:, :2]))
        expected = t[below[0]] if len(below) else np.inf
        assert r == pytest.approx(expected, abs=0.01) or (np.isinf(r) and np.isinf(expected))


def test_a_flat_terrain_gives_the_plane() -> None:
    flat = Terrain(waves=np.zeros((0, 4)), block_size=90.0, road_half_width=5.7, crown=0.0, curb=0.0)
    elevations = np.linspace(2.0, -24.8, 16)
    dirs = ray_directions(elevations, 64)
    pose = np.eye(4)
    pose[2, 3] = VELO_HEIGHT
    plane, plane_hit, _ = cast_scan(NOTHING, pose, dirs, elevations, 80.0)
    field, field_hit, _ = cast_scan(NOTHING, pose, dirs, elevations, 80.0, terrain=flat)
    assert np.array_equal(plane_hit, field_hit)
    near = np.isfinite(plane) & (plane < 80.0)
    assert np.allclose(plane[near], field[near], atol=1e-3)


def test_body_attitude_follows_the_slope_and_the_cross_slope() -> None:
    slope = 0.05  # one long wave: near its zero crossing a plane rising 5% to the east
    k = 2 * np.pi / 5000.0
    hill = Terrain(waves=np.array([[k, 0.0, slope / k, 0.0]]), block_size=1e6, road_half_width=1.0, crown=0.0,
                   curb=0.0)
    xy = np.array([[0.0, 0.0], [0.0, 0.0]])
    roll, pitch, height = hill.body_attitude(xy, np.array([0.0, np.pi / 2]))
    # heading east (uphill): nose up = negative pitch; heading north: the right side (east) is higher
    assert pitch[0] == pytest.approx(-np.arctan(slope), rel=1e-3) and abs(roll[0]) < 1e-9
    assert roll[1] == pytest.approx(-np.arctan(slope), rel=1e-3) and abs(pitch[1]) < 1e-9
    assert height[0] == pytest.approx(0.0, abs=1e-9)
    assert WHEELBASE > 2.0


def test_drape_raises_objects_onto_the_ground_and_founds_the_standing_ones(terrain: Terrain) -> None:
    building = boxes(np.array([[20.0, 20.0, 5.0]]), np.array([[10.0, 8.0, 10.0]]), np.zeros(1), np.ones(1))
    balcony = boxes(np.array([[20.0, 15.0, 4.0]]), np.array([[2.0, 1.0, 0.5]]), np.zeros(1), np.ones(1))
    draped = drape(Primitives.concat([building, balcony]), terrain, ground_level=0.15)
    lift = terrain.smooth_height(np.array([[20.0, 20.0], [20.0, 15.0]]))
    top = draped.params[:, 2] + draped.params[:, 5]
    assert top == pytest.approx([10.0 + lift[0], 4.25 + lift[1]])
    bottom = draped.params[:, 2] - draped.params[:, 5]
    assert bottom[0] == pytest.approx(lift[0] - 1.0) and bottom[1] == pytest.approx(3.75 + lift[1])


@pytest.fixture(scope="module")
def world():
    params = preset_params("bench-world").model_copy(update={"frames_per_drive": 30})
    return build_world(params, 1)


def test_bench_world_stands_on_its_terrain(world) -> None:
    terrain, motion = world.terrain, world.traffic.motion
    assert terrain is not None
    # the ego's sensor rides VELO_HEIGHT above the road under its wheels, tilted by the road
    assert world.velo_poses[:, 2, 3] == pytest.approx(VELO_HEIGHT + terrain.body_attitude(
        motion.xy[0], motion.yaw[0])[2])
    assert np.ptp(world.velo_poses[:, 2, 3]) > 0.0 and np.abs(world.pitch).max() > 1e-3
    # labelled boxes start on the ground under them
    for obj in labelled_objects(world)[:20]:
        bottom = obj.centers[:, 2] - obj.size[2] / 2
        assert bottom == pytest.approx(terrain.height(obj.centers[:, :2]), abs=0.02)
    prims, owner = dynamic_primitives(world, 10)
    assert len(prims) == len(owner)


def test_default_presets_have_flat_ground() -> None:
    assert preset_params("tiny").terrain is None and preset_params("kitti-like").terrain is None


def test_the_bench_world_ego_keeps_moving() -> None:
    params = preset_params("bench-world")
    speeds = np.concatenate([build_world(params, n).traffic.motion.v[0] for n in (1, 2)])
    assert np.mean(speeds > 0.5) >= 0.8
