"""Typed records of the reports one stage writes and others read: the scan evaluation's settings, the
trajectory evaluation's report, the detection evaluation's AP rows and the tracking evaluation's report.

A writer builds these models and serialises them (``stages.core.reports``, which also owns the file names);
a reader gets them back validated (``stages.core.reports.scan_settings``, ``trajectory_report``,
``detection_ap``, ``tracking_report``), so no consumer indexes a report's JSON by hand. Every model is frozen and refuses unknown keys. The fields are
declared in the order the JSON has always listed them: a report's bytes do not depend on the model.
"""

from __future__ import annotations

from typing import Literal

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


class DetectionApRow(ReportRecord):
    """One row of the AP table (a record of the detection evaluation's ``detection_ap.json``): AP|R40 of one
    detections artifact on one class at one IoU threshold, over all its scans or those of one forecast step."""

    label: str
    """Label the detections artifact was given, e.g. ``clustering: real scans``."""
    detector: str
    """Detector that produced the detections, e.g. ``clustering``."""
    scans: str
    """What was scanned: ``real scans`` or the forecasting method of the forecast scans."""
    step: int | Literal["all"]
    """``all`` (every scan), or the forecast step k (1..N) whose scans alone are scored."""
    category: str
    """Class scored, e.g. ``Car``."""
    iou: float = Field(gt=0.0, le=1.0)
    """IoU threshold of a true positive (BEV and 3D)."""
    ap_bev: float
    """AP|R40 of the bird's-eye-view boxes (percent)."""
    ap_3d: float
    """AP|R40 of the 3D boxes (percent)."""
    num_gt: int = Field(ge=1)
    """True boxes scored (not ignored); a class without any has no row."""
    num_det: int = Field(ge=0)
    """Detections of the class scored (inside the area)."""


class ClearMot(ReportRecord):
    """CLEAR-MOT of one method and class at no score threshold, pooled over the sequences. The rates are NaN
    when their denominator is 0 (no true box, no match, no tracker box)."""

    mota: float
    """1 - (FN + FP + IDSW) / true boxes (at most 1, can be negative)."""
    motp: float
    """Mean 3D IoU of the matches (0..1, higher is better)."""
    recall: float
    """Matches / true boxes (0..1)."""
    precision: float
    """Matches / (matches + false positives) (0..1)."""
    idsw: int = Field(ge=0)
    """Identity switches."""
    fp: int = Field(ge=0)
    """False positives: tracker boxes matched to no true box."""
    fn: int = Field(ge=0)
    """Misses: true boxes matched to no tracker box."""
    num_gt: int = Field(ge=0)
    """True boxes scored."""
    num_matches: int = Field(ge=0)
    """Matched (true box, tracker box) pairs, identity switches included."""


class CategoryTracking(ReportRecord):
    """The tracking scores of one method on one class (``stages.evaluate.tracking_metrics.evaluate_tracking``)."""

    clear_mot: ClearMot
    """CLEAR-MOT at no score threshold."""
    samota: float
    """sAMOTA: mean over the recall levels of sMOTA_r (0..1); a level never reached adds 0."""
    amota: float
    """AMOTA: mean over the recall levels of MOTA_r, as ``samota``."""
    amotp: float
    """AMOTP: mean over the recall levels of MOTP_r (mean 3D IoU), as ``samota``."""
    curve: list[tuple[float, float, float, float, float]]
    """Per recall level reached: (recall level, score threshold, sMOTA, MOTA, MOTP)."""
    min_iou: float = Field(gt=0.0, le=1.0)
    """Smallest 3D IoU of a match."""
    num_recalls: int = Field(ge=1)
    """Recall levels L (r = 1/L .. 1)."""


class TrackingReport(ReportRecord):
    """The tracking evaluation of several methods on one dataset's true boxes (``tracking_metrics.json``)."""

    min_iou: float = Field(gt=0.0, le=1.0)
    """Smallest 3D IoU of a match."""
    num_recalls: int = Field(ge=1)
    """Recall levels of sAMOTA / AMOTA / AMOTP."""
    x_range: tuple[float, float]
    """Ground area scored along x (sensor frame, m)."""
    y_range: tuple[float, float]
    """Ground area scored along y (sensor frame, m)."""
    min_points: int = Field(ge=0)
    """True boxes with fewer points of the real scan of their frame inside were ignored."""
    methods: dict[str, dict[str, CategoryTracking]]
    """{method name: {class: its scores}}, in the order given (sorted by name once published)."""
