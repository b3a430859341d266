"""Landing-region maps from orbital DTMs: tiled, out of core, on Dask.

``map_region(path, out_dir, config)`` runs the HDA pipeline of ``lunarhda.pipeline``
(smooth planes, hazard classes, terrain / DTNR / DTNS costs, eq. 14-18) over a DTM of
any size, tile by tile, and ranks the best landing sites of the whole region. No
process ever holds more than a few tiles (and, for the distance pass, one full-width
band of tiles). The result equals the in-memory pipeline on the same DTM
(``run_hda(read_dem(path), config.hda, rng=config.seed)``): slope, roughness, hazard
classes, eligibility, distances and distance costs bit for bit; the integrated cost to
round-off (its eq. 17 weights are sums over the map, added tile by tile).

Grid. lunarhda's orientation throughout (row ``r`` grows with y, ``terrain`` module);
the tiles are ``tile x tile`` cells from the map's first row and column (the last ones
smaller). Windows are read from the GeoTIFF with rasterio and flipped, holding the
values ``io.read_dem`` gives (metres: a foot CRS's cells and the elevation unit
converted, nodata masked, the band's scale and offset applied); outputs are written back
in the input's orientation, CRS and transform, site coordinates in the CRS's units.

Passes (each one a set of independent Dask tasks; each task writes its result to
``out_dir/parts`` atomically before reporting it, so an interrupted run resumes where it
stopped and computes no tile twice):

0. **scan**, per tile: known cells, lowest and highest height (the fast method's height
   reference is the map's mid-range, ``planes.midrange_m``, the same number whether
   computed from tiles or from the map), and the quick-look sample of the DTM. The
   extremes are taken on the file's own values and converted after (the conversion is
   monotonic, rounding included: the same numbers at a third of the cost).
1. **planes**, per tile: the window ``planes.frame_window`` of the tile plus the
   footprint half-width ``hw`` (the footprint test of a cell reads cells ``hw`` away),
   i.e. ``tile_margin + hw`` cells on each side: ``planes.tile_margin`` derives the
   margin from the footprint window, the fast method's outlier rounds, quadrant test
   and consensus blocks; ``fit_planes(..., frame=MapFrame(...))`` then gives the inner
   cells the whole map's bits. On the tile plus ``hw``: ``hazards.hazard_classes``,
   ``hazards.terrain_cost`` and ``designation.eligible_mask`` (unknown is a hazard, the
   whole footprint must be known and inside the map), cropped to the tile. The part
   also keeps, per column, the first and last hazard row of the tile (rocks or
   slants, the map's border ring counting as both, as in
   ``hazards.distance_to_nearest``), and the tile's sum of the terrain cost.
2. **distance**, per band of tiles (full map width): the exact Euclidean distance
   transform is separable. Its column pass only needs, per column, the nearest hazard
   above and below the band: the client gets them from pass 1's first/last rows (a
   running max / min down the tile rows, "sweep down and up"); the row pass needs whole
   rows, which the band has. ``core.distance.squared_distance_strip`` does both
   (Felzenszwalb & Huttenlocher, the kernel of the in-memory transform), so the
   squared distances (integers) are the map's exactly. Stored as uint32 (float64 on
   maps too large for it). Per tile: the sums of the inverse-form DTNR / DTNS costs
   and the largest distance.
3. **reduction**: eq. 16's ``MapCost`` of each map is the sum of the tiles' sums (in
   tile order, so the same for any number of workers); with the linear distance form
   its cost needs the map's largest distance first, and one more pass per band sums
   it. Eq. 17's weights follow (``hazards.weights_from_totals``).
4. **write** and 5. **sites**, at once: one task per raster, heaviest first (each reads
   only the parts it needs), and the sites task as soon as the integrated cost's is done:

   - per raster, ``io.write_cogs`` (the writer of ``designate`` too): a tiled GeoTIFF
     written window by window (uncompressed, beside the parts), averaged (or, for
     classes, nearest) overviews, then one copy into a Cloud-Optimised GeoTIFF (GDAL's
     COG driver, ZSTD with a predictor) through ``io.atomic_output``; the
     integrated cost's task also keeps each tile's best eligible cells (cost, then
     row-major order, as ``designate`` breaks ties) and the quick-look sample;
   - sites: exact greedy non-maximum suppression over the whole region: eligible cells
     in ascending cost, each kept unless within ``min_separation_m`` of a kept one,
     until ``sites`` are kept. The tiles' sorted lists are merged lazily (a tile's list
     is extended from its parts when used up), so the answer is the one the whole map's
     sorted list would give. Each site's slope, roughness and height come from a small
     fit around it (the same ``MapFrame`` fit, hence the map's bits); its distances from
     pass 2. Written as ``sites.gpkg`` (footprint polygons in the input CRS), for an
     Earth CRS ``sites.geojson`` (the same in WGS 84, RFC 7946; ``io.geojson``),
     ``sites.csv`` and ``quicklook.png``.

   ``regionmap.json`` records everything at the end. The final files are written into
   ``out_dir/parts/staged`` and moved into ``out_dir`` when the whole map is done,
   ``regionmap.json`` last: a run that stops (a full disk, SIGTERM) leaves no
   final-looking file, only the parts that ``resume`` continues from.

``out_dir`` is locked against a second run (``io.OutLock``, the lock of ``designate``'s
result sets), checked writable before the work, and a resumed run must find the same
DTM by content (the SHA-256 of the whole file) and the same parameters.

P(safe): ``map_region(..., site_probability=f)`` fills the ``p_safe`` column with
``f(site, patch)`` (``SiteProbability``), ``patch`` a ``Dem`` of the DTM around the site.
Without it the column is empty. On Dask, ``f`` runs in the sites task on a worker: it
must be picklable (checked before anything is written), and what it records on itself
stays in the worker's copy.

Execution: ``workers=0`` runs the tasks one after the other in this process (one thread:
for small maps, debugging and tests); otherwise a Dask ``LocalCluster`` (one
single-threaded worker per core by default; it starts in a thread once the input is
checked, while the first tiles are scanned here) or ``scheduler="tcp://host:port"``. Workers
read the DTM and write the parts and rasters themselves (tiles are not shipped through
the scheduler), so an external cluster's workers must see the same paths: this is
checked before anything is written. Dask starts worker processes with ``spawn``: a
script that calls ``map_region`` must do so under ``if __name__ == "__main__":``.
"""
from __future__ import annotations

import contextlib
import heapq
import json
import math
import os
import shutil
import struct
import sys
import threading
import time
import zipfile
from dataclasses import dataclass, field, replace
from typing import Callable, Protocol

import numpy as np

from ._validate import one_of, positive, positive_int
from .core import distance as _dist
from .designation import eligible_mask
from .hazards import (distance_cost, get_strategy, hazard_classes, integrated_cost,
                      terrain_cost, weights_from_totals)
from .io import (InputError, atomic_output, check_file, nan_to_none, write_json,
                 write_text)
from .io.errors import DiskFullError, file_sha256
from .io.fills import declared_nodata_mask
from .io.writers import OutLock, check_writable, disk_full
from .io.geotiff import COMPRESSIONS, UNIT_1, UNIT_DEG, UNIT_M, RasterBand, heights_m, resolve_z_unit, write_cogs
from .margins import MarginPolicy
from .pipeline import HdaConfig, check_lander_fits
from .planes import MapFrame, PlaneFitConfig, fit_planes, frame_window, midrange_m, tile_margin
from .terrain import Dem

__all__ = ["RegionMapConfig", "RegionMapResult", "Site", "SiteProbability", "map_region",
           "OUTPUTS", "SITE_COLUMNS"]

#: output rasters: name -> (dtype kind, description, unit, overview resampling)
OUTPUTS = {
    "slope_deg": ("float", "slope of the smooth plane (eq. 12), degrees", UNIT_DEG, "average"),
    "roughness_m": ("float", "roughness |Z - Z_s| (eq. 13), metres", UNIT_M, "average"),
    "rocks": ("class", "rock (roughness above R_THR) = 1, clear = 0; unknown = 255 (nodata), "
                       "counted as a rock", "", "nearest"),
    "slants": ("class", "slant (slope above A_THR) = 1, clear = 0; unknown = 255 (nodata), "
                        "counted as a slant", "", "nearest"),
    "eligible": ("mask", "eligible landing cell = 1 (fitted, no rock or slant, the whole "
                         "footprint known and inside the map)", "", "nearest"),
    "cost_terrain": ("float", "terrain cost (eq. 14), 0..1", UNIT_1, "average"),
    "distance_rock_m": ("float", "distance to the nearest rock (eq. 15), metres; the map "
                                 "border counts as a rock", UNIT_M, "average"),
    "distance_slant_m": ("float", "distance to the nearest slant (eq. 15), metres; the map "
                                  "border counts as a slant", UNIT_M, "average"),
    "cost_dtnr": ("float", "distance-to-nearest-rock cost, 0..1", UNIT_1, "average"),
    "cost_dtns": ("float", "distance-to-nearest-slant cost, 0..1", UNIT_1, "average"),
    "cost_integrated": ("float", "integrated cost (eq. 18)", UNIT_1, "average"),
}

#: float rasters compressed without GDAL's predictor (piecewise fields: the distances and
#: their costs are half the size without it; ``io.RasterBand.predictor``)
_NO_PREDICTOR = ("distance_rock_m", "distance_slant_m", "cost_dtnr", "cost_dtns")

#: columns of ``sites.csv`` (and properties of ``sites.gpkg`` / ``sites.geojson``)
SITE_COLUMNS = ("rank", "x", "y", "lon_deg", "lat_deg", "pixel_row", "pixel_col", "z_m",
                "cost", "slope_deg", "roughness_m", "distance_rock_m", "distance_slant_m",
                "p_safe")

_DTYPES = ("float32", "float64")
_CLASS_NODATA = 255
# share of the run each pass takes (16 384^2, 2 workers; for the overall ETA only)
_PHASE_WEIGHTS = {"scan": 0.04, "planes": 0.48, "distance": 0.12, "reduce": 0.01,
                  "write": 0.33, "sites": 0.02}
_PART_VERSION = 1
#: folder of ``out_dir/parts`` holding the final files until the whole map is done
_STAGED = "staged"


def _default_hda() -> HdaConfig:
    # the thesis's maps: tile-consistent margins (one noise floor for the whole map) are not
    # built yet, so a region map refuses an active margin policy; it ranks sites by the
    # thesis's cost, and the lander's P(safe) of a site comes from the ``site_probability``
    # hook (``psafe.LanderSiteProbability``), not from per-tile P(safe) maps
    return HdaConfig(planes=PlaneFitConfig(method="fast"), margin=MarginPolicy("none"), noise="none")


@dataclass(frozen=True)
class RegionMapConfig:
    """Settings of a region map.

    Parameters
    ----------
    hda : HdaConfig
        Footprint, LMedS / fast-plane settings, tolerances, strategy, cost forms (as for
        one frame). Default: the Table 3.1 settings with ``method="fast"``, the method
        made for full-resolution maps, and ``margin="none"`` (a region map has no safety
        margins yet: an active ``HdaConfig.margin`` is refused).
    tile : int
        Tile side, cells (1024: about 250 MB of fast-plane work arrays per worker).
    sites : int
        How many sites to rank.
    min_separation_m : float or None
        Least distance between two ranked sites, m; None = 10 footprints.
    seed : int
        Seed of the LMedS triples (the same key for every tile, as for the whole map).
    dtype : {"float32", "float64"}
        Sample type of the float rasters (the computation is float64 either way).
    compress : {"auto", "zstd", "deflate", "lzw", "none"}
        Lossless compression of the rasters (``io.write_cogs``, the writer of ``designate``
        too). ``"auto"``: ZSTD level 1 with GDAL's predictor (floating point for the float
        maps) for every raster. Measured on a 2048^2 synthetic DTM (2026-12-22,
        ``benchmarks/bench_cog.py``, one process) the 11 rasters take 0.40 of their
        uncompressed size (211 -> 84 MB) for 1.44x the writer's time and 1.25x the write
        pass's (the floating-point predictor only where it pays: ``_NO_PREDICTOR``).
    band : int or None
        Band of a multi-band DTM (one with several bands is refused without it, as by
        ``io.read_dem``: its first band is rarely the elevation).
    z_unit : str or None
        Elevation unit (``io.geotiff.Z_UNITS``) when the file does not say (band unit,
        vertical CRS); default: the horizontal unit, as ``io.read_dem`` assumes.
    nodata : float or None
        A stored value to read as nodata (unknown), beside the file's own nodata. A DTM
        holding an undeclared fill (``io.fills``) is refused before any tile is computed.
    candidates_per_tile : int
        Sorted eligible cells a tile hands to the site ranking at a time.
    keep_parts : bool
        Keep ``out_dir/parts`` (the per-tile intermediates) after a successful run.
    """

    hda: HdaConfig = field(default_factory=_default_hda)
    tile: int = 1024
    sites: int = 10
    min_separation_m: float | None = None
    seed: int = 0
    dtype: str = "float32"
    compress: str = "auto"
    band: int | None = None
    z_unit: str | None = None
    nodata: float | None = None
    candidates_per_tile: int = 4096
    keep_parts: bool = False

    def __post_init__(self):
        if not isinstance(self.hda, HdaConfig):
            raise TypeError(f"hda must be an HdaConfig, got {type(self.hda).__name__}")
        if self.hda.margin.active:
            raise ValueError(f"region maps have no safety margins yet: hda.margin must be 'none', got "
                             f"{self.hda.margin.label!r}")
        if self.hda.needs_psafe:
            raise ValueError(f"region maps rank sites by the integrated cost: strategy {self.hda.strategy!r} "
                             f"and min_psafe ({self.hda.min_psafe}) are not available; score the sites with "
                             "site_probability=psafe.LanderSiteProbability(...)")
        positive_int("tile", self.tile, 8)
        positive_int("sites", self.sites, 1)
        if self.min_separation_m is not None:
            positive("min_separation_m", self.min_separation_m)
        positive_int("seed", self.seed, 0)
        one_of("dtype", self.dtype, _DTYPES)
        one_of("compress", self.compress, COMPRESSIONS)
        if self.band is not None:
            positive_int("band", self.band, 1)
        if self.z_unit is not None:
            from .io.geotiff import z_unit_factor

            z_unit_factor(self.z_unit)
        if self.nodata is not None and not (isinstance(self.nodata, (int, float)) and math.isfinite(self.nodata)):
            raise ValueError(f"nodata must be a finite number or None, got {self.nodata!r}")
        positive_int("candidates_per_tile", self.candidates_per_tile, 16)

    @property
    def separation_m(self) -> float:
        """``min_separation_m``, or 10 footprints."""
        if self.min_separation_m is not None:
            return float(self.min_separation_m)
        return 10.0 * self.hda.footprint.size_m

    def to_record(self) -> dict:
        return {"hda": self.hda.to_record(), "tile": self.tile, "sites": self.sites,
                "min_separation_m": self.separation_m, "seed": self.seed, "dtype": self.dtype,
                "compress": self.compress, "band": self.band, "z_unit": self.z_unit, "nodata": self.nodata,
                "candidates_per_tile": self.candidates_per_tile}


@dataclass(frozen=True)
class Site:
    """One ranked landing site.

    Attributes
    ----------
    rank : int
        1 = best.
    x, y : float
        Cell centre in the input's CRS and its units (metres, or feet for a foot CRS).
    lon_deg, lat_deg : float or None
        The same on the CRS's geographic base, when it has one.
    pixel_row, pixel_col : int
        The cell in the input GeoTIFF's pixel grid.
    z_m : float, m
        Smooth-plane height at the cell (eq. 11), as ``Designation.z_m``.
    cost : float
        Integrated cost (eq. 18).
    slope_deg, roughness_m : float
    distance_rock_m, distance_slant_m : float
        To the nearest rock / slant (the map border counts as both).
    p_safe : float or None
        Probability of a safe landing, from ``site_probability`` when given.
    """

    rank: int
    x: float
    y: float
    lon_deg: float | None
    lat_deg: float | None
    pixel_row: int
    pixel_col: int
    z_m: float
    cost: float
    slope_deg: float
    roughness_m: float
    distance_rock_m: float
    distance_slant_m: float
    p_safe: float | None = None

    def to_record(self) -> dict:
        return {k: getattr(self, k) for k in SITE_COLUMNS}


class SiteProbability(Protocol):
    """Hook for P(safe): ``f(site, patch) -> probability in [0, 1]``.

    ``patch`` is a ``Dem`` of the DTM cells within ``f.patch_radius_m`` of the site (NaN =
    unknown), in lunarhda's orientation and metres, with the map's CRS (``crs_unit_m``).
    """

    patch_radius_m: float

    def __call__(self, site: Site, patch: Dem) -> float: ...


@dataclass(frozen=True)
class RegionMapResult:
    """What ``map_region`` produced.

    Attributes
    ----------
    out_dir : str
    status : {"ok", "no_safe_site"}
    sites : tuple of Site
        Best first; empty when no cell is eligible.
    weights : dict
        Eq. 17 weights ``{"terrain", "dtnr", "dtns"}``.
    shape : (int, int)
    cell_size_m : float
    files : tuple of str
        Output file names in ``out_dir``.
    tiles_computed, tiles_reused : int
        Tiles of the planes pass computed by this call / found done (``resume``).
    timings_s : dict
        Wall time per pass in this call.
    record : dict
        The contents of ``regionmap.json``.
    """

    out_dir: str
    status: str
    sites: tuple
    weights: dict
    shape: tuple
    cell_size_m: float
    files: tuple
    tiles_computed: int
    tiles_reused: int
    timings_s: dict
    record: dict = field(repr=False)


# --------------------------------------------------------------------------- grid

@dataclass(frozen=True)
class _Grid:
    """The map's grid, its tiles, and how lunarhda rows map to the GeoTIFF's pixels."""

    rows: int
    cols: int
    cell_size_m: float   # metres
    tile: int
    flip_rows: bool      # raster row 0 is the largest y (north-up): lunarhda row R-1
    flip_cols: bool      # raster column 0 is the largest x
    transform: tuple     # affine coefficients (a, b, c, d, e, f), CRS units
    crs_wkt: str | None
    nodata: float | None
    unit_m: float        # metres per CRS unit
    band: int            # 1-based band read
    scale: float         # the band's scale and offset, then its unit in metres, as read_dem
    offset: float
    z_unit_m: float
    declared_nodata: float | None = None   # the caller's nodata value (config.nodata)

    @property
    def n_tile_rows(self) -> int:
        return -(-self.rows // self.tile)

    @property
    def n_tile_cols(self) -> int:
        return -(-self.cols // self.tile)

    def tiles(self):
        return [(i, j) for i in range(self.n_tile_rows) for j in range(self.n_tile_cols)]

    def bounds(self, i: int, j: int) -> tuple[int, int, int, int]:
        T = self.tile
        return i * T, min(self.rows, (i + 1) * T), j * T, min(self.cols, (j + 1) * T)

    def window(self, r0: int, r1: int, c0: int, c1: int):
        """The rasterio window of lunarhda cells ``[r0, r1) x [c0, c1)``."""
        from rasterio.windows import Window

        rr0, rr1 = (self.rows - r1, self.rows - r0) if self.flip_rows else (r0, r1)
        cc0, cc1 = (self.cols - c1, self.cols - c0) if self.flip_cols else (c0, c1)
        return Window(cc0, rr0, cc1 - cc0, rr1 - rr0)

    def to_raster(self, a: np.ndarray) -> np.ndarray:
        """lunarhda orientation -> the GeoTIFF's (and back: it is its own inverse)."""
        if self.flip_rows:
            a = a[::-1]
        if self.flip_cols:
            a = a[:, ::-1]
        return a

    def pixel(self, r: int, c: int) -> tuple[int, int]:
        """GeoTIFF (row, col) of lunarhda cell (r, c)."""
        return (self.rows - 1 - r if self.flip_rows else r,
                self.cols - 1 - c if self.flip_cols else c)

    def xy(self, r: int, c: int) -> tuple[float, float]:
        """CRS coordinates of the centre of lunarhda cell (r, c)."""
        a, b, cc, d, e, f = self.transform
        pr, pc = self.pixel(r, c)
        return (a * (pc + 0.5) + b * (pr + 0.5) + cc, d * (pc + 0.5) + e * (pr + 0.5) + f)

    def origin_m(self, r0: int, c0: int) -> tuple[float, float]:
        """``Dem.origin_m`` (metres) of an array whose ``[0, 0]`` is lunarhda cell (r0, c0)."""
        x, y = self.xy(r0, c0)
        return x * self.unit_m, y * self.unit_m

    def dem(self, z: np.ndarray, r0: int, c0: int) -> Dem:
        """A ``Dem`` of values ``z`` whose ``[0, 0]`` is lunarhda cell (r0, c0)."""
        return Dem(z, self.cell_size_m, self.origin_m(r0, c0), self.crs_wkt, self.unit_m)


@dataclass(frozen=True)
class _Context:
    """Everything a task needs (scattered once to the workers)."""

    path: str
    parts: str
    out_dir: str        # where the tasks write the final files: parts/staged (``_commit``)
    grid: _Grid
    config: RegionMapConfig
    z_ref_m: float
    single_thread: bool
    preview_step: int

    @property
    def hw(self) -> int:
        """Footprint half-width, cells."""
        return self.config.hda.footprint.half_width(self.grid.cell_size_m)

    @property
    def footprint_mask(self) -> np.ndarray:
        return self.config.hda.footprint.mask(self.grid.cell_size_m)

    @property
    def d_dtype(self):
        """Squared distances stored exactly: uint32 when they fit."""
        return np.uint32 if _dist.big_distance(self.grid.rows, self.grid.cols) < 2 ** 32 \
            else np.float64


def _env(ctx: _Context):
    """Per-task settings: one numba thread per Dask worker, a bounded GDAL cache."""
    import rasterio

    if ctx.single_thread:
        import numba

        numba.set_num_threads(1)
    return rasterio.Env(GDAL_CACHEMAX=128, GDAL_NUM_THREADS=1)


_OPEN: dict = {}


def _dataset(path: str):
    """The DTM opened once per process (its GDAL block cache then serves neighbouring
    tiles' margins); keyed by size and time too, so a changed file is reopened."""
    import rasterio

    st = os.stat(path)
    key = (path, st.st_size, st.st_mtime_ns)
    if key not in _OPEN:
        for old in [k for k in _OPEN if k[0] == path]:
            _OPEN.pop(old).close()
        _OPEN[key] = rasterio.open(path)
    return _OPEN[key]


def _read_raw(ctx: _Context, src, r0: int, r1: int, c0: int, c1: int):
    """The file's values on lunarhda cells ``[r0, r1) x [c0, c1)`` (its dtype, lunarhda
    orientation: a flipped view) and their validity (bool, or None: every cell the
    file holds a number for is valid).

    A band whose mask is its NaN nodata (or that has none) is read without GDAL's mask:
    GDAL's rule there is "NaN is unknown", which ``_to_metres`` applies anyway.
    """
    import rasterio
    from rasterio.enums import MaskFlags

    g = ctx.grid
    w = g.window(r0, r1, c0, c1)
    flags = src.mask_flag_enums[g.band - 1]
    plain = flags == [MaskFlags.all_valid] or (
        flags == [MaskFlags.nodata] and src.nodata is not None and math.isnan(src.nodata))
    try:
        if plain:
            data, valid = src.read(g.band, window=w), None
        else:
            m = src.read(g.band, window=w, masked=True)
            data, valid = m.data, ~np.ma.getmaskarray(m)
    except rasterio.errors.RasterioIOError as exc:
        # GDAL's own reason is on the exception's cause ("Read failed. See previous ...")
        why = " ".join(str(exc.__cause__ or exc).split())[:200]
        raise InputError(f"{ctx.path}: cannot read rows {r0}-{r1 - 1}, columns {c0}-{c1 - 1} "
                         f"(truncated or corrupt file?): {why}") from None
    if g.declared_nodata is not None:
        keep = ~declared_nodata_mask(data, g.declared_nodata)
        valid = keep if valid is None else valid & keep
    return g.to_raster(data), (None if valid is None else g.to_raster(valid))


def _to_metres(g: _Grid, data: np.ndarray, valid) -> np.ndarray:
    """Heights in metres, NaN = unknown, of the file's values: the very values
    ``io.read_dem`` gives (nodata masked, the band's scale and offset, its unit)."""
    return heights_m(data, valid, g.scale, g.offset, g.z_unit_m)


def _read(ctx: _Context, src, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    """lunarhda cells ``[r0, r1) x [c0, c1)`` in metres, NaN = unknown (``_to_metres``)."""
    return _to_metres(ctx.grid, *_read_raw(ctx, src, r0, r1, c0, c1))


def _save(path: str, **arrays):
    """A part: ``np.savez``'s uncompressed zip of ``.npy`` members, written atomically."""
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


class _Part:
    """A part's arrays, each mapped read-only from the file: ``with _Part(path) as p: p[k]``.

    ``np.load`` reads an ``.npz`` member through ``zipfile``, which copies it and computes
    its CRC-32: 11 % of the write pass's CPU at 16 384^2 (perf), where every raster reads
    gigabytes of parts. ``np.savez`` stores members uncompressed, so each one is an
    ``.npy`` file at a known place in the zip, and NumPy maps it where it lies. The CRC
    guarded against a corrupt part; parts are this run's own files, renamed into place
    when complete, so what is lost is a check against the disk itself. The arrays stay
    valid after the ``with`` (a mapping outlives its file's closing, and its removal).
    """

    def __init__(self, path: str):
        self.path = path
        self._zip = zipfile.ZipFile(path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._zip.close()

    def __getitem__(self, key: str) -> np.ndarray:
        info = self._zip.getinfo(key + ".npy")
        if info.compress_type != zipfile.ZIP_STORED:    # not written by _save: read it plainly
            with self._zip.open(info) as fh:
                return np.lib.format.read_array(fh)
        fh = self._zip.fp
        fh.seek(info.header_offset)
        head = fh.read(30)                              # the member's local file header
        if head[:4] != b"PK\x03\x04":
            raise zipfile.BadZipFile(f"{self.path}: member {key!r} has no local header")
        name_len, extra_len = struct.unpack("<HH", head[26:30])
        fh.seek(info.header_offset + 30 + name_len + extra_len)
        version = np.lib.format.read_magic(fh)
        shape, fortran, dtype = (np.lib.format.read_array_header_1_0(fh) if version == (1, 0)
                                 else np.lib.format.read_array_header_2_0(fh))
        if dtype.hasobject:
            raise zipfile.BadZipFile(f"{self.path}: member {key!r} holds Python objects")
        n = math.prod(shape)
        if n * dtype.itemsize < 2 ** 16:                # small: a copy costs less than a map
            a = np.frombuffer(fh.read(n * dtype.itemsize), dtype=dtype, count=n)
            return a.reshape(shape, order="F" if fortran else "C")
        # a plain ndarray over the mapping (a memmap subclass would leak into results)
        return np.memmap(self.path, dtype=dtype, mode="r", offset=fh.tell(), shape=shape,
                         order="F" if fortran else "C").view(np.ndarray)


def _part(ctx: _Context, kind: str, *idx: int) -> str:
    return os.path.join(ctx.parts, kind + "".join(f"_{i:05d}" for i in idx) + ".npz")


# --------------------------------------------------------------------------- pass 0: scan

def _preview_index(lo: int, hi: int, step: int) -> np.ndarray:
    """Cells of ``[lo, hi)`` on the quick-look lattice (every ``step``-th, centred)."""
    first = lo + (-(lo - step // 2)) % step
    return np.arange(first, hi, step)


def _scan_task(ctx: _Context, i: int, j: int) -> dict:
    """Known cells, lowest and highest height of tile (i, j), and its quick-look sample.

    The extremes are taken on the file's values and converted after: the conversion
    (``_to_metres``) is monotonic, rounding included, so this gives the converted
    tile's extremes exactly, at a third of the cost; where it could overflow the tile is
    converted whole.
    """
    g = ctx.grid
    r0, r1, c0, c1 = g.bounds(i, j)
    with _env(ctx):
        data, valid = _read_raw(ctx, _dataset(ctx.path), r0, r1, c0, c1)
    ok = np.isfinite(data) if data.dtype.kind == "f" else None
    if valid is not None:
        ok = valid if ok is None else ok & valid
    vals = data[ok] if ok is not None else data.ravel()
    n = int(vals.size)
    lo = hi = math.nan
    if n:
        ends = _to_metres(g, np.array([vals.min(), vals.max()], dtype=data.dtype), None)
        if np.isfinite(ends).all():
            lo, hi = float(ends.min()), float(ends.max())
        else:
            z = _to_metres(g, data, valid)
            known = np.isfinite(z)
            n = int(known.sum())
            if n:
                lo, hi = float(z[known].min()), float(z[known].max())
    pr = _preview_index(r0, r1, ctx.preview_step) - r0
    pc = _preview_index(c0, c1, ctx.preview_step) - c0
    sub = np.ix_(pr, pc)
    preview = _to_metres(g, data[sub], None if valid is None else valid[sub])
    out = {"n_known": n, "z_min": lo, "z_max": hi}
    _save(_part(ctx, "scan", i, j), preview=preview, **{k: np.array(v) for k, v in out.items()})
    return out


# --------------------------------------------------------------------------- pass 1: planes

_ROCK, _SLANT, _UNKNOWN, _ELIGIBLE = 1, 2, 4, 8


def _border(grid: _Grid, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    """The map's border ring (a hazard for the distance maps) on cells [r0, r1) x [c0, c1)."""
    b = np.zeros((r1 - r0, c1 - c0), bool)
    if r0 == 0:
        b[0] = True
    if r1 == grid.rows:
        b[-1] = True
    if c0 == 0:
        b[:, 0] = True
    if c1 == grid.cols:
        b[:, -1] = True
    return b


def _first_last(mask: np.ndarray, r0: int) -> tuple[np.ndarray, np.ndarray]:
    """Per column: map row of the first and last True cell (-1: none)."""
    h = mask.shape[0]
    has = mask.any(axis=0)
    first = np.where(has, r0 + np.argmax(mask, axis=0), -1)
    last = np.where(has, r0 + h - 1 - np.argmax(mask[::-1], axis=0), -1)
    return first.astype(np.int64), last.astype(np.int64)


def _fit_window(ctx: _Context, src, r0: int, r1: int, c0: int, c1: int):
    """Smooth planes of cells ``[r0, r1) x [c0, c1)``, as the whole map gives them.

    Returns (SmoothPlanes of the read window, row and column offset of r0, c0 in it).
    """
    g = ctx.grid
    pc = ctx.config.hda.planes
    a0, a1, b0, b1 = frame_window((r0, r1), (c0, c1), (g.rows, g.cols), pc, g.cell_size_m)
    dem = g.dem(_read(ctx, src, a0, a1, b0, b1), a0, b0)
    sp = fit_planes(dem, pc, ctx.config.seed, frame=MapFrame(a0, b0, (g.rows, g.cols), ctx.z_ref_m))
    return sp, r0 - a0, c0 - b0


def _planes_task(ctx: _Context, i: int, j: int) -> dict:
    t_start = time.perf_counter()
    g = ctx.grid
    cfg = ctx.config.hda
    hw = ctx.hw
    r0, r1, c0, c1 = g.bounds(i, j)
    # the footprint test of a cell reads its neighbours hw away: fit those too
    n0, n1, m0, m1 = max(0, r0 - hw), min(g.rows, r1 + hw), max(0, c0 - hw), min(g.cols, c1 + hw)
    with _env(ctx):
        sp, dr, dc = _fit_window(ctx, _dataset(ctx.path), n0, n1, m0, m1)
    win = (slice(dr, dr + n1 - n0), slice(dc, dc + m1 - m0))
    slope = sp.slope_rad[win]
    rough = sp.roughness_m[win]
    rocks, slants, unknown = hazard_classes(slope, rough, cfg.thresholds)
    ok = eligible_mask(sp.fitted[win], rocks, slants, unknown, ctx.footprint_mask,
                       clear_footprint=cfg.clear_footprint)
    t = (slice(r0 - n0, r1 - n0), slice(c0 - m0, c1 - m0))
    slope, rough, rocks, slants, unknown, ok = (a[t] for a in (slope, rough, rocks, slants,
                                                               unknown, ok))
    c_t = terrain_cost(slope, rough, cfg.thresholds, cfg.terrain_form)
    classes = (rocks * _ROCK | slants * _SLANT | unknown * _UNKNOWN | ok * _ELIGIBLE).astype(np.uint8)
    border = _border(g, r0, r1, c0, c1)
    fr, lr = _first_last(rocks | border, r0)
    fs, ls = _first_last(slants | border, r0)
    out = {"sum_terrain": float(np.sum(c_t)), "n_unknown": int(unknown.sum()),
           "n_rock": int((rocks & ~unknown).sum()), "n_slant": int((slants & ~unknown).sum()),
           "n_eligible": int(ok.sum()), "cells_fitted": int(sp.slope_rad.size),
           "task_s": time.perf_counter() - t_start}
    dt = ctx.config.dtype
    _save(_part(ctx, "planes", i, j), slope_deg=np.rad2deg(slope).astype(dt),
          roughness_m=rough.astype(dt), cost_terrain=c_t, classes=classes, first_rock=fr,
          last_rock=lr, first_slant=fs, last_slant=ls,
          **{k: np.array(v) for k, v in out.items()})
    return out


# --------------------------------------------------------------------------- pass 2: distance

def _carries(first: np.ndarray, last: np.ndarray, bounds: list[tuple[int, int]]):
    """Per band of tile rows: rows up to the nearest hazard above it and down to the
    nearest below it, per column (``squared_distance_strip``'s ``up`` / ``down``).

    ``first``, ``last``: (n_bands, cols) map rows of each band's first / last hazard
    (-1 none). Sweeping down keeps the last hazard seen, sweeping up the first.
    """
    n, cols = first.shape
    up = np.zeros((n, cols), np.int64)
    down = np.zeros((n, cols), np.int64)
    seen = np.full(cols, -1, np.int64)
    for b in range(n):
        r0 = bounds[b][0]
        up[b] = np.where(seen >= 0, r0 - seen, 0)
        seen = np.where(last[b] >= 0, last[b], seen)
    seen = np.full(cols, -1, np.int64)
    for b in range(n - 1, -1, -1):
        r1 = bounds[b][1]
        down[b] = np.where(seen >= 0, seen - (r1 - 1), 0)
        seen = np.where(first[b] >= 0, first[b], seen)
    return up, down


def _distance_task(ctx: _Context, i: int, up_r, down_r, up_s, down_s) -> dict:
    g = ctx.grid
    cfg = ctx.config.hda
    r0, r1 = g.bounds(i, 0)[:2]
    cls = np.empty((r1 - r0, g.cols), np.uint8)
    for j in range(g.n_tile_cols):
        c0, c1 = g.bounds(i, j)[2:]
        with _Part(_part(ctx, "planes", i, j)) as p:
            cls[:, c0:c1] = p["classes"]
    border = _border(g, r0, r1, 0, g.cols)
    s = g.cell_size_m
    big = _dist.big_distance(g.rows, g.cols)
    arrays = {}
    sums = {}
    with _env(ctx):
        for key, bit, up, down in (("r", _ROCK, up_r, down_r), ("s", _SLANT, up_s, down_s)):
            D = _dist.squared_distance_strip((cls & bit).astype(bool) | border, up, down, big)
            sums[key] = np.zeros(g.n_tile_cols)
            sums["max_" + key] = np.zeros(g.n_tile_cols)
            for j in range(g.n_tile_cols):
                c0, c1 = g.bounds(i, j)[2:]
                Dt = D[:, c0:c1]
                arrays[f"d{key}_{j}"] = Dt.astype(ctx.d_dtype)
                d = np.sqrt(Dt) * s
                sums["max_" + key][j] = float(d.max())
                if cfg.distance_form == "inverse":
                    sums[key][j] = float(np.sum(distance_cost(d, "inverse", cfg.d0_m)))
            del D
    _save(_part(ctx, "distance", i), **arrays, **{f"sum_{k}": v for k, v in sums.items()})
    return {k: v.tolist() for k, v in sums.items()}


def _distances(ctx: _Context, i: int, j: int, which: str = "rs") -> tuple:
    """Distances (m) to the nearest rock (``"r"``) and / or slant (``"s"``) on tile
    (i, j), from pass 2's part, in the order of ``which``."""
    s = ctx.grid.cell_size_m
    with _Part(_part(ctx, "distance", i)) as p:
        return tuple(np.sqrt(p[f"d{k}_{j}"].astype(np.float64)) * s for k in which)


def _linear_sums_task(ctx: _Context, i: int, dmax_r: float, dmax_s: float) -> dict:
    """Sums of the linear-form distance costs on band i (needs the map's largest distance)."""
    out = {"r": [], "s": []}
    for j in range(ctx.grid.n_tile_cols):
        d_r, d_s = _distances(ctx, i, j)
        out["r"].append(float(np.sum(distance_cost(d_r, "linear", d_max_m=dmax_r))))
        out["s"].append(float(np.sum(distance_cost(d_s, "linear", d_max_m=dmax_s))))
    _save(_part(ctx, "linear", i), sum_r=np.array(out["r"]), sum_s=np.array(out["s"]))
    return out


# --------------------------------------------------------------------------- pass 4: write

@dataclass(frozen=True)
class _Globals:
    """What the write pass needs from the reductions."""

    weights: dict
    d_max_r: float
    d_max_s: float


def _tile_maps(ctx: _Context, gl: _Globals, i: int, j: int, names) -> dict:
    """Output rasters' values on tile (i, j) (lunarhda orientation), each part read once."""
    cfg = ctx.config.hda
    out = {}
    need_planes = any(n in ("slope_deg", "roughness_m", "cost_terrain", "rocks", "slants",
                            "eligible", "cost_integrated") for n in names)
    p = {}
    if need_planes:
        with _Part(_part(ctx, "planes", i, j)) as f:
            for k in ("slope_deg", "roughness_m", "cost_terrain", "classes"):
                if k == "classes" or k in names or (k == "cost_terrain" and "cost_integrated" in names):
                    p[k] = f[k]
    for n in ("slope_deg", "roughness_m", "cost_terrain"):
        if n in names:
            out[n] = p[n]
    for n, bit in (("rocks", _ROCK), ("slants", _SLANT)):
        if n in names:
            v = ((p["classes"] & bit) > 0).astype(np.uint8)
            v[(p["classes"] & _UNKNOWN) > 0] = _CLASS_NODATA
            out[n] = v
    if "eligible" in names:
        out["eligible"] = ((p["classes"] & _ELIGIBLE) > 0).astype(np.uint8)
    # each task reads and converts only the distances its rasters need
    which = "".join(k for k, ns in (("r", ("distance_rock_m", "cost_dtnr")),
                                    ("s", ("distance_slant_m", "cost_dtns")))
                    if "cost_integrated" in names or any(n in names for n in ns))
    if which:
        d = dict(zip(which, _distances(ctx, i, j, which)))
        costs = {}
        for k, dname, cname, d_max in (("r", "distance_rock_m", "dtnr", gl.d_max_r),
                                       ("s", "distance_slant_m", "dtns", gl.d_max_s)):
            if k not in d:
                continue
            if dname in names:
                out[dname] = d[k]
            costs[cname] = distance_cost(d[k], cfg.distance_form, cfg.d0_m, d_max_m=d_max)
            if f"cost_{cname}" in names:
                out[f"cost_{cname}"] = costs[cname]
        if "cost_integrated" in names:
            costs["terrain"] = p["cost_terrain"]
            strat = get_strategy(cfg.strategy)
            out["cost_integrated"] = integrated_cost({k: costs[k] for k in strat.maps}, gl.weights)
    return out


def _write_task(ctx: _Context, gl: _Globals, names: tuple) -> dict:
    """Write output rasters as COGs from one pass over the tiles (and, with the
    integrated cost, the site candidates and its quick-look sample): ``io.write_cogs``,
    the one raster writer, staging beside the parts."""
    from rasterio.transform import Affine

    g = ctx.grid
    stats = {n: {"min": math.inf, "max": -math.inf} for n in names}
    cands = {} if "cost_integrated" in names else None
    paths = {os.path.join(ctx.out_dir, f"{n}.tif"): n for n in names}
    bands = {}
    for path, name in paths.items():
        kind, desc, unit, resampling = OUTPUTS[name]
        bands[path] = RasterBand(desc, unit, ctx.config.dtype if kind == "float" else "uint8",
                                 _CLASS_NODATA if kind == "class" else None, resampling,
                                 (("lunarhda_map", name), ("lunarhda_strategy", ctx.config.hda.strategy)),
                                 name not in _NO_PREDICTOR)

    def blocks():
        for i, j in g.tiles():
            r0, r1, c0, c1 = g.bounds(i, j)
            vals = _tile_maps(ctx, gl, i, j, names)
            for name, v in vals.items():
                if OUTPUTS[name][0] == "float" and np.isfinite(v).any():
                    stats[name]["min"] = min(stats[name]["min"], float(np.nanmin(v)))
                    stats[name]["max"] = max(stats[name]["max"], float(np.nanmax(v)))
            yield g.window(r0, r1, c0, c1), {path: g.to_raster(vals[name]) for path, name in paths.items()}
            if cands is not None:
                v = vals["cost_integrated"]
                cands[(i, j)] = _tile_candidates(ctx, i, j, v, 0)
                cands[("preview", i, j)] = v[np.ix_(_preview_index(r0, r1, ctx.preview_step) - r0,
                                                    _preview_index(c0, c1, ctx.preview_step) - c0)]

    with _env(ctx):
        write_cogs(bands, (g.rows, g.cols), g.crs_wkt, Affine(*g.transform), blocks(),
                   compress=ctx.config.compress, staging_dir=ctx.parts)
        if cands is not None:
            _save_candidates(ctx, cands)
    return {n: {k: (v if math.isfinite(v) else None) for k, v in st.items()}
            for n, st in stats.items()}


def _write_order(names: list[str]) -> list[str]:
    """Rasters heaviest first (a float raster costs about four class rasters; the
    integrated cost reads every part), so that the last task to start is a light one."""
    cost = {n: (1.0 if OUTPUTS[n][0] == "float" else 0.25) + (0.5 if n == "cost_integrated" else 0.0)
            for n in names}
    return sorted(names, key=lambda n: (-cost[n], list(OUTPUTS).index(n)))


# --------------------------------------------------------------------------- pass 5: sites

def _tile_candidates(ctx: _Context, i: int, j: int, integrated: np.ndarray, start: int):
    """Eligible cells of tile (i, j) ranked ``start ..`` (cost, then map row-major index).

    Returns (costs float64, map cell indices int64, total eligible in the tile).
    """
    g = ctx.grid
    r0, r1, c0, c1 = g.bounds(i, j)
    with _Part(_part(ctx, "planes", i, j)) as p:
        ok = (p["classes"] & _ELIGIBLE) > 0
    rr, cc = np.nonzero(ok)
    cost = integrated[rr, cc].astype(np.float64)
    idx = (rr + r0).astype(np.int64) * g.cols + (cc + c0)
    k = min(cost.size, start + ctx.config.candidates_per_tile)
    if 0 < k < cost.size:
        # only the k best need sorting (all cells tied with the k-th included)
        keep = cost <= np.partition(cost, k - 1)[k - 1]
        cost, idx = cost[keep], idx[keep]
    order = np.lexsort((idx, cost))[start:k]
    return cost[order], idx[order], int(ok.sum())


def _save_candidates(ctx: _Context, cands: dict):
    arrays = {}
    for key, v in cands.items():
        if key[0] == "preview":
            arrays[f"preview_{key[1]}_{key[2]}"] = v
        else:
            arrays[f"cost_{key[0]}_{key[1]}"] = v[0]
            arrays[f"idx_{key[0]}_{key[1]}"] = v[1]
            arrays[f"n_{key[0]}_{key[1]}"] = np.array(v[2])
    _save(os.path.join(ctx.parts, "candidates.npz"), **arrays)


def _candidate_stream(ctx: _Context, gl: _Globals, i: int, j: int, cost, idx, n_total):
    """A tile's eligible cells in ranking order, extended from its parts when used up."""
    start = 0
    while True:
        for k in range(len(cost)):
            yield (float(cost[k]), int(idx[k]))
        start += len(cost)
        if start >= n_total or len(cost) == 0:
            return
        cost, idx, _ = _tile_candidates(
            ctx, i, j, _tile_maps(ctx, gl, i, j, ("cost_integrated",))["cost_integrated"], start)


def _rank_sites(ctx: _Context, gl: _Globals) -> list[tuple[float, int]]:
    """Greedy non-maximum suppression over the region (module docstring, pass 5)."""
    g = ctx.grid
    streams = []
    with _Part(os.path.join(ctx.parts, "candidates.npz")) as p:
        for i, j in g.tiles():
            n = int(p[f"n_{i}_{j}"])
            if n:
                streams.append(_candidate_stream(ctx, gl, i, j, p[f"cost_{i}_{j}"],
                                                 p[f"idx_{i}_{j}"], n))
    sep2 = (ctx.config.separation_m / g.cell_size_m) ** 2
    kept: list[tuple[float, int]] = []
    kr = np.empty(0)
    kc = np.empty(0)
    for cost, idx in heapq.merge(*streams):
        r, c = divmod(idx, g.cols)
        if kr.size and np.min((kr - r) ** 2 + (kc - c) ** 2) < sep2:
            continue
        kept.append((cost, idx))
        kr = np.append(kr, r)
        kc = np.append(kc, c)
        if len(kept) == ctx.config.sites:
            break
    return kept


def _to_lonlat(crs_wkt: str | None):
    """``f(x, y) -> (lon, lat)`` on the CRS's own geographic base (its body's), or None."""
    if not crs_wkt:
        return None
    import pyproj

    crs = pyproj.CRS.from_wkt(crs_wkt)
    geo = crs.geodetic_crs
    if geo is None:
        return None
    tr = pyproj.Transformer.from_crs(crs, geo, always_xy=True)
    return lambda x, y: tuple(float(v) for v in tr.transform(x, y))


def _describe_sites(ctx: _Context, ranked, site_probability) -> list[Site]:
    """Slope, roughness, height (a small fit at each site) and distances of ranked cells."""
    g = ctx.grid
    lonlat = _to_lonlat(g.crs_wkt)
    out = []
    src = _dataset(ctx.path)
    with _env(ctx):
        for rank, (cost, idx) in enumerate(ranked, start=1):
            r, c = divmod(idx, g.cols)
            sp, dr, dc = _fit_window(ctx, src, r, r + 1, c, c + 1)
            i, j = r // g.tile, c // g.tile
            d_r, d_s = _distances(ctx, i, j)
            tr, tc = r - i * g.tile, c - j * g.tile
            x, y = g.xy(r, c)
            lon, lat = lonlat(x, y) if lonlat is not None else (None, None)
            pr, pcol = g.pixel(r, c)
            site = Site(rank, float(x), float(y), lon, lat, int(pr), int(pcol),
                        float(sp.z_smooth_m[dr, dc]), float(cost),
                        float(np.rad2deg(sp.slope_rad[dr, dc])), float(sp.roughness_m[dr, dc]),
                        float(d_r[tr, tc]), float(d_s[tr, tc]))
            if site_probability is not None:
                rad = int(math.ceil(site_probability.patch_radius_m / g.cell_size_m))
                a0, a1 = max(0, r - rad), min(g.rows, r + rad + 1)
                b0, b1 = max(0, c - rad), min(g.cols, c + rad + 1)
                patch = g.dem(_read(ctx, src, a0, a1, b0, b1), a0, b0)
                p = float(site_probability(site, patch))
                if not 0.0 <= p <= 1.0:
                    raise ValueError(f"site_probability must return a probability in [0, 1], "
                                     f"got {p!r} at site {rank}")
                site = replace(site, p_safe=p)
            out.append(site)
    return out


def _write_sites(ctx: _Context, sites: list[Site], out_dir: str) -> tuple[list[str], list[str]]:
    """``sites.gpkg`` (footprints in the input's CRS and units), ``sites.geojson`` (the same
    in WGS 84, for an Earth CRS: ``io.geojson.write_vectors``) and ``sites.csv``.

    Returns the vector files written and the warnings (no pyogrio: no GeoPackage)."""
    from .io.geojson import footprint_ring, write_vectors

    fp = ctx.config.hda.footprint
    half = fp.radius_m / ctx.grid.unit_m
    feats = [{"type": "Feature",
              "geometry": {"type": "Polygon",
                           "coordinates": [footprint_ring(s.x, s.y, half, fp.shape)]},
              "properties": nan_to_none(s.to_record())} for s in sites]
    files, warns = write_vectors(out_dir, "sites", feats, ctx.grid.crs_wkt,
                                 local_frame="the DTM's own coordinates (no CRS), metres",
                                 name="lunarhda landing sites")
    lines = [",".join(SITE_COLUMNS)]
    for s in sites:
        rec = s.to_record()
        lines.append(",".join("" if rec[k] is None else (f"{rec[k]:.10g}" if isinstance(rec[k], float)
                                                         else str(rec[k])) for k in SITE_COLUMNS))
    write_text(os.path.join(out_dir, "sites.csv"), "\n".join(lines) + "\n")
    return files, warns


def _quicklook(ctx: _Context, sites: list[Site], out_dir: str, title: str):
    from .plotting import plot_region_sites

    g = ctx.grid
    pr = _preview_index(0, g.rows, ctx.preview_step)
    pc = _preview_index(0, g.cols, ctx.preview_step)
    z = np.full((pr.size, pc.size), np.nan)
    cost = np.full_like(z, np.nan)
    with _Part(os.path.join(ctx.parts, "candidates.npz")) as cand:
        for i, j in g.tiles():
            r0, r1, c0, c1 = g.bounds(i, j)
            rs = np.searchsorted(pr, [r0, r1])
            cs = np.searchsorted(pc, [c0, c1])
            with _Part(_part(ctx, "scan", i, j)) as p:
                z[rs[0]:rs[1], cs[0]:cs[1]] = p["preview"]
            cost[rs[0]:rs[1], cs[0]:cs[1]] = cand[f"preview_{i}_{j}"]
    a, _, c, _, e, f = g.transform
    xs = (c, c + a * g.cols)
    ys = (f, f + e * g.rows)
    # the preview's rows grow with y and its columns with x (lunarhda's orientation)
    plot_region_sites(os.path.join(out_dir, "quicklook.png"), z, cost,
                      (min(xs), max(xs), min(ys), max(ys)),
                      [(si.rank, si.x, si.y) for si in sites],
                      spacing_m=g.cell_size_m * ctx.preview_step, title=title)


def _sites_task(ctx: _Context, gl: _Globals, site_probability, name: str) -> dict:
    """Pass 5 as one task (it runs beside the raster writes): rank, describe, write
    ``sites.gpkg`` (and, for an Earth CRS, ``sites.geojson``), ``sites.csv`` and
    ``quicklook.png``."""
    t0 = time.perf_counter()
    with _env(ctx):
        ranked = _rank_sites(ctx, gl)
    sites = _describe_sites(ctx, ranked, site_probability)
    vectors, warns = _write_sites(ctx, sites, ctx.out_dir)
    head = (f"{len(sites)} sites, best cost {sites[0].cost:.3f}" if sites else "NO SAFE SITE")
    _quicklook(ctx, sites, ctx.out_dir, f"{name}: {head}")
    return {"sites": sites, "vectors": vectors, "warnings": warns, "task_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------- execution

class _Runner:
    """Runs tasks in this process (``workers=0``) or on a Dask cluster
    (``cluster.dask_client``: a LocalCluster, or ``scheduler`` probed with a timeout).

    A LocalCluster starts in a background thread (its worker processes take seconds to
    import what they need) while this process gets on with the first pass itself
    (``run_while_starting``); an external scheduler is connected to and probed at once,
    before anything is written.
    """

    def __init__(self, workers, scheduler, timeout_s: float = 20.0, *, probe=None):
        self.client = None
        self._stack = contextlib.ExitStack()
        self._thread = None
        self._error = None
        self._probe_args = probe
        self.failed_to_start = False
        if scheduler is None and workers == 0:
            return
        from .cluster import child_processes, dask_client
        from .io.errors import require

        require("distributed", "campaign", "running on Dask")
        self._before = child_processes()

        def start():
            try:
                self.client = self._stack.enter_context(
                    dask_client(workers=workers, scheduler=scheduler, timeout_s=timeout_s))
                if scheduler is not None:
                    try:
                        self.client.wait_for_workers(1, timeout=timeout_s)
                    except (OSError, TimeoutError):
                        raise InputError(f"--scheduler {scheduler}: the cluster has no worker "
                                         f"(waited {timeout_s:g} s)") from None
                if self._probe_args is not None:
                    self.probe(*self._probe_args)
            except BaseException as exc:
                self._error = exc

        if scheduler is None:
            self._thread = threading.Thread(target=start, name="lunarhda-cluster-start",
                                            daemon=True)
            self._thread.start()
            return
        start()
        self._raise()

    def _raise(self):
        if self._error is not None:
            err, self._error = self._error, None
            self.failed_to_start = True
            self.close()
            raise err

    @property
    def ready(self) -> bool:
        """The cluster is up (or failed to start: ``wait`` raises)."""
        return self._thread is None or not self._thread.is_alive()

    def wait(self):
        """Wait for the background start; raise what it raised."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._raise()

    @property
    def dask(self) -> bool:
        self.wait()
        return self.client is not None

    @property
    def n_workers(self) -> int:
        if not self.dask:
            return 1
        return max(1, len(self.client.scheduler_info(n_workers=-1)["workers"]))

    def probe(self, path: str, out_parent: str):
        """Check that every worker can read the DTM and write beside ``--out``."""
        if self.client is None:
            return
        res = self.client.run(_probe, path, out_parent)
        for worker, (problem, _) in res.items():
            if problem:
                raise InputError(f"Dask worker {worker}: {problem} (workers must see the "
                                 "DTM and the output directory at the same paths)")
        from .cluster import MALLOC_ENV

        slow = {w: env for w, (_, env) in res.items() if _malloc_slowdown(env)}
        if slow:
            env = next(iter(slow.values()))
            now = " ".join(f"{k}={v}" for k, v in env.items()) or "neither set"
            sys.stderr.write(
                f"lunarhda map: warning: {len(slow)} Dask worker(s) run with {now}: large "
                "arrays then page-fault afresh in every task and the fits run about "
                f"{_malloc_slowdown(env)} slower; start the workers with "
                + " ".join(f"{k}={v}" for k, v in MALLOC_ENV.items())
                + " (dask config distributed.nanny.pre-spawn-environ)\n")

    def scatter(self, obj):
        if not self.dask:
            return obj
        return self.client.scatter(obj, broadcast=True)

    def run(self, fn, ctx, items, on_done, per_task: int = 1):
        """``fn(ctx, *item)`` for each item; ``on_done(item, result)`` as each finishes.

        ``per_task`` items go to one Dask task (small tiles: a task costs tens of ms);
        each item still writes its own part, so resuming is per item.
        """
        if not items:
            return
        if not self.dask:
            for it in items:
                on_done(it, fn(ctx, *it))
            return
        from dask.distributed import as_completed

        k = max(1, min(per_task, -(-len(items) // (4 * self.n_workers))))
        batches = [tuple(items[i:i + k]) for i in range(0, len(items), k)]
        futs = {self.client.submit(_batch, fn, ctx, b, pure=False, retries=2): b for b in batches}
        try:
            for fut in as_completed(futs):
                for it, res in zip(futs[fut], fut.result()):
                    on_done(it, res)
        finally:
            for fut in futs:
                fut.cancel()

    def run_while_starting(self, fn, ctx, items, on_done, per_task: int = 1):
        """``run``, this process taking items itself until the cluster is up."""
        items = list(items)
        while items and not self.ready:
            it = items.pop(0)
            on_done(it, fn(ctx, *it))
        self.run(fn, ctx, items, on_done, per_task)

    def run_jobs(self, jobs, on_done):
        """Different tasks at once: ``jobs`` = [(key, fn, args, after)] in priority order
        (the first starts first), ``after`` the key of an earlier job that must finish
        first, or None; ``on_done(key, result)`` as each finishes.

        A job with ``after`` is submitted when that job is done (not handed to Dask as a
        dependency: Dask would queue it on the worker that holds the dependency, behind
        whatever that worker already has, while the other worker may run dry).
        """
        if not self.dask:
            for key, fn, args, _ in jobs:
                on_done(key, fn(*args))
            return
        from dask.distributed import as_completed

        keys = {job[0] for job in jobs}
        waiting: dict = {}
        futs = {}

        def submit(k, key, fn, args):
            fut = self.client.submit(fn, *args, pure=False, retries=2, priority=len(jobs) - k)
            futs[fut] = key
            return fut

        first = []
        for k, (key, fn, args, after) in enumerate(jobs):
            if after is not None and after in keys:
                waiting.setdefault(after, []).append((k, key, fn, args))
            else:
                first.append(submit(k, key, fn, args))
        try:
            ac = as_completed(first)
            for fut in ac:
                key = futs[fut]
                on_done(key, fut.result())
                for job in waiting.pop(key, []):
                    ac.add(submit(*job))
        finally:
            for fut in futs:
                fut.cancel()

    def close(self, interrupted: bool = False):
        """Stop the cluster (idempotent).

        While it is still starting: on Ctrl-C (``interrupted``) kill the processes it has
        started, at once, and leave the thread (a daemon) to fail; on any other error
        (a bad tile found by the scan) wait for the start to end and close what it made:
        killed mid-way, the start may still spawn a worker, which would outlive us and
        log heartbeat errors.
        """
        if self._thread is not None and self._thread.is_alive():
            from .cluster import child_processes, kill_processes, quiet_dask

            quiet_dask()
            if interrupted:
                kill_processes(child_processes() - self._before)
                self._thread.join(timeout=0.5)
                self._thread = None
                return
            self._thread.join()
            self._thread = None
        self.client = None
        self._stack.close()


def _batch(fn, ctx, items) -> list:
    return [fn(ctx, *it) for it in items]


def _malloc_slowdown(env: dict) -> str | None:
    """How much slower the fits run in a worker with these malloc variables than with
    ``cluster.MALLOC_ENV`` (measured), or None where they reuse memory as ours do."""
    from .cluster import MALLOC_ENV

    def num(k):
        v = env.get(k, "")
        return int(v) if v.isdigit() else None

    mmap, trim = num("MALLOC_MMAP_THRESHOLD_"), num("MALLOC_TRIM_THRESHOLD_")
    if trim is not None and trim < int(MALLOC_ENV["MALLOC_MMAP_THRESHOLD_"]):
        return "2x"       # Dask's default (64 KiB): every large array a fresh mapping
    if mmap is None or trim is None or mmap < int(MALLOC_ENV["MALLOC_MMAP_THRESHOLD_"]) \
            or trim < int(MALLOC_ENV["MALLOC_TRIM_THRESHOLD_"]):
        return "1.2x"     # glibc's dynamic thresholds give most of a tile's arrays back
    return None


def _probe(path: str, out_parent: str) -> tuple[str, dict]:
    """On a worker: (problem, its malloc settings of ``cluster.MALLOC_ENV``'s names);
    problem '' if the DTM is readable and the output directory's parent writable."""
    from .cluster import MALLOC_ENV

    env = {k: os.environ[k] for k in MALLOC_ENV if k in os.environ}
    if not os.access(path, os.R_OK):
        return f"cannot read {path}", env
    if not os.access(out_parent, os.W_OK):
        return f"cannot write in {out_parent}", env
    return "", env


class _Progress:
    """Progress on stderr: the pass, its units, and an ETA for the whole run.

    The ETA extrapolates this call's rate over the work left, each pass weighing its
    typical share of a run (``_PHASE_WEIGHTS``); time this process spent compiling numba
    kernels (a cold cache, ``core._jit.CompileWatch``) is left out of the rate.
    """

    def __init__(self, enabled: bool):
        from .core._jit import compile_watch

        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.watch = compile_watch()
        self.compiled0 = self.watch.seconds()
        self.phases: dict[str, list[int]] = {}
        self.gained = 0.0
        self.last: dict[str, int] = {}

    def add(self, phase: str, total: int, done: int):
        self.phases[phase] = [total, done]

    def _left(self) -> float:
        left = 0.0
        for p, w in _PHASE_WEIGHTS.items():
            if p not in self.phases:
                left += w
            else:
                total, done = self.phases[p]
                left += w * (1.0 - done / total) if total else 0.0
        return left

    def step(self, phase: str, unit: str):
        total = self.phases[phase][0]
        self.phases[phase][1] += 1
        done = self.phases[phase][1]
        self.gained += _PHASE_WEIGHTS[phase] / total
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        work = max(el - (self.watch.seconds() - self.compiled0), 1e-3)
        eta = work * self._left() / self.gained if self.gained > 0 else float("inf")
        width = 24
        fill = int(width * done / total)
        line = (f"lunarhda map {phase:<8} [{'#' * fill}{'.' * (width - fill)}] {done}/{total} "
                f"{unit}  elapsed {el:6.0f} s  ETA {eta:6.0f} s")
        tenth = int(10 * done / total)
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if done == total else ""))
            sys.stderr.flush()
        elif self.last.get(phase) != tenth or done == total:
            self.last[phase] = tenth
            sys.stderr.write(line + "\n")


# --------------------------------------------------------------------------- validation

def _scan_fills(path: str, grid: _Grid):
    """Refuse a DTM with an undeclared nodata fill or implausible elevations, before any
    tile: the rule of ``io.read_dem`` (``io.fills``), applied window by window over the
    whole file (sentinel counts and extremes exact; the plateau test on a sample)."""
    from rasterio.windows import Window

    from .io.fills import FillScan, check_known
    from .io.registry import check_elevations

    import rasterio

    band = grid.band
    step = max(1, min(grid.rows, (1 << 24) // max(grid.cols, 1)))
    with rasterio.open(path) as src:
        scan = FillScan(grid.rows * grid.cols, src.dtypes[band - 1], grid.scale * grid.z_unit_m)
        for r0 in range(0, grid.rows, step):
            w = Window(0, r0, grid.cols, min(step, grid.rows - r0))
            try:
                m = src.read(band, window=w, masked=True)
            except Exception as exc:  # rasterio's IO errors: name the rows, as the tiles do
                why = " ".join(str(getattr(exc, "__cause__", None) or exc).split())[:200]
                raise InputError(f"{path}: cannot read rows {r0}-{r0 + w.height - 1} (truncated or corrupt "
                                 f"file?): {why}") from None
            data, valid = m.data, ~np.ma.getmaskarray(m)
            if grid.declared_nodata is not None:
                valid &= ~declared_nodata_mask(data, grid.declared_nodata)
            scan.update(data, valid)
    check_known(scan.n_valid, grid.rows * grid.cols, path)
    scan.verdict(path)
    if scan.n_valid:
        with np.errstate(over="ignore", invalid="ignore"):   # a value its scale overflows is unknown
            ext = max([e for v in (scan.lo, scan.hi)
                       if math.isfinite(e := abs(v * grid.scale + grid.offset) * grid.z_unit_m)], default=0.0)
        check_elevations(ext, path)


def _open_input(path, config: RegionMapConfig) -> tuple[_Grid, dict]:
    """Open and check the DTM; returns its grid and a fingerprint for ``resume`` (all but
    its content hash, which ``map_region`` adds: ``io.errors.file_sha256``).

    The rules are ``io.read_dem``'s (``io.geotiff.read_dem_file``), so that the tiles
    hold the values the in-memory pipeline reads: a north-up grid of square pixels, a
    projected CRS (its unit converted to metres) or none (metres assumed), nodata =
    unknown, the band's scale and offset, the elevation unit from the band, the
    vertical CRS, ``config.z_unit`` or the horizontal unit; a multi-band file needs
    ``config.band``. A raster without a geotransform is refused: a region map needs
    to know where its cells are.
    """
    import warnings

    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    from .io.crs import crs_info

    path = check_file(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            src = rasterio.open(path)
    except rasterio.errors.RasterioError as exc:
        raise InputError(f"{path}: not a raster GDAL can read ({' '.join(str(exc).split())[:200]})") from None
    with src:
        if src.count < 1:
            raise InputError(f"{path}: the raster has no band")
        if config.band is None and src.count > 1:
            names = [d or "?" for d in src.descriptions]
            raise InputError(f"{path} has {src.count} bands ({', '.join(names)}): a DTM has one; "
                             "choose the elevation band (--band N)")
        b = 1 if config.band is None else config.band
        if b > src.count:
            raise InputError(f"{path}: band {b} asked, the file has {src.count}")
        dt = np.dtype(src.dtypes[b - 1])
        if dt.kind not in "fiu":
            raise InputError(f"{path}: band {b} must hold numbers, got {dt}")
        t = src.transform
        if t.is_identity:
            raise InputError(f"{path} has no geotransform: a region map needs to know where its "
                             "cells are and how big they are (georeference it first, gdal_translate -a_ullr)")
        if t.b != 0 or t.d != 0:
            raise InputError(f"{path}: rotated GeoTIFF transforms are not supported ({t})")
        if not np.isclose(abs(t.a), abs(t.e), rtol=1e-6) or t.a == 0:
            raise InputError(f"{path}: pixels must be square, got {abs(t.a)} x {abs(t.e)}")
        info = crs_info(src.crs, path) if src.crs is not None else None
        source = {"path": os.path.abspath(path), "format": "raster", "band": b}
        unit_text = (src.units[b - 1] or "") if src.units else ""
        z_unit_m = resolve_z_unit(path, info, unit_text, config.z_unit, source)
        unit_m = info.unit_m if info is not None else 1.0
        rows, cols = src.height, src.width
        s = abs(t.a) * unit_m
        hw = config.hda.footprint.half_width(s)
        if min(rows, cols) < 2 * hw + 1:
            raise InputError(f"{path}: {rows} x {cols} cells at {s:g} m cannot hold the "
                             f"{config.hda.footprint.size_m:g} m footprint ({2 * hw + 1} cells across)")
        scale = float(src.scales[b - 1]) if src.scales else 1.0
        offset = float(src.offsets[b - 1]) if src.offsets else 0.0
        grid = _Grid(rows, cols, float(s), config.tile, t.e < 0, t.a < 0,
                     (t.a, t.b, t.c, t.d, t.e, t.f), info.wkt if info is not None else None,
                     None if src.nodata is None else float(src.nodata), unit_m, b, scale, offset,
                     z_unit_m, config.nodata)
        # the content hash ("sha256") is added by map_region once it holds --out's lock
        finger = {"path": os.path.abspath(path), "size": os.stat(path).st_size,
                  "shape": [rows, cols], "transform": list(grid.transform), "crs": grid.crs_wkt,
                  "band": b, "dtype": str(dt), "scale": scale, "offset": offset,
                  "unit_m": unit_m, "z_unit_m": z_unit_m,
                  "z_unit_source": source.get("z_unit_source"),
                  "nodata": grid.nodata if grid.nodata is None or math.isfinite(grid.nodata)
                  else repr(grid.nodata)}
        warns = source.get("warnings", [])
        # an assumed elevation unit (issue 26): said once the map is made (map_region's record)
        finger["notes"] = list(source.get("notes", []))
    for w in warns:
        sys.stderr.write(f"lunarhda map: warning: {w}\n")
    return grid, finger


def _estimate_bytes(grid: _Grid, config: RegionMapConfig, d_bytes: int) -> int:
    """Disk the run needs at its peak: parts, outputs, and (at worst, one writer task)
    every raster's uncompressed staging copy at once."""
    n = grid.rows * grid.cols
    f = np.dtype(config.dtype).itemsize
    n_float = sum(1 for v in OUTPUTS.values() if v[0] == "float")
    per_raster = n_float * f + (len(OUTPUTS) - n_float)
    parts = n * (2 * f + 8 + 1 + 2 * d_bytes)
    return int(1.1 * (parts + 2 * n * per_raster))


def _check_out_dir(out_dir: str, resume: bool, record: dict) -> str:
    """'new', 'resume' or 'done'; raises on anything else (before writing anything).

    A resumed map must come from the same DTM, by content (``record["input"]["sha256"]``,
    the hash of the whole file: a DTM rewritten in place with the same size and time
    stamp is another DTM), and the same parameters; the refusal names what changed.
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"--out must be a directory, got an existing file: {out_dir}")
    final = os.path.join(out_dir, "regionmap.json")
    manifest = os.path.join(out_dir, "parts", "manifest.json")
    for path, state in ((final, "done"), (manifest, "resume")):
        if os.path.exists(path):
            with open(path) as fh:
                old = json.load(fh)
            if not resume:
                raise InputError(f"{out_dir} already holds a region map; use --resume or another --out")
            fix = f"choose another --out (or delete {out_dir} to start again)"
            was, now = old.get("input") or {}, record["input"]
            if "sha256" not in was:
                raise InputError(f"--resume: the region map in {out_dir} records no content hash of its DTM "
                                 "(made by an older lunarhda), so a DTM changed in place cannot be told from "
                                 f"the same one; {fix}")
            changed = [k for k in sorted(set(was) | set(now)) if was.get(k) != now.get(k)]
            if changed:
                shown = "; ".join(f"{k}: {_short(was.get(k))} then, {_short(now.get(k))} now"
                                  for k in changed[:3])
                what = "changed in place since the map was started" if was.get("path") == now.get("path") \
                    else "is another file"
                raise InputError(f"--resume: the DTM {now['path']} {what} ({shown}): its tiles in {out_dir} "
                                 f"would be mixed with the new ones; {fix}")
            if old.get("config") != record["config"]:
                raise InputError(f"--resume: the region map in {out_dir} was made with other parameters")
            return state
    if os.path.isdir(out_dir) and os.listdir(out_dir):
        raise InputError(f"--out {out_dir} exists and is not empty (and holds no region map)")
    if resume:
        raise InputError(f"--resume: {out_dir} holds no region map to resume")
    return "new"


def _short(v) -> str:
    text = "none" if v is None else str(v)
    return text if len(text) <= 24 else text[:12] + "..."


# --------------------------------------------------------------------------- driver

def map_region(path, out_dir, config: RegionMapConfig | None = None, *, workers=None, scheduler=None,
               resume=False, progress=True, site_probability=None, timeout_s=20.0,
               before_workers=None) -> RegionMapResult:
    """Hazard maps, costs and ranked landing sites of a whole DTM, tile by tile.

    Parameters
    ----------
    path : str
        DTM raster (GeoTIFF / COG, or anything GDAL reads): square pixels in metres, a
        projected CRS (or none), nodata = unknown.
    out_dir : str
        Receives the COGs of ``OUTPUTS``, ``sites.gpkg`` (and ``sites.geojson`` for an
        Earth CRS), ``sites.csv``,
        ``quicklook.png`` and ``regionmap.json``; intermediates in ``out_dir/parts``
        (removed at the end unless ``config.keep_parts``). Must not exist (missing
        folders above it are made), be empty, or hold a region map (with ``resume``).
    config : RegionMapConfig or None (None: the defaults, ``RegionMapConfig()``)
    workers : int or None
        0 = in this process; None = one Dask worker per core; ignored with ``scheduler``.
    scheduler : str or None
        Address of a running Dask scheduler (its workers must see ``path`` and
        ``out_dir``).
    resume : bool
        Continue an interrupted run with the same DTM and configuration (or return a
        finished one).
    progress : bool
        Progress and ETA on stderr.
    site_probability : SiteProbability or None
        P(safe) of each ranked site (module docstring).
    timeout_s : float
        How long to wait for ``scheduler`` (and one of its workers), s.
    before_workers : callable or None
        Called once the inputs and ``out_dir`` are checked, before a Dask run starts its
        workers (not with ``workers=0``): the command line compiles the tile kernels there,
        once, which each worker would otherwise do on a cold cache.

    Returns
    -------
    RegionMapResult
    """
    config = RegionMapConfig() if config is None else config
    if not isinstance(config, RegionMapConfig):
        raise TypeError(f"config must be a RegionMapConfig, got {type(config).__name__}")
    if workers is not None and scheduler is None:
        positive_int("workers", workers, 0)
        if workers:
            from .cluster import local_workers

            local_workers(workers)
    if site_probability is not None:
        if not callable(site_probability):
            raise TypeError("site_probability must be callable: f(site, patch) -> float")
        positive("site_probability.patch_radius_m", getattr(site_probability, "patch_radius_m", None))
        try:
            import cloudpickle      # Dask's; without Dask the runner names the extra
        except ImportError:
            cloudpickle = None
        if cloudpickle is not None and (scheduler is not None or workers != 0):
            try:
                cloudpickle.dumps(site_probability)
            except Exception as exc:
                raise TypeError(f"site_probability runs on the Dask workers and must be picklable; "
                                f"this {type(site_probability).__name__} is not "
                                f"({' '.join(str(exc).split())[:200]})") from None
    out_dir = os.path.abspath(os.fspath(out_dir))
    positive("timeout_s", timeout_s)
    grid, finger = _open_input(path, config)
    lander = getattr(site_probability, "lander", None)
    if lander is not None and hasattr(lander, "extent_m"):
        try:
            check_lander_fits(lander, (grid.rows, grid.cols), grid.cell_size_m)
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"--out must be a directory, got an existing file: {out_dir}")
    check_writable(out_dir)
    check_writable(os.path.dirname(out_dir))       # the lock file lies beside --out
    # missing folders above --out are made, as every command makes them (the lock makes
    # them); the nearest one that exists takes the disk check and the workers' write
    # probe, and a new run that fails removes the folders it made
    made = []
    parent = os.path.dirname(out_dir)
    while not os.path.lexists(parent):
        made.append(parent)
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise InputError(f"--out {out_dir}: {parent} is a file, not a directory")
    # one run at a time on --out (the loser is refused here, having touched nothing)
    lock = OutLock(out_dir).acquire()
    state = None
    try:
        finger["sha256"] = file_sha256(finger["path"])
        notes = finger.pop("notes")
        # notes: assumptions to say (an assumed z unit); a resume compares only input and config
        record = {"version": _PART_VERSION, "input": finger, "config": config.to_record(), "notes": notes}
        state = _check_out_dir(out_dir, resume, json.loads(json.dumps(record)))
        if state == "done":
            return _result_from_record(out_dir)
        _scan_fills(path, grid)            # the whole DTM, before any tile (the content is the one hashed)
        return _map_locked(path, out_dir, config, grid, record, state, parent, workers, scheduler,
                           timeout_s, progress, site_probability, before_workers)
    except BaseException as exc:
        full = disk_full(exc, out_dir) if state is not None else None
        if full is not None and os.path.isdir(os.path.join(out_dir, "parts")):
            raise DiskFullError(f"{full}; the finished tiles are kept in --out's parts/: rerun the same command "
                                "with --resume") from None
        if full is not None:
            raise full from None
        raise
    finally:
        lock.release()
        if state in (None, "new") and not os.path.exists(out_dir):
            for d in made:               # the lock made them, and nothing was left in them
                with contextlib.suppress(OSError):
                    os.rmdir(d)


def _map_locked(path, out_dir, config, grid, record, state, parent, workers, scheduler, timeout_s,
                progress, site_probability, before_workers=None) -> RegionMapResult:
    """``map_region`` once it holds ``--out``'s lock and ``state`` is 'new' or 'resume'."""
    d_bytes = 4 if _dist.big_distance(grid.rows, grid.cols) < 2 ** 32 else 8
    need = _estimate_bytes(grid, config, d_bytes)
    free = shutil.disk_usage(parent).free
    if state == "new" and need > free:
        raise InputError(f"not enough disk in {parent}: the run needs about {need / 1e9:.1f} GB, "
                         f"{free / 1e9:.1f} GB free")
    if grid.crs_wkt is None:
        sys.stderr.write(f"lunarhda map: warning: {path} has no CRS; outputs will have none and "
                         "cell sizes are taken as metres\n")
    if before_workers is not None and (workers != 0 or scheduler is not None):
        before_workers()
    runner = _Runner(workers, scheduler, timeout_s,
                     probe=(os.path.abspath(os.fspath(path)), parent))
    interrupted = False
    remover = None
    try:
        result = _run(path, out_dir, config, grid, record, runner, progress, site_probability)
        if not config.keep_parts:
            # gigabytes of parts are removed while the cluster shuts down (1 s each at 8192^2)
            remover = threading.Thread(target=shutil.rmtree, args=(os.path.join(out_dir, "parts"),),
                                       kwargs={"ignore_errors": True}, name="lunarhda-parts-rm")
            remover.start()
        return result
    except BaseException as exc:
        interrupted = isinstance(exc, KeyboardInterrupt)
        # a new run that stops on a bad input (a truncated DTM found by a read) or on a
        # LocalCluster that failed to start leaves no trace; an interrupted one keeps its
        # parts for --resume
        if state == "new" and (runner.failed_to_start or isinstance(exc, InputError)):
            shutil.rmtree(os.path.join(out_dir, "parts"), ignore_errors=True)
            with contextlib.suppress(OSError):
                os.rmdir(out_dir)
        raise
    finally:
        runner.close(interrupted=interrupted)
        while _OPEN:
            _OPEN.popitem()[1].close()
        if remover is not None:
            remover.join()


def _run(path, out_dir, config, grid, record, runner, progress, site_probability) -> RegionMapResult:
    parts = os.path.join(out_dir, "parts")
    os.makedirs(parts, exist_ok=True)
    manifest = os.path.join(parts, "manifest.json")
    if not os.path.exists(manifest):
        write_json(manifest, record)
    # the final files are written into parts/staged and moved into --out once all are
    # there: a run that stops (a full disk, a kill) leaves nothing that looks finished
    staged = os.path.join(parts, _STAGED)
    os.makedirs(staged, exist_ok=True)
    for name in os.listdir(parts):          # a killed write leaves only temporary files
        if name.startswith(".tmp-") or name.endswith(".staging.tif"):
            os.unlink(os.path.join(parts, name))
    for d in (staged, out_dir):
        for name in os.listdir(d):
            if name.startswith(".tmp-"):
                os.unlink(os.path.join(d, name))
    step = max(1, -(-max(grid.rows, grid.cols) // 1200))
    bar = _Progress(progress)
    timings = {}
    tiles = grid.tiles()
    # one numba thread per task, also in this process: tiles are small, and a parallel
    # launch per kernel costs more than it gains there (on a loaded machine, 10x)
    base = _Context(os.path.abspath(os.fspath(path)), parts, staged, grid, config, 0.0,
                    True, step)

    def pending(ctx, kind, items):
        return [it for it in items if not os.path.exists(_part(ctx, kind, *it))]

    # pass 0: scan
    t0 = time.perf_counter()
    todo = pending(base, "scan", tiles)
    bar.add("scan", len(tiles), len(tiles) - len(todo))
    # small tiles share a task: about a million cells per task at least
    per_task = max(1, 2 ** 20 // (grid.tile * grid.tile))
    # this process scans while the LocalCluster starts
    runner.run_while_starting(_scan_task, base, todo, lambda it, r: bar.step("scan", "tiles"),
                              per_task)
    lo, hi, n_known = math.inf, -math.inf, 0
    for it in tiles:
        with _Part(_part(base, "scan", *it)) as p:
            n_known += int(p["n_known"])
            if int(p["n_known"]):
                lo, hi = min(lo, float(p["z_min"])), max(hi, float(p["z_max"]))
    timings["scan"] = time.perf_counter() - t0
    ctx = replace(base, z_ref_m=midrange_m(lo, hi))
    ctx_f = runner.scatter(ctx)

    # pass 1: planes
    t0 = time.perf_counter()
    todo = pending(ctx, "planes", tiles)
    computed = len(todo)
    bar.add("planes", len(tiles), len(tiles) - len(todo))
    runner.run(_planes_task, ctx_f, todo, lambda it, r: bar.step("planes", "tiles"), per_task)
    timings["planes"] = time.perf_counter() - t0

    # pass 2: distance (carries from the tiles' first / last hazard rows)
    t0 = time.perf_counter()
    bands = list(range(grid.n_tile_rows))
    bounds = [grid.bounds(i, 0)[:2] for i in bands]
    F = {k: np.full((len(bands), grid.cols), -1, np.int64) for k in ("fr", "lr", "fs", "ls")}
    totals = {"terrain": 0.0}
    counts = {"n_unknown": 0, "n_rock": 0, "n_slant": 0, "n_eligible": 0}
    task_s, fitted, tile_ns = [], 0, []
    for i, j in tiles:
        c0, c1 = grid.bounds(i, j)[2:]
        with _Part(_part(ctx, "planes", i, j)) as p:
            for k, name in (("fr", "first_rock"), ("lr", "last_rock"), ("fs", "first_slant"),
                            ("ls", "last_slant")):
                F[k][i, c0:c1] = p[name]
            totals["terrain"] += float(p["sum_terrain"])
            for k in counts:
                counts[k] += int(p[k])
            task_s.append(float(p["task_s"]))
            fitted += int(p["cells_fitted"])
            r0, r1 = grid.bounds(i, j)[:2]
            tile_ns.append(1e9 * float(p["task_s"]) / ((r1 - r0) * (c1 - c0)))
    up_r, down_r = _carries(F["fr"], F["lr"], bounds)
    up_s, down_s = _carries(F["fs"], F["ls"], bounds)
    todo = [(i,) for i in bands if not os.path.exists(_part(ctx, "distance", i))]
    bar.add("distance", len(bands), len(bands) - len(todo))
    items = [(i, up_r[i], down_r[i], up_s[i], down_s[i]) for (i,) in todo]
    runner.run(_distance_task, ctx_f, items, lambda it, r: bar.step("distance", "bands"))
    sums = {k: np.zeros((len(bands), grid.n_tile_cols)) for k in ("r", "s", "max_r", "max_s")}
    for i in bands:
        with _Part(_part(ctx, "distance", i)) as p:
            for k in sums:
                sums[k][i] = p[f"sum_{k}"]
    timings["distance"] = time.perf_counter() - t0

    # pass 3: reductions and eq. 17 weights
    t0 = time.perf_counter()
    d_max_r, d_max_s = float(sums["max_r"].max()), float(sums["max_s"].max())
    if config.hda.distance_form == "linear":
        todo = [(i,) for i in bands if not os.path.exists(_part(ctx, "linear", i))]
        bar.add("reduce", len(bands), len(bands) - len(todo))
        runner.run(_linear_sums_task, ctx_f, [(i, d_max_r, d_max_s) for (i,) in todo],
                   lambda it, r: bar.step("reduce", "bands"))
        for i in bands:
            with _Part(_part(ctx, "linear", i)) as p:
                sums["r"][i], sums["s"][i] = p["sum_r"], p["sum_s"]
    else:
        bar.add("reduce", 1, 1)
    totals["dtnr"] = sum(float(v) for v in sums["r"].ravel())
    totals["dtns"] = sum(float(v) for v in sums["s"].ravel())
    strat = get_strategy(config.hda.strategy)
    w = weights_from_totals({k: totals[k] for k in strat.maps})
    weights = {k: float(w.get(k, 0.0)) for k in ("terrain", "dtnr", "dtns")}
    gl = _Globals(weights, d_max_r, d_max_s)
    timings["reduce"] = time.perf_counter() - t0

    # passes 4 and 5 at once: one task per raster, heaviest first; the integrated cost's
    # (which also ranks each tile's candidates) leads, and the sites (ranking,
    # descriptions, quick-look) follow it on the first free worker
    t0 = time.perf_counter()
    todo = [n for n in _write_order(list(OUTPUTS))
            if not _final_exists(staged, out_dir, f"{n}.tif")
            or (n == "cost_integrated" and not os.path.exists(os.path.join(parts, "candidates.npz")))]
    bar.add("write", len(OUTPUTS), len(OUTPUTS) - len(todo))
    bar.add("sites", 1, 0)
    gl_f = runner.scatter(gl)
    stats = {}
    got = {}

    def done(key, res):
        if key == "sites":
            got.update(res)
            bar.step("sites", "step")
        else:
            stats.update(res)
            bar.step("write", "rasters")

    jobs = [(n, _write_task, (ctx_f, gl_f, (n,)), None) for n in todo if n == "cost_integrated"]
    jobs.append(("sites", _sites_task, (ctx_f, gl_f, site_probability,
                                        os.path.basename(os.fspath(path))),
                 "cost_integrated" if jobs else None))
    jobs += [(n, _write_task, (ctx_f, gl_f, (n,)), None) for n in todo if n != "cost_integrated"]
    runner.run_jobs(jobs, done)
    sites = got["sites"]
    for w in got["warnings"]:
        sys.stderr.write(f"lunarhda map: warning: {w}\n")
    status = "ok" if sites else "no_safe_site"
    timings["write"] = time.perf_counter() - t0
    timings["sites"] = got["task_s"]

    files = tuple([f"{n}.tif" for n in OUTPUTS] + got["vectors"] + ["sites.csv", "quicklook.png",
                                                                     "regionmap.json"])
    pc = config.hda.planes
    rec = dict(record)
    rec.update({
        "status": status,
        "grid": {"rows": grid.rows, "cols": grid.cols, "cell_size_m": grid.cell_size_m,
                 "tile": grid.tile, "tiles": len(tiles),
                 "margin_cells": tile_margin(pc, grid.cell_size_m) + ctx.hw,
                 "footprint_half_width_cells": ctx.hw},
        "z_ref_m": ctx.z_ref_m, "n_known_cells": n_known, "counts": counts,
        "weights": weights, "map_cost": totals, "d_max_m": {"rock": d_max_r, "slant": d_max_s},
        "sites": [nan_to_none(s.to_record()) for s in sites], "warnings": list(got["warnings"]),
        "raster_stats": {n: stats[n] for n in OUTPUTS if n in stats}, "files": list(files),
        "tiles_computed": computed, "tiles_reused": len(tiles) - computed,
        # the planes tasks' own times (whoever computed them): throughput without
        # start-up, and the cells fitted with the margins against the map's
        "planes_tasks": {"n": len(task_s), "median_s": float(np.median(task_s)),
                         "total_s": float(np.sum(task_s)), "cells_fitted": fitted,
                         "core_ns_per_cell": 1e9 * float(np.sum(task_s)) / (grid.rows * grid.cols),
                         "median_tile_ns_per_cell": float(np.median(tile_ns))},
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
    })
    write_json(os.path.join(staged, "regionmap.json"), nan_to_none(rec))
    _commit(staged, out_dir, files)
    return RegionMapResult(out_dir, status, tuple(sites), weights, (grid.rows, grid.cols),
                           grid.cell_size_m, files, computed, len(tiles) - computed, timings, rec)


def _final_exists(staged: str, out_dir: str, name: str) -> bool:
    """A final file is done: staged, or already moved into ``out_dir`` by a commit that
    was stopped half-way (a file there without ``regionmap.json`` comes from nothing else)."""
    return os.path.exists(os.path.join(staged, name)) or os.path.exists(os.path.join(out_dir, name))


def _commit(staged: str, out_dir: str, files) -> None:
    """Move the staged final files into ``out_dir``, ``regionmap.json`` (the mark of a
    finished map) last: renames on one filesystem, which need no space."""
    for name in sorted(files, key=lambda n: n == "regionmap.json"):
        src = os.path.join(staged, name)
        if os.path.exists(src):
            os.replace(src, os.path.join(out_dir, name))
    with contextlib.suppress(OSError):
        os.rmdir(staged)


def _result_from_record(out_dir: str) -> RegionMapResult:
    with open(os.path.join(out_dir, "regionmap.json")) as fh:
        rec = json.load(fh)
    sites = tuple(Site(**s) for s in rec["sites"])
    g = rec["grid"]
    return RegionMapResult(out_dir, rec["status"], sites, rec["weights"], (g["rows"], g["cols"]),
                           g["cell_size_m"], tuple(rec["files"]), 0, rec["grid"]["tiles"], {}, rec)
