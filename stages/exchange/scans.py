"""The scans of a forecasts or dataset artifact as KITTI velodyne files, and the manifest that names them.

`spf2 export forecasts` writes every scan as ``velodyne/NNNNNN.bin`` (float32 x y z intensity, (K, 4);
forecast scans have no intensity, written as 0) and ``manifest.json`` (a `ScanManifest`): for each file
its sequence, origin frame t0, step k and frame, and the artifact it came from. Files are numbered in
(sequence, origin frame, step) order, so the same artifact always gives the same names; detections
exported from an artifact of those scans (`spf2 export detections`) use the same names. A dataset's
real scans are keys (sequence, frame, 0) with ``origin_frame == frame``, as in the detections table.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.forecasts import forecasts_view
from stages.core.sequences import frame_numbers, points_table
from stages.core.store import Artifact, ArtifactStore
from stages.geometry.rangemap import unproject

MANIFEST_FILE = "manifest.json"
VELODYNE_DIR = "velodyne"
LABELS_DIR = "label_2"
CALIB_FILE = "calib.txt"


class ExportedScan(BaseModel):
    """One exported scan: the name of its files (``NNNNNN``) and which scan of the artifact it is."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    """File stem: ``velodyne/<name>.bin``, ``label_2/<name>.txt``."""
    sequence: str
    origin_frame: int
    """t0, the last observed frame of the forecast window (the frame itself for a real scan)."""
    step: int
    """k in 1..N for a forecast scan, 0 for a real scan."""
    frame: int
    """The frame the scan shows: t0 + k."""


class ScanManifest(BaseModel):
    """``manifest.json`` of an export folder: the artifact the scans came from and every file's scan."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    format: Literal["kitti"] = "kitti"
    artifact: str
    """Version of the forecasts (stage ``forecast``) or dataset (stage ``dataset``) artifact."""
    stage: Literal["forecast", "dataset"]
    dataset: str
    """Version of the dataset whose sequences and frames the scans belong to."""
    method: str | None
    """The forecasting method (forecasts only)."""
    calib: str = CALIB_FILE
    """The KITTI calib file beside the manifest: Velodyne -> camera of every label file."""
    detections: str | None = None
    """Version of the detections artifact whose boxes the label files hold (`spf2 export detections`)."""
    scans: list[ExportedScan]

    def by_name(self) -> dict[str, ExportedScan]:
        """{file stem: scan}."""
        return {scan.name: scan for scan in self.scans}


@dataclass(frozen=True)
class ScanSource:
    """The artifact whose scans are exported, and its scans in file order."""

    artifact: Artifact
    dataset: str
    method: str | None
    scans: list[ExportedScan]

    def manifest(self) -> ScanManifest:
        return ScanManifest(artifact=self.artifact.version, stage=self.artifact.stage, dataset=self.dataset,
                            method=self.method, scans=self.scans)


def _named(keys: list[tuple[str, int, int, int]]) -> list[ExportedScan]:
    """Scans (sequence, origin, step, frame) sorted, named ``000000``, ``000001``, ..."""
    return [ExportedScan(name=f"{i:06d}", sequence=s, origin_frame=o, step=k, frame=f)
            for i, (s, o, k, f) in enumerate(sorted(set(keys)))]


def scan_source(store: ArtifactStore, ref: str) -> ScanSource:
    """The scans of a forecasts or dataset artifact (keys only, no range maps or points read).

    InputError when ``ref`` is another stage's artifact or holds no scan.
    """
    artifact = store.get(ref)
    keys: list[tuple[str, int, int, int]] = []
    if artifact.stage == "forecast":
        forecasts = forecasts_view(artifact)
        keys += forecasts.keys()
        dataset, method = forecasts.meta.dataset, forecasts.meta.method
    elif artifact.stage == "dataset":
        for name, sequence in load_dataset(store, artifact.version).by_name().items():
            frames = frame_numbers(sequence).tolist()
            keys += [(name, frame, 0, frame) for frame in frames]
        dataset, method = artifact.version, None
    else:
        raise InputError(f"{artifact.stage}/{artifact.version} is neither a forecasts nor a dataset artifact")
    if not keys:
        raise InputError(f"{artifact.stage}/{artifact.version} holds no scan")
    return ScanSource(artifact, dataset, method, _named(keys))


def _forecast_points(artifact: Artifact) -> Iterator[tuple[tuple[str, int, int], np.ndarray]]:
    """(sequence, origin, step) and points (K, 4) float32 (intensity 0) of every forecast scan."""
    forecasts = forecasts_view(artifact)
    for name in forecasts.shards:
        arrays = forecasts.arrays(name)
        for row in range(len(arrays["step"])):
            xyz = unproject(arrays["range"][row], arrays["mask"][row], forecasts.spec)
            key = (str(arrays["sequence"][row]), int(arrays["origin_frame"][row]), int(arrays["step"][row]))
            yield key, np.c_[xyz, np.zeros(len(xyz), np.float32)]


def _real_points(store: ArtifactStore, artifact: Artifact) -> Iterator[tuple[tuple[str, int, int], np.ndarray]]:
    """(sequence, frame, 0) and points (K, 4) float32 x y z intensity of every real scan (empty ones too)."""
    for name, sequence in load_dataset(store, artifact.version).by_name().items():
        table = points_table(sequence, columns=["frame", "x", "y", "z", "intensity"])
        frames = table.column("frame").to_numpy()
        order = np.argsort(frames, kind="stable")  # the point order stages.core.sequences reads
        xyzi = np.stack([table.column(c).to_numpy() for c in ("x", "y", "z", "intensity")], 1)[order]
        frames = frames[order]
        for frame in frame_numbers(sequence).tolist():
            lo, hi = np.searchsorted(frames, frame), np.searchsorted(frames, frame, side="right")
            yield (name, int(frame), 0), xyzi[lo:hi].astype(np.float32)


def write_scans(store: ArtifactStore, source: ScanSource, folder: Path) -> int:
    """Write every scan of ``source`` as ``folder/velodyne/<name>.bin`` and ``folder/manifest.json``.

    ``folder`` is a fresh folder the caller publishes (this writes plain files). Returns the scans written.
    """
    names = {(s.sequence, s.origin_frame, s.step): s.name for s in source.scans}
    velodyne = folder / VELODYNE_DIR
    velodyne.mkdir(parents=True)
    scans = (_forecast_points(source.artifact) if source.artifact.stage == "forecast"
             else _real_points(store, source.artifact))
    written = 0
    for key, points in scans:
        (velodyne / f"{names[key]}.bin").write_bytes(np.ascontiguousarray(points, np.float32).tobytes())
        written += 1
    write_manifest(source.manifest(), folder / MANIFEST_FILE)
    return written


def write_manifest(manifest: ScanManifest, path: Path) -> None:
    """Write ``manifest`` as indented JSON."""
    path.write_text(manifest.model_dump_json(indent=1) + "\n")


def read_manifest(path: Path) -> ScanManifest:
    """Read an export folder's ``manifest.json``; InputError naming the file (and field) when it is not one."""
    if not path.is_file():
        raise InputError(f"{path}: no export manifest (write the folder with `spf2 export forecasts`)")
    try:
        return ScanManifest.model_validate(json.loads(path.read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a JSON manifest ({exc})") from None
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or "value"
        raise InputError(f"{path}: {field}: {err['msg']}") from None
