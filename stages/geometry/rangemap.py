"""Range maps: the spherical projection of a LiDAR scan onto an H x W grid, and its inverse.

Paper supplement, "Preliminaries about the 2D Range Map Representation": azimuth theta = atan2(y, x),
elevation phi = arcsin(z / r), H elevation bins over a configured field of view, W azimuth bins over
360 degrees, pixel value = range r in metres, the FARTHEST point wins a pixel, empty pixels are 0 and
masked out.

The spec of a grid (`RangeMapSpec`, plain data) lives in schemas.rangemap_spec; this module holds the
named presets and the projection code. Grid conventions (shared by `project`, `unproject`, `unproject_torch`):

- Column c covers azimuth (pi - theta) in [c, c + 1) * 2 pi / W: column 0 starts behind the sensor (theta =
  +pi) and the columns run clockwise, so straight ahead (theta = 0) is column W / 2 and the left side
  (+y) is in the left half of the image. The column centre is theta_c = pi - (c + 0.5) * 2 pi / W.
- Uniform mode: row i covers elevation (elev_max - phi) in [i, i + 1) * (elev_max - elev_min) / H, row 0
  at the top; its centre is elev_max - (i + 0.5) * bin. Points outside the field of view are dropped.
- Ring mode: row i is laser ring i (given per point, or recovered from the KITTI scan order with
  `ring_indices`); the inverse uses the spec's per-row elevation angles `row_elevations_deg`. A KITTI
  ring holds up to ~2150 returns, unevenly spaced (every few firings a half step), so plain binning
  into 2048 columns loses ~8% of points to collisions; with `ring_max_shift` > 0 colliding points move
  to a free neighbouring column of their ring (the most points a shift-limited assignment can keep,
  see `_assign_rings`).

The projection runs as a numba kernel: arctangents by a branch-free odd polynomial in float32
(max error 4e-8 rad, below float32 resolution) over blocks of de-interleaved coordinates so that the
compiler vectorises it, then a sequential max-scatter (uniform) or, in ring mode, one ring at a time a
chained bucket of its points per column and the collision-shift assignment (no sort of the scan). Agreement with a float64 `arcsin`/`arctan2`
reference is exact except for points within float32 rounding of a bin edge.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import TYPE_CHECKING

import numba
import numpy as np

from schemas.rangemap_spec import RangeMapSpec
from stages.core.errors import InputError

if TYPE_CHECKING:
    import torch

KITTI_HDL64_RING_ELEVATIONS_DEG: tuple[float, ...] = (
    2.61, 2.23, 1.99, 1.54, 1.25, 0.84, 0.57, 0.18, -0.16, -0.57, -0.87, -1.21, -1.57, -1.86, -2.17, -2.52,
    -2.84, -3.24, -3.52, -3.91, -4.22, -4.58, -4.89, -5.18, -5.55, -5.86, -6.15, -6.42, -6.78, -7.14, -7.38,
    -7.77, -8.39, -8.91, -9.37, -9.76, -10.22, -10.82, -11.32, -11.74, -12.20, -12.62, -13.15, -13.67,
    -14.24, -14.68, -15.18, -15.55, -16.17, -16.69, -17.26, -17.71, -18.21, -18.63, -19.07, -19.63, -20.13,
    -20.79, -21.26, -21.68, -22.11, -22.75, -23.21, -23.74,
)
"""Median elevation (degrees, as seen from the sensor origin) of each ring of the KITTI HDL-64E, measured
with `estimate_row_elevations` on the six real scans in fixtures/real/kitti_odometry_scans (the test
`test_ring_preset_elevations_match_real_scans` re-measures them)."""

PRESETS: dict[str, RangeMapSpec] = {
    spec.name: spec
    for spec in (
        RangeMapSpec(name="paper-120x1024", height=120, width=1024, elev_min_deg=-30.0, elev_max_deg=10.0),
        RangeMapSpec(name="kitti-hdl64", height=64, width=2048, elev_min_deg=-24.9, elev_max_deg=2.0),
        RangeMapSpec(
            name="kitti-hdl64-ring",
            height=64,
            width=2048,
            elev_min_deg=-24.9,
            elev_max_deg=2.0,
            mode="ring",
            row_elevations_deg=KITTI_HDL64_RING_ELEVATIONS_DEG,
            ring_max_shift=1,
        ),
        RangeMapSpec(
            name="kitti-hdl64-ring-2176",
            height=64,
            width=2176,
            elev_min_deg=-24.9,
            elev_max_deg=2.0,
            mode="ring",
            row_elevations_deg=KITTI_HDL64_RING_ELEVATIONS_DEG,
            ring_max_shift=1,
        ),
        RangeMapSpec(name="nuscenes-hdl32", height=32, width=1024, elev_min_deg=-30.67, elev_max_deg=10.67),
        RangeMapSpec(name="tiny-32x512", height=32, width=512, elev_min_deg=-25.2323, elev_max_deg=2.4323),
    )
}
"""Named range-map presets (see the contract and the README's keep-fraction table)."""


def get_preset(name: str) -> RangeMapSpec:
    """Look up a preset by name; InputError listing the known names if unknown."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown range-map preset {name!r}; known presets: {', '.join(sorted(PRESETS))}") from None


ATAN_COEFFICIENTS: tuple[float, ...] = (
    0.9999993355957385, -0.3332986079840558, 0.19946565506138134, -0.13908627897247167,
    0.09642191493948521, -0.055912231161785744, 0.02186288313496712, -0.004054544682061012,
)
"""Odd polynomial q * P(q^2) ~ atan(q) on [0, 1] (P's coefficients, q^1 first), near-minimax by Lawson-weighted
least squares (``fit_atan_coefficients``, which the test `test_atan_coefficients_are_the_fit` runs again):
kept as numbers, since fitting them costs every process 0.2 s at import."""


def fit_atan_coefficients(num_terms: int = 8) -> tuple[float, ...]:
    """Odd polynomial q * P(q^2) ~ atan(q) on [0, 1], near-minimax by Lawson-weighted least squares."""
    q = 0.5 + 0.5 * np.cos(np.linspace(0.0, np.pi, 4001))
    basis = np.stack([q ** (2 * k + 1) for k in range(num_terms)], axis=1)
    weights = np.ones_like(q)
    for _ in range(50):
        coef = np.linalg.lstsq(basis * weights[:, None], np.arctan(q) * weights, rcond=None)[0]
        err = np.abs(basis @ coef - np.arctan(q))
        weights = weights * (1.0 + err / err.max())
    return tuple(float(c) for c in coef)


_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7 = (np.float32(c) for c in ATAN_COEFFICIENTS)
_PI32 = np.float32(np.pi)
_HALF_PI32 = np.float32(np.pi / 2)
_BLOCK = 1024
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}  # all fast-math flags except no-NaN / no-Inf
_NUMBA_OPTS = {"fastmath": _FASTMATH, "error_model": "numpy", "boundscheck": False, "cache": True}


@numba.njit(inline="always", **_NUMBA_OPTS)
def _atan2f(y: np.float32, x: np.float32) -> np.float32:
    """Branch-free float32 atan2 (radians, in [-pi, pi]) via the fitted polynomial."""
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    q = min(ax, ay) / hi if hi > 0 else np.float32(0.0)
    q2 = q * q
    a = q * (_A0 + q2 * (_A1 + q2 * (_A2 + q2 * (_A3 + q2 * (_A4 + q2 * (_A5 + q2 * (_A6 + q2 * _A7)))))))
    a = _HALF_PI32 - a if ay > ax else a
    a = _PI32 - a if x < 0 else a
    return -a if y < 0 else a


@numba.njit(inline="always", **_NUMBA_OPTS)
def _deinterleave(xyz: np.ndarray, start: int, m: int, xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> None:
    """Copy x, y, z of points start..start+m into contiguous buffers (so the loops over them vectorise)."""
    for j in range(m):
        xs[j] = xyz[start + j, 0]
        ys[j] = xyz[start + j, 1]
        zs[j] = xyz[start + j, 2]


@numba.njit(inline="always", **_NUMBA_OPTS)
def _column(y: np.float32, x: np.float32, width: int) -> np.int32:
    """Azimuth column in [0, width) of a direction (int32, so that the conversion vectorises on AVX2)."""
    col = np.int32((_PI32 - _atan2f(y, x)) * np.float32(width / (2.0 * math.pi)))
    return col - np.int32(width) if col >= width else col


@numba.njit(inline="always", **_NUMBA_OPTS)
def _block_pixels(
    xyz: np.ndarray,
    start: int,
    m: int,
    height: int,
    width: int,
    elev_max: np.float32,
    rows_per_rad: np.float32,
    xs: np.ndarray,
    ys: np.ndarray,
    zs: np.ndarray,
    pix: np.ndarray,
    rng: np.ndarray,
    offset: int,
) -> None:
    """Uniform grid, points start..start+m: flat pixel (height * width = dropped) into pix[offset + j], range into rng."""
    dropped = height * width
    _deinterleave(xyz, start, m, xs, ys, zs)
    for j in range(m):
        x = xs[j]
        y = ys[j]
        z = zs[j]
        rxy2 = x * x + y * y
        r = np.sqrt(rxy2 + z * z)
        col = _column(y, x, width)
        rowf = (elev_max - _atan2f(z, np.sqrt(rxy2))) * rows_per_rad
        row = np.int32(rowf)
        ok = (rowf >= 0) & (row < height) & (r > 0) & (r < np.inf)
        pix[offset + j] = row * width + col if ok else dropped
        rng[offset + j] = r


@numba.njit(**_NUMBA_OPTS)
def _pixels_kernel(
    xyz: np.ndarray, height: int, width: int, elev_max: float, rows_per_rad: float, pix: np.ndarray, rng: np.ndarray
) -> None:
    """Uniform grid, per point: flat pixel index (height * width = dropped) into pix (K,) int64, range into rng (K,)."""
    xs = np.empty(_BLOCK, np.float32)
    ys = np.empty(_BLOCK, np.float32)
    zs = np.empty(_BLOCK, np.float32)
    n = xyz.shape[0]
    for start in range(0, n, _BLOCK):
        m = min(_BLOCK, n - start)
        _block_pixels(
            xyz, start, m, height, width, np.float32(elev_max), np.float32(rows_per_rad), xs, ys, zs, pix, rng, start
        )


@numba.njit(**_NUMBA_OPTS)
def _project_kernel(
    xyz: np.ndarray, height: int, width: int, elev_max: float, rows_per_rad: float, image: np.ndarray
) -> None:
    """Fused uniform projection: per block of points compute pixels, then max-scatter ranges into image (H*W+1,)."""
    xs = np.empty(_BLOCK, np.float32)
    ys = np.empty(_BLOCK, np.float32)
    zs = np.empty(_BLOCK, np.float32)
    pix = np.empty(_BLOCK, np.int64)
    rng = np.empty(_BLOCK, np.float32)
    image[:] = 0.0
    n = xyz.shape[0]
    for start in range(0, n, _BLOCK):
        m = min(_BLOCK, n - start)
        _block_pixels(
            xyz, start, m, height, width, np.float32(elev_max), np.float32(rows_per_rad), xs, ys, zs, pix, rng, 0
        )
        for j in range(m):
            p = pix[j]
            image[p] = max(image[p], rng[j])


@numba.njit(**_NUMBA_OPTS)
def _unproject_kernel(range_flat: np.ndarray, mask_flat: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Masked pixels (row-major) -> (P,3) float32 points range * ray; dirs (H*W, 3)."""
    count = 0
    for p in range(mask_flat.shape[0]):
        count += mask_flat[p]
    out = np.empty((count, 3), np.float32)
    k = 0
    for p in range(mask_flat.shape[0]):
        if mask_flat[p]:
            r = range_flat[p]
            out[k, 0] = r * dirs[p, 0]
            out[k, 1] = r * dirs[p, 1]
            out[k, 2] = r * dirs[p, 2]
            k += 1
    return out


@numba.njit(inline="always", **_NUMBA_OPTS)
def _next_ring(azimuth: np.float32, prev: np.float32, ring: int, first: bool) -> tuple[int, np.float32]:
    """Scan-order ring recovery, one point: (its ring, its azimuth in [0, 2 pi)) from the previous point's.

    A new ring starts where the azimuth (in [0, 2 pi)) falls by more than pi.
    """
    a = azimuth + np.float32(2.0 * math.pi) if azimuth < 0 else azimuth
    return ring + ((not first) & (a < prev - _PI32)), a


@numba.njit(**_NUMBA_OPTS)
def _ring_kernel(xyz: np.ndarray, out: np.ndarray) -> None:
    """Ring index per point (`_next_ring`); azimuths a block at a time over de-interleaved coordinates."""
    xs = np.empty(_BLOCK, np.float32)
    ys = np.empty(_BLOCK, np.float32)
    zs = np.empty(_BLOCK, np.float32)
    azimuth = np.empty(_BLOCK, np.float32)
    ring = 0
    prev = np.float32(0.0)
    n = xyz.shape[0]
    for start in range(0, n, _BLOCK):
        m = min(_BLOCK, n - start)
        _deinterleave(xyz, start, m, xs, ys, zs)
        for j in range(m):
            azimuth[j] = _atan2f(ys[j], xs[j])
        for j in range(m):
            ring, prev = _next_ring(azimuth[j], prev, ring, start + j == 0)
            out[start + j] = ring


@numba.njit(**_NUMBA_OPTS)
def _ring_columns_kernel(
    xyz: np.ndarray, width: int, recover_rings: bool, cols: np.ndarray, rng: np.ndarray, starts: np.ndarray
) -> None:
    """Ring grid, per point: azimuth column and range; with `recover_rings`, where each ring starts.

    Each block is de-interleaved and its columns and ranges computed in a loop the compiler vectorises.
    With `recover_rings` the rings are recovered from the scan order as in `ring_indices` (`_next_ring`):
    ring h is the points starts[h]:starts[h + 1] (starts has H + 1 entries; rings >= H are dropped).

    Args:
        xyz: (K, >=3) float32 points. cols: (K,) int32 out, -1 for a point without a finite positive range.
        rng: (K,) float32 out, range in metres. starts: (H + 1,) int64 out (only with `recover_rings`).
    """
    xs = np.empty(_BLOCK, np.float32)
    ys = np.empty(_BLOCK, np.float32)
    zs = np.empty(_BLOCK, np.float32)
    azimuth = np.empty(_BLOCK, np.float32)
    n = xyz.shape[0]
    num_rows = starts.shape[0] - 1
    ring = 0
    prev = np.float32(0.0)
    starts[:] = n
    starts[0] = 0
    for start in range(0, n, _BLOCK):
        m = min(_BLOCK, n - start)
        _deinterleave(xyz, start, m, xs, ys, zs)
        for j in range(m):
            x = xs[j]
            y = ys[j]
            r = np.sqrt(x * x + y * y + zs[j] * zs[j])
            a = _atan2f(y, x)
            azimuth[j] = a
            col = np.int32((_PI32 - a) * np.float32(width / (2.0 * math.pi)))
            col = col - np.int32(width) if col >= width else col
            cols[start + j] = col if (r > 0) & (r < np.inf) else np.int32(-1)
            rng[start + j] = r
        if recover_rings:
            for j in range(m):
                new_ring, prev = _next_ring(azimuth[j], prev, ring, start + j == 0)
                if new_ring != ring and new_ring <= num_rows:
                    starts[new_ring] = start + j
                ring = new_ring


@numba.njit(**_NUMBA_OPTS)
def _ring_order(rings: np.ndarray, num_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The points of each given ring: (order (K',) int32, starts (H + 1,) int64).

    Ring h is the points order[starts[h]:starts[h + 1]]; points with a ring outside [0, H) are left out.
    Rings already in order (non-decreasing, all in [0, H), as in a KITTI scan) give an empty `order`:
    ring h is then the points starts[h]:starts[h + 1]. Otherwise a stable counting sort.
    """
    starts = np.zeros(num_rows + 1, np.int64)
    in_order = True
    for i in range(rings.shape[0]):
        ring = rings[i]
        if 0 <= ring < num_rows:
            starts[ring + 1] += 1
        else:
            in_order = False
        if i > 0 and ring < rings[i - 1]:
            in_order = False
    for h in range(num_rows):
        starts[h + 1] += starts[h]
    if in_order:
        return np.zeros(0, np.int32), starts
    fill = starts[:-1].copy()
    order = np.empty(starts[num_rows], np.int32)
    for i in range(rings.shape[0]):
        if 0 <= rings[i] < num_rows:
            order[fill[rings[i]]] = i
            fill[rings[i]] += 1
    return order, starts


@numba.njit(inline="always", **_NUMBA_OPTS)
def _farthest_first(points: np.ndarray, count: int, rng: np.ndarray) -> None:
    """Sort points[:count] (indices, ascending) by decreasing range, stably (ties keep index order)."""
    for i in range(1, count):
        k = points[i]
        j = i - 1
        while j >= 0 and rng[points[j]] < rng[k]:
            points[j + 1] = points[j]
            j -= 1
        points[j + 1] = k


@numba.njit(**_NUMBA_OPTS)
def _assign_rings(
    cols: np.ndarray,
    rng: np.ndarray,
    order: np.ndarray,
    starts: np.ndarray,
    width: int,
    max_shift: int,
    image: np.ndarray,
    assigned: np.ndarray,
) -> None:
    """Give each ring's points distinct columns, each within max_shift of its own; keep the most points.

    Per ring, points taken in column order (the farthest first within a column, ties by index) get
    strictly increasing columns, each within +-max_shift of its target. A forward pass gives every
    point the leftmost free column it may take and drops a point only when none is left: for windows of
    equal length taken in order this keeps the most points possible (earliest-deadline scheduling). A
    backward pass then moves each kept point as close to its target as its right neighbour allows,
    never left of its forward column, so the kept set and the order stay feasible. With max_shift 0 the
    farthest point of each pixel wins it.

    No sort: one ring at a time, its points are chained per column (W-entry head and count tables that
    stay in cache) and the columns visited in order; an empty or one-point column (most of them) takes
    a branch-free step, a column's few points are put farthest first by insertion. O(K + H * W).

    Args:
        cols: (K,) int32 target column per point, -1 = no point. rng: (K,) float32 range (metres).
        order, starts: ring h is the points order[starts[h]:starts[h + 1]], or, with an empty `order`,
            the points starts[h]:starts[h + 1] (H = len(starts) - 1).
        image: (H * W + 1,) float32 out: the range of each pixel's point (0 = empty).
        assigned: (K,) int64 out: each point's pixel (H * W = dropped), or an empty array to skip it.
    """
    num_rows = starts.shape[0] - 1
    dropped = num_rows * width
    image[:] = 0.0
    assigned[:] = dropped
    indexed = order.shape[0] > 0
    head = np.empty(width, np.int32)
    count = np.empty(width, np.int32)
    chain = np.empty(0, np.int32)
    points = np.empty(0, np.int32)
    kept = np.empty(width + 1, np.int32)
    target = np.empty(width + 1, np.int32)
    earliest = np.empty(width + 1, np.int32)
    for ring in range(num_rows):
        first, size = starts[ring], starts[ring + 1] - starts[ring]
        if size > chain.shape[0]:
            chain = np.empty(size, np.int32)
            points = np.empty(size, np.int32)
        head[:] = -1
        count[:] = 0
        for q in range(size - 1, -1, -1):  # backwards, so each column's chain runs in increasing index
            c = cols[order[first + q] if indexed else first + q]
            if c >= 0:
                chain[q] = head[c]
                head[c] = q
                count[c] += 1
        base = ring * width
        last = -1
        num_kept = 0
        for c in range(width):
            n = count[c]
            if n <= 1:  # an empty column or one point (the common case): no branch on which, no sort
                q = max(head[c], 0)
                col = max(last + 1, c - max_shift)  # never past c + max_shift: last <= c - 1 + max_shift
                keep = (n == 1) & (col < width)
                kept[num_kept] = order[first + q] if indexed else first + q
                target[num_kept] = c
                earliest[num_kept] = col
                last = col if keep else last
                num_kept += keep
                continue
            q = head[c]
            k = 0
            while q >= 0:
                points[k] = order[first + q] if indexed else first + q
                k += 1
                q = chain[q]
            _farthest_first(points, n, rng)
            lowest, highest = max(c - max_shift, 0), min(c + max_shift, width - 1)
            for j in range(n):
                col = max(last + 1, lowest)
                if col > highest:
                    break
                kept[num_kept] = points[j]
                target[num_kept] = c
                earliest[num_kept] = col
                num_kept += 1
                last = col
        following = width
        for j in range(num_kept - 1, -1, -1):
            col = min(max(target[j], earliest[j]), following - 1)
            image[base + col] = rng[kept[j]]
            if assigned.shape[0]:
                assigned[kept[j]] = base + col
            following = col


def _as_points(xyz: np.ndarray) -> np.ndarray:
    """Validate (K, >=3) coordinates and return them as a C-contiguous float32 array (columns 0-2 used)."""
    arr = np.ascontiguousarray(xyz, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise InputError(f"points must have shape (K, 3) or (K, >3), got {arr.shape}")
    return arr


def ring_indices(xyz: np.ndarray) -> np.ndarray:
    """Recover each point's laser ring from the KITTI scan order.

    KITTI stores a Velodyne scan ring by ring, each ring sweeping azimuth upwards through [0, 2 pi); a new
    ring starts where the azimuth wraps around (drops by more than pi).

    Args:
        xyz: (K, >=3) points in scan order (metres).
    Returns:
        (K,) int32 ring index, 0 for the first ring (top laser on the HDL-64E).
    """
    pts = _as_points(xyz)
    out = np.empty(pts.shape[0], dtype=np.int32)
    _ring_kernel(pts, out)
    return out


def _uniform_args(xyz: np.ndarray, spec: RangeMapSpec) -> tuple[np.ndarray, int, int, float, float]:
    """Validated points and the scalar arguments of the uniform-grid kernels."""
    rows_per_rad = spec.height / math.radians(spec.elev_max_deg - spec.elev_min_deg)
    return _as_points(xyz), spec.height, spec.width, math.radians(spec.elev_max_deg), rows_per_rad


def _ring_projection(
    xyz: np.ndarray, spec: RangeMapSpec, rings: np.ndarray | None, with_pixels: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ring mode: flat image (H*W+1,) float32, per-point pixel (K,) int64 (empty unless with_pixels), range (K,)."""
    pts = _as_points(xyz)
    n = pts.shape[0]
    cols = np.empty(n, dtype=np.int32)
    rng = np.empty(n, dtype=np.float32)
    starts = np.empty(spec.height + 1, dtype=np.int64)
    _ring_columns_kernel(pts, spec.width, rings is None, cols, rng, starts)
    if rings is None:
        order = np.zeros(0, dtype=np.int32)
    else:
        rings = np.ascontiguousarray(rings)
        if rings.shape != (n,) or rings.dtype.kind not in "iu":
            raise InputError(f"rings must be an integer array of shape ({n},), got {rings.dtype} {rings.shape}")
        order, starts = _ring_order(rings, spec.height)
    image = np.empty(spec.height * spec.width + 1, dtype=np.float32)
    assigned = np.empty(n if with_pixels else 0, dtype=np.int64)
    _assign_rings(cols, rng, order, starts, spec.width, spec.ring_max_shift, image, assigned)
    return image, assigned, rng


def pixel_indices(
    xyz: np.ndarray, spec: RangeMapSpec, rings: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point pixel of the projection.

    Returns:
        flat (K,) int64 pixel index row * W + col, H * W for a point left out. Uniform grid: the pixel
        each point falls in (the farthest of a pixel's points wins it; out: outside the FOV, zero or
        non-finite range). Ring mode: the pixel each point is given, distinct per point (after the
        collision shifts; out: ring >= H, zero or non-finite range, or no free column left);
        range (K,) float32 metres.
    """
    if spec.mode == "ring":
        _, flat, rng = _ring_projection(xyz, spec, rings, with_pixels=True)
        return flat, rng
    pts = _as_points(xyz)
    flat = np.empty(pts.shape[0], dtype=np.int64)
    rng = np.empty(pts.shape[0], dtype=np.float32)
    _pixels_kernel(*_uniform_args(pts, spec), flat, rng)
    return flat, rng


def project(
    xyz: np.ndarray, spec: RangeMapSpec, rings: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Project a scan onto a range map; the farthest point wins each pixel.

    Args:
        xyz: (K, >=3) points in the sensor frame (metres); extra columns (intensity) are ignored.
        spec: the range-map geometry.
        rings: ring mode only: (K,) laser ring per point; None recovers it from the KITTI scan order
            (as `ring_indices`, in the same pass).
    Returns:
        range (H, W) float32 metres (0 = empty) and mask (H, W) bool (True = a point landed there).
    """
    if spec.mode == "ring":
        image, _, _ = _ring_projection(xyz, spec, rings, with_pixels=False)
    else:
        image = np.empty(spec.height * spec.width + 1, dtype=np.float32)
        _project_kernel(*_uniform_args(xyz, spec), image)
    range_map = image[:-1].reshape(spec.height, spec.width)
    return range_map, range_map > 0


def keep_fraction(xyz: np.ndarray, spec: RangeMapSpec, rings: np.ndarray | None = None) -> float:
    """Fraction of the K points that survive projection as distinct pixels: occupied pixels / K."""
    num_points = _as_points(xyz).shape[0]
    if num_points == 0:
        return 0.0
    _, mask = project(xyz, spec, rings)
    return float(mask.sum()) / num_points


@lru_cache(maxsize=32)
def _direction_table(spec: RangeMapSpec) -> np.ndarray:
    """(H, W, 3) float32 unit ray of every pixel centre (read-only, cached per spec)."""
    elev = spec.row_elevations()[:, None]
    azim = spec.col_azimuths()[None, :]
    dirs = np.stack(
        [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev) * np.ones_like(azim)], axis=-1
    ).astype(np.float32)
    dirs.setflags(write=False)
    return dirs


def direction_table(spec: RangeMapSpec) -> np.ndarray:
    """(H, W, 3) float32 unit vector of each pixel's ray (row elevation, column-centre azimuth)."""
    return _direction_table(spec)


def unproject(range_map: np.ndarray, mask: np.ndarray | None, spec: RangeMapSpec) -> np.ndarray:
    """Range map -> points: each masked pixel becomes range * (its ray direction).

    Args:
        range_map: (H, W) metres. mask: (H, W) bool, or None for `range_map > 0`.
    Returns:
        (P, 3) float32 points (sensor frame, metres), P = number of masked pixels, in row-major pixel order.
    """
    range_map = np.asarray(range_map, dtype=np.float32)
    expected = (spec.height, spec.width)
    if range_map.shape != expected:
        raise InputError(f"range map has shape {range_map.shape}, spec {spec.name!r} expects {expected}")
    mask = range_map > 0 if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != expected:
        raise InputError(f"mask has shape {mask.shape}, spec {spec.name!r} expects {expected}")
    dirs = direction_table(spec).reshape(-1, 3)
    return _unproject_kernel(np.ascontiguousarray(range_map).reshape(-1), np.ascontiguousarray(mask).reshape(-1), dirs)


def unproject_torch(range_map: torch.Tensor, spec: RangeMapSpec) -> torch.Tensor:
    """Differentiable inverse for batches: (B, H, W) range tensor -> (B, H, W, 3) points (same dtype/device).

    Every pixel is converted (empty ones give the origin); apply the mask downstream.
    """
    if tuple(range_map.shape[-2:]) != (spec.height, spec.width):
        raise InputError(
            f"range tensor has shape {tuple(range_map.shape)}, spec {spec.name!r} expects (B, {spec.height}, {spec.width})"
        )
    return range_map.unsqueeze(-1) * _torch_directions(spec, range_map.device, range_map.dtype)


@lru_cache(maxsize=32)
def _torch_directions(spec: RangeMapSpec, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """`direction_table` as a tensor on `device`, cached so a training step does not copy it again."""
    import torch

    return torch.from_numpy(np.array(direction_table(spec))).to(device=device, dtype=dtype)


def estimate_row_elevations(scans: list[np.ndarray], num_rows: int) -> np.ndarray:
    """Median elevation (degrees) of each ring over KITTI-ordered scans; rings from `ring_indices`.

    Args:
        scans: list of (K_i, >=3) point arrays in scan order. num_rows: number of rings H.
    Returns:
        (H,) float64 degrees, NaN for a ring with no points.
    """
    per_ring: list[list[np.ndarray]] = [[] for _ in range(num_rows)]
    for scan in scans:
        pts = _as_points(scan).astype(np.float64)
        rng = np.linalg.norm(pts[:, :3], axis=1)
        valid = rng > 0
        elev = np.degrees(np.arcsin(pts[valid, 2] / rng[valid]))
        rings = ring_indices(scan)[valid]
        for row in range(num_rows):
            per_ring[row].append(elev[rings == row])
    return np.array(
        [np.median(np.concatenate(parts)) if sum(p.size for p in parts) else np.nan for parts in per_ring]
    )
