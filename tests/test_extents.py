"""Inputs whose sizes cannot hold the work: refused up front, in one line, by every command
alike (a lander wider than the map, points along a strip, a DEM with no known cell, a
grid so fine that rays would march for hours)."""
import time

import numpy as np
import pytest

from lunarhda.core.raytrace import raytrace_bilinear
from test_contract import _file, _run, _tif, check, samples  # noqa: F401  (samples: the corpus fixture)

BIG = "legs: 4\npad_radius_m: 1200\npad_diameter_m: 300\nbody_radius_m: 800\nclearance_m: 400\ntilt_tolerance_deg: 12\n"


def _dem(work, name, z, cell=0.5, **kw):
    from rasterio.transform import from_origin
    return _tif(work, name, z, crs="EPSG:32615", transform=from_origin(0, z.shape[0] * cell, cell, cell), **kw)


def _ground(n=60):
    return np.random.default_rng(0).normal(0, 0.01, (n, n)).astype(np.float32)


@pytest.mark.parametrize("command", ["designate", "map"])
def test_a_lander_wider_than_the_map_is_refused_before_any_work(command, tmp_path):
    dem = _dem(tmp_path, "g.tif", _ground())
    lander = _file(tmp_path, "mm.yaml", BIG)
    argv = {"designate": ["designate", dem, "--out", tmp_path / "out", "--no-figures", "--lander", lander],
            "map": ["map", dem, "--out", tmp_path / "out", "--lander", lander, "--workers", "0"]}[command]
    line = check(argv, 1, "the lander 'custom' is 2700 m across (pads and body), wider than the 30 x 30 m map",
                 work=tmp_path, inputs=[dem, lander], seconds=10.0)
    assert "wrong unit" in line


@pytest.mark.parametrize("xy,fragment", [
    # exactly on the line y = 2x (its bounding box has an area), and 3 mm off it
    (lambda t, r: np.column_stack([t, 2 * t]), "a strip 1."),
    (lambda t, r: np.column_stack([t, 2 * t + r.normal(0, 1e-3, t.size)]), "a strip 0.00"),
    # a 0.3 m strip at 30 deg from x (its bounding box holds the footprint)
    (lambda t, r: (np.column_stack([t, r.uniform(0, 0.3, t.size)])
                   @ np.array([[np.cos(0.52), np.sin(0.52)], [-np.sin(0.52), np.cos(0.52)]])), "a strip 0.3"),
], ids=["diagonal-line", "noisy-line", "narrow-strip"])
def test_points_along_a_strip_are_refused(xy, fragment, tmp_path):
    rng = np.random.default_rng(0)
    t = np.linspace(0, 30, 500)
    p = _file(tmp_path, "line.npy", np.column_stack([xy(t, rng), np.zeros(t.size)]))
    line = check(["designate", p, "--out", tmp_path / "out", "--no-figures"], 1, fragment, work=tmp_path,
                 inputs=[p], seconds=10.0)
    assert "narrower than the 5 m footprint" in line


def test_a_strip_along_an_axis_is_a_map_too_small(tmp_path):
    t = np.linspace(0, 30, 500)
    p = _file(tmp_path, "s.npy", np.column_stack([t, np.random.default_rng(0).uniform(0, 0.3, t.size), 0 * t]))
    check(["designate", p, "--out", tmp_path / "out", "--no-figures"], 1, "footprint_m 5 m spans", work=tmp_path,
          inputs=[p], seconds=10.0)


@pytest.mark.parametrize("command", ["designate", "map", "scan"])
def test_a_dem_with_no_known_cell_is_refused_alike(command, tmp_path):
    p = _dem(tmp_path, "nan.tif", np.full((60, 60), np.nan, np.float32), nodata=float("nan"))
    argv = {"designate": ["designate", p, "--out", tmp_path / "out", "--no-figures"],
            "map": ["map", p, "--out", tmp_path / "out", "--workers", "0"],
            "scan": ["scan", p, "--out", tmp_path / "p.npy"]}[command]
    check(argv, 1, "the DEM has no finite elevation: every one of its 3,600 cells is nodata", work=tmp_path,
          inputs=[p], seconds=10.0)


def test_scan_of_a_nanometre_grid_is_answered_in_seconds(tmp_path):
    p = _file(tmp_path, "d.npy", np.random.default_rng(0).normal(0, 0.01, (200, 200)))
    t0 = time.monotonic()
    check(["scan", p, "--cell-size", "1e-9", "--out", tmp_path / "p.npy"], 1, "no ray hit the DEM", work=tmp_path,
          inputs=[p], seconds=20.0)
    assert time.monotonic() - t0 < 20.0


@pytest.mark.kernels
@pytest.mark.parametrize("s", [1.0, 1e-9])
def test_raytrace_marches_only_over_the_grid(s):
    # a tilted plane z = 0.2 x over 11 x 11 nodes; the same geometry at any scale hits at
    # the same (scaled) range, and a ray that passes beside the grid misses
    z = np.tile(0.2 * np.arange(11.0), (11, 1)) * s
    d = np.array([[0.6, 0.0, -0.8], [0.0, 0.0, -1.0], [0.6, 0.0, -0.8]])
    o = np.array([[5.0, 5.0, 4.0], [5.0, 5.0, 4.0], [5.0, 50.0, 4.0]]) * s
    t = raytrace_bilinear(z, 0.0, 0.0, s, 0.0, 2.0 * s, o, d, 1e-9 * s)
    assert t[0] == pytest.approx(3.0 / 0.92 * s, rel=1e-8)
    assert t[1] == pytest.approx(3.0 * s, rel=1e-8)
    assert np.isnan(t[2])
