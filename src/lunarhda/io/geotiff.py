"""DEMs from GeoTIFF (rasterio) or ``.npy``, and single-band GeoTIFF maps out.

Reading: a GeoTIFF must be north-up with square pixels; its rows are flipped so that row
grows with y (lunarhda's grid convention), node coordinates are pixel centres, nodata
becomes NaN and the band's scale/offset are applied. Horizontal units come from the CRS
(feet are converted to metres exactly and kept for the outputs), vertical units from the
band's unit metadata, else the vertical CRS, else the horizontal unit (the assumption is
recorded in ``source["z_unit_source"]`` and said in one line, ``source["notes"]``, which the
command line prints as ``lunarhda: note:``). A declared ``--z-unit`` that the band's unit or
a vertical CRS contradicts is refused, naming both. A raster without any georeference is
refused unless the caller gives its cell size: an ungeoreferenced single-band integer
image is almost always a depth image, and taking its pixels for metres would be a silent
wrong answer.
"""
from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass

import numpy as np

from ..terrain import Dem
from .crs import crs_info
from .errors import InputError, ResourceError
from .fills import check_fills, declared_nodata_mask
from .points import read_npy_array
from .writers import atomic_output, flush_behind

__all__ = ["read_dem_file", "write_geotiff", "write_cogs", "RasterBand", "cog_options", "overview_factors",
           "dem_transform", "UNIT_M", "UNIT_DEG", "UNIT_1", "COMPRESSIONS", "Z_UNITS", "z_unit_factor", "resolve_z_unit",
           "heights_m", "assumed_z_unit_note", "check_declared_z_unit"]

#: band unit strings we understand, metres per unit
Z_UNITS = {"m": 1.0, "metre": 1.0, "meter": 1.0, "metres": 1.0, "meters": 1.0,
           "ft": 0.3048, "foot": 0.3048, "feet": 0.3048, "international foot": 0.3048,
           "us survey foot": 1200.0 / 3937.0, "us-ft": 1200.0 / 3937.0, "ftus": 1200.0 / 3937.0,
           "foot_us": 1200.0 / 3937.0}


def z_unit_factor(text: str, path: str = "") -> float:
    """Metres per unit of an elevation unit name (``Z_UNITS``), or ``InputError``."""
    key = str(text).strip().lower()
    if key not in Z_UNITS:
        where = f"{path}: " if path else ""
        raise InputError(f"{where}unknown elevation unit {text!r}; known: {', '.join(sorted(Z_UNITS))}")
    return Z_UNITS[key]


def resolve_z_unit(path: str, info, band_unit: str, declared: str | None, source: dict) -> float:
    """Metres per elevation unit, by the first of: declared, band metadata, vertical CRS,
    the horizontal unit (an assumption that is warned about when it is not the metre).

    Records the choice in ``source["z_unit_source"]`` and ``source["z_unit_m"]``."""
    factor = _z_unit_choice(path, info, band_unit, declared, source)
    source["z_unit_m"] = factor
    return factor


def _z_unit_choice(path, info, band_unit, declared, source) -> float:
    if declared is not None:
        factor = z_unit_factor(declared, path)
        check_declared_z_unit(path, declared, factor, band_unit, info)
        source["z_unit_source"] = f"declared ({declared})"
        return factor
    if band_unit.strip():
        source["z_unit_source"] = f"band metadata ({band_unit})"
        return z_unit_factor(band_unit, path)
    if info is not None and info.z_unit_m is not None:
        source["z_unit_source"] = "vertical CRS"
        return info.z_unit_m
    if info is None:
        source["z_unit_source"] = "no CRS: metres assumed"
        source.setdefault("notes", []).append(assumed_z_unit_note(path, None))
        return 1.0
    source["z_unit_source"] = "assumed to be the horizontal unit (no band unit, no vertical CRS)"
    if info.unit_m != 1.0:
        source.setdefault("warnings", []).append(
            f"{path}: elevations are taken to be in {info.unit_name} like x and y (no band unit and no "
            "vertical CRS say otherwise); if they are metres, pass --z-unit m")
    else:
        source.setdefault("notes", []).append(assumed_z_unit_note(path, info))
    return info.unit_m


def assumed_z_unit_note(path: str, info) -> str:
    """The one line saying that the heights' unit was assumed, not declared (issue 26).

    Parameters
    ----------
    path : str
    info : CrsInfo or None
        The horizontal CRS whose unit the heights are taken to share; None: no CRS, metres.
    """
    if info is None:
        return (f"{path} declares no unit for its heights (no CRS, no unit metadata): they are taken as "
                "metres; if they are not, declare it with --z-unit (ft, us-ft, ...)")
    return (f"{path} declares no unit for its heights (no unit metadata, no vertical CRS): they are taken to be "
            f"in the unit of x and y, {info.unit_name} ({info.name}); if they are not, declare it with --z-unit "
            "(m, ft, us-ft, ...)")


def check_declared_z_unit(path: str, declared: str, factor: float, band_unit: str, info):
    """Refuse a declared elevation unit (``--z-unit``) that the file contradicts.

    A band whose unit metadata names a known unit, or a vertical CRS, already says what the
    heights are; a different ``--z-unit`` is refused naming both, as a conflicting
    ``--crs`` is (never silently overridden). A band unit lunarhda does not know is not a
    conflict: declaring the unit is then how to read the file.
    """
    key = band_unit.strip().lower()
    if key in Z_UNITS and not np.isclose(Z_UNITS[key], factor, rtol=1e-9):
        raise InputError(f"{path}: --z-unit {declared} conflicts with the band's unit {band_unit.strip()!r} "
                         f"({Z_UNITS[key]:.6g} m): drop --z-unit, or correct the file's unit metadata")
    if info is not None and info.z_unit_m is not None and not np.isclose(info.z_unit_m, factor, rtol=1e-9):
        raise InputError(f"{path}: --z-unit {declared} ({factor:.6g} m) conflicts with the vertical CRS's unit "
                         f"({info.z_unit_m:.6g} m): drop --z-unit, or correct the file's CRS")


def heights_m(values: np.ndarray, valid: np.ndarray | None, scale: float, offset: float,
              z_unit_m: float) -> np.ndarray:
    """Heights in metres of a band's stored values: ``(value * scale + offset) * z_unit_m``,
    NaN where the value is not valid or the result is not finite.

    The one conversion of ``read_dem`` and of ``lunarhda map``'s tiles.

    Parameters
    ----------
    values : (R, C) array, the file's dtype
        As stored in the file.
    valid : (R, C) bool array or None
        False where the band's mask says "no data"; None: every value is valid.
    scale, offset : float
        The band's scale and offset (GDAL's ``scale`` / ``offset``).
    z_unit_m : float
        Metres per unit of the scaled value.

    Returns
    -------
    (R, C) float64 array, m
        A new C-ordered array. A value its scale overflows is unknown (NaN), as is NaN
        or infinity in a float band that declares no nodata.
    """
    z = np.array(values, dtype=np.float64, order="C")
    if valid is not None:
        z[~valid] = np.nan
    with np.errstate(over="ignore", invalid="ignore"):
        z *= scale
        z += offset
        bad = ~np.isfinite(z)
        z *= z_unit_m
    z[bad] = np.nan
    return z


def _npy_dem(path: str, cell_size_m, crs, z_unit, nodata=None):
    if cell_size_m is None:
        raise InputError(f"{path}: a .npy DEM needs a cell size (--cell-size)")
    z = read_npy_array(path)
    if z.ndim != 2 or min(z.shape) < 2 or z.dtype.kind not in "fiu":
        raise InputError(f"{path}: a DEM must be a numeric 2-D array of at least 2 x 2, "
                         f"got shape {z.shape} dtype {z.dtype}")
    source = {"path": path, "format": "npy"}
    info = crs_info(crs, path) if crs is not None else None
    unit = info.unit_m if info is not None else 1.0
    zu = resolve_z_unit(path, info, "", z_unit, source)
    valid = _declare_nodata(z, None, nodata, source)
    check_fills(z, valid, path, zu)
    z = heights_m(z, valid, 1.0, 0.0, zu)
    s = float(cell_size_m)
    source["cell_size_units"] = "metres" if info is None else f"{info.unit_name} (the declared CRS's)"
    return Dem(z, s * unit, (0.0, 0.0), info.wkt if info is not None else None, unit, source)


def _declare_nodata(data: np.ndarray, valid, nodata, source: dict):
    """``valid`` with the cells equal to the caller's ``nodata`` removed (recorded in ``source``)."""
    if nodata is None:
        return valid
    hit = declared_nodata_mask(data, nodata)
    source["nodata_declared"] = float(nodata)
    source["nodata_declared_cells"] = int(hit.sum())
    keep = ~hit
    return keep if valid is None else valid & keep


def read_dem_file(path: str, cell_size_m: float | None = None, *, max_cells: int | None = None,
                  band: int | None = None, crs=None, z_unit: str | None = None, nodata=None) -> Dem:
    """Read a DEM from GeoTIFF or ``.npy`` (see the module docstring).

    Parameters
    ----------
    path : str
    cell_size_m : float or None
        Cell size of a ``.npy`` DEM or of an ungeoreferenced raster (in the units of
        ``crs`` when one is declared).
    max_cells : int or None
        Refuse larger rasters before reading them.
    band : int or None
        1-based band of a multi-band raster (a raster with several bands is refused
        without it: its first band is rarely the elevation).
    crs : CRS-like or None
        Declare the CRS of a DEM that has none; a different CRS than the file's is an error.
    z_unit : str or None
        Declare the elevation unit (``Z_UNITS``).
    nodata : float or None
        Declare a stored value as nodata (unknown), beside any the file declares. An
        undeclared fill (``io.fills``: a sentinel such as -9999, or a flat plateau far from
        all other elevations) is refused, naming the value to declare.
    """
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        if band is not None:
            raise InputError(f"{path}: --band applies to multi-band rasters, not to a .npy DEM")
        return _npy_dem(path, cell_size_m, crs, z_unit, nodata)
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    try:
        os.fsencode(path).decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path!r}: GDAL reads only UTF-8 file names; rename the file") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with rasterio.open(path) as src:
                t = src.transform
                # a CRS tag without a geotransform does not say where the pixels are or how big
                georef = not t.is_identity
                if not georef:
                    kind = src.dtypes[0]
                    if bool(src.gcps[0]):
                        raise InputError(f"{path}: georeferenced by ground control points only; warp it to a "
                                         "north-up grid first (gdalwarp)")
                    if cell_size_m is None:
                        if src.count == 1 and np.dtype(kind).kind in "ui":
                            raise InputError(
                                f"{path} is a single-band {kind} image with no geotransform: it looks "
                                "like a depth image, not a DEM; give its intrinsics (--intrinsics FILE, "
                                "or --fx --fy --cx --cy), or its cell size (--cell-size M) if it is a DEM")
                        raise InputError(f"{path} has no geotransform (it does not say where its pixels are "
                                         "or how big): give its cell size with --cell-size M")
                if src.count < 1:
                    raise InputError(f"{path}: GeoTIFF has no band")
                if band is None and src.count > 1:
                    names = [d or "?" for d in src.descriptions]
                    raise InputError(f"{path} has {src.count} bands ({', '.join(names)}): a DEM has one; "
                                     "choose the elevation band with --band N")
                b = 1 if band is None else int(band)
                if not 1 <= b <= src.count:
                    raise InputError(f"{path}: --band {b} out of range: the file has {src.count} band(s)")
                cells = int(src.width) * int(src.height)
                if max_cells is not None and cells > max_cells:
                    raise ResourceError(f"{path}: {src.width} x {src.height} = {cells:,} cells exceed the "
                                        f"limit of {max_cells:,} (--max-cells); crop the DEM or use "
                                        "`lunarhda map` for large DTMs")
                masked = src.read(b, masked=True)
                data, valid = masked.data, ~np.ma.getmaskarray(masked)
                scale = src.scales[b - 1] if src.scales else 1.0
                offset = src.offsets[b - 1] if src.offsets else 0.0
                unit_text = (src.units[b - 1] or "") if src.units else ""
                file_crs = src.crs
    except RasterioIOError as exc:
        raise InputError(f"{path}: cannot read GeoTIFF ({' '.join(str(exc).split())[:200]})") from None
    except rasterio.errors.RasterioError as exc:
        raise InputError(f"{path}: cannot read GeoTIFF ({' '.join(str(exc).split())[:200]})") from None
    if t.b != 0 or t.d != 0:
        raise InputError(f"{path}: rotated GeoTIFF transforms are not supported ({t})")
    if not np.isclose(abs(t.a), abs(t.e), rtol=1e-6):
        raise InputError(f"{path}: pixels must be square, got {abs(t.a)} x {abs(t.e)}")
    if min(data.shape) < 2:
        raise InputError(f"{path}: DEM must be at least 2 x 2, got {data.shape}")
    source = {"path": path, "format": "geotiff", "band": b}
    info = crs_info(file_crs, path) if file_crs is not None else None
    if crs is not None:
        declared = crs_info(crs, path)
        if info is not None and not _same_crs(info.wkt, declared.wkt):
            raise InputError(f"{path}: --crs {crs} conflicts with the file's CRS {info.name!r}")
        if info is None:
            source["crs_source"] = "declared by the caller"
        info = declared
    unit = info.unit_m if info is not None else 1.0
    z_unit_m = resolve_z_unit(path, info, unit_text, z_unit, source)
    valid = _declare_nodata(data, valid, nodata, source)
    check_fills(data, valid, path, float(scale) * z_unit_m)
    z = heights_m(data, valid, scale, offset, z_unit_m)
    source["z_unit_m"] = z_unit_m
    if info is None:
        source["units"] = "metres (no CRS in the file: assumed; declare one with --crs)"
    rows, cols = z.shape
    if not georef:
        s = float(cell_size_m)
        return Dem(np.ascontiguousarray(z[::-1]), s * unit, (0.5 * s * unit, 0.5 * s * unit),
                   info.wkt if info is not None else None, unit,
                   {**source, "georeference": "none: cell size given, origin at (0, 0)"})
    s = abs(t.a)
    x0 = t.c + 0.5 * t.a if t.a > 0 else t.c + (cols - 0.5) * t.a
    if t.e < 0:
        z = z[::-1]
        y0 = t.f + (rows - 0.5) * t.e
    else:
        y0 = t.f + 0.5 * t.e
    if t.a < 0:
        z = z[:, ::-1]
    if cell_size_m is not None and not np.isclose(cell_size_m, s * unit):
        raise InputError(f"{path}: --cell-size {cell_size_m} disagrees with the GeoTIFF's {s * unit} m")
    return Dem(np.ascontiguousarray(z), s * unit, (x0 * unit, y0 * unit),
               info.wkt if info is not None else None, unit, source)


def _same_crs(a: str, b: str) -> bool:
    import pyproj

    return pyproj.CRS.from_wkt(a).equals(pyproj.CRS.from_wkt(b), ignore_axis_order=True)


#: band unit strings of every raster lunarhda writes (``designate`` and ``map`` alike)
UNIT_M = "m"
UNIT_DEG = "deg"
UNIT_1 = "1"            # dimensionless (costs, probabilities)

#: COG block side, and the least side (cells) an overview keeps
COG_BLOCK = 512
_OVERVIEW_MIN = 128
#: the compressions ``write_cogs`` takes (``"auto"``: ZSTD)
COMPRESSIONS = ("auto", "zstd", "deflate", "lzw", "none")


@dataclass(frozen=True)
class RasterBand:
    """What one output raster is: its band's metadata and sample type.

    Parameters
    ----------
    description : str
        The band description (GDAL; QGIS and ``rasterio`` show it).
    unit : str
        The band's unit (``UNIT_M``, ``UNIT_DEG``, ``UNIT_1``; "" for a class or mask raster).
    dtype : str
        Sample type (``"float32"``, ``"float64"``, ``"uint8"``).
    nodata : float or None
        Nodata value; default NaN for a float raster, none for an integer one.
    resampling : str
        Overview resampling (``rasterio.enums.Resampling`` name: ``"average"`` for
        measurements, ``"nearest"`` for classes).
    tags : tuple of (str, str)
        Dataset metadata items.
    predictor : bool
        Compress a float raster with GDAL's floating-point predictor (integer rasters
        never take one). It pays on smooth fields and costs on piecewise ones: on a 2048^2
        map, slope 20.2 -> 17.6 MB and the integrated cost 18.1 -> 15.9 MB with it, but a
        distance map 3.4 -> 7.1 MB and the class rasters a little larger
        (``benchmarks/bench_cog.py``).
    """

    description: str
    unit: str = ""
    dtype: str = "float32"
    nodata: float | None = None
    resampling: str = "average"
    tags: tuple = ()
    predictor: bool = True

    def __post_init__(self):
        if np.dtype(self.dtype).kind not in "fui":
            raise ValueError(f"dtype must be numeric, got {self.dtype!r}")

    @property
    def nodata_value(self):
        if self.nodata is not None:
            return float(self.nodata)
        return float("nan") if np.dtype(self.dtype).kind == "f" else None


def overview_factors(rows: int, cols: int) -> list[int]:
    """Overview levels 2, 4, 8, ... down to about 128 cells on the long side."""
    f, out = 2, []
    while max(rows, cols) / f >= _OVERVIEW_MIN and f <= 2 ** 16:
        out.append(f)
        f *= 2
    return out


def cog_options(dtype, compress: str = "auto", predictor: bool = True) -> dict:
    """The COG driver's creation options for a raster of ``dtype``.

    ``"auto"`` is ZSTD at level 1, lossless, with GDAL's floating-point predictor for a
    float raster when ``predictor`` (``RasterBand.predictor``); see
    ``benchmarks/bench_cog.py`` for its size and time against the alternatives.
    """
    if compress not in COMPRESSIONS:
        raise ValueError(f"compress must be one of {', '.join(COMPRESSIONS)}, got {compress!r}")
    comp = "zstd" if compress == "auto" else compress
    opts = {"blocksize": COG_BLOCK, "bigtiff": "IF_SAFER", "compress": comp.upper()}
    if comp in ("zstd", "deflate"):
        opts["level"] = 1
    if comp != "none" and predictor and np.dtype(dtype).kind == "f":
        opts["predictor"] = "FLOATING_POINT"
    return opts


def write_cogs(bands: dict, shape: tuple, crs, transform, blocks, *, compress: str = "auto",
               staging_dir=None) -> None:
    """The one raster writer: Cloud-Optimised GeoTIFFs, filled block by block, written atomically.

    Each raster is first written into a tiled, uncompressed staging GeoTIFF (in
    ``staging_dir``, or in GDAL's memory when None) window by window, with its band
    description, unit, tags and overviews (``overview_factors``: average or nearest
    resampling, ``RasterBand.resampling``), then copied by GDAL's COG driver through
    ``atomic_output`` (compressed with a predictor, ``cog_options``), its pages handed to
    the disk as they are written (``flush_behind``). ``designate`` writes each map with one
    block, ``map`` several rasters from one pass over its tiles.

    Parameters
    ----------
    bands : dict
        Output path -> ``RasterBand``.
    shape : (rows, cols)
    crs : CRS-like or None
        The rasters' CRS (WKT, rasterio or pyproj CRS), None for a local frame.
    transform : affine.Affine
        North-up geotransform of pixel corners, in the CRS's units.
    blocks : iterable of (window, dict)
        ``((row_off, col_off, height, width) or rasterio Window, {path: array})`` in the
        raster's (north-up) orientation; together they must cover every raster.
    compress : str
        ``COMPRESSIONS``.
    staging_dir : str or None
        Where the staging files go (a big raster's do not fit in memory).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> from rasterio.transform import from_origin
    >>> p = os.path.join(tempfile.mkdtemp(), "a.tif")
    >>> write_cogs({p: RasterBand("example", UNIT_M)}, (4, 4), "EPSG:32615",
    ...            from_origin(0, 4, 1, 1), [((0, 0, 4, 4), {p: np.zeros((4, 4))})])
    """
    import uuid

    import rasterio
    from rasterio.enums import Resampling
    from rasterio.shutil import copy as rio_copy
    from rasterio.windows import Window

    cog_options("float32", compress)              # a bad value before anything is written
    rows, cols = (int(v) for v in shape)
    token = uuid.uuid4().hex
    staging = {}
    for path in bands:
        name = f".{os.path.basename(path)}.{token}.staging.tif"
        staging[path] = (os.path.join(os.fspath(staging_dir), name) if staging_dir is not None
                         else f"/vsimem/lunarhda/{name}")
    dst = {}
    try:
        for path, band in bands.items():
            dst[path] = rasterio.open(staging[path], "w", driver="GTiff", height=rows, width=cols, count=1,
                                      dtype=band.dtype, crs=crs, transform=transform,
                                      nodata=band.nodata_value, tiled=True, blockxsize=COG_BLOCK,
                                      blockysize=COG_BLOCK, bigtiff="if_safer")
        for window, arrays in blocks:
            if not isinstance(window, Window):
                r0, c0, h, w = window
                window = Window(c0, r0, w, h)
            for path, values in arrays.items():
                dst[path].write(np.asarray(values, dtype=bands[path].dtype), 1, window=window)
        factors = overview_factors(rows, cols)
        for path, band in bands.items():
            d = dst[path]
            d.set_band_description(1, band.description)
            if band.unit:
                d.units = (band.unit,)
            if band.tags:
                d.update_tags(**dict(band.tags))
            if factors:
                d.build_overviews(factors, getattr(Resampling, band.resampling))
                d.update_tags(ns="rio_overview", resampling=band.resampling)
            d.close()
        for path, band in bands.items():
            with atomic_output(path) as tmp, flush_behind(tmp):
                rio_copy(staging[path], tmp, driver="COG", **cog_options(band.dtype, compress, band.predictor))
            _remove(staging[path])
    finally:
        for d in dst.values():
            d.close()
        for s in staging.values():
            _remove(s)


def _remove(path: str):
    if path.startswith("/vsimem/"):
        from rasterio.shutil import delete
        from rasterio.errors import RasterioIOError

        with contextlib.suppress(RasterioIOError, OSError):
            delete(path)
    else:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


def dem_transform(dem: Dem):
    """The north-up geotransform (CRS units) of ``dem``'s grid."""
    from rasterio.transform import from_origin

    u = dem.crs_unit_m
    s = dem.cell_size_m / u
    x0, y0 = dem.origin_m[0] / u, dem.origin_m[1] / u
    return from_origin(x0 - 0.5 * s, y0 + (dem.shape[0] - 0.5) * s, s, s)


def write_geotiff(path, dem: Dem, values: np.ndarray | None = None, *, dtype="float32",
                  description: str | None = None, units: str | None = None, compress: str = "auto",
                  predictor: bool = True):
    """Write a (rows, cols) map on ``dem``'s grid as a single-band COG (NaN = nodata).

    The raster is north-up, in ``dem``'s CRS and its units (coordinates converted back by
    ``dem.crs_unit_m``), with the band's description and unit set; ``write_cogs`` with
    one block (the one raster writer: compression, overviews, atomic); ``predictor``:
    ``RasterBand.predictor``.

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> from lunarhda.terrain import Dem
    >>> write_geotiff(os.path.join(tempfile.mkdtemp(), "dem.tif"),
    ...               Dem(np.zeros((8, 8)), 1.0, (0.0, 0.0), "EPSG:32615"), units=UNIT_M)
    """
    arr = dem.z_m if values is None else np.asarray(values)
    if arr.shape != dem.shape:
        raise ValueError(f"values must have the DEM's shape {dem.shape}, got {arr.shape}")
    kind = "uint8" if arr.dtype == bool else dtype
    band = RasterBand(description or "", units or "", kind, predictor=predictor)
    rows, cols = dem.shape
    write_cogs({os.fspath(path): band}, dem.shape, dem.crs, dem_transform(dem),
               [((0, 0, rows, cols), {os.fspath(path): np.flipud(arr)})], compress=compress)
