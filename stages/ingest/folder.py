"""A plain folder of scans for custom data: *.bin (float32 x y z intensity), *.pcd (ASCII or binary), *.ply.

Optional beside the scans: `poses.txt` (KITTI 3x4 sensor->world per line, one per scan) and `times.txt`
or `timestamps.txt` (seconds, or KITTI datetimes, one per scan). Without poses every pose is the
identity; without timestamps the scans are 0.1 s apart. Scans are ordered by natural file-name order.
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.textfile import read_text
from stages.ingest.kitti_odometry import read_kitti_poses
from stages.ingest.oxts import read_kitti_timestamps
from stages.ingest.records import (
    SequenceReader,
    check_points,
    check_timestamps,
    identity_poses,
    read_bin_scan,
    read_scalar_lines,
)

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")
DEFAULT_PERIOD_S = 0.1
_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4",
              ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("U", 8): "<u8", ("I", 8): "<i8"}
_INTENSITY_NAMES = ("intensity", "i", "reflectance", "remission")


def _natural_key(path: Path) -> list[object]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _parse_pcd_header(data: bytes, path: Path) -> tuple[dict[str, list[str]], int]:
    """PCD header fields {KEY: values} and the byte offset where the data starts."""
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = data.find(b"\n", offset)
        if end < 0:
            raise InputError(f"{path}: PCD header has no DATA line")
        line = data[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        header[key.upper()] = values
        if key.upper() == "DATA":
            return header, offset


def _pcd_dtype(header: dict[str, list[str]], path: Path) -> np.dtype:
    try:
        fields, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
    except KeyError as err:
        raise InputError(f"{path}: PCD header lacks {err.args[0]}") from None
    counts = header.get("COUNT", ["1"] * len(fields))
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise InputError(f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT lengths differ")
    parts = []
    for i, (name, size, kind, count) in enumerate(zip(fields, sizes, types, counts)):
        code = _PCD_TYPES.get((kind.upper(), int(size)))
        if code is None:
            raise InputError(f"{path}: PCD field {name!r} has unsupported TYPE {kind} SIZE {size}")
        parts.append((f"{name}_{i}" if name == "_" else name, code, (int(count),) if int(count) > 1 else ()))
    return np.dtype(parts)


def _columns_to_points(columns: dict[str, np.ndarray], path: Path) -> np.ndarray:
    """{field: (K,) values} -> (K, 4) float32 x y z intensity (0 when the file has none)."""
    missing = [axis for axis in "xyz" if axis not in columns]
    if missing:
        raise InputError(f"{path}: point fields {missing} missing (has {sorted(columns)})")
    num = len(columns["x"])
    intensity = next((columns[n] for n in _INTENSITY_NAMES if n in columns), np.zeros(num))
    points = np.column_stack([columns["x"], columns["y"], columns["z"], intensity]).astype(np.float32)
    return check_points(points, str(path))


def read_pcd(path: str | Path) -> np.ndarray:
    """Read a PCD file (DATA ascii or binary; binary_compressed through open3d) -> (K, 4) float32."""
    path = Path(path)
    data = path.read_bytes()
    header, offset = _parse_pcd_header(data, path)
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    if mode == "binary_compressed":
        return read_with_open3d(path)
    dtype = _pcd_dtype(header, path)
    try:
        num = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
    except (KeyError, IndexError, ValueError):
        raise InputError(f"{path}: PCD header needs an integer POINTS (or WIDTH and HEIGHT)") from None
    if mode == "binary":
        body = data[offset:]
        if len(body) < num * dtype.itemsize:
            raise InputError(f"{path}: binary PCD holds {len(body)} bytes, {num} points need {num * dtype.itemsize}")
        table = np.frombuffer(body, dtype=dtype, count=num)
    elif mode == "ascii":
        rows = [line.split() for line in data[offset:].decode("ascii", errors="replace").splitlines() if line.strip()]
        width = sum(int(np.prod(dtype[n].shape or (1,))) for n in dtype.names)
        if len(rows) != num or any(len(r) != width for r in rows):
            raise InputError(f"{path}: ASCII PCD should have {num} rows of {width} values")
        try:
            flat = np.asarray(rows, dtype=np.float64)
        except ValueError:
            raise InputError(f"{path}: ASCII PCD has a non-numeric value") from None
        names = [n for n in dtype.names for _ in range(int(np.prod(dtype[n].shape or (1,))))]
        table = {n: flat[:, names.index(n)] for n in dtype.names}
    else:
        raise InputError(f"{path}: unsupported PCD DATA mode {mode!r}")
    return _columns_to_points({n: np.asarray(table[n]).reshape(num, -1)[:, 0] for n in dtype.names}, path)


def read_with_open3d(path: str | Path) -> np.ndarray:
    """Read a point cloud with open3d's tensor IO (.ply, compressed .pcd) -> (K, 4) float32."""
    import open3d as o3d

    path = Path(path)
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point:
        raise InputError(f"{path}: open3d read no points")
    xyz = cloud.point.positions.numpy().astype(np.float64)
    columns = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    for name in _INTENSITY_NAMES:
        if name in cloud.point:
            columns[name] = cloud.point[name].numpy().reshape(-1)
            break
    return _columns_to_points(columns, path)


def read_scan_file(path: str | Path) -> np.ndarray:
    """Any supported scan file -> validated (K, 4) float32 x y z intensity."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return read_bin_scan(path)
    if suffix == ".pcd":
        return read_pcd(path)
    if suffix == ".ply":
        return read_with_open3d(path)
    raise InputError(f"{path}: unsupported scan format {suffix!r} (use {', '.join(SCAN_SUFFIXES)})")


def scan_files_in(folder: Path) -> list[Path]:
    """Scan files directly in `folder`, natural-sorted."""
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES), key=_natural_key)


class FolderReader(SequenceReader):
    """One folder of scans (+ optional poses.txt, times.txt/timestamps.txt)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.name = self.folder.name

    @cached_property
    def scan_files(self) -> list[Path]:
        files = scan_files_in(self.folder)
        if not files:
            raise InputError(f"{self.folder}: no scan files ({', '.join(SCAN_SUFFIXES)})")
        return files

    @property
    def poses_path(self) -> Path:
        return self.folder / "poses.txt"

    @property
    def times_path(self) -> Path | None:
        return next((p for p in (self.folder / "times.txt", self.folder / "timestamps.txt") if p.is_file()), None)

    def source_files(self) -> list[str]:
        extra = [p for p in (self.poses_path, self.times_path) if p is not None and p.is_file()]
        return [str(p) for p in [*self.scan_files, *extra]]

    @property
    def num_frames(self) -> int:
        return len(self.scan_files)

    def _check_count(self, count: int, path: Path) -> None:
        if count != self.num_frames:
            raise InputError(f"{path}: {count} entries but {self.num_frames} scans in {self.folder}")

    @cached_property
    def timestamps(self) -> np.ndarray:
        path = self.times_path
        if path is None:
            return np.arange(self.num_frames, dtype=np.float64) * DEFAULT_PERIOD_S
        first = next((line for line in read_text(path).splitlines() if line.strip()), "")
        is_datetime = "-" in first.strip()[1:] and ":" in first
        stamps = read_kitti_timestamps(path) if is_datetime else read_scalar_lines(path, "timestamp")
        self._check_count(len(stamps), path)
        return check_timestamps(stamps, str(path))

    @cached_property
    def poses(self) -> np.ndarray:
        if not self.poses_path.is_file():
            return identity_poses(self.num_frames)
        poses = read_kitti_poses(self.poses_path)
        self._check_count(len(poses), self.poses_path)
        return poses

    def read_points(self, index: int) -> np.ndarray:
        self._check_index(index)
        return read_scan_file(self.scan_files[index])

    def scan_path(self, index: int) -> str:
        return str(self.scan_files[index])


def discover_folder(root: str | Path) -> list[FolderReader]:
    """root itself if it holds scans, else each immediate subfolder that does."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: scan folder does not exist")
    if scan_files_in(root):
        return [FolderReader(root)]
    return [FolderReader(p) for p in sorted(root.iterdir()) if p.is_dir() and scan_files_in(p)]
