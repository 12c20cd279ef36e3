"""Scan metrics of forecast point clouds: Chamfer distance (mean and sum forms) and EMD per frame.

The predicted cloud of a forecasts row is its range map unprojected at the mask's valid pixels.
The true cloud is, by default, the raw scan of the forecast frame (``points`` table); with
``truth="rangemap"`` it is that frame's range map (``frames`` table) unprojected the same way.

- ``cd``: Chamfer distance, mean form, m^2 (stages.geometry.distances, the training loss's code).
- ``cd_sum``: the same with sums (the paper's Eq. 1 form), m^2.
- ``emd``: exact EMD on seeded random 2,048-point subsamples, mean matched distance, m
  (stages.geometry.emd). The seed of a row is derived from (seed, sequence, origin, step), so a
  row's value does not depend on how the rows were split over tasks.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import frames_arrays
from stages.core.errors import InputError
from stages.core.forecasts import ForecastsView
from stages.core.sequences import frames_table, read_points_by_frame
from stages.core.store import Artifact
from stages.geometry.emd import EMD_POINTS, emd
from stages.geometry.rangemap import unproject

Truth = Literal["points", "rangemap"]


@dataclass(frozen=True)
class FrameScore:
    """Scores of one forecast frame (one forecasts row)."""

    method: str
    forecast: str
    sequence: str
    origin_frame: int
    step: int
    frame: int
    seconds: float
    cd: float | None
    cd_sum: float | None
    emd: float | None
    pred_points: int
    true_points: int


def row_seed(seed: int, sequence: str, origin_frame: int, step: int) -> int:
    """Deterministic per-row seed for the EMD subsamples."""
    return zlib.crc32(f"{seed}/{sequence}/{origin_frame}/{step}".encode())


def frame_metrics(
    pred: np.ndarray, true: np.ndarray, emd_points: int = EMD_POINTS, seed: int = 0
) -> dict[str, float]:
    """cd (m^2, mean form), cd_sum (m^2) and emd (m) of pred (P,3) against true (T,3), both non-empty."""
    from stages.geometry.distances import chamfer_np  # it imports torch

    return {
        "cd": chamfer_np(pred, true, "mean"),
        "cd_sum": chamfer_np(pred, true, "sum"),
        "emd": emd(pred, true, emd_points, seed),
    }


def true_clouds(sequence: Artifact, frames: list[int], truth: Truth, spec: RangeMapSpec) -> dict[int, np.ndarray]:
    """{frame: (T,3) true cloud} of a sequence artifact: raw scan or range-map reconstruction (its dataset's
    range-map spec ``spec``, the one every sequence of a dataset has)."""
    if truth == "points":
        return read_points_by_frame(sequence, frames)
    arrays = frames_arrays(frames_table(sequence, filters=[("frame", "in", sorted(set(frames)))]))
    return {
        int(f): unproject(arrays["range"][i], arrays["mask"][i], spec) for i, f in enumerate(arrays["frame"])
    }


def score_shard(
    forecast: ForecastsView,
    shard: str,
    sequences: dict[str, Artifact],
    dataset_spec: RangeMapSpec,
    truth: Truth,
    emd_points: int,
    seed: int,
    origin_stride: int,
) -> list[FrameScore]:
    """Score every row of one forecast shard whose origin frame is a multiple of ``origin_stride``.

    ``sequences`` maps sequence names to their ingest artifacts. Raises InputError when the forecast's
    range-map spec differs from the dataset's or a sequence is unknown.
    """
    source = f"{forecast.artifact.stage}/{forecast.version}/{shard}"
    spec = forecast.spec
    if spec != dataset_spec:
        raise InputError(f"{source}: range-map spec {spec!r} does not match the dataset's {dataset_spec!r}")
    rows = forecast.arrays(shard)
    keep = np.flatnonzero(rows["origin_frame"] % origin_stride == 0)
    scores: list[FrameScore] = []
    for name in sorted(set(rows["sequence"][keep])):
        if name not in sequences:
            raise InputError(f"{source}: sequence {name!r} is not in the forecast's dataset")
        mine = keep[rows["sequence"][keep] == name]
        truths = true_clouds(sequences[name], [int(f) for f in rows["frame"][mine]], truth, dataset_spec)
        for i in mine:
            scores.append(score_row(forecast, rows, int(i), spec, truths, emd_points, seed))
    return scores


def score_row(
    forecast: ForecastsView,
    rows: dict[str, np.ndarray],
    i: int,
    spec: RangeMapSpec,
    truths: dict[int, np.ndarray],
    emd_points: int,
    seed: int,
) -> FrameScore:
    """Score forecasts row ``i``; an empty predicted or true cloud gets None metrics."""
    pred = unproject(rows["range"][i], rows["mask"][i], spec)
    true = truths.get(int(rows["frame"][i]), np.zeros((0, 3)))
    key = {
        "method": str(rows["method"][i]),
        "forecast": forecast.version,
        "sequence": str(rows["sequence"][i]),
        "origin_frame": int(rows["origin_frame"][i]),
        "step": int(rows["step"][i]),
        "frame": int(rows["frame"][i]),
        "seconds": float(rows["seconds"][i]),
        "pred_points": len(pred),
        "true_points": len(true),
    }
    if len(pred) == 0 or len(true) == 0:
        return FrameScore(cd=None, cd_sum=None, emd=None, **key)
    values = frame_metrics(pred, true, emd_points, row_seed(seed, key["sequence"], key["origin_frame"], key["step"]))
    return FrameScore(**values, **key)


def score_dicts(scores: list[FrameScore]) -> list[dict]:
    """FrameScores as plain dicts (JSON rows)."""
    return [asdict(s) for s in scores]
