"""Forecasting examples: ground-truth tracks from `boxes` tables, and tracker output, as fixed-length arrays.

Positions are metres in the sensor frame of each sample's origin frame (the last past frame).
`gt_examples` pairs GT pasts with GT futures; `track_examples` pairs the tracker's pasts (what a
forecaster reads at test time) with the GT futures of the objects the tracks are associated with.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from stages.core.sequences import BoxSet, SequenceData
from stages.core.windows import find_windows
from stages.geometry.boxes import boxes_to_frame
from stages.trajectories.forecasters import fill_past


def gt_examples(
    sequences: list[SequenceData], past: int, future: int, stride: int, categories: Sequence[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Training examples from GT tracks: past (E, M, 2) filled and future (E, N, 2), origin frame.

    An example is an object of `categories` present at the origin and in all N future frames; past
    frames where it is missing are filled (fill_past).
    """
    pasts, futures = [], []
    for seq in sequences:
        gt = seq.boxes.select(np.isin(seq.boxes.categories, categories))
        for window in find_windows(seq.name, seq.frames, seq.timestamps, past, future, stride):
            frames = seq.frames[list(window.rows)]
            here = gt.select(np.isin(gt.frames, frames))
            ids = np.unique(here.track_ids[here.frames == frames[past - 1]])
            if ids.size == 0:
                continue
            moved = boxes_to_frame(
                here.boxes, seq.poses[np.searchsorted(seq.frames, here.frames)], seq.poses[window.origin_row]
            )
            sel = np.isin(here.track_ids, ids)
            xy = np.full((ids.size, past + future, 2), np.nan)
            xy[np.searchsorted(ids, here.track_ids[sel]), np.searchsorted(frames, here.frames[sel])] = moved[
                sel, :2
            ]
            valid = ~np.isnan(xy[..., 0])
            complete = valid[:, past:].all(axis=1)
            if complete.any():
                pasts.append(fill_past(np.nan_to_num(xy[complete, :past]), valid[complete, :past]))
                futures.append(xy[complete, past:])
    if not pasts:
        return np.zeros((0, past, 2)), np.zeros((0, future, 2))
    return np.concatenate(pasts), np.concatenate(futures)


def past_tracks_arrays(
    table: pa.Table, num_past: int, num_future: int = 0
) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Tracks of a tracks table -> (samples (T,), track_ids (T,), xy (T, M + F, 2), valid (T, M + F)).

    `valid` marks the frames where the tracker reported the track: step -(M-1)..0 -> index 0..M-1 and,
    with `num_future` F > 0 (past and future tracks concatenated), step 1..F -> index M..M+F-1.
    """
    samples = table.column("sample").to_numpy(zero_copy_only=False).astype(str)
    ids = table.column("track_id").to_numpy()
    steps = table.column("step").to_numpy().astype(np.int64)
    xy = np.stack([table.column("x").to_numpy(), table.column("y").to_numpy()], axis=1)
    length = num_past + num_future
    if samples.size == 0:
        return [], np.zeros(0, np.int64), np.zeros((0, length, 2)), np.zeros((0, length), bool)
    keys, inverse = np.unique(np.rec.fromarrays([samples, ids]), return_inverse=True)
    inverse = inverse.reshape(-1)
    dense = np.zeros((keys.size, length, 2))
    valid = np.zeros((keys.size, length), bool)
    dense[inverse, steps + num_past - 1] = xy
    valid[inverse, steps + num_past - 1] = True
    return [str(k[0]) for k in keys], np.array([int(k[1]) for k in keys], np.int64), dense, valid


_INFEASIBLE_M = 1e9
"""Assignment cost (m) of a track-object pair beyond the gate."""


def associate(track_xy: np.ndarray, gt_xy: np.ndarray, gate_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Gated Hungarian assignment of tracks to GT objects on ground-plane centre distance.

    track_xy (T, 2), gt_xy (G, 2): metres, same frame. Returns (track rows (P,), gt rows (P,)) of the
    assigned pairs no more than `gate_m` metres apart (scipy linear_sum_assignment on the distances,
    pairs beyond the gate priced out and dropped).
    """
    if track_xy.shape[0] == 0 or gt_xy.shape[0] == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty
    from scipy.optimize import linear_sum_assignment

    dist = np.linalg.norm(track_xy[:, None, :] - gt_xy[None, :, :], axis=-1)  # (T, G)
    feasible = dist <= gate_m
    rows, cols = linear_sum_assignment(np.where(feasible, dist, _INFEASIBLE_M))
    keep = feasible[rows, cols]
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64)


@dataclass(frozen=True)
class TrackExamples:
    """Training examples from tracker output: E tracks associated with a GT object that spans N frames.

    past (E, M, 2): the tracker's past positions, filled exactly as the forecasting stage fills them
    (fill_past); future (E, N, 2): the associated object's GT future; sequences (E,): sequence of each
    example's sample. Counts over the tracks of the chosen categories alive at the origins.
    """

    past: np.ndarray
    future: np.ndarray
    sequences: np.ndarray
    num_tracks: int
    """Tracks at the origins (of the chosen categories)."""
    num_unmatched: int
    """Tracks assigned to no GT object within the gate (false or displaced tracks): not examples."""
    num_incomplete: int
    """Matched tracks whose GT object is missing from some of the N future frames: not examples."""


def track_examples(
    past_tracks: pa.Table,
    gt_future: pa.Table,
    origin_gt: Mapping[str, BoxSet],
    num_past: int,
    num_future: int,
    categories: Sequence[str],
    gate_m: float,
) -> TrackExamples:
    """Examples from a tracks artifact: the tracker's past of each track alive at a sample's origin,
    and, as target, the GT future of the object it is associated with.

    `past_tracks`: a past-tracks table (steps -(M-1)..0, origin frame); `gt_future`: the same samples'
    ground-truth trajectory table (steps 1..N); `origin_gt`: sample -> GT boxes at its origin frame
    (sensor frame of the origin = the origin frame; track ids as in `gt_future`). Per sample and
    category, tracks (position at step 0) are associated with the GT objects at the origin (`associate`,
    gate `gate_m` metres); a matched track is an example when its object has all N future steps.
    Samples are ``"<sequence>:<origin frame>"`` (schemas.trajectories.sample_name).
    """
    # GT futures as dense (G, N, 2) rows keyed (sample, track_id); with no past steps, step k -> index k-1
    gt_samples, gt_ids, gt_xy, gt_valid = past_tracks_arrays(gt_future, 0, num_future)
    gt_row = {(s, int(i)): r for r, (s, i) in enumerate(zip(gt_samples, gt_ids, strict=True))}
    pasts, futures, sequences = [], [], []
    num_tracks = num_unmatched = num_incomplete = 0
    for category in categories:
        table = past_tracks.filter(pc.equal(past_tracks.column("category"), category))
        samples, _, xy, valid = past_tracks_arrays(table, num_past)
        if not samples:
            continue
        filled = fill_past(xy, valid)  # as stages.trajectories.stage.forecast fills the forecaster's input
        names, starts = np.unique(np.array(samples), return_index=True)  # rows of a sample are contiguous
        bounds = np.append(starts, len(samples))
        for name, lo, hi in zip(names, bounds[:-1], bounds[1:], strict=True):
            num_tracks += int(hi - lo)
            objects = origin_gt.get(str(name))
            if objects is None:
                num_unmatched += int(hi - lo)
                continue
            objects = objects.select(objects.categories == category)
            t_rows, g_rows = associate(filled[lo:hi, -1], objects.boxes[:, :2], gate_m)
            num_unmatched += int(hi - lo) - t_rows.size
            for t, g in zip(t_rows, g_rows, strict=True):
                row = gt_row.get((str(name), int(objects.track_ids[g])))
                if row is None or not gt_valid[row].all():
                    num_incomplete += 1
                    continue
                pasts.append(filled[lo + t])
                futures.append(gt_xy[row])
                sequences.append(str(name).rsplit(":", 1)[0])
    return TrackExamples(
        past=np.array(pasts).reshape(-1, num_past, 2),
        future=np.array(futures).reshape(-1, num_future, 2),
        sequences=np.array(sequences, dtype=str),
        num_tracks=num_tracks,
        num_unmatched=num_unmatched,
        num_incomplete=num_incomplete,
    )
