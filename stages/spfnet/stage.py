"""The forecast stage: a trained SPFNet over every window of a dataset -> a ``forecasts`` artifact.

    dataset artifact + model artifact --(shards of windows, one Dask task each)--> batched torch
    inference (GPU when there is one) --> N future range maps + masks per window --> forecasts shards

The range model's prediction is its range map where sigmoid(mask logit) exceeds the training
threshold (zero elsewhere), in the sensor frame of each future frame for the ego-residual model
(like the baselines; its base maps come from ICP motions between adjacent past scans, estimated
once per sequence and worker and sliced for each shard: the same values as in training); the
point model's K x 3 points are projected to range maps with the dataset's spec, so both are scored
by the same evaluator as the baselines. The dataset's range-map spec must be the one the model was
trained on.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING, Literal

import numpy as np
import pyarrow as pa
from pydantic import Field

from schemas.forecasts import forecasts_table, shard_name
from schemas.meta import ForecastsMeta, ModelMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.code_identity import code_identity
from stages.core.compute import DaskParams, torch_device
from stages.core.datasets import DatasetView, load_dataset
from stages.core.errors import InputError
from stages.core.sequences import points_table, read_frames_slice
from stages.core.shards import Shard, plan_shards, shard_frame_rows, write_shard_tables
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.geometry.rangemap import project
from stages.geometry.registration import RegistrationConfig
from stages.spfnet.config import TrainParams
from stages.spfnet.data import Batch, SequenceArrays, WindowSet, read_sequence, sequence_arrays
from stages.spfnet.ego import EgoBases, estimate_motions

if TYPE_CHECKING:
    import torch

    from stages.spfnet.checkpoint import TrainedModel

STAGE = "forecast"


class ScanForecastParams(DaskParams):
    """Parameters of one SPFNet run forecasting future scans (the window length M + N comes from the model)."""

    stride: int = Field(1, ge=1)
    """Frames between the origins of consecutive windows."""
    shard_windows: int = Field(32, ge=1)
    """Windows per Dask task and per output shard."""
    batch_size: int = Field(16, ge=1)
    """Windows per forward pass."""
    label: str | None = None
    """Method name in the report; default SPFNet-RM / SPFNet-Point by model kind."""
    device: Literal["auto", "cpu", "cuda"] = Field(default="auto", exclude=True)
    """Torch device; ``auto`` = cuda when available. Not part of the version."""
    workers: int = Field(default=1, ge=1, exclude=True)
    """LocalCluster workers (each holds a copy of the model). Not part of the version."""


def method_label(train: TrainParams, params: ScanForecastParams) -> str:
    """The report name of the forecasts of a model trained with ``train``."""
    if params.label:
        return params.label
    if train.model.kind == "point":
        return "SPFNet-Point"
    return "SPFNet-RM-Ego" if train.model.output == "ego-residual" else "SPFNet-RM"


def trained_setup(model_artifact: Artifact) -> tuple[TrainParams, RangeMapSpec]:
    """The training params and range spec of a ``train`` artifact, from its manifest (no weights loaded)."""
    if model_artifact.stage != "train":
        raise InputError(f"{model_artifact.version} is a {model_artifact.stage!r} artifact, not a trained SPFNet")
    return TrainParams.model_validate(model_artifact.params), model_artifact.read_meta(ModelMeta).range_spec


def check_compatible(train: TrainParams, spec: RangeMapSpec, model_version: str, dataset: DatasetView) -> None:
    """InputError when the model (``train``, trained on ``spec``) cannot forecast the dataset's range maps."""
    if spec != dataset.spec:
        raise InputError(
            f"model {model_version} (preset {train.preset!r}) was trained on range maps "
            f"{spec.name!r} {spec.height}x{spec.width}, but dataset "
            f"{dataset.artifact.version} uses {dataset.spec.name!r} {dataset.spec.height}x{dataset.spec.width}"
        )
    if train.model.kind == "point" and spec.mode == "ring":
        raise InputError(f"model {model_version}: point forecasts cannot be projected to ring-mode range maps")


@lru_cache(maxsize=4)
def _cached_model(store_uri: str, model_version: str, device: str) -> TrainedModel:
    """The trained model, loaded once per worker process and device."""
    from stages.spfnet.checkpoint import load_trained_model

    return load_trained_model(ArtifactStore(store_uri).get(model_version), device)


@lru_cache(maxsize=64)
def _sequence_motions(
    store_uri: str, sequence_version: str, config: RegistrationConfig, max_gap_factor: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sorted frames (F,) and ICP motions (F-1, 4, 4) of a whole sequence, estimated once per worker."""
    sequence = read_sequence(ArtifactStore(store_uri).get(sequence_version))
    return sequence.frames, estimate_motions(sequence, config, max_gap_factor)


def shard_ego(store: ArtifactStore, trained: TrainedModel, shard: Shard, arrays: SequenceArrays) -> EgoBases:
    """The ego bases of a shard's frames: the whole sequence's cached motions, sliced to its rows."""
    frames, motions = _sequence_motions(store.uri, shard.sequence_version, trained.params.model.ego_icp,
                                        trained.params.window.max_gap_factor)
    start = int(np.searchsorted(frames, arrays.frames[0]))
    if not np.array_equal(frames[start : start + len(arrays.frames)], arrays.frames):
        raise RuntimeError(f"shard {shard.index}: its frames are not a run of the sequence's frames")
    sliced = motions[start : start + len(arrays.frames) - 1]
    model = trained.params.model
    return EgoBases(trained.spec, trained.params.window.future, {arrays.name: sliced}, model.ego_base, model.ego_ground)


def _tensor(array: np.ndarray | None, device: str) -> torch.Tensor | None:
    """A Batch array on `device` (None stays None)."""
    import torch

    return None if array is None else torch.from_numpy(array).to(device)


def predict(trained: TrainedModel, batch: Batch, future: int, device: str) -> tuple[np.ndarray, np.ndarray]:
    """Future range maps (B, N, H, W) float32 metres and masks (B, N, H, W) bool of one Batch."""
    import torch

    from stages.spfnet.losses import mask_logit_threshold

    cfg, spec = trained.params.model, trained.spec
    with torch.no_grad():
        if cfg.kind == "range":
            pred_range, logits = trained.model(
                _tensor(batch.past_range, device), future, _tensor(batch.base_range, device),
                _tensor(batch.base_mask, device),
            )
            threshold = mask_logit_threshold(trained.params.optim.mask_threshold)
            mask = (logits.float() > threshold) & (pred_range.float() > 0)
            ranges = torch.where(mask, pred_range.float(), torch.zeros_like(pred_range.float()))
            return ranges.cpu().numpy(), mask.cpu().numpy()
        points = trained.model(
            torch.from_numpy(batch.past_points).to(device), torch.from_numpy(batch.past_valid).to(device), future
        ).float().cpu().numpy()
    maps = [project(cloud, spec) for cloud in points.reshape(-1, points.shape[-2], 3)]
    shape = (points.shape[0], future, spec.height, spec.width)
    return np.stack([m[0] for m in maps]).reshape(shape), np.stack([m[1] for m in maps]).reshape(shape)


def forecast_shard(store: ArtifactStore, params: ScanForecastParams, model_version: str, shard: Shard) -> pa.Table:
    """Forecast every window of ``shard`` in batches: (windows x N) rows of the forecasts table."""
    device = torch_device(params.device)
    trained = _cached_model(store.uri, model_version, device)
    window = trained.params.window.model_copy(update={"stride": params.stride})
    sequence = store.get(shard.sequence_version)
    frames = read_frames_slice(sequence, *shard_frame_rows(shard))
    lo, hi = frames.column("frame")[0].as_py(), frames.column("frame")[-1].as_py()
    points = points_table(sequence, columns=["frame", "x", "y", "z"], filters=[("frame", ">=", lo), ("frame", "<=", hi)])
    arrays = sequence_arrays(shard.windows[0].sequence, frames, points)
    ego = shard_ego(store, trained, shard, arrays) if trained.params.model.output == "ego-residual" else None
    windows = WindowSet([arrays], window, params.stride, ego)
    if len(windows) != len(shard.windows):
        raise RuntimeError(f"shard {shard.index}: {len(windows)} windows in its frames, planned {len(shard.windows)}")
    future = window.future
    ranges, masks = [], []
    for start in range(0, len(windows), params.batch_size):
        indices = list(range(start, min(start + params.batch_size, len(windows))))
        r, m = predict(trained, windows.batch(indices, trained.params.model), future, device)
        ranges.append(r)
        masks.append(m)
    origin_rows = np.array([w.origin_row for w in windows.windows])
    future_rows = np.array([w.future_rows for w in windows.windows])  # (B, N)
    return forecasts_table(
        trained.spec,
        arrays.name,
        np.repeat(arrays.frames[origin_rows], future),
        np.tile(np.arange(1, future + 1), len(origin_rows)),
        arrays.frames[future_rows].reshape(-1),
        (arrays.timestamps[future_rows] - arrays.timestamps[origin_rows][:, None]).reshape(-1),
        method_label(trained.params, params),
        np.concatenate(ranges).reshape(-1, trained.spec.height, trained.spec.width),
        np.concatenate(masks).reshape(-1, trained.spec.height, trained.spec.width),
    )


def run_forecast(store: ArtifactStore, params: ScanForecastParams, model_version: str, dataset_version: str) -> Artifact:
    """Forecast every window of a dataset with a trained SPFNet; one forecasts artifact.

    Whether it is cached is decided from the model's manifest alone; a build first loads the model file
    in this process, so a file that does not match its manifest is one clear error before any worker starts.
    """
    model_artifact = store.get(model_version)
    dataset = load_dataset(store, dataset_version)
    train, spec = trained_setup(model_artifact)
    check_compatible(train, spec, model_artifact.version, dataset)
    window = train.window

    def build(writer: ArtifactWriter) -> None:
        from stages.spfnet.checkpoint import load_trained_model

        load_trained_model(model_artifact, "cpu")
        shards = plan_shards(dataset, window.past, window.future, params.stride, params.shard_windows,
                             window.max_gap_factor)
        with params.dask_client() as client:
            rows = write_shard_tables(
                writer, client,
                lambda shard: forecast_shard(store, params, model_artifact.version, shard),
                shards, shard_name, desc="forecast",
            )
        writer.write_meta(
            ForecastsMeta(
                method=method_label(train, params),
                dataset=dataset.version,
                range_spec=spec,
                past=window.past,
                future=window.future,
                windows=sum(len(s.windows) for s in shards),
                rows=rows,
                model=model_artifact.version,
                preset=train.preset,
            )
        )

    return store.run_stage(STAGE, code_identity(__name__), params, [model_artifact.version, dataset.artifact.version], build)
