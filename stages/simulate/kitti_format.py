"""Text and binary encodings of the KITTI raw layout: scans, timestamps, oxts packets, calibration (the
tracklets' are in stages.core.kitti_tracklets, with their reader).

Pure functions from arrays to bytes/strings; `writer.py` puts them on disk. The calibration is the one of
KITTI's 2011_09_26 recordings (IMU 0.8 m below and 0.81 m behind the Velodyne), so simulated drives have the
same sensor rig geometry as real ones.
"""

from __future__ import annotations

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
