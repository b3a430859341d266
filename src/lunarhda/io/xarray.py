"""xarray views of DEMs and results (optional extra ``xarray``).

``result_to_dataset`` gives an ``xarray.Dataset`` laid out as GIS tools and
``rioxarray`` expect: dimensions ``("y", "x")`` with ``y`` decreasing (north-up, row 0 at
the top, so ``plt.imshow`` shows it the right way up), coordinates of cell centres in the
output CRS's units, one variable per map with ``units`` and ``long_name``, and, when the
CRS is known, a ``spatial_ref`` coordinate carrying its WKT and the GDAL geotransform
(the CF ``grid_mapping`` convention rioxarray reads). ``dem_from_dataarray`` takes such
an array (or any 2-D array with regular ``x``/``y`` coordinates) back to a ``Dem``.

The maps are float32 (as the GeoTIFF writers store them) with the CF encoding
``_FillValue = NaN`` (so ``rio.nodata`` is NaN and NaN means "not measured"), and the
masks (``rocks``, ``slants``, ``unknown``, ``eligible``) uint8 0/1 with CF
``flag_values`` / ``flag_meanings``; ``units``, ``long_name`` and ``grid_mapping`` are
attributes. The units are spelled as the command line's rasters spell them
(``io.geotiff.UNIT_M``, ``UNIT_DEG``, ``UNIT_1``: ``m``, ``deg``, ``1``). All of it survives
``ds[v].rio.to_raster(path)`` and ``ds.to_netcdf(path)`` (netCDF-3 through scipy, or
netCDF-4 through h5netcdf) and reading back, the unit as the raster's ``units`` tag
(``rioxarray.open_rasterio`` gives it back as ``attrs["units"]``). rioxarray (0.19) writes
no GDAL band unit (``rasterio``'s ``.units`` stays ``(None,)``); ``to_raster(da, path)``
here is ``da.rio.to_raster`` that also sets the band's unit and description, as
``lunarhda designate``'s GeoTIFFs carry them.

Examples
--------
>>> ds = res.to_xarray()                                    # doctest: +SKIP
>>> ds["slope"].rio.to_raster("slope.tif")                  # doctest: +SKIP
>>> from lunarhda.io.xarray import to_raster
>>> to_raster(ds["slope"], "slope.tif")        # and rasterio's .units == ("deg",)  # doctest: +SKIP
>>> ds.to_netcdf("maps.nc")                                 # doctest: +SKIP
"""
from __future__ import annotations

import numpy as np

from ..terrain import Dem
from .crs import crs_info
from .errors import MissingExtraError, require
from .geotiff import UNIT_1, UNIT_DEG, UNIT_M

__all__ = ["result_to_dataset", "dem_from_dataarray", "to_raster", "MAP_VARIABLES", "MASK_VARIABLES"]

#: variable name -> (units, long name); the units are the GeoTIFF writers' (one spelling)
MAP_VARIABLES = {
    "elevation": (UNIT_M, "uniform DEM elevation (thesis eq. 4)"),
    "smooth_elevation": (UNIT_M, "smooth-plane elevation at the cell (eq. 11)"),
    "slope": (UNIT_DEG, "smooth-plane slope (eq. 12)"),
    "roughness": (UNIT_M, "roughness |Z - Zs| (eq. 13)"),
    "cost_terrain": (UNIT_1, "terrain cost (eq. 14)"),
    "cost_dtnr": (UNIT_1, "distance-to-nearest-rock cost (eq. 15)"),
    "cost_dtns": (UNIT_1, "distance-to-nearest-slant cost (eq. 15)"),
    "cost_integrated": (UNIT_1, "integrated cost (eq. 18)"),
    "distance_rock": (UNIT_M, "distance to the nearest rock"),
    "distance_slant": (UNIT_M, "distance to the nearest slant"),
    "rocks": (UNIT_1, "rock cells (roughness above tolerance, or unknown)"),
    "slants": (UNIT_1, "slant cells (slope above tolerance, or unknown)"),
    "unknown": (UNIT_1, "cells without a fitted plane (no measurement)"),
    "eligible": (UNIT_1, "cells a lander may be sent to"),
}


#: the 0/1 maps, stored as uint8 flags (no nodata: ``unknown`` says where nothing was measured)
MASK_VARIABLES = ("rocks", "slants", "unknown", "eligible")


def _variable(name: str, arr, grid_mapping: bool):
    """``(dims, north-up data, attrs, encoding)`` of one map: float32 with a NaN
    ``_FillValue``, or a uint8 flag for a mask."""
    units, long = MAP_VARIABLES[name]
    attrs = {"units": units, "long_name": long}
    if grid_mapping:
        attrs["grid_mapping"] = "spatial_ref"
    a = np.asarray(arr)[::-1]
    if name in MASK_VARIABLES:
        attrs.update(flag_values=np.array([0, 1], np.uint8), flag_meanings="no yes")
        return ("y", "x"), np.ascontiguousarray(a, dtype=np.uint8), attrs, {"dtype": "uint8"}
    return ("y", "x"), np.ascontiguousarray(a, dtype=np.float32), attrs, {"dtype": "float32",
                                                                          "_FillValue": np.float32(np.nan)}


def _arrays(res) -> dict:
    from ..designation import eligible_cells

    p, m = res.planes, res.maps
    return {"elevation": res.dem.z_m, "smooth_elevation": p.z_smooth_m, "slope": p.slope_deg,
            "roughness": p.roughness_m, "cost_terrain": m.terrain, "cost_dtnr": m.dtnr,
            "cost_dtns": m.dtns, "cost_integrated": m.integrated, "distance_rock": m.distance_rock_m,
            "distance_slant": m.distance_slant_m, "rocks": m.rocks, "slants": m.slants,
            "unknown": m.unknown,
            "eligible": eligible_cells(p, m, clear_footprint=res.config.clear_footprint)}


def result_to_dataset(res):
    """``HdaResult`` -> ``xarray.Dataset`` (see the module docstring)."""
    xr = require("xarray", "xarray", "HdaResult.to_xarray()")
    dem = res.dem
    u = dem.crs_unit_m
    x = dem.x_m / u
    y = (dem.y_m / u)[::-1]
    info = crs_info(dem.crs) if dem.crs is not None else None
    unit = info.unit_name if info is not None else "metre"
    coords = {"x": ("x", x, {"units": unit, "long_name": "x of cell centres", "axis": "X"}),
              "y": ("y", y, {"units": unit, "long_name": "y of cell centres (north-up)", "axis": "Y"})}
    data_vars, encodings = {}, {}
    for name, arr in _arrays(res).items():
        dims, data, attrs, encodings[name] = _variable(name, arr, info is not None)
        data_vars[name] = (dims, data, attrs)
    ds = xr.Dataset(data_vars, coords=coords)
    for name, enc in encodings.items():
        ds[name].encoding.update(enc)
    if info is not None:
        s = float(dem.cell_size_m / u)
        gt = " ".join(repr(float(v)) for v in (x[0] - 0.5 * s, s, 0.0, y[0] + 0.5 * s, 0.0, -s))
        ds = ds.assign_coords(spatial_ref=xr.DataArray(0, attrs={"crs_wkt": info.wkt, "spatial_ref": info.wkt,
                                                                  "GeoTransform": gt}))
    d = res.designation
    ds.attrs.update({"title": "lunarhda hazard maps", "strategy": d.strategy, "status": d.status,
                     "Conventions": "CF-1.8"})
    if d.ok:
        tx, ty = res.to_crs(d.x_m, d.y_m)
        ds.attrs.update({"target_x": tx, "target_y": ty, "target_cost": d.cost})
    return ds


def to_raster(da, path, **kwargs):
    """``da.rio.to_raster(path, **kwargs)``, then the band's GDAL unit and description set
    from ``attrs["units"]`` and ``attrs["long_name"]`` (rioxarray writes them as tags only).

    Parameters
    ----------
    da : xarray.DataArray
        One map of ``result_to_dataset`` (or any 2-D array rioxarray can write).
    path : str or PathLike
        A GeoTIFF (the band metadata is set in place, ``r+``).
    **kwargs
        Passed to ``rio.to_raster`` (``driver``, ``compress``, ...).

    Examples
    --------
    >>> to_raster(res.to_xarray()["slope"], "slope.tif")                # doctest: +SKIP
    >>> import rasterio; rasterio.open("slope.tif").units              # doctest: +SKIP
    ('deg',)
    """
    try:
        import rioxarray  # noqa: F401  (the .rio accessor)
    except ImportError:
        raise MissingExtraError("lunarhda.io.xarray.to_raster needs the optional package 'rioxarray': "
                                "pip install rioxarray") from None
    import rasterio
    if da.ndim != 2:
        raise ValueError(f"to_raster writes one 2-D map, got dims {da.dims}")
    da.rio.to_raster(path, **kwargs)
    units, long = da.attrs.get("units"), da.attrs.get("long_name")
    if units or long:
        with rasterio.open(path, "r+") as dst:
            if units:
                dst.set_band_unit(1, str(units))
            if long:
                dst.set_band_description(1, str(long))


def dem_from_dataarray(da, cell_size_m: float | None = None) -> Dem:
    """A ``Dem`` from a 2-D ``xarray.DataArray`` with regular ``x``/``y`` coordinates.

    The CRS comes from rioxarray (``da.rio.crs``) when it is installed, else from a
    ``spatial_ref`` coordinate's ``crs_wkt``; its unit converts the coordinates to metres.
    """
    if da.ndim != 2:
        raise ValueError(f"the DataArray must be 2-D, got dims {da.dims}")
    if set(da.dims) != {"x", "y"}:
        raise ValueError(f"the DataArray needs dims ('y', 'x'), got {da.dims}")
    da = da.transpose("y", "x")
    x = np.asarray(da["x"].values, dtype=float)
    y = np.asarray(da["y"].values, dtype=float)
    if x.size < 2 or y.size < 2:
        raise ValueError(f"the DataArray must be at least 2 x 2, got {da.shape}")
    dx, dy = np.diff(x), np.diff(y)
    sx, sy = abs(dx[0]), abs(dy[0])
    if not (np.allclose(dx, dx[0], rtol=1e-6) and np.allclose(dy, dy[0], rtol=1e-6)):
        raise ValueError("the DataArray's x and y coordinates must be regularly spaced")
    if not np.isclose(sx, sy, rtol=1e-6):
        raise ValueError(f"cells must be square, got {sx} x {sy}")
    wkt = None
    try:
        crs = da.rio.crs  # rioxarray, when installed
        wkt = crs.to_wkt() if crs is not None else None
    except AttributeError:
        if "spatial_ref" in da.coords:
            wkt = da["spatial_ref"].attrs.get("crs_wkt") or da["spatial_ref"].attrs.get("spatial_ref")
    info = crs_info(wkt) if wkt else None
    unit = info.unit_m if info is not None else 1.0
    z = np.array(da.values, dtype=float)
    attrs = dict(da.attrs)
    # nodata as rioxarray reports it, else the CF / GDAL attributes
    nodata = None
    try:
        nodata = da.rio.nodata
    except AttributeError:
        pass
    if nodata is None:
        nodata = attrs.get("_FillValue", attrs.get("nodata", attrs.get("nodatavals")))
    if isinstance(nodata, (tuple, list)):
        nodata = nodata[0] if nodata else None
    if nodata is not None and np.isfinite(nodata):
        z[z == nodata] = np.nan
    # packed values (mask_and_scale=False): apply the CF scale and offset
    z = z * float(attrs.get("scale_factor", 1.0)) + float(attrs.get("add_offset", 0.0))
    from .geotiff import resolve_z_unit

    source = {"format": "xarray.DataArray", "name": str(da.name)}
    z = z * resolve_z_unit("DataArray", info, str(attrs.get("units", "")), None, source)
    if dy[0] < 0:
        z, y = z[::-1], y[::-1]
    if dx[0] < 0:
        z, x = z[:, ::-1], x[::-1]
    s = sx * unit
    if cell_size_m is not None and not np.isclose(cell_size_m, s):
        raise ValueError(f"cell_size_m {cell_size_m} disagrees with the coordinates' spacing {s} m")
    z = np.where(np.isfinite(z), z, np.nan)
    return Dem(np.ascontiguousarray(z), s, (x[0] * unit, y[0] * unit), info.wkt if info else None, unit, source)
