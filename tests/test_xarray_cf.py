"""Issue 24 (Python user): ``HdaResult.to_xarray()`` is float32 with CF encodings that
survive ``rio.to_raster`` and a netCDF round trip.

Pinned against the result's own maps and against what GDAL (rasterio) and the netCDF
readers report on their own: the nodata value is NaN (``rio.nodata``), the NaN cells are
where the result has no measurement, units and long names come back, the CRS comes back
through ``grid_mapping``, and the masks come back as 0/1 flags.
"""
from __future__ import annotations

import numpy as np
import pytest

import lunarhda as hda
from lunarhda.io.xarray import dem_from_dataarray

pytest.importorskip("xarray")
rioxarray = pytest.importorskip("rioxarray")

FLOATS = ("elevation", "slope", "roughness", "cost_integrated", "distance_rock")


@pytest.fixture(scope="module")
def res():
    """A georeferenced result with unknown cells (a NaN hole and a NaN edge)."""
    rng = np.random.default_rng(24)
    z = rng.normal(0.0, 0.02, (60, 70))
    z[20:26, 30:38] = np.nan
    z[:, :2] = np.nan
    dem = hda.Dem(z, 0.5, (500000.0, 4100000.0), "EPSG:32615")
    with pytest.warns(hda.LunarhdaWarning, match="detection limit"):
        return hda.run_hda(dem, hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast"), noise="none"), rng=0)


def _north_up(a):
    return np.asarray(a)[::-1]


def test_dtype_fill_and_attributes(res):
    ds = res.to_xarray()
    for v in FLOATS:
        da = ds[v]
        assert da.dtype == np.float32
        assert np.isnan(da.encoding["_FillValue"]) and "_FillValue" not in da.attrs
        assert np.isnan(da.rio.nodata)
        assert da.attrs["grid_mapping"] == "spatial_ref" and da.attrs["units"] and da.attrs["long_name"]
    np.testing.assert_array_equal(ds["slope"].values, _north_up(res.planes.slope_deg).astype(np.float32))
    assert np.isnan(ds["slope"].values).any()                       # the premise: unknown cells exist
    for v in ("rocks", "unknown", "eligible"):
        assert ds[v].dtype == np.uint8 and set(np.unique(ds[v].values)) <= {0, 1}
    np.testing.assert_array_equal(ds["unknown"].values.astype(bool), _north_up(res.maps.unknown))


def test_rio_to_raster_keeps_nodata_units_and_crs(res, tmp_path):
    import rasterio

    ds = res.to_xarray()
    path = tmp_path / "slope.tif"
    ds["slope"].rio.to_raster(path)
    with rasterio.open(path) as src:                                # GDAL's own view
        assert src.dtypes[0] == "float32"
        assert np.isnan(src.nodata)
        assert src.tags().get("units") == "deg"                    # the CLI's spelling (below)
        assert src.crs.to_epsg() == 32615
        band = src.read(1)
    np.testing.assert_array_equal(np.isnan(band), np.isnan(ds["slope"].values))
    np.testing.assert_array_equal(band, ds["slope"].values)
    back = rioxarray.open_rasterio(path).squeeze("band", drop=True)
    assert np.isnan(back.rio.nodata) and back.attrs["units"] == "deg"
    assert back.rio.crs.to_epsg() == 32615


@pytest.mark.parametrize("engine", ["scipy", "h5netcdf"])
def test_netcdf_round_trip_keeps_nodata_and_units(res, tmp_path, engine):
    import xarray as xr

    pytest.importorskip("scipy.io" if engine == "scipy" else "h5netcdf")
    if engine == "h5netcdf":
        pytest.importorskip("h5py")     # h5netcdf >= 1.9 leaves its HDF5 backend to the user
    ds = res.to_xarray()
    path = tmp_path / f"maps_{engine}.nc"
    ds.to_netcdf(path, engine=engine)
    with xr.open_dataset(path, engine=engine, mask_and_scale=False) as raw:   # as stored on disk
        for v in FLOATS:
            assert raw[v].dtype == np.float32 and np.isnan(raw[v].attrs["_FillValue"])
        assert raw["rocks"].dtype in (np.uint8, np.int8)
    with xr.open_dataset(path, engine=engine, decode_coords="all") as back:
        for v in FLOATS:
            assert back[v].attrs["units"] == ds[v].attrs["units"]
            assert back[v].attrs["long_name"] == ds[v].attrs["long_name"]
            assert np.isnan(back[v].encoding["_FillValue"]) and np.isnan(back[v].rio.nodata)
            np.testing.assert_array_equal(back[v].values, ds[v].values)
        assert back.rio.crs.to_epsg() == 32615
        assert back["slope"].rio.transform() == ds["slope"].rio.transform()
        np.testing.assert_array_equal(back["unknown"].values, ds["unknown"].values)
        # and back into the library: the same DEM, NaN where nothing was measured
        dem = dem_from_dataarray(back["elevation"])
    np.testing.assert_array_equal(dem.z_m, res.dem.z_m.astype(np.float32))
    assert dem.cell_size_m == res.dem.cell_size_m and dem.origin_m == res.dem.origin_m


def test_units_are_spelled_as_the_cli_rasters(res, tmp_path):
    """Issue 27 (11): one unit spelling. The maps ``designate`` writes (``write_outputs``, read
    back by GDAL) and ``to_xarray`` give every map the same unit: m, deg or 1."""
    import rasterio

    from lunarhda.outputs import write_outputs

    write_outputs(res, tmp_path / "cli", figures=False)
    ds = res.to_xarray()
    pairs = {"dem.tif": "elevation", "smooth_planes.tif": "smooth_elevation", "slope_deg.tif": "slope",
             "roughness_m.tif": "roughness", "cost_terrain.tif": "cost_terrain",
             "cost_integrated.tif": "cost_integrated"}
    for tif, var in pairs.items():
        with rasterio.open(tmp_path / "cli" / tif) as src:
            assert src.units == (ds[var].attrs["units"],), (tif, src.units, ds[var].attrs["units"])
    assert {ds[v].attrs["units"] for v in ds.data_vars} == {"m", "deg", "1"}


def test_to_raster_keeps_the_band_unit(res, tmp_path):
    """rioxarray's ``rio.to_raster`` writes the unit as a tag only (GDAL's band unit stays
    empty: the premise); ``lunarhda.io.xarray.to_raster`` sets the band unit and description,
    which GDAL and rioxarray read back."""
    import rasterio

    from lunarhda.io.xarray import to_raster

    ds = res.to_xarray()
    plain, ours = tmp_path / "plain.tif", tmp_path / "ours.tif"
    ds["slope"].rio.to_raster(plain)
    with rasterio.open(plain) as src:
        assert src.units == (None,) and src.tags()["units"] == "deg"
    to_raster(ds["slope"], ours)
    with rasterio.open(ours) as src:
        assert src.units == ("deg",)
        assert src.descriptions == (ds["slope"].attrs["long_name"],)
        assert np.isnan(src.nodata) and src.crs.to_epsg() == 32615
        np.testing.assert_array_equal(src.read(1), ds["slope"].values)
    back = rioxarray.open_rasterio(ours).squeeze("band", drop=True)
    assert back.attrs["units"] == "deg"
    with pytest.raises(ValueError, match="one 2-D map"):
        to_raster(ds.to_array(), tmp_path / "x.tif")
