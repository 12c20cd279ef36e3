"""Put simulated drives on disk in the KITTI raw layout, atomically.

    ROOT/DATE/calib_imu_to_velo.txt, calib_velo_to_cam.txt, calib_cam_to_cam.txt
    ROOT/DATE/DATE_drive_NNNN_sync/velodyne_points/{data/%010d.bin, timestamps.txt, timestamps_start.txt,
                                                    timestamps_end.txt}
    ROOT/DATE/DATE_drive_NNNN_sync/oxts/{data/%010d.txt, dataformat.txt, timestamps.txt}
    ROOT/DATE/DATE_drive_NNNN_sync/tracklet_labels.xml
    ROOT/SIMULATION.json   (the simulator parameters of the dataset, checked when drives are added)

A drive is written into a hidden temporary sibling folder and renamed into place, so a crash never leaves
a half drive; `sweep_temporary` removes the leftovers of crashed writers.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.kitti_tracklets import format_tracklets
from stages.simulate.config import SimulateParams
from stages.simulate.drive import Drive, simulate_drive
from stages.simulate.kitti_format import (
    OXTS_DATAFORMAT,
    calib_cam_to_cam,
    calib_imu_to_velo,
    calib_velo_to_cam,
    encode_scan,
    format_oxts,
    format_timestamps,
)

RECORD_NAME = "SIMULATION.json"
TEMP_PREFIX = ".tmp-"


def drive_folder_name(date: str, number: int) -> str:
    """KITTI raw folder name of drive `number`, e.g. `2011_09_26_drive_0001_sync`."""
    return f"{date}_drive_{number:04d}_sync"


def existing_drive_numbers(root: str | Path, date: str) -> list[int]:
    """Numbers of the complete drives under ROOT/DATE (sorted)."""
    folder = Path(root) / date
    pattern = re.compile(rf"^{re.escape(date)}_drive_(\d{{4}})_sync$")
    if not folder.is_dir():
        return []
    return sorted(int(m.group(1)) for p in folder.iterdir() if p.is_dir() and (m := pattern.match(p.name)))


def _write_text_atomic(path: Path, text: str) -> None:
    """Write a small text file through a temporary file and os.replace."""
    tmp = path.with_name(f"{TEMP_PREFIX}{uuid.uuid4().hex}-{path.name}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _recorded_params(record: Path, drives: int) -> dict:
    """The parameters in a dataset record, without `drives`, read through SimulateParams so that a record
    written before a field existed reads with that field's default (InputError if it is not valid)."""
    try:
        recorded = json.loads(record.read_text())
        recorded["drives"] = drives
        theirs = SimulateParams.model_validate(recorded).model_dump(mode="json")
    except (ValueError, TypeError) as exc:  # pydantic's ValidationError is a ValueError
        raise InputError(f"{record}: not a valid simulator record: {str(exc).splitlines()[0]}") from exc
    theirs.pop("drives")
    return theirs


def prepare_root(root: str | Path, params: SimulateParams) -> None:
    """Create ROOT/DATE with its calibration files and the dataset record, or check the existing record.

    Raises InputError when ROOT already holds drives simulated with other parameters (so a dataset never
    mixes presets or seeds); the drive count may differ.
    """
    root = Path(root)
    (root / params.date).mkdir(parents=True, exist_ok=True)
    record = root / RECORD_NAME
    mine = params.model_dump(mode="json")
    mine.pop("drives")
    if record.exists():
        theirs = _recorded_params(record, params.drives)
        if theirs != mine:
            differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise InputError(f"{record}: the raw folder was simulated with other parameters (fields {differ}); "
                             "use the same preset and seed to add drives, or another folder")
    else:
        _write_text_atomic(record, json.dumps(mine, indent=2, sort_keys=True) + "\n")
    for name, text in (("calib_imu_to_velo.txt", calib_imu_to_velo()), ("calib_velo_to_cam.txt", calib_velo_to_cam()),
                       ("calib_cam_to_cam.txt", calib_cam_to_cam())):
        path = root / params.date / name
        if not path.exists():
            _write_text_atomic(path, text)


def _write_scan(folder: Path, frame: int, points: np.ndarray) -> None:
    """velodyne_points/data/%010d.bin of one frame."""
    (folder / "velodyne_points" / "data" / f"{frame:010d}.bin").write_bytes(encode_scan(points))


def _write_metadata(drive: Drive, folder: Path, period_s: float) -> None:
    """Timestamps, oxts packets and their format, and the tracklets of a drive into `folder`."""
    velo, oxts = folder / "velodyne_points", folder / "oxts"
    (oxts / "data").mkdir(parents=True)
    for frame, packet in enumerate(drive.oxts):
        (oxts / "data" / f"{frame:010d}.txt").write_text(format_oxts(packet))
    times = drive.world.times
    (velo / "timestamps.txt").write_text(format_timestamps(drive.start, times))
    (velo / "timestamps_start.txt").write_text(format_timestamps(drive.start, times - period_s / 2))
    (velo / "timestamps_end.txt").write_text(format_timestamps(drive.start, times + period_s / 2))
    (oxts / "timestamps.txt").write_text(format_timestamps(drive.start, times))
    (oxts / "dataformat.txt").write_text(OXTS_DATAFORMAT)
    (folder / "tracklet_labels.xml").write_text(format_tracklets(drive.tracklets))


@contextlib.contextmanager
def _atomic_drive_folder(root: str | Path, params: SimulateParams, number: int) -> Iterator[Path]:
    """A temporary folder (with velodyne_points/data) renamed to ROOT/DATE/DATE_drive_NNNN_sync on success,
    removed on any failure; refuses to replace an existing drive."""
    parent = Path(root) / params.date
    final = parent / drive_folder_name(params.date, number)
    if final.exists():
        raise InputError(f"{final}: drive already exists; simulated drives are never overwritten")
    tmp = parent / f"{TEMP_PREFIX}{uuid.uuid4().hex}-{final.name}"
    (tmp / "velodyne_points" / "data").mkdir(parents=True)
    try:
        yield tmp
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_drive(drive: Drive, root: str | Path, params: SimulateParams) -> Path:
    """Write an in-memory drive as ROOT/DATE/DATE_drive_NNNN_sync atomically; returns the folder."""
    with _atomic_drive_folder(root, params, drive.world.number) as tmp:
        for frame, points in enumerate(drive.scans):
            _write_scan(tmp, frame, points)
        _write_metadata(drive, tmp, params.sensor.period_s)
    return Path(root) / params.date / drive_folder_name(params.date, drive.world.number)


def simulate_and_write_drive(params: SimulateParams, number: int, root: str | Path) -> Path:
    """Simulate drive `number` and stream it to ROOT/DATE/DATE_drive_NNNN_sync atomically (scans go to disk
    as they are rendered); the bytes equal `write_drive(simulate_drive(params, number), ...)`."""
    with _atomic_drive_folder(root, params, number) as tmp:
        drive = simulate_drive(params, number, on_scan=lambda frame, points: _write_scan(tmp, frame, points))
        _write_metadata(drive, tmp, params.sensor.period_s)
    return Path(root) / params.date / drive_folder_name(params.date, number)


def sweep_temporary(root: str | Path, date: str) -> list[Path]:
    """Remove temporary folders and files left by crashed writers under ROOT and ROOT/DATE; returns them."""
    swept = []
    for folder in (Path(root), Path(root) / date):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if p.name.startswith(TEMP_PREFIX):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
                swept.append(p)
    return swept

