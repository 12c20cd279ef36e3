"""The paper's Table 3 analogue: AADE / AFDE (K = 1 and 20) of every trajectory pipeline, and the verdict.

The trajectory evaluation scores each method (one predictions table) by name; this module knows
what each name stands for (``TrajectoryMethod``: which pipeline, detector, scan forecaster, ego
protocol, K) and lays the methods out as rows, K = 1 and K = 20 side by side, with a sentence that
says which pipeline wins and by how much.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from pydantic import Field

from schemas.reports import MethodTrajectoryScores, TrajectoryReport
from stages.core.config import StageParams

Pipeline = Literal["forecast-then-detect", "detect-then-forecast", "tracker only", "oracle boxes"]
"""``tracker only``: the control row, the same tracker coasting over the forecast frames with no detections."""


class TrajectoryMethod(StageParams):
    """What one evaluated trajectory method is (one row of the table; K = 1 and K = 20 share a row)."""

    row: str
    """Row label, e.g. ``SPF2: SPFNet forecasts (ego: estimated)``."""
    pipeline: Pipeline
    detector: str
    """Detector whose boxes were tracked (``ground-truth boxes`` for the oracle rows)."""
    samples: int = Field(1, ge=1)
    """K, trajectory samples per track."""
    headline: bool = False
    """The SPF2 headline row (SPFNet forecasts, estimated ego) of the verdict."""


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _shares(shares: list[float] | None) -> str:
    """Per-step matched shares as whole percents, steps 1..N separated by spaces ("-" when not tracked)."""
    return "-" if shares is None else " ".join(f"{100 * v:.0f}" for v in shares)


def _aade(scores: MethodTrajectoryScores | None) -> float | None:
    return None if scores is None else scores.aade


def _afde(scores: MethodTrajectoryScores | None) -> float | None:
    return None if scores is None else scores.afde


def table3_markdown(report: TrajectoryReport, methods: dict[str, TrajectoryMethod]) -> str:
    """Markdown table: one row per (detector, TrajectoryMethod.row): AADE / AFDE for K = 1 and 20, max
    recall (K = 1), and for tracked futures the share of positions matched to a forecast detection per
    step. Two detectors under the same pipeline and forecaster are two rows."""
    rows: dict[tuple[str, str], dict[int, MethodTrajectoryScores]] = {}
    info: dict[tuple[str, str], TrajectoryMethod] = {}
    for name, method in methods.items():
        if name in report.methods:
            key = (method.detector, method.row)
            rows.setdefault(key, {})[method.samples] = report.methods[name]
            info.setdefault(key, method)
    lines = [
        f"AADE / AFDE in metres, integrated up to the common recall {report.common_recall:.3f} of all methods.",
        "",
        ("Matched: for a tracked future, the % of its trajectories whose position at step 1, 2, ... N comes from a "
         "detection on the forecast scan of that step (the rest is the tracker's own prediction)."),
        "",
        "| pipeline | detector | method | AADE K=1 | AADE K=20 | AFDE K=1 | AFDE K=20 | max recall | matched % by step |",
        "|---|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for key, by_k in rows.items():
        one, twenty = by_k.get(1), by_k.get(20)
        first = one or twenty
        lines.append(
            f"| {info[key].pipeline} | {info[key].detector} | {info[key].row} | {_cell(_aade(one))} | "
            f"{_cell(_aade(twenty))} | {_cell(_afde(one))} | {_cell(_afde(twenty))} | "
            f"{_cell(first.max_recall)} | {_shares(first.matched_share)} |"
        )
    return "\n".join(lines)


def _best(
    report: TrajectoryReport, methods: dict[str, TrajectoryMethod], keep: Callable[[TrajectoryMethod], bool]
) -> tuple[str, MethodTrajectoryScores] | None:
    """(name, scores) of the lowest-AADE method among those `keep(method)` selects, or None."""
    scored = [
        (n, report.methods[n]) for n, m in methods.items()
        if keep(m) and n in report.methods and report.methods[n].aade is not None
    ]
    return min(scored, key=lambda item: item[1].aade) if scored else None


def verdict(report: TrajectoryReport, methods: dict[str, TrajectoryMethod]) -> str:
    """One paragraph: the SPF2 headline against the best detect-then-forecast method (same detector),
    at K = 1 and at K = 20, with the relative AADE / AFDE differences."""
    head = next(((n, m) for n, m in methods.items() if m.headline and n in report.methods), None)
    if head is None or report.methods[head[0]].aade is None:
        return "No SPF2 headline result (no true positive up to the common recall)."
    name, method = head
    spf2 = report.methods[name]
    sentences = []
    for k in (1, 20):
        best = _best(report, methods, lambda m, k=k: m.pipeline == "detect-then-forecast"
                     and m.detector == method.detector and m.samples == k)
        if best is None:
            continue
        rival, score = best
        gain_ade = 100.0 * (score.aade - spf2.aade) / score.aade
        gain_fde = 100.0 * (score.afde - spf2.afde) / score.afde
        winner = "SPF2 (forecast-then-detect) wins" if spf2.aade < score.aade else (
            "detect-then-forecast wins")
        sentences.append(
            f"Against the best detect-then-forecast method with K = {k} ({methods[rival].row}: AADE "
            f"{score.aade:.3f} m, AFDE {score.afde:.3f} m), {winner}: {method.row} has AADE "
            f"{spf2.aade:.3f} m ({abs(gain_ade):.0f}% {'lower' if gain_ade > 0 else 'higher'}) and AFDE "
            f"{spf2.afde:.3f} m ({abs(gain_fde):.0f}% {'lower' if gain_fde > 0 else 'higher'})."
        )
    control = _best(report, methods, lambda m: m.pipeline == "tracker only" and m.detector == method.detector)
    if control is not None:
        rival, score = control
        gain = 100.0 * (score.aade - spf2.aade) / score.aade
        sentences.append(
            f"Against the tracker-only control ({methods[rival].row}: AADE {score.aade:.3f} m), the forecasts' "
            f"detections {'lower' if gain > 0 else 'raise'} SPF2's AADE by {abs(gain):.0f}%."
        )
    return " ".join(sentences) or "No detect-then-forecast method to compare with."
