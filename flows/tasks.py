"""The task library of the flows: one task per stage entry point, and the two ways to call one.

Each task opens the store at ``store_uri``, calls one stage entry point (or two, where a pipeline
step is two stages on one artifact) and returns the version of the artifact it made or found. A flow
runs a task as a Prefect task run (:func:`as_prefect_task`) or, to resolve versions without Prefect
or Dask under ``cache_only``, as a plain function (:func:`as_function`, :func:`cached_result`).

The tasks are plain functions, made Prefect tasks only when a flow runs them (:func:`prefect_task`):
a rerun that finds everything cached never imports Prefect.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

from stages.baselines.stage import BaselineParams, run_baseline
from stages.core.store import ArtifactStore, CacheMiss, cache_only
from stages.detect.config import FinetuneParams, TrainDetectorParams
from stages.detect.stage import DetectParams, run_detect
from stages.detect.train import run_finetune_detector, run_train_detector
from stages.ego.stage import EgoParams, run_estimate_ego
from stages.evaluate.detection_report import DetectionEvalParams, run_evaluate_detections
from stages.evaluate.scaling_report import (
    ScalingReportParams,
    run_evaluate_scaling,
    should_promote,
    single_method_cd,
)
from stages.evaluate.scan_report import ScanEvalParams, run_evaluate_scans
from stages.evaluate.seeds_report import SeedsReportParams, run_evaluate_seeds
from stages.evaluate.summary_report import SummaryParams, run_evaluate_summary
from stages.evaluate.tracking_report import TrackingEvalParams, run_evaluate_tracking
from stages.evaluate.trajectory_report import (
    TrajectoryEvalParams,
    run_evaluate_trajectories,
    shared_ground_truth,
)
from stages.ingest.stage import IngestParams, run_ingest, run_split
from stages.simulate.config import SimulateParams
from stages.simulate.stage import run_simulate
from stages.spfnet.config import TrainParams
from stages.spfnet.stage import ScanForecastParams, run_forecast
from stages.spfnet.train import run_train
from stages.track.stage import TrackParams, run_track
from stages.trajectories.stage import TrajectoryForecastParams, run_forecast_tracks
from stages.trajectories.train import (
    TrainForecasterParams,
    TrainOnTracksParams,
    run_train_trajectory_forecaster,
    run_train_trajectory_forecaster_on_tracks,
)

if TYPE_CHECKING:
    from prefect import Task

log = logging.getLogger(__name__)
T = TypeVar("T")


def as_prefect_task(task: Callable[..., T], *args: Any) -> T:
    """Run ``task`` as a Prefect task run (inside a flow)."""
    return prefect_task(task)(*args)


def as_function(task: Callable[..., T], *args: Any) -> T:
    """Run ``task`` as a plain function: no Prefect API, no server."""
    return task(*args)


@functools.cache
def prefect_task(task: Callable[..., T]) -> Task[..., T]:
    """The Prefect task of ``task`` (named after it, Prefect's own caching off: the stages cache), made once."""
    from prefect import task as prefect_task_of
    from prefect.cache_policies import NO_CACHE

    return prefect_task_of(task, cache_policy=NO_CACHE)


def cached_result(pipeline: Callable[[Callable[..., Any]], T]) -> T | None:
    """What ``pipeline(as_function)`` returns when every stage it calls is a cache hit, else None.

    The pipeline's tasks run as plain functions under ``cache_only``: no Prefect server, no Dask
    cluster, nothing built; the first stage that would have to build stops it (it reads, and may copy
    report files out, but writes no artifact).
    """
    try:
        with cache_only():
            return pipeline(as_function)
    except CacheMiss as miss:
        log.info("not all cached (%s): running the flow", miss)
        return None


# data: simulate, ingest, split


def simulate_task(params: SimulateParams, raw_dir: str, dask_address: str | None) -> str:
    """Write the simulated drives (existing drives are left as they are)."""
    run_simulate(params, raw_dir, dask_address)
    return raw_dir


def ingest_task(store_uri: str, raw_dir: str, range_map: str, dask_address: str | None) -> str:
    """The dataset of the KITTI raw drives in ``raw_dir``, projected with range-map preset ``range_map``."""
    params = IngestParams(source="kitti-raw", path=raw_dir, preset=range_map, dask_address=dask_address)
    return run_ingest(ArtifactStore(store_uri), params).version


def split_task(store_uri: str, dataset: str, test_sequences: int) -> tuple[str, str]:
    """(train, test) dataset versions: the first ``test_sequences`` drives by name are the test set."""
    (train,), test = run_split(ArtifactStore(store_uri), dataset, test_sequences)
    return train.version, test.version


def subsets_task(store_uri: str, dataset: str, test_sequences: int, drives: tuple[int, ...]) -> tuple[list[str], str]:
    """([train subset version per n], test version): the first n training drives for each n."""
    trains, test = run_split(ArtifactStore(store_uri), dataset, test_sequences, drives)
    return [train.version for train in trains], test.version


# scan forecasting: SPFNet and the baselines


def train_task(store_uri: str, params: TrainParams, dataset: str, nproc: int, threads: int | None = None) -> str:
    """SPFNet trained on a dataset (torchrun with ``nproc`` processes of ``threads`` torch threads)."""
    return run_train(ArtifactStore(store_uri), params, dataset, nproc=nproc, threads=threads).version


def forecast_task(store_uri: str, model: str, dataset: str, dask_address: str | None, label: str | None = None) -> str:
    """SPFNet's forecasts of every window of a dataset."""
    params = ScanForecastParams(dask_address=dask_address, label=label)
    return run_forecast(ArtifactStore(store_uri), params, model, dataset).version


def baseline_task(store_uri: str, method: str, past: int, future: int, dataset: str, dask_address: str | None) -> str:
    """A baseline's forecasts of every window of a dataset."""
    params = BaselineParams(method=method, past=past, future=future, dask_address=dask_address)
    return run_baseline(ArtifactStore(store_uri), params, dataset).version


# detection, ego motion, tracking and trajectories


def detect_task(store_uri: str, detector: str, scans: str, address: str | None) -> str:
    """Detections of a detector on a dataset's real scans or on a forecasts artifact."""
    return run_detect(ArtifactStore(store_uri), DetectParams(dask_address=address), detector, scans).version


def train_detector_task(store_uri: str, params: TrainDetectorParams, dataset: str, nproc: int,
                        threads: int | None = None) -> str:
    """The learned detector trained on a dataset's real scans and true boxes."""
    return run_train_detector(ArtifactStore(store_uri), params, dataset, nproc, threads=threads).version


def finetune_detector_task(store_uri: str, params: FinetuneParams, detector: str, forecasts: str, nproc: int,
                           threads: int | None = None) -> str:
    """The learned detector fine-tuned on forecast scans of its training drives and their true boxes."""
    return run_finetune_detector(ArtifactStore(store_uri), params, detector, forecasts, nproc, threads=threads).version


def ego_task(store_uri: str, past: int, future: int, dataset: str, forecasts: str | None, address: str | None) -> str:
    """Ego motions of the forecast frames of a forecasts artifact (None: of the true future scans)."""
    params = EgoParams(past=past, future=future, dask_address=address)
    return run_estimate_ego(ArtifactStore(store_uri), params, dataset, forecasts).version


def track_task(store_uri: str, params: TrackParams, dataset: str, detections: str | None) -> str:
    """Past tracks (and whole-sequence tracks) of a detections artifact, or of GT boxes (oracle)."""
    return run_track(ArtifactStore(store_uri), params, dataset, detections).version


def tracked_trajectories_task(
    store_uri: str, params: TrackParams, dataset: str, detections: str, forecast_detections: str | None,
    ego: str | None,
) -> str:
    """Forecast-then-detect: track past + forecast frames, read the tracks' future off as the trajectories."""
    store = ArtifactStore(store_uri)
    tracks = run_track(store, params, dataset, detections, forecast_detections, ego)
    return run_forecast_tracks(store, TrajectoryForecastParams(forecaster="tracked"), tracks.version).version


def forecast_tracks_task(store_uri: str, params: TrajectoryForecastParams, tracks: str, model: str | None) -> str:
    """Detect-then-forecast: trajectories of the tracks alive at each origin."""
    return run_forecast_tracks(ArtifactStore(store_uri), params, tracks, model).version


def train_forecaster_task(store_uri: str, params: TrainForecasterParams, dataset: str) -> str:
    """An LSTM trajectory forecaster trained on a dataset's ground-truth tracks."""
    return run_train_trajectory_forecaster(ArtifactStore(store_uri), params, dataset).version


def train_forecaster_on_tracks_task(store_uri: str, params: TrainOnTracksParams, tracks: str) -> str:
    """An LSTM trajectory forecaster trained on the tracker's output (a tracks artifact of training drives),
    ground-truth futures as targets."""
    return run_train_trajectory_forecaster_on_tracks(ArtifactStore(store_uri), params, tracks).version


# evaluation and reports


def evaluate_scans_task(store_uri: str, forecasts: list[str], params: ScanEvalParams) -> str:
    """CD / EMD of forecasts artifacts; the report files are copied to ``params.out_dir``."""
    return run_evaluate_scans(ArtifactStore(store_uri), params, forecasts).version


def evaluate_trajectories_task(store_uri: str, predictions: dict[str, str], out_dir: str) -> str:
    """AADE/AFDE of every method on their one ground truth; the JSON report and the ADE-over-recall plot
    are copied to ``out_dir``."""
    store = ArtifactStore(store_uri)
    gt = shared_ground_truth(store, predictions)
    report = run_evaluate_trajectories(store, TrajectoryEvalParams(), gt, predictions)
    report.export(out_dir)
    return report.version


def evaluate_detections_task(store_uri: str, params: DetectionEvalParams, detections: dict[str, str]) -> str:
    """AP|R40 of detections artifacts (label -> version) over the area of ``params``."""
    return run_evaluate_detections(ArtifactStore(store_uri), params, detections).version


def evaluate_tracking_task(store_uri: str, params: TrackingEvalParams, dataset: str, tracks: dict[str, str]) -> str:
    """CLEAR-MOT and sAMOTA / AMOTA / AMOTP of whole-sequence tracks on the dataset's boxes."""
    return run_evaluate_tracking(ArtifactStore(store_uri), params, dataset, tracks).version


def summary_report_task(
    store_uri: str, params: SummaryParams, scans: str, trajectories: str, tracking: str, detection: str,
    out_dir: str, models: tuple[str, ...] = (),
) -> str:
    """The run's front page (``README.md``, with the models' budgets and learning curves), copied to the top
    of its report folder."""
    report = run_evaluate_summary(
        ArtifactStore(store_uri), params, scans, trajectories, tracking, models, detection
    )
    report.export(out_dir)
    return report.version


def seeds_report_task(store_uri: str, params: SeedsReportParams, runs: list[dict[str, str]], out_dir: str) -> str:
    """The front page over seeds (``README.md``: every headline number as mean ± std), copied to the top of
    the run's report folder, above the per-seed folders."""
    report = run_evaluate_seeds(ArtifactStore(store_uri), params, runs)
    report.export(out_dir)
    return report.version


def scaling_report_task(store_uri: str, drives: tuple[int, ...], evaluations: list[str], out_dir: str) -> str:
    """CD/EMD over training drives; the report files are copied to ``out_dir``."""
    report = run_evaluate_scaling(ArtifactStore(store_uri), ScalingReportParams(drives=drives), evaluations)
    report.export(out_dir)
    return report.version


# promotion of a retrained model


def current_model_task(store_uri: str, alias: str) -> str | None:
    """The model version ``alias`` points at, or None before the first promotion."""
    store = ArtifactStore(store_uri)
    target = store.alias_target(alias)
    return None if target is None else store.get(target).version


def promote_task(store_uri: str, alias: str, candidate: str, candidate_eval: str, current: str | None,
                 current_eval: str | None) -> dict[str, object]:
    """Move ``alias`` to ``candidate`` when there is no current model or the candidate's CD is lower."""
    store = ArtifactStore(store_uri)
    candidate_cd = single_method_cd(store.get(candidate_eval))
    current_cd = single_method_cd(store.get(current_eval)) if current_eval else None
    promote = should_promote(candidate, candidate_cd, current, current_cd)
    if promote:
        store.set_alias(alias, candidate)
    return {"alias": alias, "candidate": candidate, "candidate_cd": candidate_cd, "current": current,
            "current_cd": current_cd, "promoted": promote, "production": store.get(alias).version}
