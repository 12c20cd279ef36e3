"""Benchmark: ingest throughput (frames per second) with 1 and 2 Dask workers on simulated drives.

Simulates D drives once (KITTI raw layout; default the HDL-64E `kitti-like` simulator preset), then
ingests them into a fresh store per run, so every run does the full work (no cache hits): this
checkout with 1 and 2 workers, and the code of `--baseline-commit` (default: main before the ingest
work) with 1 and 2 workers, each in its own process, alternating. Worker start-up (imports, loading
the cached numba kernels, about 1 s per worker) is inside the timed run, as in a real ingest, so
short drives understate what 2 workers give: ``--frames 40`` (the default) is shorter than the real
108-frame drive of the fixtures, ``--frames 200`` is below KITTI raw's mean (about 40k frames over
about 150 drives). Reports frames/s, the
2-worker speed-up, the speed-ups over the baseline and the machine load; with `--rounds` > 1 the
cases alternate that many times and the best time of each counts. Each round also measures the CPU
time per frame of one process ingesting the sequences without Dask (before and after), which other
jobs on the machine barely change.

Usage: python benchmarks/ingest.py [--simulate kitti-like] [--preset paper-120x1024] [--drives 4] [--frames 40] [--rounds 1]
Writes JSON to stdout and to benchmarks/results/ingest.json (ingest-<drives>x<frames>.json unless 4 x 40).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from _baseline import REPO, baseline_tree, run_case_in

RESULTS = Path(__file__).resolve().parent / "results"
BEFORE_INGEST = "6b672f896fc87113c6906f916db7bcf01f3743fe"
"""main before the ingest work (dictionary encoding of every column, object strings for names)."""


def ingest_seconds(raw: str, preset: str, workers: int) -> float:
    """Wall time of one full ingest of ``raw`` into a fresh store on a LocalCluster of ``workers``."""
    from stages.core.compute import dask_client
    from stages.core.store import ArtifactStore
    from stages.ingest.stage import IngestParams, run_ingest

    with tempfile.TemporaryDirectory() as root, dask_client(n_workers=workers) as client:
        client.run(lambda: None)
        params = IngestParams(source="kitti-raw", path=raw, preset=preset, dask_address=client.scheduler.address)
        start = time.perf_counter()
        run_ingest(ArtifactStore(root), params)
        return time.perf_counter() - start


def cpu_seconds_per_frame(raw: str, preset: str) -> float:
    """CPU time per frame of ingesting each sequence of ``raw`` in this process (no Dask), after a warm-up.

    CPU time, unlike wall time, is barely touched by other jobs on the machine: it says what the
    work costs, so 2 / (this) bounds the frames/s of 2 workers on 2 free cores (start-up aside).
    The case also reports this process's peak RSS: the memory one worker needs for one drive.
    """
    from stages.core.store import ArtifactStore
    from stages.geometry.rangemap import get_preset
    from stages.ingest.discover import discover
    from stages.ingest.stage import ingest_sequence

    spec, readers = get_preset(preset), discover("kitti-raw", raw)
    costs = []
    for reader in [readers[0], *readers]:  # the first one warms up (numba kernels, imports)
        with tempfile.TemporaryDirectory() as root:
            started = time.process_time()
            ingest_sequence(ArtifactStore(root), reader, "kitti-raw", spec)
            costs.append((time.process_time() - started) / reader.num_frames)
    return min(costs[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--simulate", default="kitti-like")
    parser.add_argument("--preset", default="paper-120x1024")
    parser.add_argument("--drives", type=int, default=4)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--baseline-commit", default=BEFORE_INGEST)
    parser.add_argument("--rounds", type=int, default=1, help="alternating rounds; the best time of each case counts")
    parser.add_argument("--case", nargs=3, metavar=("RAW", "PRESET", "WORKERS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        raw, preset, workers = args.case
        if workers == "cpu":
            cost = cpu_seconds_per_frame(raw, preset)
            peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(json.dumps({"cpu_s_per_frame": cost, "peak_rss_mb": peak_mb}))
        else:
            print(json.dumps({"seconds": ingest_seconds(raw, preset, int(workers))}))
        return
    from stages.simulate.config import preset_params
    from stages.simulate.stage import run_simulate

    before = baseline_tree(args.baseline_commit)
    frames = args.drives * args.frames
    with tempfile.TemporaryDirectory() as raw:
        sim = preset_params(args.simulate).model_copy(update={"drives": args.drives, "frames_per_drive": args.frames})
        run_simulate(sim, raw)
        load_start = os.getloadavg()
        runs: dict[str, list[float]] = {}
        peak_rss: dict[str, list[float]] = {}
        for _ in range(args.rounds):
            for workers in (1, 2):
                for label, tree in (("before", before), ("after", REPO)):
                    took = run_case_in(tree, __file__, [raw, args.preset, str(workers)])["seconds"]
                    runs.setdefault(f"{label}_{workers}", []).append(took)
                    print(label, workers, took, os.getloadavg()[0], file=sys.stderr)
            for label, tree in (("before", before), ("after", REPO)):
                case = run_case_in(tree, __file__, [raw, args.preset, "cpu"])
                runs.setdefault(f"{label}_cpu_s_per_frame", []).append(case["cpu_s_per_frame"])
                peak_rss.setdefault(label, []).append(case["peak_rss_mb"])
        seconds = {case: min(times) for case, times in runs.items() if not case.endswith("cpu_s_per_frame")}
        cpu = {label: min(runs[f"{label}_cpu_s_per_frame"]) for label in ("before", "after")}
    fps = {k: frames / v for k, v in seconds.items()}
    result = {
        "benchmark": "ingest", "simulate_preset": args.simulate, "range_preset": args.preset,
        "drives": args.drives, "frames": frames, "baseline_commit": args.baseline_commit,
        "load_average_start": load_start, "load_average_end": os.getloadavg(), "rounds": args.rounds,
        "seconds_all_rounds": runs, "seconds": seconds, "frames_per_second": fps,
        "speedup_2_over_1": fps["after_2"] / fps["after_1"],
        "baseline_speedup_2_over_1": fps["before_2"] / fps["before_1"],
        "speedup_vs_baseline_1_worker": fps["after_1"] / fps["before_1"],
        "speedup_vs_baseline_2_workers": fps["after_2"] / fps["before_2"],
        "cpu_ms_per_frame_one_process": {label: 1e3 * c for label, c in cpu.items()},
        "cpu_speedup_vs_baseline": cpu["before"] / cpu["after"],
        "frames_per_second_bound_2_free_cores": {label: 2.0 / c for label, c in cpu.items()},
        "peak_rss_mb_one_process": {label: max(values) for label, values in peak_rss.items()},
        "cpu_count": os.cpu_count(), "python": platform.python_version(),
    }
    name = "ingest.json" if (args.drives, args.frames) == (4, 40) else f"ingest-{args.drives}x{args.frames}.json"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / name).write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
