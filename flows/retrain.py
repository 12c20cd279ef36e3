"""Retraining of the SPF2 pipeline as unlabeled data grows: ingest what is new, retrain SPFNet on every
training drive, re-fine-tune the detector on the new model's forecasts of the labelled drives, score the
candidate pipeline and the current one on the same held-out drives (CD and SPF2 AADE), and promote by
:class:`stages.evaluate.promotion.PromotionRule`.

The alias (``production-<preset>`` unless told otherwise) points at a pipeline artifact (stage
``pipeline``: the SPFNet model and its detectors). Each decision, a refusal too, goes into the alias's
history in the store (``spf2 artifacts alias production-<preset> --history``); ``decision.json`` in the
report folder is the last run's. The labelled drives are the first training drives, as many as the preset
starts with (``--labelled-drives``); drives that arrive later are unlabeled, so the pretrained detector
stays as it is and the fine-tuned one changes exactly when SPFNet does (its inputs are the pretrained
detector and the model's forecasts).

Run it once (``spf2 retrain``) or on a schedule (``spf2 retrain --cron "0 3 * * *"`` serves the flow
``flows.prefect_flows.retrain`` with Prefect). Every stage is cached by content: with no new drives a run
does no work, and ``flows.definitions.run_or_reuse`` decides without Prefect or Dask.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Any, NamedTuple

from flows import production_alias
from flows.headline import LEARNED, detector_setup, pretrained_detector, spf2_trajectories, torch_threads
from flows.reproduce import ReproduceConfig, RunSetting
from flows.spf2 import DetectorSetup
from flows.tasks import (
    as_prefect_task,
    current_pipeline_task,
    evaluate_scans_task,
    evaluate_trajectories_task,
    forecast_task,
    ingest_task,
    pipeline_task,
    promote_task,
    simulate_task,
    split_task,
    subsets_task,
    train_task,
)
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.evaluate.promotion import CANDIDATE, CLUSTERING, CURRENT, PipelineParams, pipeline_parts
from stages.simulate.stage import drive_count

SUFFIX = "-retrain"
"""A retraining's report folder is ``<out_dir>/<preset>-retrain``."""


def labelled_count(config: ReproduceConfig, labelled: int | None) -> int:
    """Labelled training drives: ``labelled``, or the preset's drives less its test drives. InputError naming
    the option when below 1."""
    count = config.simulate_params().drives - config.test_sequences if labelled is None else labelled
    if count < 1:
        raise InputError(f"--labelled-drives: expected at least 1 labelled training drive, got {count}")
    return count


class Parts(NamedTuple):
    """What a pipeline is made of: its SPFNet model and SPF2's detectors for it (versions, or a flow's plan's
    placeholders, which a params model would turn into plain strings)."""

    spfnet: str
    setup: DetectorSetup

    def params(self) -> PipelineParams:
        return PipelineParams(spfnet=self.spfnet, real_detector=self.setup.real, forecast_detector=self.setup.forecasts)


def stored_parts(store: str, pipeline: str) -> Parts:
    """The parts a pipeline artifact records (SPF2's headline detectors)."""
    params = pipeline_parts(ArtifactStore(store).get(pipeline))
    label = CLUSTERING if params.forecast_detector == CLUSTERING else LEARNED
    return Parts(params.spfnet, DetectorSetup(label, params.real_detector, params.forecast_detector, headline=True))


def retrain_pipeline(
    run: RunSetting, add_drives: int, alias: str | None, labelled: int | None, nproc: int, address: str | None,
    call: Callable[..., Any] = as_prefect_task,
) -> dict[str, object]:
    """The stage calls of one retraining (``call(task, *args)`` runs each) -> the promotion decision of
    ``alias`` (None: ``production-<preset>``), the first ``labelled`` training drives labelled (None: as many
    as the preset starts with)."""
    config, store, raw, report_dir = run.config, run.store, run.raw, run.report_dir
    alias = alias or production_alias(run.preset)
    count = labelled_count(config, labelled)
    if add_drives and not run.simulated:
        raise InputError(f"--add-drives: only the store's simulated drives grow by simulation; put the new drives into "
                         f"{raw} and run again (a folder given with --raw-dir is only read)")
    sim = config.simulate_params()
    sim = sim.model_copy(update={"drives": drive_count(raw, sim.date, at_least=sim.drives, add=add_drives)})
    simulates = run.simulated and (add_drives or not os.path.isdir(raw))
    drives_dir = call(simulate_task, sim, raw, address) if simulates else raw
    dataset = call(ingest_task, store, drives_dir, config.source, config.range_map, address)
    train_set, test_set = call(split_task, store, dataset, config.test_sequences)
    (labelled_set,), _ = call(subsets_task, store, dataset, config.test_sequences, (count,))
    pretrained = pretrained_detector(config, store, labelled_set, nproc, call)

    def pipeline_of(model: str) -> tuple[str, Parts]:
        """(pipeline version, its parts) of an SPFNet model and the detectors set up for it."""
        setup = detector_setup(config, store, model, labelled_set, pretrained, nproc, address, call)
        return call(pipeline_task, store, model, setup.real, setup.forecasts), Parts(model, setup)

    candidate, candidate_parts = pipeline_of(
        call(train_task, store, config.train_params(), train_set, nproc, torch_threads(config)))
    parts_by_pipeline = {candidate: candidate_parts}
    found = call(current_pipeline_task, store, alias)
    current = None
    if found is not None:
        current, parts = pipeline_of(found[1]) if found[0] == "train" else (found[1], stored_parts(store, found[1]))
        parts_by_pipeline.setdefault(current, parts)
    window = config.train_params().window
    names = {candidate: CANDIDATE, **({current: CURRENT} if current and current != candidate else {})}
    scans, trajectories = {}, {}
    for pipeline, name in names.items():
        spfnet, setup = parts_by_pipeline[pipeline]
        forecasts = call(forecast_task, store, spfnet, test_set, address)
        scan_eval = config.scan_eval_params(os.path.join(report_dir, name), address)
        scans[pipeline] = call(evaluate_scans_task, store, [forecasts], scan_eval)
        trajectories[name] = spf2_trajectories(store, test_set, window, setup, forecasts, address, call)
    joint = call(evaluate_trajectories_task, store, trajectories, os.path.join(report_dir, "trajectories"))
    decision = call(promote_task, store, alias, candidate, scans[candidate], current,
                    scans[current] if current else None, joint, run.preset)
    pipelines = {p: parts_by_pipeline[p].params().model_dump() for p in names}
    return {"dataset": dataset, "test_dataset": test_set, "labelled_dataset": labelled_set, **decision,
            "pipelines": pipelines, "trajectory_report": joint}


def publish_decision(run: RunSetting, decision: dict[str, object]) -> dict[str, object]:
    """The decision, also written to ``decision.json`` (what was compared, whether it was promoted and why)
    in the report folder, the last run's; every promotion and refusal is also in the alias's history."""
    os.makedirs(run.report_dir, exist_ok=True)
    with open(os.path.join(run.report_dir, "decision.json"), "w") as f:
        json.dump(decision, f, indent=2)
    return decision
