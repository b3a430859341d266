"""LMedS smooth planes: known answers, outliers, invariances, the reference oracle."""
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from lunarhda.footprint import Footprint
from lunarhda.planes import (STATUS, FastOptions, PlaneFitConfig, fit_planes, fit_planes_reference,
                             n_trials_for)
from lunarhda.terrain import Dem, add_rocks, plane


def test_eq8_trials_table31():
    # ln(1 - 0.99) / ln(1 - 0.9^3) = -4.6052 / -1.3056 = 3.527 -> 4
    assert n_trials_for(0.99, 0.1) == 4
    # o = 0.3: 1 - 0.7^3 = 0.657, ln 0.01 / ln 0.657 = 10.94 -> 11
    assert n_trials_for(0.99, 0.3) == 11
    assert n_trials_for(0.99, 0.0) == 1


@pytest.mark.kernels
@pytest.mark.parametrize("slope_deg,aspect", [(0.0, 0.0), (3.0, 0.4), (12.0, 2.0), (35.0, -1.0)])
def test_tilted_plane_gives_its_slope(slope_deg, aspect):
    dem = plane((25, 25), 0.5, slope_rad=np.deg2rad(slope_deg), aspect_rad=aspect, z0_m=7.0)
    sp = fit_planes(dem, PlaneFitConfig(footprint=Footprint(3.0)), rng=0)
    ok = sp.fitted
    assert ok.sum() > 400
    assert np.abs(sp.slope_deg[ok] - slope_deg).max() < 0.1
    assert np.nanmax(sp.roughness_m) < 1e-9


@pytest.mark.kernels
def test_lmeds_rejects_planted_outliers_least_squares_cannot():
    # 7 x 7 window of a 10 deg plane; 30 % of the cells lifted by 1 m (a rock field)
    rng = np.random.default_rng(1)
    dem = plane((7, 7), 1.0, slope_rad=np.deg2rad(10.0), z0_m=0.0)
    z = dem.z_m.copy()
    idx = rng.choice(49, size=14, replace=False)
    idx = idx[idx != 24]                      # keep the centre cell on the plane
    z.ravel()[idx] += 1.0
    dem = dem.with_z(z)
    cfg = PlaneFitConfig(footprint=Footprint(6.0), n_trials=200)   # 7 x 7 cells
    sp = fit_planes(dem, cfg, rng=2)
    assert sp.slope_deg[3, 3] == pytest.approx(10.0, abs=0.01)
    assert sp.roughness_m[3, 3] < 1e-6
    assert sp.n_inliers[3, 3] == 49 - idx.size
    # ordinary least squares over the same window is pulled off by the outliers
    X, Y = np.meshgrid(np.arange(7.0), np.arange(7.0))
    A = np.column_stack([X.ravel(), Y.ravel(), np.ones(49)])
    coef, *_ = np.linalg.lstsq(A, z.ravel(), rcond=None)
    ls_slope = np.rad2deg(np.arctan(np.hypot(*coef[:2])))
    ls_rough = abs(z[3, 3] - (coef[0] * 3 + coef[1] * 3 + coef[2]))
    assert abs(ls_slope - 10.0) > 0.3 or ls_rough > 0.1


@pytest.mark.kernels
def test_rock_on_flat_plane_is_rough_and_surroundings_are_not():
    dem = plane((41, 41), 0.25, z0_m=1.0)
    dem = add_rocks(dem, np.array([[5.0, 5.0]]), np.array([1.0]), np.array([0.6]))
    sp = fit_planes(dem, PlaneFitConfig(footprint=Footprint(3.0)), rng=0)
    r = sp.roughness_m
    assert r[20, 20] == pytest.approx(0.6, abs=1e-9)      # rock top, 0.6 m above the plane
    far = np.ones_like(r, bool)
    far[12:29, 12:29] = False                              # 2 m around the rock
    assert np.nanmax(r[far]) < 1e-9
    assert np.nanmax(sp.slope_deg[far]) < 1e-6


@pytest.mark.kernels
def test_fast_kernel_matches_reference_on_rough_terrain_with_holes():
    rng = np.random.default_rng(5)
    z = 0.3 * rng.standard_normal((22, 26)).cumsum(axis=0) / 5
    z[rng.random(z.shape) < 0.05] += 1.0
    z[rng.random(z.shape) < 0.04] = np.nan
    dem = Dem(z, 0.5, (3.0, -2.0))
    for cfg in (PlaneFitConfig(footprint=Footprint(2.5)),
                PlaneFitConfig(footprint=Footprint(2.5, "disk"), scale="thesis",
                               roughness="footprint_max")):
        fast = fit_planes(dem, cfg, rng=11)
        ref = fit_planes_reference(dem, cfg, rng=11)
        np.testing.assert_array_equal(fast.status, ref.status)
        np.testing.assert_array_equal(fast.n_points, ref.n_points)
        np.testing.assert_array_equal(fast.n_inliers, ref.n_inliers)
        np.testing.assert_allclose(fast.slope_rad, ref.slope_rad, atol=1e-9, equal_nan=True)
        np.testing.assert_allclose(fast.roughness_m, ref.roughness_m, atol=1e-9, equal_nan=True)
        assert (fast.status == STATUS["unknown_centre"]).sum() == np.isnan(z).sum()


def test_same_seed_same_fit_different_seed_different_triples():
    rng = np.random.default_rng(0)
    dem = Dem(rng.normal(0, 0.1, (20, 20)), 0.5)
    a = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0)), rng=3)
    b = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0)), rng=3)
    c = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0)), rng=4)
    np.testing.assert_array_equal(a.slope_rad, b.slope_rad)
    assert not np.array_equal(a.slope_rad, c.slope_rad)


@pytest.mark.kernels
def test_degenerate_and_sparse_windows_are_marked_not_raised():
    z = np.full((9, 9), np.nan)
    z[4, :] = 1.0                             # one row of cells: every triple collinear
    sp = fit_planes(Dem(z, 1.0), PlaneFitConfig(footprint=Footprint(4.0), min_points=4), rng=0)
    assert (sp.status[4, 1:-1] == STATUS["degenerate"]).all()   # edges: 3 points, too few
    assert np.isnan(sp.slope_rad[4]).all()
    z2 = np.full((9, 9), np.nan)
    z2[4, 4] = 1.0
    sp2 = fit_planes(Dem(z2, 1.0), PlaneFitConfig(footprint=Footprint(2.0)), rng=0)
    assert sp2.status[4, 4] == STATUS["too_few_points"]


def test_config_validation_names_the_parameter():
    with pytest.raises(ValueError, match="scale"):
        PlaneFitConfig(scale="huber")
    with pytest.raises(TypeError, match="footprint must be a Footprint"):
        PlaneFitConfig(footprint=5.0)
    with pytest.raises(ValueError, match="n_trials must be > 3"):
        PlaneFitConfig(scale="thesis", n_trials=3)
    with pytest.raises(ValueError, match="larger than the"):
        fit_planes(Dem(np.zeros((5, 5)), 1.0), PlaneFitConfig(footprint=Footprint(10.0)))
    with pytest.raises(TypeError, match="dem"):
        fit_planes(np.zeros((5, 5)))


_terrain = st.integers(0, 2 ** 31).map(lambda s: np.random.default_rng(s))


def _rough_dem(rng, shift=(0.0, 0.0)):
    z = np.cumsum(rng.normal(0, 0.05, (16, 16)), axis=1) + 0.3 * (rng.random((16, 16)) < 0.05)
    return Dem(z, 0.5, shift)


@given(_terrain, st.floats(-1e3, 1e3), st.floats(-1e4, 1e4), st.floats(-1e4, 1e4))
def test_slope_and_roughness_invariant_to_z_offset_and_xy_shift(rng, dz, dx, dy):
    dem = _rough_dem(rng)
    moved = Dem(dem.z_m + dz, dem.cell_size_m, (dx, dy))
    cfg = PlaneFitConfig(footprint=Footprint(2.0))
    a = fit_planes(dem, cfg, rng=7)
    b = fit_planes(moved, cfg, rng=7)
    np.testing.assert_allclose(a.slope_rad, b.slope_rad, atol=1e-7, equal_nan=True)
    np.testing.assert_allclose(a.roughness_m, b.roughness_m, atol=1e-7, equal_nan=True)
    np.testing.assert_allclose(a.z_smooth_m + dz, b.z_smooth_m, atol=1e-7, equal_nan=True)


@given(st.floats(0.0, 40.0), st.floats(-np.pi, np.pi), st.floats(-5.0, 5.0))
def test_plane_fit_follows_rigid_rotation_of_the_plane(slope_deg, aspect, z0):
    # rotating a plane about the vertical axis changes its aspect, never its slope
    dem = plane((12, 12), 0.5, slope_rad=np.deg2rad(slope_deg), aspect_rad=aspect, z0_m=z0)
    sp = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0)), rng=1)
    ok = sp.fitted
    assert np.abs(sp.slope_deg[ok] - slope_deg).max() < 1e-6
    n = sp.normal[ok]
    expect = np.array([-np.sin(np.deg2rad(slope_deg)) * np.cos(aspect),
                       -np.sin(np.deg2rad(slope_deg)) * np.sin(aspect),
                       np.cos(np.deg2rad(slope_deg))])
    assert np.abs(n - expect).max() < 1e-6


def test_result_does_not_depend_on_thread_count():
    import numba

    rng = np.random.default_rng(9)
    dem = Dem(rng.normal(0, 0.2, (40, 40)), 0.5)
    n0 = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0)), rng=5)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0)), rng=5)
    finally:
        numba.set_num_threads(n0)
    np.testing.assert_array_equal(one.slope_rad, many.slope_rad)
    np.testing.assert_array_equal(one.n_inliers, many.n_inliers)


# ----------------------------------------------------------------- the fast method

@pytest.mark.kernels
def test_fast_equals_least_squares_on_a_noise_free_plane():
    dem = plane((60, 60), 0.1, slope_rad=np.deg2rad(7.0), aspect_rad=0.7, z0_m=2.0)
    sp = fit_planes(dem, PlaneFitConfig(footprint=Footprint(2.0), method="fast"), rng=0)
    ok = sp.fitted
    assert ok[10:-10, 10:-10].all()          # corners hold fewer than half a window
    assert np.abs(sp.slope_deg[ok] - 7.0).max() < 1e-6
    assert np.nanmax(sp.roughness_m) < 1e-9
    assert not sp.robust_mask.any() and not sp.outlier_mask.any()


def test_fast_rejects_rocks_like_lmeds():
    rng = np.random.default_rng(0)
    dem = plane((120, 120), 0.1, slope_rad=np.deg2rad(3.0))
    dem = add_rocks(dem, np.array([[4.0, 4.0], [8.0, 7.0]]), np.array([1.2, 0.8]), np.array([0.5, 0.35]))
    dem = dem.with_z(dem.z_m + rng.normal(0, 0.01, dem.shape))
    cfg = PlaneFitConfig(footprint=Footprint(3.0), refine_steps=10)
    fast = fit_planes(dem, replace(cfg, method="fast"), rng=1)
    exact = fit_planes(dem, cfg, rng=1)
    ok = fast.fitted & exact.fitted
    # the rock tops are outliers; slopes stay at 3 deg and rock roughness is their height
    assert fast.outlier_mask[40, 40] and fast.roughness_m[40, 40] == pytest.approx(0.5, abs=0.05)
    assert np.percentile(np.abs(fast.slope_deg[ok] - 3.0), 99) < 0.5
    assert (np.abs(fast.slope_deg - exact.slope_deg)[ok] < 0.5).mean() > 0.99
    assert ((fast.roughness_m > 0.3) == (exact.roughness_m > 0.3))[ok].mean() > 0.999


@pytest.mark.parametrize("name,refine", [("steep", 1), ("rough", 1), ("lunar-steep", 1),
                                         ("lunar-rough", 1), ("lunar-smooth", 1),
                                         ("steep", 10), ("lunar-rough", 10)])
def test_fast_agrees_with_exact_as_well_as_exact_agrees_with_itself(name, refine):
    # The reference LMedS draws random triples (t = 4 from eq. 8), so with a 5 m footprint
    # at 0.1 m (51 x 51 cells) two seeds of the *exact* method disagree on many cells by
    # more than 0.5 deg (a third to a half with one refit, a few percent with 10
    # concentration steps). The fast method must be at least as close to the exact one
    # as the exact one is to itself, and agree on the hazard class of >= 85 % (one
    # refit: the exact method agrees with itself on 86-93 %) or 90 / 98 % (10 steps).
    from lunarhda.hazards import HazardThresholds
    from lunarhda.scenarios import make_scenario

    sc = make_scenario(name, 0)
    z = sc.dem.z_m[560:680, 600:720] + np.random.default_rng(0).normal(0, 0.02, (120, 120))
    dem = Dem(z, 0.1)
    th = HazardThresholds()
    cfg = PlaneFitConfig(refine_steps=refine)
    a = fit_planes(dem, cfg, rng=1)
    b = fit_planes(dem, cfg, rng=2)
    f = fit_planes(dem, replace(cfg, method="fast"), rng=1)
    ok = a.fitted & b.fitted & f.fitted

    def cls(p):
        return (p.slope_rad > th.slope_rad) * 1 + (p.roughness_m > th.roughness_m) * 2

    def agree(p, q):
        return ((np.abs(p.slope_deg - q.slope_deg) < 0.5)[ok].mean(), (cls(p) == cls(q))[ok].mean())

    s_self, c_self = agree(a, b)
    s_fast, c_fast = agree(a, f)
    assert s_fast >= s_self - 0.01 and c_fast >= c_self - 0.005
    assert c_fast > (0.85 if refine == 1 else 0.90 if name == "steep" else 0.98)


def test_fast_config_validation():
    with pytest.raises(ValueError, match="method"):
        PlaneFitConfig(method="turbo")
    with pytest.raises(ValueError, match="square footprint"):
        PlaneFitConfig(method="fast", footprint=Footprint(5.0, "disk"))
    with pytest.raises(TypeError, match="fast must be FastOptions"):
        PlaneFitConfig(method="fast", fast={"robust": "window"})


def test_record_keeps_the_result_json_field_names():
    # other tools read parameters.lmeds of result.json: the flat names stay
    rec = PlaneFitConfig(footprint=Footprint(3.0, "disk"), fast=FastOptions(tile=8)).to_record()
    assert list(rec) == ["footprint_m", "p_success", "outlier_fraction", "n_trials", "scale",
                         "cutoff", "min_points", "footprint_shape", "roughness", "gravity",
                         "max_draws_factor", "refine_steps", "method", "fast_max_points",
                         "fast_outlier_m", "fast_iterations", "fast_planarity_deg",
                         "fast_full_refine", "fast_robust", "fast_tile", "fast_consensus_points",
                         "method_requested", "method_choice"]   # issue 22: what method="auto" chose
    assert (rec["footprint_m"], rec["footprint_shape"], rec["n_trials"], rec["fast_tile"]) == \
        (3.0, "disk", 4, 8)
    assert rec["gravity"] == [0.0, 0.0, -1.0]
