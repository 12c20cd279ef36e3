"""The end-to-end Prefect flow: simulate -> ingest -> split -> train SPFNet -> forecast + baselines
-> scan metrics (Table 1), and detect-then-forecast trajectories -> AADE/AFDE (Table 3 protocol).

Only orchestration lives here: which stage runs on which artifacts. Every task body is one stage
entry point; the stages cache by content, so a rerun with nothing changed does no work and a run
after new drives arrive redoes only what those drives change.
"""

from __future__ import annotations

import json
import os

from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from stages.core.config import StageParams, pick_preset
from stages.core.store import ArtifactStore
from stages.baselines.stage import BaselineParams, run_baseline
from stages.evaluate.scans import ScanEvalParams, run_evaluate_scans
from stages.ingest.stage import IngestParams, run_ingest, run_subset, split_names
from stages.simulate import preset_params, run_simulate
from stages.spfnet.forecast import ForecastParams, run_forecast
from stages.spfnet.presets import get_preset as train_preset
from stages.spfnet.train import run_train


class ReproduceConfig(StageParams):
    """One named end-to-end setting: which data, which range map, which model, which baselines."""

    simulate: str
    """Simulator dataset preset (stages.simulate.config.PRESETS)."""
    range_map: str
    """Range-map preset of the frames tables (stages.geometry.rangemap.PRESETS)."""
    train: str
    """SPFNet training preset (stages.spfnet.presets.PRESETS); it fixes M and N."""
    test_sequences: int
    """Drives held out for testing (the first ones by name, fixed as data grows)."""
    baselines: tuple[str, ...] = ("identity", "gt-ego", "align-icp", "est-ego", "sceneflow")
    horizons: tuple[float, ...] = (1.0, 3.0)
    """Report horizons in seconds."""


PRESETS: dict[str, ReproduceConfig] = {
    "tiny": ReproduceConfig(
        simulate="tiny", range_map="tiny-32x512", train="tiny", test_sequences=1, horizons=(0.5,)
    ),
    "kitti-1s": ReproduceConfig(
        simulate="kitti-like", range_map="paper-120x1024", train="kitti-1s", test_sequences=4, horizons=(1.0,)
    ),
    "kitti-3s": ReproduceConfig(
        simulate="kitti-like", range_map="paper-120x1024", train="kitti-3s", test_sequences=4, horizons=(1.0, 3.0)
    ),
}


@task(cache_policy=NO_CACHE)
def simulate_task(preset: str, raw_dir: str, dask_address: str | None) -> str:
    """Write the simulated drives of ``preset`` (existing drives are left as they are)."""
    run_simulate(preset_params(preset), raw_dir, dask_address)
    return raw_dir


@task(cache_policy=NO_CACHE)
def ingest_task(store_uri: str, raw_dir: str, range_map: str, dask_address: str | None) -> str:
    params = IngestParams(source="kitti-raw", path=raw_dir, preset=range_map, dask_address=dask_address)
    return run_ingest(ArtifactStore(store_uri), params).version


@task(cache_policy=NO_CACHE)
def split_task(store_uri: str, dataset: str, test_sequences: int) -> tuple[str, str]:
    """(train, test) dataset versions."""
    store = ArtifactStore(store_uri)
    train_names, test_names = split_names(store.get(dataset).meta["sequence_names"], test_sequences)
    return (
        run_subset(store, dataset, train_names, "train").version,
        run_subset(store, dataset, test_names, "test").version,
    )


@task(cache_policy=NO_CACHE)
def train_task(store_uri: str, preset: str, dataset: str, nproc: int) -> str:
    return run_train(ArtifactStore(store_uri), train_preset(preset), dataset, nproc=nproc).version


@task(cache_policy=NO_CACHE)
def forecast_task(store_uri: str, model: str, dataset: str, dask_address: str | None) -> str:
    params = ForecastParams(dask_address=dask_address)
    return run_forecast(ArtifactStore(store_uri), params, model, dataset).version


@task(cache_policy=NO_CACHE)
def baseline_task(store_uri: str, method: str, past: int, future: int, dataset: str, dask_address: str | None) -> str:
    params = BaselineParams(method=method, past=past, future=future, dask_address=dask_address)
    return run_baseline(ArtifactStore(store_uri), params, dataset).version


@task(cache_policy=NO_CACHE)
def evaluate_scans_task(
    store_uri: str, forecasts: list[str], horizons: tuple[float, ...], out_dir: str, dask_address: str | None
) -> str:
    params = ScanEvalParams(horizons=horizons, out_dir=out_dir, dask_address=dask_address)
    return run_evaluate_scans(ArtifactStore(store_uri), params, forecasts).version


def default_raw_dir(store_uri: str, simulate_preset: str) -> str:
    """Where simulated drives go by default: ``<store>/_raw/<preset>`` for a local store."""
    store = ArtifactStore(store_uri)
    if not store.is_local:
        raise ValueError("a non-local store needs an explicit raw folder (raw_dir)")
    return os.path.join(store.root, "_raw", simulate_preset)


@flow(name="spf2-reproduce", log_prints=True)
def reproduce(
    preset: str = "tiny",
    store: str = "data/",
    raw_dir: str | None = None,
    out_dir: str = "reports",
    nproc: int = 1,
    dask_address: str | None = None,
) -> dict[str, object]:
    """Run the whole pipeline of ``preset``; returns the artifact versions and the report folder."""
    config = pick_preset(PRESETS, preset, "reproduce")
    raw = raw_dir or default_raw_dir(store, config.simulate)
    report_dir = os.path.join(out_dir, preset)
    simulate_task(config.simulate, raw, dask_address)
    dataset = ingest_task(store, raw, config.range_map, dask_address)
    train_set, test_set = split_task(store, dataset, config.test_sequences)
    model = train_task(store, config.train, train_set, nproc)
    window = train_preset(config.train).window
    forecasts = [forecast_task(store, model, test_set, dask_address)]
    forecasts += [
        baseline_task(store, method, window.past, window.future, test_set, dask_address)
        for method in config.baselines
    ]
    scans = evaluate_scans_task(store, forecasts, config.horizons, os.path.join(report_dir, "scans"), dask_address)
    summary = {
        "preset": preset,
        "dataset": dataset,
        "train_dataset": train_set,
        "test_dataset": test_set,
        "model": model,
        "forecasts": forecasts,
        "scan_report": scans,
        "report_dir": report_dir,
    }
    write_summary(report_dir, summary)
    return summary


def write_summary(report_dir: str, summary: dict[str, object]) -> None:
    """Write ``summary.json`` (every artifact version of the run) into the report folder."""
    os.makedirs(report_dir, exist_ok=True)
    tmp = os.path.join(report_dir, ".summary.json.tmp")
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=2)
    os.replace(tmp, os.path.join(report_dir, "summary.json"))

