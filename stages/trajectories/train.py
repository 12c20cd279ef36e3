"""Training stage of the detect-then-forecast pipeline's learned trajectory forecaster.

`run_train_trajectory_forecaster`: LSTM encoder-decoder (deterministic or stochastic) trained on
ground-truth tracks of a dataset's `boxes` tables -> model artifact (`forecaster.pt`);
`load_forecaster` reads it back.
"""

from __future__ import annotations

import torch
from pydantic import Field

from schemas.meta import TrajectoryModelMeta
from stages.core.config import StageParams
from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.sequences import read_sequences
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.weights import load_weights
from stages.trajectories.examples import gt_examples
from stages.trajectories.lstm import (
    LSTMConfig,
    TrainConfig,
    TrajectoryLSTM,
    load_model,
    save_model,
    train_lstm,
)

CODE_VERSION = "1"
STAGE = "trajectory-forecaster"
MODEL_FILE = "forecaster.pt"
HISTORY_FILE = "history.json"


class TrainForecasterParams(StageParams):
    """Training of an LSTM trajectory forecaster on ground-truth tracks."""

    past: int = Field(10, ge=2)
    """M: past positions of each example (the last is the origin)."""
    future: int = Field(10, ge=1)
    """N: future positions the forecaster learns to predict."""
    stride: int = Field(1, ge=1)
    categories: tuple[str, ...] = ("Car",)
    stochastic: bool = False
    """Stochastic variant: noise input and variety loss, K samples at test time."""
    noise_dim: int = Field(16, ge=1)
    """Noise width of the stochastic variant."""
    embed: int = Field(32, ge=1)
    hidden: int = Field(64, ge=1)
    train: TrainConfig = TrainConfig()


def run_train_trajectory_forecaster(
    store: ArtifactStore, params: TrainForecasterParams, dataset_version: str
) -> Artifact:
    """Stage entry: train the LSTM forecaster on the dataset's GT tracks -> model artifact."""

    def build(writer: ArtifactWriter) -> None:
        sequences = read_sequences(load_dataset(store, dataset_version))
        past, future = gt_examples(
            sequences, params.past, params.future, params.stride, params.categories
        )
        if past.shape[0] < 2:
            raise InputError(
                f"dataset {dataset_version}: only {past.shape[0]} GT tracks of {params.categories} span "
                f"{params.past} + {params.future} frames; cannot train a forecaster"
            )
        config = LSTMConfig(
            past=params.past,
            future=params.future,
            embed=params.embed,
            hidden=params.hidden,
            noise_dim=params.noise_dim if params.stochastic else 0,
        )
        model, history = train_lstm(past, future, config, params.train)
        with writer.open(MODEL_FILE, "wb") as f:
            torch.save(save_model(model), f)
        writer.write_json(HISTORY_FILE, history)
        writer.write_meta(
            TrajectoryModelMeta(
                num_examples=int(past.shape[0]),
                stochastic=params.stochastic,
                final_val_ade=history["val_ade"][-1] if history["val_ade"] else None,
            )
        )

    return store.run_stage(STAGE, CODE_VERSION, params, [dataset_version], build)


def load_forecaster(store: ArtifactStore, model_version: str) -> TrajectoryLSTM:
    """The LSTM forecaster of a model artifact."""
    art = store.get(model_version)
    if MODEL_FILE not in art.files:
        raise InputError(f"artifact {art.stage}/{art.version} has no {MODEL_FILE}")
    return load_model(load_weights(art, MODEL_FILE))
