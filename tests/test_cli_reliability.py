"""The reliability holes of issue 11, tried as a new user would: the real ``spf2`` in a subprocess."""

from __future__ import annotations

import json
import logging
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from pydantic import BaseModel
from real_data import REAL, require
from spf2_cli import one_line_error, run_spf2, start_spf2
from test_track_kitti import detection_lines, write_calib

from flows.cli import RunLineFormatter
from schemas.meta import ArtifactMeta
from stages.core.store import MANIFEST, ArtifactStore

SCANS = REAL / "kitti_odometry_scans"


def _wait_for(predicate, what: str, deadline_s: float = 300.0):
    """Poll ``predicate`` every 10 ms until it returns something truthy (a deadline, not a timing test)."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        found = predicate()
        if found:
            return found
        time.sleep(0.01)
    pytest.fail(f"gave up waiting for {what}")


def test_two_identical_ingests_at_once_both_succeed_with_one_artifact(tmp_path):
    """The second run starts while the first is building: it must not sweep the first's live folder."""
    require(SCANS)
    store = tmp_path / "store"
    args = ("ingest", "--source", "folder", "--path", SCANS, "--preset", "tiny-32x512", "--store", store)
    first = start_spf2(*args)
    try:
        _wait_for(lambda: [p for p in (store / "ingest").glob(".tmp-*") if p.is_dir()] if (store / "ingest").is_dir()
                  else [], "the first run's temporary build folder")
        os.killpg(first.pid, signal.SIGSTOP)  # the first run is frozen mid-build, alive
        second = run_spf2(*args)
    finally:
        os.killpg(first.pid, signal.SIGCONT)
    out, err = first.communicate(timeout=300)
    assert second.returncode == 0, second.stderr
    assert first.returncode == 0, err
    assert out.splitlines()[-1] == second.stdout.splitlines()[-1]
    assert len(ArtifactStore(str(store)).ls("ingest")) == 1
    assert sorted(p.name for p in (store / "ingest").iterdir()) == [a.version for a in ArtifactStore(str(store)).ls("ingest")]


class _Params(BaseModel):
    alpha: float = 1.0


class _RowsMeta(ArtifactMeta):
    rows: int


def _store_with(tmp_path: Path, count: int) -> list:
    """``count`` small artifacts in the store ``tmp_path/store``."""
    store = ArtifactStore(str(tmp_path / "store"))
    return [
        store.run_stage("report", "1", _Params(alpha=i), [], lambda w: (w.write_bytes("a.txt", b"A"),
                                                                       w.write_meta(_RowsMeta(rows=7))))
        for i in range(count)
    ]


def _edit_manifest(art, **changes) -> None:
    path = Path(art.path) / MANIFEST
    manifest = json.loads(path.read_text())
    for key, value in changes.items():
        manifest[key] = value
    path.write_text(json.dumps(manifest))


def test_verify_names_what_was_forged_added_or_deleted(tmp_path):
    params, meta, extra, deleted, intact = _store_with(tmp_path, 5)
    _edit_manifest(params, params={"alpha": 99.0})
    _edit_manifest(meta, meta={"rows": 1_000_000})
    (Path(extra.path) / "extra.bin").write_bytes(b"x")
    os.remove(Path(deleted.path) / "a.txt")
    root = str(tmp_path / "store")

    def verify(art):
        return run_spf2("artifacts", "show", art.version, "--verify", "--store", root)

    assert "is not the hash of the manifest's own params" in one_line_error(verify(params))
    assert "manifest fields ['meta'] were edited" in one_line_error(verify(meta))
    assert "file extra.bin is in the folder but not in the manifest" in one_line_error(verify(extra))
    assert f"file a.txt is missing ({deleted.path}/a.txt)" in one_line_error(verify(deleted))
    ok = verify(intact)
    assert ok.returncode == 0 and ok.stdout.splitlines()[-1].startswith(f"verified report/{intact.version}")


def test_ls_lists_the_rest_and_flags_a_truncated_manifest(tmp_path):
    broken, *rest = _store_with(tmp_path, 3)
    path = Path(broken.path) / MANIFEST
    path.write_bytes(path.read_bytes()[:40])
    result = run_spf2("artifacts", "ls", "--store", tmp_path / "store")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert {line.split()[1] for line in lines if "BROKEN" not in line} == {a.version for a in rest}
    [flag] = [line for line in lines if "BROKEN" in line]
    assert flag.split()[1] == broken.version and f"{path}: unreadable manifest" in flag
    shown = run_spf2("artifacts", "show", broken.version, "--store", tmp_path / "store")
    assert f"{path}: unreadable manifest" in one_line_error(shown)


def test_read_commands_never_create_a_store(tmp_path):
    typo = tmp_path / "dta"
    for args in (("ls",), ("show", "abc"), ("lineage", "abc")):
        line = one_line_error(run_spf2("artifacts", *args, "--store", typo))
        assert line == f"error: no artifact store at {typo} (the folder does not exist)"
    assert not typo.exists()


def test_a_text_file_renamed_bin_is_refused_naming_the_file(tmp_path):
    folder = tmp_path / "scans"
    folder.mkdir()
    text = ("This is a plain text file, not a LiDAR scan; it was renamed by mistake. " * 40)[:1600]
    (folder / "000000.bin").write_text(text)
    store = tmp_path / "store"
    result = run_spf2("ingest", "--source", "folder", "--path", folder, "--preset", "tiny-32x512", "--store", store)
    line = one_line_error(result)
    assert f"{folder / '000000.bin'}: " in line
    assert "a text file, not binary float32 points" in line
    assert not (store / "ingest").exists() or not any((store / "ingest").iterdir())


def _tracking_input(tmp_path: Path, lines_by_seq: dict[str, list[str]]) -> tuple[Path, Path]:
    det, calib = tmp_path / "det", tmp_path / "calib"
    det.mkdir()
    calib.mkdir()
    for seq, lines in lines_by_seq.items():
        (det / f"{seq}.txt").write_text("\n".join(lines) + "\n")
        write_calib(calib / f"{seq}.txt")
    return det, calib


def test_track_with_a_huge_frame_number_is_sparse(tmp_path):
    far = "100000000,2,100,150,200,220,0.9,1.5,1.6,3.9,-3.0,1.7,10.0,-1.57,-1.3"
    det, calib = _tracking_input(tmp_path, {"0000": [*detection_lines(4), far]})
    out = tmp_path / "out"
    result = run_spf2("track", "--detections", det, "--calib", calib, "--out", out, "--min-hits", "1",
                      timeout=120)
    assert result.returncode == 0, result.stderr
    frames = [int(line.split()[0]) for line in (out / "0000.txt").read_text().splitlines()]
    assert frames[-1] == 100_000_000 and max(frames[:-1]) == 4  # frames 0-3, one missed frame reported


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("3,2,100,150,200,220,0.9,1.5,1.6,3.9,1e30,1.7,10.0,-1.57,-1.3", "beyond the plausible range of 1000 m"),
        ("3,99,100,150,200,220,0.9,1.5,1.6,3.9,-3.0,1.7,10.0,-1.57,-1.3", "unknown type code 99"),
    ],
)
def test_track_refuses_implausible_detections_and_writes_nothing(tmp_path, row, message):
    """The first sequence is fine, the second has one bad line: no output folder appears at all."""
    det, calib = _tracking_input(tmp_path, {"0000": detection_lines(6), "0001": [*detection_lines(6), row]})
    out = tmp_path / "out"
    line = one_line_error(run_spf2("track", "--detections", det, "--calib", calib, "--out", out))
    assert line.startswith(f"error: {det / '0001.txt'}:13: ") and message in line
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")] == []


def test_check_range_uses_the_configured_limit():
    from stages.core.errors import InputError
    from stages.ingest.records import check_range

    points = np.array([[1500.0, 0.0, 0.0, 0.5], [3.0, 4.0, 0.0, 0.1]], np.float32)
    with pytest.raises(InputError, match="scan.bin: 1 of 2 points lie beyond the plausible range of 1000 m"):
        check_range(points, 1000.0, "scan.bin")
    assert check_range(points, 2000.0, "scan.bin") is points


def test_a_log_line_names_the_prefect_run_it_comes_from():
    def line(**extra: str) -> str:
        record = logging.LogRecord("prefect.task_runs", logging.INFO, __file__, 1, "Finished in state %s", ("Completed()",),
                                   None)
        record.__dict__.update(extra)
        return RunLineFormatter().format(record)

    assert line(task_run_name="train[tiny-ego on dataset 1a2b3c4d]") == (
        "INFO prefect.task_runs train[tiny-ego on dataset 1a2b3c4d]: Finished in state Completed()")
    assert line(flow_run_name="reproduce-tiny") == "INFO prefect.task_runs reproduce-tiny: Finished in state Completed()"
    assert line() == "INFO prefect.task_runs: Finished in state Completed()"
