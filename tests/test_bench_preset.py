"""The `bench` end-to-end preset: the 1 s horizon, >= 16 training drives, three decoders at one budget."""

from __future__ import annotations

import math

import pytest

from flows.reproduce import PRESETS, ReproduceConfig, spfnet_choice
from flows.tasks import rank_task
from schemas.meta import ModelMeta
from stages.core.store import ArtifactStore
from stages.geometry.rangemap import get_preset as range_preset
from stages.spfnet.presets import BENCH_OPTIM, get_preset


def test_bench_trains_three_decoders_on_16_drives_at_the_1s_horizon():
    bench = PRESETS["bench"]
    simulate = bench.simulate_params()
    ego, residual, absolute = bench.all_train_params()  # the first feeds SPF2's trajectory rows
    assert (ego.model.output, residual.model.output, absolute.model.output) == ("ego-residual", "residual", "absolute")
    assert absolute.optim == residual.optim == BENCH_OPTIM  # the same budget for all: the same steps, and
    assert ego.optim == BENCH_OPTIM.model_copy(update={"lr": 1e-4})  # the ego decoder at the rate its start needs
    assert bench.seeds == 3 and len(bench.with_seed(1).all_train_params()) == 1  # 3 seeds of the first, 1 of others
    assert BENCH_OPTIM.lr_schedule == "constant"
    for params in (absolute, residual):
        assert (params.window.past, params.window.future) == (10, 10)  # M = N = 10
    assert simulate.sensor.rate_hz == 10.0 and bench.horizons == (1.0,)  # 10 frames = 1 s
    train_drives = simulate.drives - bench.test_sequences
    validation = max(1, math.ceil(absolute.window.val_fraction * train_drives))
    assert train_drives - validation >= 16
    windows = (train_drives - validation) * (simulate.frames_per_drive - 19)
    steps = BENCH_OPTIM.epochs * math.ceil(windows / BENCH_OPTIM.batch_size)
    assert steps == 328
    # the paper's five, the ego-residual decoder's own untrained start (Align-ICP+fill) and the oracle
    assert set(bench.baselines) == {"identity", "gt-ego", "align-icp", "est-ego", "sceneflow", "align-icp-fill",
                                    "true-ego"}
    assert ego.model.ego_base == "warp-fill" and get_preset("tiny-ego").model.ego_base == "warp"


def test_extra_training_presets_must_share_the_window():
    mixed = ReproduceConfig(simulate="tiny", range_map="tiny-32x512", train="tiny", extra_train=("bench-residual",),
                            test_sequences=1)
    with pytest.raises(ValueError, match="share one window"):
        mixed.all_train_params()
    assert get_preset("bench-residual").window == get_preset("bench-absolute").window


def _model(store: ArtifactStore, preset: str, val_cd: float) -> str:
    """A published SPFNet model artifact whose metadata says ``val_cd`` (no weights: only the meta is read)."""
    meta = ModelMeta(preset=preset, kind="range", past=5, future=5, range_spec=range_preset("tiny-32x512"),
                     val_cd=val_cd, identity_val_cd=0.022, val_cd_per_step=[val_cd] * 5,
                     identity_val_cd_per_step=[0.022] * 5)
    return store.run_stage("train", "1", get_preset(preset), [], lambda writer: writer.write_meta(meta)).version


def test_the_candidate_with_the_lowest_validation_cd_leads_and_later_seeds_train_only_it(tmp_path):
    store = ArtifactStore(str(tmp_path))
    models = [_model(store, "tiny-ego", 0.038), _model(store, "tiny", 0.024), _model(store, "tiny-point", 0.024)]
    assert rank_task(str(tmp_path), models) == [1, 2, 0]  # lowest first, a tie keeps the given order
    tiny = PRESETS["tiny"]
    assert [p.preset for p in tiny.all_train_params()] == ["tiny-ego", "tiny"]  # the first seed trains both
    assert [p.preset for p in tiny.with_seed(1, "tiny").all_train_params()] == ["tiny"]
    assert tiny.with_seed(1, "tiny").train_params().optim.seed == get_preset("tiny").optim.seed + 1
    sentence = spfnet_choice(tiny, "tiny")
    assert sentence is not None and "come from `tiny`, the lowest validation CD of the candidates `tiny-ego`, `tiny`" in sentence
    assert spfnet_choice(PRESETS["kitti-1s"], "kitti-1s") is None  # one candidate: nothing to choose
