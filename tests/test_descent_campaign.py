"""Descent campaigns (issue 25): geometry, paired statistics, resume, terminal phase, delta-v.

What is pinned against something outside the code: the least-effort cubic's delta-v
against rest-to-rest ``3 d / tau`` and against a finite-difference integration of
``lateral_plan``'s own velocity; the rocket equation by hand; the exact McNemar p-value
by hand (binomial sums); the campaign's geometry against a brute-force scan of
``reachable`` (every reachable offset of the first frame lies on the map, the safe zone's
centre is one of them); resume and worker counts against a fresh in-process run.
"""
import json
import math
import os
from dataclasses import replace

import numpy as np
import pytest

from lunarhda.descent import (DescentConfig, DivertModel, FlashLidar, NavigationError, lateral_plan,
                              plan_delta_v, plan_peak_accel, reachable, simulate_descent)
from lunarhda.descentcampaign import (RECORD_KEYS, DescentCampaignConfig, Dispersion, _run_config, mcnemar,
                                      run_descent, run_descent_campaign, summarise_descents)
from lunarhda.scenarios import make_scenario

from test_contract import _run, check
from test_descent import plane, small


# --------------------------------------------------------------------------- delta-v and the terminal phase

def _fd_delta_v(p0, v0, p1, tau, until=None, n=20001):
    """``integral |a| dt`` from finite differences of lateral_plan's velocity."""
    t = np.linspace(0.0, tau if until is None else until, n)
    v = np.array([lateral_plan(p0, v0, p1, tau, x)[1] for x in t])
    a = np.gradient(v, t, axis=0)
    m = np.hypot(a[:, 0], a[:, 1])
    return float(np.sum(0.5 * (m[1:] + m[:-1]) * np.diff(t)))


@pytest.mark.kernels
def test_plan_delta_v_against_hand_and_finite_differences():
    # rest to rest over d in tau: a = +-6 d / tau^2 at the ends, linear: 3 d / tau
    assert plan_delta_v((0, 0), (0, 0), (12.0, -5.0), 40.0) == pytest.approx(3 * 13.0 / 40.0, rel=1e-9)
    assert plan_peak_accel((0, 0), (0, 0), (12.0, -5.0), 40.0) == pytest.approx(6 * 13.0 / 1600.0, rel=1e-12)
    p0, v0, p1, tau = np.array([1.0, -2.0]), np.array([0.3, 0.1]), np.array([-4.0, 5.0]), 40.0
    assert plan_delta_v(p0, v0, p1, tau) == pytest.approx(_fd_delta_v(p0, v0, p1, tau), rel=2e-3)
    assert plan_delta_v(p0, v0, p1, tau, 13.0) == pytest.approx(_fd_delta_v(p0, v0, p1, tau, 13.0), rel=2e-3)
    # the rest of a least-effort plan is the least-effort plan from where it is (Bellman):
    # the two pieces add up to the whole
    e, v = lateral_plan(p0, v0, p1, tau, 13.0)
    assert plan_delta_v(p0, v0, p1, tau, 13.0) + plan_delta_v(e, v, p1, tau - 13.0) == pytest.approx(
        plan_delta_v(p0, v0, p1, tau), rel=1e-6)
    # on the envelope's edge the peak acceleration is the bound
    a_max = 0.3
    edge = np.array([a_max * tau * tau / 6.0, 0.0])
    assert reachable(edge, np.zeros(2), np.zeros(2), tau, a_max)
    assert plan_peak_accel(np.zeros(2), np.zeros(2), edge, tau) == pytest.approx(a_max, rel=1e-12)


def test_propellant_fraction_is_the_rocket_equation():
    assert DivertModel(isp_s=320.0).propellant_fraction(100.0) == pytest.approx(
        1.0 - math.exp(-100.0 / (9.80665 * 320.0)), rel=1e-12)
    with pytest.raises(ValueError, match="isp_s"):
        DivertModel(isp_s=0.0)


def test_terminal_phase_and_the_delta_v_of_a_straight_descent():
    # a plane: no retarget; a 3 m initial offset nulled by the first plan (rest at the end):
    # lateral dv = 3 d / T; vertical terminal phase at the final rate; the touchdown is the
    # target minus the navigation error at touchdown
    nav = NavigationError(0.5, 0.0, 0.05, 0.0)
    cfg = small(frames=3, initial_offset_m=(3.0, 0.0), navigation=nav)
    res = simulate_descent(plane(), cfg, 7)
    ap, term = cfg.approach, res.terminal
    assert res.n_retargets == 0 and res.target_xy_m == pytest.approx((15.0, 15.0))
    assert term.lateral_delta_v_mps == pytest.approx(3 * 3.0 / ap.duration_s, rel=1e-6)
    assert term.max_divert_accel_mps2 == pytest.approx(6 * 3.0 / ap.duration_s ** 2, rel=1e-9)
    assert term.max_divert_accel_mps2 <= cfg.divert.max_accel_mps2
    assert term.duration_s == pytest.approx(ap.final_height_m / ap.final_speed_mps)
    assert term.touchdown_t_s == pytest.approx(ap.duration_s + term.duration_s)
    td = np.array(res.target_xy_m) - np.array(term.navigation_error_m)
    assert res.touchdown.xy_m == pytest.approx(tuple(td))
    assert 0.0 < np.hypot(*term.navigation_error_m) < 3.0       # bias 0.5 m per axis + jitter
    tr = res.trajectory
    assert tr["t_s"][-1] == pytest.approx(term.touchdown_t_s)
    assert tr["estimated_m"][-1] == pytest.approx([15.0, 15.0, tr["site_z_m"]])
    assert tr["true_m"][-1][:2] == pytest.approx(tuple(td))
    # the last four samples descend vertically
    assert np.ptp(tr["estimated_m"][-5:, :2], axis=0) == pytest.approx([0, 0], abs=1e-9)
    assert np.all(np.diff(tr["estimated_m"][-5:, 2]) < 0)
    rec = res.to_record()
    assert rec["terminal"]["rate_mps"] == ap.final_speed_mps


def test_a_retarget_is_priced_in_delta_v(monkeypatch):
    from lunarhda import descent as dsc
    from test_descent import SITE, with_block

    # test_descent's late rock: the first frames see a bare plane (no divert: at rest on the
    # nominal line), a 1 m rock on the site appears below 300 m and forces one retarget
    bare = plane(1.0)
    rock = with_block(bare, SITE[0], SITE[1], 0.6, 1.0)
    real = dsc.capture
    monkeypatch.setattr(dsc, "capture", lambda dem, camera, pose, rng=None, **kw: real(
        rock if pose.position_m[2] - 5.0 < 300.0 else bare, camera, pose, rng, **kw))
    cfg = small(frames=6, divert=DivertModel(hysteresis=0.2))
    res = simulate_descent(bare, cfg, 0)
    (r,) = [r for r in res.retargets if r.frame > 0]
    f = res.frames[r.frame]
    assert f.offset_m == (0.0, 0.0) and f.offset_rate_mps == (0.0, 0.0)
    tau = cfg.approach.duration_s - f.t_s
    d = math.dist(r.to_xy_m, SITE)
    assert r.delta_v_mps == pytest.approx(3 * d / tau, rel=1e-6)           # from rest, to rest
    assert r.extra_delta_v_mps == pytest.approx(r.delta_v_mps, rel=1e-6)   # staying put cost nothing
    assert r.peak_accel_mps2 == pytest.approx(6 * d / tau ** 2, rel=1e-9)
    assert r.peak_accel_mps2 <= cfg.divert.max_accel_mps2
    assert r.extra_propellant_fraction == pytest.approx(cfg.divert.propellant_fraction(r.extra_delta_v_mps))
    assert res.terminal.lateral_delta_v_mps == pytest.approx(r.delta_v_mps, rel=1e-6)
    rec = res.to_record()["retargets"][-1]
    assert rec["delta_v_mps"] == r.delta_v_mps and rec["peak_accel_mps2"] == r.peak_accel_mps2


# --------------------------------------------------------------------------- geometry of a campaign

@pytest.mark.parametrize("terrain", ["steep", "rock-carpet"])
def test_the_map_covers_the_first_envelope_which_holds_the_safe_zone(terrain):
    scen = make_scenario(terrain, 0)
    cfg = DescentCampaignConfig((terrain,), runs=3, dispersion=Dispersion(envelope_radius_m=10.0,
                                                                          initial_rate_sigma_mps=0.05))
    seen = []
    for run in range(3):
        rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(0, run)))
        d, q = _run_config(cfg, scen, rng)
        T, a = d.approach.duration_s, d.divert.max_accel_mps2
        assert a * T * T / 6.0 == pytest.approx(10.0)                         # envelope radius from rest
        p0, v0 = np.array(d.initial_offset_m), np.array(d.initial_rate_mps)
        assert reachable(np.zeros(2), p0, v0, T, a)                              # the nominal site
        assert reachable(q, p0, v0, T, a)                                        # the zone's centre
        assert np.array(d.site_xy_m) + q == pytest.approx(scen.safe_zone.center_m)
        # brute force: every reachable offset of the first frame is on the map, with the lander
        g = np.linspace(-40, 40, 801)
        G = np.stack(np.meshgrid(g, g), -1)
        r = G[reachable(G, p0, v0, T, a)]
        half = 0.5 * d.map_size_m
        assert r.size and np.abs(r).max() + d.lander.extent_m <= half
        x0, x1, y0, y1 = scen.dem.extent_m
        assert x0 <= d.site_xy_m[0] - half and d.site_xy_m[0] + half <= x1
        assert y0 <= d.site_xy_m[1] - half and d.site_xy_m[1] + half <= y1
        seen.append(tuple(q))
    assert len(set(seen)) == 3                                                   # offsets are drawn


# --------------------------------------------------------------------------- statistics

def test_mcnemar_exact_by_hand():
    # 7 runs where only a succeeded, 2 where only b did: p = 2 sum_{k<=2} C(9, k) / 2^9
    a = [True] * 7 + [False] * 2 + [True] * 5 + [False] * 3
    b = [False] * 7 + [True] * 2 + [True] * 5 + [False] * 3
    t = mcnemar(a, b)
    assert (t["a_only"], t["b_only"]) == (7, 2)
    assert t["p_value"] == pytest.approx(2 * (1 + 9 + 36) / 512)
    assert mcnemar([True, False], [True, False])["p_value"] == 1.0           # no discordant pair
    with pytest.raises(ValueError, match="paired"):
        mcnemar([True], [True, False])


def _row(terrain, run, multi, single):
    """A record: (safe, status) per strategy."""
    r = dict.fromkeys(RECORD_KEYS, 0.0)
    r.update(terrain=terrain, run=run, n_retargets=0, n_unreachable_rejections=0)
    for w, (safe, status) in (("multi", multi), ("single", single)):
        r.update({f"{w}_safe": safe, f"{w}_lander_safe": safe, f"{w}_disc_safe": True, f"{w}_status": status,
                  f"{w}_in_zone": safe})
    return r


def test_summary_counts_by_hand():
    ok, no = "ok", "no_safe_site"
    rows = [_row("a", 0, (True, ok), (False, ok)),      # multi safe; single a false-safe claim
            _row("a", 1, (True, ok), (True, ok)),
            _row("a", 2, (False, no), (False, ok)),     # multi says no site; single false safe
            _row("b", 0, (False, ok), (True, ok))]      # multi false safe
    s = summarise_descents(rows)
    a = s["a"]
    assert a["truly_safe"]["multi_frame"]["k"] == 2 and a["truly_safe"]["single_shot"]["k"] == 1
    assert a["truly_safe"]["paired"] == {"multi_only": 1, "single_only": 0, "p_value": 1.0}
    assert a["false_safe"]["multi_frame"]["k"] == 0 and a["false_safe"]["single_shot"]["k"] == 2
    assert a["false_safe"]["paired"]["single_only"] == 2 and a["false_safe"]["paired"]["p_value"] == 0.5
    assert a["no_site"]["multi_frame"]["k"] == 1 and a["no_site"]["single_shot"]["k"] == 0
    assert a["multi_frame_claims"]["claimed_safe"] == 2 and a["single_shot_claims"]["claimed_safe"] == 3
    lo, hi = a["truly_safe"]["multi_frame"]["ci95"]                            # Wilson, 2 of 3
    z = 1.959963984540054
    c, h = (2 / 3 + z * z / 6) / (1 + z * z / 3), z / (1 + z * z / 3) * math.sqrt(2 / 9 / 3 + z * z / 36)
    assert (lo, hi) == pytest.approx((c - h, c + h), rel=1e-9)
    assert s["all"]["runs"] == 4 and s["all"]["false_safe"]["multi_frame"]["k"] == 1


# --------------------------------------------------------------------------- resume and workers

TINY = DescentCampaignConfig(
    ("steep", "rock-carpet-sparse"), runs=2, seed=5,
    descent=DescentConfig(frames=2, lidar=FlashLidar(pixels=32), cell_size_m=0.5),
    dispersion=Dispersion(envelope_radius_m=2.0))


def _det(rows):
    return [{k: v for k, v in r.items() if not k.startswith("t_")} for r in rows]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("dc") / "w0")
    rows, summary = run_descent_campaign(TINY, out, workers=0)
    return out, rows, summary


def test_records_identical_for_0_1_2_workers(tiny, tmp_path):
    out, r0, s0 = tiny
    assert [tuple(r) for r in r0] == [RECORD_KEYS] * 4
    assert [(r["terrain"], r["run"]) for r in r0] == [(t, i) for t in TINY.terrains for i in range(2)]
    for w in (1, 2):
        rw, sw = run_descent_campaign(TINY, str(tmp_path / f"w{w}"), workers=w)
        assert _det(rw) == _det(r0)
        assert sw["all"]["truly_safe"] == s0["all"]["truly_safe"]
    with open(os.path.join(out, "runs.json")) as fh:
        assert _det(json.load(fh)["runs"]) == _det(r0)
    assert {"campaign.json", "parts", "runs.json", "summary.json", "report.md"} <= set(os.listdir(out))
    assert "McNemar" in open(os.path.join(out, "report.md")).read()


def test_records_carry_the_frames_registration(tiny):
    """Each descent's record says how its later frames were registered to the map and how far
    the navigation had put them (the simulation's truth), before and after."""
    _, rows, _ = tiny
    for r in rows:
        assert r["registration"] == "auto"
        n_later = TINY.descent.frames - 1
        assert 0 <= r["n_frames_registered"] + r["n_frames_height_only"] <= n_later
        if r["n_frames_registered"]:
            assert r["misregistration_rms_m"] > 0 and r["residual_rms_m"] is not None
            assert r["residual_rms_m"] < r["misregistration_rms_m"]
    off = run_descent(replace(TINY, descent=replace(TINY.descent, registration="none")), 0, 0)
    assert off["registration"] == "none" and off["n_frames_registered"] == off["n_frames_height_only"] == 0


def test_a_killed_campaign_resumes_with_nothing_lost_or_duplicated(tiny, tmp_path, capsys):
    _, r0, _ = tiny
    out = str(tmp_path / "c")
    with pytest.raises(KeyboardInterrupt):
        run_descent_campaign(TINY, out, workers=0, _stop_after=1)
    parts = os.path.join(out, "parts")
    assert len(os.listdir(parts)) == 1
    first = os.listdir(parts)[0]
    mtime = os.stat(os.path.join(parts, first)).st_mtime_ns
    with pytest.raises(ValueError, match="already holds a campaign"):
        run_descent_campaign(TINY, out, workers=0)
    other = DescentCampaignConfig(TINY.terrains, runs=3, seed=5, descent=TINY.descent, dispersion=TINY.dispersion)
    with pytest.raises(ValueError, match="other parameters"):
        run_descent_campaign(other, out, workers=0, resume=True)
    # a torn part (a kill during a write that was not atomic) is recomputed, with a warning
    with pytest.raises(KeyboardInterrupt):
        run_descent_campaign(TINY, out, workers=0, resume=True, _stop_after=1)
    torn = sorted(n for n in os.listdir(parts) if n != first)[0]
    with open(os.path.join(parts, torn), "w") as fh:
        fh.write('{"records": [')
    rows, _ = run_descent_campaign(TINY, out, workers=2, resume=True)
    assert "is empty or corrupt" in capsys.readouterr().err
    assert os.stat(os.path.join(parts, first)).st_mtime_ns == mtime          # not recomputed
    assert len(os.listdir(parts)) == 4
    assert _det(rows) == _det(r0)                                            # as a fresh run


def test_cli_campaign_and_its_errors(tiny, tmp_path, capsys):
    work = tmp_path
    out = tmp_path / "cli"
    argv = ["descent", "--terrain", "steep", "--runs", "1", "--frames", "2", "--pixels", "32", "--gsd", "0.5",
            "--envelope", "2", "--seed", "5", "--workers", "0", "--out", out]
    rc, so, err = _run(argv)
    assert rc == 0, err
    assert "truly safe" in so and "McNemar" in so
    with open(out / "runs.json") as fh:
        rows = json.load(fh)["runs"]
    assert _det(rows) == _det(tiny[1][:1])                                   # the same run as the API's
    check(argv, 1, "already holds a campaign; use --resume", work=work)
    rc, so, err = _run(argv + ["--resume"])
    assert rc == 0, err
    check(["descent", "--terrain", "steep", "--runs", "1", "--map-size", "20", "--out", tmp_path / "x"], 2,
          "--map-size applies to one descent", work=work)
    check(["descent", "--terrain", "steep", "--resume", "--out", tmp_path / "x"], 2,
          "--resume applies to a campaign", work=work)
    check(["descent", "--terrain", "steep", "--runs", "1", "--envelope", "60", "--out", tmp_path / "x"], 1,
          "does not fit", work=work)
    # one descent prints its delta-v and terminal phase
    rc, so, err = _run(["descent", "--terrain", "steep", "--frames", "2", "--pixels", "32", "--map-size", "12",
                        "--no-figures", "--out", tmp_path / "one"])
    assert rc in (0, 3), err
    assert "lateral delta-v" in so and "terminal descent 15 s at 2 m/s" in so


def test_the_viewer_names_a_descent_campaign_finished_or_not(tiny, tmp_path):
    from lunarhda.viewer import ViewerInputError, load_result

    with pytest.raises(ViewerInputError, match="holds a descent campaign"):
        load_result(tiny[0])
    out = str(tmp_path / "k")
    with pytest.raises(KeyboardInterrupt):
        run_descent_campaign(TINY, out, workers=0, _stop_after=1)
    with pytest.raises(ViewerInputError, match="holds a descent campaign"):
        load_result(out)
