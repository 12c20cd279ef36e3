"""KITTI tracking format: calib, detections in, results out, camera <-> Velodyne, the `spf2 track` command."""

from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from flows.commands.track import register
from stages.core.errors import InputError
from stages.track import kitti
from stages.track.sequences import track_kitti_sequence
from stages.track.tracker import TrackerConfig

# real KITTI raw calibration of 2011_09_26 (calib_cam_to_cam.txt R_rect_00, calib_velo_to_cam.txt R|T),
# written in the KITTI tracking calib layout
R_RECT = "9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01"
TR_VELO_CAM = (
    "7.533745e-03 -9.999714e-01 -6.166020e-04 -4.069766e-03 1.480249e-02 7.280733e-04 -9.998902e-01 "
    "-7.631618e-02 9.998621e-01 7.523790e-03 1.480755e-02 -2.717806e-01"
)


def write_calib(path: Path) -> Path:
    zeros = " ".join(["0"] * 12)
    path.write_text(
        f"P0: {zeros}\nP1: {zeros}\nP2: {zeros}\nP3: {zeros}\nR_rect {R_RECT}\nTr_velo_cam {TR_VELO_CAM}\n"
        f"Tr_imu_velo {zeros}\n"
    )
    return path


def detection_lines(num_frames=12):
    """Two cars driving away in the camera frame (z forward), type code 2 = Car, one skipped frame."""
    lines = []
    for f in range(num_frames):
        for k, (x, speed) in enumerate([(-3.0, 0.8), (3.5, 0.5)]):
            if k == 1 and f == 6:
                continue
            z = 10.0 + speed * f
            lines.append(
                f"{f},2,{100 + 300 * k},150,{200 + 300 * k},220,{0.9 - 0.1 * k:.2f},1.5,1.6,3.9,{x},1.7,{z},-1.57,-1.3"
            )
    return lines


def test_calib_and_box_round_trip(tmp_path):
    calib = kitti.read_calib(write_calib(tmp_path / "0000.txt"))
    cam = np.array([[1.5, 1.6, 3.9, -3.0, 1.7, 12.0, -1.57], [1.4, 1.7, 4.2, 5.0, 1.6, 30.0, 0.3]])
    velo = kitti.camera_to_velo(cam, calib)
    # a car ahead of the camera is ahead of the Velodyne (+x), heading along +x when ry = -pi/2
    assert velo[0, 0] == pytest.approx(12.27, abs=0.1)
    assert velo[0, 6] == pytest.approx(0.0, abs=1e-2)
    # the box centre sits h/2 above the bottom centre
    assert velo[0, 2] == pytest.approx(-1.7 - 0.076 + 0.75, abs=0.2)
    np.testing.assert_allclose(kitti.velo_to_camera(velo, calib), cam, atol=1e-9)


def test_object_calib_keys_are_accepted(tmp_path):
    path = tmp_path / "000000.txt"
    path.write_text(f"R0_rect: {R_RECT}\nTr_velo_to_cam: {TR_VELO_CAM}\n")
    assert kitti.read_calib(path).velo_to_cam.shape == (4, 4)
    (tmp_path / "bad.txt").write_text("P0: 1 2 3\n")
    with pytest.raises(InputError, match="bad.txt"):
        kitti.read_calib(tmp_path / "bad.txt")


def test_bad_detection_file_names_file_and_line(tmp_path):
    path = tmp_path / "0003.txt"
    lines = detection_lines(2)
    lines[2] = lines[2].rsplit(",", 1)[0]  # 14 columns
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"0003\.txt:3: expected 15"):
        kitti.read_detections(path)
    lines = detection_lines(2)
    fields = lines[1].split(",")
    fields[6] = "high"
    lines[1] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"0003\.txt:2: .*not a number"):
        kitti.read_detections(path)


def test_track_command_writes_kitti_results(tmp_path):
    det_dir, calib_dir, out_dir = tmp_path / "det", tmp_path / "calib", tmp_path / "out"
    det_dir.mkdir()
    calib_dir.mkdir()
    (det_dir / "0001.txt").write_text("\n".join(detection_lines()) + "\n")
    write_calib(calib_dir / "0001.txt")
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop() -> None:  # a second command keeps typer in multi-command mode
        """Nothing."""

    result = CliRunner().invoke(
        app,
        [
            "track",
            "--detections",
            str(det_dir),
            "--format",
            "kitti-tracking",
            "--calib",
            str(calib_dir),
            "--out",
            str(out_dir),
        ],
    )
    assert result.exit_code == 0, result.output
    assert result.output.strip().splitlines()[-1] == str(out_dir)
    tracks = kitti.read_tracks(out_dir / "0001.txt")
    assert set(tracks.types) == {"Car"}
    assert set(tracks.track_ids) == {1, 2}  # the skipped frame of the second car is bridged
    # each row carries the 2D box of its last matched detection and keeps its camera box close to it
    left = tracks.track_ids == tracks.track_ids[np.argmin(tracks.camera_boxes[:, 3])]
    np.testing.assert_allclose(tracks.bbox2d[left], [[100, 150, 200, 220]] * left.sum())
    last = left & (tracks.frames == 11)
    assert tracks.camera_boxes[last][0, 5] == pytest.approx(10.0 + 0.8 * 11, abs=0.15)
    assert (tracks.frames[1:] >= tracks.frames[:-1]).all()
    # the coasted frame of the second car is reported with its predicted box
    right = ~left
    assert 6 in set(tracks.frames[right])


# three lines of a published detection file (PointRCNN on KITTI tracking val sequence 0008, as released
# with AB3DMOT in data/KITTI/detection/pointrcnn_Car_val/0008.txt): scores are logits and may be negative
PUBLISHED = """0,2,147.5421,196.9926,314.0278,281.5120,12.3170,1.5005,1.6285,4.1865,-8.2863,2.1115,16.1333,1.5404,2.0149
0,2,459.7765,186.1911,492.2947,210.3765,-0.1130,1.4980,1.6085,3.8258,-9.0407,2.4356,48.7642,1.5375,1.7208
1,2,15.5503,199.2349,254.1231,307.3462,12.7714,1.4774,1.6329,4.2138,-8.2809,2.0321,13.0280,1.5406,2.1068
"""


def test_published_detection_lines_parse(tmp_path):
    path = tmp_path / "0008.txt"
    path.write_text(PUBLISHED)
    det = kitti.read_detections(path)
    assert list(det.types) == ["Car"] * 3
    np.testing.assert_array_equal(det.frames, [0, 0, 1])
    np.testing.assert_allclose(det.scores, [12.3170, -0.1130, 12.7714])
    np.testing.assert_allclose(
        det.camera_boxes[0], [1.5005, 1.6285, 4.1865, -8.2863, 2.1115, 16.1333, 1.5404]
    )
    np.testing.assert_allclose(det.bbox2d[2], [15.5503, 199.2349, 254.1231, 307.3462])


def test_empty_detection_file_gives_empty_results(tmp_path):
    (tmp_path / "0000.txt").write_text("")
    det = kitti.read_detections(tmp_path / "0000.txt")
    calib = kitti.read_calib(write_calib(tmp_path / "calib.txt"))
    assert det.frames.size == 0
    assert track_kitti_sequence(det, calib, TrackerConfig()) == []
