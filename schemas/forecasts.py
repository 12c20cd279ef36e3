"""The ``forecasts`` table: predicted future range maps of every method (SPFNet and the baselines).

One row per (sequence, origin frame, step, method): the range map and valid mask predicted for the
frame ``step`` frames after the origin (the last past frame of the window), in the sensor frame of
that future frame. The range-map geometry is the table's ``spf2.range_spec`` metadata (the
dataset's RangeMapSpec as JSON, read back with ``schemas.tables.spec_of``), so every forecast can be
turned back into points with one function.
A forecast artifact holds the table in shards ``forecasts-<k>.parquet``.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from schemas.base import make_schema
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import RANGE_SPEC_KEY, REGISTRATION_SPEC, spec_of

FORECASTS = "forecasts"
FORECASTS_VERSION = 1
SHARD_PREFIX = "forecasts-"


def forecasts_schema(spec: RangeMapSpec) -> pa.Schema:
    """Schema of a forecasts table whose range maps follow ``spec`` (stored as its JSON).

    Columns: sequence; origin_frame (last past frame index); step (1..N); frame (index of the
    forecast frame); seconds (timestamp of ``frame`` minus that of the origin, s); method; range
    (H*W float32 row-major, metres, 0 = empty); mask (H*W bool, True = a point).
    """
    pixels = spec.height * spec.width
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
    return make_schema(FORECASTS, FORECASTS_VERSION, fields, {RANGE_SPEC_KEY: spec.model_dump_json().encode()})


forecasts_schema(REGISTRATION_SPEC)  # registers the forecasts schema version as readable at import


def shard_name(index: int) -> str:
    """File name of shard ``index`` inside a forecast artifact."""
    return f"{SHARD_PREFIX}{index:05d}.parquet"


def shard_names(files: list[str]) -> list[str]:
    """The forecast shard files among an artifact's ``files``, in shard order."""
    return sorted(f for f in files if f.startswith(SHARD_PREFIX) and f.endswith(".parquet"))


def forecasts_table(
    spec: RangeMapSpec,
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
    return pa.Table.from_arrays(columns, schema=forecasts_schema(spec))


def forecasts_arrays(table: pa.Table, source: str = "<forecasts>") -> dict[str, np.ndarray]:
    """Decode a forecasts table (`decode_forecasts`) on the grid of its own range-map spec (InputError
    naming ``source`` if absent)."""
    return decode_forecasts(table, spec_of(table.schema, source))


def decode_forecasts(table: pa.Table, spec: RangeMapSpec) -> dict[str, np.ndarray]:
    """Decode a forecasts table whose range maps follow ``spec``: sequence/method (R,) object, ints (R,),
    seconds (R,) s, range (R,H,W) float32 metres, mask (R,H,W) bool."""
    height, width = spec.height, spec.width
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
