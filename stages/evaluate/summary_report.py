"""The front page of an end-to-end run: Table 1 (scan forecasting) and the AADE/AFDE table
(trajectories) side by side, with the pictures and the artifact versions behind every number.

Input: one scan-evaluation artifact (``evaluate-scans``) and one trajectory-evaluation artifact.
Output: ``README.md``, written to be copied to the top of the run's report folder, whose
``scans/`` and ``trajectories/`` sub-folders hold the two evaluations' files.
"""

from __future__ import annotations

from stages.core.config import StageParams
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.evaluate.trajectory_report import PLOT_FILE, REPORT_FILE

CODE_VERSION = "1"
STAGE = "report"
TRUTH_NAMES = {"points": "the raw scans (points table)", "rangemap": "range-map reconstructions of the true scans"}


class SummaryParams(StageParams):
    """What the front page says about the run besides its inputs."""

    title: str
    """Heading, e.g. the end-to-end preset name."""


def trajectory_table(report: dict) -> str:
    """Markdown table: method, AADE, AFDE (m) up to the common recall, max recall, true positives / GT."""
    lines = [
        f"Common recall: {report['common_recall']:.3f}",
        "",
        "| method | AADE (m) | AFDE (m) | max recall | true positives / GT |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, method in report["methods"].items():
        aade = "-" if method["aade"] is None else f"{method['aade']:.4f}"
        afde = "-" if method["afde"] is None else f"{method['afde']:.4f}"
        lines.append(
            f"| {name} | {aade} | {afde} | {method['max_recall']:.3f} | "
            f"{method['num_true_positives']} / {method['num_gt']} |"
        )
    return "\n".join(lines)


def summary_markdown(title: str, scans: Artifact, trajectories: Artifact) -> str:
    """The front page text (links are relative to the report folder)."""
    table1 = scans.read_bytes("table1.md").decode().strip()
    pictures = [name for name in scans.files if name.endswith(".png")]
    return "\n".join(
        [
            f"# {title}: end-to-end results",
            "",
            "## Scan forecasting (Table 1 layout)",
            "",
            f"Truth: {TRUTH_NAMES[scans.meta['truth']]}. Protocol (CD, EMD subsampling): `scans/report.md`.",
            "",
            table1,
            "",
            *[f"![{name}](scans/{name})" for name in pictures],
            "",
            "## Trajectories (end-to-end evaluation, ADE-matched)",
            "",
            trajectory_table(trajectories.read_json(REPORT_FILE)),
            "",
            f"![ADE over recall](trajectories/{PLOT_FILE})",
            "",
            "## Artifacts",
            "",
            f"- scan evaluation `{scans.version}`, trajectory evaluation `{trajectories.version}`",
            "- walk either back to the raw drives with `spf2 artifacts lineage VERSION`",
            "",
        ]
    )


def run_summary_report(store: ArtifactStore, params: SummaryParams, scans_version: str, trajectories_version: str) -> Artifact:
    """Publish the front page of a run from its scan and trajectory evaluations."""
    scans, trajectories = store.get(scans_version), store.get(trajectories_version)

    def build(writer: ArtifactWriter) -> None:
        writer.write_bytes("README.md", summary_markdown(params.title, scans, trajectories).encode())

    return store.run_stage(STAGE, CODE_VERSION, params, [scans.version, trajectories.version], build)
