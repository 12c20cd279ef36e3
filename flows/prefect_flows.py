"""The Prefect flows: reproduce (flows.reproduce), the data-scaling study (flows.scaling) and
retraining (flows.retrain), each its pipeline (flows.definitions) run as Prefect task runs on a Dask cluster.

The only module of the flows that imports Prefect when it is imported: the commands first try the
cached rerun of a flow (``flows.definitions.run_or_reuse``, no Prefect and no Dask) and import this module
only when something has to be built. ``retrain`` is also what ``spf2 retrain --cron`` serves
(:func:`serve_retrain`) and what ``prefect.yaml`` deploys to a process work pool.

What a run shows in Prefect: its name (``retrain-<preset>``; each task run ``<stage>[what it works
on]``, :func:`flows.tasks.runs_as`), its front page as a markdown artifact with the stable key
``spf2-<flow>-<preset>`` (retraining: its decision, and the compared pipelines as the table artifact
``spf2-retrain-<preset>-decision``), and the records of the project's loggers ``stages`` and
``flows`` in its logs (:func:`forward_project_logs`).

No ``from __future__ import annotations`` here: Prefect validates a flow's parameters against its
annotations, also in the subprocess of a served run, where a string annotation (``ReproduceConfig``)
could not be resolved.
"""

import logging
import re

from prefect import flow
from prefect.artifacts import create_markdown_artifact, create_table_artifact

from flows import DEFAULT_PRESET, DEFAULT_REPORTS
from flows.definitions import DEFAULT_DRIVES, run_on_dask
from flows.reproduce import ReproduceConfig, RunSetting
from stages.core.config import DEFAULT_STORE
from stages.core.errors import InputError
from stages.core.store import ArtifactStore

PROJECT_LOGGERS = ("stages", "flows")
SERVER_HINT = "start one with `prefect server start` and `export PREFECT_API_URL=http://127.0.0.1:4200/api`"


class RunRecordsOnly(logging.Filter):
    """Passes a record only inside a Prefect flow or task run: outside one (a stage called directly in a
    process that imported this module) Prefect's API handler would warn on every record instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        from prefect.context import FlowRunContext, TaskRunContext

        return FlowRunContext.get() is not None or TaskRunContext.get() is not None


class ForwardToRun(logging.Handler):
    """Hands a record of the project's loggers to Prefect's run-log handlers, inside a run only."""

    def __init__(self, targets: list[logging.Handler]) -> None:
        super().__init__()
        self.targets = targets
        self.addFilter(RunRecordsOnly())

    def emit(self, record: logging.LogRecord) -> None:
        for target in self.targets:
            if record.levelno >= target.level:
                target.handle(record)


def forward_project_logs() -> None:
    """Send the records of the loggers ``stages`` and ``flows`` to the logs of the Prefect run they happen in.

    What Prefect does for the loggers named in ``PREFECT_LOGGING_EXTRA_LOGGERS`` when it is imported (the
    handlers of its ``prefect.extra`` logger serve them), done here so that it also holds when Prefect was
    imported first (a worker's flow run), once per logger, and only for records inside a run. The loggers
    keep the process's level: warnings, INFO too with ``spf2 -v`` or ``PREFECT_LOGGING_ROOT_LEVEL=INFO``.
    """
    targets = logging.getLogger("prefect.extra").handlers
    for name in PROJECT_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(handler, ForwardToRun) for handler in logger.handlers):
            logger.addHandler(ForwardToRun(targets))


forward_project_logs()


def artifact_key(flow_name: str, preset: str) -> str:
    """The stable key of a flow's Prefect artifacts, ``spf2-<flow>-<preset>`` (lowercase letters, digits, dashes)."""
    return re.sub(r"[^a-z0-9-]+", "-", f"spf2-{flow_name}-{preset}".lower()).strip("-")


def publish_front_page(flow_name: str, run: RunSetting, report: str) -> None:
    """The markdown page of the report artifact ``report`` (``README.md``, else its one ``.md`` file) as the
    run's markdown artifact."""
    artifact = ArtifactStore(run.store).get(report)
    pages = [name for name in artifact.files if name.endswith(".md")]
    page = "README.md" if "README.md" in pages else pages[0]
    create_markdown_artifact(artifact.read_bytes(page).decode(), key=artifact_key(flow_name, run.preset),
                             description=f"{run.report_dir}/{page} ({artifact.stage}/{artifact.version})")


def decision_rows(decision: dict[str, object]) -> list[dict[str, object]]:
    """The pipelines a retraining compared: the candidate, and the current one when there was one (a
    different one), with their parts and held-out scores."""
    rows = []
    for who in ("candidate", "current"):
        version = decision[who]
        if version is None or (who == "current" and version == decision["candidate"]):
            continue
        parts = decision["pipelines"][version]
        rows.append({"pipeline": who, "version": version, "SPFNet": parts["spfnet"],
                     "detector": parts["forecast_detector"], "held-out CD (m^2)": decision[f"{who}_cd"],
                     "SPF2 AADE (m)": decision[f"{who}_aade"], "SPF2 AFDE (m)": decision[f"{who}_afde"]})
    return rows


def number(value: object, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def decision_markdown(run: RunSetting, decision: dict[str, object]) -> str:
    """The front page of a retraining: what it decided, why, by which rule, and the pipelines it compared."""
    verdict = "promoted the candidate" if decision["promoted"] else "kept the current pipeline"
    alias = decision["alias"]
    rule = decision["rule"]
    outcome = f"`{alias}` -> `{decision['production']}`: {decision['reason']}."
    lines = [f"# Retraining `{run.preset}`: {verdict}", "", outcome, "",
             (f"Rule (stages.evaluate.promotion.PromotionRule): promote iff there is no current pipeline, or the "
              f"candidate's held-out CD is at most {rule['cd_tolerance']:.0%} above the current's and its SPF2 "
              f"AADE is lower by more than {rule['aade_margin']:.3f} m."), "",
             "| pipeline | version | SPFNet | detector | held-out CD (m^2) | SPF2 AADE (m) | SPF2 AFDE (m) |",
             "|---|---|---|---|---:|---:|---:|"]
    lines += [f"| {r['pipeline']} | `{r['version']}` | `{r['SPFNet']}` | `{r['detector']}` | "
              f"{number(r['held-out CD (m^2)'], 4)} | {number(r['SPF2 AADE (m)'], 3)} | {number(r['SPF2 AFDE (m)'], 3)} |"
              for r in decision_rows(decision)]
    lines += ["", f"Every decision: `spf2 artifacts alias {alias} --history --store {run.store}`."]
    return "\n".join(lines) + "\n"


def publish_decision_artifacts(run: RunSetting, decision: dict[str, object]) -> None:
    """A retraining's decision as the run's markdown artifact, and the compared models as its table artifact."""
    key = artifact_key("retrain", run.preset)
    create_markdown_artifact(decision_markdown(run, decision), key=key,
                             description=f"{run.report_dir}/decision.json")
    create_table_artifact(decision_rows(decision), key=f"{key}-decision",
                          description=f"held-out CD and SPF2 AADE of the pipelines retraining {run.preset} compared")


@flow(name="spf2-reproduce", flow_run_name="reproduce-{preset}", log_prints=True)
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
    run, summary = run_on_dask("reproduce", preset, config, store, raw_dir, out_dir, nproc, dask_address)
    publish_front_page("reproduce", run, str(summary["front_page"]))
    return summary


@flow(name="spf2-scaling", flow_run_name="scaling-{preset}", log_prints=True)
def scaling(
    preset: str = DEFAULT_PRESET,
    drives: tuple[int, ...] = DEFAULT_DRIVES,
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
    seeds: int | None = None,
    labelled_drives: int | None = None,
) -> dict[str, object]:
    """For each training-set size in ``drives`` and each of ``seeds`` seeds (None: the config's): train SPFNet on
    that many drives (it holds some out for validation), fine-tune the detector on its forecasts of the first
    ``labelled_drives`` training drives (None: the smallest size), and score CD, EMD and SPF2's AADE / AFDE on
    the fixed test drives."""
    run, study = run_on_dask("scaling", preset, config, store, raw_dir, out_dir, nproc, dask_address, drives=drives,
                             seeds=seeds, labelled_drives=labelled_drives)
    publish_front_page("scaling", run, str(study["report"]))
    return study


@flow(name="spf2-retrain", flow_run_name="retrain-{preset}", log_prints=True)
def retrain(
    preset: str = DEFAULT_PRESET,
    config: ReproduceConfig | None = None,
    store: str = DEFAULT_STORE,
    raw_dir: str | None = None,
    add_drives: int = 0,
    alias: str | None = None,
    out_dir: str = DEFAULT_REPORTS,
    nproc: int = 1,
    dask_address: str | None = None,
    labelled_drives: int | None = None,
) -> dict[str, object]:
    """Ingest new drives, retrain SPFNet, re-fine-tune the detector on its forecasts of the first
    ``labelled_drives`` training drives (None: as many as the preset starts with), maybe promote the pipeline
    (alias ``production-<preset>`` unless ``alias`` is given).

    ``add_drives`` > 0 simulates that many more drives first; a missing raw folder is simulated from
    the preset; an existing one (real drives) is only read.
    """
    run, decision = run_on_dask("retrain", preset, config, store, raw_dir, out_dir, nproc, dask_address,
                                add_drives=add_drives, alias=alias, labelled_drives=labelled_drives)
    publish_decision_artifacts(run, decision)
    return decision


def require_api_server() -> str:
    """The URL of the Prefect API server at ``PREFECT_API_URL``; InputError saying how to start one when the
    setting is missing (Prefect's temporary server of a single run cannot schedule) or nothing answers there."""
    from prefect.client.orchestration import get_client
    from prefect.settings import get_current_settings

    url = get_current_settings().api.url
    if not url:
        raise InputError(f"a schedule needs a Prefect API server and PREFECT_API_URL is not set: {SERVER_HINT}")
    with get_client(sync_client=True) as client:
        failure = client.api_healthcheck()
    if failure is not None:
        raise InputError(f"a schedule needs a Prefect API server and none answers at PREFECT_API_URL={url} "
                         f"({failure}): {SERVER_HINT}")
    return url


def serve_retrain(parameters: dict[str, object], cron: str | None = None, interval: float | None = None) -> None:
    """Serve ``retrain`` with ``parameters`` on a schedule (``cron``, or every ``interval`` seconds) until
    stopped: the Prefect API server (:func:`require_api_server`) creates the runs, this process runs them,
    one at a time."""
    require_api_server()
    preset = str(parameters.get("preset", DEFAULT_PRESET))
    retrain.serve(name=artifact_key("retrain", preset), cron=cron, interval=interval, parameters=parameters,
                  limit=1)
