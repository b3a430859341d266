"""Landing-region maps at orbital-DTM scale (issue 12): time, memory, scaling.

Run: ``python benchmarks/bench_map.py`` (about 25 min on 2 cores, 20 GB of disk under
/tmp) or ``--quick`` (2048^2 at most, about 3 min). Prints, then summarises in a table:

* end to end on a 16 384^2 synthetic DTM at 1 m/px (``synthdtm``, written once under
  ``--tmp``), 5 m footprint, 2 workers: wall time of ``lunarhda map`` as a subprocess
  (start-up, cluster, every pass, COG writes, sites) and the peak memory of its whole
  process tree (client and scheduler, nannies, workers), sampled with psutil every
  0.2 s. Targets: < 5 min, < 3 GB;
* 2 workers against 1 on the same DTM (4096^2 and 8192^2; ``--quick``: 2048^2), target
  >= 1.7x; interleaved runs, best of two each, and the seconds outside the passes
  (start-up and shutdown, the same at any size);
* cost per cell against the in-memory pipeline at 2048^2 (``run_hda`` on ``read_dem``,
  one numba thread, as one worker has): the planes tasks' own time per map cell (the
  steady state: fits with their margins, classes, costs, eligibility, parts written),
  target within 15 %; and, for information, end to end against ``run_hda`` plus writing
  the same rasters with ``io.write_geotiff``;
* growth from 2048^2 to 16 384^2: time per cell and peak memory.

The machine is shared: figures vary by tens of percent from run to run; ratios are taken
in the same run.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import threading
import time

import psutil

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC = os.path.join(ROOT, "src")


def _dtm(tmp: str, n: int) -> str:
    """The n x n synthetic DTM (written once; its name holds the configuration)."""
    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    cfg = SyntheticDtmConfig(shape=(n, n), seed=12)
    path = os.path.join(tmp, f"lunarhda_synth_{n}_seed12_v1.tif")
    if not os.path.exists(path):
        t0 = time.perf_counter()
        write_synthetic_dtm(path, cfg, progress=n >= 8192)
        print(f"  wrote {path} ({os.path.getsize(path) / 1e9:.2f} GB) in "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    return path


class _TreeMemory:
    """Peak of the summed RSS of a process and all its descendants (psutil)."""

    def __init__(self, pid: int, period_s: float = 0.2):
        self.proc = psutil.Process(pid)
        self.peak = 0
        self.period = period_s
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                procs = [self.proc] + self.proc.children(recursive=True)
                rss = 0
                for p in procs:
                    try:
                        rss += p.memory_info().rss
                    except psutil.Error:
                        pass
                self.peak = max(self.peak, rss)
            except psutil.Error:
                pass
            self._stop.wait(self.period)

    def stop(self) -> float:
        self._stop.set()
        self._t.join()
        return self.peak / 1e9


def run_map(dtm: str, out: str, workers: int, extra=()) -> dict:
    """``lunarhda map`` in a subprocess: wall time, peak tree memory, per-pass timings."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "lunarhda.cli", "map", dtm, "--out", out,
           "--workers", str(workers), "--no-progress", *extra]
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mem = _TreeMemory(proc.pid)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    peak = mem.stop()
    # CPU of the whole tree (every descendant is waited for: workers by their nannies,
    # nannies by the run, the run by us)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f"lunarhda map failed ({proc.returncode}): {stderr.strip()[-2000:]}")
    with open(os.path.join(out, "regionmap.json")) as fh:
        rec = json.load(fh)
    n = rec["grid"]["rows"] * rec["grid"]["cols"]
    return {"wall_s": wall, "peak_gb": peak, "cells": n, "passes": rec["timings_s"], "cpu_s": cpu,
            "sites": rec["sites"], "stdout": stdout, "planes_tasks": rec["planes_tasks"]}


def in_memory(dtm: str, out: str) -> dict:
    """The in-memory pipeline on the same DTM, one numba thread: compute, then the writes."""
    import numba
    import numpy as np

    from lunarhda.designation import eligible_cells
    from lunarhda.io import read_dem, write_geotiff
    from lunarhda.pipeline import run_hda
    from lunarhda.regionmap import RegionMapConfig

    cfg = RegionMapConfig()
    numba.set_num_threads(1)
    dem = read_dem(dtm)
    run_hda(dem.with_z(dem.z_m[:256, :256]), cfg.hda, rng=cfg.seed)      # JIT warm-up
    t0 = time.perf_counter()
    dem = read_dem(dtm)
    res = run_hda(dem, cfg.hda, rng=cfg.seed)
    t1 = time.perf_counter()
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(out)
    m = res.maps
    maps = {"slope_deg": res.planes.slope_deg, "roughness_m": res.planes.roughness_m,
            "rocks": m.rocks, "slants": m.slants,
            "eligible": eligible_cells(res.planes, m), "cost_terrain": m.terrain,
            "distance_rock_m": m.distance_rock_m, "distance_slant_m": m.distance_slant_m,
            "cost_dtnr": m.dtnr, "cost_dtns": m.dtns, "cost_integrated": m.integrated}
    for name, v in maps.items():
        write_geotiff(os.path.join(out, f"{name}.tif"), dem, np.asarray(v))
    t2 = time.perf_counter()
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return {"compute_s": t1 - t0, "write_s": t2 - t1, "cells": dem.z_m.size,
            "designation": res.designation}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2048^2 at most (a few minutes)")
    ap.add_argument("--tmp", default="/tmp", help="where the synthetic DTMs and outputs go")
    a = ap.parse_args()
    big = 2048 if a.quick else 16384
    scale_ns = (2048,) if a.quick else (4096, 8192)
    tmp = a.tmp
    print(f"lunarhda region-map benchmark ({'quick' if a.quick else 'full'}): "
          f"{os.cpu_count()} CPUs, {psutil.virtual_memory().total / 1e9:.0f} GB RAM "
          f"(shared machine: compare ratios within this run)", flush=True)
    rows = []

    # cost per cell against the in-memory pipeline at 2048^2 (1 worker = 1 thread)
    d2 = _dtm(tmp, 2048)
    mem = in_memory(d2, os.path.join(tmp, "lunarhda_bench_mem"))
    one = run_map(d2, os.path.join(tmp, "lunarhda_bench_2048_w1"), 1)
    mem_ns = 1e9 * mem["compute_s"] / mem["cells"]
    pt = one["planes_tasks"]
    # steady state: the planes tasks' own time (fit with margins, hazard classes, costs,
    # eligibility, part written) per map cell, against run_hda per cell
    r_steady = pt["median_tile_ns_per_cell"] / mem_ns
    r_e2e = one["wall_s"] / (mem["compute_s"] + mem["write_s"])
    best = one["sites"][0]
    d = mem["designation"]
    same = abs(best["x"] - d.x_m) < 1e-6 and abs(best["y"] - d.y_m) < 1e-6
    print(f"2048^2, 1 worker: planes tasks {pt['median_tile_ns_per_cell']:.0f} ns per cell "
          f"({pt['cells_fitted'] / one['cells']:.3f} cells fitted per map cell) vs in-memory "
          f"run_hda {mem_ns:.0f} ns ({r_steady:.2f}x); end to end {one['wall_s']:.1f} s vs run_hda "
          f"+ write_geotiff {mem['compute_s'] + mem['write_s']:.1f} s ({r_e2e:.2f}x); passes "
          f"{one['passes']}; best site = in-memory designation: {same}", flush=True)
    rows.append(("cost per cell vs in-memory run_hda, 2048^2, steady state (1 worker vs 1 thread)",
                 f"{r_steady:.2f}x", "within 1.15x", r_steady <= 1.15))
    rows.append(("same, end to end (start-up, JIT caches, all passes, 11 COGs) vs run_hda + "
                 "11 write_geotiff", f"{r_e2e:.2f}x", "", None))
    shutil.rmtree(os.path.join(tmp, "lunarhda_bench_mem"), ignore_errors=True)

    # 2 workers against 1 on the same DTM, interleaved (1, 2, 1, 2: the machine's speed
    # drifts), best of two each; start-up and shutdown (interpreter, imports, cluster,
    # input checks, removing the parts) are the same few seconds at any size, so the
    # ratio is also given on a map where they weigh little
    for n in scale_ns:
        ds = _dtm(tmp, n)
        # 16 tiles at least (4096^2 at the default 1024, 2048^2 at 512)
        tile = ("--tile", "512") if n == 2048 else ()
        runs = {1: [], 2: []}
        for w in (1, 2, 1, 2):
            runs[w].append(run_map(ds, os.path.join(tmp, f"lunarhda_bench_{n}_w{w}"), w, tile))
        w1, w2 = (min(runs[w], key=lambda r: r["wall_s"]) for w in (1, 2))
        ratio = w1["wall_s"] / w2["wall_s"]
        fixed = {w: r["wall_s"] - sum(r["passes"].values()) + r["passes"].get("sites", 0.0)
                 for w, r in ((1, w1), (2, w2))}
        walls = {w: ", ".join("%.1f" % r["wall_s"] for r in runs[w]) for w in runs}
        print(f"{n}^2: 1 worker {w1['wall_s']:.1f} s (CPU {w1['cpu_s']:.0f} s; runs "
              f"{walls[1]}), 2 workers {w2['wall_s']:.1f} s "
              f"(CPU {w2['cpu_s']:.0f} s, {w2['cpu_s'] / w2['wall_s']:.2f} cores busy on average; runs "
              f"{walls[2]}) ({ratio:.2f}x); outside the "
              f"passes (start-up, shutdown) {fixed[1]:.1f} / {fixed[2]:.1f} s; passes with 1: "
              f"{w1['passes']}, with 2: {w2['passes']}", flush=True)
        rows.append((f"2 workers vs 1, {n}^2 end to end (best of 2 each, interleaved)",
                     f"{ratio:.2f}x ({w1['wall_s']:.1f} / {w2['wall_s']:.1f} s; start-up and "
                     f"shutdown {fixed[1]:.1f} / {fixed[2]:.1f} s)", ">= 1.7x", ratio >= 1.7))

    # the big one, and the growth from 2048^2
    small = run_map(d2, os.path.join(tmp, "lunarhda_bench_2048_w2"), 2)
    db = _dtm(tmp, big)
    res = small if big == 2048 else run_map(db, os.path.join(tmp, f"lunarhda_bench_{big}_w2"), 2)
    print(f"{big}^2, 2 workers: {res['wall_s']:.1f} s (CPU {res['cpu_s']:.0f} s: "
          f"{res['cpu_s'] / res['wall_s']:.2f} cores busy on average), peak memory "
          f"{res['peak_gb']:.2f} GB; passes {res['passes']}; planes tasks "
          f"{res['planes_tasks']['median_tile_ns_per_cell']:.0f} ns per cell (median tile)", flush=True)
    print(res["stdout"], flush=True)
    rows.append((f"{big}^2 at 1 m, 5 m footprint, 2 workers, end to end", f"{res['wall_s']:.0f} s",
                 "< 300 s", res["wall_s"] < 300))
    rows.append((f"{big}^2 peak memory, whole process tree", f"{res['peak_gb']:.2f} GB", "< 3 GB",
                 res["peak_gb"] < 3.0))
    ns_small = 1e9 * small["wall_s"] / small["cells"] * 2
    ns_big = 1e9 * res["wall_s"] / res["cells"] * 2
    rows.append(("growth 2048^2 -> %d^2: end-to-end core time per cell (2 workers)" % big,
                 f"{ns_small:.0f} -> {ns_big:.0f} ns", "about flat", None))
    rows.append(("growth 2048^2 -> %d^2: planes tasks per cell (median tile)" % big,
                 f"{small['planes_tasks']['median_tile_ns_per_cell']:.0f} -> "
                 f"{res['planes_tasks']['median_tile_ns_per_cell']:.0f} ns", "about flat", None))
    rows.append((f"{big}^2: cores busy on average (CPU time of the tree / wall)",
                 f"{res['cpu_s'] / res['wall_s']:.2f} of 2", "", None))
    rows.append(("growth 2048^2 -> %d^2: peak memory" % big,
                 f"{small['peak_gb']:.2f} -> {res['peak_gb']:.2f} GB", "bounded by the tile", None))
    print()
    print("| target | measured | goal | |")
    print("|---|---|---|---|")
    for name, got, goal, ok in rows:
        flag = "" if ok is None else ("**met**" if ok else "**not met**")
        print(f"| {name} | {got} | {goal} | {flag} |")
    for out in os.listdir(tmp):
        if out.startswith("lunarhda_bench_"):
            shutil.rmtree(os.path.join(tmp, out), ignore_errors=True)


if __name__ == "__main__":
    main()
