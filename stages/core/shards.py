"""Shards of windows over a dataset artifact, and Dask execution that writes one table per shard.

Shared by every stage that maps windows of a dataset to rows (the SPFNet forecast stage and the
baselines): a shard is a run of consecutive windows of one sequence, processed by one Dask task
that reads only the frames it needs; the driver writes each shard's table as it completes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pyarrow as pa

from stages.core.compute import each_result
from stages.core.datasets import DatasetView
from stages.core.errors import InputError
from stages.core.sequences import frames_table
from stages.core.store import ArtifactWriter
from stages.core.windows import Window, find_windows

if TYPE_CHECKING:
    from dask.distributed import Client


@dataclass(frozen=True)
class Shard:
    """Consecutive windows of one sequence artifact, written as one table."""

    index: int
    sequence_version: str
    windows: tuple[Window, ...]


def plan_shards(
    dataset: DatasetView, past: int, future: int, stride: int, shard_windows: int, max_gap_factor: float = 1.5
) -> list[Shard]:
    """Windows of every sequence, cut into shards of at most ``shard_windows`` windows."""
    shards: list[Shard] = []
    for sequence in dataset.sequences:
        table = frames_table(sequence, columns=["sequence", "frame", "timestamp"]).sort_by("frame")
        if table.num_rows == 0:
            continue
        name = table.column("sequence")[0].as_py()
        windows = find_windows(
            name,
            table.column("frame").to_numpy(),
            table.column("timestamp").to_numpy(),
            past,
            future,
            stride,
            max_gap_factor,
        )
        for start in range(0, len(windows), shard_windows):
            chunk = tuple(windows[start : start + shard_windows])
            shards.append(Shard(len(shards), sequence.version, chunk))
    if not shards:
        raise InputError(
            f"dataset {dataset.artifact.version}: no window of {past} past + {future} future frames in any sequence"
        )
    return shards


def shard_frame_rows(shard: Shard) -> tuple[int, int]:
    """First and last row (inclusive) of the frames table that the shard's windows touch."""
    return min(w.rows[0] for w in shard.windows), max(w.rows[-1] for w in shard.windows)


def write_shard_tables(
    writer: ArtifactWriter,
    client: Client,
    task: Callable[[Shard], pa.Table],
    shards: list[Shard],
    name_of: Callable[[int], str],
    desc: str,
) -> int:
    """Run ``task`` on every shard on Dask and write each result as ``name_of(shard.index)``.

    Returns the total number of rows written. Tables are written in completion order, so at most
    the finished-but-unwritten results are held in memory.
    """
    rows = 0
    for position, table in each_result(client, task, shards, desc):
        writer.write_table(name_of(shards[position].index), table)
        rows += table.num_rows
    return rows
