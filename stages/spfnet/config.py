"""Typed configuration of SPFNet and its training: model sizes, windows, optimisation.

Every size of the network comes from here, so the paper preset and the CPU-sized ``tiny`` preset are
the same code with different numbers. All models are frozen and refuse unknown fields; the whole
`TrainParams` is hashed into the version of the trained-model artifact.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from stages.core.config import StageParams
from stages.geometry.ground import GroundConfig
from stages.geometry.registration import RegistrationConfig


class ModelConfig(StageParams):
    """Sizes of SPFNet (paper supplement, "Detailed Network Architecture of the Encoder")."""

    kind: Literal["range", "point"] = "range"
    """`range`: range-map encoder/decoder (Ours+RM); `point`: PointNet-style encoder, MLP decoder."""
    channels: tuple[int, ...] = (4, 8, 16, 32, 64, 128, 256, 512)
    """Output channels of the encoder's conv + BN + ReLU layers (the decoder mirrors them)."""
    strides: tuple[tuple[int, int], ...] = ((2, 2), (1, 2), (1, 2), (2, 2), (2, 2), (2, 2), (2, 2), (2, 2))
    """(row, column) stride of each encoder layer; with 3x3 kernels, padding 1, 120x1024 -> 2x4.
    The range-map size H x W itself is the dataset's (its RangeMapSpec), not part of the config."""
    kernel_size: int = Field(3, ge=1)
    """Square kernel of the encoder convolutions and decoder deconvolutions (odd)."""
    feature_dim: int = Field(1024, ge=1)
    """Frame feature size: encoder output, LSTM input and hidden size, decoder input."""
    lstm_layers: int = Field(2, ge=1)
    """Stacked LSTM layers of the temporal model."""
    range_scale_m: float = Field(80.0, gt=0)
    """Range maps are divided by this before the encoder and the decoder output is multiplied by it."""
    output: Literal["absolute", "residual", "ego-residual"] = "absolute"
    """Range model: `absolute` decodes each future range map and mask outright (the paper);
    `residual` decodes a correction to the last observed range map and mask, with the output layers
    initialised to zero so that training starts from the Identity forecast (our addition);
    `ego-residual` decodes, for each future step k, a correction to the last past scan warped by the
    constant-velocity ICP ego motion of the past scans (the Align-ICP forecast, `stages.spfnet.ego`),
    with that base range map and validity also fed to a full-resolution refining head; it starts from
    the Align-ICP forecast (our addition)."""
    ego_base: Literal["warp", "warp-fill", "warp-fill-ground"] = "warp"
    """ego-residual: the base maps. `warp`: the last past scan warped by the past ICP ego motion (the
    Align-ICP forecast); `warp-fill`: the same with every pixel the warp leaves empty taken from the last
    scan's own range map where it has one (the Align-ICP+fill forecast, `stages.geometry.ego_warp`);
    `warp-fill-ground`: only the last scan's ground pixels fill (`ego_ground`), so no car is copied where it was."""
    ego_ground: GroundConfig = GroundConfig()
    """ego-residual with `warp-fill-ground`: the ground plane fit that says which of the last scan's pixels fill."""
    refine_channels: int = Field(8, ge=1)
    """ego-residual: channels of the decoders' last deconv and of the refining head that sees the base maps."""
    ego_icp: RegistrationConfig = RegistrationConfig()
    """ego-residual: ICP between adjacent past scans. The default is Align-ICP's (point-to-point, the paper's
    ICP); `objective="point-to-plane"` removes the pull of the ground rings toward zero translation."""
    point_local: tuple[int, ...] = (8, 16, 32, 64, 128)
    """Point encoder: shared per-point MLP widths after the 3-d input (3-8-16-32-64-128)."""
    point_global: tuple[int, ...] = (256, 512, 1024)
    """Point encoder: MLP widths on [local, global] (2 x 128 = 256 in); the last must be feature_dim."""
    max_input_points: int = Field(16384, ge=1)
    """Point model: each past scan is subsampled (evenly, deterministically) to at most this many points."""
    num_output_points: int = Field(4096, ge=1)
    """Point model: K, the decoder predicts K x 3 points per future frame."""
    point_decoder_hidden: tuple[int, ...] = (1024,)
    """Point model: hidden widths of the decoder MLP from feature_dim to K x 3."""

    @model_validator(mode="after")
    def _check(self) -> ModelConfig:
        if len(self.channels) != len(self.strides) or not self.channels:
            raise ValueError(f"channels ({len(self.channels)}) and strides ({len(self.strides)}) must pair up")
        if self.kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {self.kernel_size}")
        if self.kind == "point" and self.point_global[-1] != self.feature_dim:
            raise ValueError(f"point_global must end at feature_dim={self.feature_dim}, got {self.point_global}")
        return self


class WindowConfig(StageParams):
    """How training samples are cut from sequences (stages.core.windows)."""

    past: int = Field(10, ge=1)
    """M, past frames observed."""
    future: int = Field(10, ge=1)
    """N, future frames predicted."""
    stride: int = Field(1, ge=1)
    """Frames between the starts of consecutive training windows."""
    val_stride: int = Field(1, ge=1)
    """Frames between the starts of consecutive validation windows."""
    max_gap_factor: float = Field(1.5, gt=1.0)
    """A time step longer than this times the median frame interval breaks a sequence."""
    val_fraction: float = Field(0.2, gt=0.0, lt=1.0)
    """Share of sequences (at least one) held out for validation, chosen by a seeded hash of the name."""


class OptimConfig(StageParams):
    """Optimisation and loss weights (paper supplement, "Other Implementation Details")."""

    epochs: int = Field(30, ge=1)
    batch_size: int = Field(16, ge=1)
    """Global batch size (windows per optimiser step, summed over all processes)."""
    lr: float = Field(1e-4, gt=0)
    betas: tuple[float, float] = (0.9, 0.999)
    lr_schedule: Literal["constant", "cosine"] = "constant"
    """`constant` (the paper) or cosine decay to 0 over all steps."""
    lambda1: float = Field(0.1, ge=0)
    """Weight of the L1 range-map loss (0.1 for the range model, 0 for the point model)."""
    lambda2: float = Field(0.1, ge=0)
    """Weight of the BCE range-mask loss (0.1 for the range model, 0 for the point model)."""
    chamfer_reduction: Literal["mean", "sum"] = "mean"
    """Chamfer form of the loss: `mean` (per-point averages, m^2) or the paper's `sum` form."""
    mask_threshold: float = Field(0.5, gt=0, lt=1)
    """A pixel is a predicted point when sigmoid(mask logit) exceeds this."""
    grad_clip: float | None = Field(None, gt=0)
    """Clip the global gradient norm to this, or no clipping."""
    amp: bool = True
    """Mixed precision on GPU (bfloat16 autocast where supported, else float16 with a grad scaler)."""
    seed: int = 0
    """Seeds weight initialisation, the validation split and the per-epoch shuffling."""
    checkpoint_every_steps: int = Field(50, ge=1)
    """Also checkpoint inside an epoch every this many steps (resume mid-epoch); always at epoch end."""


class TrainParams(StageParams):
    """Everything the `train` stage needs; `preset` names where the numbers came from."""

    preset: str
    model: ModelConfig
    window: WindowConfig
    optim: OptimConfig

    @model_validator(mode="after")
    def _check(self) -> TrainParams:
        if self.model.kind == "range" and self.optim.lambda2 == 0:
            raise ValueError("the range model needs lambda2 > 0: its mask head is trained only by the BCE loss")
        return self
