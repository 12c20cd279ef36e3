"""Thread counts set by a run: numba keeps compiling after they are set, in any thread (a fresh process each)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

COMPILE_AFTER_SETTING = """
import os, threading
import numba
from stages.core.threads import ThreadCounts, apply_threads

apply_threads(ThreadCounts(numba=1))
results = []

def compile_and_run():
    @numba.njit
    def total(x):
        return x.sum()
    import numpy as np
    results.append(total(np.arange(10.0)))

worker = threading.Thread(target=compile_and_run)  # as a training's prefetch thread compiles
worker.start()
worker.join()
apply_threads(ThreadCounts(numba=2))  # a second setting once numba's pool runs: compiling still works
compile_and_run()
print(results, os.environ["NUMBA_NUM_THREADS"], numba.get_num_threads())
"""


def test_numba_compiles_after_the_thread_counts_are_set():
    """numba imported before the counts are set (its default is one thread per core): the first pool takes the
    preset's count, and the environment keeps agreeing with it, so later compilations do not fail."""
    result = subprocess.run([sys.executable, "-c", COMPILE_AFTER_SETTING], check=False, cwd=ROOT,
                            capture_output=True, text=True, timeout=600, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["[45.0,", "45.0]", "1", "1"]
