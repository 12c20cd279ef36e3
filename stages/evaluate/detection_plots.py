"""Bird's-eye view of a scan with its detected (and optionally its true) boxes, as PNG bytes."""

from __future__ import annotations

import numpy as np

from stages.core.plots import png_bytes, pyplot
from stages.geometry.boxes import bev_corners, check_boxes

CLASS_COLOURS = {"Car": "tab:red", "Pedestrian": "tab:blue", "Cyclist": "tab:orange"}


def detections_bev_png(
    points: np.ndarray, boxes: np.ndarray, categories: list[str], scores: np.ndarray, title: str,
    x_range: tuple[float, float] = (-40.0, 70.0), y_range: tuple[float, float] = (-40.0, 40.0),
    true_boxes: np.ndarray | None = None,
) -> bytes:
    """Points (P, 3+) from above (grey, darker = higher), detected boxes (N, 7) outlined in their
    class colour with the score and a heading tick, true boxes (M, 7) dashed green; metres, sensor frame."""
    xyz = np.asarray(points)[:, :3]
    inside = (xyz[:, 0] >= x_range[0]) & (xyz[:, 0] < x_range[1]) & (xyz[:, 1] >= y_range[0]) & (xyz[:, 1] < y_range[1])
    plt = pyplot()
    figure, axis = plt.subplots(figsize=(8, 8 * (y_range[1] - y_range[0]) / (x_range[1] - x_range[0]) + 0.5))
    axis.scatter(xyz[inside, 0], xyz[inside, 1], c=xyz[inside, 2], s=0.15, cmap="Greys", vmin=-2.5, vmax=1.5,
                 linewidths=0)
    if true_boxes is not None and len(true_boxes):
        for corners in bev_corners(check_boxes(true_boxes)):
            ring = np.vstack([corners, corners[:1]])
            axis.plot(ring[:, 0], ring[:, 1], "--", color="tab:green", linewidth=0.8)
    boxes = check_boxes(boxes)
    for box, corners, category, score in zip(boxes, bev_corners(boxes), categories, scores, strict=True):
        colour = CLASS_COLOURS.get(category, "tab:purple")
        ring = np.vstack([corners, corners[:1]])
        axis.plot(ring[:, 0], ring[:, 1], color=colour, linewidth=1.0)
        front = corners[[0, 3]].mean(axis=0)
        axis.plot([box[0], front[0]], [box[1], front[1]], color=colour, linewidth=1.0)
        axis.text(box[0], box[1], f"{score:.2f}", fontsize=5, color=colour)
    handles = [plt.Line2D([], [], color=c, label=n) for n, c in CLASS_COLOURS.items()]
    if true_boxes is not None:
        handles.append(plt.Line2D([], [], color="tab:green", linestyle="--", label="truth"))
    axis.legend(handles=handles, fontsize=7, loc="upper right")
    axis.set_xlim(*x_range)
    axis.set_ylim(*y_range)
    axis.set_aspect("equal")
    axis.set_xlabel("x (m, forward)", fontsize=8)
    axis.set_ylabel("y (m, left)", fontsize=8)
    axis.set_title(title, fontsize=9)
    return png_bytes(figure, dpi=110)
