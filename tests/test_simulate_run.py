"""Dataset generation on Dask: presets, adding drives without touching existing ones, the CLI."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import typer
from dask.distributed import LocalCluster
from typer.testing import CliRunner

from flows.commands import simulate as simulate_command
from stages.core.errors import InputError
from stages.simulate.config import PRESETS, SENSOR_PROFILES, preset_params
from stages.simulate.drive import simulate_drive
from stages.simulate.stage import drive_count, raw_drives_dir, run_simulate
from stages.simulate.writer import existing_drive_numbers, write_drive


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _small(drives: int, seed: int = 0):
    return preset_params("tiny", seed).model_copy(update={"frames_per_drive": 6, "drives": drives})


def test_presets():
    assert set(PRESETS) == {"tiny", "kitti-like", "nuscenes-like", "bench-world"}
    tiny = preset_params("tiny")
    assert tiny.sensor == SENSOR_PROFILES["tiny"] and tiny.drives == 3 and tiny.frames_per_drive == 60
    assert tiny.sensor.num_lasers == 32 and tiny.sensor.azimuth_steps == 512 and tiny.sensor.max_range == 80.0
    assert PRESETS["kitti-like"].sensor.name == "hdl64" and PRESETS["kitti-like"].sensor.rate_hz == 10.0
    hdl32 = PRESETS["nuscenes-like"].sensor
    assert hdl32.rate_hz == 20.0 and hdl32.keyframe_interval * hdl32.period_s == pytest.approx(0.5)
    assert preset_params("tiny", seed=5).seed == 5
    with pytest.raises(InputError, match="unknown simulate preset 'kitti'"):
        preset_params("kitti")


def test_adding_drives_leaves_existing_ones_untouched(tmp_path):
    out = tmp_path / "raw"
    written = run_simulate(_small(2), str(out), n_workers=2, processes=False)
    assert [Path(p).name for p in written] == ["2030_01_01_drive_0001_sync", "2030_01_01_drive_0002_sync"]
    before = {p: _digest(Path(p)) for p in written}
    mtimes = {p: Path(p).stat().st_mtime_ns for p in written}
    assert run_simulate(_small(2), str(out), n_workers=1, processes=False) == []  # nothing missing
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        added = run_simulate(_small(3), str(out), dask_address=cluster.scheduler_address)
    assert [Path(p).name for p in added] == ["2030_01_01_drive_0003_sync"]
    assert {p: _digest(Path(p)) for p in written} == before
    assert {p: Path(p).stat().st_mtime_ns for p in written} == mtimes
    assert existing_drive_numbers(out, "2030_01_01") == [1, 2, 3]
    # drive 3 is the same whether it was added later or generated with the others
    alone = tmp_path / "alone"
    alone.mkdir()
    params = _small(3)
    (alone / params.date).mkdir()
    reference = write_drive(simulate_drive(params, 3), alone, params)
    assert _digest(reference) == _digest(Path(added[0]))
    with pytest.raises(InputError, match="other parameters"):
        run_simulate(_small(4, seed=9), str(out), n_workers=1, processes=False)
    # the drive count to simulate next: the last drive or a floor, whichever is larger, plus the new ones
    assert drive_count(out, "2030_01_01") == 3
    assert drive_count(out, "2030_01_01", at_least=5) == 5
    assert drive_count(out, "2030_01_01", at_least=2, add=2) == 5
    assert drive_count(tmp_path / "none", "2030_01_01", add=2) == 2
    assert drive_count(tmp_path / "none", "2030_01_01", at_least=3, add=1) == 4


def test_simulated_drives_of_a_store_live_under_its_raw_folder(tmp_path):
    assert raw_drives_dir(str(tmp_path / "store"), "tiny") == str(tmp_path / "store" / "_raw" / "tiny")
    with pytest.raises(InputError, match="memory://spf2: a non-local store needs an explicit raw folder"):
        raw_drives_dir("memory://spf2", "tiny")


def test_cli_adds_drives_and_prints_the_folder(tmp_path):
    app = typer.Typer()
    simulate_command.register(app)

    @app.callback()
    def main() -> None:
        """Test harness."""

    out = tmp_path / "raw"
    result = CliRunner().invoke(app, ["simulate", "--preset", "tiny", "--out", str(out), "--drives", "1"])
    assert result.exit_code == 0, result.output
    assert result.output.strip().splitlines()[-1] == str(out)
    assert existing_drive_numbers(out, "2030_01_01") == [1]
    frames = list((out / "2030_01_01" / "2030_01_01_drive_0001_sync" / "velodyne_points" / "data").iterdir())
    assert len(frames) == 60
