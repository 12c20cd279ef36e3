"""Earth Mover's distance between point clouds: exact one-to-one assignment on random subsamples.

Protocol (the paper gives none): put each cloud in a canonical order (sorted by x, then y, then z), draw
``n_points`` (default 2,048) of its points without replacement, the two clouds with independent streams of
one seed (all points when a cloud has fewer; both subsamples have the size of the smaller cloud), solve the
exact optimal assignment of the Euclidean distance matrix with the Hungarian method
(``scipy.optimize.linear_sum_assignment``) and return the mean matched distance in metres.

So the value depends on the two point *sets* only, never on the order a sensor or a forecaster wrote the
points in: permuting either cloud gives the same EMD. (The protocol before 22 Dec drew both subsamples
with the same stream in stored order, which couples the draws of two clouds of similar size and order:
on consecutive real HDL-64 scans, both in the sensor's order, it gave 1.05 m, and 1.34 m with one scan's
points shuffled. The pipeline scores range-map forecasts, unprojected in pixel order, against raw scans in
the sensor's order, where the coupling is weak: on `tiny`'s test drive at 0.5 s the new protocol moves
each baseline by 0.5-3.2%, Identity 1.675 -> 1.684 m.)
Clouds of at most ``n_points`` are not subsampled: there a cloud moved rigidly by ``d`` has an EMD of
``|d|``. Larger clouds are compared through independent samples, so even two identical clouds score above
zero (the estimator's floor at that sample size: 1.13 m at 2,048 points on a real HDL-64 scan).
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


def canonical(points: np.ndarray) -> np.ndarray:
    """The rows of ``points`` (K, 3) sorted by x, then y, then z: one order for every ordering of a set."""
    return points[np.lexsort((points[:, 2], points[:, 1], points[:, 0]))]


def emd(pred: np.ndarray, true: np.ndarray, n_points: int = EMD_POINTS, seed: int = 0) -> float:
    """EMD (m) between pred (P, 3) and true (T, 3) on independent seeded subsamples of their canonical orders.

    Both subsamples have ``min(n_points, P, T)`` points, so the assignment is one-to-one.
    """
    if len(pred) == 0 or len(true) == 0:
        raise ValueError(f"EMD needs two non-empty clouds, got {len(pred)} and {len(true)} points")
    n = min(n_points, len(pred), len(true))
    pred_stream, true_stream = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    pred_sub = subsample(canonical(pred), n, pred_stream)
    true_sub = subsample(canonical(true), n, true_stream)
    return emd_exact(pred_sub, true_sub)
