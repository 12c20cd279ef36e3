"""Chamfer distance against brute force, hand-computed values and a gradient check."""

import numpy as np
import pytest
import torch

from stages.core.errors import InputError
from stages.geometry.distances import chamfer, chamfer_batch, chamfer_np, chamfer_terms, nearest_indices


def brute_force(pred: torch.Tensor, true: torch.Tensor, reduction: str) -> torch.Tensor:
    d2 = torch.cdist(pred, true).square()
    forward, backward = d2.min(dim=1).values, d2.min(dim=0).values
    if reduction == "mean":
        return forward.mean() + backward.mean()
    return forward.sum() + backward.sum()


@pytest.mark.parametrize("reduction", ["mean", "sum"])
@pytest.mark.parametrize("sizes", [(1, 1), (7, 13), (50, 31), (200, 200)])
def test_chamfer_matches_brute_force(reduction: str, sizes: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(sizes))
    pred = torch.from_numpy(rng.normal(size=(sizes[0], 3)) * 5.0)
    true = torch.from_numpy(rng.normal(size=(sizes[1], 3)) * 5.0)
    assert torch.allclose(chamfer(pred, true, reduction), brute_force(pred, true, reduction), rtol=1e-12)


def test_chamfer_hand_computed() -> None:
    pred = torch.tensor([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], dtype=torch.float64)
    true = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    # pred -> true: 1, 4 ; true -> pred: 1
    assert chamfer(pred, true, "sum").item() == pytest.approx(6.0)
    assert chamfer(pred, true, "mean").item() == pytest.approx(2.5 + 1.0)
    forward, backward = chamfer_terms(pred, true, "sum")
    assert (forward.item(), backward.item()) == (5.0, 1.0)


def test_chamfer_identical_clouds_is_zero_and_symmetric_for_mean() -> None:
    rng = np.random.default_rng(0)
    a = torch.from_numpy(rng.uniform(-10, 10, size=(100, 3)))
    b = torch.from_numpy(rng.uniform(-10, 10, size=(60, 3)))
    assert chamfer(a, a).item() == 0.0
    assert chamfer(a, b).item() == pytest.approx(chamfer(b, a).item(), rel=1e-12)


def test_chamfer_gradient_matches_brute_force_and_gradcheck() -> None:
    rng = np.random.default_rng(1)
    pred = torch.from_numpy(rng.normal(size=(20, 3))).requires_grad_(True)
    true = torch.from_numpy(rng.normal(size=(15, 3))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, t: chamfer(p, t, "mean"), (pred, true))
    grads = torch.autograd.grad(chamfer(pred, true, "sum"), (pred, true))
    expected = torch.autograd.grad(brute_force(pred, true, "sum"), (pred, true))
    for got, want in zip(grads, expected, strict=True):
        assert torch.allclose(got, want, rtol=1e-10, atol=1e-12)


def test_chamfer_float32_and_numpy_wrapper() -> None:
    rng = np.random.default_rng(2)
    pred = rng.normal(size=(40, 3)).astype(np.float32)
    true = rng.normal(size=(30, 3)).astype(np.float32)
    expected = brute_force(torch.from_numpy(pred).double(), torch.from_numpy(true).double(), "mean").item()
    assert chamfer_np(pred, true) == pytest.approx(expected, rel=1e-6)
    value32 = chamfer(torch.from_numpy(pred), torch.from_numpy(true))
    assert value32.dtype == torch.float32
    assert value32.item() == pytest.approx(expected, rel=1e-5)


def test_chamfer_batch_and_nearest_indices() -> None:
    rng = np.random.default_rng(3)
    preds = [torch.from_numpy(rng.normal(size=(n, 3))) for n in (5, 9, 1)]
    trues = [torch.from_numpy(rng.normal(size=(n, 3))) for n in (4, 2, 8)]
    batch = chamfer_batch(preds, trues)
    assert batch.shape == (3,)
    for value, p, t in zip(batch, preds, trues, strict=True):
        assert value.item() == pytest.approx(brute_force(p, t, "mean").item(), rel=1e-12)
    reference = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    assert nearest_indices(np.array([[1.0, 0, 0], [9.0, 1, 0]]), reference).tolist() == [0, 1]


def test_chamfer_rejects_bad_input() -> None:
    cloud = torch.zeros(3, 3)
    with pytest.raises(InputError, match="empty"):
        chamfer(torch.zeros(0, 3), cloud)
    with pytest.raises(InputError, match=r"shape \(K, 3\)"):
        chamfer(torch.zeros(3, 2), cloud)
    with pytest.raises(InputError, match="reduction"):
        chamfer(cloud, cloud, "max")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="2 predicted clouds but 1"):
        chamfer_batch([cloud, cloud], [cloud])
