"""The real ``spf2`` command line on bad input: one ``error:`` line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import subprocess
import sys
import typing

import numpy as np
import pyarrow.parquet as pq
import pytest
from pydantic import BaseModel, Field, ValidationError
from spf2_cli import cli_env, one_line_error, run_spf2

from flows.cli import error_line
from flows.commands.ingest import SOURCES
from schemas.trajectories import trajectories_table
from stages.ingest.stage import Source


def _trajectories(path, samples: list[str], modes: bool) -> str:
    """A two-step trajectory table with one track per sample, written to ``path``."""
    rows = [(s, step) for s in samples for step in (1, 2)]
    names = [s for s, _ in rows]
    steps = np.array([k for _, k in rows])
    xy = np.c_[steps.astype(float), np.zeros(len(rows))]
    table = trajectories_table(
        2, names, np.ones(len(rows), np.int64), steps, xy, modes=np.zeros(len(rows), np.int64) if modes else None
    )
    pq.write_table(table, path)
    return str(path)


def test_num_recalls_zero_is_one_line_naming_the_option(tmp_path):
    gt = _trajectories(tmp_path / "gt.parquet", ["s1"], modes=False)
    pred = _trajectories(tmp_path / "cv.parquet", ["s1"], modes=True)
    result = run_spf2("evaluate", "trajectories", "--gt", gt, "--pred", f"cv={pred}",
                      "--out", tmp_path / "r.json", "--num-recalls", "0")
    line = one_line_error(result)
    assert "num_recalls (--num-recalls)" in line and "greater than or equal to 1" in line and "(got 0)" in line
    assert not (tmp_path / "r.json").exists()


def test_disjoint_samples_are_an_error_naming_them(tmp_path):
    gt = _trajectories(tmp_path / "gt.parquet", ["scene-a", "scene-b"], modes=False)
    pred = _trajectories(tmp_path / "cv.parquet", ["other-1"], modes=True)
    result = run_spf2("evaluate", "trajectories", "--gt", gt, "--pred", f"cv={pred}", "--out", tmp_path / "r.json")
    line = one_line_error(result)
    assert "cv.parquet: no predicted sample is a ground-truth sample" in line
    assert "'other-1'" in line and "'scene-a', 'scene-b'" in line


def test_unknown_source_lists_the_known_ones_and_debug_shows_the_traceback(tmp_path):
    args = ("ingest", "--source", "kity", "--path", tmp_path, "--store", tmp_path / "store")
    line = one_line_error(run_spf2(*args))
    assert line == "error: --source: unknown source 'kity'; known sources: kitti-raw, kitti-odometry, nuscenes, folder"
    for debug in (run_spf2("--debug", *args), run_spf2(*args, SPF2_DEBUG="1")):
        assert debug.returncode == 1 and "Traceback" in debug.stderr and "InputError" in debug.stderr
    assert not (tmp_path / "store").exists()


def test_the_cli_sources_are_the_stage_sources():
    assert SOURCES == typing.get_args(Source)


class _Limits(BaseModel):
    num_recalls: int = Field(ge=1)
    name: str


def test_error_line_names_every_field_and_its_option():
    try:
        _Limits(num_recalls=0, name=3)
    except ValidationError as exc:
        line = error_line(exc, {"--num-recalls"})
    assert line == (
        "error: invalid _Limits: num_recalls (--num-recalls): Input should be greater than or equal to 1 (got 0); "
        "name: Input should be a valid string (got 3)"
    )
    assert error_line(FileNotFoundError(2, "No such file or directory", "/x/y.txt")) == (
        "error: /x/y.txt: No such file or directory"
    )


def test_the_command_line_starts_without_the_heavy_libraries():
    """`spf2 --help` and a cache hit must not pay for torch, Dask, Prefect, scipy or pandas at start-up."""
    heavy = ("torch", "dask", "distributed", "prefect", "scipy", "pandas", "motmetrics", "open3d", "matplotlib", "numba")
    code = f"import sys, flows.cli; print(','.join(m for m in {heavy!r} if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                            env=cli_env())
    assert result.stdout.strip() == ""


def test_the_cli_baselines_are_the_stage_baselines():
    from flows.commands.baseline import BASELINES
    from stages.baselines.methods import METHODS

    assert BASELINES == METHODS


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("scaling", "--drives", "2,x"), "expected comma-separated drive counts such as 2,3, got '2,x'"),
        (("train", "--dataset", "abc", "--preset", "nope"), "unknown training preset 'nope'"),
        (("simulate", "--preset", "nope", "--out", "{tmp}/raw"), "unknown simulate preset 'nope'"),
        (("reproduce", "--preset", "nope", "--store", "{tmp}/store"), "unknown reproduce preset 'nope'"),
        (("forecast", "--model", "abc", "--dataset", "def", "--store", "{tmp}"), "no artifact or alias 'abc'"),
        (("track", "--detections", "{tmp}/none", "--calib", "{tmp}", "--out", "{tmp}/out"),
         "{tmp}/none: detections folder not found"),
    ],
)
def test_readme_commands_on_bad_input_print_no_traceback(tmp_path, args, message):
    result = run_spf2(*(a.format(tmp=tmp_path) for a in args))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert message.format(tmp=tmp_path) in result.stderr
