"""The track stage: detections over the M past frames of every sample -> past tracks, plus the samples' GT.

A sample is a window of M past + N future regular frames of a sequence (stages.core.windows); its
origin is the last past frame. Detections of the past frames are moved into the origin's sensor
frame with the frame poses (so parked cars stand still while the ego car drives) and tracked; the
tracks alive at the origin are written with their history (`past_tracks.parquet`). The ground-truth
future trajectories of the same samples (objects present at the origin, cars by default) go into
`gt_trajectories.parquet`, so every pipeline is scored on the same ground truth.

Detections come from a detections artifact (a `detections`- or `boxes`-schema table
`detections.parquet` or `boxes.parquet`, sensor frame of each frame), from KITTI tracking detection
files, or, as an explicitly labelled oracle upper bound, from the ground-truth boxes themselves.
The tracker also runs over each whole sequence (in world coordinates), written as
`sequence_tracks.parquet` (each box back in its frame's sensor frame) for the tracking evaluation.

Forecast-then-detect (SPF2, `future` != "none"): the tracker goes on over the N future frames of each
sample, t0 - M + 1 .. t0 + N, on the detections of the forecast scans of that sample (a detections
artifact of forecast scans: origin_frame = t0, step = k) or of the true future scans (the
perfect-forecast upper bound). Forecast detections are in their own future sensor frames; they reach
the origin frame with the ground-truth future poses (`ego: oracle`) or with motions estimated from
the forecasts alone (`ego: estimated`, an ego artifact, stages.ego). The tracks alive at the origin
are written over the future steps too (`future_tracks.parquet`): their positions are SPF2's
trajectory forecast.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
from pydantic import Field
from tqdm import tqdm

from schemas.meta import EgoMeta, TracksMeta
from schemas.tables import boxes_table
from schemas.trajectories import (
    FUTURE_TRACKS_FILE,
    GROUND_TRUTH_FILE,
    PAST_TRACKS_FILE,
    SEQUENCE_TRACKS_FILE,
    past_tracks_table,
    sample_name,
    trajectories_table,
)
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.datasets import load_dataset
from stages.core.detections import detections_or_boxes
from stages.core.ego_motions import read_ego_motions
from stages.core.errors import InputError
from stages.core.sequences import (
    BOX_COLUMNS,
    BoxSet,
    SequenceData,
    boxes_from_table,
    empty_boxes,
    read_sequences,
)
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.windows import Window, find_windows
from stages.geometry.boxes import boxes_to_frame
from stages.geometry.ego import boxes_to_origin, oracle_motions
from stages.track import kitti
from stages.track.sequences import track_sequence
from stages.track.tracker import Tracker, TrackerConfig

STAGE = "track"
ORACLE_LABEL = "oracle: ground-truth boxes used as detections (upper bound, not a real pipeline)"


class TrackParams(StageParams):
    """Parameters of the track stage."""

    past: int = Field(10, ge=2)
    """M: past frames tracked per sample (the last is the origin, t = 0)."""
    future: int = Field(10, ge=1)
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
    future_detections: Literal["none", "forecasts", "observed", "coast"] = "none"
    """Forecast-then-detect: also track the N future frames on detections of forecast scans
    ("forecasts": a detections artifact of forecast scans) or of the true future scans ("observed":
    the detections at t0 + k, the perfect-forecast upper bound); "coast": over the N future frames with
    no detections at all, so the future is the tracker's own prediction (the "tracker only" control that
    shows what forecast-then-detect adds over the tracker). "none": the M past frames only."""
    ego: Literal["oracle", "estimated"] = "oracle"
    """How future-frame detections reach the origin frame: ground-truth poses, or an ego artifact."""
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


def _empty_tracks() -> SampleTracks:
    return SampleTracks(
        np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, dtype=object), np.zeros((0, 7)), np.zeros(0),
        np.zeros(0, bool),
    )


def track_window(
    dets: BoxSet, seq: SequenceData, window: Window, params: TrackParams, future: BoxSet | None = None
) -> tuple[SampleTracks, SampleTracks]:
    """Track a window in its origin frame -> (past, future) rows of the tracks alive at the origin.

    `dets`: the sequence's detections (sensor frame of each frame); the past frames' ones are moved
    into the origin frame with the frame poses. `future`: detections of the N future frames already
    in the origin frame, `frames` = step 1..N (forecast-then-detect); None tracks the past only.
    Past rows have steps -(M-1)..0, future rows 1..N.
    """
    past_frames = seq.frames[list(window.past_rows)]
    dets = dets.in_frames(past_frames)
    moved = boxes_to_frame(dets.boxes, seq.poses[np.searchsorted(seq.frames, dets.frames)], seq.poses[window.origin_row])
    steps = dets.frames - past_frames[-1]
    categories, scores = dets.categories, dets.scores
    num_future = 0
    if future is not None:
        num_future = len(window.future_rows)
        moved = np.concatenate([moved, future.boxes])
        steps = np.concatenate([steps, future.frames])
        categories = np.concatenate([categories, future.categories])
        scores = np.concatenate([scores, future.scores])
    parts: list[tuple] = []
    id_offset = 0
    for cat in params.categories:
        sel = categories == cat
        tracker = Tracker(params.tracker)
        history = []
        for step in range(1 - len(past_frames), num_future + 1):
            here = sel & (steps == step)
            history.append((step, tracker.update(moved[here], scores[here])))
        alive = history[len(past_frames) - 1][1].ids
        for step, out in history:
            keep = np.isin(out.ids, alive)
            n = int(keep.sum())
            parts.append(
                (out.ids[keep] + id_offset, np.full(n, step), np.full(n, cat, dtype=object), out.boxes[keep],
                 out.scores[keep], out.matched[keep])
            )
        id_offset += tracker.ids_issued
    if not parts:
        return _empty_tracks(), _empty_tracks()
    rows = SampleTracks(*[np.concatenate(c) for c in zip(*parts, strict=True)])
    return _select(rows, rows.steps <= 0), _select(rows, rows.steps > 0)


def _select(rows: SampleTracks, mask: np.ndarray) -> SampleTracks:
    """Rows of a SampleTracks where mask (R,) is True."""
    return SampleTracks(*[getattr(rows, f)[mask] for f in SampleTracks.__dataclass_fields__])


def future_in_origin(
    future: BoxSet, seq: SequenceData, window: Window, motions: np.ndarray | None
) -> BoxSet:
    """Future-frame detections (`frames` = step 1..N, each in its own future sensor frame) -> origin frame.

    `motions` (N, 4, 4) map frame t0 + k into t0 (ego: estimated); None uses the ground-truth poses.
    """
    if motions is None:
        motions = oracle_motions(seq.poses[list(window.future_rows)], seq.poses[window.origin_row])
    if len(motions) != len(window.future_rows):
        raise InputError(f"{seq.name}: {len(motions)} ego motions for {len(window.future_rows)} future frames")
    return BoxSet(future.frames, future.track_ids, future.categories,
                  boxes_to_origin(future.boxes, future.frames, motions), future.scores)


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


def detection_sets(table: pa.Table) -> dict[tuple[str, int], BoxSet]:
    """Group a `detections` (or `boxes`) table -> {(sequence, origin frame): BoxSet}.

    Detections of real scans (step 0) are keyed (sequence, -1) with their frame numbers; those of
    forecast scans are keyed (sequence, origin frame) with `frames` = forecast step 1..N.
    """
    if "step" not in table.column_names:
        return {(seq, -1): boxes for seq, boxes in boxes_from_table(table).items()}
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    seqs = cols["sequence"].astype(str)
    steps = cols["step"].astype(np.int64)
    origins = np.where(steps == 0, -1, cols["origin_frame"]).astype(np.int64)
    keys = np.rec.fromarrays([seqs, origins])
    out = {}
    for key in np.unique(keys) if table.num_rows else []:
        sel = keys == key
        out[(str(key[0]), int(key[1]))] = BoxSet(
            frames=np.where(steps[sel] == 0, cols["frame"][sel], steps[sel]).astype(np.int64),
            track_ids=np.full(int(sel.sum()), -1, np.int64),
            categories=cols["category"][sel].astype(str),
            boxes=np.stack([cols[c][sel].astype(np.float64) for c in BOX_COLUMNS], axis=1),
            scores=cols["score"][sel].astype(np.float64),
        )
    return out


def _read_detection_sets(store: ArtifactStore, version: str) -> tuple[str, dict[tuple[str, int], BoxSet]]:
    """(label, detection_sets) of a detections artifact; InputError when it holds no detections table."""
    art = store.get(version)
    return f"detections artifact {art.stage}/{art.version}", detection_sets(detections_or_boxes(art))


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
    label, sets = _read_detection_sets(store, detections_version)
    return label, lambda seq: sets.get((seq.name, -1), empty_boxes())


def _future_source(
    store: ArtifactStore, params: TrackParams, forecast_version: str | None, ego_version: str | None, detections_of
):
    """(label, function (sequence, window) -> future detections in the origin frame) of forecast-then-detect."""
    if params.future_detections == "coast":
        return "future: none, the tracker coasts (tracker-only control)", lambda seq, window: empty_boxes()
    motions_of = lambda seq, window: None
    ego_label = "ego: oracle (ground-truth future poses)"
    if params.ego == "estimated":
        if ego_version is None:
            raise InputError("ego='estimated' needs an ego artifact version (stages.ego)")
        ego_art = store.get(ego_version)
        by_window = read_ego_motions(ego_art)
        ego_label = f"ego: estimated ({ego_art.read_meta(EgoMeta).source} scans, ego artifact {ego_art.version})"

        def motions_of(seq, window):
            key = (seq.name, int(seq.frames[window.origin_row]))
            if key not in by_window:
                raise InputError(f"ego artifact {ego_version} has no motions for {key[0]} origin {key[1]}")
            return by_window[key]

    if params.future_detections == "observed":
        label = "true future scans"

        def raw_future(seq, window):
            origin = int(seq.frames[window.origin_row])
            future = detections_of(seq).in_frames(seq.frames[list(window.future_rows)])
            return BoxSet(future.frames - origin, future.track_ids, future.categories, future.boxes, future.scores)
    else:
        if forecast_version is None:
            raise InputError("future_detections='forecasts' needs a detections artifact of forecast scans")
        label, sets = _read_detection_sets(store, forecast_version)

        def raw_future(seq, window):
            return sets.get((seq.name, int(seq.frames[window.origin_row])), empty_boxes())

    def future_of(seq, window):
        return future_in_origin(raw_future(seq, window), seq, window, motions_of(seq, window))

    return f"future: {label}; {ego_label}", future_of


def sequence_tracks(dets: BoxSet, seq: SequenceData, params: TrackParams) -> pa.Table:
    """Track a whole sequence in world coordinates -> `boxes` table of tracks, boxes in each frame's sensor frame."""
    world = boxes_to_frame(dets.boxes, seq.poses[np.searchsorted(seq.frames, dets.frames)], np.eye(4))
    span = (int(seq.frames.min()), int(seq.frames.max()))
    frames, ids, cats, boxes, scores = [], [], [], [], []
    id_offset = 0
    for cat in params.categories:
        sel = dets.categories == cat
        rows = track_sequence(dets.frames[sel], world[sel], dets.scores[sel], params.tracker, frame_range=span)
        frames.append(rows.frames)
        ids.append(rows.ids + id_offset)
        cats += [cat] * rows.ids.size
        boxes.append(rows.boxes)
        scores.append(rows.scores)
        id_offset += int(rows.ids.max()) if rows.ids.size else 0
    frames, boxes = np.concatenate(frames or [np.zeros(0, np.int64)]), np.concatenate(boxes or [np.zeros((0, 7))])
    local = boxes.copy()
    for frame in np.unique(frames):
        sel = frames == frame
        pose = seq.poses[np.searchsorted(seq.frames, frame)]
        local[sel] = boxes_to_frame(boxes[sel], np.eye(4)[None].repeat(int(sel.sum()), 0), pose)
    return boxes_table(
        seq.name, frames, np.concatenate(ids or [np.zeros(0, np.int64)]), cats, local,
        np.concatenate(scores or [np.zeros(0)]),
    )


def run_track(
    store: ArtifactStore,
    params: TrackParams,
    dataset_version: str,
    detections_version: str | None = None,
    forecast_detections_version: str | None = None,
    ego_version: str | None = None,
) -> Artifact:
    """Stage entry: track every sample of the dataset -> artifact with past (and future) tracks and GT.

    `forecast_detections_version`: detections of forecast scans (future_detections = "forecasts");
    `ego_version`: ego motions of those forecasts (ego = "estimated").
    """
    if params.detections == "artifact" and detections_version is None:
        raise InputError("detections='artifact' needs a detections artifact version")
    inputs = [dataset_version] + ([detections_version] if params.detections == "artifact" else [])
    if params.future_detections == "forecasts":
        if forecast_detections_version is None:
            raise InputError("future_detections='forecasts' needs a detections artifact of forecast scans")
        inputs.append(forecast_detections_version)
    if params.future_detections in ("forecasts", "observed") and params.ego == "estimated":
        if ego_version is None:
            raise InputError("ego='estimated' needs an ego artifact version (stages.ego)")
        inputs.append(ego_version)
    folders = [params.kitti_labels_dir, params.kitti_calib_dir]
    if params.detections == "kitti-tracking":
        folders.append(params.kitti_detections_dir)
    extra = "|".join(_folder_fingerprint(Path(f)) for f in folders if f) or None

    def build(writer: ArtifactWriter) -> None:
        label, detections_of = _detection_source(store, params, detections_version)
        future_label, future_of = (None, None)
        if params.future_detections != "none":
            future_label, future_of = _future_source(
                store, params, forecast_detections_version, ego_version, detections_of
            )
        sequences = read_sequences(load_dataset(store, dataset_version))
        past, future, gts, whole = [], [], [], []
        for seq in sequences:
            dets, gt = detections_of(seq), _ground_truth(seq, params)
            whole.append(sequence_tracks(dets, seq, params))
            windows = find_windows(
                seq.name, seq.frames, seq.timestamps, params.past, params.future, params.stride
            )
            for window in tqdm(windows, desc=f"track {seq.name}", unit="sample", leave=False):
                sample = sample_name(seq.name, int(seq.frames[window.origin_row]))
                ahead = future_of(seq, window) if future_of else None
                past_rows, future_rows = track_window(dets, seq, window, params, ahead)
                past.append((sample, past_rows))
                future.append((sample, future_rows))
                gts.append((sample, *gt_future(gt, seq, window, params.categories)))
        writer.write_table(PAST_TRACKS_FILE, _tracks_table(past, params.past))
        if future_of:
            writer.write_table(FUTURE_TRACKS_FILE, _tracks_table(future, params.past))
        writer.write_table(GROUND_TRUTH_FILE, _gt_table(gts, params.future))
        writer.write_table(SEQUENCE_TRACKS_FILE, pa.concat_tables(whole) if whole else boxes_table("", [], [], [], []))
        writer.write_meta(
            TracksMeta(
                dataset=dataset_version,
                detections=label,
                future_detections=future_label,
                oracle=params.detections == "oracle",
                num_samples=len(past),
            )
        )

    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build, extra_key=extra)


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
    parts = [t for _, t in tracks] + [_empty_tracks()]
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
