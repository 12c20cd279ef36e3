"""Typed metadata of every artifact kind: what an artifact says about itself in its manifest.

A stage writes its artifact's metadata as one of these models (``ArtifactWriter.write_meta``) and a
reader gets it back typed and validated (``Artifact.read_meta(DatasetMeta)``, or
``ArtifactStore.read_meta(ref, DatasetMeta)``); no stage parses another stage's manifest JSON by
hand. The manifest stores the model's JSON form under ``meta``. Every model is frozen and refuses
unknown keys, so a misspelt or stale field fails where it is read, naming the artifact and field.

``STAGES`` lists the stage names whose artifacts carry a kind; reading a kind from an artifact of
another stage is refused (e.g. asking a model artifact for its ``DatasetMeta``).
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.rangemap_spec import RangeMapSpec


class ArtifactMeta(BaseModel):
    """Base of the typed metadata models: frozen, unknown keys refused."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    STAGES: ClassVar[tuple[str, ...]] = ()
    """Stages whose artifacts carry this kind; empty = not checked."""


class SequenceMeta(ArtifactMeta):
    """One ingested sequence (stage ``ingest``): its ``frames``, ``points`` and ``boxes`` tables."""

    STAGES: ClassVar[tuple[str, ...]] = ("ingest",)

    sequence: str
    """Sequence name (unique within its source, e.g. ``2011_09_26_drive_0001_sync``)."""
    num_frames: int = Field(ge=0)
    """Rows of ``frames.parquet``."""
    num_points: int = Field(ge=0)
    """Rows of ``points.parquet`` (points over all scans)."""
    num_boxes: int = Field(ge=0)
    """Rows of ``boxes.parquet`` (ground-truth boxes over all frames)."""


class QuarantineRecord(BaseModel):
    """A sequence left out of a dataset because its input is bad, and why."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sequence: str
    reason: str


class DatasetMeta(ArtifactMeta):
    """A dataset (stage ``dataset``): an ordered list of sequence artifacts sharing one range-map spec."""

    STAGES: ClassVar[tuple[str, ...]] = ("dataset",)

    sequences: list[str] = Field(min_length=1)
    """Versions of the sequence (``ingest``) artifacts, in dataset order."""
    sequence_names: list[str]
    """Name of each sequence, parallel to ``sequences``."""
    range_spec: RangeMapSpec
    """Geometry of every range map in the dataset (also in each frames table's schema metadata)."""
    quarantined: list[QuarantineRecord] = []
    """Sequences of the source left out because their input is bad (empty for a subset)."""

    @model_validator(mode="after")
    def _check(self) -> DatasetMeta:
        if len(self.sequence_names) != len(self.sequences):
            raise ValueError(
                f"sequence_names has {len(self.sequence_names)} entries, sequences {len(self.sequences)}"
            )
        if len(set(self.sequence_names)) != len(self.sequence_names):
            raise ValueError(f"sequence_names repeat a name: {self.sequence_names}")
        return self

    def by_name(self) -> dict[str, str]:
        """{sequence name: sequence artifact version}."""
        return dict(zip(self.sequence_names, self.sequences, strict=True))


class ForecastsMeta(ArtifactMeta):
    """Forecast range maps of one method over every window of a dataset (stage ``forecast``).

    Written by SPFNet's forecast stage (``model`` and ``preset`` set) and by the baselines (both None).
    """

    STAGES: ClassVar[tuple[str, ...]] = ("forecast",)

    method: str
    """Report name of the method, e.g. ``SPFNet-RM`` or ``Align-ICP``."""
    dataset: str
    """Version of the dataset artifact forecast."""
    range_spec: RangeMapSpec
    """Geometry of the forecast range maps (the dataset's)."""
    past: int = Field(ge=1)
    """M, past frames observed per window."""
    future: int = Field(ge=1)
    """N, future frames forecast per window."""
    windows: int = Field(ge=0)
    """Windows forecast."""
    rows: int = Field(ge=0)
    """Rows of the forecasts tables (windows x N)."""
    model: str | None = None
    """Version of the trained-model artifact (SPFNet); None for a baseline."""
    preset: str | None = None
    """Training preset of that model; None for a baseline."""


class ModelMeta(ArtifactMeta):
    """A trained SPFNet (stage ``train``): what it was trained on and how well it forecasts.

    CD figures are the Chamfer distance (mean form, m^2) on the validation windows, overall and per
    future step, of SPFNet and of the Identity forecast (the last past scan repeated).
    """

    STAGES: ClassVar[tuple[str, ...]] = ("train",)

    preset: str
    """Training preset name (stages.spfnet.presets)."""
    kind: Literal["range", "point"]
    """Model kind: range-map or point-cloud decoder."""
    past: int = Field(ge=1)
    """M, past frames the model observes."""
    future: int = Field(ge=1)
    """N, future frames it predicts."""
    range_spec: RangeMapSpec
    """Range-map geometry of the training dataset (the model's H x W)."""
    val_cd: float
    identity_val_cd: float
    val_cd_per_step: list[float]
    identity_val_cd_per_step: list[float]


class DetectionsMeta(ArtifactMeta):
    """3D detections of one detector on the scans of a dataset, real or forecast (``detections`` table).

    Minimal contract for the detect stage: which scans the boxes were found in and by what.
    """

    STAGES: ClassVar[tuple[str, ...]] = ("detections",)

    detector: str
    """Report name of the detector, e.g. ``PointPillars`` or ``clustering``."""
    dataset: str
    """Version of the dataset artifact whose sequences and frames the detections refer to."""
    scans: Literal["real", "forecast"]
    """Detected on the dataset's real scans, or on forecast scans (then ``forecasts`` is set)."""
    forecasts: str | None = None
    """Version of the forecast artifact detected on (``scans == "forecast"`` only)."""
    model: str | None = None
    """Version of the detector-model artifact; None for a detector without trained weights."""
    rows: int = Field(ge=0)
    """Boxes in the detections table."""

    @model_validator(mode="after")
    def _check(self) -> DetectionsMeta:
        if (self.scans == "forecast") != (self.forecasts is not None):
            raise ValueError("forecasts must be given exactly when scans == 'forecast'")
        return self


class DetectorModelMeta(ArtifactMeta):
    """A trained 3D detector: pretrained on real scans, or fine-tuned on forecast scans.

    Minimal contract for the detect stage's training artifacts.
    """

    STAGES: ClassVar[tuple[str, ...]] = ("train-detector", "finetune-detector")

    detector: str
    """Report name of the detector architecture."""
    dataset: str
    """Version of the dataset artifact trained on (its boxes are the labels)."""
    scans: Literal["real", "forecast"]
    """Trained on real scans, or fine-tuned on forecast scans (then ``forecasts`` is set)."""
    forecasts: str | None = None
    """Version of the forecast artifact fine-tuned on (``scans == "forecast"`` only)."""
    parent: str | None = None
    """Version of the detector model this one was fine-tuned from; None when trained from scratch."""
    categories: list[str] = Field(min_length=1)
    """Object classes it detects, e.g. ``["Car"]``."""
    metrics: dict[str, float] = {}
    """Validation figures by name (e.g. ``car_ap_bev_0.7``), as the stage documents them."""

    @model_validator(mode="after")
    def _check(self) -> DetectorModelMeta:
        if (self.scans == "forecast") != (self.forecasts is not None):
            raise ValueError("forecasts must be given exactly when scans == 'forecast'")
        return self


class TracksMeta(ArtifactMeta):
    """Past tracks and ground-truth futures of every sample of a dataset (stage ``track``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("track",)

    dataset: str
    """Version of the dataset artifact tracked."""
    detections: str
    """Where the detections came from, in words (an artifact, KITTI files, or the oracle label)."""
    future_detections: str | None = None
    """Where the detections of the forecast (future) frames came from, in words (forecast-then-detect);
    None when only the past frames were tracked."""
    oracle: bool
    """True when ground-truth boxes were used as detections (an upper bound, not a pipeline)."""
    num_samples: int = Field(ge=0)
    """Samples (windows of M past + N future frames) tracked."""


class EgoMeta(ArtifactMeta):
    """Ego motions of the forecast frames of every window of a dataset (stage ``ego``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("ego",)

    source: str
    """Scans registered: the forecast method's name, or ``observed`` (the true future scans)."""
    dataset: str
    """Version of the dataset artifact whose windows were estimated."""
    forecasts: str | None
    """Version of the forecast artifact registered; None for the true future scans."""
    rows: int = Field(ge=0)
    """Rows of the ego-motions table (windows x N)."""


class TrajectoryModelMeta(ArtifactMeta):
    """A trained trajectory forecaster (stage ``trajectory-forecaster``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("trajectory-forecaster",)

    num_examples: int = Field(ge=0)
    """Ground-truth track examples trained on."""
    stochastic: bool
    """True when the model draws K samples from a noise input."""
    final_val_ade: float | None
    """Validation ADE (m) after the last epoch; None without validation examples."""


class TrajectoriesMeta(ArtifactMeta):
    """Forecast future trajectories of the tracks of a track artifact (stage ``trajectories``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("trajectories",)

    method: str
    """Report name, e.g. ``lstm K=20``."""
    detections: str
    """The detection source of the tracks forecast (the track artifact's ``detections``)."""
    future_detections: str | None = None
    """The track artifact's ``future_detections``: the source of its forecast-frame detections, if any."""
    oracle: bool
    """True when those tracks come from ground-truth boxes."""
    num_tracks: int = Field(ge=0)
    """Tracks forecast."""


class ScanEvaluationMeta(ArtifactMeta):
    """A scan-forecasting report (CD, EMD; stage ``evaluate-scans``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("evaluate-scans",)

    truth: Literal["points", "rangemap"]
    """What forecasts were compared with: raw scans or range-map reconstructions."""
    methods: list[str]
    """Methods scored."""
    frames: int = Field(ge=0)
    """Forecast frames scored."""


class TrajectoryEvaluationMeta(ArtifactMeta):
    """A trajectory-forecasting report (ADE/FDE over recall, AADE/AFDE; stage ``evaluate-trajectories``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("evaluate-trajectories",)

    methods: dict[str, str]
    """{method name: trajectories artifact version}."""
    gt: str
    """Version of the artifact whose ground-truth trajectories every method was scored on."""
    common_recall: float
    """Recall that every method reaches (the lowest of their highest recalls)."""


class TrackingEvaluationMeta(ArtifactMeta):
    """A tracking report (CLEAR-MOT, sAMOTA / AMOTA / AMOTP; stage ``evaluate-tracking``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("evaluate-tracking",)

    methods: dict[str, str]
    """{method name: track artifact version}."""


class ScalingMeta(ArtifactMeta):
    """A data-scaling report (stage ``evaluate-scaling``)."""

    STAGES: ClassVar[tuple[str, ...]] = ("evaluate-scaling",)

    scans: dict[str, dict[str, str]]
    """{seed (as text): {training drives (as text): scan-evaluation artifact version of that model}}."""
    trajectories: dict[str, str]
    """{seed (as text): trajectory-evaluation artifact version (every size's SPF2 and the references)}."""
    identity: str
    """Scan-evaluation artifact version of the Identity baseline on the same test drives."""


class PipelineMeta(ArtifactMeta):
    """An SPF2 pipeline (stage ``pipeline``): the SPFNet model and the detectors built on it."""

    STAGES: ClassVar[tuple[str, ...]] = ("pipeline",)

    spfnet: str
    """Version of the SPFNet model (``train``) artifact."""
    real_detector: str
    """Detector of the real past scans: a ``train-detector`` artifact version or ``clustering``."""
    forecast_detector: str
    """Detector of the forecast scans: a ``finetune-detector`` artifact version (fine-tuned on this model's
    forecasts of the labelled drives) or ``clustering``."""
