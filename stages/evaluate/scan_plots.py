"""Pictures of forecast scans (matplotlib, Agg backend): bird's-eye views and range maps.

Functions take arrays and return PNG bytes; nothing here reads or writes files.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stages.core.plots import png_bytes, pyplot

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def _png(figure: Figure) -> bytes:
    return png_bytes(figure, dpi=90)


def _bev(axis: Axes, cloud: np.ndarray, title: str, extent: float) -> None:
    """Scatter x/y (m) of a (K,3) cloud, coloured by height (-3 m to +3 m relative to the sensor)."""
    inside = (np.abs(cloud[:, 0]) < extent) & (np.abs(cloud[:, 1]) < extent)
    axis.scatter(cloud[inside, 0], cloud[inside, 1], c=cloud[inside, 2], s=0.2, cmap="viridis", linewidths=0,
                 vmin=-3.0, vmax=3.0)
    axis.set_xlim(-extent, extent)
    axis.set_ylim(-extent, extent)
    axis.set_aspect("equal")
    axis.set_title(title, fontsize=8)
    axis.tick_params(labelsize=6)


def bev_figure(
    past: np.ndarray, predictions: dict[str, np.ndarray], true: np.ndarray, caption: str, extent: float = 40.0
) -> bytes:
    """One row per method: last past scan | predicted scan | true scan, bird's-eye view, x/y in metres.

    past (K,3) in its own sensor frame; predictions {method: (P,3)} and true (T,3) in the forecast frame.
    """
    rows = max(1, len(predictions))
    figure, axes = pyplot().subplots(rows, 3, figsize=(9, 3 * rows), squeeze=False)
    for row, (method, cloud) in enumerate(predictions.items()):
        _bev(axes[row, 0], past, "past (last observed)", extent)
        _bev(axes[row, 1], cloud, f"{method}: predicted", extent)
        _bev(axes[row, 2], true, "true", extent)
    figure.suptitle(caption, fontsize=9)
    return _png(figure)


def range_figure(
    true: np.ndarray, predictions: dict[str, np.ndarray], caption: str, max_range: float | None = None
) -> bytes:
    """Stacked range maps (H,W) metres: the true one, then each method's prediction (0 = empty).

    Colours span 0..``max_range`` metres (default: the largest true range).
    """
    panels = {"true": true, **predictions}
    max_range = float(true.max()) if max_range is None and true.max() > 0 else (max_range or 1.0)
    figure, axes = pyplot().subplots(len(panels), 1, figsize=(10, 1.2 * len(panels) + 0.6), squeeze=False)
    for axis, (name, image) in zip(axes[:, 0], panels.items(), strict=True):
        shown = np.ma.masked_where(image <= 0, image)
        axis.imshow(shown, cmap="turbo", vmin=0.0, vmax=max_range, aspect="auto", interpolation="nearest")
        axis.set_ylabel(name, fontsize=7, rotation=0, ha="right")
        axis.set_xticks([])
        axis.set_yticks([])
    figure.suptitle(caption, fontsize=9)
    return _png(figure)


def horizon_figure(records: list[dict], metric: str, unit: str) -> bytes:
    """Metric per forecast step (seconds on x), one line per (method, forecast) step record group."""
    figure, axis = pyplot().subplots(figsize=(6, 4))
    groups: dict[tuple[str, str], list[dict]] = {}
    for record in records:
        groups.setdefault((record["method"], record["forecast"]), []).append(record)
    for (method, forecast), group in sorted(groups.items()):
        group = sorted((r for r in group if r[metric] is not None), key=lambda r: r["step"])
        axis.plot([r["seconds"] for r in group], [r[metric] for r in group], marker="o", ms=3,
                  label=f"{method} ({forecast[:6]})")
    axis.set_xlabel("forecast time (s)")
    axis.set_ylabel(f"{metric} ({unit})")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=7)
    return _png(figure)
