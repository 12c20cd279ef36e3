"""The front page of an end-to-end run over several training seeds: every headline number as mean +- std.

Input: per seed, the four evaluations of one end-to-end run (scans, trajectories, detection AP, tracking),
all on the same test drives; only the seeded stages (SPFNet, the detector and its fine-tuning, the
trajectory LSTMs) differ between seeds, so the deterministic baselines have a spread of 0. Output:
``README.md`` with Table 1, the Table 3 analogue, AP and tracking as mean +- standard deviation (ddof 1)
over the seeds, each seed's own value of the SPF2 headline, and a verdict that says "no difference at this
spread" whenever two means are within two standard errors of their difference.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pydantic import Field

from schemas.reports import CategoryTracking, DetectionApRow, SettingRecord, TrajectoryReport
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.errors import InputError
from stages.core.reports import (
    DETECTION_TABLE_FILE,
    detection_ap,
    scan_settings,
    tracking_report,
    trajectory_report,
)
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.evaluate.table1 import ORACLE_ORDER, method_order
from stages.evaluate.table3 import TrajectoryMethod

STAGE = "evaluate-seeds"
EVALUATIONS = ("scans", "trajectories", "detection", "tracking")


class SeedsReportParams(StageParams):
    """What the page says besides its inputs: its title, the seeds, and what each trajectory method is."""

    title: str
    seeds: tuple[int, ...] = Field(min_length=2)
    methods: dict[str, TrajectoryMethod] = Field(default_factory=dict)
    spfnet_choice: str | None = None
    """How the leading SPFNet was chosen among several candidates, said under the heading."""


def mean_std(values: Sequence[float | None]) -> tuple[float, float] | None:
    """(mean, sample standard deviation) of the values, None when any is missing (a seed without a result)."""
    if not values or any(v is None or (isinstance(v, float) and math.isnan(v)) for v in values):
        return None
    array = np.asarray(values, np.float64)
    return float(array.mean()), float(array.std(ddof=1)) if array.size > 1 else 0.0


def cell(values: Sequence[float | None], digits: int = 3) -> str:
    """``mean ± std`` of the values; ``value (seed N only)`` when one seed alone has one (a reference row
    trained with the first seed only); ``-`` otherwise when a seed has none."""
    stats = mean_std(values)
    if stats is not None:
        return f"{stats[0]:.{digits}f} ± {stats[1]:.{digits}f}"
    present = [(i, v) for i, v in enumerate(values) if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if len(present) == 1:
        return f"{present[0][1]:.{digits}f} (seed {present[0][0]} only)"
    return "-"


def comparison(a: Sequence[float], b: Sequence[float]) -> tuple[float, bool]:
    """(mean(a) - mean(b), whether it exceeds two standard errors of the difference of means)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    diff = float(a.mean() - b.mean())
    se = math.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    return diff, abs(diff) > 2.0 * se


def _score(record: SettingRecord | DetectionApRow | CategoryTracking | None, metric: str) -> float | None:
    """Field ``metric`` of a seed's record (e.g. ``cd``, ``ap_bev``, ``samota``); None where the seed has no such
    record."""
    return None if record is None else getattr(record, metric)


def table1_section(runs: list[dict[str, Artifact]]) -> list[str]:
    """Table 1 over seeds: rows (setting, CD / EMD), one column per method, cells mean ± std."""
    per_seed = [scan_settings(run["scans"]) for run in runs]
    methods = method_order(sorted({r.method for r in per_seed[0]}))
    settings = list(dict.fromkeys(r.setting for r in per_seed[0]))
    lookup = [{(r.setting, r.method): r for r in seed} for seed in per_seed]
    lines = ["| Setting | Metric | " + " | ".join(methods) + " |", "|---|---|" + "---:|" * len(methods)]
    for setting in settings:
        for metric, label in (("cd", "CD (m^2)"), ("emd", "EMD (m)")):
            cells = [cell([_score(seed.get((setting, m)), metric) for seed in lookup]) for m in methods]
            lines.append(f"| {setting} | {label} | " + " | ".join(cells) + " |")
    oracles = [m for m in methods if m in ORACLE_ORDER]
    note = f" {', '.join(oracles)} use future information (oracles, never ranked)." if oracles else ""
    return ["## Scan forecasting (Table 1 layout), mean ± std over seeds", "",
            f"Truth: the raw scans.{note} Per seed: `seed-N/scans/`.", "", *lines, ""]


def _method_values(reports: list[TrajectoryReport], name: str, key: str) -> list[Any]:
    """Each seed's ``key`` (``aade``, ``afde`` or ``matched_share``) of method ``name`` (None in a seed that
    did not evaluate it)."""
    return [None if (scores := report.methods.get(name)) is None else getattr(scores, key) for report in reports]


def table3_section(runs: list[dict[str, Artifact]], methods: dict[str, TrajectoryMethod]) -> list[str]:
    """The Table 3 analogue over seeds: AADE / AFDE (K = 1, 20) mean ± std, matched % by step (mean)."""
    reports = [trajectory_report(run["trajectories"]) for run in runs]
    recalls = ", ".join(f"{r.common_recall:.3f}" for r in reports)
    rows: dict[tuple[str, str], dict[int, str]] = {}
    info: dict[tuple[str, str], TrajectoryMethod] = {}
    for name, method in methods.items():
        if name in reports[0].methods:
            key = (method.detector, method.row)
            rows.setdefault(key, {})[method.samples] = name
            info.setdefault(key, method)
    lines = [
        (f"AADE / AFDE in metres, each seed integrated up to its own common recall ({recalls}); matched: % of "
        "trajectories whose position at step 1..N is a detection on that step's forecast scan (mean over seeds)."),
        "",
        "| pipeline | detector | method | AADE K=1 | AFDE K=1 | AADE K=20 | AFDE K=20 | matched % by step |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    for key, by_k in rows.items():
        one, twenty = by_k.get(1), by_k.get(20)
        shares = _method_values(reports, one or twenty, "matched_share")
        matched = "-" if shares[0] is None else " ".join(f"{100 * v:.0f}" for v in np.mean(shares, axis=0))
        values = [cell(_method_values(reports, n, k)) if n else "-" for n in (one, twenty) for k in ("aade", "afde")]
        lines.append(f"| {info[key].pipeline} | {info[key].detector} | {info[key].row} | {values[0]} | {values[1]} | "
                     f"{values[2]} | {values[3]} | {matched} |")
    return ["## Trajectories (Table 3 analogue), mean ± std over seeds", "", *lines, "",
            "**Verdict.** " + seeds_verdict(reports, methods), ""]


def _rival(reports: list[TrajectoryReport], methods: dict[str, TrajectoryMethod], keep: Callable[[TrajectoryMethod], bool]
           ) -> str | None:
    """The method among those ``keep`` selects with the lowest mean AADE over seeds (all seeds scored)."""
    scored = [(stats[0], n) for n, m in methods.items()
              if keep(m) and (stats := mean_std(_method_values(reports, n, "aade"))) is not None]
    return min(scored)[1] if scored else None


def seeds_verdict(reports: list[TrajectoryReport], methods: dict[str, TrajectoryMethod]) -> str:
    """The SPF2 headline against the best detect-then-forecast method (K = 1 and 20) and the tracker-only
    control of the same detector: a difference counts only when it exceeds two standard errors."""
    head = next((n for n, m in methods.items() if m.headline), None)
    spf2 = None if head is None else _method_values(reports, head, "aade")
    if head is None or mean_std(spf2) is None:
        return "No SPF2 headline result in every seed (no true positive up to a seed's common recall)."
    detector = methods[head].detector
    seeds = ", ".join(f"{v:.3f}" for v in spf2)
    sentences = [f"{methods[head].row} [{detector}]: AADE {cell(spf2)} m (seeds: {seeds})."]
    rivals = [(f"the best detect-then-forecast method with K = {k}", lambda m, k=k: m.pipeline == "detect-then-forecast"
               and m.detector == detector and m.samples == k) for k in (1, 20)]
    rivals.append(("the tracker-only control", lambda m: m.pipeline == "tracker only" and m.detector == detector))
    for what, keep in rivals:
        rival = _rival(reports, methods, keep)
        if rival is None:
            continue
        other = _method_values(reports, rival, "aade")
        diff, significant = comparison(spf2, other)
        outcome = (("SPF2 is lower" if diff < 0 else "SPF2 is higher") + f" by {abs(diff):.3f} m"
                   if significant else f"no difference at this spread (difference {diff:+.3f} m within two standard errors)")
        sentences.append(f"Against {what} ({methods[rival].row}: {cell(other)} m): {outcome}.")
    return " ".join(sentences)


def _row_key(row: DetectionApRow) -> tuple[str, str, str, str, float]:
    """What identifies an AP row across seeds: (detections label, scans, step, class, IoU)."""
    return row.label, row.scans, str(row.step), row.category, row.iou


def detection_section(runs: list[dict[str, Artifact]]) -> list[str]:
    """AP|R40 BEV / 3D over seeds, one row per (detections, scans, step, class, IoU)."""
    per_seed = [detection_ap(run["detection"]) for run in runs]
    lookup = [{_row_key(r): r for r in seed} for seed in per_seed]
    lines = ["| detections | scans | step | class | IoU | AP BEV | AP 3D |", "|---|---|---|---|---:|---:|---:|"]
    for row in per_seed[0]:
        k = _row_key(row)
        bev = cell([_score(seed.get(k), "ap_bev") for seed in lookup], 1)
        box3d = cell([_score(seed.get(k), "ap_3d") for seed in lookup], 1)
        lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | {k[4]} | {bev} | {box3d} |")
    return ["## Detection (AP|R40 in percent), mean ± std over seeds", "",
            f"Area and visibility rule as in each seed's `{DETECTION_TABLE_FILE}` (the tracking table's too).", "",
            *lines, ""]


def tracking_section(runs: list[dict[str, Artifact]]) -> list[str]:
    """sAMOTA / AMOTA / MOTA over seeds per tracked method and class."""
    per_seed = [tracking_report(run["tracking"]) for run in runs]
    lines = ["| method | class | sAMOTA | AMOTA | MOTA |", "|---|---|---:|---:|---:|"]
    for name, classes in per_seed[0].methods.items():
        for category in classes:
            results: list[CategoryTracking | None] = [seed.methods.get(name, {}).get(category) for seed in per_seed]
            values = [cell([_score(r, m) for r in results]) for m in ("samota", "amota")]
            mota = cell([None if r is None else r.clear_mot.mota for r in results])
            lines.append(f"| {name} | {category} | {values[0]} | {values[1]} | {mota} |")
    return ["## Tracking, mean ± std over seeds", "", *lines, ""]


def seeds_markdown(params: SeedsReportParams, runs: list[dict[str, Artifact]]) -> str:
    """The front page text over seeds (links relative to the report folder)."""
    seeds = ", ".join(map(str, params.seeds))
    pages = ", ".join(f"[seed {s}](seed-{s}/README.md)" for s in params.seeds)
    return "\n".join([
        f"# {params.title}: end-to-end results over {len(params.seeds)} training seeds ({seeds})",
        "",
        ("Every number is the mean ± standard deviation (ddof 1) over the seeds of the seeded stages (SPFNet, the "
        "learned detector and its fine-tuning, the trajectory LSTMs, whose validation drives are drawn by the seed too); the test drives and the deterministic "
        f"baselines are the same in every seed (their spread is 0). One page per seed: {pages}."),
        "",
        *([params.spfnet_choice, ""] if params.spfnet_choice else []),
        *table1_section(runs),
        *table3_section(runs, params.methods),
        *detection_section(runs),
        *tracking_section(runs),
        "## Artifacts",
        "",
        *[f"- seed {s}: " + ", ".join(f"{kind} `{run[kind].version}`" for kind in EVALUATIONS)
          for s, run in zip(params.seeds, runs, strict=True)],
        "",
    ])


def run_evaluate_seeds(store: ArtifactStore, params: SeedsReportParams, runs: list[dict[str, str]]) -> Artifact:
    """Publish the front page over seeds from each seed's evaluations ({kind: version} per seed, kinds
    ``scans``, ``trajectories``, ``detection``, ``tracking``), in the order of ``params.seeds``."""
    if len(runs) != len(params.seeds):
        raise InputError(f"run_evaluate_seeds: {len(runs)} runs for seeds {params.seeds}")
    missing = [f"seed {s}: {k}" for s, run in zip(params.seeds, runs, strict=True) for k in EVALUATIONS if k not in run]
    if missing:
        raise InputError(f"run_evaluate_seeds: missing evaluations ({', '.join(missing)})")
    arts = [{kind: store.get(run[kind]) for kind in EVALUATIONS} for run in runs]

    def build(writer: ArtifactWriter) -> None:
        writer.write_bytes("README.md", seeds_markdown(params, arts).encode())

    inputs = sorted({art.version for run in arts for art in run.values()})
    return store.run_stage(STAGE, code_identity(__name__), params, inputs, build)
