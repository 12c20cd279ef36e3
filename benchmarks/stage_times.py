"""Benchmark: where the time of `spf2 reproduce --preset P` goes, stage by stage.

Runs the reproduce pipeline (`flows.reproduce.run_pipeline`, the same stage calls in the same order as
the Prefect flow) with every task body called as a plain function and timed: wall seconds and CPU
seconds of this process and all its children (Dask workers, torchrun processes), read with psutil
before and after each call. No Prefect server runs, so the total is the pipeline's own cost; the flow
adds its server start (6-10 s) on top. A stage found in the store is a cache hit and costs little.

The load average before and after is recorded: on a shared machine wall times stretch, CPU seconds
much less.

Usage: python benchmarks/stage_times.py [--preset tiny] [--store DIR] [--out DIR]
Writes JSON to stdout and to benchmarks/results/stage_times_<preset>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import psutil

RESULTS = Path(__file__).resolve().parent / "results"


def tree_cpu_seconds() -> float:
    """User + system CPU seconds of this process, its finished children and its live descendants."""
    me = psutil.Process()
    total = sum(me.cpu_times()[:4])
    for child in me.children(recursive=True):
        try:
            times = child.cpu_times()
        except psutil.NoSuchProcess:
            continue
        total += times.user + times.system
    return total


class StageClock:
    """A `call(task, *args)` for run_pipeline that runs each task (a plain function) and records its cost."""

    def __init__(self) -> None:
        self.calls: list[dict[str, Any]] = []

    def __call__(self, task: Callable[..., Any], *args: Any) -> Any:
        wall, cpu = time.perf_counter(), tree_cpu_seconds()
        result = task(*args)
        self.calls.append({
            "task": task.__name__,
            "seconds": round(time.perf_counter() - wall, 2),
            "cpu_seconds": round(tree_cpu_seconds() - cpu, 2),
        })
        return result

    def by_task(self) -> dict[str, dict[str, float]]:
        """Calls, wall and CPU seconds summed per task name, most wall time first."""
        sums: dict[str, dict[str, float]] = defaultdict(lambda: {"calls": 0, "seconds": 0.0, "cpu_seconds": 0.0})
        for call in self.calls:
            entry = sums[call["task"]]
            entry["calls"] += 1
            entry["seconds"] = round(entry["seconds"] + call["seconds"], 2)
            entry["cpu_seconds"] = round(entry["cpu_seconds"] + call["cpu_seconds"], 2)
        return dict(sorted(sums.items(), key=lambda item: -item[1]["seconds"]))


def profile(preset: str, store: str, out_dir: str) -> dict[str, Any]:
    """Run the preset's pipeline into ``store`` with every stage timed."""
    from flows.reproduce import resolve_setting, run_pipeline
    from stages.core.compute import dask_client

    run = resolve_setting(preset, None, store, None, out_dir)
    clock = StageClock()
    load_before = os.getloadavg()
    start, cpu_start = time.perf_counter(), tree_cpu_seconds()
    with dask_client(None) as client:
        cluster_cpu = tree_cpu_seconds()
        run_pipeline(run, 1, client.scheduler.address, call=clock)
        total_cpu = tree_cpu_seconds() - cpu_start
    return {
        "benchmark": "stage_times",
        "preset": preset,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0]},
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "total_seconds": round(time.perf_counter() - start, 1),
        "total_cpu_seconds": round(total_cpu, 1),
        "cluster_start_cpu_seconds": round(cluster_cpu - cpu_start, 1),
        "by_task": clock.by_task(),
        "calls": clock.calls,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--store", default=None, help="artifact store (default: a fresh temporary one)")
    parser.add_argument("--out", default=None, help="report folder (default: inside the store)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="stage_times_") as scratch:
        store = args.store or os.path.join(scratch, "store")
        result = profile(args.preset, store, args.out or os.path.join(store, "_reports"))
    RESULTS.mkdir(exist_ok=True)
    text = json.dumps(result, indent=2)
    (RESULTS / f"stage_times_{args.preset}.json").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
