"""Configuration of the LSTM trajectory forecaster (stages.trajectories.lstm): its architecture and its
optimisation. Kept apart from the network so that resolving a stage's version never imports torch."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class LSTMConfig(BaseModel):
    """Architecture of the LSTM forecaster."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    past: int = Field(10, ge=2)
    """M: past positions the encoder reads (the last is the origin)."""
    future: int = Field(10, ge=1)
    """N: future positions the decoder emits."""
    embed: int = Field(32, ge=1)
    """Width of the displacement embedding."""
    hidden: int = Field(64, ge=1)
    """LSTM hidden size (encoder and decoder)."""
    noise_dim: int = Field(0, ge=0)
    """Width of the noise vector; 0 = deterministic forecaster, > 0 = stochastic."""


class TrainConfig(BaseModel):
    """Optimisation of the LSTM forecaster."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    epochs: int = Field(30, ge=1)
    batch_size: int = Field(128, ge=1)
    lr: float = Field(1e-3, gt=0)
    train_samples: int = Field(5, ge=1)
    """Draws per example in the variety loss (stochastic model only)."""
    val_fraction: float = Field(0.1, ge=0.0, lt=1.0)
    rotate: bool = True
    """Augment with random rotations about z (the origin frame's orientation is arbitrary)."""
    seed: int = 0
