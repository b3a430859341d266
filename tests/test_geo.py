"""Geospatial honesty: outputs in the input's CRS and units, one frame for target,
footprint and rasters, GeoJSON, xarray/rioxarray views, and the Python example."""
import json
import os
import runpy

import numpy as np
import pytest

import lunarhda as hda
from lunarhda.cli import main

DATA = os.path.join(os.path.dirname(__file__), "..", "data")
AUTZEN = os.path.join(DATA, "earth", "autzen_trim.laz")
LIDAR_DEM = os.path.join(DATA, "earth", "lidar_dem_1m.tif")
KINECT = os.path.join(DATA, "depth", "frame_20121214T142255.814212")


@pytest.fixture(scope="module")
def autzen_out(autzen_designated):
    # designate AUTZEN --gsd 1.0 --no-figures (conftest: run once for this module and test_readers)
    return autzen_designated


def test_autzen_rasters_overlay_the_laz_in_its_own_crs(autzen_out):
    import laspy
    import pyproj
    import rasterio

    las = laspy.read(AUTZEN)
    las_crs = las.header.parse_crs()
    rec = json.loads((autzen_out / "result.json").read_text())
    for name in ("dem.tif", "slope_deg.tif", "cost_integrated.tif"):
        with rasterio.open(autzen_out / name) as src:
            assert pyproj.CRS.from_wkt(src.crs.to_wkt()).equals(las_crs, ignore_axis_order=True), name
            assert src.crs.linear_units == "foot"
            # 1 m cells are 3.2808 ft in the file's units, and the raster covers the cloud
            assert src.res[0] == pytest.approx(1 / 0.3048)
            b = src.bounds
            assert b.left <= las.x.min() + 5 and b.right >= las.x.max() - 5
            assert b.bottom <= las.y.min() + 5 and b.top >= las.y.max() - 5
            assert src.descriptions[0] and src.units[0]
    # target, footprint and rasters in one frame: the target's pixel holds the reported cost
    t = rec["target"]
    assert las.x.min() <= t["x"] <= las.x.max() and las.y.min() <= t["y"] <= las.y.max()
    with rasterio.open(autzen_out / "cost_integrated.tif") as src:
        r, c = src.index(t["x"], t["y"])
        assert src.read(1)[r, c] == pytest.approx(rec["cost"], rel=1e-6)
    assert rec["crs"]["unit"] == "foot" and "Lambert" in rec["crs"]["wkt"]


def test_target_vectors_in_the_output_crs(autzen_out):
    # issue 24: the output CRS's copy is target.gpkg; target.geojson is RFC 7946 (WGS 84,
    # tests/test_gis_outputs.py)
    import struct

    import pyproj
    from pyogrio.raw import read

    rec = json.loads((autzen_out / "result.json").read_text())
    gj = json.loads((autzen_out / "target.geojson").read_text())
    assert gj["type"] == "FeatureCollection" and "crs" not in gj
    meta, _, geoms, fields = read(autzen_out / "target.gpkg")
    c = pyproj.CRS.from_user_input(meta["crs"])
    assert c.axis_info[0].unit_name == "foot" and "Lambert" in c.to_wkt()
    kinds = list(fields[list(meta["fields"]).index("kind")])
    point = geoms[kinds.index("target")]
    poly = geoms[kinds.index("footprint")]
    assert struct.unpack("<dd", point[5:21]) == pytest.approx((rec["target"]["x"], rec["target"]["y"]))
    point = {"geometry": {"coordinates": list(struct.unpack("<dd", point[5:21]))}}
    ring = np.frombuffer(poly[13:], "<f8").reshape(-1, 2)
    # the 5 m square footprint is 16.4 ft a side, centred on the target
    assert np.ptp(ring[:, 0]) == pytest.approx(5 / 0.3048) and np.ptp(ring[:, 1]) == pytest.approx(5 / 0.3048)
    assert ring.mean(axis=0) == pytest.approx(point["geometry"]["coordinates"], abs=1e-6) or \
        ring[:-1].mean(axis=0) == pytest.approx(point["geometry"]["coordinates"])


def test_level_frame_target_lies_on_its_rasters(tmp_path):
    import rasterio

    out = tmp_path / "k"
    assert main(["designate", KINECT + ".pcd", "--out", str(out), "--level", "estimate", "--footprint", "0.2",
                 "--slope-tol", "10", "--roughness-tol", "0.02", "--gsd", "0.01", "--no-figures"]) == 0
    rec = json.loads((out / "result.json").read_text())
    with rasterio.open(out / "cost_integrated.tif") as src:
        assert src.crs is None
        r, c = src.index(rec["target"]["x"], rec["target"]["y"])
        assert 0 <= r < src.height and 0 <= c < src.width
        assert src.read(1)[r, c] == pytest.approx(rec["cost"], rel=1e-6)
    # the sensor-frame target is the level-frame target through the recorded transform
    R = np.array(rec["level_frame"]["rotation"])
    off = np.array(rec["level_frame"]["offset_m"])
    t = np.array([rec["target"][k] for k in "xyz"])
    s = np.array([rec["target_sensor_frame"][k] for k in "xyz"])
    np.testing.assert_allclose(R @ s + off, t, atol=1e-9)


def test_xarray_view_is_north_up_with_a_rioxarray_crs(tmp_path):
    import rasterio
    import rioxarray  # noqa: F401  (registers the .rio accessor)

    dem = hda.read(LIDAR_DEM)
    res = hda.run_hda(dem, hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast")), rng=0)
    ds = res.to_xarray()
    assert ds["slope"].dims == ("y", "x") and ds["slope"].attrs["units"] == "deg"   # the GeoTIFFs' spelling (issue 27)
    assert np.all(np.diff(ds["y"].values) < 0) and np.all(np.diff(ds["x"].values) > 0)
    np.testing.assert_array_equal(ds["slope"].values, res.planes.slope_deg[::-1].astype(np.float32))  # float32 (issue 24)
    hda.write_outputs(res, str(tmp_path / "o"), figures=False)
    with rasterio.open(tmp_path / "o" / "slope_deg.tif") as src:
        assert ds.rio.crs.to_epsg() == src.crs.to_epsg() == 26915
        assert tuple(ds["slope"].rio.transform())[:6] == pytest.approx(tuple(src.transform)[:6])
        np.testing.assert_allclose(src.read(1), ds["slope"].values, rtol=1e-6, equal_nan=True)
    assert len(repr(res)) < 200 and len(repr(dem)) < 200


def test_run_hda_takes_a_rioxarray_dataarray(tmp_path):
    import rioxarray

    da = rioxarray.open_rasterio(LIDAR_DEM, masked=True).squeeze("band", drop=True)
    cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast"))
    a = hda.run_hda(da, cfg, rng=0)
    b = hda.run_hda(hda.read(LIDAR_DEM), cfg, rng=0)
    assert a.designation == b.designation
    assert a.dem.origin_m == pytest.approx(b.dem.origin_m) and a.dem.crs is not None
    with pytest.raises(ValueError, match="needs cell_size_m"):
        hda.run_hda(np.zeros((20, 20)))
    with pytest.raises(TypeError, match="run_hda takes a Dem"):
        hda.run_hda("not data")
    with pytest.raises(ValueError, match="camera frame: level them first"):
        hda.run_hda(hda.read(KINECT + ".pcd"))


def test_python_example_runs(tmp_path):
    mod = runpy.run_path(os.path.join(os.path.dirname(__file__), "..", "docs", "examples", "python_api.py"))
    found = mod["main"](str(tmp_path))
    assert found["kinect"].designation.ok and found["kinect"].level_report["estimated"]
    res, record = found["autzen"]
    assert record["crs"]["unit"] == "foot" and (tmp_path / "autzen" / "target.geojson").exists()
    assert found["dem"][1]["slope"].dims == ("y", "x")
    assert found["array"].designation.ok


def _geotiff(path, z, crs, cell, *, nodata=None, scale=None, offset=None, units=None, dtype="float32"):
    import rasterio
    from rasterio.transform import from_origin
    with rasterio.open(path, "w", driver="GTiff", height=z.shape[0], width=z.shape[1], count=1, dtype=dtype,
                       crs=crs, transform=from_origin(1000.0, 2000.0, cell, cell), nodata=nodata) as dst:
        dst.write(z.astype(dtype), 1)
        if scale is not None:
            dst.scales, dst.offsets = (scale,), (offset,)
        if units is not None:
            dst.units = (units,)
    return path


def _grade(shape, cell, grade, z0=0.0):
    # north-up rows: the elevation rises with x at `grade` (rise / run, in the file's units)
    cols = np.arange(shape[1]) * cell
    return np.tile(z0 + grade * cols, (shape[0], 1))


def test_dataarray_input_honours_nodata_scale_and_units(tmp_path):
    import rioxarray

    cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast"))
    z = _grade((80, 80), 3.0, 0.02, 1000.0)
    z[:10, :10] = -9999.0
    cases = {
        "nodata": _geotiff(tmp_path / "nd.tif", z, "EPSG:32615", 1.0, nodata=-9999.0),
        # int16 raw values with scale 0.5, offset 100: elevations 100 + 0.5 raw
        "scaled": _geotiff(tmp_path / "so.tif", np.round((_grade((80, 80), 1.0, 0.05) + 3) / 0.5), "EPSG:32615", 1.0,
                           scale=0.5, offset=100.0, dtype="int16"),
        # Oregon Lambert, international feet, a 2 % grade in feet per foot: 1.146 deg
        "feet": _geotiff(tmp_path / "ft.tif", _grade((80, 80), 3.0, 0.02, 1000.0), "EPSG:2992", 3.0),
    }
    for name, path in cases.items():
        a = hda.run_hda(rioxarray.open_rasterio(path).squeeze("band", drop=True), cfg, rng=0)
        b = hda.run_hda(hda.read(path), cfg, rng=0)
        np.testing.assert_allclose(a.dem.z_m, b.dem.z_m, equal_nan=True, err_msg=name)
        assert a.designation == b.designation, name
    ft = hda.run_hda(hda.read(cases["feet"]), cfg, rng=0)
    assert ft.designation.slope_deg == pytest.approx(np.degrees(np.arctan(0.02)), abs=0.01)
    rec = ft.to_record()
    # target z in the input's vertical unit (feet), target_m in metres
    assert rec["target"]["z"] == pytest.approx(rec["target_m"]["z"] / 0.3048)
    # the z unit was assumed (no band unit, no vertical CRS): said
    assert any("elevations are taken to be in foot" in w for w in rec["warnings"])


def test_z_unit_declared_and_crs_declared(tmp_path):
    # x, y in feet, z in metres (0.01524 m per foot of x: a 5 % grade): --z-unit m gives the
    # true slope; the npy DEM gets its CRS
    z_m = _grade((60, 60), 3.0, 0.05 * 0.3048)
    p = _geotiff(tmp_path / "mix.tif", z_m, "EPSG:2992", 3.0)
    out = tmp_path / "o"
    assert main(["designate", str(p), "--out", str(out), "--no-figures", "--z-unit", "m"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["slope_deg"] == pytest.approx(np.degrees(np.arctan(0.05)), abs=0.01)
    # 3 ft cells do not resolve a 0.3 m rock: only the detection limit is said (issue 14)
    assert [w for w in rec["warnings"] if not w.startswith("detection limit")] == []
    assert rec["input"]["z_unit_source"] == "declared (m)"
    np.save(tmp_path / "d.npy", np.zeros((60, 60)))
    assert main(["designate", str(tmp_path / "d.npy"), "--cell-size", "1", "--crs", "EPSG:32615",
                 "--out", str(tmp_path / "n"), "--no-figures"]) == 0
    rec = json.loads((tmp_path / "n" / "result.json").read_text())
    assert rec["crs"]["epsg"] == 32615
