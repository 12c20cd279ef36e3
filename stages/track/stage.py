"""The track stage: detections over the M past frames of every sample -> past tracks, plus the samples' GT.

A sample is a window of M past + N future regular frames of a sequence (stages.core.windows); its
origin is the last past frame. Detections of the past frames are moved into the origin's sensor
frame with the frame poses (so parked cars stand still while the ego car drives) and tracked; the
tracks alive at the origin are written with their history (`past_tracks.parquet`). The ground-truth
future trajectories of the same samples (objects present at the origin, cars by default) go into
`gt_trajectories.parquet`, so every pipeline is scored on the same ground truth.

Detections come from a detections artifact (a `boxes`-schema table `detections.parquet` or
`boxes.parquet`, sensor frame of each frame), from KITTI tracking detection files, or, as an
explicitly labelled oracle upper bound, from the ground-truth boxes themselves.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field
from tqdm import tqdm

from schemas.trajectories import (
    GROUND_TRUTH_FILE,
    PAST_TRACKS_FILE,
    past_tracks_table,
    sample_name,
    trajectories_table,
)
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.sequences import BoxSet, SequenceData, boxes_from_table, empty_boxes, load_dataset
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.windows import Window, find_windows
from stages.geometry.boxes import boxes_to_frame
from stages.track import kitti
from stages.track.tracker import Tracker, TrackerConfig

CODE_VERSION = "1"
STAGE = "track"
DETECTION_FILES = ("detections.parquet", "boxes.parquet")
ORACLE_LABEL = "oracle: ground-truth boxes used as detections (upper bound, not a real pipeline)"


class TrackParams(StageParams):
    """Parameters of the track stage."""

    past_frames: int = Field(10, ge=2)
    """M: past frames tracked per sample (the last is the origin, t = 0)."""
    future_frames: int = Field(10, ge=1)
    """N: future frames of each sample (ground-truth trajectories)."""
    stride: int = Field(1, ge=1)
    """A sample starts every `stride` frames."""
    categories: tuple[str, ...] = ("Car",)
    """Object categories tracked and evaluated (the paper: cars only)."""
    detections: Literal["artifact", "kitti-tracking", "oracle"] = "artifact"
    """Where detections come from: a detections artifact, KITTI tracking files, or GT boxes (oracle)."""
    kitti_detections_dir: str | None = None
    """Folder of KITTI detection files <name>.txt (detections = "kitti-tracking")."""
    kitti_calib_dir: str | None = None
    """Folder of KITTI calib files <name>.txt (detections = "kitti-tracking")."""
    kitti_labels_dir: str | None = None
    """Folder of KITTI tracking label files <name>.txt used as ground truth instead of the dataset's
    boxes (needs kitti_calib_dir); also what the oracle then tracks."""
    kitti_names: dict[str, str] = Field(default_factory=dict)
    """Dataset sequence -> KITTI file stem; sequences not listed use their own name."""
    tracker: TrackerConfig = TrackerConfig()


@dataclass(frozen=True)
class SampleTracks:
    """Tracker output of one sample: rows (R) of (track_id, step <= 0, category, box (7,), score, observed)."""

    track_ids: np.ndarray
    steps: np.ndarray
    categories: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    observed: np.ndarray


def track_window(dets: BoxSet, seq: SequenceData, window: Window, params: TrackParams) -> SampleTracks:
    """Track the detections of a window's past frames in its origin frame -> tracks alive at the origin."""
    past_frames = seq.frames[list(window.past_rows)]
    origin_pose = seq.poses[window.origin_row]
    dets = dets.in_frames(past_frames)
    moved = boxes_to_frame(dets.boxes, seq.poses[np.searchsorted(seq.frames, dets.frames)], origin_pose)
    parts = []
    id_offset = 0
    for cat in params.categories:
        sel = dets.categories == cat
        tracker = Tracker(params.tracker)
        history = []
        for step, frame in enumerate(past_frames, start=1 - len(past_frames)):
            here = sel & (dets.frames == frame)
            out = tracker.update(moved[here], dets.scores[here])
            history.append((step, out))
        alive = set(history[-1][1].ids.tolist())
        for step, out in history:
            keep = np.isin(out.ids, list(alive))
            n = int(keep.sum())
            parts.append(
                (
                    out.ids[keep] + id_offset,
                    np.full(n, step),
                    np.full(n, cat, dtype=object),
                    out.boxes[keep],
                    out.scores[keep],
                    out.matched[keep],
                )
            )
        id_offset += tracker.ids_issued
    if not parts:
        return SampleTracks(
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, dtype=object),
            np.zeros((0, 7)),
            np.zeros(0),
            np.zeros(0, bool),
        )
    cols = [np.concatenate(c) for c in zip(*parts)]
    return SampleTracks(*cols)


def gt_future(
    gt: BoxSet, seq: SequenceData, window: Window, categories: Sequence[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GT future of the objects present at the origin: (track_ids (R,), steps (R,) 1..N, xy (R, 2) origin frame).

    `gt` holds the sequence's ground-truth boxes (sensor frame of each frame).
    """
    gt = gt.select(np.isin(gt.categories, categories))
    at_origin = gt.track_ids[gt.frames == seq.frames[window.origin_row]]
    future_frames = seq.frames[list(window.future_rows)]
    fut = gt.select(np.isin(gt.track_ids, at_origin) & np.isin(gt.frames, future_frames))
    poses = seq.poses[np.searchsorted(seq.frames, fut.frames)]
    moved = boxes_to_frame(fut.boxes, poses, seq.poses[window.origin_row])
    steps = np.searchsorted(future_frames, fut.frames) + 1
    return fut.track_ids, steps, moved[:, :2]


def _kitti_file(
    folder: str | None, seq: SequenceData, params: TrackParams, what: str
) -> tuple[Path, kitti.KittiCalib]:
    """Path of a sequence's KITTI file in `folder` and its calibration; InputError when missing."""
    if not folder or not params.kitti_calib_dir:
        raise InputError(f"{what} from KITTI files needs its folder and kitti_calib_dir")
    stem = params.kitti_names.get(seq.name, seq.name)
    path = Path(folder) / f"{stem}.txt"
    if not path.is_file():
        raise InputError(f"{path}: no KITTI {what} file for sequence {seq.name!r}")
    return path, kitti.read_calib(Path(params.kitti_calib_dir) / f"{stem}.txt")


def _kitti_detections(seq: SequenceData, params: TrackParams) -> BoxSet:
    """Detections of one sequence from KITTI tracking files, moved into the Velodyne frame via calib."""
    path, calib = _kitti_file(params.kitti_detections_dir, seq, params, "detections")
    det = kitti.read_detections(path)
    boxes = kitti.camera_to_velo(det.camera_boxes, calib)
    return BoxSet(
        det.frames, np.full(det.frames.size, -1, np.int64), det.types.astype(str), boxes, det.scores
    )


def _ground_truth(seq: SequenceData, params: TrackParams) -> BoxSet:
    """GT boxes of a sequence: the dataset's boxes, or KITTI tracking labels when kitti_labels_dir is set."""
    if params.kitti_labels_dir is None:
        return seq.boxes
    path, calib = _kitti_file(params.kitti_labels_dir, seq, params, "labels")
    labels = kitti.read_tracks(path)
    boxes = kitti.camera_to_velo(labels.camera_boxes, calib)
    return BoxSet(labels.frames, labels.track_ids, labels.types.astype(str), boxes, labels.scores)


def _detection_source(store: ArtifactStore, params: TrackParams, detections_version: str | None):
    """(label, function sequence -> BoxSet of its detections) for the configured detection source."""
    if params.detections == "oracle":
        return ORACLE_LABEL, lambda seq: _ground_truth(seq, params)
    if params.detections == "kitti-tracking":
        return f"kitti-tracking files in {params.kitti_detections_dir}", lambda seq: _kitti_detections(
            seq, params
        )
    if detections_version is None:
        raise InputError("detections='artifact' needs a detections artifact version")
    art = store.get(detections_version)
    name = next((f for f in DETECTION_FILES if f in art.files), None)
    if name is None:
        raise InputError(
            f"detections artifact {art.version} has none of {DETECTION_FILES} (files: {art.files})"
        )
    by_seq = boxes_from_table(art.read_table(name))
    return f"detections artifact {art.stage}/{art.version}", lambda seq: by_seq.get(seq.name, empty_boxes())


def run_track(
    store: ArtifactStore, params: TrackParams, dataset_version: str, detections_version: str | None = None
) -> Artifact:
    """Stage entry: track every sample of the dataset -> artifact with past tracks and GT trajectories."""
    if params.detections == "artifact" and detections_version is None:
        raise InputError("detections='artifact' needs a detections artifact version")
    inputs = [dataset_version] + ([detections_version] if params.detections == "artifact" else [])
    folders = [params.kitti_labels_dir, params.kitti_calib_dir]
    if params.detections == "kitti-tracking":
        folders.append(params.kitti_detections_dir)
    extra = "|".join(_folder_fingerprint(Path(f)) for f in folders if f) or None

    def build(writer: ArtifactWriter) -> None:
        label, detections_of = _detection_source(store, params, detections_version)
        sequences = load_dataset(store, dataset_version)
        tracks, gts, num_samples = [], [], 0
        for seq in sequences:
            dets, gt = detections_of(seq), _ground_truth(seq, params)
            windows = find_windows(
                seq.name, seq.frames, seq.timestamps, params.past_frames, params.future_frames, params.stride
            )
            for window in tqdm(windows, desc=f"track {seq.name}", unit="sample", leave=False):
                sample = sample_name(seq.name, int(seq.frames[window.origin_row]))
                tracks.append((sample, track_window(dets, seq, window, params)))
                gts.append((sample, *gt_future(gt, seq, window, params.categories)))
                num_samples += 1
        writer.write_table(PAST_TRACKS_FILE, _tracks_table(tracks, params.past_frames))
        writer.write_table(GROUND_TRUTH_FILE, _gt_table(gts, params.future_frames))
        writer.set_meta("dataset", dataset_version)
        writer.set_meta("detections", label)
        writer.set_meta("oracle", params.detections == "oracle")
        writer.set_meta("num_samples", num_samples)

    return store.run_stage(STAGE, CODE_VERSION, params, inputs, build, extra_key=extra)


def _folder_fingerprint(folder: Path) -> str:
    """Names, sizes and modification times of the *.txt files of a folder (cache key of raw inputs)."""
    if not folder.is_dir():
        raise InputError(f"{folder}: KITTI folder not found")
    return ";".join(
        f"{p.name}:{p.stat().st_size}:{p.stat().st_mtime_ns}" for p in sorted(folder.glob("*.txt"))
    )


def _tracks_table(tracks: list[tuple[str, SampleTracks]], num_past: int):
    """Concatenate per-sample tracker outputs into one past-tracks table."""
    samples = [s for s, t in tracks for _ in range(t.track_ids.size)]
    empty = SampleTracks(
        np.zeros(0, np.int64),
        np.zeros(0, np.int64),
        np.zeros(0, dtype=object),
        np.zeros((0, 7)),
        np.zeros(0),
        np.zeros(0, bool),
    )
    parts = [t for _, t in tracks] + [empty]
    return past_tracks_table(
        num_past,
        samples,
        np.concatenate([t.track_ids for t in parts]),
        np.concatenate([t.steps for t in parts]),
        list(np.concatenate([t.categories for t in parts])),
        np.concatenate([t.boxes for t in parts]),
        np.concatenate([t.scores for t in parts]),
        np.concatenate([t.observed for t in parts]),
    )


def _gt_table(gts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], num_steps: int):
    """Concatenate per-sample GT futures into one ground-truth trajectory table."""
    samples = [s for s, ids, _, _ in gts for _ in range(ids.size)]
    if not samples:
        raise InputError("no ground-truth trajectories in any sample (check categories and window lengths)")
    return trajectories_table(
        num_steps,
        samples,
        np.concatenate([g[1] for g in gts]),
        np.concatenate([g[2] for g in gts]),
        np.concatenate([g[3] for g in gts]),
    )
