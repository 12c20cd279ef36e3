"""Training windows streamed from the Parquet files of a dataset: memory flat in dataset size.

`SequenceFile` gives random access to one sequence artifact's range maps, masks and raw scans by
reading only the Parquet row groups that hold the asked rows (a few decoded row groups are kept,
least recently used first out, within a byte budget shared by all sequences of a process). It
answers the same questions as an in-memory `SequenceArrays` (`stages.spfnet.data`), so `WindowSet`
cuts and batches windows from either with identical values. The trainer loads the next batch on a
background thread while the current step runs (stages.core.training.prefetch; Parquet decoding
releases the GIL).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from schemas.tables import spec_of
from stages.core.datasets import FRAMES_FILE, POINTS_FILE, DatasetView
from stages.core.errors import InputError
from stages.core.sequences import frames_row_group, frames_table, points_row_group
from stages.core.store import Artifact


class GroupCache:
    """Decoded row groups, keyed by (file id, group), evicted least recently used beyond `budget_bytes`."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget = budget_bytes
        self.entries: OrderedDict[tuple[str, int], tuple[np.ndarray, ...]] = OrderedDict()
        self.size = 0

    def get(self, key: tuple[str, int], load: Callable[[], tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
        """The arrays of `key`, decoded by `load()` on a miss."""
        if key in self.entries:
            self.entries.move_to_end(key)
            return self.entries[key]
        value = load()
        self.entries[key] = value
        self.size += sum(a.nbytes for a in value)
        while self.size > self.budget and len(self.entries) > 1:
            _, old = self.entries.popitem(last=False)
            self.size -= sum(a.nbytes for a in old)
        return value


def _group_starts(counts: list[int]) -> np.ndarray:
    """(G + 1,) first file row of each row group and the total row count."""
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


class SequenceFile:
    """One ingested sequence read lazily: the light columns at once, range maps and scans on demand.

    frames (F,) int64 and timestamps (F,) s sorted by frame, like `SequenceArrays`; `range_rows`,
    `mask_rows` and `points` decode only the row groups they need.
    """

    def __init__(self, artifact: Artifact, cache: GroupCache) -> None:
        self.source = f"sequence artifact {artifact.version}"
        self.artifact, self.cache = artifact, cache
        light = frames_table(artifact, columns=["sequence", "frame", "timestamp", "num_points"])
        _, self.frames_meta = frames_row_group(artifact, 0, ["frame"])
        _, self.points_meta = points_row_group(artifact, 0, ["frame"])
        if light.num_rows == 0:
            raise InputError(f"{self.source}: {FRAMES_FILE} has no rows")
        self.name = light.column("sequence")[0].as_py()
        file_frames = light.column("frame").to_numpy().astype(np.int64)
        self.order = np.argsort(file_frames, kind="stable")  # sorted row -> file row
        self.frames = file_frames[self.order]
        if np.any(np.diff(self.frames) == 0):
            raise InputError(f"sequence {self.name}: frames table lists a frame twice")
        self.timestamps = light.column("timestamp").to_numpy()[self.order]
        meta, points_meta = self.frames_meta, self.points_meta
        self.frame_groups = _group_starts([meta.row_group(g).num_rows for g in range(meta.num_row_groups)])
        spec = spec_of(light.schema, f"{self.source} {FRAMES_FILE}")
        self.height, self.width = spec.height, spec.width
        counts = light.column("num_points").to_numpy().astype(np.int64)[self.order]
        self.point_offsets = np.concatenate([[0], np.cumsum(counts)])
        self.point_groups = _group_starts([points_meta.row_group(g).num_rows for g in range(points_meta.num_row_groups)])
        self._check_points()

    def _check_points(self) -> None:
        """InputError unless points.parquet holds exactly num_points rows per frame, sorted by frame."""
        if self.point_groups[-1] != self.point_offsets[-1]:
            raise InputError(f"{self.source}: {POINTS_FILE} has {self.point_groups[-1]} rows but the frames "
                             f"table counts {self.point_offsets[-1]} points")
        meta = self.points_meta
        column = meta.schema.to_arrow_schema().get_field_index("frame")
        for g in range(meta.num_row_groups):
            stats = meta.row_group(g).column(column).statistics
            first, last = self.point_groups[g], self.point_groups[g + 1] - 1
            if last < first or stats is None or not stats.has_min_max:
                continue
            expected = (self._frame_of_point(first), self._frame_of_point(last))
            if (stats.min, stats.max) != expected:
                raise InputError(f"{self.source}: {POINTS_FILE} row group {g} holds frames {stats.min}..{stats.max}"
                                 f", the frames table says {expected[0]}..{expected[1]} (not sorted by frame?)")

    def _frame_of_point(self, row: int) -> int:
        """Frame of the point at file row `row` (points sorted by frame)."""
        return int(self.frames[np.searchsorted(self.point_offsets, row, side="right") - 1])

    def _frame_group(self, group: int) -> tuple[np.ndarray, ...]:
        """(ranges (n, H, W) float32, masks (n, H, W) bool) of frames row group `group`, file order."""
        def load() -> tuple[np.ndarray, ...]:
            table, _ = frames_row_group(self.artifact, group, ["range", "mask"], self.frames_meta)
            shape = (table.num_rows, self.height, self.width)
            ranges = np.array(table.column("range").combine_chunks().flatten(), dtype=np.float32).reshape(shape)
            masks = np.array(table.column("mask").combine_chunks().flatten(), dtype=bool).reshape(shape)
            return ranges, masks
        return self.cache.get((f"{self.source}/frames", group), load)

    def _frame_rows(self, rows: list[int] | np.ndarray, which: int) -> np.ndarray:
        """Column `which` (0 range, 1 mask) of sorted rows `rows`, stacked (k, H, W)."""
        file_rows = self.order[np.asarray(rows, dtype=np.int64)]
        groups = np.searchsorted(self.frame_groups, file_rows, side="right") - 1
        return np.stack([self._frame_group(g)[which][r - self.frame_groups[g]]
                         for g, r in zip(groups.tolist(), file_rows.tolist(), strict=True)])

    def range_rows(self, rows: list[int] | np.ndarray) -> np.ndarray:
        """Range maps (k, H, W) float32 metres of sorted rows `rows`."""
        return self._frame_rows(rows, 0)

    def mask_rows(self, rows: list[int] | np.ndarray) -> np.ndarray:
        """Masks (k, H, W) bool of sorted rows `rows`."""
        return self._frame_rows(rows, 1)

    def _point_group(self, group: int) -> tuple[np.ndarray, ...]:
        def load() -> tuple[np.ndarray, ...]:
            table, _ = points_row_group(self.artifact, group, ["x", "y", "z"], self.points_meta)
            xyz = np.stack([table.column(c).to_numpy() for c in ("x", "y", "z")], axis=1).astype(np.float32)
            return (xyz,)
        return self.cache.get((f"{self.source}/points", group), load)

    def points(self, row: int) -> np.ndarray:
        """The raw scan of sorted row `row`, (K, 3) float32 metres."""
        start, stop = int(self.point_offsets[row]), int(self.point_offsets[row + 1])
        first = int(np.searchsorted(self.point_groups, start, side="right") - 1)
        last = int(np.searchsorted(self.point_groups, max(start, stop - 1), side="right") - 1)
        parts = [self._point_group(g)[0] for g in range(first, last + 1)]
        block = parts[0] if len(parts) == 1 else np.concatenate(parts)
        base = int(self.point_groups[first])
        return block[start - base : stop - base]


CACHE_BYTES = 64 * 2**20
"""Decoded row groups a training process keeps (all sequences together): its memory for data."""


def stream_sequences(dataset: DatasetView, cache_bytes: int = CACHE_BYTES) -> list[SequenceFile]:
    """Every sequence of a dataset opened for streaming, sharing one row-group cache of ``cache_bytes``."""
    cache = GroupCache(cache_bytes)
    return [SequenceFile(artifact, cache) for artifact in dataset.sequences]
