"""LAS / LAZ point clouds through laspy (LAZ via lazrs), with the CRS through pyproj.

The public header is parsed and checked against the file's length *before* laspy reads
it: a header that declares more VLRs, EVLRs or points than the file can hold is corrupt
(laspy would otherwise allocate what it declares). Units come from the CRS (the WKT or
GeoTIFF-key VLRs, ``LasHeader.parse_crs``); a file with CRS records that cannot be read
is an error unless the caller declares the CRS.
"""
from __future__ import annotations

import os
import struct

import numpy as np

from .crs import CrsInfo, crs_info
from .errors import InputError, require

__all__ = ["check_las_header", "read_las", "vertical_unit"]

# minimum point record length of each point format (LAS 1.4 R15, table 7 onwards)
_MIN_RECORD = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}
_MIN_HEADER = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375}
_VLR_HEADER = 54
_EVLR_HEADER = 60
# at least one bit per point even for the most compressible LAZ chunk
_LAZ_POINTS_PER_BYTE = 8


def check_las_header(path: str) -> dict:
    """Validate the LAS public header against the file; returns its main fields."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(375)
    if len(head) < 227 or head[:4] != b"LASF":
        raise InputError(f"{path}: not a LAS/LAZ file (no LASF signature or header shorter than 227 bytes)")
    major, minor = head[24], head[25]
    if major != 1 or minor not in _MIN_HEADER:
        raise InputError(f"{path}: unsupported LAS version {major}.{minor} (need 1.0-1.4)")
    header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
    fmt_byte, rec_len, legacy_count = struct.unpack_from("<BHI", head, 104)
    fmt = fmt_byte & 0x3F
    compressed = bool(fmt_byte & 0xC0)
    scales = struct.unpack_from("<3d", head, 131)
    if not (_MIN_HEADER[minor] <= header_size <= offset <= size):
        raise InputError(f"{path}: inconsistent LAS header: header size {header_size}, point data "
                         f"offset {offset}, file size {size}")
    if n_vlrs * _VLR_HEADER > offset - header_size:
        raise InputError(f"{path}: the LAS header declares {n_vlrs} VLRs, but only "
                         f"{offset - header_size} bytes lie before the points: corrupt")
    if fmt not in _MIN_RECORD or rec_len < _MIN_RECORD[fmt]:
        raise InputError(f"{path}: bad LAS point format {fmt} with record length {rec_len}")
    if not all(np.isfinite(s) and s != 0 for s in scales):
        raise InputError(f"{path}: bad LAS scale factors {scales}")
    count = legacy_count
    evlr_start, n_evlrs = size, 0
    if minor >= 4:
        evlr_start, n_evlrs, count14 = struct.unpack_from("<QIQ", head, 235)
        count = count14 or legacy_count
        if n_evlrs:
            if not (offset <= evlr_start <= size) or n_evlrs * _EVLR_HEADER > size - evlr_start:
                raise InputError(f"{path}: the LAS header declares {n_evlrs} extended VLRs at byte "
                                 f"{evlr_start} of a {size}-byte file: corrupt")
        else:
            evlr_start = size
    # walk the VLRs: each must end before the point data
    with open(path, "rb") as fh:
        fh.seek(header_size)
        pos = header_size
        for i in range(n_vlrs):
            vh = fh.read(_VLR_HEADER)
            if len(vh) < _VLR_HEADER:
                raise InputError(f"{path}: LAS VLR {i} of {n_vlrs} is truncated")
            length = struct.unpack_from("<H", vh, 20)[0]
            pos += _VLR_HEADER + length
            if pos > offset:
                raise InputError(f"{path}: LAS VLR {i} of {n_vlrs} runs past the point data (byte {pos} > {offset})")
            fh.seek(length, os.SEEK_CUR)
    data_bytes = min(evlr_start, size) - offset
    if compressed:
        if count > _LAZ_POINTS_PER_BYTE * max(data_bytes, 0):
            raise InputError(f"{path}: the LAZ header declares {count} points in {data_bytes} bytes of "
                             "compressed data: corrupt")
    elif count * rec_len > data_bytes:
        raise InputError(f"{path}: the LAS header declares {count} points of {rec_len} bytes, but the "
                         f"file holds {data_bytes} bytes of point data: truncated or corrupt")
    return {"version": f"{major}.{minor}", "point_format": fmt, "points": int(count),
            "compressed": compressed, "vlrs": int(n_vlrs)}


def read_las(path: str, *, crs=None, max_points: int | None = None):
    """Scaled x, y, z of a LAS/LAZ file and its CRS.

    Parameters
    ----------
    path : str
    crs : CRS-like or None
        Declare the CRS (overrides the file's; needed when the file's CRS records cannot
        be read).
    max_points : int or None
        Refuse files declaring more points.

    Returns
    -------
    points : (N, 3) float array in the file's units
    crs : CrsInfo or None
    info : dict
        Header facts and how the CRS was found.
    """
    info = check_las_header(path)
    if max_points is not None and info["points"] > max_points:
        from .errors import ResourceError
        raise ResourceError(f"{path}: {info['points']} points exceed the limit of {max_points} "
                            "(--max-points)")
    laspy = require("laspy", "las", "reading LAS/LAZ")
    try:
        las = laspy.read(path)
    except Exception as exc:  # laspy raises LaspyException, OSError, ValueError
        msg = " ".join(str(exc).split())
        if "lazbackend" in msg.lower().replace(" ", ""):
            raise InputError(f"{path}: reading LAZ needs lazrs: pip install 'lunarhda[las]'") from None
        raise InputError(f"{path}: cannot read LAS/LAZ ({type(exc).__name__}: {msg})") from None
    pts = np.column_stack([np.asarray(las.x, float), np.asarray(las.y, float), np.asarray(las.z, float)])
    has_crs_records = any(getattr(v, "user_id", "") == "LASF_Projection"
                          for v in list(las.header.vlrs) + list(las.header.evlrs or []))
    try:
        parsed = las.header.parse_crs()
    except Exception:  # pyproj errors on a malformed WKT/GeoKey record
        parsed = None
    if crs is not None:
        declared = crs_info(crs, path)
        if parsed is not None:
            mine = crs_info(parsed, path)
            import pyproj

            if not pyproj.CRS.from_wkt(mine.wkt).equals(pyproj.CRS.from_wkt(declared.wkt), ignore_axis_order=True):
                raise InputError(f"{path}: --crs {crs} conflicts with the file's CRS {mine.name!r} "
                                 f"({mine.unit_name}); leave --crs out to use the file's")
        info["crs_source"] = "declared by the caller"
        return pts, declared, info
    if parsed is None:
        if has_crs_records:
            raise InputError(f"{path}: the file has CRS records that cannot be read; declare the CRS "
                             "(for example --crs EPSG:2992)")
        info["crs_source"] = "none in the file"
        info["warnings"] = [f"{path} has no CRS: coordinates are taken as metres (declare one with --crs)"]
        return pts, None, info
    info["crs_source"] = "file (WKT or GeoTIFF-key VLRs)"
    return pts, crs_info(parsed, path), info


def vertical_unit(crs: CrsInfo | None, declared: str | None = None, path: str = "") -> tuple[float, str]:
    """Metres per z unit and where that came from (declared, a vertical CRS, else the
    horizontal unit: the convention of LAS files without a vertical CRS). A declared unit
    that the vertical CRS contradicts is refused (``geotiff.check_declared_z_unit``)."""
    if declared is not None:
        from .geotiff import check_declared_z_unit, z_unit_factor

        factor = z_unit_factor(declared, path)
        check_declared_z_unit(path, declared, factor, "", crs)
        return factor, f"declared ({declared})"
    if crs is None:
        return 1.0, "no CRS: metres assumed"
    if crs.z_unit_m is not None:
        return crs.z_unit_m, "vertical CRS"
    return crs.unit_m, "no vertical CRS: taken to be the horizontal unit"
