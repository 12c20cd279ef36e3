"""Training data of SPFNet: sequences from `frames`/`points` artifacts, cut into M + N frame windows.

A dataset artifact (stage ``dataset``, read with `stages.core.datasets.load_dataset`) lists sequence
artifacts; each has a ``frames.parquet`` (range maps, masks, timestamps) and a ``points.parquet`` (the raw scans, the
ground truth of the Chamfer loss). Windows never cross a sequence boundary or a timestamp gap
(`stages.core.windows`), and the train/validation split is by sequence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
import pyarrow as pa

from schemas.tables import frames_arrays
from stages.core.datasets import FRAMES_FILE, POINTS_FILE, DatasetView
from stages.core.errors import InputError
from stages.core.sequences import frames_table, points_table
from stages.core.store import Artifact
from stages.core.windows import Window, find_windows
from stages.spfnet.config import ModelConfig, WindowConfig

if TYPE_CHECKING:
    from stages.spfnet.ego import EgoBases


@dataclass(frozen=True)
class SequenceArrays:
    """One sequence in memory, rows sorted by frame.

    frames (F,) int, timestamps (F,) s, ranges (F, H, W) float32 metres (0 = empty), masks (F, H, W)
    bool, point_xyz (P, 3) float32 metres (sensor frame), point_offsets (F + 1,): the points of row i
    are point_xyz[point_offsets[i]:point_offsets[i + 1]].
    """

    name: str
    frames: np.ndarray
    timestamps: np.ndarray
    ranges: np.ndarray
    masks: np.ndarray
    point_xyz: np.ndarray
    point_offsets: np.ndarray

    def points(self, row: int) -> np.ndarray:
        """The raw scan of row `row`, (K, 3) float32 metres."""
        return self.point_xyz[self.point_offsets[row] : self.point_offsets[row + 1]]

    def range_rows(self, rows: list[int]) -> np.ndarray:
        """Range maps (k, H, W) float32 metres of rows `rows`."""
        return self.ranges[rows]

    def mask_rows(self, rows: list[int]) -> np.ndarray:
        """Masks (k, H, W) bool of rows `rows`."""
        return self.masks[rows]


class FrameSource(Protocol):
    """A sequence that `WindowSet` can cut and batch: `SequenceArrays` (in memory) or
    `stages.spfnet.streaming.SequenceFile` (read from Parquet on demand)."""

    name: str
    frames: np.ndarray
    timestamps: np.ndarray

    def points(self, row: int) -> np.ndarray: ...

    def range_rows(self, rows: list[int]) -> np.ndarray: ...

    def mask_rows(self, rows: list[int]) -> np.ndarray: ...


def _point_offsets(source: str, frames: np.ndarray, point_frames: np.ndarray) -> np.ndarray:
    """(F + 1,) offsets of each frame's points in a points table sorted by frame."""
    if len(point_frames) > 1 and np.any(np.diff(point_frames) < 0):
        raise InputError(f"{source}: points table is not sorted by frame")
    starts = np.searchsorted(point_frames, frames, side="left")
    ends = np.searchsorted(point_frames, frames, side="right")
    if np.any(starts[1:] != ends[:-1]) or starts[0] != 0 or ends[-1] != len(point_frames):
        raise InputError(f"{source}: points table has frames that the frames table does not list")
    return np.concatenate([starts[:1], ends]).astype(np.int64)


def sequence_arrays(name: str, frames_table: pa.Table, points_table: pa.Table) -> SequenceArrays:
    """Decode one sequence's frames and points tables (see `SequenceArrays`)."""
    arrays = frames_arrays(frames_table)
    order = np.argsort(arrays["frame"], kind="stable")
    frames = arrays["frame"][order].astype(np.int64)
    if len(frames) and np.any(np.diff(frames) == 0):
        raise InputError(f"sequence {name}: frames table lists a frame twice")
    point_frames = points_table.column("frame").to_numpy().astype(np.int64)
    xyz = np.stack([points_table.column(c).to_numpy() for c in ("x", "y", "z")], axis=1).astype(np.float32)
    return SequenceArrays(
        name=name,
        frames=frames,
        timestamps=arrays["timestamp"][order],
        ranges=np.ascontiguousarray(arrays["range"][order], dtype=np.float32),
        masks=np.ascontiguousarray(arrays["mask"][order]),
        point_xyz=xyz,
        point_offsets=_point_offsets(f"sequence {name} {POINTS_FILE}", frames, point_frames),
    )


def read_sequence(artifact: Artifact) -> SequenceArrays:
    """Range maps, masks and raw scans of one ingested sequence artifact."""
    frames = frames_table(artifact)
    points = points_table(artifact, columns=["frame", "x", "y", "z"])
    if frames.num_rows == 0:
        raise InputError(f"sequence artifact {artifact.version}: {FRAMES_FILE} has no rows")
    name = frames.column("sequence")[0].as_py()
    return sequence_arrays(name, frames, points)


def read_sequence_arrays(dataset: DatasetView) -> list[SequenceArrays]:
    """Every sequence of a dataset in memory (the dataset's spec gives their H x W)."""
    return [read_sequence(sequence) for sequence in dataset.sequences]




@dataclass(frozen=True)
class Batch:
    """A batch of B windows as numpy arrays.

    past_range (B, M, H, W) m; future_range (B, N, H, W) m; future_mask (B, N, H, W) bool;
    future_points: B * N raw scans (T, 3), window-major; last_points: B raw scans (the last past frame);
    past_points (B, M, K, 3) m and past_valid (B, M, K) bool: the past scans padded (point model only);
    base_range (B, N, H, W) m and base_mask (B, N, H, W) bool: the last past scan warped to each future
    frame by the ICP ego motion of the past scans (`stages.spfnet.ego`; ego-residual model only).
    """

    past_range: np.ndarray
    future_range: np.ndarray
    future_mask: np.ndarray
    future_points: list[np.ndarray]
    last_points: list[np.ndarray]
    past_points: np.ndarray | None
    past_valid: np.ndarray | None
    base_range: np.ndarray | None = None
    base_mask: np.ndarray | None = None


def subsample_evenly(points: np.ndarray, limit: int) -> np.ndarray:
    """At most `limit` points of (K, 3), evenly spaced in scan order (deterministic)."""
    if len(points) <= limit:
        return points
    return points[np.linspace(0, len(points) - 1, limit).round().astype(np.int64)]


def _pad_clouds(clouds: list[np.ndarray], limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Subsample each cloud to <= limit points and pad: (C, K, 3) float32 and valid (C, K) bool."""
    clouds = [subsample_evenly(c, limit) for c in clouds]
    width = max(1, max(len(c) for c in clouds))
    padded = np.zeros((len(clouds), width, 3), np.float32)
    valid = np.zeros((len(clouds), width), bool)
    for i, cloud in enumerate(clouds):
        padded[i, : len(cloud)] = cloud
        valid[i, : len(cloud)] = True
    return padded, valid


class WindowSet:
    """All windows of some sequences, and batches of them.

    ego: the cached ICP motions of these sequences (`stages.spfnet.ego.EgoBases`), needed to batch
    for the ego-residual model.
    """

    def __init__(
        self, sequences: Sequence[FrameSource], window: WindowConfig, stride: int, ego: EgoBases | None = None
    ) -> None:
        self.sequences = {s.name: s for s in sequences}
        self.ego = ego
        self.windows: list[Window] = [
            w
            for s in sequences
            for w in find_windows(
                s.name, s.frames, s.timestamps, window.past, window.future, stride, window.max_gap_factor
            )
        ]

    def __len__(self) -> int:
        return len(self.windows)

    def batch(self, indices: Sequence[int], cfg: ModelConfig) -> Batch:
        """The windows `indices` as a `Batch` (past point clouds only for the point model, base maps only
        for the ego-residual model)."""
        windows = [self.windows[i] for i in indices]
        seqs = [self.sequences[w.sequence] for w in windows]
        past = [list(w.past_rows) for w in windows]
        future = [list(w.future_rows) for w in windows]
        past_points = past_valid = None
        if cfg.kind == "point":
            clouds = [s.points(r) for s, rows in zip(seqs, past, strict=True) for r in rows]
            padded, valid = _pad_clouds(clouds, cfg.max_input_points)
            past_points = padded.reshape(len(windows), len(past[0]), -1, 3)
            past_valid = valid.reshape(len(windows), len(past[0]), -1)
        base_range = base_mask = None
        if cfg.output == "ego-residual":
            if self.ego is None:
                raise ValueError("the ego-residual model needs a WindowSet with ego motions (EgoBases)")
            bases = [self.ego.window_base(s, w) for s, w in zip(seqs, windows, strict=True)]
            base_range, base_mask = np.stack([b[0] for b in bases]), np.stack([b[1] for b in bases])
        return Batch(
            past_range=np.stack([s.range_rows(rows) for s, rows in zip(seqs, past, strict=True)]),
            future_range=np.stack([s.range_rows(rows) for s, rows in zip(seqs, future, strict=True)]),
            future_mask=np.stack([s.mask_rows(rows) for s, rows in zip(seqs, future, strict=True)]),
            future_points=[s.points(r) for s, rows in zip(seqs, future, strict=True) for r in rows],
            last_points=[s.points(w.origin_row) for s, w in zip(seqs, windows, strict=True)],
            past_points=past_points,
            past_valid=past_valid,
            base_range=base_range,
            base_mask=base_mask,
        )
