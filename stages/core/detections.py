"""The reader of a detections artifact (stage ``detections``; the detect stage and the imports of
outside detections write it): its ``detections`` table (schemas.detections), one row per box.

Outside the writers, this is the one module that names the table's file. The track stage also takes a
sequence artifact's true boxes as detections (`detections_or_boxes`).
"""

from __future__ import annotations

import pyarrow as pa

from schemas.detections import DETECTIONS_FILE
from stages.core.datasets import BOXES_FILE
from stages.core.errors import InputError
from stages.core.sequences import boxes_table
from stages.core.store import Artifact


def read_detections(detections: Artifact) -> pa.Table:
    """Every row of a detections artifact's table (sequence, frame, origin_frame, step, category,
    x y z l w h yaw metres/radians in the sensor frame of its scan, score), in stored order."""
    return detections.read_table(DETECTIONS_FILE)


def detections_or_boxes(artifact: Artifact) -> pa.Table:
    """The detections table of a detections artifact, else the boxes table of a sequence artifact;
    InputError when ``artifact`` holds neither."""
    if DETECTIONS_FILE in artifact.files:
        return read_detections(artifact)
    if BOXES_FILE in artifact.files:
        return boxes_table(artifact)
    names = (DETECTIONS_FILE, BOXES_FILE)
    raise InputError(f"detections artifact {artifact.version} has none of {names} (files: {artifact.files})")
