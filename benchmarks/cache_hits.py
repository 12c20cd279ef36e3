"""Benchmark: what a rerun costs when everything is already in the store (issue 11, section 5).

Two cases, each timed as a user runs it (a fresh `spf2` process, wall clock from start to exit):

- `spf2 ingest` of the six real KITTI scans of ../shared/fixtures/real/kitti_odometry_scans (a
  folder source), rerun on a store that holds them: this code against the code of `--baseline`
  (git archive, each with its own store), side by side.
- `spf2 reproduce --preset tiny` (what the command calls, `flows.definitions.run_or_reuse`),
  rerun on a store that holds the whole run: versions resolved without Prefect or Dask, against the
  Prefect flow itself (`flows.prefect_flows.reproduce`, what the command ran before: a Prefect server
  and a Dask cluster even when all is cached), on the same store. The first, full run is timed too.
  `--epochs 1` shortens that first run on a busy machine; a rerun is all cache hits either way.

Targets: ingest cache hit <= 2 s, reproduce rerun <= 10 s on 2 cores. The load average of the
machine is recorded before and after (other jobs share it).

Usage: python benchmarks/cache_hits.py [--repeats 3] [--baseline a0708bf] [--skip-reproduce]
       [--epochs N] [--reproduce-root DIR]
Writes JSON to stdout and to benchmarks/results/cache_hits.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _baseline import REPO, baseline_tree

RESULTS = Path(__file__).resolve().parent / "results" / "cache_hits.json"
SCANS = Path(REPO).parent / "shared" / "fixtures" / "real" / "kitti_odometry_scans"
CLI = "from flows.cli import app; app()"
_TINY = "PRESETS['tiny'].model_copy(update={'epochs': int(sys.argv[3]) or None})"
COMMAND = ("import sys; from flows.definitions import run_or_reuse; from flows.reproduce import PRESETS; "
           f"run_or_reuse('reproduce', preset='tiny', config={_TINY}, store=sys.argv[1], out_dir=sys.argv[2])")
FLOW = ("import sys; from flows.prefect_flows import reproduce; from flows.reproduce import PRESETS; "
        f"reproduce(preset='tiny', config={_TINY}, store=sys.argv[1], out_dir=sys.argv[2])")


def _env(tree: str) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "NUMBA_NUM_THREADS": "1", "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}


CPU_SECONDS: list[float] = []
"""CPU seconds (user + system, the process and its children) of every `timed` call, in order."""


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(tree: str, code: str, args: list[str]) -> float:
    """Wall seconds of ``python -c CODE ARGS`` with ``tree`` first on the path (it must succeed).

    Its CPU seconds go to CPU_SECONDS: on a busy machine they show what the run costs when it has
    the cores to itself, where the wall time also counts the waiting for them.
    """
    cpu = _children_cpu()
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code, *args], cwd=tree, env=_env(tree), check=False,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode:
        raise RuntimeError(f"{' '.join(args[:1])} failed with exit code {done.returncode}:\n{done.stderr[-3000:]}")
    wall = time.perf_counter() - start
    CPU_SECONDS.append(round(_children_cpu() - cpu, 2))
    return wall


def rerun_seconds(tree: str, code: str, args: list[str], repeats: int) -> dict[str, object]:
    """The first run (it builds) and the median of ``repeats`` reruns (all cache hits)."""
    first = timed(tree, code, args)
    reruns = [timed(tree, code, args) for _ in range(repeats)]
    return {"first_s": round(first, 2), "rerun_median_s": round(statistics.median(reruns), 2),
            "reruns_s": [round(t, 2) for t in reruns], "rerun_cpu_s": CPU_SECONDS[-repeats:]}


def ingest_case(tree: str, store: str, repeats: int) -> dict[str, object]:
    args = ["ingest", "--source", "folder", "--path", str(SCANS), "--store", store]
    return rerun_seconds(tree, f"import sys; sys.argv[0] = 'spf2'; {CLI}", args, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", default="a0708bf", help="commit whose code the ingest case compares with")
    parser.add_argument("--skip-reproduce", action="store_true")
    parser.add_argument("--epochs", type=int, default=0,
                        help="SPFNet epochs of the tiny run (0: the preset's); a rerun is all cache hits either way")
    parser.add_argument("--reproduce-root", help="folder holding store/ and reports/ of a finished tiny run: "
                        "time only the reruns on it (skips the first, full run)")
    args = parser.parse_args()
    result: dict[str, object] = {
        "machine": f"{platform.node()}, {os.cpu_count()} cores",
        "load_average_before": os.getloadavg(),
        "baseline_commit": args.baseline,
    }
    with tempfile.TemporaryDirectory() as root:
        before = baseline_tree(args.baseline)
        new = ingest_case(REPO, os.path.join(root, "store-new"), args.repeats)
        old = ingest_case(before, os.path.join(root, "store-old"), args.repeats)
        result["ingest_6_real_scans"] = {
            "this_code": new, "baseline_code": old,
            "rerun_speedup": round(old["rerun_median_s"] / new["rerun_median_s"], 2),
            "target_rerun_s": 2.0,
        }
        if not args.skip_reproduce:
            given = args.reproduce_root
            store = os.path.join(given or root, "store")
            reports = os.path.join(given or root, "reports")
            run_args = [store, reports, str(args.epochs)]
            if given:
                reruns = [timed(REPO, COMMAND, run_args) for _ in range(args.repeats)]
                command = {"first_s": None, "rerun_median_s": round(statistics.median(reruns), 2),
                           "reruns_s": [round(t, 2) for t in reruns], "rerun_cpu_s": CPU_SECONDS[-args.repeats:]}
            else:
                command = rerun_seconds(REPO, COMMAND, run_args, args.repeats)
            flow = [timed(REPO, FLOW, run_args) for _ in range(args.repeats)]
            result["reproduce_tiny"] = {
                "epochs": args.epochs or "preset's",
                "command": command,
                "prefect_flow_rerun_median_s": round(statistics.median(flow), 2),
                "prefect_flow_reruns_s": [round(t, 2) for t in flow],
                "prefect_flow_rerun_cpu_s": CPU_SECONDS[-args.repeats:],
                "rerun_speedup": round(statistics.median(flow) / command["rerun_median_s"], 2),
                "target_rerun_s": 10.0,
            }
    result["load_average_after"] = os.getloadavg()
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
