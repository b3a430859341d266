"""GIS outputs (issue 24): vectors that open in the right place, one COG writer for every raster.

* GeoJSON is RFC 7946 (WGS 84 longitude/latitude, no ``crs`` member) and is written only
  for an Earth CRS; the same features in the native CRS go to a GeoPackage. Four cases:
  the Autzen LAZ (a foot CRS without an EPSG code), a projected synthetic DEM (UTM), the
  LOLA Moon DTM, the Kinect frame in its level frame. Read back with pyogrio (GDAL) and
  checked against the input's extent transformed to WGS 84 by pyproj here.
* Every raster of ``designate`` and ``map`` is a COG by the TIFF layout itself (a small
  re-implementation of GDAL's ``validate_cloud_optimized_geotiff`` checks: the ghost
  header, IFDs before the data, tiles, overviews smallest-data-first), compressed with a
  predictor, with one set of unit strings; P(safe) is NaN where nothing was evaluated.
"""
import json
import os
import struct

import numpy as np
import pytest

import lunarhda as hda
from lunarhda.cli import main
from lunarhda.io import write_geotiff
from lunarhda.terrain import Dem

pyogrio = pytest.importorskip("pyogrio")
pyproj = pytest.importorskip("pyproj")
rasterio = pytest.importorskip("rasterio")

ROOT = os.path.join(os.path.dirname(__file__), "..")
DATA = os.path.join(ROOT, "data")
AUTZEN = os.path.join(DATA, "earth", "autzen_trim.laz")
KINECT = os.path.join(DATA, "depth", "frame_20121214T142255.814212")
LOLA = os.path.join(ROOT, "src", "lunarhda", "data", "lola_dem_south.tif")
WGS84 = pyproj.CRS.from_epsg(4326)


# ------------------------------------------------------------------ COG layout, from the TIFF bytes

_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8, 16: 8, 17: 8, 18: 8}
_TYPE_FMT = {1: "B", 3: "H", 4: "I", 16: "Q", 6: "b", 8: "h", 9: "i", 17: "q", 11: "f", 12: "d"}


def _ifds(path):
    """[(ifd_offset, ifd_end, {tag: values})] of a (Big)TIFF, read by the TIFF 6 / BigTIFF layout."""
    with open(path, "rb") as fh:
        b = fh.read()
    e = {b"II": "<", b"MM": ">"}[b[:2]]
    big = struct.unpack(e + "H", b[2:4])[0] == 43
    off = struct.unpack(e + ("Q" if big else "I"), b[8:16] if big else b[4:8])[0]
    out = []
    while off:
        n = struct.unpack(e + ("Q" if big else "H"), b[off:off + (8 if big else 2)])[0]
        p = off + (8 if big else 2)
        tags = {}
        for _ in range(n):
            if big:
                tag, typ, cnt = struct.unpack(e + "HHQ", b[p:p + 12])
                val, vsize = b[p + 12:p + 20], 8
                p += 20
            else:
                tag, typ, cnt = struct.unpack(e + "HHI", b[p:p + 8])
                val, vsize = b[p + 8:p + 12], 4
                p += 12
            size = _TYPE_SIZE[typ] * cnt
            if size > vsize:
                at = struct.unpack(e + ("Q" if big else "I"), val)[0]
                val = b[at:at + size]
            if typ == 2:
                tags[tag] = val[:size].rstrip(b"\0").decode("latin-1")
            elif typ in _TYPE_FMT:
                tags[tag] = struct.unpack(e + _TYPE_FMT[typ] * cnt, val[:size])
        nxt = struct.unpack(e + ("Q" if big else "I"), b[p:p + (8 if big else 4)])[0]
        out.append((off, p + (8 if big else 4), tags))
        off = nxt
    return b, big, out


def cog_problems(path) -> list[str]:
    """What keeps ``path`` from being a Cloud-Optimised GeoTIFF (empty: it is one).

    The checks of GDAL's validate_cloud_optimized_geotiff.py, from the bytes: the ghost
    header right after the TIFF header (LAYOUT=IFDS_BEFORE_DATA, BLOCK_ORDER=ROW_MAJOR),
    the first IFD right after it, every IFD tiled and before any image data, overviews
    halving in size, and the data of each overview before that of the level above it
    (the full resolution last); plus GDAL's own reading (``LAYOUT=COG``)."""
    b, big, ifds = _ifds(path)
    bad = []
    head = 16 if big else 8
    ghost = b[head:head + 200].decode("latin-1")
    if not ghost.startswith("GDAL_STRUCTURAL_METADATA_SIZE="):
        bad.append("no GDAL structural metadata (ghost header) after the TIFF header")
    else:
        size = int(ghost[30:36])
        text = b[head + 43:head + 43 + size].decode("latin-1")
        for item in ("LAYOUT=IFDS_BEFORE_DATA", "BLOCK_ORDER=ROW_MAJOR"):
            if item not in text:
                bad.append(f"ghost header lacks {item}")
        if ifds[0][0] - (head + 43 + size) not in (0, 1):             # word-aligned
            bad.append(f"first IFD at {ifds[0][0]}, not right after the ghost header")
    offsets = [o for _, _, t in ifds for o in t.get(324, t.get(273, ())) if o]
    data_start = min(offsets) if offsets else len(b)
    widths = []
    firsts = []
    for off, end, t in ifds:
        if 322 not in t or 324 not in t or 273 in t:
            bad.append(f"IFD at {off} is not tiled")
            continue
        if end > data_start:
            bad.append(f"IFD at {off} lies after image data")
        if t.get(254, (0,))[0] & 4:          # a mask: not in this project's files
            bad.append("mask IFD")
        widths.append(t[256][0])
        firsts.append(min(o for o in t[324] if o) if any(t[324]) else None)
    if widths != sorted(widths, reverse=True) or any(2 * w2 < w1 - 1 or 2 * w2 > w1 + 1
                                                     for w1, w2 in zip(widths, widths[1:])):
        bad.append(f"overviews do not halve: widths {widths}")
    f = [x for x in firsts if x is not None]
    if f != sorted(f, reverse=True):
        bad.append("image data not ordered smallest overview first, full resolution last")
    with rasterio.open(path) as src:
        if src.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") != "COG":
            bad.append("GDAL does not report LAYOUT=COG")
    return bad


def _tiff_tag(path, tag):
    return _ifds(path)[2][0][2].get(tag, (None,))[0]


def _check_raster(path):
    assert cog_problems(path) == [], path
    with rasterio.open(path) as src:
        assert src.block_shapes == [(512, 512)]
        assert _tiff_tag(path, 259) == 50000, path                  # ZSTD
        # GDAL's floating-point predictor where it pays (smooth fields), none on piecewise ones
        name = os.path.basename(path)
        pred = _tiff_tag(path, 317) or 1
        if src.dtypes[0].startswith("float"):
            assert pred in (1, 3), path
            if any(k in name for k in ("slope", "roughness", "dem", "integrated")):
                assert pred == 3, path
            if any(k in name for k in ("distance", "dtnr", "dtns")):
                assert pred == 1, path
        else:
            assert pred == 1, path
        if max(src.shape) >= 256:
            assert src.overviews(1), path
        if src.dtypes[0].startswith("float"):
            assert np.isnan(src.nodata), path
        assert src.units[0] in ("m", "deg", "1", None), (path, src.units)


def test_the_validator_refuses_plain_geotiffs(tmp_path):
    """The COG check is not a rubber stamp: a strip GeoTIFF (what designate used to write)
    and a tiled one without the COG layout fail it."""
    from rasterio.transform import from_origin

    z = np.zeros((600, 600), np.float32)
    for name, kw in (("strip.tif", {}), ("tiled.tif", dict(tiled=True, blockxsize=256, blockysize=256))):
        with rasterio.open(tmp_path / name, "w", driver="GTiff", height=600, width=600, count=1, dtype="float32",
                           crs="EPSG:32615", transform=from_origin(0, 600, 1, 1), compress="deflate", **kw) as d:
            d.write(z, 1)
        assert cog_problems(tmp_path / name), name
    write_geotiff(tmp_path / "cog.tif", Dem(z.astype(float), 1.0, (0.0, 0.0), "EPSG:32615"), units="m")
    assert cog_problems(tmp_path / "cog.tif") == []
    with rasterio.open(tmp_path / "cog.tif") as src:
        assert src.overviews(1) == [2, 4] and src.units == ("m",)
        np.testing.assert_array_equal(src.read(1), z)


def test_compression_with_a_predictor_is_lossless_and_smaller(tmp_path):
    rng = np.random.default_rng(3)
    z = np.cumsum(rng.normal(0, 0.05, (700, 700)), axis=1) + 1000.0   # smooth terrain
    z[100:140, 200:260] = np.nan
    dem = Dem(z, 1.0, (500000.0, 4600000.0), "EPSG:32615")
    write_geotiff(tmp_path / "z.tif", dem, dtype="float64")
    write_geotiff(tmp_path / "raw.tif", dem, dtype="float64", compress="none")
    assert os.path.getsize(tmp_path / "z.tif") < 0.8 * os.path.getsize(tmp_path / "raw.tif")
    with rasterio.open(tmp_path / "z.tif") as a:
        np.testing.assert_array_equal(a.read(1)[::-1], z)
    assert cog_problems(tmp_path / "raw.tif") == []


# ------------------------------------------------------------------ vectors


def _features(path, layer=None):
    """(crs, [(kind, geometry type, coords array)]) read back by GDAL through pyogrio."""
    meta, _, geoms, fields = pyogrio.raw.read(path, layer=layer)
    kinds = fields[list(meta["fields"]).index("kind")] if "kind" in list(meta["fields"]) else [None] * len(geoms)
    out = []
    for k, g in zip(kinds, geoms):
        e = "<" if g[0] == 1 else ">"
        typ = struct.unpack(e + "I", g[1:5])[0] % 1000
        if typ == 1:
            out.append((k, "Point", np.array([struct.unpack(e + "dd", g[5:21])])))
        elif typ == 3:
            n = struct.unpack(e + "I", g[9:13])[0]
            out.append((k, "Polygon", np.frombuffer(g[13:13 + 16 * n], e + "f8").reshape(n, 2)))
    return meta["crs"], out


def _lonlat_box(crs, x0, y0, x1, y1):
    """The input's extent (in ``crs``) transformed to WGS 84, densified edges."""
    tr = pyproj.Transformer.from_crs(pyproj.CRS.from_user_input(crs), WGS84, always_xy=True)
    return tr.transform_bounds(x0, y0, x1, y1, densify_pts=21)


def _check_rfc7946(path, box, n_expected):
    gj = json.loads(open(path).read())
    assert "crs" not in gj and "crs_wkt" not in gj
    lo0, la0, lo1, la1 = box
    for f in gj["features"]:
        g = f["geometry"]
        rings = [g["coordinates"]] if g["type"] == "Point" else g["coordinates"]
        for ring in rings:
            a = np.array(ring, float).reshape(-1, 2)
            assert (a[:, 0] >= lo0).all() and (a[:, 0] <= lo1).all(), (a, box)
            assert (a[:, 1] >= la0).all() and (a[:, 1] <= la1).all(), (a, box)
        if g["type"] == "Polygon":
            a = np.array(g["coordinates"][0])
            assert (a[0] == a[-1]).all()
            area = 0.5 * np.sum(a[:-1, 0] * a[1:, 1] - a[1:, 0] * a[:-1, 1])
            assert area > 0                                       # exterior ring counter-clockwise
    # GDAL reads it as WGS 84 and at the same place
    crs, feats = _features(path)
    assert pyproj.CRS.from_user_input(crs).equals(WGS84)
    assert len(feats) == len(gj["features"]) == n_expected
    return gj


def test_autzen_vectors_open_in_oregon(autzen_designated):
    import laspy

    out = autzen_designated
    las = laspy.read(AUTZEN)
    las_crs = las.header.parse_crs()
    box = _lonlat_box(las_crs, las.x.min(), las.y.min(), las.x.max(), las.y.max())
    assert -123.2 < box[0] < box[2] < -122.9 and 44.0 < box[1] < box[3] < 44.1    # Autzen Stadium, Eugene
    rec = json.loads((out / "result.json").read_text())
    gj = _check_rfc7946(out / "target.geojson", box, 2)
    # the target is the result's, in WGS 84 (pyproj, here) to a centimetre
    t = next(f for f in gj["features"] if f["properties"]["kind"] == "target")
    tr = pyproj.Transformer.from_crs(las_crs, WGS84, always_xy=True)
    assert t["geometry"]["coordinates"] == pytest.approx(tr.transform(rec["target"]["x"], rec["target"]["y"]),
                                                         abs=1e-7)
    # the native copy: the LAZ's own CRS, in feet, the 5 m footprint 16.4 ft a side
    crs, feats = _features(out / "target.gpkg")
    assert pyproj.CRS.from_user_input(crs).equals(las_crs, ignore_axis_order=True)
    pt = next(c for k, g, c in feats if k == "target")[0]
    assert pt == pytest.approx([rec["target"]["x"], rec["target"]["y"]])
    ring = next(c for k, g, c in feats if k == "footprint")
    assert np.ptp(ring[:, 0]) == pytest.approx(5 / 0.3048)
    assert "target.gpkg" in rec["files"] and "target.geojson" in rec["files"]


def test_projected_synthetic_dem_vectors_in_wgs84_and_utm(tmp_path):
    rng = np.random.default_rng(7)
    z = rng.normal(0, 0.01, (80, 80))
    x0, y0 = 480000.0, 4980000.0                      # UTM 15N, Minnesota
    write_geotiff(tmp_path / "dem.tif", Dem(z, 0.5, (x0, y0), "EPSG:32615"), units="m")
    out = tmp_path / "o"
    assert main(["designate", str(tmp_path / "dem.tif"), "--out", str(out), "--no-figures",
                 "--strategy", "psafe"]) == 0
    rec = json.loads((out / "result.json").read_text())
    box = _lonlat_box("EPSG:32615", x0, y0, x0 + 40.0, y0 + 40.0)
    assert -93.3 < box[0] < box[2] < -93.2 and 44.9 < box[1] < box[3] < 45.0
    gj = _check_rfc7946(out / "target.geojson", box, 2)
    t = next(f for f in gj["features"] if f["properties"]["kind"] == "target")
    tr = pyproj.Transformer.from_crs("EPSG:32615", WGS84, always_xy=True)
    assert t["geometry"]["coordinates"] == pytest.approx(tr.transform(rec["target"]["x"], rec["target"]["y"]),
                                                         abs=1e-7)
    crs, feats = _features(out / "target.gpkg")
    assert pyproj.CRS.from_user_input(crs).to_epsg() == 32615
    assert next(c for k, g, c in feats if k == "target")[0] == pytest.approx([rec["target"]["x"],
                                                                             rec["target"]["y"]])
    # every raster of the result set is a COG, P(safe) included
    tifs = sorted(f for f in os.listdir(out) if f.endswith(".tif"))
    assert "p_safe.tif" in tifs and len(tifs) >= 10
    for f in tifs:
        _check_raster(out / f)


def test_moon_dtm_gets_no_geojson_and_a_geopackage_on_the_moon(tmp_path):
    moon = hda.read(LOLA)
    crop = Dem(moon.z_m[300:460, 300:460], moon.cell_size_m,
               (moon.origin_m[0] + 300 * moon.cell_size_m, moon.origin_m[1] + 300 * moon.cell_size_m), moon.crs,
               moon.crs_unit_m)
    cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast", footprint=hda.Footprint(5000.0)),
                        thresholds=hda.HazardThresholds.from_degrees(5.0, 50.0), min_psafe=None)
    res = hda.run_hda(crop, cfg, rng=0)
    assert res.designation.ok
    files, rec = hda.write_outputs(res, str(tmp_path / "o"), figures=False)
    assert "target.geojson" not in files and not (tmp_path / "o" / "target.geojson").exists()
    crs, feats = _features(tmp_path / "o" / "target.gpkg")
    c = pyproj.CRS.from_user_input(crs)
    assert c.ellipsoid.semi_major_metre == pytest.approx(1737400.0)     # the Moon, not WGS 84
    assert not c.equals(WGS84) and c.is_projected
    with rasterio.open(LOLA) as src:
        b = src.bounds
    tx, ty = next(cc for k, g, cc in feats if k == "target")[0]
    assert b.left <= tx <= b.right and b.bottom <= ty <= b.top
    assert (tx, ty) == pytest.approx((rec["target"]["x"], rec["target"]["y"]))


def test_kinect_level_frame_is_not_placed_on_the_earth(tmp_path):
    out = tmp_path / "k"
    assert main(["designate", KINECT + ".pcd", "--out", str(out), "--level", "estimate", "--footprint", "0.2",
                 "--slope-tol", "10", "--roughness-tol", "0.02", "--gsd", "0.01", "--no-figures"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert not (out / "target.geojson").exists()
    crs, feats = _features(out / "target.gpkg")
    # a local engineering frame in metres: no GIS puts it at 0 deg N 0 deg E
    assert crs is not None and "LOCAL_CS" in crs and "metre" in crs
    assert not pyproj.CRS.from_user_input(crs).is_geographic
    with rasterio.open(out / "cost_integrated.tif") as src:
        b = src.bounds
        assert src.crs is None
    tx, ty = next(c for k, g, c in feats if k == "target")[0]
    assert b.left <= tx <= b.right and b.bottom <= ty <= b.top
    assert (tx, ty) == pytest.approx((rec["target"]["x"], rec["target"]["y"]))
    for f in os.listdir(out):
        if f.endswith(".tif"):
            assert cog_problems(out / f) == [], f


# ------------------------------------------------------------------ map


def test_map_rasters_are_cogs_and_sites_follow_the_body(tmp_path):
    from lunarhda.regionmap import OUTPUTS, RegionMapConfig, map_region
    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    moon = write_synthetic_dtm(str(tmp_path / "moon.tif"), SyntheticDtmConfig(shape=(300, 300), seed=2))
    res = map_region(moon, tmp_path / "m", RegionMapConfig(tile=128, sites=3), workers=0, progress=False)
    assert "sites.gpkg" in res.files and "sites.geojson" not in res.files
    assert not os.path.exists(os.path.join(res.out_dir, "sites.geojson"))
    crs, feats = _features(os.path.join(res.out_dir, "sites.gpkg"))
    assert pyproj.CRS.from_user_input(crs).ellipsoid.semi_major_metre == pytest.approx(1737400.0)
    assert len(feats) == len(res.sites) > 0
    for (_, g, ring), s in zip(feats, res.sites):
        assert g == "Polygon" and ring.mean(axis=0)[:1] == pytest.approx([s.x], abs=0.6)
    for name in OUTPUTS:
        _check_raster(os.path.join(res.out_dir, f"{name}.tif"))
    # the same DTM values on the Earth (UTM 33N): sites.geojson in WGS 84 beside the GeoPackage
    with rasterio.open(moon) as src:
        prof, z = src.profile, src.read(1)
    prof.update(crs="EPSG:32633", transform=rasterio.transform.from_origin(400000.0, 5000300.0, 1.0, 1.0))
    with rasterio.open(tmp_path / "earth.tif", "w", **prof) as dst:
        dst.write(z, 1)
    res = map_region(str(tmp_path / "earth.tif"), tmp_path / "e", RegionMapConfig(tile=128, sites=3), workers=0,
                     progress=False)
    assert {"sites.gpkg", "sites.geojson"} <= set(res.files)
    box = _lonlat_box("EPSG:32633", 400000.0, 5000000.0, 400300.0, 5000300.0)
    gj = _check_rfc7946(os.path.join(res.out_dir, "sites.geojson"), box, len(res.sites))
    tr = pyproj.Transformer.from_crs("EPSG:32633", WGS84, always_xy=True)
    for f, s in zip(gj["features"], res.sites):
        centre = np.array(f["geometry"]["coordinates"][0][:-1]).mean(axis=0)
        assert centre == pytest.approx(tr.transform(s.x, s.y), abs=1e-5)
        assert f["properties"]["rank"] == s.rank


def test_units_are_spelled_alike_in_both_commands(tmp_path):
    from lunarhda.outputs import MAPS
    from lunarhda.regionmap import OUTPUTS

    assert MAPS["slope_deg.tif"][2] == OUTPUTS["slope_deg"][2] == "deg"
    assert MAPS["roughness_m.tif"][2] == OUTPUTS["roughness_m"][2] == "m"
    assert MAPS["cost_integrated.tif"][2] == OUTPUTS["cost_integrated"][2] == "1"


# ------------------------------------------------------------------ P(safe): unknown is no data


def test_psafe_unknown_is_nodata_not_zero(tmp_path):
    rng = np.random.default_rng(11)
    z = rng.normal(0, 0.005, (90, 90))
    z[40:50, 40:50] = np.nan                                  # a hole: nothing measured
    dem = Dem(z, 0.25, (500000.0, 4600000.0), "EPSG:32615")
    cfg = hda.HdaConfig(strategy="psafe", planes=hda.PlaneFitConfig(method="fast"))
    res = hda.run_hda(dem, cfg, rng=0)
    hda.write_outputs(res, str(tmp_path / "o"), figures=False)
    with rasterio.open(tmp_path / "o" / "p_safe.tif") as src:
        p = src.read(1)[::-1]                                 # lunarhda's row order
    # the hole and the map's rim (the 5 m lander does not fit) are unknown, not "unsafe"
    assert np.isnan(p[45, 45]) and np.isnan(p[0, 0]) and np.isnan(p[45, 0])
    known = np.isfinite(p)
    assert known.any() and (p[known] >= 0).all() and (p[known] <= 1).all()
    # every cell the lander was evaluated at is kept as computed; only the others are NaN
    ev = res.assessment.lander.evaluated
    np.testing.assert_array_equal(known, ev)
    np.testing.assert_allclose(p[ev], res.p_safe[ev].astype(np.float32))
    with rasterio.open(tmp_path / "o" / "p_unresolved.tif") as src:
        assert np.isnan(src.read(1)[::-1][45, 45])


def test_without_pyogrio_the_geopackage_is_skipped_and_said(tmp_path, monkeypatch):
    import lunarhda.io.errors as errors

    real = errors.require

    def no_pyogrio(module, extra, what):
        if module.startswith("pyogrio"):
            raise errors.MissingExtraError(f"{what} needs the optional package 'pyogrio': "
                                           f"pip install 'lunarhda[{extra}]'")
        return real(module, extra, what)

    monkeypatch.setattr(errors, "require", no_pyogrio)
    rng = np.random.default_rng(5)
    cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast"))
    for crs, name in (("EPSG:32615", "earth"), (None, "local")):
        res = hda.run_hda(Dem(rng.normal(0, 0.005, (60, 60)), 0.5, (480000.0, 4980000.0), crs), cfg, rng=0)
        files, rec = hda.write_outputs(res, str(tmp_path / name), figures=False)
        assert "target.gpkg" not in files and not (tmp_path / name / "target.gpkg").exists()
        assert any("target.gpkg skipped" in w and "lunarhda[geo]" in w for w in rec["warnings"]), rec["warnings"]
        assert ("target.geojson" in files) == (crs is not None)
