"""``lunarhda designate`` end to end: the Kinect frame and a 10 k-point cloud (issue 22).

Run: ``python benchmarks/bench_cli.py [--repeats 3] [--baseline-src DIR] [--exact]``.

Every case is timed two ways: warm, by calling ``lunarhda.cli.main`` in a worker process
that has already run it once (imports, numba caches and per-process tables loaded), and
as a fresh subprocess (``python -m lunarhda.cli``: the fixed cost included). With
``--baseline-src`` (another tree's ``src``, e.g. ``git archive main src | tar -x -C
/tmp/base``) a second worker runs the same cases from that tree, interleaved with this
one (A, B, A, B, ...), and the table gives both medians and the ratio. Also printed: the
levelling alone (``level_points`` on the Kinect frame), the stage times of
``result.json`` and the method ``--method auto`` chose.

Cases: the Kinect frame with the README's quadrotor-scale settings at 1 cm
(``kinect-1cm``) and at the cloud's own spacing (``kinect-native``, 511 x 534 cells with a
67 x 67 window: where the exact LMedS took 14-60 s), both ``--level estimate`` (plain
defaults refuse the frame: a 5 m footprint on a 1.6 m scene; ``--level auto`` answers no
safe site, as designed); the 10 k-point scan of the Table 3.1 DEM with plain defaults,
with ``--margin none --noise none``, and with figures. ``--exact`` adds
``kinect-native --method exact`` (slow: the reference, not a default).

Measured on the 2-core development machine shared with other jobs (timings swing by
30-40 % and more), medians of 3, one bench process driving main's tree and this branch
interleaved (``--baseline-src`` = ``git archive main src``), seconds:

=========================================  =======  ========  =======
case                                        main     branch    ratio
=========================================  =======  ========  =======
level_points kinect, --level estimate        0.857    0.100     8.6x
level_points kinect, --level auto            0.779    0.100     7.8x
kinect-1cm, warm                             2.24     1.83      1.2x
kinect-1cm with figures, warm                6.15     2.96      2.1x
kinect-native, warm (main: exact 10.9 s)    16.5      2.90      5.7x
kinect-native, subprocess                   41.7     18.6       2.2x
10k default --no-figures, warm               0.81     0.75      1.1x
10k --margin none --noise none, warm         0.18     0.135     1.3x
10k with figures, warm                       3.21     1.40      2.3x
10k with figures, subprocess                 5.40     3.61      1.5x
=========================================  =======  ========  =======

What is left is mostly P(safe) (not touched here): the first P(safe) of a process spends
15-30 s in ``unresolved._critical_areas_cached`` on the Kinect frame (0.4-1.2 s warm),
which dominates every Kinect subprocess; the returns' noise estimate
(``sampling.EmpiricalNoise``, 0.7 of the 0.9 s "regrid" stage) and P(safe) itself
(0.4-0.6 s) dominate the warm Kinect and 10 k runs. A subprocess pays about 1.9 s of
imports and numba cache loads (``python -X importtime``: ``lunarhda.pipeline`` 1.8 s, of
which ``unresolved``'s SciPy imports 0.8 s).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
KINECT = os.path.join(ROOT, "data", "depth", "frame_20121214T142255.814212.pcd")
QUAD = ["--level", "estimate", "--footprint", "0.2", "--slope-tol", "10", "--roughness-tol", "0.02"]


def cases(cloud: str, exact: bool) -> dict:
    c = {"kinect-1cm": [KINECT, *QUAD, "--gsd", "0.01", "--no-figures"],
         "kinect-1cm figures": [KINECT, *QUAD, "--gsd", "0.01"],
         "kinect-native": [KINECT, *QUAD, "--no-figures"],
         "10k default": [cloud, "--no-figures"],
         "10k margin/noise none": [cloud, "--no-figures", "--margin", "none", "--noise", "none"],
         "10k figures": [cloud]}
    if exact:
        c["kinect-native exact"] = [KINECT, *QUAD, "--no-figures", "--method", "exact"]
    return c


# ------------------------------------------------------------------ the worker

def _worker():
    """Read one JSON request per line, answer one JSON line (run from the tree under test)."""
    from lunarhda.cli import main

    for line in sys.stdin:
        req = json.loads(line)
        if req["kind"] == "level":
            import numpy as np

            from lunarhda.io import read
            from lunarhda.level import level_points

            cloud = read(KINECT)
            t0 = time.perf_counter()
            level_points(cloud, req["mode"], slope_tolerance_rad=float(np.deg2rad(10)), rng=0)
            ans = {"s": time.perf_counter() - t0}
        else:
            out = req["argv"][req["argv"].index("--out") + 1]
            buf_o, buf_e = io.StringIO(), io.StringIO()
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(buf_o), contextlib.redirect_stderr(buf_e):
                rc = main(req["argv"])
            dt = time.perf_counter() - t0
            rec = {}
            if os.path.exists(os.path.join(out, "result.json")):
                with open(os.path.join(out, "result.json")) as f:
                    rec = json.load(f)
            ans = {"s": dt, "rc": rc, "timings_ms": rec.get("timings_ms", {}),
                   "method": rec.get("parameters", {}).get("lmeds", {}).get("method"),
                   "about": [ln for ln in buf_e.getvalue().splitlines() if "about" in ln]}
        sys.stdout.write(json.dumps(ans) + "\n")
        sys.stdout.flush()


class Tree:
    """A warm worker process running one source tree's lunarhda."""

    def __init__(self, label: str, src: str):
        self.label, self.src = label, src
        env = dict(os.environ, PYTHONPATH=src)
        self.env = env
        self.p = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker"], env=env,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT)

    def ask(self, req: dict) -> dict:
        self.p.stdin.write(json.dumps(req) + "\n")
        self.p.stdin.flush()
        return json.loads(self.p.stdout.readline())

    def subprocess_s(self, argv) -> tuple[float, list]:
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "lunarhda.cli", *argv], env=self.env, cwd=ROOT,
                           capture_output=True, text=True)
        return time.perf_counter() - t0, [ln for ln in r.stderr.splitlines() if "about" in ln]

    def close(self):
        self.p.stdin.close()
        self.p.wait()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline-src", default=None, help="another tree's src/ to compare against")
    ap.add_argument("--exact", action="store_true", help="also time kinect-native --method exact")
    ap.add_argument("--only", default=None, help="comma-separated case names")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        return _worker()
    tmp = tempfile.mkdtemp(prefix="bench_cli_")
    import numpy as np

    sys.path.insert(0, os.path.join(ROOT, "src"))
    from lunarhda.lidar import LidarConfig, scan
    from lunarhda.terrain import table31_scenario

    cloud = os.path.join(tmp, "cloud10k.npy")
    np.save(cloud, scan(table31_scenario(0).dem, LidarConfig(), 3).points)
    trees = [Tree("branch", os.path.join(ROOT, "src"))]
    if a.baseline_src:
        trees.insert(0, Tree("main", os.path.abspath(a.baseline_src)))
    cs = cases(cloud, a.exact)
    if a.only:
        cs = {k: v for k, v in cs.items() if k in a.only.split(",")}
    print(f"lunarhda designate benchmark: {os.cpu_count()} CPUs, repeats {a.repeats}, trees "
          + ", ".join(f"{t.label}={t.src}" for t in trees))
    rows = []
    for mode in ("estimate", "auto"):
        for t in trees:
            t.ask({"kind": "level", "mode": mode})                   # warm-up
        res = {t.label: [] for t in trees}
        for _ in range(max(3, a.repeats)):
            for t in trees:
                res[t.label].append(t.ask({"kind": "level", "mode": mode})["s"])
        rows.append((f"level_points kinect --level {mode}", {k: statistics.median(v) for k, v in res.items()}))
        print(f"  {rows[-1][0]}: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in rows[-1][1].items()))
    for name, argv0 in cs.items():
        warm = {t.label: [] for t in trees}
        sub = {t.label: [] for t in trees}
        info = {}
        for t in trees:
            argv = ["designate", *argv0, "--out", os.path.join(tmp, f"{t.label}-{name.replace(' ', '_')}")]
            info[t.label] = t.ask({"kind": "run", "argv": argv})    # warm-up (and the record)
        reps = 1 if "exact" in name else a.repeats
        for _ in range(reps):
            for t in trees:
                argv = ["designate", *argv0, "--out", os.path.join(tmp, f"{t.label}-{name.replace(' ', '_')}")]
                r = t.ask({"kind": "run", "argv": argv})
                warm[t.label].append(r["s"])
                info[t.label] = r
            for t in trees:
                argv = ["designate", *argv0, "--out", os.path.join(tmp, f"s{t.label}-{name.replace(' ', '_')}")]
                s, about = t.subprocess_s(argv)
                sub[t.label].append(s)
                info[t.label]["sub_about"] = about
        print(f"\n  {name}: designate {' '.join(os.path.basename(x) for x in argv0)}")
        for t in trees:
            i = info[t.label]
            tm = "  ".join(f"{k} {v:.0f}" for k, v in i["timings_ms"].items())
            print(f"    {t.label:7s} warm {statistics.median(warm[t.label]):6.2f} s  subprocess "
                  f"{statistics.median(sub[t.label]):6.2f} s  exit {i['rc']}  method {i['method']}  [ms] {tm}")
            for ln in i["about"] + i["sub_about"]:
                print(f"            printed: {ln}")
        rows.append((f"{name} warm", {k: statistics.median(v) for k, v in warm.items()}))
        rows.append((f"{name} subprocess", {k: statistics.median(v) for k, v in sub.items()}))
    print("\nsummary (medians, seconds)")
    labels = [t.label for t in trees]
    print(f"  {'case':44s} " + " ".join(f"{x:>9s}" for x in labels) + ("   ratio" if len(labels) == 2 else ""))
    for name, v in rows:
        line = f"  {name:44s} " + " ".join(f"{v[x]:9.3f}" for x in labels)
        if len(labels) == 2:
            line += f"  {v[labels[0]] / v[labels[1]]:6.2f}x"
        print(line)
    for t in trees:
        t.close()


if __name__ == "__main__":
    main()
