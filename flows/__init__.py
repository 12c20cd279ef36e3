"""Prefect flows and the ``spf2`` command line: orchestration only, the work is in ``stages``."""

import os

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
