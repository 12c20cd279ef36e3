"""The detections stage: a detector over every scan of a dataset or forecasts artifact, on Dask.

    dataset artifact (real scans)      --shards of frames of one sequence--\
                                                                            > Detector.detect_many
    forecasts artifact (forecast scans) --one task per forecasts shard-----/
        --> detections artifact: detections.parquet (schemas/detections.py), one row per box

The detector is the learned pillar detector of a `train-detector` / `finetune-detector` artifact
(an input of the stage, so its version is in the lineage), or a detector named in `DETECTORS`
(``clustering``: the label-free stages.detect.clustering.ClusteringDetector; its config is hashed
into the version). On real scans ``origin_frame == frame`` and ``step == 0``; on forecast scan k of
origin t0 ``origin_frame = t0``, ``step = k`` and ``frame = t0 + k``, the box in that forecast's
(future) sensor frame.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Literal

import numpy as np
import pyarrow as pa
from pydantic import BaseModel, Field

from schemas.detections import DETECTIONS_FILE, DETECTIONS_SCHEMA, detections_table
from schemas.meta import DetectionsMeta, DetectorModelMeta
from stages.core.code_identity import code_identity
from stages.core.compute import DaskParams, each_result, torch_device
from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.forecasts import forecasts_view, load_forecasts
from stages.core.sequences import frame_numbers, read_points_by_frame, sequence_name
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.detect.base import Detector, ScanDetections
from stages.detect.model import DETECTOR_STAGES, load_detector
from stages.geometry.rangemap import unproject

if TYPE_CHECKING:
    from dask.distributed import Client

STAGE = "detections"


@dataclass(frozen=True)
class NamedDetector:
    """A detector that needs no model artifact: its module, detector class and pydantic config class.

    Imported on first use (the clustering detector pulls in open3d, which a learned run never needs).
    """

    module: str
    detector: str
    config: str

    def config_type(self) -> type[BaseModel]:
        return getattr(importlib.import_module(self.module), self.config)

    def build(self, config_json: str) -> Detector:
        """The detector with the config given as JSON."""
        detector_type = getattr(importlib.import_module(self.module), self.detector)
        return detector_type(self.config_type().model_validate_json(config_json))


DETECTORS: dict[str, NamedDetector] = {
    "clustering": NamedDetector("stages.detect.clustering", "ClusteringDetector", "ClusteringConfig"),
}
"""Detectors chosen by name instead of a model artifact version."""


class DetectParams(DaskParams):
    """Parameters of one detections run."""

    frames_per_shard: int = Field(64, ge=1)
    """Real scans: frames of one sequence per Dask task."""
    batch_size: int = Field(8, ge=1)
    """Scans per forward pass of a learned detector."""
    steps: tuple[int, ...] | None = None
    """Forecast scans: only these forecast steps k (None: all)."""
    device: Literal["auto", "cpu", "cuda"] = Field(default="auto", exclude=True)
    """Torch device of a learned detector; ``auto`` = cuda when available. Not part of the version."""
    workers: int = Field(default=1, ge=1, exclude=True)
    """LocalCluster workers. Not part of the version."""


@dataclass(frozen=True)
class DetectorRef:
    """Which detector runs: a model artifact version, or a name in DETECTORS with its config JSON."""

    name: str
    model_version: str | None
    config_json: str | None


@dataclass(frozen=True)
class ScanShard:
    """Work of one Dask task: frames of one sequence artifact (real), or one forecasts shard file."""

    index: int
    artifact_version: str
    frames: tuple[int, ...] = ()
    file: str | None = None


def resolve_detector(store: ArtifactStore, detector: str, config: BaseModel | None = None) -> DetectorRef:
    """A DetectorRef for ``detector`` (a name in DETECTORS, or a detector artifact version or alias);
    InputError naming it otherwise."""
    if detector in DETECTORS:
        chosen = config if config is not None else DETECTORS[detector].config_type()()
        return DetectorRef(detector, None, chosen.model_dump_json())
    if config is not None:
        raise InputError(f"a config is only taken by the detectors {sorted(DETECTORS)}, not by a model")
    artifact = store.get(detector)
    if artifact.stage not in DETECTOR_STAGES:
        raise InputError(f"{detector!r} is a {artifact.stage!r} artifact, not a trained detector "
                         f"({' / '.join(DETECTOR_STAGES)}) or one of {sorted(DETECTORS)}")
    return DetectorRef("learned", artifact.version, None)


def build_detector(store: ArtifactStore, ref: DetectorRef, device: str = "cpu") -> Detector:
    """The detector a DetectorRef names, ready to run on `device`."""
    if ref.model_version is not None:
        return load_detector(store.get(ref.model_version), device)
    return DETECTORS[ref.name].build(ref.config_json)


@lru_cache(maxsize=4)
def _cached_detector(store_uri: str, ref: DetectorRef, device: str) -> Detector:
    """The detector, built once per worker process."""
    return build_detector(ArtifactStore(store_uri), ref, device)


def detect_scans(detector: Detector, scans: list[np.ndarray], batch_size: int) -> list[ScanDetections]:
    """Run a detector on scans (each (P, 3+)), batched when it offers ``detect_many``."""
    many = getattr(detector, "detect_many", None)
    if many is not None:
        return many(scans, batch_size)
    return [detector.detect(scan) for scan in scans]


def _table(sequence: str, frames: list[int], origins: list[int], steps: list[int],
           found: list[ScanDetections]) -> pa.Table:
    """Detections of several scans as one table."""
    counts = [len(d.scores) for d in found]
    return detections_table(
        sequence,
        np.repeat(frames, counts),
        [c for d in found for c in d.categories],
        np.concatenate([d.boxes for d in found]) if found else np.zeros((0, 7)),
        np.concatenate([d.scores for d in found]) if found else np.zeros(0),
        origin_frames=np.repeat(origins, counts),
        steps=np.repeat(steps, counts),
    )


def detect_real_shard(store: ArtifactStore, params: DetectParams, ref: DetectorRef, shard: ScanShard) -> pa.Table:
    """Detections in the real scans of one shard's frames."""
    detector = _cached_detector(store.uri, ref, torch_device(params.device))
    sequence = store.get(shard.artifact_version)
    name = sequence_name(sequence)
    points = read_points_by_frame(sequence, list(shard.frames))
    frames = list(shard.frames)
    found = detect_scans(detector, [points[f] for f in frames], params.batch_size)
    return _table(name, frames, frames, [0] * len(frames), found)


def detect_forecast_shard(store: ArtifactStore, params: DetectParams, ref: DetectorRef, shard: ScanShard) -> pa.Table:
    """Detections in the forecast scans of one forecasts shard (rows of the chosen steps)."""
    detector = _cached_detector(store.uri, ref, torch_device(params.device))
    forecasts = load_forecasts(store, shard.artifact_version)
    arrays = forecasts.arrays(shard.file)
    rows = [r for r in range(len(arrays["step"])) if params.steps is None or int(arrays["step"][r]) in params.steps]
    tables = []
    for name in sorted({str(arrays["sequence"][r]) for r in rows}):
        mine = [r for r in rows if arrays["sequence"][r] == name]
        scans = [unproject(arrays["range"][r], arrays["mask"][r], forecasts.spec) for r in mine]
        found = detect_scans(detector, scans, params.batch_size)
        tables.append(_table(name, [int(arrays["frame"][r]) for r in mine],
                             [int(arrays["origin_frame"][r]) for r in mine], [int(arrays["step"][r]) for r in mine],
                             found))
    return pa.concat_tables(tables) if tables else DETECTIONS_SCHEMA.empty_table()


def plan_real_shards(store: ArtifactStore, dataset_version: str, frames_per_shard: int) -> list[ScanShard]:
    """Shards of up to frames_per_shard frames of each sequence of a dataset artifact."""
    shards: list[ScanShard] = []
    for sequence in load_dataset(store, dataset_version).sequences:
        frames = frame_numbers(sequence)
        for start in range(0, len(frames), frames_per_shard):
            chunk = tuple(int(f) for f in frames[start : start + frames_per_shard])
            shards.append(ScanShard(len(shards), sequence.version, frames=chunk))
    return shards


def _collect(client: Client, task: Callable[[ScanShard], pa.Table], shards: list[ScanShard]) -> pa.Table:
    """Run `task` on every shard on Dask; all rows sorted by sequence, origin, step, frame."""
    by_position = dict(each_result(client, task, shards, "detect"))
    tables = [by_position[i] for i in sorted(by_position)]  # shard order, not completion order: same bytes
    table = pa.concat_tables(tables) if tables else DETECTIONS_SCHEMA.empty_table()
    order = [("sequence", "ascending"), ("origin_frame", "ascending"), ("step", "ascending"), ("frame", "ascending"),
             ("score", "descending")]
    return table.sort_by(order)


def run_detect(store: ArtifactStore, params: DetectParams, detector: str, scans_version: str,
               config: BaseModel | None = None) -> Artifact:
    """Detect objects in every scan of a dataset artifact (real scans) or a forecasts artifact.

    detector: a detector artifact version / alias, or a name in DETECTORS (then `config` may give
    its typed config; default: the config's defaults). Returns the detections artifact.
    """
    ref = resolve_detector(store, detector, config)
    scans = store.get(scans_version)
    if scans.stage == "dataset":
        kind, dataset_version = "real", scans.version
        shards = plan_real_shards(store, scans.version, params.frames_per_shard)
        def task(shard: ScanShard) -> pa.Table:
            return detect_real_shard(store, params, ref, shard)
    elif scans.stage == "forecast":
        forecasts = forecasts_view(scans)
        kind, dataset_version = "forecast", forecasts.meta.dataset
        files = forecasts.shards
        if not files:
            raise InputError(f"forecasts {scans.version} hold no forecasts shard")
        shards = [ScanShard(i, scans.version, file=name) for i, name in enumerate(files)]
        def task(shard: ScanShard) -> pa.Table:
            return detect_forecast_shard(store, params, ref, shard)
    else:
        raise InputError(f"{scans.stage}/{scans.version} is neither a dataset nor a forecasts artifact")
    inputs = [scans.version] + ([ref.model_version] if ref.model_version else [])
    detector_name = ref.name if ref.model_version is None else store.read_meta(ref.model_version, DetectorModelMeta).detector

    def build(writer: ArtifactWriter) -> None:
        with params.dask_client() as client:
            table = _collect(client, task, shards)
        writer.write_table(DETECTIONS_FILE, table)
        writer.write_meta(DetectionsMeta(
            detector=detector_name, dataset=dataset_version, scans=kind,
            forecasts=scans.version if kind == "forecast" else None, model=ref.model_version, rows=table.num_rows,
        ))

    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build, extra_key=ref.config_json)
