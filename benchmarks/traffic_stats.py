"""Traffic statistics and trajectory predictability of drives in the KITTI raw layout (simulated or real).

For every labelled track (tracklet_labels.xml) mapped to the world with the oxts poses, per class (Car,
Cyclist, Pedestrian) and for the ego car: share of moving samples (speed > 0.5 m/s), speed mean / p95 over
moving samples, |acceleration| p50 / p95 (magnitude of the planar acceleration vector, longitudinal and
lateral, from second differences) and |yaw rate| p95 over moving samples.

Predictability: oracle constant velocity on the ground-truth tracks, velocity from frames t0-2 and t0,
N = 10 future steps, scored with the project's AADE/AFDE (stages/evaluate/trajectory_metrics.py: gated
Hungarian matching per sample, ADE over recall, 40 levels), every origin frame t0 of every drive, tracks
present at t0-2, t0 and all N future frames. Two frames:

- world: positions in the world frame (equivalently in the t0 sensor frame: ego motion compensated);
- ego-relative: each position in its own frame's sensor frame (no ego compensation), the statistic
  measured on the KITTI tracking val labels in issue 10 (0.075 m AADE at 1 s).

    python benchmarks/traffic_stats.py --preset kitti-like --drives 2 [--frames 300] [--raw DIR]
                                       [--labels range --label-range 50]

Simulated drives are labelled as the simulator writes them (`--labels raycast`, the default: scans are
ray cast and an object is labelled from the first to the last frame with a recorded point of it), or,
without ray casting (`--labels range`: no scans, a fraction of the CPU), from the first to the last frame
where its centre is within `--label-range` metres of the sensor.

Writes JSON to stdout and benchmarks/results/traffic_stats_<preset>.json plus a Markdown table.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from stages.evaluate.trajectory_metrics import evaluate_trajectories
from stages.geometry.boxes import boxes_to_frame, wrap_angle
from stages.ingest.kitti_raw import KittiRawReader, discover_kitti_raw
from stages.simulate.config import SimulateParams, preset_params
from stages.simulate.drive import World, build_world, labelled_objects
from stages.simulate.writer import drive_folder_name, prepare_root, simulate_and_write_drive

CLASSES = ("Car", "Cyclist", "Pedestrian")
MOVING_SPEED = 0.5
"""A sample moves when its speed exceeds this (m/s)."""
PAST_GAP, HORIZON = 2, 10
"""Constant velocity from frames t0-2 and t0; N future frames (1 s at 10 Hz)."""


@dataclass(frozen=True)
class Track:
    """One labelled object of a drive (frame period `period` s): category, frames (n,) consecutive, world xy
    (n,2) and yaw (n,), xy in each frame's own sensor frame (n,2)."""

    drive: str
    period: float
    track_id: int
    category: str
    frames: np.ndarray
    world_xy: np.ndarray
    world_yaw: np.ndarray
    sensor_xy: np.ndarray


def read_tracks(reader: KittiRawReader) -> tuple[list[Track], np.ndarray, float]:
    """Tracks of one drive, its Velodyne->world poses (F,4,4) and its frame period (s)."""
    boxes, poses = reader.read_boxes(), reader.poses
    period = float(np.median(np.diff(reader.timestamps)))
    world = boxes_to_frame(boxes.boxes, poses[boxes.frame], np.eye(4))
    tracks = []
    for tid in np.unique(boxes.track_id):
        rows = np.flatnonzero(boxes.track_id == tid)
        rows = rows[np.argsort(boxes.frame[rows])]
        tracks.append(Track(reader.name, period, int(tid), str(boxes.category[rows[0]]), boxes.frame[rows],
                            world[rows, :2], world[rows, 6], boxes.boxes[rows, :2]))
    return tracks, poses, period


def _kinematics(xy: np.ndarray, yaw: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed (n-2,), |planar acceleration| (n-2,) and |yaw rate| (n-2,) at the inner samples (central differences)."""
    speed = np.linalg.norm(xy[2:] - xy[:-2], axis=1) / (2 * dt)
    accel = np.linalg.norm(xy[2:] - 2 * xy[1:-1] + xy[:-2], axis=1) / dt**2
    rate = np.abs(wrap_angle(yaw[2:] - yaw[:-2])) / (2 * dt)
    return speed, accel, rate


def _summary(speed: np.ndarray, accel: np.ndarray, rate: np.ndarray, tracks: int) -> dict:
    """Table row of one class from its samples."""
    moving = speed > MOVING_SPEED
    row = {"tracks": tracks, "samples": int(speed.size), "moving_share": float(moving.mean()) if speed.size else None}
    if moving.any():
        row |= {"speed_mean": float(speed[moving].mean()), "speed_p95": float(np.percentile(speed[moving], 95)),
                "accel_p50": float(np.percentile(accel[moving], 50)),
                "accel_p95": float(np.percentile(accel[moving], 95)),
                "yaw_rate_p95": float(np.percentile(rate[moving], 95))}
    return row


def motion_statistics(tracks: list[Track], ego: list[tuple[np.ndarray, float]]) -> dict:
    """Per-class rows (CLASSES) and an `ego` row; `ego` holds each drive's (poses (F,4,4), period s)."""
    out = {}
    for category in CLASSES:
        mine = [t for t in tracks if t.category == category]
        parts = [_kinematics(t.world_xy, t.world_yaw, t.period) for t in mine if len(t.frames) >= 3]
        samples = [np.concatenate(p) for p in zip(*parts)] if parts else [np.zeros(0)] * 3
        out[category] = _summary(*samples, tracks=len(mine))
    parts = [_kinematics(p[:, :2, 3], np.arctan2(p[:, 1, 0], p[:, 0, 0]), dt) for p, dt in ego]
    out["ego"] = _summary(*[np.concatenate(x) for x in zip(*parts)], tracks=len(ego))
    return out


def cv_tables(tracks: list[Track], frame: str) -> tuple[pa.Table, pa.Table]:
    """Ground-truth and constant-velocity prediction tables (sample, track_id, step, x, y[, mode]) over every
    origin frame; `frame` is `world` or `ego-relative`."""
    gt, pred = {k: [] for k in ("sample", "track_id", "step", "x", "y")}, []
    for t in tracks:
        xy = t.world_xy if frame == "world" else t.sensor_xy
        index = {int(f): k for k, f in enumerate(t.frames)}
        for k0 in range(PAST_GAP, len(t.frames) - HORIZON):
            f0 = int(t.frames[k0])
            if any(f0 + d not in index for d in range(-PAST_GAP, HORIZON + 1)):
                continue
            p0, pm = xy[index[f0]], xy[index[f0 - PAST_GAP]]
            velocity = (p0 - pm) / PAST_GAP
            steps = np.arange(1, HORIZON + 1)
            future = xy[[index[f0 + s] for s in steps]]
            sample = f"{t.drive}:{f0}"
            gt["sample"] += [sample] * HORIZON
            gt["track_id"] += [t.track_id] * HORIZON
            gt["step"] += steps.tolist()
            gt["x"] += future[:, 0].tolist()
            gt["y"] += future[:, 1].tolist()
            pred.append(p0 + steps[:, None] * velocity)
    gt_table = pa.table({k: pa.array(v) for k, v in gt.items()})
    cv = np.concatenate(pred) if pred else np.zeros((0, 2))
    pred_table = pa.table({"sample": gt_table["sample"], "track_id": gt_table["track_id"], "step": gt_table["step"],
                           "x": pa.array(cv[:, 0]), "y": pa.array(cv[:, 1]), "mode": pa.array(np.zeros(len(cv), np.int64))})
    return gt_table, pred_table


def cv_predictability(tracks: list[Track], categories: tuple[str, ...]) -> dict:
    """Oracle constant-velocity AADE / AFDE (metres) at N steps in both frames for tracks of `categories`."""
    chosen = [t for t in tracks if t.category in categories]
    out = {}
    for frame in ("world", "ego-relative"):
        gt, pred = cv_tables(chosen, frame)
        if gt.num_rows == 0:
            out[frame] = None
            continue
        cv = evaluate_trajectories(gt, {"cv": pred}).methods["cv"]
        out[frame] = {"aade": cv.aade, "afde": cv.afde, "trajectories": cv.num_gt}
    return out


def drive_statistics(root: str | Path) -> dict:
    """All statistics of the KITTI raw drives under `root`."""
    tracks, ego = [], []
    for reader in discover_kitti_raw(root):
        drive_tracks, poses, period = read_tracks(reader)
        tracks += drive_tracks
        ego.append((poses, period))
    return {"drives": len(ego), "frames": int(sum(len(p) for p, _ in ego)),
            "motion": motion_statistics(tracks, ego),
            "cv_car": cv_predictability(tracks, ("Car",)), "cv_all": cv_predictability(tracks, CLASSES)}


def world_tracks(world: World, name: str, label_range: float) -> list[Track]:
    """Tracks of a simulated world without ray casting: every labelled object from the first to the last frame
    where its centre is within `label_range` metres of the sensor, in the world frame of the drive."""
    inverse = np.linalg.inv(world.velo_poses)
    sensor_xy = world.velo_poses[:, :2, 3]
    tracks = []
    for obj in labelled_objects(world):
        near = np.flatnonzero(np.linalg.norm(obj.centers[:, :2] - sensor_xy, axis=1) < label_range)
        if len(near) == 0:
            continue
        frames = np.arange(near[0], near[-1] + 1)
        local = np.einsum("fij,fj->fi", inverse[frames, :3, :3], obj.centers[frames]) + inverse[frames, :3, 3]
        tracks.append(Track(name, float(world.times[1] - world.times[0]), obj.track_id, obj.category, frames,
                            obj.centers[frames, :2], obj.yaws[frames], local[:, :2]))
    return tracks


def _preset(preset: str, drives: int, frames: int | None, seed: int) -> SimulateParams:
    params = preset_params(preset, seed)
    if frames:
        params = params.model_copy(update={"frames_per_drive": frames})
    return params.model_copy(update={"drives": drives})


def range_labelled_statistics(preset: str, drives: int, frames: int | None, seed: int, label_range: float) -> dict:
    """Statistics of `drives` simulated worlds of a preset labelled by range (`world_tracks`), no scans."""
    params = _preset(preset, drives, frames, seed)
    tracks, ego = [], []
    for number in range(1, drives + 1):
        world = build_world(params, number)
        tracks += world_tracks(world, drive_folder_name(params.date, number), label_range)
        ego.append((world.velo_poses, params.sensor.period_s))
    return {"preset": preset, "seed": seed, "labels": f"centre within {label_range:g} m (no ray casting)",
            "drives": drives, "frames": int(sum(len(p) for p, _ in ego)), "motion": motion_statistics(tracks, ego),
            "cv_car": cv_predictability(tracks, ("Car",)), "cv_all": cv_predictability(tracks, CLASSES)}


def simulated_statistics(preset: str, drives: int, frames: int | None, seed: int) -> dict:
    """Simulate `drives` drives of a preset one at a time into a temporary folder and measure them (scans are
    deleted as soon as a drive's labels are read, so the disk use stays one drive)."""
    params = _preset(preset, drives, frames, seed)
    work = Path(tempfile.mkdtemp(prefix="traffic-stats-"))
    try:
        prepare_root(work, params)
        for number in range(1, drives + 1):
            folder = simulate_and_write_drive(params, number, work)
            for scan in sorted((folder / "velodyne_points" / "data").glob("*.bin"))[1:]:
                scan.write_bytes(b"")  # keep the file (frame count), drop the points
        return {"preset": preset, "seed": seed, "labels": "ray cast (as written)", **drive_statistics(work)}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def markdown(results: dict) -> str:
    """The statistics table and the predictability lines as Markdown."""
    header = ("| class | tracks | moving share | speed mean (m/s) | speed p95 | abs(accel) p50 (m/s^2) | p95 | "
              "abs(yaw rate) p95 (rad/s) |")
    lines = [(f"Preset `{results.get('preset', 'given drives')}`, seed {results.get('seed', '-')}, "
              f"{results['drives']} drives, {results['frames']} frames, labels {results.get('labels', 'as read')}."),
             "", header,
             "|---|---|---|---|---|---|---|---|"]
    for name, row in results["motion"].items():
        def f(key: str, row: dict = row) -> str:
            return "-" if row.get(key) is None else f"{row[key]:.2f}"
        lines.append(f"| {name} | {row['tracks']} | {f('moving_share')} | {f('speed_mean')} | {f('speed_p95')} | "
                     f"{f('accel_p50')} | {f('accel_p95')} | {f('yaw_rate_p95')} |")
    lines.append("")
    for key, label in (("cv_car", "Car"), ("cv_all", "all classes")):
        for frame, value in results[key].items():
            if value:
                lines.append(f"- CV oracle, {label}, {frame}: AADE {value['aade']:.4f} m, AFDE {value['afde']:.4f} m "
                             f"at {HORIZON} steps ({value['trajectories']} trajectories)")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="kitti-like")
    parser.add_argument("--drives", type=int, default=2)
    parser.add_argument("--frames", type=int, default=None, help="frames per drive (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--raw", default=None, help="measure the KITTI raw drives under this folder instead")
    parser.add_argument("--labels", choices=("raycast", "range"), default="raycast",
                        help="label simulated objects as written (ray cast scans) or by range (no ray casting)")
    parser.add_argument("--label-range", type=float, default=50.0, help="metres, with --labels range")
    args = parser.parse_args()
    if args.raw:
        results = drive_statistics(args.raw)
    elif args.labels == "range":
        results = range_labelled_statistics(args.preset, args.drives, args.frames, args.seed, args.label_range)
    else:
        results = simulated_statistics(args.preset, args.drives, args.frames, args.seed)
    name = Path(args.raw).name if args.raw else args.preset + ("-range" if args.labels == "range" else "")
    out = Path(__file__).parent / "results"
    out.mkdir(exist_ok=True)
    (out / f"traffic_stats_{name}.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / f"traffic_stats_{name}.md").write_text(markdown(results))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
