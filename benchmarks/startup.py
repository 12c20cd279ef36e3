"""Benchmark: start-up of the `spf2` command and a rerun that is all cache hits (issue 25 item 3).

Two cases, each a fresh process (wall clock from start to exit, and its CPU seconds, user + system),
this code against the code of `--baseline` (git archive; ``none``: no such case), side by side in one run:

- `spf2 --help`: the CLI's own start-up (it imports no stage that needs torch, Dask or Prefect).
- `spf2 reproduce` rerun on a store that holds the whole run (what the command calls,
  `flows.definitions.run_or_reuse`): every version resolved under ``cache_only``; the stage modules
  import torch, open3d, Dask and Prefect only in the code that builds. `--store` is a finished store of
  `--preset` (e.g. a copy of a `tiny` run's); `--small` uses the test flow setting (tests/flow_config.py
  SMALL) instead of the preset, `--epochs N` the preset with N SPFNet and detector epochs (the setting the
  store was built with, e.g. by benchmarks/prefect_overhead.py --keep, whose drives are in ``--raw-dir``: without
  it a rerun looks for them in the store's own folder and simulates them there first). The store is only read; the reports
  go to a temporary folder. Beside it, the same rerun as the Prefect flow (``flows.prefect_flows.reproduce``
  on the same store, every task a cache hit; a temporary Prefect server unless ``PREFECT_API_URL`` is set):
  what the rerun cost before the cached path, measured on this code and store. A baseline commit's rerun
  needs a store built by that commit (stage versions hash the code).

Target: the cached `tiny` rerun <= 3 s of CPU on 2 cores. The load average is recorded before and after
(other jobs share the machine, so the wall seconds count waiting for a core; the CPU seconds do not).

Usage: python benchmarks/startup.py --store DIR [--preset tiny | --small] [--epochs N] [--raw-dir DIR] [--repeats 3]
       [--baseline 8c0190f | none]
Writes JSON to stdout and to benchmarks/results/startup.json.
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

RESULTS = Path(__file__).resolve().parent / "results" / "startup.json"
HELP = "import sys; sys.argv[0] = 'spf2'; from flows.cli import app; app()"
SETTING = ("import sys; sys.path.insert(0, 'tests'); from flows.reproduce import PRESETS; "
           "config = __import__('flow_config').SMALL if sys.argv[3] == 'small' else PRESETS[sys.argv[3]]; "
           "config = config if sys.argv[4] == 'preset' else config.model_copy(update={'epochs': int(sys.argv[4]), "
           "'detector_epochs': int(sys.argv[4])}); ")
RERUN = SETTING + ("from flows.definitions import run_or_reuse; "
                   "run_or_reuse('reproduce', preset=sys.argv[3], config=config, store=sys.argv[1], out_dir=sys.argv[2], "
                   "raw_dir=sys.argv[5] or None)")
FLOW_RERUN = SETTING + ("from flows.prefect_flows import reproduce; "
                        "reproduce(preset=sys.argv[3], config=config, store=sys.argv[1], out_dir=sys.argv[2], "
                        "raw_dir=sys.argv[5] or None)")
"""The same rerun as the Prefect flow (what ``spf2 reproduce`` ran before it resolved cached runs without
Prefect): the baseline of the same code on the same store."""


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(tree: str, code: str, args: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of ``python -c CODE ARGS`` run in ``tree`` with it first on the path; it must succeed."""
    env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
    cpu = _children_cpu()
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code, *args], cwd=tree, env=env, check=False,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    if done.returncode:
        raise RuntimeError(f"{code[:40]}... {args} failed with exit code {done.returncode}:\n{done.stderr[-3000:]}")
    return wall, _children_cpu() - cpu


def case(tree: str, code: str, args: list[str], repeats: int) -> dict[str, object]:
    """Medians and every run of ``repeats`` runs."""
    runs = [timed(tree, code, args) for _ in range(repeats)]
    walls, cpus = [round(w, 2) for w, _ in runs], [round(c, 2) for _, c in runs]
    return {"wall_median_s": round(statistics.median(walls), 2), "cpu_median_s": round(statistics.median(cpus), 2),
            "wall_s": walls, "cpu_s": cpus}


def side_by_side(new: dict[str, object], old: dict[str, object]) -> dict[str, object]:
    return {"this_code": new, "baseline_code": old,
            "cpu_speedup": round(float(old["cpu_median_s"]) / float(new["cpu_median_s"]), 2),
            "wall_speedup": round(float(old["wall_median_s"]) / float(new["wall_median_s"]), 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--store", required=True, help="a store holding every artifact of the run (only read)")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--small", action="store_true", help="the test flow setting instead of --preset")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=None, help="the preset with this many SPFNet/detector epochs")
    parser.add_argument("--raw-dir", default="", help="the drives the store was built from, when not its own "
                                                       "<store>/_raw/<preset> (e.g. prefect_overhead.py --keep's raw/)")
    parser.add_argument("--baseline", default="8c0190f", help="commit whose code the cases compare with, or none")
    args = parser.parse_args()
    setting = "small" if args.small else args.preset
    result: dict[str, object] = {
        "machine": f"{platform.node()}, {os.cpu_count()} cores",
        "load_average_before": os.getloadavg(),
        "baseline_commit": args.baseline,
        "setting": setting,
        "store": os.path.abspath(args.store),
    }
    epochs = "preset" if args.epochs is None else str(args.epochs)
    with tempfile.TemporaryDirectory() as reports:
        rerun = [os.path.abspath(args.store), reports, setting, epochs, args.raw_dir and os.path.abspath(args.raw_dir)]
        new_rerun, flow_rerun = case(REPO, RERUN, rerun, args.repeats), case(REPO, FLOW_RERUN, rerun, args.repeats)
        result["cached_rerun"] = {**side_by_side(new_rerun, flow_rerun), "target_cpu_s": 3.0,
                                  "epochs": args.epochs, "baseline": "the Prefect flow rerun, this code, same store"}
        new_help = case(REPO, HELP, ["--help"], args.repeats)
        if args.baseline == "none":
            result["spf2_help"] = new_help
        else:
            before = baseline_tree(args.baseline)
            result["spf2_help"] = side_by_side(new_help, case(before, HELP, ["--help"], args.repeats))
    result["load_average_after"] = os.getloadavg()
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
