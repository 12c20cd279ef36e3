"""Aggregation of frame scores into the paper's Table 1: per step, per horizon, averaged; Markdown/CSV/JSON.

- Per (forecast, step): mean ``cd``, ``cd_sum``, ``emd`` and ``seconds`` over scored frames.
- Per setting ``<dataset>-<h>s``: the mean over every frame whose forecast time is at most ``h``,
  from the method's forecast artifact with the shortest horizon that reaches ``h`` (a 1 s model
  scores the 1 s setting, a 3 s model the 3 s one, as in the paper); ``<dataset>-avg`` is the mean
  over all steps of the method's longest forecast.
A frame whose predicted or true cloud is empty has no metrics; it is counted as ``empty``.
"""

from __future__ import annotations

import io
import math
from typing import TYPE_CHECKING

import numpy as np

from schemas.reports import SettingRecord

if TYPE_CHECKING:
    import pandas as pd

BASELINE_ORDER = ("Identity", "GT-Ego", "Est-Ego", "Align-ICP", "SceneFlow", "Align-ICP+fill")
"""The paper's five baselines in its column order, then ours (Align-ICP+fill: stages.baselines.methods)."""
ORACLE_ORDER = ("True-Ego (oracle)",)
"""Methods that see the future (stages.baselines.methods.ORACLE_LABELS): listed after the baselines,
never bold, never a rival or a finding."""
METRICS = ("cd", "emd")
METRIC_NAMES = {"cd": "CD (m^2)", "emd": "EMD (m)", "cd_sum": "CD-sum (m^2)"}


def _clean(value: float) -> float | None:
    """NaN -> None for JSON."""
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else float(value)


def step_records(frames: pd.DataFrame) -> list[dict]:
    """One record per (method, forecast, step): method, step, seconds, cd, cd_sum, emd, frames, empty."""
    records = []
    for (method, forecast, step), group in frames.groupby(["method", "forecast", "step"], sort=True):
        scored = group.dropna(subset=["cd"])
        records.append(
            {
                "method": method,
                "forecast": forecast,
                "step": int(step),
                "seconds": float(group["seconds"].mean()),
                "cd": _clean(scored["cd"].mean()),
                "cd_sum": _clean(scored["cd_sum"].mean()),
                "emd": _clean(scored["emd"].mean()),
                "frames": len(scored),
                "empty": int(len(group) - len(scored)),
            }
        )
    return records


def frame_interval(frames: pd.DataFrame) -> float:
    """Median forecast time of step 1 (s): the frame interval."""
    first = frames.loc[frames["step"] == 1, "seconds"]
    return float(first.median()) if len(first) else float(frames["seconds"].min())


def setting_records(frames: pd.DataFrame, horizons: tuple[float, ...], dataset: str) -> list[SettingRecord]:
    """One record per (setting, method): per method (by name), its horizons (s) in order, then its average."""
    half = frame_interval(frames) / 2
    reach = frames.groupby("forecast")["seconds"].max()
    records = []
    for method, rows in frames.groupby("method", sort=True):
        forecasts = reach[rows["forecast"].unique()].sort_values()
        for horizon in horizons:
            covering = forecasts[forecasts >= horizon - half]
            if len(covering):
                chosen = covering.index[0]
                subset = rows[(rows["forecast"] == chosen) & (rows["seconds"] <= horizon + half)]
                records.append(_setting(f"{dataset}-{horizon:g}s", horizon, method, chosen, subset))
        longest = forecasts.index[-1]
        records.append(_setting(f"{dataset}-avg", float(forecasts.iloc[-1]), method, longest,
                                rows[rows["forecast"] == longest]))
    return records


def _setting(setting: str, horizon: float, method: str, forecast: str, rows: pd.DataFrame) -> SettingRecord:
    """The record of one setting from the frame scores it covers (rows without ``cd`` count as empty)."""
    scored = rows.dropna(subset=["cd"])
    return SettingRecord(
        setting=setting,
        horizon=horizon,
        method=method,
        forecast=forecast,
        cd=_clean(scored["cd"].mean()),
        cd_sum=_clean(scored["cd_sum"].mean()),
        emd=_clean(scored["emd"].mean()),
        frames=len(scored),
        empty=int(len(rows) - len(scored)),
    )


def settings_frame(settings: list[SettingRecord]) -> pd.DataFrame:
    """The records as a frame: one row per record, one column per field."""
    import pandas as pd

    return pd.DataFrame([record.model_dump() for record in settings])


def method_order(methods: list[str]) -> list[str]:
    """Baselines in the paper's column order, the oracles, then the other methods (SPFNet variants) by name."""
    known = [m for m in (*BASELINE_ORDER, *ORACLE_ORDER) if m in methods]
    return known + sorted(m for m in methods if m not in known)


def table1(settings: list[SettingRecord]) -> pd.DataFrame:
    """Rows (setting, metric), columns methods: the Table-1 layout."""
    import pandas as pd

    frame = settings_frame(settings)
    methods = method_order(sorted(frame["method"].unique()))
    rows = []
    for setting in dict.fromkeys(frame["setting"]):
        part = frame[frame["setting"] == setting].set_index("method")
        for metric in METRICS:
            row = {"setting": setting, "metric": METRIC_NAMES[metric]}
            row.update({m: part[metric].get(m, np.nan) for m in methods})
            rows.append(row)
    return pd.DataFrame(rows, columns=["setting", "metric", *methods])


def table_csv(table: pd.DataFrame) -> str:
    buffer = io.StringIO()
    table.to_csv(buffer, index=False, float_format="%.4f")
    return buffer.getvalue()


def table_markdown(table: pd.DataFrame) -> str:
    """GitHub Markdown of the Table-1 frame; the best (lowest) value of each row in bold (oracles never)."""
    import pandas as pd

    methods = list(table.columns[2:])
    lines = ["| Setting | Metric | " + " | ".join(methods) + " |", "|---|---|" + "---:|" * len(methods)]
    for _, row in table.iterrows():
        values = [row[m] for m in methods]
        finite = [row[m] for m in methods if m not in ORACLE_ORDER and row[m] is not None and not pd.isna(row[m])]
        best = min(finite) if finite else None
        cells = []
        for m, v in zip(methods, values, strict=True):
            if v is None or pd.isna(v):
                cells.append("-")
            else:
                text = f"{v:.3f}"
                cells.append(f"**{text}**" if v == best and m not in ORACLE_ORDER else text)
        lines.append(f"| {row['setting']} | {row['metric']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def findings(settings: list[SettingRecord]) -> list[str]:
    """Plain sentences: where each non-baseline method does and does not beat every baseline."""
    import pandas as pd

    frame = settings_frame(settings)
    ours = [m for m in method_order(sorted(frame["method"].unique()))
            if m not in BASELINE_ORDER and m not in ORACLE_ORDER]
    lines = []
    for method in ours:
        for setting in dict.fromkeys(frame["setting"]):
            part = frame[frame["setting"] == setting].set_index("method")
            if method not in part.index:
                continue
            for metric in METRICS:
                mine = part.at[method, metric]
                rivals = part.loc[[m for m in BASELINE_ORDER if m in part.index], metric].dropna()
                if mine is None or pd.isna(mine) or rivals.empty:
                    continue
                better = rivals[rivals < mine]
                name = METRIC_NAMES[metric]
                if better.empty:
                    lines.append(f"{method} beats every baseline on {name} at {setting} ({mine:.3f} vs best "
                                 f"{rivals.idxmin()} {rivals.min():.3f}).")
                else:
                    losers = ", ".join(f"{m} {v:.3f}" for m, v in better.sort_values().items())
                    lines.append(f"{method} does NOT beat every baseline on {name} at {setting} ({mine:.3f}; "
                                 f"better: {losers}).")
    return lines


def report_markdown(
    table: pd.DataFrame, settings: list[SettingRecord], truth: str, emd_points: int, seed: int, sources: dict[str, str]
) -> str:
    """The whole scan report: protocol, Table 1, findings, and which artifact gave each column."""
    truth_text = ("the raw scans (points table)" if truth == "points"
                  else "the range-map reconstruction of each true scan (frames table)")
    counts = settings_frame(settings).groupby("method")[["frames", "empty"]].max()
    parts = [
        "# Scan forecasting: Chamfer distance and EMD (Table 1 layout)\n",
        f"Truth: {truth_text}. Predictions: each forecast range map unprojected at its valid mask pixels.\n",
        ("CD: mean over predicted points of the squared distance to the nearest true point plus mean over "
        "true points of the squared distance to the nearest predicted point (m^2; cKDTree both ways). "
        "`cd_sum` in the JSON is the paper's sum form.\n"),
        (f"EMD: exact one-to-one assignment (Hungarian, scipy linear_sum_assignment) between random "
        f"subsamples of {emd_points} points of each cloud (fewer when a cloud is smaller: both take the "
        f"smaller size), drawn without replacement with a seed derived from ({seed}, sequence, origin "
        "frame, step); value = mean matched Euclidean distance (m).\n"),
        ("Settings: `<dataset>-<h>s` averages every forecast frame up to h seconds ahead; "
        "`<dataset>-avg` averages all forecast steps. Best value per row in bold.\n"),
        table_markdown(table),
        "## Findings\n",
        *(f"- {line}" for line in findings(settings) or ["No non-baseline method was scored."]),
        "",
        "## Sources\n",
        "| Method | Forecast artifact | Frames scored | Empty predictions |",
        "|---|---|---:|---:|",
        *(f"| {m} | {sources[m]} | {int(counts.at[m, 'frames'])} | {int(counts.at[m, 'empty'])} |"
          for m in method_order(list(sources))),
        "",
    ]
    return "\n".join(parts)
