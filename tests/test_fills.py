"""Undeclared nodata fills (``io.fills``): the same refusal from every command that reads a
DEM, one line naming the value and how to declare it, and ``--nodata`` that declares it."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lunarhda.io import InputError
from lunarhda.io.fills import FillScan, check_fills
from test_contract import _run, _tif, check, samples  # noqa: F401  (samples: the corpus fixture)


def _ground(n=120, seed=0):
    return np.random.default_rng(seed).normal(0.0, 0.02, (n, n)).astype(np.float32)


def _dem(work, name, z, cell=0.5):
    from rasterio.transform import from_origin
    return _tif(work, name, z, crs="EPSG:32615", transform=from_origin(0, z.shape[0] * cell, cell, cell))


def _filled(fill, dtype=np.float32):
    z = _ground().astype(dtype) if np.dtype(dtype).kind == "f" else np.round(_ground() * 1000).astype(dtype)
    z[30:70, 30:70] = fill
    return z


FILLS = [(-9999.0, np.float32, "cells hold -9999, a common nodata fill value"),
         (-32768, np.int16, "cells hold -32768, a common nodata fill value"),
         (1e30, np.float32, "cells hold 1e+30, a common nodata fill value"),
         (-3.4e38, np.float32, "cells hold -3.4e+38, a common nodata fill value"),
         (-3.4028234663852886e38, np.float32, "cells hold -3.40282e+38")]


def _map(path, work, *opts):
    return ["map", path, "--out", work / "out", "--footprint", "3", "--workers", "0", "--no-progress", *opts]


def _des(path, work, *opts):
    return ["designate", path, "--out", work / "out", "--no-figures", *opts]


@pytest.mark.parametrize("command", ["designate", "map", "scan"])
@pytest.mark.parametrize("fill,dtype,fragment", FILLS, ids=[f"{f:g}-{np.dtype(d).name}" for f, d, _ in FILLS])
def test_every_command_refuses_the_same_fill(command, fill, dtype, fragment, tmp_path):
    p = _dem(tmp_path, "f.tif", _filled(fill, dtype))
    argv = {"designate": _des(p, tmp_path), "map": _map(p, tmp_path),
            "scan": ["scan", p, "--out", tmp_path / "p.npy"]}[command]
    line = check(argv, 1, fragment, work=tmp_path, inputs=[p])
    assert "--nodata" in line and "gdal_edit.py -a_nodata" in line and "1,600 cells" in line


def test_a_plateau_far_from_the_ground_is_a_fill(tmp_path):
    # a LOLA-like tile at -2 km whose voids hold 0: not a sentinel, a plateau 2 km above the rest
    rng = np.random.default_rng(1)
    z = (-2000 + np.cumsum(rng.normal(0, 1, (200, 200)), axis=1)).astype(np.float32)
    z[50:80, 60:120] = 0.0
    p = _dem(tmp_path, "lola.tif", z, cell=5.0)
    for argv in (_des(p, tmp_path), _map(p, tmp_path)):
        line = check(argv, 1, "of the cells hold exactly 0, a flat plateau far from all other elevations",
                     work=tmp_path, inputs=[p])
        assert "--nodata 0" in line and "-2039" in line


def test_declared_nodata_is_unknown_ground(tmp_path):
    p = _dem(tmp_path, "f.tif", _filled(-9999.0))
    rc, out, err = _run(_des(p, tmp_path, "--nodata", "-9999", "--margin", "none", "--min-psafe", "none"))
    assert rc == 0, err
    rec = json.loads((tmp_path / "out" / "result.json").read_text())
    assert rec["input"]["nodata_declared"] == -9999.0 and rec["input"]["nodata_declared_cells"] == 1600
    x, y = rec["target"]["x"], rec["target"]["y"]
    # the fill is rows 30-69, cols 30-69 of a north-up raster: x 15..35 m, y 25..45 m
    assert not (15 <= x <= 35 and 25 <= y <= 45), (x, y)
    rc, out, err = _run(_map(p, tmp_path / "m", "--nodata", "-9999"))
    assert rc == 0, err
    rows = (tmp_path / "m" / "out" / "sites.csv").read_text().splitlines()[1:]
    for r in rows:
        x, y = float(r.split(",")[1]), float(r.split(",")[2])
        assert not (15 <= x <= 35 and 25 <= y <= 45), r


def test_nodata_is_refused_for_point_clouds(samples, tmp_path):  # noqa: F811
    check(_des(samples / "cloud.npy", tmp_path, "--nodata", "-9999"), 1, "option 'nodata' applies to DEMs",
          work=tmp_path)


@pytest.mark.parametrize("z", [
    # flat ground with flat-topped 2 m boxes: exact plateaus, but ground
    np.where(np.add.outer(np.arange(100), np.arange(100)) % 50 < 10, 2.0, 0.0),
    # a bathymetric DEM around -9999 m: the sentinel value is among its neighbours
    -9999.0 + np.round(np.random.default_rng(2).normal(0, 3, (100, 100))),
    # flat ground with one 900 m spike: the plateau is the ground
    np.where(np.arange(10000).reshape(100, 100) == 5050, 900.0, 0.0),
    # a uniform DEM
    np.zeros((50, 50)),
], ids=["boxes", "bathymetry", "spike", "flat"])
def test_ground_is_not_a_fill(z):
    check_fills(z.astype(np.float32), None, "g.tif")


def test_declared_nodata_cells_are_not_judged():
    z = _filled(-9999.0)
    with pytest.raises(InputError, match="1,600 cells hold -9999"):
        check_fills(z, None, "f.tif")
    check_fills(z, z != np.float32(-9999.0), "f.tif")


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 120), st.sampled_from([-9999.0, 0.0]))
def test_window_by_window_judges_as_the_whole(rows_per_block, fill):
    # map's scan (block by block) and designate's (whole) give the same verdict and message
    rng = np.random.default_rng(3)
    z = (-2000 + rng.normal(0, 5, (120, 90))).astype(np.float32)
    z[10:40, 20:60] = fill

    def verdict(blocks):
        scan = FillScan(z.size, z.dtype)
        for b in blocks:
            scan.update(b)
        try:
            scan.verdict("f.tif")
        except InputError as e:
            return str(e)
        return None

    whole = verdict([z])
    assert whole is not None
    assert verdict([z[r:r + rows_per_block] for r in range(0, z.shape[0], rows_per_block)]) == whole
