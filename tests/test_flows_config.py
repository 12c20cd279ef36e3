"""Flow configs resolve every preset and baseline name when built: a typo fails before any stage runs."""

from __future__ import annotations

import pytest
from flow_config import SMALL
from pydantic import ValidationError
from spf2_cli import one_line_error, run_spf2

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


ODOMETRY_SCANS = "kitti_odometry_scans"
"""Six real HDL-64E scans with no poses and no boxes (../shared/fixtures/real)."""


NO_BOXES = ("error: --source {source}: the drives in {raw} have no ground-truth boxes ({source} carries none), and "
            "the flow detects, tracks and scores boxes; forecast them without labels with `spf2 ingest --source "
            "{source}`, `spf2 train` and `spf2 forecast`")
NO_FOLDER = "error: --source {source}: give --raw-dir, the folder of its drives (only KITTI raw drives are simulated)"


@pytest.mark.parametrize(("command", "source", "folder_given", "message"), [
    (("reproduce",), "kitti-odometry", True, NO_BOXES),
    (("scaling", "--drives", "1"), "folder", True, NO_BOXES),
    (("retrain",), "kitti-odometry", True, NO_BOXES),
    (("reproduce",), "nuscenes", False, NO_FOLDER),
])
def test_every_flow_takes_a_source_and_refuses_one_without_boxes_before_any_work(
    command, source, folder_given, message, real_fixtures, tmp_path
):
    raw = str(real_fixtures / ODOMETRY_SCANS)
    store = tmp_path / "store"
    result = run_spf2(*command, "--source", source, *(["--raw-dir", raw] if folder_given else []),
                      "--store", str(store), "--out", str(tmp_path / "reports"))
    assert one_line_error(result) == message.format(source=source, raw=raw)
    assert not store.exists()


@pytest.mark.parametrize("source", ["nuscenes", "kitti-raw"])
def test_new_drives_are_simulated_only_into_the_stores_folder(source, real_fixtures, tmp_path):
    """A folder given with --raw-dir is only read: --add-drives is refused before anything is read or written."""
    store, raw = tmp_path / "store", real_fixtures / "lyft_nuscenes_schema"
    before = sorted(p.name for p in raw.rglob("*"))
    result = run_spf2("retrain", "--source", source, "--raw-dir", str(raw), "--add-drives", "1", "--store", str(store),
                      "--out", str(tmp_path / "reports"))
    assert one_line_error(result) == (f"error: --add-drives: only the store's simulated drives grow by simulation; put "
                                      f"the new drives into {raw} and run again (a folder given with --raw-dir is only "
                                      "read)")
    assert not store.exists() and sorted(p.name for p in raw.rglob("*")) == before


def test_a_source_is_a_field_of_the_config():
    assert {config.source for config in PRESETS.values()} == {"kitti-raw"}
    with pytest.raises(ValidationError, match="Input should be 'kitti-raw', 'kitti-odometry', 'nuscenes' or 'folder'"):
        ReproduceConfig(**{**SMALL.model_dump(), "source": "kitti"})
