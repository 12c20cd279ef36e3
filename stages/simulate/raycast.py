"""Exact ray casting against analytic primitives: a ground plane (or a terrain height field), yaw-oriented boxes,
vertical cylinders, spheres.

A scene at one instant is a `Primitives` set. `cast_scan` shoots the rays of a spinning LiDAR (a grid of
rings x azimuth columns, fixed in the sensor frame) and returns, per ray, the distance to the nearest
surface. Each primitive is tested only against the rays inside the angular footprint of its bounding
sphere (a cone around the sensor; conservative, so the nearest hit is exact), which keeps the work
proportional to the visible surface instead of rays x primitives.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

if TYPE_CHECKING:
    from stages.simulate.terrain import Terrain

BOX, CYLINDER, SPHERE = 1, 2, 3
"""Primitive kinds. Parameter rows (7 float64): BOX cx cy cz half_l half_w half_h yaw;
CYLINDER cx cy z0 z1 radius 0 0 (vertical axis); SPHERE cx cy cz radius 0 0 0."""

GROUND_HIT, NO_HIT = -2, -1
"""Hit ids of a ray that hit the ground plane or nothing; other ids index the primitives."""

_EPS = 1e-9
TERRAIN_FINE_STEP = 0.1
"""Ray-marching step (metres along the ray) within a curb height of the terrain."""


@dataclass(frozen=True)
class Primitives:
    """Surfaces of a scene at one instant, world frame (metres).

    kinds: (P,) int8 BOX/CYLINDER/SPHERE; params: (P,7) float64 rows as documented at BOX;
    reflectivity: (P,) float32 in [0,1]; ground_z: height of the ground plane; ground_reflectivity.
    """

    kinds: np.ndarray
    params: np.ndarray
    reflectivity: np.ndarray
    ground_z: float = 0.0
    ground_reflectivity: float = 0.3

    def __len__(self) -> int:
        return int(self.kinds.shape[0])

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        """Join primitive sets (ground taken from the first)."""
        return Primitives(
            kinds=np.concatenate([p.kinds for p in parts]).astype(np.int8),
            params=np.concatenate([p.params for p in parts]).reshape(-1, 7),
            reflectivity=np.concatenate([p.reflectivity for p in parts]).astype(np.float32),
            ground_z=parts[0].ground_z,
            ground_reflectivity=parts[0].ground_reflectivity,
        )


    def lifted(self, dz: np.ndarray) -> Primitives:
        """The same surfaces, primitive i raised by dz[i] metres (dz (P,))."""
        params = self.params.copy()
        params[:, 2] += dz
        cylinder = self.kinds == CYLINDER
        params[cylinder, 3] += dz[cylinder]  # a cylinder's top height
        return Primitives(self.kinds, params, self.reflectivity, self.ground_z, self.ground_reflectivity)


def boxes(centers: np.ndarray, sizes: np.ndarray, yaws: np.ndarray, reflectivity: np.ndarray) -> Primitives:
    """Boxes from centres (N,3), full sizes l w h (N,3), yaws (N,) radians and reflectivities (N,)."""
    n = len(centers)
    params = np.zeros((n, 7))
    params[:, 0:3] = centers
    params[:, 3:6] = np.asarray(sizes) / 2.0
    params[:, 6] = yaws
    return Primitives(np.full(n, BOX, np.int8), params, np.asarray(reflectivity, np.float32).reshape(n))


def cylinders(xy: np.ndarray, z0: np.ndarray, z1: np.ndarray, radius: np.ndarray,
              reflectivity: np.ndarray) -> Primitives:
    """Vertical cylinders: axis positions (N,2), bottom and top heights (N,), radii (N,), reflectivities (N,)."""
    n = len(xy)
    params = np.zeros((n, 7))
    params[:, 0:2] = xy
    params[:, 2], params[:, 3], params[:, 4] = z0, z1, radius
    return Primitives(np.full(n, CYLINDER, np.int8), params, np.asarray(reflectivity, np.float32).reshape(n))


def spheres(centers: np.ndarray, radius: np.ndarray, reflectivity: np.ndarray) -> Primitives:
    """Spheres from centres (N,3), radii (N,) and reflectivities (N,)."""
    n = len(centers)
    params = np.zeros((n, 7))
    params[:, 0:3] = centers
    params[:, 3] = radius
    return Primitives(np.full(n, SPHERE, np.int8), params, np.asarray(reflectivity, np.float32).reshape(n))


def bounding_spheres(prims: Primitives) -> tuple[np.ndarray, np.ndarray]:
    """Centres (P,3) and radii (P,) of spheres enclosing each primitive."""
    p = prims.params
    centers = p[:, 0:3].copy()
    radii = np.zeros(len(prims))
    box = prims.kinds == BOX
    radii[box] = np.linalg.norm(p[box, 3:6], axis=1)
    cyl = prims.kinds == CYLINDER
    centers[cyl, 2] = 0.5 * (p[cyl, 2] + p[cyl, 3])
    radii[cyl] = np.hypot(p[cyl, 4], 0.5 * (p[cyl, 3] - p[cyl, 2]))
    sph = prims.kinds == SPHERE
    radii[sph] = p[sph, 3]
    return centers, radii


def ray_directions(elevations_deg: np.ndarray, azimuth_steps: int) -> np.ndarray:
    """Unit ray directions in the sensor frame, (H, W, 3): ring h at elevation h, column c at azimuth (c+0.5)*2pi/W."""
    el = np.deg2rad(np.asarray(elevations_deg, dtype=np.float64))[:, None]
    az = ((np.arange(azimuth_steps) + 0.5) * (2.0 * np.pi / azimuth_steps))[None, :]
    return np.stack(np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), axis=-1)


def footprints(prims: Primitives, rotation: np.ndarray, origin: np.ndarray, elevations_deg: np.ndarray,
               azimuth_steps: int, max_range: float) -> np.ndarray:
    """Ring and column ranges of the rays that may hit each primitive, (P,4) int64: r0 r1 c0 c1 (inclusive).

    Columns may run past [0, W) and wrap around; r0 > r1 marks a primitive out of view or out of range.
    `rotation` (3,3) and `origin` (3,) are the sensor->world pose.
    """
    centers, radii = bounding_spheres(prims)
    local = (centers - origin) @ rotation  # world -> sensor frame: R^T (c - o)
    dist = np.linalg.norm(local, axis=1)
    rho = np.hypot(local[:, 0], local[:, 1])
    margin = 1e-6
    inside = dist <= radii + margin
    half = np.arcsin(np.clip(radii / np.maximum(dist, _EPS), 0.0, 1.0)) + margin
    elev = np.arcsin(np.clip(local[:, 2] / np.maximum(dist, _EPS), -1.0, 1.0))
    neg_el = -np.deg2rad(np.asarray(elevations_deg, dtype=np.float64))  # ascending
    r0 = np.searchsorted(neg_el, -(elev + half), side="left")
    r1 = np.searchsorted(neg_el, -(elev - half), side="right") - 1
    step = 2.0 * np.pi / azimuth_steps
    phi = np.mod(np.arctan2(local[:, 1], local[:, 0]), 2.0 * np.pi)
    spread = np.arcsin(np.clip(radii / np.maximum(rho, _EPS), 0.0, 1.0)) + margin
    c0 = np.ceil((phi - spread) / step - 0.5).astype(np.int64)
    c1 = np.floor((phi + spread) / step - 0.5).astype(np.int64)
    full_az = inside | (rho <= radii + margin) | (c1 - c0 + 1 >= azimuth_steps)
    c0[full_az], c1[full_az] = 0, azimuth_steps - 1
    r0[inside], r1[inside] = 0, len(neg_el) - 1
    out = (dist - radii > max_range)
    r0[out], r1[out] = 1, 0
    return np.stack([r0, r1, c0, c1], axis=1).astype(np.int64)


@numba.njit(cache=True, inline="always")
def _hit_box(p, ox, oy, oz, dx, dy, dz):
    """Entry distance of a ray into a yaw-oriented box, inf if missed or if the origin is inside."""
    c, s = np.cos(p[6]), np.sin(p[6])
    rx, ry, rz = ox - p[0], oy - p[1], oz - p[2]
    lo = (c * rx + s * ry, -s * rx + c * ry, rz)
    ld = (c * dx + s * dy, -s * dx + c * dy, dz)
    tmin, tmax = -np.inf, np.inf
    for k in range(3):
        h = p[3 + k]
        if abs(ld[k]) < _EPS:
            if lo[k] < -h or lo[k] > h:
                return np.inf
        else:
            t1 = (-h - lo[k]) / ld[k]
            t2 = (h - lo[k]) / ld[k]
            if t1 > t2:
                t1, t2 = t2, t1
            tmin = max(tmin, t1)
            tmax = min(tmax, t2)
            if tmin > tmax:
                return np.inf
    return tmin if tmin > _EPS else np.inf


@numba.njit(cache=True, inline="always")
def _hit_cylinder(p, ox, oy, oz, dx, dy, dz):
    """Entry distance of a ray into a capped vertical cylinder, inf if missed."""
    rx, ry = ox - p[0], oy - p[1]
    r2 = p[4] * p[4]
    best = np.inf
    a = dx * dx + dy * dy
    if a > _EPS:
        b = rx * dx + ry * dy
        disc = b * b - a * (rx * rx + ry * ry - r2)
        if disc >= 0.0:
            t = (-b - np.sqrt(disc)) / a
            if t > _EPS:
                z = oz + t * dz
                if p[2] <= z <= p[3]:
                    best = t
    if abs(dz) > _EPS:
        for zc in (p[2], p[3]):
            t = (zc - oz) / dz
            if _EPS < t < best:
                qx, qy = rx + t * dx, ry + t * dy
                if qx * qx + qy * qy <= r2:
                    best = t
    return best


@numba.njit(cache=True, inline="always")
def _hit_sphere(p, ox, oy, oz, dx, dy, dz):
    """Entry distance of a ray into a sphere, inf if missed."""
    rx, ry, rz = ox - p[0], oy - p[1], oz - p[2]
    b = rx * dx + ry * dy + rz * dz
    disc = b * b - (rx * rx + ry * ry + rz * rz - p[3] * p[3])
    if disc < 0.0:
        return np.inf
    t = -b - np.sqrt(disc)
    return t if t > _EPS else np.inf


@numba.njit(cache=True)
def _ground_plane(origin, dirs, ground_z, t_best, hit):
    """Fill t_best (H,W) and hit (H,W) with each ray's hit on the plane z = ground_z (dirs (H,W,3) world)."""
    n_rings, n_cols = t_best.shape
    for r in range(n_rings):
        for c in range(n_cols):
            dz = dirs[r, c, 2]
            if dz < -_EPS:
                t = (ground_z - origin[2]) / dz
                if t > _EPS:
                    t_best[r, c] = t
                    hit[r, c] = -2


@numba.njit(cache=True, inline="always")
def _terrain_height(x, y, waves, block, half_width, crown, curb, with_curb):
    """Height of the terrain height field (stages.simulate.terrain.Terrain) at (x, y); without the curb step
    unless with_curb."""
    h = 0.0
    for k in range(waves.shape[0]):
        h += waves[k, 2] * np.sin(waves[k, 0] * x + waves[k, 1] * y + waves[k, 3])
    dx = abs(x - np.floor(x / block + 0.5) * block)
    dy = abs(y - np.floor(y / block + 0.5) * block)
    d = min(dx, dy)
    if d < half_width:
        h += crown * (1.0 - (d / half_width) ** 2)
    elif with_curb:
        h += curb
    return h


@numba.njit(cache=True)
def _ground_terrain(origin, dirs, waves, block, half_width, crown, curb, slope, max_range, fine_step, t_best, hit):
    """Fill t_best (H,W) and hit (H,W) with each ray's first hit on the terrain height field.

    The smooth part (waves and crown) changes by at most `slope` per metre, so while a ray is more than the
    curb height above it, a step of (clearance / (|dz| + slope)) cannot pass through the ground (sphere
    tracing); closer, it walks in `fine_step` metre steps (so it meets the curb's riser) and the crossing
    is refined by bisection to 0.1 mm."""
    n_rings, n_cols = t_best.shape
    ox, oy, oz = origin[0], origin[1], origin[2]
    for r in range(n_rings):
        for c in range(n_cols):
            dx, dy, dz = dirs[r, c, 0], dirs[r, c, 1], dirs[r, c, 2]
            if dz >= slope:  # it climbs faster than the ground can
                continue
            rate = abs(dz) + slope
            t_prev, t = 0.0, 0.0
            found = False
            while t <= max_range:
                x, y, z = ox + t * dx, oy + t * dy, oz + t * dz
                clearance = z - _terrain_height(x, y, waves, block, half_width, crown, curb, True)
                if clearance <= 0.0:
                    found = t > 0.0
                    break
                above_curb_level = z - _terrain_height(x, y, waves, block, half_width, crown, curb, False) - curb
                t_prev = t
                t += max(above_curb_level / rate, fine_step)
            if not found:
                continue
            lo, hi = t_prev, t
            while hi - lo > 1e-4:
                mid = 0.5 * (lo + hi)
                z = oz + mid * dz
                if z - _terrain_height(ox + mid * dx, oy + mid * dy, waves, block, half_width, crown, curb, True) > 0.0:
                    lo = mid
                else:
                    hi = mid
            t_best[r, c] = hi
            hit[r, c] = -2


@numba.njit(cache=True)
def _cast(origin, dirs, kinds, params, fp, t_best, hit, touched):
    """Lower t_best (H,W) and set hit (H,W) where a primitive is nearer than the ground (dirs (H,W,3) world);
    touched[i] counts the rays that meet primitive i at all (nearest or behind another surface)."""
    n_cols = t_best.shape[1]
    ox, oy, oz = origin[0], origin[1], origin[2]
    for i in range(kinds.shape[0]):
        p = params[i]
        kind = kinds[i]
        for r in range(fp[i, 0], fp[i, 1] + 1):
            for cc in range(fp[i, 2], fp[i, 3] + 1):
                c = cc % n_cols
                dx, dy, dz = dirs[r, c, 0], dirs[r, c, 1], dirs[r, c, 2]
                if kind == 1:
                    t = _hit_box(p, ox, oy, oz, dx, dy, dz)
                elif kind == 2:
                    t = _hit_cylinder(p, ox, oy, oz, dx, dy, dz)
                else:
                    t = _hit_sphere(p, ox, oy, oz, dx, dy, dz)
                if t < np.inf:
                    touched[i] += 1
                    if t < t_best[r, c]:
                        t_best[r, c] = t
                        hit[r, c] = i


def cast_scan(prims: Primitives, pose: np.ndarray, sensor_dirs: np.ndarray, elevations_deg: np.ndarray,
              max_range: float, cull: bool = True, terrain: Terrain | None = None,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast every ray of one scan.

    Args:
        prims: the scene at the scan's instant (world frame).
        pose: (4,4) sensor->world pose of the scan.
        sensor_dirs: (H,W,3) unit ray directions in the sensor frame (`ray_directions`).
        elevations_deg: (H,) laser elevations, top first (must match sensor_dirs).
        max_range: rays are only tested against primitives that may lie within this distance (metres).
        cull: test each primitive only against the rays of its footprint (False: against every ray; for tests).
        terrain: the ground as a height field; None: the plane z = prims.ground_z.
    Returns:
        ranges (H,W) float64 metres to the nearest surface (inf where nothing is hit) and
        hit ids (H,W) int32: primitive index, GROUND_HIT or NO_HIT, and
        touched (P,) int64: per primitive, the number of rays that meet it (visible or occluded).
    """
    rotation, origin = pose[:3, :3], np.ascontiguousarray(pose[:3, 3])
    n_rings, n_cols, _ = sensor_dirs.shape
    dirs = np.ascontiguousarray(sensor_dirs @ rotation.T)
    if cull:
        fp = footprints(prims, rotation, origin, elevations_deg, n_cols, max_range)
    else:
        fp = np.tile(np.array([0, n_rings - 1, 0, n_cols - 1], dtype=np.int64), (len(prims), 1))
    t_best = np.full((n_rings, n_cols), np.inf)
    hit = np.full((n_rings, n_cols), NO_HIT, dtype=np.int32)
    touched = np.zeros(len(prims), dtype=np.int64)
    if terrain is None:
        _ground_plane(origin, dirs, float(prims.ground_z), t_best, hit)
    else:
        _ground_terrain(origin, dirs, np.ascontiguousarray(terrain.waves), terrain.block_size, terrain.road_half_width,
                        terrain.crown, terrain.curb, terrain.slope_bound, max_range, TERRAIN_FINE_STEP, t_best, hit)
    _cast(origin, dirs, prims.kinds, np.ascontiguousarray(prims.params), fp, t_best, hit, touched)
    return t_best, hit, touched
