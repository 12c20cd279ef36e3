"""`discover(source, path)`: the readers of every sequence under a folder, for each supported raw format."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from stages.core.errors import InputError
from stages.ingest.folder import discover_folder
from stages.ingest.kitti_odometry import discover_kitti_odometry
from stages.ingest.kitti_raw import discover_kitti_raw
from stages.ingest.nuscenes import discover_nuscenes
from stages.ingest.records import SequenceReader

DISCOVERERS: dict[str, Callable[[Path], list[SequenceReader]]] = {
    "kitti-raw": discover_kitti_raw,
    "kitti-odometry": discover_kitti_odometry,
    "nuscenes": discover_nuscenes,
    "folder": discover_folder,
}
"""Source name -> function listing that source's sequences under a root folder."""
SOURCES_WITH_BOXES = ("kitti-raw", "nuscenes")
"""The sources whose readers return ground-truth boxes (KITTI raw tracklets, nuScenes annotations); the others
(KITTI odometry, a folder of scans) carry none."""


def discover(source: str, path: str | Path) -> list[SequenceReader]:
    """Readers for every sequence of `source` under `path`, sorted by name; InputError for an unknown source."""
    try:
        find = DISCOVERERS[source]
    except KeyError:
        raise InputError(f"unknown source {source!r}; known sources: {', '.join(DISCOVERERS)}") from None
    readers = find(Path(path))
    names = [r.name for r in readers]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{path}: several {source} sequences share the names {duplicates}")
    return sorted(readers, key=lambda r: r.name)
