"""Text and binary encodings of the KITTI raw layout: scans, timestamps, oxts packets, calibration, tracklets.

Pure functions from arrays to bytes/strings; `writer.py` puts them on disk. The calibration is the one of
KITTI's 2011_09_26 recordings (IMU 0.8 m below and 0.81 m behind the Velodyne), so simulated drives have the
same sensor rig geometry as real ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np

IMU_TO_VELO_R = np.array([[9.999976e-01, 7.553071e-04, -2.035826e-03],
                          [-7.854027e-04, 9.998898e-01, -1.482298e-02],
                          [2.024406e-03, 1.482454e-02, 9.998881e-01]])
IMU_TO_VELO_T = np.array([-8.086759e-01, 3.195559e-01, -7.997231e-01])
"""p_velo = R p_imu + T (KITTI `calib_imu_to_velo.txt` of 2011_09_26)."""
VELO_TO_CAM_R = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04],
                          [1.480249e-02, 7.280733e-04, -9.998902e-01],
                          [9.998621e-01, 7.523790e-03, 1.480755e-02]])
VELO_TO_CAM_T = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])
"""p_cam0 = R p_velo + T (KITTI `calib_velo_to_cam.txt` of 2011_09_26)."""
VELO_HEIGHT = 1.73
"""Height of the Velodyne above the road (metres), as on KITTI's car."""

OXTS_DATAFORMAT = """lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
ay:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""
"""`oxts/dataformat.txt` exactly as KITTI ships it (typo `ay` for az included)."""

CALIB_TIME = "calib_time: 01-Jan-2030 12:00:00"


def t_velo_imu() -> np.ndarray:
    """(4,4) transform mapping IMU coordinates to Velodyne coordinates."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = IMU_TO_VELO_R, IMU_TO_VELO_T
    return t


def _row(values: np.ndarray) -> str:
    return " ".join(f"{v:.6e}" for v in np.ravel(values))


def calib_imu_to_velo() -> str:
    """Text of `calib_imu_to_velo.txt`."""
    return f"{CALIB_TIME}\nR: {_row(IMU_TO_VELO_R)}\nT: {_row(IMU_TO_VELO_T)}\n"


def calib_velo_to_cam() -> str:
    """Text of `calib_velo_to_cam.txt`."""
    return (f"{CALIB_TIME}\nR: {_row(VELO_TO_CAM_R)}\nT: {_row(VELO_TO_CAM_T)}\n"
            "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")


def calib_cam_to_cam() -> str:
    """Text of `calib_cam_to_cam.txt`: four ideal pinhole cameras of a KITTI-like stereo rig (no distortion)."""
    focal, cx, cy = 721.5377, 609.5593, 172.854
    baselines = {0: 0.0, 1: -0.537, 2: 0.06, 3: -0.473}
    lines = [CALIB_TIME, "corner_dist: 9.950000e-02"]
    for cam, base in baselines.items():
        k = np.array([[focal, 0, cx], [0, focal, cy], [0, 0, 1]])
        p = np.hstack([k, np.array([[focal * base], [0.0], [0.0]])])
        lines += [f"S_{cam:02d}: {_row([1.392e3, 5.12e2])}", f"K_{cam:02d}: {_row(k)}", f"D_{cam:02d}: {_row(np.zeros(5))}",
                  f"R_{cam:02d}: {_row(np.eye(3))}", f"T_{cam:02d}: {_row([base, 0.0, 0.0])}",
                  f"S_rect_{cam:02d}: {_row([1.242e3, 3.75e2])}", f"R_rect_{cam:02d}: {_row(np.eye(3))}",
                  f"P_rect_{cam:02d}: {_row(p)}"]
    return "\n".join(lines) + "\n"


def format_timestamps(start: datetime, seconds: np.ndarray) -> str:
    """KITTI timestamps file text: one `YYYY-MM-DD HH:MM:SS.nnnnnnnnn` line per time (seconds after `start`)."""
    lines = []
    for t in seconds:
        ns = round(float(t) * 1e9)
        stamp = start + timedelta(microseconds=ns // 1000)
        lines.append(stamp.strftime("%Y-%m-%d %H:%M:%S.") + f"{stamp.microsecond:06d}{ns % 1000:03d}")
    return "\n".join(lines) + "\n"


def format_oxts(fields: np.ndarray) -> str:
    """One oxts packet line from 30 values; the last five (status and modes) are written as integers."""
    floats = " ".join(f"{v:.15g}" for v in fields[:25])
    ints = " ".join(str(int(v)) for v in fields[25:])
    return f"{floats} {ints}\n"


def encode_scan(points: np.ndarray) -> bytes:
    """(N,4) x y z intensity -> the little-endian float32 bytes of a KITTI `.bin` scan."""
    return np.ascontiguousarray(points, dtype="<f4").tobytes()


@dataclass(frozen=True)
class Tracklet:
    """One labelled object over consecutive frames, in the Velodyne frame of each frame (KITTI convention).

    category: KITTI objectType; size (l, w, h) metres; first_frame; translation (n,3): box BOTTOM centre;
    rotation (n,3): rx ry rz (rz = yaw); state (n,) 1 interpolated / 2 labelled keyframe; occlusion (n,)
    0 visible, 1 partly, 2 largely occluded, 3 unknown; occlusion_fraction (n,); truncation (n,) with
    respect to camera 0: 0 in image, 2 out of image, 99 behind it.
    """

    category: str
    size: np.ndarray
    first_frame: int
    translation: np.ndarray
    rotation: np.ndarray
    state: np.ndarray
    occlusion: np.ndarray
    occlusion_fraction: np.ndarray
    truncation: np.ndarray


def format_tracklets(tracklets: list[Tracklet]) -> str:
    """`tracklet_labels.xml` in KITTI's boost-serialization layout (class ids on first occurrences only)."""
    out = ['<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>', "<!DOCTYPE boost_serialization>",
           '<boost_serialization signature="serialization::archive" version="9">',
           '<tracklets class_id="0" tracking_level="0" version="0">',
           f"\t<count>{len(tracklets)}</count>", "\t<item_version>1</item_version>"]
    first_pose = True
    for index, tr in enumerate(tracklets):
        out.append('\t<item class_id="1" tracking_level="0" version="1">' if index == 0 else "\t<item>")
        out += [f"\t\t<objectType>{tr.category}</objectType>", f"\t\t<h>{tr.size[2]:.6f}</h>",
                f"\t\t<w>{tr.size[1]:.6f}</w>", f"\t\t<l>{tr.size[0]:.6f}</l>",
                f"\t\t<first_frame>{tr.first_frame}</first_frame>"]
        out.append('\t\t<poses class_id="2" tracking_level="0" version="0">' if index == 0 else "\t\t<poses>")
        out += [f"\t\t\t<count>{len(tr.translation)}</count>", "\t\t\t<item_version>2</item_version>"]
        for k in range(len(tr.translation)):
            out.append('\t\t\t<item class_id="3" tracking_level="0" version="2">' if first_pose else "\t\t\t<item>")
            first_pose = False
            tx, ty, tz = tr.translation[k]
            rx, ry, rz = tr.rotation[k]
            out += [f"\t\t\t\t<tx>{tx:.6f}</tx>", f"\t\t\t\t<ty>{ty:.6f}</ty>", f"\t\t\t\t<tz>{tz:.6f}</tz>",
                    f"\t\t\t\t<rx>{rx:.6f}</rx>", f"\t\t\t\t<ry>{ry:.6f}</ry>", f"\t\t\t\t<rz>{rz:.6f}</rz>",
                    f"\t\t\t\t<state>{int(tr.state[k])}</state>",
                    f"\t\t\t\t<occlusion>{int(tr.occlusion[k])}</occlusion>",
                    "\t\t\t\t<occlusion_kf>-1</occlusion_kf>",
                    f"\t\t\t\t<truncation>{int(tr.truncation[k])}</truncation>",
                    f"\t\t\t\t<amt_occlusion>{tr.occlusion_fraction[k]:.4f}</amt_occlusion>",
                    "\t\t\t\t<amt_occlusion_kf>-1</amt_occlusion_kf>",
                    "\t\t\t\t<amt_border_l>0.0</amt_border_l>", "\t\t\t\t<amt_border_r>0.0</amt_border_r>",
                    "\t\t\t\t<amt_border_kf>-1</amt_border_kf>", "\t\t\t</item>"]
        out += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    out += ["</tracklets>", "</boost_serialization>"]
    return "\n".join(out) + "\n"
