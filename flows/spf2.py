"""The SPF2 part of the end-to-end flow: one detector and one tracker under every trajectory pipeline.

    real test scans ──detect──► detections ──track──► past tracks ──CV / LSTM / S-LSTM──► detect-then-forecast
    scan forecasts ──detect──► forecast detections ─┐
                    └──ego (ICP onto the t0 scan)───┴─track over t0-M+1..t0+N──► tracked future = SPF2

Forecast-then-detect runs for every scan forecaster given (SPFNet, which is SPF2, and the baselines)
and for the true future scans (the perfect-forecast upper bound), each under both ego protocols.
Only orchestration lives here (the tasks, one stage entry point each, are in ``flows.tasks``). Each
function takes the flow's ``call(task, *args)`` (a Prefect task run, or the plain body under
``cache_only``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flows.tasks import (
    detect_task,
    ego_task,
    forecast_tracks_task,
    track_task,
    tracked_trajectories_task,
    train_forecaster_on_tracks_task,
)
from stages.evaluate.table3 import TrajectoryMethod
from stages.spfnet.config import WindowConfig
from stages.track.stage import TrackParams
from stages.trajectories.stage import detect_then_forecast_runs
from stages.trajectories.train import TrainForecasterParams, TrainOnTracksParams

TRUE_FUTURE = "true future scans"
EGO_PROTOCOLS = ("estimated", "oracle")


@dataclass(frozen=True)
class DetectorSetup:
    """The detector(s) one set of rows uses: on real scans and on forecast scans (a detector name such
    as ``clustering`` or a detector artifact version), under a label; ``headline``: SPF2's headline rows."""

    label: str
    real: str
    forecasts: str
    headline: bool = False
    forecasters: tuple[str, ...] | None = None
    """Scan forecasters (labels) whose forecasts this detector runs on (None: all; SPFNet always)."""


def forecast_then_detect(
    store: str, dataset: str, detections: str, detector: DetectorSetup, track: TrackParams,
    scan_forecasts: dict[str, str], address: str | None, call: Callable[..., Any], headline: str = "SPFNet",
) -> tuple[dict[str, str], dict[str, TrajectoryMethod], dict[str, str]]:
    """Forecast-then-detect trajectories of every scan forecaster (label -> forecasts version) and of
    the true future scans, under both ego protocols -> ({name: trajectories version}, {name: method},
    {forecaster label: forecast detections version}).

    `detections`: the real-scan detections of `detector.real` (past frames and the true future scans);
    forecast scans are detected with `detector.forecasts`.
    """
    sources: dict[str, str | None] = {**scan_forecasts, TRUE_FUTURE: None}
    predictions, methods, found = {}, {}, {}
    for label, forecasts in sources.items():
        forecast_detections = (
            call(detect_task, store, detector.forecasts, forecasts, address) if forecasts else None
        )
        if forecast_detections:
            found[label] = forecast_detections
        ego = call(ego_task, store, track.past, track.future, dataset, forecasts, address)
        future_detections = "forecasts" if forecasts else "observed"
        for protocol in EGO_PROTOCOLS:
            params = track.model_copy(
                update={"future_detections": future_detections, "ego": protocol, "detections": "artifact"}
            )
            row = f"{'SPF2: SPFNet forecasts' if label == headline else label} (ego: {protocol})"
            name = f"{row} [{detector.label}]"
            predictions[name] = call(
                tracked_trajectories_task, store, params, dataset, detections, forecast_detections,
                ego if protocol == "estimated" else None,
            )
            methods[name] = TrajectoryMethod(
                row=row, pipeline="forecast-then-detect", detector=detector.label,
                headline=detector.headline and label == headline and protocol == "estimated",
            )
    return predictions, methods, found


CONTROL_ROW = "tracker only: coasting over the forecast frames, no detections"


def tracker_only(
    store: str, dataset: str, detections: str, detector: DetectorSetup, track: TrackParams, call: Callable[..., Any],
) -> tuple[dict[str, str], dict[str, TrajectoryMethod]]:
    """The control of forecast-then-detect: the same tracker on the same real-scan detections, going on over
    the N future frames with no detections, so its future is the tracker's own prediction."""
    params = track.model_copy(update={"future_detections": "coast", "ego": "oracle", "detections": "artifact"})
    name = f"{CONTROL_ROW} [{detector.label}]"
    version = call(tracked_trajectories_task, store, params, dataset, detections, None, None)
    return {name: version}, {name: TrajectoryMethod(row=CONTROL_ROW, pipeline="tracker only", detector=detector.label)}


ORACLE_KEYS = {"S-LSTM": "S-LSTM(K=1)", "S-LSTM K=20": "S-LSTM(K=20)"}
"""Method names of the oracle-box rows that differ from the detect-then-forecast keys."""


@dataclass(frozen=True)
class Forecasters:
    """The learned detect-then-forecast forecasters (LSTM, stochastic LSTM model versions) and what they
    learnt from, named in their rows (e.g. ``trained on ground-truth tracks``)."""

    lstm: str
    stochastic: str
    trained_on: str


def detect_then_forecast(
    store: str, tracks: str, detector: str, learned: list[Forecasters], call: Callable[..., Any]
) -> tuple[dict[str, str], dict[str, TrajectoryMethod]]:
    """CV, and each pair of learned forecasters (LSTM and stochastic LSTM, K = 1 and 20), on the tracks of
    a tracks artifact."""
    predictions, methods = {}, {}
    for index, forecasters in enumerate(learned):
        for key, run in detect_then_forecast_runs(forecasters.lstm, forecasters.stochastic).items():
            if key == "CV" and index:
                continue
            label = key if key == "CV" else f"{key} ({forecasters.trained_on})"
            name = f"DtF {label} [{detector}]"
            predictions[name] = call(forecast_tracks_task, store, run.params, tracks, run.model_version)
            methods[name] = TrajectoryMethod(
                row=label.replace(" K=20", ""), pipeline="detect-then-forecast", detector=detector,
                samples=run.params.num_samples,
            )
    return predictions, methods


def tracker_trained(
    store: str, train_set: str, setup: DetectorSetup, track: TrackParams, params: tuple[TrainForecasterParams, ...],
    address: str | None, call: Callable[..., Any],
) -> Forecasters:
    """The symmetric counterpart of fine-tuning the detector on forecasts: the LSTM and stochastic LSTM
    (``params``, in that order) trained on this detector's and tracker's output over the training drives."""
    detections = call(detect_task, store, setup.real, train_set, address)
    tracks = call(track_task, store, track, train_set, detections)
    lstm, stochastic = (
        call(train_forecaster_on_tracks_task, store, TrainOnTracksParams(**p.model_dump()), tracks) for p in params
    )
    return Forecasters(lstm, stochastic, "trained on tracker output")


def oracle_rows(
    store: str, oracle_tracks: str, lstm: str, stochastic: str, call: Callable[..., Any]
) -> tuple[dict[str, str], dict[str, TrajectoryMethod]]:
    """Detect-then-forecast on the tracks of ground-truth boxes: the labelled oracle upper bound of the
    trajectory forecasters (the ground-truth-trained ones)."""
    predictions, methods = {}, {}
    for key, run in detect_then_forecast_runs(lstm, stochastic).items():
        name = f"oracle-tracks+{ORACLE_KEYS.get(key, key)}"
        predictions[name] = call(forecast_tracks_task, store, run.params, oracle_tracks, run.model_version)
        methods[name] = TrajectoryMethod(
            row=f"oracle tracks + {key.removesuffix(' K=20')}", pipeline="oracle boxes",
            detector="ground-truth boxes", samples=run.params.num_samples,
        )
    return predictions, methods


def trajectory_pipelines(
    detectors: list[DetectorSetup], store: str, sets: tuple[str, str], window: WindowConfig, forecasts: dict[str, str],
    gt_trained: Forecasters, on_tracks: tuple[TrainForecasterParams, ...], address: str | None,
    call: Callable[..., Any],
) -> tuple[dict[str, str], dict[str, TrajectoryMethod], dict[str, str], dict[str, str]]:
    """Every trajectory method of Table 3 -> (trajectories versions, what each is, tracks for the tracking table).

    ``sets``: the (training, test) dataset versions. Per detector setup, the same detector and tracker under
    forecast-then-detect (every scan forecaster, both ego protocols), the tracker-only control, and
    detect-then-forecast with the forecasters trained on ground-truth tracks (``gt_trained``) and on that
    detector's and tracker's output over the training drives (``on_tracks``: the LSTM and stochastic LSTM
    training params); the oracle-box rows use the GT boxes. Also returns the detections artifacts of the
    real scans and of SPFNet's forecasts (the AP table).
    """
    train_set, test_set = sets
    track = TrackParams(past=window.past, future=window.future)
    predictions: dict[str, str] = {}
    methods: dict[str, TrajectoryMethod] = {}
    tracking: dict[str, str] = {}
    scored: dict[str, str] = {}
    for setup in detectors:
        detections = call(detect_task, store, setup.real, test_set, address)
        tracks = call(track_task, store, track, test_set, detections)
        fed = {
            k: v for k, v in forecasts.items()
            if k == "SPFNet" or setup.forecasters is None or k in setup.forecasters
        }
        made, rows, found = forecast_then_detect(store, test_set, detections, setup, track, fed, address, call)
        predictions.update(made)
        methods.update(rows)
        made, rows = tracker_only(store, test_set, detections, setup, track, call)
        predictions.update(made)
        methods.update(rows)
        learned = [gt_trained, tracker_trained(store, train_set, setup, track, on_tracks, address, call)]
        made, rows = detect_then_forecast(store, tracks, setup.label, learned, call)
        predictions.update(made)
        methods.update(rows)
        tracking[f"{setup.label} + AB3DMOT-style tracker"] = tracks
        scored[f"{setup.label}: real scans"] = detections
        scored[f"{setup.label}: SPFNet forecasts"] = found["SPFNet"]
    oracle_tracks = call(track_task, store, track.model_copy(update={"detections": "oracle"}), test_set, None)
    made, rows = oracle_rows(store, oracle_tracks, gt_trained.lstm, gt_trained.stochastic, call)
    predictions.update(made)
    methods.update(rows)
    tracking["ground-truth boxes (oracle)"] = oracle_tracks
    return predictions, methods, tracking, scored
