"""Benchmark: ingest throughput (frames per second) with 1 and 2 Dask workers on simulated drives.

Simulates D drives once (KITTI raw layout), then ingests them into a fresh store per worker count,
so every run does the full work (no cache hits). Reports frames/s and the 2-worker speed-up.

Usage: python benchmarks/ingest.py [--simulate tiny] [--preset tiny-32x512] [--drives 4] [--frames 20]
Writes JSON to stdout and to benchmarks/results/ingest.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from stages.core.compute import dask_client
from stages.core.store import ArtifactStore
from stages.ingest.stage import IngestParams, run_ingest
from stages.simulate import preset_params, run_simulate

RESULTS = Path(__file__).resolve().parent / "results" / "ingest.json"


def ingest_seconds(raw: str, preset: str, workers: int) -> float:
    """Wall time of one full ingest of ``raw`` into a fresh store on a LocalCluster of ``workers``."""
    with tempfile.TemporaryDirectory() as root, dask_client(n_workers=workers) as client:
        client.run(lambda: None)
        params = IngestParams(source="kitti-raw", path=raw, preset=preset, dask_address=client.scheduler.address)
        start = time.perf_counter()
        run_ingest(ArtifactStore(root), params)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--simulate", default="tiny")
    parser.add_argument("--preset", default="tiny-32x512")
    parser.add_argument("--drives", type=int, default=4)
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as raw:
        sim = preset_params(args.simulate).model_copy(update={"drives": args.drives, "frames_per_drive": args.frames})
        run_simulate(sim, raw)
        frames = args.drives * args.frames
        seconds = {workers: ingest_seconds(raw, args.preset, workers) for workers in (1, 2)}
    result = {
        "benchmark": "ingest",
        "simulate_preset": args.simulate,
        "range_preset": args.preset,
        "drives": args.drives,
        "frames": frames,
        "seconds": {str(k): round(v, 3) for k, v in seconds.items()},
        "frames_per_second": {str(k): round(frames / v, 2) for k, v in seconds.items()},
        "speedup_2_over_1": round(seconds[1] / seconds[2], 3),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
