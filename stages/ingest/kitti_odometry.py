"""KITTI odometry: sequences/XX/{velodyne/NNNNNN.bin, times.txt, calib.txt} and poses/XX.txt (or XX/poses.txt).

poses.txt holds camera-0 poses (3x4 per line); calib.txt's `Tr` maps Velodyne to camera 0, so the
Velodyne->world poses are inv(Tr) @ P @ Tr. The odometry benchmark has no boxes.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.kitti_calib import parse_calib_file
from stages.core.textfile import read_text
from stages.geometry.poses import camera_poses_to_velo, transform_from_3x4
from stages.ingest.records import (
    SequenceReader,
    check_timestamps,
    numbered_files,
    read_bin_scan,
    read_scalar_lines,
)


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """Read a KITTI poses file (one row-major 3x4 matrix, 12 numbers, per line) -> (F,4,4) float64."""
    path = Path(path)
    rows = []
    for line_no, line in enumerate(read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values = np.array([float(v) for v in line.split()], dtype=np.float64)
        except ValueError:
            raise InputError(f"{path}:{line_no}: pose line has a non-numeric value") from None
        if values.size != 12 or not np.all(np.isfinite(values)):
            raise InputError(f"{path}:{line_no}: pose line must hold 12 finite numbers, got {values.size}")
        rows.append(transform_from_3x4(values, f"{path}:{line_no}", "pose"))
    if not rows:
        raise InputError(f"{path}: poses file is empty")
    return np.stack(rows)



class KittiOdometryReader(SequenceReader):
    """One odometry sequence folder; metadata is parsed on first use."""

    def __init__(self, sequence_dir: str | Path, poses_path: str | Path | None) -> None:
        """poses_path: the sequence's camera-0 poses file; None (not found) fails when poses are read."""
        self.sequence_dir = Path(sequence_dir)
        self.poses_path = None if poses_path is None else Path(poses_path)
        self.name = self.sequence_dir.name

    @cached_property
    def scan_files(self) -> list[Path]:
        return numbered_files(self.sequence_dir / "velodyne", ".bin", "velodyne scan")

    @property
    def calib_path(self) -> Path:
        return self.sequence_dir / "calib.txt"

    @property
    def times_path(self) -> Path:
        return self.sequence_dir / "times.txt"

    def source_files(self) -> list[str]:
        files = [*self.scan_files, self.times_path, self.calib_path]
        if self.poses_path is not None:
            files.append(self.poses_path)
        return [str(p) for p in files if p.is_file()]

    @property
    def num_frames(self) -> int:
        return len(self.scan_files)

    def _check_count(self, count: int, path: Path) -> None:
        if count != self.num_frames:
            raise InputError(f"{path}: {count} entries but {self.num_frames} velodyne scans (missing frames?)")

    @cached_property
    def timestamps(self) -> np.ndarray:
        if not self.times_path.is_file():
            raise InputError(f"{self.times_path}: times file is missing")
        times = read_scalar_lines(self.times_path, "time")
        self._check_count(len(times), self.times_path)
        return check_timestamps(times, str(self.times_path))

    @cached_property
    def poses(self) -> np.ndarray:
        if self.poses_path is None or not self.poses_path.is_file():
            raise InputError(f"{self.sequence_dir}: no poses file (poses/{self.name}.txt or {self.name}/poses.txt)")
        if not self.calib_path.is_file():
            raise InputError(f"{self.calib_path}: calibration file is missing")
        calib = parse_calib_file(self.calib_path)
        if "Tr" not in calib:
            raise InputError(f"{self.calib_path}: missing field 'Tr' (Velodyne -> camera 0)")
        cam_poses = read_kitti_poses(self.poses_path)
        self._check_count(len(cam_poses), self.poses_path)
        return camera_poses_to_velo(cam_poses, transform_from_3x4(calib["Tr"], str(self.calib_path), "Tr"))

    def read_points(self, index: int) -> np.ndarray:
        self._check_index(index)
        return read_bin_scan(self.scan_files[index])

    def scan_path(self, index: int) -> str:
        return str(self.scan_files[index])


def _poses_file(root: Path, sequence_dir: Path) -> Path | None:
    for candidate in (sequence_dir / "poses.txt", root / "poses" / f"{sequence_dir.name}.txt"):
        if candidate.is_file():
            return candidate
    return None


def discover_kitti_odometry(root: str | Path) -> list[KittiOdometryReader]:
    """Every sequence folder with a velodyne/ subfolder: root/sequences/XX, root/XX or root itself."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: KITTI odometry folder does not exist")
    if (root / "velodyne").is_dir():
        return [KittiOdometryReader(root, _poses_file(root.parent.parent, root))]
    base = root / "sequences" if (root / "sequences").is_dir() else root
    return [
        KittiOdometryReader(seq, _poses_file(root, seq))
        for seq in sorted(p for p in base.iterdir() if (p / "velodyne").is_dir())
    ]
