"""Full-resolution kernels against plain NumPy oracles (issue 5).

Each fast kernel is compared cell by cell with an obviously correct, slow version:
sliding-window least-squares planes with a per-window ``numpy.linalg.eigh``, the
adjugate eigen-solver with ``eigh``, the tile consensus with ``consensus_reference``.
"""
from dataclasses import replace

import numpy as np
import pytest

from hypothesis import given, settings
from hypothesis import strategies as st

from lunarhda.core import consensus as C
from lunarhda.core import fastplanes as F
from lunarhda.planes import PlaneFitConfig, fit_planes, robust_blocks
from lunarhda.terrain import Dem, add_mesa, add_rocks, plane

G = np.array([0.0, 0.0, -1.0])


def _rough_map(seed, shape=(34, 30), holes=0.05):
    rng = np.random.default_rng(seed)
    z = 0.05 * rng.standard_normal(shape).cumsum(axis=0) + 0.01 * rng.standard_normal(shape)
    z[rng.random(shape) < 0.04] += 0.6                      # rocks
    z[rng.random(shape) < holes] = np.nan                     # shadows
    return z


def _window_lstsq(Z, s, hw, exclude, r, c):
    """Orthogonal LS plane of one window with eigh: (normal, z_s, rms, n_known, n_used)."""
    rows, cols = Z.shape
    R, Cc = np.mgrid[max(0, r - hw):min(rows, r + hw + 1), max(0, c - hw):min(cols, c + hw + 1)]
    z = Z[R, Cc]
    known = np.isfinite(z)
    use = known & ~exclude[R, Cc]
    P = np.column_stack([Cc[use] * s, R[use] * s, z[use]])
    cen = P.mean(axis=0)
    w, V = np.linalg.eigh((P - cen).T @ (P - cen) / P.shape[0])
    v = V[:, 0] if V[2, 0] > 0 else -V[:, 0]
    zs = cen[2] - (v[0] * (c * s - cen[0]) + v[1] * (r * s - cen[1])) / v[2]
    return v, zs, np.sqrt(max(w[0], 0.0)), int(known.sum()), int(use.sum())


@pytest.mark.kernels
@pytest.mark.parametrize("seed,hw", [(0, 3), (1, 5)])
def test_box_planes_match_per_window_eigh(seed, hw):
    s = 0.2
    for rows in (30, 70):                    # one chunk of rows (32 each), and three
        Z = _rough_map(seed, (rows, 30))
        exclude = np.random.default_rng(seed + 9).random(Z.shape) < 0.05
        normal, z_s, slope, dev, rms, nk, nu, status = F.box_planes(Z, s, hw, 4, G, exclude, 0.3)
        for r in range(Z.shape[0]):
            for c in range(Z.shape[1]):
                if not np.isfinite(Z[r, c]):
                    assert status[r, c] == 1 and np.isnan(slope[r, c])
                    continue
                v, zs, rm, n_known, n_used = _window_lstsq(Z, s, hw, exclude, r, c)
                assert (nk[r, c], nu[r, c]) == (n_known, n_used)
                assert status[r, c] == 0
                np.testing.assert_allclose(normal[r, c], v, atol=1e-9)
                # rel: a few windows (holes, excluded cells) are nearly vertical planes,
                # whose height at the cell is ill-conditioned
                assert z_s[r, c] == pytest.approx(zs, abs=1e-9, rel=1e-9)
                assert dev[r, c] == pytest.approx(abs(Z[r, c] - zs), abs=1e-9, rel=1e-9)
                assert rms[r, c] == pytest.approx(rm, abs=1e-9)
                assert slope[r, c] == pytest.approx(np.arccos(v[2]), abs=1e-9)
        light = F.box_planes(Z, s, hw, 4, G, exclude, 0.3, False)
        np.testing.assert_array_equal(light[0], normal)
        np.testing.assert_array_equal(light[1], z_s)
        assert np.isnan(light[2]).all() and np.isnan(light[4]).all()


@pytest.mark.kernels
def test_box_outliers_apply_eq10_rule_to_each_cells_own_vertical_fit():
    Z = _rough_map(3, holes=0.0)
    s, hw, cutoff, floor = 0.2, 4, 2.5, 1e-3
    exclude = np.zeros(Z.shape, bool)
    out = F.box_outliers(Z, s, hw, 4, exclude, cutoff, floor, 0.0)
    expect = np.zeros(Z.shape, bool)
    rows, cols = Z.shape
    for r in range(rows):
        for c in range(cols):
            R, Cc = np.mgrid[max(0, r - hw):min(rows, r + hw + 1), max(0, c - hw):min(cols, c + hw + 1)]
            A = np.column_stack([Cc.ravel(), R.ravel(), np.ones(R.size)])
            coef, *_ = np.linalg.lstsq(A, Z[R, Cc].ravel(), rcond=None)
            rm = np.sqrt(np.mean((Z[R, Cc].ravel() - A @ coef) ** 2))
            thr = max(cutoff * (1 + 5 / (R.size - 3)) * rm, floor)
            expect[r, c] = abs(Z[r, c] - coef @ [c, r, 1.0]) > thr
    np.testing.assert_array_equal(out, expect)
    assert out.sum() > 5          # the planted rocks


def test_robust_blocks_cover_every_flagged_cell_without_slivers():
    m = np.zeros((37, 50), bool)
    m[0, 0] = m[36, 49] = m[20, 13] = True
    b = robust_blocks(m, 16)
    assert b.shape == (3, 4)
    sizes_r, sizes_c = b[:, 1] - b[:, 0], b[:, 3] - b[:, 2]
    assert sizes_r.min() >= 12 and sizes_r.max() <= 16 and sizes_c.max() <= 16
    covered = np.zeros_like(m)
    for r0, r1, c0, c1 in b:
        covered[r0:r1, c0:c1] = True
    assert covered[m].all()


def _slant_map(seed):
    """A mesa edge (a slope break) and rocks, 2 cm noise, some holes."""
    rng = np.random.default_rng(seed)
    dem = plane((44, 40), 0.1, slope_rad=np.deg2rad(2.0))
    dem = add_mesa(dem, (2.6, 2.0), (1.0, 3.0), 0.5, np.deg2rad(25.0), 0.3)
    dem = add_rocks(dem, np.array([[1.0, 3.2]]), np.array([0.6]), np.array([0.3]))
    z = dem.z_m + rng.normal(0, 0.02, dem.shape)
    z[rng.random(z.shape) < 0.03] = np.nan
    return z


@pytest.mark.kernels
@pytest.mark.parametrize("stride,sel_stride,scale_form", [(1, 1, 0), (2, 2, 0), (1, 2, 0), (1, 1, 1)])
def test_consensus_kernel_matches_window_by_window_reference(stride, sel_stride, scale_form):
    Z = _slant_map(stride + sel_stride + 3 * scale_form)
    s, hw, q, tile = 0.1, 6, 3, 8
    exclude = np.zeros(Z.shape, bool)
    normal, z_s = F.box_planes(Z, s, hw, 20, G, exclude, 0.0)[:2]
    half, z_half = F.box_planes(Z, s, q, 3, G, exclude, 0.0, False)[:2]
    robust = np.isfinite(normal[:, :, 0]) & (np.random.default_rng(1).random(Z.shape) < 0.6)
    blocks = robust_blocks(robust, tile)
    ref_n, ref_slope, ref_rough, ref_in = C.consensus_reference(
        Z, s, hw, q, tile, stride, sel_stride, robust, blocks, scale_form, 2.5, 4, G, half,
        z_half, normal, z_s)
    n_out, zs_out = normal.copy(), z_s.copy()
    slope = np.full(Z.shape, np.nan)
    rough = np.full(Z.shape, np.nan)
    n_in = np.zeros(Z.shape, np.int32)
    tau = np.full(blocks.shape[0], np.nan)
    C.consensus_planes(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, scale_form, 2.5, 4,
                       G, half, z_half, n_out, zs_out, slope, rough, n_in, tau)
    assert np.isfinite(tau).all() and (tau > 0.02).all()
    done = robust & np.isfinite(ref_slope)
    assert done.sum() > 0.9 * robust.sum()
    np.testing.assert_allclose(n_out[done], ref_n[done], atol=1e-9)
    np.testing.assert_allclose(slope[done], ref_slope[done], atol=1e-9)
    np.testing.assert_allclose(rough[done], ref_rough[done], atol=1e-9)
    np.testing.assert_array_equal(n_in[done], ref_in[done])
    # cells that were not robust keep their least-squares plane
    np.testing.assert_array_equal(n_out[~robust], normal[~robust])


@pytest.mark.kernels
@given(seed=st.integers(0, 2 ** 31), rows=st.integers(9, 26), cols=st.integers(9, 26),
       hw=st.integers(1, 4), tile=st.integers(2, 9), stride=st.integers(1, 2),
       sel=st.integers(1, 2), holes=st.floats(0.0, 0.4))
@settings(max_examples=25, deadline=None)
def test_consensus_kernel_matches_reference_on_random_maps(seed, rows, cols, hw, tile, stride,
                                                           sel, holes):
    # edge blocks, clipped windows, lattices that miss the window edges, many holes
    rng = np.random.default_rng(seed)
    Z = rng.normal(0, 0.05, (rows, cols)) + 0.2 * np.arange(cols) * (rng.random() < 0.5)
    Z[rng.random(Z.shape) < 0.1] += 0.5
    Z[rng.random(Z.shape) < holes] = np.nan
    s, q, sel_stride = 0.1, max(1, hw // 2), stride * sel
    exclude = np.zeros(Z.shape, bool)
    normal, z_s = F.box_planes(Z, s, hw, 4, G, exclude, 0.0)[:2]
    half, z_half = F.box_planes(Z, s, q, 3, G, exclude, 0.0, False)[:2]
    robust = np.isfinite(normal[:, :, 0]) & (rng.random(Z.shape) < 0.7)
    blocks = robust_blocks(robust, tile)
    ref = C.consensus_reference(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, 0, 2.5, 4,
                                G, half, z_half, normal, z_s)
    n_out, zs_out = normal.copy(), z_s.copy()
    slope = np.full(Z.shape, np.nan)
    rough = np.full(Z.shape, np.nan)
    n_in = np.zeros(Z.shape, np.int32)
    C.consensus_planes(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, 0, 2.5, 4, G, half,
                       z_half, n_out, zs_out, slope, rough, n_in, np.full(len(blocks), np.nan))
    # the two may differ on whether a nearly collinear inlier set still defines a plane
    # (eigen-solver round-off): compare where both fitted, and require that to be almost all
    done = np.isfinite(ref[1]) & np.isfinite(slope)
    assert (np.isfinite(ref[1]) != np.isfinite(slope)).sum() <= max(1, 0.02 * robust.sum())
    np.testing.assert_array_equal(n_in[done], ref[3][done])      # the same inliers
    # 3 x 3 windows with four or five inliers can be nearly degenerate planes: the
    # moment sums and the centred eigh then differ in the 6th digit
    # and a near-vertical plane through a line of lattice points has either orientation
    np.testing.assert_allclose(np.abs(np.sum(n_out[done] * ref[0][done], axis=-1)), 1.0, atol=1e-5)
    ok = done & (np.abs(ref[0][:, :, 2]) > 1e-3)
    np.testing.assert_allclose(rough[ok], ref[2][ok], atol=1e-5)


def test_consensus_finds_each_face_of_a_slope_break():
    # two planes meeting along x = 3 m: 0 deg on the left, 20 deg on the right. Windows
    # mostly on one face must get that face's slope, as LMedS gives, not the blend that
    # least squares gives.
    s = 0.1
    x = np.arange(60) * s
    z = np.where(x < 3.0, 0.0, (x - 3.0) * np.tan(np.deg2rad(20.0)))
    Z = np.tile(z, (40, 1)) + np.random.default_rng(0).normal(0, 0.005, (40, 60))
    dem = Dem(Z, s)
    cfg = PlaneFitConfig(footprint_m=2.0, method="fast")
    f = fit_planes(dem, cfg, rng=0)
    ls = fit_planes(dem, replace(cfg, fast_planarity_deg=90.0), rng=0)   # no robust windows
    rows = slice(12, 28)
    # the windows (21 cells wide) of columns 23-29 are 52-86 % flat, of 31-38 52-90 % slanted
    left, right = slice(23, 30), slice(31, 39)
    assert f.robust_mask[rows, left].all() and f.robust_mask[rows, right].all()
    assert np.abs(f.slope_deg[rows, left]).max() < 0.5
    assert np.abs(f.slope_deg[rows, right] - 20.0).max() < 0.5
    # least squares blends the faces (1.5 to 19 deg there)
    assert np.abs(ls.slope_deg[rows, left]).max() > 5.0
    assert np.abs(ls.slope_deg[rows, right] - 20.0).max() > 5.0


def test_window_and_consensus_are_both_available_and_validated():
    with pytest.raises(ValueError, match="fast_robust"):
        PlaneFitConfig(method="fast", fast_robust="ransac")
    with pytest.raises(ValueError, match="fast_tile"):
        PlaneFitConfig(method="fast", fast_tile=1)
    dem = plane((40, 40), 0.1, slope_rad=0.05)
    for rob in ("window", "consensus"):
        sp = fit_planes(dem, PlaneFitConfig(footprint_m=1.0, method="fast", fast_robust=rob), 0)
        assert np.nanmax(np.abs(sp.slope_rad - 0.05)) < 1e-9


@pytest.mark.kernels
@pytest.mark.parametrize("shape,density", [((1, 9), 0.3), ((37, 23), 0.02), ((40, 41), 0.5),
                                           ((16, 16), 0.004)])
def test_distance_transform_matches_scipy(shape, density):
    from scipy import ndimage

    from lunarhda.core.distance import squared_distance_cells

    rng = np.random.default_rng(int(density * 1000))
    m = rng.random(shape) < density
    m.flat[rng.integers(m.size)] = True
    got = np.sqrt(squared_distance_cells(m))
    np.testing.assert_allclose(got, ndimage.distance_transform_edt(~m), atol=1e-12)


def test_fast_planes_do_not_depend_on_the_number_of_threads():
    import numba

    z = _slant_map(7)
    z = np.pad(z, 20, mode="reflect")
    dem = Dem(z, 0.1)
    cfg = PlaneFitConfig(footprint_m=1.5, method="fast", fast_tile=8)
    n0 = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a = fit_planes(dem, cfg, rng=0)
    finally:
        numba.set_num_threads(n0)
    b = fit_planes(dem, cfg, rng=0)
    assert a.robust_mask.any()
    np.testing.assert_array_equal(a.slope_rad, b.slope_rad)
    np.testing.assert_array_equal(a.roughness_m, b.roughness_m)
    np.testing.assert_array_equal(a.status, b.status)


def test_fast_planes_on_an_unmeasured_map_mark_every_cell_unknown():
    z = np.full((30, 30), np.nan)
    z[5:8, 5:8] = 1.0                          # a few cells, too few for any window
    sp = fit_planes(Dem(z, 0.1), PlaneFitConfig(footprint_m=2.0, method="fast"), rng=0)
    assert not sp.fitted.any() and np.isnan(sp.slope_rad).all()
    assert (sp.status[np.isnan(z)] == 1).all()
