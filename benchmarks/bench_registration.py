"""Frames registered to the fused map (issue 25): with against without, same seeds.

Dispersed descents as the descent campaign draws them (``descentcampaign._run_config``:
site, azimuth, flight path angle, initial state; then the navigation bias and jitter),
each flown twice on the same seed: ``registration="none"`` (the baseline) and
``"auto"``. Per descent, at the last frame: the disagreement term (median over the map of
the frames' spread), the fused sigma (median over the map), the misregistration RMS of
the frames before / after the correction (truth), the target's ground error (where the
map's ground under the target truly is against where the vehicle lands: the final map
registered to the reference DEM resampled on its grid gives the map's own offset), the
touchdown truly safe by both rules; and the registration's share of the frame time.
Medians over the descents, ratios auto / none.

    PYTHONPATH=src python benchmarks/bench_registration.py [--runs 3] [--frames 6] [--terrains lunar-rough,...]

Measured (2 shared cores, numba cached; lunar-rough, lunar-steep and rough x 3 runs,
6 frames, seed 0; medians over the 9 descents, auto / none): the disagreement term at
the last frame 0.067 -> 0.030 m (0.44), the fused sigma 0.082 -> 0.040 m (0.49), the
frames' misregistration RMS 0.22 m -> 0.009 m after the correction (0.04); 39 of 45
frames registered, 6 height-only (featureless), none refused. The target's ground error
grows, 0.22 -> 0.31 m (1.40): the registered map is anchored to the first frame's
attitude error (about 1000 m x 0.35 mrad) while the touchdown flies on navigation alone,
and an unregistered map is dominated by the late, short-range frames. Truly safe: 2 and
2 of 9. Frame time (load average about 2-3): registration 22.7 ms of a 75 ms median
frame with it, against 319 ms without (0.24: P(safe) is slower on the blurred,
higher-sigma map).
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np


def _ground_error(res, reference) -> float:
    """Horizontal distance (m) between the true ground under the map's target and the true touchdown."""
    from lunarhda.registration import _bilinear, register_dems
    from lunarhda.terrain import Dem

    m = res.map
    X, Y = np.meshgrid(m.x_m, m.y_m)
    s = reference.cell_size_m
    truth = Dem(_bilinear(reference.z_m, (X - reference.origin_m[0]) / s, (Y - reference.origin_m[1]) / s),
                m.cell_size_m, m.origin_m)
    reg = register_dems(m, truth)
    if not reg.applied:
        return math.nan
    # map content at p is truly at p + shift: the target's ground at target + shift
    gx = res.target_xy_m[0] + reg.shift_m[0]
    gy = res.target_xy_m[1] + reg.shift_m[1]
    return float(math.hypot(gx - res.touchdown.xy_m[0], gy - res.touchdown.xy_m[1]))


def main():
    from dataclasses import replace

    from lunarhda.descent import DescentConfig, simulate_descent
    from lunarhda.descentcampaign import DescentCampaignConfig, _run_config
    from lunarhda.scenarios import make_scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--terrains", default="lunar-rough,lunar-steep,rough")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    terrains = a.terrains.split(",")
    base = DescentConfig(frames=a.frames)
    ccfg = DescentCampaignConfig(tuple(terrains), runs=a.runs, seed=a.seed, descent=base)
    simulate_descent(make_scenario("lunar-smooth", 0).dem, DescentConfig(frames=2, map_size_m=12.0), 0)   # compile
    rows = {"none": [], "auto": []}
    for ti, name in enumerate(terrains):
        dem = make_scenario(name, 0).dem
        for r in range(a.runs):
            for mode in ("none", "auto"):           # interleaved, same seed
                rng = np.random.default_rng(np.random.SeedSequence(a.seed, spawn_key=(ti, r)))
                cfg = replace(_run_config(ccfg, dem, rng), registration=mode)
                t0 = time.perf_counter()
                res = simulate_descent(dem, cfg, rng)
                wall = time.perf_counter() - t0
                fl = res.frames[-1]
                sig = res.height_sigma_m[np.isfinite(res.height_sigma_m)]
                later = res.frames[1:]
                row = {"terrain": name, "run": r, "disagreement_m": fl.disagreement_m,
                       "sigma_m": float(np.median(sig)) if sig.size else math.nan,
                       "mis_before_m": statistics.median(f.misregistration_rms_m for f in later) if later else 0.0,
                       "mis_after_m": statistics.median(f.residual_rms_m for f in later) if later else 0.0,
                       "ground_error_m": _ground_error(res, dem), "safe": res.touchdown.safe,
                       "registered": sum(f.registration == "registered" for f in later), "frames": len(later),
                       "height_only": sum(f.registration.startswith("height only") for f in later),
                       "register_ms": statistics.median(f.stage_ms.get("register", 0.0) for f in res.frames),
                       "frame_ms": statistics.median(f.processing_ms for f in res.frames), "wall_s": wall}
                rows[mode].append(row)
                print(f"{name:12s} run {r} {mode:4s}: disagreement {row['disagreement_m']:.4f} m, sigma "
                      f"{row['sigma_m']:.4f} m, misregistration {row['mis_before_m']:.3f} -> "
                      f"{row['mis_after_m']:.3f} m, "
                      f"ground error {row['ground_error_m']:.3f} m, safe {row['safe']}, registered "
                      f"{row['registered']}/{row['frames']}, register {row['register_ms']:.1f} ms of "
                      f"{row['frame_ms']:.0f} ms, {wall:.1f} s", flush=True)
    print()
    print(f"{'median over ' + str(len(rows['none'])) + ' descents':32s} {'none':>9s} {'auto':>9s} {'auto/none':>9s}")
    for key in ("disagreement_m", "sigma_m", "mis_before_m", "mis_after_m", "ground_error_m", "frame_ms"):
        n = float(np.nanmedian([x[key] for x in rows["none"]]))
        u = float(np.nanmedian([x[key] for x in rows["auto"]]))
        print(f"{key:32s} {n:9.4f} {u:9.4f} {u / n if n else math.nan:9.2f}")
    print(f"{'truly safe (both rules)':32s} {sum(x['safe'] for x in rows['none']):9d} "
          f"{sum(x['safe'] for x in rows['auto']):9d}")
    print(f"{'frames registered':32s} {'':9s} {sum(x['registered'] for x in rows['auto']):5d}/"
          f"{sum(x['frames'] for x in rows['auto'])} (height only: {sum(x['height_only'] for x in rows['auto'])})")
    reg_ms = statistics.median(x["register_ms"] for x in rows["auto"])
    print(f"{'register ms (median frame)':32s} {'':9s} {reg_ms:9.1f}")


if __name__ == "__main__":
    main()
