"""Prefect as its users run it: a real ``prefect server``, retraining served on a schedule that fires, the
run's name, artifacts, task-run names and forwarded logs, ``prefect.yaml`` deployed to a process work pool,
and ``spf2 retrain --cron`` refusing to serve without a server.

The server is ``prefect server start`` on a free port with its own PREFECT_HOME, and the serving process is
``flows.prefect_flows.serve_retrain`` (what ``spf2 retrain --cron`` calls) with a schedule of a few seconds
instead of a cron line, on the smallest flow setting (tests/flow_config.py SMALL). Each runs in its own
process group and is stopped (SIGTERM, then SIGKILL) when the module ends, also when a test fails.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from flow_config import SMALL
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import (
    ArtifactFilter,
    ArtifactFilterKey,
    FlowRunFilter,
    FlowRunFilterDeploymentId,
    FlowRunFilterId,
    LogFilter,
    LogFilterFlowRunId,
)
from prefect.exceptions import ObjectNotFound
from prefect.settings import PREFECT_API_URL, temporary_settings
from prefect.states import Failed
from spf2_cli import ROOT, cli_env, one_line_error, run_spf2

from flows.tasks import detect_task, ingest_task, prefect_task, retried_unless_bad_input, train_task
from stages.core.errors import ArtifactError, InputError
from stages.core.store import ArtifactStore

START_TIMEOUT_S = 300.0
"""Bound on the server's start (database migrations) on a loaded 2-core machine."""
RUN_TIMEOUT_S = 420.0
"""Bound on the wait for the scheduled retraining to be run and completed."""
STOP_TIMEOUT_S = 30.0
INTERVAL_S = 5
"""The schedule of the served flow: a run every few seconds (a cron line fires once a minute at most)."""
DEPLOYMENT = "spf2-retrain/spf2-retrain-small"
KEY = "spf2-retrain-small"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tail(log: Path, lines: int = 40) -> str:
    return "\n".join(log.read_text(errors="replace").splitlines()[-lines:]) if log.exists() else "(no log)"


@contextlib.contextmanager
def started(argv: list[str], log: Path, env: dict[str, str]) -> Iterator[subprocess.Popen[bytes]]:
    """``argv`` in the repository root in its own process group, output to ``log``, for the block; then its
    whole group gets SIGTERM, SIGKILL after STOP_TIMEOUT_S, and it is reaped."""
    with open(log, "wb") as out:
        process = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
                                   start_new_session=True)
    try:
        yield process
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=STOP_TIMEOUT_S)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signal.SIGKILL)  # what is left of its group
                break
        process.wait()


def prefect_env(home: Path, url: str = "", **extra: str) -> dict[str, str]:
    """The environment of a Prefect command of these tests: its own PREFECT_HOME and ``PREFECT_API_URL``."""
    return cli_env(PREFECT_HOME=str(home), PREFECT_API_URL=url, PREFECT_SERVER_ANALYTICS_ENABLED="false",
                   PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'tests'}", **extra)


@pytest.fixture(scope="module")
def prefect_server(tmp_path_factory) -> Iterator[tuple[str, Path]]:
    """``prefect server start`` on a free port; yields (API URL, PREFECT_HOME) once /api/health answers."""
    home = tmp_path_factory.mktemp("prefect-home")
    port = free_port()
    url = f"http://127.0.0.1:{port}/api"
    argv = [sys.executable, "-m", "stages.core.processes", "prefect", "server", "start", "--host", "127.0.0.1",
            "--port", str(port)]
    log = home / "server.log"
    with started(argv, log, prefect_env(home, PREFECT_UI_ENABLED="false")) as server:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not healthy(url):
            assert server.poll() is None, f"prefect server exited with {server.returncode}:\n{tail(log)}"
            assert time.monotonic() < deadline, f"prefect server not up after {START_TIMEOUT_S} s:\n{tail(log)}"
            time.sleep(1)
        yield url, home


def healthy(url: str) -> bool:
    try:
        return httpx.get(f"{url}/health", timeout=5).status_code == 200
    except httpx.HTTPError:
        return False


def test_served_retrain_runs_on_its_schedule_with_its_artifact_and_alias_history(prefect_server, small_run, tmp_path):
    """The served retraining of SMALL, on a copy of the store of the session's reproduce run of it (the drives,
    the dataset and SPFNet are cache hits: the run trains nothing new, it evaluates and promotes)."""
    url, home = prefect_server
    store, out = tmp_path / "store", tmp_path / "reports"
    shutil.copytree(small_run[1], store, symlinks=True)
    serve = ("from stages.core.processes import die_with_parent; die_with_parent()\n"
             "from flow_config import SMALL\n"
             "from flows.prefect_flows import serve_retrain\n"
             f"serve_retrain({{'preset': 'small', 'config': SMALL, 'store': {str(store)!r}, "
             f"'out_dir': {str(out)!r}}}, interval={INTERVAL_S})\n")
    log = tmp_path / "serve.log"
    env = prefect_env(home, url, PREFECT_RUNNER_POLL_FREQUENCY="2", PREFECT_LOGGING_ROOT_LEVEL="INFO")
    with temporary_settings({PREFECT_API_URL: url}), get_client(sync_client=True) as client, \
            started([sys.executable, "-c", serve], log, env) as serving:
        run = wait_for_completed_run(client, serving, log)
        tasks = client.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(any_=[run.id])))
        (page,), (table,) = ([a for a in client.read_artifacts(artifact_filter=ArtifactFilter(
            key=ArtifactFilterKey(any_=[key]))) if a.flow_run_id == run.id] for key in (KEY, f"{KEY}-decision"))
        logs = client.read_logs(LogFilter(flow_run_id=LogFilterFlowRunId(any_=[run.id])))
    assert run.auto_scheduled and run.name == "retrain-small"
    # the first run promoted its candidate; later runs of the schedule find it in production, decide nothing and
    # record nothing (they may already have rewritten decision.json, the last run's, but not the alias history)
    (event,) = ArtifactStore(str(store)).alias_history("production-small")
    assert (event.moved, event.preset, event.stage) == (True, "small", "pipeline")
    assert event.metrics["current_cd"] is None and event.metrics["current_aade"] is None
    assert event.metrics["candidate_cd"] > 0 and event.metrics["candidate_aade"] is not None
    assert "candidate: SPFNet " in event.reason
    decision = json.loads((out / "small-retrain" / "decision.json").read_text())
    assert decision["alias"] == "production-small" and decision["production"] == event.version
    assert page.type == "markdown"
    assert "# Retraining `small`: promoted the candidate" in page.data and event.version in page.data
    assert table.type == "table" and event.version in table.data and '"current"' not in table.data
    names = {task.name for task in tasks}
    assert f"promote[production-small: candidate {event.version[:8]}]" in names
    assert any(name.startswith("train[tiny on dataset ") for name in names), names
    assert any(name.startswith("ingest[tiny (kitti-raw) as tiny-32x512]") for name in names), names
    assert any(entry.name.startswith("stages.") for entry in logs), {entry.name for entry in logs}


def wait_for_completed_run(client, serving: subprocess.Popen[bytes], log: Path):
    """The first run of the served deployment to complete; fails on a failed run or a dead serving process."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    while True:
        assert serving.poll() is None, f"serving exited with {serving.returncode}:\n{tail(log)}"
        assert time.monotonic() < deadline, f"no completed run after {RUN_TIMEOUT_S} s:\n{tail(log)}"
        with contextlib.suppress(ObjectNotFound):  # the deployment is not created yet
            deployment = client.read_deployment_by_name(DEPLOYMENT)
            runs = client.read_flow_runs(
                flow_run_filter=FlowRunFilter(deployment_id=FlowRunFilterDeploymentId(any_=[deployment.id])))
            failed = [r for r in runs if r.state and r.state.is_final() and not r.state.is_completed()]
            assert not failed, f"{failed[0].state}:\n{tail(log)}"
            done = [r for r in runs if r.state and r.state.is_completed()]
            if done:
                return done[0]
        time.sleep(2)


def test_prefect_yaml_deploys_retrain_to_a_process_work_pool(prefect_server):
    url, home = prefect_server
    env = prefect_env(home, url)
    prefect = [sys.executable, "-m", "prefect", "--no-prompt"]
    for argv in (["work-pool", "create", "spf2", "--type", "process"], ["deploy", "--all"]):
        done = subprocess.run(prefect + argv, check=False, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, (argv, done.stdout, done.stderr)
    with temporary_settings({PREFECT_API_URL: url}), get_client(sync_client=True) as client:
        deployment = client.read_deployment_by_name("spf2-retrain/spf2-retrain-tiny")
    assert deployment.entrypoint == "flows/prefect_flows.py:retrain"
    assert deployment.work_pool_name == "spf2"
    assert [s.schedule.cron for s in deployment.schedules] == ["0 3 * * *"]
    assert deployment.parameters["preset"] == "tiny"
    (step,) = deployment.pull_steps
    assert Path(step["prefect.deployments.steps.set_working_directory"]["directory"]) == ROOT


@pytest.mark.parametrize("api_url", ["", "unreachable"])
def test_cron_without_a_prefect_server_is_a_one_line_error(api_url, tmp_path):
    url = api_url and f"http://127.0.0.1:{free_port()}/api"
    result = run_spf2("retrain", "--cron", "0 3 * * *", "--store", str(tmp_path / "store"),
                      PREFECT_API_URL=url, PREFECT_HOME=str(tmp_path / "prefect-home"))
    error = one_line_error(result)
    assert error.startswith("error: a schedule needs a Prefect API server and ")
    assert ("PREFECT_API_URL is not set" if not url else f"none answers at PREFECT_API_URL={url}") in error
    assert error.endswith("start one with `prefect server start` and "
                          "`export PREFECT_API_URL=http://127.0.0.1:4200/api`")


def test_task_runs_are_named_by_stage_and_what_they_work_on_and_storage_tasks_retry(tmp_path):
    train = prefect_task(train_task)
    parameters = {"store_uri": str(tmp_path), "params": SMALL.train_params(), "dataset": "0123456789abcdef",
                  "nproc": 1, "threads": None}
    assert train.task_run_name(parameters=parameters) == "train[tiny on dataset 01234567]"
    assert train.retries == 0
    store = ArtifactStore(str(tmp_path / "store"))
    forecasts = store.run_stage("forecast", "1", SMALL, [], lambda w: w.write_bytes("f", b"1")).version
    assert prefect_task(detect_task).task_run_name(parameters={
        "store_uri": store.root, "detector": "clustering", "scans": forecasts, "address": None,
    }) == f"detect[clustering on forecast {forecasts[:8]}]"
    ingest = prefect_task(ingest_task)
    assert ingest.task_run_name(parameters={"store_uri": str(tmp_path), "raw_dir": "/data/_raw/tiny/",
                                            "source": "kitti-raw", "range_map": "tiny-32x512",
                                            "dask_address": None}) == "ingest[tiny (kitti-raw) as tiny-32x512]"
    assert ingest.retries == 2 and ingest.retry_condition_fn is retried_unless_bad_input
    assert retried_unless_bad_input(ingest, None, Failed(data=OSError("connection reset")))
    assert not retried_unless_bad_input(ingest, None, Failed(data=InputError("no such drive")))
    assert not retried_unless_bad_input(ingest, None, Failed(data=ArtifactError("corrupt manifest")))
