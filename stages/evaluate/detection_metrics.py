"""KITTI-style 3D detection AP with 40 recall positions (AP|R40), bird's-eye-view and 3D.

Protocol, per class and IoU threshold:

1. True boxes of the class are *valid*, or *ignored* when they hold fewer than `min_points` scan
   points or lie outside the evaluated area (KITTI ignores the boxes it cannot expect a detector to
   find); detections of the class outside the area are dropped.
2. Per frame, detections in descending score order take the unmatched true box with the highest
   IoU when it is above the threshold (strictly, as KITTI), valid boxes before ignored ones. A
   detection matched to an ignored box is ignored; an unmatched one is a false positive.
3. Over all frames, the non-ignored detections sorted by score give the precision/recall curve
   (recall = true positives / valid true boxes), one point per distinct score: detections of equal
   score are counted together, as the KITTI devkit counts every detection at or above a score
   threshold (taking a point after each detection of a tie group would make AP depend on the order
   of equal scores). AP|R40 is the mean over the 40 recall positions
   r = 1/40 .. 1 of the interpolated precision max{precision at recall >= r} (0 where recall never
   reaches r), in percent (Simonelli et al. 2019, the KITTI benchmark since 2019).

IoUs are the project's one rotated box IoU (stages.geometry.boxes: BEV, and 3D with yaw about z).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from stages.geometry.boxes import check_boxes, iou_3d, iou_bev

RECALL_POSITIONS = 40
Kind = Literal["bev", "3d"]
IOU_THRESHOLDS: dict[str, tuple[float, ...]] = {"Car": (0.7, 0.5), "Pedestrian": (0.5, 0.25), "Cyclist": (0.5, 0.25)}
"""KITTI's strict and loose thresholds per class."""


@dataclass(frozen=True)
class EvaluatedFrame:
    """One evaluated frame: true boxes (N, 7) with categories (N,) and ignore flags (N,) bool;
    detections (M, 7) with categories (M,) and scores (M,)."""

    gt_boxes: np.ndarray
    gt_categories: np.ndarray
    gt_ignored: np.ndarray
    det_boxes: np.ndarray
    det_categories: np.ndarray
    det_scores: np.ndarray


@dataclass(frozen=True)
class APResult:
    """AP|R40 in percent, the valid true boxes and scored detections it came from, and the curve."""

    ap: float
    num_gt: int
    num_det: int
    recall: np.ndarray
    precision: np.ndarray


def match_frame(ious: np.ndarray, scores: np.ndarray, ignored: np.ndarray, threshold: float) -> np.ndarray:
    """Outcome of each detection of one frame: 1 true positive, 0 false positive, -1 ignored.

    ious: (M, N) detections x true boxes; scores (M,); ignored (N,) bool.
    """
    outcome = np.zeros(len(scores), np.int8)
    taken = np.zeros(ious.shape[1], bool)
    for d in np.argsort(-scores, kind="stable"):
        for group, value in ((~ignored, 1), (ignored, -1)):
            candidates = np.where(group & ~taken & (ious[d] > threshold), ious[d], -1.0)
            if candidates.size and candidates.max() > threshold:
                taken[int(candidates.argmax())] = True
                outcome[d] = value
                break
    return outcome


def r40_from_curve(recall: np.ndarray, precision: np.ndarray) -> float:
    """Mean interpolated precision (percent) at recall 1/40 .. 1 of a curve in score order."""
    positions = np.linspace(1.0 / RECALL_POSITIONS, 1.0, RECALL_POSITIONS)
    total = 0.0
    for r in positions:
        reached = precision[recall >= r - 1e-12]
        total += reached.max() if reached.size else 0.0
    return 100.0 * total / RECALL_POSITIONS


def average_precision(frames: Sequence[EvaluatedFrame], category: str, threshold: float, kind: Kind = "bev") -> APResult:
    """AP|R40 of `category` at IoU `threshold` over `frames` (see the module protocol)."""
    iou = iou_bev if kind == "bev" else iou_3d
    scores, outcomes = [], []
    num_gt = 0
    for frame in frames:
        gt_sel = np.asarray(frame.gt_categories) == category
        det_sel = np.asarray(frame.det_categories) == category
        gt = check_boxes(frame.gt_boxes)[gt_sel]
        det = check_boxes(frame.det_boxes)[det_sel]
        ignored = np.asarray(frame.gt_ignored, bool)[gt_sel]
        det_scores = np.asarray(frame.det_scores, np.float64)[det_sel]
        num_gt += int((~ignored).sum())
        if len(det) == 0:
            continue
        ious = iou(det, gt) if len(gt) else np.zeros((len(det), 0))
        outcomes.append(match_frame(ious, det_scores, ignored, threshold))
        scores.append(det_scores)
    score = np.concatenate(scores) if scores else np.zeros(0)
    outcome = np.concatenate(outcomes) if outcomes else np.zeros(0, np.int8)
    keep = outcome >= 0
    score, outcome = score[keep], outcome[keep]
    order = np.argsort(-score, kind="stable")
    ranked = score[order]
    group_end = np.append(ranked[1:] != ranked[:-1], True)[: len(ranked)]
    tp = np.cumsum(outcome[order] == 1)[group_end]
    fp = np.cumsum(outcome[order] == 0)[group_end]
    recall = tp / max(num_gt, 1)
    precision = tp / np.maximum(tp + fp, 1)
    ap = r40_from_curve(recall, precision) if num_gt else float("nan")
    return APResult(ap, num_gt, len(score), recall, precision)


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """How many of points (P, 3+) lie inside each box (N, 7) -> (N,) int (yaw about z, z = centre)."""
    boxes = check_boxes(boxes)
    xyz = np.asarray(points, np.float64)[:, :3]
    counts = np.zeros(len(boxes), np.int64)
    for n, (x, y, z, length, width, height, yaw) in enumerate(boxes):
        near = np.abs(xyz[:, 2] - z) <= height / 2
        radius = 0.5 * np.hypot(length, width)
        near &= (np.abs(xyz[:, 0] - x) <= radius) & (np.abs(xyz[:, 1] - y) <= radius)
        dx, dy = xyz[near, 0] - x, xyz[near, 1] - y
        u = np.cos(yaw) * dx + np.sin(yaw) * dy
        v = -np.sin(yaw) * dx + np.cos(yaw) * dy
        counts[n] = int(((np.abs(u) <= length / 2) & (np.abs(v) <= width / 2)).sum())
    return counts


def in_area(boxes: np.ndarray, x_range: tuple[float, float], y_range: tuple[float, float]) -> np.ndarray:
    """Boxes (N, 7) whose centre lies in [x_min, x_max) x [y_min, y_max) -> (N,) bool."""
    boxes = check_boxes(boxes)
    return ((boxes[:, 0] >= x_range[0]) & (boxes[:, 0] < x_range[1])
            & (boxes[:, 1] >= y_range[0]) & (boxes[:, 1] < y_range[1]))


def ap_rows(frames: Sequence[EvaluatedFrame], categories: Sequence[str]) -> list[dict[str, object]]:
    """One row per (category with true boxes, KITTI IoU threshold): AP|R40 BEV and 3D in percent."""
    rows = []
    for category in categories:
        for threshold in IOU_THRESHOLDS.get(category, (0.5,)):
            bev = average_precision(frames, category, threshold, "bev")
            if bev.num_gt == 0:
                continue
            box3d = average_precision(frames, category, threshold, "3d")
            rows.append({"category": category, "iou": threshold, "ap_bev": bev.ap, "ap_3d": box3d.ap,
                         "num_gt": bev.num_gt, "num_det": bev.num_det})
    return rows


@dataclass(frozen=True)
class EvalArea:
    """The evaluated part of the ground plane (sensor frame, metres) and the visibility rule."""

    x_range: tuple[float, float] = (-np.inf, np.inf)
    y_range: tuple[float, float] = (-np.inf, np.inf)
    min_points: int = 5
    """True boxes with fewer points of the real scan of their frame inside are ignored."""


def evaluated_frame(gt_boxes: np.ndarray, gt_categories: np.ndarray, gt_points: np.ndarray, det_boxes: np.ndarray,
                det_categories: np.ndarray, det_scores: np.ndarray, area: EvalArea) -> EvaluatedFrame:
    """One evaluated frame: true boxes outside `area` or with fewer than min_points points of the real
    scan gt_points (P, 3+) are ignored; detections outside `area` are dropped."""
    gt_boxes, det_boxes = check_boxes(gt_boxes), check_boxes(det_boxes)
    ignored = ~in_area(gt_boxes, area.x_range, area.y_range)
    if area.min_points > 0 and len(gt_boxes):
        ignored |= points_in_boxes(gt_points, gt_boxes) < area.min_points
    keep = in_area(det_boxes, area.x_range, area.y_range)
    return EvaluatedFrame(gt_boxes, np.asarray(gt_categories), ignored, det_boxes[keep],
                      np.asarray(det_categories)[keep], np.asarray(det_scores)[keep])
