"""Typed configuration of the pillar detector, its training and its fine-tuning on forecasts.

Every size of the network and every training number comes from here, so the KITTI preset (the
PointPillars grid) and the CPU-sized ``tiny`` preset run the same code. All models are frozen and
refuse unknown fields; the whole `TrainDetectorParams` is hashed into the model artifact's version.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from stages.core.config import StageParams

CATEGORIES = ("Car", "Pedestrian", "Cyclist")


class GridConfig(StageParams):
    """The bird's-eye-view pillar grid, in the sensor frame (metres)."""

    x_range: tuple[float, float] = (0.0, 69.12)
    """[min, max) of x (forward) covered by the grid."""
    y_range: tuple[float, float] = (-39.68, 39.68)
    """[min, max) of y (left) covered by the grid."""
    z_range: tuple[float, float] = (-3.0, 1.0)
    """[min, max) of z; points outside are dropped before pillarisation."""
    pillar_size: float = Field(0.16, gt=0)
    """Side of one square pillar (metres)."""

    @property
    def nx(self) -> int:
        """Pillars along x."""
        return round((self.x_range[1] - self.x_range[0]) / self.pillar_size)

    @property
    def ny(self) -> int:
        """Pillars along y."""
        return round((self.y_range[1] - self.y_range[0]) / self.pillar_size)

    @model_validator(mode="after")
    def _check(self) -> GridConfig:
        for name in ("x_range", "y_range", "z_range"):
            low, high = getattr(self, name)
            if not high > low:
                raise ValueError(f"{name} must be (min, max) with max > min, got {(low, high)}")
        for name, extent in (("x", self.x_range), ("y", self.y_range)):
            cells = (extent[1] - extent[0]) / self.pillar_size
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(f"{name} extent {extent} is not a whole number of {self.pillar_size} m pillars")
        return self


class NetworkConfig(StageParams):
    """Sizes of the pillar feature net, the 2D backbone + neck and the CenterPoint heads."""

    pillar_channels: int = Field(64, ge=1)
    """Output channels of the pillar feature net (the BEV pseudo-image depth)."""
    layer_strides: tuple[int, ...] = (2, 2, 2)
    """Stride of the first conv of each backbone block (relative to the block's input)."""
    layer_channels: tuple[int, ...] = (64, 128, 256)
    """Channels of each backbone block."""
    layer_convs: tuple[int, ...] = (3, 5, 5)
    """3x3 convs after the strided one in each block."""
    upsample_strides: tuple[int, ...] = (1, 2, 4)
    """Transposed-conv stride of the neck branch of each block (all branches meet at one resolution)."""
    upsample_channels: tuple[int, ...] = (128, 128, 128)
    """Channels of each neck branch; the heads see their concatenation."""
    head_channels: int = Field(64, ge=1)
    """Channels of the shared 3x3 conv and of each head's hidden conv."""
    bn_momentum: float = Field(0.01, gt=0, le=1)
    """Momentum of every batch norm's running statistics (PointPillars: 0.01; short runs need more)."""

    @property
    def output_stride(self) -> int:
        """Pillars per output cell: the first block's stride over its neck branch's upsampling."""
        return self.layer_strides[0] // self.upsample_strides[0]

    @model_validator(mode="after")
    def _check(self) -> NetworkConfig:
        sizes = {len(self.layer_strides), len(self.layer_channels), len(self.layer_convs),
                 len(self.upsample_strides), len(self.upsample_channels)}
        if len(sizes) != 1 or not self.layer_strides:
            raise ValueError("layer_strides, layer_channels, layer_convs, upsample_strides and "
                             "upsample_channels must have the same non-zero length")
        total = 1
        resolutions = set()
        for stride, up in zip(self.layer_strides, self.upsample_strides, strict=True):
            total *= stride
            if total % up:
                raise ValueError(f"upsample stride {up} does not divide the block's total stride {total}")
            resolutions.add(total // up)
        if len(resolutions) != 1:
            raise ValueError(f"the neck branches end at different strides {sorted(resolutions)}")
        return self


class TargetConfig(StageParams):
    """CenterPoint training targets and loss weights."""

    gaussian_overlap: float = Field(0.1, gt=0, lt=1)
    """IoU a box shifted by the heatmap radius keeps with the true box (CenterNet's radius rule)."""
    min_radius: int = Field(2, ge=0)
    """Smallest Gaussian radius drawn on the heatmap (output cells)."""
    max_objects: int = Field(128, ge=1)
    """Regression targets per scan (boxes beyond this are left out of the regression loss)."""
    regression_weight: float = Field(0.25, ge=0)
    """Weight of the L1 box-regression loss against the focal heatmap loss."""
    code_weights: tuple[float, ...] = (1.0,) * 8
    """Per-channel L1 weights of offset x y, z, log l w h, sin, cos."""


class DecodeConfig(StageParams):
    """Peak decoding of the heatmaps into boxes."""

    score_threshold: float = Field(0.1, ge=0, lt=1)
    """Peaks scoring below this are dropped."""
    max_detections: int = Field(100, ge=1)
    """Top-scoring peaks kept per scan (over all classes)."""
    pool_size: int = Field(3, ge=1)
    """Max-pool window that defines a peak (odd, output cells)."""
    nms_iou: float | None = Field(None, gt=0, lt=1)
    """Rotated BEV NMS per class at this IoU after peak decoding; None keeps every peak."""


class DetectorConfig(StageParams):
    """The whole detector: classes, grid, network, targets, decoding."""

    categories: tuple[str, ...] = CATEGORIES
    """Class names, one heatmap each (a subset of Car, Pedestrian, Cyclist)."""
    grid: GridConfig = GridConfig()
    network: NetworkConfig = NetworkConfig()
    target: TargetConfig = TargetConfig()
    decode: DecodeConfig = DecodeConfig()

    @model_validator(mode="after")
    def _check(self) -> DetectorConfig:
        unknown = set(self.categories) - set(CATEGORIES)
        if unknown or not self.categories or len(set(self.categories)) != len(self.categories):
            raise ValueError(f"categories must be distinct names out of {CATEGORIES}, got {self.categories}")
        total = math.prod(self.network.layer_strides)
        if self.grid.nx % total or self.grid.ny % total:
            raise ValueError(f"grid {self.grid.nx}x{self.grid.ny} pillars is not divisible by the backbone's "
                             f"total stride {total}")
        return self


class AugmentConfig(StageParams):
    """Global augmentations of a training scan and its boxes, drawn from a seeded per-sample RNG."""

    flip_y: bool = True
    """Mirror y -> -y (yaw -> -yaw) with probability 1/2."""
    rotation: float = Field(math.pi / 4, ge=0)
    """Rotate about z by an angle uniform in [-rotation, rotation] (radians)."""
    scale: tuple[float, float] = (0.95, 1.05)
    """Scale coordinates and sizes by a factor uniform in this range."""


class DetectorOptim(StageParams):
    """Optimisation of the detector (AdamW + cosine decay, as CenterPoint's one-cycle in spirit)."""

    epochs: int = Field(20, ge=1)
    batch_size: int = Field(4, ge=1)
    """Global batch size (scans per optimiser step, summed over all processes)."""
    lr: float = Field(1e-3, gt=0)
    weight_decay: float = Field(0.01, ge=0)
    lr_schedule: Literal["constant", "cosine"] = "cosine"
    grad_clip: float | None = Field(35.0, gt=0)
    """Clip the global gradient norm to this (CenterPoint's 35), or no clipping."""
    amp: bool = True
    """Mixed precision on GPU."""
    seed: int = 0
    """Seeds weight initialisation, the validation split, the shuffling and the augmentations."""
    checkpoint_every_steps: int = Field(50, ge=1)
    """Also checkpoint inside an epoch every this many steps; always at epoch end."""
    augment: AugmentConfig = AugmentConfig()


class DetectorData(StageParams):
    """Which labelled scans train and validate the detector."""

    frame_stride: int = Field(1, ge=1)
    """Use every this-many-th frame of each sequence."""
    val_fraction: float = Field(0.2, gt=0, lt=1)
    """Share of sequences (at least one) held out for validation, chosen by a seeded hash of the name."""
    val_every: int | None = Field(None, ge=2)
    """Instead of whole sequences, hold out every val_every-th scan of each sequence (learning one
    scene; its held-out frames are near its training frames, so this measures fit, not transfer)."""
    min_points: int = Field(5, ge=0)
    """Evaluation: a true box with fewer scan points inside is ignored (neither hit nor miss)."""


class TrainDetectorParams(StageParams):
    """Everything the `train-detector` stage needs; `preset` names where the numbers came from."""

    preset: str
    model: DetectorConfig
    optim: DetectorOptim
    data: DetectorData = DetectorData()


class FinetuneParams(StageParams):
    """Fine-tuning a trained detector on forecast scans paired with the true boxes of their frames
    (the paper's supplement, "Fine-tuning of the Object Detector")."""

    epochs: int = Field(4, ge=1)
    lr: float = Field(5e-4, gt=0)
    """Peak learning rate (cosine decay to 0 over the run)."""
    batch_size: int = Field(4, ge=1)
    steps: tuple[int, ...] | None = None
    """Forecast steps k trained on (None: every step of the forecasts)."""
    origin_stride: int = Field(1, ge=1)
    """Use every this-many-th forecast origin of each sequence."""
    seed: int = 0
    checkpoint_every_steps: int = Field(50, ge=1)


class TrainingJob(StageParams):
    """What one detector training run reads: the params, where its scans and boxes come from, and
    the weights it starts from. Written to a JSON file for the torchrun processes."""

    params: TrainDetectorParams
    dataset: str
    """Dataset artifact: its true boxes label the scans and its sequence names define the
    train/validation split (data.val_fraction, optim.seed)."""
    forecasts: str | None = None
    """Forecasts artifact whose scans are trained on instead of the dataset's real scans."""
    steps: tuple[int, ...] | None = None
    """Forecast steps k used (None: all)."""
    origin_stride: int = Field(1, ge=1)
    """Every this-many-th forecast origin of a sequence is used."""
    init_model: str | None = None
    """Detector artifact whose weights start the run (fine-tuning); None: random initialisation."""
