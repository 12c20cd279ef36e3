"""Static street scenes: sidewalks with curbs, buildings and walls, poles and trees, parked cars.

Only the city blocks near the ego route are built. Each block is the square between four junctions; its
frontage along each street holds a sidewalk raised by the curb height, a row of buildings or walls behind
it, street furniture along the curb and parked cars in the parking strip (kept clear of junctions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.simulate.config import StreetParams
from stages.simulate.raycast import Primitives, boxes, cylinders, spheres
from stages.simulate.roads import road_half_width

CAR_LENGTH, CAR_WIDTH, CAR_HEIGHT = (3.5, 5.2), (1.6, 2.0), (1.4, 1.8)
"""Ranges of car sizes (metres)."""
SETBACK_MAX = 2.0
"""Buildings stand 0..SETBACK_MAX metres behind the sidewalk; the sidewalk slab reaches that far."""
PIECE_LENGTH = 12.0
"""Long slabs are cut into pieces of at most this length so the ray caster's culling stays tight."""
JUNCTION_CLEARANCE = 25.0
"""No parked cars within this distance (metres) of a junction, so turning cars never meet them."""


@dataclass(frozen=True)
class ParkedCar:
    """A static car: centre (x, y) world, heading (rad), size (l, w, h) metres."""

    xy: np.ndarray
    yaw: float
    size: np.ndarray


@dataclass(frozen=True)
class StaticScene:
    """Everything that does not move: its surfaces and the parked cars among them (which are labelled)."""

    primitives: Primitives
    parked: list[ParkedCar]


def sample_car_size(rng: np.random.Generator) -> np.ndarray:
    """A car size (l, w, h) in metres from the realistic ranges."""
    return np.array([rng.uniform(*CAR_LENGTH), rng.uniform(*CAR_WIDTH), rng.uniform(*CAR_HEIGHT)])


def car_primitives(xy: np.ndarray, yaw: np.ndarray, size: np.ndarray, reflectivity: np.ndarray) -> Primitives:
    """Cars as two boxes each (body above the wheels, cabin): xy (N,2), yaw (N,), size (N,3), reflectivity (N,).

    Every surface lies inside the car's label box (centre (x, y, h/2), size l w h, heading yaw).
    """
    xy, yaw, size = np.atleast_2d(xy), np.atleast_1d(yaw), np.atleast_2d(size)
    n = len(xy)
    length, width, height = size[:, 0], size[:, 1], size[:, 2]
    body_bottom, body_top = np.full(n, 0.25), 0.6 * height
    body = boxes(np.c_[xy, 0.5 * (body_bottom + body_top)], np.c_[length, width, body_top - body_bottom],
                 yaw, reflectivity)
    shift = -0.05 * length
    cabin_xy = xy + shift[:, None] * np.c_[np.cos(yaw), np.sin(yaw)]
    cabin = boxes(np.c_[cabin_xy, 0.5 * (body_top + height)], np.c_[0.55 * length, 0.92 * width, height - body_top],
                  yaw, np.full(n, 0.1))
    return Primitives.concat([body, cabin])


def cyclist_primitives(xy: np.ndarray, yaw: np.ndarray, size: np.ndarray, reflectivity: np.ndarray) -> Primitives:
    """Cyclists on the road as a bicycle (a thin box, wheels to handlebar) and a rider (a vertical cylinder
    over the saddle): xy (N,2), yaw (N,), size (N,3) of the label box, reflectivity (N,).

    Every surface lies inside the label box (centre (x, y, h/2), size l w h, heading yaw).
    """
    xy, yaw, size = np.atleast_2d(xy), np.atleast_1d(yaw), np.atleast_2d(size)
    length, width, height = size[:, 0], size[:, 1], size[:, 2]
    bike_top = 0.6 * height
    bike = boxes(np.c_[xy, 0.5 * bike_top], np.c_[0.98 * length, np.minimum(0.15, width), bike_top], yaw,
                 reflectivity)
    radius = np.minimum(0.22, 0.45 * width)
    rider_xy = xy - (0.1 * length)[:, None] * np.c_[np.cos(yaw), np.sin(yaw)]
    rider = cylinders(rider_xy, 0.45 * height, height, radius, np.full(len(xy), 0.35))
    return Primitives.concat([bike, rider])


def _strip_pieces(x0: float, x1: float, y0: float, y1: float, z_top: float, refl: float) -> Primitives:
    """An axis-aligned slab [x0,x1] x [y0,y1] x [0,z_top], cut along its long side into short pieces."""
    long_x = (x1 - x0) >= (y1 - y0)
    lo, hi = (x0, x1) if long_x else (y0, y1)
    n = max(1, int(np.ceil((hi - lo) / PIECE_LENGTH)))
    edges = np.linspace(lo, hi, n + 1)
    mids, lens = 0.5 * (edges[1:] + edges[:-1]), np.diff(edges)
    if long_x:
        centers = np.c_[mids, np.full(n, 0.5 * (y0 + y1)), np.full(n, z_top / 2)]
        sizes = np.c_[lens, np.full(n, y1 - y0), np.full(n, z_top)]
    else:
        centers = np.c_[np.full(n, 0.5 * (x0 + x1)), mids, np.full(n, z_top / 2)]
        sizes = np.c_[np.full(n, x1 - x0), lens, np.full(n, z_top)]
    return boxes(centers, sizes, np.zeros(n), np.full(n, refl))


def _frontage(streets: StreetParams, rng: np.random.Generator, origin: np.ndarray, along: np.ndarray,
              inward: np.ndarray, side_length: float) -> tuple[list[Primitives], list[ParkedCar]]:
    """Buildings, furniture and parked cars of one block side.

    `origin` (2,) is the block corner at the curb, `along` (2,) the unit direction of the side, `inward` (2,)
    the unit normal pointing into the block; the street's centre line lies road_half_width outwards.
    """
    parts: list[Primitives] = []
    yaw_along = float(np.arctan2(along[1], along[0]))
    sw = streets.sidewalk_width
    u = rng.uniform(0.0, 3.0)
    lots_c, lots_s, lots_r = [], [], []
    while u < side_length - 6.0:
        width = min(rng.uniform(8.0, 25.0), side_length - u)
        if rng.random() < streets.wall_probability:
            if rng.random() < 0.5:
                depth, height, inset, refl = 0.3, rng.uniform(1.0, 2.5), sw + 0.2, 0.4
            else:
                parts.append(_fence(rng, origin, along, inward, u, width, sw + 0.2, yaw_along))
                u += width + rng.uniform(0.0, 5.0)
                continue
        else:
            depth = rng.uniform(8.0, min(20.0, side_length / 2 - sw - SETBACK_MAX - 1.0))
            height, inset, refl = rng.uniform(*streets.building_height), sw + rng.uniform(0.0, SETBACK_MAX), rng.uniform(0.2, 0.6)
            parts.append(_facade_details(rng, origin, along, inward, u, width, inset, height, yaw_along))
            if inset - sw > 1.2:
                parts.append(_hedge(rng, origin, along, inward, u, width, sw, inset, streets.curb_height))
        center = origin + (u + width / 2) * along + (inset + depth / 2) * inward
        lots_c.append([center[0], center[1], height / 2])
        lots_s.append([width, depth, height])
        lots_r.append(refl)
        u += width + rng.uniform(0.0, 5.0)
    if lots_c:
        parts.append(boxes(np.array(lots_c), np.array(lots_s), np.full(len(lots_c), yaw_along), np.array(lots_r)))
    parts.extend(_furniture(streets, rng, origin, along, inward, side_length))
    parked = _parked_cars(streets, rng, origin, along, inward, side_length)
    return parts, parked


def _facade_details(rng: np.random.Generator, origin: np.ndarray, along: np.ndarray, inward: np.ndarray, u: float,
                    width: float, inset: float, height: float, yaw: float) -> Primitives:
    """Balconies, bay windows and cornices standing 0.3-1.2 m out of a facade (lot from u to u + width along
    the side, facade `inset` metres behind the curb, `height` tall), all above 2.5 m so walkers pass under."""
    count = int(rng.integers(1, 4 + int(width // 6)))
    centers, sizes, refl = [], [], []
    for _ in range(count):
        w, d = rng.uniform(1.2, min(5.0, width)), rng.uniform(0.3, 1.2)
        h = rng.uniform(0.3, 3.0)
        z0 = rng.uniform(2.5, max(2.6, height - h - 0.2))
        if z0 + h > height:
            continue
        c = origin + rng.uniform(u + w / 2, u + width - w / 2) * along + (inset - d / 2) * inward
        centers.append([c[0], c[1], z0 + h / 2])
        sizes.append([w, d, h])
        refl.append(rng.uniform(0.15, 0.7))
    if not centers:
        return boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    return boxes(np.array(centers), np.array(sizes), np.full(len(centers), yaw), np.array(refl))


def _hedge(rng: np.random.Generator, origin: np.ndarray, along: np.ndarray, inward: np.ndarray, u: float,
           width: float, sidewalk: float, inset: float, z0: float) -> Primitives:
    """Bushes in the front yard between the sidewalk's back edge and a facade: clumps of overlapping spheres
    of 0.25-0.6 m (an irregular, leafy volume), none reaching onto the sidewalk."""
    room = inset - sidewalk
    spheres_c, radii = [], []
    for centre_u in np.arange(u + 1.0, u + width - 1.0, rng.uniform(1.5, 4.0)):
        for _ in range(int(rng.integers(2, 6))):
            r = rng.uniform(0.25, min(0.6, room / 2))
            lateral = rng.uniform(sidewalk + r, inset - r)
            c = origin + (centre_u + rng.uniform(-0.6, 0.6)) * along + lateral * inward
            spheres_c.append([c[0], c[1], z0 + rng.uniform(0.2, 0.9)])
            radii.append(r)
    if not spheres_c:
        return spheres(np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    return spheres(np.array(spheres_c), np.array(radii), rng.uniform(0.15, 0.35, len(radii)))


def _fence(rng: np.random.Generator, origin: np.ndarray, along: np.ndarray, inward: np.ndarray, u: float,
           width: float, inset: float, yaw: float) -> Primitives:
    """A see-through fence: posts every 2-2.5 m and two rails (thin boxes), `inset` metres behind the curb."""
    height = rng.uniform(0.9, 1.6)
    posts = np.arange(u, u + width + 1e-6, rng.uniform(2.0, 2.5))
    line = origin[None, :] + posts[:, None] * along + inset * inward
    post_boxes = (np.c_[line, np.full(len(posts), height / 2)], np.tile([0.08, 0.08, height], (len(posts), 1)))
    mid = origin + (u + width / 2) * along + inset * inward
    rails = (np.array([[mid[0], mid[1], 0.35 * height], [mid[0], mid[1], 0.9 * height]]),
             np.array([[width, 0.05, 0.08], [width, 0.05, 0.08]]))
    centers, sizes = np.concatenate([post_boxes[0], rails[0]]), np.concatenate([post_boxes[1], rails[1]])
    return boxes(centers, sizes, np.full(len(centers), yaw), np.full(len(centers), 0.45))


def _furniture(streets: StreetParams, rng: np.random.Generator, origin: np.ndarray, along: np.ndarray,
               inward: np.ndarray, side_length: float) -> list[Primitives]:
    """Poles and trees 0.5 m behind the curb of one block side, clear of the corners where people walk round
    the block and cross."""
    z0 = streets.curb_height
    clear = streets.sidewalk_width + 1.0
    u = rng.uniform(clear, clear + 7.0)
    poles, trees = [], []
    while u < side_length - clear:
        xy = origin + u * along + 0.5 * inward
        if rng.random() < 0.5:
            poles.append([xy[0], xy[1], rng.uniform(4.0, 9.0), rng.uniform(0.08, 0.15)])
        else:
            crown_r = rng.uniform(1.2, 2.5)
            crown_z = max(rng.uniform(2.5, 4.0) + 0.5 * crown_r, 3.2 + crown_r)
            trees.append([xy[0], xy[1], crown_z, rng.uniform(0.12, 0.25), crown_r])
        u += rng.uniform(*streets.furniture_spacing)
    parts = []
    if poles:
        p = np.array(poles)
        parts.append(cylinders(p[:, :2], np.full(len(p), z0), z0 + p[:, 2], p[:, 3], np.full(len(p), 0.5)))
    if trees:
        t = np.array(trees)
        parts.append(cylinders(t[:, :2], np.full(len(t), z0), z0 + t[:, 2], t[:, 3], np.full(len(t), 0.3)))
        parts.append(_crowns(rng, np.c_[t[:, :2], z0 + t[:, 2]], t[:, 4]))
    return parts


def _crowns(rng: np.random.Generator, centers: np.ndarray, radii: np.ndarray) -> Primitives:
    """Tree crowns as irregular leafy volumes: per crown (centre (3,), radius R) a core sphere of 0.6 R and
    4-7 lobes of 0.35-0.55 R scattered within it, none lower than the core's bottom."""
    cs, rs = [], []
    for c, big in zip(centers, radii, strict=True):
        cs.append(c)
        rs.append(0.6 * big)
        for _ in range(int(rng.integers(4, 8))):
            r = rng.uniform(0.35, 0.55) * big
            d = rng.normal(size=3)
            d = d / np.linalg.norm(d) * rng.uniform(0.3, 0.9) * (big - r)
            d[2] = max(d[2], r - 0.6 * big)  # the lobe's bottom stays above the core's
            cs.append(c + d)
            rs.append(r)
    return spheres(np.array(cs), np.array(rs), rng.uniform(0.12, 0.3, len(rs)))


REAR_MARGIN = 12.0
"""Rear buildings start this far (metres) behind the back of the sidewalk strip, behind the shallowest
frontage buildings (8 m deep)."""


def _rear_buildings(streets: StreetParams, rng: np.random.Generator, x0: float, x1: float, y0: float,
                    y1: float) -> Primitives:
    """The built-up interior of the block [x0,x1] x [y0,y1] (curb lines, metres): one box behind the frontage
    lots, REAR_MARGIN metres behind the sidewalk strip, of a height drawn from streets.rear_building_height."""
    inset = streets.sidewalk_width + SETBACK_MAX + REAR_MARGIN
    size = np.array([[x1 - x0 - 2 * inset, y1 - y0 - 2 * inset, rng.uniform(*streets.rear_building_height)]])
    center = np.array([[(x0 + x1) / 2, (y0 + y1) / 2, size[0, 2] / 2]])
    return boxes(center, size, np.zeros(1), rng.uniform(0.2, 0.6, 1))


def _parked_cars(streets: StreetParams, rng: np.random.Generator, origin: np.ndarray, along: np.ndarray,
                 inward: np.ndarray, side_length: float) -> list[ParkedCar]:
    """Cars in the parking strip beside one block side, heading with the traffic of that side."""
    lateral = -0.5 * streets.parking_width
    rh = road_half_width(streets)
    # traffic keeps right: the lane beside this curb runs with `along` when `inward` is along's right normal
    with_along = np.allclose(inward, [along[1], -along[0]])
    heading = float(np.arctan2(along[1], along[0])) + (0.0 if with_along else np.pi)
    cars = []
    u = JUNCTION_CLEARANCE - rh
    while u < side_length - (JUNCTION_CLEARANCE - rh) - 6.0:
        if rng.random() < streets.parking_probability:
            size = sample_car_size(rng)
            xy = origin + (u + 3.25 + rng.uniform(-0.4, 0.4)) * along + (lateral + rng.uniform(-0.1, 0.1)) * inward
            cars.append(ParkedCar(xy=xy, yaw=heading + rng.uniform(-0.03, 0.03), size=size))
        u += 6.5
    return cars


def build_static_scene(streets: StreetParams, rng: np.random.Generator, route_xy: np.ndarray,
                       reach: float, sidewalk_slabs: bool = True) -> StaticScene:
    """Blocks within `reach` metres of any route point (M,2): sidewalks, buildings, furniture, parked cars.

    Without `sidewalk_slabs` the raised sidewalks are left to the ground (a terrain height field with the
    curb step) instead of being slabs on the plane z = 0."""
    block, n = streets.block_size, streets.grid_half_size
    rh, sw = road_half_width(streets), streets.sidewalk_width
    strip = sw + SETBACK_MAX
    parts: list[Primitives] = []
    parked: list[ParkedCar] = []
    for i in range(-n - 1, n + 1):
        for j in range(-n - 1, n + 1):
            x0, x1, y0, y1 = i * block + rh, (i + 1) * block - rh, j * block + rh, (j + 1) * block - rh
            dx = np.maximum(np.maximum(x0 - route_xy[:, 0], route_xy[:, 0] - x1), 0.0)
            dy = np.maximum(np.maximum(y0 - route_xy[:, 1], route_xy[:, 1] - y1), 0.0)
            block_rng = np.random.default_rng(rng.integers(2**63))
            if np.min(np.hypot(dx, dy)) > reach:
                continue
            side = x1 - x0
            z = streets.curb_height
            if sidewalk_slabs:
                parts += [_strip_pieces(x0, x1, y0, y0 + strip, z, 0.25),
                          _strip_pieces(x0, x1, y1 - strip, y1, z, 0.25),
                          _strip_pieces(x0, x0 + strip, y0 + strip, y1 - strip, z, 0.25),
                          _strip_pieces(x1 - strip, x1, y0 + strip, y1 - strip, z, 0.25)]
            corners_sides = [
                (np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0])),
                (np.array([x1, y0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0])),
                (np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0])),
                (np.array([x0, y1]), np.array([0.0, -1.0]), np.array([1.0, 0.0])),
            ]
            for origin, along, inward in corners_sides:
                side_parts, side_cars = _frontage(streets, block_rng, origin, along, inward, side)
                parts += side_parts
                parked += side_cars
            if streets.rear_building_height is not None:
                parts.append(_rear_buildings(streets, block_rng, x0, x1, y0, y1))
    if parked:
        parts.append(car_primitives(np.array([c.xy for c in parked]), np.array([c.yaw for c in parked]),
                                    np.array([c.size for c in parked]), rng.uniform(0.3, 0.9, len(parked))))
    prims = Primitives.concat(parts) if parts else boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    return StaticScene(primitives=Primitives(prims.kinds, prims.params, prims.reflectivity, 0.0, 0.15), parked=parked)
