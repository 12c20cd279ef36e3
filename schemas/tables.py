"""Arrow schemas of the ingest tables: ``frames``, ``points`` and ``boxes``.

Coordinates are metres in the sensor frame of each scan; ``pose`` maps sensor to world as a
row-major 4x4 matrix. A frames table carries its range-map spec (RangeMapSpec JSON) in the schema
metadata.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pyarrow as pa
from pydantic import ValidationError

from schemas.base import make_schema
from schemas.errors import InputError
from schemas.rangemap_spec import RangeMapSpec

FRAMES_VERSION = 1
POINTS_VERSION = 1
BOXES_VERSION = 1
RANGE_SPEC_KEY = b"spf2.range_spec"


def frames_schema(spec: RangeMapSpec) -> pa.Schema:
    """Schema of a frames table whose range maps follow ``spec`` (stored as its JSON).

    The range and mask columns hold H*W values each, row-major (row 0 = highest elevation bin,
    column 0 = azimuth bin at +180 deg, see stages.geometry.rangemap).
    """
    pixels = spec.height * spec.width
    fields = [
        pa.field("sequence", pa.string(), nullable=False),
        pa.field("frame", pa.int32(), nullable=False),
        pa.field("timestamp", pa.float64(), nullable=False),
        pa.field("pose", pa.list_(pa.float64(), 16), nullable=False),
        pa.field("range", pa.list_(pa.float32(), pixels), nullable=False),
        pa.field("mask", pa.list_(pa.bool_(), pixels), nullable=False),
        pa.field("num_points", pa.int32(), nullable=False),
    ]
    return make_schema("frames", FRAMES_VERSION, fields, {RANGE_SPEC_KEY: spec.model_dump_json().encode()})


def spec_of(schema: pa.Schema, source: str = "<table>") -> RangeMapSpec:
    """The range-map spec a frames or forecasts ``schema`` carries; InputError naming ``source`` if absent."""
    meta = schema.metadata or {}
    if RANGE_SPEC_KEY not in meta:
        raise InputError(f"{source}: table has no range-map spec in its schema metadata (spf2.range_spec)")
    try:
        return RangeMapSpec.model_validate_json(meta[RANGE_SPEC_KEY])
    except ValidationError as exc:
        raise InputError(f"{source}: bad range-map spec in its schema metadata: {exc.errors()[0]['msg']}") from None


REGISTRATION_SPEC = RangeMapSpec(name="1x1", height=1, width=1, elev_min_deg=-1.0, elev_max_deg=1.0)
"""A 1 x 1 spec used only to register the range-map table schemas' versions at import."""
frames_schema(REGISTRATION_SPEC)


POINTS = make_schema(
    "points",
    POINTS_VERSION,
    [
        pa.field("sequence", pa.string(), nullable=False),
        pa.field("frame", pa.int32(), nullable=False),
        pa.field("x", pa.float32(), nullable=False),
        pa.field("y", pa.float32(), nullable=False),
        pa.field("z", pa.float32(), nullable=False),
        pa.field("intensity", pa.float32(), nullable=False),
    ],
)

BOXES = make_schema(
    "boxes",
    BOXES_VERSION,
    [
        pa.field("sequence", pa.string(), nullable=False),
        pa.field("frame", pa.int32(), nullable=False),
        pa.field("track_id", pa.int64(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        *[pa.field(name, pa.float64(), nullable=False) for name in ("x", "y", "z", "l", "w", "h", "yaw")],
        pa.field("score", pa.float32(), nullable=False),
    ],
)


# The builders below wrap numpy buffers with `pa.Array.from_buffers` instead of calling `pa.array`:
# `pa.array` imports pandas on its first call (to ask whether its argument is a pandas object), which
# cost every fresh ingest worker 0.47 s; from buffers, a contiguous array is also taken without a copy.


def _numeric(values: np.ndarray, dtype: type[np.generic]) -> pa.Array:
    """(R,) values -> Arrow array of ``dtype`` (numeric or bool), no nulls.

    ValueError when integers are expected and a value does not convert exactly (numpy's cast would
    truncate 0.5 or wrap 2**31 silently; whole floats such as 3.0 are taken, as pyarrow's safe cast does).
    """
    values = np.asarray(values)
    flat = np.ascontiguousarray(values, dtype).reshape(-1)
    exact = np.can_cast(values.dtype, dtype) or not np.issubdtype(dtype, np.integer)
    if not exact and not np.array_equal(flat, values.reshape(-1)):
        raise ValueError(f"{values.dtype} values from {values.min()} to {values.max()} are not all {np.dtype(dtype)}")
    if flat.dtype == np.bool_:
        return pa.Array.from_buffers(pa.bool_(), len(flat), [None, pa.py_buffer(np.packbits(flat, bitorder="little"))])
    return pa.Array.from_buffers(pa.from_numpy_dtype(flat.dtype), len(flat), [None, pa.py_buffer(flat)])


def _string_array(data: bytes, offsets: np.ndarray) -> pa.StringArray:
    """UTF-8 ``data`` cut at ``offsets`` ((R+1,) byte positions, from 0 to len(data)) -> R strings."""
    if offsets[-1] > np.iinfo(np.int32).max:
        raise ValueError(f"{offsets[-1]} bytes of strings exceed one Arrow string array (2 GiB); write in chunks")
    return pa.Array.from_buffers(
        pa.string(), len(offsets) - 1, [None, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(data)]
    )


def _strings(texts: Iterable[str]) -> pa.StringArray:
    """Python (or numpy) strings -> Arrow string array."""
    encoded = [text.encode() for text in texts]
    offsets = np.zeros(len(encoded) + 1, np.int64)
    np.cumsum([len(e) for e in encoded], out=offsets[1:])
    return _string_array(b"".join(encoded), offsets)


def repeated_strings(text: str, count: int) -> pa.StringArray:
    """``text`` ``count`` times -> Arrow string array (a sequence name on every row)."""
    encoded = text.encode()
    if len(encoded) * count > np.iinfo(np.int32).max:
        raise ValueError(f"{count} copies of {text!r} exceed one Arrow string array (2 GiB); write in chunks")
    return pa.repeat(_string_array(encoded, np.array([0, len(encoded)]))[0], count)


def _fixed_list(values: np.ndarray, dtype: type[np.generic]) -> pa.FixedSizeListArray:
    """(R, C) array -> fixed-size list array of R rows of C values of ``dtype``."""
    return pa.FixedSizeListArray.from_arrays(_numeric(values, dtype), values.shape[1])


def frames_table(
    spec: RangeMapSpec,
    sequence: str,
    frames: np.ndarray,
    timestamps: np.ndarray,
    poses: np.ndarray,
    ranges: np.ndarray,
    masks: np.ndarray,
    num_points: np.ndarray,
) -> pa.Table:
    """Build a frames table. Shapes: frames (F,), timestamps (F,) s, poses (F,4,4), ranges/masks (F,H,W)."""
    count = len(frames)
    schema = frames_schema(spec)
    columns = [
        repeated_strings(sequence, count),
        _numeric(frames, np.int32),
        _numeric(timestamps, np.float64),
        _fixed_list(np.asarray(poses).reshape(count, 16), np.float64),
        _fixed_list(np.asarray(ranges).reshape(count, -1), np.float32),
        _fixed_list(np.asarray(masks).reshape(count, -1), np.bool_),
        _numeric(num_points, np.int32),
    ]
    return pa.Table.from_arrays(columns, schema=schema)


def points_table(sequence: str, frames: np.ndarray, points: np.ndarray) -> pa.Table:
    """Build a points table. Shapes: frames (K,) frame index per point, points (K,4) x y z intensity."""
    by_column = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 4).T)  # (4, K), one copy
    columns = [
        repeated_strings(sequence, len(frames)),
        _numeric(frames, np.int32),
        *[_numeric(values, np.float32) for values in by_column],
    ]
    return pa.Table.from_arrays(columns, schema=POINTS)


def boxes_table(
    sequence: str,
    frames: np.ndarray,
    track_ids: np.ndarray,
    categories: list[str] | np.ndarray,
    boxes: np.ndarray,
    scores: np.ndarray | None = None,
) -> pa.Table:
    """Build a boxes table. Shapes: frames/track_ids (B,), boxes (B,7) x y z l w h yaw, scores (B,)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    count = len(boxes)
    scores = np.ones(count, np.float32) if scores is None else np.asarray(scores, np.float32)
    columns = [
        repeated_strings(sequence, count),
        _numeric(frames, np.int32),
        _numeric(track_ids, np.int64),
        _strings(categories),
        *[_numeric(boxes[:, i], np.float64) for i in range(7)],
        _numeric(scores, np.float32),
    ]
    return pa.Table.from_arrays(columns, schema=BOXES)


def frames_arrays(table: pa.Table) -> dict[str, np.ndarray]:
    """Decode a frames table into arrays: frame (F,), timestamp (F,), pose (F,4,4), range/mask (F,H,W)."""
    spec = spec_of(table.schema, "frames table")
    height, width = spec.height, spec.width
    count = table.num_rows

    def values(name: str) -> np.ndarray:
        return table.column(name).combine_chunks().flatten().to_numpy(zero_copy_only=False)

    return {
        "frame": table.column("frame").to_numpy(),
        "timestamp": table.column("timestamp").to_numpy(),
        "pose": values("pose").reshape(count, 4, 4),
        "range": values("range").reshape(count, height, width),
        "mask": values("mask").astype(bool).reshape(count, height, width),
        "num_points": table.column("num_points").to_numpy(),
    }
