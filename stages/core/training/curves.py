"""The learning curve a trainer writes into its model artifact: one row per epoch, ``curve.csv``.

Every trainer (SPFNet, the detector) writes its curve with `curve_csv` under `CURVE_FILE`, each with its own
columns; `read_curve` reads it back from a model artifact. No other module names the file.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence

from stages.core.errors import InputError
from stages.core.store import Artifact

CURVE_FILE = "curve.csv"


def curve_csv(rows: list[dict[str, float]], fields: Sequence[str]) -> bytes:
    """The curve rows (one dict per epoch with keys ``fields``) as CSV bytes, columns in ``fields`` order."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(fields), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue().encode()


def read_curve(model: Artifact) -> list[dict[str, str]]:
    """The curve rows of a model artifact, one dict of column -> text per epoch (InputError if it has none)."""
    if CURVE_FILE not in model.files:
        raise InputError(f"artifact {model.stage}/{model.version} has no learning curve ({CURVE_FILE})")
    return list(csv.DictReader(io.StringIO(model.read_bytes(CURVE_FILE).decode())))
