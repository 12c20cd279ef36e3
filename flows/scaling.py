"""Data-scaling study: does pose forecasting improve as unlabeled drives are added?

For each training-set size n (the first n training drives) and each of K seeds: train SPFNet on them,
forecast the fixed test drives (CD / EMD) and the fixed labelled drives, fine-tune the detector on the
latter, and run SPF2 on the test forecasts (AADE / AFDE), as the headline rows of ``spf2 reproduce``
(flows.headline). The detect-then-forecast reference and Identity depend only on the test drives, the
labelled drives and the seed, so they are built once per seed whatever the sizes. The report
(stages.evaluate.scaling_report) gives every metric per size as mean ± std over the seeds, each seed's
values, a plot and a closing note. Every stage is cached, so extending the study with a larger n or
another seed builds only what is new. The Prefect flow is ``flows.prefect_flows.scaling``;
``flows.definitions.run_or_reuse`` returns a study that is all cached without Prefect or Dask.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, NamedTuple

from flows.headline import (
    LEARNED,
    REFERENCES,
    detect_then_forecast_reference,
    detector_setup,
    pretrained_detector,
    spf2_trajectories,
    torch_threads,
)
from flows.reproduce import ReproduceConfig, RunSetting
from flows.tasks import (
    as_prefect_task,
    baseline_task,
    evaluate_scans_task,
    evaluate_trajectories_task,
    forecast_task,
    ingest_task,
    scaling_report_task,
    simulate_task,
    subsets_task,
    train_task,
)
from stages.core.errors import InputError
from stages.evaluate.scaling_report import ScalingReportParams, spf2_method
from stages.simulate.stage import drive_count

SUFFIX = "-scaling"
"""The study's report folder is ``<out_dir>/<preset>-scaling``."""


class StudySets(NamedTuple):
    """The dataset versions of a study: one training subset per size, the labelled drives, the test drives."""

    sizes: tuple[int, ...]
    subsets: list[str]
    labelled: str
    test: str


def study_sizes(drives: tuple[int, ...], labelled: int | None) -> tuple[tuple[int, ...], int]:
    """(sizes, smallest first, each once; labelled drives: ``labelled`` or the smallest size). InputError
    naming the option when the labelled drives would not be in every training set."""
    sizes = tuple(sorted(set(drives)))
    if not sizes or sizes[0] < 1:
        raise InputError(f"--drives: expected training-set sizes of at least 1 drive, got {drives}")
    count = sizes[0] if labelled is None else labelled
    if not 1 <= count <= sizes[0]:
        raise InputError(f"--labelled-drives: expected 1 to {sizes[0]} (the smallest size), got {labelled}")
    return sizes, count


def study_seeds(config: ReproduceConfig, seeds: int | None) -> tuple[int, ...]:
    """The seeds ``config.seed``, ``config.seed + 1``, ... (``seeds`` of them, or the config's ``seeds``)."""
    count = config.seeds if seeds is None else seeds
    if count < 1:
        raise InputError(f"--seeds: expected at least 1 seed, got {seeds}")
    return tuple(range(config.seed, config.seed + count))


def seed_study(
    config: ReproduceConfig, store: str, sets: StudySets, nproc: int, address: str | None, out_dir: str,
    call: Callable[..., Any],
) -> dict[str, object]:
    """One seed of the study: per size the SPFNet model, its scan evaluation and its SPF2 trajectories, and
    over all sizes and the references one trajectory evaluation (one common recall)."""
    params = config.train_params()
    window = params.window
    pretrained = pretrained_detector(config, store, sets.labelled, nproc, call)
    predictions = detect_then_forecast_reference(config, store, sets.test, sets.labelled, window, pretrained, address,
                                                 call)
    models, scans, detectors = [], [], []
    for drives, subset in zip(sets.sizes, sets.subsets, strict=True):
        model = call(train_task, store, params, subset, nproc, torch_threads(config))
        forecasts = call(forecast_task, store, model, sets.test, address)
        scan_eval = config.scan_eval_params(os.path.join(out_dir, f"{drives}-drives"), address)
        scans.append(call(evaluate_scans_task, store, [forecasts], scan_eval))
        setup = detector_setup(config, store, model, sets.labelled, pretrained, nproc, address, call)
        predictions[spf2_method(drives)] = spf2_trajectories(store, sets.test, window, setup, forecasts, address, call)
        models.append(model)
        detectors.append(setup.forecasts)
    trajectories = call(evaluate_trajectories_task, store, predictions, os.path.join(out_dir, "trajectories"))
    return {"models": models, "detectors": detectors, "scans": scans, "trajectories": trajectories}


def detector_text(config: ReproduceConfig, labelled: int) -> str:
    """What detects in the study, for its front page."""
    if not config.detector_preset:
        return "the label-free clustering detector on real and forecast scans (nothing fine-tuned)"
    return (f"{LEARNED}: the `{config.detector_preset}` preset trained on the {labelled} labelled drive(s) detects "
            "the real scans; fine-tuned on each model's forecasts of them, it detects the forecast scans")


def budget_text(config: ReproduceConfig) -> str:
    """Each model's training budget, for the closing note."""
    params = config.train_params()
    return f"SPFNet preset `{params.preset}`, {params.optim.epochs} epoch(s) per model, one model per size and seed"


def scaling_pipeline(
    run: RunSetting, drives: tuple[int, ...], seeds: int | None, labelled: int | None, nproc: int,
    address: str | None, call: Callable[..., Any] = as_prefect_task,
) -> dict[str, object]:
    """The stage calls of the study on the training-set sizes ``drives`` over ``seeds`` seeds (None: the
    config's) with the first ``labelled`` training drives labelled (None: the smallest size).
    ``call(task, *args)`` runs each; when ``run.simulated``, first make sure ``run.raw`` holds the drives
    the largest size needs."""
    config, store, raw, report_dir = run.config, run.store, run.raw, run.report_dir
    sizes, labelled = study_sizes(drives, labelled)
    seed_list = study_seeds(config, seeds)
    sim = config.simulate_params()
    needed = max(sim.drives, config.test_sequences + sizes[-1])
    sim = sim.model_copy(update={"drives": drive_count(raw, sim.date, at_least=needed)})
    window = config.train_params().window
    drives_dir = call(simulate_task, sim, raw, address) if run.simulated else raw
    dataset = call(ingest_task, store, drives_dir, config.source, config.range_map, address)
    subsets, test_set = call(subsets_task, store, dataset, config.test_sequences, (labelled, *sizes))
    sets = StudySets(sizes, subsets[1:], subsets[0], test_set)
    identity = call(baseline_task, store, "identity", window.past, window.future, test_set, address)
    identity_eval = call(evaluate_scans_task, store, [identity],
                         config.scan_eval_params(os.path.join(report_dir, "identity"), address))
    runs = [seed_study(config.with_seed(seed), store, sets, nproc, address, os.path.join(report_dir, f"seed-{seed}"),
                       call) for seed in seed_list]
    params = ScalingReportParams(
        title=os.path.basename(report_dir), drives=sizes, seeds=seed_list, labelled_drives=labelled,
        references=REFERENCES, detector=detector_text(config, labelled), budget=budget_text(config),
    )
    report = call(scaling_report_task, store, params, sets.subsets, identity_eval, [r["scans"] for r in runs],
                  [r["trajectories"] for r in runs], report_dir)
    return {"dataset": dataset, "test_dataset": test_set, "labelled_dataset": sets.labelled, "subsets": sets.subsets,
            "identity": identity_eval, "seeds": {str(seed): r for seed, r in zip(seed_list, runs, strict=True)},
            "report": report, "report_dir": report_dir}
