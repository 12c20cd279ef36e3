"""How accurate is the ego motion that ICP estimates between adjacent scans? Point-to-point (the paper's ICP,
Align-ICP's and the SPFNet base's default) against point-to-plane, each on whole scans and on their non-ground
points, against the true motion of the simulator's poses.

Data: `bench-world` drives `--first`.. (seed 0; `bench`'s test drives 1-4 are refused), read from `--raw` (a
KITTI raw root holding them, e.g. a store's `_raw` folder) or simulated into a temporary folder. Every adjacent
pair of every drive is registered as `stages.geometry.ego_warp.adjacent_motions` does (each pair started from the
previous pair's estimate, `RegistrationConfig` defaults: voxel 0.3 m, 1.5 m correspondences, 50 iterations).
Errors per pair: translation error |t_est - t_true| (m), signed error of its length |t_est| - |t_true| (m), and
yaw error (degrees); the wall time per registration. Baseline in the same run: point-to-point on whole scans.

    python benchmarks/ego_icp.py [--raw DIR] [--first 5] [--drives 2]

Writes JSON to stdout and benchmarks/results/ego_icp.json.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import time
from pathlib import Path

import numpy as np
from forecast_detectability import readers

from stages.baselines.motion import relative_motions
from stages.geometry.ground import GroundConfig, ground_mask
from stages.geometry.registration import RegistrationConfig, register

RESULTS = Path(__file__).parent / "results"
VARIANTS = {
    "point-to-point": ("point-to-point", False),
    "point-to-point, non-ground": ("point-to-point", True),
    "point-to-plane": ("point-to-plane", False),
    "point-to-plane, non-ground": ("point-to-plane", True),
}
"""name: (objective, register only the points off the ground plane)."""


def yaw(motion: np.ndarray) -> float:
    """Heading change (radians) of a rigid motion (4, 4)."""
    return float(np.arctan2(motion[1, 0], motion[0, 0]))


def pair_errors(scans: list[np.ndarray], truth: np.ndarray, objective: str, non_ground: bool) -> np.ndarray:
    """(F-1, 4): translation error (m), signed length error (m), yaw error (deg), seconds, per adjacent pair."""
    config = RegistrationConfig(objective=objective)
    if non_ground:
        scans = [s[~ground_mask(s, GroundConfig())] for s in scans]
    rows, guess = [], np.eye(4)
    for i, true in enumerate(truth):
        started = time.perf_counter()
        guess = register(scans[i], scans[i + 1], config, guess)
        seconds = time.perf_counter() - started
        rows.append([np.linalg.norm(guess[:3, 3] - true[:3, 3]),
                     np.linalg.norm(guess[:3, 3]) - np.linalg.norm(true[:3, 3]),
                     np.degrees(yaw(guess) - yaw(true)), seconds])
    return np.array(rows)


def summary(errors: np.ndarray, speed: float) -> dict:
    """Mean and p90 of the errors of every pair, and the signed length error relative to the mean true step."""
    return {"translation_error_m_mean": round(float(errors[:, 0].mean()), 4),
            "translation_error_m_p90": round(float(np.percentile(errors[:, 0], 90)), 4),
            "length_error_m_mean": round(float(errors[:, 1].mean()), 4),
            "length_error_relative": round(float(errors[:, 1].mean() / speed), 4),
            "yaw_error_deg_abs_mean": round(float(np.abs(errors[:, 2]).mean()), 4),
            "seconds_per_pair": round(float(errors[:, 3].mean()), 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--raw", default=None, help="KITTI raw root holding the drives (default: simulate them)")
    parser.add_argument("--first", type=int, default=5)
    parser.add_argument("--drives", type=int, default=2)
    args = parser.parse_args()
    if args.first <= 4:
        parser.error("drives 1-4 are bench's test drives: measure on others (--first 5 or later)")
    import tempfile

    errors: dict[str, list[np.ndarray]] = {name: [] for name in VARIANTS}
    steps, names = [], []
    for reader in readers(args.raw, args.first, args.drives, Path(tempfile.mkdtemp(prefix="ego-icp-"))):
        names.append(reader.name)
        scans = [reader.read_points(i)[:, :3].astype(np.float64) for i in range(reader.num_frames)]
        truth = relative_motions(reader.poses)
        steps.append(np.linalg.norm(truth[:, :3, 3], axis=1))
        for name, (objective, non_ground) in VARIANTS.items():
            errors[name].append(pair_errors(scans, truth, objective, non_ground))
    speed = float(np.concatenate(steps).mean())
    result = {"drives": names, "pairs": int(sum(len(s) for s in steps)), "true_step_m_mean": round(speed, 4),
              "variants": {name: summary(np.concatenate(e), speed) for name, e in errors.items()}}
    base = result["variants"]["point-to-point"]
    result["ratios_to_point_to_point"] = {
        name: {"translation_error": round(v["translation_error_m_mean"] / base["translation_error_m_mean"], 3),
               "seconds_per_pair": round(v["seconds_per_pair"] / base["seconds_per_pair"], 3)}
        for name, v in result["variants"].items()}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "ego_icp.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
