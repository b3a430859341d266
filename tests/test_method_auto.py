"""Issue 22, "the default for big clouds": ``--method auto``, the levelling RANSAC, the
progress estimates and the figures drawn once.

* ``method="auto"`` (``HdaConfig``'s and the CLI's default) runs the exact LMedS up to
  ``AUTO_EXACT_MAX_POINTS`` window points and the fast method above, and ``result.json``
  says which ran and why; where it picks the fast method, the fast method agrees with the
  exact one at least as well as the exact one agrees with itself (the criterion of
  ``tests/test_planes.py``).
* ``level.dominant_plane`` (one parallel kernel) gives the answer of the plain loop it
  replaced (``level._dominant_plane_reference``) for the same seed.
* a progress line that has outrun its estimate says so.
* every panel PNG is the panel's part of ``overview.png``, pixel for pixel.
"""
import json
import os
from dataclasses import replace

import numpy as np
import pytest
from test_contract import KINECT, _run, check, samples  # noqa: F401  (samples: fixture)

from lunarhda.footprint import Footprint
from lunarhda.io import write_geotiff
from lunarhda.level import _dominant_plane_reference, dominant_plane
from lunarhda.pipeline import HdaConfig, run_hda
from lunarhda.planes import PlaneFitConfig, fit_planes
from lunarhda.planes.config import AUTO_EXACT_MAX_POINTS
from lunarhda.terrain import Dem


# ------------------------------------------------------------------ the choice by size

def test_auto_is_exact_up_to_the_limit_and_fast_above():
    auto = PlaneFitConfig(method="auto")           # 5 m footprint at 0.1 m: 51 x 51 window
    side = 51
    rows = AUTO_EXACT_MAX_POINTS // (side * side * 100)
    at = auto.resolved((rows, 100), 0.1)
    above = auto.resolved((rows + 1, 100), 0.1)
    assert rows * 100 * side * side <= AUTO_EXACT_MAX_POINTS < (rows + 1) * 100 * side * side
    assert (at.method, above.method) == ("exact", "fast")
    assert "51 x 51 window" in at.method_choice and at.method_choice.startswith("auto: exact")
    assert above.method_choice.startswith("auto: fast")
    # everything but the method is kept
    assert replace(above, method="auto", method_choice=None) == auto


def test_auto_keeps_the_exact_method_where_the_fast_one_does_not_apply():
    disk = PlaneFitConfig(method="auto", footprint=Footprint(5.0, "disk")).resolved((1000, 1000), 0.1)
    assert disk.method == "exact" and "square footprint" in disk.method_choice
    rough = PlaneFitConfig(method="auto", roughness="footprint_max").resolved((1000, 1000), 0.1)
    assert rough.method == "exact"


def test_a_given_method_is_not_changed():
    for m in ("exact", "fast"):
        cfg = PlaneFitConfig(method=m)
        assert cfg.resolved((5000, 5000), 0.1) is cfg
        rec = cfg.to_record()
        assert (rec["method"], rec["method_requested"], rec["method_choice"]) == (m, m, None)
    assert PlaneFitConfig().method == "exact"          # the library's fit_planes: the thesis
    assert HdaConfig().planes.method == "auto"          # the pipeline's and the CLI's default


def test_fit_planes_auto_is_the_chosen_method_bit_for_bit():
    g = np.random.default_rng(3)
    small = Dem(g.normal(0, 0.02, (40, 40)), 0.5)        # 7 x 7 window: exact
    big = Dem(g.normal(0, 0.02, (130, 130)), 0.1)        # 51 x 51 window: 4.4e7 points, fast
    for dem, method in ((small, "exact"), (big, "fast")):
        a = fit_planes(dem, PlaneFitConfig(method="auto"), 5)
        b = fit_planes(dem, PlaneFitConfig(method=method), 5)
        assert np.array_equal(a.slope_rad, b.slope_rad, equal_nan=True)
        assert np.array_equal(a.roughness_m, b.roughness_m, equal_nan=True)
        assert (a.robust_mask is None) == (method == "exact")


def test_where_auto_picks_fast_is_where_its_agreement_with_exact_is_tested():
    # tests/test_planes.py's test_fast_agrees_with_exact_as_well_as_exact_agrees_with_itself
    # checks the fast method on 120 x 120-cell crops of the Monte Carlo terrains with the
    # 51 x 51 window (3.7e7 points): auto hands exactly that map to the fast method, and
    # the pipeline's planes are then the fast method's, bit for bit
    from lunarhda.scenarios import make_scenario

    z = make_scenario("lunar-rough", 0).dem.z_m[560:680, 600:720]
    dem = Dem(z + np.random.default_rng(0).normal(0, 0.02, z.shape), 0.1)
    res = run_hda(dem, HdaConfig(noise="none", min_psafe=None), rng=1)
    assert res.config.planes.method == "fast"
    assert res.to_record()["parameters"]["lmeds"]["method_requested"] == "auto"
    f = fit_planes(dem, PlaneFitConfig(method="fast"), rng=np.random.default_rng(1))
    assert np.array_equal(res.planes.slope_rad, f.slope_rad, equal_nan=True)
    # and the first size below the limit stays exact: 86 x 86 cells x 51 x 51 = 1.9e7
    assert PlaneFitConfig(method="auto").resolved((86, 86), 0.1).method == "exact"


def test_result_json_records_the_method_that_ran(samples, tmp_path):
    out = tmp_path / "small"
    rc, _, _ = _run(["designate", samples / "cloud.npy", "--out", out, "--no-figures", "--noise", "none"])
    assert rc in (0, 3)
    lm = json.loads((out / "result.json").read_text())["parameters"]["lmeds"]
    assert (lm["method"], lm["method_requested"]) == ("exact", "auto")
    assert lm["method_choice"].startswith("auto: exact LMedS")
    # a map of 200 x 200 cells with the 51 x 51 window of 5 m at 0.1 m: 1e8 points, fast
    dem = tmp_path / "big.tif"
    g = np.random.default_rng(1)
    write_geotiff(str(dem), Dem(g.normal(0, 0.01, (200, 200)), 0.1, (0.0, 0.0), "EPSG:32615"))
    rc, _, _ = _run(["designate", dem, "--out", tmp_path / "big", "--no-figures", "--noise", "none"])
    assert rc in (0, 3)
    lm = json.loads((tmp_path / "big" / "result.json").read_text())["parameters"]["lmeds"]
    assert (lm["method"], lm["method_requested"]) == ("fast", "auto")
    assert "> 2e+07" in lm["method_choice"]
    # an explicit method stays explicit
    rc, _, _ = _run(["designate", dem, "--out", tmp_path / "ex", "--no-figures", "--noise", "none",
                     "--method", "exact", "--footprint", "1"])
    lm = json.loads((tmp_path / "ex" / "result.json").read_text())["parameters"]["lmeds"]
    assert (lm["method"], lm["method_requested"], lm["method_choice"]) == ("exact", "exact", None)


def test_an_unknown_method_is_a_usage_error(samples, tmp_path):
    check(["designate", samples / "cloud.npy", "--out", tmp_path / "o", "--method", "turbo"], 2,
          "invalid choice: 'turbo'", work=tmp_path, inputs=[samples / "cloud.npy"])


# ------------------------------------------------------------------ levelling

@pytest.mark.kernels
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dominant_plane_is_the_reference_loop(seed):
    g = np.random.default_rng(seed)
    n = 3000
    floor = np.column_stack([g.uniform(-1, 1, n), g.uniform(-1, 1, n), g.normal(0, 0.003, n)])
    box = np.column_stack([g.uniform(0, 0.4, n // 3), g.uniform(0, 0.4, n // 3), g.uniform(0, 0.3, n // 3)])
    tilt = np.deg2rad(30.0 * seed)
    R = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    P = np.vstack([floor, box]) @ R.T + [0.1, -0.2, 1.5]
    for kw in ({}, {"sample": 500, "trials": 40}):
        n1, c1, i1 = dominant_plane(P, seed, **kw)
        n2, c2, i2 = _dominant_plane_reference(P, seed, **kw)
        assert np.array_equal(i1, i2)
        assert np.abs(n1 - n2).max() < 1e-9 and np.abs(c1 - c2).max() < 1e-9
    assert abs(n1 @ R[:, 2]) > 0.999          # the floor, not the box


def test_dominant_plane_on_the_kinect_frame_is_the_reference_loop():
    from lunarhda.io import read

    P = read(KINECT + ".pcd").points_m()
    n1, c1, i1 = dominant_plane(P, 0)
    n2, c2, i2 = _dominant_plane_reference(P, 0)
    assert np.array_equal(i1, i2) and i1.mean() > 0.7          # the floor: 73 % of the points
    assert np.abs(n1 - n2).max() < 1e-9 and np.abs(c1 - c2).max() < 1e-9


# ------------------------------------------------------------------ progress estimates

def test_a_stage_past_its_estimate_says_so(monkeypatch, capsys):
    from lunarhda import cli

    clock = [100.0]
    monkeypatch.setattr(cli.time, "monotonic", lambda: clock[0])
    rep = cli._Reporter(enabled=True)
    rep("fitting smooth planes on 10 x 10 cells (exact method, 3 x 3 window)", 4.0)
    rep.tick()
    clock[0] += 3.0
    rep.tick()
    clock[0] += 13.0
    rep.tick()                                   # 16 s: past the 4 s estimate
    err = capsys.readouterr().err.splitlines()
    assert err[0].endswith("window): about 4 s (Ctrl-C stops)")
    assert err[1] == "lunarhda: ... still fitting smooth planes on 10 x 10 cells: 16 s, longer than the 4 s estimated"
    # a stage without an estimate gets none invented after its "still working" line
    rep("lander P(safe) (thesis)")
    rep.tick()
    clock[0] += 6.0
    rep.tick()
    clock[0] += 20.0
    rep.tick()
    err = capsys.readouterr().err.splitlines()
    assert "still working after 6 s" in err[0]
    assert err[1] == "lunarhda: ... still lander P(safe): 26 s"


def test_the_exact_estimate_follows_a_timed_probe(monkeypatch):
    # the static per-point figure assumes idle cores; a long exact fit is preceded by a
    # small probe fit whose measured rate per window point scales it (a fake clock: the
    # probe "takes" 0.5 s)
    from lunarhda import pipeline
    from lunarhda.hazards import HazardThresholds

    cfg = HdaConfig(planes=PlaneFitConfig(footprint=Footprint(0.2), method="exact"),
                    thresholds=HazardThresholds.from_degrees(10, 0.02))
    dem = Dem(np.zeros((511, 534)), 0.0031)
    assert 2 * cfg.footprint.half_width(0.0031) + 1 == 67
    clock, probes = [0.0], []

    def fake_fit(d, c, rng=None, **kw):
        probes.append((d.shape, 2 * c.footprint.half_width(d.cell_size_m) + 1, c.method))
        clock[0] += 0.5

    monkeypatch.setattr(pipeline.time, "perf_counter", lambda: clock[0])
    monkeypatch.setattr(pipeline, "fit_planes", fake_fit)
    est = pipeline._plane_fit_estimate(dem, cfg)
    (warm, _, _), (shape, k, method) = probes       # a 5 x 5 call loads the kernel, untimed
    assert warm == (5, 5)
    assert k == 41 and method == "exact" and shape[0] * shape[1] * k * k < 0.02 * 511 * 534 * 67 * 67
    per_point = 0.5 / (shape[0] * shape[1] * k * k)
    assert est == pytest.approx(511 * 534 * (1e-6 + per_point * 67 * 67))
    # only known cells are fitted by the exact method: a map half unknown, half the time
    half = np.zeros((511, 534))
    half[:, 267:] = np.nan
    assert pipeline._plane_fit_estimate(Dem(half, 0.0031), cfg) == pytest.approx(est / 2)
    probes.pop()
    probes.pop()
    # a fit the static figure puts under 2 s is not probed, nor is the fast method
    assert pipeline._plane_fit_estimate(Dem(np.zeros((50, 50)), 0.0031), cfg) < 2.0
    fast = replace(cfg, planes=replace(cfg.planes, method="fast"))
    assert pipeline._plane_fit_estimate(dem, fast) == pipeline.plane_fit_seconds(511 * 534, 67 * 67, "fast")
    assert len(probes) == 2


# ------------------------------------------------------------------ figures

def test_every_panel_png_is_its_part_of_the_overview(samples, tmp_path):
    from PIL import Image

    out = tmp_path / "fig"
    rc, _, _ = _run(["designate", samples / "cloud.npy", "--out", out, "--min-psafe", "none"])
    assert rc == 0
    over = np.asarray(Image.open(out / "overview.png").convert("RGB"))
    names = ["lidar_points", "dem", "smooth_planes", "slope", "roughness", "dtnr", "dtns", "cost", "p_safe"]
    dpi = 110
    cw, ch = int(round(5.2 * dpi)), int(round(4.4 * dpi))
    for k, name in enumerate(names):
        img = np.asarray(Image.open(out / f"{name}.png").convert("RGB"))
        assert abs(img.shape[1] - cw) <= 1 and abs(img.shape[0] - ch) <= 1, name
        r, c = divmod(k, 3)
        y0 = over.shape[0] - int(round((3 * 4.4 + 0.45 - 0.45 - r * 4.4) * dpi))   # 3 rows, 0.45 in title
        x0 = int(round(c * 5.2 * dpi))
        assert np.array_equal(over[y0:y0 + img.shape[0], x0:x0 + img.shape[1]], img), name
        # a drawn panel, not a blank crop: many colours (map, colour bar, labels)
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, name
    assert sorted(p for p in os.listdir(out) if p.endswith(".png")) == sorted(n + ".png" for n in names + ["overview"])
