"""Issue 10, phase 2: P(safe) in the pipeline, the designation, the CLI, the outputs and
the Monte Carlo calibration."""
import json
import math

import numpy as np
import pytest

from lunarhda.cli import main
from lunarhda.hazards import THESIS_STRATEGIES
from lunarhda.lander import LANDER_PRESETS, lander_for_footprint
from lunarhda.pipeline import HdaConfig, run_hda
from lunarhda.sampling import EmpiricalNoise
from lunarhda.terrain import Dem
from lunarhda.truth import lander_truth


def _field(seed=0, n=96, s=0.25):
    """A gently sloping field (2 deg) with 3 cm noise and a few 0.4-0.8 m boulders."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:n, 0:n] * s
    z = math.tan(math.radians(2.0)) * x + rng.normal(0.0, 0.03, (n, n))
    for _ in range(12):
        cy, cx = rng.uniform(0, n * s, 2)
        r = rng.uniform(0.5, 1.0)
        h = rng.uniform(0.4, 0.8)
        d2 = (x - cx) ** 2 + (y - cy) ** 2
        z += np.where(d2 < r * r, h * np.sqrt(np.clip(1 - d2 / (r * r), 0, 1)), 0.0)
    return Dem(z, s)


@pytest.fixture(scope="module")
def field():
    return _field()


@pytest.fixture(scope="module")
def base(field):
    return run_hda(field, HdaConfig(height_sigma_m=0.03), rng=0)


def test_default_lander_is_the_footprints():
    # the thesis's 5 m footprint and Table 3.1 tolerances are the thesis preset; Table 4.1's
    # 0.2 m, 10 deg, 0.02 m the quadrotor's (lander.py comments: the same construction)
    assert HdaConfig().lander_model is LANDER_PRESETS["thesis"]
    assert lander_for_footprint(0.2, math.radians(10.0), 0.02) is LANDER_PRESETS["quadrotor"]
    assert HdaConfig(lander="quadrotor").lander_model is LANDER_PRESETS["quadrotor"]
    with pytest.raises(ValueError, match="unknown lander 'moon'"):
        HdaConfig(lander="moon")
    with pytest.raises(ValueError, match="min_psafe"):
        HdaConfig(min_psafe=1.5)
    with pytest.raises(ValueError, match="noise='none'"):
        HdaConfig(strategy="psafe", noise="none")


def test_thesis_strategies_unchanged_by_psafe(field, base):
    """Without a P(safe) threshold (``min_psafe=None``) the thesis strategies are bit for bit
    those of the thesis pipeline; with the default (``"auto"``) the maps are the thesis's own
    (``--margin auto`` derates only without a threshold) and each strategy designates the
    thesis's cell when it reaches the threshold, else the best cell that does, else no safe site."""
    plain = run_hda(field, HdaConfig(noise="none"), rng=0)
    free = run_hda(field, HdaConfig(height_sigma_m=0.03, min_psafe=None), rng=0)
    thesis = plain.with_margin("none")
    assert plain.config.derates and free.config.derates and not base.config.derates
    assert base.maps.margins is None and base.to_record()["parameters"]["margin_derates_maps"] is False
    assert plain.safety is None and base.safety is not None
    assert plain.config.min_psafe_value is None and base.config.min_psafe_value == 0.95
    for st in THESIS_STRATEGIES:
        a, b, c = plain.restrategise(st), free.restrategise(st), base.restrategise(st)
        assert (a.designation.row, a.designation.col, a.designation.cost) == \
            (b.designation.row, b.designation.col, b.designation.cost)
        assert np.array_equal(a.maps.integrated, b.maps.integrated)
        a = thesis.restrategise(st)
        assert np.array_equal(a.maps.integrated, c.maps.integrated)
        d = c.designation
        if d.ok:
            assert d.p_safe >= 0.95
            # among the cells that reach 0.95, the thesis's rule: the least integrated cost
            ok = (c.p_safe >= 0.95) & np.isfinite(c.maps.integrated)
            if (a.designation.row is not None and c.p_safe[a.designation.row, a.designation.col] >= 0.95):
                assert (d.row, d.col) == (a.designation.row, a.designation.col)
            assert ok[d.row, d.col]
        else:
            assert d.reason and "0.95" in d.reason


def test_declared_sigma_and_unknown(field):
    z = field.z_m.copy()
    z[40:50, 40:50] = np.nan
    res = run_hda(Dem(z, field.cell_size_m), HdaConfig(height_sigma_m=0.03), rng=0)
    sig = res.height_sigma_m
    assert np.all(sig[np.isfinite(z)] == 0.03) and np.all(np.isinf(sig[~np.isfinite(z)]))
    # a lander whose body covers an unknown node is never safe: P = 0
    assert np.all(res.p_safe[45, 31:59] == 0.0)   # body radius 2.25 m = 9 cells around cols 40..49
    assert res.noise.startswith("declared")


def test_psafe_strategy_maximises_p(base):
    res = base.restrategise("psafe")
    d = res.designation
    assert d.ok and d.strategy == "psafe"
    p = res.p_safe
    # the best P among cells whose footprint is known (P is 0 elsewhere anyway)
    assert d.p_safe >= p.max() - res.config.psafe_margin
    assert res.target_safety()["p_safe"] == pytest.approx(d.p_safe)


def test_min_psafe_refuses_any_strategy(field, base):
    p_thesis = base.designation.p_safe
    bar = min(0.999, max(p_thesis + 1e-3, 0.9))
    res = run_hda(field, HdaConfig(height_sigma_m=0.03, min_psafe=bar), rng=0)
    assert not res.designation.ok or res.designation.p_safe >= bar
    # a bar nothing reaches: no safe site, for every strategy
    high = run_hda(field, HdaConfig(height_sigma_m=0.3, min_psafe=1.0), rng=0)
    for st in THESIS_STRATEGIES + ("psafe",):
        assert high.restrategise(st).designation.status == "no_safe_site"


def test_empirical_dem_sigma(field):
    # white noise of 5 cm on a tilted plane: the neighbour residual is 1.25 sigma^2 in variance
    rng = np.random.default_rng(3)
    y, x = np.mgrid[0:120, 0:120] * 0.1
    z = 0.2 * x - 0.1 * y + rng.normal(0, 0.05, x.shape)
    assert EmpiricalNoise().estimate_dem(z) == pytest.approx(0.05, rel=0.06)
    res = run_hda(field, HdaConfig(), rng=0)
    assert res.noise.startswith("empirical") and res.safety is not None


def test_lander_truth_rule():
    # level ground: tilt 0, full clearance; a 0.5 m rock under the belly: unsafe in every
    # orientation (it is above the 0.3 m clearance wherever the pads stand)
    z = np.zeros((81, 81))
    t = lander_truth(Dem(z, 0.1), 4.0, 4.0)
    assert t.safe and t.safe_any and t.tilt_rad == 0.0 and t.clearance_m == pytest.approx(0.3)
    z[40, 41] = 0.5
    t = lander_truth(Dem(z, 0.1), 4.0, 4.0)
    assert not t.safe and not t.safe_any and t.clearance_m == pytest.approx(-0.2)
    assert not lander_truth(Dem(z, 0.1), 0.5, 4.0).inside_map


def test_cli_designate_psafe(tmp_path, field):
    np.save(tmp_path / "dem.npy", field.z_m)
    out = tmp_path / "o"
    args = ["designate", str(tmp_path / "dem.npy"), "--cell-size", "0.25", "--out", str(out), "--no-figures",
            "--height-sigma", "0.03"]
    assert main(args + ["--strategy", "psafe"]) == 0
    rec = json.loads((out / "result.json").read_text())
    for k in ("p_safe", "orientation_deg", "tilt_deg", "clearance_m", "height_sigma_m"):
        assert isinstance(rec[k], float), k
    assert rec["strategy"] == "psafe" and rec["lander"]["name"] == "thesis"
    assert rec["uncertainty"]["noise"].startswith("declared") and rec["height_sigma_m"] == 0.03
    assert {"p_safe.tif", "height_sigma.tif"} <= set(rec["files"])
    import rasterio
    with rasterio.open(out / "p_safe.tif") as src:
        row, col = src.index(rec["target"]["x"], rec["target"]["y"])
        assert src.read(1)[row, col] == pytest.approx(rec["p_safe"], rel=1e-6)
    # a thesis strategy reports P(safe) at its target too
    assert main(args + ["--strategy", "ls"]) == 0
    assert json.loads((out / "result.json").read_text())["p_safe"] is not None


def test_cli_psafe_errors(tmp_path, field, capsys):
    np.save(tmp_path / "dem.npy", field.z_m)
    base = ["designate", str(tmp_path / "dem.npy"), "--cell-size", "0.25", "--out", str(tmp_path / "o"),
            "--no-figures"]
    assert main(base + ["--min-psafe", "1.5"]) == 2
    assert "--min-psafe" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text('{"legs": 5}')
    assert main(base + ["--lander", str(tmp_path / "bad.json")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lander" in err[0]
    assert main(base + ["--lander", "moon"]) == 2         # an unknown preset is a bad option value
    assert "--lander 'moon': unknown lander; choose a preset" in capsys.readouterr().err
    assert main(base + ["--strategy", "psafe", "--noise", "none"]) == 2
    # nothing reaches P = 1 under a 0.3 m sigma: no safe site, exit 3
    assert main(base + ["--height-sigma", "0.3", "--min-psafe", "1"]) == 3


def test_calibration_statistics():
    from lunarhda.montecarlo import calibration

    rows = []
    # 120 designations at P = 0.95, 114 truly safe by the lander rule: observed 0.95 ->
    # calibrated; Brier by hand: (114 * 0.05^2 + 6 * 0.95^2) / 120 = 0.04750. By the
    # footprint rule 60 are safe: observed 0.5, not calibrated
    for i in range(120):
        rows.append({"terrain": "t", "run": i, "strategy": "psafe", "status": "ok", "p_safe": 0.95,
                     "lander_true_safe": i >= 6, "true_safe": i % 2 == 0,
                     "both_true_safe": i >= 6 and i % 2 == 0})
    rows.append({"terrain": "t", "run": 120, "strategy": "psafe", "status": "no_safe_site",
                 "p_safe": math.nan, "lander_true_safe": False})
    c = calibration(rows)["t"]
    assert c["n"] == 120 and c["brier"] == pytest.approx(0.0475)
    b = [b for b in c["bins"] if b["n"]][0]
    assert (b["lo"], b["hi"], b["judged"], b["within_tolerance"]) == (0.95, 0.99, True, True)
    assert c["calibrated"] is True
    assert c["psafe"]["n"] == 120 and c["psafe"]["rate"] == pytest.approx(0.95) and c["psafe"]["no_safe_site"] == 1
    f = calibration(rows, rule="footprint")["t"]
    assert f["observed"] == pytest.approx(0.5) and f["calibrated"] is False and f["rule"] == "footprint"
    assert calibration(rows, rule="both")["t"]["observed"] == pytest.approx(57 / 120)
    # fewer than 100 in a bin: reported, not judged
    assert calibration(rows[:99])["t"]["bins"][10]["judged"] is False
    with pytest.raises(ValueError, match="rule"):
        calibration(rows, rule="disc")


def test_tiny_campaign_reports_calibration(tmp_path):
    pytest.importorskip("pyarrow")
    from lunarhda.montecarlo import CampaignConfig, TerrainSpec, load_runs, run_campaign

    cfg = CampaignConfig((TerrainSpec("lunar-smooth"),), runs=2, strategies=("ls+dtnr+dtns", "psafe"),
                         margins=("auto",))
    run_campaign(cfg, str(tmp_path / "mc"), workers=0, progress=False)
    rows = load_runs(str(tmp_path / "mc"))
    assert {r["strategy"] for r in rows} == {"ls+dtnr+dtns", "psafe"}
    ok = [r for r in rows if r["status"] == "ok"]
    assert ok and all(0.0 <= r["p_safe"] <= 1.0 for r in ok)
    summ = json.loads((tmp_path / "mc" / "summary.json").read_text())
    assert summ["calibration"]["all"]["n"] == len(ok)
    report = (tmp_path / "mc" / "report.md").read_text()
    assert "P(safe) calibration" in report and "Reliability table" in report


def test_region_map_site_probability_hook():
    from types import SimpleNamespace

    from lunarhda.psafe import LanderSiteProbability

    hook = LanderSiteProbability("thesis", 0.01)
    r = int(math.ceil(hook.patch_radius_m / 0.25))
    z = np.zeros((2 * r + 1, 2 * r + 1))
    patch = Dem(z, 0.25, (100.0 - r * 0.25, 200.0 - r * 0.25))
    site = SimpleNamespace(x=100.0, y=200.0)
    # level ground, 1 cm sigma: tilt and belly margins are tens of sd -> P = 1
    assert hook(site, patch) == pytest.approx(1.0, abs=1e-4)
    z[r, r + 2] = 0.6                         # a 0.6 m rock under the belly (0.3 m clearance)
    assert hook(site, Dem(z, 0.25, patch.origin_m)) == 0.0
    with pytest.raises(ValueError, match="region maps"):
        from lunarhda.regionmap import RegionMapConfig
        RegionMapConfig(hda=HdaConfig(strategy="psafe"))


def test_cli_lander_that_fits_nowhere(tmp_path, field, capsys):
    # pads 100 m out on a map tens of metres wide: no site can hold the lander, and the run
    # says so before any work (issue 26; it used to run P(safe) to find P = 0 everywhere)
    np.save(tmp_path / "dem.npy", field.z_m)
    (tmp_path / "far.json").write_text('{"preset": "thesis", "pad_radius_m": 100.0}')
    out = tmp_path / "o"
    args = ["designate", str(tmp_path / "dem.npy"), "--cell-size", "0.25", "--out", str(out), "--no-figures",
            "--lander", str(tmp_path / "far.json"), "--min-psafe", "none"]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is 200.5 m across (pads and body), wider than the 24 x 24 m map" in err[0], err
    assert not out.exists()


def test_a_lander_whose_pads_never_land_on_known_ground_gets_p_0_and_says_why(field):
    # a lander narrower than the map whose pads reach unknown ground wherever it stands: the
    # thesis strategy still answers, P(safe) is 0 and the warning says why
    from lunarhda.lander import get_lander

    z = field.z_m.copy()
    z[::8, :] = np.nan                 # a row of unknown nodes every 2 m
    res = run_hda(Dem(z, field.cell_size_m), HdaConfig(lander=get_lander("thesis"), min_psafe=None))
    assert any("P(safe) is 0 everywhere" in w and "fits at no site" in w for w in res.warnings), res.warnings
