"""Detections of an external detector on exported scans -> a detections artifact, as the detect stage writes.

The boxes come in already parsed (flows/kitti_exchange.py reads the label files) and already in the
Velodyne frame of their scan, with the `ScanManifest` that says which scan of which artifact each file
is. The artifact is stage ``detections`` with the forecasts (or dataset) artifact as its input, so
`run_track` and the trajectory stages take it exactly like the detect stage's own, and the lineage
leads back to the scans. Its version hashes the label files' bytes (``source_key``), so importing the
same files again is a cache hit and changed files give a new artifact.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pyarrow as pa
from pydantic import Field

from schemas.detections import DETECTIONS_FILE, DETECTIONS_SCHEMA, detections_table
from schemas.meta import DetectionsMeta
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.exchange.scans import ScanManifest, scan_source

STAGE = "detections"
SORT_ORDER = [("sequence", "ascending"), ("origin_frame", "ascending"), ("step", "ascending"),
              ("frame", "ascending"), ("score", "descending")]
"""Row order of the detect stage's table (stages.detect.stage), so both read alike."""


class ImportDetectionsParams(StageParams):
    """Parameters of one import of external detections."""

    format: Literal["kitti-object"] = "kitti-object"
    """Format of the files read: KITTI object labels with a score (16 columns), one file per scan."""
    detector: str = Field("external", min_length=1)
    """Report name of the detector that wrote the files (the detections' ``DetectionsMeta.detector``)."""


def imported_table(manifest: ScanManifest, found: dict[str, tuple[list[str], np.ndarray, np.ndarray]]) -> pa.Table:
    """One detections table from {file stem: (categories (B,), boxes (B, 7) Velodyne frame, scores (B,))}.

    Every stem must be a scan of the manifest (InputError otherwise; the caller names the files).
    """
    scans = manifest.by_name()
    tables = []
    for stem in sorted(found):
        scan = scans[stem]
        categories, boxes, scores = found[stem]
        count = len(scores)
        tables.append(detections_table(scan.sequence, np.full(count, scan.frame), categories, boxes, scores,
                                       origin_frames=np.full(count, scan.origin_frame),
                                       steps=np.full(count, scan.step)))
    table = pa.concat_tables(tables) if tables else DETECTIONS_SCHEMA.empty_table()
    return table.sort_by(SORT_ORDER)


def run_import_detections(store: ArtifactStore, params: ImportDetectionsParams, manifest: ScanManifest,
                          table: pa.Table, source_key: str) -> Artifact:
    """Publish ``table`` (a detections table of the manifest's scans) as a detections artifact.

    The manifest's artifact must be in the store and hold every scan the manifest lists (InputError
    otherwise: the files were exported from another store or the manifest was edited).
    """
    source = scan_source(store, manifest.artifact)
    if source.artifact.stage != manifest.stage or source.dataset != manifest.dataset:
        raise InputError(f"manifest: artifact {manifest.artifact} is a {source.artifact.stage} artifact of dataset "
                         f"{source.dataset}, the manifest says {manifest.stage} of {manifest.dataset}")
    known = {(s.sequence, s.origin_frame, s.step, s.frame) for s in source.scans}
    foreign = [s for s in manifest.scans if (s.sequence, s.origin_frame, s.step, s.frame) not in known]
    if foreign:
        first = foreign[0]
        raise InputError(f"manifest: {len(foreign)} scans are not in {source.artifact.stage}/{manifest.artifact}, "
                         f"first {first.name} ({first.sequence} origin {first.origin_frame} step {first.step})")
    forecast = source.artifact.stage == "forecast"

    def build(writer: ArtifactWriter) -> None:
        writer.write_table(DETECTIONS_FILE, table)
        writer.write_meta(DetectionsMeta(
            detector=params.detector, dataset=source.dataset, scans="forecast" if forecast else "real",
            forecasts=source.artifact.version if forecast else None, model=None, rows=table.num_rows,
        ))

    return store.run_stage(STAGE, code_identity(__name__), params, [source.artifact.version], build, extra_key=source_key)
