"""Detect-then-forecast forecasters trained on tracker output (the symmetric counterpart of SPF2's
detector fine-tuned on forecast scans): association, examples, lineage, and the GT path unchanged."""

import numpy as np
import pytest
from test_trajectories_pipeline import TRACK, ToyParams, make_detections, make_world

from schemas.trajectories import PAST_TRACKS_FILE, past_tracks_table, trajectories_table
from stages.core.code_identity import code_identity
from stages.core.datasets import publish_dataset
from stages.core.errors import InputError
from stages.core.sequences import BoxSet
from stages.core.store import ArtifactStore, compute_version
from stages.track.stage import run_track
from stages.trajectories.examples import associate, past_tracks_arrays, track_examples
from stages.trajectories.forecasters import fill_past
from stages.trajectories.lstm_config import TrainConfig
from stages.trajectories.stage import TrajectoryForecastParams, run_forecast_tracks
from stages.trajectories.train import (
    ASSOCIATION_FILE,
    STAGE,
    TrainForecasterParams,
    TrainOnTracksParams,
    run_train_trajectory_forecaster_on_tracks,
)

SMALL = {"embed": 8, "hidden": 16, "noise_dim": 4, "train": TrainConfig(epochs=2, batch_size=64)}


def test_association_gates_hungarian_pairs_by_hand():
    tracks = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    objects = np.array([[0.5, 0.0], [15.0, 0.0], [20.0, 1.0], [20.0, -1.2]])
    rows, cols = associate(tracks, objects, gate_m=2.0)
    # track 0 -> object 0 (0.5 m); track 1 is 5 m from object 1: unmatched; track 2 takes the nearer of two
    assert rows.tolist() == [0, 2] and cols.tolist() == [0, 2]
    # one-to-one: two tracks near one object, the farther (1.5 m) is left over, not double-assigned
    rows, cols = associate(np.array([[0.0, 0.0], [1.5, 0.0]]), np.array([[0.3, 0.0]]), gate_m=2.0)
    assert rows.tolist() == [0] and cols.tolist() == [0]
    assert associate(tracks, np.zeros((0, 2)), 2.0)[0].size == 0


def _boxes(xy):
    """(R, 7) car boxes at ground positions xy (R, 2)."""
    xy = np.asarray(xy, dtype=float)
    return np.c_[xy, np.full(len(xy), 0.8), np.tile([4.0, 1.8, 1.6, 0.0], (len(xy), 1))]


def _hand_tables():
    """M = 3, N = 2. Sample s0:2: car track 7 observed at steps -2 and 0 only (a gap), 0.5 m from GT car
    101; car track 8, 5 m from GT car 102; a pedestrian track. Sample s1:5: car track 3 on GT car 201,
    which leaves after step 1."""
    rows = [  # sample, track id, step, category, (x, y)
        ("s0:2", 7, -2, "Car", (0.0, 0.0)),
        ("s0:2", 7, 0, "Car", (2.0, 1.0)),
        ("s0:2", 8, -2, "Car", (20.0, 0.0)),
        ("s0:2", 8, -1, "Car", (21.0, 0.0)),
        ("s0:2", 8, 0, "Car", (22.0, 0.0)),
        ("s0:2", 9, 0, "Pedestrian", (2.4, 1.0)),
        ("s1:5", 3, -1, "Car", (5.0, 5.0)),
        ("s1:5", 3, 0, "Car", (6.0, 5.0)),
    ]
    past = past_tracks_table(
        3, [r[0] for r in rows], np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
        [r[3] for r in rows], _boxes([r[4] for r in rows]), np.full(len(rows), 0.9), np.ones(len(rows), bool),
    )
    gt_rows = [
        ("s0:2", 101, 1, (3.5, 1.0)), ("s0:2", 101, 2, (4.5, 1.0)),
        ("s0:2", 102, 1, (28.0, 0.0)), ("s0:2", 102, 2, (29.0, 0.0)),
        ("s1:5", 201, 1, (7.0, 5.0)),
    ]
    gt = trajectories_table(
        2, [r[0] for r in gt_rows], np.array([r[1] for r in gt_rows]), np.array([r[2] for r in gt_rows]),
        np.array([r[3] for r in gt_rows]),
    )

    def at_origin(frame, ids, xy):
        n = len(ids)
        return BoxSet(np.full(n, frame), np.array(ids), np.array(["Car"] * n), _boxes(xy), np.ones(n))

    origin = {
        "s0:2": at_origin(2, [101, 102], [(2.5, 1.0), (27.0, 0.0)]),
        "s1:5": at_origin(5, [201], [(6.2, 5.0)]),
    }
    return past, gt, origin


def test_track_examples_are_the_hand_computed_arrays():
    past, gt, origin = _hand_tables()
    ex = track_examples(past, gt, origin, num_past=3, num_future=2, categories=("Car",), gate_m=2.0)
    # the gap at step -1 is interpolated, as the forecasting stage fills the forecaster's input
    np.testing.assert_allclose(ex.past, [[[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]]])
    np.testing.assert_allclose(ex.future, [[[3.5, 1.0], [4.5, 1.0]]])
    assert ex.sequences.tolist() == ["s0"]
    assert (ex.num_tracks, ex.num_unmatched, ex.num_incomplete) == (3, 1, 1)
    # exactly the forecasting stage's input for that track (stages.trajectories.stage.forecast)
    samples, ids, xy, valid = past_tracks_arrays(past, 3)
    row = [i for i, (s, t) in enumerate(zip(samples, ids, strict=True)) if (s, t) == ("s0:2", 7)]
    np.testing.assert_array_equal(ex.past[0], fill_past(xy, valid)[row[0]])
    # a wider gate reaches the 5 m track: a second example
    wide = track_examples(past, gt, origin, 3, 2, ("Car",), gate_m=6.0)
    assert wide.num_unmatched == 0 and wide.past.shape == (2, 3, 2)
    np.testing.assert_allclose(wide.future[1], [[28.0, 0.0], [29.0, 0.0]])


def test_ground_truth_trained_params_hash_as_before():
    # recorded before the tracks-trained forecaster was added, under the then hand-kept code version "1":
    # the params of a GT-trained forecaster still enter its version as they did
    dataset = ["0123456789abcdef"]
    assert compute_version(STAGE, "1", TrainForecasterParams(), dataset) == "7a63057ed9499281"
    params = TrainForecasterParams(past=4, future=3, stochastic=True, train=TrainConfig(epochs=2, seed=1))
    assert compute_version(STAGE, "1", params, dataset) == "c45362e67b58e17b"


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    store = ArtifactStore(str(tmp_path_factory.mktemp("symmetric") / "store"))
    dataset = make_world(store)
    tracks = run_track(store, TRACK, dataset.version, make_detections(store).version)
    return store, dataset, tracks


def test_model_trained_on_tracks_has_them_as_input_and_forecasts(noisy):
    store, dataset, tracks = noisy
    params = TrainOnTracksParams(past=TRACK.past, future=TRACK.future, stride=TRACK.stride, **SMALL)
    model = run_train_trajectory_forecaster_on_tracks(store, params, tracks.version)
    assert model.stage == STAGE and set(model.inputs) == {tracks.version, dataset.version}
    counts = model.read_json(ASSOCIATION_FILE)
    assert counts["gate_m"] == 2.0 and counts["train_drives"] == ["toy0"] and counts["val_drives"] == []
    assert counts["num_examples"] == model.meta["num_examples"] > 10
    dropped = counts["num_unmatched"] + counts["num_incomplete_future"]
    assert counts["num_tracks"] == counts["num_examples"] + dropped
    past = tracks.read_table(PAST_TRACKS_FILE)
    keys = zip(past.column("sample").to_pylist(), past.column("track_id").to_pylist(), strict=True)
    assert counts["num_tracks"] == len(set(keys))
    assert counts["num_incomplete_future"] > 0  # car 5 leaves the scene at frame 25
    assert model.meta["final_val_ade"] is None  # one drive: nothing held out
    lstm = TrajectoryForecastParams(forecaster="lstm")
    forecasts = run_forecast_tracks(store, lstm, tracks.version, model.version)
    assert forecasts.meta["num_tracks"] == counts["num_tracks"]
    same_on_gt = TrainForecasterParams(**params.model_dump(exclude={"gate_m"}))
    code = code_identity("stages.trajectories.train")
    assert model.version != compute_version(STAGE, code, same_on_gt, [dataset.version])
    with pytest.raises(InputError, match="past=5"):
        run_train_trajectory_forecaster_on_tracks(
            store, params.model_copy(update={"past": 5}), tracks.version
        )
    with pytest.raises(InputError, match="only 0 of"):
        run_train_trajectory_forecaster_on_tracks(
            store, params.model_copy(update={"categories": ("Pedestrian",)}), tracks.version
        )


def test_validation_holds_out_whole_drives(tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    sequences = [store.get(make_world(store, name).inputs[0]) for name in ("toy0", "toy1")]
    dataset = publish_dataset(store, "toy", ToyParams(name="both", seed=0), sequences)
    tracks = run_track(store, TRACK.model_copy(update={"detections": "oracle"}), dataset.version)
    params = TrainOnTracksParams(
        past=TRACK.past, future=TRACK.future, stride=TRACK.stride,
        **{**SMALL, "train": SMALL["train"].model_copy(update={"val_fraction": 0.5})},
    )
    model = run_train_trajectory_forecaster_on_tracks(store, params, tracks.version)
    counts = model.read_json(ASSOCIATION_FILE)
    assert sorted(counts["train_drives"] + counts["val_drives"]) == ["toy0", "toy1"]
    assert len(counts["val_drives"]) == 1
    assert counts["num_unmatched"] == 0  # oracle tracks sit on their objects
    assert model.meta["final_val_ade"] is not None
