"""Per-stage timing of the single-shot pipeline on the thesis Table 3.1 scenario.

Run: ``make bench`` (or ``python benchmarks/bench_pipeline.py [--repeats N]``).
Prints median milliseconds per stage after JIT warm-up, the total against the 100 ms
target, and the slow per-cell reference LMedS on the same DEM with the speed-up.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numba
import numpy as np

from lunarhda.designation import designate
from lunarhda.hazards import hazard_maps
from lunarhda.lidar import LidarConfig, scan
from lunarhda.pipeline import HdaConfig
from lunarhda.planes import fit_planes, fit_planes_reference
from lunarhda.regrid import grid_for_scan, regrid
from lunarhda.terrain import table31_scenario


def one_run(dem, lidar, cfg, seed):
    t = {}
    t0 = time.perf_counter()
    sc = scan(dem, lidar, seed)
    t1 = time.perf_counter()
    origin, shape = grid_for_scan(sc.nadir_xy_m, lidar.gsd_m, lidar.samples)
    rg = regrid(sc.points, lidar.gsd_m, origin, shape)
    t2 = time.perf_counter()
    planes = fit_planes(rg.dem, cfg.planes, seed)
    t3 = time.perf_counter()
    maps = hazard_maps(planes.slope_rad, planes.roughness_m, rg.dem.cell_size_m, cfg.thresholds,
                       cfg.strategy, distance_scale_m=cfg.d0_m)
    t4 = time.perf_counter()
    des = designate(rg.dem, planes, maps)
    t5 = time.perf_counter()
    t.update(scan=t1 - t0, regrid=t2 - t1, lmeds=t3 - t2, hazards=t4 - t3, designation=t5 - t4,
             total=t5 - t0)
    return t, rg.dem, des


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--reference-repeats", type=int, default=3)
    a = ap.parse_args()
    scen = table31_scenario(0)
    lidar = LidarConfig()
    cfg = HdaConfig()
    one_run(scen.dem, lidar, cfg, 0)  # JIT warm-up (compiles or loads the cache)
    runs = [one_run(scen.dem, lidar, cfg, i)[0] for i in range(1, a.repeats + 1)]
    _, dem, des = one_run(scen.dem, lidar, cfg, 1)

    print(f"lunarhda single-shot benchmark: Table 3.1 scenario, reference DEM {scen.dem.shape[0]} x "
          f"{scen.dem.shape[1]} at {scen.dem.cell_size_m} m, {lidar.samples} x {lidar.samples} rays, "
          f"uniform DEM {dem.shape[0]} x {dem.shape[1]} at {dem.cell_size_m:.3f} m, "
          f"{cfg.planes.trials} LMedS trials per cell")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, numba {numba.__version__} "
          f"({numba.config.NUMBA_NUM_THREADS} threads, layer {numba.threading_layer()}), "
          f"numpy {np.__version__}; {a.repeats} runs after warm-up, medians")
    print(f"{'stage':<14}{'median ms':>10}{'min ms':>10}{'max ms':>10}")
    for k in ("scan", "regrid", "lmeds", "hazards", "designation", "total"):
        v = [r[k] * 1e3 for r in runs]
        print(f"{k:<14}{statistics.median(v):>10.2f}{min(v):>10.2f}{max(v):>10.2f}")
    total = statistics.median([r["total"] for r in runs]) * 1e3
    print(f"total median {total:.1f} ms against the 100 ms target: {'MET' if total < 100 else 'NOT MET'}")

    fast = []
    for i in range(max(5, a.reference_repeats)):
        t0 = time.perf_counter()
        fit_planes(dem, cfg.planes, 7)
        fast.append(time.perf_counter() - t0)
    ref = []
    for i in range(a.reference_repeats):
        t0 = time.perf_counter()
        fit_planes_reference(dem, cfg.planes, 7)
        ref.append(time.perf_counter() - t0)
    f, r = statistics.median(fast), statistics.median(ref)
    print(f"LMedS on the same {dem.shape[0]} x {dem.shape[1]} DEM: kernel {f * 1e3:.2f} ms, "
          f"per-cell reference {r * 1e3:.0f} ms (median of {a.reference_repeats}), speed-up {r / f:.0f}x")
    print(f"designation: {des.status} at ({des.x_m:.1f}, {des.y_m:.1f}) m; inside safe zone: "
          f"{bool(scen.safe_zone.contains(des.x_m, des.y_m))}")


if __name__ == "__main__":
    main()
