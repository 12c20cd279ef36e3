"""Scoring detections artifacts against the true boxes: the AP|R40 table of the report.

Each detections artifact is paired with the scans it ran on (its ``scans`` input): on real scans
every frame of the dataset is evaluated (a frame without detections still has true boxes to
miss); on forecast scans every (origin t0, step k) of the forecasts, against the true boxes of
frame t0 + k in that frame's sensor frame. Visibility (min_points) is judged on the real scan of
the frame, so every detector and every forecaster is scored against the same true boxes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from schemas.meta import DetectionsMeta, ForecastsMeta
from stages.core.datasets import load_dataset
from stages.core.detections import read_detections
from stages.core.forecasts import load_forecasts
from stages.core.sequences import BoxSet, frames_table, read_points_by_frame, sequence_boxes
from stages.core.store import Artifact, ArtifactStore
from stages.evaluate.detection_metrics import EvalArea, EvaluatedFrame, ap_rows, evaluated_frame

BOX_COLUMNS = ("x", "y", "z", "l", "w", "h", "yaw")
CATEGORIES = ("Car", "Pedestrian", "Cyclist")


@dataclass(frozen=True)
class TruthSequence:
    """The true boxes and real scans of one sequence: boxes, and {frame: (P, 3) points}."""

    boxes: BoxSet
    points: dict[int, np.ndarray]


def load_truth(store: ArtifactStore, dataset_version: str) -> dict[str, TruthSequence]:
    """{sequence name: TruthSequence} of a dataset artifact."""
    out = {}
    for sequence in load_dataset(store, dataset_version).sequences:
        frames = frames_table(sequence, columns=["sequence", "frame"])
        if frames.num_rows == 0:
            continue
        name = str(frames.column("sequence")[0].as_py())
        boxes = sequence_boxes(sequence, name)
        out[name] = TruthSequence(boxes, read_points_by_frame(sequence, frames.column("frame").to_pylist()))
    return out


def _detections_by_scan(table: pa.Table) -> dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """{(sequence, origin_frame, step): (boxes (N, 7), categories (N,), scores (N,))}."""
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    keys = list(zip(cols["sequence"].astype(str), cols["origin_frame"], cols["step"], strict=True))
    out: dict[tuple[str, int, int], list[int]] = {}
    for row, key in enumerate(keys):
        out.setdefault((key[0], int(key[1]), int(key[2])), []).append(row)
    boxes = np.stack([cols[c] for c in BOX_COLUMNS], axis=1) if table.num_rows else np.zeros((0, 7))
    return {key: (boxes[rows], cols["category"][rows].astype(str), cols["score"][rows]) for key, rows in out.items()}


def scanned(store: ArtifactStore, detections: Artifact, truth: dict[str, TruthSequence]) -> list[tuple[str, int, int, int]]:
    """Every scan the detector ran on: (sequence, origin_frame, step, frame)."""
    meta = detections.read_meta(DetectionsMeta)
    if meta.forecasts is None:
        return [(name, f, 0, f) for name, seq in truth.items() for f in sorted(seq.points)]
    return sorted(set(load_forecasts(store, meta.forecasts).keys()))


def evaluated_frames(store: ArtifactStore, detections: Artifact, truth: dict[str, TruthSequence], area: EvalArea,
                     steps: Sequence[int] | None = None) -> list[EvaluatedFrame]:
    """The EvaluatedFrame of every scan of a detections artifact (only forecast steps in `steps`, if given)."""
    detections.read_meta(DetectionsMeta)  # InputError unless a detections artifact
    found = _detections_by_scan(read_detections(detections))
    empty = (np.zeros((0, 7)), np.zeros(0, dtype=str), np.zeros(0))
    frames = []
    for name, origin, step, frame in scanned(store, detections, truth):
        if name not in truth or (steps is not None and step not in steps):
            continue
        seq = truth[name]
        sel = seq.boxes.frames == frame
        det = found.get((name, origin, step), empty)
        frames.append(evaluated_frame(seq.boxes.boxes[sel], seq.boxes.categories[sel],
                                  seq.points.get(frame, np.zeros((0, 3))), *det, area))
    return frames


def ap_table(store: ArtifactStore, entries: Sequence[tuple[str, str]], area: EvalArea,
             per_step: bool = True) -> list[dict[str, object]]:
    """AP|R40 rows of several detections artifacts: (label, detections version) each.

    Rows: label, detector, scans (method), step ("all", or k for forecast scans when per_step),
    category, iou, ap_bev, ap_3d (percent), num_gt, num_det. The true boxes come from each
    artifact's dataset (loaded once per dataset).
    """
    truths: dict[str, dict[str, TruthSequence]] = {}
    rows: list[dict[str, object]] = []
    for label, version in entries:
        detections = store.get(version)
        meta = detections.read_meta(DetectionsMeta)
        truth = truths.setdefault(meta.dataset, load_truth(store, meta.dataset))
        frames = evaluated_frames(store, detections, truth, area)
        selections: list[tuple[object, list[EvaluatedFrame]]] = [("all", frames)]
        forecast = meta.forecasts is not None
        method = store.read_meta(meta.forecasts, ForecastsMeta).method if forecast else "real scans"
        if per_step and forecast:
            for step in sorted({key[2] for key in scanned(store, detections, truth)}):
                selections.append((step, evaluated_frames(store, detections, truth, area, steps=(step,))))
        for step, chosen in selections:
            for row in ap_rows(chosen, CATEGORIES):
                rows.append({"label": label, "detector": meta.detector,
                             "scans": method, "step": step, **row})
    return rows
