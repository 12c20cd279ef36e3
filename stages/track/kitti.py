"""KITTI tracking files: calibration, detections (15 comma-separated columns), tracking results/labels.

Camera boxes are KITTI's (h, w, l, x, y, z, ry): size, BOTTOM centre in the rectified camera frame
(x right, y down, z forward), rotation about camera y. Our boxes are (x, y, z, l, w, h, yaw) in the
Velodyne frame with z the box centre and yaw about +z. The conversion uses the sequence's calib:
velo -> rectified camera = R_rect @ Tr_velo_cam.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core.config import DEFAULT_MAX_RANGE_M
from stages.core.errors import InputError
from stages.core.kitti_calib import parse_calib_file
from stages.core.textfile import read_text
from stages.geometry.boxes import wrap_angle

DETECTION_COLUMNS = 15
# numeric type codes used by published detection files (AB3DMOT's convention)
TYPE_CODES = {1: "Pedestrian", 2: "Car", 3: "Cyclist"}


@dataclass(frozen=True)
class KittiCalib:
    """velo_to_cam (4, 4): Velodyne -> rectified camera coordinates (metres); p2 (3, 4): projection of
    rectified camera coordinates into the left colour image (pixels), when the calib gives it."""

    velo_to_cam: np.ndarray
    p2: np.ndarray | None = None

    @property
    def cam_to_velo(self) -> np.ndarray:
        """(4, 4) rectified camera -> Velodyne."""
        return np.linalg.inv(self.velo_to_cam)


@dataclass(frozen=True)
class KittiDetections:
    """Detections of one sequence (N rows).

    frames (N,) int64; types (N,) str; bbox2d (N, 4) x1 y1 x2 y2 pixels; scores (N,); camera_boxes
    (N, 7) h w l x y z ry (camera frame); alpha (N,) observation angle.
    """

    frames: np.ndarray
    types: np.ndarray
    bbox2d: np.ndarray
    scores: np.ndarray
    camera_boxes: np.ndarray
    alpha: np.ndarray


def parse_floats(values: list[str], path: Path, line: int, what: str) -> np.ndarray:
    """Parse strings as floats; InputError naming file and line otherwise."""
    try:
        out = np.array([float(v) for v in values])
    except ValueError as err:
        raise InputError(f"{path}:{line}: {what}: not a number ({err})") from None
    if not np.isfinite(out).all():
        raise InputError(f"{path}:{line}: {what}: NaN or infinite value")
    return out


def _check_integer(value: float, what: str, token: str, path: Path, line: int, minimum: int) -> None:
    """InputError naming file and line unless `value` (parsed from `token`) is a whole number >= minimum."""
    if value < minimum or value != int(value):
        kind = "non-negative integer" if minimum == 0 else f"integer >= {minimum}"
        raise InputError(f"{path}:{line}: {what} must be a {kind}, got {token}")


def _check_box(size: np.ndarray, centre: np.ndarray, path: Path, line: int, max_range_m: float) -> None:
    """InputError naming file and line unless the camera box size (h, w, l) is positive and both the
    size and the centre (x, y, z) lie within `max_range_m` metres."""
    if (size <= 0).any():
        raise InputError(f"{path}:{line}: box size h, w, l must be positive, got {size.tolist()}")
    if np.linalg.norm(centre) > max_range_m or (size > max_range_m).any():
        raise InputError(
            f"{path}:{line}: box centre {centre.tolist()} or size {size.tolist()} beyond the plausible "
            f"range of {max_range_m:g} m"
        )


RAW_VELO_TO_CAM = "calib_velo_to_cam.txt"
RAW_CAM_TO_CAM = "calib_cam_to_cam.txt"


def _matrix(entries: dict[str, np.ndarray], keys: tuple[str, ...], size: int, path: Path) -> np.ndarray:
    """The values of the first of `keys` in parsed calib `entries` (InputError naming the file unless
    `size` finite numbers)."""
    found = next((k for k in keys if k in entries), None)
    if found is None:
        raise InputError(f"{path}: needs a {' or '.join(keys)} entry")
    out = entries[found]
    if out.size != size:
        raise InputError(f"{path}: {found} needs {size} values, got {out.size}")
    if not np.isfinite(out).all():
        raise InputError(f"{path}: {found}: NaN or infinite value")
    return out


def read_calib(path: str | Path) -> KittiCalib:
    """Read a KITTI calib file: tracking (`R_rect`, `Tr_velo_cam`, `P2`), object (`R0_rect:`,
    `Tr_velo_to_cam:`, `P2:`), or KITTI raw `calib_velo_to_cam.txt` (`R`, `T`) with its sibling
    `calib_cam_to_cam.txt` (`R_rect_00`, `P_rect_02`). Parsing is the shared stages.core.kitti_calib."""
    path = Path(path)
    entries = parse_calib_file(path)
    rect4, velo4 = np.eye(4), np.eye(4)
    if "R" in entries and "T" in entries and not {"Tr_velo_cam", "Tr_velo_to_cam"} & set(entries):
        cam_path = path.with_name(RAW_CAM_TO_CAM)
        cam = parse_calib_file(cam_path)
        velo4[:3, :3] = _matrix(entries, ("R",), 9, path).reshape(3, 3)
        velo4[:3, 3] = _matrix(entries, ("T",), 3, path)
        rect4[:3, :3] = _matrix(cam, ("R_rect_00",), 9, cam_path).reshape(3, 3)
        p2 = _matrix(cam, ("P_rect_02",), 12, cam_path).reshape(3, 4)
        return KittiCalib(velo_to_cam=rect4 @ velo4, p2=p2)
    rect4[:3, :3] = _matrix(entries, ("R_rect", "R0_rect"), 9, path).reshape(3, 3)
    velo4[:3, :] = _matrix(entries, ("Tr_velo_cam", "Tr_velo_to_cam"), 12, path).reshape(3, 4)
    p2 = _matrix(entries, ("P2",), 12, path).reshape(3, 4) if "P2" in entries else None
    return KittiCalib(velo_to_cam=rect4 @ velo4, p2=p2)


def _type_name(token: str, path: Path, line: int) -> str:
    """A detection's type column: a numeric code (1, 2, 3) or a KITTI class name; an unknown code is refused."""
    try:
        code = float(token)
    except ValueError:
        return token
    if code not in TYPE_CODES:
        known = ", ".join(f"{k} {v}" for k, v in TYPE_CODES.items())
        raise InputError(f"{path}:{line}: unknown type code {token} (known: {known}, or a class name)")
    return TYPE_CODES[int(code)]


def read_detections(path: str | Path, max_range_m: float = DEFAULT_MAX_RANGE_M) -> KittiDetections:
    """Read one sequence's detections: `frame, type, x1, y1, x2, y2, score, h, w, l, x, y, z, ry, alpha`.

    Refused (InputError naming file and line): a wrong column count, a non-number, a negative or
    fractional frame, a non-positive size, an unknown type code, a box centre or size beyond
    ``max_range_m`` metres.
    """
    path = Path(path)
    rows, types = [], []
    for num, raw in enumerate(read_text(path).splitlines(), start=1):
        if not raw.strip():
            continue
        parts = [p.strip() for p in raw.split(",")]
        if len(parts) != DETECTION_COLUMNS:
            raise InputError(
                f"{path}:{num}: expected {DETECTION_COLUMNS} comma-separated values "
                f"(frame, type, x1, y1, x2, y2, score, h, w, l, x, y, z, ry, alpha), got {len(parts)}"
            )
        vals = parse_floats([parts[0]] + parts[2:], path, num, "detection")
        _check_integer(vals[0], "frame", parts[0], path, num, minimum=0)
        _check_box(vals[6:9], vals[9:12], path, num, max_range_m)
        rows.append(vals)
        types.append(_type_name(parts[1], path, num))
    arr = np.array(rows).reshape(-1, DETECTION_COLUMNS - 1)
    return KittiDetections(
        frames=arr[:, 0].astype(np.int64),
        types=np.array(types, dtype=object),
        bbox2d=arr[:, 1:5],
        scores=arr[:, 5],
        camera_boxes=arr[:, 6:13],
        alpha=arr[:, 13],
    )


def camera_to_velo(camera_boxes: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """KITTI camera boxes (N, 7) h w l x y z ry -> our boxes (N, 7) x y z l w h yaw in the Velodyne frame."""
    h, w, l = camera_boxes[:, 0], camera_boxes[:, 1], camera_boxes[:, 2]
    bottom = np.c_[camera_boxes[:, 3:6], np.ones(len(camera_boxes))] @ calib.cam_to_velo.T
    centre = bottom[:, :3].copy()
    centre[:, 2] += h / 2.0
    yaw = wrap_angle(-camera_boxes[:, 6] - np.pi / 2.0)
    return np.c_[centre, l, w, h, yaw]


def velo_to_camera(boxes: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """Our Velodyne boxes (N, 7) x y z l w h yaw -> KITTI camera boxes (N, 7) h w l x y z ry."""
    bottom = boxes[:, :3].copy()
    bottom[:, 2] -= boxes[:, 5] / 2.0
    cam = np.c_[bottom, np.ones(len(boxes))] @ calib.velo_to_cam.T
    ry = wrap_angle(-boxes[:, 6] - np.pi / 2.0)
    return np.c_[boxes[:, 5], boxes[:, 4], boxes[:, 3], cam[:, :3], ry]


def format_result_line(
    frame: int,
    track_id: int,
    type_name: str,
    alpha: float,
    bbox2d: np.ndarray,
    camera_box: np.ndarray,
    score: float,
) -> str:
    """One KITTI tracking result line: frame id type 0 0 alpha x1 y1 x2 y2 h w l x y z ry score."""
    nums = " ".join(f"{v:.4f}" for v in (*bbox2d, *camera_box))
    return f"{frame} {track_id} {type_name} 0 0 {alpha:.4f} {nums} {score:.4f}"


@dataclass(frozen=True)
class KittiTracks:
    """Tracking labels or results of one sequence (N rows): frames, track_ids (N,) int64, types (N,) str,
    bbox2d (N, 4), camera_boxes (N, 7) h w l x y z ry, scores (N,) (1.0 for labels)."""

    frames: np.ndarray
    track_ids: np.ndarray
    types: np.ndarray
    bbox2d: np.ndarray
    camera_boxes: np.ndarray
    scores: np.ndarray


def read_tracks(path: str | Path, max_range_m: float = DEFAULT_MAX_RANGE_M) -> KittiTracks:
    """Read KITTI tracking labels (17 space-separated columns) or results (18, with score).

    Columns: frame id type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry [score]. `DontCare`
    rows (id -1) are skipped. Refused (InputError naming file and line): a wrong or changing column
    count (labels and results mixed), a non-number, a negative or fractional frame, a fractional
    track id, a second row of the same (frame, track id), a non-positive box size, a box centre or
    size beyond ``max_range_m`` metres.
    """
    path = Path(path)
    rows, types = [], []
    first_line: dict[tuple[int, int], int] = {}  # (frame, track id) -> line it was first seen on
    columns = None
    for num, raw in enumerate(read_text(path).splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) not in (17, 18):
            raise InputError(f"{path}:{num}: expected 17 or 18 space-separated values, got {len(parts)}")
        columns = columns or len(parts)
        if len(parts) != columns:
            raise InputError(f"{path}:{num}: {len(parts)} values but earlier lines have {columns} "
                             "(labels have 17, results 18 with the score)")
        vals = parse_floats([parts[0], parts[1]] + parts[3:], path, num, "track")
        if parts[2] == "DontCare" or vals[1] < 0:
            continue
        # vals: frame id truncated occluded alpha x1 y1 x2 y2 h w l x y z ry [score]
        _check_integer(vals[0], "frame", parts[0], path, num, minimum=0)
        _check_integer(vals[1], "track id", parts[1], path, num, minimum=0)
        _check_box(vals[9:12], vals[12:15], path, num, max_range_m)
        key = (int(vals[0]), int(vals[1]))
        if key in first_line:
            raise InputError(f"{path}:{num}: frame {key[0]} has track id {key[1]} twice "
                             f"(also on line {first_line[key]})")
        first_line[key] = num
        score = vals[16] if vals.size == 17 else 1.0
        rows.append(np.r_[vals[:2], vals[5:9], vals[9:16], score])
        types.append(parts[2])
    arr = np.array(rows).reshape(-1, 14)
    return KittiTracks(
        frames=arr[:, 0].astype(np.int64),
        track_ids=arr[:, 1].astype(np.int64),
        types=np.array(types, dtype=object),
        bbox2d=arr[:, 2:6],
        camera_boxes=arr[:, 6:13],
        scores=arr[:, 13],
    )
