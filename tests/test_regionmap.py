"""Region maps (issue 12): tiled == in-memory, bit for bit; COG outputs; resume; workers.

The oracle is the in-memory pipeline on the same file, ``run_hda(read_dem(path), ...)``,
which shares no tiling code with ``regionmap``. Maps are small (under 300^2) with tiles
smaller than the margin the fits need (16 cells against 30), so that every tile's
results depend on its neighbours' cells: the seams are everywhere. A 2048^2 map would
take minutes here; ``benchmarks/bench_map.py`` runs that size.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
import warnings
from dataclasses import replace

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from lunarhda.designation import eligible_cells
from lunarhda.footprint import Footprint
from lunarhda.io import InputError, read_dem
from lunarhda.margins import MarginPolicy
from lunarhda.pipeline import HdaConfig, run_hda
from lunarhda.planes import FastOptions, MapFrame, PlaneFitConfig, fit_planes, frame_window, \
    midrange_m, tile_margin
from lunarhda.regionmap import OUTPUTS, SITE_COLUMNS, RegionMapConfig, map_region
from lunarhda.synthdtm import MOON_SOUTH_POLAR_STEREOGRAPHIC, SyntheticDtmConfig, \
    synthetic_dtm_window
from lunarhda.terrain import Dem

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC = os.path.join(ROOT, "src")
LOLA = os.path.join(SRC, "lunarhda", "data", "lola_dem_south.tif")
LIDAR = os.path.join(ROOT, "data", "earth", "lidar_dem_1m.tif")
NODATA = -9999.0


def _write_dtm(path, z_up, *, cell=1.0, crs=MOON_SOUTH_POLAR_STEREOGRAPHIC, nodata=NODATA,
               origin=(1000.0, -2000.0)):
    """Write ``z_up`` (rows growing with y, NaN = unknown) as a north-up float32 GeoTIFF."""
    rows, cols = z_up.shape
    data = np.where(np.isfinite(z_up), z_up, nodata)[::-1].astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=rows, width=cols, count=1,
                       dtype="float32", crs=crs, nodata=nodata,
                       transform=from_origin(origin[0], origin[1] + rows * cell, cell, cell),
                       tiled=True, blockxsize=64, blockysize=64) as dst:
        dst.write(data, 1)
    return str(path)


def _terrain(shape, seed=3):
    z = synthetic_dtm_window(SyntheticDtmConfig(shape=(512, 512), seed=seed,
                                                crater_diameter_m=(4.0, 60.0)),
                             (100, 100 + shape[0]), (50, 50 + shape[1]))
    # a mesa edge (a slope break: robust windows) and nodata regions crossing tile seams
    r, c = np.mgrid[0:shape[0], 0:shape[1]]
    z = z + np.clip(0.4 * (c - 0.6 * shape[1]), 0.0, 3.0)
    z[40:75, 30:47] = np.nan                     # crosses tile rows and columns
    z[(r - 120) ** 2 + (c - 100) ** 2 < 60] = np.nan
    z[:, 7] = np.where(r[:, 7] % 5 == 0, np.nan, z[:, 7])
    return z


@pytest.fixture(scope="module")
def dtm(tmp_path_factory):
    # 190 x 150: no tile size below divides it
    return _write_dtm(tmp_path_factory.mktemp("dtm") / "dtm.tif", _terrain((190, 150)))


def _read(out, name):
    with rasterio.open(os.path.join(out, f"{name}.tif")) as src:
        return src.read(1)[::-1]                 # north-up file -> rows growing with y


def _compare_with_memory(out, mem, hda: HdaConfig):
    """Every raster against the in-memory result on the same DTM."""
    m = mem.maps
    exact = {"slope_deg": mem.planes.slope_deg, "roughness_m": mem.planes.roughness_m,
             "cost_terrain": m.terrain, "distance_rock_m": m.distance_rock_m,
             "distance_slant_m": m.distance_slant_m, "cost_dtnr": m.dtnr, "cost_dtns": m.dtns}
    for name, ref in exact.items():
        np.testing.assert_array_equal(_read(out, name), ref, err_msg=name)
    unknown = m.unknown
    for name, cls in (("rocks", m.rocks), ("slants", m.slants)):
        got = _read(out, name)
        np.testing.assert_array_equal(got == 255, unknown, err_msg=name)
        np.testing.assert_array_equal(got == 1, cls & ~unknown, err_msg=name)
    np.testing.assert_array_equal(_read(out, "eligible") == 1,
                                  eligible_cells(mem.planes, m, clear_footprint=hda.clear_footprint))
    # the integrated cost uses eq. 17's weights, sums over the map added tile by tile
    np.testing.assert_allclose(_read(out, "cost_integrated"), m.integrated, rtol=1e-13, atol=0)


@pytest.mark.parametrize("method,tile", [("fast", 16), ("fast", 45), ("exact", 24)])
def test_tiled_map_equals_in_memory_pipeline_bit_for_bit(dtm, tmp_path, method, tile):
    planes = PlaneFitConfig(method=method, footprint=Footprint(5.0))
    hda = HdaConfig(planes=planes, margin=MarginPolicy("none"))
    cfg = RegionMapConfig(hda=hda, tile=tile, dtype="float64", sites=3, min_separation_m=15.0)
    # 16 cells: every tile reads across two neighbours on each side (margin 27 + 3)
    assert method != "fast" or tile != 16 or tile < tile_margin(planes, 1.0)
    res = map_region(dtm, tmp_path / "out", cfg, workers=0, progress=False)
    mem = run_hda(read_dem(dtm), hda, rng=cfg.seed)
    if method == "fast":
        assert mem.planes.robust_mask.sum() > 50          # the consensus ran across seams
    _compare_with_memory(res.out_dir, mem, hda)
    # the best site is the in-memory designation
    d = mem.designation
    best = res.sites[0]
    assert (best.x, best.y) == pytest.approx((d.x_m, d.y_m), abs=1e-9)
    assert best.slope_deg == d.slope_deg and best.roughness_m == d.roughness_m
    assert best.z_m == d.z_m and best.cost == pytest.approx(d.cost, rel=1e-13)
    assert res.weights == pytest.approx(mem.maps.weights, rel=1e-13)


def test_linear_distance_form_and_clear_footprint_across_tiles(dtm, tmp_path):
    hda = HdaConfig(planes=PlaneFitConfig(method="fast"), margin=MarginPolicy("none"), distance_form="linear",
                    clear_footprint=True, strategy="ls+dtns")
    cfg = RegionMapConfig(hda=hda, tile=40, dtype="float64", sites=2)
    res = map_region(dtm, tmp_path / "out", cfg, workers=0, progress=False)
    mem = run_hda(read_dem(dtm), hda, rng=cfg.seed)
    _compare_with_memory(res.out_dir, mem, hda)
    assert res.weights["dtnr"] == 0.0


@pytest.mark.parametrize("method", ["fast", "exact"])
def test_a_tile_with_its_margin_fits_like_the_whole_map(method):
    # planes-level: every 7 x 7 tile of a 61 x 53 map, read with frame_window
    z = _terrain((61, 53), seed=9)
    cfg = PlaneFitConfig(method=method, footprint=Footprint(3.0), fast=FastOptions(tile=8))
    dem = Dem(z, 0.5)
    whole = fit_planes(dem, cfg, rng=5)
    lo, hi, _ = dem.z_range_m
    for r0 in range(0, 61, 7):
        for c0 in range(0, 53, 7):
            r1, c1 = min(61, r0 + 7), min(53, c0 + 7)
            a0, a1, b0, b1 = frame_window((r0, r1), (c0, c1), (61, 53), cfg, 0.5)
            part = fit_planes(Dem(z[a0:a1, b0:b1], 0.5), cfg, rng=5,
                              frame=MapFrame(a0, b0, (61, 53), midrange_m(lo, hi)))
            for name in ("slope_rad", "roughness_m", "z_smooth_m", "status", "n_inliers"):
                np.testing.assert_array_equal(getattr(part, name)[r0 - a0:r1 - a0, c0 - b0:c1 - b0],
                                              getattr(whole, name)[r0:r1, c0:c1], err_msg=name)


def test_outputs_are_georeferenced_cloud_optimised_geotiffs(tmp_path):
    z = _terrain((300, 260), seed=4)
    path = _write_dtm(tmp_path / "dtm.tif", z, cell=2.0, origin=(5000.0, 7000.0))
    res = map_region(path, tmp_path / "out", RegionMapConfig(tile=128), workers=0, progress=False)
    with rasterio.open(path) as src:
        crs, transform = src.crs, src.transform
    # a Moon CRS: the sites as GeoPackage only (no RFC 7946 GeoJSON off the Earth, issue 24)
    assert set(res.files) == {f"{n}.tif" for n in OUTPUTS} | {"sites.gpkg", "sites.csv",
                                                            "quicklook.png", "regionmap.json"}
    assert sorted(os.listdir(res.out_dir)) == sorted(res.files)     # parts removed
    for name, (kind, desc, unit, _) in OUTPUTS.items():
        with rasterio.open(os.path.join(res.out_dir, f"{name}.tif")) as t:
            assert t.crs == crs and t.transform == transform and t.shape == (300, 260)
            assert t.profile["tiled"] and t.block_shapes == [(512, 512)]
            assert t.overviews(1) == [2], name               # 150 x 130 and no smaller
            assert t.tags(ns="IMAGE_STRUCTURE")["LAYOUT"] == "COG"
            assert t.descriptions == (desc,)
            assert t.units == ((unit or None),)
            if kind == "float":
                assert t.dtypes[0] == "float32" and np.isnan(t.nodata)
                assert t.tags(ns="IMAGE_STRUCTURE")["COMPRESSION"] == "ZSTD"          # issue 24
                smooth = name in ("slope_deg", "roughness_m", "cost_terrain", "cost_integrated")
                assert t.tags(ns="IMAGE_STRUCTURE").get("PREDICTOR") == ("3" if smooth else None)
            else:
                assert t.dtypes[0] == "uint8"
                assert t.tags(ns="IMAGE_STRUCTURE")["COMPRESSION"] == "ZSTD"
                assert t.nodata == (255 if kind == "class" else None)
    # nodata of the input is unknown in every map
    unknown = ~np.isfinite(z)
    assert np.isnan(_read(res.out_dir, "slope_deg")[unknown]).all()
    assert (_read(res.out_dir, "rocks")[unknown] == 255).all()
    assert (_read(res.out_dir, "cost_terrain")[unknown] == 1.0).all()
    assert (_read(res.out_dir, "distance_rock_m")[unknown] == 0.0).all()
    # the sites: footprints in the input CRS, at least the separation apart, eligible
    gj = _sites_vector(res.out_dir)
    import pyproj

    assert pyproj.CRS.from_user_input(gj["crs"]).equals(pyproj.CRS.from_wkt(crs.to_wkt()))
    assert len(gj["features"]) == res.record["config"]["sites"]
    elig = _read(res.out_dir, "eligible")
    xy = []
    for f, s in zip(gj["features"], res.sites):
        ring = np.array(f["geometry"]["coordinates"][0])
        assert ring.shape == (5, 2)
        assert np.ptp(ring[:, 0]) == pytest.approx(5.0) and np.ptp(ring[:, 1]) == pytest.approx(5.0)
        assert ring.mean(axis=0)[0] == pytest.approx(s.x, abs=0.6)
        assert f["properties"]["rank"] == s.rank and f["properties"]["p_safe"] is None
        assert elig[299 - s.pixel_row, s.pixel_col] == 1
        assert rasterio.transform.rowcol(transform, s.x, s.y) == (s.pixel_row, s.pixel_col)
        xy.append((s.x, s.y))
    xy = np.array(xy)
    dist = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    assert dist[np.triu_indices(len(xy), 1)].min() >= 50.0                 # 10 footprints
    assert [s.cost for s in res.sites] == sorted(s.cost for s in res.sites)
    lines = open(os.path.join(res.out_dir, "sites.csv")).read().splitlines()
    assert lines[0].split(",") == list(SITE_COLUMNS) and len(lines) == 1 + len(res.sites)


def _brute_force_sites(cost, ok, k, sep_cells):
    rr, cc = np.nonzero(ok)
    order = np.lexsort((rr * ok.shape[1] + cc, cost[rr, cc]))
    kept = []
    for i in order:
        if all((rr[i] - a) ** 2 + (cc[i] - b) ** 2 >= sep_cells ** 2 for a, b in kept):
            kept.append((rr[i], cc[i]))
            if len(kept) == k:
                break
    return kept


def test_site_ranking_is_the_whole_maps_greedy_suppression(dtm, tmp_path):
    # 16 candidates per tile and a wide separation: the tiles' lists are used up and
    # extended many times
    cfg = RegionMapConfig(tile=32, sites=12, min_separation_m=9.0, candidates_per_tile=16,
                          dtype="float64")
    res = map_region(dtm, tmp_path / "out", cfg, workers=0, progress=False)
    mem = run_hda(read_dem(dtm), cfg.hda, rng=cfg.seed)
    want = _brute_force_sites(mem.maps.integrated, eligible_cells(mem.planes, mem.maps), 12, 9.0)
    got = [(189 - s.pixel_row, s.pixel_col) for s in res.sites]
    assert got == want


def _digest(out):
    h = {n: hashlib.sha256(open(os.path.join(out, f"{n}.tif"), "rb").read()).hexdigest()
         for n in OUTPUTS}
    h["sites.csv"] = open(os.path.join(out, "sites.csv")).read()
    h["sites.gpkg"] = repr(_sites_vector(out))
    return h


def _sites_vector(out):
    """``sites.gpkg`` read back by GDAL (pyogrio) as GeoJSON-like features, rings decoded
    from the WKB: a GeoPackage's bytes hold its write time."""
    import struct

    from pyogrio.raw import read

    meta, _, geoms, fields = read(os.path.join(out, "sites.gpkg"))
    feats = []
    for k, g in enumerate(geoms):
        n = struct.unpack("<I", g[9:13])[0]
        ring = np.frombuffer(g[13:13 + 16 * n], "<f8").reshape(n, 2).tolist()
        props = {}
        for name, col in zip(meta["fields"], fields):
            v = col[k]
            props[str(name)] = None if isinstance(v, float) and np.isnan(v) else \
                (v.item() if hasattr(v, "item") else v)
        feats.append({"geometry": {"type": "Polygon", "coordinates": [ring]}, "properties": props})
    return {"crs": meta["crs"], "features": feats}


@pytest.fixture(scope="module")
def reference_run(dtm, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "out"
    cfg = RegionMapConfig(tile=48, sites=4)
    map_region(dtm, out, cfg, workers=0, progress=False)
    return cfg, _digest(out)


def test_same_files_with_one_worker_and_an_external_scheduler(dtm, tmp_path, reference_run, capfd):
    from dask.distributed import LocalCluster

    from lunarhda.cluster import MALLOC_ENV

    cfg, ref = reference_run
    before = {k: os.environ.get(k) for k in MALLOC_ENV}
    map_region(dtm, tmp_path / "w1", cfg, workers=1, progress=False)
    assert _digest(tmp_path / "w1") == ref
    # our LocalCluster's workers run with our malloc settings (the probe compares them),
    # and this process's environment is as it was
    assert "MALLOC" not in capfd.readouterr().err
    assert {k: os.environ.get(k) for k in MALLOC_ENV} == before
    # a cluster started with Dask's defaults (MALLOC_TRIM_THRESHOLD_=65536) is named
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        map_region(dtm, tmp_path / "ext", cfg, scheduler=cluster.scheduler_address,
                   progress=False)
    assert _digest(tmp_path / "ext") == ref
    err = capfd.readouterr().err
    assert "2 Dask worker(s) run with MALLOC_TRIM_THRESHOLD_=65536" in err and "about 2x slower" in err
    assert all(f"{k}={v}" in err for k, v in MALLOC_ENV.items())


def test_resume_after_sigkill_gives_the_same_files(dtm, tmp_path, reference_run):
    cfg, ref = reference_run
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "lunarhda.cli", "map", dtm, "--out", str(out), "--tile", "48",
           "--sites", "4", "--workers", "0", "--no-progress"]
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    parts = out / "parts"
    n_tiles = 4 * 4
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 120:
            done = [p for p in os.listdir(parts) if p.startswith("planes_")] if parts.is_dir() else []
            if len(done) >= 3 or proc.poll() is not None:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)              # the run and anything it started
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    before = {p: os.stat(parts / p).st_mtime_ns for p in os.listdir(parts)
              if p.startswith("planes_") and p.endswith(".npz")}
    assert 3 <= len(before) < n_tiles
    assert not (out / "regionmap.json").exists()
    # without --resume the interrupted directory is refused
    with pytest.raises(InputError, match="--resume"):
        map_region(dtm, out, cfg, workers=0, progress=False)
    res = _resume(dtm, out, cfg, before)
    assert res.tiles_reused == len(before) and res.tiles_computed == n_tiles - len(before)
    assert _digest(out) == ref
    # a finished map: --resume returns it, computing nothing
    again = map_region(dtm, out, cfg, workers=0, progress=False, resume=True)
    assert again.tiles_computed == 0 and again.sites == res.sites


def _resume(dtm, out, cfg, before):
    """Resume with the parts kept, and check that no finished tile was written again."""
    from lunarhda import regionmap as rm

    seen = {}
    real = rm._planes_task

    def spy(ctx, i, j):
        seen[(i, j)] = seen.get((i, j), 0) + 1
        return real(ctx, i, j)

    rm._planes_task = spy
    try:
        res = map_region(dtm, out, cfg, workers=0, progress=False, resume=True)
    finally:
        rm._planes_task = real
    done_before = {tuple(int(v) for v in p[len("planes_"):-4].split("_")) for p in before}
    assert not (set(seen) & done_before)                 # no tile computed twice
    assert all(v == 1 for v in seen.values())
    assert len(seen) + len(done_before) == 16            # none lost
    return res


def test_bad_inputs_are_refused_before_anything_is_written(tmp_path, dtm):
    out = tmp_path / "out"
    cases = [
        (tmp_path / "missing.tif", "not found"),
        (tmp_path, "directory"),
    ]
    bad = tmp_path / "bad.tif"
    bad.write_text("not a raster")
    cases.append((bad, "not a raster"))
    geo = tmp_path / "geo.tif"
    _write_dtm(geo, np.zeros((40, 40)), cell=0.001, crs="EPSG:4326")
    cases.append((geo, "geographic"))
    flat = tmp_path / "flat.tif"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        with rasterio.open(flat, "w", driver="GTiff", height=40, width=40, count=1,
                           dtype="float32") as dst:
            dst.write(np.zeros((1, 40, 40), np.float32))           # no geotransform
    cases.append((flat, "no geotransform"))
    two = tmp_path / "two.tif"
    with rasterio.open(two, "w", driver="GTiff", height=40, width=40, count=2, dtype="float32",
                       crs="EPSG:32615", transform=from_origin(0, 40, 1, 1)) as dst:
        dst.write(np.zeros((2, 40, 40), np.float32))
    cases.append((two, "2 bands"))
    tiny = tmp_path / "tiny.tif"
    _write_dtm(tiny, np.zeros((5, 40)))
    cases.append((tiny, "footprint"))
    for path, msg in cases:
        with pytest.raises(InputError, match=msg):
            map_region(path, out, RegionMapConfig(), workers=0, progress=False)
        assert not out.exists()
    with pytest.raises(InputError, match="band 2"):
        map_region(dtm, out, RegionMapConfig(band=2), workers=0, progress=False)
    with pytest.raises(InputError, match="--scheduler"):
        map_region(dtm, out, RegionMapConfig(), scheduler="tcp://127.0.0.1:9", timeout_s=2,
                   progress=False)
    assert not out.exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "mine.txt").write_text("keep me")
    with pytest.raises(InputError, match="not empty"):
        map_region(dtm, tmp_path / "full", RegionMapConfig(), workers=0, progress=False)
    with pytest.raises(InputError, match="no region map to resume"):
        map_region(dtm, tmp_path / "new", RegionMapConfig(), workers=0, resume=True, progress=False)
    for kw, msg in [(dict(tile=4), "tile"), (dict(dtype="float16"), "dtype"),
                    (dict(compress="jpeg"), "compress"), (dict(sites=0), "sites"),
                    (dict(min_separation_m=-1.0), "min_separation_m")]:
        with pytest.raises((ValueError, TypeError), match=msg):
            RegionMapConfig(**kw)


def test_an_absurd_worker_count_is_refused_before_anything_starts(dtm, tmp_path):
    # 1000 LocalCluster processes on a 2-core machine thrash it until the kernel kills
    # the run: refused at once (4 per core at most), nothing written
    with pytest.raises(ValueError, match=r"workers must be at most \d+ .* got 100000"):
        map_region(dtm, tmp_path / "out", RegionMapConfig(), workers=100_000, progress=False)
    assert not (tmp_path / "out").exists()


def test_resume_refuses_other_parameters(dtm, tmp_path):
    out = tmp_path / "out"
    cfg = RegionMapConfig(tile=64, sites=2)
    map_region(dtm, out, cfg, workers=0, progress=False)
    with pytest.raises(InputError, match="parameters"):
        map_region(dtm, out, replace(cfg, sites=3), workers=0, resume=True, progress=False)


def test_no_safe_site_is_said(tmp_path, capsys):
    r, c = np.mgrid[0:60, 0:60]
    path = _write_dtm(tmp_path / "steep.tif", 0.6 * c + 0.0 * r)      # 31 degrees everywhere
    from lunarhda.cli import main

    assert main(["map", path, "--out", str(tmp_path / "out"), "--workers", "0", "--no-progress",
                 "--tile", "32"]) == 3                                 # the no-safe-site exit code
    out = capsys.readouterr().out
    assert "NO SAFE SITE" in out
    rec = json.load(open(tmp_path / "out" / "regionmap.json"))
    assert rec["status"] == "no_safe_site" and rec["sites"] == []
    assert _sites_vector(tmp_path / "out")["features"] == []


class _HalfSafe:
    """A stand-in P(safe) model: records what it is given, answers 0.5."""

    patch_radius_m = 6.0

    def __init__(self):
        self.calls = []

    def __call__(self, site, patch):
        self.calls.append((site.rank, patch.shape, patch.cell_size_m))
        # the patch is centred on the site, in the map's CRS
        x0, y0 = patch.origin_m
        assert (x0 + 6.0, y0 + 6.0) == pytest.approx((site.x, site.y))
        return 0.5


def test_site_probability_hook_fills_p_safe(dtm, tmp_path):
    hook = _HalfSafe()
    res = map_region(dtm, tmp_path / "out", RegionMapConfig(tile=64, sites=3), workers=0,
                     progress=False, site_probability=hook)
    assert [c[0] for c in hook.calls] == [1, 2, 3]
    assert all(c[1:] == ((13, 13), 1.0) for c in hook.calls)
    assert all(s.p_safe == 0.5 for s in res.sites)
    rows = open(os.path.join(res.out_dir, "sites.csv")).read().splitlines()[1:]
    assert all(r.split(",")[-1] == "0.5" for r in rows)

    class Bad(_HalfSafe):
        def __call__(self, site, patch):
            return 1.5

    with pytest.raises(ValueError, match="probability"):
        map_region(dtm, tmp_path / "bad", RegionMapConfig(tile=64, sites=1), workers=0,
                   progress=False, site_probability=Bad())


def test_an_unpicklable_site_probability_is_refused_before_dask_starts(dtm, tmp_path):
    import threading

    class Locked(_HalfSafe):
        def __init__(self):
            super().__init__()
            self.lock = threading.Lock()

    with pytest.raises(TypeError, match="must be picklable; this Locked is not"):
        map_region(dtm, tmp_path / "out", RegionMapConfig(tile=64, sites=1), workers=1,
                   progress=False, site_probability=Locked())
    assert not (tmp_path / "out").exists()


_FAULTS = r"""
import ctypes, resource
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]
libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
n = 9 << 20                     # a 1024^2 tile's float64 array, as numba allocates it
p = libc.malloc(n); libc.memset(p, 1, n); libc.free(p)
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    p = libc.malloc(n); libc.memset(p, 1, n); libc.free(p)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc settings")
def test_worker_malloc_settings_reuse_freed_memory():
    # what cluster.MALLOC_ENV is for, counted by the kernel: 20 tasks' worth of a tile-sized
    # array, each freed before the next. Under Dask's default environment every one is a
    # fresh mapping whose 2304 pages fault on first touch; in our workers' environment the
    # freed memory is reused and hardly a page faults
    from lunarhda.cluster import MALLOC_ENV, worker_environ

    base = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}

    def faults(extra):
        out = subprocess.run([sys.executable, "-c", _FAULTS], env={**base, **extra},
                             capture_output=True, text=True, check=True)
        return int(out.stdout)

    dask_default = faults({"MALLOC_TRIM_THRESHOLD_": "65536"})
    ours = faults(worker_environ())
    assert dask_default >= 20 * 2000, dask_default
    assert ours < 200, ours
    assert {k: worker_environ()[k] for k in MALLOC_ENV} == MALLOC_ENV


def test_the_malloc_warning_names_slow_settings_only():
    from lunarhda.regionmap import _malloc_slowdown

    mm, tr = "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"
    assert _malloc_slowdown({tr: "65536"}) == "2x"                    # Dask's default
    assert _malloc_slowdown({}) == "1.2x"                             # glibc's defaults
    assert _malloc_slowdown({mm: "33554432"}) == "1.2x"
    assert _malloc_slowdown({mm: "1048576", tr: "1073741824"}) == "1.2x"
    assert _malloc_slowdown({mm: "33554432", tr: "1073741824"}) is None     # ours
    assert _malloc_slowdown({mm: "33554432", tr: "4294967296"}) is None     # more than ours
    assert _malloc_slowdown({mm: "lots", tr: "1073741824"}) == "1.2x"


def test_a_local_cluster_that_fails_to_start_leaves_nothing(dtm, tmp_path, monkeypatch):
    # the LocalCluster starts in a thread while this process scans the tiles (and writes
    # their parts): if it never comes up, the error is raised and the new run's parts go
    import contextlib

    import lunarhda.cluster as cluster

    @contextlib.contextmanager
    def broken(**kwargs):
        time.sleep(0.5)
        raise OSError("no port left")
        yield

    monkeypatch.setattr(cluster, "dask_client", broken)
    with pytest.raises(OSError, match="no port left"):
        map_region(dtm, tmp_path / "out", RegionMapConfig(tile=32), workers=2, progress=False)
    assert not (tmp_path / "out").exists()


def _truncated_dtm(tmp_path):
    """A DTM whose header is intact (size, CRS, transform pass the checks) and whose
    tiles' data are cut off, which only the first read finds."""
    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    full = tmp_path / "full.tif"
    write_synthetic_dtm(str(full), SyntheticDtmConfig(shape=(512, 512), seed=3))
    cut = tmp_path / "cut.tif"
    cut.write_bytes(full.read_bytes()[:5000])
    return cut


def test_a_truncated_dtm_is_one_line_and_leaves_nothing(tmp_path):
    cut = _truncated_dtm(tmp_path)
    with pytest.raises(InputError, match=r"cut.tif: cannot read rows .* \(truncated or corrupt"):
        map_region(cut, tmp_path / "out", RegionMapConfig(tile=128), workers=0, progress=False)
    assert not (tmp_path / "out").exists()


def test_missing_folders_above_out_are_made_and_removed_again_on_a_bad_input(dtm, tmp_path):
    # as every command does: the README's `--out out/lola` works on a fresh clone
    res = map_region(dtm, tmp_path / "a" / "b" / "out", RegionMapConfig(tile=48, sites=2),
                     workers=0, progress=False)
    assert (tmp_path / "a" / "b" / "out" / "regionmap.json").exists() and res.sites
    # a new run that stops on a bad input leaves none of the folders it made
    cut = _truncated_dtm(tmp_path)
    with pytest.raises(InputError, match="truncated or corrupt"):
        map_region(cut, tmp_path / "c" / "d" / "out", RegionMapConfig(tile=128), workers=0,
                   progress=False)
    assert not (tmp_path / "c").exists()
    # --out below a file: one line naming it, nothing made
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match=r"f is a file, not a directory"):
        map_region(dtm, tmp_path / "f" / "g" / "out", RegionMapConfig(tile=48), workers=0,
                   progress=False)
    assert (tmp_path / "f").read_text() == "x"


def test_a_bad_input_found_while_the_local_cluster_starts_leaves_no_process(tmp_path):
    # the LocalCluster starts in a thread while this process scans the first tiles: a
    # truncated DTM found there must take down every process the start makes (it may
    # still be spawning workers) and write nothing. (Not checked: a worker may log
    # Dask's "Failed to communicate with scheduler during heartbeat" as the cluster
    # closes on a loaded machine, as it may at the end of any run.)
    from lunarhda.cluster import child_processes

    path = _truncated_dtm(tmp_path)
    before = child_processes()
    with pytest.raises(InputError, match="cannot read rows"):
        map_region(path, tmp_path / "out", RegionMapConfig(tile=32), workers=2, progress=False)
    assert not (tmp_path / "out").exists()
    time.sleep(3.0)                      # a worker spawned late would be up by now
    assert not child_processes() - before


def test_real_lola_tile_on_the_command_line(tmp_path, capsys):
    # 1600 m/px: a 5 km footprint (5 x 5 cells, 8 km), 5 deg over it, 50 m roughness
    from lunarhda.cli import main

    out = tmp_path / "lola"
    assert main(["map", LOLA, "--out", str(out), "--footprint", "5000", "--slope-tol", "5",
                 "--roughness-tol", "50", "--tile", "256", "--sites", "5", "--workers", "0",
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "762 x 762 cells at 1600 m" in text
    rec = json.load(open(out / "regionmap.json"))
    assert rec["status"] == "ok" and len(rec["sites"]) == 5
    for s in rec["sites"]:
        assert s["slope_deg"] < 5.0 and s["roughness_m"] < 50.0
        assert -90.0 < s["lat_deg"] < -60.0    # the south polar region (its corners: -61.5)
    with rasterio.open(LOLA) as src, rasterio.open(out / "slope_deg.tif") as t:
        assert t.crs == src.crs and t.transform == src.transform


def test_real_lidar_dem_matches_its_in_memory_designation(tmp_path):
    cfg = RegionMapConfig(tile=96, dtype="float64", sites=3)
    res = map_region(LIDAR, tmp_path / "out", cfg, workers=0, progress=False)
    mem = run_hda(read_dem(LIDAR), cfg.hda, rng=cfg.seed)
    _compare_with_memory(res.out_dir, mem, cfg.hda)
    assert (res.sites[0].x, res.sites[0].y) == pytest.approx((mem.designation.x_m,
                                                              mem.designation.y_m))
    assert res.sites[0].lat_deg == pytest.approx(46.5, abs=0.5)      # North Dakota / Minnesota


def test_a_dtm_in_feet_is_mapped_in_metres_like_read_dem(tmp_path):
    # Texas central (US survey feet), elevations in feet too (the CRS's unit, as read_dem
    # assumes without a band unit): the tiles must hold read_dem's metres
    z = _terrain((120, 100), seed=5) / 0.3048006096
    path = _write_dtm(tmp_path / "ft.tif", z, cell=3.2808333, crs="EPSG:2277",
                      origin=(2_300_000.0, 10_000_000.0))
    cfg = RegionMapConfig(tile=32, dtype="float64", sites=2)
    res = map_region(path, tmp_path / "out", cfg, workers=0, progress=False)
    mem = run_hda(read_dem(path), cfg.hda, rng=cfg.seed)
    assert res.cell_size_m == pytest.approx(1.0, abs=1e-6)
    _compare_with_memory(res.out_dir, mem, cfg.hda)
    best = res.sites[0]
    # the site in the CRS's feet, the designation in metres
    u = mem.dem.crs_unit_m
    assert (best.x * u, best.y * u) == pytest.approx((mem.designation.x_m, mem.designation.y_m))
    gj = _sites_vector(res.out_dir)                      # the native CRS's feet (issue 24)
    ring = np.array(gj["features"][0]["geometry"]["coordinates"][0])
    assert np.ptp(ring[:, 0]) * u == pytest.approx(5.0)                  # a 5 m footprint
    import pyproj

    assert pyproj.CRS.from_user_input(gj["crs"]).axis_info[0].unit_name.lower().startswith("us survey foot")


def _encoded_dtm(path, kind, z_up):
    """``z_up`` (NaN = unknown) stored as one of the encodings DTMs come in."""
    rows, cols = z_up.shape
    known = np.isfinite(z_up)
    prof = dict(driver="GTiff", height=rows, width=cols, count=1, crs=MOON_SOUTH_POLAR_STEREOGRAPHIC,
                transform=from_origin(1000.0, -2000.0 + rows, 1.0, 1.0), tiled=True,
                blockxsize=32, blockysize=32)
    scale, offset, nodata, mask = 1.0, 0.0, None, None
    if kind == "float32, NaN nodata, an infinite cell":
        dt, nodata = "float32", float("nan")
        raw = np.where(known, z_up, np.nan)
        raw[5, 9] = np.inf
    elif kind == "float32, no nodata, NaN cells":
        dt, raw = "float32", np.where(known, z_up, np.nan)
    elif kind == "int16, nodata, scale and offset":
        dt, nodata, scale, offset = "int16", -32768, 0.5, 1200.0
        raw = np.where(known, np.round((z_up - offset) / scale), nodata)
    elif kind == "int16, nodata, negative scale":
        dt, nodata, scale, offset = "int16", -32768, -0.25, 3000.0
        raw = np.where(known, np.round((z_up - offset) / scale), nodata)
    elif kind == "float32, internal mask":
        dt, raw, mask = "float32", np.where(known, z_up, -1.0), known
    elif kind == "float64, a cell that overflows its scale":
        # 1e-300 m per stored unit: one stored value becomes inf once scaled (unknown)
        dt, scale = "float64", 1e300
        raw = np.where(known, z_up / scale, np.nan)
        raw[60, 33] = 1e10
    else:
        raise AssertionError(kind)
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True), \
            rasterio.open(path, "w", dtype=dt, nodata=nodata, **prof) as dst:
        dst.write(raw[::-1].astype(dt), 1)
        dst.scales, dst.offsets = (scale,), (offset,)
        if mask is not None:
            dst.write_mask(mask[::-1])
    return str(path)


@pytest.mark.parametrize("kind", ["float32, NaN nodata, an infinite cell",
                                  "float32, no nodata, NaN cells",
                                  "int16, nodata, scale and offset",
                                  "int16, nodata, negative scale",
                                  "float32, internal mask",
                                  "float64, a cell that overflows its scale"])
def test_every_encoding_reads_as_read_dem_reads_it(tmp_path, kind):
    # the tiles (and the scan's extremes, taken on the stored values) must hold exactly
    # what read_dem gives: the same unknown cells, height reference and maps
    path = _encoded_dtm(tmp_path / "dtm.tif", kind, _terrain((96, 80), seed=7))
    cfg = RegionMapConfig(tile=32, dtype="float64", sites=2)
    res = map_region(path, tmp_path / "out", cfg, workers=0, progress=False)
    dem = read_dem(path)
    z = dem.z_m
    rec = res.record
    assert rec["n_known_cells"] == int(np.isfinite(z).sum())
    assert rec["z_ref_m"] == midrange_m(np.nanmin(z), np.nanmax(z))
    _compare_with_memory(res.out_dir, run_hda(dem, cfg.hda, rng=cfg.seed), cfg.hda)


def test_synthetic_dtm_is_the_same_in_any_window():
    cfg = SyntheticDtmConfig(shape=(400, 300), seed=11, crater_diameter_m=(3.0, 80.0))
    whole = synthetic_dtm_window(cfg, (0, 400), (0, 300))
    for rows, cols in [((0, 37), (0, 300)), ((130, 301), (77, 211)), ((399, 400), (299, 300))]:
        np.testing.assert_array_equal(synthetic_dtm_window(cfg, rows, cols),
                                      whole[rows[0]:rows[1], cols[0]:cols[1]])
    other = synthetic_dtm_window(replace(cfg, seed=12), (0, 400), (0, 300))
    assert not np.array_equal(other, whole)
    # craters: bowls tens of cm to metres deep; rocks: cells well above their neighbours
    assert np.ptp(whole) > 3.0
    hp = whole - 0.25 * (np.roll(whole, 1, 0) + np.roll(whole, -1, 0) + np.roll(whole, 1, 1)
                         + np.roll(whole, -1, 1))
    assert (hp[2:-2, 2:-2] > 0.3).sum() > 5
    with pytest.raises(ValueError, match="inside"):
        synthetic_dtm_window(cfg, (0, 401), (0, 300))


# ----------------------------------------------------------------- kernels (also without JIT)

@pytest.mark.kernels
@pytest.mark.parametrize("seed", [0, 1])
def test_distance_bands_with_carries_equal_the_whole_transform(seed):
    from scipy import ndimage

    from lunarhda.core.distance import big_distance, squared_distance_cells, \
        squared_distance_strip

    rng = np.random.default_rng(seed)
    m = rng.random((23, 17)) < 0.03
    m[rng.integers(23), rng.integers(17)] = True
    whole = squared_distance_cells(m)
    np.testing.assert_array_equal(np.sqrt(whole), ndimage.distance_transform_edt(~m))
    for h in (1, 4, 9):
        for r0 in range(0, 23, h):
            r1 = min(23, r0 + h)
            up = np.zeros(17, np.int64)
            down = np.zeros(17, np.int64)
            for c in range(17):
                above, below = np.nonzero(m[:r0, c])[0], np.nonzero(m[r1:, c])[0]
                up[c] = r0 - above[-1] if above.size else 0
                down[c] = below[0] + 1 if below.size else 0
            np.testing.assert_array_equal(
                squared_distance_strip(m[r0:r1], up, down, big_distance(23, 17)), whole[r0:r1])


@pytest.mark.kernels
@pytest.mark.parametrize("shape, p", [((1, 1), 0.5), ((1, 7), 0.3), ((9, 1), 0.3), ((5, 12), 0.0),
                                      ((23, 17), 0.05), ((40, 301), 0.002)])
def test_the_memory_order_column_pass_equals_the_column_by_column_reference(shape, p):
    # the kernel sweeps rows over chunks of columns; the reference sweeps each column in
    # turn (the textbook order). Random targets and carries (nearest target above and below
    # the strip, 0 = none), fewer columns than chunks, no target at all: the same bits
    from lunarhda.core.distance import (_squared_distance_strip_by_column, big_distance,
                                        squared_distance_strip)

    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    rows, cols = shape
    for _ in range(5):
        m = rng.random(shape) < p
        up = rng.integers(1, 6, cols) * (rng.random(cols) < 0.5)
        down = rng.integers(1, 6, cols) * (rng.random(cols) < 0.5)
        big = big_distance(rows + 12, cols)
        got = squared_distance_strip(m, up, down, big)
        np.testing.assert_array_equal(got, _squared_distance_strip_by_column(m, up, down, big))


@pytest.mark.kernels
@pytest.mark.parametrize("hw", [1, 2, 3])
def test_window_sums_of_a_window_of_the_map_are_the_maps(hw):
    from lunarhda.core import fastplanes as F

    rng = np.random.default_rng(hw)
    Z = rng.normal(0.0, 0.3, (19, 16)).cumsum(axis=1)
    Z[rng.random(Z.shape) < 0.08] = np.nan
    ex = rng.random(Z.shape) < 0.1
    G = np.array([0.0, 0.0, -1.0])
    whole = F.box_planes(Z, 0.5, hw, 3, G, ex, 1.5)
    whole_out = F.box_outliers(Z, 0.5, hw, 3, ex, 2.5, 1e-3, 1.5)
    for a0, b0 in ((3, 5), (hw, 1), (7, 0)):
        sub = (slice(a0, None), slice(b0, None))
        part = F.box_planes(Z[sub], 0.5, hw, 3, G, ex[sub], 1.5, True, a0, b0)
        part_out = F.box_outliers(Z[sub], 0.5, hw, 3, ex[sub], 2.5, 1e-3, 1.5, a0, b0)
        inner = (slice(hw, None), slice(hw, None))     # cells whose window is inside
        for got, want in zip(part, whole):
            np.testing.assert_array_equal(got[inner], want[sub][inner])
        np.testing.assert_array_equal(part_out[inner], whole_out[sub][inner])


@pytest.mark.kernels
def test_fractal_noise_is_a_function_of_map_coordinates():
    from lunarhda.core.noise import fbm

    whole = fbm(0, 0, 12, 10, 0.5, 7, 4.0, 3, 0.8)
    np.testing.assert_array_equal(fbm(5, 3, 4, 6, 0.5, 7, 4.0, 3, 0.8), whole[5:9, 3:9])
    assert np.abs(whole).max() < 2.0 and whole.std() > 0.05
    assert not np.array_equal(fbm(0, 0, 12, 10, 0.5, 8, 4.0, 3, 0.8), whole)


def test_a_part_reads_as_np_load_reads_it(tmp_path):
    """Parts are read by mapping each ``.npy`` member where it lies in the zip (no CRC
    pass): every kind of array a part holds reads back equal to ``np.load``'s, big ones
    (mapped) and small ones (copied), 0-d, bool, Fortran order, a zip64 member; a
    compressed member falls back to a plain read; the arrays outlive the file."""
    from lunarhda import regionmap as rm

    rng = np.random.default_rng(5)
    arrays = {
        "big_f64": rng.normal(size=(300, 257)),                  # > 64 KiB: mapped
        "big_u32": rng.integers(0, 2 ** 32, (129, 131), dtype=np.uint32),
        "small_u8": rng.integers(0, 255, (7, 5), dtype=np.uint8),
        "flags": rng.random((40, 3)) > 0.5,
        "fortran": np.asfortranarray(rng.normal(size=(90, 110))),
        "scalar_f": np.array(2.5), "scalar_i": np.array(-7, dtype=np.int64),
        "empty": np.zeros((0, 4)),
    }
    path = str(tmp_path / "p.npz")
    rm._save(path, **arrays)
    with np.load(path) as ref, rm._Part(path) as p:
        for k, a in arrays.items():
            got = p[k]
            assert type(got) is np.ndarray and got.dtype == a.dtype and got.shape == a.shape, k
            np.testing.assert_array_equal(got, ref[k], err_msg=k)
            np.testing.assert_array_equal(got, a, err_msg=k)
        kept = p["big_f64"]
        with pytest.raises(KeyError):
            p["absent"]
    os.remove(path)
    np.testing.assert_array_equal(kept, arrays["big_f64"])      # the mapping outlives the file
    comp = str(tmp_path / "c.npz")
    np.savez_compressed(comp, z=arrays["big_f64"])
    with rm._Part(comp) as p:
        np.testing.assert_array_equal(p["z"], arrays["big_f64"])
