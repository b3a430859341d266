"""Full-resolution kernels against plain NumPy oracles (issue 5).

Each fast kernel is compared cell by cell with its obviously correct, slow version in
``lunarhda.planes.reference``: sliding-window least-squares planes and outliers with a
per-window ``eigh`` / ``lstsq``, the per-window LMedS and the concentration steps with
``np.partition`` and ``eigh``, the tile consensus window by window.
"""
from dataclasses import replace

import numpy as np
import pytest

from hypothesis import given, settings
from hypothesis import strategies as st

from lunarhda.core import consensus as C
from lunarhda.core import fastplanes as F
from lunarhda.footprint import Footprint
from lunarhda.planes import FastOptions, PlaneFitConfig, fit_planes, robust_blocks
from lunarhda.planes import reference as R
from lunarhda.terrain import Dem, add_mesa, add_rocks, plane

G = np.array([0.0, 0.0, -1.0])


def _rough_map(seed, shape=(34, 30), holes=0.05):
    rng = np.random.default_rng(seed)
    z = 0.05 * rng.standard_normal(shape).cumsum(axis=0) + 0.01 * rng.standard_normal(shape)
    z[rng.random(shape) < 0.04] += 0.6                      # rocks
    z[rng.random(shape) < holes] = np.nan                     # shadows
    return z


@pytest.mark.kernels
@pytest.mark.parametrize("seed,hw", [(0, 3), (1, 5)])
def test_box_planes_match_per_window_eigh(seed, hw):
    s = 0.2
    for rows in (30, 70):                    # one chunk of rows (32 each), and three
        Z = _rough_map(seed, (rows, 30))
        exclude = np.random.default_rng(seed + 9).random(Z.shape) < 0.05
        got = F.box_planes(Z, s, hw, 4, G, exclude, 0.3)
        ref = R.box_planes_reference(Z, s, hw, 4, G, exclude)
        normal, z_s, slope, dev, rms, nk, nu, status = got
        np.testing.assert_array_equal(status, ref[7])
        assert (status == 0).sum() == np.isfinite(Z).sum()     # every known cell fitted
        assert np.isnan(slope[status == 1]).all()
        np.testing.assert_array_equal(nk, ref[5])
        np.testing.assert_array_equal(nu, ref[6])
        np.testing.assert_allclose(normal, ref[0], atol=1e-9, equal_nan=True)
        # rel: a few windows (holes, excluded cells) are nearly vertical planes, whose
        # height at the cell is ill-conditioned
        np.testing.assert_allclose(z_s, ref[1], atol=1e-9, rtol=1e-9, equal_nan=True)
        np.testing.assert_allclose(dev, ref[3], atol=1e-9, rtol=1e-9, equal_nan=True)
        np.testing.assert_allclose(rms, ref[4], atol=1e-9, equal_nan=True)
        np.testing.assert_allclose(slope, ref[2], atol=1e-9, equal_nan=True)
        light = F.box_planes(Z, s, hw, 4, G, exclude, 0.3, False)
        np.testing.assert_array_equal(light[0], normal)
        np.testing.assert_array_equal(light[1], z_s)
        assert np.isnan(light[2]).all() and np.isnan(light[4]).all()


@pytest.mark.kernels
@pytest.mark.parametrize("holes,excluded", [(0.0, 0.0), (0.05, 0.05)])
def test_box_outliers_apply_eq10_rule_to_each_cells_own_vertical_fit(holes, excluded):
    Z = _rough_map(3, holes=holes)
    s, hw, cutoff, floor = 0.2, 4, 2.5, 1e-3
    exclude = np.random.default_rng(4).random(Z.shape) < excluded
    out = F.box_outliers(Z, s, hw, 4, exclude, cutoff, floor, 0.0)
    np.testing.assert_array_equal(out, R.box_outliers_reference(Z, hw, 4, exclude, cutoff, floor))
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
    ref_n, ref_slope, ref_rough, ref_in = R.consensus_reference(
        Z, s, hw, q, tile, stride, sel_stride, robust, blocks, scale_form, 2.5, 4, G, half,
        z_half, normal, z_s)
    n_out, zs_out = normal.copy(), z_s.copy()
    slope = np.full(Z.shape, np.nan)
    rough = np.full(Z.shape, np.nan)
    n_in = np.zeros(Z.shape, np.int32)
    tau = np.full(blocks.shape[0], np.nan)
    # row0, col0 given as fit_planes_fast gives them: one compiled signature for both
    C.consensus_planes(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, scale_form, 2.5, 4,
                       G, half, z_half, n_out, zs_out, slope, rough, n_in, tau, 0, 0)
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
    ref = R.consensus_reference(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, 0, 2.5, 4,
                                G, half, z_half, normal, z_s)
    n_out, zs_out = normal.copy(), z_s.copy()
    slope = np.full(Z.shape, np.nan)
    rough = np.full(Z.shape, np.nan)
    n_in = np.zeros(Z.shape, np.int32)
    C.consensus_planes(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, 0, 2.5, 4, G, half,
                       z_half, n_out, zs_out, slope, rough, n_in, np.full(len(blocks), np.nan), 0, 0)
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


def _two_faces():
    """Two planes meeting along x = 3 m: 0 deg on the left, 20 deg on the right (5 mm noise)."""
    s = 0.1
    x = np.arange(60) * s
    z = np.where(x < 3.0, 0.0, (x - 3.0) * np.tan(np.deg2rad(20.0)))
    return Dem(np.tile(z, (40, 1)) + np.random.default_rng(0).normal(0, 0.005, (40, 60)), s)


# the windows (21 cells wide) of columns 23-29 are 52-86 % flat, of 31-38 52-90 % slanted;
# the per-window LMedS (eq. 8's four triples, one refit) is within 0.5 deg from 57 % on
@pytest.mark.parametrize("robust,left,right", [("consensus", slice(23, 30), slice(31, 39)),
                                               ("window", slice(23, 29), slice(32, 39))])
def test_both_robust_steps_run_and_find_each_face_of_a_slope_break(robust, left, right):
    # Windows mostly on one face must get that face's slope, as LMedS gives, not the
    # blend that least squares gives: only a robust kernel that ran can do that.
    dem = _two_faces()
    cfg = PlaneFitConfig(footprint=Footprint(2.0), method="fast", fast=FastOptions(robust=robust))
    f = fit_planes(dem, cfg, rng=0)
    ls = fit_planes(dem, replace(cfg, fast=replace(cfg.fast, planarity_deg=90.0)), rng=0)
    assert not ls.robust_mask.any()                       # least squares everywhere
    rows = slice(12, 28)
    assert f.robust_mask[rows, left].all() and f.robust_mask[rows, right].all()
    assert np.abs(f.slope_deg[rows, left]).max() < 0.5
    assert np.abs(f.slope_deg[rows, right] - 20.0).max() < 0.5
    # least squares blends the faces (1.5 to 19 deg there)
    assert np.abs(ls.slope_deg[rows, left]).max() > 5.0
    assert np.abs(ls.slope_deg[rows, right] - 20.0).max() > 5.0
    # the robust step changed its own windows and no other
    keep = ~f.robust_mask
    np.testing.assert_array_equal(f.slope_rad[keep], ls.slope_rad[keep])
    np.testing.assert_array_equal(f.n_inliers[keep], ls.n_inliers[keep])


def test_fast_options_are_validated():
    with pytest.raises(ValueError, match="fast robust"):
        FastOptions(robust="ransac")
    with pytest.raises(ValueError, match="fast tile"):
        FastOptions(tile=1)
    with pytest.raises(ValueError, match="fast planarity_deg"):
        FastOptions(planarity_deg=0.0)
    with pytest.raises(TypeError, match="fast full_refine"):
        FastOptions(full_refine="yes")


def _robust_case(seed, hw=4):
    """A mesa edge with rocks and holes, its least-squares planes and a set of cells."""
    # contiguous, as the maps fit_planes passes (a strided view would make numba compile
    # every kernel of these tests a second time, for layout 'A'; the values are the same)
    Z = np.ascontiguousarray(_slant_map(seed)[:30, :28])
    s, q = 0.1, max(1, hw // 2)
    exclude = np.zeros(Z.shape, bool)
    normal, z_s, slope, dev, _, _, n_used, status = F.box_planes(Z, s, hw, 8, G, exclude, 0.0)
    half, z_half = F.box_planes(Z, s, q, 3, G, exclude, 0.0, False)[:2]
    pick = (status == 0) & (np.random.default_rng(seed).random(Z.shape) < 0.25)
    rr, cc = (a.astype(np.int64) for a in np.nonzero(pick))
    n_in = np.where(status == 0, n_used, 0).astype(np.int32)
    return Z, s, q, normal, z_s, slope, dev, n_in, status, half, z_half, rr, cc


# min_points >= 6: with five points or fewer the median residual of a plane through three
# of them is zero, and which of those tied planes wins is float round-off
@pytest.mark.kernels
@pytest.mark.parametrize("stride,full_refine,scale_form,steps,min_points",
                         [(1, False, 0, 1, 6), (2, True, 0, 3, 6), (2, False, 1, 2, 6),
                          (3, True, 0, 1, 6), (2, True, 0, 1, 20)])
def test_lmeds_robust_matches_per_window_reference(stride, full_refine, scale_form, steps,
                                                   min_points):
    hw, t, key = 4, 4, 12345
    Z, s, q, normal, z_s, slope, dev, n_in, status, half, z_half, rr, cc = _robust_case(stride + steps)
    args = (Z, s, hw, stride, rr, cc, t, 10 * t, key, scale_form, 2.5, min_points, G, steps,
            full_refine, half, z_half, q)
    ref = R.lmeds_robust_reference(*args, normal, z_s, slope, dev, n_in, status)
    got = [a.copy() for a in (normal, z_s, slope, dev, n_in, status)]
    # the map is this array (the defaults id_row0 = id_col0 = 0, id_cols = cols), given as
    # fit_planes_fast gives them: one compiled signature for both
    F.lmeds_robust(*args, *got, 0, 0, Z.shape[1])
    np.testing.assert_array_equal(got[5], ref[5])
    done = ref[5][rr, cc] == 0
    assert done.sum() > 20
    if min_points > 6:            # 5 x 5 sub-grids at the edge and holes hold fewer points
        assert (ref[5][rr, cc] == 2).sum() > 5
    np.testing.assert_array_equal(got[4], ref[4])
    for g, e in zip(got[:4], ref[:4]):
        np.testing.assert_allclose(g, e, atol=1e-9, equal_nan=True)
    # the robust fit moved planes off least squares (the mesa edge), so it was not a no-op
    assert (np.abs(got[2] - slope)[rr, cc] > np.deg2rad(1.0)).any()


@pytest.mark.kernels
@pytest.mark.parametrize("stride,full_refine,scale_form,steps",
                         [(1, False, 0, 1), (1, True, 0, 4), (2, True, 0, 3), (2, False, 1, 2)])
def test_concentrate_matches_per_window_reference(stride, full_refine, scale_form, steps):
    hw, t = 4, 4
    Z, s, q, normal, z_s, slope, dev, n_in, status, half, z_half, rr, cc = _robust_case(7 + steps)
    args = (Z, s, hw, stride, rr, cc, t, scale_form, 2.5, steps, full_refine, G)
    ref = R.concentrate_reference(*args, normal, z_s, slope, dev, n_in)
    got = [a.copy() for a in (normal, z_s, slope, dev, n_in)]
    F.concentrate(*args, *got)
    np.testing.assert_array_equal(got[4], ref[4])
    for g, e in zip(got[:4], ref[:4]):
        np.testing.assert_allclose(g, e, atol=1e-9, equal_nan=True)
    # inlier selection dropped the points across the edge and the rocks somewhere
    assert (got[4][rr, cc] < n_in[rr, cc]).any()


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
    cfg = PlaneFitConfig(footprint=Footprint(1.5), method="fast", fast=FastOptions(tile=8))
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
    sp = fit_planes(Dem(z, 0.1), PlaneFitConfig(footprint=Footprint(2.0), method="fast"), rng=0)
    assert not sp.fitted.any() and np.isnan(sp.slope_rad).all()
    assert (sp.status[np.isnan(z)] == 1).all()
