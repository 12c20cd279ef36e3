"""``spf2 --version``: the installed package's version and, in a git checkout, its commit (no torch import)."""

from __future__ import annotations

import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

PACKAGE = "spf2"
SOURCE_ROOT = Path(__file__).resolve().parents[1]
"""The folder holding ``flows/``: the repository root of an editable install."""


def git_commit(root: Path = SOURCE_ROOT) -> str | None:
    """The short commit of the checkout at ``root`` (``-dirty`` with uncommitted changes to tracked files);
    None outside a git checkout or without git."""
    if not (root / ".git").exists():
        return None
    try:
        done = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=12"],
                              capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() or None if done.returncode == 0 else None


def version_line() -> str:
    """``spf2 0.1.0 (commit 3ce4b28f0a1b)``, or ``spf2 0.1.0`` outside a checkout."""
    try:
        installed = version(PACKAGE)
    except PackageNotFoundError:
        installed = "(not installed)"
    commit = git_commit()
    return f"{PACKAGE} {installed}" + (f" (commit {commit})" if commit else "")
