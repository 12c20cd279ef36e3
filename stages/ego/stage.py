"""The ego stage: forecast scans (or the true future scans) -> ego motion of every forecast frame.

For every window of M past + N future frames of the dataset, each of the N forecast scans is
registered onto the observed scan at the origin t0 (stages.geometry.ego.estimate_motions: ICP
started from the last observed frame-to-frame motion), giving the motion that maps forecast
frame t0 + k into frame t0. Sources: a forecasts artifact (its range maps turned back into points)
or, with no forecasts artifact, the true future scans (the perfect-forecast upper bound). Dask runs
one task per shard of windows; the result is one ``ego_motions`` table.
"""

from __future__ import annotations

import functools

import numpy as np
import pyarrow as pa
from pydantic import Field

from schemas.ego import EGO_FILE, ego_table
from schemas.meta import EgoMeta
from schemas.tables import frames_arrays
from stages.core.code_identity import code_identity
from stages.core.compute import DaskParams, each_result
from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.forecasts import ForecastsView, load_forecasts
from stages.core.sequences import read_frames_slice, read_points_by_frame
from stages.core.shards import (
    Shard,
    plan_shards,
    shard_frame_rows,
)
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.geometry.ego import estimate_motions, observed_step
from stages.geometry.rangemap import unproject
from stages.geometry.registration import RegistrationConfig

STAGE = "ego"
OBSERVED = "observed"


class EgoParams(DaskParams):
    """Windows and registration settings of the ego-motion estimate."""

    past: int = Field(10, ge=2)
    """M: past frames of a window (the last is the origin; the one before gives the first guess)."""
    future: int = Field(10, ge=1)
    """N: forecast frames per window."""
    stride: int = Field(1, ge=1)
    """Frames between the origins of consecutive windows."""
    shard_windows: int = Field(16, ge=1)
    """Windows per Dask task."""
    registration: RegistrationConfig = RegistrationConfig()


def _forecast_scans(forecasts: ForecastsView, sequence: str, origins: list[int]) -> dict:
    """{(origin, step): forecast points (P, 3)} of one sequence's windows from a forecasts artifact."""
    out = {}
    for name in forecasts.shards:
        rows = forecasts.arrays(name, filters=[("sequence", "=", sequence), ("origin_frame", "in", origins)])
        for origin, step, rng, mask in zip(rows["origin_frame"], rows["step"], rows["range"], rows["mask"], strict=True):
            out[(int(origin), int(step))] = unproject(rng, mask, forecasts.spec)
    return out


def estimate_shard(store: ArtifactStore, params: EgoParams, forecasts_version: str | None, shard: Shard) -> pa.Table:
    """Ego motions of every window of ``shard``: (windows x N) rows of the ego-motions table."""
    sequence = store.get(shard.sequence_version)
    first, last = shard_frame_rows(shard)
    frames = frames_arrays(read_frames_slice(sequence, first, last))
    frame_of = [int(f) for f in frames["frame"]]
    name = shard.windows[0].sequence
    origins = [frame_of[w.origin_row - first] for w in shard.windows]
    needed = origins if forecasts_version else [frame_of[r - first] for w in shard.windows for r in w.future_rows]
    scans = read_points_by_frame(sequence, sorted(set(needed) | set(origins)))
    if forecasts_version:
        forecasts = load_forecasts(store, forecasts_version)
        predicted = _forecast_scans(forecasts, name, origins)
    rows_origin, rows_step, motions = [], [], []
    for window, origin in zip(shard.windows, origins, strict=True):
        if forecasts_version:
            keys = [(origin, k) for k in range(1, len(window.future_rows) + 1)]
            missing = [k for k in keys if k not in predicted]
            if missing:
                raise InputError(f"forecasts {forecasts_version}: no forecast of {name} origin {origin} step {missing[0][1]}")
            sources = [predicted[k] for k in keys]
        else:
            sources = [scans[frame_of[r - first]] for r in window.future_rows]
        o = window.origin_row - first
        guess = observed_step(frames["pose"][o - 1], frames["pose"][o])
        motions.append(estimate_motions(sources, scans[origin], guess, params.registration))
        rows_origin += [origin] * len(sources)
        rows_step += list(range(1, len(sources) + 1))
    source = forecasts.meta.method if forecasts_version else OBSERVED
    return ego_table([name] * len(rows_step), np.array(rows_origin), np.array(rows_step), source, np.concatenate(motions))


def run_estimate_ego(
    store: ArtifactStore, params: EgoParams, dataset_version: str, forecasts_version: str | None = None
) -> Artifact:
    """Stage entry: ego motions of the forecast frames of every window (forecasts, or the true future scans)."""
    dataset = load_dataset(store, dataset_version)
    if forecasts_version is not None:
        forecasts = load_forecasts(store, forecasts_version)
        if forecasts.meta.dataset != dataset.version:
            raise InputError(
                f"artifact {forecasts.artifact.stage}/{forecasts.version} is not a forecast of dataset {dataset.version}"
            )
    inputs = [dataset.artifact.version] + ([forecasts_version] if forecasts_version else [])

    def build(writer: ArtifactWriter) -> None:
        shards = plan_shards(dataset, params.past, params.future, params.stride, params.shard_windows)
        with params.dask_client() as client:
            task = functools.partial(estimate_shard, store, params, forecasts_version)
            by_position = dict(each_result(client, task, shards, "ego"))
        table = pa.concat_tables([by_position[i] for i in range(len(shards))])
        writer.write_table(EGO_FILE, table)
        writer.write_meta(
            EgoMeta(
                source=table.column("source")[0].as_py() if table.num_rows else OBSERVED,
                dataset=dataset.version,
                forecasts=forecasts_version,
                rows=table.num_rows,
            )
        )

    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build)
