"""3D multi-object tracking metrics: CLEAR-MOT (via motmetrics) and AB3DMOT's sAMOTA / AMOTA / AMOTP.

Matching distance is 1 - 3D IoU (rotated, stages.geometry.boxes); a ground-truth box and a tracker
box can match only when their IoU is at least ``min_iou`` (AB3DMOT: 0.25). motmetrics accumulates
the CLEAR-MOT events per frame (Hungarian matching that keeps last frame's matches when still
valid, identity switches, misses, false positives).

- MOTA = 1 - (FN + FP + IDSW) / num_gt; MOTP = mean 3D IoU of the matches (AB3DMOT's convention,
  higher is better; motmetrics' own MOTP is the mean distance 1 - IoU).
- sAMOTA / AMOTA / AMOTP (Weng et al., AB3DMOT, 2020): over L recall levels r = 1/L .. 1 (L = 40),
  keep only tracker boxes scoring at least the score at which recall r is reached (the k-th highest
  score among the true positives of the unthresholded run, k = ceil(r * num_gt)) and rerun the
  evaluation; sMOTA_r = max(0, 1 - (FN + FP + IDSW - (1 - r) num_gt) / (r num_gt)),
  clipped to at most 1 as in AB3DMOT's code. Each is the mean
  over the L levels of sMOTA_r, MOTA_r, MOTP_r; a level the tracker never reaches adds 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from stages.core.errors import InputError
from stages.geometry.boxes import check_boxes, iou_3d

if TYPE_CHECKING:
    import motmetrics as mm

MIN_IOU = 0.25
NUM_RECALLS = 40


@dataclass(frozen=True)
class TrackedBoxes:
    """Boxes of one sequence with identities, one row per (frame, object) (R rows).

    frames (R,) int; ids (R,) int; boxes (R, 7) x y z l w h yaw in each frame's sensor frame;
    scores (R,) (1 for ground truth).
    """

    frames: np.ndarray
    ids: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray

    @staticmethod
    def of(frames, ids, boxes, scores=None) -> TrackedBoxes:
        """Validated arrays: frames/ids (R,) int64, boxes (R, 7) float64, scores (R,) (default 1)."""
        boxes = check_boxes(boxes)
        count = boxes.shape[0]
        scores = np.ones(count) if scores is None else np.asarray(scores, np.float64).reshape(count)
        return TrackedBoxes(
            np.asarray(frames, np.int64).reshape(count), np.asarray(ids, np.int64).reshape(count), boxes, scores
        )


@dataclass(frozen=True)
class _Frame:
    """One frame of a sequence: GT ids (G,), tracker ids (H,), tracker scores (H,), distances (G, H)."""

    gt_ids: np.ndarray
    hyp_ids: np.ndarray
    hyp_scores: np.ndarray
    distance: np.ndarray


def _frames(gt: TrackedBoxes, hyp: TrackedBoxes, min_iou: float) -> list[_Frame]:
    """Per frame (union of both sides' frames, sorted) the ids and the 1 - IoU distances, NaN below min_iou."""
    out = []
    for frame in np.union1d(gt.frames, hyp.frames):
        g, h = gt.frames == frame, hyp.frames == frame
        iou = iou_3d(gt.boxes[g], hyp.boxes[h])
        out.append(_Frame(gt.ids[g], hyp.ids[h], hyp.scores[h], np.where(iou >= min_iou, 1.0 - iou, np.nan)))
    return out


def _accumulate(frames: list[_Frame], threshold: float) -> mm.MOTAccumulator:
    """motmetrics events of a sequence, keeping tracker boxes scoring at least ``threshold``."""
    import motmetrics as mm  # with pandas, imported when scoring, not when the command line starts

    acc = mm.MOTAccumulator(auto_id=False)
    for index, frame in enumerate(frames):
        keep = frame.hyp_scores >= threshold
        acc.update(frame.gt_ids.tolist(), frame.hyp_ids[keep].tolist(), frame.distance[:, keep], frameid=index)
    return acc


def _counts(accumulators: list[mm.MOTAccumulator]) -> dict[str, float]:
    """Pooled CLEAR-MOT counts of several sequences: num_gt, matches, FP, FN, IDSW, sum of match IoUs, TP scores."""
    counts = {"num_gt": 0, "num_matches": 0, "fp": 0, "fn": 0, "idsw": 0, "iou_sum": 0.0}
    for acc in accumulators:
        events = acc.mot_events
        kinds = events["Type"]
        counts["num_gt"] += int(kinds.isin(["MATCH", "SWITCH", "MISS"]).sum())
        matched = kinds.isin(["MATCH", "SWITCH"])
        counts["num_matches"] += int(matched.sum())
        counts["fp"] += int((kinds == "FP").sum())
        counts["fn"] += int((kinds == "MISS").sum())
        counts["idsw"] += int((kinds == "SWITCH").sum())
        counts["iou_sum"] += float((1.0 - events.loc[matched, "D"]).sum())
    return counts


def clear_mot_summary(counts: dict[str, float]) -> dict[str, float]:
    """MOTA, MOTP (mean IoU), recall, precision and the raw counts from pooled counts."""
    num_gt, tp, fp = counts["num_gt"], counts["num_matches"], counts["fp"]
    return {
        "mota": 1.0 - (counts["fn"] + fp + counts["idsw"]) / num_gt if num_gt else float("nan"),
        "motp": counts["iou_sum"] / tp if tp else float("nan"),
        "recall": tp / num_gt if num_gt else float("nan"),
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "idsw": int(counts["idsw"]),
        "fp": int(fp),
        "fn": int(counts["fn"]),
        "num_gt": int(num_gt),
        "num_matches": int(tp),
    }


def _matched_scores(frames_per_seq: list[list[_Frame]], accumulators: list[mm.MOTAccumulator]) -> np.ndarray:
    """Scores (T,) of the tracker boxes matched to a ground-truth box (true positives)."""
    scores = []
    for frames, acc in zip(frames_per_seq, accumulators, strict=True):
        events = acc.mot_events
        matched = events[events["Type"].isin(["MATCH", "SWITCH"])]
        for (frame_index, _), hyp_id in zip(matched.index, matched["HId"], strict=True):
            frame = frames[frame_index]
            scores.append(frame.hyp_scores[np.flatnonzero(frame.hyp_ids == hyp_id)[0]])
    return np.sort(np.asarray(scores, np.float64))[::-1]


def evaluate_tracking(
    sequences: dict[str, tuple[TrackedBoxes, TrackedBoxes]], min_iou: float = MIN_IOU, num_recalls: int = NUM_RECALLS
) -> dict:
    """CLEAR-MOT and sAMOTA / AMOTA / AMOTP of tracker output pooled over sequences.

    ``sequences``: name -> (ground truth, tracker output), boxes in the same frame per frame index.
    Returns {"clear_mot": summary at no score threshold, "samota", "amota", "amotp",
    "curve": [(recall level, score threshold, sMOTA, MOTA, MOTP)] for the levels reached, "min_iou"}.
    InputError unless 0 < min_iou <= 1 and num_recalls >= 1.
    """
    if not 0.0 < min_iou <= 1.0 or num_recalls < 1:
        raise InputError(f"min_iou must be in (0, 1] and num_recalls >= 1 (got {min_iou}, {num_recalls})")
    frames = [_frames(gt, hyp, min_iou) for gt, hyp in sequences.values()]
    base = [_accumulate(f, -np.inf) for f in frames]
    counts = _counts(base)
    num_gt = counts["num_gt"]
    tp_scores = _matched_scores(frames, base)
    curve = []
    for level in range(1, num_recalls + 1):
        recall = level / num_recalls
        needed = math.ceil(recall * num_gt - 1e-9)
        if num_gt == 0 or needed > tp_scores.size:
            break
        threshold = float(tp_scores[needed - 1])
        at = clear_mot_summary(_counts([_accumulate(f, threshold) for f in frames]))
        errors = at["fn"] + at["fp"] + at["idsw"]
        smota = min(1.0, max(0.0, 1.0 - (errors - (1.0 - recall) * num_gt) / (recall * num_gt)))
        curve.append((recall, threshold, smota, at["mota"], at["motp"]))
    total = float(num_recalls)
    return {
        "clear_mot": clear_mot_summary(counts),
        "samota": sum(c[2] for c in curve) / total,
        "amota": sum(c[3] for c in curve) / total,
        "amotp": sum(c[4] for c in curve) / total,
        "curve": curve,
        "min_iou": min_iou,
        "num_recalls": num_recalls,
    }
