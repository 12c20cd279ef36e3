"""Shared test fixtures: paths of the real fixture data and one Prefect harness per test session.

With ``SPF2_TEST_MEMORY=<file>`` every test appends one JSON line to the file: its name, the resident memory
of the pytest process after it (MB) and the largest peak of any process the session has started so far
(MB, ``getrusage`` of the children): what benchmarks/suite_memory.py ranks to find the tests that hold most.
"""

from __future__ import annotations

import json
import os
import resource
from pathlib import Path

import numpy as np
import pytest
from real_data import REAL, require


@pytest.fixture(scope="session")
def real_fixtures() -> Path:
    """Root of ../shared/fixtures/real; absent: a skip locally, a failure under CI (real_data.require)."""
    require(REAL)
    return REAL


@pytest.fixture(scope="session")
def prefect_harness():
    """One temporary Prefect server for the whole session (each server start costs 6-10 s)."""
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield os.environ.get("PREFECT_API_URL")


@pytest.fixture(scope="session")
def small_run(tmp_path_factory, prefect_harness) -> tuple[Path, str, dict[str, object]]:
    """(root, store, summary) of one run of the reproduce flow on tests/flow_config.SMALL, made once per session:
    the flow tests read it, and a test that runs another flow on the same drives starts from a copy of its store
    (``shutil.copytree``) instead of building the shared stages again."""
    from flow_config import SMALL

    from flows.prefect_flows import reproduce

    root = tmp_path_factory.mktemp("small-run")
    store = str(root / "store")
    summary = reproduce(preset="small", config=SMALL, store=store, out_dir=str(root / "reports"))
    return root, store, summary


@pytest.fixture()
def scans(tmp_path: Path) -> Path:
    """A folder with one valid 500-point scan."""
    folder = tmp_path / "scans"
    folder.mkdir()
    points = np.c_[np.random.default_rng(0).uniform(-20, 20, (500, 3)), np.zeros(500)].astype(np.float32)
    points.tofile(folder / "000000.bin")
    return folder


@pytest.hookimpl(trylast=True)
def pytest_runtest_logfinish(nodeid: str, location: tuple[str, int | None, str]) -> None:
    """Append the test's memory record to ``SPF2_TEST_MEMORY`` when it is set."""
    target = os.environ.get("SPF2_TEST_MEMORY")
    if not target:
        return
    import psutil

    record = {
        "test": nodeid,
        "rss_mb": round(psutil.Process().memory_info().rss / 2**20, 1),
        "peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "children_peak_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1),
    }
    with open(target, "a") as f:
        f.write(json.dumps(record) + "\n")
