"""The quadrotor HDA experiment of thesis chapter 4, as a closed-loop simulation.

Surface model (Table 4.1): 2.75 m x 2.13 m at 5 mm, rocks of 0.20, 0.14 and 0.11 m
(diameters; hemispheres) over the upper two thirds, and a smooth 13 deg slant without
rocks over the lower third. Mission: take off, hover 2 m above the model's centre,
capture one SR4000 frame with the pose measured by motion capture, run the HDA (0.2 m
footprint, 10 deg and 0.02 m), fly to the designated cell, descend and touch down.
Touchdown assessment on the true surface: position error to the target, true slope and
largest rock height under the footprint, safe against the tolerances.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ._validate import as_rng, positive_int
from .core.surface import bilinear_at
from .footprint import Footprint
from .hazards import STRATEGIES, HazardThresholds
from .pipeline import HdaConfig, run_hda_points
from .planes import PlaneFitConfig
from .quadrotor import Quadrotor, QuadrotorParams
from .sensors import SR4000, TofCamera, capture
from .terrain import Dem, add_rocks
from .truth import touchdown_truth
from .unresolved import RockModel

__all__ = ["surface_model", "MissionResult", "fly_mission", "run_experiment"]

MODEL_X_M, MODEL_Y_M = 2.75, 2.13
THRESHOLDS = HazardThresholds.from_degrees(10.0, 0.02)
FOOTPRINT = Footprint(0.2)


def surface_model(cell_size_m: float = 0.005) -> Dem:
    """The lunar surface model of Table 4.1 (deterministic layout), z = 0 on the flat."""
    nx = int(round(MODEL_X_M / cell_size_m)) + 1
    ny = int(round(MODEL_Y_M / cell_size_m)) + 1
    y = cell_size_m * np.arange(ny)
    third = MODEL_Y_M / 3.0
    # the slant: the lower third rises at 13 deg towards the model's lower edge
    z = np.tile(np.tan(np.deg2rad(13.0)) * np.clip(third - y, 0.0, None)[:, None], (1, nx))
    dem = Dem(z, cell_size_m)
    rocks = [  # (x, y, diameter)
        (0.35, 1.85, 0.20), (1.05, 1.25, 0.20), (2.35, 1.05, 0.20),
        (0.55, 1.05, 0.14), (1.60, 1.80, 0.14), (2.05, 1.55, 0.14), (1.45, 0.95, 0.14),
        (0.25, 1.35, 0.11), (0.95, 1.95, 0.11), (1.95, 0.90, 0.11), (2.55, 1.90, 0.11),
        (1.25, 1.60, 0.11), (0.75, 1.55, 0.11),
    ]
    c = np.array([(a, b) for a, b, _ in rocks])
    d = np.array([dd for _, _, dd in rocks])
    return add_rocks(dem, c, d, shape="hemisphere")


@dataclass(frozen=True)
class MissionResult:
    """One flight."""

    strategy: str
    status: str
    target_xy_m: tuple[float, float] | None
    touchdown_xy_m: tuple[float, float] | None
    error_m: float
    true_slope_deg: float
    max_rock_height_m: float
    safe: bool
    flight_time_s: float
    trajectory: np.ndarray          # (K, 4): t, x, y, z
    hda: object                     # HdaResult
    frame_points: np.ndarray        # (N, 3) TOF points in the level frame


def _ground(dem: Dem):
    """``(x, y) -> z`` of the true surface (bilinear), clamped to the model's edge."""
    x_min, x_max, y_min, y_max = dem.extent_m

    def z(x, y):
        return bilinear_at(dem.z_m, dem.origin_m[0], dem.origin_m[1], dem.cell_size_m,
                           min(max(x, x_min), x_max), min(max(y, y_min), y_max))
    return z


def fly_mission(dem: Dem, strategy: str, rng=None, *, camera: TofCamera = SR4000,
                altitude_m: float = 2.0, params: QuadrotorParams = QuadrotorParams(),
                gsd_m: float = 0.02) -> MissionResult:
    """Take off, hover, capture, designate, fly there, land; assess on the truth."""
    rng = as_rng(rng)
    ground = _ground(dem)
    cx, cy = 0.5 * MODEL_X_M, 0.5 * MODEL_Y_M
    home = (cx, -0.4, 0.0)                      # the pad beside the model
    q = Quadrotor(home, params, rng=rng)
    trace: list = [(0.0, *home)]
    hover = np.array([cx, cy, altitude_m])
    q.fly_to(hover, tol_m=0.02, settle_s=1.0, timeout_s=20.0, trace=trace)
    frame = capture(dem, camera, q.pose(), rng, measured_pose=q.measured_pose())
    pts = frame.points_world[np.isfinite(frame.points_world).all(axis=1)]
    # the scale model's obstacles (boxes, blocks) are all resolved at the 2 cm grid: no rock
    # below them is declared (P(safe)'s unresolved-rock factor, lunarhda.unresolved)
    cfg = HdaConfig(planes=PlaneFitConfig(footprint=FOOTPRINT), thresholds=THRESHOLDS,
                    strategy=strategy, gsd_m=gsd_m, rock_model=RockModel(0.0))
    hda = run_hda_points(pts, cfg, rng, noise=frame.noise())   # the TOF frame's own noise model
    d = hda.designation
    if not d.ok:
        q.fly_to(np.array([home[0], home[1], 0.3]), timeout_s=20.0, trace=trace)
        return MissionResult(strategy, "no_safe_site", None, None, math.nan, math.nan, math.nan,
                             False, q.t, np.array(trace), hda, pts)
    tgt = np.array([d.x_m, d.y_m])
    q.fly_to(np.array([tgt[0], tgt[1], altitude_m]), tol_m=0.02, settle_s=1.0, timeout_s=20.0, trace=trace)
    # descend at 0.3 m/s by lowering the set point below the surface until contact
    z_sp = altitude_m
    while not q.landed and q.t < 120.0:
        z_sp = max(z_sp - 0.3 * params.dt_s, ground(tgt[0], tgt[1]) - 0.2)
        q.step(np.array([tgt[0], tgt[1], z_sp]), 0.0, ground)
        if int(q.t / params.dt_s) % 10 == 0:
            trace.append((q.t, *q.p))
    trace.append((q.t, *q.p))
    td = (float(q.p[0]), float(q.p[1]))
    tt = touchdown_truth(dem, td[0], td[1], FOOTPRINT, THRESHOLDS)
    return MissionResult(strategy, "landed" if q.landed else "timeout", (float(tgt[0]), float(tgt[1])), td,
                         float(np.hypot(td[0] - tgt[0], td[1] - tgt[1])), tt.slope_deg,
                         tt.max_deviation_m, bool(tt.safe and q.landed), q.t, np.array(trace), hda, pts)


def run_experiment(out_dir: str, strategies=tuple(STRATEGIES), runs: int = 1, seed: int = 0,
                   progress=None) -> dict:
    """Fly every strategy ``runs`` times; write summary.json, summary.md and the plots.

    The plots are ``plotting.experiment_figures``'s. ``progress(message, seconds)``, when
    given, is told before each flight with an estimate of what is left.
    """
    from .io import OutputDir, write_json, write_text
    from .io.errors import require

    positive_int("runs", runs, 1)
    require("matplotlib", "plot", "the experiment's figures")
    from .plotting import experiment_figures

    out = OutputDir(out_dir)  # refuse a bad --out before flying
    dem = surface_model()
    results = []
    total = runs * len(strategies)
    t0 = time.perf_counter()
    for run in range(runs):
        for si, st in enumerate(strategies):
            done = len(results)
            if progress is not None:
                left = (time.perf_counter() - t0) / done * (total - done) if done else None
                progress(f"flying {total} missions ({done} done)", left)
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, si)))
            results.append(fly_mission(dem, st, rng))
    rows = [{"run": i // len(strategies), "strategy": r.strategy, "status": r.status,
             "target": r.target_xy_m, "touchdown": r.touchdown_xy_m,
             "position_error_m": None if math.isnan(r.error_m) else r.error_m,
             "true_slope_deg": None if math.isnan(r.true_slope_deg) else r.true_slope_deg,
             "max_rock_height_m": None if math.isnan(r.max_rock_height_m) else r.max_rock_height_m,
             "safe": r.safe, "flight_time_s": r.flight_time_s} for i, r in enumerate(results)]
    by = {}
    for st in strategies:
        rs = [r for r in results if r.strategy == st]
        by[st] = {"runs": len(rs), "safe": sum(r.safe for r in rs),
                  "safe_rate": sum(r.safe for r in rs) / len(rs),
                  "mean_error_m": float(np.nanmean([r.error_m for r in rs])) if any(
                      np.isfinite(r.error_m) for r in rs) else None}
    md = ["# lunarhda quadrotor HDA experiment (thesis chapter 4, simulated)", "",
          f"Surface model of Table 4.1, SR4000 at 2 m (range noise 0.01 m, Gaussian-filtered), "
          f"footprint {FOOTPRINT.size_m} m, tolerances 10 deg / 0.02 m; {runs} run(s) per strategy, seed {seed}.", "",
          "| strategy | run | touchdown x, y [m] | error [m] | true slope [deg] | max rock/step [m] | safe |",
          "|---|---|---|---|---|---|---|"]
    for row in rows:
        td = row["touchdown"]
        md.append(f"| {row['strategy']} | {row['run']} | "
                  + (f"{td[0]:.2f}, {td[1]:.2f}" if td else "no safe site") + " | "
                  + (f"{row['position_error_m']:.3f}" if row["position_error_m"] is not None else "–") + " | "
                  + (f"{row['true_slope_deg']:.1f}" if row["true_slope_deg"] is not None else "–") + " | "
                  + (f"{row['max_rock_height_m']:.3f}" if row["max_rock_height_m"] is not None else "–")
                  + f" | {'yes' if row['safe'] else 'NO'} |")
    md += ["", "| strategy | safe touchdowns |", "|---|---|"]
    md += [f"| {st} | {v['safe']} / {v['runs']} |" for st, v in by.items()]
    with out as stage:
        files = experiment_figures(stage.path, dem, results, model_size_m=(MODEL_X_M, MODEL_Y_M))
        write_json(stage.file("summary.json"), {"runs": rows, "by_strategy": by, "seed": seed})
        write_text(stage.file("summary.md"), "\n".join(md) + "\n")
    return {"runs": rows, "by_strategy": by, "files": files + ["summary.json", "summary.md"]}
