"""What the thesis's rows cost: ``lunarhda montecarlo --all`` (the thesis's algorithm beside
ours, issue 27) against ``--all --margins auto`` (ours alone, the campaign before it).

Run: ``python benchmarks/bench_thesis_rows.py [RUNS [REPEATS]]`` (default 50 runs, 2 repeats).
Runs the two commands alternately (A B A B ...; seed 0, 2 workers, the whole command with its
Dask start-up, terrains and report) and prints each wall time, the medians and their ratio.

Measured 2026-12-22 on the shared 2-core machine (other engineers' jobs running; timings swing
30-40 %): A (``--margins auto``) 195 s and 137 s, B (``--all`` default) 267 s and 150 s (the first
pair overlapped a test run of ours); medians 166 s and 208 s, ratio 1.25; the quieter second
pair 1.09. The campaign part alone (``summary.json`` ``elapsed_s``): A 175 / 128 s, B 252 / 139 s.
The thesis's rows reuse each run's scan and plane fit, so they add only maps and designations
without P(safe): 4 records a run beside ours' 5.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time


def one(opts: list[str], runs: int, out: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from lunarhda.cli import main; sys.exit(main(sys.argv[1:]))",
                    "montecarlo", "--all", "--runs", str(runs), "--seed", "0",
                    "--workers", "2", "--no-progress", "--out", out, *opts], check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(runs: int = 50, repeats: int = 2):
    times = {"A --margins auto": [], "B default": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for name, opts in (("A --margins auto", ["--margins", "auto"]), ("B default", [])):
                t = one(opts, runs, os.path.join(tmp, f"{name[0]}{i}"))
                times[name].append(t)
                print(f"{name:<18} repeat {i}: {t:7.1f} s", flush=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    for k, v in med.items():
        print(f"median {k:<18} {v:7.1f} s")
    print(f"ratio B / A: {med['B default'] / med['A --margins auto']:.2f}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
