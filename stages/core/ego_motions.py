"""The reader of an ego artifact (stage ``ego``; stages.ego writes it): its ``ego_motions`` table
(schemas.ego) as motions by window.

Outside the writer, this is the one module that names the table's file.
"""

from __future__ import annotations

import numpy as np

from schemas.ego import EGO_FILE, ego_motions_by_window
from stages.core.errors import InputError
from stages.core.store import Artifact


def read_ego_motions(ego: Artifact) -> dict[tuple[str, int], np.ndarray]:
    """{(sequence, origin frame t0): motions (N, 4, 4) of steps 1..N, each mapping the sensor frame of
    t0 + k into that of t0 (metres)} of an ego artifact; InputError when it holds no ego-motions table."""
    if EGO_FILE not in ego.files:
        raise InputError(f"artifact {ego.stage}/{ego.version} has no {EGO_FILE}")
    return ego_motions_by_window(ego.read_table(EGO_FILE))
