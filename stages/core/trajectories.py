"""The reader of the trajectory tables of an artifact (schemas.trajectories): the predictions of a
trajectories artifact (stage ``trajectories``, or one imported) and the ground truth of the same
samples, which a track artifact and every trajectories artifact built from it hold.

Outside the writers, this is the one module that names the two tables' files.
"""

from __future__ import annotations

from collections.abc import Sequence

import pyarrow as pa

from schemas.trajectories import GROUND_TRUTH_FILE, PREDICTIONS_FILE
from stages.core.errors import InputError
from stages.core.store import Artifact


def require_files(artifact: Artifact, names: Sequence[str], prefix: str = "") -> None:
    """InputError (``prefix`` first, e.g. the method's name) naming the first of ``names`` that
    ``artifact`` lacks."""
    for name in names:
        if name not in artifact.files:
            raise InputError(f"{prefix}artifact {artifact.stage}/{artifact.version} has no {name} (files: {artifact.files})")


def require_ground_truth(artifact: Artifact, prefix: str = "") -> None:
    """InputError (see `require_files`) unless ``artifact`` holds a ground-truth trajectory table."""
    require_files(artifact, [GROUND_TRUTH_FILE], prefix)


def require_predictions(artifact: Artifact) -> None:
    """InputError (see `require_files`) unless ``artifact`` holds a predicted trajectory table."""
    require_files(artifact, [PREDICTIONS_FILE])


def ground_truth_table(artifact: Artifact) -> pa.Table:
    """The ground-truth trajectories (sample, track_id, step, x y metres in the origin's sensor frame)."""
    return artifact.read_table(GROUND_TRUTH_FILE)


def predictions_table(artifact: Artifact) -> pa.Table:
    """The predicted trajectories (the ground truth's columns and mode 0..K-1)."""
    return artifact.read_table(PREDICTIONS_FILE)


def ground_truth_sha256(artifact: Artifact) -> str:
    """The sha256 the manifest records for the ground-truth table (equal hashes: equal tables)."""
    return next(entry.sha256 for entry in artifact.manifest.files if entry.name == GROUND_TRUTH_FILE)


def ground_truth_source(artifact: Artifact) -> str:
    """Where the ground truth was read, as reports name it: ``<version>/<file>``."""
    return f"{artifact.version}/{GROUND_TRUTH_FILE}"


def predictions_source(artifact: Artifact) -> str:
    """Where the predictions were read, as reports name it: ``<version>/<file>``."""
    return f"{artifact.version}/{PREDICTIONS_FILE}"
