"""Constant-velocity ego warps estimated from past scans only: the Align-ICP estimate as range maps.

A frame-to-frame *motion* ``D_i`` (4x4) maps points in the sensor frame of scan i to the sensor
frame of scan i + 1 (the convention of the baselines). For a window whose last past scan is the
origin t0, the constant-velocity estimate is the average of the motions between adjacent past scans
(chordal mean rotation, mean translation), and the origin scan moved by ``D^k`` is the prediction of
future step k in the (predicted) sensor frame of frame t0 + k, projected with the dataset's spec.

`adjacent_motions` registers every adjacent pair of a sequence once (ICP with the config's objective,
each started from the previous pair's estimate), so a consumer caches one (F-1, 4, 4) array per sequence
and never runs ICP per window. Motion i is a function of scans 0..i+1 only (its initial guess comes
from the pairs before it), so a window's warp reads no frame after its origin. Run on exactly a
window's past scans, it gives the motions of ``stages.baselines.icp.pairwise_motions``, and
`warped_range_maps` the range maps of the Align-ICP forecast (the same operations in the same order); with
``fill`` their empty pixels hold the last scan's (`filled_from_last`), the Align-ICP+fill forecast.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np

from schemas.rangemap_spec import RangeMapSpec
from stages.geometry.ground import GroundConfig, ground_mask
from stages.geometry.rangemap import project, ring_indices
from stages.geometry.registration import RegistrationConfig, register


def adjacent_motions(
    scan: Callable[[int], np.ndarray], regular: np.ndarray, config: RegistrationConfig
) -> np.ndarray:
    """ICP motion of every adjacent pair of a sequence's F scans -> (F-1, 4, 4) float64.

    scan(i): the raw scan (K_i, 3) metres of sorted row i; regular (F-1,) bool: pair (i, i+1) is a
    regular step (`stages.core.windows.contiguous_steps`). Motion i maps scan i into the frame of
    scan i + 1; each registration starts from the previous pair's estimate, from identity at the
    first pair and after an irregular one. Irregular pairs are not registered and hold NaN (no
    window spans them). Scan i is read before scan i + 1, and motion i uses nothing after scan i + 1.
    """
    regular = np.asarray(regular, dtype=bool)
    motions = np.full((len(regular), 4, 4), np.nan)
    guess, later = np.eye(4), scan(0) if len(regular) else None
    for i, ok in enumerate(regular):
        earlier, later = later, scan(i + 1)
        if not ok:
            guess = np.eye(4)
            continue
        guess = register(earlier, later, config, guess)
        motions[i] = guess
    return motions


def average_motion(motions: np.ndarray) -> np.ndarray:
    """Average of rigid motions (K, 4, 4): chordal mean rotation, mean translation -> (4, 4) float64."""
    from scipy.spatial.transform import Rotation

    motions = np.asarray(motions, dtype=np.float64)
    average = np.eye(4)
    average[:3, :3] = Rotation.from_matrix(motions[:, :3, :3]).mean().as_matrix()
    average[:3, 3] = motions[:, :3, 3].mean(axis=0)
    return average


def motion_powers(motion: np.ndarray, steps: int) -> np.ndarray:
    """(steps, 4, 4): motion^1 .. motion^steps, the constant-velocity warps to future steps 1..N."""
    powers = np.empty((steps, 4, 4))
    current = np.eye(4)
    for s in range(steps):
        current = motion @ current
        powers[s] = current
    return powers


def transform_points(points: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Apply a rigid transform (4, 4) to points (K, 3) metres -> (K, 3) float64."""
    points = np.asarray(points, dtype=np.float64)
    return points @ transform[:3, :3].T + transform[:3, 3]


def filled_from_last(
    range_maps: np.ndarray, valid: np.ndarray, last_range: np.ndarray, last_valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Range maps (N, H, W) metres and validity (N, H, W) with every empty pixel that the last scan's own
    range map (H, W) holds taken from it: ``range`` where valid, else ``last_range`` where ``last_valid``.

    A scan moved by the ego motion leaves pixels empty that the next scan fills: its near ground rings move
    off the radii the lasers hit again (a sensor translating over a road sees its rings at the same radii
    every scan), and points leave the field of view. The last scan's pixel there is the Identity forecast's.
    """
    filled = np.where(valid, range_maps, last_range[None]).astype(range_maps.dtype)
    return filled, valid | last_valid[None]


Fill = Literal["none", "all", "ground"]
"""Which of the last scan's pixels fill a warp's empty ones: none, all, or only those of ground points (a moved
car's old pixels then stay empty instead of holding a copy of the car where it was)."""


def fill_source(last_scan: np.ndarray, spec: RangeMapSpec, rings: np.ndarray | None, fill: Fill,
                ground: GroundConfig) -> tuple[np.ndarray, np.ndarray]:
    """Range (H, W) float32 metres and validity (H, W) of the last scan's pixels that may fill (`fill` "all" or
    "ground"): its own range map, or that of its ground points only (`stages.geometry.ground.ground_mask`).

    rings: (K,) ring of each point of ``last_scan`` (K, 3) for ring-mode specs, else None."""
    points = np.asarray(last_scan, dtype=np.float32)
    if fill == "ground":
        keep = ground_mask(points, ground)
        points, rings = points[keep], None if rings is None else rings[keep]
    return project(points, spec, rings)


def warped_range_maps(
    last_scan: np.ndarray, past_motions: np.ndarray, steps: int, spec: RangeMapSpec, fill: Fill = "none",
    ground: GroundConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The last past scan warped by the constant-velocity estimate of `past_motions`, as range maps.

    last_scan (K, 3) metres in the origin's sensor frame (K >= 1); past_motions (M-1, 4, 4) between
    adjacent past scans (M >= 2). Step k's cloud is ``average_motion(past_motions)^k`` applied to the
    scan, in float32, projected with `spec` (ring mode: each point keeps the ring of its source point,
    recovered from the last scan's order). With ``fill`` "all", each step's empty pixels take the last scan's
    own range map (`filled_from_last`); with "ground", only its ground pixels (`fill_source`, the plane fit of
    ``ground``, default `GroundConfig()`). Returns range (steps, H, W) float32 metres (0 = empty) and
    validity (steps, H, W) bool.
    """
    if len(past_motions) == 0 or not np.isfinite(past_motions).all():
        raise ValueError(f"need finite motions between >= 2 regular past scans, got {len(past_motions)}")
    rings = ring_indices(last_scan) if spec.mode == "ring" else None
    maps = [
        project(np.asarray(transform_points(last_scan, power), dtype=np.float32), spec, rings)
        for power in motion_powers(average_motion(past_motions), steps)
    ]
    range_maps, valid = np.stack([m[0] for m in maps]), np.stack([m[1] for m in maps])
    if fill == "none":
        return range_maps, valid
    return filled_from_last(range_maps, valid, *fill_source(last_scan, spec, rings, fill, ground or GroundConfig()))
