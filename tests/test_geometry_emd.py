"""Earth Mover's distance: brute force over permutations, known shifts, the subsampling protocol."""

import itertools

import numpy as np
import pytest

from stages.geometry.emd import emd, emd_exact, subsample


def brute_force(a: np.ndarray, b: np.ndarray) -> float:
    """Minimum over all permutations of the mean matched Euclidean distance."""
    dist = np.linalg.norm(a[:, None] - b[None], axis=2)
    return min(dist[np.arange(len(a)), list(p)].mean() for p in itertools.permutations(range(len(b))))


@pytest.mark.parametrize("n", [1, 2, 5, 7])
def test_exact_emd_matches_brute_force(n: int) -> None:
    rng = np.random.default_rng(n)
    a, b = rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 3)) * 3
    assert emd_exact(a, b) == pytest.approx(brute_force(a, b), abs=1e-12)


def test_hand_computed_swap() -> None:
    a = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    b = np.array([[10.0, 1, 0], [0.0, 1, 0]])
    # crossing the pairs would cost ~10 each; the optimum matches across and costs 1 each
    assert emd_exact(a, b) == pytest.approx(1.0)
    assert emd(a, b) == pytest.approx(1.0)


@pytest.mark.parametrize("size", [500, 20_000])
def test_cloud_moved_by_d_has_emd_d(size: int) -> None:
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-40, 40, size=(size, 3))
    d = np.array([0.3, -0.4, 1.2])
    assert emd(cloud, cloud + d, n_points=2048, seed=5) == pytest.approx(np.linalg.norm(d), abs=1e-9)


def test_subsample_sizes_and_seed() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(5000, 3)), rng.normal(size=(300, 3))
    assert len(subsample(a, 2048, np.random.default_rng(0))) == 2048
    assert len(subsample(b, 2048, np.random.default_rng(0))) == 300
    # the larger cloud is cut to the smaller one's size, so the assignment is one-to-one
    assert emd(a, b, seed=3) == emd(a, b, seed=3)
    assert emd(a, b, seed=3) != emd(a, b, seed=4)
    small = emd(a[:300], b)
    assert small == pytest.approx(emd_exact(a[:300], b))


def test_empty_and_unequal_inputs_raise() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        emd(np.zeros((0, 3)), np.ones((4, 3)))
    with pytest.raises(ValueError, match="equal size"):
        emd_exact(np.zeros((2, 3)), np.ones((3, 3)))
