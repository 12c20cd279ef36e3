"""The baseline stage: one baseline forecaster over every window of a dataset -> a forecasts artifact.

Each Dask task takes a shard of windows of one sequence, reads the raw past scans (``points``
table) and poses (``frames`` table), forecasts N future clouds with the baseline and re-projects
them to range maps with the dataset's range-map spec (Align-ICP+fill then fills the empty pixels), so that
the output is the same ``forecasts`` table that SPFNet writes and one evaluator scores every method.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
from pydantic import Field

from schemas.forecasts import forecasts_table, shard_name
from schemas.meta import ForecastsMeta
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import frames_arrays
from stages.baselines.methods import LABELS, RANGE_MAP_METHODS, Method, MethodConfig, forecast_scans
from stages.core.code_identity import code_identity
from stages.core.compute import DaskParams
from stages.core.datasets import load_dataset
from stages.core.sequences import read_frames_slice, read_points_by_frame
from stages.core.shards import (
    Shard,
    plan_shards,
    shard_frame_rows,
    write_shard_tables,
)
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.geometry.ego_warp import fill_source, filled_from_last
from stages.geometry.rangemap import project, ring_indices


class BaselineParams(DaskParams):
    """Parameters of one baseline run."""

    method: Method
    """identity, gt-ego, align-icp, est-ego, sceneflow, align-icp-plane, the range-map ones (align-icp-fill,
    align-icp-plane-fill, align-icp-plane-ground) or the oracle true-ego (it reads the future poses)."""
    past: int = Field(10, ge=1)
    """M, past frames observed."""
    future: int = Field(10, ge=1)
    """N, future frames forecast."""
    stride: int = Field(1, ge=1)
    """Frames between the origins of consecutive windows."""
    max_gap_factor: float = Field(1.5, gt=1.0)
    """A time step longer than this times the median frame interval breaks a sequence."""
    shard_windows: int = Field(16, ge=1)
    """Windows per Dask task and per output shard."""
    config: MethodConfig = MethodConfig()
    """ICP and scene-flow settings."""


def _rings(last_scan: np.ndarray, spec: RangeMapSpec) -> np.ndarray | None:
    """Ring-mode specs: each warped point keeps the laser ring of its source point in the last scan.

    Every baseline moves the points of the last scan one by one, in scan order, so the rings recovered
    from that scan's order apply to its forecasts. None for uniform specs.
    """
    return ring_indices(last_scan) if spec.mode == "ring" else None


def window_maps(
    method: str, past_scans: list[np.ndarray], past_poses: np.ndarray, future_poses: np.ndarray, spec: RangeMapSpec,
    config: MethodConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Range (N, H, W) float32 metres and validity (N, H, W) of baseline ``method`` for one window.

    past_scans: M clouds (K_i, 3) metres; past_poses (M, 4, 4) and future_poses (N, 4, 4) sensor->world (the
    oracles read the future ones). A range-map method (`RANGE_MAP_METHODS`) projects its forecaster's clouds
    and fills each step's empty pixels from the last scan's own range map (all of it, or its ground pixels).
    """
    on_map = RANGE_MAP_METHODS.get(method)
    forecaster = method if on_map is None else on_map.forecaster
    clouds = forecast_scans(forecaster, past_scans, past_poses, len(future_poses), config, future_poses=future_poses)
    rings = _rings(past_scans[-1], spec)
    maps = [project(np.asarray(cloud, dtype=np.float32), spec, rings) for cloud in clouds]
    range_maps, valid = np.stack([m[0] for m in maps]), np.stack([m[1] for m in maps])
    if on_map is None:
        return range_maps, valid
    return filled_from_last(range_maps, valid, *fill_source(past_scans[-1], spec, rings, on_map.fill, config.ground))


def forecast_shard(store: ArtifactStore, params: BaselineParams, spec: RangeMapSpec, shard: Shard) -> pa.Table:
    """Forecast every window of ``shard``: (windows x N) rows of the forecasts table."""
    sequence = store.get(shard.sequence_version)
    first, last = shard_frame_rows(shard)
    frames = frames_arrays(read_frames_slice(sequence, first, last))
    past_frames = sorted({int(frames["frame"][r - first]) for w in shard.windows for r in w.past_rows})
    scans = read_points_by_frame(sequence, past_frames)
    columns: dict[str, list] = {k: [] for k in ("origin", "step", "frame", "seconds", "range", "mask")}
    for window in shard.windows:
        past = [r - first for r in window.past_rows]
        future = [r - first for r in window.future_rows]
        range_maps, valid = window_maps(
            params.method,
            [scans[int(frames["frame"][r])] for r in past],
            frames["pose"][past],
            frames["pose"][future],
            spec,
            params.config,
        )
        origin = past[-1]
        for step, row in enumerate(future, start=1):
            columns["origin"].append(int(frames["frame"][origin]))
            columns["step"].append(step)
            columns["frame"].append(int(frames["frame"][row]))
            columns["seconds"].append(float(frames["timestamp"][row] - frames["timestamp"][origin]))
        columns["range"].append(range_maps)
        columns["mask"].append(valid)
    return forecasts_table(
        spec,
        shard.windows[0].sequence,
        np.array(columns["origin"]),
        np.array(columns["step"]),
        np.array(columns["frame"]),
        np.array(columns["seconds"]),
        LABELS[params.method],
        np.concatenate(columns["range"]),
        np.concatenate(columns["mask"]),
    )


def run_baseline(store: ArtifactStore, params: BaselineParams, dataset_version: str) -> Artifact:
    """Forecast every window of the dataset with baseline ``params.method``; one forecasts artifact."""
    dataset = load_dataset(store, dataset_version)

    def build(writer: ArtifactWriter) -> None:
        shards = plan_shards(dataset, params.past, params.future, params.stride, params.shard_windows,
                             params.max_gap_factor)
        with params.dask_client() as client:
            rows = write_shard_tables(
                writer,
                client,
                lambda shard: forecast_shard(store, params, dataset.spec, shard),
                shards,
                shard_name,
                desc=f"baseline {params.method}",
            )
        writer.write_meta(
            ForecastsMeta(
                method=LABELS[params.method],
                dataset=dataset.version,
                range_spec=dataset.spec,
                past=params.past,
                future=params.future,
                windows=sum(len(s.windows) for s in shards),
                rows=rows,
            )
        )

    return store.run_stage("forecast", code_identity(__name__), params, [dataset.artifact.version], build)
