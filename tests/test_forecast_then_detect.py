"""SPF2's forecast-then-detect trajectories on a toy drive: tracking over past + forecast frames, both
ego protocols, the tracked-trajectory forecaster, and the tracking evaluation of the same tracks."""

import math

import numpy as np
import pytest
from test_trajectories_pipeline import FRAMES, ToyParams, ego_pose, make_world, sensor_boxes

from schemas.detections import detections_table
from schemas.ego import EGO_FILE, ego_table
from schemas.meta import EgoMeta, TracksMeta
from schemas.trajectories import FUTURE_TRACKS_FILE, GROUND_TRUTH_FILE, PREDICTIONS_FILE
from stages.core.errors import InputError
from stages.core.reports import tracking_markdown, tracking_report
from stages.core.store import ArtifactStore
from stages.evaluate.tracking_report import TrackingEvalParams, run_evaluate_tracking
from stages.evaluate.trajectory_metrics import evaluate_trajectories
from stages.evaluate.trajectory_report import matched_shares
from stages.geometry.boxes import relative_pose
from stages.track.stage import TrackParams, run_track
from stages.trajectories.forecasters import tracked_future
from stages.trajectories.stage import TrajectoryForecastParams, run_forecast_tracks

PAST, FUTURE, STRIDE = 6, 8, 3
TRACK = TrackParams(past=PAST, future=FUTURE, stride=STRIDE)
ORIGINS = range(PAST - 1, FRAMES - FUTURE, STRIDE)


def _cars(frame):
    return [b for _, cat, b in sensor_boxes(frame) if cat == "Car"]


def real_detections(store):
    """Exact car boxes of every real scan (step 0), as a detector would write them."""
    def build(w):
        rows = [(f, b) for f in range(FRAMES) for b in _cars(f)]
        w.write_table("detections.parquet", detections_table(
            "toy0", [r[0] for r in rows], ["Car"] * len(rows), [r[1] for r in rows], np.full(len(rows), 0.9)))
    return store.run_stage("detect", "toy", ToyParams(name="real", seed=0), [], build)


def perfect_forecast_detections(store):
    """Detections on perfect forecasts: the boxes of frame t0 + k in its own sensor frame, origin t0, step k."""
    def build(w):
        rows = [(t0 + k, t0, k, b) for t0 in ORIGINS for k in range(1, FUTURE + 1) for b in _cars(t0 + k)]
        w.write_table("detections.parquet", detections_table(
            "toy0", [r[0] for r in rows], ["Car"] * len(rows), [r[3] for r in rows], np.full(len(rows), 0.9),
            origin_frames=[r[1] for r in rows], steps=[r[2] for r in rows]))
    return store.run_stage("detect", "toy", ToyParams(name="forecast", seed=0), [], build)


def ego_artifact(store, dataset, exact: bool):
    """Ego motions of every forecast frame: exact (from the poses) or none at all (identity)."""
    def build(w):
        keys = [(t0, k) for t0 in ORIGINS for k in range(1, FUTURE + 1)]
        motions = [relative_pose(ego_pose(t0 + k), ego_pose(t0)) if exact else np.eye(4) for t0, k in keys]
        w.write_table(EGO_FILE, ego_table(["toy0"] * len(keys), np.array([t for t, _ in keys]),
                                          np.array([k for _, k in keys]), "test", np.stack(motions)))
        w.write_meta(EgoMeta(source="test", dataset=dataset.version, forecasts=None, rows=len(keys)))
    return store.run_stage("ego", "toy", ToyParams(name=f"ego-{exact}", seed=0), [], build)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    store = ArtifactStore(str(tmp_path_factory.mktemp("store")))
    return store, make_world(store), real_detections(store), perfect_forecast_detections(store)


def spf2(store, dataset, real, forecast=None, motions=None, **update):
    """Track (TrackParams updated with `update`) and read the tracked trajectories off -> (tracks, art, metrics)."""
    tracks = run_track(store, TRACK.model_copy(update=update), dataset.version, real.version,
                       forecast.version if forecast else None, motions.version if motions else None)
    art = run_forecast_tracks(store, TrajectoryForecastParams(forecaster="tracked"), tracks.version)
    report = evaluate_trajectories(art.read_table(GROUND_TRUTH_FILE), {"m": art.read_table(PREDICTIONS_FILE)})
    return tracks, art, report.methods["m"]


def test_perfect_forecasts_with_oracle_ego_recover_the_future(world):
    store, dataset, real, forecast = world
    tracks, art, m = spf2(store, dataset, real, forecast, future_detections="forecasts", ego="oracle")
    assert "ego: oracle" in tracks.read_meta(TracksMeta).future_detections and FUTURE_TRACKS_FILE in tracks.files
    steps = tracks.read_table(FUTURE_TRACKS_FILE).column("step").to_numpy()
    assert steps.min() == 1 and steps.max() == FUTURE
    assert m.max_recall == 1.0 and m.aade < 0.05 and m.afde < 0.1
    # the true future scans' detections are the same boxes: the same trajectories
    _, observed, _ = spf2(store, dataset, real, future_detections="observed", ego="oracle")
    np.testing.assert_allclose(observed.read_table(PREDICTIONS_FILE).column("x").to_numpy(),
                               art.read_table(PREDICTIONS_FILE).column("x").to_numpy(), atol=1e-9)


def test_estimated_ego_is_used_and_matters(world):
    store, dataset, real, forecast = world
    _, oracle, _ = spf2(store, dataset, real, forecast, future_detections="forecasts", ego="oracle")
    tracks, exact, _ = spf2(store, dataset, real, forecast, ego_artifact(store, dataset, True), future_detections="forecasts",
                            ego="estimated")
    assert "ego: estimated" in tracks.read_meta(TracksMeta).future_detections
    np.testing.assert_allclose(exact.read_table(PREDICTIONS_FILE).column("y").to_numpy(),
                               oracle.read_table(PREDICTIONS_FILE).column("y").to_numpy(), atol=1e-9)
    # ignoring the ego motion (10 m/s) leaves the forecast boxes where the ego was at t0: far off
    _, _, frozen = spf2(store, dataset, real, forecast, ego_artifact(store, dataset, False), future_detections="forecasts",
                        ego="estimated")
    assert frozen.num_true_positives == 0 or frozen.aade > 1.0
    with pytest.raises(InputError, match="ego artifact"):
        run_track(store, TRACK.model_copy(update={"future_detections": "forecasts", "ego": "estimated"}), dataset.version,
                  real.version, forecast.version)
    with pytest.raises(InputError, match="forecast scans"):
        run_track(store, TRACK.model_copy(update={"future_detections": "forecasts"}), dataset.version, real.version)


def test_tracked_forecaster_needs_future_tracks(world):
    store, dataset, real, _ = world
    past_only = run_track(store, TRACK, dataset.version, real.version)
    with pytest.raises(InputError, match="future_tracks"):
        run_forecast_tracks(store, TrajectoryForecastParams(forecaster="tracked"), past_only.version)
    with pytest.raises(InputError, match="deterministic"):
        run_forecast_tracks(store, TrajectoryForecastParams(forecaster="tracked", num_samples=20), past_only.version)


def test_tracked_future_fills_gaps_by_hand():
    # M = 3 past + N = 4 future frames along x: reported at 0, 1, 2 | 3, -, 5, - (gap, then lost)
    xy = np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [0.0, 0.0], [5.0, 1.0], [0.0, 0.0]]])
    valid = np.array([[True, True, True, True, False, True, False]])
    out = tracked_future(xy, valid, num_past=3, fit_frames=2)
    # step 2 interpolated between 3 and 5; step 4 continues the last two reported positions (3,0) -> (5,1)
    np.testing.assert_allclose(out[0, 0], [[3.0, 0.0], [4.0, 0.5], [5.0, 1.0], [6.0, 1.5]], atol=1e-12)


def test_sequence_tracks_are_scored_by_the_tracking_evaluation(world):
    store, dataset, real, _ = world
    tracks = run_track(store, TRACK, dataset.version, real.version)
    oracle = run_track(store, TRACK.model_copy(update={"detections": "oracle"}), dataset.version)
    everywhere = TrackingEvalParams(x_range=(-1e3, 1e3), y_range=(-1e3, 1e3), min_points=0)
    art = run_evaluate_tracking(store, everywhere, dataset.version, {"exact": tracks.version, "oracle": oracle.version})
    report = tracking_report(art)
    for name in ("exact", "oracle"):
        car = report.methods[name]["Car"]
        mot = car.clear_mot
        # 3 cars x 40 frames + car 5 for 25; the tracker coasts car 5 one frame after it leaves
        # (report_missed = 1): one false positive, nothing else
        assert (mot.num_gt, mot.fn, mot.fp, mot.idsw) == (145, 0, 1, 0)
        assert mot.mota == pytest.approx(1 - 1 / 145) and mot.motp > 0.99
        assert car.samota > 0.95
    assert "| exact | Car |" in tracking_markdown(art)
    # the AP table's visibility rule: the toy scans hold no points, so every true box is ignored, and so is
    # every tracker box on one; only the coasted box after car 5 left overlaps no true box and stays false
    unseen = run_evaluate_tracking(store, everywhere.model_copy(update={"min_points": 5}), dataset.version,
                                   {"exact": tracks.version})
    mot = tracking_report(unseen).methods["exact"]["Car"].clear_mot
    assert (mot.num_gt, mot.fn, mot.fp) == (0, 0, 1) and math.isnan(mot.mota)  # no true box: MOTA undefined
    assert "fewer than 5 scan points ignored" in tracking_markdown(unseen)


def empty_forecast_detections(store):
    """A detector that finds nothing on any forecast scan."""
    def build(w):
        w.write_table("detections.parquet", detections_table(
            "toy0", [], [], np.zeros((0, 7)), np.zeros(0), origin_frames=[], steps=[]))
    return store.run_stage("detect", "toy", ToyParams(name="nothing", seed=0), [], build)


def test_tracker_only_control_is_spf2_when_forecasts_add_nothing(world):
    store, dataset, real, forecast = world
    _, control, _ = spf2(store, dataset, real, future_detections="coast")
    _, blind, _ = spf2(store, dataset, real, empty_forecast_detections(store), future_detections="forecasts",
                       ego="oracle")
    for column in ("x", "y"):
        np.testing.assert_array_equal(control.read_table(PREDICTIONS_FILE).column(column).to_numpy(),
                                      blind.read_table(PREDICTIONS_FILE).column(column).to_numpy())
    assert matched_shares(store, control) == [0.0] * FUTURE
    assert matched_shares(store, blind) == [0.0] * FUTURE
    # perfect forecasts: every trajectory's position at every step is a matched detection, but a car that
    # leaves the scene in the future (car 5 leaves at frame 25) has no detection to match there
    _, perfect, _ = spf2(store, dataset, real, forecast, future_detections="forecasts", ego="oracle")
    shares = matched_shares(store, perfect)
    assert len(shares) == FUTURE and shares[0] == 1.0 and min(shares) > 0.7
    past_only = run_forecast_tracks(store, TrajectoryForecastParams(forecaster="constant-velocity"),
                                    run_track(store, TRACK, dataset.version, real.version).version)
    assert matched_shares(store, past_only) is None
