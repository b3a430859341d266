"""What compression costs the one raster writer (issue 24): ``io.write_cogs`` on a map's rasters.

Run: ``python benchmarks/bench_cog.py [--n 2048] [--reps 5]`` (about 3 min at 2048^2 on 2
cores). A ``lunarhda map`` of an n x n synthetic DTM (``synthdtm``, seed 12, 1 m/px) is
computed once (``compress="none"``); its 11 rasters are read back and written again by
``write_cogs`` (the writer of ``map``'s write pass and of ``designate``) with each
compression, the options interleaved in one process, ``reps`` times each: the medians of
the time for all 11 rasters, the ratio against no compression, and the size on disk.
Then the whole ``map`` runs once per option (interleaved, twice) and its own write-pass
time (``timings_s["write"]``: tile maps recomputed from the parts, every COG written) is
quoted, median and ratio.

The machine is shared: figures vary by tens of percent from run to run; ratios are taken
in the same run.

Measured 2026-12-22 (2 shared cores, 2048^2 seed 12, float32 maps, 5 reps), writer, 11 rasters:

    none                     1.73 s (1.00x)  211.0 MB
    auto (ZSTD 1, predictor
      where it pays)         2.50 s (1.44x)   84.2 MB (0.40)
    zstd, predictor on all   2.99 s (1.73x)  100.3 MB (0.48)
    zstd, no predictor       2.15 s (1.24x)   90.7 MB (0.43)
    deflate                  3.86 s (2.24x)   92.2 MB (0.44)

The floating-point predictor takes slope 20.2 -> 17.6 MB and the integrated cost 18.1 ->
15.9 MB, but doubles a distance map (3.8 -> 8.1 MB): ``map`` uses it where it pays. The map's
whole write pass (workers=0, median of 2): none 3.86 s, auto 4.81 s (1.25x).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

#: label -> (compress, predictor: "map" = where map uses it (``regionmap._NO_PREDICTOR``),
#: "all", "off")
OPTIONS = {"none": ("none", "off"), "auto": ("auto", "map"), "zstd, predictor on all": ("zstd", "all"),
           "zstd, no predictor": ("zstd", "off"), "deflate": ("deflate", "map")}


def _size(d: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for f in os.listdir(d) if f.endswith(".tif"))


def main(argv=None):
    import rasterio

    from lunarhda.io.geotiff import RasterBand, write_cogs
    from lunarhda.regionmap import _NO_PREDICTOR, OUTPUTS, RegionMapConfig, map_region
    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2048)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--map-reps", type=int, default=2)
    ap.add_argument("--tmp", default=tempfile.gettempdir())
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="bench_cog-", dir=a.tmp)
    try:
        dtm = os.path.join(work, "dtm.tif")
        write_synthetic_dtm(dtm, SyntheticDtmConfig(shape=(a.n, a.n), seed=12))
        base = os.path.join(work, "base")
        map_region(dtm, base, RegionMapConfig(compress="none"), workers=0, progress=False)
        rasters = {}
        for name, (kind, desc, unit, resampling) in OUTPUTS.items():
            with rasterio.open(os.path.join(base, f"{name}.tif")) as src:
                rasters[name] = (src.read(1), src.crs, src.transform, desc, unit, src.dtypes[0],
                                 src.nodata if kind == "class" else None, resampling)
        shape = next(iter(rasters.values()))[0].shape
        times = {o: [] for o in OPTIONS}
        sizes = {}
        for rep in range(a.reps):
            for k, (opt, pred) in enumerate(OPTIONS.values()):
                out = os.path.join(work, f"w-{k}")
                os.makedirs(out, exist_ok=True)
                t0 = time.perf_counter()
                for name, (arr, crs, tr, desc, unit, dtype, nodata, resampling) in rasters.items():
                    p = os.path.join(out, f"{name}.tif")
                    band = RasterBand(desc, unit, dtype, nodata, resampling,
                                      predictor=pred == "all" or (pred == "map" and name not in _NO_PREDICTOR))
                    write_cogs({p: band}, shape, crs, tr, [((0, 0) + shape, {p: arr})], compress=opt,
                               staging_dir=work)
                label = list(OPTIONS)[k]
                times[label].append(time.perf_counter() - t0)
                sizes[label] = _size(out)
        print(f"write_cogs, 11 rasters of {a.n}^2 (float32 maps), median of {a.reps}:")
        t_none = np.median(times["none"])
        for opt in OPTIONS:
            t = np.median(times[opt])
            print(f"  {opt:24s} {t:6.2f} s  ({t / t_none:4.2f}x none)  {sizes[opt] / 1e6:7.1f} MB "
                  f"({sizes[opt] / sizes['none']:.2f} of none)")
        for name in ("slope_deg", "cost_integrated", "distance_rock_m", "rocks"):
            print(f"  {name + '.tif':20s}" + ", ".join(
                f"{o} {os.path.getsize(os.path.join(work, f'w-{k}', name + '.tif')) / 1e6:.2f} MB"
                for k, o in enumerate(OPTIONS)))
        wt = {o: [] for o in ("none", "auto")}
        for rep in range(a.map_reps):
            for opt in wt:
                out = os.path.join(work, f"m-{opt}-{rep}")
                res = map_region(dtm, out, RegionMapConfig(compress=opt), workers=0, progress=False)
                wt[opt].append(res.record["timings_s"]["write"])
                shutil.rmtree(out)
        m_none, m_auto = np.median(wt["none"]), np.median(wt["auto"])
        print(f"map write pass (workers=0), median of {a.map_reps}: none {m_none:.2f} s, auto {m_auto:.2f} s "
              f"({m_auto / m_none:.2f}x)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
