"""Does a simulated world reward motion? Identity, GT-Ego and the True-Ego oracle at 1 s on its test drives.

For a simulate preset, simulates drives 1..`--drives` (the test drives of `spf2 reproduce --preset bench`:
the first by name; a drive is a pure function of the seed and its number, so these are the bench's own)
into a temporary folder in the KITTI raw layout, reads them back with the ingest reader (scans and oxts
poses, as the pipeline does) and, for every origin frame t0 (stride `--stride`) with M = 10 past and N = 10
future frames (1 s at 10 Hz), forecasts with Identity, GT-Ego (stages/baselines/methods.py) and the oracle
True-Ego (the last scan moved by the true future ego motion). Each forecast is projected onto the range map
`--range-map` and back, as the baseline stage does (`none`: raw points), and scored with the project's
Chamfer distance (mean form, m^2) against the raw future scan, as `spf2 evaluate` does with truth = points.

Reported per drive and overall (overall = mean over every scored (origin, step)):

- `identity_over_gt_ego`: Identity CD / GT-Ego CD over steps 1..10 (target >= 1.5; paper KITTI 1 s:
  12.82 / 5.47 = 2.34);
- `true_ego_over_identity_1_5`: True-Ego CD / Identity CD over steps 1..5 (target <= 0.8 overall, < 1 on
  every drive): how much of the change between scans ego motion explains;
- ego motion from the oxts poses: share of frames moving (speed > 0.5 m/s, central differences; target
  >= 0.8) and the speed distribution over moving frames;
- realism: oracle constant-velocity AADE at 1 s on the Car tracks, world frame (target 0.03-0.15 m) and
  ego-relative (target 0.037-0.15 m), from benchmarks/traffic_stats.py on the same written drives;
- with `--emd-points K` (> 0), the EMD (m) of each method over steps 1..N on K-point subsamples with the
  project's protocol (stages/geometry/emd.py: canonical order, independent streams) beside the protocol it
  replaced on 22 Dec (`coupled_emd`: both subsamples drawn with one stream in stored order), so the two say
  whether the world rewards motion on EMD too, and how much the old draws favoured the last scan.

    python benchmarks/motion_world.py --preset bench-world [--drives 4] [--stride 5] [--range-map tiny-32x512]
                                      [--emd-points 2048]

Writes JSON to stdout and benchmarks/results/motion_world_<preset>.json, and each drive's results to stderr as
soon as it is scored (a long run can be read as it goes).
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
from traffic_stats import MOVING_SPEED, cv_predictability, read_tracks

from stages.baselines.methods import MethodConfig, forecast_scans
from stages.evaluate.scan_metrics import row_seed
from stages.geometry.distances import chamfer_np
from stages.geometry.emd import emd, emd_exact, subsample
from stages.geometry.rangemap import PRESETS as RANGE_MAPS
from stages.geometry.rangemap import project, ring_indices, unproject
from stages.ingest.kitti_raw import KittiRawReader, discover_kitti_raw
from stages.simulate.config import preset_params
from stages.simulate.writer import prepare_root, simulate_and_write_drive

PAST = FUTURE = 10
"""M and N: 1 s at 10 Hz."""
NEAR_STEPS = 5
"""True-Ego / Identity is measured over steps 1..NEAR_STEPS (where ego motion should dominate)."""
METHODS = ("identity", "gt-ego", "true-ego")
PAPER_KITTI_1S = {"identity": 12.82, "gt-ego": 5.47}
"""The paper's Table 1, KITTI at 1 s, Chamfer distance (m^2)."""
SPEED_BINS = (0.5, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 20.0)
"""Edges (m/s) of the moving-speed histogram."""


def coupled_emd(pred: np.ndarray, true: np.ndarray, n_points: int, seed: int) -> float:
    """The EMD protocol before 22 Dec (the baseline of `--emd-points`): both clouds subsampled in stored order
    with generators of one seed, so clouds of similar size and order get matching draws."""
    n = min(n_points, len(pred), len(true))
    return emd_exact(subsample(pred, n, np.random.default_rng(seed)), subsample(true, n, np.random.default_rng(seed)))


def score_drive(reader: KittiRawReader, stride: int, spec_name: str, emd_points: int = 0) -> dict[str, dict]:
    """{"cd": {method: (origins, N) m^2}} of each method on one written drive, and with ``emd_points`` > 0
    "emd" and "emd_coupled" (m) alike; range map `spec_name` or `none`."""
    poses = reader.poses
    scans = [reader.read_points(i) for i in range(reader.num_frames)]
    spec = None if spec_name == "none" else RANGE_MAPS[spec_name]
    config = MethodConfig()
    metrics = ("cd", "emd", "emd_coupled") if emd_points else ("cd",)
    out: dict[str, dict[str, list[list[float]]]] = {k: {m: [] for m in METHODS} for k in metrics}
    for t0 in range(PAST - 1, len(scans) - FUTURE, stride):
        past = [s[:, :3].astype(np.float64) for s in scans[t0 - PAST + 1:t0 + 1]]
        rings = ring_indices(scans[t0]) if spec is not None and spec.mode == "ring" else None
        for method in METHODS:
            clouds = forecast_scans(method, past, poses[t0 - PAST + 1:t0 + 1], FUTURE, config,
                                    future_poses=poses[t0 + 1:t0 + FUTURE + 1])
            rows: dict[str, list[float]] = {k: [] for k in metrics}
            for step, cloud in enumerate(clouds, start=1):
                if spec is not None:
                    range_map, mask = project(np.asarray(cloud, np.float32), spec, rings)
                    cloud = unproject(range_map, mask, spec)
                pred, true = np.asarray(cloud, np.float64), scans[t0 + step][:, :3].astype(np.float64)
                rows["cd"].append(chamfer_np(pred, true, "mean"))
                if emd_points:
                    seed = row_seed(0, reader.name, t0, step)
                    rows["emd"].append(emd(pred, true, emd_points, seed))
                    rows["emd_coupled"].append(coupled_emd(pred, true, emd_points, seed))
            for k in metrics:
                out[k][method].append(rows[k])
    return {k: {m: np.array(v) for m, v in by_method.items()} for k, by_method in out.items()}


def ego_speeds(poses: np.ndarray, period: float) -> np.ndarray:
    """Planar speed (F-2,) m/s of the sensor at the inner frames (central differences of the poses)."""
    xy = poses[:, :2, 3]
    return np.linalg.norm(xy[2:] - xy[:-2], axis=1) / (2.0 * period)


def speed_summary(speed: np.ndarray) -> dict:
    """Moving share and the distribution of the moving speeds (m/s)."""
    moving = speed[speed > MOVING_SPEED]
    out: dict = {"frames": int(speed.size), "moving_share": float(np.mean(speed > MOVING_SPEED))}
    if moving.size:
        counts, _ = np.histogram(moving, bins=SPEED_BINS)
        out |= {"moving_mean": float(moving.mean()),
                "moving_p10_p50_p90": [float(np.percentile(moving, q)) for q in (10, 50, 90)],
                "moving_histogram": {f"{a:g}-{b:g}": int(c) for a, b, c in zip(SPEED_BINS, SPEED_BINS[1:], counts,
                                                                               strict=False)}}
    return out


def ratios(cd: dict[str, np.ndarray]) -> dict:
    """Mean CD per method over steps 1..N and 1..NEAR_STEPS, and the two target ratios."""
    full = {m: float(v.mean()) for m, v in cd.items()}
    near = {m: float(v[:, :NEAR_STEPS].mean()) for m, v in cd.items()}
    return {"cd_1s": full, f"cd_steps_1_{NEAR_STEPS}": near,
            "identity_over_gt_ego": full["identity"] / full["gt-ego"],
            f"true_ego_over_identity_1_{NEAR_STEPS}": near["true-ego"] / near["identity"],
            "windows": len(cd["identity"])}


def emd_summary(emds: dict[str, dict[str, np.ndarray]]) -> dict:
    """Mean EMD (m) per method over steps 1..N under both protocols, and Identity / True-Ego under each."""
    out: dict = {}
    for key, by_method in emds.items():
        means = {m: float(v.mean()) for m, v in by_method.items()}
        out[key] = means | {"identity_over_true_ego": means["identity"] / means["true-ego"]}
    return out


def measure(preset: str, drives: int, frames: int | None, seed: int, stride: int, range_map: str,
            emd_points: int = 0) -> dict:
    """Write the drives to a temporary folder, score them and measure their motion and realism."""
    params = preset_params(preset, seed).model_copy(update={"drives": drives})
    if frames:
        params = params.model_copy(update={"frames_per_drive": frames})
    work = Path(tempfile.mkdtemp(prefix="motion-world-"))
    try:
        prepare_root(work, params)
        for number in range(1, drives + 1):
            simulate_and_write_drive(params, number, work)
        per_drive, all_cd, all_speed, tracks = {}, {m: [] for m in METHODS}, [], []
        all_emd: dict[str, dict[str, list[np.ndarray]]] = {}
        for reader in discover_kitti_raw(work):
            scores = score_drive(reader, stride, range_map, emd_points)
            cd = scores["cd"]
            for key in ("emd", "emd_coupled"):
                for m, v in scores.get(key, {}).items():
                    all_emd.setdefault(key, {}).setdefault(m, []).append(v)
            drive_tracks, poses, period = read_tracks(reader)
            tracks += drive_tracks
            speed = ego_speeds(poses, period)
            all_speed.append(speed)
            per_drive[reader.name] = ratios(cd) | {"ego": speed_summary(speed)}
            if emd_points:
                per_drive[reader.name]["emd_1s"] = emd_summary({k: scores[k] for k in ("emd", "emd_coupled")})
            print(json.dumps({reader.name: per_drive[reader.name]}), file=sys.stderr, flush=True)
            for m in METHODS:
                all_cd[m].append(cd[m])
        overall = ratios({m: np.concatenate(v) for m, v in all_cd.items()})
        if all_emd:
            overall["emd_1s"] = emd_summary({k: {m: np.concatenate(v) for m, v in d.items()} for k, d in all_emd.items()})
        cv_car = cv_predictability(tracks, ("Car",))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    true_ego_key = f"true_ego_over_identity_1_{NEAR_STEPS}"
    ego = speed_summary(np.concatenate(all_speed))
    world_aade = cv_car["world"]["aade"] if cv_car["world"] else None
    relative_aade = cv_car["ego-relative"]["aade"] if cv_car["ego-relative"] else None
    targets = {
        "identity_over_gt_ego >= 1.5": overall["identity_over_gt_ego"] >= 1.5,
        f"{true_ego_key} <= 0.8 overall": overall[true_ego_key] <= 0.8,
        f"{true_ego_key} < 1 on every drive": all(d[true_ego_key] < 1.0 for d in per_drive.values()),
        "ego moving share >= 0.8": ego["moving_share"] >= 0.8,
        "Car CV AADE world 0.03-0.15 m": world_aade is not None and 0.03 <= world_aade <= 0.15,
        "Car CV AADE ego-relative 0.037-0.15 m": relative_aade is not None and 0.037 <= relative_aade <= 0.15,
    }
    return {"preset": preset, "seed": seed, "drives": drives, "frames_per_drive": params.frames_per_drive,
            "sensor": params.sensor.name, "range_map": range_map, "origin_stride": stride, "emd_points": emd_points,
            "overall": overall | {"ego": ego, "cv_car": cv_car}, "per_drive": per_drive,
            "paper_kitti_1s": PAPER_KITTI_1S | {"identity_over_gt_ego": PAPER_KITTI_1S["identity"]
                                                / PAPER_KITTI_1S["gt-ego"]},
            "targets_met": targets}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="bench-world")
    parser.add_argument("--drives", type=int, default=4, help="drives 1..K (bench: the 4 test drives)")
    parser.add_argument("--frames", type=int, default=None, help="frames per drive (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stride", type=int, default=5, help="frames between scored origins")
    parser.add_argument("--range-map", default="tiny-32x512", help="range map of the forecasts, or none")
    parser.add_argument("--emd-points", type=int, default=0,
                        help="also the EMD on subsamples of this many points, both protocols (0: none)")
    args = parser.parse_args()
    result = measure(args.preset, args.drives, args.frames, args.seed, args.stride, args.range_map,
                     args.emd_points)
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / f"motion_world_{args.preset}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
