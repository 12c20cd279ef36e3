"""KITTI calibration files, the one parser shared by the stages that read them (ingest, track).

KITTI writes calibration as one entry per line: ``key: v1 v2 ...`` (raw drives' ``calib_*.txt``,
odometry ``calib.txt``, object calib) or ``key v1 v2 ...`` (tracking calib's ``R_rect`` and
``Tr_velo_cam``). Turning entries into transforms is pose maths (stages.geometry.poses).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.textfile import read_text


def parse_calib_file(path: str | Path) -> dict[str, np.ndarray]:
    """Parse a KITTI calibration file into {key: (N,) float64}.

    A ``key: text`` entry whose values are not numbers (e.g. ``calib_time: 09-Jan-2012 13:57:47``)
    is skipped; a line without ``:`` must be a key followed by numbers, else InputError naming the
    file and line. A missing file is an InputError too.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: calibration file not found")
    calib: dict[str, np.ndarray] = {}
    for line_no, line in enumerate(read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, values = line.partition(":")
        if not sep:
            key, _, values = line.strip().partition(" ")
        if not key.strip():
            raise InputError(f"{path}:{line_no}: expected 'key: values', got {line.strip()[:60]!r}")
        try:
            calib[key.strip()] = np.array([float(v) for v in values.split()], dtype=np.float64)
        except ValueError:
            if not sep:
                raise InputError(f"{path}:{line_no}: expected 'key: values' or 'key numbers', "
                                 f"got {line.strip()[:60]!r}") from None
    return calib
