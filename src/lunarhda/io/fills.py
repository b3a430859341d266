"""Undeclared nodata fills in elevation rasters: one rule for every command that reads a DEM.

A DTM's voids are often filled with a sentinel instead of being tagged as nodata. Read
as heights, a fill is a perfectly flat, perfectly smooth plateau, the best landing site
in the file. This module finds fills before any work is done, so that ``designate``,
``scan``, ``montecarlo`` (a DEM terrain) and ``map`` (block by block, on a DTM that
does not fit in memory) refuse the same files with the same line.

The rule, applied to the values as stored (before scale, offset and unit: a fill is a
stored value), with the declared nodata cells already removed:

1. **Sentinels** (``SENTINELS``: -9999, -99999, -32767, -32768, 32767, 65535, +-1e30,
   +-3.4e38, the float32 and float64 extremes): cells holding one are a fill unless
   the value lies within the other elevations' own spread of them, or within
   ``SENTINEL_MIN_GAP_M`` (a bathymetric DEM may hold a real -9999 m among -9998 and
   -10000).
2. **Plateaus**: a single exact value held by at least ``PLATEAU_MIN_CELLS`` cells and
   ``PLATEAU_MIN_SHARE`` of the sampled cells but not most of them (then it is the
   ground, and the rest its outliers), separated from every other elevation by
   a gap larger than the other elevations' spread (0.1 to 99.9 percentile) and than
   ``PLATEAU_MIN_GAP_M`` (10 m: a synthetic DEM's flat-topped 2 m box is ground, not a
   fill). Ground is not flat to the bit over many cells *and* far from
   all other ground; a fill of 0 in a LOLA tile whose heights are -2.5 to -1.8 km is.
3. Magnitudes above ``registry.MAX_ELEVATION_M`` are refused by the caller (in metres).

A refused file is read by declaring the fill: ``--nodata V`` (``nodata=`` in
``lunarhda.read``), or tagging the file (``gdal_edit.py -a_nodata V file.tif``).

``map`` scans the DTM window by window (``FillScan.update``): sentinel counts and the
extreme values are exact over every cell; the plateau test runs on a strided sample of
at most ``SAMPLE_CELLS`` cells, so it sees plateaus of at least about
``PLATEAU_MIN_SHARE`` of the map (a smaller plateau holding a sentinel is caught by rule
1; a small plateau at an arbitrary value can be missed: declare nodata).
"""
from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["SENTINELS", "FillScan", "check_fills", "check_known", "declared_nodata_mask"]

#: stored values that are fills in common GIS and sensor software (GDAL, ArcGIS, ENVI,
#: Surfer, PDS/ISIS, int16/uint16 extremes, float32/float64 extremes)
SENTINELS = (-9999.0, -99999.0, -32767.0, -32768.0, 32767.0, 65535.0, -1e30, 1e30,
             -3.4e38, 3.4e38, -3.4028234663852886e38, 3.4028234663852886e38,
             -1.7976931348623157e308, 1.7976931348623157e308)
#: a plateau needs this many cells ...
PLATEAU_MIN_CELLS = 16
#: ... and this share of the sampled cells
PLATEAU_MIN_SHARE = 1e-3
#: ... and a gap to every other elevation of at least this (m, stored units x unit)
PLATEAU_MIN_GAP_M = 10.0
#: ... a sentinel needs a gap of at least this (m)
SENTINEL_MIN_GAP_M = 1.0
#: the plateau test's sample of a map's cells
SAMPLE_CELLS = 4_000_000


def _representable(dtype: np.dtype) -> list[tuple[float, np.generic]]:
    """The sentinels that ``dtype`` can hold, as (value as stored, typed value)."""
    out = {}
    for s in SENTINELS:
        if dtype.kind in "iu":
            info = np.iinfo(dtype)
            if info.min <= s <= info.max:
                out[s] = dtype.type(int(s))
        elif dtype.kind == "f":
            with np.errstate(over="ignore"):
                t = dtype.type(s)
            if np.isfinite(t):
                out[float(t)] = t
    return list(out.items())


def check_known(n_valid: int, n_cells: int, path: str):
    """Refuse a DEM none of whose cells holds an elevation (one rule for every command)."""
    if n_valid == 0:
        raise InputError(f"{path}: the DEM has no finite elevation: every one of its {n_cells:,} cells is nodata")


def declared_nodata_mask(values: np.ndarray, nodata) -> np.ndarray:
    """Cells equal to the declared ``nodata`` (a number, NaN, or None: none)."""
    if nodata is None:
        return np.zeros(values.shape, bool)
    v = float(nodata)
    if np.isnan(v):
        return np.isnan(values) if values.dtype.kind == "f" else np.zeros(values.shape, bool)
    if values.dtype.kind in "iu":
        info = np.iinfo(values.dtype)
        if v != int(v) or not info.min <= v <= info.max:
            return np.zeros(values.shape, bool)
        return values == values.dtype.type(int(v))
    return values == values.dtype.type(v)


class FillScan:
    """Accumulate a DEM's stored values (whole, or window by window) and judge fills.

    Parameters
    ----------
    n_cells : int
        Cells in the whole raster (sets the sampling stride for ``map``).
    dtype : numpy dtype
        The band's stored type.
    unit_m : float
        Metres per stored unit (scale times the elevation unit), for the gap in metres.
    """

    def __init__(self, n_cells: int, dtype, unit_m: float = 1.0):
        self.dtype = np.dtype(dtype)
        self.unit_m = abs(float(unit_m)) or 1.0
        self.stride = max(1, int(np.ceil(n_cells / SAMPLE_CELLS)))
        self._sentinels = _representable(self.dtype)
        self.counts = {v: 0 for v, _ in self._sentinels}
        self._samples: list[np.ndarray] = []
        self._offset = 0
        self.n_valid = 0
        self.lo = np.inf          # the extreme stored values (exact, every cell)
        self.hi = -np.inf

    def update(self, values: np.ndarray, valid: np.ndarray | None = None):
        """Add a block of stored values; ``valid`` False marks declared nodata (ignored)."""
        flat = np.asarray(values).ravel()
        if valid is not None:
            flat = flat[np.asarray(valid).ravel()]
        if flat.dtype.kind == "f":
            flat = flat[np.isfinite(flat)]
        self.n_valid += flat.size
        if flat.size:
            self.lo = min(self.lo, float(flat.min()))
            self.hi = max(self.hi, float(flat.max()))
        for v, t in self._sentinels:
            self.counts[v] += int(np.count_nonzero(flat == t))
        start = (-self._offset) % self.stride
        self._samples.append(flat[start::self.stride].astype(np.float64))
        self._offset += flat.size

    def verdict(self, path: str, flag: str = "--nodata"):
        """Raise ``InputError`` naming the fill value and how to declare it, if there is one."""
        if not self._samples:
            return
        sample = np.concatenate(self._samples)
        if sample.size == 0:
            return
        for v, n in self.counts.items():
            if n == 0:
                continue
            rest = sample[sample != v]
            if rest.size and not self._far(v, rest, SENTINEL_MIN_GAP_M):
                continue
            raise InputError(f"{path}: {n:,} cells hold {v:g}, a common nodata fill value, not ground "
                             f"({self._range(rest)}): declare it ({flag} {v:g}, or tag the file: "
                             f"gdal_edit.py -a_nodata {v:g} {path})")
        values, counts = np.unique(sample, return_counts=True)
        need = max(PLATEAU_MIN_CELLS, int(np.ceil(PLATEAU_MIN_SHARE * sample.size)))
        for i in np.argsort(counts)[::-1][:8]:
            if counts[i] < need:
                break
            if 2 * counts[i] > sample.size:
                continue        # most of the map: the ground, and the rest its outliers
            v = float(values[i])
            rest = sample[sample != v]
            if self._far(v, rest, PLATEAU_MIN_GAP_M):
                share = 100.0 * counts[i] / sample.size
                raise InputError(f"{path}: {share:.3g} % of the cells hold exactly {v:g}, a flat plateau "
                                 f"far from all other elevations ({self._range(rest)}): a nodata fill, not "
                                 f"ground; declare it ({flag} {v:g}, or tag the file: gdal_edit.py "
                                 f"-a_nodata {v:g} {path})")

    def _far(self, v: float, rest: np.ndarray, min_gap_m: float) -> bool:
        if rest.size == 0:
            return False            # one value everywhere: a flat DEM, not a fill beside ground
        lo, hi = np.percentile(rest, [0.1, 99.9])
        spread = float(hi - lo)
        gap = float(np.min(np.abs(rest - v)))
        return gap > spread and gap * self.unit_m > min_gap_m

    @staticmethod
    def _range(rest: np.ndarray) -> str:
        if rest.size == 0:
            return "every other cell is nodata"
        return f"the other cells hold {float(rest.min()):.6g} to {float(rest.max()):.6g}"


def check_fills(values: np.ndarray, valid: np.ndarray | None, path: str, unit_m: float = 1.0,
                flag: str = "--nodata"):
    """Refuse an in-memory DEM whose stored ``values`` hold an undeclared fill (the rule above)."""
    scan = FillScan(values.size, values.dtype, unit_m)
    scan.update(values, valid)
    scan.verdict(path, flag)
