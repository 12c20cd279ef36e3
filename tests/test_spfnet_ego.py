"""The ego-residual SPFNet: warps of known motions, the Align-ICP start, causality, and the search threads."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from schemas.tables import frames_table, points_table
from stages.baselines.icp import pairwise_motions
from stages.baselines.methods import MethodConfig, align_icp
from stages.baselines.stage import window_maps
from stages.geometry.distances import chamfer_masked, pad_clouds
from stages.geometry.ego_warp import adjacent_motions, filled_from_last, warped_range_maps
from stages.geometry.rangemap import get_preset, project
from stages.spfnet.checkpoint import TrainedModel
from stages.spfnet.config import WindowConfig
from stages.spfnet.data import SequenceArrays, WindowSet, sequence_arrays
from stages.spfnet.ego import EgoBases, estimate_motions
from stages.spfnet.losses import range_losses
from stages.spfnet.models import build_model
from stages.spfnet.presets import get_preset as train_preset
from stages.spfnet.stage import predict

SPEC = get_preset("tiny-32x512")
PAST, FUTURE = 3, 2
STEP = np.eye(4)
STEP[:3, :3] = Rotation.from_euler("z", 1.5, degrees=True).as_matrix()
STEP[:3, 3] = (0.7, 0.05, 0.0)
"""Sensor motion per frame (sensor_k -> sensor_{k-1} frame): 0.7 m forward, 1.5 degrees of yaw."""


def _pixel_direction(row: int, col: int) -> np.ndarray:
    """Unit vector through the centre of pixel (row, col) of SPEC (its elevation and azimuth by hand)."""
    elevation = np.deg2rad(SPEC.elev_max_deg - (row + 0.5) * SPEC.elev_bin_deg)
    azimuth = np.pi - (col + 0.5) * 2 * np.pi / SPEC.width
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])


def test_warp_by_a_known_constant_motion_is_the_hand_computed_projection() -> None:
    # a point 20 m out through pixel (5, 100) and one 12 m out through pixel (20, 300)
    a, b = _pixel_direction(5, 100), _pixel_direction(20, 300)
    scan = np.stack([20.0 * a, 12.0 * b])
    # the sensor moves 1 m towards the first point each frame: it stays on its ray, 1 m closer
    toward = np.eye(4)
    toward[:3, 3] = -1.0 * a
    ranges, valid = warped_range_maps(scan, np.stack([toward] * 4), 3, SPEC)
    assert ranges.shape == valid.shape == (3, SPEC.height, SPEC.width)
    for k in range(3):
        assert valid[k, 5, 100] and ranges[k, 5, 100] == pytest.approx(20.0 - (k + 1), rel=1e-6)
        assert valid[k].sum() == 2  # the second point moved too, to its own pixel
    # a pure yaw of one column per frame: both points keep their row and range, one column lower each step
    yaw = np.eye(4)
    yaw[:3, :3] = Rotation.from_euler("z", 360.0 / SPEC.width, degrees=True).as_matrix()
    ranges, valid = warped_range_maps(scan, np.stack([yaw] * 2), 3, SPEC)
    for k in range(3):
        assert np.argwhere(valid[k]).tolist() == [[5, 99 - k], [20, 299 - k]]
        assert ranges[k, 5, 99 - k] == pytest.approx(20.0, rel=1e-6)
        assert ranges[k, 20, 299 - k] == pytest.approx(12.0, rel=1e-6)


def test_fill_takes_the_last_scans_pixel_where_the_warp_left_one_empty() -> None:
    # by hand on a 1 x 4 map: warp valid at 0 and 1, the last scan at 1, 2 (pixel 3 empty in both)
    warped = np.array([[[5.0, 6.0, 0.0, 0.0]]], np.float32)
    valid = np.array([[[True, True, False, False]]])
    last, last_valid = np.array([[0.0, 9.0, 7.0, 0.0]], np.float32), np.array([[False, True, True, False]])
    filled, filled_valid = filled_from_last(warped, valid, last, last_valid)
    assert filled.dtype == np.float32 and filled.tolist() == [[[5.0, 6.0, 7.0, 0.0]]]
    assert filled_valid.tolist() == [[[True, True, True, False]]]
    # a known motion: the sensor moves 1 m towards the first point, the second leaves the map's field of view
    a, b = _pixel_direction(5, 100), _pixel_direction(20, 300)
    scan = np.stack([20.0 * a, 12.0 * b])
    toward = np.eye(4)
    toward[:3, 3] = -1.0 * a
    up = np.eye(4)
    up[:3, 3] = (0.0, 0.0, -40.0)  # 40 m up per frame: every point falls below the lowest ring
    ranges, valid = warped_range_maps(scan, np.stack([up] * 2), 2, SPEC, fill=True)
    _, plain_valid = warped_range_maps(scan, np.stack([up] * 2), 2, SPEC)
    assert not plain_valid.any()
    last_range, last_mask = project(scan.astype(np.float32), SPEC)
    assert all(np.array_equal(ranges[k], last_range) and np.array_equal(valid[k], last_mask) for k in range(2))
    ranges, valid = warped_range_maps(scan, np.stack([toward] * 2), 1, SPEC, fill=True)
    assert valid[0, 5, 100] and ranges[0, 5, 100] == pytest.approx(19.0, rel=1e-6)  # the warp's pixel is kept
    # the second point's new pixel is the warp's; its old pixel, empty after the warp, is the last scan's
    assert (valid[0] & ~last_mask).sum() == 1 and valid[0].sum() == 3
    assert valid[0, 20, 300] and ranges[0, 20, 300] == pytest.approx(12.0, rel=1e-6)


def test_ground_fill_takes_only_the_last_scans_ground_pixels(drive) -> None:
    scans, _ = drive
    last = scans[0].astype(np.float64)  # ground 1.7 m below the sensor, house fronts, poles
    up = np.eye(4)
    up[:3, 3] = (0.0, 0.0, -40.0)  # every warped point falls below the lowest ring: every pixel is a fill
    ranges, valid = warped_range_maps(last, np.stack([up] * 2), 1, SPEC, fill="ground")
    _, every_valid = warped_range_maps(last, np.stack([up] * 2), 1, SPEC, fill="all")
    low, lowest, above = (project(last[sel].astype(np.float32), SPEC)[1]
                          for sel in (last[:, 2] < -1.7 + 0.3, last[:, 2] < -1.7 + 0.1, last[:, 2] > -1.7 + 0.3))
    assert not (valid[0] & ~low).any()  # nothing 30 cm above the ground fills (the plane is fit within 25 cm)
    assert not (lowest & ~valid[0]).any()  # every pixel of a point within 10 cm of the ground does
    assert (every_valid[0] & above & ~low).sum() > 1000  # the full fill copies the houses and poles
    assert (ranges[0][valid[0]] > 0).all()


def _world() -> np.ndarray:
    """A static street of randomly sampled surfaces (no grid to alias ICP): ground, two house rows with
    gaps, an end wall and poles, (P, 3) metres in the world frame."""
    rng = np.random.default_rng(0)

    def plane(count: int, x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> np.ndarray:
        return rng.uniform([x[0], y[0], z[0]], [x[1], y[1], z[1]], (count, 3))

    houses = [plane(600, (x, x + 6.0), (side, side), (-1.7, 4.0)) for x in range(-20, 40, 10) for side in (-9.0, 8.0)]
    poles = [plane(40, (x, x + 0.2), (y, y + 0.2), (-1.7, 2.5)) for x, y in ((5, 4), (12, -5), (21, 3.5), (30, -6))]
    return np.concatenate([plane(6000, (-25.0, 45.0), (-9.0, 8.0), (-1.7, -1.7)), *houses, *poles,
                           plane(800, (25.0, 25.0), (-9.0, 8.0), (-1.7, 4.0))])


def _scans(count: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Scans (in each sensor frame, float32) and sensor->world poses of a drive at constant velocity."""
    world = _world()
    poses = [np.eye(4)]
    for _ in range(count - 1):
        poses.append(poses[-1] @ np.linalg.inv(STEP))
    scans = []
    for pose in poses:
        local = (world - pose[:3, 3]) @ pose[:3, :3]
        scans.append(local[np.linalg.norm(local, axis=1) < 35.0].astype(np.float32))
    return scans, np.stack(poses)


def _sequence(scans: list[np.ndarray], poses: np.ndarray) -> SequenceArrays:
    """The scans as an ingested sequence (range maps projected with SPEC, 10 Hz)."""
    count = len(scans)
    maps = [project(s, SPEC) for s in scans]
    table = frames_table(SPEC, "drive", np.arange(count), np.arange(count) * 0.1, poses,
                         np.stack([m[0] for m in maps]), np.stack([m[1] for m in maps]),
                         np.array([len(s) for s in scans]))
    xyzi = np.concatenate([np.concatenate([s, np.zeros((len(s), 1), np.float32)], 1) for s in scans])
    point_frames = np.concatenate([np.full(len(s), f) for f, s in enumerate(scans)])
    return sequence_arrays("drive", table, points_table("drive", point_frames, xyzi))


@pytest.fixture(scope="module")
def drive() -> tuple[list[np.ndarray], np.ndarray]:
    return _scans(8)


def test_adjacent_motions_are_align_icps_and_recover_the_motion(drive) -> None:
    scans, _ = drive
    config = train_preset("tiny-ego").model.ego_icp
    assert config.model_dump() == MethodConfig().icp.model_dump(exclude={"map_frames"})
    motions = adjacent_motions(lambda i: scans[i], np.ones(PAST - 1, bool), config)
    # on exactly a window's past scans: the very motions of the Align-ICP baseline
    assert np.array_equal(motions, pairwise_motions(scans[:PAST], MethodConfig().icp))
    # scan i maps into frame i + 1 by inv(pose_{i+1}) pose_i = STEP
    np.testing.assert_allclose(motions, np.stack([STEP] * (PAST - 1)), atol=0.03)  # voxel-0.3 m ICP
    # an irregular step is not registered
    gap = adjacent_motions(lambda i: scans[i], np.array([True, False, True]), config)
    assert np.isnan(gap[1]).all() and np.isfinite(gap[[0, 2]]).all()


@pytest.mark.parametrize(("base", "baseline"), [("warp", "align-icp"), ("warp-fill", "align-icp-fill")])
def test_zero_corrections_give_exactly_the_align_icp_forecast(drive, base: str, baseline: str) -> None:
    scans, poses = drive
    scans, poses = scans[: PAST + FUTURE], poses[: PAST + FUTURE]
    params = train_preset("tiny-ego").model_copy(update={"window": WindowConfig(past=PAST, future=FUTURE)})
    params = params.model_copy(update={"model": params.model.model_copy(update={"ego_base": base})})
    sequence = _sequence(scans, poses)
    ego = EgoBases.estimate([sequence], SPEC, params.window, params.model)
    batch = WindowSet([sequence], params.window, 1, ego).batch([0], params.model)
    torch.manual_seed(0)
    model = build_model(params.model, (SPEC.height, SPEC.width)).eval()  # untrained: zero corrections
    ranges, masks = predict(TrainedModel(model, params, SPEC), batch, FUTURE, "cpu")
    expected_range, expected_mask = window_maps(baseline, scans[:PAST], poses[:PAST], poses[PAST:], SPEC, MethodConfig())
    assert np.array_equal(masks[0], expected_mask) and np.array_equal(ranges[0], expected_range)
    assert np.array_equal(batch.base_range[0], ranges[0]) and np.array_equal(batch.base_mask[0], masks[0])
    if base == "warp":  # the baseline stage's maps are Align-ICP's clouds projected
        for k, cloud in enumerate(align_icp(scans[:PAST], poses[:PAST], FUTURE, MethodConfig())):
            assert np.array_equal(ranges[0, k], project(np.asarray(cloud, dtype=np.float32), SPEC)[0])
    else:  # the fill adds pixels of the last scan and changes none of the warp's
        plain = window_maps("align-icp", scans[:PAST], poses[:PAST], poses[PAST:], SPEC, MethodConfig())
        last_range, last_mask = project(scans[PAST - 1], SPEC)
        assert np.array_equal(ranges[0][plain[1]], plain[0][plain[1]])
        added = masks[0] & ~plain[1]
        assert added.any() and np.array_equal(ranges[0][added], np.broadcast_to(last_range, added.shape)[added])
        assert not (added & ~last_mask[None]).any()


class _Recording:
    """A FrameSource that records which rows' scans are read."""

    def __init__(self, sequence: SequenceArrays) -> None:
        self.inner, self.read = sequence, []
        self.name, self.frames, self.timestamps = sequence.name, sequence.frames, sequence.timestamps

    def points(self, row: int) -> np.ndarray:
        self.read.append(row)
        return self.inner.points(row)

    def range_rows(self, rows: list[int]) -> np.ndarray:
        return self.inner.range_rows(rows)

    def mask_rows(self, rows: list[int]) -> np.ndarray:
        return self.inner.mask_rows(rows)


def test_no_future_frame_is_read_to_build_a_base(drive) -> None:
    scans, poses = drive
    window = WindowConfig(past=PAST, future=FUTURE)
    config = train_preset("tiny-ego").model.ego_icp
    full = _sequence(scans, poses)
    windows = WindowSet([full], window, 1).windows
    origin = windows[2].origin_row
    # motion i is built from scans 0..i+1 only: the scans are read in order, each once
    recording = _Recording(full)
    motions = estimate_motions(recording, config, window.max_gap_factor)
    assert recording.read == list(range(len(scans)))
    # the motions up to the origin do not change when every later scan is replaced by noise
    noisy = [s if i <= origin else np.random.default_rng(i).normal(0, 20, s.shape).astype(np.float32)
             for i, s in enumerate(scans)]
    noisy_motions = estimate_motions(_sequence(noisy, poses), config, window.max_gap_factor)
    assert np.array_equal(noisy_motions[:origin], motions[:origin])
    # building the base reads the origin's scan only, and the motions between the past rows
    bases = EgoBases(SPEC, FUTURE, {"drive": motions})
    recording.read.clear()
    base = bases.window_base(recording, windows[2])
    assert recording.read == [origin]
    noisy_bases = EgoBases(SPEC, FUTURE, {"drive": noisy_motions})
    noisy_base = noisy_bases.window_base(_sequence(noisy, poses), windows[2])
    assert all(np.array_equal(a, b) for a, b in zip(base, noisy_base, strict=True))


def test_ego_model_trains_its_refiners_and_needs_its_bases(drive) -> None:
    scans, poses = drive
    params = train_preset("tiny-ego").model_copy(update={"window": WindowConfig(past=PAST, future=FUTURE)})
    sequence = _sequence(scans, poses)
    ego = EgoBases.estimate([sequence], SPEC, params.window, params.model)
    batch = WindowSet([sequence], params.window, 1, ego).batch([0, 1], params.model)
    model = build_model(params.model, (SPEC.height, SPEC.width))
    past = torch.from_numpy(batch.past_range)
    with pytest.raises(ValueError, match="base_range"):
        model(past, FUTURE)
    pred, logits = model(past, FUTURE, torch.from_numpy(batch.base_range), torch.from_numpy(batch.base_mask))
    assert pred.shape == logits.shape == (2, FUTURE, SPEC.height, SPEC.width)
    truth = [torch.from_numpy(sequence.points(r)) for w in (0, 1) for r in range(w + PAST, w + PAST + FUTURE)]
    terms = range_losses(pred, logits, torch.from_numpy(batch.future_range), torch.from_numpy(batch.future_mask),
                         truth, SPEC, params.optim)
    terms.total.backward()
    assert model.range_refiner.out.weight.grad.abs().sum() > 0
    assert model.mask_refiner.out.weight.grad.abs().sum() > 0


def test_threaded_kdtree_rows_find_the_same_neighbours(drive) -> None:
    scans, _ = drive
    clouds = [torch.from_numpy(s) for s in scans]
    pred, pred_valid = pad_clouds(clouds[:4])
    pred_valid[1, ::3] = False  # a row whose valid points are not a prefix
    true, true_valid = pad_clouds(clouds[4:])
    one = chamfer_masked(pred, pred_valid, true, true_valid, "mean", workers=1)
    three = chamfer_masked(pred, pred_valid, true, true_valid, "mean", workers=3)
    assert torch.equal(one, three)
