"""The reader of a sequence artifact: its three tables (frames, points, boxes; stages.core.datasets
writes them), and its sequences as arrays: frame indices, timestamps, poses and boxes.

Outside the writer, this is the one module that names the tables' files: a stage asks for a table, a
column subset and row filters (pyarrow's DNF filters). ``read_sequences`` reads only the light columns of
each sequence artifact, for the stages that work on boxes and poses (track, trajectories).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from stages.core.datasets import BOXES_FILE, FRAMES_FILE, POINTS_FILE, DatasetView
from stages.core.errors import InputError
from stages.core.store import Artifact

if TYPE_CHECKING:
    import pyarrow.parquet as pq

BOX_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw")


@dataclass(frozen=True)
class BoxSet:
    """Boxes of one sequence (B rows): frames (B,) int64, track_ids (B,) int64, categories (B,) str,
    boxes (B, 7) x y z l w h yaw in the sensor frame of their frame, scores (B,)."""

    frames: np.ndarray
    track_ids: np.ndarray
    categories: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray

    def select(self, mask: np.ndarray) -> BoxSet:
        """Rows where mask (B,) is True."""
        return BoxSet(
            self.frames[mask],
            self.track_ids[mask],
            self.categories[mask],
            self.boxes[mask],
            self.scores[mask],
        )

    def in_frames(self, frames: np.ndarray) -> BoxSet:
        """Rows whose frame is one of `frames`."""
        return self.select(np.isin(self.frames, frames))


@dataclass(frozen=True)
class SequenceData:
    """One sequence: frames (F,) sorted, timestamps (F,) s, poses (F, 4, 4) sensor -> world, GT boxes."""

    name: str
    frames: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray
    boxes: BoxSet


def boxes_from_table(table: pa.Table) -> dict[str, BoxSet]:
    """Split a `boxes` table by sequence -> {sequence: BoxSet}."""
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    seqs = cols["sequence"].astype(str) if table.num_rows else np.zeros(0, dtype=str)
    out = {}
    for seq in np.unique(seqs):
        sel = seqs == seq
        out[str(seq)] = BoxSet(
            frames=cols["frame"][sel].astype(np.int64),
            track_ids=cols["track_id"][sel].astype(np.int64),
            categories=cols["category"][sel].astype(str),
            boxes=np.stack([cols[c][sel].astype(np.float64) for c in BOX_COLUMNS], axis=1),
            scores=cols["score"][sel].astype(np.float64),
        )
    return out


def empty_boxes() -> BoxSet:
    """A BoxSet with no rows."""
    return BoxSet(
        np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, dtype=str), np.zeros((0, 7)), np.zeros(0)
    )


def frames_table(sequence: Artifact, columns: list[str] | None = None, filters: Any = None) -> pa.Table:
    """Rows of a sequence's frames table (schemas.tables: sequence, frame, timestamp, pose, num_points, ...)
    in stored order, ``columns`` of them (None: all), ``filters`` as pyarrow takes them."""
    return sequence.read_table(FRAMES_FILE, columns=columns, filters=filters)


def points_table(sequence: Artifact, columns: list[str] | None = None, filters: Any = None) -> pa.Table:
    """Rows of a sequence's points table (frame, x y z metres in the frame's sensor frame, intensity, ...)."""
    return sequence.read_table(POINTS_FILE, columns=columns, filters=filters)


def boxes_table(sequence: Artifact, columns: list[str] | None = None) -> pa.Table:
    """Rows of a sequence's boxes table (sequence, frame, track_id, category, x y z l w h yaw)."""
    return sequence.read_table(BOXES_FILE, columns=columns)


def frames_row_group(
    sequence: Artifact, group: int, columns: list[str], metadata: pq.FileMetaData | None = None
) -> tuple[pa.Table, pq.FileMetaData]:
    """Row group ``group`` of a sequence's frames table (``columns`` of it) and the file's Parquet metadata
    (pass it back as ``metadata`` to skip re-reading the footer)."""
    return sequence.read_row_group(FRAMES_FILE, group, columns, metadata)


def points_row_group(
    sequence: Artifact, group: int, columns: list[str], metadata: pq.FileMetaData | None = None
) -> tuple[pa.Table, pq.FileMetaData]:
    """Row group ``group`` of a sequence's points table and the file's Parquet metadata (see `frames_row_group`)."""
    return sequence.read_row_group(POINTS_FILE, group, columns, metadata)


def frame_numbers(sequence: Artifact) -> np.ndarray:
    """The frame indices (F,) of a sequence, ascending."""
    return np.sort(frames_table(sequence, columns=["frame"]).column("frame").to_numpy())


def sequence_name(sequence: Artifact) -> str:
    """The name of a sequence artifact (its frames' `sequence` column)."""
    names = frames_table(sequence, columns=["sequence"]).column("sequence")
    if len(names) == 0:
        raise InputError(f"sequence artifact {sequence.version} has no frames")
    return str(names[0].as_py())


def sequence_boxes(sequence: Artifact, name: str) -> BoxSet:
    """The true boxes of sequence ``name`` in a sequence artifact (none: an empty set)."""
    return boxes_from_table(boxes_table(sequence)).get(name, empty_boxes())


def read_frames_slice(sequence: Artifact, first: int, last: int) -> pa.Table:
    """Rows ``first..last`` (inclusive) of a sequence's frames table, sorted by frame."""
    order = frame_numbers(sequence)
    lo, hi = int(order[first]), int(order[last])
    table = frames_table(sequence, filters=[("frame", ">=", lo), ("frame", "<=", hi)])
    return table.sort_by("frame")


def read_points_by_frame(sequence: Artifact, frames: list[int]) -> dict[int, np.ndarray]:
    """Raw scans of the given frames: {frame: (K,3) float32 x y z metres in its sensor frame}."""
    wanted = sorted({int(f) for f in frames})
    table = points_table(sequence, columns=["frame", "x", "y", "z"], filters=[("frame", "in", wanted)])
    frame = table.column("frame").to_numpy()
    xyz = np.stack([table.column(c).to_numpy() for c in ("x", "y", "z")], axis=1).astype(np.float32)
    order = np.argsort(frame, kind="stable")
    frame, xyz = frame[order], xyz[order]
    bounds = np.searchsorted(frame, wanted + [wanted[-1] + 1]) if wanted else []
    return {f: xyz[bounds[i] : bounds[i + 1]] for i, f in enumerate(wanted)}


def read_sequences(dataset: DatasetView) -> list[SequenceData]:
    """Frames (sequence, frame, timestamp, pose) and GT boxes of every sequence of a dataset (see load_dataset)."""
    out = []
    for art in dataset.sequences:
        frames = frames_table(art, columns=["sequence", "frame", "timestamp", "pose"])
        order = np.argsort(frames.column("frame").to_numpy())
        names = frames.column("sequence").to_numpy(zero_copy_only=False)
        if names.size == 0:
            continue
        name = str(names[0])
        poses = np.asarray(frames.column("pose").combine_chunks().flatten()).reshape(-1, 4, 4)
        boxes = sequence_boxes(art, name)
        out.append(
            SequenceData(
                name=name,
                frames=frames.column("frame").to_numpy()[order].astype(np.int64),
                timestamps=frames.column("timestamp").to_numpy()[order].astype(np.float64),
                poses=poses[order],
                boxes=boxes,
            )
        )
    return out
