"""Labelled scans for the detector: real scans (points table) or forecast scans (forecasts table),
each paired with the true boxes of its frame.

Boxes are in the sensor frame of their own scan, and forecast scan k of origin t0 is in the (future)
sensor frame of frame t0 + k, so a forecast scan pairs directly with the true boxes of t0 + k. The
scans of the chosen sequences are held in memory (12 bytes per point).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pyarrow.compute as pc

from stages.core.datasets import DatasetView, load_dataset
from stages.core.errors import InputError
from stages.core.forecasts import ForecastsView, forecasts_view
from stages.core.sequences import (
    BoxSet,
    boxes_table,
    frame_numbers,
    read_points_by_frame,
    sequence_boxes,
    sequence_name,
)
from stages.core.store import Artifact, ArtifactStore
from stages.detect.augment import augment_scan, sample_rng
from stages.detect.config import AugmentConfig, DetectorConfig
from stages.detect.targets import scan_targets
from stages.geometry.rangemap import unproject

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class LabelledScan:
    """One scan with its true boxes: points (P, 3) float32 m; boxes (N, 7); categories (N,) str.

    frame is the scan's frame; for a forecast scan origin_frame is t0 and step k (frame = t0 + k),
    for a real scan origin_frame == frame and step 0.
    """

    sequence: str
    frame: int
    origin_frame: int
    step: int
    points: np.ndarray
    boxes: np.ndarray
    categories: np.ndarray


def boxes_of_frame(boxes: BoxSet, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 7) boxes and (N,) categories of `frame`."""
    sel = boxes.frames == frame
    return boxes.boxes[sel], boxes.categories[sel]


def dataset_sequences(store: ArtifactStore, dataset_version: str) -> dict[str, Artifact]:
    """{sequence name: sequence artifact} of a ``dataset`` artifact."""
    return load_dataset(store, dataset_version).by_name()


def box_counts(dataset: DatasetView) -> Counter[str]:
    """Number of true boxes per category over every sequence of a dataset (reads one column)."""
    counts: Counter[str] = Counter()
    for sequence in dataset.sequences:
        column = boxes_table(sequence, columns=["category"]).column("category")
        for entry in pc.value_counts(column).to_pylist():
            counts[entry["values"]] += entry["counts"]
    return counts


def require_boxes(dataset: DatasetView, categories: Sequence[str]) -> None:
    """InputError naming the dataset artifact when it holds no true box of `categories`: a detector
    trained on it would learn that nothing is ever an object."""
    counts = box_counts(dataset)
    if not any(counts[name] for name in categories):
        found = ", ".join(f"{n} {name}" for name, n in sorted(counts.items())) or "none at all"
        raise InputError(
            f"dataset {dataset.version}: no boxes of the detector's categories ({', '.join(categories)}) in its "
            f"{len(dataset.sequences)} sequences (boxes: {found}); a detector needs a labelled dataset"
        )


def real_scans(sequence: Artifact, frame_stride: int = 1) -> list[LabelledScan]:
    """Every frame_stride-th real scan of a sequence artifact with its true boxes, by frame."""
    name = sequence_name(sequence)
    frames = frame_numbers(sequence)
    by_frame = read_points_by_frame(sequence, frames[::frame_stride].tolist())
    boxes = sequence_boxes(sequence, name)
    out = []
    for frame in frames[::frame_stride]:
        frame_boxes, categories = boxes_of_frame(boxes, int(frame))
        points = by_frame.get(int(frame), np.zeros((0, 3), np.float32))
        out.append(LabelledScan(name, int(frame), int(frame), 0, points, frame_boxes, categories))
    return out


def kept_origins(forecasts: ForecastsView, names: Collection[str], origin_stride: int) -> set[tuple[str, int]]:
    """(sequence, origin frame) of every origin_stride-th forecast origin of each sequence in `names`
    (reads only the key columns of the forecasts shards)."""
    origins: dict[str, set[int]] = {}
    for name, origin in forecasts.keys(["sequence", "origin_frame"]):
        if name in names:
            origins.setdefault(name, set()).add(int(origin))
    return {(name, origin) for name, frames in origins.items() for origin in sorted(frames)[::origin_stride]}


def forecast_scans(
    forecasts: Artifact, boxes: dict[str, BoxSet], steps: Sequence[int] | None = None, origin_stride: int = 1
) -> list[LabelledScan]:
    """The forecast scans of a forecasts artifact (unprojected range maps) paired with the true boxes
    of their frames; only sequences in `boxes`, only forecast steps in `steps` (None: all), every
    origin_stride-th origin of each sequence."""
    view = forecasts_view(forecasts)
    kept = kept_origins(view, boxes.keys(), origin_stride)
    out = []
    for shard in view.shards:
        arrays = view.arrays(shard)
        for row in range(len(arrays["step"])):
            name, step = str(arrays["sequence"][row]), int(arrays["step"][row])
            frame, origin = int(arrays["frame"][row]), int(arrays["origin_frame"][row])
            if (name, origin) not in kept or (steps is not None and step not in steps):
                continue
            points = unproject(arrays["range"][row], arrays["mask"][row], view.spec)
            frame_boxes, categories = boxes_of_frame(boxes[name], frame)
            out.append(LabelledScan(name, frame, origin, step, points, frame_boxes, categories))
    return out


@dataclass(frozen=True)
class TensorBatch:
    """A training batch: points (B scans, (P_b, 3) tensors); targets stacked over the batch."""

    points: list[torch.Tensor]
    heatmap: torch.Tensor
    index: torch.Tensor
    regression: torch.Tensor
    mask: torch.Tensor


class ScanSet:
    """Labelled scans turned into training batches (augmented with a per-sample seeded RNG)."""

    def __init__(self, scans: list[LabelledScan], cfg: DetectorConfig) -> None:
        self.scans, self.cfg = scans, cfg
        self.class_of = {name: i for i, name in enumerate(cfg.categories)}

    def __len__(self) -> int:
        return len(self.scans)

    def labelled(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points, boxes and class indices of scan `index`, boxes of other classes left out."""
        scan = self.scans[index]
        keep = np.array([c in self.class_of for c in scan.categories], bool)
        labels = np.array([self.class_of[c] for c in scan.categories[keep]], np.int64)
        return scan.points, scan.boxes[keep], labels

    def batch(self, indices: Sequence[int], device: torch.device, augment: AugmentConfig | None = None,
              seed: int = 0, epoch: int = 0) -> TensorBatch:
        """Tensors of the scans `indices`; augmented when `augment` is given."""
        import torch

        points, targets = [], []
        for index in indices:
            cloud, boxes, labels = self.labelled(index)
            if augment is not None:
                cloud, boxes = augment_scan(cloud, boxes, augment, sample_rng(seed, epoch, index))
            points.append(torch.from_numpy(np.ascontiguousarray(cloud[:, :3], np.float32)).to(device))
            targets.append(scan_targets(boxes, labels, self.cfg))

        def stack(name: str) -> torch.Tensor:
            return torch.from_numpy(np.stack([getattr(t, name) for t in targets])).to(device)

        return TensorBatch(points, stack("heatmap"), stack("index"), stack("regression"), stack("mask"))
