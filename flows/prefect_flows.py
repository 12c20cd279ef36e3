"""The Prefect flows: reproduce (flows.reproduce), the data-scaling study (flows.scaling) and
retraining (flows.retrain), each its pipeline run as Prefect task runs on a Dask cluster.

The only module of the flows that imports Prefect when it is imported: the commands first try the
cached rerun of a flow (``*_or_reuse``, no Prefect and no Dask) and import this module only when
something has to be built. ``retrain`` is also what ``spf2 retrain --cron`` serves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from prefect import flow

from flows import DEFAULT_PRESET, DEFAULT_REPORTS, PRODUCTION_ALIAS
from flows.reproduce import ReproduceConfig, publish_summary, resolve_setting, run_seeded
from flows.retrain import SUFFIX as RETRAIN_SUFFIX
from flows.retrain import publish_decision, retrain_pipeline
from flows.scaling import SUFFIX as SCALING_SUFFIX
from flows.scaling import scaling_pipeline
from stages.core.compute import dask_client
from stages.core.config import DEFAULT_STORE

T = TypeVar("T")


def on_dask(dask_address: str | None, pipeline: Callable[[str], T]) -> T:
    """``pipeline(address)`` on the Dask scheduler at ``dask_address``, or on a LocalCluster started for it."""
    with dask_client(dask_address) as client:
        return pipeline(dask_address or client.scheduler.address)


@flow(name="spf2-reproduce", log_prints=True)
def reproduce(
    preset: str = DEFAULT_PRESET,
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
) -> dict[str, object]:
    """Run the whole pipeline of ``preset`` (or of ``config`` when given, named ``preset``).

    Without ``raw_dir`` the preset's drives are simulated into ``<store>/_raw/<simulate preset>``;
    with it, the KITTI raw drives there (real or simulated) are used as they are.

    Returns the artifact versions of every stage and the report folder.
    """
    run = resolve_setting(preset, config, store, raw_dir, out_dir)
    return publish_summary(run, on_dask(dask_address, lambda address: run_seeded(run, nproc, address)))


@flow(name="spf2-scaling", log_prints=True)
def scaling(
    preset: str = DEFAULT_PRESET,
    drives: tuple[int, ...] = (2, 3),
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
) -> dict[str, object]:
    """Train on 2..n drives (SPFNet holds one of them out for validation), score on the fixed test drives."""
    run = resolve_setting(preset, config, store, raw_dir, out_dir, SCALING_SUFFIX)
    return on_dask(dask_address, lambda address: scaling_pipeline(run, drives, nproc, address))


@flow(name="spf2-retrain", log_prints=True)
def retrain(
    preset: str = DEFAULT_PRESET,
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    add_drives: int = 0,
    alias: str = PRODUCTION_ALIAS,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
) -> dict[str, object]:
    """Ingest new drives, retrain, maybe promote.

    ``add_drives`` > 0 simulates that many more drives first; a missing raw folder is simulated from
    the preset; an existing one (real drives) is only read.
    """
    run = resolve_setting(preset, config, store, raw_dir, out_dir, RETRAIN_SUFFIX)
    decision = on_dask(dask_address, lambda address: retrain_pipeline(run, add_drives, alias, nproc, address))
    return publish_decision(run, decision)
