"""The ``forecasts`` table: predicted future range maps of every method (SPFNet and the baselines).

One row per (sequence, origin frame, step, method): the range map and valid mask predicted for the
frame ``step`` frames after the origin (the last past frame of the window), in the sensor frame of
that future frame. The range-map geometry is the table's ``spf2.range_spec`` metadata (the
dataset's RangeMapSpec JSON), so every forecast can be turned back into points with one function.
A forecast artifact holds the table in shards ``forecasts-<k>.parquet``.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from schemas.base import make_schema
from schemas.errors import InputError

FORECASTS = "forecasts"
FORECASTS_VERSION = 1
RANGE_SPEC_KEY = b"spf2.range_spec"
SHARD_PREFIX = "forecasts-"


def forecasts_schema(spec_json: str) -> pa.Schema:
    """Schema of a forecasts table for the range-map spec ``spec_json`` (needs its ``height``/``width``).

    Columns: sequence; origin_frame (last past frame index); step (1..N); frame (index of the
    forecast frame); seconds (timestamp of ``frame`` minus that of the origin, s); method; range
    (H*W float32 row-major, metres, 0 = empty); mask (H*W bool, True = a point).
    """
    spec = json.loads(spec_json)
    pixels = int(spec["height"]) * int(spec["width"])
    fields = [
        pa.field("sequence", pa.string(), nullable=False),
        pa.field("origin_frame", pa.int32(), nullable=False),
        pa.field("step", pa.int32(), nullable=False),
        pa.field("frame", pa.int32(), nullable=False),
        pa.field("seconds", pa.float64(), nullable=False),
        pa.field("method", pa.string(), nullable=False),
        pa.field("range", pa.list_(pa.float32(), pixels), nullable=False),
        pa.field("mask", pa.list_(pa.bool_(), pixels), nullable=False),
    ]
    return make_schema(FORECASTS, FORECASTS_VERSION, fields, {RANGE_SPEC_KEY: spec_json.encode()})


forecasts_schema('{"height": 1, "width": 1}')  # registers the forecasts schema version as readable at import


def shard_name(index: int) -> str:
    """File name of shard ``index`` inside a forecast artifact."""
    return f"{SHARD_PREFIX}{index:05d}.parquet"


def shard_names(files: list[str]) -> list[str]:
    """The forecast shard files among an artifact's ``files``, in shard order."""
    return sorted(f for f in files if f.startswith(SHARD_PREFIX) and f.endswith(".parquet"))


def forecasts_table(
    spec_json: str,
    sequence: str,
    origin_frames: np.ndarray,
    steps: np.ndarray,
    frames: np.ndarray,
    seconds: np.ndarray,
    method: str,
    ranges: np.ndarray,
    masks: np.ndarray,
) -> pa.Table:
    """Build a forecasts table of R rows of one sequence and method.

    Shapes: origin_frames, steps, frames (R,) int; seconds (R,) float64 s; ranges (R,H,W) float32
    metres; masks (R,H,W) bool.
    """
    count = len(steps)
    ranges = np.asarray(ranges, np.float32).reshape(count, -1)
    masks = np.asarray(masks, bool).reshape(count, -1)
    columns = [
        pa.array([sequence] * count, pa.string()),
        pa.array(origin_frames, pa.int32()),
        pa.array(steps, pa.int32()),
        pa.array(frames, pa.int32()),
        pa.array(seconds, pa.float64()),
        pa.array([method] * count, pa.string()),
        pa.FixedSizeListArray.from_arrays(pa.array(ranges.reshape(-1), pa.float32()), ranges.shape[1]),
        pa.FixedSizeListArray.from_arrays(pa.array(masks.reshape(-1), pa.bool_()), masks.shape[1]),
    ]
    return pa.Table.from_arrays(columns, schema=forecasts_schema(spec_json))


def table_spec_json(schema: pa.Schema, source: str = "<forecasts>") -> str:
    """The range-map spec JSON of a forecasts schema; InputError naming ``source`` when missing."""
    meta = schema.metadata or {}
    if RANGE_SPEC_KEY not in meta:
        raise InputError(f"{source}: forecasts table has no range-map spec (spf2.range_spec metadata)")
    return meta[RANGE_SPEC_KEY].decode()


def forecasts_arrays(table: pa.Table, spec_json: str) -> dict[str, np.ndarray]:
    """Decode a forecasts table: sequence/method (R,) object, ints (R,), seconds (R,), range/mask (R,H,W)."""
    spec = json.loads(spec_json)
    height, width = int(spec["height"]), int(spec["width"])
    count = table.num_rows

    def values(name: str) -> np.ndarray:
        return table.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)

    return {
        "sequence": np.asarray(table.column("sequence").to_pylist(), dtype=object),
        "origin_frame": table.column("origin_frame").to_numpy(),
        "step": table.column("step").to_numpy(),
        "frame": table.column("frame").to_numpy(),
        "seconds": table.column("seconds").to_numpy(),
        "method": np.asarray(table.column("method").to_pylist(), dtype=object),
        "range": values("range").reshape(count, height, width),
        "mask": values("mask").astype(bool).reshape(count, height, width),
    }
