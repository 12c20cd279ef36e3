"""Typed records of the reports one stage writes and others read: the scan evaluation's settings and the
trajectory evaluation's report.

A writer builds these models and serialises them (``stages.core.reports``, which also owns the file names);
a reader gets them back validated (``stages.core.reports.scan_settings``, ``trajectory_report``), so no
consumer indexes a report's JSON by hand. Every model is frozen and refuses unknown keys. The fields are
declared in the order the JSON has always listed them: a report's bytes do not depend on the model.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ReportRecord(BaseModel):
    """Base of the report models: frozen, unknown keys refused."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class SettingRecord(ReportRecord):
    """One (setting, method) cell of Table 1 (a record of the scan evaluation's ``settings.json``): the
    means over the scored frames of one forecast artifact up to a horizon."""

    setting: str
    """``<dataset>-<h>s`` (every frame forecast at most h seconds ahead) or ``<dataset>-avg`` (every step)."""
    horizon: float
    """h in seconds; for ``<dataset>-avg`` the forecast time of the forecast's last step (s)."""
    method: str
    """Report name of the forecasting method, e.g. ``Identity`` or ``SPFNet-RM``."""
    forecast: str
    """Version of the forecast artifact scored (the shortest-horizon one that reaches h)."""
    cd: float | None
    """Mean Chamfer distance, mean form (m^2); None when no frame was scored (every cloud empty)."""
    cd_sum: float | None
    """Mean Chamfer distance, the paper's sum form (m^2); None as ``cd``."""
    emd: float | None
    """Mean EMD of the subsampled clouds (m); None as ``cd``."""
    frames: int = Field(ge=0)
    """Frames scored (the means are over these)."""
    empty: int = Field(ge=0)
    """Frames not scored because the predicted or the true cloud is empty."""


class MethodTrajectoryScores(ReportRecord):
    """The end-to-end trajectory scores of one method (ADE-matched against the ground truth)."""

    aade: float | None
    """AADE (m): ADE averaged over the recall levels up to the common recall; None below 1 / L."""
    afde: float | None
    """AFDE (m), as ``aade`` for FDE."""
    max_recall: float = Field(ge=0.0, le=1.0)
    """True positives / ground-truth trajectories."""
    num_gt: int = Field(ge=0)
    """G, ground-truth trajectories."""
    num_true_positives: int = Field(ge=0)
    """Matched feasible (prediction, ground truth) pairs."""
    curve: list[tuple[float, float, float]]
    """ADE and FDE over recall: per reached level l / L, (recall, ADE m, FDE m)."""
    matched_share: list[float] | None = None
    """Per future step k = 1..N, the share (0..1) of the method's trajectories whose position at step k
    comes from a detection on the forecast scan of step k; None for a method not read off tracked forecast
    frames, and for reports of files outside the store (never attributed)."""


class TrajectoryReport(ReportRecord):
    """The trajectory evaluation of several methods on one ground truth (``trajectory_metrics.json``)."""

    common_recall: float = Field(ge=0.0, le=1.0)
    """The smallest max recall of the methods: AADE / AFDE integrate up to it."""
    methods: dict[str, MethodTrajectoryScores]
    """{method name: its scores}, in the order the methods were given (sorted by name once published)."""
