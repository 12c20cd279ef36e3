"""The street grid and lane paths through it.

World frame: x east, y north, z up, metres. Junctions sit at (i, j) * block_size for |i|, |j| <= grid_half_size;
every grid line is a two-way street, traffic keeps right. A car's route is a `Path`: the centre line of
its lanes, with smooth (cosine) lane changes and circular turns at junctions, smoothed so that the curvature
(and with it the yaw rate) builds up gradually as on a clothoid, sampled every `SAMPLE_STEP`. A pedestrian's
walk (`plan_walk`) follows the sidewalks around the blocks, turning at block corners and crossing streets
at the junctions' crosswalks.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stages.simulate.config import StreetParams

SAMPLE_STEP = 0.25
"""Spacing of path samples (metres)."""

HEADINGS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
"""Unit vectors of the four street directions, index 0 = east, counter-clockwise."""

RIGHT_TURN_RADIUS, LEFT_TURN_RADIUS = 6.0, 12.0
LANE_CHANGE_LENGTH = 35.0
MAX_LATERAL_ACCEL = 2.0
"""Comfortable lateral acceleration (m/s^2) that limits speed in turns (the default of TrafficParams.lateral_accel)."""
COMFORT_DECEL = 1.5
ROUTE_SMOOTHING = 2.0
"""Standard deviation (metres of path) of the Gaussian that rounds the corners of a car route."""
WALK_STEP, WALK_SMOOTHING = 0.1, 0.8
"""Sample spacing and corner rounding (metres) of pedestrian walks."""
DRIFT_WAVELENGTHS = (30.0, 90.0)
"""Wavelengths (metres of path) of a vehicle's sideways drift within its lane."""
SWAY_WAVELENGTHS = (6.0, 20.0)
"""Wavelengths (metres of walk) of a pedestrian's sideways weaving."""
WALK_TURN_WEIGHTS = {"turn": 0.4, "cross": 0.35, "cross-turn": 0.25}
"""At a block corner a pedestrian turns along the block, crosses straight on, or turns and crosses."""


def _smoothed(path: np.ndarray, sigma: float) -> np.ndarray:
    """A polyline (K, D) smoothed along its samples by a Gaussian of ``sigma`` samples, ends held (scipy is
    imported here: only simulating needs it, not resolving versions)."""
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(path, sigma, axis=0, mode="nearest")


def road_half_width(streets: StreetParams) -> float:
    """Distance from a street's centre line to its curb (metres): lanes plus parking strip."""
    return streets.lanes_per_direction * streets.lane_width + streets.parking_width


def lane_offset(streets: StreetParams, lane: int) -> float:
    """Distance of lane `lane` (0 = next to the centre line) right of the centre line (metres)."""
    return (lane + 0.5) * streets.lane_width


def right_normal(direction: np.ndarray) -> np.ndarray:
    """Unit vector 90 degrees clockwise of `direction` (2,)."""
    return np.array([direction[1], -direction[0]])


def distance_to_street_lines(streets: StreetParams, xy: np.ndarray) -> np.ndarray:
    """Distance (...,) metres of points (...,2) to the nearest street centre line (x or y a multiple of the block)."""
    offset = np.abs(xy - np.round(xy / streets.block_size) * streets.block_size)
    return offset.min(axis=-1)


def ground_height(streets: StreetParams, xy: np.ndarray) -> np.ndarray:
    """Height (...,) of the surface under points (...,2): 0 on the road, the curb height on sidewalks."""
    return np.where(distance_to_street_lines(streets, xy) < road_half_width(streets), 0.0, streets.curb_height)


def crosswalk_band(streets: StreetParams) -> tuple[float, float]:
    """Distances (metres) from a street's centre line between which pedestrians walk along it (sway
    included); a crossing of the perpendicular street at a junction lies this far from the junction centre.
    It keeps walkers (radius <= 0.35 m) clear of the curb-side poles and trunks (0.5 m behind the curb,
    radius <= 0.25 m) and of the buildings (behind the sidewalk)."""
    rh = road_half_width(streets)
    return rh + 1.2, rh + streets.sidewalk_width - 0.8


def stop_line_distance(streets: StreetParams) -> float:
    """Distance (metres) from a junction centre of its stop lines: just before the crosswalks."""
    return road_half_width(streets) + streets.sidewalk_width + 0.5


@dataclass(frozen=True)
class Path:
    """A planar curve sampled by arc length: s (N,), xy (N,2), heading (N,) unwrapped radians, curvature (N,)."""

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray

    @staticmethod
    def from_points(xy: np.ndarray) -> Path:
        """Path through dense points (N,2) (consecutive duplicates removed)."""
        keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6]
        xy = xy[keep]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
        d = np.gradient(xy, s, axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        return Path(s=s, xy=xy, heading=heading, curvature=np.gradient(heading, s))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (...,2) and headings (...) at arc lengths s (clamped to the path)."""
        s = np.asarray(s, dtype=np.float64)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        return np.stack([x, y], axis=-1), np.interp(s, self.s, self.heading)

    def speed_limit(self, cruise: float, lateral_accel: float = MAX_LATERAL_ACCEL) -> np.ndarray:
        """Highest speed (N,) at each sample: cruise, curvature-limited (at most `lateral_accel` m/s^2
        sideways), braking comfortably into turns and to a stop at the end of the path."""
        v = np.minimum(cruise, np.sqrt(lateral_accel / np.maximum(np.abs(self.curvature), 1e-6)))
        v[-1] = 0.0
        ds = np.diff(self.s)
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2.0 * COMFORT_DECEL * ds[i]))
        return v


@dataclass(frozen=True)
class Leg:
    """A straight run along one street line: points origin + u * HEADINGS[direction] for u in [u0, u1], shifted
    right of the line by the lane offset (offset0, then the targets of the lane changes)."""

    origin: np.ndarray
    direction: int
    u0: float
    u1: float
    offset0: float
    changes: tuple[tuple[float, float], ...]
    """Lane changes as (u where it starts, new offset); each takes LANE_CHANGE_LENGTH metres."""

    def sample(self) -> np.ndarray:
        """Points (N,2) every SAMPLE_STEP from u0 to u1."""
        u = np.linspace(self.u0, self.u1, max(2, int(np.ceil((self.u1 - self.u0) / SAMPLE_STEP)) + 1))
        offset = np.full_like(u, self.offset0)
        current = self.offset0
        for u_start, target in self.changes:
            w = np.clip((u - u_start) / LANE_CHANGE_LENGTH, 0.0, 1.0)
            blend = 0.5 - 0.5 * np.cos(np.pi * w)
            offset = np.where(u >= u_start, current + (target - current) * blend, offset)
            current = target
        e = HEADINGS[self.direction]
        n = right_normal(e)
        return self.origin + u[:, None] * e + offset[:, None] * n


def turn_arc(node: np.ndarray, d_in: int, d_out: int, o_in: float, o_out: float) -> tuple[np.ndarray, float, float]:
    """Circular arc (N,2) turning at junction `node` from direction d_in to d_out (one 90-degree step).

    o_in/o_out are the lane offsets right of the street lines. Returns the arc points and the distances from
    the node at which the incoming leg must end (negative: before the node) and the outgoing leg starts.
    """
    e1, e2 = HEADINGS[d_in], HEADINGS[d_out]
    n1 = right_normal(e1)
    right = np.allclose(e2, n1)
    r = RIGHT_TURN_RADIUS if right else LEFT_TURN_RADIUS
    along_in = -o_out if right else o_out
    corner = node + along_in * e1 + o_in * n1
    t1 = corner - r * e1
    center = t1 + (r if right else -r) * n1
    a0 = np.arctan2(t1[1] - center[1], t1[0] - center[0])
    sweep = -np.pi / 2 if right else np.pi / 2
    n = max(4, int(np.ceil(abs(sweep) * r / SAMPLE_STEP)))
    a = a0 + np.linspace(0.0, sweep, n + 1)
    arc = center + r * np.stack([np.cos(a), np.sin(a)], axis=1)
    u_end = along_in - r
    v_start = (o_in if right else -o_in) + r
    return arc, u_end, v_start


def node_position(streets: StreetParams, node: tuple[int, int]) -> np.ndarray:
    """World (x, y) of junction (i, j)."""
    return np.array(node, dtype=np.float64) * streets.block_size


def next_node(node: tuple[int, int], direction: int) -> tuple[int, int]:
    """The junction one block away from `node` in `direction`."""
    step = HEADINGS[direction].astype(int)
    return node[0] + int(step[0]), node[1] + int(step[1])


def inside_grid(streets: StreetParams, node: tuple[int, int]) -> bool:
    """Whether junction `node` exists."""
    return max(abs(node[0]), abs(node[1])) <= streets.grid_half_size


def wander(path_xy: np.ndarray, rng: np.random.Generator, amplitude: float, wavelengths: tuple[float, float],
           step: float) -> np.ndarray:
    """Points (N,2) of a path sampled every `step` metres, shifted sideways by a smooth random offset: the sum
    of three sinusoids of arc length with wavelengths in `wavelengths` (metres) and random phases, scaled so
    its largest value is `amplitude` metres (a driver's drift within the lane, a walker's sway)."""
    if amplitude <= 0.0 or len(path_xy) < 3:
        return path_xy
    s = np.arange(len(path_xy)) * step
    offset = sum(np.sin(2 * np.pi * s / rng.uniform(*wavelengths) + rng.uniform(0, 2 * np.pi)) for _ in range(3))
    offset *= amplitude / max(np.max(np.abs(offset)), 1e-9)
    d = np.gradient(path_xy, axis=0)
    normal = np.c_[-d[:, 1], d[:, 0]] / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    return path_xy + offset[:, None] * normal


def plan_route(streets: StreetParams, rng: np.random.Generator, start: tuple[int, int], direction: int,
               u_start: float, lane: int, length: float, lane_change_probability: float,
               drift: float = 0.0, keep_to: Callable[[tuple[int, int], int], bool] | None = None) -> Path:
    """A random route of at least `length` metres from `u_start` metres past junction `start`.

    At every junction the car goes straight (60%), turns left or right (20% each) while staying in the grid
    (with `keep_to`, only onto the streets (junction, direction) for which keep_to is true, where there is one);
    it changes to the outer lane before a right turn and the inner lane before a left turn, and otherwise
    changes lane with `lane_change_probability` per block. With `drift` > 0 the car drifts up to that many
    metres sideways within its lane (wavelengths DRIFT_WAVELENGTHS).
    """
    lanes = streets.lanes_per_direction
    block = streets.block_size
    pieces: list[np.ndarray] = []
    node, d = start, direction
    leg_origin, leg_u0, leg_dir = node_position(streets, node), u_start, d
    offset, changes = lane_offset(streets, lane), []
    block_u0 = u_start  # u (relative to leg origin) where free lane changes may start in this block
    travelled, u_block_start = 0.0, 0.0
    while True:
        target = next_node(node, d)
        choices = []
        for turn, weight in ((0, 0.6), (1, 0.2), (-1, 0.2)):
            d_new = (d + turn) % 4
            if inside_grid(streets, next_node(target, d_new)):
                choices.append((turn, weight))
        if keep_to is not None:
            choices = [c for c in choices if keep_to(target, (d + c[0]) % 4)] or choices
        turns, weights = zip(*choices)
        turn = int(rng.choice(np.array(turns), p=np.array(weights) / sum(weights)))
        u_node = u_block_start + block  # the target junction's u along the current leg
        needed = lanes - 1 if turn == -1 else 0 if turn == 1 else None
        current_lane = round(offset / streets.lane_width - 0.5)
        if needed is None and lanes > 1 and rng.random() < lane_change_probability:
            needed = 1 - current_lane if lanes == 2 else int(rng.integers(lanes))
        change_room = (block_u0 + 15.0, u_node - 25.0 - LANE_CHANGE_LENGTH)
        if needed is not None and needed != current_lane and change_room[1] > change_room[0]:
            changes.append((float(rng.uniform(*change_room)), lane_offset(streets, needed)))
            offset = lane_offset(streets, needed)
        travelled = u_node - leg_u0 + sum(len(p) * SAMPLE_STEP for p in pieces)
        if turn == 0:
            node, u_block_start, block_u0 = target, u_node, u_node + 15.0
            if travelled >= length:
                leg_end = u_node
                pieces.append(Leg(leg_origin, leg_dir, leg_u0, leg_end, lane_offset(streets, lane),
                                  tuple(changes)).sample())
                break
            continue
        d_new = (d + turn) % 4
        node_xy = node_position(streets, target)
        o_out = lane_offset(streets, lanes - 1 if turn == -1 else 0)
        arc, u_end, v_start = turn_arc(node_xy, d, d_new, offset, o_out)
        pieces.append(Leg(leg_origin, leg_dir, leg_u0, u_node + u_end, lane_offset(streets, lane),
                          tuple(changes)).sample())
        pieces.append(arc)
        if travelled >= length:
            break
        node, d = target, d_new
        leg_origin, leg_dir, leg_u0 = node_xy, d_new, v_start
        lane = lanes - 1 if turn == -1 else 0
        offset, changes, u_block_start, block_u0 = o_out, [], 0.0, v_start
    xy = _smoothed(np.concatenate(pieces), ROUTE_SMOOTHING / SAMPLE_STEP)
    return Path.from_points(wander(xy, rng, drift, DRIFT_WAVELENGTHS, SAMPLE_STEP))


def _segment(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Points (N,2) every WALK_STEP from a to b (a included, b excluded)."""
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / WALK_STEP)))
    return a + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (b - a)


def plan_walk(streets: StreetParams, rng: np.random.Generator, node: tuple[int, int], direction: int, side: float,
              lateral: float, u_start: float, length: float, sway: float = 0.0) -> Path:
    """A pedestrian walk of at least `length` metres along sidewalks, turning and crossing at block corners.

    The walk starts `u_start` metres past junction `node` in `direction`, `lateral` metres from the street's
    centre line on its right (`side` +1) or left (-1). At every block corner it turns along the block, crosses
    the street ahead, or turns and crosses its own street (WALK_TURN_WEIGHTS), staying inside the grid;
    corners are rounded over WALK_SMOOTHING metres. With `sway` > 0 the walker weaves up to that many metres
    sideways (wavelengths SWAY_WAVELENGTHS).
    """
    block = streets.block_size
    origin = node_position(streets, node)
    e = HEADINGS[direction]
    n = side * right_normal(e)
    points = [origin + u_start * e + lateral * n]
    travelled = 0.0
    while travelled < length:
        corner = origin + (block - lateral) * e + lateral * n
        travelled += float(np.linalg.norm(corner - points[-1]))
        points.append(corner)
        junction = origin + block * e
        options = []
        for kind, weight in WALK_TURN_WEIGHTS.items():
            new_e = {"turn": n, "cross": e, "cross-turn": -n}[kind]
            ahead = junction + (block if kind == "cross" else 0.0) * e + (block if kind != "cross" else 0.0) * new_e
            if max(abs(ahead / block)) <= streets.grid_half_size + 1e-9:
                options.append((kind, weight))
        kinds, weights = zip(*options)
        kind = str(rng.choice(np.array(kinds), p=np.array(weights) / sum(weights)))
        if kind == "cross":
            far = corner + 2.0 * lateral * e
            points.append(far)
            travelled += 2.0 * lateral
            origin = junction
        elif kind == "turn":
            origin, e, n = junction, n, -e
        else:
            far = corner - 2.0 * lateral * n
            points.append(far)
            travelled += 2.0 * lateral
            origin, e, n = junction, -n, -e
    dense = np.concatenate([_segment(a, b) for a, b in itertools.pairwise(points)] + [points[-1][None]])
    dense = _smoothed(dense, WALK_SMOOTHING / WALK_STEP)
    return Path.from_points(wander(dense, rng, sway, SWAY_WAVELENGTHS, WALK_STEP))
