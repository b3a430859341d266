"""Landing-region maps at orbital-DTM scale (issue 12): time, memory, scaling.

Run: ``python benchmarks/bench_map.py`` (about 20 min on 2 cores when the machine is
quiet, 25 GB of disk under /tmp) or ``--quick`` (2048^2 at most, about 2 min). Prints,
then summarises in a table:

* end to end on a 16 384^2 synthetic DTM at 1 m/px (``synthdtm``, written once under
  ``--tmp``), 5 m footprint, 2 workers: wall time of ``lunarhda map`` as a subprocess
  (start-up, cluster, every pass, COG writes, sites) and the peak memory of its whole
  process tree (client and scheduler, nannies, workers), sampled with psutil every
  0.2 s. Targets: < 5 min, < 3 GB;
* 2 workers against 1 on the same DTM, target >= 1.7x: at 8192^2 (``--quick``: 2048^2)
  interleaved runs, best of three each, with the seconds outside the passes (start-up
  and shutdown, the same at any size) and the ratio per pass; at 16 384^2 one run each;
* the machine's own 2-core scaling of the plane fits (most of a map's time) in two bare
  processes against one, without Dask or I/O: the ceiling the ratio above can approach;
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


_FIT_SCRIPT = r"""
import sys, time
import numba
import numpy as np
import rasterio
from lunarhda.planes import MapFrame, fit_planes, frame_window
from lunarhda.regionmap import RegionMapConfig
from lunarhda.terrain import Dem

path, tiles, T, start_at = sys.argv[1], eval(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
numba.set_num_threads(1)
cfg = RegionMapConfig()
pc = cfg.hda.planes
with rasterio.open(path) as src:
    shape = (src.height, src.width)
    s = abs(src.transform.a)
    wins = []
    for i, j in tiles:
        a0, a1, b0, b1 = frame_window((i * T, (i + 1) * T), (j * T, (j + 1) * T), shape, pc, s)
        z = src.read(1, window=((shape[0] - a1, shape[0] - a0), (b0, b1)))[::-1].astype(np.float64)
        wins.append((Dem(np.ascontiguousarray(z), s), MapFrame(a0, b0, shape, 1700.0)))
fit_planes(wins[0][0], pc, cfg.seed, frame=wins[0][1])       # JIT caches loaded
while time.time() < start_at:
    time.sleep(0.005)
t0 = time.perf_counter()
for dem, frame in wins:
    fit_planes(dem, pc, cfg.seed, frame=frame)
print(time.perf_counter() - t0)
"""


def bare_fit_scaling(dtm: str, n: int, repeats: int = 2) -> dict:
    """The machine's own 2-core scaling of the plane fits (the bulk of a map), without
    Dask and without I/O: ``n_tiles`` tiles of the DTM fitted in one process, then split
    between two processes started together (each loads its tiles and the JIT caches
    first, then all start at the same instant). Interleaved, best of ``repeats``. The
    16 tiles are the map's default size (1024^2) where the n x n DTM holds them."""
    tile = min(1024, n // 4)
    tiles = [(i, j) for i in range(4) for j in range(4)]
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    best = {1: float("inf"), 2: float("inf")}
    for _ in range(repeats):
        for k in (1, 2):
            start_at = time.time() + 6.0
            procs = [subprocess.Popen([sys.executable, "-c", _FIT_SCRIPT, dtm, repr(tiles[p::k]),
                                       str(tile), repr(start_at)], env=env, stdout=subprocess.PIPE, text=True)
                     for p in range(k)]
            outs = [p.communicate()[0] for p in procs]
            if any(p.returncode for p in procs):
                raise RuntimeError("bare fit process failed")
            best[k] = min(best[k], max(float(o.split()[-1]) for o in outs))
    return {"one_s": best[1], "two_s": best[2], "ratio": best[1] / best[2]}


def _ratio_row(rows: list, n: int, runs: dict):
    """Print and tabulate 2 workers against 1 on the n x n DTM: best run of each."""
    w1, w2 = (min(runs[w], key=lambda r: r["wall_s"]) for w in (1, 2))
    ratio = w1["wall_s"] / w2["wall_s"]
    fixed = {w: r["wall_s"] - sum(r["passes"].values()) + r["passes"].get("sites", 0.0)
             for w, r in ((1, w1), (2, w2))}
    walls = {w: ", ".join("%.1f" % r["wall_s"] for r in runs[w]) for w in runs}
    per_pass = {k: round(w1["passes"][k] / w2["passes"][k], 2) for k in ("planes", "distance", "write")
                if w2["passes"].get(k)}
    print(f"{n}^2: 1 worker {w1['wall_s']:.1f} s (CPU {w1['cpu_s']:.0f} s; runs {walls[1]}), "
          f"2 workers {w2['wall_s']:.1f} s (CPU {w2['cpu_s']:.0f} s, "
          f"{w2['cpu_s'] / w2['wall_s']:.2f} cores busy on average; runs {walls[2]}) ({ratio:.2f}x); "
          f"outside the passes (start-up, shutdown) {fixed[1]:.1f} / {fixed[2]:.1f} s; per pass "
          f"{per_pass}; passes with 1: {w1['passes']}, with 2: {w2['passes']}", flush=True)
    how = f"best of {len(runs[1])} each, interleaved" if len(runs[1]) > 1 else "one run each"
    rows.append((f"2 workers vs 1, {n}^2 end to end ({how})",
                 f"{ratio:.2f}x ({w1['wall_s']:.1f} / {w2['wall_s']:.1f} s; per pass {per_pass})",
                 ">= 1.7x", ratio >= 1.7))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2048^2 at most (a few minutes)")
    ap.add_argument("--tmp", default="/tmp", help="where the synthetic DTMs and outputs go")
    a = ap.parse_args()
    big = 2048 if a.quick else 16384
    scale_n = 2048 if a.quick else 8192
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

    # the machine's own 2-core scaling of the plane fits, without Dask or I/O: what the
    # 2-vs-1 ratio of a map can approach at best
    ds = _dtm(tmp, scale_n)
    bare = bare_fit_scaling(ds, scale_n)
    print(f"plane fits of 16 tiles in bare processes ({scale_n}^2 DTM): 1 process "
          f"{bare['one_s']:.2f} s, 2 at once {bare['two_s']:.2f} s ({bare['ratio']:.2f}x)", flush=True)
    rows.append(("this machine's own 2-core scaling: the plane fits of 16 tiles in 2 bare "
                 "processes vs 1 (no Dask, no I/O; best of 2)", f"{bare['ratio']:.2f}x",
                 "the ceiling", None))

    # 2 workers against 1 on the same DTM, interleaved (1, 2, 1, 2, ...: the machine's
    # speed drifts), best of three each; start-up and shutdown (interpreter, imports,
    # cluster, input checks, removing the parts) are the same few seconds at any size
    # 16 tiles at least (4096^2 at the default 1024, 2048^2 at 512)
    tile = ("--tile", "512") if scale_n == 2048 else ()
    runs = {1: [], 2: []}
    for w in (1, 2) * 3:
        runs[w].append(run_map(ds, os.path.join(tmp, f"lunarhda_bench_{scale_n}_w{w}"), w, tile))
    _ratio_row(rows, scale_n, runs)

    # the big one (2 workers: the end-to-end target), then 1 worker on it, and the growth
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
    if big != scale_n:
        # one run each (a 1-worker run takes minutes): the same drift caveat as above
        one = run_map(db, os.path.join(tmp, f"lunarhda_bench_{big}_w1"), 1)
        _ratio_row(rows, big, {1: [one], 2: [res]})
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
