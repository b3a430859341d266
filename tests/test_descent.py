"""Simulated descent (issue 13): trajectory, divert envelope, retargeting, fusion, truth."""
import math

import numpy as np
import pytest

from lunarhda import descent as dsc
from lunarhda.descent import (Approach, DescentConfig, DivertModel, FlashLidar, NavigationError, lateral_plan,
                              reachable, simulate_descent)
from lunarhda.fusion import DemAccumulator
from lunarhda.sensors import Pose, TofCamera, capture
from lunarhda.terrain import Dem

S = 0.1          # reference grid, m
N = 301          # 30 m x 30 m reference
SITE = (15.0, 15.0)


def plane(slope_deg=1.0):
    x = S * np.arange(N)
    X, Y = np.meshgrid(x, x)
    return Dem(5.0 + math.tan(math.radians(slope_deg)) * (X - 15.0), S)


def with_block(dem, cx, cy, half_m, height_m):
    X, Y = np.meshgrid(dem.x_m, dem.y_m)
    z = dem.z_m.copy()
    z[(abs(X - cx) <= half_m) & (abs(Y - cy) <= half_m)] += height_m
    return dem.with_z(z)


def small(**kw):
    base = dict(lidar=FlashLidar(pixels=64, range_sigma_m=0.02), frames=5, map_size_m=12.0, cell_size_m=0.25,
                site_xy_m=SITE, navigation=NavigationError(0.0, 0.0, 0.0, 0.0))
    base.update(kw)
    return DescentConfig(**base)


def test_approach_geometry_hand_computed():
    a = Approach()
    # 1000 m at 45 deg: 707.1 m up, 707.1 m downrange; the path ends 30 m above the site
    assert a.start_height_m == pytest.approx(707.1068, abs=1e-3)
    L = math.hypot(707.1068, 707.1068 - 30.0)
    assert a.path_length_m == pytest.approx(L, rel=1e-6)
    assert a.duration_s == pytest.approx(2 * a.path_length_m / 32.0, rel=1e-12)   # mean speed 16 m/s
    h, z = a.nominal(0.0)
    assert np.allclose(h, [-707.1068, 0.0], atol=1e-3) and z == pytest.approx(707.1068, abs=1e-3)
    h, z = a.nominal(a.duration_s)
    assert np.allclose(h, 0.0) and z == pytest.approx(30.0)
    t = a.time_at_height(100.0)
    assert float(a.nominal(t)[1]) == pytest.approx(100.0, abs=1e-6)


def test_divert_envelope_from_rest_is_a_tau2_over_6():
    # from rest the cubic to p1 has peak acceleration 6 |p1| / tau^2 (at both ends)
    a, tau = 0.3, 20.0
    r = a * tau * tau / 6.0
    assert reachable(np.array([r * 0.999, 0.0]), np.zeros(2), np.zeros(2), tau, a)
    assert not reachable(np.array([r * 1.001, 0.0]), np.zeros(2), np.zeros(2), tau, a)
    # the plan ends on p1 at rest and starts on (p0, v0)
    p0, v0, p1 = np.array([1.0, -2.0]), np.array([0.3, 0.1]), np.array([4.0, 2.0])
    p, v = lateral_plan(p0, v0, p1, tau, 0.0)
    assert np.allclose(p, p0) and np.allclose(v, v0)
    p, v = lateral_plan(p0, v0, p1, tau, tau)
    assert np.allclose(p, p1) and np.allclose(v, 0.0)
    # its acceleration (second difference) peaks at the ends and matches the envelope's formula
    ts = np.linspace(0.0, tau, 2001)
    P = np.array([lateral_plan(p0, v0, p1, tau, t)[0] for t in ts])
    acc = np.diff(P, 2, axis=0) / (ts[1] - ts[0]) ** 2
    a0 = np.linalg.norm(6 * (p1 - p0) - 4 * tau * v0) / tau ** 2
    a1 = np.linalg.norm(6 * (p1 - p0) - 2 * tau * v0) / tau ** 2
    assert np.linalg.norm(acc, axis=1).max() == pytest.approx(max(a0, a1), rel=1e-2)


def test_flat_terrain_straight_approach_no_retarget():
    ref = plane(1.0)
    res = simulate_descent(ref, small(), 0)
    assert res.retargets == () and res.n_retargets == 0
    assert res.target_xy_m == SITE and res.single_shot_target_xy_m == SITE
    # no divert: the vehicle stays on the nominal line (offset zero, ground track along +x)
    for f in res.frames:
        assert f.offset_m == (0.0, 0.0)
        assert f.vehicle_xy_m[1] == pytest.approx(SITE[1], abs=1e-9)
        assert f.p_safe > 0.99 and f.status == "ok"
    assert res.touchdown.safe and res.touchdown.lander_safe and res.touchdown.disc_safe
    assert res.touchdown.position_error_m < 0.2       # jitter-free navigation: only the 0 m bias
    assert res.final_choice_height_m == pytest.approx(res.config.approach.start_height_m)


def test_hazard_seen_late_forces_exactly_one_retarget_inside_the_envelope(monkeypatch):
    # the sensor sees a 1 m rock on the site only below 300 m (a stand-in for resolution):
    # frames above see the bare plane
    bare = plane(1.0)
    rock = with_block(bare, SITE[0], SITE[1], 0.6, 1.0)
    real = dsc.capture

    def late(dem, camera, pose, rng=None, **kw):
        return real(rock if pose.position_m[2] - 5.0 < 300.0 else bare, camera, pose, rng, **kw)

    monkeypatch.setattr(dsc, "capture", late)
    cfg = small(frames=6, divert=DivertModel(hysteresis=0.2))
    res = simulate_descent(bare, cfg, 0)
    assert res.frames[0].target_xy_m == SITE          # the first frame sees a safe site
    assert res.n_retargets == 1
    (rt,) = [r for r in res.retargets if r.frame > 0]
    assert rt.height_m < 300.0 and rt.from_xy_m == SITE
    f = res.frames[rt.frame]
    tau = cfg.approach.duration_s - f.t_s
    off = np.subtract(rt.to_xy_m, SITE)
    assert reachable(off, f.offset_m, f.offset_rate_mps, tau, cfg.divert.max_accel_mps2)
    # away from the rock by at least the lander's body radius, and truly safe
    assert math.dist(rt.to_xy_m, SITE) > cfg.lander.body_radius_m
    from lunarhda.descent import judge_touchdown
    assert judge_touchdown(rock, res.touchdown.xy_m, res.target_xy_m, cfg).lander_safe
    # the single-shot target (first frame) sits on the rock
    assert not judge_touchdown(rock, res.single_shot.xy_m, res.single_shot_target_xy_m, cfg).lander_safe


def test_target_outside_the_envelope_is_never_taken():
    # the site is a rock field; a flat patch 4 m away is out of reach of a 0.002 m/s^2 divert
    ref = plane(0.0)
    rng = np.random.default_rng(3)
    X, Y = np.meshgrid(ref.x_m, ref.y_m)
    z = ref.z_m.copy()
    for cx, cy in rng.uniform(9.0, 21.0, size=(60, 2)):
        if math.hypot(cx - 19.5, cy - 15.0) > 3.5:
            z[(abs(X - cx) <= 0.3) & (abs(Y - cy) <= 0.3)] += 0.8
    ref = ref.with_z(z)
    cfg = small(divert=DivertModel(max_accel_mps2=0.002))
    res = simulate_descent(ref, cfg, 0)
    T = cfg.approach.duration_s
    for f in res.frames:
        # every target held after a frame lies inside the envelope at that frame
        assert reachable(np.subtract(f.target_xy_m, SITE), f.offset_m, f.offset_rate_mps, T - f.t_s,
                         cfg.divert.max_accel_mps2)
    assert math.dist(res.target_xy_m, SITE) < 0.002 * T * T / 6 + 1e-9
    rej = res.to_record()["unreachable_rejections"]
    assert rej, "the flat patch must be reported as rejected (unreachable)"
    assert all(math.dist((r["x_m"], r["y_m"]), (19.5, 15.0)) < 3.5 for r in rej)


def test_fused_sigma_of_n_frames_of_a_plane_is_sigma1_over_sqrt_n():
    # N frames of a plane from one pose: predicted and empirical sigma fall as 1/sqrt(N)
    ref = plane(2.0)
    cam = TofCamera(48, 48, math.radians(8.0), math.radians(8.0), 0.05, 0.0)
    pose = Pose((15.0, 15.0, 45.0))
    rng = np.random.default_rng(7)
    inner = (slice(12, 29), slice(12, 29))   # 13..17 m: inside every frame

    def fused(n):
        acc = DemAccumulator((10.0, 10.0), (41, 41), 0.25)
        for _ in range(n):
            f = capture(ref, cam, pose, rng)
            acc.add(f.points_world[f.valid], noise=f.noise())
        return acc

    one, four = fused(1), fused(4)
    s1 = np.median(one.sampling().measurement_sigma_m[inner])
    s4 = np.median(four.sampling().measurement_sigma_m[inner])
    assert s4 / s1 == pytest.approx(0.5, rel=0.02)
    # empirically: the fused map's error on the plane (truth interpolated at the nodes)
    X, Y = np.meshgrid(10.0 + 0.25 * np.arange(41), 10.0 + 0.25 * np.arange(41))
    truth = 5.0 + math.tan(math.radians(2.0)) * (X - 15.0)
    e1 = [np.std((fused(1).dem().z_m - truth)[inner]) for _ in range(3)]
    e4 = [np.std((fused(4).dem().z_m - truth)[inner]) for _ in range(3)]
    assert np.mean(e4) / np.mean(e1) == pytest.approx(0.5, rel=0.15)


def test_descent_reproducible_from_seed_and_sensitive_to_it():
    ref = with_block(plane(1.0), 16.0, 15.5, 0.4, 0.6)
    cfg = small(navigation=NavigationError(0.5, 1e-4, 0.02, 1e-5), frames=3, lidar=FlashLidar(pixels=32),
                cell_size_m=0.5)
    a, b, c = (simulate_descent(ref, cfg, s).to_record() for s in (5, 5, 6))

    def strip(r):
        for f in r["frames"]:
            f.pop("processing_ms"), f.pop("stage_ms"), f.pop("capture_ms")
        r.pop("frame_time")
        return r

    a, b, c = strip(a), strip(b), strip(c)
    assert a == b
    assert a != c


def test_config_validation_names_the_parameter():
    with pytest.raises(ValueError, match="exactly one of frames and rate_hz"):
        DescentConfig(frames=4, rate_hz=1.0)
    with pytest.raises(ValueError, match="selection"):
        DescentConfig(selection="best")
    with pytest.raises(ValueError, match="commit_height_m"):
        DescentConfig(divert=DivertModel(commit_height_m=10.0))
    with pytest.raises(ValueError, match="map around the site"):
        simulate_descent(plane(), small(site_xy_m=(2.0, 2.0)), 0)
    with pytest.raises(ValueError, match="initial offset"):
        simulate_descent(plane(), small(initial_offset_m=(500.0, 0.0)), 0)


# --------------------------------------------------------------------------- CLI and campaign

def test_cli_descent_on_a_dem_file(tmp_path, capsys):
    import json

    from lunarhda.cli import main

    dem = tmp_path / "plane.npy"
    np.save(dem, plane(1.0).z_m)
    out = tmp_path / "out"
    args = ["descent", "--terrain", str(dem), "--cell-size", "0.1", "--pixels", "64", "--map-size", "12",
            "--frames", "3", "--nav-position-sigma", "0", "--out", str(out)]
    assert main(args) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["touchdown"]["safe"] and rec["touchdown"]["position_error_m"] < 0.5
    assert len(rec["frames"]) == 3 and rec["frame_time"]["frame_period_ms"] > 0
    assert {"descent_trajectory.png", "descent_maps.png", "descent_psafe.png"} <= set(rec["files"])
    text = capsys.readouterr().out
    assert "frame time median" in text and "frame period" in text
    # bad input: one line, the right exit code, nothing written
    assert main(["descent", "--terrain", "moon", "--out", str(tmp_path / "x")]) == 1
    assert main(["descent", "--terrain", "steep", "--frames", "3", "--rate", "1", "--out", str(tmp_path / "x")]) == 2
    assert main(["descent", "--terrain", "steep", "--workers", "2", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("lunarhda: error: unknown terrain 'moon'")
    assert not (tmp_path / "x").exists()


def test_campaign_independent_of_worker_count():
    from lunarhda.descentcampaign import DescentCampaignConfig, Dispersion, run_descent_campaign

    base = small(frames=2, lidar=FlashLidar(pixels=32), map_size_m=12.0, cell_size_m=0.5, site_xy_m=None)
    cfg = DescentCampaignConfig(("lunar-smooth",), runs=2, seed=4, descent=base,
                                dispersion=Dispersion(envelope_radius_m=2.0))
    a, sa = run_descent_campaign(cfg, workers=0)
    b, sb = run_descent_campaign(cfg, workers=2)

    def det(rows):
        return [{k: v for k, v in r.items() if not k.startswith("t_")} for r in rows]

    assert det(a) == det(b)
    assert sa["all"]["truly_safe"] == sb["all"]["truly_safe"]
    assert a[0]["site_x_m"] != a[1]["site_x_m"]          # the runs are dispersed
