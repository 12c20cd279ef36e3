"""One simulated drive: the world (static streets + traffic), the ego sensor poses, the scans and the labels.

`build_world` is deterministic in (params, drive number); `render_scan` and `drive_tracklets` turn it into
what a Velodyne-equipped car would record. `simulate_drive` does all of it in memory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import datetime, timedelta

import numpy as np

from stages.core.kitti_tracklets import Tracklet
from stages.geometry.poses import (
    lat_to_scale,
    latlon_to_mercator,
    mercator_to_latlon,
    poses_to_oxts_fields,
    rpy_to_rotation,
    velo_poses_to_imu,
)
from stages.simulate.config import SensorProfile, SimulateParams, drive_seed
from stages.simulate.kitti_format import VELO_HEIGHT, t_velo_imu
from stages.simulate.raycast import GROUND_HIT, Primitives, cast_scan, cylinders, ray_directions
from stages.simulate.roads import plan_route
from stages.simulate.scene import StaticScene, build_static_scene, car_primitives, cyclist_primitives
from stages.simulate.terrain import Terrain, build_terrain, drape
from stages.simulate.traffic import (
    SIM_STEP,
    WARMUP_S,
    Traffic,
    body_attitude,
    simulate_traffic,
    street_network,
    with_major_street,
)

GRAVITY = 9.81
ORIGIN_ALTITUDE = 115.0
"""Altitude (m) of the road at the world origin."""


@dataclass(frozen=True)
class World:
    """Everything of one drive before sensing: frame times (F,) s, the static scene, the traffic (agent 0 =
    ego) and the ego's IMU->world and Velodyne->world poses (F,4,4), body roll and pitch (F,) radians, and
    the terrain (None: the flat plane z = 0).

    The Velodyne sits level on the car body, VELO_HEIGHT above the road at the ego's path point (on a
    terrain: above the mean height under its wheels); the IMU is where KITTI's calibration puts it
    relative to the Velodyne (so its attitude carries the rig's tilt)."""

    number: int
    times: np.ndarray
    static: StaticScene
    traffic: Traffic
    imu_poses: np.ndarray
    velo_poses: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    terrain: Terrain | None = None


@dataclass(frozen=True)
class LabelledObject:
    """A car, cyclist or pedestrian of the world at every frame: world box centres (F,3), yaws (F,) radians, size
    (l, w, h) metres. `track_id` is its index in `labelled_objects`."""

    track_id: int
    category: str
    size: np.ndarray
    centers: np.ndarray
    yaws: np.ndarray


def build_world(params: SimulateParams, number: int) -> World:
    """The streets, traffic and ego motion of drive `number` (deterministic in params.seed and number).

    With params.terrain, the ground is a height field (its own random stream, so the layout and traffic
    draws stay those of the flat world): everything stands on it, and the ego body takes the road's
    pitch and roll under its wheels on top of the attitude its accelerations give."""
    layout_seed, traffic_seed = drive_seed(params.seed, number).spawn(2)
    layout_rng, traffic_rng = np.random.default_rng(layout_seed), np.random.default_rng(traffic_seed)
    sensor, streets, traffic = params.sensor, params.streets, params.traffic
    times = np.arange(params.frames_per_drive) * sensor.period_s
    duration = float(times[-1])
    network = street_network(streets, traffic, layout_rng)
    start = (int(layout_rng.integers(-1, 2)), int(layout_rng.integers(-1, 2)))
    direction = int(layout_rng.integers(4))
    if not network.is_major(start, direction) and network.is_major(start, direction + 1):
        direction = (direction + 1) % 4  # the ego starts on a major road where there is one
    if traffic.ego_starts_on_major_road and not network.is_major(start, direction):
        network = with_major_street(network, start, direction, traffic, layout_rng)
    lane = int(layout_rng.integers(streets.lanes_per_direction))
    ego_path = plan_route(streets, layout_rng, start, direction, float(layout_rng.uniform(5.0, streets.block_size - 30.0)), lane,
                          traffic.ego_speed[1] * 1.1 * (duration + WARMUP_S) + 60.0, traffic.lane_change_probability,
                          traffic.ego_drift, network.is_major if traffic.ego_keeps_to_major_roads else None)
    terrain = None if params.terrain is None else build_terrain(
        params.terrain, streets, np.random.default_rng(drive_seed(params.seed, number).spawn(4)[3]))
    static = build_static_scene(streets, layout_rng, ego_path.xy[::8], sensor.max_range + 10.0,
                                sidewalk_slabs=terrain is None)
    if terrain is not None:
        static = replace(static, primitives=drape(static.primitives, terrain, streets.curb_height))
    substeps = max(1, int(np.ceil(sensor.period_s / SIM_STEP - 1e-9)))
    simulated = simulate_traffic(streets, traffic, traffic_rng, ego_path, times, substeps, static.parked, network)
    roll, pitch = body_attitude(simulated.motion, sensor.period_s)
    height = np.zeros(len(times))
    if terrain is not None:
        motion = simulated.motion
        simulated = replace(simulated, motion=replace(motion, z=terrain.height(motion.xy)))
        road_roll, road_pitch, height = terrain.body_attitude(motion.xy[0], motion.yaw[0])
        roll, pitch = roll + road_roll, pitch + road_pitch
    velo = np.tile(np.eye(4), (len(times), 1, 1))  # the Velodyne is mounted level on the car body
    velo[:, :3, :3] = rpy_to_rotation(roll, pitch, simulated.motion.yaw[0])
    velo[:, :2, 3] = simulated.motion.xy[0]
    velo[:, 2, 3] = VELO_HEIGHT + height
    imu = velo_poses_to_imu(velo, t_velo_imu())
    return World(number=number, times=times, static=static, traffic=simulated, imu_poses=imu, velo_poses=velo,
                 roll=roll, pitch=pitch, terrain=terrain)


def labelled_objects(world: World) -> list[LabelledObject]:
    """Moving cars, cyclists, pedestrians and parked cars of the world, with their world boxes at every frame."""
    motion, frames = world.traffic.motion, len(world.times)
    objects = []
    for i, agent in enumerate(world.traffic.agents[1:], start=1):
        centers = np.c_[motion.xy[i], motion.z[i] + agent.size[2] / 2]
        objects.append(LabelledObject(len(objects), agent.category, agent.size, centers, motion.yaw[i]))
    for car in world.static.parked:
        base = 0.0 if world.terrain is None else float(world.terrain.smooth_height(car.xy))
        centers = np.tile([car.xy[0], car.xy[1], base + car.size[2] / 2], (frames, 1))
        objects.append(LabelledObject(len(objects), "Car", car.size, centers, np.full(frames, car.yaw)))
    return objects


def dynamic_primitives(world: World, frame: int) -> tuple[Primitives, np.ndarray]:
    """Surfaces of the moving agents (ego excluded) at a frame, and the agent index of each primitive."""
    agents, motion = world.traffic.agents, world.traffic.motion
    parts, owners = [], []
    for category, make, per_agent in (("Car", car_primitives, 2), ("Cyclist", cyclist_primitives, 2)):
        idx = [i for i, a in enumerate(agents) if a.category == category and i > 0]
        if idx:
            parts.append(make(motion.xy[idx, frame], motion.yaw[idx, frame], np.array([agents[i].size for i in idx]),
                              np.array([agents[i].reflectivity for i in idx])))
            owners += [idx] * per_agent  # e.g. body boxes, then cabin boxes
    peds = [i for i, a in enumerate(agents) if a.category == "Pedestrian"]
    if peds:
        base = motion.z[peds, frame]
        parts.append(cylinders(motion.xy[peds, frame], base, base + np.array([agents[i].size[2] for i in peds]),
                               np.array([agents[i].size[0] / 2 for i in peds]),
                               np.array([agents[i].reflectivity for i in peds])))
        owners.append(peds)
    if not parts:
        return Primitives(np.zeros(0, np.int8), np.zeros((0, 7)), np.zeros(0, np.float32)), np.zeros(0, int)
    prims, owner = Primitives.concat(parts), np.concatenate([np.asarray(o) for o in owners])
    if world.terrain is not None:  # vehicles stand on the terrain (pedestrian cylinders start at their z already)
        vehicle = np.array([agents[i].category != "Pedestrian" for i in owner])
        prims = prims.lifted(np.where(vehicle, motion.z[owner, frame], 0.0))
    return prims, owner


def scene_primitives(world: World, frame: int) -> tuple[Primitives, np.ndarray]:
    """All surfaces at a frame (static first, then moving) and, per primitive, the index of the labelled
    object it belongs to (-1 for buildings, sidewalks, furniture)."""
    static = world.static.primitives
    moving, owners = dynamic_primitives(world, frame)
    owner = np.full(len(static), -1, dtype=np.int64)
    n_parked = len(world.static.parked)
    n_moving_labels = len(world.traffic.agents) - 1
    if n_parked:
        # the parked cars' body and cabin boxes are the last 2 * n_parked static primitives
        parked_ids = n_moving_labels + np.arange(n_parked)
        owner[len(static) - 2 * n_parked:] = np.concatenate([parked_ids, parked_ids])
    prims = Primitives.concat([static, moving])
    return prims, np.concatenate([owner, owners - 1])


def render_scan(world: World, frame: int, sensor: SensorProfile, rng: np.random.Generator,
                dirs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scan of a frame in the Velodyne frame, stored ring by ring as a Velodyne does.

    Returns points (N,4) float32 x y z intensity (ring 0 = top laser first, each ring in increasing
    azimuth from +x), the labelled-object id of each point (N,) (-1 for the rest) and, per labelled
    object, the fraction of its rays blocked by nearer surfaces (NaN where no ray meets it).
    """
    prims, owner = scene_primitives(world, frame)
    dirs = ray_directions(sensor.elevations_deg, sensor.azimuth_steps) if dirs is None else dirs
    ranges, hit, touched = cast_scan(prims, world.velo_poses[frame], dirs, np.array(sensor.elevations_deg),
                                     sensor.max_range, terrain=world.terrain)
    measured = ranges + rng.normal(0.0, sensor.range_noise_m, ranges.shape) if sensor.range_noise_m else ranges
    keep = (np.isfinite(ranges) & (measured <= sensor.max_range) & (measured >= sensor.min_range)
            & (rng.random(ranges.shape) >= sensor.dropout))
    refl = np.where(hit == GROUND_HIT, prims.ground_reflectivity,
                    prims.reflectivity[np.clip(hit, 0, None)]).astype(np.float64)
    intensity = np.clip(refl * (1.0 - 0.35 * measured / sensor.max_range) + rng.normal(0.0, 0.02, ranges.shape),
                        0.0, 0.99)
    xyz = dirs[keep] * measured[keep][:, None]
    points = np.c_[xyz, np.round(intensity[keep], 2)].astype(np.float32)
    hit_kept = hit[keep]
    point_owner = np.where(hit_kept >= 0, owner[np.clip(hit_kept, 0, None)], -1)
    n_objects = len(world.traffic.agents) - 1 + len(world.static.parked)
    met = np.bincount(owner[owner >= 0], weights=touched[owner >= 0], minlength=n_objects)
    hit_owner = owner[hit[hit >= 0]]
    nearest = np.bincount(hit_owner[hit_owner >= 0], minlength=n_objects)
    blocked = np.where(met > 0, 1.0 - nearest / np.maximum(met, 1), np.nan)
    return points, point_owner, blocked


def _occlusion_level(fraction: np.ndarray) -> np.ndarray:
    """KITTI occlusion levels from blocked-ray fractions: 0 < 0.1, 1 < 0.5, 2 otherwise, 3 unknown (NaN)."""
    level = np.where(fraction < 0.1, 0, np.where(fraction < 0.5, 1, 2))
    return np.where(np.isnan(fraction), 3, level)


def _truncation(center_velo: np.ndarray) -> np.ndarray:
    """Camera-0 truncation state of box centres (n,3) in the Velodyne frame: 0 in image, 2 out, 99 behind."""
    bearing = np.abs(np.arctan2(center_velo[:, 1], center_velo[:, 0]))
    return np.where(center_velo[:, 0] <= 0.0, 99, np.where(bearing < np.deg2rad(40.0), 0, 2))


def drive_tracklets(world: World, sensor: SensorProfile, blocked: np.ndarray, points: np.ndarray) -> list[Tracklet]:
    """KITTI tracklets of every labelled object the sensor sees within its range.

    An object's tracklet spans the first to the last frame where at least one of its surface points was
    recorded (so it was within range and not hidden; frames in between are labelled too, occluded or not);
    objects never seen are not labelled. Boxes are in each frame's Velodyne frame with the translation at
    the box bottom (KITTI convention). `blocked` (F, objects) are occluded ray fractions, `points`
    (F, objects) the number of recorded points of each object.
    """
    tracklets = []
    inv = np.linalg.inv(world.velo_poses)
    for obj in labelled_objects(world):
        local = np.einsum("fij,fj->fi", inv[:, :3, :3], obj.centers) + inv[:, :3, 3]
        seen = np.flatnonzero(points[:, obj.track_id] > 0)
        if len(seen) == 0:
            continue
        f0, f1 = int(seen[0]), int(seen[-1]) + 1
        heading = np.c_[np.cos(obj.yaws), np.sin(obj.yaws), np.zeros(len(obj.yaws))]
        heading_local = np.einsum("fij,fj->fi", inv[:, :3, :3], heading)
        yaw_local = np.arctan2(heading_local[:, 1], heading_local[:, 0])
        bottom = local.copy()
        bottom[:, 2] -= obj.size[2] / 2
        frames = np.arange(f0, f1)
        fraction = blocked[f0:f1, obj.track_id]
        tracklets.append(Tracklet(
            category=obj.category, size=obj.size, first_frame=f0, translation=bottom[f0:f1],
            rotation=np.c_[np.zeros((f1 - f0, 2)), yaw_local[f0:f1]],
            state=np.where(frames % sensor.keyframe_interval == 0, 2, 1),
            occlusion=_occlusion_level(fraction), occlusion_fraction=np.nan_to_num(fraction, nan=-1.0),
            truncation=_truncation(local[f0:f1]),
        ))
    return tracklets


def oxts_packets(world: World, params: SimulateParams) -> np.ndarray:
    """The 30 oxts fields (F,30) of the ego IMU: geodetic pose under the devkit's Mercator convention,
    velocities, specific forces (gravity included), angular rates, accuracies and GPS status."""
    motion = world.traffic.motion
    lat_o, lon_o = params.origin_latlon
    scale = float(lat_to_scale(lat_o))
    mx_o, my_o = latlon_to_mercator(lat_o, lon_o, scale)
    p0 = world.imu_poses[0, :3, 3]
    lat0, lon0 = mercator_to_latlon(mx_o + p0[0], my_o + p0[1], scale)
    pose_fields = poses_to_oxts_fields(world.imu_poses, float(lat0), float(lon0), ORIGIN_ALTITUDE + p0[2])
    dt = params.sensor.period_s
    v, yaw, rate, acc = motion.v[0], motion.yaw[0], motion.yaw_rate[0], motion.accel[0]
    lateral = v * rate
    world_acc = np.c_[acc * np.cos(yaw) - lateral * np.sin(yaw), acc * np.sin(yaw) + lateral * np.cos(yaw),
                      np.full(len(v), GRAVITY)]
    body_acc = np.einsum("fji,fj->fi", world.imu_poses[:, :3, :3], world_acc)
    roll_rate, pitch_rate = np.gradient(world.roll, dt), np.gradient(world.pitch, dt)
    n = len(v)
    fields = np.c_[
        pose_fields,
        v * np.sin(yaw), v * np.cos(yaw), v, np.zeros(n), np.zeros(n),
        body_acc, acc, lateral, np.full(n, GRAVITY),
        roll_rate, pitch_rate, rate, roll_rate, pitch_rate, rate,
        np.full(n, 0.05), np.full(n, 0.02), np.full(n, 4), np.full(n, 10), np.full(n, 6), np.full(n, 6), np.full(n, 6),
    ]
    return fields


def drive_start_time(params: SimulateParams, number: int) -> datetime:
    """Recording start of drive `number`: 08:00 on the dataset date plus, per drive number, the drive's
    duration and half a minute rounded up to whole minutes (drives never overlap)."""
    duration = (params.frames_per_drive - 1) * params.sensor.period_s
    slot = int(np.ceil((duration + 30.0) / 60.0))
    return datetime.strptime(params.date, "%Y_%m_%d") + timedelta(hours=8, minutes=slot * number)


@dataclass(frozen=True)
class Drive:
    """A simulated drive: the world, its scans (F x (N,4) float32; empty when streamed), oxts (F,30),
    tracklets and the recording start time."""

    world: World
    scans: list[np.ndarray]
    oxts: np.ndarray
    tracklets: list[Tracklet]
    start: datetime


def simulate_drive(params: SimulateParams, number: int,
                   on_scan: Callable[[int, np.ndarray], None] | None = None) -> Drive:
    """Simulate drive `number` of a dataset: world, scans, oxts and tracklets (deterministic).

    With `on_scan`, each scan is handed to `on_scan(frame, points)` as soon as it is rendered and not kept
    (Drive.scans stays empty), so a long drive streams to disk in constant memory.
    """
    world = build_world(params, number)
    sensor = params.sensor
    noise_rng = np.random.default_rng(drive_seed(params.seed, number).spawn(3)[2])
    dirs = ray_directions(sensor.elevations_deg, sensor.azimuth_steps)
    n_objects = len(world.traffic.agents) - 1 + len(world.static.parked)
    scans, blocked, counts = [], [], []
    for frame in range(len(world.times)):
        points, owner, frac = render_scan(world, frame, sensor, noise_rng, dirs)
        if on_scan is None:
            scans.append(points)
        else:
            on_scan(frame, points)
        blocked.append(frac)
        counts.append(np.bincount(owner[owner >= 0], minlength=n_objects))
    frames = len(world.times)
    tracklets = drive_tracklets(world, sensor, np.array(blocked).reshape(frames, -1),
                                np.array(counts).reshape(frames, -1))
    return Drive(world=world, scans=scans, oxts=oxts_packets(world, params), tracklets=tracklets,
                 start=drive_start_time(params, number))
