"""Data-scaling report: scan and pose forecasting as a function of the number of unlabeled training drives.

Inputs, all on the same held-out test drives: the training subsets (first n training drives, one per size),
the scan evaluation of the Identity baseline, and per seed one scan evaluation of each size's SPFNet model
and one trajectory evaluation holding each size's SPF2 trajectories (method :func:`spf2_method`) and the
detect-then-forecast references. Output: ``scaling.json`` (one row per method and size: each seed's values
and mean ± std over seeds), ``README.md`` (the front page: the table, the plot, each seed's values and the
closing note) and ``scaling.png`` (CD, EMD, AADE and AFDE over training drives, error bars of one std).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence

import numpy as np
from pydantic import Field

from schemas.meta import ScalingMeta, SequenceMeta
from schemas.reports import TrajectoryReport
from stages.core.code_identity import code_identity
from stages.core.config import StageParams
from stages.core.datasets import load_dataset
from stages.core.errors import InputError
from stages.core.plots import pyplot
from stages.core.reports import scan_settings, trajectory_report
from stages.core.sequences import frames_table
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter

STAGE = "evaluate-scaling"
REPORT_JSON, FRONT_PAGE, PLOT = "scaling.json", "README.md", "scaling.png"
METRICS = ("cd", "emd", "aade", "afde")
LABELS = {"cd": "CD (m^2)", "emd": "EMD (m)", "aade": "SPF2 AADE (m)", "afde": "SPF2 AFDE (m)"}
IDENTITY = "Identity"
SPF2 = "SPF2"
SPF2_ROW = "SPF2 (SPFNet)"
"""The table's name of the SPF2 rows, whose CD / EMD are those of its SPFNet's scan forecasts."""

Values = dict[str, float | None]
"""{metric: value} of one method, size and seed (None: not scored, or not measurable)."""


class ScalingReportParams(StageParams):
    """What the scaling report says besides its inputs."""

    title: str
    drives: tuple[int, ...] = Field(min_length=1)
    """Training-set sizes (drives), in the order of the subsets and of each seed's scan evaluations."""
    seeds: tuple[int, ...] = Field(min_length=1)
    """Training seeds, in the order of the per-seed evaluations."""
    labelled_drives: int = Field(ge=1)
    """Training drives whose boxes the detector (and the reference's LSTM) learnt from: the first ones."""
    references: tuple[str, ...] = ()
    """Detect-then-forecast methods of each trajectory evaluation, shown as reference rows."""
    detector: str = ""
    """What detects in SPF2 (said under the heading)."""
    budget: str = ""
    """The training budget of every model (said in the closing note)."""


def spf2_method(drives: int) -> str:
    """The trajectory-evaluation name of SPF2 with the SPFNet model trained on ``drives`` drives."""
    return f"SPF2 ({drives} training drives)"


def average_scores(evaluation: Artifact) -> dict[str, dict[str, float | None]]:
    """{method: {"cd": m^2, "emd": m, "frames": n}} over all steps (the ``*-avg`` setting) of a scan evaluation."""
    return {
        record.method: {"cd": record.cd, "emd": record.emd, "frames": record.frames}
        for record in scan_settings(evaluation)
        if record.setting.endswith("-avg")
    }


def only_method_scores(evaluation: Artifact) -> Values:
    """{"cd", "emd"} of a scan evaluation that scored one method (InputError otherwise)."""
    scores = average_scores(evaluation)
    if len(scores) != 1:
        raise InputError(f"evaluation {evaluation.version} scored {sorted(scores)}; expected one method")
    (values,) = scores.values()
    return {"cd": values["cd"], "emd": values["emd"]}


def driving_hours(store: ArtifactStore, dataset: str) -> float:
    """Hours of driving in a dataset: per sequence, frames x the median time between frames."""
    seconds = 0.0
    for sequence in load_dataset(store, dataset).sequences:
        frames = sequence.read_meta(SequenceMeta).num_frames
        stamps = frames_table(sequence, columns=["timestamp"]).column("timestamp").to_numpy()
        seconds += frames * float(np.median(np.diff(stamps))) if stamps.size > 1 else 0.0
    return seconds / 3600.0


def stats(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """{"mean", "std" (ddof 1; None below 2 values), "n"} over the values that are there."""
    present = np.asarray([v for v in values if v is not None and not math.isnan(v)], np.float64)
    if not present.size:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(present.mean()), "std": float(present.std(ddof=1)) if present.size > 1 else None,
            "n": int(present.size)}


def row(method: str, drives: int | None, hours: float | None, per_seed: dict[int, Values]) -> dict[str, object]:
    """One row of the report: each seed's values and their mean ± std per metric."""
    filled = {str(seed): {m: values.get(m) for m in METRICS} for seed, values in per_seed.items()}
    return {"method": method, "drives": drives, "hours": hours, "per_seed": filled,
            "stats": {m: stats([v[m] for v in filled.values()]) for m in METRICS}}


def scaling_rows(
    params: ScalingReportParams, hours: list[float], identity: Values, scans: list[list[Values]],
    reports: list[TrajectoryReport],
) -> list[dict[str, object]]:
    """SPF2 rows (one per size), then Identity (scans only) and the references (trajectories only)."""
    rows = []
    for i, (drives, driven) in enumerate(zip(params.drives, hours, strict=True)):
        per_seed = {}
        for seed, seed_scans, report in zip(params.seeds, scans, reports, strict=True):
            method = report.methods[spf2_method(drives)]
            per_seed[seed] = {**seed_scans[i], "aade": method.aade, "afde": method.afde}
        rows.append(row(SPF2, drives, driven, per_seed))
    rows.append(row(IDENTITY, None, None, {seed: identity for seed in params.seeds}))
    for name in params.references:
        rows.append(row(name, None, None, {
            seed: {"aade": report.methods[name].aade, "afde": report.methods[name].afde}
            for seed, report in zip(params.seeds, reports, strict=True)
        }))
    return rows


def spread(stat: dict[str, float | int | None], seeds: int, digits: int) -> str:
    """``mean ± std`` (``mean`` for one value; ``(n of K seeds)`` when some seed has none; ``-`` for none)."""
    if stat["mean"] is None:
        return "-"
    text = f"{stat['mean']:.{digits}f}" + ("" if stat["std"] is None else f" ± {stat['std']:.{digits}f}")
    return text if stat["n"] == seeds else f"{text} ({stat['n']} of {seeds} seeds)"


def digits_of(metric: str) -> int:
    return 4 if metric in ("cd", "emd") else 3


def value_text(value: float | None, metric: str) -> str:
    return "-" if value is None else f"{value:.{digits_of(metric)}f}"


def size_cells(r: dict[str, object]) -> tuple[str, str]:
    """(training drives, driving hours) cells of a row: ``-`` for a reference row."""
    if r["drives"] is None:
        return "-", "-"
    return str(r["drives"]), f"{r['hours']:.3g}"


def main_table(rows: list[dict[str, object]], seeds: int) -> list[str]:
    lines = ["| method | training drives | driving (h) | " + " | ".join(LABELS[m] for m in METRICS) + " |",
             "|---|---:|---:|" + "---:|" * len(METRICS)]
    for r in rows:
        drives, hours = size_cells(r)
        name = SPF2_ROW if r["method"] == SPF2 else f"{r['method']} (reference)"
        cells = [spread(r["stats"][m], seeds, digits_of(m)) for m in METRICS]
        lines.append(f"| {name} | {drives} | {hours} | " + " | ".join(cells) + " |")
    return lines


def seed_table(rows: list[dict[str, object]]) -> list[str]:
    lines = ["| method | training drives | seed | " + " | ".join(LABELS[m] for m in METRICS) + " |",
             "|---|---:|---:|" + "---:|" * len(METRICS)]
    for r in rows:
        drives = "-" if r["drives"] is None else str(r["drives"])
        for seed, values in r["per_seed"].items():
            cells = [value_text(values[m], m) for m in METRICS]
            name = SPF2_ROW if r["method"] == SPF2 else r["method"]
            lines.append(f"| {name} | {drives} | {seed} | " + " | ".join(cells) + " |")
    return lines


def change_sentence(metric: str, first: dict[str, object], last: dict[str, object]) -> str:
    """How ``metric`` of SPF2 changed from the smallest to the largest size, judged by two standard errors."""
    a, b = first["stats"][metric], last["stats"][metric]
    name = LABELS[metric].split(" (")[0]
    if a["mean"] is None or b["mean"] is None:
        return f"{name} is not measurable at every size."
    diff = b["mean"] - a["mean"]
    unit = "m^2" if metric == "cd" else "m"
    went = (f"{name} went from {a['mean']:.{digits_of(metric)}f} with {first['drives']} training drives to "
            f"{b['mean']:.{digits_of(metric)}f} with {last['drives']} ({diff:+.{digits_of(metric)}f} {unit})")
    if a["std"] is None or b["std"] is None:
        return f"{went}; with one seed there is no spread to judge the difference by."
    se = math.sqrt(a["std"] ** 2 / a["n"] + b["std"] ** 2 / b["n"])
    if abs(diff) > 2.0 * se:
        verdict = "improved" if diff < 0 else "got worse"
        return f"{went}: it {verdict} by more than two standard errors ({2.0 * se:.{digits_of(metric)}f} {unit})."
    return f"{went}: no difference at this spread (within two standard errors, {2.0 * se:.{digits_of(metric)}f} {unit})."


def closing_note(params: ScalingReportParams, rows: list[dict[str, object]]) -> str:
    """Whether SPF2's AADE (and CD) improved with more unlabeled drives, and by how much, at the stated budget."""
    spf2 = [r for r in rows if r["method"] == SPF2]
    if len(spf2) < 2:
        return f"One training-set size: nothing to compare. Budget: {params.budget}."
    first, last = spf2[0], spf2[-1]
    return " ".join([change_sentence("aade", first, last), change_sentence("cd", first, last),
                     f"Budget: {params.budget}."])


def scaling_markdown(params: ScalingReportParams, rows: list[dict[str, object]], recalls: list[float]) -> str:
    """The front page: what was run, the table of mean ± std, the plot, each seed's values, the closing note."""
    seeds = ", ".join(map(str, params.seeds))
    recall_text = ", ".join(f"seed {s}: {r:.3f}" for s, r in zip(params.seeds, recalls, strict=True))
    return "\n".join([
        f"# {params.title}: data scaling of SPF2 over {len(params.seeds)} seed(s) ({seeds})",
        "",
        (f"For each size n, SPFNet is trained on the first n training drives (no labels) and forecasts the fixed "
         f"test drives; SPF2 detects and tracks on those forecasts. Detector: {params.detector}. The first "
         f"{params.labelled_drives} training drive(s) are the labelled ones (in every training set). CD / EMD: "
         "SPFNet's scan forecasts, mean over every forecast step. AADE / AFDE: SPF2 with estimated ego, K = 1, "
         "integrated up to the common recall of each seed's one trajectory evaluation of every size and the "
         f"references ({recall_text}). Driving hours: frames x the time between frames. Cells: mean ± standard "
         "deviation (ddof 1) over the seeds. The references depend on the test drives, the labelled drives and "
         "the seed, not on n: Identity (scans) and detect-then-forecast on the real past scans (trajectories)."),
        "",
        *main_table(rows, len(params.seeds)),
        "",
        f"![CD, EMD, SPF2 AADE and AFDE over training drives]({PLOT})",
        "",
        f"**Closing note.** {closing_note(params, rows)}",
        "",
        "## Each seed",
        "",
        *seed_table(rows),
        "",
    ])


def scaling_figure(rows: list[dict[str, object]]) -> bytes:
    """PNG: CD, EMD, SPF2 AADE and AFDE over training drives (mean, error bar one std, each seed a dot), the
    references as horizontal lines."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 6.4), dpi=110)
    spf2 = [r for r in rows if r["method"] == SPF2]
    xs = [r["drives"] for r in spf2]
    for ax, metric in zip(axes.flat, METRICS, strict=True):
        means = [np.nan if r["stats"][metric]["mean"] is None else r["stats"][metric]["mean"] for r in spf2]
        errors = [r["stats"][metric]["std"] or 0.0 for r in spf2]
        ax.errorbar(xs, means, yerr=errors, marker="o", capsize=4, label=SPF2_ROW)
        for r in spf2:
            dots = [v[metric] for v in r["per_seed"].values() if v[metric] is not None]
            ax.scatter([r["drives"]] * len(dots), dots, s=10, color="grey", zorder=3)
        for r in rows:
            mean = r["stats"][metric]["mean"]
            if r["drives"] is None and mean is not None:
                ax.axhline(mean, linestyle="--", linewidth=1, label=r["method"], color=f"C{rows.index(r) % 10}")
        ax.set_xticks(xs, [f"{r['drives']}\n{r['hours']:.3g} h" for r in spf2])
        ax.set_xlabel("training drives (driving hours)")
        ax.set_ylabel(LABELS[metric])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Held-out scan and pose forecasting vs. unlabeled training data")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def check_shapes(params: ScalingReportParams, subsets: list[str], scans: list[list[str]],
                 trajectories: list[str]) -> None:
    """InputError naming the input whose length does not match the sizes or the seeds."""
    if len(subsets) != len(params.drives):
        raise InputError(f"subsets: {len(subsets)} datasets for {len(params.drives)} training-set sizes")
    if len(scans) != len(params.seeds) or any(len(s) != len(params.drives) for s in scans):
        raise InputError(f"scans: expected {len(params.seeds)} seeds x {len(params.drives)} sizes of scan evaluations")
    if len(trajectories) != len(params.seeds):
        raise InputError(f"trajectories: {len(trajectories)} evaluations for {len(params.seeds)} seeds")


def seed_trajectories(evaluation: Artifact, params: ScalingReportParams) -> TrajectoryReport:
    """The report of one seed's trajectory evaluation; InputError naming it when a size's SPF2 or a reference
    is missing."""
    report = trajectory_report(evaluation)
    missing = [n for n in (*map(spf2_method, params.drives), *params.references) if n not in report.methods]
    if missing:
        raise InputError(f"trajectories: evaluation {evaluation.version} has no methods {missing}")
    return report


def run_evaluate_scaling(
    store: ArtifactStore, params: ScalingReportParams, subsets: list[str], identity: str,
    scans: list[list[str]], trajectories: list[str],
) -> Artifact:
    """Publish the scaling report: ``subsets`` (one dataset per size), ``identity`` (scan evaluation),
    ``scans[seed][size]`` (single-model scan evaluations) and ``trajectories[seed]`` (trajectory evaluations)."""
    check_shapes(params, subsets, scans, trajectories)
    hours = [driving_hours(store, subset) for subset in subsets]
    scores = [[only_method_scores(store.get(v)) for v in seed] for seed in scans]
    reports = [seed_trajectories(store.get(v), params) for v in trajectories]
    rows = scaling_rows(params, hours, only_method_scores(store.get(identity)), scores, reports)
    recalls = [report.common_recall for report in reports]

    def build(writer: ArtifactWriter) -> None:
        writer.write_json(REPORT_JSON, {"labelled_drives": params.labelled_drives, "seeds": list(params.seeds),
                                        "common_recall": dict(zip(map(str, params.seeds), recalls, strict=True)),
                                        "rows": rows})
        writer.write_bytes(FRONT_PAGE, scaling_markdown(params, rows, recalls).encode())
        writer.write_bytes(PLOT, scaling_figure(rows))
        writer.write_meta(ScalingMeta(
            scans={str(s): dict(zip(map(str, params.drives), seed, strict=True)) for s, seed in zip(params.seeds, scans, strict=True)},
            trajectories=dict(zip(map(str, params.seeds), trajectories, strict=True)), identity=identity,
        ))

    inputs = [*subsets, identity, *(v for seed in scans for v in seed), *trajectories]
    key = json.dumps({"subsets": subsets, "identity": identity, "scans": scans, "trajectories": trajectories})
    return store.run_stage(STAGE, code_identity(__name__), params, list(dict.fromkeys(inputs)), build, extra_key=key)
