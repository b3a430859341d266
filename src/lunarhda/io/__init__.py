"""Inputs and outputs: one registry of readers, one atomic writer, GIS-ready results.

Reading: ``lunarhda.read(path, **options)`` (this package's ``read``) returns a
``PointCloud`` (points with their frame, CRS, units and source) or a ``Dem``; every
problem with a file raises ``InputError`` with one line naming the file and what is
wrong, before anything large is allocated. Formats and their options: ``FORMATS``.

Writing: every file goes through ``atomic_output`` (or the writers built on it); a
command's result set goes through ``OutputDir`` (staged, then swapped in whole);
every raster goes through ``write_cogs`` (Cloud-Optimised GeoTIFF, compressed with a
predictor, overviews, band descriptions and units, in the input's CRS); vectors through
``geojson.write_vectors`` (GeoPackage in the native CRS, RFC 7946 GeoJSON for the Earth).
"""
from __future__ import annotations

from ._projdata import use_rasterio_proj_data

use_rasterio_proj_data()   # before GDAL opens a file: no "Cannot find proj.db" (see _projdata)

from ..terrain import Dem
from .crs import CrsInfo, crs_info
from .errors import InputError, MissingExtraError, ResourceError, check_file, require
from .geotiff import RasterBand, write_cogs, write_geotiff
from .pointcloud import FRAMES, PointCloud
from .registry import FORMATS, Format, format_for, read
from .writers import (OutputDir, atomic_output, flush_behind, json_default, nan_to_none, write_json,
                      write_npy, write_text)

__all__ = ["read", "read_points", "read_dem", "FORMATS", "Format", "format_for", "PointCloud", "FRAMES",
           "CrsInfo", "crs_info", "InputError", "ResourceError", "MissingExtraError", "require",
           "check_file", "atomic_output", "flush_behind", "write_text", "write_json", "write_npy",
           "write_geotiff", "write_cogs", "RasterBand", "json_default", "nan_to_none", "OutputDir"]


def read_points(path, **options) -> PointCloud:
    """Read a point cloud (any point format of ``FORMATS``); a DEM file is an error."""
    got = read(path, **options)
    if not isinstance(got, PointCloud):
        raise InputError(f"{path} holds a DEM, not a point cloud")
    return got


def read_dem(path, cell_size_m: float | None = None, **options) -> Dem:
    """Read a DEM (GeoTIFF, or ``.npy`` with ``cell_size_m``); a point file is an error."""
    if cell_size_m is None and str(path).lower().endswith(".npy"):
        check_file(path)
        raise InputError(f"{path}: a .npy DEM needs a cell size (--cell-size)")
    got = read(path, cell_size_m=cell_size_m, **options)
    if not isinstance(got, Dem):
        raise InputError(f"{path} holds points, not a DEM")
    return got
