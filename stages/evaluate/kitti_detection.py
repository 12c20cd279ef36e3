"""The KITTI object benchmark protocol: AP R11 and R40 of bbox (2D), BEV, 3D and AOS, per difficulty.

This follows the Python port of the KITTI object devkit (``kitti_object_eval_python/eval.py`` of
second.pytorch, OpenPCDet and mmdetection3d), rule for rule, per class, difficulty, metric and overlap:

1. Difficulties Easy / Moderate / Hard: a true box of the class is *ignored* (``1``) when its 2D box
   is at most 40 / 25 / 25 px high, it is occluded more than 0 / 1 / 2 or truncated more than
   0.15 / 0.3 / 0.5; a neighbouring class (Van for Car, Person_sitting for Pedestrian) is always
   ignored; every other class is left out (``-1``). A detection of the class lower than the minimum
   height is ignored (as is a lower one of any other class: the devkit's rule), else it is scored
   (``0``) or left out (other class, ``-1``).
2. Matching, per image and in label order of the true boxes: each true box takes, among the unassigned
   detections overlapping it by more than the threshold, the scored one with the largest overlap (an
   ignored one when no scored one does). A match with an ignored box or detection counts neither way;
   an unmatched scored detection is a false positive, unless (2D bbox metric only, as in the Python
   port; the C++ devkit does it for every metric) it lies inside a DontCare region: more than the
   threshold of its area.
3. Score thresholds: the first pass takes, for every true box, the highest-scoring overlapping
   detection; the scores of its true positives, sorted, are sampled at 41 recall positions 0, 1/40,
   .. 1 (the devkit's ``get_thresholds``). At each threshold the detections scoring at least it are
   matched again (step 2), giving precision = TP / (TP + FP) and the orientation similarity
   sum over TPs of (1 + cos(alpha_gt - alpha_det)) / 2 / (TP + FP).
4. Precision (and similarity) at position i is the largest at positions >= i; AP R11 is the mean of
   positions 0, 4, .., 40 (11 values), AP R40 the mean of positions 1 .. 40, in percent.

BEV and 3D IoUs are the project's rotated box IoU (stages.geometry.boxes); the 2D IoU is the devkit's
(areas without the +1 pixel).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Literal

import numpy as np

from stages.core.errors import InputError
from stages.geometry.boxes import iou_3d, iou_bev

Metric = Literal["bbox", "bev", "3d"]
METRICS: tuple[Metric, ...] = ("bbox", "bev", "3d")
DIFFICULTIES = ("Easy", "Moderate", "Hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
"""Smallest 2D box height (pixels) of a scored true box, per difficulty (must be exceeded)."""
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
NEIGHBOURS = {"car": "van", "pedestrian": "person_sitting"}
"""Classes whose true boxes are ignored (neither missed nor false positives) when scoring the key class."""
MIN_OVERLAPS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "Car": ((0.7, 0.7, 0.7), (0.7, 0.5, 0.5)),
    "Pedestrian": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
    "Cyclist": ((0.5, 0.5, 0.5), (0.5, 0.25, 0.25)),
}
"""The devkit's two rows of overlap thresholds per class: (bbox, bev, 3d) each."""
SAMPLE_POINTS = 41
NO_ALPHA = -10.0
"""The alpha KITTI writes when a result has no observation angle (then AOS is not computed)."""


@dataclass(frozen=True)
class ImageObjects:
    """Labelled objects or detections of one image (N rows).

    names (N,) str (KITTI types, ``DontCare`` included); truncated (N,) in [0, 1]; occluded (N,) int
    0..3; alpha (N,) observation angle (rad); bbox (N, 4) x1 y1 x2 y2 (pixels); boxes (N, 7) x y z l w h
    yaw (metres, rad; any frame shared by labels and results); scores (N,) (1 for labels).
    """

    names: np.ndarray
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    bbox: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray


def image_overlap(boxes: np.ndarray, query: np.ndarray, over_first_area: bool = False) -> np.ndarray:
    """2D overlaps of boxes (N, 4) with query boxes (K, 4), x1 y1 x2 y2 pixels -> (N, K): IoU, or the
    intersection over the area of each box of ``boxes`` (``over_first_area``)."""
    width = np.minimum(boxes[:, None, 2], query[None, :, 2]) - np.maximum(boxes[:, None, 0], query[None, :, 0])
    height = np.minimum(boxes[:, None, 3], query[None, :, 3]) - np.maximum(boxes[:, None, 1], query[None, :, 1])
    inter = np.where((width > 0) & (height > 0), width * height, 0.0)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    if over_first_area:
        union = np.broadcast_to(area[:, None], inter.shape)
    else:
        union = area[:, None] + ((query[:, 2] - query[:, 0]) * (query[:, 3] - query[:, 1]))[None, :] - inter
    return np.where(inter > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def ignore_flags(gt: ImageObjects, det: ImageObjects, category: str, difficulty: int,
                 det_height: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(true box flags (N,), detection flags (M,), DontCare boxes (D, 4)) of step 1: 0 scored, 1 ignored,
    -1 left out. ``det_height`` False skips the minimum height of detections (results without 2D boxes)."""
    key = category.lower()
    names = np.char.lower(gt.names.astype(str))
    height = gt.bbox[:, 3] - gt.bbox[:, 1]
    hard = ((gt.occluded > MAX_OCCLUSION[difficulty]) | (gt.truncated > MAX_TRUNCATION[difficulty])
            | (height <= MIN_HEIGHT[difficulty]))
    own = names == key
    gt_flags = np.where(own & ~hard, 0, np.where(own | (names == NEIGHBOURS.get(key, "")), 1, -1))
    det_names = np.char.lower(det.names.astype(str))
    low = np.abs(det.bbox[:, 3] - det.bbox[:, 1]) < MIN_HEIGHT[difficulty]
    if not det_height:
        low = np.zeros(len(det_names), bool)
    det_flags = np.where(low, 1, np.where(det_names == key, 0, -1))
    return gt_flags.astype(np.int8), det_flags.astype(np.int8), gt.bbox[names == "dontcare"]


def overlaps(gt: ImageObjects, det: ImageObjects, metric: Metric) -> np.ndarray:
    """Overlaps (M, N) of every detection with every true box for `metric` (2D IoU, BEV or 3D IoU)."""
    if len(det.names) == 0 or len(gt.names) == 0:
        return np.zeros((len(det.names), len(gt.names)))
    if metric == "bbox":
        return image_overlap(det.bbox, gt.bbox)
    return (iou_bev if metric == "bev" else iou_3d)(det.boxes, gt.boxes)


def _match(overlap: np.ndarray, gt_flags: np.ndarray, det_flags: np.ndarray, scores: np.ndarray, min_overlap: float,
           threshold: float, first_pass: bool, in_dontcare: np.ndarray, delta_alpha: np.ndarray
           ) -> tuple[int, int, int, float, np.ndarray]:
    """Steps 2 and 3 on one image, compiled by :func:`compiled_match` -> (TP, FP, FN, orientation
    similarity sum, TP scores (T,)).

    overlap (M, N) detections x true boxes; flags from :func:`ignore_flags`; detections scoring below
    ``threshold`` are dropped. ``first_pass``: each true box takes its highest-scoring overlapping
    detection (only the TP scores matter), else its best-overlapping scored one, an ignored one if none,
    and unmatched scored detections are false positives unless ``in_dontcare`` (M,) bool. delta_alpha
    (M, N) alpha_gt - alpha_det (rad).
    """
    num_det, num_gt = overlap.shape
    assigned = np.zeros(num_det, np.bool_)
    tp_scores = np.empty(num_gt)
    tp, fn, similarity = 0, 0, 0.0
    for i in range(num_gt):
        if gt_flags[i] == -1:
            continue
        best, best_value, best_ignored = -1, -np.inf, False
        for j in range(num_det):
            if det_flags[j] == -1 or assigned[j] or scores[j] < threshold or overlap[j, i] <= min_overlap:
                continue
            if first_pass:
                if scores[j] > best_value:
                    best, best_value = j, scores[j]
            elif det_flags[j] == 0:
                if best < 0 or best_ignored or overlap[j, i] > best_value:
                    best, best_value, best_ignored = j, overlap[j, i], False
            elif best < 0:
                best, best_ignored = j, True
        if best < 0:
            fn += gt_flags[i] == 0
            continue
        assigned[best] = True
        if gt_flags[i] == 0 and det_flags[best] == 0:
            tp_scores[tp] = scores[best]
            tp += 1
            similarity += (1.0 + np.cos(delta_alpha[best, i])) / 2.0
    fp = 0
    if not first_pass:
        for j in range(num_det):
            fp += not assigned[j] and det_flags[j] == 0 and scores[j] >= threshold and not in_dontcare[j]
    return tp, fp, fn, similarity, tp_scores[:tp]


@cache
def compiled_match() -> Callable[..., tuple[int, int, int, float, np.ndarray]]:
    """:func:`_match` compiled by numba on first use (importing numba takes a second: not at CLI start-up)."""
    import numba

    return numba.njit(cache=True)(_match)


def sample_thresholds(tp_scores: np.ndarray, num_gt: int) -> np.ndarray:
    """The devkit's score thresholds (T <= 41,) from the true-positive scores of the first pass: walking
    down the sorted scores, keep a score when its recall is at least as close to the next of the
    positions 0, 1/40, .. 1 as the following score's recall is (always the last score)."""
    ranked = np.sort(np.asarray(tp_scores, np.float64))[::-1]
    kept, position = [], 0.0
    for i, score in enumerate(ranked):
        recall = (i + 1) / num_gt
        following = (i + 2) / num_gt if i < len(ranked) - 1 else recall
        if following - position < position - recall and i < len(ranked) - 1:
            continue
        kept.append(score)
        position += 1.0 / (SAMPLE_POINTS - 1)
    return np.asarray(kept, np.float64)


@dataclass(frozen=True)
class Curve:
    """Interpolated precision and orientation similarity at the 41 sample positions (0 past the last
    threshold), and the scored true boxes they came from."""

    precision: np.ndarray
    similarity: np.ndarray
    num_gt: int

    def ap(self, points: Literal[11, 40], orientation: bool = False) -> float:
        """AP R11 (positions 0, 4, .., 40) or R40 (positions 1 .. 40) in percent; AOS with ``orientation``."""
        values = self.similarity if orientation else self.precision
        return float(100.0 * (values[::4].sum() / 11 if points == 11 else values[1:].sum() / 40))


@dataclass(frozen=True)
class ImagePair:
    """One image's labels and results with the overlaps (M, N) of each metric, computed once."""

    gt: ImageObjects
    det: ImageObjects
    overlap: dict[str, np.ndarray]


def class_curve(images: Sequence[ImagePair], category: str, difficulty: int, metric: Metric, min_overlap: float,
                det_height: bool = True) -> Curve:
    """The precision (and orientation similarity, bbox metric) curve of one class, difficulty and overlap."""
    frames = []
    for image in images:
        gt, det = image.gt, image.det
        gt_flags, det_flags, dontcare = ignore_flags(gt, det, category, difficulty, det_height)
        in_dontcare = np.zeros(len(det_flags), bool)
        if metric == "bbox" and len(dontcare):
            in_dontcare = (image_overlap(det.bbox, dontcare, over_first_area=True) > min_overlap).any(axis=1)
        delta = gt.alpha[None, :] - det.alpha[:, None]
        frames.append((image.overlap[metric], gt_flags, det_flags, det.scores.astype(np.float64), in_dontcare, delta))
    num_gt = int(sum((f[1] == 0).sum() for f in frames))
    match = compiled_match()
    first = [match(o, g, d, s, min_overlap, -np.inf, True, dc, a)[4] for o, g, d, s, dc, a in frames]
    thresholds = sample_thresholds(np.concatenate(first) if first else np.zeros(0), max(num_gt, 1))
    precision, similarity = np.zeros(SAMPLE_POINTS), np.zeros(SAMPLE_POINTS)
    for t, threshold in enumerate(thresholds):
        counts = np.array([match(o, g, d, s, min_overlap, threshold, False, dc, a)[:4] for o, g, d, s, dc, a in frames])
        tp, fp = counts[:, 0].sum(), counts[:, 1].sum()
        precision[t] = tp / max(tp + fp, 1)
        similarity[t] = counts[:, 3].sum() / max(tp + fp, 1)

    def monotone(values: np.ndarray) -> np.ndarray:
        return np.maximum.accumulate(values[::-1])[::-1]

    return Curve(monotone(precision), monotone(similarity), num_gt)


def kitti_object_eval(gts: Sequence[ImageObjects], dets: Sequence[ImageObjects], categories: Sequence[str],
                      metrics: Sequence[Metric] = METRICS, aos: bool = True) -> dict[str, list[dict]]:
    """AP R11 / R40 per class, overlap row, metric and difficulty of detections `dets` against labels `gts`
    (one ImageObjects per image, same order).

    ``metrics`` leaves out what the results cannot be scored on (``bbox`` needs their 2D boxes, which
    also give the minimum height of detections; ``bev``/``3d`` their 3D boxes); ``aos`` needs bbox.
    Returns {class: [{"overlaps": {metric: threshold}, "num_gt": [E, M, H], "R11": {metric: [E, M, H]},
    "R40": {...}}] per overlap row}; AOS appears as metric ``aos``.
    """
    unknown = [c for c in categories if c not in MIN_OVERLAPS]
    if unknown:
        raise InputError(f"KITTI object classes are {', '.join(MIN_OVERLAPS)}; got {', '.join(unknown)}")
    det_height = "bbox" in metrics
    images = [ImagePair(gt, det, {m: overlaps(gt, det, m) for m in metrics}) for gt, det in zip(gts, dets, strict=True)]
    out: dict[str, list[dict]] = {}
    for category in categories:
        rows = []
        for row in MIN_OVERLAPS[category]:
            result: dict = {"overlaps": dict(zip(METRICS, row, strict=True)), "num_gt": [], "R11": {}, "R40": {}}
            for metric, min_overlap in zip(METRICS, row, strict=True):
                if metric not in metrics:
                    continue
                curves = [class_curve(images, category, d, metric, min_overlap, det_height)
                          for d in range(len(DIFFICULTIES))]
                result["num_gt"] = [c.num_gt for c in curves]
                names = [(metric, False)] + ([("aos", True)] if metric == "bbox" and aos else [])
                for name, orientation in names:
                    for points in (11, 40):
                        result[f"R{points}"][name] = [c.ap(points, orientation) for c in curves]
            rows.append(result)
        out[category] = rows
    return out


def format_kitti_results(results: dict[str, list[dict]]) -> str:
    """The results in the layout OpenPCDet prints: per class and overlap row an ``AP@`` block (R11) and an
    ``AP_R40@`` block, one line per metric (bbox, bev, 3d with 4 decimals; aos with 2)."""
    lines = []
    labels = {"bbox": "bbox", "bev": "bev ", "3d": "3d  ", "aos": "aos "}
    for category, rows in results.items():
        for row in rows:
            heading = ", ".join(f"{row['overlaps'][m]:.2f}" for m in METRICS)
            for points, tag in ((11, "AP"), (40, "AP_R40")):
                lines.append(f"{category} {tag}@{heading}:")
                values = row[f"R{points}"]
                for metric in (m for m in labels if m in values):
                    digits = 2 if metric == "aos" else 4
                    lines.append(f"{labels[metric]} AP:" + ", ".join(f"{v:.{digits}f}" for v in values[metric]))
    return "\n".join(lines)
