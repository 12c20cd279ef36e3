"""SPFNet (paper Sec. 3.2 and supplement): shared encoder, LSTM over time, shared decoder.

Two variants, both sized by `ModelConfig`:

- range model (Ours+RM): range map 1 x H x W -> 8 x (conv + BN + ReLU) -> final conv -> feature F;
  a 2-layer LSTM (hidden F) reads the M past features and produces N future features
  autoregressively; two decoders mirror the encoder (deconv + BN + ReLU) and produce the future range
  map (metres) and the range-mask logits, each H x W (`absolute`), corrections to the last past map
  (`residual`) or corrections to the ego-warped last scan, refined at full resolution with those
  base maps as extra inputs (`ego-residual`).
- point model (Ours+Point): PointNet-style encoder (shared MLP 3-8-16-32-64-128, max-pool, concat to
  256, MLP 256-256-512-1024, max-pool) over a variable number of points (padding + mask), the same
  LSTM, and an MLP decoder to K x 3 points.

Ranges are divided by `range_scale_m` on the way in and multiplied back on the way out, so the
networks see values of order one; inputs and outputs are metres.
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

from stages.spfnet.config import ModelConfig


def encoder_shapes(cfg: ModelConfig, grid: tuple[int, int]) -> list[tuple[int, int, int]]:
    """(C, H, W) of the input (1, *grid) and of each encoder layer's output, before the final conv.

    At the paper preset: (1,120,1024), (4,60,512), (8,60,256), (16,60,128), (32,30,64), (64,15,32),
    (128,8,16), (256,4,8), (512,2,4).
    """
    pad = cfg.kernel_size // 2
    shapes = [(1, *grid)]
    for channels, (stride_h, stride_w) in zip(cfg.channels, cfg.strides, strict=True):
        _, height, width = shapes[-1]
        height = (height + 2 * pad - cfg.kernel_size) // stride_h + 1
        width = (width + 2 * pad - cfg.kernel_size) // stride_w + 1
        shapes.append((channels, height, width))
    return shapes


def _conv_block(c_in: int, c_out: int, kernel: int, stride: tuple[int, int]) -> nn.Sequential:
    """conv + batch norm + ReLU, 'same'-style padding."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class RangeEncoder(nn.Module):
    """Range map (B, 1, H, W), normalised -> feature (B, F); ``grid`` = (H, W)."""

    def __init__(self, cfg: ModelConfig, grid: tuple[int, int]) -> None:
        super().__init__()
        shapes = encoder_shapes(cfg, grid)
        self.layers = nn.Sequential(
            *[
                _conv_block(shapes[i][0], shapes[i + 1][0], cfg.kernel_size, cfg.strides[i])
                for i in range(len(cfg.channels))
            ]
        )
        c_last, h_last, w_last = shapes[-1]
        self.head = nn.Conv2d(c_last, cfg.feature_dim, kernel_size=(h_last, w_last))

    def forward(self, range_map: torch.Tensor) -> torch.Tensor:
        return self.head(self.layers(range_map)).flatten(1)


def full_precision(layer: nn.Module, inputs: torch.Tensor) -> torch.Tensor:
    """`layer(inputs)` in float32 (or the inputs' own float64) even under autocast.

    Output layers run here: a bf16 range output would round ranges to 2^-8 of their size (about
    0.3 m at 80 m), and the loss needs the predictions as they are. The hidden layers stay in AMP.
    """
    with torch.autocast(inputs.device.type, enabled=False):
        return layer(inputs.float() if inputs.dtype in (torch.float16, torch.bfloat16) else inputs)


def _deconv(
    c_in: int, c_out: int, kernel: int, stride: tuple[int, int], size_in: tuple[int, int], size_out: tuple[int, int]
) -> nn.ConvTranspose2d:
    """Transposed conv that maps spatial size `size_in` exactly to `size_out` (inverse of the encoder layer)."""
    pad = kernel // 2
    output_padding = tuple(
        out - ((inp - 1) * s - 2 * pad + kernel) for inp, out, s in zip(size_in, size_out, stride, strict=True)
    )
    if any(p < 0 or p >= s for p, s in zip(output_padding, stride, strict=True)):
        raise ValueError(f"cannot invert a layer {size_out} -> {size_in} with stride {stride}")
    return nn.ConvTranspose2d(
        c_in, c_out, kernel, stride=stride, padding=pad, output_padding=output_padding, bias=False
    )


class RangeDecoder(nn.Module):
    """Feature (B, F) -> one map (B, H, W), or full-resolution features (B, C, H, W): the encoder mirrored.

    deconv + BN + ReLU from F x 1 x 1 to the last encoder shape, then one deconv + BN + ReLU per
    encoder layer back up, except the last, which is a plain deconv to 1 channel (the output) or,
    with ``hidden_output = C``, a deconv + BN + ReLU to C channels for a refining head (`BaseRefiner`).
    """

    def __init__(self, cfg: ModelConfig, grid: tuple[int, int], hidden_output: int | None = None) -> None:
        super().__init__()
        shapes = encoder_shapes(cfg, grid)
        c_last, h_last, w_last = shapes[-1]
        self.head = nn.Sequential(
            nn.ConvTranspose2d(cfg.feature_dim, c_last, kernel_size=(h_last, w_last), bias=False),
            nn.BatchNorm2d(c_last),
            nn.ReLU(inplace=True),
        )
        self.hidden_output = hidden_output
        blocks: list[nn.Module] = []
        for i in range(len(cfg.channels), 0, -1):
            (c_out, h_out, w_out), (c_in, h_in, w_in) = shapes[i - 1], shapes[i]
            c_out = hidden_output if i == 1 and hidden_output is not None else c_out
            deconv = _deconv(c_in, c_out, cfg.kernel_size, cfg.strides[i - 1], (h_in, w_in), (h_out, w_out))
            if i > 1 or hidden_output is not None:
                blocks.append(nn.Sequential(deconv, nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)))
            else:
                deconv.bias = nn.Parameter(torch.zeros(c_out))
                blocks.append(deconv)
        self.layers = nn.Sequential(*blocks)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        hidden = self.layers[:-1](self.head(feature[:, :, None, None]))
        if self.hidden_output is not None:
            return self.layers[-1](hidden)
        return full_precision(self.layers[-1], hidden).squeeze(1)


class BaseRefiner(nn.Module):
    """Full-resolution head of the ego-residual model: a correction (B, H, W) from the decoder's
    features (B, C, H, W) and the base maps (B, 2, H, W) (base range / range_scale_m, base validity).

    3x3 conv + BN + ReLU on the concatenation, then a 3x3 conv to one channel whose weights and bias
    start at zero (so an untrained model predicts no correction). Each output pixel sees the base
    maps in a 5 x 5 neighbourhood, so corrections can be local (fill a pixel that the warp left empty
    from its neighbours, drop an occluded one).
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.hidden = _conv_block(channels + 2, channels, 3, (1, 1))
        self.out = nn.Conv2d(channels, 1, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, features: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        hidden = self.hidden(torch.cat([features, base.to(features.dtype)], dim=1))
        return full_precision(self.out, hidden).squeeze(1)


class Temporal(nn.Module):
    """LSTM over M past features, then N future features autoregressively, (B, M, F) -> (B, N, F).

    The first future feature is the LSTM output at the last past frame; each next one is the LSTM
    output when the previous future feature is fed back in.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.lstm = nn.LSTM(cfg.feature_dim, cfg.feature_dim, num_layers=cfg.lstm_layers, batch_first=True)

    def forward(self, past: torch.Tensor, future: int) -> torch.Tensor:
        out, state = self.lstm(past)
        step = out[:, -1:]
        steps = [step]
        for _ in range(future - 1):
            step, state = self.lstm(step, state)
            steps.append(step)
        return torch.cat(steps, dim=1)


RESIDUAL_MASK_LOGIT = 3.0
"""Residual outputs: mask logit of the base's valid (+) and empty (-) pixels (p = 0.95 / 0.05)."""


def base_mask_logits(valid: torch.Tensor) -> torch.Tensor:
    """Mask logits of a base map: +RESIDUAL_MASK_LOGIT where valid (bool tensor), -RESIDUAL_MASK_LOGIT elsewhere."""
    return torch.where(valid, RESIDUAL_MASK_LOGIT, -RESIDUAL_MASK_LOGIT)


class RangeSPFNet(nn.Module):
    """Range-map SPFNet: past range maps (B, M, H, W) m -> future range (B, N, H, W) m and mask logits.

    ``cfg.output``: `absolute` decodes the maps (the paper). `residual`: the decoders predict
    corrections to the last past range map and its mask; their output layers start at zero, so an
    untrained model is the Identity forecast. `ego-residual`: the corrections are to the base maps
    (the last past scan warped to each future frame by the past ICP ego motion, `stages.spfnet.ego`),
    made by a `BaseRefiner` per decoder that also sees the base maps; an untrained model is the
    Align-ICP forecast. ``grid`` = (H, W) comes from the range-map spec of the data.
    """

    def __init__(self, cfg: ModelConfig, grid: tuple[int, int]) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = RangeEncoder(cfg, grid)
        self.temporal = Temporal(cfg)
        hidden = cfg.refine_channels if cfg.output == "ego-residual" else None
        self.range_decoder = RangeDecoder(cfg, grid, hidden)
        self.mask_decoder = RangeDecoder(cfg, grid, hidden)
        if cfg.output == "residual":
            for decoder in (self.range_decoder, self.mask_decoder):
                nn.init.zeros_(decoder.layers[-1].weight)
        if cfg.output == "ego-residual":
            self.range_refiner = BaseRefiner(cfg.refine_channels)
            self.mask_refiner = BaseRefiner(cfg.refine_channels)

    def forward(
        self,
        past_range: torch.Tensor,
        future: int,
        base_range: torch.Tensor | None = None,
        base_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """past_range (B, M, H, W) metres -> (range (B, N, H, W) metres, mask logits (B, N, H, W)).

        base_range (B, N, H, W) metres and base_mask (B, N, H, W) bool: the ego-residual model's base
        maps (`stages.spfnet.data.Batch`), required by it and unused by the others.
        """
        batch, past, height, width = past_range.shape
        scale = self.cfg.range_scale_m
        features = self.encoder((past_range / scale).reshape(batch * past, 1, height, width))
        futures = self.temporal(features.reshape(batch, past, -1), future).reshape(batch * future, -1)
        shape = (batch, future, height, width)
        if self.cfg.output == "ego-residual":
            if base_range is None or base_mask is None:
                raise ValueError("the ego-residual SPFNet needs base_range and base_mask")
            base = torch.stack([base_range / scale, base_mask.to(base_range.dtype)], dim=2)
            base = base.reshape(batch * future, 2, height, width)
            correction = self.range_refiner(self.range_decoder(futures), base).reshape(shape)
            logits = self.mask_refiner(self.mask_decoder(futures), base).reshape(shape)
            return correction * scale + base_range, logits + base_mask_logits(base_mask)
        range_map = self.range_decoder(futures).reshape(shape) * scale
        mask_logits = self.mask_decoder(futures).reshape(shape)
        if self.cfg.output == "residual":
            last = past_range[:, -1:]
            range_map = range_map + last
            mask_logits = mask_logits + base_mask_logits(last > 0)
        return range_map, mask_logits


def _mlp(widths: tuple[int, ...] | list[int]) -> nn.Sequential:
    """Linear + ReLU for each consecutive pair of widths (applied per point on the last axis)."""
    layers: list[nn.Module] = []
    for w_in, w_out in itertools.pairwise(widths):
        layers += [nn.Linear(w_in, w_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _masked_max(features: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Max over points of (B, K, C) features where valid (B, K) -> (B, C)."""
    return features.masked_fill(~valid[..., None], float("-inf")).amax(dim=1)


class PointEncoder(nn.Module):
    """Padded points (B, K, 3), normalised, with valid (B, K) -> feature (B, F) (PointNet-style)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.local = _mlp((3, *cfg.point_local))
        self.fused = _mlp((2 * cfg.point_local[-1], *cfg.point_global))

    def forward(self, points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        local = self.local(points)  # (B, K, 128)
        global_feature = _masked_max(local, valid)  # (B, 128)
        fused = torch.cat([local, global_feature[:, None].expand_as(local)], dim=-1)  # (B, K, 256)
        return _masked_max(self.fused(fused), valid)  # (B, F)


class PointDecoder(nn.Module):
    """Feature (B, F) -> K x 3 points (B, K, 3), normalised: MLP to K * 3 then reshape."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.num_points = cfg.num_output_points
        widths = (cfg.feature_dim, *cfg.point_decoder_hidden)
        self.hidden = _mlp(widths)
        self.out = nn.Linear(widths[-1], 3 * cfg.num_output_points)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        return full_precision(self.out, self.hidden(feature)).reshape(-1, self.num_points, 3)


class PointSPFNet(nn.Module):
    """Point SPFNet: past points (B, M, K, 3) m with valid (B, M, K) -> future points (B, N, K_out, 3) m."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = PointEncoder(cfg)
        self.temporal = Temporal(cfg)
        self.decoder = PointDecoder(cfg)

    def forward(self, past_points: torch.Tensor, past_valid: torch.Tensor, future: int) -> torch.Tensor:
        batch, past, count, _ = past_points.shape
        scale = self.cfg.range_scale_m
        features = self.encoder(
            (past_points / scale).reshape(batch * past, count, 3), past_valid.reshape(batch * past, count)
        )
        futures = self.temporal(features.reshape(batch, past, -1), future).reshape(batch * future, -1)
        return self.decoder(futures).reshape(batch, future, -1, 3) * scale


def build_model(cfg: ModelConfig, grid: tuple[int, int]) -> RangeSPFNet | PointSPFNet:
    """The SPFNet variant `cfg.kind` with the sizes of `cfg`, for range maps of ``grid`` = (H, W).

    The grid is the dataset's (its RangeMapSpec's height and width), never a second copy in the config.
    """
    return RangeSPFNet(cfg, grid) if cfg.kind == "range" else PointSPFNet(cfg)
