"""KITTI raw drives: DATE/DATE_drive_NNNN_sync/{velodyne_points, oxts, tracklet_labels.xml} + DATE/calib_imu_to_velo.txt.

Poses follow the KITTI devkit: oxts -> IMU->world relative to the first frame (Mercator scale from the
first latitude), then Velodyne->world = T_world_imu @ inv(T_velo_imu). Boxes come from the tracklets.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.kitti_tracklets import parse_tracklets
from stages.geometry.poses import imu_poses_to_velo, oxts_to_poses
from stages.ingest.oxts import read_imu_to_velo, read_kitti_timestamps, read_oxts_folder
from stages.ingest.records import Boxes, SequenceReader, check_timestamps, numbered_files, read_bin_scan
from stages.ingest.tracklets import tracklets_to_boxes

CALIB_IMU_TO_VELO = "calib_imu_to_velo.txt"
TRACKLETS = "tracklet_labels.xml"


class KittiRawReader(SequenceReader):
    """One synced KITTI raw drive; metadata is parsed on first use."""

    def __init__(self, drive_dir: str | Path, calib_path: str | Path | None) -> None:
        """calib_path: the drive's calib_imu_to_velo.txt; None (not found) fails when poses are read."""
        self.drive_dir = Path(drive_dir)
        self.calib_path = None if calib_path is None else Path(calib_path)
        self.name = self.drive_dir.name

    @property
    def velodyne_dir(self) -> Path:
        return self.drive_dir / "velodyne_points"

    @cached_property
    def scan_files(self) -> list[Path]:
        """velodyne_points/data/NNNNNNNNNN.bin, numbered 0..F-1 (a hole is a missing frame)."""
        return numbered_files(self.velodyne_dir / "data", ".bin", "velodyne scan")

    @cached_property
    def oxts_files(self) -> list[Path]:
        return numbered_files(self.drive_dir / "oxts" / "data", ".txt", "oxts")

    @property
    def tracklet_path(self) -> Path:
        return self.drive_dir / TRACKLETS

    def source_files(self) -> list[str]:
        files = [*self.scan_files, self.velodyne_dir / "timestamps.txt", *self.oxts_files]
        files += [p for p in (self.calib_path, self.tracklet_path) if p is not None and p.is_file()]
        return [str(p) for p in files]

    @property
    def num_frames(self) -> int:
        return len(self.scan_files)

    def _check_count(self, count: int, what: str) -> None:
        if count != self.num_frames:
            raise InputError(f"{self.drive_dir}: {count} {what} but {self.num_frames} velodyne scans (missing frames?)")

    @cached_property
    def timestamps(self) -> np.ndarray:
        path = self.velodyne_dir / "timestamps.txt"
        stamps = read_kitti_timestamps(path)
        self._check_count(len(stamps), f"timestamps in {path.name}")
        return check_timestamps(stamps, str(path))

    @cached_property
    def poses(self) -> np.ndarray:
        """(F, 4, 4) Velodyne->world; world = IMU frame of the first scan (devkit convention)."""
        if self.calib_path is None:
            raise InputError(f"{self.drive_dir}: no {CALIB_IMU_TO_VELO} in {self.drive_dir.parent} or the drive folder")
        oxts = read_oxts_folder(self.drive_dir / "oxts" / "data")
        self._check_count(len(oxts), "oxts packets")
        return imu_poses_to_velo(oxts_to_poses(oxts), read_imu_to_velo(self.calib_path))

    def read_points(self, index: int) -> np.ndarray:
        self._check_index(index)
        return read_bin_scan(self.scan_files[index])

    def scan_path(self, index: int) -> str:
        return str(self.scan_files[index])

    def read_boxes(self) -> Boxes:
        if not self.tracklet_path.is_file():
            return Boxes.empty()
        return tracklets_to_boxes(parse_tracklets(self.tracklet_path), self.num_frames, str(self.tracklet_path))


def find_calib(drive_dir: Path, root: Path) -> Path | None:
    """calib_imu_to_velo.txt of a drive: in DATE/ (its parent), in the drive folder, or DATE/ anywhere under root."""
    for candidate in (drive_dir.parent / CALIB_IMU_TO_VELO, drive_dir / CALIB_IMU_TO_VELO):
        if candidate.is_file():
            return candidate
    date = drive_dir.name[:10]
    matches = sorted(p for p in root.rglob(CALIB_IMU_TO_VELO) if p.parent.name == date)
    return matches[0] if matches else None


def discover_kitti_raw(root: str | Path) -> list[KittiRawReader]:
    """Every `*_drive_*_sync` folder with velodyne_points under root (root may itself be a drive)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: KITTI raw folder does not exist")
    candidates = [root] if (root / "velodyne_points").is_dir() else sorted(
        p.parent for p in root.rglob("velodyne_points") if p.is_dir() and "_drive_" in p.parent.name
    )
    return [KittiRawReader(drive, find_calib(drive, root)) for drive in candidates]
