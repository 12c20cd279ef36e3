"""Can a detector find the cars in a forecast scan? Clustering AP|R40 BEV Car @0.5 per forecast step of the
baselines' range-map forecasts, beside the real scans and the real scans seen through the range map.

Issue 19 asks for forecasts on which clustering AP at 0.5 s is at least half the real-scan AP. This says how far
each way of forecasting can go, without training anything: the real future scan (raw, the ceiling), the real
future scan projected onto the range map and back (what any range-map forecaster can reach at best), and the
baselines' forecasts as the forecast stage makes them (projected onto the range map, Align-ICP+fill with the
last scan's pixels in the warp's holes; stages/baselines/stage.py `window_maps`). A rigid ego warp moves
parked cars right and leaves moving ones where they were; SceneFlow also moves the clusters it finds moving.

Data: `bench-world` drives `--first`.. (seed 0; `bench`'s test drives are 1-4 and are refused, so nothing is
chosen on them), read from `--raw` (a KITTI raw root holding them, e.g. a store's `_raw` folder) or simulated
into a temporary folder. Windows of M = N = 10 frames every `--stride` origins. Detector: the clustering
detector as `bench` runs it (stages/detect/clustering.py defaults); scoring: the pipeline's (area +-40 m, true
boxes with fewer than 5 points of the real scan ignored; stages/evaluate/detection_metrics.py), truth the
boxes of frame t0 + k in its sensor frame. Baseline in the same run: the real scans.

    python benchmarks/forecast_detectability.py [--raw DIR] [--first 5] [--drives 4] [--stride 5]
                                                [--methods real,real-rangemap,identity,...]

Writes JSON to stdout and benchmarks/results/forecast_detectability.json, and each drive's AP by step to stderr
as soon as it is scored.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from stages.baselines.methods import MethodConfig
from stages.baselines.stage import window_maps
from stages.detect.clustering import ClusteringDetector
from stages.evaluate.detection_metrics import EvalArea, EvaluatedFrame, average_precision, evaluated_frame
from stages.evaluate.detection_report import DetectionEvalParams
from stages.geometry.rangemap import PRESETS as RANGE_MAPS
from stages.geometry.rangemap import RangeMapSpec, project, ring_indices, unproject
from stages.ingest.kitti_raw import KittiRawReader, discover_kitti_raw
from stages.simulate.config import preset_params
from stages.simulate.writer import prepare_root, simulate_and_write_drive

RESULTS = Path(__file__).parent / "results"
PAST = FUTURE = 10
"""M and N: 1 s at 10 Hz, as `bench`."""
TEST_DRIVES = 4
"""`bench`'s test drives are drives 1..TEST_DRIVES: never scored here."""
REAL = ("real", "real-rangemap")
"""The real future scan, raw and through the range map (not forecasts: the ceilings)."""
METHODS = (*REAL, "identity", "gt-ego", "align-icp", "align-icp-plane", "align-icp-fill", "align-icp-plane-fill",
           "align-icp-plane-ground", "sceneflow", "true-ego")


def range_map_cloud(cloud: np.ndarray, spec: RangeMapSpec, rings: np.ndarray | None) -> np.ndarray:
    """A cloud (K, 3) m seen through the range map: projected and unprojected (one point per valid pixel)."""
    return unproject(*project(np.asarray(cloud, np.float32), spec, rings), spec)


def window_clouds(method: str, scans: list[np.ndarray], poses: np.ndarray, t0: int, spec: RangeMapSpec
                  ) -> list[np.ndarray]:
    """The N clouds (K, 3) m that ``method`` gives for the window ending at frame t0, in the future sensor frames."""
    future = [scans[t0 + k][:, :3] for k in range(1, FUTURE + 1)]
    if method == "real":
        return future
    if method == "real-rangemap":
        return [range_map_cloud(cloud, spec, ring_indices(cloud) if spec.mode == "ring" else None) for cloud in future]
    past = [s[:, :3].astype(np.float64) for s in scans[t0 - PAST + 1:t0 + 1]]
    ranges, valid = window_maps(method, past, poses[t0 - PAST + 1:t0 + 1], poses[t0 + 1:t0 + FUTURE + 1], spec,
                                MethodConfig())
    return [unproject(r, v, spec) for r, v in zip(ranges, valid, strict=True)]


def score_drive(reader: KittiRawReader, methods: tuple[str, ...], stride: int, spec: RangeMapSpec, area: EvalArea,
                detector: ClusteringDetector) -> dict[str, list[list[EvaluatedFrame]]]:
    """{method: per step k = 1..N, the EvaluatedFrames of every origin} of one drive."""
    scans = [reader.read_points(i) for i in range(reader.num_frames)]
    boxes = reader.read_boxes()
    out: dict[str, list[list[EvaluatedFrame]]] = {m: [[] for _ in range(FUTURE)] for m in methods}
    origins = range(PAST - 1, len(scans) - FUTURE, stride)
    for t0 in tqdm(origins, desc=reader.name, unit="origin", file=sys.stderr):
        for method in methods:
            for k, cloud in enumerate(window_clouds(method, scans, reader.poses, t0, spec), start=1):
                rows = boxes.frame == t0 + k
                found = detector.detect(cloud)
                out[method][k - 1].append(evaluated_frame(
                    boxes.boxes[rows], boxes.category[rows], scans[t0 + k][:, :3], found.boxes,
                    np.asarray(found.categories, dtype=str), found.scores, area))
    return out


def ap_by_step(frames: list[list[EvaluatedFrame]]) -> dict:
    """AP|R40 BEV Car @0.5 (percent) per step, at 0.5 s and 1 s, and over every step; with the true boxes scored."""
    per_step = [average_precision(step, "Car", 0.5, "bev") for step in frames]
    every = average_precision([f for step in frames for f in step], "Car", 0.5, "bev")
    return {"ap_by_step": [round(r.ap, 2) for r in per_step], "ap_0.5s": round(per_step[4].ap, 2),
            "ap_1s": round(per_step[-1].ap, 2), "ap_all_steps": round(every.ap, 2), "true_boxes": every.num_gt}


def readers(raw: str | None, first: int, drives: int, work: Path) -> list[KittiRawReader]:
    """Readers of drives first..first+drives-1: from ``raw`` when given, else simulated into ``work``."""
    wanted = {f"drive_{n:04d}" for n in range(first, first + drives)}
    if raw is None:
        params = preset_params("bench-world", 0)
        prepare_root(work, params)
        for number in range(first, first + drives):
            simulate_and_write_drive(params, number, work)
    found = [r for r in discover_kitti_raw(raw or work) if any(w in r.name for w in wanted)]
    if len(found) != drives:
        raise SystemExit(f"{raw or work}: found {len(found)} of drives {first}..{first + drives - 1}")
    return found


def measure(raw: str | None, first: int, drives: int, stride: int, methods: tuple[str, ...], range_map: str) -> dict:
    """AP per step of every method over the drives' windows."""
    if first <= TEST_DRIVES:
        raise SystemExit(f"--first {first}: drives 1-{TEST_DRIVES} are bench's test drives; choose on others")
    spec = RANGE_MAPS[range_map]
    params = DetectionEvalParams()
    area = EvalArea(x_range=params.x_range, y_range=params.y_range, min_points=params.min_points)
    detector = ClusteringDetector()
    work = Path(tempfile.mkdtemp(prefix="detectability-"))
    try:
        frames: dict[str, list[list[EvaluatedFrame]]] = {m: [[] for _ in range(FUTURE)] for m in methods}
        names = []
        for reader in readers(raw, first, drives, work):
            names.append(reader.name)
            drive = score_drive(reader, methods, stride, spec, area, detector)
            print(json.dumps({reader.name: {m: ap_by_step(f)["ap_by_step"] for m, f in drive.items()}}),
                  file=sys.stderr, flush=True)
            for method, steps in drive.items():
                for k, step in enumerate(steps):
                    frames[method][k] += step
    finally:
        shutil.rmtree(work, ignore_errors=True)
    scores = {m: ap_by_step(f) for m, f in frames.items()}
    real = scores.get("real", {}).get("ap_0.5s")
    half = {m: bool(s["ap_0.5s"] >= 0.5 * real) for m, s in scores.items() if real is not None and m not in REAL}
    return {"drives": names, "range_map": range_map, "origin_stride": stride, "windows_per_step": len(frames[methods[0]][0]),
            "metric": "AP|R40 BEV Car @0.5 (%), clustering detector, area +-40 m, min 5 points", "methods": scores,
            "at_least_half_the_real_ap_at_0.5s": half}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--raw", default=None, help="KITTI raw root holding the drives (default: simulate them)")
    parser.add_argument("--first", type=int, default=5)
    parser.add_argument("--drives", type=int, default=4)
    parser.add_argument("--stride", type=int, default=5)
    parser.add_argument("--range-map", default="tiny-32x512")
    parser.add_argument("--methods", default=",".join(METHODS))
    args = parser.parse_args()
    methods = tuple(m for m in args.methods.split(",") if m)
    result = measure(args.raw, args.first, args.drives, args.stride, methods, args.range_map)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "forecast_detectability.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
