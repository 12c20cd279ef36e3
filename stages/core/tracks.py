"""The reader of a track artifact (stage ``track``; stages.track writes it): the past tracks of every
sample, the same tracks over the forecast frames (forecast-then-detect only), the whole-sequence
tracks, and the horizon of its windows. Its ground-truth trajectories are read with
stages.core.trajectories.

Outside the writer, this is the one module that names the track tables' files.
"""

from __future__ import annotations

from collections.abc import Sequence

import pyarrow as pa

from schemas.trajectories import FUTURE_TRACKS_FILE, GROUND_TRUTH_FILE, PAST_TRACKS_FILE, SEQUENCE_TRACKS_FILE
from stages.core.store import Artifact
from stages.core.trajectories import require_files


def require_tracks(tracks: Artifact, future: bool = False) -> None:
    """InputError unless a track artifact holds past tracks and ground truth (and, when ``future``, future tracks)."""
    require_files(tracks, [PAST_TRACKS_FILE, GROUND_TRUTH_FILE] + ([FUTURE_TRACKS_FILE] if future else []))


def past_tracks(tracks: Artifact, columns: Sequence[str] | None = None) -> pa.Table:
    """Rows of the past-tracks table (schemas.trajectories.PAST_TRACKS_SCHEMA: sample, track_id, step
    -(M-1)..0, category, box in the origin's sensor frame, score, observed), ``columns`` of them (None: all)."""
    return tracks.read_table(PAST_TRACKS_FILE, columns=None if columns is None else list(columns))


def has_future_tracks(tracks: Artifact) -> bool:
    """True when the artifact tracked the forecast frames too (forecast-then-detect)."""
    return FUTURE_TRACKS_FILE in tracks.files


def future_tracks(tracks: Artifact, columns: Sequence[str] | None = None) -> pa.Table:
    """Rows of the future-tracks table (the past tracks' schema, steps 1..N), ``columns`` of them (None: all)."""
    return tracks.read_table(FUTURE_TRACKS_FILE, columns=None if columns is None else list(columns))


def sequence_tracks(tracks: Artifact) -> pa.Table:
    """The whole-sequence tracks as a ``boxes`` table (each box in its frame's sensor frame); InputError
    when the artifact holds none."""
    require_files(tracks, [SEQUENCE_TRACKS_FILE])
    return tracks.read_table(SEQUENCE_TRACKS_FILE)


def future_steps(tracks: Artifact) -> int:
    """N, the future frames of each sample of a track artifact."""
    return int(tracks.params["future"])
