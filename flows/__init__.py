"""Prefect flows and the ``spf2`` command line: orchestration only, the work is in ``stages``."""

import os

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
# the temporary Prefect server of a flow run needs more than Prefect's default 20 s to start on a
# busy 2-core machine (it then fails the whole run); a user's own setting wins
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")

DEFAULT_PRESET = "tiny"
"""The end-to-end setting (flows.reproduce.PRESETS) the flows and their commands run unless told otherwise."""
PRESET_NAMES = ("tiny", "tiny-clustering", "bench", "kitti-1s", "kitti-3s")
"""The names of flows.reproduce.PRESETS, for the commands' help (which must not import the flows)."""
DEFAULT_REPORTS = "reports"
"""The folder the flows copy their human-readable reports into (one sub-folder per run)."""
PRODUCTION_ALIAS = "production"
"""The first part of the alias retraining moves to a better model (the model other runs use), one per preset."""


def production_alias(preset: str) -> str:
    """The alias that retraining of ``preset`` moves by default: ``production-<preset>``."""
    return f"{PRODUCTION_ALIAS}-{preset}"
