"""Which tests hold the most memory: the test suite run once with a memory record per test (issue 25).

Runs ``pytest -q`` (with the arguments given after ``--``) with ``SPF2_TEST_MEMORY`` set, so that every
test appends its record (tests/conftest.py: resident MB of the pytest process after the test, its peak,
and the largest peak of any process the session started so far). Reports the peaks of the pytest
process and of its children, the tests after which the pytest process had grown most (what a test
left resident: module fixtures, caches), and the tests during which the children's peak rose (the test
whose subprocess was the largest so far). The load average is recorded before and after.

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
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "suite_memory.json"
REPO = Path(__file__).resolve().parents[1]


def run_suite(pytest_args: list[str], record: Path) -> tuple[int, float]:
    """Run the suite with the per-test record written to ``record``: (exit code, wall seconds)."""
    env = {**os.environ, "SPF2_TEST_MEMORY": str(record)}
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", *pytest_args], cwd=REPO, env=env, check=False)
    return done.returncode, time.perf_counter() - start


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
        code, wall = run_suite(pytest_args, record)
        records = [json.loads(line) for line in record.read_text().splitlines()] if record.exists() else []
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
        **ranked(records, args.top),
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
