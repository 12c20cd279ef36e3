"""Simulate a dataset of drives on Dask: one task per missing drive, written straight into the raw folder."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from tqdm import tqdm

from stages.core.compute import dask_client
from stages.core.errors import InputError
from stages.core.store import ArtifactStore, check_may_build
from stages.simulate.config import SimulateParams
from stages.simulate.writer import (
    existing_drive_numbers,
    prepare_root,
    simulate_and_write_drive,
    sweep_temporary,
)

log = logging.getLogger(__name__)

RAW_FOLDER = "_raw"
"""Folder of a local store that holds simulated raw drives (names starting with ``_`` are no stage)."""


def raw_drives_dir(store_uri: str, preset: str) -> str:
    """Where the simulated drives of simulate preset ``preset`` live by default: ``<store>/_raw/<preset>``.

    Only a local store has such a folder (the simulator writes local files); InputError otherwise.
    """
    store = ArtifactStore(store_uri)
    if not store.is_local:
        raise InputError(f"store {store_uri}: a non-local store needs an explicit raw folder (--raw-dir)")
    return os.path.join(store.root, RAW_FOLDER, preset)


def drive_count(out_dir: str | Path, date: str, at_least: int = 0, add: int = 0) -> int:
    """How many drives OUT_DIR should hold: its last complete drive of ``date`` or ``at_least``,
    whichever is larger, plus ``add`` new ones (the ``drives`` of the SimulateParams to run)."""
    return max([at_least, *existing_drive_numbers(out_dir, date)]) + add


def simulate_and_write(params: SimulateParams, number: int, out_dir: str) -> str:
    """One Dask task: simulate drive `number` and write it atomically; returns its folder."""
    return str(simulate_and_write_drive(params, number, out_dir))


def run_simulate(params: SimulateParams, out_dir: str, dask_address: str | None = None,
                 n_workers: int | None = None, processes: bool = True) -> list[str]:
    """Make OUT_DIR hold drives 1..params.drives of the dataset, simulating only the missing ones.

    Existing drives are never touched, so raising `params.drives` adds drives (drive n's content depends
    only on the base seed and n). Drives are simulated in parallel on Dask: the scheduler at `dask_address`,
    or a LocalCluster of `n_workers` (default: one per core; `processes=False` for threads).

    Returns the folders of the drives written by this call, in drive order.
    """
    prepare_root(out_dir, params)
    for path in sweep_temporary(out_dir, params.date):
        log.warning("removed the leftover of an interrupted write: %s", path)
    have = set(existing_drive_numbers(out_dir, params.date))
    missing = [n for n in range(1, params.drives + 1) if n not in have]
    if not missing:
        return []
    check_may_build(f"simulated drives {missing} of {out_dir}")
    workers = n_workers or min(len(missing), os.cpu_count() or 1)
    from dask.distributed import as_completed

    written: dict[int, str] = {}
    with dask_client(dask_address, n_workers=workers, processes=processes) as client:
        futures = {client.submit(simulate_and_write, params, n, str(Path(out_dir)), pure=False): n for n in missing}
        for future in tqdm(as_completed(futures), total=len(futures), desc=f"simulate {params.preset}", unit="drive"):
            written[futures[future]] = future.result()
    return [written[n] for n in sorted(written)]
