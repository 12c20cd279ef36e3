"""Non-flat ground: rolling grades, road crowns, roughness and the curb step as one height field.

The ground height (metres) at (x, y) is

    h(x, y) = sum_k A_k sin(kx_k x + ky_k y + phase_k)      grades (long waves) and roughness (short waves)
            + crown * (1 - (d / R)^2)    where d < R        the road crown, R the road's half width
            + curb                       where d >= R       sidewalks and blocks stand a curb higher

with d the distance to the nearest street centre line. Everything standing on the ground (buildings,
furniture, parked and moving cars, pedestrians, the ego) is lifted by the smooth part of h at its place
(`smooth_height`: h without the curb step, which the flat scene already models). The ray caster meets this
surface by sphere tracing with the smooth part's slope bound, then bisection (`raycast.cast_scan`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.simulate.config import StreetParams, TerrainParams
from stages.simulate.raycast import BOX, CYLINDER, Primitives
from stages.simulate.roads import road_half_width

WHEELBASE, TRACK = 2.7, 1.55
"""Ego axle distance and wheel track (metres): where the body meets the road."""
FOUNDATION = 1.0
"""Boxes and cylinders standing on the ground reach this far (metres) below it, so none floats on a slope."""


@dataclass(frozen=True)
class Terrain:
    """A ground height field: plane waves (K,4) rows kx ky (rad/m), amplitude (m), phase (rad); the street grid
    (block size and road half width, metres), the crown height at the centre line and the curb height (m)."""

    waves: np.ndarray
    block_size: float
    road_half_width: float
    crown: float
    curb: float

    @property
    def slope_bound(self) -> float:
        """An upper bound of the smooth part's slope |grad| (waves plus crown), for safe ray-marching steps."""
        wave_slope = float(np.sum(np.abs(self.waves[:, 2]) * np.hypot(self.waves[:, 0], self.waves[:, 1])))
        return wave_slope + 2.0 * self.crown / self.road_half_width

    def smooth_height(self, xy: np.ndarray) -> np.ndarray:
        """Height (...,) m of the waves and the crown at points (...,2): the ground without the curb step."""
        xy = np.asarray(xy, dtype=np.float64)
        phase = xy[..., 0, None] * self.waves[:, 0] + xy[..., 1, None] * self.waves[:, 1] + self.waves[:, 3]
        waves = np.sum(self.waves[:, 2] * np.sin(phase), axis=-1)
        d = distance_to_street_lines_of(self.block_size, xy)
        crown = np.where(d < self.road_half_width, self.crown * (1.0 - (d / self.road_half_width) ** 2), 0.0)
        return waves + crown

    def height(self, xy: np.ndarray) -> np.ndarray:
        """Ground height (...,) m at points (...,2), the curb step included."""
        d = distance_to_street_lines_of(self.block_size, np.asarray(xy, dtype=np.float64))
        return self.smooth_height(xy) + np.where(d < self.road_half_width, 0.0, self.curb)

    def body_attitude(self, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Roll and pitch (T,) radians of a car body resting on the road at centres xy (T,2) with headings yaw
        (T,), from the heights under its four wheels, and the height (T,) m of the body's reference point
        (the mean wheel height). Positive pitch is nose down, positive roll left side up (rpy_to_rotation)."""
        forward = np.c_[np.cos(yaw), np.sin(yaw)]
        left = np.c_[-np.sin(yaw), np.cos(yaw)]
        wheels = [self.smooth_height(xy + a * WHEELBASE / 2 * forward + b * TRACK / 2 * left)
                  for a in (1, -1) for b in (1, -1)]  # front-left, front-right, rear-left, rear-right
        front, rear = (wheels[0] + wheels[1]) / 2, (wheels[2] + wheels[3]) / 2
        left_side, right_side = (wheels[0] + wheels[2]) / 2, (wheels[1] + wheels[3]) / 2
        pitch = -np.arctan2(front - rear, WHEELBASE)
        roll = np.arctan2(left_side - right_side, TRACK)
        return roll, pitch, (front + rear) / 2


def drape(prims: Primitives, terrain: Terrain, ground_level: float) -> Primitives:
    """Static surfaces built on flat ground set onto the terrain: each primitive raised by the smooth height
    under its centre; boxes and cylinders whose bottom is at or below `ground_level` (metres: they stand on
    the road or the sidewalk) extended FOUNDATION metres downwards."""
    params = prims.params
    standing_box = (prims.kinds == BOX) & (params[:, 2] - params[:, 5] <= ground_level + 1e-6)
    standing_cylinder = (prims.kinds == CYLINDER) & (params[:, 2] <= ground_level + 1e-6)
    deeper = params.copy()
    deeper[standing_box, 2] -= FOUNDATION / 2
    deeper[standing_box, 5] += FOUNDATION / 2
    deeper[standing_cylinder, 2] -= FOUNDATION
    founded = Primitives(prims.kinds, deeper, prims.reflectivity, prims.ground_z, prims.ground_reflectivity)
    return founded.lifted(terrain.smooth_height(params[:, :2]))


def distance_to_street_lines_of(block_size: float, xy: np.ndarray) -> np.ndarray:
    """Distance (...,) m of points (...,2) to the nearest street centre line of a grid of `block_size` blocks."""
    offset = np.abs(xy - np.round(xy / block_size) * block_size)
    return offset.min(axis=-1)


def _waves(rng: np.random.Generator, wavelengths: np.ndarray, amplitudes: np.ndarray) -> np.ndarray:
    """Plane waves (K,4) of the given wavelengths (K,) m and amplitudes (K,) m, random directions and phases."""
    direction = rng.uniform(0.0, 2.0 * np.pi, len(wavelengths))
    wavenumber = 2.0 * np.pi / wavelengths
    return np.c_[wavenumber * np.cos(direction), wavenumber * np.sin(direction), amplitudes,
                 rng.uniform(0.0, 2.0 * np.pi, len(wavelengths))]


def build_terrain(params: TerrainParams, streets: StreetParams, rng: np.random.Generator) -> Terrain:
    """A random terrain of `params` on the street grid of `streets`.

    Each grade wave's peak slope is uniform in [0.5, 1] * params.grade (so its amplitude is slope /
    wavenumber); the roughness waves share the height variance params.roughness_m^2 equally."""
    grade_lengths = rng.uniform(*params.grade_wavelength_m, params.grade_waves)
    grade_slopes = rng.uniform(0.5, 1.0, params.grade_waves) * params.grade
    grade = _waves(rng, grade_lengths, grade_slopes * grade_lengths / (2.0 * np.pi))
    rough_lengths = rng.uniform(*params.roughness_wavelength_m, params.roughness_waves)
    rough = _waves(rng, rough_lengths,
                   np.full(params.roughness_waves, params.roughness_m * np.sqrt(2.0 / max(params.roughness_waves, 1))))
    half = road_half_width(streets)
    return Terrain(waves=np.concatenate([grade, rough]), block_size=streets.block_size, road_half_width=half,
                   crown=params.crown_slope * half / 2.0, curb=streets.curb_height)
