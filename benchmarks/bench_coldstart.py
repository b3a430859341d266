"""Cold start (issue 22): the first ``designate`` / ``demo`` after a fresh install.

Run: ``python benchmarks/bench_coldstart.py [--repeats N] [--baseline-src DIR]``.

A fresh install is simulated by an empty numba cache (``NUMBA_CACHE_DIR`` = a new
folder); every figure is the wall time of a separate ``lunarhda`` process, started from
this one. Per repeat, interleaved:

* ``designate cold``: ``designate`` of a 10 000-point cloud, ``--no-figures``, on an empty cache;
* ``demo cold``: ``demo --no-figures`` on an empty cache;
* ``warmup cold``: ``lunarhda warmup`` on an empty cache (what ``make demo`` runs first), and
  ``warmup cold, one process`` (``--jobs 1``, the baseline of the second process);
* ``warmup again``: a second ``warmup`` on that cache (it compiles nothing);
* ``designate after warmup``, ``demo after warmup``: on that cache.

With ``--baseline-src DIR`` (a source tree of an earlier commit, e.g. ``git archive main
src | tar -x -C /tmp/base``) the cold designate and demo also run from that tree, in the
same loop: the ratios of the two are what this change does to a cold run. The machine is
shared by several engineers: quote the medians and ratios, rerun the absolute figures on
a quiet machine.

Measured (issue 22; 2 cores shared with other engineers' jobs, load 2-4, so absolute
figures swing by half; one repeat, interleaved in one process; "before" = the parent
commit's src via ``--baseline-src``):

============================== ======= ======= =====
run                             before   after ratio
============================== ======= ======= =====
designate 10k points, cold      202.8 s 140.0 s 1.45x
demo, cold                      129.5 s 100.4 s 1.29x
warmup, cold (all commands)           - 150.7 s
warmup again                          -   6.1 s 24.6x
designate 10k after warmup            -   2.5 s 56x faster than cold
demo after warmup                     -   7.0 s 14x faster than cold
============================== ======= ======= =====
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")


def _time(src: str, cache: str, *argv) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=os.path.abspath(src))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", "from lunarhda.cli import console_main; console_main()",
                        *map(str, argv)], env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(map(str, argv))}: exit {p.returncode}\n{p.stderr[-2000:]}")
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--baseline-src", default=None, metavar="DIR",
                    help="the src/ of an earlier commit, timed cold in the same loop")
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="bench-coldstart-")
    try:
        rng = np.random.default_rng(0)
        n = 10_000
        cloud = os.path.join(work, "cloud10k.npy")
        np.save(cloud, np.column_stack([rng.uniform(0, 40, n), rng.uniform(0, 40, n), rng.normal(0, 0.02, n)]))
        times: dict[str, list[float]] = {}

        def rec(key, src, cache, *args):
            out = os.path.join(work, f"out-{len(times.get(key, []))}-{key.replace(' ', '-')}")
            t = _time(src, cache, *args, *(("--out", out) if args[0] != "warmup" else ()))
            times.setdefault(key, []).append(t)
            print(f"  {key:<32} {t:7.1f} s", flush=True)

        def fresh():
            return tempfile.mkdtemp(prefix="nbc-", dir=work)

        for i in range(a.repeats):
            print(f"repeat {i + 1}/{a.repeats}", flush=True)
            trees = [("", SRC)] + ([("baseline ", a.baseline_src)] if a.baseline_src else [])
            for tag, src in trees:
                rec(f"{tag}designate cold", src, fresh(), "designate", cloud, "--no-figures")
                rec(f"{tag}demo cold", src, fresh(), "demo", "--no-figures")
            rec("warmup cold, one process", SRC, fresh(), "warmup", "--jobs", "1")
            cache = fresh()
            rec("warmup cold", SRC, cache, "warmup")
            rec("warmup again", SRC, cache, "warmup")
            rec("designate after warmup", SRC, cache, "designate", cloud, "--no-figures")
            rec("demo after warmup", SRC, cache, "demo", "--no-figures")
        med = {k: statistics.median(v) for k, v in times.items()}
        print("\nmedians (s) and ratios")
        for k, v in med.items():
            print(f"  {k:<32} {v:7.1f}")
        for cmd in ("designate", "demo"):
            print(f"  {cmd}: cold / after warmup = {med[f'{cmd} cold'] / med[f'{cmd} after warmup']:.1f}x")
            if a.baseline_src:
                print(f"  {cmd}: baseline cold / cold = {med[f'baseline {cmd} cold'] / med[f'{cmd} cold']:.2f}x")
        print(f"  warmup: cold / again = {med['warmup cold'] / med['warmup again']:.1f}x")
        print(f"  warmup cold: one process / two (--jobs 2) = "
              f"{med['warmup cold, one process'] / med['warmup cold']:.2f}x")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
