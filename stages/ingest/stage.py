"""The ingest stage: raw drives in, one ``frames``/``points``/``boxes`` artifact per sequence out,
plus one ``dataset`` artifact that lists them.

Each sequence is ingested by its own Dask task into its own artifact, keyed by the sha256 of its raw
bytes, so a dataset that grows by one drive ingests only that drive and a rerun is a cache hit. A
sequence whose files are bad (InputError) is quarantined: the dataset artifact records it with the
reason, nothing of it is published, and the other sequences' work is kept.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pyarrow as pa
from pydantic import Field

from schemas.meta import DatasetMeta, QuarantineRecord
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import boxes_table, frames_table, points_table
from stages.core.code_identity import code_identity
from stages.core.compute import dask_client, each_result
from stages.core.config import StageParams
from stages.core.datasets import (
    FRAMES_GROUP_ROWS,
    SequenceSink,
    load_dataset,
    publish_dataset,
    stream_sequence,
)
from stages.core.errors import InputError
from stages.core.store import Artifact, ArtifactStore, check_may_build, compute_version
from stages.geometry.rangemap import get_preset, project
from stages.ingest.discover import discover
from stages.ingest.records import DEFAULT_MAX_RANGE_M, SequenceReader, check_range

log = logging.getLogger(__name__)

Source = Literal["kitti-raw", "kitti-odometry", "nuscenes", "folder"]


class IngestParams(StageParams):
    """Parameters of one ingest run over a source folder."""

    source: Source
    """Raw format of the folder."""
    path: str
    """Root folder of the raw data (KITTI raw date folders, odometry root, nuScenes root, scan folder)."""
    preset: str = "paper-120x1024"
    """Range-map preset (stages.geometry.rangemap.PRESETS)."""
    strict: bool = False
    """Fail the stage on the first bad sequence instead of quarantining it."""
    max_range_m: float = Field(default=DEFAULT_MAX_RANGE_M, gt=0)
    """A scan with a point farther than this from the sensor (metres) is refused as implausible."""
    dask_address: str | None = Field(default=None, exclude=True)
    """Scheduler address; None starts a LocalCluster. Not part of the version."""
    processes: bool = Field(default=True, exclude=True)
    """LocalCluster with worker processes (False: threads in this process, for in-memory stores)."""


class SequenceParams(StageParams):
    """What one sequence artifact depends on besides its raw bytes (hashed as the extra key)."""

    source: Source
    sequence: str
    range_spec: RangeMapSpec
    max_range_m: float


class DatasetParams(StageParams):
    """What the dataset artifact depends on besides its sequence artifacts."""

    source: Source
    preset: str
    quarantined: list[tuple[str, str]]
    """(sequence, reason) for every sequence left out because its input is bad."""


@dataclass(frozen=True)
class SequenceOutcome:
    """Result of one sequence task: the artifact version, or the reason it was quarantined."""

    sequence: str
    version: str | None
    reason: str | None


def fingerprint(reader: SequenceReader) -> str:
    """sha256 over the names and bytes of every raw file that determines the sequence's tables.

    Hashed once per process for files of unchanged size and modification time (a flow resolves the same
    drives once per seed)."""
    paths = sorted(reader.source_files())
    return _files_digest(tuple((path, *_size_and_mtime(path)) for path in paths))


def _size_and_mtime(path: str) -> tuple[int, int]:
    """(bytes, modification time in ns) of a raw file."""
    stat = os.stat(path)
    return stat.st_size, stat.st_mtime_ns


@functools.lru_cache(maxsize=256)
def _files_digest(files: tuple[tuple[str, int, int], ...]) -> str:
    """sha256 over the names and bytes of ``files`` ((path, bytes, mtime ns), sorted by path)."""
    digest = hashlib.sha256()
    for path, _, _ in files:
        digest.update(path.rsplit("/", 1)[-1].encode())
        with open(path, "rb") as f:
            while chunk := f.read(8 << 20):
                digest.update(chunk)
    return digest.hexdigest()


def scan_to_range_map(xyz: np.ndarray, spec: RangeMapSpec) -> tuple[np.ndarray, np.ndarray]:
    """(K,3) points in scan order -> range map (H,W) metres and mask (H,W).

    Ring-mode specs recover each point's ring from the scan order inside `project` (one pass).
    """
    return project(xyz, spec)


def frames_chunk(
    reader: SequenceReader, spec: RangeMapSpec, frames: np.ndarray, timestamps: np.ndarray, poses: np.ndarray,
    max_range_m: float = DEFAULT_MAX_RANGE_M,
) -> tuple[pa.Table, pa.Table]:
    """Read, check and project the scans ``frames`` (F,) of a sequence: (frames table, points table).

    timestamps (F,) s and poses (F,4,4) are those of the same frames. A scan with a point beyond
    ``max_range_m`` metres is refused (InputError naming its file).
    """
    ranges = np.zeros((len(frames), spec.height, spec.width), np.float32)
    masks = np.zeros((len(frames), spec.height, spec.width), bool)
    num_points = np.zeros(len(frames), np.int32)
    scans = []
    for row, frame in enumerate(frames):
        scan = check_range(reader.read_points(int(frame)), max_range_m, reader.scan_path(int(frame)))
        ranges[row], masks[row] = scan_to_range_map(scan[:, :3], spec)
        num_points[row] = len(scan)
        scans.append(scan)
    return (
        frames_table(spec, reader.name, frames, timestamps, poses, ranges, masks, num_points),
        points_table(reader.name, np.repeat(frames.astype(np.int32), num_points), np.concatenate(scans)),
    )


def write_sequence(
    sink: SequenceSink, reader: SequenceReader, spec: RangeMapSpec, max_range_m: float = DEFAULT_MAX_RANGE_M
) -> pa.Table:
    """Append a sequence's frames and points to ``sink``, `FRAMES_GROUP_ROWS` scans at a time; its boxes table.

    Memory is that of one chunk, not of the drive: a 4,500-frame KITTI raw drive holds ~550M points.
    """
    timestamps, poses = reader.timestamps, reader.poses
    for start in range(0, reader.num_frames, FRAMES_GROUP_ROWS):
        frames = np.arange(start, min(start + FRAMES_GROUP_ROWS, reader.num_frames))
        sink.write(*frames_chunk(reader, spec, frames, timestamps[frames], poses[frames], max_range_m))
    boxes = reader.read_boxes()
    return boxes_table(reader.name, boxes.frame, boxes.track_id, boxes.category, boxes.boxes)


def sequence_params(reader: SequenceReader, source: Source, spec: RangeMapSpec, max_range_m: float) -> SequenceParams:
    """What a sequence artifact's version depends on, besides the raw bytes."""
    return SequenceParams(source=source, sequence=reader.name, range_spec=spec, max_range_m=max_range_m)


def ingest_sequence(
    store: ArtifactStore, reader: SequenceReader, source: Source, spec: RangeMapSpec,
    max_range_m: float = DEFAULT_MAX_RANGE_M, raw_key: str | None = None,
) -> Artifact:
    """Ingest one sequence into its own artifact (a cache hit when its raw bytes are unchanged).

    raw_key: the sequence's `fingerprint` when the caller has it already (else it is computed here).
    """
    params = sequence_params(reader, source, spec, max_range_m)
    return stream_sequence(
        store, code_identity(__name__), params, reader.name, lambda sink: write_sequence(sink, reader, spec, max_range_m),
        fingerprint(reader) if raw_key is None else raw_key,
    )


def _sequence_task(
    store: ArtifactStore, reader: SequenceReader, params: IngestParams, spec: RangeMapSpec, raw_key: str | None
):
    """Dask task body: ingest one sequence, turning bad input into a quarantine record unless strict."""
    try:
        artifact = ingest_sequence(store, reader, params.source, spec, params.max_range_m, raw_key)
        return SequenceOutcome(reader.name, artifact.version, None)
    except InputError as exc:
        if params.strict:
            raise
        return SequenceOutcome(reader.name, None, str(exc))


def raw_key_or_none(reader: SequenceReader) -> str | None:
    """The sequence's `fingerprint`, or None when its files cannot be read (its task then says why)."""
    try:
        return fingerprint(reader)
    except InputError:
        return None


def raw_keys(readers: list[SequenceReader]) -> dict[str, str | None]:
    """{sequence name: `raw_key_or_none`}, hashed on one thread per core (hashlib and reads release the GIL).

    The keys decide which sequences are cache hits before any Dask worker starts, so this is serial
    work of the ingest: 160 HDL-64 frames took 0.35 s on one thread.
    """
    with ThreadPoolExecutor(max_workers=max(1, min(len(readers), os.cpu_count() or 1))) as pool:
        return dict(zip([r.name for r in readers], pool.map(raw_key_or_none, readers), strict=True))


def cached_version(
    store: ArtifactStore, reader: SequenceReader, params: IngestParams, spec: RangeMapSpec, raw_key: str | None
) -> str | None:
    """The version of the sequence's artifact when it is already in the store, else None.

    raw_key: the sequence's fingerprint (`raw_key_or_none`: one read of the raw files, no Dask
    cluster); None (unreadable files) is never cached.
    """
    if raw_key is None:
        return None
    version = compute_version("ingest", code_identity(__name__), sequence_params(reader, params.source, spec, params.max_range_m),
                              [], raw_key)
    return version if store.exists("ingest", version) else None


def run_ingest(store: ArtifactStore, params: IngestParams) -> Artifact:
    """Ingest every sequence under ``params.path`` and publish the dataset artifact.

    Sequences already in the store are resolved here; a Dask cluster starts only for the others.
    """
    spec = get_preset(params.preset)
    readers = discover(params.source, params.path)
    if not readers:
        raise InputError(f"{params.path}: no {params.source} sequences found")
    keys = raw_keys(readers)  # hashed once: the tasks reuse them
    outcomes = [SequenceOutcome(r.name, v, None) for r in readers
                if (v := cached_version(store, r, params, spec, keys[r.name]))]
    pending = [r for r in readers if r.name not in {o.sequence for o in outcomes}]
    if pending:
        check_may_build(f"ingest of {len(pending)} sequences")

        def task(reader: SequenceReader) -> SequenceOutcome:
            """One Dask task: one sequence, with its raw key hashed above."""
            return _sequence_task(store, reader, params, spec, keys[reader.name])

        with dask_client(params.dask_address, min(len(pending), 2), params.processes) as client:
            outcomes += [outcome for _, outcome in each_result(client, task, pending, "ingest", unit="seq")]
    outcomes.sort(key=lambda o: o.sequence)
    for outcome in outcomes:
        if outcome.reason:
            log.warning("quarantined sequence %s: %s", outcome.sequence, outcome.reason)
    return publish_source_dataset(store, params, outcomes)


def publish_source_dataset(store: ArtifactStore, params: IngestParams, outcomes: list[SequenceOutcome]) -> Artifact:
    """Publish the dataset artifact listing the ingested sequences and the quarantined ones."""
    good = [o for o in outcomes if o.version]
    if not good:
        reasons = "; ".join(f"{o.sequence}: {o.reason}" for o in outcomes)
        raise InputError(f"{params.path}: every sequence is bad, nothing to publish ({reasons})")
    quarantined = [(o.sequence, o.reason or "") for o in outcomes if not o.version]
    dataset_params = DatasetParams(source=params.source, preset=params.preset, quarantined=quarantined)
    return publish_dataset(
        store,
        code_identity(__name__),
        dataset_params,
        [store.get(o.version) for o in good if o.version],
        [QuarantineRecord(sequence=s, reason=r) for s, r in quarantined],
    )


class SubsetParams(StageParams):
    """A dataset made of some sequences of another dataset (train/test splits, scaling studies)."""

    label: str
    """What the subset is for, e.g. ``train``, ``test`` or ``train-4-drives``."""
    sequences: list[str]
    """Names of the sequences kept, in order."""


def run_subset(store: ArtifactStore, dataset_version: str, sequences: list[str], label: str) -> Artifact:
    """Publish a dataset artifact holding only ``sequences`` (names) of ``dataset_version``.

    Its version depends on the sequence artifacts only, so the same drives cut from a grown dataset
    give the same subset artifact.
    """
    parent = load_dataset(store, dataset_version)
    by_name = parent.by_name()
    missing = [name for name in sequences if name not in by_name]
    if missing:
        raise InputError(f"dataset {parent.version} has no sequences {missing}; it has {sorted(by_name)}")
    if not sequences:
        raise InputError(f"subset {label!r} of dataset {parent.version} would hold no sequence")
    # the subset depends on its sequences only, not on the dataset it was cut from: the test set of a
    # growing dataset keeps its version, so results on it stay comparable and cached
    params = SubsetParams(label=label, sequences=list(sequences))
    return publish_dataset(store, code_identity(__name__), params, [by_name[name] for name in sequences])


def split_names(names: list[str], test_sequences: int) -> tuple[list[str], list[str]]:
    """(train, test) names: the first ``test_sequences`` names in sorted order are the test set.

    Taking the test set from the front keeps it fixed while new drives (later names) arrive, so
    retraining and data-scaling runs are always scored on the same held-out drives.
    """
    ordered = sorted(names)
    if not 0 < test_sequences < len(ordered):
        raise InputError(f"cannot hold out {test_sequences} of {len(ordered)} sequences for testing")
    return ordered[test_sequences:], ordered[:test_sequences]


def run_split(
    store: ArtifactStore, dataset_version: str, test_sequences: int, train_sizes: tuple[int, ...] = ()
) -> tuple[list[Artifact], Artifact]:
    """(train subsets, test subset) of a dataset, cut by :func:`split_names`.

    Without ``train_sizes`` there is one training subset, every drive not held out (label ``train``);
    with them, one per size n: the first n training drives by name (label ``train-<n>-drives``), so a
    larger study reuses the smaller subsets. InputError when a size exceeds the training drives.
    """
    names = store.read_meta(dataset_version, DatasetMeta).sequence_names
    train_names, test_names = split_names(names, test_sequences)
    if train_sizes and max(train_sizes) > len(train_names):
        raise InputError(f"the study needs {max(train_sizes)} training drives; the dataset has {len(train_names)}")
    if train_sizes:
        trains = [run_subset(store, dataset_version, train_names[:n], f"train-{n}-drives") for n in train_sizes]
    else:
        trains = [run_subset(store, dataset_version, train_names, "train")]
    return trains, run_subset(store, dataset_version, test_names, "test")
