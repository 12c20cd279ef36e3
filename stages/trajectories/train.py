"""Training stage of the detect-then-forecast pipeline's learned trajectory forecaster.

`run_train_trajectory_forecaster`: LSTM encoder-decoder (deterministic or stochastic) trained on
ground-truth tracks of a dataset's `boxes` tables -> model artifact (`forecaster.pt`).
`run_train_trajectory_forecaster_on_tracks`: the same model trained on what it reads at test time,
the tracker's past positions of a tracks artifact (training drives, same detector and tracker), with
the ground-truth futures of the associated objects as targets (the counterpart of SPF2's detector
fine-tuned on forecast scans). `load_forecaster` reads either back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from schemas.meta import TracksMeta, TrajectoryModelMeta
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.sequences import BoxSet, read_sequences
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.tracks import past_tracks, require_tracks
from stages.core.trajectories import ground_truth_table
from stages.core.weights import load_weights
from stages.trajectories.examples import gt_examples, track_examples
from stages.trajectories.lstm_config import LSTMConfig, TrainConfig

if TYPE_CHECKING:
    from stages.trajectories.lstm import TrajectoryLSTM

STAGE = "trajectory-forecaster"
MODEL_FILE = "forecaster.pt"
HISTORY_FILE = "history.json"
ASSOCIATION_FILE = "association.json"
"""Tracks-trained models: the track-to-object association counts and the train/validation drives."""


class TrainForecasterParams(StageParams):
    """Training of an LSTM trajectory forecaster on ground-truth tracks (TrainOnTracksParams: on tracks)."""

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


class TrainOnTracksParams(TrainForecasterParams):
    """Training of an LSTM trajectory forecaster on tracker output, with ground-truth futures as targets.

    `past`, `future` and `stride` must be those of the tracks artifact (its samples are the examples'
    windows); `categories` selects its tracks and the GT objects they may be associated with.
    `train.val_fraction` is the fraction of drives (sequences) held out for validation.
    """

    gate_m: float = Field(2.0, gt=0)
    """Association gate: a track and a GT object farther apart at the origin (ground-plane centre
    distance, metres) are never paired."""


def _fit(
    writer: ArtifactWriter,
    params: TrainForecasterParams,
    past: np.ndarray,
    future: np.ndarray,
    val_mask: np.ndarray | None = None,
) -> None:
    """Train on past (E, M, 2), future (E, N, 2) metres (validation: `val_mask` (E,), see train_lstm)
    and write the model, its history and its metadata."""
    import torch

    from stages.trajectories.lstm import save_model, train_lstm

    config = LSTMConfig(
        past=params.past,
        future=params.future,
        embed=params.embed,
        hidden=params.hidden,
        noise_dim=params.noise_dim if params.stochastic else 0,
    )
    model, history = train_lstm(past, future, config, params.train, val_mask)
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
        _fit(writer, params, past, future)

    return store.run_stage(STAGE, code_identity(__name__), params, [dataset_version], build)


def run_train_trajectory_forecaster_on_tracks(
    store: ArtifactStore, params: TrainOnTracksParams, tracks_version: str
) -> Artifact:
    """Stage entry: train the LSTM forecaster on the past tracks of a tracks artifact -> model artifact.

    Each track alive at a sample's origin is associated with a GT object at the origin (Hungarian on
    centre distance, gate `params.gate_m`); its example is the tracker's past, filled as the
    forecasting stage fills it, and that object's GT future from the artifact's
    ground-truth trajectories. Unmatched tracks, and matched ones whose object leaves before step N,
    are not examples (counts in `association.json`). Validation holds out whole drives. Inputs: the
    tracks artifact and its dataset (GT boxes at the origins).
    """
    tracks_art = store.get(tracks_version)
    dataset_version = tracks_art.read_meta(TracksMeta).dataset
    require_tracks(tracks_art)
    for field in ("past", "future", "stride"):
        if getattr(params, field) != tracks_art.params.get(field):
            raise InputError(
                f"forecaster {field}={getattr(params, field)} but tracks artifact {tracks_art.version} has "
                f"{field}={tracks_art.params.get(field)}: train on tracks of the windows it forecasts"
            )
    if tracks_art.params.get("kitti_labels_dir"):
        raise InputError(f"tracks artifact {tracks_art.version} took its ground truth from KITTI label files; "
                         "train on tracks whose ground truth is the dataset's boxes")

    def build(writer: ArtifactWriter) -> None:
        past = past_tracks(tracks_art)
        sequences = read_sequences(load_dataset(store, dataset_version))
        gt_boxes = {seq.name: seq.boxes for seq in sequences}  # the track stage's ground truth of a dataset
        origin_gt: dict[str, BoxSet] = {}
        for sample in set(past.column("sample").to_pylist()):
            sequence, frame = sample.rsplit(":", 1)
            if sequence not in gt_boxes:
                raise InputError(
                    f"tracks artifact {tracks_art.version}: sample {sample!r} is of no sequence of "
                    f"dataset {dataset_version}"
                )
            origin_gt[sample] = gt_boxes[sequence].select(gt_boxes[sequence].frames == int(frame))
        examples = track_examples(
            past,
            ground_truth_table(tracks_art),
            origin_gt,
            params.past,
            params.future,
            params.categories,
            params.gate_m,
        )
        if examples.past.shape[0] < 2:
            raise InputError(
                f"tracks artifact {tracks_art.version}: only {examples.past.shape[0]} of "
                f"{examples.num_tracks} tracks of {params.categories} match a GT object spanning "
                f"{params.future} future frames; cannot train a forecaster"
            )
        drives = np.unique(examples.sequences)
        num_val = min(round(params.train.val_fraction * drives.size), drives.size - 1)
        rng = np.random.default_rng(params.train.seed)
        val_drives = np.sort(rng.choice(drives, num_val, replace=False))
        writer.write_json(
            ASSOCIATION_FILE,
            {
                "gate_m": params.gate_m,
                "num_tracks": examples.num_tracks,
                "num_unmatched": examples.num_unmatched,
                "num_incomplete_future": examples.num_incomplete,
                "num_examples": int(examples.past.shape[0]),
                "train_drives": [str(d) for d in drives if d not in val_drives],
                "val_drives": [str(d) for d in val_drives],
            },
        )
        _fit(writer, params, examples.past, examples.future, np.isin(examples.sequences, val_drives))

    return store.run_stage(STAGE, code_identity(__name__), params, [tracks_art.version, dataset_version], build)


def load_forecaster(store: ArtifactStore, model_version: str) -> TrajectoryLSTM:
    """The LSTM forecaster of a model artifact."""
    from stages.trajectories.lstm import load_model

    art = store.get(model_version)
    if MODEL_FILE not in art.files:
        raise InputError(f"artifact {art.stage}/{art.version} has no {MODEL_FILE}")
    return load_model(load_weights(art, MODEL_FILE))
