"""The front page of an end-to-end run: Table 1 (scan forecasting), the Table 3 analogue (AADE /
AFDE of every trajectory pipeline, with the verdict), the tracking table and the full AADE/AFDE
table, with the pictures and the artifact versions behind every number.

Input: one scan-evaluation artifact (``evaluate-scans``), one trajectory-evaluation artifact and,
optionally, one tracking-evaluation artifact, one detection-evaluation (AP) artifact and the SPFNet model artifacts (budget table and learning
curves). Output: ``README.md``, written to be copied to the
top of the run's report folder, whose ``scans/`` and ``trajectories/`` sub-folders hold the
evaluations' files.
"""

from __future__ import annotations

from pydantic import Field

from schemas.meta import ModelMeta, ScanEvaluationMeta
from schemas.reports import TrajectoryReport
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.reports import detection_markdown, scan_table_markdown, tracking_markdown, trajectory_report
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.training.curves import read_curve
from stages.evaluate.table3 import TrajectoryMethod, table3_markdown, verdict
from stages.evaluate.trajectory_report import PLOT_FILE

STAGE = "evaluate-summary"
TRUTH_NAMES = {"points": "the raw scans (points table)", "rangemap": "range-map reconstructions of the true scans"}


class SummaryParams(StageParams):
    """What the front page says about the run besides its inputs."""

    title: str
    """Heading, e.g. the end-to-end preset name."""
    methods: dict[str, TrajectoryMethod] = Field(default_factory=dict)
    """What each evaluated trajectory method is (rows of the Table 3 analogue); empty: no such table."""
    detector: str | None = None
    """The 3D detector of the trajectory pipelines, named on the page."""
    spfnet_choice: str | None = None
    """How the leading SPFNet was chosen among several candidates, said above the training table."""


def trajectory_table(report: TrajectoryReport) -> str:
    """Markdown table: method, AADE, AFDE (m) up to the common recall, max recall, true positives / GT."""
    lines = [
        f"Common recall: {report.common_recall:.3f}",
        "",
        "| method | AADE (m) | AFDE (m) | max recall | true positives / GT |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, method in report.methods.items():
        aade = "-" if method.aade is None else f"{method.aade:.4f}"
        afde = "-" if method.afde is None else f"{method.afde:.4f}"
        lines.append(
            f"| {name} | {aade} | {afde} | {method.max_recall:.3f} | "
            f"{method.num_true_positives} / {method.num_gt} |"
        )
    return "\n".join(lines)


def _table3_section(params: SummaryParams, report: TrajectoryReport) -> list[str]:
    """The Table 3 analogue, its verdict and what it was measured with (nothing without method rows)."""
    if not params.methods:
        return []
    return [
        "## Trajectories: forecast-then-detect (SPF2) vs detect-then-forecast (Table 3 layout)",
        "",
        (
            f"Detector: `{params.detector}`; tracker: AB3DMOT-style (3D Kalman + 3D IoU + Hungarian), the "
            "same for every pipeline. `ego: estimated` maps forecast-frame detections to the t0 frame with "
            "ICP of each forecast onto the scan at t0 (no future information, the headline); `ego: oracle` "
            "uses the ground-truth future poses (upper bound). `true future scans` is the perfect-forecast "
            "upper bound; `oracle tracks` rows track ground-truth boxes (not a real pipeline)."
        ),
        "",
        table3_markdown(report, params.methods),
        "",
        f"**Verdict.** {verdict(report, params.methods)}",
        "",
    ]


def _detection_section(detection: Artifact | None) -> list[str]:
    """The AP|R40 table of the detection evaluation (nothing without one)."""
    if detection is None:
        return []
    return ["## Detection (AP|R40, BEV and 3D)", "", detection_markdown(detection), ""]


def _tracking_section(tracking: Artifact | None) -> list[str]:
    """The tracking table of the tracking evaluation (nothing without one)."""
    if tracking is None:
        return []
    return ["## Tracking (CLEAR-MOT, AB3DMOT metrics)", "", tracking_markdown(tracking), ""]


def curve_file(model: Artifact) -> str:
    """Name, on the front page, of a model's learning-curve picture."""
    return f"curve-{model.version}.png"


def _training_section(models: list[Artifact], choice: str | None = None) -> list[str]:
    """Per SPFNet model: preset, budget (epochs, steps, learning rate per epoch from its curve), final
    validation CD beside Identity's, and the learning curve (nothing without models); ``choice`` says which
    model leads and why."""
    if not models:
        return []
    lines = ["## SPFNet training: budget and learning curves", "", *([choice, ""] if choice else []),
             "| model | preset | epochs | steps | lr first -> last epoch | val CD (m^2) | Identity val CD (m^2) |",
             "|---|---|---:|---:|---|---:|---:|"]
    for model in models:
        meta = model.read_meta(ModelMeta)
        curve = read_curve(model)
        lr = f"{float(curve[0]['lr']):g} -> {float(curve[-1]['lr']):g}"
        lines.append(f"| `{model.version}` | {meta.preset} | {curve[-1]['epoch']} | {curve[-1]['global_step']} | "
                     f"{lr} | {meta.val_cd:.3f} | {meta.identity_val_cd:.3f} |")
    lines.append("")
    lines += [f"![learning curve {m.read_meta(ModelMeta).preset}]({curve_file(m)})" for m in models]
    return [*lines, ""]


def summary_markdown(
    params: SummaryParams, scans: Artifact, trajectories: Artifact, tracking: Artifact | None = None,
    models: list[Artifact] | None = None, detection: Artifact | None = None,
) -> str:
    """The front page text (links are relative to the report folder)."""
    table1 = scan_table_markdown(scans).strip()
    pictures = [name for name in scans.files if name.endswith(".png")]
    report = trajectory_report(trajectories)
    versions = f"- scan evaluation `{scans.version}`, trajectory evaluation `{trajectories.version}`"
    if tracking is not None:
        versions += f", tracking evaluation `{tracking.version}`"
    if detection is not None:
        versions += f", detection evaluation `{detection.version}`"
    return "\n".join(
        [
            f"# {params.title}: end-to-end results",
            "",
            "## Scan forecasting (Table 1 layout)",
            "",
            f"Truth: {TRUTH_NAMES[scans.read_meta(ScanEvaluationMeta).truth]}. Protocol (CD, EMD subsampling): `scans/report.md`.",
            "",
            table1,
            "",
            *[f"![{name}](scans/{name})" for name in pictures],
            "",
            *_training_section(models or [], params.spfnet_choice),
            *_table3_section(params, report),
            *_detection_section(detection),
            *_tracking_section(tracking),
            "## Trajectories: every method (end-to-end evaluation, ADE-matched)",
            "",
            trajectory_table(report),
            "",
            f"![ADE over recall](trajectories/{PLOT_FILE})",
            "",
            "## Artifacts",
            "",
            versions,
            "- walk either back to the raw drives with `spf2 artifacts lineage VERSION`",
            "",
        ]
    )


def run_evaluate_summary(
    store: ArtifactStore, params: SummaryParams, scans_version: str, trajectories_version: str,
    tracking_version: str | None = None, model_versions: tuple[str, ...] = (), detection_version: str | None = None,
) -> Artifact:
    """Publish the front page of a run from its scan, trajectory (and tracking) evaluations and, when given,
    the SPFNet models whose budgets and learning curves it shows."""
    scans, trajectories = store.get(scans_version), store.get(trajectories_version)
    tracking = store.get(tracking_version) if tracking_version else None
    detection = store.get(detection_version) if detection_version else None
    models = [store.get(v) for v in model_versions]
    inputs = [scans.version, trajectories.version] + [a.version for a in (tracking, detection) if a is not None]
    inputs += [m.version for m in models]

    def build(writer: ArtifactWriter) -> None:
        for model in models:
            writer.write_bytes(curve_file(model), model.read_bytes("curve.png"))
        writer.write_bytes("README.md", summary_markdown(params, scans, trajectories, tracking, models, detection).encode())

    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build)
