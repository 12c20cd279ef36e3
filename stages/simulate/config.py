"""Typed configuration of the simulator: sensor profiles, street scenes, traffic and dataset presets.

Everything a drive depends on is in `SimulateParams`; a drive is a pure function of those parameters and
its drive number (its seed is derived from `seed` and the drive number, see `drive_seed`).
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from stages.core.config import StageParams, pick_preset


class SensorProfile(StageParams):
    """A spinning multi-beam LiDAR (Velodyne-like)."""

    name: str
    """Profile name: `tiny`, `hdl64` or `hdl32`."""
    elevations_deg: tuple[float, ...]
    """Laser elevation angles in degrees, ring 0 first (the top laser); strictly decreasing."""
    azimuth_steps: int = Field(gt=0)
    """Firings per laser per turn; ray c of a ring points at azimuth (c + 0.5) * 360 / azimuth_steps deg."""
    rate_hz: float = Field(gt=0)
    """Scans per second."""
    max_range: float = Field(gt=0)
    """Returns farther than this (metres) are lost."""
    min_range: float = Field(default=0.9, ge=0)
    """Returns nearer than this (metres) are lost (the sensor's blind zone)."""
    range_noise_m: float = Field(default=0.02, ge=0)
    """Standard deviation of the Gaussian range noise (metres)."""
    dropout: float = Field(default=0.01, ge=0, lt=1)
    """Probability that a return is lost at random."""
    keyframe_interval: int = Field(default=1, gt=0)
    """Every this many scans is a labelled keyframe (tracklet state 2); the others are interpolated (1)."""

    @property
    def num_lasers(self) -> int:
        """Number of lasers (rings)."""
        return len(self.elevations_deg)

    @property
    def period_s(self) -> float:
        """Time between two scans (seconds)."""
        return 1.0 / self.rate_hz


def hdl64_elevations_deg() -> tuple[float, ...]:
    """HDL-64E laser elevations (deg), top first: upper block +2 to -8.33 at 1/3 deg, lower to -24.8 at ~1/2 deg."""
    upper = np.linspace(2.0, -8.33, 32)
    lower = np.linspace(-8.83, -24.8, 32)
    return tuple(float(round(e, 4)) for e in np.concatenate([upper, lower]))


def uniform_elevations_deg(top: float, bottom: float, count: int) -> tuple[float, ...]:
    """`count` evenly spaced laser elevations (deg) from `top` down to `bottom`."""
    return tuple(float(round(e, 6)) for e in np.linspace(top, bottom, count))


SENSOR_PROFILES: dict[str, SensorProfile] = {
    "tiny": SensorProfile(
        name="tiny", elevations_deg=uniform_elevations_deg(2.0, -24.8, 32), azimuth_steps=512,
        rate_hz=10.0, max_range=80.0,
    ),
    "hdl64": SensorProfile(
        name="hdl64", elevations_deg=hdl64_elevations_deg(), azimuth_steps=2000, rate_hz=10.0,
        max_range=120.0,
    ),
    "hdl32": SensorProfile(
        name="hdl32", elevations_deg=uniform_elevations_deg(10.67, -30.67, 32), azimuth_steps=1084,
        rate_hz=20.0, max_range=70.0, keyframe_interval=10,
    ),
}


class StreetParams(StageParams):
    """Geometry of the street grid and density of its static furniture."""

    block_size: float = Field(default=90.0, ge=70)
    """Distance between neighbouring junctions (metres)."""
    grid_half_size: int = Field(default=4, ge=2)
    """Junctions span indices -grid_half_size..grid_half_size on both axes."""
    lanes_per_direction: int = Field(default=2, ge=1)
    lane_width: float = Field(default=3.5, gt=2.5)
    parking_width: float = Field(default=2.4, gt=2.0)
    """Parking strip between the outer lane and the curb (metres)."""
    sidewalk_width: float = Field(default=4.0, gt=3.2)
    curb_height: float = Field(default=0.15, ge=0)
    """Height of the sidewalk above the road (metres)."""
    building_height: tuple[float, float] = (4.0, 22.0)
    """Range of building heights (metres)."""
    wall_probability: float = Field(default=0.2, ge=0, le=1)
    """Probability that a frontage lot holds a low wall instead of a building."""
    furniture_spacing: tuple[float, float] = (8.0, 18.0)
    """Range of the gap between two poles/trees along a curb (metres)."""
    parking_probability: float = Field(default=0.45, ge=0, le=1)
    """Probability that a parking slot holds a parked car."""
    rear_building_height: tuple[float, float] | None = None
    """With a range (metres): the interior of every block behind its frontage lots holds rear buildings (one
    box per block, its height drawn from this range), as city blocks are built up behind their street
    fronts; a scan then never looks through a gap between frontage buildings into an empty block and on to
    the backs of the next street's buildings. None: empty block interiors."""


class TrafficParams(StageParams):
    """Moving cars, pedestrians and the ego car."""

    moving_cars: int = Field(default=12, ge=0)
    """Cars spawned on the lanes around the ego route (some may be removed to avoid collisions)."""
    cyclists: int = Field(default=3, ge=0)
    """Cyclists spawned on the outer lanes around the ego route."""
    pedestrians: int = Field(default=10, ge=0)
    ego_speed: tuple[float, float] = (7.0, 12.0)
    """Range of the ego car's cruise speed (m/s)."""
    car_speed: tuple[float, float] = (5.0, 13.0)
    """Range of the other cars' cruise speeds (m/s)."""
    cruise_change_s: tuple[float, float] = (3.0, 10.0)
    """Range of the time (seconds) a vehicle keeps its desired speed before it picks a new one."""
    cruise_factor: tuple[float, float] = (0.5, 1.1)
    """Range of a vehicle's new desired speed as a fraction of its cruise speed."""
    cyclist_speed: tuple[float, float] = (3.0, 6.5)
    pedestrian_speed: tuple[float, float] = (0.8, 1.6)
    accel_noise: float = Field(default=0.0, ge=0, le=1.0)
    """Standard deviation (m/s^2) of a smooth random acceleration (2 s correlation time) every driving vehicle
    adds to its car-following acceleration, as stochastic car-following models do: drivers do not hold a
    speed exactly. 0: none."""
    lateral_accel: float = Field(default=2.0, gt=0, le=4.0)
    """Largest sideways acceleration (m/s^2) of a vehicle in a turn; it slows down to keep within it."""
    lane_change_probability: float = Field(default=0.5, ge=0, le=1)
    """Probability per block that a car changes lane when it need not."""
    lane_drift: float = Field(default=0.25, ge=0, le=0.6)
    """Largest sideways drift (metres) of a vehicle within its lane."""
    ego_keeps_to_major_roads: bool = False
    """Whether the ego's route stays on major roads where it can (it turns only onto major roads), as a driver
    crossing town keeps to the main roads; else it turns at random like the other cars."""
    ego_starts_on_major_road: bool = False
    """Whether the street the ego starts on is a major road (made one when drawn minor): with
    `ego_keeps_to_major_roads` it then has priority over the minor roads it crosses and stops only at
    signals (where another major road crosses), queues and crossing pedestrians."""
    ego_drift: float = Field(default=0.05, ge=0, le=0.6)
    """Largest sideways drift (metres) of the ego car within its lane (a steady driver)."""
    cyclist_drift: float = Field(default=0.35, ge=0, le=0.6)
    """Largest sideways drift (metres) of a cyclist."""
    pedestrian_sway: float = Field(default=0.25, ge=0, le=0.5)
    """Largest sideways weaving (metres) of a pedestrian along its walk."""
    major_street_probability: float = Field(default=0.5, ge=0, le=1)
    """Probability that a street line is a major road: two major roads meet at traffic signals, a major and
    a minor road at a priority junction (stop signs on the minor road)."""
    all_way_stop_probability: float = Field(default=0.5, ge=0, le=1)
    """Probability that two minor roads meet at an all-way stop (else one of them has priority)."""
    junction_patience_s: float | None = Field(default=None, gt=0)
    """With a value: a vehicle that has waited this long (seconds) at its stop line for a conflicting vehicle to
    leave the junction goes before conflicting vehicles that come later (first come, first served); None:
    vehicles enter whenever the junction is free of conflicting ones, so a steady stream can starve a waiting
    vehicle (the `tiny` calibration)."""
    green_s: tuple[float, float] = (12.0, 24.0)
    """Range of the green time (seconds) of each axis of a signal."""
    spawn_radius: float = Field(default=120.0, gt=0)
    """Cars and pedestrians start within this distance (metres) of the part of the route the ego drives."""


class TerrainParams(StageParams):
    """Non-flat ground (stages/simulate/terrain.py): rolling grades, a crowned road and short-wave roughness.

    Roads are not flat: urban grades of a few percent, roads crowned at about 2% cross slope so that rain
    runs off, and surface unevenness of a centimetre or two over metres. They tilt the car body and make
    the ground rings of a scan move with the car."""

    grade: float = Field(default=0.03, ge=0, le=0.12)
    """Largest peak slope (rise over run) of one grade wave; each wave's peak slope is 0.5-1 times this."""
    grade_waves: int = Field(default=3, ge=0)
    """Number of long plane waves that make the rolling grades."""
    grade_wavelength_m: tuple[float, float] = (150.0, 500.0)
    """Range of the grade waves' wavelengths (metres)."""
    crown_slope: float = Field(default=0.02, ge=0, le=0.06)
    """Cross slope of the road at its curbs; the crown is a parabola, highest on the street centre line."""
    roughness_m: float = Field(default=0.015, ge=0, le=0.1)
    """Standard deviation (metres) of the short-wave unevenness of the ground."""
    roughness_waves: int = Field(default=12, ge=0)
    """Number of plane waves that make the roughness."""
    roughness_wavelength_m: tuple[float, float] = (1.5, 15.0)
    """Range of the roughness waves' wavelengths (metres)."""


class SimulateParams(StageParams):
    """A dataset of simulated drives: one preset of sensor, streets, traffic and drive length."""

    preset: str
    """Name of the preset these parameters come from (recorded in the raw folder)."""
    sensor: SensorProfile
    streets: StreetParams = StreetParams()
    traffic: TrafficParams = TrafficParams()
    terrain: TerrainParams | None = None
    """Non-flat ground; None: the flat plane z = 0 with curbs (the presets made before terrain)."""
    drives: int = Field(gt=0)
    """Number of drives of the dataset (`spf2 simulate --drives K` adds more later)."""
    frames_per_drive: int = Field(gt=1)
    seed: int = 0
    """Base seed; drive n uses a seed derived from (seed, n)."""
    date: str = Field(default="2030_01_01", pattern=r"^\d{4}_\d{2}_\d{2}$")
    """Recording date of the drives: the top folder name, as KITTI's `2011_09_26`."""
    origin_latlon: tuple[float, float] = (49.011, 8.4165)
    """Latitude/longitude (deg) of the simulator's world origin (Karlsruhe, where KITTI drove)."""


PRESETS: dict[str, SimulateParams] = {
    # tiny: 3 drives x 6 s, about 50 MB, seconds to make (tests, demo); kitti-like: 10 drives x 30 s of
    # HDL-64E at 10 Hz, about 0.6 GB per drive; nuscenes-like: 20 drives x 20 s of HDL-32E at 20 Hz
    # (keyframes every 0.5 s), about 0.2 GB per drive. `--drives K` adds more.
    "tiny": SimulateParams(
        preset="tiny", sensor=SENSOR_PROFILES["tiny"], drives=3, frames_per_drive=60,
        streets=StreetParams(grid_half_size=2, parking_probability=0.06),
        traffic=TrafficParams(moving_cars=14, cyclists=3, pedestrians=14, spawn_radius=60.0),
    ),
    "kitti-like": SimulateParams(
        preset="kitti-like", sensor=SENSOR_PROFILES["hdl64"], drives=10, frames_per_drive=300,
        streets=StreetParams(parking_probability=0.06),
        traffic=TrafficParams(moving_cars=40, cyclists=6, pedestrians=30, spawn_radius=80.0,
                              cruise_change_s=(2.0, 6.0), cruise_factor=(0.4, 1.2), junction_patience_s=3.0,
                              ego_keeps_to_major_roads=True, lateral_accel=3.0,
                              accel_noise=0.3),
    ),
    # bench-world: the world of `spf2 reproduce --preset bench` (24 drives x 6 s of the tiny sensor), where
    # motion matters: an ego that keeps moving on main roads at KITTI-like speeds, rolling and crowned rough
    # roads that pitch and roll it, one lane each way with parked cars and buildings 7-13 m from the lane.
    "bench-world": SimulateParams(
        preset="bench-world", sensor=SENSOR_PROFILES["tiny"], drives=24, frames_per_drive=60,
        streets=StreetParams(grid_half_size=2, lanes_per_direction=1, parking_width=2.2, sidewalk_width=3.5,
                             parking_probability=0.3, wall_probability=0.1, furniture_spacing=(6.0, 14.0),
                             rear_building_height=(4.0, 12.0)),
        traffic=TrafficParams(moving_cars=10, cyclists=2, pedestrians=12, spawn_radius=60.0, ego_speed=(8.0, 13.0),
                              car_speed=(7.0, 13.0), cruise_change_s=(2.0, 6.0), cruise_factor=(0.6, 1.15),
                              junction_patience_s=3.0, major_street_probability=0.2, ego_keeps_to_major_roads=True,
                              ego_starts_on_major_road=True, lateral_accel=3.0, accel_noise=0.3),
        terrain=TerrainParams(),
    ),
    "nuscenes-like": SimulateParams(
        preset="nuscenes-like", sensor=SENSOR_PROFILES["hdl32"], drives=20, frames_per_drive=400,
        streets=StreetParams(parking_probability=0.06),
        traffic=TrafficParams(moving_cars=40, cyclists=5, pedestrians=36, spawn_radius=70.0),
    ),
}


def preset_params(name: str, seed: int | None = None) -> SimulateParams:
    """The parameters of preset `name` (InputError if unknown), with the base seed replaced when given."""
    params = pick_preset(PRESETS, name, "simulate")
    return params if seed is None else params.model_copy(update={"seed": seed})


def drive_seed(base_seed: int, drive_number: int) -> np.random.SeedSequence:
    """Seed sequence of drive `drive_number`: independent of how many drives are generated together."""
    return np.random.SeedSequence([base_seed, drive_number])
