"""Benchmark: tracker frames per second (tracking only, one core) and trajectory evaluation time.

Tracker: a long synthetic sequence of 10-30 detections per frame (objects entering and leaving,
0.1 m noise, 5 % misses, false positives). Baseline in the same run: the same tracker with the
association's IoU matrix computed pair by pair in Python (as AB3DMOT does). Evaluation: 1,000
samples of 20 GT and 20 predicted trajectories, N = 30 steps, K = 1 and K = 20.

Writes JSON to stdout and benchmarks/results/track.json.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import json
import time
from pathlib import Path

import numpy as np

from schemas.trajectories import trajectories_table
from stages.evaluate.trajectory_metrics import evaluate_trajectories
from stages.geometry.boxes import bev_intersection_pairs
from stages.track import tracker as tracker_module
from stages.track.tracker import Tracker, TrackerConfig

NUM_FRAMES = 3000


def synthetic_sequence(num_frames: int, seed: int = 0) -> list[np.ndarray]:
    """Per-frame detections (n_f, 7) with 10-30 boxes: objects on straight paths entering/leaving."""
    rng = np.random.default_rng(seed)
    objects: list[list[float]] = []  # x, y, vx, vy, frames left
    frames = []
    for _ in range(num_frames):
        target = 20 + 8 * np.sin(len(frames) / 200.0)
        while len(objects) < target:
            yaw = rng.uniform(-np.pi, np.pi)
            speed = rng.uniform(0, 1.5)
            objects.append(
                [
                    rng.uniform(-40, 40),
                    rng.uniform(-40, 40),
                    speed * np.cos(yaw),
                    speed * np.sin(yaw),
                    rng.integers(20, 200),
                ]
            )
        objects = [o for o in objects if o[4] > 0]
        dets = []
        for o in objects:
            o[0] += o[2]
            o[1] += o[3]
            o[4] -= 1
            if rng.random() > 0.05:
                yaw = np.arctan2(o[3], o[2]) + rng.normal(0, 0.05)
                dets.append([o[0] + rng.normal(0, 0.1), o[1] + rng.normal(0, 0.1), 0.0, 4.0, 1.8, 1.5, yaw])
        for _ in range(rng.integers(0, 3)):
            dets.append([rng.uniform(-40, 40), rng.uniform(-40, 40), 0.0, 4.0, 1.8, 1.5, rng.uniform(-3, 3)])
        frames.append(np.array(dets[:30]).reshape(-1, 7))
    return frames


def pairwise_loop_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Baseline IoU matrix: one pair at a time (per-object Python overhead, like AB3DMOT)."""
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            inter_area = bev_intersection_pairs(a[i : i + 1], b[j : j + 1])[0]
            top = min(a[i, 2] + a[i, 5] / 2, b[j, 2] + b[j, 5] / 2)
            bottom = max(a[i, 2] - a[i, 5] / 2, b[j, 2] - b[j, 5] / 2)
            inter = inter_area * max(top - bottom, 0.0)
            out[i, j] = inter / (np.prod(a[i, 3:6]) + np.prod(b[j, 3:6]) - inter)
    return out


def time_tracker(frames: list[np.ndarray], iou=None) -> dict:
    """Run one tracker over all frames; frames per second and id count."""
    original = tracker_module.iou_3d
    if iou is not None:
        tracker_module.iou_3d = iou
    try:
        tracker = Tracker(TrackerConfig())
        start = time.perf_counter()
        for dets in frames:
            tracker.update(dets)
        seconds = time.perf_counter() - start
    finally:
        tracker_module.iou_3d = original
    return {
        "frames": len(frames),
        "seconds": seconds,
        "fps": len(frames) / seconds,
        "ids": tracker.ids_issued,
    }


def evaluation_tables(num_samples: int, modes: int, seed: int = 0):
    """GT and prediction tables of num_samples samples, 20 objects each, N = 30 steps."""
    rng = np.random.default_rng(seed)
    n, objs = 30, 20
    start = rng.uniform(-40, 40, (num_samples, objs, 1, 2))
    vel = rng.uniform(-1, 1, (num_samples, objs, 1, 2))
    gt = start + vel * np.arange(1, n + 1)[None, None, :, None]  # (S, O, N, 2)
    pred = gt[:, :, None] + rng.normal(0, 0.5, (num_samples, objs, modes, n, 2))
    samples = np.repeat([f"s{i}" for i in range(num_samples)], objs * n)
    gt_table = trajectories_table(
        n,
        samples,
        np.tile(np.repeat(np.arange(objs), n), num_samples),
        np.tile(np.arange(1, n + 1), num_samples * objs),
        gt.reshape(-1, 2),
    )
    samples = np.repeat([f"s{i}" for i in range(num_samples)], objs * modes * n)
    pred_table = trajectories_table(
        n,
        samples,
        np.tile(np.repeat(np.arange(objs), modes * n), num_samples),
        np.tile(np.arange(1, n + 1), num_samples * objs * modes),
        pred.reshape(-1, 2),
        modes=np.tile(np.repeat(np.arange(modes), n), num_samples * objs),
    )
    return gt_table, pred_table


def time_evaluation(num_samples: int = 1000) -> dict:
    """Seconds to evaluate num_samples samples with K = 1 and K = 20 predictions."""
    out = {}
    for k in (1, 20):
        gt, pred = evaluation_tables(num_samples, k)
        start = time.perf_counter()
        report = evaluate_trajectories(gt, {"m": pred})
        out[f"k{k}"] = {
            "samples": num_samples,
            "seconds": time.perf_counter() - start,
            "aade": report.methods["m"].aade,
            "max_recall": report.methods["m"].max_recall,
        }
    return out


def main() -> None:
    frames = synthetic_sequence(NUM_FRAMES)
    per_frame = [f.shape[0] for f in frames]
    fast = time_tracker(frames)
    baseline = time_tracker(frames[:60], pairwise_loop_iou)
    result = {
        "detections_per_frame": {
            "min": int(min(per_frame)),
            "mean": float(np.mean(per_frame)),
            "max": int(max(per_frame)),
        },
        "tracker_vectorized": fast,
        "tracker_baseline_pairwise_iou": baseline,
        "speedup_vs_baseline": fast["fps"] / baseline["fps"],
        "goal_fps": 400,
        "fps_over_goal": fast["fps"] / 400,
        "evaluation_1000_samples": time_evaluation(1000),
    }
    text = json.dumps(result, indent=2)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "track.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
