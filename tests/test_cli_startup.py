"""The CLI and the cached path of the flows import only what resolving versions needs (issue 25 item 3).

Each check imports in a fresh interpreter and lists the heavy libraries it loaded; nothing is timed.
An all-cached rerun itself is held to import none of them in tests/test_flows_reproduce.py.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

DEFERRED = ("open3d", "dask.distributed", "distributed", "prefect", "torch")
"""Libraries that neither the CLI nor an all-cached rerun imports: only the code that builds does."""


def loaded(code: str, names: tuple[str, ...]) -> list[str]:
    """Which of ``names`` are in sys.modules after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([n for n in {list(names)!r} if n in sys.modules]))"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_cli_imports_no_heavy_library() -> None:
    assert loaded("import flows.cli", (*DEFERRED, "torch", "dask")) == []


@pytest.mark.parametrize("code", [
    "from flows.definitions import cached, run_or_reuse",
    "import flows.tasks, flows.spf2",
    "import flows.scaling, flows.retrain, flows.graph",
])
def test_cached_path_defers_torch_open3d_dask_and_prefect(code: str) -> None:
    assert loaded(code, DEFERRED) == []
