"""What the page costs (issue 24): ``viewer.build_page`` on rasters of growing size.

Run: ``python benchmarks/bench_viewer.py [--sizes 256,1024,4096] [--reps 5]``. For each n, a
designate-like result directory is written once: the 11 maps a ``designate`` writes, n x n
float32 COGs (smooth synthetic relief, 10 % NaN), ``result.json`` with a target. Interleaved in
one process, ``reps`` times each: ``build_page`` (decimated reads, PNG encoding, the target's
distance to hazard) against the baseline of reading the same 11 rasters at full resolution
with rasterio (what any viewer must at least do without decimation); medians, the ratio, and
the page's size.

Measured 2026-12-22 (2 shared cores, figures swing by tens of per cent; ratios from one run,
3 reps):

    n   256: build_page 0.092 s   full-resolution read 0.031 s   ratio 3.00   page 0.56 MB
    n  1024: build_page 1.173 s   full-resolution read 0.149 s   ratio 7.87   page 5.95 MB
    n  4096: build_page 3.782 s   full-resolution read 2.627 s   ratio 1.44   page 2.57 MB

(at 4096 the layers are read decimated to 1024, GDAL's average; the noise of these synthetic
maps is what makes the 1024 page large: a real map's page is 50-200 kB, built in 0.04-0.15 s).
The PNGs are palette images (one byte a pixel, index 0 transparent) compressed at zlib level 6:
against RGBA at level 9, the 11 layers at 1024^2 encode in 0.73 s instead of 8.1 s (11x) and take
4.4 MB instead of 6.1 MB (same process, medians of 5).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

import numpy as np

NAMES = ("cost_integrated", "p_safe", "slope_deg", "roughness_m", "dem", "smooth_planes", "cost_terrain",
         "cost_dtnr", "cost_dtns", "p_unresolved", "height_sigma")


def make_dir(root: str, n: int) -> str:
    from lunarhda.io import write_geotiff
    from lunarhda.terrain import Dem

    d = os.path.join(root, f"r{n}")
    os.makedirs(d)
    rng = np.random.default_rng(n)
    x = np.linspace(0, 1, n)
    base = np.sin(7 * x)[None, :] * np.cos(5 * x)[:, None]
    for i, name in enumerate(NAMES):
        z = (base * (i + 1) + rng.normal(0, 0.01, (n, n))).astype(np.float32)
        z[rng.random((n, n)) < 0.1] = np.nan
        if name == "slope_deg":
            z = np.abs(z) * 6
        write_geotiff(os.path.join(d, f"{name}.tif"), Dem(z, 1.0, (1000.0, 2000.0), "EPSG:32615"))
    rec = {"status": "ok", "strategy": "ls", "target_m": {"x": 1000.0 + n / 2, "y": 2000.0 + n / 2, "z": 0.0},
           "p_safe": 0.9, "slope_deg": 1.0, "roughness_m": 0.01, "cost": 0.1,
           "parameters": {"slope_tolerance_deg": 5.0, "roughness_tolerance_m": 0.3},
           "files": sorted(f"{n}.tif" for n in NAMES) + ["result.json"]}
    with open(os.path.join(d, "result.json"), "w") as fh:
        json.dump(rec, fh)
    return d


def full_read(d: str):
    import rasterio

    for name in NAMES:
        with rasterio.open(os.path.join(d, f"{name}.tif")) as src:
            src.read(1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="256,1024,4096")
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    from lunarhda.viewer import build_page

    with tempfile.TemporaryDirectory() as root:
        for n in (int(s) for s in a.sizes.split(",")):
            d = make_dir(root, n)
            page, read = [], []
            size = 0
            for _ in range(a.reps):
                t0 = time.perf_counter()
                size = len(build_page(d))
                page.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                full_read(d)
                read.append(time.perf_counter() - t0)
            mp, mr = statistics.median(page), statistics.median(read)
            print(f"n {n:>5}: build_page {mp:7.3f} s   full-resolution read {mr:7.3f} s   "
                  f"ratio {mp / mr:5.2f}   page {size / 1e6:5.2f} MB")


if __name__ == "__main__":
    main()
