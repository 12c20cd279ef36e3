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


def test_cloud_moved_by_d_has_emd_d() -> None:
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-40, 40, size=(500, 3))  # fewer than n_points: no subsample
    d = np.array([0.3, -0.4, 1.2])
    assert emd(cloud, cloud + d, n_points=2048, seed=5) == pytest.approx(np.linalg.norm(d), abs=1e-9)


def test_emd_depends_on_the_point_sets_not_their_order(real_fixtures) -> None:
    """Two consecutive real HDL-64 scans (124k points each, so both are subsampled): shuffling either scan's
    points leaves the EMD as it is (the protocol before 22 Dec gave 1.089 m, and 1.341 m shuffled)."""
    scans = real_fixtures / "kitti_odometry_scans"
    a, b = (np.fromfile(scans / f"00000{i}.bin", dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
            for i in (0, 1))
    rng = np.random.default_rng(7)
    value = emd(a, b)
    assert emd(a[rng.permutation(len(a))], b) == value
    assert emd(a, b[rng.permutation(len(b))]) == value
    assert 1.2 < value < 1.5  # the independent subsamples' EMD (1.35 m measured)


def test_two_subsamples_of_one_large_cloud_are_independent() -> None:
    """Above n_points each cloud is sampled with its own stream: a cloud against itself scores above zero
    (the estimator's floor), at or below n_points it is exact."""
    cloud = np.random.default_rng(3).uniform(-40, 40, size=(5000, 3))
    assert emd(cloud[:1000], cloud[:1000], n_points=1024) == 0.0
    assert emd(cloud, cloud, n_points=1024) > 1.0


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
