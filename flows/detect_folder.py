"""Run a detector on a folder of scan files and write KITTI object labels or a detections table.

The glue of `spf2 detect` (flows layer: it joins the folder reader of the ingest stage, the
detectors of the detect stage and the KITTI camera conversion of the track stage):

    DIR/*.bin|*.pcd|*.ply --read--> Detector (learned model artifact, or `clustering`)
        --> with a calib: OUT/<scan name>.txt, one KITTI object label line per box (16 columns,
            score last, camera frame through the calib; 2D box from P2 when the calib has it)
        --> with --plot:  OUT/<scan name>.png, a bird's-eye view of the scan and its boxes
        --> without:      OUT/detections.parquet (Velodyne frame; frame i = i-th scan in natural
            name order, sequence = DIR's name) and OUT/scans.json (frame -> file name)

Every file is checked before anything is written, so bad input leaves OUT untouched: OUT must be a
folder (or creatable as one) outside the artifact store, and every scan must be finite points within
``max_range_m`` of the sensor (default 1000 m, as `spf2 ingest --max-range`). Each file is written
to a temporary sibling of its own (unique name) and renamed into place, so two runs at once never
leave a torn file.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from schemas.detections import DETECTIONS_FILE, detections_table
from stages.core.config import DEFAULT_MAX_RANGE_M
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.detect.base import ScanDetections
from stages.detect.stage import build_detector, detect_scans, resolve_detector
from stages.evaluate.detection_plots import detections_bev_png
from stages.geometry.boxes import box_corners, wrap_angle
from stages.ingest.folder import SCAN_SUFFIXES, read_scan_file, scan_files_in
from stages.ingest.records import check_range
from stages.track.kitti import KittiCalib, read_calib, velo_to_camera

SCANS_INDEX = "scans.json"


def read_scan_folder(folder: Path, max_range_m: float = DEFAULT_MAX_RANGE_M) -> tuple[list[Path], list[np.ndarray]]:
    """The scan files of `folder` (natural order) and their points (K, 4); InputError naming the folder
    when it holds none, or the file that cannot be read or has a point beyond `max_range_m` metres."""
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of scans")
    files = scan_files_in(folder)
    if not files:
        raise InputError(f"{folder}: no scan files ({', '.join(SCAN_SUFFIXES)})")
    return files, [check_range(read_scan_file(path), max_range_m, str(path)) for path in files]


def check_out_folder(out: Path, store: ArtifactStore) -> None:
    """InputError naming `out` unless it is (or can be created as) a folder outside the store root:
    published artifacts are write-once, and a file in the way would fail only after all the work."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: --out is an existing file, not a folder")
    existing = next(p for p in out.absolute().parents if p.exists())
    if not existing.is_dir():
        raise InputError(f"{out}: --out cannot be created: {existing} is a file")
    if not os.access(existing, os.W_OK):
        raise InputError(f"{out}: --out cannot be written: {existing} is not writable")
    if store.is_local:
        root, target = Path(store.root).resolve(), out.resolve()
        if target == root or root in target.parents:
            raise InputError(f"{out}: --out is inside the artifact store {root}; write the results elsewhere")


def image_box(boxes: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """(N, 4) x1 y1 x2 y2 pixels of the projected 3D box corners through P2; -1 when the calib has
    no P2 or the box is not wholly in front of the camera."""
    out = np.full((len(boxes), 4), -1.0)
    if calib.p2 is None or len(boxes) == 0:
        return out
    corners = box_corners(boxes).reshape(-1, 3)
    cam = (np.c_[corners, np.ones(len(corners))] @ calib.velo_to_cam.T)[:, :3]
    pix = cam @ calib.p2[:, :3].T + calib.p2[:, 3]
    depth = pix[:, 2].reshape(-1, 8)
    uv = (pix[:, :2] / np.where(np.abs(pix[:, 2:3]) > 1e-6, pix[:, 2:3], 1e-6)).reshape(-1, 8, 2)
    front = (depth > 0.1).all(axis=1)
    out[front] = np.c_[uv[front].min(axis=1), uv[front].max(axis=1)]
    return out


def kitti_object_lines(found: ScanDetections, calib: KittiCalib) -> list[str]:
    """KITTI object label lines: type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry score."""
    boxes = np.asarray(found.boxes, np.float64).reshape(-1, 7)
    camera = velo_to_camera(boxes, calib)  # h w l x y z ry (bottom centre, rectified camera)
    alpha = wrap_angle(camera[:, 6] + np.arctan2(boxes[:, 1], boxes[:, 0]))  # ry minus the viewing angle
    rect = image_box(boxes, calib)
    lines = []
    for i, category in enumerate(found.categories):
        numbers = " ".join(f"{v:.2f}" for v in (*rect[i], *camera[i]))
        lines.append(f"{category} -1 -1 {alpha[i]:.2f} {numbers} {float(found.scores[i]):.4f}")
    return lines


def scan_name(path: Path) -> str:
    """The name of a scan file without its suffixes (`000000.bin` -> `000000`, `x.pcd.bin` -> `x`)."""
    return path.stem.removesuffix(".pcd")


def detect_folder(store: ArtifactStore, model: str, scans: Path, out: Path, calib_path: Path | None = None,
                  batch_size: int = 4, plot: bool = False, max_range_m: float = DEFAULT_MAX_RANGE_M) -> list[Path]:
    """Detect objects in every scan of `scans` and write the results to `out` (and a bird's-eye-view
    PNG per scan with `plot`); returns the files written. Every input is checked before the detector runs."""
    out = Path(out)
    check_out_folder(out, store)
    ref = resolve_detector(store, model)
    calib = read_calib(calib_path) if calib_path is not None else None
    files, clouds = read_scan_folder(Path(scans), max_range_m)
    found = detect_scans(build_detector(store, ref), clouds, batch_size)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if plot:
        for path, cloud, result in zip(files, clouds, found, strict=True):
            target = out / f"{scan_name(path)}.png"
            title = f"{path.name}: {len(result.scores)} boxes by {model}"
            png = detections_bev_png(cloud, result.boxes, result.categories, result.scores, title)
            _write_bytes(target, png)
            written.append(target)
    if calib is not None:
        for path, result in zip(files, found, strict=True):
            target = out / f"{scan_name(path)}.txt"
            _write_bytes(target, "".join(f"{line}\n" for line in kitti_object_lines(result, calib)).encode())
            written.append(target)
        return written
    counts = [len(r.scores) for r in found]
    table = detections_table(
        Path(scans).resolve().name, np.repeat(np.arange(len(files)), counts),
        [c for r in found for c in r.categories],
        np.concatenate([r.boxes for r in found]), np.concatenate([r.scores for r in found]),
    )
    _write_atomically(out / DETECTIONS_FILE, lambda tmp: pq.write_table(table, tmp))
    _write_bytes(out / SCANS_INDEX, json.dumps({str(i): p.name for i, p in enumerate(files)}, indent=1).encode())
    return [*written, out / DETECTIONS_FILE, out / SCANS_INDEX]


def _write_atomically(path: Path, write: Callable[[Path], object]) -> None:
    """Let `write` fill a temporary sibling of `path` with a name of its own (a concurrent run never
    shares it), then rename it onto `path` in one step; the temporary file is removed on failure."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically (see _write_atomically)."""
    _write_atomically(path, lambda tmp: tmp.write_bytes(data))
