"""Real time and full resolution (issue 5): flash frame, 1024^2 DEM, growth, memory.

Run: ``python benchmarks/bench_fullres.py [--quick]``. Every figure is a median of
repeated runs after JIT warm-up, on this machine, with ratios measured in the same run.
The side-by-side uses scikit-learn's ``RANSACRegressor`` per window (``pip install
scikit-learn``; skipped if absent).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from lunarhda.designation import designate
from lunarhda.hazards import hazard_maps
from lunarhda.lidar import LidarConfig, scan
from lunarhda.planes import PlaneFitConfig, fit_planes
from lunarhda.regrid import grid_for_scan, regrid
from lunarhda.terrain import Dem, add_rocks, add_roughness, rock_population, table31_scenario


def med(f, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def rocky_ground(n, s=0.1, seed=0):
    """Gentle ground (0.25 m undulation over 10 m) with 1-3 m boulders, 2 cm noise."""
    rng = np.random.default_rng(seed)
    L = n * s
    dem = add_roughness(Dem(np.zeros((n, n)), s), rng, 0.25, 10.0)
    d = rock_population(rng, L * L, 0.01, 1.0, 3.0)
    dem = add_rocks(dem, rng.uniform(0, L, (d.size, 2)), d, 0.4 * d)
    return Dem(dem.z_m + rng.normal(0, 0.02, dem.shape), s)


def hda(dem, cfg):
    planes = fit_planes(dem, cfg, 1)
    maps = hazard_maps(planes.slope_rad, planes.roughness_m, dem.cell_size_m, distance_scale_m=2.5)
    return designate(dem, planes, maps)


def frame(args):
    ref = table31_scenario(0).dem
    lid = LidarConfig(altitude_m=100.0, fov_rad=2 * np.arctan(6.4 / 100.0), samples=128)
    sc = scan(ref, lid, 1)
    origin, shape = grid_for_scan(sc.nadir_xy_m, lid.gsd_m, lid.samples)
    for method in ("exact", "fast"):
        cfg = PlaneFitConfig(method=method)

        def run():
            rg = regrid(sc.points, lid.gsd_m, origin, shape)
            return hda(rg.dem, cfg)
        run()
        t, d = med(run, args.repeats)
        print(f"  flash frame 128 x 128 ({shape[0]}^2 cells at {lid.gsd_m:.3f} m, 5 m footprint = "
              f"51^2 window), {method:5s}: {t * 1e3:7.1f} ms  (target 10 ms: {'MET' if t < 0.010 else 'NOT MET'})")


def fullres(args):
    for label, dem in (("rocky ground", rocky_ground(1024)),
                       ("Table 3.1 ground", Dem(table31_scenario(0, size_m=102.4).dem.z_m
                                                + np.random.default_rng(0).normal(0, 0.02, (1024, 1024)), 0.1))):
        fast = PlaneFitConfig(method="fast")
        hda(Dem(dem.z_m[:128, :128], 0.1), fast)
        t, _ = med(lambda: hda(dem, fast), max(1, args.repeats // 5))
        p = fit_planes(dem, fast, 1)
        sub = Dem(dem.z_m[:160, :160], 0.1)
        te, _ = med(lambda: fit_planes(sub, PlaneFitConfig(), 1), 1)
        te_full = te * (1024 / 160) ** 2
        print(f"  1024^2 at 0.1 m, 5 m footprint, {label}: fast {t:.2f} s (robust windows "
              f"{100 * p.robust_mask.mean():.1f} %, outlier cells {100 * p.outlier_mask.mean():.1f} %); "
              f"exact LMedS ~{te_full:.0f} s (160^2 timed, scaled): {te_full / t:.0f}x; target 1 s: "
              f"{'MET' if t < 1 else 'NOT MET'}")


def growth(args):
    fast = PlaneFitConfig(method="fast")
    sizes = (256, 512, 1024) if args.quick else (256, 512, 1024, 2048)
    base = None
    for n in sizes:
        dem = rocky_ground(n)
        hda(Dem(dem.z_m[:128, :128], 0.1), fast)
        t, _ = med(lambda: hda(dem, fast), 1 if n >= 1024 else 3)
        per = t / (n * n) * 1e9
        base = base or per
        print(f"  size {n:5d}^2: {t:7.2f} s  {per:6.0f} ns/cell  ({per / base:.2f}x the 256^2 cost per cell)")
    dem = rocky_ground(512)
    for fp in (1.0, 2.5, 5.0, 10.0):
        cfg = PlaneFitConfig(method="fast", footprint_m=fp)
        hda(Dem(dem.z_m[:256, :256], 0.1), cfg)
        t, _ = med(lambda: hda(dem, cfg), 3)
        print(f"  512^2, footprint {fp:4.1f} m ({int(2 * np.ceil(fp / 0.2) + 1)}^2 window): {t:6.2f} s")


def memory(args):
    code = ("import resource,numpy as np,sys;sys.path.insert(0,'benchmarks');"
            "from bench_fullres import rocky_ground,hda;from lunarhda.planes import PlaneFitConfig;"
            "d=rocky_ground(2048);hda(d,PlaneFitConfig(method='fast'));"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss/1024)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    mb = float(out.stdout.strip().splitlines()[-1])
    print(f"  peak memory, 2048^2 fast pipeline (whole process): {mb:.0f} MB (target 2048 MB: "
          f"{'MET' if mb < 2048 else 'NOT MET'})")


def side_by_side(args):
    try:
        from sklearn.linear_model import RANSACRegressor
    except ImportError:
        print("  scikit-learn not installed: pip install scikit-learn for the side-by-side")
        return
    dem = rocky_ground(256)
    hw = 25
    rng = np.random.default_rng(0)
    cells = rng.integers(hw, 256 - hw, size=(200, 2))
    Y, X = np.mgrid[-hw:hw + 1, -hw:hw + 1] * 0.1
    A = np.column_stack([X.ravel(), Y.ravel()])

    def per_window():
        for r, c in cells:
            z = dem.z_m[r - hw:r + hw + 1, c - hw:c + hw + 1].ravel()
            RANSACRegressor(residual_threshold=0.06, max_trials=100, random_state=0).fit(A, z)
    t, _ = med(per_window, 1)
    per = t / len(cells)
    big = rocky_ground(1024)
    fast = PlaneFitConfig(method="fast")
    fit_planes(Dem(big.z_m[:128, :128], 0.1), fast, 1)
    tf, _ = med(lambda: fit_planes(big, fast, 1), 1)
    print(f"  scikit-learn RANSACRegressor per 51^2 window: {per * 1e3:.1f} ms/window -> 1024^2 map "
          f"~{per * 1024 ** 2 / 60:.0f} min; lunarhda fast planes {tf:.2f} s: {per * 1024 ** 2 / tf:.0f}x")


def fusion(args):
    """Frames of a descending lander fused into one map; per-frame update cost."""
    from lunarhda.fusion import DemAccumulator

    ref = table31_scenario(0).dem
    acc = DemAccumulator((5.0, 5.0), (226, 226), 0.4)
    cfg = PlaneFitConfig(footprint_m=5.0)
    hda(Dem(np.zeros((64, 64)), 0.4), cfg)
    times, splat = [], []
    for k, alt in enumerate(np.linspace(600.0, 300.0, 8)):
        lid = LidarConfig(altitude_m=float(alt), samples=128)
        f = scan(ref, lid, k)
        t0 = time.perf_counter()
        acc.add(f.points)
        d = hda(acc.dem(), cfg)
        times.append(time.perf_counter() - t0)
        splat.append(acc.last_update_ms)
    print(f"  8 frames of 128^2 rays (600 -> 300 m) fused on a 226^2 map at 0.4 m: per-frame update "
          f"(splat + planes + costs + designation) median {statistics.median(times) * 1e3:.1f} ms "
          f"(splat {statistics.median(splat):.2f} ms); final target ({d.x_m:.1f}, {d.y_m:.1f}) m")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="skip 2048^2 and the memory probe")
    a = ap.parse_args()
    print(f"lunarhda full-resolution benchmark, {os.cpu_count()} CPUs")
    print("flash frame:")
    frame(a)
    print("full resolution:")
    fullres(a)
    print("growth:")
    growth(a)
    if not a.quick:
        print("memory:")
        memory(a)
    print("side by side:")
    side_by_side(a)
    print("multi-frame fusion:")
    fusion(a)


if __name__ == "__main__":
    main()
