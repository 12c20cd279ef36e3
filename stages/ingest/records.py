"""What every reader yields: a `SequenceReader` per sequence and its ground-truth `Boxes`.

A reader is cheap to build and picklable (it is shipped to Dask workers); it parses its metadata lazily,
so a bad file raises `InputError` inside that sequence's own task and only that sequence is quarantined.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from stages.core.config import DEFAULT_MAX_RANGE_M
from stages.core.errors import InputError
from stages.core.textfile import read_text

__all__ = ["DEFAULT_MAX_RANGE_M", "Boxes", "SequenceReader", "check_points", "check_range"]


@dataclass(frozen=True)
class Boxes:
    """Ground-truth boxes of one sequence (B rows), in the sensor frame of their own frame.

    frame (B,) int32; track_id (B,) int64; category (B,) str; boxes (B, 7) float64 x y z l w h yaw
    (centre, size in metres, heading about +z in radians; z is the box CENTRE).
    """

    frame: np.ndarray
    track_id: np.ndarray
    category: np.ndarray
    boxes: np.ndarray

    def __post_init__(self) -> None:
        count = len(self.frame)
        if not (len(self.track_id) == len(self.category) == count and np.shape(self.boxes) == (count, 7)):
            raise InputError(
                f"boxes arrays disagree: frame {len(self.frame)}, track_id {len(self.track_id)}, "
                f"category {len(self.category)}, boxes {np.shape(self.boxes)}"
            )

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def build(
        cls, frame: np.ndarray | list, track_id: np.ndarray | list, category: np.ndarray | list, boxes: np.ndarray | list
    ) -> Boxes:
        """Boxes with the canonical dtypes, sorted by (frame, track_id)."""
        frame = np.asarray(frame, dtype=np.int32).reshape(-1)
        track_id = np.asarray(track_id, dtype=np.int64).reshape(-1)
        category = np.asarray(category, dtype=str).reshape(-1)
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
        order = np.lexsort((track_id, frame))
        return cls(frame[order], track_id[order], category[order], boxes[order])

    @classmethod
    def empty(cls) -> Boxes:
        """No boxes (a sequence without labels)."""
        return cls.build([], [], [], np.zeros((0, 7)))


class SequenceReader(ABC):
    """One sequence of LiDAR scans with timestamps, sensor->world poses and (optional) boxes."""

    name: str
    """Sequence name, unique within a source (e.g. `2011_09_26_drive_0001_sync`, `00`)."""

    @abstractmethod
    def source_files(self) -> list[str]:
        """Paths of every raw file whose bytes determine this reader's output (for fingerprints)."""

    @property
    @abstractmethod
    def num_frames(self) -> int:
        """Number of scans F."""

    @property
    @abstractmethod
    def timestamps(self) -> np.ndarray:
        """(F,) float64 seconds, strictly increasing."""

    @property
    @abstractmethod
    def poses(self) -> np.ndarray:
        """(F, 4, 4) float64 sensor->world poses."""

    @abstractmethod
    def read_points(self, index: int) -> np.ndarray:
        """Scan `index` as (K, 4) float32 x y z (metres, sensor frame) and intensity; validated."""

    @abstractmethod
    def scan_path(self, index: int) -> str:
        """The file of scan `index` (named in error messages)."""

    def read_boxes(self) -> Boxes:
        """Ground-truth boxes of the sequence (none by default)."""
        return Boxes.empty()

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self.num_frames:
            raise IndexError(f"{self.name}: frame {index} out of range 0..{self.num_frames - 1}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


@numba.njit(cache=True, error_model="numpy", boundscheck=False)
def _has_bad_value(points: np.ndarray) -> bool:
    """True when a value of (K, C) float32 points is NaN, infinite or denormal (one pass, no temporaries)."""
    tiny = np.finfo(np.float32).tiny
    for i in range(points.shape[0]):
        for j in range(points.shape[1]):
            magnitude = abs(points[i, j])
            if not magnitude < np.inf or (magnitude < tiny and magnitude > 0):
                return True
    return False


@numba.njit(cache=True, error_model="numpy", boundscheck=False)
def _has_far_point(points: np.ndarray, max_range_m: float) -> bool:
    """True when a point of (K, >=3) points is farther than max_range_m from the origin (float64 range)."""
    for i in range(points.shape[0]):
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        if np.sqrt(x * x + y * y + z * z) > max_range_m:
            return True
    return False


def check_points(points: np.ndarray, source: str) -> np.ndarray:
    """Validate a scan (K, 4) float32: non-empty, finite, no denormal values; InputError naming `source`.

    Denormal floats (0 < |v| < 1.2e-38) never come out of a sensor: they are the mark of bytes that
    are not float32 points (a text file renamed `.bin`, the wrong record size). One compiled pass
    decides; the per-point detail is computed only for the error message.
    """
    if points.ndim != 2 or points.shape[1] != 4:
        raise InputError(f"{source}: expected (K, 4) points, got shape {points.shape}")
    if points.shape[0] == 0:
        raise InputError(f"{source}: empty scan (no points)")
    if not _has_bad_value(np.asarray(points, dtype=np.float32)):
        return points
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise InputError(f"{source}: {bad.size} points with NaN or infinite values (first at point {bad[0]})")
    magnitude = np.abs(points)
    bad = np.flatnonzero(((magnitude < np.finfo(np.float32).tiny) & (magnitude > 0)).any(axis=1))
    raise InputError(f"{source}: {bad.size} points with denormal values (first at point {bad[0]}): not float32 points?")


def check_range(points: np.ndarray, max_range_m: float, source: str) -> np.ndarray:
    """Refuse a scan with a point farther than `max_range_m` metres from the sensor, naming `source`."""
    if not _has_far_point(np.asarray(points, dtype=np.float32), float(max_range_m)):
        return points
    ranges = np.linalg.norm(points[:, :3].astype(np.float64), axis=1)
    far = np.flatnonzero(ranges > max_range_m)
    raise InputError(
        f"{source}: {far.size} of {len(points)} points lie beyond the plausible range of {max_range_m:g} m "
        f"(farthest {ranges.max():.3g} m, first at point {far[0]}): not a LiDAR scan, or raise --max-range"
    )


TEXT_BYTES = bytes(range(0x20, 0x7F)) + b"\t\n\r\x0b\x0c"
"""Printable ASCII and whitespace: the bytes of a text file."""
TEXT_PROBE_BYTES = 4096
"""How much of a .bin file `looks_like_text` reads."""


def looks_like_text(path: Path) -> bool:
    """Whether the first TEXT_PROBE_BYTES bytes of `path` are all printable ASCII or whitespace.

    Float32 points are not: 0.0 is four zero bytes, a negative value has a byte above 0x7f, and the
    low bytes of a measured value are text bytes only by chance (about 0.4 each), so the 1024 values
    of 256 points are never all text. Text of numbers (`1.0 2.0 ...`) reads as tiny but valid floats
    (around 1e-9), which no other check catches.
    """
    with open(path, "rb") as f:
        head = f.read(TEXT_PROBE_BYTES)
    return bool(head) and not head.translate(None, TEXT_BYTES)


def read_bin_scan(path: str | Path, num_fields: int = 4) -> np.ndarray:
    """Read a float32 scan file with `num_fields` values per point -> validated (K, 4) x y z intensity.

    KITTI .bin has 4 fields (x y z intensity), nuScenes .pcd.bin has 5 (x y z intensity ring). A text
    file (see `looks_like_text`) or a size that is not a whole number of points is an InputError
    naming the file.
    """
    path = Path(path)
    point_bytes = 4 * num_fields
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(f"{path}: scan file is missing") from None
    if size % point_bytes:
        raise InputError(
            f"{path}: size {size} bytes is not a multiple of the point size {point_bytes} "
            f"({num_fields} float32); truncated or wrong format"
        )
    if looks_like_text(path):
        raise InputError(f"{path}: a text file, not binary float32 points ({num_fields} per point)")
    data = np.fromfile(path, dtype=np.float32).reshape(-1, num_fields)
    return check_points(np.ascontiguousarray(data[:, :4]), str(path))


def read_scalar_lines(path: Path, what: str) -> np.ndarray:
    """A text file with one float per non-empty line -> (N,) float64; InputError naming file and line."""
    values = []
    for line_no, line in enumerate(read_text(path).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values.append(float(line.split()[0]))
        except ValueError:
            raise InputError(f"{path}:{line_no}: {what} is not a number: {line.strip()[:40]!r}") from None
    return np.asarray(values, dtype=np.float64)


def check_timestamps(timestamps: np.ndarray, source: str, max_gap_factor: float = 1.5) -> np.ndarray:
    """Require finite, strictly increasing timestamps without gaps (a step > factor x the median step).

    Returns the (F,) float64 timestamps; InputError naming `source` and the frames otherwise.
    """
    timestamps = np.asarray(timestamps, dtype=np.float64)
    if not np.all(np.isfinite(timestamps)):
        raise InputError(f"{source}: non-finite timestamp at frame {int(np.flatnonzero(~np.isfinite(timestamps))[0])}")
    if timestamps.size < 2:
        return timestamps
    steps = np.diff(timestamps)
    back = np.flatnonzero(steps <= 0)
    if back.size:
        i = int(back[0])
        raise InputError(f"{source}: timestamps not increasing between frames {i} and {i + 1}")
    median = float(np.median(steps))
    gaps = np.flatnonzero(steps > max_gap_factor * median)
    if gaps.size:
        pairs = ", ".join(f"{i}->{i + 1} ({steps[i]:.3f} s)" for i in gaps[:5])
        raise InputError(
            f"{source}: timestamp gap between frames {pairs}; median step {median:.3f} s "
            f"({gaps.size} gap(s), missing frames?)"
        )
    return timestamps


def numbered_files(folder: Path, suffix: str, what: str) -> list[Path]:
    """Files `folder/NNN...suffix` numbered 0..F-1 without holes; InputError naming the missing frame."""
    if not folder.is_dir():
        raise InputError(f"{folder}: {what} folder is missing")
    files = sorted(p for p in folder.iterdir() if p.name.endswith(suffix) and p.is_file())
    if not files:
        raise InputError(f"{folder}: no {what} files (*{suffix})")
    stems = [p.name[: -len(suffix)] for p in files]
    if not all(s.isdigit() for s in stems):
        bad = next(s for s in stems if not s.isdigit())
        raise InputError(f"{folder}: {what} file name {bad + suffix!r} is not a frame number")
    numbers = [int(s) for s in stems]
    expected = range(numbers[0], numbers[0] + len(numbers))
    if numbers[0] != 0 or numbers != list(expected):
        present = set(numbers)
        missing = next(i for i in range(max(numbers) + 1) if i not in present)
        width = len(stems[0])
        raise InputError(f"{folder}: missing frame {missing} ({str(missing).zfill(width)}{suffix}) among {what} files")
    return files


def identity_poses(count: int) -> np.ndarray:
    """(count, 4, 4) identity poses."""
    return np.tile(np.eye(4), (count, 1, 1))
