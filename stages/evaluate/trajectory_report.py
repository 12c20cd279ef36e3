"""Trajectory evaluation report: the stage entry, parquet files in, JSON and the ADE-over-recall plot out."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, ConfigDict, Field

from schemas.meta import TrajectoryEvaluationMeta
from schemas.reports import TrajectoryReport
from stages.core.code_identity import code_identity
from stages.core.errors import InputError
from stages.core.reports import write_trajectory_report
from stages.core.store import Artifact, ArtifactStore
from stages.core.tracks import future_steps, future_tracks, has_future_tracks, past_tracks
from stages.core.trajectories import (
    ground_truth_sha256,
    ground_truth_source,
    ground_truth_table,
    predictions_source,
    predictions_table,
    require_ground_truth,
    require_predictions,
)
from stages.evaluate.trajectory_metrics import evaluate_trajectories

STAGE = "evaluate-trajectories"
PLOT_FILE = "ade_over_recall.png"


class TrajectoryEvalParams(BaseModel):
    """Parameters of the end-to-end trajectory evaluation."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    num_recalls: int = Field(40, ge=1)
    """L: recall levels l / L, l = 1..L (the paper uses 40, i.e. steps of 2.5 %)."""
    max_ade: float = Field(4.0, gt=0.0)
    """Pairwise minADE (metres) above which a prediction/ground-truth pair is not a true positive."""


def plot_ade_over_recall(report: TrajectoryReport, title: str = "ADE over recall") -> bytes:
    """PNG of every method's ADE-over-recall curve (paper Figure 3, right), common recall marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, 3.6), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for name, method in report.methods.items():
        curve = method.curve
        if curve:
            label = name if method.aade is None else f"{name} (AADE {method.aade:.3f})"
            ax.plot([c[0] for c in curve], [c[1] for c in curve], marker=".", label=label)
    ax.axvline(report.common_recall, color="grey", linestyle="--", linewidth=1, label="common recall")
    ax.set_xlabel("recall")
    ax.set_ylabel("ADE (m)")
    ax.set_xlim(0.0, 1.0)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def read_trajectory_file(path: str | Path) -> pa.Table:
    """A trajectory table from a parquet file; InputError naming the file when it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: trajectory file not found")
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise InputError(f"{path}: not a readable parquet trajectory table ({err})") from None


def evaluate_files(
    gt_path: str | Path, pred_paths: dict[str, str | Path], params: TrajectoryEvalParams
) -> TrajectoryReport:
    """Evaluate parquet trajectory files: ground truth and one file per method name -> the report."""
    sources = {"__gt__": str(gt_path), **{name: str(p) for name, p in pred_paths.items()}}
    preds = {name: read_trajectory_file(p) for name, p in pred_paths.items()}
    return evaluate_trajectories(
        read_trajectory_file(gt_path), preds, params.num_recalls, params.max_ade, sources=sources
    )


def write_report(report: TrajectoryReport, out_json: str | Path, out_png: str | Path | None = None) -> None:
    """Write the report of files as JSON, keys in field order and no ``matched_share`` (files are never
    attributed), and the ADE-over-recall PNG next to it unless out_png is given."""
    out_json = Path(out_json)
    out_json.parent.mkdir(parents=True, exist_ok=True)
    fields = report.model_dump(exclude={"methods": {"__all__": {"matched_share"}}})
    out_json.write_text(json.dumps(fields, indent=2) + "\n")
    png = Path(out_png) if out_png is not None else out_json.with_suffix(".png")
    png.write_bytes(plot_ade_over_recall(report))


def shared_ground_truth(store: ArtifactStore, pred_versions: dict[str, str]) -> str:
    """The artifact whose ground truth scores every method: the first method's, in the given order.

    Every trajectories artifact carries the ground truth of its own samples (stages.core.trajectories);
    methods are comparable only on one ground truth, so every other method's must be the same table
    (same file, or the same rows). InputError naming the first method whose ground truth differs, or
    one without a ground truth.
    """
    if not pred_versions:
        raise InputError("no prediction artifacts given: no ground truth to choose")
    (first_name, first_version), *others = pred_versions.items()
    first = store.get(first_version)
    require_ground_truth(first, f"method {first_name!r}: ")
    first_sha256 = ground_truth_sha256(first)
    first_table = None
    for name, version in others:
        art = store.get(version)
        require_ground_truth(art, f"method {name!r}: ")
        if ground_truth_sha256(art) == first_sha256:
            continue
        first_table = first_table if first_table is not None else ground_truth_table(first)
        if not ground_truth_table(art).equals(first_table):
            raise InputError(
                f"method {name!r} ({art.stage}/{art.version}) has another ground truth than "
                f"{first_name!r} ({first.stage}/{first.version}): methods must be scored on one ground truth"
            )
    return first.version


def matched_shares(store: ArtifactStore, predictions: Artifact) -> list[float] | None:
    """Attribution of a forecast-then-detect method: per future step k = 1..N, the share of its trajectories
    (the tracks alive at the origin) whose position at step k comes from a detection matched on the
    forecast scan of step k, not from the tracker's own prediction. None for a method whose predictions
    were not read off tracked future frames (detect-then-forecast)."""
    tracks = next((a for a in map(store.get, predictions.inputs) if has_future_tracks(a)), None)
    if tracks is None:
        return None
    past = past_tracks(tracks, columns=["sample", "track_id", "step"])
    alive = int(np.count_nonzero(past.column("step").to_numpy() == 0))
    future = future_tracks(tracks, columns=["step", "observed"])
    steps, observed = future.column("step").to_numpy(), future.column("observed").to_numpy(zero_copy_only=False)
    num_steps = future_steps(tracks)
    return [float(np.count_nonzero(observed[steps == k]) / alive) if alive else 0.0 for k in range(1, num_steps + 1)]


def attributed(report: TrajectoryReport, shares: dict[str, list[float] | None]) -> TrajectoryReport:
    """The report with each method's ``matched_share`` (`matched_shares`, by method name) set."""
    methods = {name: scores.model_copy(update={"matched_share": shares[name]}) for name, scores in report.methods.items()}
    return report.model_copy(update={"methods": methods})


def run_evaluate_trajectories(
    store: ArtifactStore, params: TrajectoryEvalParams, gt_version: str, pred_versions: dict[str, str]
) -> Artifact:
    """Stage entry: evaluate method artifacts (their predicted trajectories) against the ground
    truth of `gt_version` (stages.core.trajectories) -> artifact with the JSON report and the plot."""
    if not pred_versions:
        raise InputError("run_evaluate_trajectories: no prediction artifacts given")
    gt_art = store.get(gt_version)
    pred_arts = {name: store.get(v) for name, v in pred_versions.items()}
    require_ground_truth(gt_art)
    for art in pred_arts.values():
        require_predictions(art)

    def build(writer) -> None:
        sources = {"__gt__": ground_truth_source(gt_art)}
        sources.update({n: predictions_source(a) for n, a in pred_arts.items()})
        scores = evaluate_trajectories(
            ground_truth_table(gt_art),
            {n: predictions_table(a) for n, a in pred_arts.items()},
            params.num_recalls,
            params.max_ade,
            sources=sources,
        )
        report = attributed(scores, {name: matched_shares(store, art) for name, art in pred_arts.items()})
        write_trajectory_report(writer, report)
        writer.write_bytes(PLOT_FILE, plot_ade_over_recall(report))
        writer.write_meta(
            TrajectoryEvaluationMeta(
                methods={n: a.version for n, a in pred_arts.items()},
                gt=gt_art.version,
                common_recall=report.common_recall,
            )
        )

    # method names are part of the result, so they go into the version key
    key = json.dumps(sorted(pred_versions.items()))
    inputs = [gt_art.version, *pred_versions.values()]
    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build, extra_key=key)
