"""Simulated drives in the KITTI raw layout, read back by the KITTI raw reader of the ingest stage.

Checks: layout and formats; poses from oxts equal the simulator's ego poses; tracklet boxes equal the
simulator's objects; every point lies on a surface of the scene and no nearer surface is on its ray
(checked with open3d's mesh ray caster, independent of the simulator's analytic one); scans are stored
ring by ring; same seed same bytes; atomic writes.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from simulate_meshes import open3d_scene, primitives_near

from stages.core.kitti_calib import parse_calib_file
from stages.core.kitti_tracklets import parse_tracklets
from stages.geometry.rangemap import ring_indices
from stages.ingest.kitti_raw import discover_kitti_raw
from stages.ingest.oxts import read_kitti_timestamps, read_oxts_file
from stages.simulate import writer
from stages.simulate.config import preset_params
from stages.simulate.drive import build_world, labelled_objects, render_scan, scene_primitives, simulate_drive
from stages.simulate.writer import (
    drive_folder_name,
    prepare_root,
    simulate_and_write_drive,
    sweep_temporary,
    write_drive,
)

FRAMES = 20


def _params(seed: int = 0, exact: bool = True):
    params = preset_params("tiny", seed).model_copy(update={"frames_per_drive": FRAMES})
    if exact:
        sensor = params.sensor.model_copy(update={"range_noise_m": 0.0, "dropout": 0.0})
        params = params.model_copy(update={"sensor": sensor})
    return params


def _moving_drive(params) -> int:
    """The first drive number whose ego car travels over 10 m in FRAMES frames (the ego also waits at red
    lights and stop signs; the pose checks need motion)."""
    for number in range(1, 20):
        motion = build_world(params, number).traffic.motion
        if motion.s[0, -1] - motion.s[0, 0] > 10.0:
            return number
    raise AssertionError("no drive of the first 19 moves")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A drive of a noise-free tiny dataset whose ego moves, in memory and on disk, and its reader."""
    root = tmp_path_factory.mktemp("raw")
    params = _params()
    drive = simulate_drive(params, _moving_drive(params))
    prepare_root(root, params)
    folder = write_drive(drive, root, params)
    readers = discover_kitti_raw(root)
    assert [r.name for r in readers] == [folder.name]
    return params, drive, folder, readers[0]


def test_layout_and_formats(written):
    params, drive, folder, reader = written
    number = drive.world.number
    assert folder.name == f"2030_01_01_drive_{number:04d}_sync" == drive_folder_name(params.date, number)
    scans = sorted((folder / "velodyne_points" / "data").iterdir())
    assert [p.name for p in scans[:2]] == ["0000000000.bin", "0000000001.bin"] and len(scans) == FRAMES
    oxts = read_oxts_file(folder / "oxts" / "data" / "0000000000.txt")
    assert oxts.shape == (1, 30) and oxts[0, 25:].tolist() == [4, 10, 6, 6, 6]
    assert len((folder / "oxts" / "dataformat.txt").read_text().splitlines()) == 30
    stamps = read_kitti_timestamps(folder / "velodyne_points" / "timestamps.txt")
    assert np.allclose(np.diff(stamps), 0.1, atol=1e-6)
    first = (folder / "velodyne_points" / "timestamps.txt").read_text().splitlines()[0]
    assert first == f"2030-01-01 08:{number:02d}:00.000000000"  # one minute per drive number (1.9 s + 30 s)
    calib = parse_calib_file(folder.parent / "calib_imu_to_velo.txt")
    assert calib["R"].shape == (9,) and calib["T"].shape == (3,)
    assert {"P_rect_02", "R_rect_00"} <= set(parse_calib_file(folder.parent / "calib_cam_to_cam.txt"))
    root = ET.parse(folder / "tracklet_labels.xml").getroot()
    tracklets = root.find("tracklets")
    assert int(tracklets.find("count").text) == len(tracklets.findall("item")) == len(drive.tracklets) > 5
    assert reader.num_frames == FRAMES
    raw = np.fromfile(scans[3], dtype="<f4").reshape(-1, 4)
    assert np.array_equal(raw, drive.scans[3]) and np.all((raw[:, 3] >= 0) & (raw[:, 3] <= 0.99))


def test_written_tracklets_read_back_as_the_same_tracklets(written):
    """The one Tracklet model round-trips through tracklet_labels.xml, to the file's 6 (4 for the
    occlusion fraction) decimals, annotation fields included."""
    _, drive, folder, _ = written
    read = parse_tracklets(folder / "tracklet_labels.xml")
    assert len(read) == len(drive.tracklets)
    for back, made in zip(read, drive.tracklets, strict=True):
        assert (back.category, back.first_frame) == (made.category, made.first_frame)
        for field in ("size", "translation", "rotation"):
            np.testing.assert_allclose(getattr(back, field), getattr(made, field), atol=5e-7)
        np.testing.assert_allclose(back.occlusion_fraction, made.occlusion_fraction, atol=5e-5)
        for field in ("state", "occlusion", "truncation"):
            assert getattr(back, field).tolist() == getattr(made, field).tolist()


def _relative(poses: np.ndarray) -> np.ndarray:
    return np.linalg.inv(poses[0]) @ poses


def test_poses_from_oxts_match_the_ego(written):
    _, drive, _, reader = written
    truth, read = _relative(drive.world.velo_poses), _relative(reader.poses)
    travelled = np.linalg.norm(truth[-1, :3, 3])
    assert travelled > 10.0
    assert np.abs(read[:, :3, 3] - truth[:, :3, 3]).max() < 0.01
    assert np.abs(read[:, :3, :3] - truth[:, :3, :3]).max() < 1e-6
    # the body pitches and rolls a little, so the test covers the full rotation
    assert np.abs(drive.world.pitch).max() > 1e-4


def test_tracklet_boxes_match_the_objects(written):
    """Every box is a simulator object at that frame, and every object with points in a frame has a box."""
    params, drive, _, reader = written
    boxes = reader.read_boxes()
    world = drive.world
    objects = labelled_objects(world)
    assert {"Car", "Pedestrian"} <= set(boxes.category) <= {"Car", "Pedestrian", "Cyclist"}
    rng = np.random.default_rng(0)  # the sensor is noise-free: the geometry does not depend on it
    for frame in range(FRAMES):
        inv = np.linalg.inv(world.velo_poses[frame])
        truth = []
        for obj in objects:
            centre = inv[:3, :3] @ obj.centers[frame] + inv[:3, 3]
            heading = inv[:3, :3] @ np.array([np.cos(obj.yaws[frame]), np.sin(obj.yaws[frame]), 0.0])
            truth.append(np.r_[centre, obj.size, np.arctan2(heading[1], heading[0])])
        truth = np.array(truth)
        mine = boxes.frame == frame
        got, cats = boxes.boxes[mine], boxes.category[mine]
        matched = []
        for box, category in zip(got, cats):
            k = int(np.argmin(np.linalg.norm(truth[:, :3] - box[:3], axis=1)))
            assert objects[k].category == category
            assert np.abs(truth[k, :6] - box[:6]).max() < 2e-6
            assert abs(np.angle(np.exp(1j * (truth[k, 6] - box[6])))) < 2e-6
            matched.append(k)
        points, owner, _ = render_scan(world, frame, params.sensor, rng)
        assert np.array_equal(points[:, :3], drive.scans[frame][:, :3])  # intensity noise aside
        assert set(np.unique(owner[owner >= 0])) <= set(matched), "an object with points but no box"
        assert len(matched) == len(set(matched)) > 3
        # boxes are upright in the world, the Velodyne tilts with the body: allow that tilt over half a box
        tilt = np.arccos(np.clip(world.velo_poses[frame, 2, 2], -1.0, 1.0))
        assert tilt < 0.03
        for box, k in zip(got, matched):
            margin = 0.5 * max(box[3], box[5]) * np.sin(tilt) + 1e-3
            assert _inside(points[owner == k, :3], box, margin).all(), "an object's point outside its box"


def test_labelled_tracks_are_smooth_in_the_world(written):
    """Tracks read back (boxes through the reader's poses into the world) have bounded accel and yaw rate."""
    _, _, _, reader = written
    # world = the first scan's Velodyne frame, which is level (the devkit's world, the first IMU frame, is
    # tilted by the rig calibration)
    boxes, poses, dt = reader.read_boxes(), _relative(reader.poses), 0.1
    moving = 0
    for track in np.unique(boxes.track_id):
        rows = boxes.track_id == track
        frames, b = boxes.frame[rows], boxes.boxes[rows]
        centre = np.einsum("fij,fj->fi", poses[frames, :3, :3], b[:, :3]) + poses[frames, :3, 3]
        heading = np.einsum("fij,fj->fi", poses[frames, :3, :3], np.c_[np.cos(b[:, 6]), np.sin(b[:, 6]), 0 * b[:, 6]])
        yaw = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))
        if len(frames) < 3:
            continue
        velocity = np.diff(centre[:, :2], axis=0) / dt
        moving += bool(np.linalg.norm(velocity, axis=1).max() > 0.5)
        assert np.linalg.norm(np.diff(velocity, axis=0) / dt, axis=1).max() < 8.0
        pedestrian = boxes.category[rows][0] == "Pedestrian"
        assert np.abs(np.diff(yaw) / dt).max() < (3.0 if pedestrian else 0.8)
        # on flat ground the box centre height stays put; pedestrians step up and down the curb
        height = np.ptp(centre[:, 2])
        assert height < 0.05 or (pedestrian and abs(height - 0.15) < 0.05)
    assert moving >= 2


def _inside(xyz: np.ndarray, box: np.ndarray, margin: float) -> np.ndarray:
    """Whether points (N,3) lie in box x y z l w h yaw (z = centre), grown by `margin` metres."""
    c, s = np.cos(box[6]), np.sin(box[6])
    d = xyz - box[:3]
    local = np.c_[c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]]
    return np.all(np.abs(local) <= box[3:6] / 2 + margin, axis=1)


@pytest.mark.parametrize("frame", [0, FRAMES - 1])
def test_points_lie_on_surfaces_and_nothing_nearer_on_their_rays(written, frame):
    params, drive, _, reader = written
    points = reader.read_points(frame)[:, :3].astype(np.float64)
    truth_pose = drive.world.velo_poses[frame]
    world_pts = points @ truth_pose[:3, :3].T + truth_pose[:3, 3]
    reach = params.sensor.max_range  # no point lies farther, so no nearer surface on its ray either
    scene = open3d_scene(primitives_near(scene_primitives(drive.world, frame)[0], truth_pose[:3, 3], reach))
    distance = scene.compute_distance(o3d.core.Tensor(world_pts.astype(np.float32))).numpy()
    assert distance.max() < 5e-3, "a point off every surface"
    origin = truth_pose[:3, 3]
    rng = np.linalg.norm(world_pts - origin, axis=1)
    rays = np.c_[np.broadcast_to(origin, world_pts.shape), (world_pts - origin) / rng[:, None]].astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert np.all(t_hit >= rng - 5e-3), "a nearer surface on a point's ray"


def test_scans_are_stored_ring_by_ring(written):
    params, _, _, reader = written
    points = reader.read_points(5)
    rings = ring_indices(points[:, :3])
    assert rings.max() + 1 == params.sensor.num_lasers
    elevation = np.degrees(np.arcsin(points[:, 2] / np.linalg.norm(points[:, :3], axis=1)))
    laser = np.array(params.sensor.elevations_deg)[rings]
    assert np.abs(elevation - laser).max() < 1e-3
    assert np.all(np.diff(rings) >= 0)


def test_noise_and_dropout_of_the_default_sensor():
    params = _params(exact=False)
    drive = simulate_drive(params.model_copy(update={"frames_per_drive": 2}), 1)
    exact = simulate_drive(_params().model_copy(update={"frames_per_drive": 2}), 1)
    n, n_exact = len(drive.scans[0]), len(exact.scans[0])
    assert 0.97 * n_exact < n < 0.995 * n_exact  # about 1% dropout
    rings = ring_indices(exact.scans[0][:, :3])
    assert rings.max() + 1 == params.sensor.num_lasers


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_scene(tmp_path, written):
    params, drive, folder, _ = written
    again = tmp_path / "again"
    prepare_root(again, params)
    copy = simulate_and_write_drive(params, drive.world.number, again)  # streamed to disk
    assert _digest(copy) == _digest(folder)
    other_params = _params(seed=1)
    other = simulate_drive(other_params, 1)
    mine = simulate_drive(params, 1)
    assert len(other.world.static.primitives) != len(mine.world.static.primitives) or not np.array_equal(
        other.world.static.primitives.params, mine.world.static.primitives.params)
    assert not np.array_equal(other.scans[0], mine.scans[0])
    second = simulate_drive(params, 2)
    assert not np.array_equal(second.scans[0], mine.scans[0])


def test_a_crash_leaves_no_half_drive(tmp_path, monkeypatch):
    params = _params().model_copy(update={"frames_per_drive": 2})
    drive = simulate_drive(params, 1)
    prepare_root(tmp_path, params)

    def crash(drive, folder, period_s):
        (folder / "velodyne_points" / "partial.txt").write_bytes(b"1234")
        raise KeyboardInterrupt("killed while writing")

    monkeypatch.setattr(writer, "_write_metadata", crash)
    with pytest.raises(KeyboardInterrupt):
        write_drive(drive, tmp_path, params)
    assert sorted(p.name for p in (tmp_path / params.date).iterdir()) == [
        "calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt"]
    leftover = tmp_path / params.date / f"{writer.TEMP_PREFIX}dead-{drive_folder_name(params.date, 1)}"
    leftover.mkdir()
    assert sweep_temporary(tmp_path, params.date) == [leftover] and not leftover.exists()
    monkeypatch.undo()
    write_drive(drive, tmp_path, params)
    with pytest.raises(ValueError, match="already exists"):
        write_drive(drive, tmp_path, params)


def test_a_record_from_before_a_field_existed_reads_with_its_default(tmp_path):
    """Drives simulated before a parameter was added keep accepting more drives of the same preset."""
    import json

    from stages.core.errors import InputError

    params = _params()
    prepare_root(tmp_path, params)
    record = tmp_path / writer.RECORD_NAME
    old = json.loads(record.read_text())
    del old["traffic"]["junction_patience_s"], old["traffic"]["cruise_factor"]
    record.write_text(json.dumps(old))
    prepare_root(tmp_path, params)  # the missing fields take their defaults, which params has too
    changed = params.model_copy(update={"traffic": params.traffic.model_copy(update={"junction_patience_s": 3.0})})
    with pytest.raises(InputError, match=r"other parameters \(fields \['traffic'\]\)"):
        prepare_root(tmp_path, changed)
    record.write_text(json.dumps({**old, "frames_per_drive": "many"}))
    with pytest.raises(InputError, match="not a valid simulator record"):
        prepare_root(tmp_path, params)
