"""One registry of input formats behind ``lunarhda.read``.

Each format says what it reads (points or a DEM), the frame of its points, the options
it takes and the optional dependency (pip extra) it needs. ``read`` picks the format by
extension (``format=`` overrides), refuses options that do not apply to it, and returns
a ``PointCloud`` or a ``Dem``. Rows with NaN or infinite coordinates and no-return
points (depth 0, or a driver's (0, 0, 0) placeholder) are dropped and counted in
``source``: no measurement is never a point.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..terrain import Dem
from .crs import crs_info
from .errors import InputError, check_file
from .fills import SENTINELS, check_known
from .pointcloud import PointCloud

__all__ = ["Format", "FORMATS", "read", "format_for", "check_plausible", "MAX_COORDINATE_M", "MAX_ELEVATION_M"]


@dataclass(frozen=True)
class Format:
    """An input format."""

    name: str
    extensions: tuple[str, ...]
    kind: str               # "points", "dem" or "points|dem"
    frame: str              # frame of its points: "terrain" or "camera"
    options: tuple[str, ...]
    extra: str | None
    description: str


FORMATS = {f.name: f for f in (
    Format("npy", (".npy",), "points|dem", "terrain", ("crs", "z_unit", "cell_size_m", "max_cells", "max_points",
                                                      "nodata"),
           None, "NumPy array: (N, 3) points, or a 2-D DEM with cell_size_m"),
    Format("csv", (".csv",), "points", "terrain", ("crs", "z_unit", "max_points"), None,
           "text x, y, z (comma or whitespace separated, optional header naming x, y, z)"),
    Format("ply", (".ply",), "points", "terrain", ("crs", "z_unit", "max_points"), None,
           "PLY vertices (ASCII or binary)"),
    Format("las", (".las", ".laz"), "points", "terrain", ("crs", "z_unit", "max_points"), "las",
           "LAS/LAZ (laspy + lazrs), CRS from its VLRs"),
    Format("pcd", (".pcd",), "points", "camera", ("max_points",), None,
           "PCL point cloud (ascii, binary, binary_compressed), camera frame"),
    Format("depth", (".png",), "points", "camera", ("intrinsics", "depth_scale_m", "max_cells"), "depth",
           "16-bit depth image (PNG, or TIFF with intrinsics) with pinhole intrinsics"),
    Format("bag", (".bag", ".db3", ".mcap"), "points", "camera", ("topic", "index", "time_ns", "max_points"),
           "ros", "ROS 1 / ROS 2 bag (file or directory) of sensor_msgs/PointCloud2"),
    Format("geotiff", (".tif", ".tiff"), "dem", "terrain",
           ("cell_size_m", "max_cells", "band", "crs", "z_unit", "nodata", "intrinsics", "depth_scale_m"), None,
           "GeoTIFF DEM (rasterio); a TIFF with intrinsics is a depth image"),
)}

#: largest plausible coordinate (m): beyond it a file was misread (byte order, units, nodata)
MAX_COORDINATE_M = 1e8
#: largest plausible elevation magnitude (m): planetary relief is within +-25 km
MAX_ELEVATION_M = 1e6
#: the nodata sentinels within that range (``io.fills.SENTINELS``: -9999, -32768, ...): a
#: point at exactly one of them is a fill, not a return (larger fills fail MAX_ELEVATION_M)
NODATA_FILLS_M = tuple(v for v in SENTINELS if abs(v) <= MAX_ELEVATION_M)


def check_plausible(pts_m: np.ndarray, path: str):
    """Refuse coordinates no planetary map can hold (a wrong byte order, unit or nodata)."""
    if pts_m.size == 0:
        return
    big = float(np.max(np.abs(pts_m[:, :2])))
    if big > MAX_COORDINATE_M:
        raise InputError(f"{path}: coordinates up to {big:.3g} m are implausible (wrong byte order, units "
                         "or an undeclared nodata value?)")
    zbig = float(np.max(np.abs(pts_m[:, 2])))
    if zbig > MAX_ELEVATION_M:
        raise InputError(f"{path}: heights up to {zbig:.3g} m are implausible (an undeclared nodata value, "
                         "or wrong units?)")
    fill = np.isin(pts_m[:, 2], NODATA_FILLS_M)
    if fill.any():
        v = float(pts_m[np.flatnonzero(fill)[0], 2])
        raise InputError(f"{path}: {int(fill.sum())} points at z = {v:g} m, a nodata fill value, not ground: "
                         "remove them from the cloud")


def check_plausible_dem(dem: Dem, path: str):
    """Refuse a DEM with no known cell, or with elevations no planetary map can hold."""
    z = dem.z_m[np.isfinite(dem.z_m)]
    check_known(z.size, dem.z_m.size, path)
    check_elevations(float(np.max(np.abs(z))) if z.size else 0.0, path)


def check_elevations(max_abs_m: float, path: str):
    """Refuse elevations no planetary map can hold (one rule for ``read_dem`` and ``map``)."""
    if max_abs_m > MAX_ELEVATION_M:
        raise InputError(f"{path}: elevations up to {max_abs_m:.3g} m are implausible "
                         "(an undeclared nodata value: declare it with --nodata V; or wrong units?)")


_ALL_OPTIONS = sorted({o for f in FORMATS.values() for o in f.options})


def format_for(path: str, format: str | None = None) -> Format:
    """The format of ``path`` (by extension, or a ROS 2 bag directory)."""
    if format is not None:
        if format not in FORMATS:
            raise ValueError(f"unknown format {format!r}; choose one of {', '.join(FORMATS)}")
        return FORMATS[format]
    if os.path.isdir(path):
        if os.path.exists(os.path.join(path, "metadata.yaml")):
            return FORMATS["bag"]
        raise InputError(f"expected a file or a ROS 2 bag directory (with metadata.yaml), got the directory {path}")
    ext = os.path.splitext(path)[1].lower()
    for f in FORMATS.values():
        if ext in f.extensions:
            return f
    known = ", ".join(e for f in FORMATS.values() for e in f.extensions)
    raise InputError(f"unknown input format {ext or '(no extension)'!r} for {path}; known: {known} "
                     "(or a ROS 2 bag directory)")


def _terrain_cloud(pts, dropped, path, fmt, info, z_unit=None, extra=None) -> PointCloud:
    from .las import vertical_unit

    z_unit_m, z_src = vertical_unit(info, z_unit, path)
    src = {"path": path, "format": fmt, "rows_dropped": dropped, "no_return": 0,
           "z_unit_source": z_src, **(extra or {})}
    _note_assumed_z_unit(src, path, info, z_unit)
    if info is None:
        src["units"] = "metres (no CRS in the input: assumed; declare one with --crs)"
    unit = info.unit_m if info is not None else 1.0
    cloud = PointCloud(pts, "terrain", info, unit, z_unit_m, src)
    check_plausible(cloud.points_m(), path)
    return cloud


def _note_assumed_z_unit(src: dict, path: str, info, z_unit):
    """Say in ``src["notes"]`` that the heights' unit was assumed (no ``z_unit``, no
    vertical CRS): metres without a CRS, else the horizontal unit (issue 26)."""
    if z_unit is None and (info is None or info.z_unit_m is None):
        from .geotiff import assumed_z_unit_note

        src.setdefault("notes", []).append(assumed_z_unit_note(path, info))


def _declared(opts, path):
    return crs_info(opts["crs"], path) if "crs" in opts else None


def _camera_cloud(pts: np.ndarray, path: str, fmt: str, extra=None) -> PointCloud:
    # a range sensor writes NaN, or all zeros, where a pixel had no return: neither is a
    # measurement, and neither is a damaged row
    finite = np.isfinite(pts).all(axis=1)
    keep = finite & ~(pts == 0.0).all(axis=1)
    src = {"path": path, "format": fmt, "rows_dropped": 0, "no_return": int((~keep).sum()), **(extra or {})}
    cloud = PointCloud(np.ascontiguousarray(pts[keep], dtype=np.float64), "camera", None, 1.0, 1.0, src)
    check_plausible(cloud.points, path)
    return cloud


def read(path, *, format: str | None = None, **options) -> PointCloud | Dem:
    """Read any supported input: a point cloud (``PointCloud``) or a DEM (``Dem``).

    Parameters
    ----------
    path : str or path-like
        A file, or a ROS 2 bag directory.
    format : str or None
        A name of ``FORMATS`` to override the extension.
    **options
        ``crs`` (declare the CRS of an input without one: EPSG code, WKT or pyproj CRS;
        a CRS other than the file's own is an error), ``z_unit`` (declare the height
        unit: ``"m"``, ``"ft"``, ``"us-ft"``...), ``cell_size_m`` (a ``.npy`` DEM, or an
        ungeoreferenced raster), ``band`` (1-based band of a multi-band raster),
        ``intrinsics`` (``Intrinsics`` or a file: the input is a depth image),
        ``depth_scale_m`` (overrides the intrinsics' depth scale), ``topic``, ``index``
        (negative counts from the end), ``time_ns`` (ROS bags), ``max_points``,
        ``max_cells`` (refuse larger inputs before reading them). An option the format
        does not take is an error.

    Returns
    -------
    PointCloud or Dem
    """
    path = os.fspath(path)
    unknown = sorted(set(options) - set(_ALL_OPTIONS))
    if unknown:
        raise TypeError(f"read() got an unknown option {unknown[0]!r}; options: {', '.join(_ALL_OPTIONS)}")
    opts = {k: v for k, v in options.items() if v is not None}
    if not os.path.isdir(path):
        check_file(path)
    elif not os.path.exists(path):  # pragma: no cover - isdir implies exists
        raise InputError(f"file not found: {path}")
    fmt = format_for(path, format)
    if fmt.name == "geotiff" and "intrinsics" in opts:
        fmt = FORMATS["depth"]
    bad = [k for k in opts if k not in fmt.options]
    if bad:
        takers = [f.name for f in FORMATS.values() if bad[0] in f.options]
        raise InputError(f"option {bad[0]!r} does not apply to {fmt.name} input {path} "
                         f"(it applies to: {', '.join(takers)})")
    if fmt.name == "npy":
        if "cell_size_m" in opts:
            from .geotiff import read_dem_file
            dem = read_dem_file(path, opts["cell_size_m"], max_cells=opts.get("max_cells"), crs=opts.get("crs"),
                                z_unit=opts.get("z_unit"), nodata=opts.get("nodata"))
            check_plausible_dem(dem, path)
            return dem
        if "nodata" in opts:
            raise InputError(f"option 'nodata' applies to DEMs (a .npy DEM with a cell size, GeoTIFF), not to "
                             f"the points {path}: remove the fill points from the cloud")
        from .points import finite_rows, read_npy_array
        arr = read_npy_array(path, opts.get("max_points"))
        if arr.ndim == 2 and arr.shape[1] != 3 and min(arr.shape) >= 8 and arr.dtype.kind in "fiu":
            raise InputError(f"{path}: a 2-D array of shape {arr.shape} is a DEM, not points: give its "
                             "cell size (--cell-size M), or save points as (N, 3)")
        if arr.ndim == 2 and arr.shape[1] > 3 and arr.dtype.kind in "fiu":
            raise InputError(f"{path}: points must have shape (N, 3), got {arr.shape}: keep only the x, y, z "
                             "columns")
        pts, dropped = finite_rows(arr, path)
        return _terrain_cloud(pts, dropped, path, "npy", _declared(opts, path), opts.get("z_unit"))
    if fmt.name == "csv":
        from .points import read_csv_points
        pts, dropped = read_csv_points(path, opts.get("max_points"))
        return _terrain_cloud(pts, dropped, path, "csv", _declared(opts, path), opts.get("z_unit"))
    if fmt.name == "ply":
        from .points import read_ply_points
        pts, dropped = read_ply_points(path, opts.get("max_points"))
        return _terrain_cloud(pts, dropped, path, "ply", _declared(opts, path), opts.get("z_unit"))
    if fmt.name == "las":
        from .las import read_las
        from .points import finite_rows
        pts, info, head = read_las(path, crs=opts.get("crs"), max_points=opts.get("max_points"))
        pts, dropped = finite_rows(pts, path)
        extra = {"las": {k: v for k, v in head.items() if k not in ("crs_source", "warnings")},
                 "crs_source": head["crs_source"]}
        if head.get("warnings"):
            extra["warnings"] = list(head["warnings"])
        return _terrain_cloud(pts, dropped, path, "las", info, opts.get("z_unit"), extra)
    if fmt.name == "pcd":
        from .pcd import read_pcd
        pts, (h, w) = read_pcd(path, opts.get("max_points"))
        return _camera_cloud(pts, path, "pcd", {"height": h, "width": w})
    if fmt.name == "depth":
        from dataclasses import replace

        from .depth import Intrinsics, depth_to_points, read_depth_image, read_intrinsics
        k = opts.get("intrinsics")
        if k is None:
            raise InputError(f"depth image {path} needs intrinsics: --intrinsics FILE or --fx --fy --cx --cy")
        if not isinstance(k, Intrinsics):
            k = read_intrinsics(k)
        scale_source = "intrinsics"
        if "depth_scale_m" in opts:
            k = replace(k, depth_scale_m=float(opts["depth_scale_m"]))
            scale_source = "declared (--depth-scale)"
        depth = read_depth_image(path)
        if opts.get("max_cells") is not None and depth.size > opts["max_cells"]:
            from .errors import ResourceError
            raise ResourceError(f"{path}: {depth.size:,} pixels exceed the limit of {opts['max_cells']:,} "
                                "(--max-cells)")
        pts = depth_to_points(depth, k)
        return _camera_cloud(pts, path, "depth", {"height": int(depth.shape[0]), "width": int(depth.shape[1]),
                                                  "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                                                                 "depth_scale_m": k.depth_scale_m,
                                                                 "depth_scale_source": scale_source}})
    if fmt.name == "bag":
        from .bag import read_bag_points
        index = opts.get("index", 0)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"index must be an integer, got {type(index).__name__} {index!r}")
        pts, info = read_bag_points(path, opts.get("topic"), int(index), opts.get("time_ns"),
                                    opts.get("max_points"))
        return _camera_cloud(pts, path, "bag", info)
    if "depth_scale_m" in opts:
        raise InputError(f"option 'depth_scale_m' applies to depth images (give intrinsics), not to the DEM {path}")
    from .geotiff import read_dem_file
    dem = read_dem_file(path, opts.get("cell_size_m"), max_cells=opts.get("max_cells"), band=opts.get("band"),
                        crs=opts.get("crs"), z_unit=opts.get("z_unit"), nodata=opts.get("nodata"))
    check_plausible_dem(dem, path)
    return dem
