"""The CLI and the cached path of the flows import only what resolving versions needs (issue 25 item 3).

Each check imports in a fresh interpreter and lists the heavy libraries it loaded; nothing is timed.
torch is still imported by the cached path (the trajectory LSTM's config classes live beside the
network in stages.trajectories.lstm, and the forecast stage reads the trained SPFNet before its cache
check), so only the CLI is held to be free of it.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

DEFERRED = ("open3d", "dask.distributed", "distributed", "prefect")
"""Libraries that neither the CLI nor an all-cached rerun imports: only the code that builds does."""


def loaded(code: str, names: tuple[str, ...]) -> list[str]:
    """Which of ``names`` are in sys.modules after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([n for n in {list(names)!r} if n in sys.modules]))"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_cli_imports_no_heavy_library() -> None:
    assert loaded("import flows.cli", (*DEFERRED, "torch", "dask")) == []


@pytest.mark.parametrize("code", [
    "from flows.reproduce import cached_run, reproduce_or_reuse",
    "import flows.tasks, flows.spf2",
    "from flows.scaling import scaling_or_reuse",
])
def test_cached_path_defers_open3d_dask_and_prefect(code: str) -> None:
    assert loaded(code, DEFERRED) == []
