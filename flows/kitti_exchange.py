"""KITTI files in and out of the store: `spf2 export forecasts|detections|tracks --format kitti` and
`spf2 import detections --format kitti-object` (flows layer: it joins the scan export of the exchange
stage with the KITTI camera conversion of the track stage and the label writer of `spf2 detect`).

    forecasts / dataset artifact --> OUT/velodyne/NNNNNN.bin, OUT/manifest.json, OUT/calib.txt
    an external detector on OUT/velodyne (e.g. `spf2 detect --scans OUT/velodyne --calib OUT/calib.txt`)
        --> LABELS/NNNNNN.txt: KITTI object labels with a score, camera frame of OUT/calib.txt
    LABELS + OUT --import--> detections artifact (lineage: the forecasts / dataset artifact)
    detections artifact --> OUT/label_2/NNNNNN.txt (the names of its scans' export), manifest, calib
    track artifact      --> OUT/<sequence>.txt KITTI tracking results, OUT/calib/<sequence>.txt

The camera frame: the calib given with ``--calib`` (a KITTI object, tracking or raw calib file), or
without one the nominal KITTI axes (R0_rect = I, Tr_velo_to_cam = x forward -> z forward, no P2: a
forecast scan has no image, so 2D boxes are written as -1). An export folder is built beside OUT and
renamed into place, so it is either whole or absent; OUT must not exist yet or be empty.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pyarrow as pa

from flows.commands.evaluate_detections import read_object_labels
from flows.commands.evaluate_tracking import CAMERA_AXES
from schemas.meta import DetectionsMeta
from stages.core.config import DEFAULT_MAX_RANGE_M
from stages.core.detections import read_detections
from stages.core.errors import InputError
from stages.core.sequences import BOX_COLUMNS
from stages.core.store import Artifact, ArtifactStore
from stages.core.textfile import read_text
from stages.core.tracks import sequence_tracks
from stages.detect.base import ScanDetections
from stages.exchange.imported import ImportDetectionsParams, imported_table, run_import_detections
from stages.exchange.scans import (
    CALIB_FILE,
    LABELS_DIR,
    MANIFEST_FILE,
    ScanManifest,
    read_manifest,
    scan_source,
    write_manifest,
    write_scans,
)
from stages.geometry.boxes import wrap_angle
from stages.track.kitti import KittiCalib, camera_to_velo, format_result_line, read_calib, velo_to_camera

T = TypeVar("T")
ScanBoxes = tuple[list[str], np.ndarray, np.ndarray]
"""The boxes of one scan: categories (B,), boxes (B, 7) x y z l w h yaw in its Velodyne frame, scores (B,)."""
NOMINAL_CALIB = "R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: " + " ".join(
    f"{v:g}" for v in CAMERA_AXES.velo_to_cam[:3].ravel()) + "\n"
"""KITTI's axes without a camera (`spf2 evaluate`'s): Velodyne x forward, y left, z up -> camera x right,
y down, z forward, as a KITTI object calib file."""


def publish_folder(out: Path, store: ArtifactStore, fill: Callable[[Path], T]) -> T:
    """Let ``fill`` write a fresh temporary sibling of ``out``, then rename it to ``out`` in one step.

    InputError before any work when ``out`` is a file, a folder with files in it, or inside the store.
    """
    from flows.detect_folder import check_out_folder  # imported on use: it loads the detectors (torch)

    check_out_folder(out, store)
    if out.is_dir() and any(out.iterdir()):
        raise InputError(f"{out}: --out is a folder with files in it; give a new or empty folder")
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    tmp = out.absolute().with_name(f".{out.name}.{uuid.uuid4().hex}.tmp")
    tmp.mkdir()
    try:
        result = fill(tmp)
        if out.is_dir():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def calib_text(calib_path: Path | None) -> tuple[str, KittiCalib]:
    """The calib file's text and its parsed calib: ``calib_path`` (checked by the track stage's reader) or
    the nominal axes."""
    if calib_path is None:
        return NOMINAL_CALIB, CAMERA_AXES
    calib = read_calib(calib_path)
    return read_text(calib_path), calib


def export_scans(store: ArtifactStore, ref: str, out: Path, calib_path: Path | None = None) -> ScanManifest:
    """`spf2 export forecasts`: every scan of a forecasts (or dataset) artifact as KITTI velodyne files."""
    source = scan_source(store, ref)
    text, _ = calib_text(calib_path)

    def fill(folder: Path) -> ScanManifest:
        write_scans(store, source, folder)
        (folder / CALIB_FILE).write_text(text)
        return source.manifest()

    return publish_folder(out, store, fill)


def export_detections(store: ArtifactStore, ref: str, out: Path, calib_path: Path | None = None) -> ScanManifest:
    """`spf2 export detections --format kitti`: one KITTI object label file per scan the detections were
    found in (empty when none), named as `export_scans` names those scans."""
    art = store.get(ref)
    meta = art.read_meta(DetectionsMeta)
    source = scan_source(store, meta.forecasts if meta.scans == "forecast" else meta.dataset)
    groups = _by_scan(read_detections(art))
    text, calib = calib_text(calib_path)
    manifest = source.manifest().model_copy(update={"detections": art.version})
    from flows.detect_folder import kitti_object_lines  # imported on use: it loads the detectors (torch)

    def fill(folder: Path) -> ScanManifest:
        labels = folder / LABELS_DIR
        labels.mkdir()
        for scan in manifest.scans:
            found = groups.get((scan.sequence, scan.origin_frame, scan.step), ScanDetections(np.zeros((0, 7)), [], np.zeros(0)))
            lines = kitti_object_lines(found, calib)
            (labels / f"{scan.name}.txt").write_text("".join(f"{line}\n" for line in lines))
        (folder / CALIB_FILE).write_text(text)
        write_manifest(manifest, folder / MANIFEST_FILE)
        return manifest

    return publish_folder(out, store, fill)


def _columns(table: pa.Table) -> dict[str, np.ndarray]:
    """Every column of a detections or boxes table as a numpy array."""
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _by_scan(table: pa.Table) -> dict[tuple[str, int, int], ScanDetections]:
    """A detections table -> {(sequence, origin frame, step): its boxes (Velodyne frame of that scan)}."""
    cols = _columns(table)
    keys = list(zip(cols["sequence"].astype(str), cols["origin_frame"].tolist(), cols["step"].tolist(), strict=True))
    boxes = np.stack([cols[c] for c in BOX_COLUMNS], 1) if table.num_rows else np.zeros((0, 7))
    rows: dict[tuple[str, int, int], list[int]] = {}
    for row, key in enumerate(keys):
        rows.setdefault(key, []).append(row)
    return {key: ScanDetections(boxes[idx], [str(c) for c in cols["category"][idx]], cols["score"][idx])
            for key, idx in rows.items()}


def export_tracks(store: ArtifactStore, ref: str, out: Path, calib_path: Path | None = None) -> list[str]:
    """`spf2 export tracks --format kitti`: the track artifact's whole-sequence tracks as one KITTI tracking
    result file per sequence (frame id type 0 0 alpha x1 y1 x2 y2 h w l x y z ry score) and its calib."""
    cols = _columns(sequence_tracks(store.get(ref)))
    text, calib = calib_text(calib_path)
    from flows.detect_folder import image_box  # imported on use: it loads the detectors (torch)
    sequences = sorted(set(cols["sequence"].astype(str)))
    bad = [name for name in sequences if not name or "/" in name or name.startswith(".")]
    if bad:
        raise InputError(f"sequence name {bad[0]!r} cannot be a file name")

    def fill(folder: Path) -> list[str]:
        (folder / "calib").mkdir()
        for name in sequences:
            sel = np.flatnonzero(cols["sequence"].astype(str) == name)
            sel = sel[np.lexsort((cols["track_id"][sel], cols["frame"][sel]))]
            boxes = np.stack([cols[c][sel] for c in BOX_COLUMNS], 1).astype(np.float64)
            camera, rect = velo_to_camera(boxes, calib), image_box(boxes, calib)
            alpha = wrap_angle(camera[:, 6] + np.arctan2(boxes[:, 1], boxes[:, 0]))
            lines = [format_result_line(int(cols["frame"][r]), int(cols["track_id"][r]), str(cols["category"][r]),
                                        float(alpha[i]), rect[i], camera[i], float(cols["score"][r]))
                     for i, r in enumerate(sel)]
            (folder / f"{name}.txt").write_text("".join(f"{line}\n" for line in lines))
            (folder / "calib" / f"{name}.txt").write_text(text)
        return sequences

    return publish_folder(out, store, fill)


def read_detections_file(path: Path, calib: KittiCalib, max_range_m: float = DEFAULT_MAX_RANGE_M) -> ScanBoxes:
    """One KITTI object label file with scores (`spf2 evaluate detections`' reader) -> its boxes in the
    Velodyne frame of ``calib``. ``DontCare`` lines are skipped; InputError naming file and line also for a
    non-positive size or a box beyond ``max_range_m`` metres."""
    found = read_object_labels(path, results=True)
    camera = velo_to_camera(found.boxes, CAMERA_AXES)  # the reader's axes back to the camera frame of the file
    keep = found.names != "DontCare"
    lines = [num for num, raw in enumerate(read_text(path).splitlines(), start=1) if raw.split()]
    for line, size, centre in zip(np.array(lines)[keep], camera[keep, :3], camera[keep, 3:6], strict=True):
        if (size <= 0).any():
            raise InputError(f"{path}:{line}: box size h, w, l must be positive, got {size.tolist()}")
        if np.linalg.norm(centre) > max_range_m or (size > max_range_m).any():
            raise InputError(f"{path}:{line}: box centre {centre.tolist()} or size {size.tolist()} beyond the "
                             f"plausible range of {max_range_m:g} m")
    return [str(n) for n in found.names[keep]], camera_to_velo(camera[keep], calib), found.scores[keep]


def import_detections(store: ArtifactStore, labels: Path, export: Path, detector: str = "external",
                      max_range_m: float = DEFAULT_MAX_RANGE_M) -> Artifact:
    """`spf2 import detections --format kitti-object`: the label files in ``labels`` (``<name>.txt``, one per
    scan of the export folder ``export``) -> a detections artifact of the exported artifact's scans.

    InputError (nothing published) when a label file names no exported scan, an exported scan has no
    label file, or a line is malformed (file and line named).
    """
    params = ImportDetectionsParams(detector=detector)
    manifest = read_manifest(export / MANIFEST_FILE)
    calib_path = export / manifest.calib
    calib = read_calib(calib_path)
    if not labels.is_dir():
        raise InputError(f"{labels}: not a folder of KITTI label files")
    files = sorted(labels.glob("*.txt"))
    scans = manifest.by_name()
    unknown = [p for p in files if p.stem not in scans]
    if unknown:
        raise InputError(f"{unknown[0]}: no scan {unknown[0].stem!r} in the manifest {export / MANIFEST_FILE} "
                         f"({len(unknown)} label files name none; its scans are {manifest.scans[0].name}.."
                         f"{manifest.scans[-1].name})")
    missing = sorted(set(scans) - {p.stem for p in files})
    if missing:
        raise InputError(f"{labels}: no label file for {len(missing)} of the {len(scans)} exported scans, first "
                         f"{missing[0]}.txt (a detector writes a file per scan, empty when it finds nothing)")
    digest = hashlib.sha256((export / MANIFEST_FILE).read_bytes() + calib_path.read_bytes())
    found = {}
    for path in files:
        found[path.stem] = read_detections_file(path, calib, max_range_m)
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return run_import_detections(store, params, manifest, imported_table(manifest, found), digest.hexdigest())
