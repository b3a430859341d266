"""``lunarhda view`` against the stranger report on main (problems 1, 2, 4, 5 and the view
part of 10): a feet CRS drawn in feet with distances in metres, an ``--out`` that never
replaces a file of the result nor a file that is not a page, each Monte Carlo site's own
truth, the touchdown's three verdicts, an experiment named as such.

The browser checks use ``test_viewer``'s headless chromium (skipped where there is none,
unless ``LUNARHDA_REQUIRE_BROWSER=1``).
"""
import json
import os
import re
import shutil

import numpy as np
import pytest

from lunarhda.io import write_geotiff
from lunarhda.montecarlo import load_runs
from lunarhda.terrain import Dem
from lunarhda import viewer
from lunarhda.viewer import VIEW_NAME, build_page, load_result
from test_contract import _run, check
from test_viewer import _browse, results  # noqa: F401 - the module's results fixture

FOOT_M = 0.3048
AUTZEN = "/work/shared/data/earth/autzen_trim.laz"


# --------------------------------------------------------------------------- 1: a feet CRS

def _hazard_dem():
    """A flat 30 m x 30 m DEM at 0.5 m with a 20 deg ramp along its east edge and a 0.6 m
    block in its south-west corner: every hazard at a known distance from the middle."""
    rng = np.random.default_rng(3)
    n, g = 61, 0.5
    z = rng.normal(0.0, 0.002, (n, n))
    x = np.arange(n) * g
    ramp = x >= 25.0
    z[:, ramp] += np.tan(np.radians(20.0)) * (x[ramp] - 25.0)
    z[2:6, 2:6] += 0.6
    return z, g


def _designate(tmp_path, name, crs, unit_m):
    z, g = _hazard_dem()
    origin_m = (500000.0 * FOOT_M, 4000000.0 * FOOT_M)     # the same metres in both CRSs
    tif = tmp_path / f"{name}.tif"
    write_geotiff(str(tif), Dem(z, g, origin_m, crs, unit_m), units="m")
    out = tmp_path / name
    rc, _, err = _run(["designate", tif, "--out", out, "--min-psafe", "none"])
    assert rc == 0, err
    return out


def _inside(site, layer):
    b = layer["bounds"]
    return b[0] <= site["x"] <= b[2] and b[1] <= site["y"] <= b[3]


def test_a_feet_crs_result_draws_its_target_in_feet_and_measures_metres(tmp_path):
    """The same terrain in a metric CRS and in international feet: the page draws the target
    where its rasters are (feet), and its hazard distances are the metric result's metres."""
    m = _designate(tmp_path, "metres", "EPSG:32610", 1.0)
    ft = _designate(tmp_path, "feet", "EPSG:2994", FOOT_M)       # NAD83(HARN) / Oregon GIC Lambert (ft)
    dm, df = load_result(str(m)), load_result(str(ft))
    (sm,), (sf,) = dm["sites"], df["sites"]
    assert all(_inside(sf, L) for L in df["layers"]) and all(_inside(sm, L) for L in dm["layers"])
    assert (dm["xy_unit"], df["xy_unit"]) == ("m", "ft")
    rec = json.loads((ft / "result.json").read_text())
    assert (sf["x"], sf["y"]) == (rec["target"]["x"], rec["target"]["y"])        # the rasters' units
    assert sf["x"] * FOOT_M == pytest.approx(sm["x"], abs=1e-6) and sf["y"] * FOOT_M == pytest.approx(sm["y"], abs=1e-6)
    for key in ("distance_slant_m", "distance_rock_m"):
        assert sm[key] is not None and 0.0 < sm[key] < 30.0 * np.sqrt(2)       # inside the 30 m DEM
        assert sf[key] == pytest.approx(sm[key], rel=1e-9), key
    # and the metric distances are those of the terrain: the ramp starts 25 m from the west edge
    tx = sm["x"] - 500000.0 * FOOT_M
    assert sm["distance_slant_m"] <= abs(25.0 - tx) + 1.5
    # the page says which unit its coordinates are in
    assert '"xy_unit":"ft"' in build_page(str(ft))


@pytest.mark.skipif(not os.path.exists(AUTZEN), reason=f"{AUTZEN} is not here")
def test_autzen_feet_target_on_the_map(tmp_path):
    """The stranger's repro (at 4 m to stay small): the target lies on the maps (feet) and
    its hazard distances are metres the size of the survey, not of the state plane."""
    out = tmp_path / "autzen"
    rc, _, err = _run(["designate", AUTZEN, "--out", out, "--gsd", "4", "--min-psafe", "none", "--no-figures"])
    assert rc == 0, err
    rec = json.loads((out / "result.json").read_text())
    assert rec["crs"]["unit_m"] == pytest.approx(FOOT_M)
    data = load_result(str(out))
    (site,) = data["sites"]
    assert all(_inside(site, L) for L in data["layers"])
    b = data["layers"][0]["bounds"]
    diagonal_m = np.hypot(b[2] - b[0], b[3] - b[1]) * FOOT_M
    for key in ("distance_slant_m", "distance_rock_m"):
        assert site[key] is None or 0.0 <= site[key] <= diagonal_m, (key, site[key], diagonal_m)
    assert site["distance_slant_m"] is not None


# --------------------------------------------------------------------------- 2: --out

def test_out_never_replaces_a_file_of_the_result_nor_a_non_page(tmp_path, results):  # noqa: F811
    w = tmp_path / "w"
    w.mkdir()
    k = w / "k"
    shutil.copytree(results / "designate", k)
    (k / "sub").mkdir()
    (w / "notes.html").write_text("<p>mine</p>\n")
    (w / "a.htm").write_text("x")
    for out in (k / "dem.tif", k / "result.json", k / "sub" / "page.html", k / "other.html", k / ".lunarhda"):
        check(["view", k, "--out", out], 2, "inside the result directory", work=w)
    check(["view", k, "--out", w / "x.png"], 2, "must end in .html or .htm", work=w)
    check(["view", k, "--out", w / "page"], 2, "must end in .html or .htm", work=w)
    check(["view", k, "--out", w / "notes.html"], 2, "is not a lunarhda view page", work=w)
    check(["view", k, "--out", w / "a.htm"], 2, "is not a lunarhda view page", work=w)
    # a symbolic link into the result is the file it names
    os.symlink(k / "dem.tif", w / "link.html")
    check(["view", k, "--out", w / "link.html"], 2, "inside the result directory", work=w)
    # allowed: the result's own view.html, a new .html / .htm elsewhere, an earlier page
    for out in (k / VIEW_NAME, w / "new.html", w / "NEW.HTM", w / "new.html"):
        rc, text, err = _run(["view", k, "--out", out])
        assert rc == 0 and err == "", err
        assert out.read_text() == build_page(str(k))


def test_a_page_from_before_the_generator_tag_is_replaced(tmp_path, results):  # noqa: F811
    old = tmp_path / "old.html"
    page = build_page(str(results / "map"))
    tag = f'<meta name="generator" content="{viewer.GENERATOR}">'
    assert tag in page
    old.write_text(page.replace(tag, ""))
    rc, _, err = _run(["view", results / "map", "--out", old])
    assert rc == 0, err
    assert old.read_text() == page


def test_the_python_api_refuses_the_same(tmp_path, results):  # noqa: F811
    k = tmp_path / "k"
    shutil.copytree(results / "designate", k)
    before = (k / "dem.tif").read_bytes()
    with pytest.raises(viewer.ViewerOutError, match="inside the result directory"):
        viewer.write_view(str(k), str(k / "dem.tif"))
    assert (k / "dem.tif").read_bytes() == before


# --------------------------------------------------------------------------- 4: montecarlo

def test_montecarlo_sites_carry_their_own_truth_and_the_title_counts_runs(results):  # noqa: F811
    m = load_result(str(results / "montecarlo"))
    runs = [r for r in load_runs(str(results / "montecarlo")) if r["status"] == "ok"]
    all_rows = load_runs(str(results / "montecarlo"))
    assert len(m["sites"]) == len(runs) > 0
    for s, r in zip(m["sites"], runs):
        assert "roughness_m" not in s and "slope_deg" not in s          # not the map's means
        assert s["true_slope_deg"] == pytest.approx(r["true_slope_deg"])
        assert s["true_max_deviation_m"] == pytest.approx(r["true_max_deviation_m"])
        assert s["true_safe"] == ("yes" if r["true_safe"] else "no")
        assert s["marker"] == ("square" if r["algorithm"] == "thesis" else "circle")
    n_runs = len({(r["terrain"], r["run"]) for r in all_rows})
    n_alg = len({(r["algorithm"], r["strategy"], r["margin"]) for r in all_rows})
    assert n_runs == 1 and n_alg >= 2                  # --runs 1, strategies ls,psafe
    assert f"{n_runs} run(s) x {n_alg} strategies ({len(all_rows)} records)" in m["title"]
    assert {c[0] for c in m["columns"]} >= {"true_slope_deg", "true_max_deviation_m"}
    assert [e[0] for e in m["legend"]] == ["square", "circle"]
    page = build_page(str(results / "montecarlo"))
    assert "true max deviation from the plane at touchdown [m]" in page


# --------------------------------------------------------------------------- 5: descent

def test_the_touchdown_shows_its_overall_disc_and_lander_verdicts(results):  # noqa: F811
    d = load_result(str(results / "descent"))
    t = json.loads((results / "descent" / "result.json").read_text())["touchdown"]
    (td,) = [s for s in d["sites"] if s["label"] == "touchdown"]
    yn = {True: "yes", False: "no"}
    assert (td["safe"], td["disc_safe"], td["lander_safe"]) == (yn[t["safe"]], yn[t["disc_safe"]],
                                                                yn[t["lander_safe"]])
    assert td["disc_max_deviation_m"] == pytest.approx(t["disc_max_deviation_m"])
    assert [c[0] for c in d["columns"]][2:5] == ["safe", "disc_safe", "lander_safe"]


def test_a_touchdown_unsafe_by_the_disc_rule_is_not_shown_safe(tmp_path, results):  # noqa: F811
    """The stranger's case: lander rule yes, disc rule no -> overall no."""
    d = tmp_path / "descent"
    shutil.copytree(results / "descent", d)
    rec = json.loads((d / "result.json").read_text())
    rec["touchdown"].update(disc_safe=False, lander_safe=True, safe=False)
    (d / "result.json").write_text(json.dumps(rec))
    (td,) = [s for s in load_result(str(d))["sites"] if s["label"] == "touchdown"]
    assert (td["safe"], td["disc_safe"], td["lander_safe"]) == ("no", "no", "yes")


# --------------------------------------------------------------------------- 10: kinds

def test_an_experiment_is_named_and_the_kinds_listed(tmp_path):
    w = tmp_path / "w"
    (w / "exp").mkdir(parents=True)
    (w / "empty").mkdir()
    # what ``lunarhda experiment`` writes (experiment.run_experiment), figures aside
    (w / "exp" / "summary.json").write_text(json.dumps({"runs": [], "by_strategy": {}, "seed": 0}))
    (w / "exp" / "summary.md").write_text("# lunarhda quadrotor HDA experiment\n")
    line = check(["view", w / "exp"], 1, "experiments cannot be viewed", work=w)
    assert "stream" in line and "demo" in line
    line = check(["view", w / "empty"], 1, "holds no lunarhda result", work=w)
    for kind in ("designate", "demo", "map", "stream", "descent", "montecarlo"):
        assert kind in line


# --------------------------------------------------------------------------- the browser

_PROBE = """<script>(function () {   // is every column of the site table in view or reachable by scrolling?
  var side = document.getElementById("side").getBoundingClientRect();
  var table = document.getElementById("sites").getBoundingClientRect();
  var map = document.getElementById("map").getBoundingClientRect();
  var box = document.getElementById("sitebox"), scrolls = false;
  if (box) {
    var r = box.getBoundingClientRect(), ox = getComputedStyle(box).overflowX;
    scrolls = (ox === "auto" || ox === "scroll") && r.right <= map.left && box.scrollWidth > box.clientWidth;
  }
  document.body.setAttribute("data-probe", (table.right <= map.left ? "fits" : "overflows") + " " +
    (scrolls ? "scrolls" : "still"));
})();</script>
</body>"""


def test_the_montecarlo_page_lists_the_shown_terrains_sites_in_its_panel(results, tmp_path, monkeypatch):  # noqa: F811
    """Two terrains (the second a copy of the first, given the last site): only the shown
    terrain's rows are listed, the table scrolls inside its panel, the legend is drawn."""
    data = load_result(str(results / "montecarlo"))
    second = dict(data["layers"][0], name="reference_dem_copy", title="copy")
    data["layers"].append(second)
    data["sites"][-1]["layer"] = "reference_dem_copy"
    data["sites"][0]["label"] = "steep run 0 ours:psafe+margin:" + "x" * 60    # one word wider than the panel
    monkeypatch.setattr(viewer, "load_result", lambda d: data)
    page = tmp_path / "mc.html"
    page.write_text(build_page("unused").replace("</body>", _PROBE, 1))
    r = _browse(page, tmp_path, "--dump-dom")
    body = re.search(r"<body([^>]*)>", r.stdout).group(1)
    assert 'data-ready="1"' in body and "data-error" not in body, body
    rows = {i: ' hidden=""' in rest for i, rest in re.findall(r'<tr class="site[^"]*" data-site="(\d+)"([^>]*)>',
                                                                    r.stdout)}
    last = str(len(data["sites"]) - 1)
    assert len(rows) == len(data["sites"]) and rows[last] and not any(v for k, v in rows.items() if k != last), rows
    # the long label makes the table wider than its panel: it scrolls there, not under the map
    assert re.search(r'data-probe="([^"]+)"', body).group(1) == "overflows scrolls", body
    assert re.findall(r'<div class="entry" data-marker="(\w+)"', r.stdout) == ["square", "circle"]
