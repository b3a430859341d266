"""One PROJ database for GDAL: rasterio's own, reachable by every PROJ context in GDAL.

rasterio's and pyproj's wheels each bundle a PROJ (different versions, each with its own
``proj.db``). rasterio points GDAL at its ``proj.db`` through ``OSRSetPROJSearchPaths``,
which the PROJ contexts of GDAL's OSR see; but the context libgeotiff uses to look up the
unit of a GeoTIFF's GeoKeys reads only the ``PROJ_DATA`` / ``PROJ_LIB`` environment
variables. Metre and foot are built into libgeotiff; any other unit (a CRS in kilometres,
``+units=km``) is looked up in ``proj.db``, which it then cannot find, and PROJ prints
``internal_proj_uom_get_info_from_database: Cannot find proj.db`` on stderr for every file
opened (issue 26). ``use_rasterio_proj_data`` sets ``PROJ_DATA`` to rasterio's bundled
data when the user has set neither variable, before GDAL opens any file; pyproj keeps
its own bundled data directory (it prefers it to the environment).
"""
from __future__ import annotations

import importlib.util
import os

__all__ = ["use_rasterio_proj_data"]


def use_rasterio_proj_data() -> str | None:
    """Set ``PROJ_DATA`` to rasterio's wheel data (where it holds ``proj.db``) unless
    ``PROJ_DATA`` or ``PROJ_LIB`` is already set; returns the directory set, or None.
    Imports nothing (rasterio is located, not loaded)."""
    if os.environ.get("PROJ_DATA") or os.environ.get("PROJ_LIB"):
        return None
    try:
        spec = importlib.util.find_spec("rasterio")
    except (ImportError, ValueError):
        return None
    for root in (spec.submodule_search_locations or []) if spec is not None else []:
        path = os.path.join(root, "proj_data")
        if os.path.isfile(os.path.join(path, "proj.db")):
            os.environ["PROJ_DATA"] = path
            return path
    return None
