"""Point-set distances: the one Chamfer distance of the project (training loss and evaluation metric).

Nearest neighbours are found with an exact `pykdtree` KD-tree (no gradient needed: the
arg-min of a squared distance is piecewise constant), then the squared distances of the matched
pairs are recomputed in torch, so the result is differentiable with respect to both point sets and
its gradient equals the gradient of the exact Chamfer distance almost everywhere. float32 clouds
(training) are searched in float32, all others in float64 (metrics): the two can differ only where
two neighbours tie within float32 rounding. pykdtree searches
with OpenMP; `workers` sets its thread count for the call (threadpoolctl).

On a CUDA device the search stays on the device (`dense_nearest`: chunked matmul distances, the few
closest candidates re-scored exactly), so a training step never copies clouds to the host.
`chamfer_masked` takes padded batches with validity masks, so a GPU step needs no data-dependent
shapes (no host synchronisation) at all.

Definitions, for a predicted set P and a true set T (points in metres, distances in m^2):

- ``reduction="mean"``: ``mean_{x in P} min_{y in T} |x - y|^2 + mean_{y in T} min_{x in P} |x - y|^2``
- ``reduction="sum"``:  the paper's Eq. (1) form, ``sum_{x in P} min_{y in T} |x - y|^2 +
  sum_{y in T} min_{x in P} |x - y|^2``. The paper prints ``min_{x in S*}`` in the second term; that is
  a typo (it would be zero): the second term minimises over the predicted set, as here.
"""

import contextlib
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import Literal

import numpy as np
import torch
from pykdtree.kdtree import KDTree
from threadpoolctl import ThreadpoolController

from stages.core.errors import InputError

Reduction = Literal["mean", "sum"]


@cache
def _kdtree_threads() -> ThreadpoolController:
    """The controller of pykdtree's own OpenMP runtime (not torch's or BLAS's)."""
    controller = ThreadpoolController()
    paths = [lib.filepath for lib in controller.lib_controllers if "pykdtree" in lib.filepath]
    return controller.select(filepath=paths)


@contextlib.contextmanager
def kdtree_workers(workers: int) -> Iterator[None]:
    """Run the KD-tree searches inside the block on `workers` OpenMP threads (then restore)."""
    with _kdtree_threads().limit(limits=max(1, workers)):
        yield


def _kdtree_nearest(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(Q,) int64 index of the nearest `reference` (R, 3) point of each `query` (Q, 3) point.

    Searched in float32 when both sets are float32 (the training clouds), else in float64.
    """
    dtype = np.float32 if query.dtype == reference.dtype == np.float32 else np.float64
    tree = KDTree(np.ascontiguousarray(reference, dtype=dtype))
    _, index = tree.query(np.ascontiguousarray(query, dtype=dtype), k=1, sqr_dists=True)
    return index.astype(np.int64)


def nearest_indices(query: np.ndarray, reference: np.ndarray, workers: int = 1) -> np.ndarray:
    """Index of the nearest reference point of every query point (exact, KD-tree).

    query: (Q, 3), reference: (R, 3) with R >= 1, metres; searched in float32 when both are float32,
    else in float64. Returns (Q,) int64 indices into `reference`.
    """
    with kdtree_workers(workers):
        return _kdtree_nearest(query, reference)


def _check_cloud(cloud: torch.Tensor, name: str) -> None:
    """Raise InputError unless `cloud` is a non-empty (K, 3) tensor."""
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise InputError(f"chamfer: `{name}` must have shape (K, 3), got {tuple(cloud.shape)}")
    if cloud.shape[0] == 0:
        raise InputError(f"chamfer: `{name}` is an empty point set; the Chamfer distance is undefined")


def _check_reduction(reduction: str) -> None:
    """Raise InputError unless `reduction` is 'mean' or 'sum'."""
    if reduction not in ("mean", "sum"):
        raise InputError(f"chamfer: unknown reduction {reduction!r}; use 'mean' or 'sum'")


def dense_nearest(
    query: torch.Tensor,
    reference: torch.Tensor,
    reference_valid: torch.Tensor | None = None,
    max_elements: int = 2**27,
    candidates: int = 4,
) -> torch.Tensor:
    """Index of the nearest valid reference point of every query point, searched on the tensors' device.

    query (B, Q, 3), reference (B, R, 3) metres, reference_valid (B, R) bool (None: all valid; every
    batch row needs one valid point). Exhaustive: squared distances come from a float32 matmul about
    the reference centroid, at most `max_elements` at once (a whole batch when it fits, else one row
    in chunks of queries); the `candidates` closest are re-scored exactly in float64 and the best
    kept, so matmul rounding cannot pick a wrong neighbour unless more than `candidates` points tie
    within it. Cost O(B Q R): fine for training-size clouds, slow at 120k x 120k points. No host
    synchronisation. Returns (B, Q) int64.
    """
    with torch.no_grad(), torch.autocast(query.device.type, enabled=False):
        valid = torch.ones(reference.shape[:2], dtype=torch.bool, device=reference.device) \
            if reference_valid is None else reference_valid
        if query.numel() // 3 * reference.shape[1] <= max_elements:
            return _dense_block(query, reference, valid, candidates)
        chunk = max(1, max_elements // reference.shape[1])
        rows = [
            torch.cat([_dense_block(query[b : b + 1, start : start + chunk], reference[b : b + 1], valid[b : b + 1],
                                    candidates) for start in range(0, query.shape[1], chunk)], dim=1)
            for b in range(query.shape[0])
        ]
        return torch.cat(rows, dim=0)


def _dense_block(query: torch.Tensor, reference: torch.Tensor, valid: torch.Tensor, candidates: int) -> torch.Tensor:
    """`dense_nearest` of one block: query (B, C, 3), reference (B, R, 3), valid (B, R) -> (B, C)."""
    weight = valid.unsqueeze(-1).float()
    centre = (reference.float() * weight).sum(1, keepdim=True) / weight.sum(1, keepdim=True).clamp(min=1.0)
    ref = reference.float() - centre  # (B, R, 3)
    ref_sq = ref.square().sum(-1).masked_fill(~valid, float("inf")).unsqueeze(1)  # (B, 1, R)
    approx = torch.baddbmm(ref_sq, query.float() - centre, ref.transpose(1, 2), alpha=-2.0)  # (B, C, R)
    cand = approx.topk(min(candidates, reference.shape[1]), dim=-1, largest=False).indices  # |q|^2 left out
    rows = torch.arange(reference.shape[0], device=reference.device)[:, None, None]  # (B, 1, 1)
    exact = (query.double().unsqueeze(2) - reference[rows, cand].double()).square().sum(-1)  # (B, C, k)
    best = exact.masked_fill(~valid[rows, cand], float("inf")).argmin(-1, keepdim=True)
    return torch.gather(cand, 2, best).squeeze(-1)


def _valid_rows(valid: np.ndarray | None, size: int) -> list[slice | np.ndarray]:
    """Where the valid points of each batch row sit: a slice when they are a prefix (padding), else indices.

    valid (B, K) bool or None (all valid, B = `size`), checked for the whole batch at once.
    """
    if valid is None:
        return [slice(None)] * size
    counts = valid.sum(1)
    prefix = (valid == (np.arange(valid.shape[1]) < counts[:, None])).all(1)
    return [slice(0, int(n)) if p else np.flatnonzero(v) for n, p, v in zip(counts, prefix, valid, strict=True)]


def _one_openmp_thread() -> None:
    """Thread-pool initializer: pykdtree calls of this (short-lived) thread use one OpenMP thread."""
    _kdtree_threads().limit(limits=1)


def _kdtree_rows(
    query: torch.Tensor, query_valid: torch.Tensor | None, reference: torch.Tensor, reference_valid: torch.Tensor | None,
    workers: int = 1,
) -> torch.Tensor:
    """`dense_nearest`'s contract answered with the KD-tree, one batch row at a time (CPU tensors).

    Only valid queries are searched; invalid ones get index 0. With `workers` > 1 the rows run on that
    many threads (pykdtree builds and searches without the GIL), each on one OpenMP thread: tree
    construction runs in parallel too, not only the queries. The same searches either way, so the
    same indices.
    """
    queries, references = query.detach().numpy(), reference.detach().numpy()
    asked = _valid_rows(None if query_valid is None else query_valid.numpy(), len(queries))
    usable = _valid_rows(None if reference_valid is None else reference_valid.numpy(), len(references))
    index = np.zeros(query.shape[:2], dtype=np.int64)

    def search(b: int) -> None:
        q_at, r_at = asked[b], usable[b]
        found = _kdtree_nearest(queries[b][q_at], references[b][r_at])
        index[b, q_at] = found if isinstance(r_at, slice) else r_at[found]

    if workers > 1 and len(queries) > 1:
        with ThreadPoolExecutor(min(workers, len(queries)), initializer=_one_openmp_thread) as pool:
            list(pool.map(search, range(len(queries))))
    else:
        for b in range(len(queries)):
            search(b)
    return torch.from_numpy(index)


def _nearest(
    query: torch.Tensor, query_valid: torch.Tensor | None, reference: torch.Tensor, reference_valid: torch.Tensor | None,
    workers: int = 1,
) -> torch.Tensor:
    """(B, Q) int64 nearest valid reference of each query: on the device for CUDA tensors, else KD-tree
    (batch rows on `workers` threads)."""
    if query.device.type == "cuda":
        return dense_nearest(query, reference, reference_valid)
    return _kdtree_rows(query, query_valid, reference, reference_valid, workers)


def _masked_reduce(values: torch.Tensor, valid: torch.Tensor, reduction: Reduction) -> torch.Tensor:
    """(B,) mean or sum over the valid entries of (B, K) squared distances."""
    total = (values * valid).sum(1)
    return total / valid.sum(1).clamp(min=1) if reduction == "mean" else total


def _directed(source: torch.Tensor, target: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, K) squared distance of each source point (B, K, 3) to its matched target point (index (B, K))."""
    matched = torch.gather(target, 1, index.unsqueeze(-1).expand(-1, -1, 3))
    return (source - matched).square().sum(-1)


def pad_clouds(clouds: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Clouds (K_i, 3) on one device as a padded (B, K, 3) tensor and its (B, K) bool validity mask."""
    padded = torch.nn.utils.rnn.pad_sequence(list(clouds), batch_first=True)
    lengths = torch.tensor([len(c) for c in clouds]).to(padded.device, non_blocking=True)
    return padded, torch.arange(padded.shape[1], device=padded.device)[None] < lengths[:, None]


def chamfer_masked(
    pred: torch.Tensor,
    pred_valid: torch.Tensor,
    true: torch.Tensor,
    true_valid: torch.Tensor,
    reduction: Reduction = "mean",
    workers: int = 1,
) -> torch.Tensor:
    """Chamfer distance (m^2) of each of B padded pairs: (B,) tensor, differentiable w.r.t. both sets.

    pred (B, P, 3) with pred_valid (B, P) bool, true (B, T, 3) with true_valid (B, T) bool; only valid
    points count. Each row needs a valid point on both sides (checked on the CPU only: a CUDA check
    would synchronise). CPU tensors are searched with the KD-tree on `workers` threads.
    """
    _check_reduction(reduction)
    if pred.device.type != "cuda" and not (bool(pred_valid.any(1).all()) and bool(true_valid.any(1).all())):
        raise InputError("chamfer: a batch row has an empty point set; the Chamfer distance is undefined")
    with kdtree_workers(workers):
        to_true = _nearest(pred, pred_valid, true, true_valid, workers)
        to_pred = _nearest(true, true_valid, pred, pred_valid, workers)
    forward = _masked_reduce(_directed(pred, true, to_true), pred_valid, reduction)
    backward = _masked_reduce(_directed(true, pred, to_pred), true_valid, reduction)
    return forward + backward


def chamfer_terms(
    pred: torch.Tensor, true: torch.Tensor, reduction: Reduction = "mean", workers: int = 1
) -> tuple[torch.Tensor, torch.Tensor]:
    """The two directed Chamfer terms (pred -> true, true -> pred), each a scalar tensor in m^2.

    pred: (P, 3), true: (T, 3) on the same device; gradients flow to both.
    """
    _check_reduction(reduction)
    _check_cloud(pred, "pred")
    _check_cloud(true, "true")
    with kdtree_workers(workers):
        to_true = _nearest(pred[None], None, true[None], None)
        to_pred = _nearest(true[None], None, pred[None], None)
    forward = _directed(pred[None], true[None], to_true)[0]
    backward = _directed(true[None], pred[None], to_pred)[0]
    if reduction == "mean":
        return forward.mean(), backward.mean()
    return forward.sum(), backward.sum()


def chamfer(
    pred: torch.Tensor, true: torch.Tensor, reduction: Reduction = "mean", workers: int = 1
) -> torch.Tensor:
    """Chamfer distance between a predicted (P, 3) and a true (T, 3) point set, scalar tensor in m^2.

    See the module docstring for the `mean` and `sum` forms. Differentiable w.r.t. both sets.
    """
    forward, backward = chamfer_terms(pred, true, reduction, workers)
    return forward + backward


def chamfer_batch(
    preds: Sequence[torch.Tensor],
    trues: Sequence[torch.Tensor],
    reduction: Reduction = "mean",
    workers: int = 1,
) -> torch.Tensor:
    """Chamfer distance of each pair of a batch of variable-size clouds.

    preds[i]: (P_i, 3), trues[i]: (T_i, 3). Returns (B,) tensor in m^2, differentiable. Each KD-tree
    search runs on `workers` OpenMP threads.
    """
    if len(preds) != len(trues):
        raise InputError(f"chamfer_batch: {len(preds)} predicted clouds but {len(trues)} true clouds")
    if len(preds) == 0:
        raise InputError("chamfer_batch: empty batch")
    _check_reduction(reduction)
    with kdtree_workers(workers):
        return torch.stack([chamfer(p, t, reduction) for p, t in zip(preds, trues, strict=True)])


def chamfer_np(pred: np.ndarray, true: np.ndarray, reduction: Reduction = "mean", workers: int = 1) -> float:
    """Chamfer distance of two numpy clouds (P, 3) and (T, 3), as a float in m^2 (for metrics)."""
    with torch.no_grad():
        value = chamfer(
            torch.from_numpy(np.asarray(pred, dtype=np.float64)),
            torch.from_numpy(np.asarray(true, dtype=np.float64)),
            reduction,
            workers,
        )
    return float(value)
