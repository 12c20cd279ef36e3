"""Earth Mover's distance between point clouds: exact one-to-one assignment on random subsamples.

Protocol (the paper gives none): draw ``n_points`` (default 2,048) points of each cloud without
replacement, each with a fresh generator of the same seed (so two clouds of equal size keep the
same point indices; all points when a cloud has fewer; both subsamples have the size of the smaller
cloud), solve the exact optimal assignment of the Euclidean distance matrix
with the Hungarian method (``scipy.optimize.linear_sum_assignment``) and return the mean matched
distance in metres. A cloud moved rigidly by a translation ``d`` therefore has an EMD of ``|d|``.
"""

from __future__ import annotations

import numpy as np

EMD_POINTS = 2048


def subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Return ``min(n, len(points))`` rows of ``points`` (K, 3) drawn without replacement."""
    if len(points) <= n:
        return points
    return points[rng.choice(len(points), size=n, replace=False)]


def emd_exact(a: np.ndarray, b: np.ndarray) -> float:
    """Mean matched Euclidean distance (m) of the optimal one-to-one assignment of a (n, 3) to b (n, 3)."""
    if len(a) != len(b):
        raise ValueError(f"exact EMD needs clouds of equal size, got {len(a)} and {len(b)}")
    if len(a) == 0:
        raise ValueError("EMD of empty point clouds is undefined")
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    cost = cdist(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def emd(pred: np.ndarray, true: np.ndarray, n_points: int = EMD_POINTS, seed: int = 0) -> float:
    """EMD (m) between pred (P, 3) and true (T, 3) on seeded random subsamples of ``n_points`` each.

    Both subsamples have ``min(n_points, P, T)`` points, so the assignment is one-to-one.
    """
    if len(pred) == 0 or len(true) == 0:
        raise ValueError(f"EMD needs two non-empty clouds, got {len(pred)} and {len(true)} points")
    n = min(n_points, len(pred), len(true))
    pred_sub = subsample(pred, n, np.random.default_rng(seed))
    true_sub = subsample(true, n, np.random.default_rng(seed))
    return emd_exact(pred_sub, true_sub)
