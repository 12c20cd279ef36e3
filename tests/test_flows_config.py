"""Flow configs resolve every preset and baseline name when built: a typo fails before any stage runs."""

from __future__ import annotations

import pytest
from flow_config import SMALL
from pydantic import ValidationError

from flows import PRESET_NAMES
from flows.reproduce import PRESETS, ReproduceConfig


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("simulate", "kitti-lik", "unknown simulate preset 'kitti-lik'"),
        ("range_map", "tiny-32x51", "unknown range-map preset 'tiny-32x51'"),
        ("train", "kitti-2s", "unknown training preset 'kitti-2s'"),
        ("baselines", ("identity", "icp"), r"unknown baselines \['icp'\]"),
    ],
)
def test_a_bad_name_fails_when_the_config_is_built(field, value, message):
    fields = SMALL.model_dump()
    fields[field] = value
    with pytest.raises(ValidationError, match=message) as failure:
        ReproduceConfig(**fields)
    assert failure.value.errors()[0]["loc"] == (field,)


def test_every_named_setting_resolves():
    for config in PRESETS.values():
        assert config.simulate_params().drives >= 1
        assert config.train_params().window.past >= 1


def test_the_commands_name_every_reproduce_preset() -> None:
    assert PRESET_NAMES == tuple(PRESETS)


def test_tiny_runs_all_of_spf2_and_tiny_clustering_differs_only_in_the_detector() -> None:
    tiny, clustering = PRESETS["tiny"], PRESETS["tiny-clustering"]
    assert tiny.detector_preset == "tiny" and clustering.detector_preset is None
    assert tiny.finetune.origin_stride == 5
    assert tiny.detection_eval.x_range == tiny.detection_eval.y_range == (-25.6, 25.6)  # the tiny detector's grid
    shared = {k: v for k, v in tiny.model_dump().items() if k not in ("detector_preset", "finetune", "detection_eval")}
    assert shared == {k: v for k, v in clustering.model_dump().items() if k not in ("detector_preset", "finetune", "detection_eval")}
    assert PRESETS["bench"].detector_preset is None  # bench judges scan forecasts; clustering rows only
