"""KITTI raw oxts folders (`oxts/data/NNNNNNNNNN.txt`, one GPS/IMU packet per frame) and timestamp files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.geometry.poses import parse_oxts_line
from stages.ingest.records import numbered_files


def read_oxts_folder(folder: str | Path) -> np.ndarray:
    """Read every packet of `oxts/data` -> (F, 30) float64; InputError naming file and line if malformed."""
    rows = []
    for path in numbered_files(Path(folder), ".txt", "oxts"):
        lines = [(i, line) for i, line in enumerate(path.read_text().splitlines(), start=1) if line.strip()]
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
        for i, line in enumerate(path.read_text().splitlines(), start=1)
        if line.strip()
    ]
    if not values:
        raise InputError(f"{path}: timestamps file is empty")
    return np.asarray(values, dtype=np.float64)
