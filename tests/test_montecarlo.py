"""Monte Carlo campaigns: statistics by hand, determinism across workers, resume, report."""
import json
import math
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest

from lunarhda.cli import main
from lunarhda.montecarlo import (CampaignConfig, TerrainSpec, bootstrap_rmse, load_runs,
                                 run_campaign, summarise, wilson_interval)
from lunarhda.scenarios import SCENARIOS, THESIS_TABLE_3_2, golombek_rapp_diameters, make_scenario
from lunarhda.terrain import Dem

TINY = CampaignConfig((TerrainSpec("lunar-smooth"),), runs=3, strategies=("ls", "ls+dtnr+dtns"), seed=7)


def _strip(rows):
    return [{k: v for k, v in r.items() if not k.startswith("t_")} for r in rows]


def _same(a, b):
    assert len(a) == len(b)
    for r1, r2 in zip(_strip(a), _strip(b)):
        assert r1.keys() == r2.keys()
        for k in r1:
            u, v = r1[k], r2[k]
            assert u == v or (isinstance(u, float) and math.isnan(u) and math.isnan(v)), (k, u, v)


def test_wilson_interval_hand_values():
    # p = 0.5, n = 10, z = 1.96: centre 0.5, half-width 1.96 sqrt(0.025 + 0.0096) / 1.3841 = 0.2634
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    # k = 0: upper bound z^2 / (n + z^2) = 3.8415 / 13.8415 = 0.2775
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(50, 50)[1] == 1.0


def test_bootstrap_rmse():
    assert bootstrap_rmse(np.full(20, 3.0), 0) == pytest.approx((3.0, 3.0))
    lo, hi = bootstrap_rmse(np.array([3.0, 4.0] * 10), 0)
    assert lo <= math.sqrt(12.5) <= hi


def test_summarise_hand_computed():
    rows = []
    # 4 runs, strategy A: inside, inside, outside, no site; distances 3, 4, 12
    for run, (status, inside, d, safe) in enumerate([("ok", True, 3.0, True), ("ok", True, 4.0, True),
                                                      ("ok", False, 12.0, False),
                                                      ("no_safe_site", False, math.nan, False)]):
        rows.append({"terrain": "t", "run": run, "strategy": "A", "status": status,
                     "inside_safe_zone": inside, "distance_to_centre_m": d, "true_safe": safe,
                     "mean_slope_deg": 2.0 + run, "mean_roughness_m": 0.1})
    s = summarise(rows)["t"]["A"]
    assert s["n"] == 4 and s["n_no_safe_site"] == 1
    assert s["safe_probability"] == 0.5 and s["true_safe_rate"] == 0.5
    assert s["rmse_m"] == pytest.approx(math.sqrt((9 + 16 + 144) / 3))
    assert s["mean_slope_deg"] == pytest.approx(3.5)
    assert s["safe_probability_ci95"] == pytest.approx(list(wilson_interval(2, 4)))


def test_golombek_rapp_abundance():
    # the rocks drawn cover about F_k(d_min) - F_k(d_max) of the area
    k, area = 0.1, 1e4
    d = golombek_rapp_diameters(0, area, k, 0.3, 3.0)
    covered = np.sum(np.pi * d ** 2 / 4) / area
    q = 1.79 + 0.152 / k
    expect = k * (np.exp(-q * 0.3) - np.exp(-q * 3.0))
    assert covered == pytest.approx(expect, rel=0.1)


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenarios_have_a_gentle_rock_free_safe_zone(name):
    sc = make_scenario(name, 0)
    assert sc.dem.shape == (1000, 1000) and sc.dem.cell_size_m == 0.1
    X, Y = np.meshgrid(sc.dem.x_m, sc.dem.y_m)
    zone = sc.safe_zone
    inside = (X > zone.x_min + 0.3) & (X < zone.x_max - 0.3) & (Y > zone.y_min + 0.3) & (Y < zone.y_max - 0.3)
    z = sc.dem.z_m
    gy, gx = np.gradient(z, 0.1)
    slope = np.degrees(np.arctan(np.hypot(gx, gy)))
    assert slope[inside].max() < 2.5           # the zone is tilted at most 2 deg
    A = np.column_stack([X[inside], Y[inside], np.ones(inside.sum())])
    coef, *_ = np.linalg.lstsq(A, z[inside], rcond=None)
    assert np.abs(z[inside] - A @ coef).max() < 0.05   # no rock, no step inside it


@pytest.fixture(scope="module")
def tiny_campaign(tmp_path_factory):
    """TINY run once in this process: its directory and returned summary, shared by the tests
    that only read it (a test that changes it works on a copy)."""
    out = tmp_path_factory.mktemp("tiny") / "w0"
    return out, run_campaign(TINY, str(out), workers=0, progress=False)


def test_same_table_with_one_and_two_workers_and_in_process(tiny_campaign, tmp_path):
    w0, a = tiny_campaign
    run_campaign(TINY, str(tmp_path / "w1"), workers=1, progress=False)
    run_campaign(TINY, str(tmp_path / "w2"), workers=2, progress=False)
    r0, r1, r2 = (load_runs(str(w)) for w in (w0, tmp_path / "w1", tmp_path / "w2"))
    _same(r0, r1)
    _same(r0, r2)
    assert len(r0) == 3 * 2
    assert a["lunar-smooth"]["ls+dtnr+dtns"]["n"] == 3


def test_resume_after_interruption(tmp_path):
    out = str(tmp_path / "c")
    # 2 terrains x 2 runs, stopped after the first: the resume finishes a terrain that was
    # begun and runs one that was not
    cfg = CampaignConfig((TerrainSpec("lunar-smooth"), TerrainSpec("steep")), runs=2,
                         strategies=("ls", "ls+dtns"), seed=3)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(cfg, out, workers=0, progress=False, _stop_after=1)
    assert len(os.listdir(os.path.join(out, "parts"))) == 1
    mtimes = {p: os.stat(os.path.join(out, "parts", p)).st_mtime_ns for p in os.listdir(os.path.join(out, "parts"))}
    with pytest.raises(ValueError, match="already holds a campaign"):
        run_campaign(cfg, out, workers=0, progress=False)
    with pytest.raises(ValueError, match="other parameters"):
        run_campaign(CampaignConfig(cfg.terrains, runs=3, strategies=cfg.strategies, seed=3), out,
                     workers=0, resume=True, progress=False)
    run_campaign(cfg, out, workers=0, resume=True, progress=False)
    for p, t in mtimes.items():  # finished runs were not recomputed
        assert os.stat(os.path.join(out, "parts", p)).st_mtime_ns == t
    rows = load_runs(out)
    keys = [(r["terrain"], r["run"], r["strategy"]) for r in rows]
    assert len(keys) == len(set(keys)) == 2 * 2 * 2
    fresh = str(tmp_path / "fresh")
    run_campaign(cfg, fresh, workers=0, progress=False)
    _same(rows, load_runs(fresh))


def test_resume_recomputes_empty_and_corrupt_parts(tiny_campaign, tmp_path, capsys):
    # a 0-byte part (killed before the write), a torn one, and a stray temporary file: on
    # --resume they are recomputed (with a warning), not fatal, and the table is the same
    # (on a copy of the finished TINY campaign, timestamps kept)
    out = tmp_path / "c"
    cfg = TINY
    shutil.copytree(tiny_campaign[0], out)
    good = load_runs(str(out))
    parts = sorted(p for p in os.listdir(out / "parts") if p.endswith(".parquet"))
    (out / "parts" / parts[0]).write_bytes(b"")
    torn = (out / "parts" / parts[1]).read_bytes()
    (out / "parts" / parts[1]).write_bytes(torn[: len(torn) // 2])
    (out / "parts" / ".tmp-xyz-lunar-smooth__00002.parquet").write_bytes(b"partial")
    keep = os.stat(out / "parts" / parts[2]).st_mtime_ns
    capsys.readouterr()
    run_campaign(cfg, str(out), workers=0, resume=True, progress=False)
    err = capsys.readouterr().err
    assert err.count("is empty or corrupt; its run is computed again") == 2
    assert os.stat(out / "parts" / parts[2]).st_mtime_ns == keep          # the good part was kept
    assert sorted(os.listdir(out / "parts")) == parts
    _same(good, load_runs(str(out)))


def test_resume_refuses_a_changed_dem_and_a_part_of_another_run(tmp_path, capsys):
    from lunarhda.io import write_geotiff
    from lunarhda.terrain import Dem

    dem = tmp_path / "f.tif"
    write_geotiff(str(dem), Dem(np.zeros((300, 300)), 0.5))
    spec = TerrainSpec("f", str(dem), (40, 40, 60, 60))
    cfg = CampaignConfig((spec,), runs=2, strategies=("ls",), seed=1)
    out = tmp_path / "c"
    run_campaign(cfg, str(out), workers=0, progress=False)
    # a part saved under another run's name is not that run
    parts = sorted(p for p in os.listdir(out / "parts") if p.endswith(".parquet"))
    os.replace(out / "parts" / parts[0], out / "parts" / parts[1])
    capsys.readouterr()
    run_campaign(cfg, str(out), workers=0, resume=True, progress=False)
    assert "is empty or corrupt" in capsys.readouterr().err
    assert sorted((r["run"], r["strategy"]) for r in load_runs(str(out))) == [(0, "ls"), (1, "ls")]
    # the same path with other content is another terrain
    write_geotiff(str(dem), Dem(np.tile(np.arange(300) * 0.5 * np.tan(np.deg2rad(26)), (300, 1)), 0.5))
    with pytest.raises(ValueError, match="changed since the campaign"):
        run_campaign(CampaignConfig((spec,), runs=2, strategies=("ls",), seed=1), str(out), workers=0,
                     resume=True, progress=False)


def test_nothing_is_written_before_the_terrains_and_the_cluster_are_known_to_work(tmp_path):
    bad = tmp_path / "bad.tif"
    bad.write_bytes(b"II*\0garbage")
    out = tmp_path / "c"
    with pytest.raises(ValueError, match="cannot read GeoTIFF"):
        run_campaign(CampaignConfig((TerrainSpec("bad", str(bad), (1, 1, 2, 2)),), runs=1), str(out),
                     workers=0, progress=False)
    import socket
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    with pytest.raises(ValueError, match="cannot connect"):
        run_campaign(TINY, str(out), scheduler=f"tcp://127.0.0.1:{port}", progress=False)
    assert not out.exists()
    # and a plain rerun is not blocked (one run is enough to show it)
    run_campaign(replace(TINY, runs=1), str(out), workers=0, progress=False)
    assert (out / "summary.json").exists()


def test_report_and_summary_files(tiny_campaign):
    out = tiny_campaign[0]
    s = json.loads((out / "summary.json").read_text())
    v = s["terrains"]["lunar-smooth"]["ls+dtnr+dtns"]
    for key in ("n", "safe_probability", "safe_probability_ci95", "rmse_m", "rmse_m_ci95",
                "true_safe_rate", "mean_slope_deg", "mean_roughness_m"):
        assert key in v
    md = (out / "report.md").read_text()
    assert "Table 3.2" in md and "Table 3.3" in md and "Table 3.4" in md and "## Findings" in md
    assert f"{THESIS_TABLE_3_2['lunar-smooth'][1]}" in md
    assert "<table>" in (out / "report.html").read_text()
    assert (out / "fig_lunar-smooth.png").stat().st_size > 0 and (out / "campaign.png").exists()
    assert (out / "runs.parquet").exists()


def test_cli_montecarlo_user_dem_and_errors(tmp_path, capsys):
    from lunarhda.io import write_geotiff

    dem = Dem(np.random.default_rng(0).normal(0, 0.01, (400, 400)), 0.25)  # 100 m plain
    path = str(tmp_path / "plain.tif")
    write_geotiff(path, dem)
    out = tmp_path / "u"
    assert main(["montecarlo", "--terrain", path, "--safe-zone", "40,40,60,60", "--runs", "2",
                 "--strategies", "ls,ls+dtnr", "--workers", "0", "--out", str(out), "--no-progress"]) == 0
    rows = load_runs(str(out))
    assert {r["terrain"] for r in rows} == {"plain"} and len(rows) == 4
    capsys.readouterr()
    for argv, msg in [
        (["montecarlo", "--out", str(tmp_path / "e")], "give --terrain"),
        (["montecarlo", "--terrain", "moon", "--out", str(tmp_path / "e")], "unknown terrain 'moon'"),
        (["montecarlo", "--terrain", path, "--out", str(tmp_path / "e")], "needs --safe-zone"),
        (["montecarlo", "--terrain", path, "--safe-zone", "0,0,500,10", "--out", str(tmp_path / "e")],
         "not inside the DEM"),
        (["montecarlo", "--terrain", "steep", "--safe-zone", "1,2,3", "--out", str(tmp_path / "e")],
         "expected 4 finite numbers"),
        (["montecarlo", "--all", "--strategies", "ls,best", "--out", str(tmp_path / "e")],
         "unknown strategy 'best'"),
    ]:
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
        err = capsys.readouterr().err.strip().splitlines()
        assert rc != 0 and len(err) == 1 and msg in err[0], (argv, err)
    assert not (tmp_path / "e").exists()


def test_lander_dispersion_is_drawn_per_run_and_moves_the_true_touchdown():
    from lunarhda.montecarlo import run_one

    cfg = CampaignConfig((TerrainSpec("lunar-smooth"),), runs=2, strategies=("ls+dtnr+dtns",), seed=4,
                         position_sigma_m=2.0, attitude_sigma_rad=float(np.deg2rad(0.05)))
    a = run_one(cfg, 0, 0)[0]
    b = run_one(cfg, 0, 0)[0]
    c = run_one(cfg, 0, 1)[0]
    assert a == b or all((a[k] == b[k]) or (a[k] != a[k] and b[k] != b[k]) for k in a if not k.startswith("t_"))
    assert a["position_error_x_m"] != 0.0 and a["position_error_x_m"] != c["position_error_x_m"]
    assert a["attitude_error_y_rad"] != 0.0
    assert 0.2 < math.hypot(a["position_error_x_m"], a["position_error_y_m"]) < 10.0
