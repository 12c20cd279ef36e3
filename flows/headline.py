"""SPF2 as one pipeline of one SPFNet model, shared by the data-scaling study and retraining.

    labelled drives ──train-detector──► pretrained detector: detects real scans
    SPFNet ──forecast the labelled drives──► fine-tune it on them: detects forecast scans
    SPFNet ──forecast the test drives──► forecast-then-detect (estimated ego): SPF2's trajectories

The task calls are those of the headline rows of ``spf2 reproduce`` (flows.spf2.forecast_then_detect with
the detector set-up of flows.reproduce.run_pipeline), only the detector learns from the labelled drives
instead of every training drive. Without a learned detector preset both detectors are ``clustering`` and
nothing is fine-tuned. The fine-tuned detector's inputs are the pretrained detector and the model's
forecasts, so it is rebuilt exactly when the SPFNet model changed. Each function takes the flow's
``call(task, *args)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flows.reproduce import ReproduceConfig
from flows.spf2 import DetectorSetup, forecast_then_detect
from flows.tasks import (
    detect_task,
    finetune_detector_task,
    forecast_task,
    forecast_tracks_task,
    track_task,
    train_detector_task,
    train_forecaster_task,
)
from stages.evaluate.promotion import CLUSTERING
from stages.spfnet.config import WindowConfig
from stages.track.stage import TrackParams
from stages.trajectories.stage import TrajectoryForecastParams

LEARNED = "learned, fine-tuned on forecasts"
"""The label of the learned detector's rows (as in reproduce)."""
REFERENCES = ("DtF CV", "DtF LSTM")
"""The detect-then-forecast references: constant velocity, and the LSTM trained on the labelled drives'
ground-truth tracks, both on the tracks of the real-scan detections."""


def torch_threads(config: ReproduceConfig) -> int | None:
    """The torch thread count of the setting's trainings (None: torch's default)."""
    return config.threads.torch if config.threads else None


def pretrained_detector(config: ReproduceConfig, store: str, labelled: str, nproc: int, call: Callable[..., Any]) -> str:
    """The detector of real scans: the learned preset trained on the labelled drives' scans and boxes, or
    ``clustering`` when the setting has no learned detector."""
    if not config.detector_preset:
        return CLUSTERING
    return call(train_detector_task, store, config.detector_params(), labelled, nproc, torch_threads(config))


def detector_setup(
    config: ReproduceConfig, store: str, model: str, labelled: str, pretrained: str, nproc: int,
    address: str | None, call: Callable[..., Any],
) -> DetectorSetup:
    """SPF2's detectors for SPFNet ``model``: ``pretrained`` on real scans and, fine-tuned on the model's
    forecasts of the labelled drives, on forecast scans (both ``clustering`` without a learned detector)."""
    if pretrained == CLUSTERING:
        return DetectorSetup(CLUSTERING, CLUSTERING, CLUSTERING, headline=True)
    forecasts = call(forecast_task, store, model, labelled, address)
    finetuned = call(finetune_detector_task, store, config.finetune_params(), pretrained, forecasts, nproc,
                     torch_threads(config))
    return DetectorSetup(LEARNED, pretrained, finetuned, headline=True)


def track_params(window: WindowConfig) -> TrackParams:
    return TrackParams(past=window.past, future=window.future)


def spf2_trajectories(
    store: str, test_set: str, window: WindowConfig, setup: DetectorSetup, forecasts: str, address: str | None,
    call: Callable[..., Any],
) -> str:
    """SPF2's headline trajectories (estimated ego) of SPFNet ``forecasts`` of the test drives."""
    detections = call(detect_task, store, setup.real, test_set, address)
    predictions, methods, _ = forecast_then_detect(
        store, test_set, detections, setup, track_params(window), {"SPFNet": forecasts}, address, call
    )
    return next(predictions[name] for name, method in methods.items() if method.headline)


def detect_then_forecast_reference(
    config: ReproduceConfig, store: str, test_set: str, labelled: str, window: WindowConfig, real_detector: str,
    address: str | None, call: Callable[..., Any],
) -> dict[str, str]:
    """{REFERENCES name: trajectories version}: detect and track on the real past scans of the test drives,
    then forecast the tracks (no SPFNet involved)."""
    track = track_params(window)
    detections = call(detect_task, store, real_detector, test_set, address)
    tracks = call(track_task, store, track, test_set, detections)
    lstm = call(train_forecaster_task, store, config.forecaster_params(window.past, window.future, False), labelled)
    cv, learned = REFERENCES
    return {cv: call(forecast_tracks_task, store, TrajectoryForecastParams(), tracks, None),
            learned: call(forecast_tracks_task, store, TrajectoryForecastParams(forecaster="lstm"), tracks, lstm)}
