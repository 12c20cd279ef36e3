"""The three flows as data, and the one way every adapter runs them.

A flow (:class:`FlowDefinition`) is a name, the suffix of its report folder, its pipeline (the stage calls,
each through ``call(task, *args)``) and how its result is published (written to the report folder). Three
adapters run the same pipeline: :func:`run_or_reuse` first tries it with every stage body called under
``cache_only`` (:func:`cached`: no Prefect, no Dask) and otherwise hands it to the Prefect flow of the same
name (``flows.prefect_flows``, which calls :func:`run_on_dask`), and ``spf2 graph`` plans it
(``flows.graph.plan_flow``). This is the one module that knows which pipeline function a flow runs; the
flows' shared parameters (preset, config, store, raw_dir, out_dir, nproc, dask_address) and its own
(:attr:`FlowDefinition.options`) are named here once for the cached path, the Prefect flows keep their
explicit signatures (Prefect validates a run's parameters against them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from flows import DEFAULT_PRESET, DEFAULT_REPORTS
from flows.reproduce import ReproduceConfig, RunSetting, publish_summary, resolve_setting, run_seeded
from flows.retrain import SUFFIX as RETRAIN_SUFFIX
from flows.retrain import publish_decision, retrain_pipeline
from flows.scaling import SUFFIX as SCALING_SUFFIX
from flows.scaling import scaling_pipeline
from flows.tasks import as_prefect_task, cached_result
from stages.core.compute import dask_client
from stages.core.config import DEFAULT_STORE
from stages.core.errors import InputError

DEFAULT_DRIVES = (2, 3)
"""Training-set sizes of a scaling study when none are given."""


def reproduce_pipeline(run: RunSetting, nproc: int, address: str | None, call: Callable[..., Any]) -> dict[str, object]:
    """The reproduce flow: every seed of the setting, then the front page over them (flows.reproduce.run_seeded)."""
    return run_seeded(run, nproc, address, call)


def scaling_study(
    run: RunSetting, nproc: int, address: str | None, call: Callable[..., Any], drives: tuple[int, ...] = DEFAULT_DRIVES,
    seeds: int | None = None, labelled_drives: int | None = None,
) -> dict[str, object]:
    """The data-scaling study over the training-set sizes ``drives`` (flows.scaling.scaling_pipeline)."""
    return scaling_pipeline(run, drives, seeds, labelled_drives, nproc, address, call)


def retraining(
    run: RunSetting, nproc: int, address: str | None, call: Callable[..., Any], add_drives: int = 0,
    alias: str | None = None, labelled_drives: int | None = None,
) -> dict[str, object]:
    """One retraining of the pipeline and its promotion decision (flows.retrain.retrain_pipeline)."""
    return retrain_pipeline(run, add_drives, alias, labelled_drives, nproc, address, call)


def as_it_is(run: RunSetting, result: dict[str, object]) -> dict[str, object]:
    """A result its pipeline already wrote to the report folder (the scaling study's report stage does)."""
    return result


@dataclass(frozen=True)
class FlowDefinition:
    """One flow (``FLOWS[name]``): its report folder ``<out_dir>/<preset><suffix>``, its pipeline and its
    publishing; its Prefect flow is ``flows.prefect_flows.<name>``."""

    suffix: str
    pipeline: Callable[..., dict[str, object]]
    """``pipeline(run, nproc, address, call, **options)`` -> the flow's result."""
    publish: Callable[[RunSetting, dict[str, object]], dict[str, object]]
    """``publish(run, result)`` -> what the flow returns, written to its report folder."""
    options: tuple[str, ...]
    """The flow's own parameters, beyond the shared ones."""


FLOWS: dict[str, FlowDefinition] = {
    "reproduce": FlowDefinition("", reproduce_pipeline, publish_summary, ()),
    "scaling": FlowDefinition(SCALING_SUFFIX, scaling_study, as_it_is, ("drives", "seeds", "labelled_drives")),
    "retrain": FlowDefinition(RETRAIN_SUFFIX, retraining, publish_decision, ("add_drives", "alias", "labelled_drives")),
}


def definition_of(flow: str) -> FlowDefinition:
    """The flow named ``flow``; InputError naming the known ones otherwise."""
    if flow not in FLOWS:
        raise InputError(f"unknown flow {flow!r}; known: {', '.join(FLOWS)}")
    return FLOWS[flow]


def cached(
    flow: str, preset: str = DEFAULT_PRESET, config: ReproduceConfig | None = None, store: str = DEFAULT_STORE,
    raw_dir: str | None = None, out_dir: str = DEFAULT_REPORTS, **options: Any,
) -> dict[str, object] | None:
    """What ``flow`` returns when every artifact of its run is already in the store, else None.

    Each stage body runs as a plain function under ``cache_only`` (:func:`flows.tasks.cached_result`): no
    Prefect server, no Dask cluster, nothing built (report files are exported again).
    """
    definition = definition_of(flow)
    run = resolve_setting(preset, config, store, raw_dir, out_dir, definition.suffix, builds=False)
    result = cached_result(lambda call: definition.pipeline(run, 1, None, call, **options))
    return None if result is None else definition.publish(run, result)


def run_or_reuse(flow: str, nproc: int = 1, dask_address: str | None = None, **parameters: Any) -> dict[str, object]:
    """Run ``flow`` (``reproduce``, ``scaling`` or ``retrain``) with ``parameters``: at once without Prefect or
    Dask when everything is cached (:func:`cached`), else as its Prefect flow (flows.prefect_flows)."""
    found = cached(flow, **parameters)
    if found is not None:
        return found
    from flows import prefect_flows

    return getattr(prefect_flows, flow)(**parameters, nproc=nproc, dask_address=dask_address)


def run_on_dask(
    flow: str, preset: str, config: ReproduceConfig | None, store: str, raw_dir: str | None, out_dir: str,
    nproc: int, dask_address: str | None, **options: Any,
) -> tuple[RunSetting, dict[str, object]]:
    """(the run's setting, ``flow``'s published result): its pipeline's stages as Prefect task runs, the
    data-parallel ones on the Dask scheduler at ``dask_address`` or on a LocalCluster started for the run."""
    definition = definition_of(flow)
    run = resolve_setting(preset, config, store, raw_dir, out_dir, definition.suffix)
    with dask_client(dask_address) as client:
        address = dask_address or client.scheduler.address
        result = definition.pipeline(run, nproc, address, as_prefect_task, **options)
    return run, definition.publish(run, result)
