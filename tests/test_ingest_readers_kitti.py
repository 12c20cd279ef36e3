"""KITTI raw and odometry readers on drives assembled from the real fixtures, plus their bad-input errors."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from real_data import REAL, require

from stages.core.errors import InputError
from stages.core.kitti_calib import parse_calib_file
from stages.core.kitti_tracklets import parse_tracklets
from stages.geometry import poses as P
from stages.ingest.discover import discover
from stages.ingest.kitti_raw import KittiRawReader, discover_kitti_raw
from stages.ingest.oxts import read_imu_to_velo, read_kitti_timestamps, read_oxts_file, read_oxts_folder
from stages.ingest.tracklets import tracklets_to_boxes

META = REAL / "kitti_raw_meta"
CALIB = META / "2011_09_26_calib" / "2011_09_26"
DRIVE = META / "2011_09_26_drive_0001_sync" / "2011_09_26" / "2011_09_26_drive_0001_sync"
SCANS = sorted((REAL / "kitti_odometry_scans").glob("*.bin"))
TRACKLET_SAMPLE = REAL / "tracklet_sample" / "tracklet_labels.xml"



@pytest.fixture(autouse=True)
def _real_kitti_fixtures() -> None:
    """Every test here reads the real KITTI fixtures (a failure under CI when absent)."""
    require(META, *(REAL / "kitti_odometry_scans" / f"{i:06d}.bin" for i in range(6)), TRACKLET_SAMPLE)
NUM = 6
STEP_M = 1.0


def _truncated_tracklets(dest: Path, num_poses: int) -> None:
    """The real tracklet sample cut to its first `num_poses` poses (count fixed accordingly)."""
    tree = ET.parse(TRACKLET_SAMPLE)
    poses = tree.getroot().find("tracklets/item/poses")
    for extra in poses.findall("item")[num_poses:]:
        poses.remove(extra)
    poses.find("count").text = str(num_poses)
    tree.write(dest, encoding="UTF-8", xml_declaration=True)


def _designed_imu_poses(first_oxts: np.ndarray) -> np.ndarray:
    """IMU->world relative poses: STEP_M metres per frame along the first frame's heading, slight turn."""
    poses = np.tile(np.eye(4), (NUM, 1, 1))
    yaw = np.linspace(0.0, 0.05, NUM)
    poses[:, :3, :3] = P.rpy_to_rotation(np.zeros(NUM), np.zeros(NUM), yaw)
    poses[:, 0, 3] = np.arange(NUM) * STEP_M
    rot0 = P.rpy_to_rotation(first_oxts[3], first_oxts[4], first_oxts[5])[0]
    world = np.eye(4)
    world[:3, :3] = rot0
    return world @ poses  # in the east-north-up frame (frame 0 rotated as the real packet)


def build_drive(root: Path, with_tracklets: bool = True) -> Path:
    """root/2011_09_26/{calib_imu_to_velo.txt, 2011_09_26_drive_0001_sync/...} from real files."""
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "velodyne_points" / "data").mkdir(parents=True)
    (drive / "oxts" / "data").mkdir(parents=True)
    shutil.copy(CALIB / "calib_imu_to_velo.txt", date / "calib_imu_to_velo.txt")
    for i, scan in enumerate(SCANS):
        (drive / "velodyne_points" / "data" / f"{i:010d}.bin").symlink_to(scan)
    stamps = (DRIVE / "velodyne_points" / "timestamps.txt").read_text().splitlines()[:NUM]
    (drive / "velodyne_points" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    first = read_oxts_file(DRIVE / "oxts" / "data" / "0000000000.txt")[0]
    fields = P.poses_to_oxts_fields(_designed_imu_poses(first), first[0], first[1], first[2])
    for i in range(NUM):
        packet = first.copy()
        packet[:6] = fields[i]
        text = " ".join(f"{v:.14g}" for v in packet[:6]) + " " + " ".join(f"{v:g}" for v in packet[6:])
        (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(text + "\n")
    if with_tracklets:
        _truncated_tracklets(drive / "tracklet_labels.xml", NUM)
    return drive


@pytest.fixture()
def drive(tmp_path: Path) -> Path:
    return build_drive(tmp_path)


def test_real_timestamps_and_oxts_parse() -> None:
    stamps = read_kitti_timestamps(DRIVE / "velodyne_points" / "timestamps.txt")
    assert stamps.shape == (108,)
    assert stamps[0] == pytest.approx(1317042145.951199337, abs=1e-6)  # 2011-09-26 13:02:25.951199337
    assert np.diff(stamps).min() > 0.1 and np.diff(stamps).max() < 0.11
    oxts = read_oxts_folder(DRIVE / "oxts" / "data")
    assert oxts.shape == (1, 30) and oxts[0, 0] == pytest.approx(49.015003823272)


def test_discovery_finds_real_drive_and_its_calib() -> None:
    readers = discover("kitti-raw", META)
    assert [r.name for r in readers] == ["2011_09_26_drive_0001_sync"]
    assert readers[0].calib_path == CALIB / "calib_imu_to_velo.txt"
    with pytest.raises(InputError, match="velodyne scan folder is missing"):
        _ = readers[0].num_frames  # the fixture ships metadata only


def test_kitti_raw_reader_on_assembled_drive(drive: Path) -> None:
    (reader,) = discover_kitti_raw(drive.parent.parent)
    assert isinstance(reader, KittiRawReader) and reader.name == drive.name
    assert reader.num_frames == NUM
    assert len(reader.source_files()) == NUM + 1 + NUM + 2
    assert reader.timestamps.shape == (NUM,) and np.all(np.diff(reader.timestamps) > 0.1)
    points = reader.read_points(0)
    assert points.dtype == np.float32 and points.shape == (124668, 4)
    t_velo_imu = read_imu_to_velo(drive.parent / "calib_imu_to_velo.txt")
    first = read_oxts_file(drive / "oxts" / "data" / "0000000000.txt")[0]
    designed = _designed_imu_poses(first)
    expected = P.imu_poses_to_velo(np.linalg.inv(designed[0]) @ designed, t_velo_imu)
    np.testing.assert_allclose(reader.poses, expected, atol=1e-4)
    np.testing.assert_allclose(reader.poses[0], np.linalg.inv(t_velo_imu), atol=1e-9)
    steps = np.linalg.norm(np.diff(reader.poses[:, :3, 3], axis=0), axis=1)
    assert steps == pytest.approx(np.full(NUM - 1, STEP_M), abs=0.01)


def test_kitti_raw_boxes_from_tracklets(drive: Path) -> None:
    boxes = discover_kitti_raw(drive.parent.parent)[0].read_boxes()
    assert len(boxes) == NUM
    assert boxes.frame.tolist() == list(range(NUM)) and set(boxes.track_id.tolist()) == {0}
    assert set(boxes.category.tolist()) == {"Car"}
    # first pose of the sample: tx -12.549424 ty -8.423837 tz -0.75 (bottom), h 1.5 w 1.5 l 4.2
    np.testing.assert_allclose(boxes.boxes[0], [-12.549424, -8.423837, -0.75 + 0.75, 4.2, 1.5, 1.5, 0.0])


def test_real_tracklet_sample_parses() -> None:
    (tracklet,) = parse_tracklets(TRACKLET_SAMPLE)
    assert tracklet.category == "Car" and tracklet.first_frame == 0
    assert tracklet.translation.shape == tracklet.rotation.shape == (765, 3)
    assert tracklet.size.tolist() == [4.2, 1.5, 1.5]  # l w h
    assert set(tracklet.state.tolist()) <= {1, 2} and tracklet.occlusion.shape == tracklet.truncation.shape == (765,)
    boxes = tracklets_to_boxes([tracklet], 765, "sample")
    assert len(boxes) == 765 and np.all(boxes.boxes[:, 2] == pytest.approx(0.0))
    with pytest.raises(InputError, match="runs to frame 764 but the drive has 100 frames"):
        tracklets_to_boxes([tracklet], 100, "sample")


def test_malformed_tracklets(tmp_path: Path) -> None:
    path = tmp_path / "tracklet_labels.xml"
    path.write_text(TRACKLET_SAMPLE.read_text()[:5000])
    with pytest.raises(InputError, match=r"tracklet_labels\.xml: malformed XML"):
        parse_tracklets(path)
    text = TRACKLET_SAMPLE.read_text()
    third_tx = text.index("<tx>9.961191</tx>")
    path.write_text(text[:third_tx] + "<tx>abc</tx>" + text[third_tx + len("<tx>9.961191</tx>"):])
    with pytest.raises(InputError, match=r"tracklet 0 pose 2: field <tx> is not a number"):
        parse_tracklets(path)
    path.write_text(text.replace("<h>1.500000</h>", "", 1))
    with pytest.raises(InputError, match=r"tracklet 0: missing field <h>"):
        parse_tracklets(path)
    path.write_text(text.replace("<count>765</count>", "<count>766</count>", 1))
    with pytest.raises(InputError, match="says 766 items but 765"):
        parse_tracklets(path)


def test_malformed_oxts_line_in_drive(drive: Path) -> None:
    bad = drive / "oxts" / "data" / "0000000004.txt"
    bad.write_text(bad.read_text().replace(" ", " x ", 1))
    with pytest.raises(InputError, match=r"0000000004\.txt:1: oxts line has 31 values"):
        _ = discover_kitti_raw(drive.parent.parent)[0].poses
    bad.write_text("49.0 8.4 nan " + " ".join(["0"] * 27) + "\n")
    with pytest.raises(InputError, match=r"0000000004\.txt:1: oxts position/orientation is not finite"):
        _ = discover_kitti_raw(drive.parent.parent)[0].poses


def test_missing_frame_and_count_mismatch(drive: Path) -> None:
    (drive / "velodyne_points" / "data" / "0000000003.bin").unlink()
    with pytest.raises(InputError, match=r"missing frame 3 \(0000000003\.bin\)"):
        _ = discover_kitti_raw(drive.parent.parent)[0].num_frames
    (drive / "velodyne_points" / "data" / "0000000003.bin").symlink_to(SCANS[3])
    (drive / "oxts" / "data" / "0000000005.txt").unlink()
    with pytest.raises(InputError, match="5 oxts packets but 6 velodyne scans"):
        _ = discover_kitti_raw(drive.parent.parent)[0].poses


def test_timestamp_gap_names_frames(drive: Path) -> None:
    path = drive / "velodyne_points" / "timestamps.txt"
    lines = path.read_text().splitlines()
    lines[3:] = [line.replace("13:02:2", "13:02:3") for line in lines[3:]]  # +10 s from frame 3 on
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"timestamps\.txt: timestamp gap between frames 2->3"):
        _ = discover_kitti_raw(drive.parent.parent)[0].timestamps
    lines[2] = "2011-09-26 13:02:xx.1"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"timestamps\.txt:3: not a KITTI timestamp"):
        _ = discover_kitti_raw(drive.parent.parent)[0].timestamps


def test_drive_without_tracklets_or_calib(tmp_path: Path) -> None:
    drive = build_drive(tmp_path, with_tracklets=False)
    (drive.parent / "calib_imu_to_velo.txt").unlink()
    (reader,) = discover_kitti_raw(tmp_path)
    assert len(reader.read_boxes()) == 0
    with pytest.raises(InputError, match="no calib_imu_to_velo.txt"):
        _ = reader.poses


def _odometry_root(root: Path) -> Path:
    seq = root / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    for i, scan in enumerate(SCANS):
        (seq / "velodyne" / f"{i:06d}.bin").symlink_to(scan)
    (seq / "times.txt").write_text("".join(f"{0.1036 * i:e}\n" for i in range(NUM)))
    velo_to_cam = P.rigid_from_calib(parse_calib_file(CALIB / "calib_velo_to_cam.txt"), "velo_to_cam")
    tr = " ".join(f"{v:.12e}" for v in velo_to_cam[:3].ravel())
    (seq / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + f"\nTr: {tr}\n")
    (root / "poses").mkdir()
    cam = np.tile(np.eye(4), (NUM, 1, 1))
    cam[:, 2, 3] = np.arange(NUM) * STEP_M  # camera z = forward
    (root / "poses" / "00.txt").write_text("".join(" ".join(f"{v:e}" for v in m[:3].ravel()) + "\n" for m in cam))
    return root


def test_kitti_odometry_reader(tmp_path: Path) -> None:
    (reader,) = discover("kitti-odometry", _odometry_root(tmp_path))
    assert reader.name == "00" and reader.num_frames == NUM
    np.testing.assert_allclose(reader.timestamps, 0.1036 * np.arange(NUM))
    np.testing.assert_allclose(reader.poses[0], np.eye(4), atol=1e-9)
    # 1 m per frame along camera z = R^T e_z in Velodyne axes: the third row of calib_velo_to_cam's R
    np.testing.assert_allclose(
        reader.poses[:, :3, 3], np.outer(np.arange(NUM), [9.998621e-01, 7.523790e-03, 1.480755e-02]), atol=1e-6
    )
    assert reader.read_points(5).shape[1] == 4 and len(reader.read_boxes()) == 0
    (tmp_path / "poses" / "00.txt").unlink()
    (reader,) = discover("kitti-odometry", tmp_path)
    with pytest.raises(InputError, match="no poses file"):
        _ = reader.poses
