"""End-to-end trajectory evaluation: Hungarian matching on pairwise minADE, ADE/FDE over recall, AADE/AFDE.

Protocol (paper section 4, supplement section 4):

1. Per sample, pairwise minADE between every predicted and every ground-truth trajectory: the
   mean displacement over the steps where the ground truth exists, minimum over the K modes;
   pairwise minFDE at the ground truth's last existing step, minimum over modes independently.
2. Pairs with minADE > max_ade are infeasible: they get a large cost before scipy's Hungarian
   assignment on the minADE matrix, and any infeasible pair it still returns is dropped. The
   matched feasible pairs are the true-positive candidates.
3. With G ground-truth trajectories in all, the pairs are sorted by minADE; recall level
   r_l = l / L (l = 1..L) uses the first k = ceil(l G / L) pairs, if there are that many: ADE at r_l
   is their mean minADE, FDE at r_l their mean minFDE.
4. Max recall = pairs / G. Over several methods, AADE / AFDE average ADE / FDE over the levels up to
   the common recall (the smallest max recall of the methods).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from schemas.reports import MethodTrajectoryScores, TrajectoryReport
from schemas.trajectories import num_steps_of
from stages.core.errors import InputError

INFEASIBLE_COST = 1e9


@dataclass(frozen=True)
class GroundTruth:
    """Dense ground truth of G trajectories over N steps.

    samples (S,) sample names; sample_of (G,) index into samples, sorted; track_ids (G,);
    xy (G, N, 2) metres (NaN where missing); valid (G, N) bool; last (G,) last valid step index.
    """

    samples: np.ndarray
    sample_of: np.ndarray
    track_ids: np.ndarray
    xy: np.ndarray
    valid: np.ndarray
    last: np.ndarray

    @property
    def num_steps(self) -> int:
        return int(self.xy.shape[1])


@dataclass(frozen=True)
class Predictions:
    """Dense predictions of U trajectories with up to K modes over N steps.

    sample_of (U,) index into the ground truth's samples (-1: sample without ground truth);
    track_ids (U,); xy (U, K, N, 2) metres, NaN for modes a trajectory does not have.
    """

    sample_of: np.ndarray
    track_ids: np.ndarray
    xy: np.ndarray


@dataclass(frozen=True)
class MatchedPairs:
    """True-positive candidates of one method (P pairs) sorted by minADE: ade (P,), fde (P,) metres,
    pred_index (P,), gt_index (P,); num_gt = G."""

    ade: np.ndarray
    fde: np.ndarray
    pred_index: np.ndarray
    gt_index: np.ndarray
    num_gt: int


def _columns(table: pa.Table, names: list[str], source: str) -> list[np.ndarray]:
    """Numpy columns of a trajectory table; InputError naming the source and any missing column or null."""
    missing = [n for n in names if n not in table.column_names]
    if missing:
        raise InputError(f"{source}: trajectory table lacks column(s) {missing} (has {table.column_names})")
    out = []
    for name in names:
        col = table.column(name)
        if col.null_count:
            raise InputError(f"{source}: column {name!r} has {col.null_count} null values")
        out.append(col.to_numpy(zero_copy_only=False))
    return out


def _sample_codes(table: pa.Table, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Sample column as (names (S,) str, code per row (R,) int64), hashed by Arrow (no string sort)."""
    if "sample" not in table.column_names:
        raise InputError(f"{source}: trajectory table lacks column 'sample' (has {table.column_names})")
    col = table.column("sample")
    if col.null_count:
        raise InputError(f"{source}: column 'sample' has {col.null_count} null values")
    encoded = col.combine_chunks().dictionary_encode()
    return np.array(encoded.dictionary.to_pylist(), dtype=object), encoded.indices.to_numpy().astype(np.int64)


def _check_positions(xy: np.ndarray, steps: np.ndarray, num_steps: int, source: str) -> None:
    """Finite positions and steps within 1..N; InputError naming the first bad row otherwise."""
    bad = np.nonzero(~np.isfinite(xy).all(axis=1))[0]
    if bad.size:
        raise InputError(f"{source}: row {bad[0]}: x/y is NaN or infinite")
    bad = np.nonzero((steps < 1) | (steps > num_steps))[0]
    if bad.size:
        raise InputError(f"{source}: row {bad[0]}: step {steps[bad[0]]} outside 1..{num_steps}")


def _group(sample_code: np.ndarray, track_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Group rows by (sample, track): (group index per row (R,), first row of each group), groups sorted.

    Rows already ordered by (sample, track), as writers produce them, skip the sort.
    """
    span = int(track_ids.max()) - int(track_ids.min()) + 1 if track_ids.size else 1
    if (int(sample_code.max(initial=0)) + 1) * span < 2**62:
        key = sample_code * span + (track_ids - track_ids.min(initial=0))
        ordered = bool((key[1:] >= key[:-1]).all())
        order = np.arange(key.size) if ordered else np.argsort(key, kind="stable")
        sorted_key = key[order]
        change = np.ones(order.size, dtype=bool)
        change[1:] = sorted_key[1:] != sorted_key[:-1]
    else:
        order = np.lexsort((track_ids, sample_code))
        change = np.ones(order.size, dtype=bool)
        change[1:] = (sample_code[order][1:] != sample_code[order][:-1]) | (
            track_ids[order][1:] != track_ids[order][:-1]
        )
    group = np.empty(order.size, dtype=np.int64)
    group[order] = np.cumsum(change) - 1
    return group, order[change]


def _first_repeat(cells: np.ndarray, size: int) -> int | None:
    """Index of the first row whose dense cell (R,) int repeats an earlier row's, or None."""
    counts = np.bincount(cells, minlength=size)
    if counts.max(initial=0) <= 1:
        return None
    repeated = np.nonzero(counts[cells] > 1)[0]
    return int(repeated[1])


def load_ground_truth(
    table: pa.Table, source: str = "ground truth", num_steps: int | None = None
) -> GroundTruth:
    """Dense ground truth from a trajectory table; N from its metadata, `num_steps`, or the largest step."""
    track_ids, steps, x, y = _columns(table, ["track_id", "step", "x", "y"], source)
    names, sample_code = _sample_codes(table, source)
    steps = steps.astype(np.int64)
    if steps.size == 0:
        raise InputError(f"{source}: no ground-truth trajectories")
    n = num_steps or num_steps_of(table, source) or int(steps.max())
    xy = np.stack([x, y], axis=1).astype(np.float64)
    _check_positions(xy, steps, n, source)
    group, first = _group(sample_code, track_ids)
    row = _first_repeat(group * n + steps - 1, first.size * n)
    if row is not None:
        raise InputError(
            f"{source}: sample {names[sample_code[row]]!r} track {track_ids[row]} step {steps[row]} appears twice"
        )
    dense = np.full((first.size, n, 2), np.nan)
    valid = np.zeros((first.size, n), dtype=bool)
    dense[group, steps - 1] = xy
    valid[group, steps - 1] = True
    last = n - 1 - np.argmax(valid[:, ::-1], axis=1)
    return GroundTruth(names, sample_code[first], track_ids[first].astype(np.int64), dense, valid, last)


def _few(names, limit: int = 3) -> str:
    """The first ``limit`` names and how many there are, for error messages."""
    names = list(names)
    more = f" ... ({len(names)} in all)" if len(names) > limit else ""
    return ", ".join(repr(str(n)) for n in names[:limit]) + more


def load_predictions(table: pa.Table, gt: GroundTruth, source: str = "predictions") -> Predictions:
    """Dense predictions from a trajectory table with modes; every (sample, track, mode) needs steps 1..N."""
    track_ids, steps, x, y, modes = _columns(table, ["track_id", "step", "x", "y", "mode"], source)
    names, sample_code = _sample_codes(table, source)
    steps, modes = steps.astype(np.int64), modes.astype(np.int64)
    n = gt.num_steps
    declared = num_steps_of(table, source)
    if declared is not None and declared != n:
        raise InputError(f"{source}: horizon spf2.num_steps={declared} but the ground truth has {n} steps")
    if steps.size == 0:
        return Predictions(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 1, n, 2)))
    xy = np.stack([x, y], axis=1).astype(np.float64)
    _check_positions(xy, steps, n, source)
    if (modes < 0).any():
        raise InputError(f"{source}: row {int(np.argmax(modes < 0))}: negative mode")
    group, first = _group(sample_code, track_ids)
    num_modes = int(modes.max()) + 1
    cells = (group * num_modes + modes) * n + steps - 1
    row = _first_repeat(cells, first.size * num_modes * n)
    if row is not None:
        raise InputError(
            f"{source}: sample {names[sample_code[row]]!r} track {track_ids[row]} mode {modes[row]} "
            f"step {steps[row]} appears twice"
        )
    dense = np.full((first.size, num_modes, n, 2), np.nan)
    dense.reshape(-1, 2)[cells] = xy
    filled = np.bincount(
        group * num_modes + modes, minlength=first.size * num_modes
    )  # steps per (track, mode)
    bad = np.nonzero((filled > 0) & (filled < n))[0]
    if bad.size:
        u, mode = divmod(int(bad[0]), num_modes)
        missing = (np.nonzero(np.isnan(dense[u, mode, :, 0]))[0] + 1).tolist()
        raise InputError(
            f"{source}: prediction for sample {names[sample_code[first[u]]]!r} track {track_ids[first[u]]} "
            f"mode {mode} misses steps {missing} of 1..{n}: a prediction must give every step (continue lost "
            "tracks with their motion model)"
        )
    lookup = {name: k for k, name in enumerate(gt.samples)}
    if not any(name in lookup for name in names):
        raise InputError(
            f"{source}: no predicted sample is a ground-truth sample (predicted {_few(names)}, "
            f"ground truth {_few(gt.samples)}): are the files of the same samples?"
        )
    sample_of = np.array([lookup.get(name, -1) for name in names], dtype=np.int64)[sample_code[first]]
    return Predictions(sample_of, track_ids[first].astype(np.int64), dense)


def pairwise_errors(
    pred_xy: np.ndarray, gt_xy: np.ndarray, gt_valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise minADE and minFDE of predictions (U, K, N, 2) against ground truth (V, N, 2), valid (V, N).

    Returns (U, V) minADE (mean over valid steps, min over modes) and (U, V) minFDE (at each ground
    truth's last valid step, min over modes), metres. Modes that are NaN are ignored.
    """
    dx = pred_xy[:, :, None, :, 0] - gt_xy[None, None, :, :, 0]  # (U, K, V, N)
    dy = pred_xy[:, :, None, :, 1] - gt_xy[None, None, :, :, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    dist[:, :, ~gt_valid] = 0.0
    ade = dist.sum(axis=-1) / gt_valid.sum(axis=-1)[None, None]  # (U, K, V)
    last = gt_xy.shape[1] - 1 - np.argmax(gt_valid[:, ::-1], axis=1)  # (V,)
    fde = np.take_along_axis(dist, last[None, None, :, None], axis=-1)[..., 0]  # (U, K, V)
    return np.fmin.reduce(ade, axis=1), np.fmin.reduce(fde, axis=1)


def match_sample(ade: np.ndarray, max_ade: float) -> tuple[np.ndarray, np.ndarray]:
    """Gated Hungarian assignment on a (U, V) minADE matrix -> matched feasible (pred, gt) index pairs."""
    if ade.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    from scipy.optimize import linear_sum_assignment

    feasible = ade <= max_ade
    cost = np.where(feasible, ade, INFEASIBLE_COST)
    rows, cols = linear_sum_assignment(cost)
    keep = feasible[rows, cols]
    return rows[keep], cols[keep]


def match_method(gt: GroundTruth, pred: Predictions, max_ade: float) -> MatchedPairs:
    """Match predictions to ground truth sample by sample; pairs sorted by minADE (ties: stable order)."""
    gt_bounds = np.searchsorted(gt.sample_of, np.arange(gt.samples.size + 1))
    order = np.argsort(pred.sample_of, kind="stable")
    pred_sorted = pred.sample_of[order]
    pred_bounds = np.searchsorted(pred_sorted, np.arange(gt.samples.size + 1))
    ades, fdes, pis, gis = [], [], [], []
    for s in range(gt.samples.size):
        p_rows = order[pred_bounds[s] : pred_bounds[s + 1]]
        if p_rows.size == 0:
            continue
        g_rows = np.arange(gt_bounds[s], gt_bounds[s + 1])
        ade, fde = pairwise_errors(pred.xy[p_rows], gt.xy[g_rows], gt.valid[g_rows])
        r, c = match_sample(ade, max_ade)
        ades.append(ade[r, c])
        fdes.append(fde[r, c])
        pis.append(p_rows[r])
        gis.append(g_rows[c])
    if not ades:
        empty = np.zeros(0)
        return MatchedPairs(
            empty, empty, empty.astype(np.int64), empty.astype(np.int64), int(gt.sample_of.size)
        )
    ade, fde = np.concatenate(ades), np.concatenate(fdes)
    rank = np.argsort(ade, kind="stable")
    return MatchedPairs(
        ade[rank], fde[rank], np.concatenate(pis)[rank], np.concatenate(gis)[rank], gt.sample_of.size
    )


def recall_curve(pairs: MatchedPairs, num_recalls: int) -> np.ndarray:
    """ADE/FDE over recall: (Lm, 3) rows [recall l/L, ADE, FDE] for the levels l the method reaches.

    Level l uses the k = ceil(l G / L) best pairs and exists while k <= number of pairs.
    """
    levels = np.arange(1, num_recalls + 1)
    k = -(-levels * pairs.num_gt // num_recalls)  # exact integer ceil(l G / L)
    reached = k <= pairs.ade.size
    k = k[reached]
    ade_mean = np.cumsum(pairs.ade)[k - 1] / k if k.size else np.zeros(0)
    fde_mean = np.cumsum(pairs.fde)[k - 1] / k if k.size else np.zeros(0)
    return np.c_[levels[reached] / num_recalls, ade_mean, fde_mean]


def common_levels(pairs_by_method: dict[str, MatchedPairs], num_recalls: int) -> int:
    """Number of recall levels every method reaches: l with l / L <= common recall (exact integers)."""
    counts = []
    for pairs in pairs_by_method.values():
        levels = np.arange(1, num_recalls + 1)
        counts.append(int((levels * pairs.num_gt <= pairs.ade.size * num_recalls).sum()))
    return min(counts)


def evaluate_trajectories(
    gt_table: pa.Table,
    pred_tables: dict[str, pa.Table],
    num_recalls: int = 40,
    max_ade: float = 4.0,
    sources: dict[str, str] | None = None,
) -> TrajectoryReport:
    """Evaluate several methods on the same ground truth: the report, methods in the order given (no
    ``matched_share``: attribution is the trajectory stage's). AADE/AFDE are None when the common recall is
    below 1 / L. `sources` names each input (file or artifact) in error messages.
    """
    if not pred_tables:
        raise InputError("no predictions to evaluate: give at least one method")
    if num_recalls < 1 or not max_ade > 0:
        raise InputError(f"num_recalls must be >= 1 and max_ade > 0 (got {num_recalls}, {max_ade})")
    sources = sources or {}
    gt = load_ground_truth(gt_table, sources.get("__gt__", "ground truth"))
    pairs = {
        name: match_method(
            gt, load_predictions(table, gt, sources.get(name, f"predictions {name!r}")), max_ade
        )
        for name, table in pred_tables.items()
    }
    num_common = common_levels(pairs, num_recalls)
    common_recall = min(p.ade.size / p.num_gt for p in pairs.values())
    methods = {}
    for name, p in pairs.items():
        curve = recall_curve(p, num_recalls)
        used = curve[:num_common]
        methods[name] = MethodTrajectoryScores(
            aade=float(used[:, 1].mean()) if num_common else None,
            afde=float(used[:, 2].mean()) if num_common else None,
            max_recall=p.ade.size / p.num_gt,
            num_gt=int(p.num_gt),
            num_true_positives=int(p.ade.size),
            curve=curve.tolist(),
        )
    return TrajectoryReport(common_recall=common_recall, methods=methods)
