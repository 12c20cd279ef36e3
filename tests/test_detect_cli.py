"""`spf2 detect` on bad input, in a subprocess: one line on stderr naming the file, exit 2, nothing written."""

import os
import subprocess
import sys
from pathlib import Path

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def spf2(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flows.cli", *args], check=False, cwd=REPO, capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def one_error_line(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def test_bad_input_is_one_line_naming_the_file(tmp_path: Path, scans: Path) -> None:
    store, out = str(tmp_path / "store"), tmp_path / "out"
    (tmp_path / "store").mkdir()
    empty = tmp_path / "empty"
    empty.mkdir()
    line = one_error_line(spf2("detect", "--model", "clustering", "--scans", str(empty), "--out", str(out),
                               "--store", store))
    assert str(empty) in line and "no scan files" in line
    (scans / "000001.bin").write_bytes(b"\x00" * 10)  # not a whole number of x y z i records
    line = one_error_line(spf2("detect", "--model", "clustering", "--scans", str(scans), "--out", str(out),
                               "--store", store))
    assert str(scans / "000001.bin") in line
    line = one_error_line(spf2("detect", "--model", "no-such-model", "--scans", str(scans), "--out", str(out),
                               "--store", store))
    assert "no-such-model" in line
    calib = tmp_path / "calib.txt"
    calib.write_text("P2: 1 0 0 0 0 1 0 0 0 0 1 0\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
    line = one_error_line(spf2("detect", "--model", "clustering", "--scans", str(scans), "--out", str(out),
                               "--calib", str(calib), "--store", store))
    assert str(calib) in line and "Tr_velo" in line
    line = one_error_line(spf2("detect", "--model", "clustering", "--scans", str(scans), "--out", str(out),
                               "--format", "kitti-object", "--store", store))
    assert "--calib" in line
    assert not out.exists()
