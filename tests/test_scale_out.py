"""Scale-out as the README's "When you outgrow one machine" runs it, on this host.

- A real Dask cluster (``dask scheduler`` and two ``dask worker`` processes, tests/dask_cluster.py):
  ``spf2 ingest``, ``spf2 forecast`` and ``spf2 detect --model clustering`` with ``--dask-address`` write
  the same artifacts, byte for byte, as the same commands on the default LocalCluster into another store.
- Multi-node training: ``spf2 train`` as two torchrun nodes (two CLI processes, one training process each,
  gloo) publishes the same model artifact, byte for byte, as one node with ``--nproc 2``.

The data: 3 simulated `tiny` drives of 12 frames on `tiny-32x512` range maps (windows of 5 + 5 frames;
one drive is validation), and one epoch of batch 2 of the `tiny` SPFNet.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from dask_cluster import dask_cluster
from spf2_cli import ROOT, cli_env, run_spf2, spf2_command

from schemas.meta import DetectionsMeta
from stages.core.store import ArtifactStore
from stages.ingest.stage import IngestParams, run_ingest
from stages.simulate.config import preset_params
from stages.simulate.stage import run_simulate
from stages.spfnet.presets import get_preset
from stages.spfnet.train import run_train

DRIVES, FRAMES = 3, 12
RANGE_MAP = "tiny-32x512"
TRAIN = ["--preset", "tiny", "--epochs", "1", "--batch-size", "2", "--threads", "1"]
"""`spf2 train` options of every training here: 3 steps of batch 2 on 2 training drives."""
COMMAND_TIMEOUT_S = 300.0
"""Bound on one command (a loaded machine is slow; not a timing assertion)."""


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 simulated drives of 12 frames in the KITTI raw layout."""
    folder = tmp_path_factory.mktemp("raw")
    params = preset_params("tiny").model_copy(update={"drives": DRIVES, "frames_per_drive": FRAMES})
    run_simulate(params, str(folder), n_workers=1, processes=False)
    return folder


@pytest.fixture
def dask_scheduler(tmp_path: Path) -> Iterator[str]:
    """The address of a scheduler with two registered workers; all three stopped after the test."""
    with dask_cluster(tmp_path / "dask", workers=2) as address:
        yield address


def spf2(*args: str) -> str:
    """Run ``spf2 ARGS`` to success; the last line it prints (an artifact version)."""
    result = run_spf2(*args, timeout=COMMAND_TIMEOUT_S)
    assert result.returncode == 0, (args, result.stdout, result.stderr[-4000:])
    return result.stdout.strip().splitlines()[-1]


def contents(store: ArtifactStore) -> dict[str, tuple]:
    """{stage/version: (params, inputs, meta, files)} of every artifact, files as (name, bytes, sha256,
    rows); each artifact's files on disk are checked against their sha256 in its manifest first."""
    found = {}
    for artifact in store.ls():
        assert artifact.problems() == [], (artifact.stage, artifact.version)
        manifest = artifact.manifest
        files = [(f.name, f.bytes, f.sha256, f.rows) for f in manifest.files]
        found[f"{artifact.stage}/{artifact.version}"] = (manifest.params, manifest.inputs, manifest.meta, files)
    return found


def executed_task_kinds(address: str) -> dict[str, set[str]]:
    """{worker name: the task prefixes (function names) it has executed} of the cluster at `address`."""
    from dask.distributed import Client

    def kinds(dask_worker) -> set[str]:
        return {key[2] for key in dask_worker.digests_total if key[0] == "execute"}

    with Client(address) as client:
        by_address = client.run(kinds)
        names = {address: info["name"] for address, info in client.scheduler_info()["workers"].items()}
    return {names[address]: found for address, found in by_address.items()}


def pipeline(store: ArtifactStore, raw: Path, *dask: str) -> dict[str, str]:
    """Ingest `raw`, train the tiny SPFNet (in this process: not a Dask stage), forecast every window in
    shards of 2 windows, run the clustering detector on the forecasts; `dask`: extra options of the Dask
    commands. The versions by stage."""
    dataset = spf2("ingest", "--source", "kitti-raw", "--path", str(raw), "--preset", RANGE_MAP,
                   "--store", store.uri, *dask)
    model = run_train(store, get_preset("tiny", epochs=1, batch_size=2), dataset, threads=1).version
    forecasts = spf2("forecast", "--model", model, "--dataset", dataset, "--shard-windows", "2",
                     "--store", store.uri, *dask)
    detections = spf2("detect", "--model", "clustering", "--artifact", forecasts, "--store", store.uri, *dask)
    return {"dataset": dataset, "train": model, "forecast": forecasts, "detections": detections}


def test_a_dask_cluster_of_two_worker_processes_writes_the_artifacts_of_a_local_cluster(
    raw: Path, dask_scheduler: str, tmp_path: Path
) -> None:
    cluster_store, local_store = ArtifactStore(str(tmp_path / "cluster")), ArtifactStore(str(tmp_path / "local"))
    on_cluster = pipeline(cluster_store, raw, "--dask-address", dask_scheduler)
    # both workers ran tasks of these commands (the scheduler placed them; a command runs none itself)
    ran = executed_task_kinds(dask_scheduler)
    assert sorted(ran) == ["worker-0", "worker-1"] and all(ran.values()), ran
    local = pipeline(local_store, raw)
    assert on_cluster == local
    detections = cluster_store.get(on_cluster["detections"]).read_meta(DetectionsMeta)
    assert detections.rows > 0 and detections.scans == "forecast"
    # several tasks per command: 3 sequences to ingest, 6 forecast shards (3 windows a drive, 2 a shard)
    assert len(cluster_store.get(on_cluster["forecast"]).files) == 6
    assert contents(cluster_store) == contents(local_store)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def started(argvs: list[list[str]], folder: Path) -> Iterator[list[subprocess.Popen[bytes]]]:
    """Start every argv at once (own process group, output to files in `folder`); on leaving, whatever
    still runs gets SIGTERM (spf2 stops its torchrun with it), then SIGKILL, and is reaped."""
    processes: list[subprocess.Popen[bytes]] = []
    try:
        for i, argv in enumerate(argvs):
            with open(folder / f"command-{i}.out", "wb") as out, open(folder / f"command-{i}.err", "wb") as err:
                processes.append(subprocess.Popen(argv, cwd=ROOT, env=cli_env(), stdout=out, stderr=err,
                                                  start_new_session=True))
        yield processes
    finally:
        for process in processes:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                if process.poll() is not None:
                    break
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, sig)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    process.wait(timeout=30)
            process.wait()


def test_two_torchrun_nodes_train_the_model_of_one_node_with_two_processes(raw: Path, tmp_path: Path) -> None:
    stores = {name: ArtifactStore(str(tmp_path / name)) for name in ("two-nodes", "one-node")}
    for store in stores.values():
        ingested = run_ingest(store, IngestParams(source="kitti-raw", path=str(raw), preset=RANGE_MAP, processes=False))
    dataset = ingested.version
    nodes = stores["two-nodes"]
    port = str(_free_port())
    commands = [spf2_command("train", "--dataset", dataset, "--store", nodes.uri, *TRAIN, "--nnodes", "2",
                             "--node-rank", str(rank), "--master-addr", "127.0.0.1", "--master-port", port)
                for rank in (0, 1)]
    logs = tmp_path / "logs"
    logs.mkdir()
    with started(commands, logs) as processes:
        codes = [process.wait(timeout=COMMAND_TIMEOUT_S) for process in processes]
    outputs = [(logs / f"command-{i}.out").read_text().split() for i in (0, 1)]
    assert codes == [0, 0], [(logs / f"command-{i}.err").read_text()[-3000:] for i in (0, 1)]
    two_nodes = nodes.get(outputs[0][-1])
    assert outputs[1][-1] == two_nodes.version  # node 1 waits for node 0's artifact and prints its version
    scratch = nodes.scratch_dir("train", "")
    assert [name for name in os.listdir(scratch) if os.path.isdir(os.path.join(scratch, name))] == []  # both removed
    one_node = stores["one-node"].get(spf2("train", "--dataset", dataset, "--store", stores["one-node"].uri, *TRAIN,
                                           "--nproc", "2"))
    # the same world of 2 gloo processes with the same ranks: DDP's gradient and batch-statistics sums
    # are of 2 terms, which floating point adds alike in either order, so the weights are identical
    assert one_node.version == two_nodes.version and one_node.read_json("metrics.json")["processes"] == 2
    assert contents(stores["one-node"]) == contents(nodes)
