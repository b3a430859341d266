"""P(safe) knows what the sensor cannot see (issue 21): the unresolved-rock factor, the
footprint-rule factor, the second sensor model and the point-cloud path."""
import math

import numpy as np
import pytest

from lunarhda.footprint import Footprint
from lunarhda.footrule import footprint_rule_probability
from lunarhda.hazards import HazardThresholds
from lunarhda.lander import LANDER_PRESETS
from lunarhda.unresolved import (D_PLANT, RockModel, critical_areas, gr_density, local_posterior_reference,
                                 parse_rock_abundance, planted_detectability)


# ---------------------------------------------------------------- footprint rule

@pytest.mark.kernels
def test_footprint_rule_by_hand():
    # a level plane with one bump: the plane of the window's nodes is lifted by bump/K
    z = np.zeros((21, 21))
    z[10, 10] = 0.29
    s, sig = 0.5, 0.02
    res = footprint_rule_probability(z, np.full(z.shape, sig), s, Footprint(5.0), HazardThresholds())
    K = 11 * 11
    dev = 0.29 * (1 - 1 / K)
    from scipy.stats import norm

    want = norm.cdf((0.3 - dev) / sig) - norm.cdf((-0.3 - dev) / sig)
    assert res.p[10, 10] == pytest.approx(want, rel=1e-6)
    assert res.max_deviation_m[10, 10] == pytest.approx(dev)
    assert res.p[0, 0] == 0.0 and res.p[4, 10] == 0.0           # the footprint leaves the map
    # a plane tilted exactly at the tolerance is safe half the time
    y, x = np.mgrid[0:21, 0:21] * s
    tilt = np.tan(np.deg2rad(5.0)) * x
    r = footprint_rule_probability(tilt, np.full(z.shape, sig), s, Footprint(5.0), HazardThresholds())
    assert r.p[10, 10] == pytest.approx(0.5, abs=0.02)
    # an unknown node under the footprint: 0
    zu = z.copy()
    zu[12, 9] = np.nan
    assert footprint_rule_probability(zu, 0.02, s, Footprint(5.0), HazardThresholds()).p[10, 10] == 0.0


@pytest.mark.kernels
def test_slope_probability_against_monte_carlo():
    from lunarhda.core.footrule import _GL_W, _GL_X, slope_probability

    rng = np.random.default_rng(0)
    for mx, my, vx, vy, t in ((0.05, 0.03, 1e-4, 4e-4, 0.0875), (0.0, 0.0, 1e-3, 1e-3, 0.03),
                              (0.09, 0.0, 1e-5, 1e-5, 0.0875), (0.2, 0.1, 2e-3, 5e-4, 0.0875)):
        g = rng.normal([mx, my], np.sqrt([vx, vy]), size=(200_000, 2))
        mc = float(np.mean(np.hypot(g[:, 0], g[:, 1]) <= t))
        assert slope_probability(mx, my, vx, vy, t, _GL_X, _GL_W) == pytest.approx(mc, abs=4e-3)


# ---------------------------------------------------------------- the rock model

def test_rock_abundance_option():
    assert parse_rock_abundance("auto") == "auto" and parse_rock_abundance("0.05") == 0.05
    assert parse_rock_abundance(0) == 0.0
    for bad in ("-0.1", "1", "nan", "lots"):
        with pytest.raises(ValueError, match="rock abundance"):
            parse_rock_abundance(bad)
    assert RockModel(0.1).declared and not RockModel().declared
    with pytest.raises(ValueError, match="k_range"):
        RockModel(k_range=(0.3, 0.1))


def test_golombek_rapp_density_integrates_to_the_cumulative_area():
    # the rocks of diameter >= D cover F_k(D) = k exp(-q D) of the area
    k = 0.1
    q = 1.79 + 0.152 / k
    D = np.linspace(0.5, 20.0, 200_001)
    area = np.trapezoid(gr_density(D, k) * 0.25 * np.pi * D ** 2, D)
    assert area == pytest.approx(k * math.exp(-q * 0.5), rel=1e-4)
    assert not gr_density(D, 0.0).any()


def test_critical_areas_grow_with_the_rock_and_hold_the_footprint():
    from lunarhda.psafe import PsafeConfig

    lan = LANDER_PRESETS["thesis"]
    th = PsafeConfig().orientations_rad(lan)
    A = critical_areas(Footprint(5.0), HazardThresholds(), lan, th)
    assert A.shape == (th.size, 4, D_PLANT.size)
    H = 0.5 * D_PLANT
    # a rock no taller than every critical height breaks nothing
    assert np.all(A[:, :, H <= 0.3 * 0.25] == 0)
    # a tall rock breaks the footprint rule anywhere its body reaches the 5 m square
    big = int(np.argmin(np.abs(D_PLANT - 2.0)))
    r = 0.5 * D_PLANT[big] * math.sqrt(1 - (0.3 / H[big]) ** 2)
    sq = 25.0 + 4 * 5.0 * r + math.pi * r * r
    assert A[0, 0, big] >= 0.97 * sq
    assert np.all(np.diff(A[0, 0]) >= -1e-9)                       # larger rocks reach further
    # a tilted site's pads break from smaller rocks: the area does not shrink with the tilt
    assert np.all(np.diff(A[0], axis=0) >= -1e-9)


def _lattice_points(n, spacing, jitter, rng):
    g = (np.arange(n) + 0.5) * spacing
    X, Y = np.meshgrid(g, g)
    xy = np.column_stack([X.ravel(), Y.ravel()]) + rng.uniform(-jitter, jitter, (n * n, 2))
    return xy


@pytest.mark.kernels
def test_planted_detectability_against_a_direct_computation():
    """Every plant by hand: the returns' rise through the tent weights, the nodes' misses."""
    from scipy.stats import norm

    from lunarhda.core import unresolved as k

    rng = np.random.default_rng(3)
    s = 1.0
    xy = _lattice_points(12, 0.9, 0.2, rng)
    pts = np.column_stack([xy, np.zeros(len(xy))])
    from lunarhda.regrid import regrid

    rg = regrid(pts, s, (0.0, 0.0), (12, 12))
    W = rg.weight
    sig = np.full(W.shape, 0.03)
    thr = np.full(W.shape, 0.15)
    D = np.array([0.6, 1.2])
    out = planted_detectability(xy, W, sig, thr, (0.0, 0.0), s, 0.5, diameters_m=D, axis_ratio=1.0, block=1,
                                positions=1)
    # one plant per cell, at the cell's low-discrepancy offset (the kernel's), round rocks
    r, c = 5, 6
    bb = r * 12 + c
    ou = (0.6180339887498949 * (bb + 1)) % 1.0
    ov = (0.7548776662466927 * (bb + 1)) % 1.0
    X, Y = c + ou, r + ov
    for di, Dd in enumerate(D):
        a, H = 0.5 * Dd, 0.5 * Dd
        rise = np.zeros(W.shape)
        for x, y in xy:
            q = 1 - ((x - X) ** 2 + (y - Y) ** 2) / (a * a)
            if q <= 0:
                continue
            h = H * math.sqrt(q)
            ic, ir = int(math.floor(x)), int(math.floor(y))
            u, v = x - ic, y - ir
            for dr, dc, w in ((0, 0, (1 - v) * (1 - u)), (0, 1, (1 - v) * u), (1, 0, v * (1 - u)), (1, 1, v * u)):
                rise[ir + dr, ic + dc] += w * h
        g = np.where(W > 0, rise / np.where(W > 0, W, 1), 0)
        hit = g > 0
        if (g[hit] >= 0.8 * H).any():
            want = 1.0
        else:
            want = 1.0 - np.prod(norm.cdf((thr[hit] - g[hit]) / sig[hit]))
        assert out[di, r, c] == pytest.approx(want, abs=1e-9)
    assert k is not None


def test_planted_detection_matches_real_rocks_through_the_pipeline():
    """Rocks of known size planted in a terrain, scanned, regridded and mapped by the
    pipeline: the share the rock map flags is what the planted model predicts."""
    from scipy.spatial import cKDTree

    from lunarhda.lidar import LidarConfig, scan
    from lunarhda.pipeline import HdaConfig, run_hda_points
    from lunarhda.terrain import Dem, add_rocks, add_roughness

    rng = np.random.default_rng(3)
    n, s = 600, 0.1
    X, Y = np.meshgrid(s * np.arange(n), s * np.arange(n))
    dem = add_roughness(Dem(np.tan(np.radians(2)) * X + 5.0, s), rng, 0.005, 0.3)
    g = np.arange(6, 56, 5.0)
    c = np.array([(a + rng.uniform(-1, 1), b + rng.uniform(-1, 1)) for a in g for b in g])
    D = 1.0
    dem = add_rocks(dem, c, np.full(len(c), D), np.full(len(c), 0.5 * D))
    lid = LidarConfig(altitude_m=300.0, off_nadir_rad=math.radians(25), angle_sigma_rad=math.radians(0.0075))
    # the maps derate as P(safe)'s rock factor does (no threshold in force): its rocks are these
    res = run_hda_points(scan(dem, lid, 1).points, HdaConfig(min_psafe=None), rng=0)
    rocks = res.maps.rocks & ~res.maps.unknown
    x0, y0 = res.dem.origin_m
    cs = res.dem.cell_size_m
    tree = cKDTree(np.column_stack([x0 + np.argwhere(rocks)[:, 1] * cs, y0 + np.argwhere(rocks)[:, 0] * cs]))
    rc = np.round((c[:, 1] - y0) / cs).astype(int), np.round((c[:, 0] - x0) / cs).astype(int)
    inside = (rc[0] >= 3) & (rc[1] >= 3) & (rc[0] < res.dem.shape[0] - 3) & (rc[1] < res.dem.shape[1] - 3)
    det = np.array([len(tree.query_ball_point(ci, 0.5 * D + 0.5 * cs)) > 0 for ci in c])[inside]
    samp = res.sampling
    model = planted_detectability(res.regridded.points_xy, res.regridded.weight, samp.measurement_sigma_m,
                                  res.maps.margins.rock_threshold_m, res.dem.origin_m, cs, 0.5,
                                  diameters_m=np.array([D]))[0][rc[0][inside], rc[1][inside]]
    n_in = int(inside.sum())
    assert n_in >= 60
    # within 3 binomial sigmas plus 0.05 of the observed share
    p = float(np.nanmean(model))
    tol = 3 * math.sqrt(p * (1 - p) / n_in) + 0.05
    assert abs(det.mean() - p) <= tol, (det.mean(), p)


@pytest.mark.kernels
def test_local_posterior_kernel_against_the_integrating_oracle():
    from lunarhda.core import unresolved as k
    from scipy import special

    rng = np.random.default_rng(0)
    K, ND = 4, 5
    dens = rng.uniform(1e-4, 5e-3, (K, ND))
    log_w = np.log(rng.dirichlet(np.ones(K)))
    log_prior = np.log(rng.dirichlet(np.ones(K)))
    mu_ref = rng.uniform(1e-3, 2e-2, K)
    breaks = np.array([False, True, True, True, True])
    area = np.array([0.0, 20.0, 25.0, 30.0, 35.0])
    for N, Nn, ac, e, alpha, pi0, under in ((0, 0, 0.5, 300.0, 2.0, 0.1, 0), (3, 1, 1.2, 200.0, 0.7, 0.05, 1),
                                             (1, 4, 3.0, 50.0, 10.0, 0.0, 0), (6, 0, 0.0, 400.0, 1.5, 0.3, 2)):
        p_site = rng.uniform(0, 1, ND)
        want = local_posterior_reference(N, Nn, ac, e, p_site, log_w, dens, area, breaks, mu_ref, 1e-3, alpha, pi0,
                                         under)
        J = 201
        j = np.arange(J)
        lgam = special.gammaln(alpha + j) - special.gammaln(alpha) - special.gammaln(j + 1)
        p, pu = np.zeros((1, 1)), np.zeros((1, 1))
        k.local_posterior(np.array([[N]]), np.array([[Nn]]), np.array([[ac]]), np.array([[e]]),
                          p_site.reshape(ND, 1, 1), log_w, dens, area.reshape(1, 1, ND), np.zeros((1, 1), np.int64),
                          np.zeros((1, 1), np.int64), breaks, mu_ref, 1e-3, alpha, pi0, np.array([[under]]), lgam,
                          -1.0, log_prior, 0.0, np.ones((1, 1), bool), p, pu)
        assert p[0, 0] == pytest.approx(want[0], rel=1e-5, abs=1e-7)
        assert pu[0, 0] == pytest.approx(want[1], rel=1e-5, abs=1e-7)
        # the credible lower bound: the populations' own P at the weighted 10 % quantile
        lo = local_posterior_reference(N, Nn, ac, e, p_site, log_w, dens, area, breaks, mu_ref, 1e-3, alpha, pi0,
                                       under, quantile=0.1)
        k.local_posterior(np.array([[N]]), np.array([[Nn]]), np.array([[ac]]), np.array([[e]]),
                          p_site.reshape(ND, 1, 1), log_w, dens, area.reshape(1, 1, ND), np.zeros((1, 1), np.int64),
                          np.zeros((1, 1), np.int64), breaks, mu_ref, 1e-3, alpha, pi0, np.array([[under]]), lgam,
                          0.1, log_prior, 0.0, np.ones((1, 1), bool), p, pu)
        assert p[0, 0] == pytest.approx(lo[0], rel=1e-5, abs=1e-7) and p[0, 0] <= want[0] + 1e-12
        # the plausible bound: the worst population the likelihood does not exclude
        pl = local_posterior_reference(N, Nn, ac, e, p_site, log_w, dens, area, breaks, mu_ref, 1e-3, alpha, pi0,
                                       under, quantile=0.1, log_prior=log_prior, cut=1.35)
        k.local_posterior(np.array([[N]]), np.array([[Nn]]), np.array([[ac]]), np.array([[e]]),
                          p_site.reshape(ND, 1, 1), log_w, dens, area.reshape(1, 1, ND), np.zeros((1, 1), np.int64),
                          np.zeros((1, 1), np.int64), breaks, mu_ref, 1e-3, alpha, pi0, np.array([[under]]), lgam,
                          0.1, log_prior, 1.35, np.ones((1, 1), bool), p, pu)
        assert p[0, 0] == pytest.approx(pl[0], rel=1e-5, abs=1e-7) and p[0, 0] <= want[0] + 1e-12


def test_a_declared_abundance_of_zero_leaves_only_the_geometry():
    from lunarhda.pipeline import HdaConfig, run_hda_points
    from lunarhda.scenarios import make_scenario
    from lunarhda.lidar import LidarConfig, scan

    scen = make_scenario("rock-carpet", 0)
    pts = scan(scen.dem, LidarConfig(off_nadir_rad=math.radians(25), angle_sigma_rad=math.radians(0.0075)), 0).points
    zero = run_hda_points(pts, HdaConfig(rock_model=RockModel(0.0), min_psafe=None), rng=0)
    from lunarhda.safety import P_FLOOR

    a = zero.assessment
    ok = a.p_geometry >= P_FLOOR           # below it a site is reported 0 (it can never be designated)
    np.testing.assert_allclose(a.p_safe[ok], a.p_geometry[ok])
    assert not a.p_safe[~ok].any()
    # a declared carpet-like abundance: nothing certifiable, and the reason says why
    lots = run_hda_points(pts, HdaConfig(rock_model=RockModel(0.2)), rng=0)
    assert not lots.designation.ok
    assert "declared rock abundance k = 0.2" in lots.designation.reason


# ---------------------------------------------------------------- the point-cloud path

@pytest.mark.parametrize("terrain,off_deg", [("rock-carpet", 25.0), ("rolling", 0.0)])
def test_a_scan_as_a_plain_cloud_gives_the_simulator_paths_margins_and_psafe(terrain, off_deg):
    """The same points through the simulator path (the lidar model's sampling known exactly)
    and as a plain cloud (noise, relief and detectability estimated from the points): the
    margins within 0.02 m and 0.1 deg, P(safe) within 0.1 at the median cell and at the
    simulator's target (README, "P(safe)")."""
    from lunarhda.lidar import LidarConfig
    from lunarhda.pipeline import HdaConfig, run_hda_points, simulate_single_shot
    from lunarhda.scenarios import make_scenario

    scen = make_scenario(terrain, 0)
    lid = LidarConfig(off_nadir_rad=math.radians(off_deg), angle_sigma_rad=math.radians(0.0075) if off_deg else 0.0)
    # the margins are compared, so the maps derate (no P(safe) threshold; P(safe) is the same)
    sc, sim = simulate_single_shot(scen.dem, lid, HdaConfig(min_psafe=None), rng=1)
    cl = run_hda_points(sc.points, HdaConfig(gsd_m=sim.dem.cell_size_m, min_psafe=None), rng=1, origin_m=sim.dem.origin_m,
                        shape=sim.dem.shape)
    assert sim.noise.startswith("scanning lidar") and cl.noise.startswith("empirical")
    ms, mc = sim.maps.margins.to_record(), cl.maps.margins.to_record()
    assert abs(ms["rock_threshold_m"]["median"] - mc["rock_threshold_m"]["median"]) <= 0.02
    assert abs(ms["slope_threshold_deg"]["median"] - mc["slope_threshold_deg"]["median"]) <= 0.1
    ev = (sim.p_safe > 0.01) | (cl.p_safe > 0.01)
    assert np.median(np.abs(sim.p_safe - cl.p_safe)[ev]) <= 0.1
    d = sim.designation
    assert d.ok and abs(sim.p_safe[d.row, d.col] - cl.p_safe[d.row, d.col]) <= 0.12


def test_local_plane_noise_is_not_inflated_by_rocks_or_relief_trends():
    from lunarhda.sampling import EmpiricalNoise

    rng = np.random.default_rng(4)
    xy = rng.uniform(0, 40, (16000, 2))
    z = 0.05 * xy[:, 0] + 0.2 * np.sin(xy[:, 1] / 6.0) + rng.normal(0, 0.025, len(xy))
    # 4 % of the returns on 0.4 m rocks
    z[rng.random(len(xy)) < 0.04] += 0.4
    sig = EmpiricalNoise().point_sigmas(np.column_stack([xy, z]))
    assert np.median(sig) == pytest.approx(0.025, rel=0.15)
    # the old estimator (residuals to the bilinear DEM) on the same cloud, for contrast
    from lunarhda.regrid import regrid

    rg = regrid(np.column_stack([xy, z]), 1.0, (0.0, 0.0), (41, 41), noise=EmpiricalNoise(method="residuals"))
    assert "from the residuals" in rg.sampling.noise


# ---------------------------------------------------------------- the second sensor

def test_beam_lidar_pattern_footprint_and_range_walk():
    from lunarhda.beamlidar import BeamLidarConfig, beam_scan, rosette_angles
    from lunarhda.terrain import Dem

    u, v = rosette_angles(5000, math.radians(10))
    r = np.hypot(u, v)
    assert r.max() <= math.radians(5) + 1e-12 and np.median(r) > math.radians(2)
    # denser at the centre than between centre and rim: no lattice
    inner = (r < math.radians(1)).mean() / (1 / 25)
    assert inner > 1.5
    n, s = 400, 0.25
    y, x = np.mgrid[0:n, 0:n] * s
    flat = Dem(np.full((n, n), 5.0), s)
    # a point beam without noise samples the surface exactly
    pt = beam_scan(flat, BeamLidarConfig(n_beams=2000, range_sigma_m=0.0, angle_sigma_rad=0.0, divergence_rad=0.0,
                                         footprint_rays=1), rng=0)
    assert pt.n_missed == 0 and np.allclose(pt.points[:, 2], 5.0, atol=1e-6)
    # a beam's mean return is a little far even on level ground (the cone's edge rays are
    # longer, and their spread walks the range): millimetres at 5 deg off the axis
    sc = beam_scan(flat, BeamLidarConfig(n_beams=2000, range_sigma_m=0.0, angle_sigma_rad=0.0), rng=0)
    assert sc.n_missed == 0 and np.all(sc.points[:, 2] <= 5.0) and np.all(sc.points[:, 2] > 4.99)
    # on a 30 deg slope the pulse stretches over the footprint: the walk pushes the points
    # back along the ray (below the surface), by walk x spread
    slope = Dem(5.0 + np.tan(np.radians(30)) * x, s)
    cfg = BeamLidarConfig(n_beams=2000, range_sigma_m=0.0, angle_sigma_rad=0.0, divergence_rad=2e-3)
    walk = beam_scan(slope, cfg, rng=0)
    none = beam_scan(slope, BeamLidarConfig(**{**cfg.__dict__, "range_walk": 0.0}), rng=0)
    dz = walk.points[:, 2] - none.points[:, 2]
    assert np.median(dz) < -0.01
    # a first-return beam meets a rock before a mean-return one
    rock = Dem(np.where(np.hypot(x - 50, y - 50) < 0.4, 5.3, 5.0), s)
    first = beam_scan(rock, BeamLidarConfig(**{**cfg.__dict__, "return_mode": "first"}), rng=0)
    mean = beam_scan(rock, cfg, rng=0)
    assert first.points[:, 2].max() >= mean.points[:, 2].max()
    with pytest.raises(ValueError, match="return_mode"):
        BeamLidarConfig(return_mode="last")


def test_crater_rim_patch_is_truly_safe_everywhere():
    from lunarhda.scenarios import make_scenario
    from lunarhda.truth import touchdown_truth

    scen = make_scenario("crater-rim", 0)
    z = scen.safe_zone
    for xx in np.linspace(z.x_min, z.x_max, 5):
        for yy in np.linspace(z.y_min, z.y_max, 5):
            assert touchdown_truth(scen.dem, xx, yy, Footprint(5.0)).safe
    assert scen.params["rocks"] > 50


def test_the_new_modules_examples_run():
    import doctest

    import lunarhda.beamlidar
    import lunarhda.footrule

    for mod in (lunarhda.footrule, lunarhda.beamlidar):
        res = doctest.testmod(mod)
        assert res.attempted > 0 and res.failed == 0, mod.__name__


# ---------------------------------------------------------------- the honest answer, on the command line

@pytest.fixture(scope="module")
def carpet_cloud(tmp_path_factory):
    """A plain .npy cloud of the 5 % carpet from the second sensor, 25 deg off nadir."""
    from lunarhda.beamlidar import BeamLidarConfig, beam_scan
    from lunarhda.scenarios import make_scenario

    scen = make_scenario("rock-carpet", 0)
    pts = beam_scan(scen.dem, BeamLidarConfig(off_nadir_rad=math.radians(25)), rng=3).points
    path = tmp_path_factory.mktemp("carpet") / "carpet.npy"
    np.save(path, pts)
    return path


def test_cli_no_safe_site_says_why_and_min_psafe_none_designates(carpet_cloud, tmp_path, capsys):
    import json

    from lunarhda.cli import main

    # a declared carpet-like abundance: no site can be certified; exit 3, the reason in one line
    out = tmp_path / "a"
    assert main(["designate", str(carpet_cloud), "--out", str(out), "--no-figures", "--rock-abundance", "0.2"]) == 3
    rec = json.loads((out / "result.json").read_text())
    assert rec["status"] == "no_safe_site" and rec["target"] is None
    assert rec["reason"].startswith("no site reaches P(safe) 0.95") and "declared rock abundance k = 0.2" in rec["reason"]
    assert rec["uncertainty"]["unresolved_rocks"]["abundance"] == 0.2
    text = capsys.readouterr().out
    assert "NO SAFE SITE: no site reaches P(safe) 0.95" in text
    # without the threshold the thesis's strategy designates, and says what P(safe) it has
    out = tmp_path / "b"
    assert main(["designate", str(carpet_cloud), "--out", str(out), "--no-figures", "--rock-abundance", "0.2",
                 "--min-psafe", "none"]) == 0
    rec = json.loads((out / "result.json").read_text())
    f = rec["p_safe_factors"]
    assert rec["status"] == "ok" and rec["p_safe"] < 0.95
    assert rec["p_safe"] == pytest.approx(f["p_geometry"] * f["p_unresolved"], rel=1e-9)
    assert rec["parameters"]["min_psafe"] is None and rec["parameters"]["rock_model"]["abundance"] == 0.2
    # the default: the abundance estimated from the map, with its record
    out = tmp_path / "c"
    code = main(["designate", str(carpet_cloud), "--out", str(out), "--no-figures"])
    rec = json.loads((out / "result.json").read_text())
    u = rec["uncertainty"]["unresolved_rocks"]
    assert u["abundance"] == "auto" and u["n_detections"] > 0 and u["k_90"][0] <= u["k_mean"] <= u["k_90"][1]
    assert (code, rec["status"]) in ((0, "ok"), (3, "no_safe_site"))
    if code == 0:
        assert rec["p_safe"] >= 0.95


@pytest.mark.parametrize("argv,code,fragment", [
    (["--rock-abundance", "lots"], 2, "rock abundance must be auto or a Golombek-Rapp k"),
    (["--rock-abundance", "1.5"], 2, "rock abundance must be auto or a Golombek-Rapp k"),
    (["--min-psafe", "1.2"], 2, "must be <= 1"),
    (["--min-psafe", "0.9", "--noise", "none"], 2, "--min-psafe needs P(safe)"),
    (["--rock-abundance", "0.1", "--noise", "none"], 2, "--rock-abundance is part of P(safe)"),
    (["--range-sigma", "0.02"], 2, "--range-sigma needs --sensor-position"),
    (["--sensor-position", "50,50,-100"], 1, "is not above the points"),
])
def test_cli_refuses_bad_psafe_options(carpet_cloud, tmp_path, capsys, argv, code, fragment):
    from lunarhda.cli import main

    out = tmp_path / "o"
    assert main(["designate", str(carpet_cloud), "--out", str(out), "--no-figures", *argv]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err
    assert not out.exists()


def test_cli_sensor_position_gives_incidence_aware_noise(carpet_cloud, tmp_path):
    import json

    from lunarhda.cli import main

    out = tmp_path / "s"
    # the sensor of the fixture: 500 m above, 25 deg back towards -x from the map's centre
    pos = f"{50 - 500 * math.tan(math.radians(25)):.3f},50,505"
    code = main(["designate", str(carpet_cloud), "--out", str(out), "--no-figures", f"--sensor-position={pos}",
                 "--range-sigma", "0.02"])
    rec = json.loads((out / "result.json").read_text())
    assert code in (0, 3) and rec["uncertainty"]["noise"].startswith("sensor position")


@pytest.mark.parametrize("fp,lander", [(5.0, "thesis"), (0.3, "quadrotor")])
def test_critical_areas_agree_with_the_raster_oracle_to_its_resolution(fp, lander):
    # the fast form (smallest breaking diameter per cell, exact distances) against the
    # diameter-by-diameter raster test with distance transforms: they differ by the
    # raster's band (one cell around the breaking set), the exact form never smaller
    from lunarhda.lander import get_lander
    from lunarhda.unresolved import _critical_areas_cached, _critical_areas_loop, _critical_grid, _rules

    shape = "disk" if lander == "quadrotor" else "square"
    r = _rules(Footprint(fp, shape), HazardThresholds(), get_lander(lander),
               tuple(float(o) for o in np.deg2rad([0.0, 20.0, 45.0])))
    dg = tuple(float(d) for d in D_PLANT)
    fast = _critical_areas_cached.__wrapped__(r, 0.5, dg)
    slow = _critical_areas_loop(r, 0.5, dg)
    step, n = _critical_grid(r, dg)
    band = step * 2 * np.pi * (n * step)          # a cell around the raster's outer circle
    assert np.all(np.abs(fast - slow) <= band)
    assert np.all(fast >= slow - 0.1 * band)
    assert np.all(np.diff(fast, axis=-1) >= 0)    # grows with the rock
