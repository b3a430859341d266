"""Detection limits and safety margins (issue 14): theory against simulation and by hand."""
import hashlib
import json
import math
import os

import numpy as np
import pytest

from lunarhda.detection import (SamplingGeometry, detection_limits, rock_detection, rock_gains,
                                simulate_rock_detection, slope_sigma_rad)
from lunarhda.hazards import THESIS_STRATEGIES, HazardThresholds
from lunarhda.lidar import LidarConfig, scan
from lunarhda.margins import MarginPolicy, parse_margin
from lunarhda.pipeline import HdaConfig, run_hda, simulate_single_shot
from lunarhda.terrain import Dem, add_rocks

GOLDEN = os.path.join(os.path.dirname(__file__), "data", "margin_none_golden.json")


def _binomial_band(p, n, k=3.0):
    return k * math.sqrt(p * (1 - p) / n)


def test_table31_detection_limit_matches_simulated_rate():
    lid = LidarConfig()
    g = SamplingGeometry.from_lidar(lid)
    dl = detection_limits(g, HazardThresholds(), 3)
    # the thesis sensor cannot promise a rock at the 0.3 m tolerance: its limit is far above
    assert 0.6 < dl.rock_height_m < 1.0 and dl.rock_below_limit and dl.tolerance_rock_probability < 0.01
    det, n = simulate_rock_detection(lid, dl.rock_height_m, 0.3, scans=3, rng=2)
    assert abs(det / n - dl.probability) < _binomial_band(dl.probability, n), (det, n)
    # and the tolerance rock itself goes unseen in the simulation as in the theory
    det0, n0 = simulate_rock_detection(lid, 0.3, 0.3, scans=1, rng=3)
    assert det0 / n0 < 0.02


def test_off_nadir_detection_probability_matches_simulation():
    lid = LidarConfig(off_nadir_rad=np.deg2rad(25.0), angle_sigma_rad=np.deg2rad(0.0075))
    g = SamplingGeometry.from_lidar(lid)
    assert g.phases is None and g.returns_per_cell < 0.8     # sparser, irregular phase
    h = 0.58                                                  # mid-curve, where the rate is most sensitive
    p = rock_detection(g, h, 0.3).probability
    assert 0.3 < p < 0.7
    det, n = simulate_rock_detection(lid, h, 0.3, scans=2, rng=4)
    assert abs(det / n - p) < _binomial_band(p, n)


def test_rock_on_dem_nodes_by_hand():
    # samples on the nodes (a DEM): a node sees the rock's profile at its own position, so
    # without noise a rock of radius a and height H beats T when a node lies within
    # rho = a sqrt(1 - (T/H)^2) of its centre; for rho < s/2 that is pi rho^2 / s^2
    s, a, H, T = 1.0, 0.5, 0.6, 0.3
    rho = a * math.sqrt(1 - (T / H) ** 2)
    g = SamplingGeometry.from_dem(s)
    gk, _ = rock_gains(g, 2 * a, positions=60)
    p = float(np.mean((H * gk.max(axis=1)) > T))
    assert p == pytest.approx(math.pi * rho * rho / (s * s), abs=0.01)
    # a rock centred on a node has gain 1, one centred between four nodes at s / sqrt(2) > a none
    assert gk.max() == pytest.approx(1.0, abs=0.02)


def test_slope_sigma_by_hand():
    # 3 x 3 window, s = 1: sum of x^2 over the window = 3 * (1 + 0 + 1) = 6
    assert slope_sigma_rad(0.06, 1.0, 1) == pytest.approx(math.atan(0.06 / math.sqrt(6.0)))


def _rock_dem(s, h, d, centre):
    """A level 12 m DEM sampled at s (the nodes are the samples) with one rock."""
    fine = Dem(np.zeros((1201, 1201)), 0.01)
    fine = add_rocks(fine, np.array([centre]), np.array([d]), np.array([h]))
    k = int(round(s / 0.01))
    return Dem(fine.z_m[::k, ::k].copy(), s)


def test_rock_between_nodes_flagged_with_margins_missed_without():
    s, T = 0.5, 0.3
    h, d = 0.36, 0.8                    # above the tolerance; half a cell from two nodes
    centre = (6.0 + 0.25, 6.0)
    # theory: the two nearest nodes hold h sqrt(1 - (0.25 / 0.4)^2) = 0.281 m < T: missed
    bump = h * math.sqrt(1 - (0.25 / 0.4) ** 2)
    assert bump < T
    dem = _rock_dem(s, h, d, centre)
    r, c = int(round(centre[1] / s)), int(round(6.0 / s))
    assert dem.z_m[r, c] == pytest.approx(bump, abs=0.01)
    plain = run_hda(dem, HdaConfig(margin=MarginPolicy("none")), rng=0)
    assert not plain.maps.rocks[r - 1:r + 2, c - 1:c + 2].any()
    # auto: a tolerance rock (0.3 m tall, 0.6 m wide) sampled off-peak on these nodes reaches
    # T * G_p, far under the 0.281 m bump; the rock map flags it
    auto = run_hda(dem, HdaConfig(margin=MarginPolicy("auto"), min_psafe=None), rng=0)
    gp = auto.maps.margins.gain
    assert T * gp < bump
    assert auto.maps.rocks[r, c] and auto.maps.rocks[r, c + 1]
    # at a sampling where the theory says the node sees more than T, no margin is needed
    fine = run_hda(_rock_dem(0.25, h, d, centre), HdaConfig(margin=MarginPolicy("none")), rng=0)
    assert fine.maps.rocks[int(round(6.0 / 0.25)), int(round(6.25 / 0.25))]


def test_margin_none_is_bit_identical_to_the_thesis_maps():
    from lunarhda.scenarios import SCENARIOS, make_scenario

    golden = json.load(open(GOLDEN))["terrains"]
    for name in SCENARIOS:
        scen = make_scenario(name, 0)
        # the thesis's maps and designation: no margin, no P(safe) threshold (P(safe) itself
        # is computed, and changes no map)
        _, base = simulate_single_shot(scen.dem, LidarConfig(), HdaConfig(margin=parse_margin("none"),
                                                                          min_psafe=None), 7)
        for s in THESIS_STRATEGIES:       # the golden file holds the thesis's four
            r = base if s == base.config.strategy else base.restrategise(s)
            d = r.designation
            hsh = hashlib.sha256()
            for a in (r.maps.integrated, r.maps.rocks, r.maps.slants, r.planes.roughness_m, r.planes.slope_rad):
                hsh.update(np.ascontiguousarray(a).tobytes())
            want = golden[name][s]
            assert (d.status, d.row, d.col, d.cost) == (want["status"], want["row"], want["col"], want["cost"])
            assert hsh.hexdigest() == want["sha256"], (name, s)
        # the sampling model is there for P(safe) (noise="auto"), and changes none of the maps
        assert base.maps.margins is None and base.regridded.sampling is not None
        # and the same measurement under auto then none gives the thesis's maps again
        again = base.with_margin("none")
        assert np.array_equal(again.maps.integrated, base.maps.integrated)


def test_auto_margin_derates_thresholds_from_the_sampling():
    from lunarhda.scenarios import make_scenario

    scen = make_scenario("rock-carpet-dense", 0)
    lid = LidarConfig(off_nadir_rad=np.deg2rad(25.0), angle_sigma_rad=np.deg2rad(0.0075))
    _, res = simulate_single_shot(scen.dem, lid, HdaConfig(margin=MarginPolicy("auto"), min_psafe=None), 1)
    m = res.maps.margins
    samp = res.regridded.sampling
    known = np.isfinite(samp.height_sigma_m)
    # rock threshold: never above the tolerance, at least the noise floor, else T * G_p
    assert (m.rock_threshold_m <= 0.3).all()
    floor = 3.0 * samp.height_sigma_m[known]
    assert np.allclose(m.rock_threshold_m[known], np.minimum(0.3, np.maximum(0.3 * m.gain, floor)))
    assert (m.slope_threshold_rad < np.deg2rad(5.0))[known].all()
    rec = res.to_record()
    assert rec["margins"]["mode"] == "auto" and rec["detection_limit"]["rock_below_limit"]
    assert any("detection limit" in w for w in rec["warnings"])
    # the thesis's maps on the same measurement flag fewer rocks
    assert res.maps.rocks.sum() > res.with_margin("none").maps.rocks.sum()


def test_margin_strings():
    assert parse_margin("auto").mode == "auto" and parse_margin("none").label == "none"
    assert parse_margin("0.1").rock_margin_m == 0.1
    for bad in ("fast", "-0.1", "nan", ""):
        with pytest.raises(ValueError, match="margin"):
            parse_margin(bad)
    with pytest.raises(ValueError, match="below the roughness tolerance"):
        run_hda(np.zeros((40, 40)), HdaConfig(margin=parse_margin("0.3")), cell_size_m=0.5)


def test_off_nadir_scan_geometry():
    lid = LidarConfig(off_nadir_rad=np.deg2rad(25.0), angle_sigma_rad=np.deg2rad(0.0075), samples=40)
    dem = Dem(np.zeros((1000, 1000)), 0.1)
    sc = scan(dem, lid, 0)
    # the sensor stands L tan(25 deg) back from the aim point at altitude L
    assert sc.sensor_m[0] == pytest.approx(dem.center_m[0] - 500 * math.tan(np.deg2rad(25.0)))
    assert sc.sensor_m[2] == pytest.approx(500.0)
    # level ground: every point's height error is sqrt((sr cos a)^2 + (R sa sin a)^2)
    g = SamplingGeometry.from_lidar(lid)
    assert np.std(sc.points[:, 2]) == pytest.approx(g.return_sigma_m, rel=0.08)
    # the points' centre is the aim point
    assert np.mean(sc.points[:, 0]) == pytest.approx(dem.center_m[0], abs=1.5)


@pytest.mark.parametrize("name", ["rock-carpet-dense", "rolling"])
def test_new_terrains_have_a_truly_safe_patch(name):
    from lunarhda.footprint import Footprint
    from lunarhda.scenarios import make_scenario
    from lunarhda.truth import touchdown_truth

    sc = make_scenario(name, 0)
    z = sc.safe_zone
    for x in np.linspace(z.x_min, z.x_max, 4):
        for y in np.linspace(z.y_min, z.y_max, 4):
            assert touchdown_truth(sc.dem, x, y, Footprint()).safe, (x, y)


def test_campaign_with_margins_resumes_and_summarises(tmp_path):
    from lunarhda.montecarlo import CampaignConfig, TerrainSpec, load_runs, run_campaign

    cfg = CampaignConfig((TerrainSpec("rock-carpet-dense"),), runs=2, strategies=("ls+dtnr+dtns",),
                         lidar=LidarConfig(off_nadir_rad=np.deg2rad(25.0), angle_sigma_rad=np.deg2rad(0.0075)),
                         margins=("none", "auto"), seed=5)
    out = str(tmp_path / "c")
    with pytest.raises(KeyboardInterrupt):
        run_campaign(cfg, out, workers=0, progress=False, _stop_after=1)
    summary = run_campaign(cfg, out, workers=0, resume=True, progress=False)
    rows = load_runs(out)
    assert [(r["run"], r["margin"]) for r in rows] == [(0, "none"), (0, "auto"), (1, "none"), (1, "auto")]
    by = summary["rock-carpet-dense"]
    assert set(by) == {"ls+dtnr+dtns", "ls+dtnr+dtns+margin:auto"} and all(v["n"] == 2 for v in by.values())
    # one measurement per run: the two policies share it (same mean slope of the planes)
    assert rows[0]["mean_slope_deg"] == rows[1]["mean_slope_deg"]


def test_designate_prints_the_detection_limit_for_a_dem_and_a_cloud(tmp_path, capsys):
    from lunarhda.cli import main

    rng = np.random.default_rng(0)
    np.save(tmp_path / "d.npy", rng.normal(0.0, 0.01, (60, 60)))
    g = np.arange(0.0, 20.0, 0.4)
    X, Y = np.meshgrid(g, g)
    np.save(tmp_path / "c.npy", np.column_stack([X.ravel() + rng.uniform(-0.1, 0.1, X.size),
                                                 Y.ravel() + rng.uniform(-0.1, 0.1, X.size),
                                                 rng.normal(0.0, 0.01, X.size)]))
    for args, source in ((["d.npy", "--cell-size", "0.5"], "DEM nodes"), (["c.npy"], "point density")):
        out = tmp_path / ("o" + args[0])
        # without a P(safe) threshold the maps derate (with one, P(safe)'s rock factor does it)
        assert main(["designate", str(tmp_path / args[0]), *args[1:], "--out", str(out), "--no-figures",
                     "--min-psafe", "none"]) == 0
        printed = capsys.readouterr().out
        assert "detection  rock" in printed and "margins    auto: rock threshold" in printed
        rec = json.loads((out / "result.json").read_text())
        dl = rec["detection_limit"]
        assert source in dl["sampling"]["source"] and dl["rock_height_m"] > 0.3
        assert rec["parameters"]["margin"]["mode"] == "auto" and rec["margins"]["rock_threshold_m"]["max"] <= 0.3


def test_detection_limit_on_a_depth_camera_grid_is_computed():
    # A 3 mm grid (the Kinect frame) under a 0.3 m rock: the rock spans ~200 cells, so it
    # is obviously seen (P = 1) and its limit lies at the threshold itself (a rock just
    # taller than the threshold, sampled everywhere). Before nodes were bounded this took
    # minutes (40 000 nodes per configuration).
    from lunarhda.detection import SamplingGeometry, rock_detection, rock_detection_limit
    g = SamplingGeometry(0.003, (0.0042, 0.0042), 0.001, None, "depth camera")
    assert rock_detection(g, 0.3, 0.3).probability > 0.999
    assert 0.29 < rock_detection_limit(g, 0.3) < 0.31
