"""Shared test fixtures: paths of the real fixture data and one Prefect harness per test session."""

from __future__ import annotations

import os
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


@pytest.fixture()
def scans(tmp_path: Path) -> Path:
    """A folder with one valid 500-point scan."""
    folder = tmp_path / "scans"
    folder.mkdir()
    points = np.c_[np.random.default_rng(0).uniform(-20, 20, (500, 3)), np.zeros(500)].astype(np.float32)
    points.tofile(folder / "000000.bin")
    return folder
