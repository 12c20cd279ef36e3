"""Traffic: the ego car, moving cars and pedestrians, simulated on their paths with smooth, collision-free motion.

Cars follow their routes with the Intelligent Driver Model (IDM): a cruise speed that changes now and then
(so cars brake and accelerate), the curvature speed limit of their path, the car ahead in their corridor,
and junctions that only cars from one approach may occupy at a time. Pedestrians walk along sidewalks with
pauses. After a run, any pair of agents whose footprints ever overlap (or a moving agent touching a parked
car) loses its later-spawned member and the traffic is simulated again, so the result never interpenetrates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.simulate.config import StreetParams, TrafficParams
from stages.simulate.roads import (
    HEADINGS,
    Path,
    inside_grid,
    next_node,
    node_position,
    plan_route,
    road_half_width,
)
from stages.simulate.scene import ParkedCar, sample_car_size

SIM_STEP = 0.05
"""Longest integration step (seconds)."""
IDM_ACCEL, IDM_DECEL, IDM_HEADWAY, IDM_MIN_GAP = 1.5, 2.0, 1.2, 2.5
MAX_DECEL, MAX_ACCEL = 6.0, 2.0
LOOKAHEAD = np.linspace(1.0, 45.0, 45)
"""Arc-length offsets (metres) where a car looks for obstacles ahead."""
PED_ACCEL = 0.7
EGO_SIZE = np.array([4.5, 1.8, 1.5])
"""Size (l, w, h) of the ego car (metres); it is not drawn, but others keep clear of it."""
PITCH_PER_ACCEL, ROLL_PER_ACCEL, BODY_TIME_CONSTANT = 0.004, 0.004, 0.3
"""Body pitch and roll (rad) per m/s^2 of longitudinal and lateral acceleration, and their lag (s)."""


@dataclass(frozen=True)
class Agent:
    """A moving traffic participant: category `Car` or `Pedestrian`, size (l, w, h) metres, its path, its
    cruise speed (m/s), its start arc length s0 on the path and start speed v0 (m/s, capped by the path's
    speed limit), the height of the surface it stands on, its reflectivity."""

    category: str
    size: np.ndarray
    path: Path
    cruise: float
    s0: float
    v0: float
    base_z: float
    reflectivity: float


@dataclass(frozen=True)
class Motion:
    """Sampled motion of A agents at T instants t (T,): arc length s, speed v, longitudinal accel (A,T),
    positions xy (A,T,2), headings yaw (A,T) (unwrapped radians), yaw rate (A,T) rad/s."""

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    accel: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray


def _cruise_schedule(rng: np.random.Generator, cruise: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-constant desired speed: change times (K,) and speeds (K,), a new speed every 4-12 s."""
    times, speeds, t = [0.0], [cruise], 0.0
    while t < duration:
        t += rng.uniform(4.0, 12.0)
        times.append(t)
        speeds.append(cruise * rng.uniform(0.55, 1.1))
    return np.array(times), np.array(speeds)


def _scheduled_speed(schedule: tuple[np.ndarray, np.ndarray], t: float) -> float:
    """Desired speed (m/s) of a cruise schedule at time t (seconds)."""
    times, speeds = schedule
    return float(speeds[np.searchsorted(times, t, side="right") - 1])


def _junction_spans(streets: StreetParams, path: Path) -> list[tuple[tuple[int, int], float, float, int]]:
    """Junctions a path crosses: (node, s_enter, s_exit, approach direction index), in path order."""
    radius = road_half_width(streets) + 1.0
    nodes = np.round(path.xy / streets.block_size).astype(int)
    centres = nodes * streets.block_size
    inside = np.max(np.abs(path.xy - centres), axis=1) < radius
    spans = []
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return spans
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for run in np.split(idx, breaks + 1):
        k0, k1 = run[0], run[-1]
        approach = int(np.round(path.heading[k0] / (np.pi / 2))) % 4
        spans.append(((int(nodes[k0, 0]), int(nodes[k0, 1])), float(path.s[k0]), float(path.s[k1]), approach))
    return spans


def _idm(v: np.ndarray, v0: np.ndarray, gap: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """IDM acceleration (m/s^2) for speeds v, desired speeds v0, bumper gaps (m) and closing speeds dv."""
    s_star = IDM_MIN_GAP + v * IDM_HEADWAY + v * dv / (2.0 * np.sqrt(IDM_ACCEL * IDM_DECEL))
    free = 1.0 - (v / np.maximum(v0, 0.1)) ** 4
    interaction = (np.maximum(s_star, 0.0) / np.maximum(gap, 0.1)) ** 2
    return np.clip(IDM_ACCEL * (free - interaction), -MAX_DECEL, MAX_ACCEL)


class _Junctions:
    """Occupancy of junctions: cars from one approach direction at a time."""

    def __init__(self) -> None:
        self.occupants: dict[tuple[int, int], dict[int, int]] = {}

    def try_claim(self, node: tuple[int, int], agent: int, approach: int) -> bool:
        occ = self.occupants.setdefault(node, {})
        if agent in occ or all(a == approach for a in occ.values()):
            occ[agent] = approach
            return True
        return False

    def release(self, node: tuple[int, int], agent: int) -> None:
        self.occupants.get(node, {}).pop(agent, None)


def _simulate_cars(streets: StreetParams, cars: list[Agent], schedules: list[tuple[np.ndarray, np.ndarray]],
                   times: np.ndarray, dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integrate IDM car following; returns s, v, accel (A, T) sampled at `times` (every `substeps` steps)."""
    n = len(cars)
    s = np.array([c.s0 for c in cars], dtype=np.float64)
    v = np.zeros(n)
    for i, c in enumerate(cars):
        v[i] = min(c.v0, float(np.interp(c.s0, c.path.s, c.path.speed_limit(c.cruise))))
    limits = [c.path.speed_limit(c.cruise * 1.1) for c in cars]
    spans = [_junction_spans(streets, c.path) for c in cars]
    length = np.array([c.size[0] for c in cars])
    width = np.array([c.size[1] for c in cars])
    junctions = _Junctions()
    out_s, out_v, out_a = (np.zeros((n, len(times))) for _ in range(3))
    accel = np.zeros(n)
    for step in range((len(times) - 1) * substeps + 1):
        t = step * dt
        if step % substeps == 0:
            k = step // substeps
            out_s[:, k], out_v[:, k], out_a[:, k] = s, v, accel
            if k == len(times) - 1:
                break
        gap, dv = _leader_gaps(cars, s, v, length, width)
        for i in range(n):
            jgap = _junction_gap(junctions, spans[i], i, s[i], v[i], length[i])
            if jgap < gap[i]:
                gap[i], dv[i] = jgap, v[i]
        v0 = np.array([min(_scheduled_speed(schedules[i], t), np.interp(s[i], cars[i].path.s, limits[i]))
                       for i in range(n)])
        accel = _idm(v, v0, gap, dv)
        v = np.maximum(v + accel * dt, 0.0)
        s = s + v * dt
    return out_s, out_v, out_a


def _leader_gaps(cars: list[Agent], s: np.ndarray, v: np.ndarray, length: np.ndarray,
                 width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bumper gap (A,) metres to the nearest car in each car's corridor ahead (inf if none) and the closing
    speed (A,) m/s. A car is in the corridor when its centre comes within the two half widths + 0.7 m of a
    point of the path up to LOOKAHEAD[-1] metres ahead (this also sees crossing cars in junctions)."""
    n = len(cars)
    xy, yaw = np.zeros((n, 2)), np.zeros(n)
    ahead = np.zeros((n, len(LOOKAHEAD), 2))
    for i, c in enumerate(cars):
        xy[i], yaw[i] = c.path.at(s[i])
        ahead[i] = c.path.at(s[i] + LOOKAHEAD)[0]
    dist = np.linalg.norm(ahead[:, :, None, :] - xy[None, None, :, :], axis=-1)  # (A,K,A)
    thr = 0.5 * (width[:, None] + width[None, :]) + 0.7
    blocked = dist < thr[:, None, :]
    blocked[np.arange(n), :, np.arange(n)] = False
    first = np.where(blocked.any(axis=1), LOOKAHEAD[np.argmax(blocked, axis=1)], np.inf)  # (A,A)
    gaps = first - 0.5 * (length[:, None] + length[None, :])
    lead_v = np.maximum(v[None, :] * np.cos(yaw[None, :] - yaw[:, None]), 0.0)
    j = np.argmin(gaps, axis=1)
    return gaps[np.arange(n), j], v - lead_v[np.arange(n), j]


def _junction_gap(junctions: _Junctions, spans: list, agent: int, s: float, v: float, length: float) -> float:
    """Distance to the stop line of the next junction if it may not be entered now (else inf); updates claims."""
    for node, s_in, s_out, approach in spans:
        if s - length / 2 > s_out:
            junctions.release(node, agent)
            continue
        to_entry = s_in - (s + length / 2)
        commit = v * v / (2.0 * IDM_DECEL) + 4.0
        if to_entry > commit:
            return np.inf
        if junctions.try_claim(node, agent, approach):
            return np.inf
        return max(to_entry - 1.0, 0.0)
    return np.inf


def _simulate_pedestrians(peds: list[Agent], schedules: list[tuple[np.ndarray, np.ndarray]],
                          times: np.ndarray, dt: float, substeps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Walk pedestrians along their paths with pauses (speed schedule), stopping smoothly at the path end."""
    n = len(peds)
    s = np.array([p.s0 for p in peds], dtype=np.float64)
    v = np.zeros(n)
    ends = np.array([p.path.length for p in peds])
    out_s, out_v, out_a = (np.zeros((n, len(times))) for _ in range(3))
    accel = np.zeros(n)
    for step in range((len(times) - 1) * substeps + 1):
        if step % substeps == 0:
            k = step // substeps
            out_s[:, k], out_v[:, k], out_a[:, k] = s, v, accel
            if k == len(times) - 1:
                break
        t = step * dt
        target = np.array([_scheduled_speed(sch, t) for sch in schedules])
        target = np.minimum(target, np.sqrt(2.0 * 0.5 * PED_ACCEL * np.maximum(ends - s - 0.3, 0.0)))
        accel = np.clip((target - v) / 0.5, -PED_ACCEL, PED_ACCEL)
        v = np.maximum(v + accel * dt, 0.0)
        s = np.minimum(s + v * dt, ends)
    return out_s, out_v, out_a


def _walk_schedule(rng: np.random.Generator, speed: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Walking speed with pauses: walk 5-15 s, stand 1-4 s, repeat."""
    times, speeds, t, walking = [0.0], [speed], 0.0, True
    while t < duration:
        t += rng.uniform(5.0, 15.0) if walking else rng.uniform(1.0, 4.0)
        walking = not walking
        times.append(t)
        speeds.append(speed if walking else 0.0)
    return np.array(times), np.array(speeds)


def _candidate_nodes(streets: StreetParams, near: np.ndarray, radius: float) -> np.ndarray:
    """Junctions (K,2) int within `radius` + one block of any of the points `near` (M,2)."""
    n = streets.grid_half_size
    grid = np.stack(np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij"), -1).reshape(-1, 2)
    dist = np.linalg.norm(grid[:, None, :] * streets.block_size - near[None, :, :], axis=-1).min(axis=1)
    return grid[dist <= radius + streets.block_size]


def _spawn_car(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator, near: np.ndarray,
               nodes: np.ndarray, length: float, cruise: float) -> Agent | None:
    """A car on a random lane of a block next to one of `nodes` (K,2), or None if that spot is not within the
    spawn radius of the points `near` (M,2) or its block leaves the grid."""
    node = tuple(int(v) for v in nodes[rng.integers(len(nodes))])
    direction = int(rng.integers(4))
    if not inside_grid(streets, next_node(node, direction)):
        return None
    u = float(rng.uniform(22.0, streets.block_size - 22.0))
    xy = node_position(streets, node) + u * HEADINGS[direction]
    if np.min(np.linalg.norm(near - xy, axis=1)) > traffic.spawn_radius:
        return None
    lane = int(rng.integers(streets.lanes_per_direction))
    path = plan_route(streets, rng, node, direction, u, lane, length, traffic.lane_change_probability)
    return Agent("Car", sample_car_size(rng), path, cruise, 0.0, cruise * float(rng.uniform(0.6, 1.0)), 0.0,
                 float(rng.uniform(0.3, 0.9)))


def _spawn_pedestrian(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator,
                      near: np.ndarray, nodes: np.ndarray) -> Agent | None:
    """A pedestrian walking along a sidewalk of a block next to one of `nodes` (K,2), or None if not within
    the spawn radius of `near` (M,2)."""
    block = streets.block_size
    node = tuple(int(v) for v in nodes[rng.integers(len(nodes))])
    direction = int(rng.integers(4))
    rh, sw = road_half_width(streets), streets.sidewalk_width
    side = 1.0 if rng.random() < 0.5 else -1.0
    e = HEADINGS[direction]
    normal = side * np.array([e[1], -e[0]])
    lateral = rh + rng.uniform(1.2, sw - 0.6)
    start = node_position(streets, node) + (rh + sw) * e + lateral * normal
    end = node_position(streets, node) + (block - rh - sw) * e + lateral * normal
    if rng.random() < 0.5:
        start, end = end, start
    if np.min(np.linalg.norm(near - 0.5 * (start + end), axis=1)) > traffic.spawn_radius:
        return None
    steps = int(np.ceil(np.linalg.norm(end - start) / 0.25)) + 1
    path = Path.from_points(np.linspace(start, end, steps))
    radius = rng.uniform(0.25, 0.35)
    size = np.array([2 * radius, 2 * radius, rng.uniform(1.5, 1.9)])
    s0 = float(rng.uniform(0.0, 0.6 * path.length))
    speed = float(rng.uniform(*traffic.pedestrian_speed))
    return Agent("Pedestrian", size, path, speed, s0, 0.0, streets.curb_height, float(rng.uniform(0.3, 0.5)))


def rect_overlap(c1: np.ndarray, yaw1: np.ndarray, half1: np.ndarray, c2: np.ndarray, yaw2: np.ndarray,
                 half2: np.ndarray) -> np.ndarray:
    """Whether oriented rectangles overlap (separating axis test), broadcast over (...): centres (...,2),
    headings (...), half sizes (...,2) (half length, half width)."""
    axes = []
    for yaw in (yaw1, yaw2):
        axes.append(np.stack([np.cos(yaw), np.sin(yaw)], axis=-1))
        axes.append(np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1))
    u1, v1, u2, v2 = axes
    d = c2 - c1
    overlap = np.ones(np.broadcast_shapes(d.shape[:-1], np.shape(yaw1), np.shape(yaw2)), dtype=bool)
    for axis in axes:
        r1 = half1[..., 0] * np.abs(np.sum(u1 * axis, -1)) + half1[..., 1] * np.abs(np.sum(v1 * axis, -1))
        r2 = half2[..., 0] * np.abs(np.sum(u2 * axis, -1)) + half2[..., 1] * np.abs(np.sum(v2 * axis, -1))
        overlap &= np.abs(np.sum(d * axis, -1)) <= r1 + r2
    return overlap


def first_collision(agents: list[Agent], motion: Motion, parked: list[ParkedCar],
                    margin: float = 0.1) -> tuple[int, int] | None:
    """The first (i, j) pair of agents (j = -1: a parked car) whose footprints, grown by `margin`, overlap."""
    half = np.array([a.size[:2] / 2 + margin for a in agents])
    xy, yaw = motion.xy, motion.yaw
    n = len(agents)
    reach = np.linalg.norm(half, axis=1)
    for i in range(n):
        for j in range(i + 1, n):
            near = np.linalg.norm(xy[i] - xy[j], axis=-1) < reach[i] + reach[j]
            if near.any() and rect_overlap(xy[i][near], yaw[i][near], half[i], xy[j][near], yaw[j][near],
                                           half[j]).any():
                return i, j
        for car in parked:
            ph = car.size[:2] / 2
            near = np.linalg.norm(xy[i] - car.xy, axis=-1) < reach[i] + np.linalg.norm(ph)
            if near.any() and rect_overlap(xy[i][near], yaw[i][near], half[i], car.xy, np.float64(car.yaw), ph).any():
                return i, -1
    return None


@dataclass(frozen=True)
class Traffic:
    """Agents (agent 0 is the ego car) and their motion at the frame times."""

    agents: list[Agent]
    motion: Motion


def _motion(agents: list[Agent], times: np.ndarray, s: np.ndarray, v: np.ndarray, a: np.ndarray) -> Motion:
    """Positions, headings and yaw rates of agents from their arc lengths (A,T)."""
    xy = np.zeros(s.shape + (2,))
    yaw = np.zeros(s.shape)
    rate = np.zeros(s.shape)
    for i, agent in enumerate(agents):
        xy[i], yaw[i] = agent.path.at(s[i])
        rate[i] = v[i] * np.interp(s[i], agent.path.s, agent.path.curvature)
    return Motion(t=times, s=s, v=v, accel=a, xy=xy, yaw=yaw, yaw_rate=rate)


def simulate_traffic(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator, ego_path: Path,
                     times: np.ndarray, substeps: int, parked: list[ParkedCar]) -> Traffic:
    """Spawn cars and pedestrians around the ego path and simulate everyone at `times` (T,) seconds.

    The ego car is agent 0 and follows `ego_path` from s = 0. Agents involved in a collision are dropped
    (never the ego) and the traffic re-simulated until it is collision free.
    """
    duration = float(times[-1])
    dt = (times[1] - times[0]) / substeps
    ego_cruise = float(rng.uniform(*traffic.ego_speed))
    driven = ego_path.xy[ego_path.s <= ego_cruise * duration + 20.0]  # where the ego will be
    near = driven[:: max(1, len(driven) // 200)]
    nodes = _candidate_nodes(streets, near, traffic.spawn_radius)
    route_length = traffic.car_speed[1] * 1.1 * duration + 60.0
    agents = [Agent("Car", EGO_SIZE, ego_path, ego_cruise, 0.0, 0.6 * ego_cruise, 0.0, 0.0)]
    for _ in range(traffic.moving_cars * 20):
        if sum(a.category == "Car" for a in agents) > traffic.moving_cars:
            break
        car = _spawn_car(streets, traffic, rng, near, nodes, route_length, float(rng.uniform(*traffic.car_speed)))
        if car is not None and all(np.linalg.norm(car.path.xy[0] - a.path.at(a.s0)[0]) > 12.0 for a in agents):
            agents.append(car)
    for _ in range(traffic.pedestrians * 20):
        if sum(a.category == "Pedestrian" for a in agents) >= traffic.pedestrians:
            break
        ped = _spawn_pedestrian(streets, traffic, rng, near, nodes)
        if ped is not None:
            agents.append(ped)
    schedules = [(_cruise_schedule if a.category == "Car" else _walk_schedule)(rng, a.cruise, duration)
                 for a in agents]
    while True:
        cars = [i for i, a in enumerate(agents) if a.category == "Car"]
        peds = [i for i, a in enumerate(agents) if a.category == "Pedestrian"]
        s, v, acc = (np.zeros((len(agents), len(times))) for _ in range(3))
        s[cars], v[cars], acc[cars] = _simulate_cars(streets, [agents[i] for i in cars],
                                                     [schedules[i] for i in cars], times, dt, substeps)
        if peds:
            s[peds], v[peds], acc[peds] = _simulate_pedestrians([agents[i] for i in peds],
                                                                [schedules[i] for i in peds], times, dt, substeps)
        motion = _motion(agents, times, s, v, acc)
        hit = first_collision(agents, motion, parked)
        if hit is None:
            return Traffic(agents=agents, motion=motion)
        drop = max(hit) if hit[1] >= 0 else hit[0]
        if drop == 0:
            raise RuntimeError("the ego car collides with a parked car; the street layout is inconsistent")
        del agents[drop], schedules[drop]


def body_attitude(motion: Motion, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (T,) radians of a car body from its accelerations (low-pass filtered suspension)."""
    lateral = motion.v[0] * motion.yaw_rate[0]
    roll_target = ROLL_PER_ACCEL * lateral
    pitch_target = -PITCH_PER_ACCEL * motion.accel[0]
    alpha = 1.0 - np.exp(-dt / BODY_TIME_CONSTANT)
    roll, pitch = np.zeros_like(roll_target), np.zeros_like(pitch_target)
    for k in range(1, len(roll)):
        roll[k] = roll[k - 1] + alpha * (roll_target[k] - roll[k - 1])
        pitch[k] = pitch[k - 1] + alpha * (pitch_target[k] - pitch[k - 1])
    return roll, pitch
