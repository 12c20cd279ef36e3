"""LiDAR simulator: procedural streets and traffic, ray-cast Velodyne scans, drives in the KITTI raw layout."""

from stages.simulate.config import PRESETS, SENSOR_PROFILES, SensorProfile, SimulateParams, preset_params
from stages.simulate.drive import Drive, simulate_drive
from stages.simulate.run import CODE_VERSION, run_simulate
from stages.simulate.writer import existing_drive_numbers, simulate_and_write_drive, write_drive

__all__ = [
    "CODE_VERSION", "PRESETS", "SENSOR_PROFILES", "Drive", "SensorProfile", "SimulateParams",
    "existing_drive_numbers", "preset_params", "run_simulate", "simulate_and_write_drive", "simulate_drive",
    "write_drive",
]
