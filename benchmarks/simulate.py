"""Simulator speed per sensor profile: scans per second, share of time in ray casting, culling speed-up.

For each preset (tiny, kitti-like = HDL-64E, nuscenes-like = HDL-32E, and kitti-like with dense traffic so
that over 50 labelled objects are in range) on one core: build one drive's world,
render scans, time the ray casting inside them, and compare the culled ray caster with a brute-force cast
(every ray against every primitive) on the same scan, in the same run. Also times one whole drive written
in the KITTI raw layout. Writes JSON to stdout and benchmarks/results/simulate.json.

    python benchmarks/simulate.py [--frames 20]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from stages.simulate.config import SimulateParams, preset_params
from stages.simulate.drive import build_world, labelled_objects, render_scan, scene_primitives
from stages.simulate.raycast import cast_scan, ray_directions
from stages.simulate.writer import prepare_root, simulate_and_write_drive


def _profile(label: str, params: SimulateParams, frames: int) -> dict:
    params = params.model_copy(update={"frames_per_drive": frames})
    sensor = params.sensor
    t0 = time.perf_counter()
    world = build_world(params, 1)
    world_s = time.perf_counter() - t0
    dirs = ray_directions(sensor.elevations_deg, sensor.azimuth_steps)
    elevations = np.array(sensor.elevations_deg)
    rng = np.random.default_rng(0)
    render_scan(world, 0, sensor, rng, dirs)  # JIT warm-up
    cast_scan(*scene_primitives(world, 0)[:1], world.velo_poses[0], dirs, elevations, sensor.max_range, cull=False)
    render_total = cast_total = 0.0
    points, objects_visible = [], []
    for frame in range(frames):
        t0 = time.perf_counter()
        pts, owner, _ = render_scan(world, frame, sensor, rng, dirs)
        render_total += time.perf_counter() - t0
        prims, _ = scene_primitives(world, frame)
        t0 = time.perf_counter()
        cast_scan(prims, world.velo_poses[frame], dirs, elevations, sensor.max_range)
        cast_total += time.perf_counter() - t0
        points.append(len(pts))
        objects_visible.append(len(np.unique(owner[owner >= 0])))
    prims, _ = scene_primitives(world, frames // 2)
    t0 = time.perf_counter()
    cast_scan(prims, world.velo_poses[frames // 2], dirs, elevations, sensor.max_range, cull=False)
    brute_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cast_scan(prims, world.velo_poses[frames // 2], dirs, elevations, sensor.max_range)
    culled_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        prepare_root(tmp, params)
        simulate_and_write_drive(params, 1, tmp)
        drive_s = time.perf_counter() - t0
        drive_bytes = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    return {
        "profile": label,
        "sensor": sensor.name,
        "rays_per_scan": int(dirs.shape[0] * dirs.shape[1]),
        "mean_points_per_scan": float(np.mean(points)),
        "moving_agents": len(world.traffic.agents) - 1,
        "mean_labelled_objects_in_range": float(np.mean(_objects_in_range(world, sensor.max_range))),
        "mean_labelled_objects_hit": float(np.mean(objects_visible)),
        "primitives_per_scene": len(prims),
        "world_build_s": round(world_s, 4),
        "scan_ms": round(1e3 * render_total / frames, 3),
        "scans_per_s": round(frames / render_total, 2),
        "raycast_share": round(cast_total / render_total, 3),
        "raycast_ms": round(1e3 * cast_total / frames, 3),
        "brute_force_raycast_ms": round(1e3 * brute_s, 3),
        "culling_speedup": round(brute_s / culled_s, 2),
        "drive_frames": frames,
        "drive_end_to_end_s": round(drive_s, 3),
        "drive_scans_per_s": round(frames / drive_s, 2),
        "drive_mib": round(drive_bytes / 2**20, 2),
    }


def _objects_in_range(world, max_range: float) -> np.ndarray:
    """Per frame, the number of labelled cars and pedestrians whose centre is within `max_range` metres."""
    centres = np.stack([obj.centers for obj in labelled_objects(world)], axis=1)  # (F, objects, 3)
    dist = np.linalg.norm(centres[..., :2] - world.velo_poses[:, None, :2, 3], axis=-1)
    return (dist <= max_range).sum(axis=1)


def _profiles() -> dict[str, SimulateParams]:
    """The three presets, plus KITTI-like with dense traffic (over 50 labelled objects in range)."""
    kitti = preset_params("kitti-like")
    crowded = kitti.model_copy(update={"traffic": kitti.traffic.model_copy(
        update={"moving_cars": 50, "pedestrians": 40, "spawn_radius": 70.0})})
    return {"tiny": preset_params("tiny"), "kitti-like": kitti, "kitti-like-crowded": crowded,
            "nuscenes-like": preset_params("nuscenes-like")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="Scans per profile.")
    args = parser.parse_args()
    numba.set_num_threads(1)
    results = {"cores": 1, "frames": args.frames,
               "profiles": [_profile(label, params, args.frames) for label, params in _profiles().items()]}
    text = json.dumps(results, indent=2)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "simulate.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
