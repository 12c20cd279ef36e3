"""Data-scaling study: does forecasting improve as unlabeled drives are added?

Trains SPFNet on the first n training drives for each n, scores every model (and the Identity
baseline) on the same held-out drives, and publishes CD/EMD over n. Every stage is cached, so
extending the study with a larger n (after ``spf2 simulate --drives K`` or new real drives) only
trains the new model. The Prefect flow is ``flows.prefect_flows.scaling``; :func:`scaling_or_reuse`
returns a study that is all cached without Prefect or Dask.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from flows import DEFAULT_PRESET, DEFAULT_REPORTS
from flows.reproduce import ReproduceConfig, RunSetting, resolve_setting
from flows.tasks import (
    as_prefect_task,
    baseline_task,
    cached_result,
    evaluate_scans_task,
    forecast_task,
    ingest_task,
    scaling_report_task,
    simulate_task,
    subsets_task,
    train_task,
)
from stages.core.config import DEFAULT_STORE
from stages.simulate.stage import drive_count

SUFFIX = "-scaling"
"""The study's report folder is ``<out_dir>/<preset>-scaling``."""


def scaling_pipeline(
    run: RunSetting, drives: tuple[int, ...], nproc: int, address: str | None,
    call: Callable[..., Any] = as_prefect_task,
) -> dict[str, object]:
    """The stage calls of the study on the training-set sizes ``drives`` (each once, smallest first;
    ``call(task, *args)`` runs each; when ``run.simulated``, first make sure ``run.raw`` holds the drives
    the largest size needs)."""
    config, store, raw, report_dir = run.config, run.store, run.raw, run.report_dir
    drives = tuple(sorted(set(drives)))
    sim = config.simulate_params()
    needed = max(sim.drives, config.test_sequences + max(drives))
    sim = sim.model_copy(update={"drives": drive_count(raw, sim.date, at_least=needed)})
    train_params = config.train_params()
    window = train_params.window
    if run.simulated:
        call(simulate_task, sim, raw, address)
    dataset = call(ingest_task, store, raw, config.range_map, address)
    subsets, test_set = call(subsets_task, store, dataset, config.test_sequences, drives)
    identity = call(baseline_task, store, "identity", window.past, window.future, test_set, address)
    evaluations = []
    for subset in subsets:
        model = call(train_task, store, train_params, subset, nproc)
        forecasts = [call(forecast_task, store, model, test_set, address), identity]
        scan_eval = config.scan_eval_params(os.path.join(report_dir, subset), address)
        evaluations.append(call(evaluate_scans_task, store, forecasts, scan_eval))
    report = call(scaling_report_task, store, drives, evaluations, report_dir)
    return {"dataset": dataset, "test_dataset": test_set, "subsets": subsets, "evaluations": evaluations,
            "report": report, "report_dir": report_dir}


def scaling_or_reuse(
    preset: str = DEFAULT_PRESET,
    drives: tuple[int, ...] = (2, 3),
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
) -> dict[str, object]:
    """The ``scaling`` flow (flows.prefect_flows), but when every artifact of the study is cached return it at once, without Prefect or Dask."""
    run = resolve_setting(preset, config, store, raw_dir, out_dir, SUFFIX)
    cached = cached_result(lambda call: scaling_pipeline(run, drives, 1, None, call))
    if cached is not None:
        return cached
    from flows.prefect_flows import scaling

    return scaling(preset=preset, drives=drives, config=config, store=store, raw_dir=raw_dir, out_dir=out_dir,
                   nproc=nproc, dask_address=dask_address)

