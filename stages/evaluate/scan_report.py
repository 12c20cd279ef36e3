"""The scan-evaluation stage: forecast artifacts in, Table-1 report artifact out (CD, EMD, pictures).

Scores every forecasts row of every given forecast artifact on Dask (one task per shard) against
the truth of its dataset, aggregates per step, per horizon and on average, and writes the report:
``table1.md``/``table1.csv`` (methods x settings), ``scan_metrics.json`` (one record per method
and step), ``settings.json``, ``frames.json`` (one record per scored frame), ``report.md`` and
PNG pictures. With ``out_dir`` the same files are also written to that local folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from schemas.meta import ScanEvaluationMeta
from schemas.tables import frames_arrays
from stages.core.code_identity import code_identity
from stages.core.compute import DaskParams, each_result
from stages.core.datasets import DatasetView, load_dataset
from stages.core.errors import InputError
from stages.core.forecasts import ForecastsView, forecasts_view
from stages.core.reports import SCAN_TABLE_FILE, SETTINGS_FILE, settings_json
from stages.core.sequences import frames_table, read_points_by_frame
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.evaluate.scan_metrics import FrameScore, Truth, score_dicts, score_shard
from stages.evaluate.scan_plots import bev_figure, horizon_figure, range_figure
from stages.evaluate.table1 import (
    report_markdown,
    setting_records,
    step_records,
    table1,
    table_csv,
    table_markdown,
)
from stages.geometry.emd import EMD_POINTS
from stages.geometry.rangemap import unproject

if TYPE_CHECKING:
    import pandas as pd

STAGE = "evaluate-scans"


class ScanEvalParams(DaskParams):
    """Parameters of the scan evaluation."""

    truth: Truth = "points"
    """``points``: raw scans (default); ``rangemap``: range-map reconstructions of the true scans."""
    emd_points: int = Field(EMD_POINTS, ge=1)
    """Subsample size of each cloud for the exact EMD."""
    seed: int = 0
    """Seed of the EMD subsamples."""
    horizons: tuple[float, ...] = (1.0, 3.0)
    """Settings: forecast horizons in seconds."""
    origin_stride: int = Field(1, ge=1)
    """Score only windows whose origin frame is a multiple of this (1 = every window)."""
    out_dir: str | None = Field(default=None, exclude=True)
    """Also write the report files to this local folder. Not part of the version."""


@dataclass(frozen=True)
class ForecastInput:
    """A forecast artifact (with its typed metadata and shards), its dataset and the dataset's label in the report."""

    forecasts: ForecastsView
    dataset: DatasetView
    label: str


def dataset_name(dataset: Artifact) -> str:
    """Report name of a dataset: its source and, for a subset, its label."""
    source = dataset.params.get("source")
    label = dataset.params.get("label")
    return "-".join(str(part) for part in (source or "dataset", label) if part)


def resolve_forecasts(store: ArtifactStore, versions: list[str]) -> list[ForecastInput]:
    """Load forecast artifacts and their datasets; InputError for a wrong stage, empty or mismatched one."""
    if not versions:
        raise InputError("no forecast artifact given")
    views = [forecasts_view(store.get(v)) for v in versions]
    datasets: dict[str, DatasetView] = {}
    for view in views:
        if view.meta.dataset not in datasets:
            datasets[view.meta.dataset] = load_dataset(store, view.meta.dataset)
    sources = [dataset_name(d.artifact) for d in datasets.values()]
    labels = {
        v: (s if sources.count(s) == 1 else f"{s}:{v[:6]}") for v, s in zip(datasets, sources, strict=True)
    }
    inputs = []
    for view in views:
        dataset = datasets[view.meta.dataset]
        if not view.shards or not view.meta.rows:
            raise InputError(f"forecast {view.version} ({view.meta.method}) is empty: no rows")
        if view.spec != dataset.spec:
            raise InputError(
                f"forecast {view.version}: range-map spec {view.spec!r} does not match its dataset "
                f"{dataset.version}'s {dataset.spec!r}"
            )
        inputs.append(ForecastInput(view, dataset, labels[dataset.version]))
    return inputs


def score_all(params: ScanEvalParams, inputs: list[ForecastInput]) -> pd.DataFrame:
    """Score every shard of every forecast on Dask -> one row per scored frame (with a dataset column)."""
    import pandas as pd

    tasks = [(fi, shard) for fi in inputs for shard in fi.forecasts.shards]
    rows: list[dict] = []

    def score(task: tuple[ForecastInput, str]) -> list[FrameScore]:
        """One Dask task: the frame scores of one shard of one forecast."""
        fi, shard = task
        return score_shard(fi.forecasts, shard, fi.dataset.by_name(), fi.dataset.spec, params.truth,
                           params.emd_points, params.seed, params.origin_stride)

    with params.dask_client() as client:
        by_position = dict(each_result(client, score, tasks, "score scans"))
    for position in sorted(by_position):  # task order, not completion order: the same rows give the same bytes
        rows.extend({**r, "dataset": tasks[position][0].label} for r in score_dicts(by_position[position]))
    if not rows:
        raise InputError("no forecast frame was scored (origin_stride may skip every window)")
    return pd.DataFrame(rows).astype({"cd": float, "cd_sum": float, "emd": float})


def example_pictures(inputs: list[ForecastInput], frames: pd.DataFrame) -> dict[str, bytes]:
    """BEV and range-map pictures of one window common to all forecasts of each dataset, last common step."""
    pictures: dict[str, bytes] = {}
    for label in dict.fromkeys(fi.label for fi in inputs):
        mine = [fi for fi in inputs if fi.label == label]
        rows = frames[frames["dataset"] == label]
        keys = rows.groupby(["sequence", "origin_frame"])["forecast"].nunique()
        common = keys[keys == rows["forecast"].nunique()]
        sequence, origin = (common.index[0] if len(common) else keys.index[0])
        at = rows[(rows["sequence"] == sequence) & (rows["origin_frame"] == origin)]
        step = int(at.groupby("forecast")["step"].max().min())
        frame = int(at.loc[at["step"] == step, "frame"].iloc[0])
        spec = mine[0].dataset.spec
        ranges, clouds = {}, {}
        for fi in mine:
            found = _forecast_row(fi, sequence, origin, step)
            if found is not None:
                ranges[fi.forecasts.meta.method], mask = found
                clouds[fi.forecasts.meta.method] = unproject(ranges[fi.forecasts.meta.method], mask, spec)
        seq_artifact = mine[0].dataset.by_name()[sequence]
        scans = read_points_by_frame(seq_artifact, [origin, frame])
        true_range = _true_range(seq_artifact, frame)
        caption = f"{label} {sequence} origin frame {origin}, step {step} (frame {frame})"
        pictures[f"bev-{_safe(label)}.png"] = bev_figure(scans[origin], clouds, scans[frame], caption)
        pictures[f"range-{_safe(label)}.png"] = range_figure(true_range, ranges, caption)
    return pictures


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in label)


def _forecast_row(fi: ForecastInput, sequence: str, origin: int, step: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(range (H,W), mask (H,W)) of one forecasts row, or None when the forecast lacks it."""
    filters = [("sequence", "=", sequence), ("origin_frame", "=", origin), ("step", "=", step)]
    for shard in fi.forecasts.shards:
        arrays = fi.forecasts.arrays(shard, filters=filters)
        if len(arrays["step"]):
            return arrays["range"][0], arrays["mask"][0]
    return None


def _true_range(sequence: Artifact, frame: int) -> np.ndarray:
    """Range map (H,W) of one frame of a sequence artifact."""
    table = frames_table(sequence, filters=[("frame", "=", frame)])
    return frames_arrays(table)["range"][0]


def build_report(params: ScanEvalParams, inputs: list[ForecastInput], frames: pd.DataFrame) -> dict[str, bytes]:
    """Every report file: {name: bytes}."""
    steps = step_records(frames)
    settings = [
        record
        for label in dict.fromkeys(frames["dataset"])
        for record in setting_records(frames[frames["dataset"] == label], params.horizons, label)
    ]
    table = table1(settings)
    sources = {}
    for fi in inputs:
        method = fi.forecasts.meta.method
        sources[method] = ", ".join(filter(None, [sources.get(method), fi.forecasts.version]))
    files = {
        SCAN_TABLE_FILE: table_markdown(table).encode(),
        "table1.csv": table_csv(table).encode(),
        "scan_metrics.json": json.dumps(steps, indent=2).encode(),
        SETTINGS_FILE: settings_json(settings),
        "frames.json": frames.replace({np.nan: None}).to_json(orient="records", indent=1).encode(),
        "report.md": report_markdown(table, settings, params.truth, params.emd_points, params.seed,
                                     sources).encode(),
        "cd_by_step.png": horizon_figure(steps, "cd", "m^2"),
        "emd_by_step.png": horizon_figure(steps, "emd", "m"),
    }
    files.update(example_pictures(inputs, frames))
    return files


def run_evaluate_scans(store: ArtifactStore, params: ScanEvalParams, forecast_versions: list[str]) -> Artifact:
    """Score forecast artifacts against their datasets; publish (and optionally copy out) the report."""
    inputs = resolve_forecasts(store, forecast_versions)

    def build(writer: ArtifactWriter) -> None:
        frames = score_all(params, inputs)
        for name, data in build_report(params, inputs, frames).items():
            writer.write_bytes(name, data)
        writer.write_meta(
            ScanEvaluationMeta(truth=params.truth, methods=sorted(frames["method"].unique()), frames=len(frames))
        )

    artifact = store.run_stage(STAGE, code_identity(__name__), params, [fi.forecasts.version for fi in inputs], build)
    if params.out_dir:
        artifact.export(params.out_dir)
    return artifact
