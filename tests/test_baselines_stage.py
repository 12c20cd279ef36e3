"""The baseline stage on a ray-cast toy street: table layout, sharding, caching, GT-Ego beats Identity."""


import numpy as np
import pytest
from scan_world import make_dataset, make_sequence

import schemas.forecasts  # noqa: F401
from schemas.forecasts import forecasts_arrays, shard_names
from schemas.meta import ForecastsMeta
from schemas.tables import spec_of
from stages.baselines.stage import BaselineParams, run_baseline
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.evaluate.scan_metrics import frame_metrics
from stages.geometry.rangemap import get_preset, unproject

SPEC = get_preset("tiny-32x512")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    store = ArtifactStore(str(tmp_path_factory.mktemp("store")))
    sequences = [
        make_sequence(store, SPEC, "drive", frames=9, speed=10.0, yaw_rate=0.3, object_speed=6.0, seed=1),
        make_sequence(store, SPEC, "slow", frames=7, speed=5.0, seed=2),
    ]
    return store, make_dataset(store, SPEC, sequences), sequences


def params(method: str, **extra) -> BaselineParams:
    values = {"method": method, "past": 3, "future": 3, "stride": 2, "shard_windows": 2, "processes": False, "workers": 1}
    return BaselineParams(**{**values, **extra})


def test_baseline_writes_sharded_forecasts_table(toy) -> None:
    store, dataset, _ = toy
    artifact = run_baseline(store, params("gt-ego"), dataset.version)
    # drive: 9 frames -> window starts 0, 2 (+4 needs rows 4..9: no) -> 2; slow: 7 frames -> 1
    meta = artifact.read_meta(ForecastsMeta)
    assert artifact.stage == "forecast" and meta.windows == 3 and meta.rows == 9
    assert meta.model is None and meta.method == "GT-Ego" and meta.range_spec.name == "tiny-32x512"
    shards = shard_names(artifact.files)
    assert len(shards) == 2
    table = artifact.read_table(shards[0])
    assert spec_of(table.schema) == meta.range_spec
    rows = forecasts_arrays(table)
    assert set(rows["method"]) == {"GT-Ego"}
    assert rows["range"].shape[1:] == (32, 512)
    assert np.array_equal(rows["frame"] - rows["origin_frame"], rows["step"])
    assert np.allclose(rows["seconds"], 0.1 * rows["step"])
    assert np.all(rows["range"][~rows["mask"]] == 0) and np.all(rows["range"][rows["mask"]] > 0)


def test_rerun_is_a_cache_hit(toy) -> None:
    store, dataset, _ = toy
    first = run_baseline(store, params("identity"), dataset.version)
    again = run_baseline(store, params("identity", workers=2), dataset.version)
    assert first.version == again.version and first.manifest.created == again.manifest.created


def test_gt_ego_beats_identity_when_the_ego_moves(toy) -> None:
    store, dataset, sequences = toy
    truth = sequences[0].read_table("points.parquet").to_pandas()
    cds = {}
    for method in ("identity", "gt-ego"):
        artifact = run_baseline(store, params(method), dataset.version)
        table = artifact.read_table(shard_names(artifact.files)[0])
        rows = forecasts_arrays(table)
        values = []
        for i in range(len(rows["step"])):
            true = truth[truth.frame == rows["frame"][i]][["x", "y", "z"]].to_numpy()
            values.append(frame_metrics(unproject(rows["range"][i], rows["mask"][i], SPEC), true, 256)["cd"])
        cds[method] = np.mean(values)
    assert cds["gt-ego"] < 0.7 * cds["identity"]


def test_baseline_on_a_non_dataset_artifact_raises(toy) -> None:
    store, _, sequences = toy
    with pytest.raises(InputError, match="not a dataset"):
        run_baseline(store, params("identity"), sequences[0].version)
    with pytest.raises(InputError, match="no window"):
        run_baseline(store, BaselineParams(method="identity", past=10, future=10, processes=False),
                     toy[1].version)


def test_align_icp_fill_keeps_every_align_icp_pixel_and_fills_from_the_last_scan(toy) -> None:
    store, dataset, _ = toy
    maps = {}
    for method in ("identity", "align-icp", "align-icp-fill"):
        artifact = run_baseline(store, params(method), dataset.version)
        assert artifact.read_meta(ForecastsMeta).method == {"identity": "Identity", "align-icp": "Align-ICP",
                                                            "align-icp-fill": "Align-ICP+fill"}[method]
        maps[method] = forecasts_arrays(artifact.read_table(shard_names(artifact.files)[0]))
    plain, filled, last = maps["align-icp"], maps["align-icp-fill"], maps["identity"]
    assert np.array_equal(plain["frame"], filled["frame"]) and np.array_equal(plain["step"], filled["step"])
    kept = plain["mask"]
    assert np.array_equal(filled["range"][kept], plain["range"][kept])
    added = filled["mask"] & ~kept
    # the warp of a drive at 10 m/s leaves pixels empty; each filled one holds the last scan's (Identity's) range
    assert added.sum() > 0.02 * kept.sum()
    assert last["mask"][added].all() and np.array_equal(filled["range"][added], last["range"][added])
    assert np.array_equal(filled["mask"], kept | last["mask"])


def test_the_ground_fill_takes_only_the_last_scans_ground_pixels(toy) -> None:
    store, dataset, _ = toy
    maps = {}
    for method in ("identity", "align-icp-plane", "align-icp-plane-fill", "align-icp-plane-ground"):
        artifact = run_baseline(store, params(method), dataset.version)
        maps[method] = forecasts_arrays(artifact.read_table(shard_names(artifact.files)[0]))
    plain, every, ground, last = (maps[m] for m in ("align-icp-plane", "align-icp-plane-fill", "align-icp-plane-ground",
                                                    "identity"))
    kept = plain["mask"]
    assert np.array_equal(ground["range"][kept], plain["range"][kept])
    added = ground["mask"] & ~kept
    assert added.sum() > 0.02 * kept.sum() and np.array_equal(ground["range"][added], last["range"][added])
    # the toy's ground lies 1.7 m under the sensor. A fill is a point within 25 cm of the fitted plane (RANSAC,
    # itself within a few cm), seen through its pixel centre, which is off the point by up to half a row's elevation
    points = np.concatenate([unproject(last["range"][i], added[i], SPEC) for i in range(len(added))])
    slack = 0.35 + np.linalg.norm(points, axis=1) * np.tan(np.deg2rad(SPEC.elev_bin_deg / 2))
    assert (np.abs(points[:, 2] + 1.7) < slack).all()
    # the full fill copies the parked cars and buildings of the last scan as well
    assert (every["mask"] & ~kept).sum() > 1.2 * added.sum()
