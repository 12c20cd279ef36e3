"""Traffic: the ego car, moving cars, cyclists and pedestrians, simulated together with smooth, collision-free motion.

Vehicles (cars, cyclists, the ego car) follow their routes with the Intelligent Driver Model (IDM): a cruise
speed that changes now and then, the curvature speed limit of their path, whatever is in their corridor
ahead (vehicles and pedestrians alike) and the junction controls. Junctions have traffic signals (green,
yellow, all-red per axis), all-way stop signs, or a priority road with stop signs on the crossing street;
vehicles stop at the stop line before the crosswalk when the signal is red (or yellow and they can stop
comfortably), come to a full stop at stop signs, and enter a junction only when no conflicting vehicle
occupies it. Pedestrians walk around blocks with pauses,
turn at corners and cross at crosswalks when the crossed street has red (signals) or no vehicle is near
(stop signs). After a run, any pair of agents whose footprints ever overlap (or a moving agent touching a
parked car) loses its later-spawned member and the traffic is simulated again, so nothing interpenetrates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.geometry.boxes import bev_intersection_pairs
from stages.simulate.config import StreetParams, TrafficParams
from stages.simulate.roads import (
    HEADINGS,
    Path,
    crosswalk_band,
    distance_to_street_lines,
    ground_height,
    inside_grid,
    next_node,
    node_position,
    plan_route,
    plan_walk,
    road_half_width,
    stop_line_distance,
)
from stages.simulate.scene import ParkedCar, sample_car_size

SIM_STEP = 0.05
"""Longest integration step (seconds)."""
MAX_DECEL, MAX_ACCEL = 6.0, 2.5
LOOKAHEAD = np.linspace(1.0, 70.0, 47)
"""Arc-length offsets (metres) where a vehicle looks for obstacles ahead."""
PED_ACCEL = 0.7
EGO_SIZE = np.array([4.5, 1.8, 1.5])
"""Size (l, w, h) of the ego car (metres); it is not drawn, but others keep clear of it."""
CYCLIST_LENGTH, CYCLIST_WIDTH, CYCLIST_HEIGHT = (1.6, 1.9), (0.55, 0.75), (1.6, 1.9)
"""Ranges of cyclist (rider + bicycle) box sizes (metres)."""
PITCH_PER_ACCEL, ROLL_PER_ACCEL, BODY_TIME_CONSTANT = 0.004, 0.004, 0.3
"""Body pitch and roll (rad) per m/s^2 of longitudinal and lateral acceleration, and their lag (s)."""
YELLOW_S, ALL_RED_S = 3.0, 1.0
"""Signal yellow and all-red times (seconds)."""
STOP_SIGN_WAIT_S = 1.0
"""How long a vehicle stands still at a stop sign before it may go on (seconds)."""
SIGNAL_STOP_DECEL = 3.0
"""On yellow a vehicle stops if it can do so at this deceleration (m/s^2), else it goes on."""
CLAIM_TIME_S = 1.5
"""A vehicle that may go on occupies the junction from this many seconds (at its speed) before the stop line."""
NOISE_TIME_S, NOISE_MIN_SPEED, NOISE_MAX_BRAKE = 2.0, 2.0, 1.0
"""Correlation time (s) of the drivers' acceleration noise; it acts above this speed (m/s) and unless the
vehicle brakes harder than this (m/s^2)."""
WARMUP_S = 10.0
"""Traffic runs this long (seconds) before the first frame, so queues, stops and gaps are settled when
recording starts (the ego car too: its route starts WARMUP_S earlier)."""


@dataclass(frozen=True)
class Driver:
    """IDM parameters of a vehicle class: max acceleration, comfortable deceleration (m/s^2), time headway
    (s), minimum bumper gap (m)."""

    accel: float
    decel: float
    headway: float
    min_gap: float


DRIVERS = {"Car": Driver(2.0, 2.0, 1.2, 2.5), "Cyclist": Driver(1.0, 1.5, 1.0, 1.5)}


@dataclass(frozen=True)
class Agent:
    """A moving traffic participant: category `Car`, `Cyclist` or `Pedestrian` (KITTI names), size (l, w, h)
    metres, its path, its cruise speed (m/s), its start arc length s0 on the path and start speed v0 (m/s,
    capped by the path's speed limit), its reflectivity."""

    category: str
    size: np.ndarray
    path: Path
    cruise: float
    s0: float
    v0: float
    reflectivity: float

    @property
    def is_vehicle(self) -> bool:
        return self.category != "Pedestrian"


@dataclass(frozen=True)
class Motion:
    """Sampled motion of A agents at T instants t (T,): arc length s, speed v, longitudinal accel (A,T),
    positions xy (A,T,2), headings yaw (A,T) (unwrapped radians), yaw rate (A,T) rad/s, and the height z
    (A,T) of the surface each stands on (road 0, sidewalk the curb height; on a terrain, build_world
    replaces it by the terrain's height)."""

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    accel: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    z: np.ndarray


@dataclass(frozen=True)
class JunctionControl:
    """Control of one junction: a signal (`green` seconds per axis: 0 east-west, 1 north-south, and a cycle
    `offset`) or, when `green` is None, stop signs on the axes marked in `stop` (both: an all-way stop; one:
    the other axis is the priority road and goes on without stopping)."""

    green: tuple[float, float] | None
    offset: float
    stop: tuple[bool, bool] = (True, True)

    @property
    def cycle(self) -> float:
        g0, g1 = self.green or (0.0, 0.0)
        return g0 + g1 + 2.0 * (YELLOW_S + ALL_RED_S)

    def _phase(self, t: float, axis: int) -> float:
        """Time (s) into the cycle, shifted so that axis `axis` turns green at 0."""
        g0 = self.green[0] if self.green else 0.0
        return (t + self.offset - (g0 + YELLOW_S + ALL_RED_S if axis else 0.0)) % self.cycle

    def state(self, t: float, axis: int) -> str:
        """`green`, `yellow` or `red` for traffic along `axis` at time t (s)."""
        g = self.green[axis] if self.green else 0.0
        phase = self._phase(t, axis)
        return "green" if phase < g else "yellow" if phase < g + YELLOW_S else "red"

    def red_left(self, t: float, axis: int) -> float:
        """Seconds until traffic along `axis` gets green again (0 if it is not red now)."""
        if self.state(t, axis) != "red":
            return 0.0
        return self.cycle - self._phase(t, axis)


@dataclass(frozen=True)
class StreetNetwork:
    """Which street lines are major roads (`major_x[i]`: the north-south street x = i * block, `major_y[j]`:
    the east-west street y = j * block) and the control of every junction."""

    major_x: dict[int, bool]
    major_y: dict[int, bool]
    controls: dict[tuple[int, int], JunctionControl]

    def is_major(self, node: tuple[int, int], direction: int) -> bool:
        """Whether the street through junction `node` along `direction` (index into HEADINGS) is a major road."""
        return self.major_y[node[1]] if direction % 2 == 0 else self.major_x[node[0]]


def street_network(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator) -> StreetNetwork:
    """Major roads and junction controls of the grid. Each street line is a major road with probability
    traffic.major_street_probability; two major roads meet at a signal, a major and a minor road at a priority
    junction (stop signs on the minor road), two minor roads at an all-way stop (probability
    traffic.all_way_stop_probability) or a priority junction with a random priority axis."""
    n = streets.grid_half_size
    lines = np.arange(-n, n + 1)
    major_x = dict(zip(lines.tolist(), (rng.random(len(lines)) < traffic.major_street_probability).tolist()))
    major_y = dict(zip(lines.tolist(), (rng.random(len(lines)) < traffic.major_street_probability).tolist()))
    controls = {}
    for i in lines.tolist():
        for j in lines.tolist():
            # the east-west street through (i, j) is y = j, the north-south one x = i
            controls[(i, j)] = _junction_control(major_y[j], major_x[i], traffic, rng)
    return StreetNetwork(major_x=major_x, major_y=major_y, controls=controls)


def _junction_control(ew: bool, ns: bool, traffic: TrafficParams, rng: np.random.Generator) -> JunctionControl:
    """Control of a junction of an east-west and a north-south street, each major or not (see street_network)."""
    if ew and ns:
        green = (float(rng.uniform(*traffic.green_s)), float(rng.uniform(*traffic.green_s)))
        cycle = JunctionControl(green=green, offset=0.0).cycle
        return JunctionControl(green=green, offset=float(rng.uniform(0.0, cycle)))
    if ew != ns:
        return JunctionControl(green=None, offset=0.0, stop=(not ew, not ns))
    if rng.random() < traffic.all_way_stop_probability:
        return JunctionControl(green=None, offset=0.0, stop=(True, True))
    major = int(rng.integers(2))
    return JunctionControl(green=None, offset=0.0, stop=(major == 1, major == 0))


def with_major_street(network: StreetNetwork, node: tuple[int, int], direction: int, traffic: TrafficParams,
                      rng: np.random.Generator) -> StreetNetwork:
    """The network with the street through `node` along `direction` made a major road: its junctions get
    signals where a major road crosses it, and priority over the minor roads that cross it."""
    along_x = direction % 2 == 0  # the street runs east-west: the line y = node[1]
    major_x, major_y = dict(network.major_x), dict(network.major_y)
    (major_y if along_x else major_x)[node[1] if along_x else node[0]] = True
    controls = dict(network.controls)
    for i, j in sorted(controls):
        if (j == node[1]) if along_x else (i == node[0]):
            controls[(i, j)] = _junction_control(major_y[j], major_x[i], traffic, rng)
    return StreetNetwork(major_x=major_x, major_y=major_y, controls=controls)


def _cruise_schedule(rng: np.random.Generator, cruise: float, duration: float, traffic: TrafficParams,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-constant desired speed: change times (K,) and speeds (K,) m/s; a new speed every
    traffic.cruise_change_s seconds, drawn as traffic.cruise_factor times `cruise`."""
    times, speeds, t = [0.0], [cruise], 0.0
    while t < duration:
        t += rng.uniform(*traffic.cruise_change_s)
        times.append(t)
        speeds.append(cruise * rng.uniform(*traffic.cruise_factor))
    return np.array(times), np.array(speeds)


def _walk_schedule(rng: np.random.Generator, speed: float, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Walking speed with pauses: walk 4-12 s at 70-110% of `speed`, stand 1-4 s, repeat."""
    times, speeds, t, walking = [0.0], [speed], 0.0, True
    while t < duration:
        t += rng.uniform(4.0, 12.0) if walking else rng.uniform(1.0, 4.0)
        walking = not walking
        times.append(t)
        speeds.append(speed * rng.uniform(0.7, 1.1) if walking else 0.0)
    return np.array(times), np.array(speeds)


def _scheduled_speed(schedule: tuple[np.ndarray, np.ndarray], t: float) -> float:
    """Desired speed (m/s) of a speed schedule at time t (seconds)."""
    times, speeds = schedule
    return float(speeds[np.searchsorted(times, t, side="right") - 1])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of the runs of True in a boolean array."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    return [(int(r[0]), int(r[-1])) for r in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)]


def junction_spans(streets: StreetParams, path: Path) -> list[tuple[tuple[int, int], float, float, int, bool]]:
    """Junctions a vehicle path crosses: (node, s at the stop line, s where it leaves the crossing area of
    the roads, approach direction index, whether it turns left there)."""
    nodes = np.round(path.xy / streets.block_size).astype(int)
    offset = np.max(np.abs(path.xy - nodes * streets.block_size), axis=1)
    inside = offset < stop_line_distance(streets)
    spans = []
    for k0, k1 in _runs(inside):
        box = np.flatnonzero(offset[k0:k1 + 1] < road_half_width(streets) + 1.0)
        exit_s = float(path.s[k0 + box[-1]]) if box.size else float(path.s[k1])
        approach = int(np.round(path.heading[k0] / (np.pi / 2))) % 4
        left = bool(path.heading[k1] - path.heading[k0] > np.pi / 4)
        spans.append(((int(nodes[k0, 0]), int(nodes[k0, 1])), float(path.s[k0]), exit_s, approach, left))
    return spans


def crossings(streets: StreetParams, path: Path) -> list[tuple[tuple[int, int], float, float, int]]:
    """Street crossings of a walk: (junction, s where it steps onto the road, s where it leaves it, axis of
    the crossed street: 0 if its traffic runs east-west, 1 north-south)."""
    on_road = distance_to_street_lines(streets, path.xy) < road_half_width(streets)
    out = []
    for k0, k1 in _runs(on_road):
        mid = path.xy[(k0 + k1) // 2]
        node = tuple(int(v) for v in np.round(mid / streets.block_size))
        offset = np.abs(mid - np.array(node) * streets.block_size)
        out.append((node, float(path.s[k0]), float(path.s[k1]), int(offset[1] < offset[0])))
    return out


def _compatible(approach: int, left: bool, other_approach: int, other_left: bool) -> bool:
    """Whether two vehicles may be in a junction together: same approach, or opposite approaches of one axis
    when neither turns left (left turns cross the oncoming lanes)."""
    return other_approach == approach or (other_approach % 2 == approach % 2 and not (left or other_left))


class _Junctions:
    """Occupancy of junctions: vehicles from one approach at a time, or from the two opposite approaches of
    one axis when none of them turns left.

    With `patience` (seconds), a vehicle that has waited that long at its stop line for the junction to
    clear (it may go, but a conflicting vehicle occupies the junction) goes before conflicting vehicles
    that arrive later: they may not claim the junction (first come, first served, as at an all-way stop;
    a left turner waiting for a gap in the oncoming stream gets its turn). Without it, a vehicle claims
    whenever the junction is free of conflicting vehicles, so a steady stream can starve a waiting one.
    """

    def __init__(self, patience: float | None = None) -> None:
        self.occupants: dict[tuple[int, int], dict[int, tuple[int, bool]]] = {}
        self.patience = patience
        self.waiting: dict[tuple[int, int], dict[int, tuple[int, bool, float]]] = {}

    def try_claim(self, node: tuple[int, int], agent: int, approach: int, left: bool, t: float = 0.0) -> bool:
        """Claim the junction for `agent` at time t (s) if it may enter now."""
        occ = self.occupants.setdefault(node, {})
        compatible = all(_compatible(approach, left, a, other_left) for a, other_left in occ.values())
        if compatible and self.patience is not None and agent not in occ:
            compatible = not self._yields(node, agent, approach, left, t)
        if agent in occ or compatible:
            occ[agent] = (approach, left)
            self.waiting.get(node, {}).pop(agent, None)
            return True
        return False

    def _yields(self, node: tuple[int, int], agent: int, approach: int, left: bool, t: float) -> bool:
        """Whether `agent` must let a conflicting vehicle go first: one that waits at its line since earlier
        than `agent` and for at least the patience."""
        waiting = self.waiting.get(node, {})
        mine = waiting.get(agent, (approach, left, t))[2]
        return any(other != agent and (since, other) < (mine, agent) and t - since >= self.patience
                   and not _compatible(approach, left, a, other_left)
                   for other, (a, other_left, since) in waiting.items())

    def wait(self, node: tuple[int, int], agent: int, approach: int, left: bool, t: float) -> None:
        """Note that `agent` stands at its stop line of `node` since time t (s), allowed to go but blocked."""
        if self.patience is not None:
            self.waiting.setdefault(node, {}).setdefault(agent, (approach, left, t))

    def release(self, node: tuple[int, int], agent: int) -> None:
        self.occupants.get(node, {}).pop(agent, None)
        self.waiting.get(node, {}).pop(agent, None)


class _Integrator:
    """Joint time stepping of all agents (vehicles by IDM, pedestrians by their walk schedules)."""

    def __init__(self, streets: StreetParams, traffic: TrafficParams, agents: list[Agent],
                 schedules: list[tuple[np.ndarray, np.ndarray]], controls: dict[tuple[int, int], JunctionControl],
                 ) -> None:
        self.streets, self.agents, self.schedules, self.controls = streets, agents, schedules, controls
        self.vehicle = np.array([a.is_vehicle for a in agents])
        self.length = np.array([a.size[0] for a in agents])
        self.width = np.array([a.size[1] for a in agents])
        drivers = [DRIVERS["Cyclist" if a.category == "Cyclist" else "Car"] for a in agents]
        self.idm = {k: np.array([getattr(d, k) for d in drivers]) for k in ("accel", "decel", "headway", "min_gap")}
        self.limits = [a.path.speed_limit(a.cruise * 1.1, traffic.lateral_accel) if a.is_vehicle else None
                       for a in agents]
        self.spans = [junction_spans(streets, a.path) if a.is_vehicle else crossings(streets, a.path) for a in agents]
        self.junctions = _Junctions(traffic.junction_patience_s)
        self.stopped_since: dict[tuple[int, tuple[int, int]], float] = {}
        self.passed: set[tuple[int, tuple[int, int]]] = set()

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        s = np.array([a.s0 for a in self.agents], dtype=np.float64)
        v = np.array([min(a.v0, float(np.interp(a.s0, a.path.s, lim))) if lim is not None else a.v0
                      for a, lim in zip(self.agents, self.limits)])
        return s, v

    def accelerations(self, t: float, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Acceleration (A,) m/s^2 of every agent at time t."""
        xy, yaw = np.zeros((len(s), 2)), np.zeros(len(s))
        for i, a in enumerate(self.agents):
            xy[i], yaw[i] = a.path.at(s[i])
        accel = np.zeros(len(s))
        veh = np.flatnonzero(self.vehicle)
        if len(veh):
            gap, dv = self._leader_gaps(veh, s, v, xy, yaw)
            for k, i in enumerate(veh):
                jgap = self._junction_gap(i, t, s[i], v[i])
                if jgap < gap[k]:
                    gap[k], dv[k] = jgap, v[i]
            v0 = np.array([min(_scheduled_speed(self.schedules[i], t),
                               np.interp(s[i], self.agents[i].path.s, self.limits[i])) for i in veh])
            accel[veh] = self._idm(veh, v[veh], v0, gap, dv)
        for i in np.flatnonzero(~self.vehicle):
            accel[i] = self._walk_accel(i, t, s[i], v, xy)
        return accel

    def _idm(self, idx: np.ndarray, v: np.ndarray, v0: np.ndarray, gap: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """IDM acceleration (m/s^2) of vehicles idx for speeds v, desired speeds v0, bumper gaps (m) and
        closing speeds dv."""
        a, b = self.idm["accel"][idx], self.idm["decel"][idx]
        s_star = self.idm["min_gap"][idx] + v * self.idm["headway"][idx] + v * dv / (2.0 * np.sqrt(a * b))
        free = 1.0 - (v / np.maximum(v0, 0.1)) ** 4
        interaction = (np.maximum(s_star, 0.0) / np.maximum(gap, 0.1)) ** 2
        return np.clip(a * (free - interaction), -MAX_DECEL, MAX_ACCEL)

    def _leader_gaps(self, veh: np.ndarray, s: np.ndarray, v: np.ndarray, xy: np.ndarray,
                     yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bumper gap (V,) metres from each vehicle to the nearest agent in its corridor ahead (inf if none) and
        the closing speed (V,) m/s. An agent is in the corridor when its centre comes within the two half
        widths + 0.7 m of a point of the path up to LOOKAHEAD[-1] metres ahead (this also sees crossing
        vehicles in junctions and pedestrians on crosswalks)."""
        ahead = np.stack([self.agents[i].path.at(s[i] + LOOKAHEAD)[0] for i in veh])  # (V,K,2)
        dist = np.linalg.norm(ahead[:, :, None, :] - xy[None, None, :, :], axis=-1)  # (V,K,A)
        thr = 0.5 * (self.width[veh][:, None] + self.width[None, :]) + 0.7
        blocked = dist < thr[:, None, :]
        blocked[np.arange(len(veh)), :, veh] = False
        first = np.where(blocked.any(axis=1), LOOKAHEAD[np.argmax(blocked, axis=1)], np.inf)  # (V,A)
        gaps = first - 0.5 * (self.length[veh][:, None] + self.length[None, :])
        lead_v = np.maximum(v[None, :] * np.cos(yaw[None, :] - yaw[veh][:, None]), 0.0)
        j = np.argmin(gaps, axis=1)
        rows = np.arange(len(veh))
        return gaps[rows, j], v[veh] - lead_v[rows, j]

    def _junction_gap(self, i: int, t: float, s: float, v: float) -> float:
        """Distance to the stop line of the next junction if vehicle i may not go on now (else inf)."""
        front = s + self.length[i] / 2
        for node, s_line, s_out, approach, left in self.spans[i]:
            if s - self.length[i] / 2 > s_out:
                self.junctions.release(node, i)
                continue
            to_line = s_line - front
            if (i, node) in self.passed or to_line > v * v / (2.0 * self.idm["decel"][i]) + 8.0:
                return np.inf
            stop_gap = max(to_line - 0.5, 0.0) + self.idm["min_gap"][i]  # IDM keeps min_gap to the line
            if not self._control_allows(i, node, t, to_line, v, approach % 2):
                self.junctions.release(node, i)  # it stops before the line: it no longer occupies the junction
                return stop_gap
            if to_line > CLAIM_TIME_S * v + 2.0:  # free to go on, but not yet at the junction
                return np.inf
            if self.junctions.try_claim(node, i, approach, left, t):
                if to_line < 0.0:
                    self.passed.add((i, node))
                return np.inf
            if to_line < 3.0 and v < 0.5:
                self.junctions.wait(node, i, approach, left, t)
            return stop_gap
        return np.inf

    def _control_allows(self, i: int, node: tuple[int, int], t: float, to_line: float, v: float, axis: int) -> bool:
        """Whether the signal or stop sign of `node` lets vehicle i (to_line metres before it) go on."""
        control = self.controls.get(node)
        if control is None or to_line < -0.5:
            return True
        if control.green is not None:
            state = control.state(t, axis)
            can_stop = to_line >= v * v / (2.0 * (SIGNAL_STOP_DECEL if state == "yellow" else MAX_DECEL))
            return state == "green" or not can_stop
        if not control.stop[axis]:
            return True
        key = (i, node)
        if v < 0.2 and to_line < 3.0:
            self.stopped_since.setdefault(key, t)
        return key in self.stopped_since and t - self.stopped_since[key] >= STOP_SIGN_WAIT_S

    def _walk_accel(self, i: int, t: float, s: float, v: np.ndarray, xy: np.ndarray) -> float:
        """Acceleration (m/s^2) of pedestrian i: towards its scheduled speed, waiting at the curb until it may
        cross, stopping at the end of its walk."""
        agent = self.agents[i]
        target = _scheduled_speed(self.schedules[i], t)
        stop_at = agent.path.length - 0.3
        for node, s_in, s_out, axis in self.spans[i]:
            if s > s_in - 0.05:
                continue
            if s_in - s < 2.5 and not self._may_cross(node, t, axis, s_out - s_in, target, xy, v, i):
                stop_at = s_in - 0.3
            break
        target = min(target, np.sqrt(2.0 * 0.5 * PED_ACCEL * max(stop_at - s, 0.0)))
        return float(np.clip((target - v[i]) / 0.5, -PED_ACCEL, PED_ACCEL))

    def _may_cross(self, node: tuple[int, int], t: float, axis: int, width: float, speed: float,
                   xy: np.ndarray, v: np.ndarray, i: int) -> bool:
        """Whether a pedestrian may step onto the street now: at a signal, the crossed traffic has red long
        enough to cross; at a stop sign, no moving vehicle is within 15 m."""
        control = self.controls.get(node)
        if control is not None and control.green is not None:
            return control.red_left(t, axis) >= width / max(speed, 0.5) + 2.0
        moving = self.vehicle & (v > 0.5)
        return bool(np.all(np.linalg.norm(xy[moving] - xy[i], axis=1) > 15.0))


def acceleration_noise(seeds: list[int], steps: int, dt: float, std: float) -> np.ndarray:
    """Smooth random accelerations (A, steps) m/s^2, one independent Ornstein-Uhlenbeck process per seed:
    stationary standard deviation `std`, correlation time NOISE_TIME_S, sampled every dt seconds."""
    phi = np.exp(-dt / NOISE_TIME_S)
    white = np.stack([np.random.default_rng(seed).standard_normal(steps) for seed in seeds]) if seeds else \
        np.zeros((0, steps))
    noise = np.zeros_like(white)
    noise[:, 0] = std * white[:, 0]
    for k in range(1, steps):
        noise[:, k] = phi * noise[:, k - 1] + std * np.sqrt(1.0 - phi * phi) * white[:, k]
    return noise


def _integrate(streets: StreetParams, traffic: TrafficParams, agents: list[Agent],
               schedules: list[tuple[np.ndarray, np.ndarray]], controls: dict[tuple[int, int], JunctionControl],
               times: np.ndarray, substeps: int, noise_seeds: list[int] | None = None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step all agents together from WARMUP_S before the first frame (schedules and signals run on that
    clock); returns s, v, accel (A,T) sampled at `times` (every `substeps` steps).

    With traffic.accel_noise > 0, vehicle i adds the smooth random acceleration of seed noise_seeds[i]
    (`acceleration_noise`) while it drives faster than NOISE_MIN_SPEED and is not braking harder than
    NOISE_MAX_BRAKE (so stops at lines and behind leaders stay the model's)."""
    dt = (times[1] - times[0]) / substeps
    warmup = int(np.ceil(WARMUP_S / (dt * substeps))) * substeps
    steps = warmup + (len(times) - 1) * substeps + 1
    noisy = traffic.accel_noise > 0.0
    if noisy:
        noise = acceleration_noise(list(noise_seeds), steps, dt, traffic.accel_noise)
        vehicle = np.array([a.is_vehicle for a in agents])
    sim = _Integrator(streets, traffic, agents, schedules, controls)
    s, v = sim.initial_state()
    ends = np.array([a.path.length for a in agents])
    out_s, out_v, out_a = (np.zeros((len(agents), len(times))) for _ in range(3))
    accel = np.zeros(len(agents))
    for step in range(steps):
        if step >= warmup and (step - warmup) % substeps == 0:
            k = (step - warmup) // substeps
            out_s[:, k], out_v[:, k], out_a[:, k] = s, v, accel
            if k == len(times) - 1:
                break
        accel = sim.accelerations(step * dt, s, v)
        if noisy:
            free = vehicle & (v > NOISE_MIN_SPEED) & (accel > -NOISE_MAX_BRAKE)
            accel = np.where(free, np.clip(accel + noise[:, step], -MAX_DECEL, MAX_ACCEL), accel)
        v = np.maximum(v + accel * dt, 0.0)
        s = np.minimum(s + v * dt, ends)
    return out_s, out_v, out_a


def _candidate_nodes(streets: StreetParams, near: np.ndarray, radius: float) -> np.ndarray:
    """Junctions (K,2) int within `radius` + one block of any of the points `near` (M,2)."""
    n = streets.grid_half_size
    grid = np.stack(np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij"), -1).reshape(-1, 2)
    dist = np.linalg.norm(grid[:, None, :] * streets.block_size - near[None, :, :], axis=-1).min(axis=1)
    return grid[dist <= radius + streets.block_size]


def sample_cyclist_size(rng: np.random.Generator) -> np.ndarray:
    """A cyclist box size (l, w, h) in metres from the realistic ranges."""
    return np.array([rng.uniform(*CYCLIST_LENGTH), rng.uniform(*CYCLIST_WIDTH), rng.uniform(*CYCLIST_HEIGHT)])


def _spawn_vehicle(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator, near: np.ndarray,
                   nodes: np.ndarray, route_length: float, category: str) -> Agent | None:
    """A car or cyclist on a random lane of a block next to one of `nodes` (K,2), or None if that spot is not
    within the spawn radius of the points `near` (M,2) or its block leaves the grid. Cyclists keep to the
    outer lane unless they turn left."""
    node = tuple(int(v) for v in nodes[rng.integers(len(nodes))])
    direction = int(rng.integers(4))
    if not inside_grid(streets, next_node(node, direction)):
        return None
    u = float(rng.uniform(22.0, streets.block_size - 22.0))
    xy = node_position(streets, node) + u * HEADINGS[direction]
    if np.min(np.linalg.norm(near - xy, axis=1)) > traffic.spawn_radius:
        return None
    if category == "Car":
        cruise, size = float(rng.uniform(*traffic.car_speed)), sample_car_size(rng)
        lane, change = int(rng.integers(streets.lanes_per_direction)), traffic.lane_change_probability
        drift = traffic.lane_drift
    else:
        cruise, size = float(rng.uniform(*traffic.cyclist_speed)), sample_cyclist_size(rng)
        lane, change, drift = streets.lanes_per_direction - 1, 0.0, traffic.cyclist_drift
    path = plan_route(streets, rng, node, direction, u, lane, route_length, change, drift * float(rng.uniform(0.4, 1)))
    return Agent(category, size, path, cruise, 0.0, cruise * float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.3, 0.9)))


def _spawn_pedestrian(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator, near: np.ndarray,
                      nodes: np.ndarray, walk_length: float) -> Agent | None:
    """A pedestrian on a sidewalk of a block next to one of `nodes` (K,2), or None if not within the spawn
    radius of `near` (M,2)."""
    block = streets.block_size
    node = tuple(int(v) for v in nodes[rng.integers(len(nodes))])
    direction = int(rng.integers(4))
    if not inside_grid(streets, next_node(node, direction)):
        return None
    side = 1.0 if rng.random() < 0.5 else -1.0
    low, high = crosswalk_band(streets)
    sway = traffic.pedestrian_sway * float(rng.uniform(0.4, 1.0))
    lateral = float(rng.uniform(low + sway, high - sway))
    u = float(rng.uniform(lateral + 2.0, block - lateral - 2.0))
    start = node_position(streets, node) + u * HEADINGS[direction]
    if np.min(np.linalg.norm(near - start, axis=1)) > traffic.spawn_radius:
        return None
    path = plan_walk(streets, rng, node, direction, side, lateral, u, walk_length, sway)
    radius = rng.uniform(0.25, 0.35)
    size = np.array([2 * radius, 2 * radius, rng.uniform(1.5, 1.9)])
    speed = float(rng.uniform(*traffic.pedestrian_speed))
    return Agent("Pedestrian", size, path, speed, 0.0, speed * float(rng.uniform(0.0, 1.0)),
                 float(rng.uniform(0.3, 0.5)))


def footprints_overlap(xy_a: np.ndarray, yaw_a: np.ndarray, size_a: np.ndarray, xy_b: np.ndarray,
                       yaw_b: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """Whether two footprints overlap at each of T instants: centres (T,2), headings (T,), sizes (l, w) (2,)
    or (T,2); uses the exact rotated-rectangle intersection of stages.geometry.boxes."""
    t = len(xy_a)
    a = np.c_[xy_a, np.zeros(t), np.broadcast_to(size_a, (t, 2)), np.ones(t), yaw_a]
    b = np.c_[xy_b, np.zeros(t), np.broadcast_to(size_b, (t, 2)), np.ones(t), yaw_b]
    return bev_intersection_pairs(a, b) > 1e-9


def first_collision(agents: list[Agent], motion: Motion, parked: list[ParkedCar],
                    margin: float = 0.1) -> tuple[int, int] | None:
    """The first (i, j) pair of agents (j = -1: a parked car) whose footprints, grown by `margin`, overlap."""
    size = np.array([a.size[:2] + 2 * margin for a in agents])
    xy, yaw = motion.xy, motion.yaw
    reach = np.linalg.norm(size, axis=1) / 2
    for i in range(len(agents)):
        for j in range(i + 1, len(agents)):
            near = np.linalg.norm(xy[i] - xy[j], axis=-1) < reach[i] + reach[j]
            if near.any() and footprints_overlap(xy[i][near], yaw[i][near], size[i], xy[j][near], yaw[j][near],
                                                 size[j]).any():
                return i, j
        for car in parked:
            near = np.linalg.norm(xy[i] - car.xy, axis=-1) < reach[i] + np.linalg.norm(car.size[:2]) / 2
            k = int(near.sum())
            if k and footprints_overlap(xy[i][near], yaw[i][near], size[i], np.tile(car.xy, (k, 1)),
                                        np.full(k, car.yaw), car.size[:2]).any():
                return i, -1
    return None


@dataclass(frozen=True)
class Traffic:
    """Agents (agent 0 is the ego car), their motion at the frame times, and the junction controls."""

    agents: list[Agent]
    motion: Motion
    controls: dict[tuple[int, int], JunctionControl]


def _motion(streets: StreetParams, agents: list[Agent], times: np.ndarray, s: np.ndarray, v: np.ndarray,
            a: np.ndarray) -> Motion:
    """Positions, headings, yaw rates and ground heights of agents from their arc lengths (A,T)."""
    xy = np.zeros(s.shape + (2,))
    yaw = np.zeros(s.shape)
    rate = np.zeros(s.shape)
    for i, agent in enumerate(agents):
        xy[i], yaw[i] = agent.path.at(s[i])
        rate[i] = v[i] * np.interp(s[i], agent.path.s, agent.path.curvature)
    return Motion(t=times, s=s, v=v, accel=a, xy=xy, yaw=yaw, yaw_rate=rate, z=ground_height(streets, xy))


def simulate_traffic(streets: StreetParams, traffic: TrafficParams, rng: np.random.Generator, ego_path: Path,
                     times: np.ndarray, substeps: int, parked: list[ParkedCar],
                     network: StreetNetwork) -> Traffic:
    """Spawn cars, cyclists and pedestrians around the ego path and simulate everyone at `times` (T,) seconds.

    The ego car is agent 0 and follows `ego_path` from s = 0, WARMUP_S before the first frame. Agents involved in a collision are dropped
    (never the ego) and the traffic re-simulated until it is collision free.
    """
    duration = float(times[-1]) + WARMUP_S
    controls = network.controls
    ego_cruise = float(rng.uniform(*traffic.ego_speed))
    driven = ego_path.xy[ego_path.s <= ego_cruise * duration + 20.0]  # where the ego will be
    near = driven[:: max(1, len(driven) // 200)]
    nodes = _candidate_nodes(streets, near, traffic.spawn_radius)
    agents = [Agent("Car", EGO_SIZE, ego_path, ego_cruise, 0.0, 0.7 * ego_cruise, 0.0)]
    for category, count, top_speed in (("Car", traffic.moving_cars, traffic.car_speed[1]),
                                       ("Cyclist", traffic.cyclists, traffic.cyclist_speed[1])):
        route_length = top_speed * 1.1 * duration + 60.0
        for _ in range(count * 20):
            if sum(a.category == category for a in agents[1:]) >= count:
                break
            agent = _spawn_vehicle(streets, traffic, rng, near, nodes, route_length, category)
            if agent is not None and all(np.linalg.norm(agent.path.xy[0] - a.path.at(a.s0)[0]) > 12.0
                                         for a in agents):
                agents.append(agent)
    walk_length = traffic.pedestrian_speed[1] * 1.1 * duration + 20.0
    for _ in range(traffic.pedestrians * 20):
        if sum(a.category == "Pedestrian" for a in agents) >= traffic.pedestrians:
            break
        ped = _spawn_pedestrian(streets, traffic, rng, near, nodes, walk_length)
        if ped is not None and all(np.linalg.norm(ped.path.xy[0] - a.path.at(a.s0)[0]) > 1.5 for a in agents):
            agents.append(ped)
    schedules = [_cruise_schedule(rng, a.cruise, duration, traffic) if a.is_vehicle else
                 _walk_schedule(rng, a.cruise, duration) for a in agents]
    noise_seeds = rng.integers(2**63, size=len(agents)).tolist() if traffic.accel_noise > 0.0 else [0] * len(agents)
    while True:
        s, v, acc = _integrate(streets, traffic, agents, schedules, controls, times, substeps, noise_seeds)
        motion = _motion(streets, agents, times, s, v, acc)
        hit = first_collision(agents, motion, parked)
        if hit is None:
            return Traffic(agents=agents, motion=motion, controls=controls)
        drop = max(hit) if hit[1] >= 0 else hit[0]
        if drop == 0:
            raise RuntimeError("the ego car collides with a parked car; the street layout is inconsistent")
        del agents[drop], schedules[drop], noise_seeds[drop]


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
