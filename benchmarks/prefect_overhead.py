"""Benchmark: what Prefect adds to a fresh run of `spf2 reproduce --preset P`.

Two cases, each in a fresh process and a fresh store, on the same simulated drives (simulated once,
before any case, outside the timing: both cases then ingest, train, forecast, detect, track and report
everything):

- ``plain``: the reproduce flow's stage calls (``flows.reproduce.run_seeded``) with every task a plain
  function, on a LocalCluster, then the summary: no Prefect API, no server.
- ``prefect``: the Prefect flow ``flows.prefect_flows.reproduce``, as ``spf2 reproduce`` runs it: task runs,
  retries, run names, the markdown artifact, and, unless ``--api-url`` names a running server, the
  temporary server Prefect starts in the process (what a user without ``PREFECT_API_URL`` gets).

Both report wall and CPU seconds of the process and its children from the process's own start, so module
imports count. The cases alternate over the rounds (plain first in odd rounds). The overhead is the
prefect case's wall seconds less the plain case's, per round; the load average before and after each
case is recorded, since on a shared machine wall times stretch.

Usage: python benchmarks/prefect_overhead.py [--preset tiny] [--epochs N] [--rounds R] [--api-url URL] [--keep DIR]
Writes JSON to stdout and to benchmarks/results/prefect_overhead_<preset>.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
from stage_times import tree_cpu_seconds

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent
CASES = ("plain", "prefect")


def run_config(preset: str, epochs: int | None):
    """The preset's reproduce config, with SPFNet's and the detector's epochs set when ``epochs`` is given."""
    from flows.reproduce import PRESETS

    config = PRESETS[preset]
    return config if epochs is None else config.model_copy(update={"epochs": epochs, "detector_epochs": epochs})


def run_case(case: str, preset: str, epochs: int | None, store: str, raw: str) -> dict[str, Any]:
    """One fresh run into ``store`` on the drives in ``raw``; wall and CPU seconds since the process began."""
    config = run_config(preset, epochs)
    out = os.path.join(store, "_reports")
    if case == "plain":
        from flows.prefect_flows import on_dask
        from flows.reproduce import publish_summary, resolve_setting, run_seeded
        from flows.tasks import as_function

        run = resolve_setting(preset, config, store, raw, out)
        summary = publish_summary(run, on_dask(None, lambda address: run_seeded(run, 1, address, as_function)))
    else:
        from flows.prefect_flows import reproduce

        summary = reproduce(preset=preset, config=config, store=store, raw_dir=raw, out_dir=out)
    started = psutil.Process().create_time()
    return {"case": case, "seconds": round(time.time() - started, 1), "cpu_seconds": round(tree_cpu_seconds(), 1),
            "front_page": str(summary["front_page"])}


def simulate_once(preset: str, epochs: int | None, raw: str) -> None:
    """Simulate the preset's drives into ``raw`` (the simulate stage of both cases, done once up front)."""
    from stages.simulate.stage import run_simulate

    run_simulate(run_config(preset, epochs).simulate_params(), raw, None)


def case_in_process(case: str, args: argparse.Namespace, store: str, raw: str) -> dict[str, Any]:
    """``run_case`` in a fresh Python process (its last stdout line is the JSON result)."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    if args.api_url:
        env["PREFECT_API_URL"] = args.api_url
    command = [sys.executable, os.path.abspath(__file__), "--case", case, "--preset", args.preset, "--store", store,
               "--raw", raw] + (["--epochs", str(args.epochs)] if args.epochs is not None else [])
    load_before = os.getloadavg()
    done = subprocess.run(command, check=True, capture_output=True, text=True, cwd=REPO, env=env)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    return {**result, "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in os.getloadavg()]}


@contextlib.contextmanager
def _scratch(keep: str | None) -> Iterator[str]:
    """``keep`` (created), or a temporary folder removed afterwards."""
    if keep:
        os.makedirs(keep, exist_ok=True)
        yield keep
        return
    with tempfile.TemporaryDirectory(prefix="prefect_overhead_") as folder:
        yield folder


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Alternate the two cases over ``args.rounds`` rounds, each run in a fresh store."""
    rounds = []
    with _scratch(args.keep) as scratch:
        raw = os.path.join(scratch, "raw")
        simulate_once(args.preset, args.epochs, raw)
        for index in range(args.rounds):
            order = CASES if index % 2 == 0 else CASES[::-1]
            results = {case: case_in_process(case, args, os.path.join(scratch, f"store-{index}-{case}"), raw)
                       for case in order}
            rounds.append({"order": list(order), **results,
                           "overhead_seconds": round(results["prefect"]["seconds"] - results["plain"]["seconds"], 1),
                           "overhead_cpu_seconds": round(results["prefect"]["cpu_seconds"]
                                                         - results["plain"]["cpu_seconds"], 1)})
    overheads = sorted(r["overhead_seconds"] for r in rounds)
    return {
        "benchmark": "prefect_overhead",
        "preset": args.preset,
        "epochs": args.epochs,
        "server": args.api_url or "temporary (started by Prefect in the process)",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": sys.version.split()[0]},
        "rounds": rounds,
        "median_overhead_seconds": overheads[len(overheads) // 2],
        "prefect_over_plain": round(sum(r["prefect"]["seconds"] for r in rounds)
                                    / sum(r["plain"]["seconds"] for r in rounds), 3),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--epochs", type=int, default=None, help="SPFNet epochs (default: the preset's)")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--api-url", default=None, help="a running Prefect server (default: a temporary one)")
    parser.add_argument("--keep", default=None, help="write the stores under this folder and keep them "
                        "(benchmarks/startup.py --store reads one)")
    parser.add_argument("--case", choices=CASES, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--store", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--raw", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case, args.preset, args.epochs, args.store, args.raw)))
        return
    result = measure(args)
    RESULTS.mkdir(exist_ok=True)
    text = json.dumps(result, indent=2)
    (RESULTS / f"prefect_overhead_{args.preset}.json").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
