"""Frames registered to the fused map (issue 25): the height-map ICP, its refusals, and the
descent with and without it."""
import math

import numpy as np
import pytest

from lunarhda.core.registration import surface_normal_equations, surface_residuals
from lunarhda.descent import DescentConfig, FlashLidar, NavigationError, simulate_descent
from lunarhda.registration import (Registration, RegistrationConfig, _bilinear, _normal_equations_reference,
                                   _residuals_reference, height_image, register_dems, register_exhaustive)
from lunarhda.terrain import Dem

S_REF = 0.1          # reference terrain grid, m
N_REF = 301          # 30 m x 30 m
CELL = 0.25          # registration grid, m


def boulders(seed=0, n=70):
    """30 m of gently sloping ground with ``n`` Gaussian mounds (0.2-0.8 m high, 0.3-1 m wide)."""
    rng = np.random.default_rng(seed)
    x = S_REF * np.arange(N_REF)
    X, Y = np.meshgrid(x, x)
    z = 5.0 + 0.02 * X - 0.01 * Y
    for cx, cy, h, w in zip(rng.uniform(0, 30, n), rng.uniform(0, 30, n), rng.uniform(0.2, 0.8, n),
                            rng.uniform(0.3, 1.0, n)):
        z += h * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * w * w))
    return Dem(z, S_REF)


def ground_points(dem, lo, hi, n, rng, sigma=0.02):
    """``n`` returns uniform over [lo, hi]^2 on the terrain, height noise ``sigma``."""
    xy = rng.uniform(lo, hi, (n, 2))
    z = _bilinear(dem.z_m, xy[:, 0] / dem.cell_size_m, xy[:, 1] / dem.cell_size_m) + rng.normal(0, sigma, n)
    return np.column_stack([xy, z])


def misplace(P, c, shift, yaw, dz, tilt):
    """The mapped points whose correction (``Registration.apply`` about ``c``) is ``P``."""
    cs, sn = math.cos(-yaw), math.sin(-yaw)
    qx, qy = P[:, 0] - shift[0] - c[0], P[:, 1] - shift[1] - c[1]
    mx, my = c[0] + cs * qx - sn * qy, c[1] + sn * qx + cs * qy
    mz = P[:, 2] - dz - tilt[0] * (mx - c[0]) - tilt[1] * (my - c[1])
    return np.column_stack([mx, my, mz])


GRID = dict(origin_m=(3.0, 3.0), shape=(97, 97), cell_size_m=CELL)      # 24 m x 24 m


def image(points):
    return Dem(height_image(points, GRID["origin_m"], GRID["shape"], CELL), CELL, GRID["origin_m"])


def two_scans(seed, shift, yaw, dz, tilt, terrain=None, sigma=0.02):
    rng = np.random.default_rng(seed)
    dem = boulders() if terrain is None else terrain
    fixed = ground_points(dem, 3.0, 27.0, 60000, rng, sigma)
    true = ground_points(dem, 7.0, 23.0, 30000, rng, sigma)
    mapped = misplace(true, (15.0, 15.0), shift, yaw, dz, tilt)
    return image(mapped), image(fixed), mapped, true


# --------------------------------------------------------------------------- the fit


def test_injected_shift_yaw_tilt_and_height_offset_recovered():
    # hand-set: 0.37 m / -0.22 m (1.5 and 0.9 cells), 5 mrad of yaw, 0.15 m up, 2 and -1 mm/m of tilt
    shift, yaw, dz, tilt = (0.37, -0.22), 5e-3, 0.15, (2e-3, -1e-3)
    moving, fixed, mapped, true = two_scans(1, shift, yaw, dz, tilt)
    reg = register_dems(moving, fixed)
    assert reg.applied and reg.reason == "registered"
    assert reg.yaw_rad == pytest.approx(yaw, abs=1e-3)
    assert reg.tilt == pytest.approx(tilt, abs=3e-4)
    back = reg.apply(mapped)
    err = back - true
    # every corrected return within 3 cm horizontally and 1 cm vertically of where it truly is
    assert np.abs(err[:, :2]).max() < 0.03
    assert np.abs(err[:, 2]).max() < 0.01
    # against 0.42 m and 0.15 m before
    assert np.hypot(*(mapped - true)[:, :2].mean(axis=0)) > 0.4
    assert reg.correction_rad == pytest.approx((tilt[1], -tilt[0], yaw), abs=1e-3)


@pytest.mark.parametrize("shift,dz", [((0.6, 0.35), -0.3), ((-0.85, 0.1), 0.05)])
def test_shift_and_offset_agree_with_the_exhaustive_search(shift, dz):
    moving, fixed, mapped, true = two_scans(2, shift, 0.0, dz, (0.0, 0.0))
    reg = register_dems(moving, fixed)
    bx, by, bz = register_exhaustive(moving, fixed, max_shift_m=1.0, step_m=0.025)
    assert reg.applied
    # the brute force finds the truth to its grid step, the fit to a centimetre, and they agree
    assert (bx, by) == pytest.approx(shift, abs=0.0251)
    assert reg.shift_m == pytest.approx(shift, abs=0.01)
    assert reg.shift_m == pytest.approx((bx, by), abs=0.03)
    assert bz == pytest.approx(dz, abs=0.01) and reg.dz_m == pytest.approx(dz, abs=0.01)


def test_flat_and_uniformly_sloping_ground_refused_horizontally():
    x = S_REF * np.arange(N_REF)
    X, Y = np.meshgrid(x, x)
    for z in (np.full(X.shape, 5.0), 5.0 + 0.1 * X + 0.05 * Y):
        moving, fixed, mapped, true = two_scans(3, (0.3, 0.2), 0.0, 0.1, (1e-3, 0.0), terrain=Dem(z, S_REF))
        reg = register_dems(moving, fixed)
        assert not reg.horizontal
        assert reg.reason.startswith("height only: featureless"), reg.reason
        assert reg.texture_ratio < RegistrationConfig().min_texture_ratio
        # no shift, no yaw: the navigation's place kept; the points move only vertically
        assert reg.shift_m == (0.0, 0.0) and reg.yaw_rad == 0.0
        back = reg.apply(mapped)
        assert np.array_equal(back[:, :2], mapped[:, :2])
        # the height offset and tilt, which flat ground does show, are corrected
        if np.ptp(z) == 0:
            assert reg.dz_m == pytest.approx(0.1, abs=0.005) and reg.tilt == pytest.approx((1e-3, 0.0), abs=2e-4)
            assert np.abs(back[:, 2] - true[:, 2]).mean() < 0.02


def test_ridges_without_features_along_them_refused_horizontally():
    # relief across x only: a shift along y is unobservable, so no horizontal correction
    x = S_REF * np.arange(N_REF)
    X, Y = np.meshgrid(x, x)
    moving, fixed, mapped, true = two_scans(9, (0.3, 0.2), 0.0, 0.1, (0.0, 0.0),
                                            terrain=Dem(5.0 + 0.3 * np.sin(1.3 * X), S_REF))
    reg = register_dems(moving, fixed)
    assert not reg.horizontal and reg.reason.startswith("height only: featureless"), reg.reason
    assert reg.shift_m == (0.0, 0.0)
    assert np.array_equal(reg.apply(mapped)[:, :2], mapped[:, :2])


def test_small_overlap_refused():
    rng = np.random.default_rng(4)
    dem = boulders()
    fixed = image(ground_points(dem, 3.0, 10.0, 20000, rng))
    moving = image(ground_points(dem, 9.0, 26.0, 30000, rng))      # 1 m of 17 m in common
    reg = register_dems(moving, fixed)
    assert not reg.applied and reg.reason.startswith("overlap too small"), reg.reason
    with pytest.raises(ValueError, match="share one grid"):
        register_dems(moving, Dem(fixed.z_m[:-1], CELL, GRID["origin_m"]))


def test_registration_is_deterministic():
    moving, fixed, _, _ = two_scans(5, (0.2, 0.1), 1e-3, 0.05, (0.0, 0.0))
    assert register_dems(moving, fixed) == register_dems(moving, fixed)


def test_config_validation():
    with pytest.raises(ValueError, match="min_overlap_fraction"):
        RegistrationConfig(min_overlap_fraction=1.5)
    with pytest.raises(ValueError, match="smoothing_cells"):
        RegistrationConfig(smoothing_cells=())
    with pytest.raises(ValueError, match="unknown registration 'icp'"):
        DescentConfig(registration="icp")
    with pytest.raises(TypeError, match="registration_config"):
        DescentConfig(registration_config={"max_shift_m": 1.0})


@pytest.mark.kernels
def test_kernels_match_the_numpy_reference():
    rng = np.random.default_rng(6)
    zf = rng.normal(0, 0.3, (30, 40))
    zf[5:8, 10:14] = np.nan
    gx, gy = np.gradient(zf, 0.25)[::-1]
    n = 500
    x, y = rng.uniform(-1.0, 11.0, n), rng.uniform(-1.0, 8.0, n)
    z = rng.normal(0, 0.3, n)
    theta = np.array([0.13, -0.07, 0.02, 1e-3, -2e-3, 4e-3])
    args = (zf, gx, gy, x, y, z, theta, 5.0, 4.0, 0.0, 0.0, 0.25)
    r, r_ref = surface_residuals(*args), _residuals_reference(*args)
    assert np.array_equal(np.isnan(r), np.isnan(r_ref)) and 0 < np.isnan(r).sum() < n
    assert np.allclose(r, r_ref, equal_nan=True, atol=1e-12)
    for tukey, c in ((True, 4.685), (False, 1.345)):
        H, g, ws, used = surface_normal_equations(*args, 0.2, tukey, c)
        H_ref, g_ref, ws_ref, used_ref = _normal_equations_reference(*args, 0.2, tukey, c)
        assert used == used_ref == int(np.isfinite(r_ref).sum())
        assert np.allclose(H, H_ref, rtol=1e-10, atol=1e-10) and np.allclose(g, g_ref, rtol=1e-10, atol=1e-10)
        assert ws == pytest.approx(ws_ref, rel=1e-12)


def test_registration_record_is_json_ready():
    import json

    rec = Registration(False, "overlap too small: 3 nodes").to_record()
    assert rec["sigma_m"] is None and rec["shift_m"] == [0.0, 0.0]
    json.dumps(rec, allow_nan=False)


# --------------------------------------------------------------------------- in the descent

SITE = (15.0, 15.0)


def small(**kw):
    base = dict(lidar=FlashLidar(pixels=64, range_sigma_m=0.02), frames=5, map_size_m=12.0, cell_size_m=0.25,
                site_xy_m=SITE)
    base.update(kw)
    return DescentConfig(**base)


# attitude errors only (0.5 mrad bias: 0.5 m at the first frame's 1000 m), no position error
ATTITUDE = NavigationError(0.0, 5e-4, 0.0, 1e-4)


@pytest.fixture(scope="module")
def descents():
    ref = boulders(7, 120)
    out = {}
    for mode in ("none", "auto"):
        out[mode] = simulate_descent(ref, small(navigation=ATTITUDE, registration=mode), 11)
    return out


def test_registration_lowers_the_disagreement_term(descents):
    off, on = descents["none"], descents["auto"]
    assert all(f.registration == "off" for f in off.frames)
    assert on.frames[0].registration == "reference frame"
    assert all(f.registration == "registered" for f in on.frames[1:]), [f.registration for f in on.frames]
    # the same seed: the same navigation errors; frame 1 is taken before the maps differ, so
    # it is the same capture, misregistered alike (later frames point at each map's target)
    assert off.frames[1].misregistration_m == pytest.approx(on.frames[1].misregistration_m, abs=1e-12)
    # the frames were misregistered by decimetres; registered, by a few centimetres
    before = [f.misregistration_rms_m for f in on.frames[1:]]
    after = [f.residual_rms_m for f in on.frames[1:]]
    assert min(before) > 0.1
    assert max(after) < 0.05
    # so the fused map's disagreement term is lower after every frame (and halved at the end)
    for a, b in zip(off.frames[1:], on.frames[1:]):
        assert b.disagreement_m < a.disagreement_m
    assert on.frames[-1].disagreement_m < 0.5 * off.frames[-1].disagreement_m


def test_registered_descent_logs_the_correction_in_the_record(descents):
    rec = descents["auto"].to_record()
    assert rec["parameters"]["registration"] == "auto"
    f = rec["frames"][2]
    assert f["registration"] == "registered" and len(f["correction_m"]) == 3
    assert f["registration_detail"]["applied"] is True
    # the correction undoes the frame's misregistration (horizontal, to a few centimetres)
    assert np.hypot(f["correction_m"][0] + f["misregistration_m"][0],
                    f["correction_m"][1] + f["misregistration_m"][1]) < 0.05
    assert "register" in f["stage_ms"]


def test_flat_ground_descent_keeps_the_navigation_place():
    x = S_REF * np.arange(N_REF)
    X, Y = np.meshgrid(x, x)
    flat = Dem(5.0 + 0.0 * X, S_REF)
    a = simulate_descent(flat, small(navigation=ATTITUDE, registration="auto", frames=3), 12)
    assert all(f.registration.startswith("height only: featureless") for f in a.frames[1:])
    assert all(f.correction_m[:2] == (0.0, 0.0) and f.correction_rad[2] == 0.0 for f in a.frames)
    # horizontally as misregistered as navigation left it; vertically corrected
    for f in a.frames[1:]:
        assert f.residual_m[:2] == pytest.approx(f.misregistration_m[:2], abs=1e-12)
        assert abs(f.residual_m[2]) < 0.25 * abs(f.misregistration_m[2])


def test_registered_descent_is_deterministic(descents):
    again = simulate_descent(boulders(7, 120), small(navigation=ATTITUDE, registration="auto"), 11)
    first = descents["auto"]
    assert np.array_equal(again.map.z_m, first.map.z_m, equal_nan=True)
    for a, b in zip(again.frames, first.frames):
        assert (a.correction_m, a.correction_rad, a.registration) == (b.correction_m, b.correction_rad,
                                                                       b.registration)


# --------------------------------------------------------------------------- command line

def test_cli_descent_registration_option(tmp_path, capsys):
    import json

    from lunarhda.cli import main
    from test_contract import check

    dem = tmp_path / "boulders.npy"
    np.save(dem, boulders(7, 120).z_m)
    base = ["descent", "--terrain", str(dem), "--cell-size", "0.1", "--pixels", "64", "--map-size", "12",
            "--frames", "3", "--nav-position-sigma", "0", "--nav-attitude-sigma", "0.03", "--no-figures"]
    recs = {}
    for mode in ("none", "auto"):
        assert main(base + ["--registration", mode, "--out", str(tmp_path / mode)]) in (0, 3)
        recs[mode] = json.loads((tmp_path / mode / "result.json").read_text())
    text = capsys.readouterr().out
    assert "registration off: every frame fused with the navigation pose" in text
    assert "registration: 2 of 2 frames registered to the map" in text
    assert recs["auto"]["parameters"]["registration"] == "auto"
    assert [f["registration"] for f in recs["auto"]["frames"]] == ["reference frame", "registered", "registered"]
    assert [f["registration"] for f in recs["none"]["frames"]] == ["off"] * 3
    assert recs["auto"]["frames"][2]["disagreement_m"] < recs["none"]["frames"][2]["disagreement_m"]
    # a bad choice: exit 2, one line naming the option and the choices, nothing written
    work = tmp_path / "bad"
    work.mkdir()
    check(base + ["--registration", "icp", "--out", str(work / "out")], 2, "--registration", work=work)


# --------------------------------------------------------------------------- the stream

def test_stream_registers_a_drifted_frame():
    import lunarhda as hda

    rng = np.random.default_rng(8)
    dem = boulders()
    first = ground_points(dem, 3.0, 27.0, 60000, rng)
    second_true = ground_points(dem, 6.0, 24.0, 40000, rng)
    second = misplace(second_true, (15.0, 15.0), (0.3, -0.2), 0.0, 0.1, (0.0, 0.0))   # a drifting pose
    cfg = hda.HdaConfig(gsd_m=CELL)
    out = {}
    for mode in ("none", "auto"):
        fs = hda.FrameStream(cfg, level="none", origin_m=GRID["origin_m"], shape=GRID["shape"], rng=0,
                             registration=mode)
        a = fs.add(first)
        b = fs.add(second)
        out[mode] = (a, b, fs)
    a, b, fs = out["auto"]
    assert a.registration is None and b.registration.applied and b.registration.horizontal
    assert b.registration.shift_m == pytest.approx((0.3, -0.2), abs=0.02)
    assert b.to_record()["registration"]["reason"] == "registered" and "register" in b.timings_ms
    assert out["none"][1].registration is None
    # the fused map against the one the frames give where they truly are
    ideal = hda.FrameStream(cfg, level="none", origin_m=GRID["origin_m"], shape=GRID["shape"], rng=0,
                            registration="none")
    ideal.add(first)
    want = ideal.add(second_true).dem.z_m
    err = {m: np.nanmedian(np.abs(out[m][1].dem.z_m - want)) for m in out}
    assert err["auto"] < 0.2 * err["none"], err
    with pytest.raises(ValueError, match="unknown registration"):
        hda.FrameStream(cfg, registration="yes")
