"""Which tests hold the most memory: the test suite run once with a memory record per test (issue 25).

Runs ``pytest -q`` (with the arguments given after ``--``) with ``SPF2_TEST_MEMORY`` set, so that every
test appends its record (tests/conftest.py: resident MB of the pytest process after the test, its peak,
and the largest peak of any process the session started so far). Reports the peaks of the pytest
process and of its children, the tests after which the pytest process had grown most (what a test
left resident: module fixtures, caches), and the tests during which the children's peak rose (the test
whose subprocess was the largest so far). A sampler also sums the resident memory of the pytest process
and all its live descendants (Dask workers, torchrun ranks, CLI subprocesses) every quarter second: the
suite's peak at one moment (an upper bound: pages shared between processes count once per process) and
the test that was running then. The load average is recorded before and after.

Usage: python benchmarks/suite_memory.py [--top 15] [-- pytest arguments, e.g. tests/test_x.py]
Writes JSON to stdout and to benchmarks/results/suite_memory.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

RESULTS = Path(__file__).resolve().parent / "results" / "suite_memory.json"
REPO = Path(__file__).resolve().parents[1]


def tree_rss_mb(root: psutil.Process) -> float:
    """Resident MB of ``root`` and its live descendants, summed."""
    total = 0
    for process in [root, *root.children(recursive=True)]:
        try:
            total += process.memory_info().rss
        except psutil.Error:
            continue
    return total / 2**20


class TreeSampler(threading.Thread):
    """Samples ``tree_rss_mb`` of a process every ``period`` seconds until stopped; keeps the peak and how
    many per-test records ``record`` held then (the running test is the next one)."""

    def __init__(self, pid: int, record: Path, period: float = 0.25) -> None:
        super().__init__(daemon=True)
        self.root, self.record, self.period = psutil.Process(pid), record, period
        self.peak_mb, self.tests_done_at_peak = 0.0, 0
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.period):
            try:
                total = tree_rss_mb(self.root)
            except psutil.Error:
                return
            if total > self.peak_mb:
                self.peak_mb = total
                self.tests_done_at_peak = len(self.record.read_text().splitlines()) if self.record.exists() else 0


def run_suite(pytest_args: list[str], record: Path) -> tuple[int, float, TreeSampler]:
    """Run the suite with the per-test record written to ``record``: (exit code, wall seconds, sampler)."""
    env = {**os.environ, "SPF2_TEST_MEMORY": str(record)}
    start = time.perf_counter()
    suite = subprocess.Popen([sys.executable, "-m", "pytest", "-q", *pytest_args], cwd=REPO, env=env)
    sampler = TreeSampler(suite.pid, record)
    sampler.start()
    code = suite.wait()
    sampler.done.set()
    sampler.join()
    return code, time.perf_counter() - start, sampler


def ranked(records: list[dict], top: int) -> dict[str, list[dict]]:
    """The tests that grew the pytest process most, and those during which the children's peak rose."""
    grew, children = [], []
    for before, after in zip([{"rss_mb": 0.0, "children_peak_mb": 0.0}, *records], records, strict=False):
        grew.append({"test": after["test"], "grew_mb": round(after["rss_mb"] - before["rss_mb"], 1),
                     "rss_mb": after["rss_mb"]})
        if after["children_peak_mb"] > before["children_peak_mb"]:
            children.append({"test": after["test"], "children_peak_mb": after["children_peak_mb"]})
    grew.sort(key=lambda r: -r["grew_mb"])
    children.sort(key=lambda r: -r["children_peak_mb"])
    return {"pytest_process_grew_most": grew[:top], "largest_children": children[:top]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--top", type=int, default=15)
    args, pytest_args = parser.parse_known_args()
    pytest_args = [a for a in pytest_args if a != "--"]
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder:
        record = Path(folder) / "memory.jsonl"
        code, wall, sampler = run_suite(pytest_args, record)
        records = [json.loads(line) for line in record.read_text().splitlines()] if record.exists() else []
    at_peak = sampler.tests_done_at_peak
    result = {
        "machine": f"{platform.node()}, {os.cpu_count()} cores",
        "pytest_args": pytest_args,
        "exit_code": code,
        "wall_s": round(wall, 1),
        "tests": len(records),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "pytest_process_peak_mb": max((r["peak_mb"] for r in records), default=None),
        "children_peak_mb": max((r["children_peak_mb"] for r in records), default=None),
        "process_tree_peak_mb": round(sampler.peak_mb, 1),
        "running_at_tree_peak": records[at_peak]["test"] if at_peak < len(records) else "session teardown",
        **ranked(records, args.top),
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
