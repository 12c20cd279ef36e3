"""Tracking evaluation stage: whole-sequence tracks of track artifacts against a dataset's GT boxes.

Input: a dataset artifact (its ``boxes`` tables are the ground truth) and one or more track
artifacts holding whole-sequence tracks (stages.core.tracks: a ``boxes`` table with track ids, each box in its
frame's sensor frame; the track stage writes it when it tracks detections). Output: a
schemas.reports.TrackingReport (CLEAR-MOT and sAMOTA / AMOTA / AMOTP per method and category) and its
markdown table, the table of the front page, written by stages.core.reports.write_tracking_report.
"""

from __future__ import annotations

import json

import numpy as np
from pydantic import Field

from schemas.meta import TrackingEvaluationMeta
from schemas.reports import CategoryTracking, TrackingReport
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.reports import write_tracking_report
from stages.core.sequences import BoxSet, boxes_from_table, empty_boxes
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.tracks import sequence_tracks
from stages.evaluate.detection_metrics import EvalArea, evaluated_frame, in_area
from stages.evaluate.detections import TruthSequence, load_truth
from stages.evaluate.tracking_metrics import MIN_IOU, NUM_RECALLS, TrackedBoxes, evaluate_tracking
from stages.geometry.boxes import iou_3d

STAGE = "evaluate-tracking"


class TrackingEvalParams(StageParams):
    """What is scored: the classes, the match rule, and the scoring area and visibility rule, which the
    end-to-end flow sets to those of the AP table (one area for detection and tracking)."""

    categories: tuple[str, ...] = ("Car",)
    """Classes scored, each on its own."""
    min_iou: float = Field(MIN_IOU, gt=0.0, le=1.0)
    """Smallest 3D IoU of a match (AB3DMOT: 0.25)."""
    num_recalls: int = Field(NUM_RECALLS, ge=1)
    """Recall levels of sAMOTA / AMOTA / AMOTP."""
    x_range: tuple[float, float] = (-40.0, 40.0)
    """Ground area scored along x (sensor frame, metres), as DetectionEvalParams."""
    y_range: tuple[float, float] = (-40.0, 40.0)
    """Ground area scored along y (sensor frame, metres)."""
    min_points: int = Field(5, ge=0)
    """True boxes with fewer points of the real scan of their frame inside are ignored."""


def scored_boxes(truth: TruthSequence, tracks: BoxSet, category: str, params: TrackingEvalParams
                 ) -> tuple[TrackedBoxes, TrackedBoxes]:
    """(true, tracker) boxes of one category and sequence that are scored, by the AP table's rule: true boxes
    outside the area or with fewer than ``min_points`` points of their real scan are ignored, and so is a
    tracker box that overlaps an ignored true box (3D IoU >= min_iou) and no scored one; tracker boxes
    outside the area are dropped. A box is in the area by its centre (sensor frame of its frame)."""
    area = EvalArea(x_range=params.x_range, y_range=params.y_range, min_points=params.min_points)
    gt = truth.boxes.select(truth.boxes.categories == category)
    tracks = tracks.select((tracks.categories == category) & in_area(tracks.boxes, area.x_range, area.y_range))
    gt_keep = np.ones(len(gt.frames), bool)
    track_keep = np.ones(len(tracks.frames), bool)
    for frame in np.unique(gt.frames):
        in_frame = np.flatnonzero(gt.frames == frame)
        ignored = evaluated_frame(gt.boxes[in_frame], gt.categories[in_frame], truth.points.get(int(frame), np.zeros((0, 3))),
                              np.zeros((0, 7)), np.zeros(0, dtype=str), np.zeros(0), area).gt_ignored
        gt_keep[in_frame] = ~ignored
        mine = np.flatnonzero(tracks.frames == frame)
        if ignored.any() and mine.size:
            ious = iou_3d(tracks.boxes[mine], gt.boxes[in_frame])
            on_ignored = (ious[:, ignored] >= params.min_iou).any(axis=1)
            on_scored = (ious[:, ~ignored] >= params.min_iou).any(axis=1)
            track_keep[mine] = ~(on_ignored & ~on_scored)
    gt, tracks = gt.select(gt_keep), tracks.select(track_keep)
    return (TrackedBoxes.of(gt.frames, gt.track_ids, gt.boxes, gt.scores),
            TrackedBoxes.of(tracks.frames, tracks.track_ids, tracks.boxes, tracks.scores))


def tracking_table(report: TrackingReport) -> str:
    """Markdown table: method, category, sAMOTA, AMOTA, AMOTP, MOTA, MOTP, IDSW, FP, FN, GT boxes."""
    lines = [
        (
            f"3D IoU >= {report.min_iou}; sAMOTA / AMOTA / AMOTP over {report.num_recalls} recall "
            f"levels; MOTP = mean 3D IoU of matches; area x {report.x_range}, y {report.y_range} m, "
            f"true boxes with fewer than {report.min_points} scan points ignored (the AP table's rule)."
        ),
        "",
        "| method | class | sAMOTA | AMOTA | AMOTP | MOTA | MOTP | IDSW | FP | FN | GT boxes |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, per_class in report.methods.items():
        for category, r in per_class.items():
            m = r.clear_mot
            lines.append(
                f"| {name} | {category} | {r.samota:.3f} | {r.amota:.3f} | {r.amotp:.3f} | "
                f"{m.mota:.3f} | {m.motp:.3f} | {m.idsw} | {m.fp} | {m.fn} | {m.num_gt} |"
            )
    return "\n".join(lines)


def _sequence_tracks(art: Artifact) -> dict[str, BoxSet]:
    """Whole-sequence tracks of a track artifact by sequence; InputError when it has none."""
    return boxes_from_table(sequence_tracks(art))


def run_evaluate_tracking(
    store: ArtifactStore, params: TrackingEvalParams, dataset_version: str, tracks: dict[str, str]
) -> Artifact:
    """Stage entry: score the sequence tracks of every track artifact (name -> version) on the dataset."""
    if not tracks:
        raise InputError("run_evaluate_tracking: no track artifacts given")

    def build(writer: ArtifactWriter) -> None:
        truth = load_truth(store, dataset_version)
        methods = {}
        for name, version in tracks.items():
            by_seq = _sequence_tracks(store.get(version))
            methods[name] = {
                cat: CategoryTracking.model_validate(evaluate_tracking(
                    {seq: scored_boxes(truth[seq], by_seq.get(seq, empty_boxes()), cat, params) for seq in truth},
                    params.min_iou,
                    params.num_recalls,
                ))
                for cat in params.categories
            }
        report = TrackingReport(min_iou=params.min_iou, num_recalls=params.num_recalls, x_range=params.x_range,
                                y_range=params.y_range, min_points=params.min_points, methods=methods)
        write_tracking_report(writer, report, tracking_table(report))
        writer.write_meta(TrackingEvaluationMeta(methods=tracks))

    key = json.dumps(sorted(tracks.items()))
    return store.run_stage(STAGE, code_identity(__name__), params, [dataset_version, *tracks.values()], build, extra_key=key)
