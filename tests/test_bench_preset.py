"""The `bench` end-to-end preset: the 1 s horizon, >= 16 training drives, three decoders at one budget."""

from __future__ import annotations

import math

import pytest

from flows.reproduce import PRESETS, ReproduceConfig
from stages.spfnet.presets import BENCH_OPTIM, get_preset


def test_bench_trains_three_decoders_on_16_drives_at_the_1s_horizon():
    bench = PRESETS["bench"]
    simulate = bench.simulate_params()
    ego, residual, absolute = bench.all_train_params()  # the first feeds SPF2's trajectory rows
    assert (ego.model.output, residual.model.output, absolute.model.output) == ("ego-residual", "residual", "absolute")
    assert ego.optim == absolute.optim == residual.optim == BENCH_OPTIM  # the same budget for all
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
    assert set(bench.baselines) == {"identity", "gt-ego", "align-icp", "est-ego", "sceneflow", "true-ego"}


def test_extra_training_presets_must_share_the_window():
    mixed = ReproduceConfig(simulate="tiny", range_map="tiny-32x512", train="tiny", extra_train=("bench-residual",),
                            test_sequences=1)
    with pytest.raises(ValueError, match="share one window"):
        mixed.all_train_params()
    assert get_preset("bench-residual").window == get_preset("bench-absolute").window
