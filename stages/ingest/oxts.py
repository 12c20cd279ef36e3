"""KITTI raw oxts folders (`oxts/data/NNNNNNNNNN.txt`, one GPS/IMU packet per frame), the IMU-to-Velodyne
calibration and timestamp files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.kitti_calib import parse_calib_file
from stages.core.textfile import read_text
from stages.geometry.poses import OXTS_NUM_FIELDS, rigid_from_calib
from stages.ingest.records import numbered_files


def parse_oxts_line(text: str, source: str = "<oxts>", line_no: int = 1) -> np.ndarray:
    """One oxts packet line -> (30,) float64; InputError naming `source` and `line_no` if malformed."""
    parts = text.split()
    if len(parts) != OXTS_NUM_FIELDS:
        raise InputError(
            f"{source}:{line_no}: oxts line has {len(parts)} values, expected {OXTS_NUM_FIELDS}"
        )
    try:
        values = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError as err:
        raise InputError(f"{source}:{line_no}: oxts line has a non-numeric value ({err})") from None
    if not np.all(np.isfinite(values[:6])):
        raise InputError(f"{source}:{line_no}: oxts position/orientation is not finite")
    return values


def read_oxts_file(path: str | Path) -> np.ndarray:
    """Read a KITTI oxts data file (one packet per non-empty line) -> (N,30) float64."""
    path = Path(path)
    rows = [
        parse_oxts_line(line, str(path), i)
        for i, line in enumerate(read_text(path).splitlines(), start=1)
        if line.strip()
    ]
    if not rows:
        raise InputError(f"{path}: oxts file is empty")
    return np.stack(rows)


def read_imu_to_velo(path: str | Path) -> np.ndarray:
    """Read `calib_imu_to_velo.txt` -> T_velo_imu (4,4), mapping IMU coordinates to Velodyne coordinates."""
    return rigid_from_calib(parse_calib_file(path), str(path))


def read_oxts_folder(folder: str | Path) -> np.ndarray:
    """Read every packet of `oxts/data` -> (F, 30) float64; InputError naming file and line if malformed."""
    rows = []
    for path in numbered_files(Path(folder), ".txt", "oxts"):
        lines = [(i, line) for i, line in enumerate(read_text(path).splitlines(), start=1) if line.strip()]
        if len(lines) != 1:
            raise InputError(f"{path}: expected one oxts packet line, found {len(lines)}")
        line_no, text = lines[0]
        rows.append(parse_oxts_line(text, str(path), line_no))
    return np.stack(rows)


def parse_kitti_datetime(text: str, source: str, line_no: int) -> float:
    """'2011-09-26 13:02:25.951199337' -> seconds since the Unix epoch (float64, UTC as written)."""
    try:
        stamp = np.datetime64(text.strip().replace(" ", "T"), "ns")
    except ValueError:
        raise InputError(f"{source}:{line_no}: not a KITTI timestamp 'YYYY-MM-DD hh:mm:ss.fffffffff': {text.strip()[:40]!r}") from None
    if np.isnat(stamp):
        raise InputError(f"{source}:{line_no}: empty timestamp")
    return int(stamp.astype(np.int64)) / 1e9


def read_kitti_timestamps(path: str | Path) -> np.ndarray:
    """A KITTI raw `timestamps.txt` (one datetime per line) -> (F,) float64 seconds since the epoch."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: timestamps file is missing")
    values = [
        parse_kitti_datetime(line, str(path), i)
        for i, line in enumerate(read_text(path).splitlines(), start=1)
        if line.strip()
    ]
    if not values:
        raise InputError(f"{path}: timestamps file is empty")
    return np.asarray(values, dtype=np.float64)
