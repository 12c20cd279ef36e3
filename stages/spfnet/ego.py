"""Ego-compensated bases of the `ego-residual` SPFNet: Align-ICP's forecast of each window, as range maps.

For a window with past rows p_0..p_{M-1} (origin p_{M-1}) the base of future step k is the origin's
raw scan warped by the k-th power of the mean ICP motion between its adjacent past scans, projected
with the dataset's spec (`stages.geometry.ego_warp.warped_range_maps`): a range map and its validity
in the predicted sensor frame of frame t0 + k, built from past scans only. The ICP motions of every
adjacent pair are estimated once per sequence (`estimate_motions`) and cached in `EgoBases`, so a
training or forecast batch only warps and projects (B x N projections of one scan, no ICP).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from schemas.rangemap_spec import RangeMapSpec
from stages.core.windows import Window, contiguous_steps
from stages.geometry.ego_warp import Fill, adjacent_motions, warped_range_maps
from stages.geometry.ground import GroundConfig
from stages.geometry.registration import RegistrationConfig
from stages.spfnet.config import ModelConfig, WindowConfig
from stages.spfnet.data import FrameSource

BASE_FILL: dict[str, Fill] = {"warp": "none", "warp-fill": "all", "warp-fill-ground": "ground"}
"""Which pixels of the last scan fill the warp's empty ones, per `ModelConfig.ego_base`."""


def estimate_motions(source: FrameSource, config: RegistrationConfig, max_gap_factor: float) -> np.ndarray:
    """ICP motions (F-1, 4, 4) between the adjacent rows of one sequence (NaN across a gap).

    Motion i maps row i's scan into row i + 1's sensor frame and depends on rows 0..i+1 only.
    """
    regular = contiguous_steps(source.frames, source.timestamps, max_gap_factor)
    return adjacent_motions(source.points, regular, config)


@dataclass(frozen=True)
class EgoBases:
    """Cached per-sequence ICP motions and the range-map spec: builds each window's base maps.

    motions[name]: (F-1, 4, 4) of that sequence's sorted rows (`estimate_motions`); future: N.
    """

    spec: RangeMapSpec
    future: int
    motions: dict[str, np.ndarray]
    base: str = "warp"
    """ModelConfig.ego_base: `warp`, `warp-fill` (the warp's empty pixels from the last scan's range map) or
    `warp-fill-ground` (from its ground pixels only)."""
    ground: GroundConfig = field(default_factory=GroundConfig)
    """ModelConfig.ego_ground: which of the last scan's pixels are ground (`warp-fill-ground`)."""

    @classmethod
    def estimate(
        cls, sequences: Iterable[FrameSource], spec: RangeMapSpec, window: WindowConfig, model: ModelConfig
    ) -> EgoBases:
        """Register every adjacent pair of every sequence once (the only ICP the model ever runs)."""
        motions = {s.name: estimate_motions(s, model.ego_icp, window.max_gap_factor) for s in sequences}
        return cls(spec, window.future, motions, model.ego_base, model.ego_ground)

    def window_base(self, source: FrameSource, window: Window) -> tuple[np.ndarray, np.ndarray]:
        """Base range (N, H, W) float32 metres and validity (N, H, W) bool of one window.

        Reads only the origin's scan and the cached motions between the window's past rows.
        """
        past = window.past_rows
        motions = self.motions[source.name][past[0] : past[-1]]
        return warped_range_maps(source.points(window.origin_row), motions, self.future, self.spec,
                                 fill=BASE_FILL[self.base], ground=self.ground)
