"""Global augmentations of a training scan with its boxes: mirror, rotation about z, scaling.

Drawn from a generator seeded by (seed, epoch, sample index), so a resumed run sees exactly the
augmentations the uninterrupted run would have seen.
"""

from __future__ import annotations

import numpy as np

from stages.detect.config import AugmentConfig


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator of sample `index` in `epoch`."""
    return np.random.default_rng([seed, epoch, index])


def augment_scan(
    points: np.ndarray, boxes: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3+) and boxes (N, 7) mirrored in y, rotated about z and scaled, consistently."""
    points = np.array(points, dtype=np.float32, copy=True)
    boxes = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 7)
    if cfg.flip_y and rng.random() < 0.5:
        points[:, 1] = -points[:, 1]
        boxes[:, 1] = -boxes[:, 1]
        boxes[:, 6] = -boxes[:, 6]
    angle = rng.uniform(-cfg.rotation, cfg.rotation)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    points[:, :2] = (points[:, :2].astype(np.float64) @ rot.T).astype(np.float32)
    boxes[:, :2] = boxes[:, :2] @ rot.T
    boxes[:, 6] = np.arctan2(np.sin(boxes[:, 6] + angle), np.cos(boxes[:, 6] + angle))
    factor = rng.uniform(*cfg.scale)
    points[:, :3] *= np.float32(factor)
    boxes[:, :6] *= factor
    return points, boxes
