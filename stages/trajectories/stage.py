"""Trajectory forecasting stage of the detect-then-forecast pipeline.

`run_forecast_tracks`: past tracks of a track artifact -> N-step trajectory forecasts of every
track alive at a sample's origin (`trajectories.parquet`, K modes), next to the same samples'
ground truth (`gt_trajectories.parquet`, copied from the track artifact). Forecaster `lstm` is a
model of the training stage (`stages.trajectories.train`); forecaster `tracked` is SPF2's
forecast-then-detect: the forecast is the track's own positions over the forecast frames
(`future_tracks.parquet` of a track artifact that tracked detections on forecast scans).

`detect_then_forecast_runs`: the forecasters of the trajectory table (CV, LSTM, stochastic LSTM with
K = 1 and 20), each run on the past tracks of the track stage (detect-then-forecast).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
import pyarrow as pa
from pydantic import Field

from schemas.meta import TracksMeta, TrajectoriesMeta
from schemas.trajectories import GROUND_TRUTH_FILE, NUM_PAST_KEY, PREDICTIONS_FILE, trajectories_table
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.tracks import future_steps, future_tracks, past_tracks, require_tracks
from stages.core.trajectories import ground_truth_table
from stages.trajectories.examples import past_tracks_arrays
from stages.trajectories.forecasters import constant_velocity, fill_past, tracked_future
from stages.trajectories.train import load_forecaster

if TYPE_CHECKING:
    from stages.trajectories.lstm import TrajectoryLSTM

STAGE = "trajectories"


class TrajectoryForecastParams(StageParams):
    """Forecasting of the future trajectories of tracked objects (not of scans)."""

    forecaster: Literal["constant-velocity", "lstm", "tracked"] = "constant-velocity"
    """`tracked`: forecast-then-detect, the tracks' own positions on the forecast frames (deterministic)."""
    num_samples: int = Field(1, ge=1)
    """K: forecasts per track (the paper evaluates stochastic forecasters with K = 1 and K = 20)."""
    fit_frames: int = Field(3, ge=2)
    """Constant velocity (and `tracked` past a track's last frame): fit over this many last frames."""
    seed: int = 0
    """Seed of the stochastic forecaster's noise."""


@dataclass(frozen=True)
class ForecasterRun:
    """One detect-then-forecast forecaster of the trajectory table: its parameters and its trained model."""

    params: TrajectoryForecastParams
    model_version: str | None = None
    """Trained forecaster artifact (``params.forecaster == "lstm"``); None for constant velocity."""


def detect_then_forecast_runs(lstm_version: str, stochastic_version: str) -> dict[str, ForecasterRun]:
    """The forecasters run on every set of past tracks (the paper's Table 3): constant velocity, the
    LSTM, and the stochastic LSTM with K = 1 and K = 20 samples -> {key: run}, keys ``CV``, ``LSTM``,
    ``S-LSTM``, ``S-LSTM K=20``."""
    lstm = TrajectoryForecastParams(forecaster="lstm")
    return {
        "CV": ForecasterRun(TrajectoryForecastParams()),
        "LSTM": ForecasterRun(lstm, lstm_version),
        "S-LSTM": ForecasterRun(lstm, stochastic_version),
        "S-LSTM K=20": ForecasterRun(lstm.model_copy(update={"num_samples": 20}), stochastic_version),
    }


def forecast(
    xy: np.ndarray,
    valid: np.ndarray,
    num_steps: int,
    params: TrajectoryForecastParams,
    model: TrajectoryLSTM | None = None,
) -> np.ndarray:
    """Forecast past tracks xy (T, M, 2), valid (T, M) -> (T, K, N, 2) metres with the chosen forecaster."""
    if params.forecaster == "constant-velocity":
        one = constant_velocity(xy, valid, num_steps, params.fit_frames)
        return np.repeat(one, params.num_samples, axis=1)
    if model.config.future != num_steps:
        raise InputError(f"forecaster predicts {model.config.future} steps, samples need {num_steps}")
    from stages.trajectories.lstm import lstm_forecast

    filled = fill_past(xy, valid) if xy.shape[0] else xy
    return lstm_forecast(model, filled, params.num_samples, params.seed)


def run_forecast_tracks(
    store: ArtifactStore, params: TrajectoryForecastParams, tracks_version: str, model_version: str | None = None
) -> Artifact:
    """Stage entry: forecast every track of a track artifact -> predicted + GT trajectory tables."""
    if params.forecaster == "lstm" and model_version is None:
        raise InputError("forecaster='lstm' needs a trained forecaster artifact (model_version)")
    if params.forecaster == "tracked" and params.num_samples != 1:
        raise InputError("forecaster='tracked' is deterministic: num_samples must be 1")
    inputs = [tracks_version] + ([model_version] if params.forecaster == "lstm" else [])

    def build(writer: ArtifactWriter) -> None:
        tracks_art = store.get(tracks_version)
        tracks_meta = tracks_art.read_meta(TracksMeta)
        require_tracks(tracks_art, future=params.forecaster == "tracked")
        table = past_tracks(tracks_art)
        gt = ground_truth_table(tracks_art)
        num_past = int((table.schema.metadata or {})[NUM_PAST_KEY])
        num_steps = future_steps(tracks_art)
        model = load_forecaster(store, model_version) if params.forecaster == "lstm" else None
        if params.forecaster == "tracked":
            both = pa.concat_tables([table, future_tracks(tracks_art).cast(table.schema)])
            samples, ids, xy, valid = past_tracks_arrays(both, num_past, num_steps)
            pred = tracked_future(xy, valid, num_past, params.fit_frames)
        else:
            samples, ids, xy, valid = past_tracks_arrays(table, num_past)
            pred = forecast(xy, valid, num_steps, params, model)  # (T, K, N, 2)
        num, k, n = pred.shape[:3]
        track_rows = np.repeat(np.arange(num), k * n)
        writer.write_table(
            PREDICTIONS_FILE,
            trajectories_table(
                num_steps,
                [samples[i] for i in track_rows],
                ids[track_rows],
                np.tile(np.arange(1, n + 1), num * k),
                pred.reshape(-1, 2),
                modes=np.tile(np.repeat(np.arange(k), n), num),
            ),
        )
        writer.write_table(GROUND_TRUTH_FILE, gt)
        writer.write_meta(
            TrajectoriesMeta(
                method=f"{params.forecaster} K={params.num_samples}",
                detections=tracks_meta.detections,
                future_detections=tracks_meta.future_detections,
                oracle=tracks_meta.oracle,
                num_tracks=int(num),
            )
        )

    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build)
