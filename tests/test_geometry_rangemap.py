"""Tests of stages.geometry.rangemap: presets, hand cases, real KITTI scans, round trips, torch inverse."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from real_data import REAL, needs
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from schemas.rangemap_spec import RangeMapSpec
from stages.core.errors import InputError
from stages.geometry import rangemap as rm

SCANS_DIR = REAL / "kitti_odometry_scans"
SCAN_FILES = sorted(SCANS_DIR.glob("*.bin")) if SCANS_DIR.is_dir() else []
needs_scans = needs(SCANS_DIR / "000000.bin")

# Measured on 000000.bin: the issue quotes ~47% (paper grid) and ~80% (uniform 64 x 2048).
EXPECTED_KEEP = {
    "paper-120x1024": (0.44, 0.50),
    "kitti-hdl64": (0.76, 0.82),
    "kitti-hdl64-ring": (0.95, 1.0),
    "kitti-hdl64-ring-2176": (0.99, 1.0),
    "nuscenes-hdl32": (0.10, 0.25),
    "tiny-32x512": (0.08, 0.16),
}


def _scan(path: Path) -> np.ndarray:
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def _point(range_m: float, elev_rad: float, azim_rad: float) -> np.ndarray:
    return np.array(
        [
            range_m * math.cos(elev_rad) * math.cos(azim_rad),
            range_m * math.cos(elev_rad) * math.sin(azim_rad),
            range_m * math.sin(elev_rad),
        ],
        dtype=np.float32,
    )


def _reference_project(xyz: np.ndarray, spec: RangeMapSpec) -> np.ndarray:
    """Float64 arcsin/arctan2 uniform projection, farthest wins via ascending argsort."""
    pts = xyz[:, :3].astype(np.float64)
    rng = np.linalg.norm(pts, axis=1)
    elev = np.arcsin(pts[:, 2] / rng)
    azim = np.arctan2(pts[:, 1], pts[:, 0])
    row = np.floor((math.radians(spec.elev_max_deg) - elev) / math.radians(spec.elev_bin_deg)).astype(int)
    col = np.floor((np.pi - azim) / (2 * np.pi / spec.width)).astype(int) % spec.width
    ok = (row >= 0) & (row < spec.height)
    row, col, rng = row[ok], col[ok], rng[ok]
    order = np.argsort(rng, kind="stable")
    out = np.zeros((spec.height, spec.width), np.float32)
    out[row[order], col[order]] = rng[order]
    return out


def test_presets_and_unknown_preset() -> None:
    assert set(rm.PRESETS) == {
        "paper-120x1024", "kitti-hdl64", "kitti-hdl64-ring", "kitti-hdl64-ring-2176", "nuscenes-hdl32", "tiny-32x512"
    }
    paper = rm.get_preset("paper-120x1024")
    assert (paper.height, paper.width, paper.elev_min_deg, paper.elev_max_deg) == (120, 1024, -30.0, 10.0)
    assert paper.elev_bin_deg == pytest.approx(40.0 / 120)
    with pytest.raises(InputError, match="unknown range-map preset 'nope'.*kitti-hdl64.*tiny-32x512"):
        rm.get_preset("nope")
    with pytest.raises(ValueError):
        RangeMapSpec(name="bad", height=4, width=8, elev_min_deg=1.0, elev_max_deg=0.0)
    with pytest.raises(ValueError):
        RangeMapSpec(name="bad", height=4, width=8, elev_min_deg=-1.0, elev_max_deg=1.0, mode="ring")


def test_tiny_preset_rows_sit_on_simulator_lasers() -> None:
    """Contract: tiny profile lasers evenly spaced from +2.0 to -24.8 deg; bin centres on them."""
    spec = rm.get_preset("tiny-32x512")
    np.testing.assert_allclose(np.degrees(spec.row_elevations()), np.linspace(2.0, -24.8, 32), atol=1e-3)


def test_pixel_centre_point_lands_on_its_pixel_and_back() -> None:
    spec = rm.get_preset("kitti-hdl64")
    elev, azim = spec.row_elevations(), spec.col_azimuths()
    cases = [(0, 0), (10, 1024), (63, 2047), (31, 517)]
    pts = np.stack([_point(12.5, elev[i], azim[c]) for i, c in cases])
    range_map, mask = rm.project(pts, spec)
    assert mask.sum() == len(cases)
    for i, c in cases:
        assert mask[i, c] and range_map[i, c] == pytest.approx(12.5, rel=1e-6)
    back = rm.unproject(range_map, mask, spec)
    order = np.argsort([i * spec.width + c for i, c in cases])
    np.testing.assert_allclose(back, pts[order], atol=1e-4)


def test_azimuth_convention_by_hand() -> None:
    """Straight ahead -> column W/2 side (centre theta = -half bin), left (+y) in the left half, behind at 0."""
    spec = RangeMapSpec(name="t", height=2, width=8, elev_min_deg=-10.0, elev_max_deg=10.0)
    pts = np.array([[10, -0.1, 1], [0.1, 10, 1], [-10, 0.1, 1], [0.1, -10, -1]], dtype=np.float32)
    _, mask = rm.project(pts, spec)
    assert mask[0, 4] and mask[0, 2] and mask[0, 0] and mask[1, 5]


def test_farthest_point_wins_and_out_of_fov_dropped() -> None:
    spec = rm.get_preset("paper-120x1024")
    direction = _point(1.0, math.radians(-5.1), math.radians(33.3))
    pts = np.stack([direction * 5.0, direction * 20.0, direction * 7.0, _point(10, math.radians(15), 0.0)])
    range_map, mask = rm.project(pts, spec)
    assert mask.sum() == 1
    assert range_map.max() == pytest.approx(20.0, rel=1e-6)
    assert rm.keep_fraction(pts, spec) == pytest.approx(0.25)


def test_bad_points_are_dropped_or_refused() -> None:
    spec = rm.get_preset("kitti-hdl64")
    pts = np.array([[np.nan, 0, 0], [0, 0, 0], [np.inf, 1, 1], [5, 1, -0.5]], dtype=np.float32)
    range_map, mask = rm.project(pts, spec)
    assert mask.sum() == 1 and np.isfinite(range_map).all()
    _, empty_mask = rm.project(np.zeros((0, 3), np.float32), spec)
    assert not empty_mask.any() and rm.keep_fraction(np.zeros((0, 3)), spec) == 0.0
    with pytest.raises(InputError, match="shape"):
        rm.project(np.zeros((5, 2)), spec)
    with pytest.raises(InputError, match="expects"):
        rm.unproject(np.zeros((3, 3)), None, spec)


@needs_scans
def test_projection_matches_float64_reference_on_real_scan() -> None:
    xyz = _scan(SCAN_FILES[0])
    for name in ("paper-120x1024", "kitti-hdl64"):
        spec = rm.get_preset(name)
        ours, mask = rm.project(xyz, spec)
        ref = _reference_project(xyz, spec)
        differing = np.count_nonzero(np.abs(ours - ref) > 1e-4)
        # only points within float32 rounding of a bin edge may land differently
        assert differing <= 1e-4 * mask.sum(), (name, differing)


@needs_scans
def test_ring_indices_recover_64_rings() -> None:
    for path in SCAN_FILES:
        rings = rm.ring_indices(_scan(path))
        assert rings[0] == 0 and rings.max() == 63, path.name
        assert np.all(np.diff(rings) >= 0)
        counts = np.bincount(rings)
        assert counts.min() > 1000 and counts.max() < 2200


@needs_scans
def test_ring_preset_elevations_match_real_scans() -> None:
    measured = rm.estimate_row_elevations([_scan(p) for p in SCAN_FILES], 64)
    expected = np.array(rm.KITTI_HDL64_RING_ELEVATIONS_DEG)
    tolerance = 0.01 if len(SCAN_FILES) == 6 else 0.1
    np.testing.assert_allclose(measured, expected, atol=tolerance)
    assert np.all(np.diff(expected) < 0)


@needs_scans
def test_keep_fraction_per_preset_on_real_scans(capsys: pytest.CaptureFixture[str]) -> None:
    """Fraction of points kept as distinct pixels, per preset, on every real KITTI scan (printed)."""
    table = {name: [rm.keep_fraction(_scan(p), spec) for p in SCAN_FILES] for name, spec in rm.PRESETS.items()}
    with capsys.disabled():
        print("\nkeep fraction per preset on", [p.name for p in SCAN_FILES])
        for name, values in table.items():
            print(f"  {name:18s} " + " ".join(f"{v:.4f}" for v in values))
    for name, values in table.items():
        low, high = EXPECTED_KEEP[name]
        assert all(low <= v <= high for v in values), (name, values)
    assert table["kitti-hdl64-ring"][0] >= 0.95
    assert min(table["kitti-hdl64-ring-2176"]) >= 0.99
    assert table["paper-120x1024"][0] == pytest.approx(0.47, abs=0.01)
    assert table["kitti-hdl64"][0] == pytest.approx(0.79, abs=0.01)


def _winners(xyz: np.ndarray, spec: RangeMapSpec) -> tuple[np.ndarray, np.ndarray]:
    """Points that won their pixel, in row-major pixel order, and their flat pixel index."""
    flat, rng = rm.pixel_indices(xyz, spec)
    keep = flat < spec.height * spec.width
    idx = np.flatnonzero(keep)
    order = np.lexsort((-rng[idx], flat[idx]))
    idx, pix = idx[order], flat[idx][order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    return xyz[idx[first], :3], pix[first]


@needs_scans
@pytest.mark.parametrize("name", ["paper-120x1024", "kitti-hdl64", "nuscenes-hdl32", "tiny-32x512"])
def test_round_trip_error_bounded_by_bin_size(name: str) -> None:
    spec = rm.get_preset(name)
    xyz = _scan(SCAN_FILES[0])
    range_map, mask = rm.project(xyz, spec)
    back = rm.unproject(range_map, mask, spec)
    winners, _ = _winners(xyz, spec)
    assert back.shape == winners.shape
    rng = np.linalg.norm(winners, axis=1)
    half_diag = math.hypot(math.radians(spec.elev_bin_deg) / 2, math.radians(spec.azim_bin_deg) / 2)
    err = np.linalg.norm(back - winners, axis=1)
    assert np.all(err <= rng * half_diag * 1.001 + 1e-4)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), rng, rtol=1e-5)


@needs_scans
def test_ring_round_trip_on_real_scan(capsys: pytest.CaptureFixture[str]) -> None:
    """Ring mode: azimuth within (0.5 + max shift) bins exactly; elevation error = ring spread (reported)."""
    spec = rm.get_preset("kitti-hdl64-ring")
    xyz = _scan(SCAN_FILES[0])
    range_map, mask = rm.project(xyz, spec)
    back = rm.unproject(range_map, mask, spec).astype(np.float64)
    winners, _ = _winners(xyz, spec)
    winners = winners.astype(np.float64)
    assert back.shape == winners.shape
    rng = np.linalg.norm(winners, axis=1)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), rng, rtol=1e-5)
    d_az = np.angle(np.exp(1j * (np.arctan2(back[:, 1], back[:, 0]) - np.arctan2(winners[:, 1], winners[:, 0]))))
    assert np.abs(d_az).max() <= math.radians(spec.azim_bin_deg) * (0.5 + spec.ring_max_shift) + 1e-5
    d_el = np.degrees(np.abs(np.arcsin(back[:, 2] / rng) - np.arcsin(winners[:, 2] / rng)))
    err = np.linalg.norm(back - winners, axis=1)
    with capsys.disabled():
        print(
            f"\nring round trip: |d elev| deg median {np.median(d_el):.3f} p95 {np.percentile(d_el, 95):.3f}; "
            f"error m median {np.median(err):.3f} p95 {np.percentile(err, 95):.3f}"
        )
    assert np.median(d_el) < 0.3 and np.percentile(d_el, 95) < 1.5


def test_ring_assignment_moves_collisions_to_free_neighbours() -> None:
    """Three points of ring 0 aimed at one column: with max shift 1 they take c-1, c, c+1."""
    spec = RangeMapSpec(
        name="r", height=2, width=16, elev_min_deg=-10, elev_max_deg=10, mode="ring",
        row_elevations_deg=(1.0, -1.0), ring_max_shift=1,
    )
    centre = spec.col_azimuths()[8]
    bin_rad = 2 * math.pi / 16
    pts = np.stack([_point(r, 0.0, centre + d * bin_rad) for r, d in ((5, 0.2), (6, 0.0), (7, -0.2), (8, 0.1))])
    flat, _ = rm.pixel_indices(pts, spec, np.zeros(4, np.int64))
    kept = np.sort(flat[flat < 32])
    assert kept.tolist() == [7, 8, 9]
    assert 32 in flat.tolist() and flat[0] == 32  # the nearest point (5 m) is the one dropped
    plain = spec.model_copy(update={"ring_max_shift": 0})
    range_map, mask = rm.project(pts, plain, np.zeros(4, np.int64))
    assert mask.sum() == 1 and range_map[0, 8] == pytest.approx(8.0, rel=1e-6)


@pytest.mark.parametrize("seed", range(30))
def test_ring_assignment_keeps_the_most_points_possible(seed: int) -> None:
    """Against a maximum bipartite matching of points to the columns within max shift of their target."""
    rng = np.random.default_rng(seed)
    width, shift, count = 12, int(rng.integers(1, 3)), int(rng.integers(1, 16))
    target = rng.integers(0, width, count)
    ranges = rng.random(count).astype(np.float32) + 1.0
    flat = _assign_one_ring(target, ranges, width, shift)
    kept = flat < width
    graph = np.zeros((count, width))
    for i, t in enumerate(target):
        graph[i, max(0, t - shift) : min(width, t + shift + 1)] = 1
    best = int((maximum_bipartite_matching(csr_matrix(graph), perm_type="column") >= 0).sum())
    assert kept.sum() == best
    assert len(set(flat[kept].tolist())) == kept.sum()  # distinct columns
    assert np.all(np.abs(flat[kept] - target[kept]) <= shift)
    order = np.lexsort((-ranges, target))
    assert np.all(np.diff(flat[order][kept[order]]) > 0)  # target order kept (farthest first within a column)


def _assign_one_ring(target: np.ndarray, ranges: np.ndarray, width: int, shift: int) -> np.ndarray:
    """Columns `rm._assign_rings` gives points of one ring aimed at `target` (width = dropped)."""
    assigned = np.empty(len(target), np.int64)
    image = np.empty(width + 1, np.float32)
    starts = np.array([0, len(target)], np.int64)
    rm._assign_rings(target.astype(np.int32), ranges, np.zeros(0, np.int32), starts, width, shift, image, assigned)
    kept = assigned < width
    np.testing.assert_array_equal(image[assigned[kept]], ranges[kept])  # each kept point's range in its pixel
    assert np.count_nonzero(image[:width]) == kept.sum()
    return assigned


@needs_scans
def test_ring_projection_with_given_rings_in_any_order() -> None:
    """Rings recovered in the pass, given in scan order, or given for shuffled points: the same range map."""
    spec = rm.get_preset("kitti-hdl64-ring")
    xyz = _scan(SCAN_FILES[0])
    rings = rm.ring_indices(xyz)
    recovered, mask = rm.project(xyz, spec)
    np.testing.assert_array_equal(rm.project(xyz, spec, rings)[0], recovered)
    shuffle = np.random.default_rng(0).permutation(len(xyz))
    np.testing.assert_array_equal(rm.project(xyz[shuffle], spec, rings[shuffle])[0], recovered)
    flat, rng = rm.pixel_indices(xyz[shuffle], spec, rings[shuffle])
    kept = flat < spec.height * spec.width
    assert kept.sum() == mask.sum() and len(np.unique(flat[kept])) == kept.sum()
    np.testing.assert_array_equal(recovered.reshape(-1)[flat[kept]], rng[kept])
    beyond = rings.copy()
    beyond[rings == 63] = 64  # rings outside [0, H) are dropped, the others are unchanged
    beyond[rings == 0] = -1
    partial, _ = rm.project(xyz, spec, beyond)
    np.testing.assert_array_equal(partial[1:63], recovered[1:63])
    assert not partial[0].any() and not partial[63].any()


def test_unproject_torch_matches_numpy_and_is_differentiable() -> None:
    spec = rm.get_preset("tiny-32x512")
    rng = np.random.default_rng(3)
    maps = rng.uniform(1, 50, (2, 32, 512)).astype(np.float32)
    maps[:, ::3] = 0
    tensor = torch.tensor(maps, requires_grad=True)
    pts = rm.unproject_torch(tensor, spec)
    assert pts.shape == (2, 32, 512, 3)
    occupied = maps > 0
    np.testing.assert_allclose(pts[0][torch.from_numpy(occupied[0])].detach().numpy(), rm.unproject(maps[0], None, spec), rtol=1e-6)
    pts.norm(dim=-1).sum().backward()  # |range * unit ray| = range, so d/d range = 1 where range > 0
    np.testing.assert_allclose(tensor.grad.numpy()[occupied], 1.0, atol=1e-5)
    with pytest.raises(InputError):
        rm.unproject_torch(torch.zeros(1, 4, 4), spec)


def test_atan_coefficients_are_the_fit():
    """The projection's arctangent polynomial is the Lawson fit it says it is (kept as numbers to spare every
    process the fit at import), equal in the float32 the kernel uses, and within 4e-8 rad of atan on [0, 1]."""
    fitted = rm.fit_atan_coefficients()
    assert np.array_equal(np.float32(fitted), np.float32(rm.ATAN_COEFFICIENTS))
    np.testing.assert_allclose(fitted, rm.ATAN_COEFFICIENTS, rtol=1e-9, atol=1e-12)
    q = np.linspace(0.0, 1.0, 100001)
    polynomial = q * np.polyval(np.asarray(rm.ATAN_COEFFICIENTS)[::-1], q * q)
    assert np.abs(polynomial - np.arctan(q)).max() < 4e-8
