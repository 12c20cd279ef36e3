"""The `train` stage: SPFNet trained on the windows of a dataset artifact, one model artifact out.

    dataset artifact --(windows of M past + N future frames, split by sequence)--> TrainingRun
        --(Adam, DDP over torchrun processes, checkpoint every epoch and every K steps)-->
    model artifact: model.pt (weights + params + range spec), config.json, curve.csv, curve.png,
                    metrics.json (validation CD of SPFNet and of the Identity forecast, per step)

`run_train` runs one process in-process, or launches `torchrun` with `nproc` processes per node
(`stages.spfnet.launch`); every process runs `train_worker`. Rank 0 checkpoints to the store's
scratch folder keyed by the artifact version, so rerunning the same command after a crash resumes
exactly where the last checkpoint left off (model, optimiser, scheduler, scaler, RNG states and
the position inside the epoch).
"""

from __future__ import annotations

import json
import os
import shutil

from schemas.meta import ModelMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.code_identity import code_identity
from stages.core.datasets import load_dataset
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
from stages.spfnet.config import TrainParams

STAGE = "train"


def _torchrun_command(store: ArtifactStore, dataset_version: str, params_file: str, workdir: str,
                      nproc: int, node: NodeLaunch, threads: int | None = None) -> list[str]:
    """The torchrun command line that runs `stages.spfnet.launch` in `nproc` processes on this node."""
    args = ["--store", store.uri, "--dataset", dataset_version, "--params", params_file, "--workdir", workdir,
            *(["--threads", str(threads)] if threads else [])]
    return torchrun_command("stages.spfnet.launch", args, nproc, node)


def _launch(store: ArtifactStore, dataset_version: str, params: TrainParams, workdir: str,
            nproc: int, node: NodeLaunch, threads: int | None) -> None:
    """Train in this process (one process, one node) or under torchrun; raises if training fails.
    Holds the work folder's lock (waits while another training runs in it)."""
    from stages.spfnet.trainer import train_worker

    with exclusive_workdir(workdir) as lock:
        if nproc == 1 and node.nnodes == 1:
            train_worker(store, dataset_version, params, workdir, threads)
            return
        params_file = os.path.join(workdir, "params.json")
        with open(params_file, "w") as f:
            f.write(params.model_dump_json())
        run_torchrun(_torchrun_command(store, dataset_version, params_file, workdir, nproc, node, threads), lock)


def _publish_result(writer: ArtifactWriter, folder: str, params: TrainParams, spec: RangeMapSpec) -> None:
    """Copy the result files of rank 0 into the artifact, with config.json and the ModelMeta."""
    from stages.spfnet.trainer import RESULT_FILES

    missing = [name for name in RESULT_FILES if not os.path.exists(os.path.join(folder, name))]
    if missing:
        raise RuntimeError(f"training finished without writing {missing} to {folder}")
    for name in RESULT_FILES:
        with open(os.path.join(folder, name), "rb") as f:
            writer.write_bytes(name, f.read())
    writer.write_json("config.json", params.model_dump(mode="json"))
    with open(os.path.join(folder, "metrics.json")) as f:
        metrics = json.load(f)
    writer.write_meta(
        ModelMeta(
            preset=params.preset,
            kind=params.model.kind,
            past=params.window.past,
            future=params.window.future,
            range_spec=spec,
            **{key: metrics[key] for key in ("val_cd", "identity_val_cd", "val_cd_per_step", "identity_val_cd_per_step")},
        )
    )


def run_train(
    store: ArtifactStore,
    params: TrainParams,
    dataset_version: str,
    nproc: int = 1,
    node: NodeLaunch | None = None,
    threads: int | None = None,
) -> Artifact:
    """Train SPFNet on a dataset artifact; returns the model artifact (a cache hit does no work).

    nproc: processes on this node (one per GPU when there are GPUs). node: multi-node placement; on
    node_rank > 0 this trains and then waits for node 0 to publish the artifact in the shared store.
    threads: torch threads per process (None: torch's default; torchrun's default is 1 per process); a
    count given is part of the version (stages.core.threads).
    """
    node = node or NodeLaunch()
    check_processes(nproc, node, params.optim.batch_size, store.uri)
    dataset = load_dataset(store, dataset_version)
    dataset_version = dataset.version
    if node.node_rank > 0:
        version = compute_version(STAGE, code_identity(__name__), params, [dataset_version], threads_key(threads))
        return follow_node0(store, STAGE, version, node.node_rank,
                            lambda workdir: _launch(store, dataset_version, params, workdir, nproc, node, threads))

    def build(writer: ArtifactWriter) -> None:
        from stages.spfnet.trainer import RESULT_DIR

        workdir = store.scratch_dir(STAGE, writer.version)
        _launch(store, dataset_version, params, workdir, nproc, node, threads)
        _publish_result(writer, os.path.join(workdir, RESULT_DIR), params, dataset.spec)

    artifact = store.run_stage(STAGE, code_identity(__name__), params, [dataset_version], build, extra_key=threads_key(threads))
    shutil.rmtree(store.scratch_dir(STAGE, artifact.version), ignore_errors=True)
    return artifact


