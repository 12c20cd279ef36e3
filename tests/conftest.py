"""Shared test fixtures: paths of the real fixture data and one Prefect harness per test session.

With ``SPF2_TEST_MEMORY=<file>`` every test appends one JSON line to the file: its name, the resident memory
of the pytest process after it (MB) and the largest peak of any process the session has started so far
(MB, ``getrusage`` of the children): what benchmarks/suite_memory.py ranks to find the tests that hold most.

The suite runs on pytest-xdist workers (``-n auto``, pyproject.toml; ``SPF2_TEST_WORKERS`` workers, default
the smaller of 2 and the CPU count): each test module is one group that a single worker runs, so a module's
fixtures are made once, and every module that uses the session's flow run (``small_run``) is in one group
that runs first, so that run is made once and its long tests do not wait at the end.
"""

from __future__ import annotations

import json
import os
import resource
from pathlib import Path

import numpy as np
import pytest
from real_data import REAL, require

SHARED_RUN_GROUP = "small-run"
"""The xdist group of the modules that use ``small_run``."""


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """Workers of ``-n auto``: ``SPF2_TEST_WORKERS``, else the smaller of 2 and the CPU count (each worker may
    hold a flow run's 3-4 GB and start Dask or torchrun processes of its own)."""
    return int(os.environ.get("SPF2_TEST_WORKERS", min(2, os.cpu_count() or 1)))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Group the tests for xdist's ``loadgroup``: one group per module, one for the modules that use
    ``small_run``, and those first (a stable sort: the order inside each stays as collected)."""
    shared = {item.module.__name__ for item in items if "small_run" in item.fixturenames}
    for item in items:
        module = item.module.__name__
        item.add_marker(pytest.mark.xdist_group(SHARED_RUN_GROUP if module in shared else module))
    items.sort(key=lambda item: item.module.__name__ not in shared)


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
