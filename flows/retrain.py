"""Retraining as unlabeled data grows: ingest what is new, retrain SPFNet, and promote the model
(alias ``production-<preset>`` unless told otherwise) only when it beats the current one on the same
held-out drives. Each decision, a refusal too, goes into the alias's history in the store
(``spf2 artifacts alias production-<preset> --history``); ``decision.json`` in the report folder is
the last run's.

Run it once (``spf2 retrain``) or on a schedule (``spf2 retrain --cron "0 3 * * *"`` serves the flow
``flows.prefect_flows.retrain`` with Prefect). Ingest and training are cached by content: with no new
drives a run does no work, and :func:`retrain_or_reuse` decides without Prefect or Dask.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Any

from flows import DEFAULT_PRESET, DEFAULT_REPORTS, production_alias
from flows.reproduce import ReproduceConfig, RunSetting, resolve_setting
from flows.tasks import (
    as_prefect_task,
    cached_result,
    current_model_task,
    evaluate_scans_task,
    forecast_task,
    ingest_task,
    promote_task,
    simulate_task,
    split_task,
    train_task,
)
from stages.core.config import DEFAULT_STORE
from stages.simulate.stage import drive_count

SUFFIX = "-retrain"
"""A retraining's report folder is ``<out_dir>/<preset>-retrain``."""


def retrain_pipeline(
    run: RunSetting, add_drives: int, alias: str | None, nproc: int, address: str | None,
    call: Callable[..., Any] = as_prefect_task,
) -> dict[str, object]:
    """The stage calls of one retraining (``call(task, *args)`` runs each) -> the promotion decision of
    ``alias`` (None: ``production-<preset>``)."""
    config, store, raw, report_dir = run.config, run.store, run.raw, run.report_dir
    alias = alias or production_alias(run.preset)
    sim = config.simulate_params()
    sim = sim.model_copy(update={"drives": drive_count(raw, sim.date, at_least=sim.drives, add=add_drives)})
    if add_drives or not os.path.isdir(raw):
        call(simulate_task, sim, raw, address)
    dataset = call(ingest_task, store, raw, config.range_map, address)
    train_set, test_set = call(split_task, store, dataset, config.test_sequences)
    candidate = call(train_task, store, config.train_params(), train_set, nproc)
    current = call(current_model_task, store, alias)
    evals = {
        model: call(
            evaluate_scans_task, store, [call(forecast_task, store, model, test_set, address)],
            config.scan_eval_params(os.path.join(report_dir, model), address),
        )
        for model in dict.fromkeys(m for m in (candidate, current) if m)
    }
    decision = call(
        promote_task, store, alias, candidate, evals[candidate], current, evals.get(current), run.preset
    )
    return {"dataset": dataset, "test_dataset": test_set, **decision}


def retrain_or_reuse(
    preset: str = DEFAULT_PRESET,
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    add_drives: int = 0,
    alias: str | None = None,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
) -> dict[str, object]:
    """The ``retrain`` flow (flows.prefect_flows), but when nothing needs to be built (no new drives, the model and its evaluations
    cached) decide at once, without Prefect or Dask."""
    run = resolve_setting(preset, config, store, raw_dir, out_dir, SUFFIX)
    decision = cached_result(lambda call: retrain_pipeline(run, add_drives, alias, 1, None, call))
    if decision is None:
        from flows.prefect_flows import retrain

        return retrain(preset=preset, config=config, store=store, raw_dir=raw_dir, add_drives=add_drives,
                       alias=alias, out_dir=out_dir, nproc=nproc, dask_address=dask_address)
    return publish_decision(run, decision)


def publish_decision(run: RunSetting, decision: dict[str, object]) -> dict[str, object]:
    """The decision, also written to ``decision.json`` (what was compared, whether it was promoted and why)
    in the report folder, the last run's; every promotion and refusal is also in the alias's history."""
    os.makedirs(run.report_dir, exist_ok=True)
    with open(os.path.join(run.report_dir, "decision.json"), "w") as f:
        json.dump(decision, f, indent=2)
    return decision
