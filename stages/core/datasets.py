"""Dataset artifacts: the one reader (`load_dataset`) and the writers (`stream_sequence`, with its
whole-table form `publish_sequence`, and `publish_dataset`).

A sequence artifact (stage ``ingest``) holds one sequence's ``frames``, ``points`` and ``boxes``
tables (schemas.tables) and a `schemas.meta.SequenceMeta`. A dataset artifact (stage ``dataset``)
lists sequence artifacts that share one range-map spec; its metadata is a `DatasetMeta`. Ingest
publishes both (whole sources and subsets of them), and so do test fixtures, all through these
functions, so every dataset says the same things the same way.
Stages read what they need from the `DatasetView` (light columns for track and trajectories,
range maps and points for training, shards of windows for forecasting).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from pydantic import BaseModel

import schemas.tables  # noqa: F401  (registers the frames/points/boxes schemas for reading)
from schemas.meta import DatasetMeta, QuarantineRecord, SequenceMeta
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import repeated_strings, spec_of
from stages.core.code_identity import CodeIdentity
from stages.core.errors import InputError
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter, TableSink, TypedArtifact

STAGE = "dataset"
SEQUENCE_STAGE = "ingest"
FRAMES_FILE = "frames.parquet"
POINTS_FILE = "points.parquet"
BOXES_FILE = "boxes.parquet"
ROW_GROUP_ROWS = 1 << 20
"""Rows per Parquet row group of the boxes table (readers filter by frame within a group)."""
FRAMES_GROUP_ROWS = 16
"""Range maps per row group of the frames table: training streams a window without decoding a whole
sequence (`stages.spfnet.streaming`). The layout is not part of the version: the rows are."""
POINTS_GROUP_ROWS = 1 << 17
"""Points per row group of the points table: about one HDL-64E scan."""


@dataclass(frozen=True)
class DatasetView(TypedArtifact[DatasetMeta]):
    """A dataset artifact, its typed metadata and its sequence artifacts (in dataset order)."""

    sequences: list[Artifact]

    @property
    def spec(self) -> RangeMapSpec:
        """The range-map spec every sequence of the dataset uses."""
        return self.meta.range_spec

    def by_name(self) -> dict[str, Artifact]:
        """{sequence name: sequence artifact}."""
        return dict(zip(self.meta.sequence_names, self.sequences, strict=True))


def load_dataset(store: ArtifactStore, ref: str) -> DatasetView:
    """Resolve a ``dataset`` artifact (version, prefix or alias) and its sequence artifacts.

    ArtifactError when ``ref`` is another stage's artifact or its metadata is not a DatasetMeta.
    """
    artifact = store.get(ref)
    meta = artifact.read_meta(DatasetMeta)
    return DatasetView(artifact, meta, [store.get(v) for v in meta.sequences])


@dataclass(frozen=True)
class SequenceTables:
    """The three tables of one sequence artifact (built with the schemas.tables builders)."""

    frames: pa.Table
    points: pa.Table
    boxes: pa.Table


def foreign_sequences(table: pa.Table, name: str) -> list[str]:
    """The sorted names other than ``name`` in ``table``'s ``sequence`` column (usually none).

    One comparison per row against an Arrow scalar: hashing every row for `unique` took 3x as long
    (111 ms against 30 ms for a 5M-point sequence), and a Python ``str`` operand would import pandas.
    """
    column = table.column("sequence")
    if pc.all(pc.equal(column, repeated_strings(name, 1)[0])).as_py() is not False:
        return []
    return sorted(set(column.unique().to_pylist()) - {name})


class SequenceSink:
    """Where one sequence's frames and points go, chunk by chunk in frame order (`stream_sequence`).

    The files open with the first chunk (the frames schema carries its range-map spec), so memory
    is that of one chunk however long the sequence is.
    """

    def __init__(
        self, name: str, writer: ArtifactWriter, files: contextlib.ExitStack, group_rows: tuple[int, int]
    ) -> None:
        self.name = name
        self._writer = writer
        self._files = files
        self._group_rows = group_rows
        self._sinks: tuple[TableSink, TableSink] | None = None

    def write(self, frames: pa.Table, points: pa.Table) -> None:
        """Append frames rows and the points of those frames; InputError when a row names another sequence."""
        for file_name, table in ((FRAMES_FILE, frames), (POINTS_FILE, points)):
            others = foreign_sequences(table, self.name)
            if others:
                raise InputError(f"sequence {self.name}: its {file_name} holds rows of {others}")
        if self._sinks is None:
            self._sinks = (
                self._files.enter_context(self._writer.table_writer(FRAMES_FILE, frames.schema, self._group_rows[0])),
                self._files.enter_context(self._writer.table_writer(POINTS_FILE, points.schema, self._group_rows[1])),
            )
        self._sinks[0].write(frames)
        self._sinks[1].write(points)

    def rows(self) -> tuple[int, int]:
        """(frames, points) written so far; InputError when nothing was."""
        if self._sinks is None:
            raise InputError(f"sequence {self.name} has no frames")
        return self._sinks[0].rows, self._sinks[1].rows


def stream_sequence(
    store: ArtifactStore,
    code: CodeIdentity | str,
    params: BaseModel,
    name: str,
    write_sequence: Callable[[SequenceSink], pa.Table],
    extra_key: str | None = None,
    group_rows: tuple[int, int] = (FRAMES_GROUP_ROWS, POINTS_GROUP_ROWS),
) -> Artifact:
    """Publish the sequence artifact of sequence ``name`` from tables written in chunks.

    ``write_sequence(sink)`` runs only on a cache miss: it appends the frames and points tables to
    ``sink`` chunk by chunk (`SequenceSink.write`) and returns the boxes table. ``code`` (the calling
    stage's code identity), ``params`` and ``extra_key`` (e.g. a hash of the raw files) determine the
    version. ``group_rows``: rows per Parquet row group of the frames and points tables (tests of the
    streaming reader use small groups). InputError when a table holds rows of another sequence; nothing
    is published then.
    """

    def build(writer: ArtifactWriter) -> None:
        with contextlib.ExitStack() as files:
            sink = SequenceSink(name, writer, files, group_rows)
            boxes = write_sequence(sink)
            num_frames, num_points = sink.rows()
        others = foreign_sequences(boxes, name)
        if others:
            raise InputError(f"sequence {name}: its {BOXES_FILE} holds rows of {others}")
        writer.write_table(BOXES_FILE, boxes, row_group_size=ROW_GROUP_ROWS)
        writer.write_meta(
            SequenceMeta(sequence=name, num_frames=num_frames, num_points=num_points, num_boxes=boxes.num_rows)
        )

    return store.run_stage(SEQUENCE_STAGE, code, params, [], build, extra_key=extra_key)


def publish_sequence(
    store: ArtifactStore,
    code: CodeIdentity | str,
    params: BaseModel,
    name: str,
    make_tables: Callable[[], SequenceTables],
    extra_key: str | None = None,
    group_rows: tuple[int, int] = (FRAMES_GROUP_ROWS, POINTS_GROUP_ROWS),
) -> Artifact:
    """Publish the sequence artifact of sequence ``name`` from whole tables (`stream_sequence` in one chunk).

    ``make_tables`` runs only on a cache miss; the other arguments are those of `stream_sequence`.
    """

    def write_sequence(sink: SequenceSink) -> pa.Table:
        tables = make_tables()
        sink.write(tables.frames, tables.points)
        return tables.boxes

    return stream_sequence(store, code, params, name, write_sequence, extra_key, group_rows)


def _sequence_spec(sequence: Artifact) -> RangeMapSpec:
    """The range-map spec in a sequence artifact's frames table schema."""
    path = sequence.file_path(FRAMES_FILE)
    return spec_of(pq.read_schema(path, filesystem=sequence.fs), path)


def publish_dataset(
    store: ArtifactStore,
    code: CodeIdentity | str,
    params: BaseModel,
    sequences: list[Artifact],
    quarantined: list[QuarantineRecord] | None = None,
) -> Artifact:
    """Publish the dataset artifact of ``sequences`` (ingest artifacts, in dataset order).

    ``code`` (the calling stage's code identity) and ``params`` (with the sequence versions as inputs)
    determine the version. ``quarantined``: the
    source's sequences left out for bad input; None for a subset of another dataset (whose parent
    records them). Writes ``dataset.json`` ({"sequences": {name: version}, "quarantined":
    {name: reason}}, the latter only when given) and the DatasetMeta. InputError when the
    sequences disagree on the range-map spec or repeat a name.
    """
    if not sequences:
        raise InputError("a dataset needs at least one sequence")
    names = [s.read_meta(SequenceMeta).sequence for s in sequences]
    specs = {s.version: _sequence_spec(s) for s in sequences}
    first = sequences[0]
    for sequence in sequences[1:]:
        if specs[sequence.version] != specs[first.version]:
            raise InputError(
                f"sequence {sequence.version} uses range-map spec {specs[sequence.version].name!r}, "
                f"sequence {first.version} uses {specs[first.version].name!r}: a dataset has one spec"
            )
    meta = DatasetMeta(
        sequences=[s.version for s in sequences],
        sequence_names=names,
        range_spec=specs[first.version],
        quarantined=quarantined or [],
    )

    def build(writer: ArtifactWriter) -> None:
        listing: dict[str, object] = {"sequences": meta.by_name()}
        if quarantined is not None:
            listing["quarantined"] = {q.sequence: q.reason for q in quarantined}
        writer.write_json("dataset.json", listing)
        writer.write_meta(meta)

    return store.run_stage(STAGE, code, params, meta.sequences, build)
