"""``lunarhda view`` (issue 24): one self-contained HTML page of a result set, checked in a
real headless browser (Debian's ``chromium``; ``.ci/run`` installs it and sets
``LUNARHDA_REQUIRE_BROWSER=1``, so that in CI a missing browser fails instead of skipping).

``LUNARHDA_UPDATE_DOCS=1`` also refreshes ``docs/viewer.png`` from the map result's page.
"""
import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from lunarhda.io import write_geotiff
from lunarhda.montecarlo import load_runs
from lunarhda.terrain import Dem
from lunarhda.viewer import (MAX_SIDE_PX, VIEW_NAME, ViewerInputError, build_page, colourise, downsample,
                             encode_png, load_result, palette, quantise, ramp, write_view)
from test_contract import _run, check

DOCS = os.path.join(os.path.dirname(__file__), "..", "docs")


# --------------------------------------------------------------------------- rendering

def test_png_decodes_to_the_pixels_written():
    from PIL import Image
    import io

    rng = np.random.default_rng(1)
    v = rng.normal(size=(37, 53))
    v[rng.random(v.shape) < 0.2] = np.nan
    png = encode_png(quantise(v, -1.0, 1.0), palette("viridis"))
    got = np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))
    assert got.shape == (37, 53, 4) and np.array_equal(got, colourise(v, -1.0, 1.0, "viridis"))
    assert (got[..., 3] == 0).sum() == np.isnan(v).sum()


def test_viridis_ramp_follows_matplotlib():
    from matplotlib import colormaps

    ours = ramp("viridis").astype(float)
    theirs = 255 * colormaps["viridis"](np.linspace(0, 1, 256))[:, :3]
    assert np.abs(ours - theirs).max() < 8          # 3 % of the range: 17 anchors, linear between
    assert np.abs(ours[[0, -1]] - theirs[[0, -1]]).max() <= 1


def test_colourise_makes_nodata_transparent_and_clips():
    v = np.array([[np.nan, -5.0, 0.0], [0.5, 1.0, 7.0]])
    out = colourise(v, 0.0, 1.0, "safety")
    lut = ramp("safety", 255)
    assert out[0, 0, 3] == 0 and (out[..., 3].ravel()[1:] == 255).all()
    assert np.array_equal(out[0, 1, :3], lut[0]) and np.array_equal(out[1, 2, :3], lut[254])
    assert np.array_equal(out[1, 0, :3], lut[127]) and np.array_equal(out[1, 1, :3], lut[254])


def _downsample_reference(z, k):
    rows, cols = -(-z.shape[0] // k), -(-z.shape[1] // k)
    out = np.full((rows, cols), np.nan)
    for r in range(rows):
        for c in range(cols):
            block = z[r * k:(r + 1) * k, c * k:(c + 1) * k]
            if np.isfinite(block).any():
                out[r, c] = np.nanmean(block)
    return out


def test_downsample_is_the_nan_mean_of_blocks():
    rng = np.random.default_rng(2)
    z = rng.normal(size=(2100, 1300))
    z[rng.random(z.shape) < 0.3] = np.nan
    z[:9, :9] = np.nan                                 # an all-unknown block stays unknown
    got = downsample(z, MAX_SIDE_PX)
    assert max(got.shape) <= MAX_SIDE_PX
    np.testing.assert_allclose(got, _downsample_reference(z, 3), equal_nan=True)
    assert downsample(z[:100], 5000) is z[:100] or np.array_equal(downsample(z[:100], 5000), z[:100], equal_nan=True)


# --------------------------------------------------------------------------- results

def _hazard_dir(tmp_path):
    """A hand-made designate result: one steep cell and one rough cell at known places."""
    d = tmp_path / "hand"
    d.mkdir()
    g, x0, y0 = 0.5, 1000.0, 2000.0
    slope = np.zeros((40, 30))
    rough = np.zeros((40, 30))
    slope[10, 5] = 9.0        # node (r 10, c 5): (1002.5, 2005.0)
    rough[30, 20] = 0.5       # node (r 30, c 20): (1010.0, 2015.0)
    for name, z in (("slope_deg", slope), ("roughness_m", rough)):
        write_geotiff(str(d / f"{name}.tif"), Dem(z, g, (x0, y0), "EPSG:32615"))
    rec = {"status": "ok", "strategy": "ls", "target_m": {"x": 1006.0, "y": 2009.0, "z": 0.0}, "p_safe": 0.9,
           "slope_deg": 0.0, "roughness_m": 0.0, "cost": 0.1,
           "parameters": {"slope_tolerance_deg": 5.0, "roughness_tolerance_m": 0.3},
           "crs": {"name": "WGS 84 / UTM zone 15N"}, "files": ["result.json", "roughness_m.tif", "slope_deg.tif"]}
    (d / "result.json").write_text(json.dumps(rec))
    return d


def test_layers_sit_at_the_rasters_extent_and_the_target_measures_its_hazards(tmp_path):
    d = _hazard_dir(tmp_path)
    data = load_result(str(d))
    assert data["kind"] == "designate"
    assert [L["name"] for L in data["layers"]] == ["slope_deg", "roughness_m"]
    for L in data["layers"]:      # cell edges half a cell outside the nodes
        assert L["bounds"] == pytest.approx([999.75, 1999.75, 1014.75, 2019.75])
        assert L["shape"] == [40, 30]
    (site,) = data["sites"]
    assert (site["x"], site["y"], site["p_safe"]) == (1006.0, 2009.0, 0.9)
    assert site["distance_slant_m"] == pytest.approx(np.hypot(3.5, 4.0))
    assert site["distance_rock_m"] == pytest.approx(np.hypot(4.0, 6.0))


def test_north_up_rows_whatever_the_file_stores(tmp_path):
    """A layer's row 0 is its north edge, and its steep cell sits where its y says."""
    from lunarhda.viewer import read_raster

    d = _hazard_dir(tmp_path)
    values, bounds, *_ = read_raster(str(d / "slope_deg.tif"))
    (r, c), = np.argwhere(values == 9.0)
    assert bounds[3] - (r + 0.5) * 0.5 == pytest.approx(2005.0)     # the node's y
    assert bounds[0] + (c + 0.5) * 0.5 == pytest.approx(1002.5)     # the node's x


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A small result of each command the page shows, written by the command line."""
    root = tmp_path_factory.mktemp("results")
    rng = np.random.default_rng(0)
    write_geotiff(str(root / "dem.tif"), Dem(rng.normal(0, 0.01, (40, 40)), 0.5, (1000.0, 2000.0), "EPSG:32615"))
    x = np.linspace(0, 1, 160)
    z = 5 * np.sin(6 * x)[None, :] + 3 * np.cos(4 * x)[:, None] + rng.normal(0, 0.05, (160, 160))
    write_geotiff(str(root / "big.tif"), Dem(z, 1.0, (500000.0, 4000000.0), "EPSG:32615"))
    runs = {"designate": ["designate", root / "dem.tif", "--out", root / "designate"],
            "map": ["map", root / "big.tif", "--out", root / "map", "--workers", "0", "--no-progress", "--sites", "5"],
            "descent": ["descent", "--terrain", "steep", "--frames", "3", "--out", root / "descent"],
            "montecarlo": ["montecarlo", "--terrain", "steep", "--runs", "1", "--strategies", "ls,psafe",
                           "--workers", "0", "--no-progress", "--out", root / "montecarlo"]}
    for name, argv in runs.items():
        rc, out, err = _run(argv)
        assert rc == 0, (name, err)
        assert VIEW_NAME in os.listdir(root / name), name
        assert "view.html skipped" not in err, err
    return root


def test_every_command_writes_its_page_by_default(results):
    rec = json.loads((results / "designate" / "result.json").read_text())
    assert VIEW_NAME in rec["files"]
    marker = json.loads((results / "designate" / ".lunarhda").read_text())
    assert VIEW_NAME in marker["files"]
    rec = json.loads((results / "descent" / "result.json").read_text())
    assert VIEW_NAME in rec["files"]
    for kind in ("designate", "map", "descent", "montecarlo"):
        page = (results / kind / VIEW_NAME).read_text()
        assert f'"kind":"{kind}"' in page
        # self-contained: nothing fetched at view time
        assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page), kind
        assert "http://" not in page.replace("http://www.w3.org", "") and "https://" not in page
        assert len(page) < 3_000_000


def test_map_sites_are_the_csv_rows(results):
    import csv

    with open(results / "map" / "sites.csv") as fh:
        rows = list(csv.DictReader(fh))
    data = load_result(str(results / "map"))
    assert len(data["sites"]) == len(rows) > 0
    for s, r in zip(data["sites"], rows):
        assert (s["x"], s["y"]) == (float(r["x"]), float(r["y"]))
        assert s["slope_deg"] == pytest.approx(float(r["slope_deg"]))
        assert s["distance_rock_m"] == pytest.approx(float(r["distance_rock_m"]))
    names = {L["name"] for L in data["layers"]}
    assert {"cost_integrated", "slope_deg", "roughness_m", "distance_rock_m"} <= names
    import rasterio

    for L in data["layers"]:
        with rasterio.open(results / "map" / f"{L['name']}.tif") as src:
            b = src.bounds
        assert L["bounds"] == pytest.approx([b.left, b.bottom, b.right, b.top])


def test_descent_and_montecarlo_show_their_targets(results):
    d = load_result(str(results / "descent"))
    rec = json.loads((results / "descent" / "result.json").read_text())
    targets = [s for s in d["sites"] if s["label"].endswith(" target") and s["label"].startswith("frame")]
    assert [(s["x"], s["y"]) for s in targets] == [tuple(f["target_xy_m"]) for f in rec["frames"]]
    (td,) = [s for s in d["sites"] if s["label"] == "touchdown"]
    assert (td["x"], td["y"]) == tuple(rec["touchdown"]["xy_m"])
    L = d["layers"][0]["bounds"]
    assert L[0] < td["x"] < L[2] and L[1] < td["y"] < L[3]
    m = load_result(str(results / "montecarlo"))
    assert [L["name"] for L in m["layers"]] == ["reference_dem_steep"]
    assert all(s["layer"] == "reference_dem_steep" for s in m["sites"])
    # one site per record that designated (the thesis's rows and ours, issue 27), named apart
    runs = [r for r in load_runs(str(results / "montecarlo")) if r["status"] == "ok"]
    assert 1 <= len(m["sites"]) == len(runs) == len({s["label"] for s in m["sites"]})
    assert any(s["label"] == "steep run 0 ls" for s in m["sites"]) == any(
        r["algorithm"] == "thesis" and r["strategy"] == "ls" for r in runs)


def test_no_figures_no_page_and_view_on_demand_keeps_the_result_replaceable(tmp_path, results):
    out = tmp_path / "o"
    rc, _, err = _run(["designate", results / "dem.tif", "--out", out, "--no-figures"])
    assert rc == 0, err
    assert VIEW_NAME not in os.listdir(out)
    rc, text, err = _run(["view", out])
    assert rc == 0 and err == "" and text.strip() == f"wrote {out / VIEW_NAME}"
    # the page is listed with the result set: the next run replaces it instead of refusing it
    rc, _, err = _run(["designate", results / "dem.tif", "--out", out, "--no-figures"])
    assert rc == 0, err
    assert VIEW_NAME not in os.listdir(out)
    page = tmp_path / "elsewhere.html"
    rc, _, err = _run(["view", results / "map", "--out", page])
    assert rc == 0 and page.read_text() == build_page(str(results / "map"))


def test_bad_input_gets_one_line(tmp_path, results):
    w = tmp_path / "w"
    w.mkdir()
    (w / "empty").mkdir()
    (w / "f.txt").write_text("x")
    broken = w / "broken"
    shutil.copytree(results / "designate", broken)
    os.remove(broken / "slope_deg.tif")
    bad_json = w / "badjson"
    bad_json.mkdir()
    (bad_json / "result.json").write_text("{not json")
    check(["view", w / "nope"], 1, "result directory not found", work=w)
    check(["view", w / "f.txt"], 1, "is a file, not a result directory", work=w)
    check(["view", w / "empty"], 1, "holds no lunarhda result", work=w)
    check(["view", broken], 1, "lacks slope_deg.tif", work=w)
    check(["view", bad_json], 1, "is not valid JSON", work=w)
    check(["view", results / "map", "--out", w / "no" / "such" / "p.html"], 2, "does not exist", work=w)
    check(["view", results / "map", "--out", w], 2, "--out must name a file", work=w)
    check(["view"], 2, "RESULT_DIR", work=w)
    with pytest.raises(ViewerInputError):
        write_view(str(w / "empty"))


# --------------------------------------------------------------------------- the browser

def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    why = ("no chromium on PATH (Debian: apt-get install chromium; .ci/run installs it when it can)")
    if os.environ.get("LUNARHDA_REQUIRE_BROWSER") == "1":
        pytest.fail(why + " and LUNARHDA_REQUIRE_BROWSER=1")
    print(f"skipping the browser check: {why}")
    pytest.skip(why)


def _browse(page, tmp_path, *extra):
    exe = _chromium()
    args = [exe, "--headless", "--disable-gpu", "--no-sandbox", "--no-first-run", "--hide-scrollbars",
            f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
            "--virtual-time-budget=10000", "--window-size=1300,800", *extra, f"file://{page}"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r


@pytest.mark.parametrize("kind", ["designate", "map", "descent", "montecarlo"])
def test_the_page_runs_in_a_real_browser(kind, results, tmp_path):
    page = results / kind / VIEW_NAME
    data = load_result(str(results / kind))
    r = _browse(page, tmp_path, "--dump-dom")
    console = [ln for ln in r.stderr.splitlines() if ":CONSOLE" in ln]
    assert console == [], console                    # the page logs nothing but errors
    body = re.search(r"<body([^>]*)>", r.stdout).group(1)
    assert 'data-ready="1"' in body and "data-error" not in body, body
    names = [L["name"] for L in data["layers"]]
    assert re.search(r'data-layers="([^"]*)"', body).group(1).split() == names
    assert re.findall(r'<label class="layer" data-layer="([^"]+)"', r.stdout) == names
    rows = re.findall(r'<tr class="site[^"]*" data-site="(\d+)"', r.stdout)
    assert rows == [str(i) for i in range(len(data["sites"]))] and rows
    for s in data["sites"]:
        assert f"<td>{s['label']}</td>" in r.stdout


def test_a_broken_page_is_caught(results, tmp_path):
    """The check above can fail: a script error shows on the console and keeps the marker off."""
    page = tmp_path / "bad.html"
    text = (results / "designate" / VIEW_NAME).read_text()
    page.write_text(text.replace("<script>// lunarhda view", "<script>nosuchfunction();\n// lunarhda view", 1))
    r = _browse(page, tmp_path, "--dump-dom")
    assert any(":CONSOLE" in ln and "nosuchfunction" in ln for ln in r.stderr.splitlines()), r.stderr[-2000:]
    assert 'data-ready="1"' not in r.stdout


def test_screenshot(results, tmp_path):
    shot = tmp_path / "viewer.png"
    _browse(results / "map" / VIEW_NAME, tmp_path, f"--screenshot={shot}")
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[:2] == (800, 1300)
    # the map is drawn: the canvas area holds many colours, not a blank page
    assert len(np.unique(img[100:700, 400:1200].reshape(-1, 3), axis=0)) > 50
    if os.environ.get("LUNARHDA_UPDATE_DOCS") == "1":
        shutil.copyfile(shot, os.path.join(DOCS, "viewer.png"))
