"""nuScenes detection and tracking submissions (the official results JSON) from detections and tracks.

    {"meta": {"use_camera": false, "use_lidar": true, ...},
     "results": {sample_token: [{sample_token, translation, size, rotation, velocity,
                                 detection_name, detection_score, attribute_name}, ...]}}

and the tracking format, whose boxes carry ``tracking_id``, ``tracking_name`` and ``tracking_score``
instead. Boxes are moved from their scan's sensor frame into the nuScenes global frame with the frame's
pose (ingest keeps ego_pose @ calibrated_sensor of LIDAR_TOP); rotation is the heading about the global
z axis as a quaternion (w, x, y, z), size is (w, l, h) metres. The dataset does not keep sample tokens,
so they come from the nuScenes metadata folder (``dataroot``): each frame is the keyframe of its scene
whose LIDAR_TOP timestamp it carries; frames that are not keyframes (sweeps) have no sample and are
left out. Every keyframe sample of an exported scene is in ``results`` (empty when nothing was found),
as the devkit's evaluators require. Detections estimate no velocity: it is written as (0, 0).
Tracks get theirs from their own positions: the finite-difference velocity over their frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from schemas.meta import DetectionsMeta, TracksMeta
from stages.core.datasets import load_dataset
from stages.core.detections import read_detections
from stages.core.errors import InputError
from stages.core.sequences import BOX_COLUMNS, SequenceData, read_sequences
from stages.core.store import ArtifactStore
from stages.core.tracks import sequence_tracks

LIDAR = "LIDAR_TOP"
RESULT_META = {"use_camera": False, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False}
"""The submission's ``meta``: what the method used (LiDAR only)."""
KITTI_CLASSES = {"Car": "car", "Van": "car", "Truck": "truck", "Pedestrian": "pedestrian",
                 "Person_sitting": "pedestrian", "Cyclist": "bicycle"}
"""The pipeline's detector classes (KITTI names) -> nuScenes detection / tracking class."""
MAX_BOXES_PER_SAMPLE = 500
"""The devkit refuses a sample with more boxes; the highest scoring are kept."""
TRACKING_CONFIG = "tracking_nips_2019"
"""The devkit's tracking benchmark config: its classes are the tracking classes."""
MATCH_TOLERANCE_S = 1e-4
"""A frame is a keyframe when its timestamp is within this of the keyframe's LIDAR_TOP timestamp (s)."""


@dataclass(frozen=True)
class SceneSamples:
    """The keyframes of one scene: sample tokens (S,) and their LIDAR_TOP timestamps (S,) s, in time order."""

    tokens: list[str]
    timestamps: np.ndarray


@dataclass(frozen=True)
class ExportCounts:
    """What a submission holds: boxes written, and boxes left out because their class has no nuScenes
    class, their frame is no keyframe, or their sample had more than MAX_BOXES_PER_SAMPLE."""

    samples: int
    boxes: int
    unknown_class: dict[str, int]
    not_keyframe: int
    over_limit: int


def _devkit() -> Any:
    """The nuscenes-devkit modules used here; InputError naming the extra when it is not installed."""
    try:
        from nuscenes.eval.common.config import config_factory
        from nuscenes.eval.detection.constants import DETECTION_NAMES
        from nuscenes.eval.detection.utils import category_to_detection_name
        from nuscenes.eval.tracking.utils import category_to_tracking_name
        from nuscenes.nuscenes import NuScenes
    except ImportError:
        raise InputError("nuScenes results need the nuscenes-devkit, an optional extra: pip install 'spf2[nuscenes]'"
                         ) from None
    tracking_names = config_factory(TRACKING_CONFIG).tracking_names
    return NuScenes, (DETECTION_NAMES, category_to_detection_name), (tracking_names, category_to_tracking_name)


def nuscenes_class(category: str, task: str) -> str | None:
    """The nuScenes class of ``task`` ("detection" or "tracking") of a category: a nuScenes category
    (``vehicle.car``), a class name itself (``car``), or a KITTI class (``Car``); None when it has none."""
    _, detection, tracking = _devkit()
    names, mapping = detection if task == "detection" else tracking
    name = mapping(category) or (category if category in names else KITTI_CLASSES.get(category))
    return name if name in names else None


def keyframe_samples(dataroot: Path, version: str | None = None) -> dict[str, SceneSamples]:
    """{scene name: its keyframes} of the nuScenes tables under ``dataroot`` (``version``: the table folder,
    default the only folder with a scene.json). InputError when the folder holds no nuScenes tables."""
    nuscenes_type = _devkit()[0]
    dataroot = Path(dataroot)
    if not dataroot.is_dir():
        raise InputError(f"{dataroot}: nuScenes dataroot does not exist")
    if version is None:
        found = sorted(p.name for p in dataroot.iterdir() if (p / "scene.json").is_file())
        if len(found) != 1:
            raise InputError(f"{dataroot}: expected one nuScenes version folder with scene.json, found {found or 'none'}")
        version = found[0]
    nusc = nuscenes_type(version=version, dataroot=str(dataroot), verbose=False)
    scenes: dict[str, list[tuple[float, str]]] = {scene["name"]: [] for scene in nusc.scene}
    names = {scene["token"]: scene["name"] for scene in nusc.scene}
    for sample in nusc.sample:
        if LIDAR in sample["data"]:
            record = nusc.get("sample_data", sample["data"][LIDAR])
            scenes[names[sample["scene_token"]]].append((record["timestamp"] * 1e-6, sample["token"]))
    return {name: SceneSamples([t for _, t in sorted(rows)], np.array([s for s, _ in sorted(rows)]))
            for name, rows in scenes.items()}


def frame_samples(seq: SequenceData, samples: dict[str, SceneSamples]) -> dict[int, str]:
    """{frame: sample token} of the frames of ``seq`` that are keyframes of its scene (InputError when the
    metadata has no scene of that name)."""
    if seq.name not in samples:
        raise InputError(f"sequence {seq.name!r} is no scene of the nuScenes metadata (scenes: "
                         f"{', '.join(sorted(samples)[:5])}{', ...' if len(samples) > 5 else ''})")
    scene = samples[seq.name]
    if not scene.tokens:
        return {}
    nearest = np.clip(np.searchsorted(scene.timestamps, seq.timestamps), 1, len(scene.tokens)) - 1
    out = {}
    for frame, stamp, index in zip(seq.frames, seq.timestamps, nearest, strict=True):
        for candidate in (index, min(index + 1, len(scene.tokens) - 1)):
            if abs(scene.timestamps[candidate] - stamp) <= MATCH_TOLERANCE_S:
                out[int(frame)] = scene.tokens[candidate]
    return out


def global_boxes(boxes: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sensor-frame boxes (B, 7) x y z l w h yaw with their scans' poses (B, 4, 4) sensor -> global ->
    translation (B, 3) m, size (B, 3) w l h m, rotation (B, 4) w x y z (heading about global z)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    centre = np.einsum("bij,bj->bi", poses[:, :3, :3], boxes[:, :3]) + poses[:, :3, 3]
    heading = np.einsum("bij,bj->bi", poses[:, :3, :3],
                        np.c_[np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), np.zeros(len(boxes))])
    yaw = np.arctan2(heading[:, 1], heading[:, 0])
    rotation = np.c_[np.cos(yaw / 2), np.zeros((len(boxes), 2)), np.sin(yaw / 2)]
    return centre, boxes[:, [4, 3, 5]], rotation


@dataclass(frozen=True)
class _Rows:
    """Boxes of one sequence to submit: frames (B,), categories (B,), boxes (B, 7), scores (B,),
    velocities (B, 2) m/s global, track ids (B,) (-1 for detections)."""

    frames: np.ndarray
    categories: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    velocities: np.ndarray
    track_ids: np.ndarray


def _results(store: ArtifactStore, dataset: str, rows_of: dict[str, _Rows], samples: dict[str, SceneSamples],
             task: str) -> tuple[dict[str, Any], ExportCounts]:
    """The submission dict of ``rows_of`` ({sequence: rows}) over every keyframe of the dataset's scenes."""
    results: dict[str, list[dict[str, Any]]] = {}
    unknown: dict[str, int] = {}
    not_keyframe = over = 0
    for seq in read_sequences(load_dataset(store, dataset)):
        tokens = frame_samples(seq, samples)
        results.update({token: [] for token in samples[seq.name].tokens})
        rows = rows_of.get(seq.name)
        if rows is None:
            continue
        poses = seq.poses[np.searchsorted(seq.frames, rows.frames)]
        translation, size, rotation = global_boxes(rows.boxes, poses)
        for i, category in enumerate(rows.categories):
            name = nuscenes_class(str(category), task)
            token = tokens.get(int(rows.frames[i]))
            if name is None:
                unknown[str(category)] = unknown.get(str(category), 0) + 1
                continue
            if token is None:
                not_keyframe += 1
                continue
            box = {"sample_token": token, "translation": translation[i].tolist(), "size": size[i].tolist(),
                   "rotation": rotation[i].tolist(), "velocity": rows.velocities[i].tolist()}
            if task == "detection":
                box.update(detection_name=name, detection_score=float(rows.scores[i]), attribute_name="")
            else:
                box.update(tracking_id=f"{seq.name}:{int(rows.track_ids[i])}", tracking_name=name,
                           tracking_score=float(rows.scores[i]))
            results[token].append(box)
    score = "detection_score" if task == "detection" else "tracking_score"
    for token, boxes in results.items():
        if len(boxes) > MAX_BOXES_PER_SAMPLE:
            over += len(boxes) - MAX_BOXES_PER_SAMPLE
            results[token] = sorted(boxes, key=lambda b: -b[score])[:MAX_BOXES_PER_SAMPLE]
    counts = ExportCounts(len(results), sum(len(b) for b in results.values()), unknown, not_keyframe, over)
    return {"meta": dict(RESULT_META), "results": results}, counts


def _table_rows(table: pa.Table, track_ids: bool) -> dict[str, _Rows]:
    """A detections or boxes table -> {sequence: rows} (velocities zero, filled in for tracks)."""
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    out = {}
    for name in sorted(set(cols["sequence"].astype(str))):
        sel = cols["sequence"].astype(str) == name
        count = int(sel.sum())
        out[name] = _Rows(cols["frame"][sel].astype(np.int64), cols["category"][sel].astype(str),
                          np.stack([cols[c][sel].astype(np.float64) for c in BOX_COLUMNS], 1),
                          cols["score"][sel].astype(np.float64), np.zeros((count, 2)),
                          cols["track_id"][sel].astype(np.int64) if track_ids else np.full(count, -1))
    return out


def detection_results(store: ArtifactStore, ref: str, dataroot: Path, version: str | None = None,
                      step: int | None = None) -> tuple[dict[str, Any], ExportCounts]:
    """The nuScenes detection submission of a detections artifact. Detections of forecast scans hold one set
    per origin for a frame, so they need ``step`` (forecast k): the boxes of the forecast k frames ahead."""
    art = store.get(ref)
    meta = art.read_meta(DetectionsMeta)
    table = read_detections(art)
    if meta.scans == "forecast":
        if step is None:
            raise InputError(f"detections {art.version} are of forecast scans, one set per origin for each frame: "
                             "choose the forecast step with --step K")
        steps = table.column("step").to_numpy()
        if not (steps == step).any():
            raise InputError(f"--step {step}: detections {art.version} have steps {sorted(set(steps.tolist()))}")
        table = table.filter(pa.array(steps == step))
    elif step is not None:
        raise InputError(f"--step is only for detections of forecast scans; {art.version} are of real scans")
    return _results(store, meta.dataset, _table_rows(table, False), keyframe_samples(dataroot, version), "detection")


def track_velocities(rows: _Rows, seq: SequenceData) -> _Rows:
    """``rows`` (boxes of tracks) with each track's velocity (B, 2) m/s in the global frame: the finite
    difference of its global positions over its frames' timestamps (0 for a track seen once)."""
    poses = seq.poses[np.searchsorted(seq.frames, rows.frames)]
    xy = global_boxes(rows.boxes, poses)[0][:, :2]
    times = seq.timestamps[np.searchsorted(seq.frames, rows.frames)]
    velocities = np.zeros((len(xy), 2))
    for track in np.unique(rows.track_ids):
        idx = np.flatnonzero(rows.track_ids == track)
        idx = idx[np.argsort(times[idx])]
        if idx.size > 1:
            velocities[idx] = np.gradient(xy[idx], times[idx], axis=0)
    return _Rows(rows.frames, rows.categories, rows.boxes, rows.scores, velocities, rows.track_ids)


def tracking_results(store: ArtifactStore, ref: str, dataroot: Path,
                     version: str | None = None) -> tuple[dict[str, Any], ExportCounts]:
    """The nuScenes tracking submission of a track artifact's whole-sequence tracks."""
    art = store.get(ref)
    meta = art.read_meta(TracksMeta)
    rows = _table_rows(sequence_tracks(art), True)
    sequences = {seq.name: seq for seq in read_sequences(load_dataset(store, meta.dataset))}
    with_velocity = {name: track_velocities(r, sequences[name]) for name, r in rows.items() if name in sequences}
    return _results(store, meta.dataset, with_velocity, keyframe_samples(dataroot, version), "tracking")
