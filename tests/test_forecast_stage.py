"""The SPFNet forecast stage: batched inference over shards, output layout, bad model/dataset pairs."""

import numpy as np
import pytest
import torch
from scan_world import make_dataset, make_sequence

import schemas.forecasts  # noqa: F401
from schemas.forecasts import forecasts_arrays, shard_names
from schemas.meta import DatasetMeta, ForecastsMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.geometry.rangemap import get_preset
from stages.spfnet.checkpoint import load_trained_model, publish_untrained
from stages.spfnet.config import TrainParams
from stages.spfnet.presets import get_preset as train_preset
from stages.spfnet.stage import ScanForecastParams, run_forecast

SPEC = get_preset("tiny-32x512")


def short_window(params: TrainParams) -> TrainParams:
    return params.model_copy(update={"window": params.window.model_copy(update={"past": 3, "future": 2})})


def make_model(store: ArtifactStore, params: TrainParams, spec: RangeMapSpec):
    return publish_untrained(store, params, spec, f"test-{spec.name}")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    store = ArtifactStore(str(tmp_path_factory.mktemp("store")))
    sequences = [make_sequence(store, SPEC, "a", frames=8, speed=8.0, seed=3),
                 make_sequence(store, SPEC, "b", frames=6, speed=4.0, seed=4)]
    return store, make_dataset(store, SPEC, sequences)


FAST = {"processes": False, "workers": 1, "device": "cpu", "shard_windows": 2, "batch_size": 3}


def test_range_model_forecasts_every_window_batched_like_a_direct_call(toy) -> None:
    store, dataset = toy
    model = make_model(store, short_window(train_preset("tiny")), SPEC)
    artifact = run_forecast(store, ScanForecastParams(**FAST), model.version, dataset.version)
    # a: 8 frames -> 4 windows of 5; b: 6 frames -> 2 windows; N = 2 steps each
    meta = artifact.read_meta(ForecastsMeta)
    assert (meta.windows, meta.rows, meta.method, meta.model) == (6, 12, "SPFNet-RM", model.version)
    assert meta.range_spec == SPEC and (meta.past, meta.future) == (3, 2)
    assert len(shard_names(artifact.files)) == 3
    table = artifact.read_table(shard_names(artifact.files)[0])
    rows = forecasts_arrays(table)
    assert rows["origin_frame"].tolist() == [2, 2, 3, 3] and rows["step"].tolist() == [1, 2, 1, 2]
    assert np.all(rows["range"][~rows["mask"]] == 0)
    trained = load_trained_model(model, "cpu")
    past = store.get(dataset.read_meta(DatasetMeta).sequences[0]).read_table("frames.parquet")
    ranges = past.column("range").combine_chunks().flatten().to_numpy().reshape(-1, 32, 512)
    with torch.no_grad():
        direct, logits = trained.model(torch.from_numpy(ranges[1:4][None].copy()), 2)
    keep = (logits[0, 1].numpy() > 0) & (direct[0, 1].numpy() > 0)  # mask threshold 0.5 = logit 0
    assert np.array_equal(rows["mask"][3], keep)
    assert np.allclose(rows["range"][3][keep], direct[0, 1].numpy()[keep], atol=1e-4)


def test_point_model_is_projected_to_range_maps(toy) -> None:
    store, dataset = toy
    model = make_model(store, short_window(train_preset("tiny-point")), SPEC)
    artifact = run_forecast(store, ScanForecastParams(**FAST), model.version, dataset.version)
    meta = artifact.read_meta(ForecastsMeta)
    assert meta.method == "SPFNet-Point" and meta.rows == 12
    table = artifact.read_table(shard_names(artifact.files)[-1])
    rows = forecasts_arrays(table)
    assert rows["mask"].sum(axis=(1, 2)).min() > 0


def test_model_from_another_preset_or_stage_is_refused(toy) -> None:
    store, dataset = toy
    other = get_preset("nuscenes-hdl32")
    model = make_model(store, short_window(train_preset("tiny")), other)
    with pytest.raises(InputError, match="trained on range maps 'nuscenes-hdl32'"):
        run_forecast(store, ScanForecastParams(**FAST), model.version, dataset.version)
    with pytest.raises(InputError, match="not a trained SPFNet"):
        run_forecast(store, ScanForecastParams(**FAST), dataset.version, dataset.version)
