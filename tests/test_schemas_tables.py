"""The frames/points/boxes table builders: exact round trips, refused values, no pandas import."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from schemas.base import validate_table
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import boxes_table, frames_arrays, frames_table, points_table

SPEC = RangeMapSpec(name="2x3", height=2, width=3, elev_min_deg=-10.0, elev_max_deg=10.0)


def test_a_frames_table_gives_back_every_array_exactly():
    rng = np.random.default_rng(0)
    ranges = rng.uniform(1, 80, (3, 2, 3)).astype(np.float32)
    masks = rng.random((3, 2, 3)) > 0.5
    poses = rng.normal(size=(3, 4, 4))
    table = frames_table(SPEC, "drive_a", np.arange(3), np.array([0.0, 0.1, 0.2]), poses, ranges, masks,
                         np.array([5, 0, 7]))
    validate_table(table)
    arrays = frames_arrays(table)
    assert table.column("sequence").to_pylist() == ["drive_a"] * 3
    np.testing.assert_array_equal(arrays["range"], ranges)
    np.testing.assert_array_equal(arrays["mask"], masks)  # bit-packed in Arrow, bools again here
    np.testing.assert_array_equal(arrays["pose"], poses)
    assert arrays["frame"].tolist() == [0, 1, 2] and arrays["num_points"].tolist() == [5, 0, 7]


def test_points_and_boxes_tables_keep_values_names_and_categories():
    points = np.array([[1.5, -2.0, 0.25, 0.9], [3.0, 4.0, -1.0, 0.1]], np.float32)
    table = points_table("ñame", np.array([0, 4]), points)
    assert table.column("sequence").to_pylist() == ["ñame", "ñame"]
    assert table.column("frame").to_pylist() == [0, 4]
    np.testing.assert_array_equal(np.stack([table.column(c).to_numpy() for c in "xyz"], 1), points[:, :3])
    boxes = boxes_table("s", np.array([1, 2]), np.array([7, 2**40]), np.array(["Car", "Pedestrian"]),
                        np.arange(14.0).reshape(2, 7))
    assert boxes.column("category").to_pylist() == ["Car", "Pedestrian"]
    assert boxes.column("track_id").to_pylist() == [7, 2**40]
    assert boxes.column("yaw").to_pylist() == [6.0, 13.0] and boxes.column("score").to_pylist() == [1.0, 1.0]
    assert boxes_table("s", np.zeros(0, int), np.zeros(0, int), [], np.zeros((0, 7))).num_rows == 0


def test_integers_that_do_not_fit_or_are_not_integers_are_refused_not_wrapped():
    with pytest.raises(ValueError, match="int64 values from 0 to 2147483648 are not all int32"):
        points_table("s", np.array([0, 2**31]), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="float64 values from 0.5 to 0.5 are not all int32"):
        points_table("s", np.array([0.5]), np.zeros((1, 4)))
    assert points_table("s", np.array([3.0]), np.zeros((1, 4))).column("frame").to_pylist() == [3]


def test_building_the_tables_imports_no_pandas():
    """pa.array imports pandas on first use: 0.47 s in every fresh ingest worker."""
    code = (
        "import sys, numpy as np\n"
        "from schemas.rangemap_spec import RangeMapSpec\n"
        "from schemas.tables import boxes_table, frames_table, points_table\n"
        "spec = RangeMapSpec(name='2x3', height=2, width=3, elev_min_deg=-10.0, elev_max_deg=10.0)\n"
        "frames_table(spec, 's', np.arange(1), np.zeros(1), np.eye(4)[None], np.ones((1, 2, 3)),"
        " np.ones((1, 2, 3), bool), np.ones(1, int))\n"
        "points_table('s', np.zeros(2, int), np.zeros((2, 4)))\n"
        "boxes_table('s', np.zeros(1, int), np.zeros(1, int), ['Car'], np.zeros((1, 7)))\n"
        "print('pandas' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
