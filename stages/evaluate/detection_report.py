"""Detection evaluation stage: AP|R40 (BEV and 3D) of detections artifacts -> the AP table of the report.

Input: detections artifacts by label (real scans or forecast scans, any detector). The AP rows come
from stages.evaluate.detections.ap_table (true boxes of each artifact's dataset, visibility judged
on the real scan of the frame); forecast scans are scored on all steps and per step k. Output: the rows
(schemas.reports.DetectionApRow) and their markdown table, the table of the front page, written by
stages.core.reports.write_detection_ap.
"""

from __future__ import annotations

import json

from pydantic import Field

from schemas.reports import DetectionApRow
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.reports import write_detection_ap
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.evaluate.detection_metrics import EvalArea
from stages.evaluate.detections import ap_table

STAGE = "evaluate-detections"


class DetectionEvalParams(StageParams):
    """The evaluated area and visibility rule of AP|R40."""

    x_range: tuple[float, float] = (-40.0, 40.0)
    """Ground area scored along x (sensor frame, metres)."""
    y_range: tuple[float, float] = (-40.0, 40.0)
    """Ground area scored along y (sensor frame, metres)."""
    min_points: int = Field(5, ge=0)
    """True boxes with fewer points of the real scan inside are ignored."""
    per_step: bool = True
    """Forecast scans: also one row per forecast step k."""


def ap_markdown(rows: list[DetectionApRow], params: DetectionEvalParams) -> str:
    """Markdown table of AP rows: detections, detector, scans, step, class, IoU, AP BEV, AP 3D, true boxes."""
    lines = [
        (
            f"AP|R40 in percent; area x {params.x_range}, y {params.y_range} m; true boxes with fewer than "
            f"{params.min_points} scan points are ignored. Precision is taken per group of equal scores and "
            "there are no difficulty levels: this is not the KITTI benchmark protocol "
            "(`spf2 evaluate detections` runs that one on KITTI label files)."
        ),
        "",
        "| detections | detector | scans | step | class | IoU | AP BEV | AP 3D | true boxes | detections |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.label} | {r.detector} | {r.scans} | {r.step} | {r.category} | {r.iou} | "
            f"{r.ap_bev:.1f} | {r.ap_3d:.1f} | {r.num_gt} | {r.num_det} |"
        )
    return "\n".join(lines)


def run_evaluate_detections(
    store: ArtifactStore, params: DetectionEvalParams, detections: dict[str, str]
) -> Artifact:
    """Stage entry: AP|R40 of every detections artifact (label -> version) -> the AP report artifact."""
    if not detections:
        raise InputError("run_evaluate_detections: no detections artifacts given")
    area = EvalArea(x_range=params.x_range, y_range=params.y_range, min_points=params.min_points)

    def build(writer: ArtifactWriter) -> None:
        table = ap_table(store, list(detections.items()), area, params.per_step)
        rows = [DetectionApRow.model_validate(row) for row in table]
        write_detection_ap(writer, rows, ap_markdown(rows, params))

    key = json.dumps(sorted(detections.items()))
    return store.run_stage(STAGE, code_identity(__name__), params, list(detections.values()), build, extra_key=key)
