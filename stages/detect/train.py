"""The `train-detector` and `finetune-detector` stages: one detector model artifact each.

    dataset artifact (real scans + true boxes) --DetectorRun--> train-detector artifact
    forecasts artifact (forecast scans of any scan forecaster) + the true boxes of their frames
        + a train-detector artifact --DetectorRun from its weights--> finetune-detector artifact

Artifact files: model.pt (weights + TrainDetectorParams), config.json, curve.csv, metrics.json
(final validation objective, scan counts, the train/validation sequences). Training runs in this
process or under torchrun (`nproc` processes per node, DDP); rank 0 checkpoints to the store's
scratch folder keyed by the artifact version, so rerunning the same command after a crash resumes
where the last checkpoint left off.

Fine-tuning uses only training drives: every sequence of the forecasts must be a sequence of the
detector's dataset, and the detector's own train/validation split of that dataset decides which
forecast scans train and which validate.
"""

from __future__ import annotations

import json
import os
import shutil

from schemas.meta import DetectorModelMeta, ForecastsMeta
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter, compute_version
from stages.core.threads import threads_key
from stages.core.training.launch import (
    NodeLaunch,
    check_processes,
    exclusive_workdir,
    follow_node0,
    run_torchrun,
    torchrun_command,
)
from stages.detect.config import FinetuneParams, TrainDetectorParams, TrainingJob
from stages.detect.data import require_boxes
from stages.detect.model import DETECTOR_STAGES

DETECTOR_NAME = "CenterPoint-pillars"
METRIC_KEYS = ("val_loss", "val_heatmap", "val_regression", "train_scans", "val_scans", "steps")
TRAIN_STAGE, FINETUNE_STAGE = DETECTOR_STAGES


def _launch(store: ArtifactStore, job: TrainingJob, workdir: str, nproc: int, node: NodeLaunch,
            threads: int | None) -> None:
    """Train in this process (one process, one node) or under torchrun; raises if training fails.
    Holds the work folder's lock (waits while another training runs in it)."""
    from stages.detect.trainer import train_worker

    with exclusive_workdir(workdir) as lock:
        if nproc == 1 and node.nnodes == 1:
            train_worker(store, job, workdir, threads)
            return
        job_file = os.path.join(workdir, "job.json")
        with open(job_file, "w") as f:
            f.write(job.model_dump_json())
        args = ["--store", store.uri, "--job", job_file, "--workdir", workdir,
                *(["--threads", str(threads)] if threads else [])]
        run_torchrun(torchrun_command("stages.detect.launch", args, nproc, node), lock)


def _publish(writer: ArtifactWriter, folder: str, job: TrainingJob) -> None:
    """Copy rank 0's result files into the artifact, with config.json and summary metadata."""
    from stages.detect.trainer import RESULT_FILES

    missing = [name for name in RESULT_FILES if not os.path.exists(os.path.join(folder, name))]
    if missing:
        raise RuntimeError(f"training finished without writing {missing} to {folder}")
    for name in RESULT_FILES:
        with open(os.path.join(folder, name), "rb") as f:
            writer.write_bytes(name, f.read())
    writer.write_json("config.json", job.params.model_dump(mode="json"))
    with open(os.path.join(folder, "metrics.json")) as f:
        metrics = json.load(f)
    writer.write_meta(DetectorModelMeta(
        detector=f"{DETECTOR_NAME} ({job.params.preset})", dataset=job.dataset,
        scans="real" if job.forecasts is None else "forecast", forecasts=job.forecasts, parent=job.init_model,
        categories=list(job.params.model.categories), metrics={key: float(metrics[key]) for key in METRIC_KEYS},
    ))


def _run(store: ArtifactStore, stage: str, job: TrainingJob, key_params: StageParams, inputs: list[str],
         nproc: int, node: NodeLaunch, threads: int | None) -> Artifact:
    """Build (or reuse) the artifact of one training job (a torch thread count given is part of its version)."""
    check_processes(nproc, node, job.params.optim.batch_size, store.uri)
    if node.node_rank > 0:
        version = compute_version(stage, code_identity(__name__), key_params, inputs, threads_key(threads))
        return follow_node0(store, stage, version, node.node_rank,
                            lambda workdir: _launch(store, job, workdir, nproc, node, threads))

    def build(writer: ArtifactWriter) -> None:
        from stages.detect.trainer import RESULT_DIR

        workdir = store.scratch_dir(stage, writer.version)
        _launch(store, job, workdir, nproc, node, threads)
        _publish(writer, os.path.join(workdir, RESULT_DIR), job)

    artifact = store.run_stage(stage, code_identity(__name__), key_params, inputs, build, extra_key=threads_key(threads))
    shutil.rmtree(store.scratch_dir(stage, artifact.version), ignore_errors=True)
    return artifact


def run_train_detector(store: ArtifactStore, params: TrainDetectorParams, dataset_version: str, nproc: int = 1,
                       node: NodeLaunch | None = None, threads: int | None = None) -> Artifact:
    """Train the detector on the real scans and true boxes of a dataset; returns the model artifact.
    InputError naming the dataset, before any training, when it has no box of the detector's categories."""
    dataset = load_dataset(store, dataset_version)
    require_boxes(dataset, params.model.categories)
    job = TrainingJob(params=params, dataset=dataset.version)
    return _run(store, TRAIN_STAGE, job, params, [dataset.version], nproc, node or NodeLaunch(), threads)


def finetune_job(store: ArtifactStore, params: FinetuneParams, detector: Artifact, forecasts: Artifact) -> TrainingJob:
    """The TrainingJob that fine-tunes `detector` on `forecasts`; InputError unless the forecasts are of
    the detector's training drives."""
    if detector.stage != TRAIN_STAGE:
        raise InputError(f"{detector.stage}/{detector.version} is not a {TRAIN_STAGE} artifact")
    dataset_version = detector.read_meta(DetectorModelMeta).dataset
    known = set(load_dataset(store, dataset_version).meta.sequence_names)
    forecast_names = set(load_dataset(store, forecasts.read_meta(ForecastsMeta).dataset).meta.sequence_names)
    foreign = sorted(forecast_names - known)
    if foreign:
        raise InputError(f"forecasts {forecasts.version} cover sequences {foreign} that are not training drives "
                         f"of detector {detector.version} (dataset {dataset_version})")
    base = TrainDetectorParams.model_validate(detector.read_json("config.json"))
    optim = base.optim.model_copy(update={
        "epochs": params.epochs, "lr": params.lr, "batch_size": params.batch_size, "seed": params.seed,
        "checkpoint_every_steps": params.checkpoint_every_steps,
    })
    tuned = base.model_copy(update={"optim": optim, "preset": f"{base.preset}-finetuned"})
    return TrainingJob(params=tuned, dataset=dataset_version, forecasts=forecasts.version, steps=params.steps,
                       origin_stride=params.origin_stride, init_model=detector.version)


def run_finetune_detector(store: ArtifactStore, params: FinetuneParams, detector_version: str,
                          forecasts_version: str, nproc: int = 1, node: NodeLaunch | None = None,
                          threads: int | None = None) -> Artifact:
    """Fine-tune a trained detector on forecast scans and the true boxes of their frames."""
    detector, forecasts = store.get(detector_version), store.get(forecasts_version)
    job = finetune_job(store, params, detector, forecasts)
    return _run(store, FINETUNE_STAGE, job, params, [detector.version, forecasts.version], nproc,
                node or NodeLaunch(), threads)
