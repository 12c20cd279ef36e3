"""Run the real ``spf2`` command line in a subprocess, as a user would."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPF2 = Path(sys.executable).with_name("spf2")


def spf2_command(*args: str) -> list[str]:
    """The argv of ``spf2 ARGS`` (the installed entry point, or ``python -m flows.cli`` without one)."""
    entry = [str(SPF2)] if SPF2.is_file() else [sys.executable, "-m", "flows.cli"]
    return [*entry, *map(str, args)]


def cli_env(**extra: str) -> dict[str, str]:
    """This environment with one thread per library, no SPF2_DEBUG, and ``extra`` on top."""
    env = {k: v for k, v in os.environ.items() if k != "SPF2_DEBUG"}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    env.update(extra)
    return env


def run_spf2(*args: str, timeout: float = 300, **env: str) -> subprocess.CompletedProcess[str]:
    """Run ``spf2 ARGS`` to completion in the repository root; stdout and stderr captured as text."""
    return subprocess.run(
        spf2_command(*args), check=False, cwd=ROOT, env=cli_env(**env), capture_output=True, text=True,
        timeout=timeout,
    )


def start_spf2(*args: str, **env: str) -> subprocess.Popen[str]:
    """Start ``spf2 ARGS`` without waiting, in its own process group (signal it with killpg); stdout and
    stderr are pipes. It handles Ctrl-C as a command typed in a terminal does, also when the tests run as a
    background job (whose processes inherit an ignored SIGINT from the shell)."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # a child inherits an ignored SIGINT, not a handler
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return subprocess.Popen(
        spf2_command(*args), cwd=ROOT, env=cli_env(**env), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )


def one_line_error(result: subprocess.CompletedProcess[str]) -> str:
    """The single ``error: ...`` line of a failed run; asserts exit code 2 and no traceback."""
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, result.stderr
    return lines[0]
