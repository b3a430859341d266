"""Safety at frame rate (issue 22): one flash frame through every layer, idle and busy.

Run: ``python benchmarks/bench_frame.py [--repeats N]``.

A 128 x 128-ray flash frame at 100 m over the thesis's Table 3.1 ground (129^2 cells at
0.1 m) goes through ``run_hda_points`` as a user's cloud does (fast planes), layer by
layer: the thesis chain alone (``noise="none"``, ``margin="none"``), then with the
detection margins, then with P(safe) (the default). Each configuration runs twice,
interleaved in one process: with the small-grid thread rule (``core.threads``: one thread
below ``SMALL_GRID_CELLS``) and with numba's whole pool (the baseline). The medians and
their ratio are printed once with the other core idle and once with a busy loop on it
(a second process spinning), where parallel kernels on small grids wait at every join.

Figures on this project's 2-core machine are quoted in the README and the issue's
closing note with the date; the machine is shared, so the ratios matter more.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time
from dataclasses import replace

import numba
import numpy as np

from lunarhda.core import threads
from lunarhda.lidar import LidarConfig, scan
from lunarhda.margins import MarginPolicy
from lunarhda.pipeline import HdaConfig, run_hda_points
from lunarhda.planes import PlaneFitConfig
from lunarhda.regrid import grid_for_scan
from lunarhda.terrain import table31_scenario


def _spin(stop):
    x = 0
    while not stop.is_set():
        x += 1


def _frame():
    ref = table31_scenario(0).dem
    lid = LidarConfig(altitude_m=100.0, fov_rad=2 * np.arctan(6.4 / 100.0), samples=128)
    sc = scan(ref, lid, 1)
    origin, shape = grid_for_scan(sc.nadir_xy_m, lid.gsd_m, lid.samples)
    return sc, lid, origin, shape


def _layers(lid):
    base = HdaConfig(planes=PlaneFitConfig(method="fast"), gsd_m=lid.gsd_m)
    return {"thesis chain": replace(base, noise="none", margin=MarginPolicy("none")),
            "+ margins": replace(base, noise="none"),
            "+ P(safe) (default)": base}


def measure(repeats: int, label: str):
    sc, lid, origin, shape = _frame()
    layers = _layers(lid)
    pool = numba.config.NUMBA_NUM_THREADS
    times = {(name, mode): [] for name in layers for mode in ("rule", "pool")}
    stages = {}
    for name, cfg in layers.items():            # warm-up: compile / load every kernel
        run_hda_points(sc.points, cfg, 0, origin_m=origin, shape=shape, noise=sc.noise)
    for _ in range(repeats):
        for name, cfg in layers.items():
            for mode in ("rule", "pool"):
                small = threads.SMALL_GRID_CELLS
                if mode == "pool":
                    threads.SMALL_GRID_CELLS = 0
                numba.set_num_threads(pool)
                try:
                    t0 = time.perf_counter()
                    r = run_hda_points(sc.points, cfg, 0, origin_m=origin, shape=shape, noise=sc.noise)
                    times[(name, mode)].append(time.perf_counter() - t0)
                finally:
                    threads.SMALL_GRID_CELLS = small
                if mode == "rule":
                    stages.setdefault(name, []).append(r.timings_ms)
    print(f"  {label}: {shape[0]}^2 cells, {sc.points.shape[0]} returns, {repeats} interleaved repeats, "
          f"pool of {pool} threads")
    for name in layers:
        a = statistics.median(times[(name, "rule")])
        b = statistics.median(times[(name, "pool")])
        st = {k: statistics.median(t[k] for t in stages[name]) for k in stages[name][0]}
        print(f"    {name:22s} {1e3 * a:7.1f} ms  (whole pool {1e3 * b:7.1f} ms: x {b / a:4.2f})  "
              + "  ".join(f"{k} {v:.1f}" for k, v in st.items()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    args = ap.parse_args()
    print("flash frame, every layer (medians; the rule = one thread below "
          f"{threads.SMALL_GRID_CELLS} cells)")
    measure(args.repeats, "other core idle")
    stop = mp.Event()
    p = mp.Process(target=_spin, args=(stop,), daemon=True)
    p.start()
    try:
        measure(args.repeats, "other core busy")
    finally:
        stop.set()
        p.join(5)


if __name__ == "__main__":
    main()
