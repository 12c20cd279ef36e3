"""The task library of the flows: one task per stage entry point, and the two ways to call one.

Each task opens the store at ``store_uri``, calls one stage entry point (or two, where a pipeline
step is two stages on one artifact) and returns the version of the artifact it made or found. A flow
runs a task as a Prefect task run (:func:`as_prefect_task`) or, to resolve versions without Prefect
or Dask under ``cache_only``, as a plain function (:func:`as_function`, :func:`cached_result`).

The tasks are plain functions, made Prefect tasks only when a flow runs them (:func:`prefect_task`):
a rerun that finds everything cached never imports Prefect. :func:`runs_as` says how a task's Prefect
runs look and recover: each is named ``<stage>[what it works on]`` (``train[tiny-ego on dataset
1a2b3c4d]``), and the tasks that read raw drives or publish (simulate, ingest, the front pages, the
promotion) are retried after an I/O failure, never after bad input.
"""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple, Self, TypeVar

from schemas.meta import ModelMeta
from stages.baselines.stage import BaselineParams, run_baseline
from stages.core.errors import ArtifactError, InputError
from stages.core.store import ArtifactStore, CacheMiss, cache_only
from stages.detect.config import FinetuneParams, TrainDetectorParams
from stages.detect.stage import DetectParams, run_detect
from stages.detect.train import run_finetune_detector, run_train_detector
from stages.ego.stage import EgoParams, run_estimate_ego
from stages.evaluate.detection_report import DetectionEvalParams, run_evaluate_detections
from stages.evaluate.promotion import (
    CANDIDATE,
    CURRENT,
    PROMOTION_RULE,
    PipelineParams,
    PipelineScores,
    PromotionRule,
    pipeline_parts,
    pipeline_scores,
    run_pipeline_record,
)
from stages.evaluate.promotion import STAGE as PIPELINE_STAGE
from stages.evaluate.scaling_report import ScalingReportParams, run_evaluate_scaling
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
    from prefect.client.schemas.objects import TaskRun
    from prefect.states import State

log = logging.getLogger(__name__)
T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])

STORAGE_RETRIES = 2
"""Retries of a task that reads raw drives or publishes, after a failure that is not bad input."""
RETRY_DELAY_S = 5
BAD_INPUT = (InputError, ArtifactError)
"""Failures that a retry would only repeat: bad input and store contents (a missing or corrupt artifact)."""


class Planned(str):
    """The result of a task call in a plan (flows.graph): no artifact, a placeholder ``#<node>`` (``#<node>.<part>``
    for one of several results, as ``#3.test``) that says which call made it, so that a later call given it (or a
    list holding it) depends on that call."""

    node: int

    def __new__(cls, node: int, part: str = "") -> Self:
        planned = super().__new__(cls, f"#{node}.{part}" if part else f"#{node}")
        planned.node = node
        return planned

    def part(self, name: str) -> Planned:
        """The placeholder of the result ``name`` of the same call."""
        return Planned(self.node, name)


def one_artifact(arguments: dict[str, Any], result: Planned) -> Any:
    """The planned result of a task that returns one artifact version: the placeholder itself."""
    return result


class RunOptions(NamedTuple):
    """How the Prefect runs of one task look and recover, and what its result looks like in a plan."""

    label: Callable[[dict[str, Any]], str]
    """What a run works on, from its arguments by name: the part of its name in brackets."""
    retried: bool
    """It reads raw drives or publishes: retried ``STORAGE_RETRIES`` times after an I/O failure."""
    planned: Callable[[dict[str, Any], Planned], Any]
    """The result of a call in a plan, from its arguments and the call's placeholder (one artifact version:
    the placeholder; a pair of datasets: the placeholder twice)."""


RUN_OPTIONS: dict[Callable[..., Any], RunOptions] = {}


def runs_as(label: Callable[[dict[str, Any]], str], retried: bool = False,
            planned: Callable[[dict[str, Any], Planned], Any] = one_artifact) -> Callable[[F], F]:
    """Decorator of a task: its Prefect runs are named ``<stage>[label(arguments)]`` and, when ``retried``,
    retried after a failure that is not bad input; ``planned`` says what a call returns in a plan (flows.graph).
    The task itself stays the same plain function."""
    def register(task: F) -> F:
        RUN_OPTIONS[task] = RunOptions(label, retried, planned)
        return task
    return register


def stage_of(task: Callable[..., Any]) -> str:
    """The stage name of a task in run names and graphs: ``train_detector_task`` -> ``train-detector``."""
    return task.__name__.removesuffix("_task").replace("_", "-")


def short(version: str) -> str:
    """The version prefix shown in run names (a plan's placeholder whole)."""
    return version if isinstance(version, Planned) else version[:8]


def described(store_uri: str, ref: str | None, absent: str = "true future") -> str:
    """``<stage> <version prefix>`` of an artifact for a run name (only the prefix when the store cannot say;
    ``clustering`` as it is, None as ``absent``: what the task uses instead)."""
    if ref is None or ref == "clustering" or isinstance(ref, Planned):
        return ref or absent
    try:
        return f"{ArtifactStore(store_uri).get(ref).stage} {short(ref)}"
    except (ArtifactError, InputError):
        return short(ref)


def lstm(params: TrainForecasterParams) -> str:
    """The kind of trajectory forecaster a training makes, for its run name."""
    return "stochastic LSTM" if params.stochastic else "LSTM"


def retried_unless_bad_input(task: Task[..., Any], task_run: TaskRun, state: State[Any]) -> bool:
    """Prefect's retry condition of the retried tasks: True unless the run failed on bad input."""
    return not isinstance(state.result(raise_on_failure=False), BAD_INPUT)


def as_prefect_task(task: Callable[..., T], *args: Any) -> T:
    """Run ``task`` as a Prefect task run (inside a flow)."""
    return prefect_task(task)(*args)


def as_function(task: Callable[..., T], *args: Any) -> T:
    """Run ``task`` as a plain function: no Prefect API, no server."""
    return task(*args)


@functools.cache
def prefect_task(task: Callable[..., T]) -> Task[..., T]:
    """The Prefect task of ``task`` (named after it, its runs named and retried as :func:`runs_as` says,
    Prefect's own caching off: the stages cache), made once."""
    from prefect import task as prefect_task_of
    from prefect.cache_policies import NO_CACHE

    options = RUN_OPTIONS[task]
    stage = stage_of(task)

    def run_name(parameters: dict[str, Any]) -> str:
        return f"{stage}[{options.label(parameters)}]"

    retries = {"retries": STORAGE_RETRIES, "retry_delay_seconds": RETRY_DELAY_S,
               "retry_condition_fn": retried_unless_bad_input} if options.retried else {}
    return prefect_task_of(task, cache_policy=NO_CACHE, task_run_name=run_name, **retries)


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


@runs_as(lambda a: f"{a['params'].preset}, {a['params'].drives} drives", retried=True)
def simulate_task(params: SimulateParams, raw_dir: str, dask_address: str | None) -> str:
    """Write the simulated drives (existing drives are left as they are)."""
    run_simulate(params, raw_dir, dask_address)
    return raw_dir


@runs_as(lambda a: f"{os.path.basename(a['raw_dir'].rstrip('/'))} ({a['source']}) as {a['range_map']}", retried=True)
def ingest_task(store_uri: str, raw_dir: str, source: str, range_map: str, dask_address: str | None) -> str:
    """The dataset of the drives in ``raw_dir`` (raw format ``source``), projected with range-map preset
    ``range_map``."""
    params = IngestParams(source=source, path=raw_dir, preset=range_map, dask_address=dask_address)
    return run_ingest(ArtifactStore(store_uri), params).version


@runs_as(lambda a: f"dataset {short(a['dataset'])}, {a['test_sequences']} test drives", planned=lambda a, r: (r.part("train"), r.part("test")))
def split_task(store_uri: str, dataset: str, test_sequences: int) -> tuple[str, str]:
    """(train, test) dataset versions: the first ``test_sequences`` drives by name are the test set."""
    (train,), test = run_split(ArtifactStore(store_uri), dataset, test_sequences)
    return train.version, test.version


@runs_as(lambda a: f"dataset {short(a['dataset'])}, sizes {a['drives']}",
         planned=lambda a, r: ([r.part(f"{n}-drives") for n in a['drives']], r.part("test")))
def subsets_task(store_uri: str, dataset: str, test_sequences: int, drives: tuple[int, ...]) -> tuple[list[str], str]:
    """([train subset version per n], test version): the first n training drives for each n."""
    trains, test = run_split(ArtifactStore(store_uri), dataset, test_sequences, drives)
    return [train.version for train in trains], test.version


# scan forecasting: SPFNet and the baselines


@runs_as(lambda a: f"{a['params'].preset} on dataset {short(a['dataset'])}")
def train_task(store_uri: str, params: TrainParams, dataset: str, nproc: int, threads: int | None = None) -> str:
    """SPFNet trained on a dataset (torchrun with ``nproc`` processes of ``threads`` torch threads)."""
    return run_train(ArtifactStore(store_uri), params, dataset, nproc=nproc, threads=threads).version


@runs_as(lambda a: f"{len(a['models'])} models by validation CD", planned=lambda a, r: list(range(len(a['models']))))
def rank_task(store_uri: str, models: list[str]) -> list[int]:
    """Indices of the SPFNet ``models`` (versions) from the lowest validation CD to the highest; ties keep the
    given order. Validation CD is measured by training on the held-out validation drives of the training split
    (:class:`schemas.meta.ModelMeta`), never on the test drives. In a plan the given order stands."""
    artifacts = ArtifactStore(store_uri)
    val_cd = [artifacts.get(version).read_meta(ModelMeta).val_cd for version in models]
    return sorted(range(len(models)), key=lambda i: val_cd[i])


@runs_as(lambda a: f"model {short(a['model'])} on dataset {short(a['dataset'])}")
def forecast_task(store_uri: str, model: str, dataset: str, dask_address: str | None, label: str | None = None) -> str:
    """SPFNet's forecasts of every window of a dataset."""
    params = ScanForecastParams(dask_address=dask_address, label=label)
    return run_forecast(ArtifactStore(store_uri), params, model, dataset).version


@runs_as(lambda a: f"{a['method']} on dataset {short(a['dataset'])}")
def baseline_task(store_uri: str, method: str, past: int, future: int, dataset: str, dask_address: str | None) -> str:
    """A baseline's forecasts of every window of a dataset."""
    params = BaselineParams(method=method, past=past, future=future, dask_address=dask_address)
    return run_baseline(ArtifactStore(store_uri), params, dataset).version


# detection, ego motion, tracking and trajectories


@runs_as(lambda a: f"{described(a['store_uri'], a['detector'])} on {described(a['store_uri'], a['scans'])}")
def detect_task(store_uri: str, detector: str, scans: str, address: str | None) -> str:
    """Detections of a detector on a dataset's real scans or on a forecasts artifact."""
    return run_detect(ArtifactStore(store_uri), DetectParams(dask_address=address), detector, scans).version


@runs_as(lambda a: f"{a['params'].preset} on dataset {short(a['dataset'])}")
def train_detector_task(store_uri: str, params: TrainDetectorParams, dataset: str, nproc: int,
                        threads: int | None = None) -> str:
    """The learned detector trained on a dataset's real scans and true boxes."""
    return run_train_detector(ArtifactStore(store_uri), params, dataset, nproc, threads=threads).version


@runs_as(lambda a: f"model {short(a['detector'])} on forecasts {short(a['forecasts'])}")
def finetune_detector_task(store_uri: str, params: FinetuneParams, detector: str, forecasts: str, nproc: int,
                           threads: int | None = None) -> str:
    """The learned detector fine-tuned on forecast scans of its training drives and their true boxes."""
    return run_finetune_detector(ArtifactStore(store_uri), params, detector, forecasts, nproc, threads=threads).version


@runs_as(lambda a: f"{described(a['store_uri'], a['forecasts'])} of dataset {short(a['dataset'])}")
def ego_task(store_uri: str, past: int, future: int, dataset: str, forecasts: str | None, address: str | None) -> str:
    """Ego motions of the forecast frames of a forecasts artifact (None: of the true future scans)."""
    params = EgoParams(past=past, future=future, dask_address=address)
    return run_estimate_ego(ArtifactStore(store_uri), params, dataset, forecasts).version


@runs_as(lambda a: described(a['store_uri'], a['detections'], "ground-truth boxes"))
def track_task(store_uri: str, params: TrackParams, dataset: str, detections: str | None) -> str:
    """Past tracks (and whole-sequence tracks) of a detections artifact, or of GT boxes (oracle)."""
    return run_track(ArtifactStore(store_uri), params, dataset, detections).version


@runs_as(lambda a: f"{short(a['detections'])}, {described(a['store_uri'], a['forecast_detections'], 'tracker only')}, "
                   f"ego: {a['params'].ego}")
def tracked_trajectories_task(
    store_uri: str, params: TrackParams, dataset: str, detections: str, forecast_detections: str | None,
    ego: str | None,
) -> str:
    """Forecast-then-detect: track past + forecast frames, read the tracks' future off as the trajectories."""
    store = ArtifactStore(store_uri)
    tracks = run_track(store, params, dataset, detections, forecast_detections, ego)
    return run_forecast_tracks(store, TrajectoryForecastParams(forecaster="tracked"), tracks.version).version


@runs_as(lambda a: f"{a['params'].forecaster}{'' if a['model'] is None else ' ' + short(a['model'])}"
                   f"{'' if a['params'].num_samples == 1 else ' K=' + str(a['params'].num_samples)} on tracks {short(a['tracks'])}")
def forecast_tracks_task(store_uri: str, params: TrajectoryForecastParams, tracks: str, model: str | None) -> str:
    """Detect-then-forecast: trajectories of the tracks alive at each origin."""
    return run_forecast_tracks(ArtifactStore(store_uri), params, tracks, model).version


@runs_as(lambda a: f"{lstm(a['params'])} on dataset {short(a['dataset'])}")
def train_forecaster_task(store_uri: str, params: TrainForecasterParams, dataset: str) -> str:
    """An LSTM trajectory forecaster trained on a dataset's ground-truth tracks."""
    return run_train_trajectory_forecaster(ArtifactStore(store_uri), params, dataset).version


@runs_as(lambda a: f"{lstm(a['params'])} on tracks {short(a['tracks'])}")
def train_forecaster_on_tracks_task(store_uri: str, params: TrainOnTracksParams, tracks: str) -> str:
    """An LSTM trajectory forecaster trained on the tracker's output (a tracks artifact of training drives),
    ground-truth futures as targets."""
    return run_train_trajectory_forecaster_on_tracks(ArtifactStore(store_uri), params, tracks).version


# evaluation and reports


@runs_as(lambda a: ", ".join(short(v) for v in a['forecasts']))
def evaluate_scans_task(store_uri: str, forecasts: list[str], params: ScanEvalParams) -> str:
    """CD / EMD of forecasts artifacts; the report files are copied to ``params.out_dir``."""
    return run_evaluate_scans(ArtifactStore(store_uri), params, forecasts).version


@runs_as(lambda a: f"{len(a['predictions'])} methods")
def evaluate_trajectories_task(store_uri: str, predictions: dict[str, str], out_dir: str) -> str:
    """AADE/AFDE of every method on their one ground truth; the JSON report and the ADE-over-recall plot
    are copied to ``out_dir``."""
    store = ArtifactStore(store_uri)
    gt = shared_ground_truth(store, predictions)
    report = run_evaluate_trajectories(store, TrajectoryEvalParams(), gt, predictions)
    report.export(out_dir)
    return report.version


@runs_as(lambda a: f"{len(a['detections'])} detection sets")
def evaluate_detections_task(store_uri: str, params: DetectionEvalParams, detections: dict[str, str]) -> str:
    """AP|R40 of detections artifacts (label -> version) over the area of ``params``."""
    return run_evaluate_detections(ArtifactStore(store_uri), params, detections).version


@runs_as(lambda a: f"{len(a['tracks'])} trackers")
def evaluate_tracking_task(store_uri: str, params: TrackingEvalParams, dataset: str, tracks: dict[str, str]) -> str:
    """CLEAR-MOT and sAMOTA / AMOTA / AMOTP of whole-sequence tracks on the dataset's boxes."""
    return run_evaluate_tracking(ArtifactStore(store_uri), params, dataset, tracks).version


@runs_as(lambda a: a['params'].title, retried=True)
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


@runs_as(lambda a: f"{a['params'].title}, {len(a['runs'])} seeds", retried=True)
def seeds_report_task(store_uri: str, params: SeedsReportParams, runs: list[dict[str, str]], out_dir: str) -> str:
    """The front page over seeds (``README.md``: every headline number as mean ± std), copied to the top of
    the run's report folder, above the per-seed folders."""
    report = run_evaluate_seeds(ArtifactStore(store_uri), params, runs)
    report.export(out_dir)
    return report.version


@runs_as(lambda a: f"{a['params'].title}: sizes {a['params'].drives}, {len(a['params'].seeds)} seeds", retried=True)
def scaling_report_task(store_uri: str, params: ScalingReportParams, subsets: list[str], identity: str,
                        scans: list[list[str]], trajectories: list[str], out_dir: str) -> str:
    """CD, EMD and SPF2's AADE / AFDE over training drives, mean ± std over seeds (the study's front page and
    plot); the report files are copied to ``out_dir``."""
    report = run_evaluate_scaling(ArtifactStore(store_uri), params, subsets, identity, scans, trajectories)
    report.export(out_dir)
    return report.version


# promotion of a retrained pipeline


@runs_as(lambda a: f"SPFNet {short(a['model'])}, detector {described(a['store_uri'], a['forecast_detector'])}")
def pipeline_task(store_uri: str, model: str, real_detector: str, forecast_detector: str) -> str:
    """The pipeline artifact of an SPFNet model and its detectors (what the retraining alias points at)."""
    params = PipelineParams(spfnet=model, real_detector=real_detector, forecast_detector=forecast_detector)
    return run_pipeline_record(ArtifactStore(store_uri), params).version


@runs_as(lambda a: a['alias'], planned=lambda a, r: None)
def current_pipeline_task(store_uri: str, alias: str) -> tuple[str, str] | None:
    """(stage, version) of what ``alias`` points at: a pipeline, or an SPFNet model (an alias moved by the
    retraining of SPFNet alone, before pipelines); None before the first promotion (and in a plan: a first
    retraining). InputError for another stage."""
    store = ArtifactStore(store_uri)
    target = store.alias_target(alias)
    if target is None:
        return None
    artifact = store.get(target)
    if artifact.stage not in (PIPELINE_STAGE, "train"):
        raise InputError(f"alias {alias!r} points at {target}: neither a pipeline nor an SPFNet model")
    return artifact.stage, artifact.version


@runs_as(lambda a: f"{a['alias']}: candidate {short(a['candidate'])}", retried=True,
         planned=lambda a, r: {"decision": r})
def promote_task(store_uri: str, alias: str, candidate: str, candidate_scans: str, current: str | None,
                 current_scans: str | None, trajectories: str, preset: str) -> dict[str, object]:
    """Decide by :data:`stages.evaluate.promotion.PROMOTION_RULE` whether ``alias`` moves from the ``current``
    pipeline to the ``candidate``: their held-out CDs (single-model scan evaluations) and SPF2 AADEs (methods
    ``candidate`` and ``current`` of one trajectory evaluation).

    The decision goes into the alias's history with the metrics, ``preset`` and the reason, a refusal too
    (with the kept version); a candidate that is the current pipeline decides nothing and is not recorded.
    """
    store = ArtifactStore(store_uri)
    joint = store.get(trajectories)
    scores = pipeline_scores(store.get(candidate_scans), joint, CANDIDATE)
    current_scores = None
    if current is not None and current_scans is not None:
        current_scores = pipeline_scores(store.get(current_scans), joint, CANDIDATE if current == candidate else CURRENT)
    return promotion(store, alias, preset, candidate, scores, current, current_scores)


def promotion(store: ArtifactStore, alias: str, preset: str, candidate: str, scores: PipelineScores,
              current: str | None, current_scores: PipelineScores | None,
              rule: PromotionRule = PROMOTION_RULE) -> dict[str, object]:
    """The decision of ``rule`` on the two pipelines' held-out scores, carried out and recorded in the alias's
    history (reason: the rule's, and the candidate's parts)."""
    verdict = rule.decide(candidate, scores, current, current_scores)
    parts = pipeline_parts(store.get(candidate))
    reason = (f"{verdict.reason}; candidate: SPFNet {parts.spfnet}, detector {parts.forecast_detector} "
              f"(real scans: {parts.real_detector})")
    values = {"candidate": scores.model_dump(),
              "current": current_scores.model_dump() if current_scores else dict.fromkeys(PipelineScores.model_fields)}
    metrics = {f"{who}_{metric}": values[who][metric] for metric in ("cd", "aade") for who in values}
    if verdict.promote:
        store.set_alias(alias, candidate, reason, preset, metrics)
    elif candidate != current:
        store.keep_alias(alias, reason, preset, metrics)
    scored = {f"{who}_{metric}": value for who, by_metric in values.items() for metric, value in by_metric.items()}
    return {"alias": alias, "candidate": candidate, "current": current, **scored, "promoted": verdict.promote,
            "reason": reason, "rule": rule.model_dump(), "production": store.get(alias).version}
