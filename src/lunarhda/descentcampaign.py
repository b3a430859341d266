"""Descent campaigns: many simulated descents per terrain, on Dask, resumable (issues 13, 25).

Each run draws a dispersed initial state and a navigation error, flies
``descent.simulate_descent`` and scores, on the reference DEM, both the multi-frame
re-designation and the single-shot designation of the first frame of the *same* run
(same measurement, same navigation error, same seed): a paired comparison.

**Geometry** (issue 25): a campaign that can tell the two strategies apart needs a safe
site in reach. The divert budget of each run is set so that the divert envelope at the
first frame, from rest, has radius ``Dispersion.envelope_radius_m`` (``max_accel_mps2 =
6 R / T^2`` with ``T`` the run's approach time: the terrains are 100 m, a real envelope of
hundreds of metres would not fit); the fused map is the square around the nominal site
that covers that envelope (the intersection of the two discs of ``descent.reachable``
for the dispersed initial offset and rate) plus the lander's extent and one cell; the
terrain's declared safe zone (``Scenario.safe_zone``, gentle and rock-free) is placed
with its centre at an offset drawn uniformly inside that envelope, i.e. the nominal site
is the zone's centre minus the offset (redrawn until the map fits on the terrain with
``site_margin_m`` to spare). A truly safe site is therefore in reach at the first frame
of every run, wherever the strategies then go.

Dispersion per run (``Dispersion``): the approach azimuth uniform over a full turn; the
flight path angle uniform in ``flight_path_angle_rad``; the initial lateral offset and
rate Gaussian (1 sigma per axis, redrawn until the nominal site is reachable); the zone's
offset as above. The navigation bias and jitter are ``DescentConfig.navigation``'s.

Run ``r`` of terrain ``i`` draws from ``SeedSequence(seed, spawn_key=(i, r))``: the
records do not depend on the number of workers or the order of completion (the ``t_*``
timing fields are the only ones that do). ``workers=0`` runs in this process.

**Resume**: the campaign runs through ``montecarlo.run_parts``, Monte Carlo's one resume
scheme and Dask runner: ``campaign.json`` (the parameters), one ``parts/<terrain>__<run>.json``
per finished descent written atomically as it finishes, then ``runs.json``,
``summary.json`` and ``report.md``. A killed campaign rerun with ``resume=True``
(``--resume``) computes only the missing descents. Dask starts its workers with
``spawn``: a script that calls ``run_descent_campaign`` with workers must do so under
``if __name__ == "__main__":``.

**Statistics** (``summarise_descents``): per terrain and over all, for each strategy the
rates (95 % Wilson) of a truly safe touchdown (both rules, and each rule), of a false-safe
claim (the last frame, single shot: the first, said a site with P(safe) >= ``min_p_safe``
was in reach, and the touchdown was unsafe) and of "no safe site"; and for each the exact
McNemar test of the paired runs (``scipy.stats.binomtest`` of the discordant pairs
against 1/2, two-sided).
"""
from __future__ import annotations

import functools
import json
import math
import os
import tempfile
from dataclasses import dataclass, replace

import numpy as np

from ._validate import in_range, non_negative, positive, positive_int
from .descent import Approach, DescentConfig, reachable, simulate_descent
from .scenarios import ALL_SCENARIOS, SCENARIOS, make_scenario

__all__ = ["Dispersion", "DescentCampaignConfig", "run_descent", "run_descent_batch", "run_descent_campaign",
           "summarise_descents", "mcnemar", "report_lines", "campaign_record", "load_descent_runs",
           "CAMPAIGN_TERRAINS", "RECORD_KEYS"]

#: the default terrains: the thesis's five and the margins work's carpets and rolling ground
CAMPAIGN_TERRAINS = SCENARIOS + ("rock-carpet", "rock-carpet-sparse", "rock-carpet-dense", "rolling")

#: the fields of a per-descent record, in order (``t_*``: timings, the only ones that vary)
RECORD_KEYS = (
    "terrain", "run", "site_x_m", "site_y_m", "zone_offset_x_m", "zone_offset_y_m", "azimuth_deg",
    "flight_path_angle_deg", "max_accel_mps2", "map_size_m", "n_retargets", "divert_m",
    "final_choice_height_m",
    "multi_safe", "multi_lander_safe", "multi_disc_safe", "multi_status", "multi_p_safe", "multi_in_zone",
    "single_safe", "single_lander_safe", "single_disc_safe", "single_status", "single_p_safe", "single_in_zone",
    "position_error_m", "n_unreachable_rejections", "lateral_delta_v_mps", "divert_extra_delta_v_mps",
    "max_divert_accel_mps2", "propellant_fraction", "terminal_s",
    "t_median_frame_ms", "t_max_frame_ms", "frame_period_ms",
    "registration", "n_frames_registered", "n_frames_height_only", "misregistration_rms_m", "residual_rms_m",
    "last_disagreement_m",
)


@dataclass(frozen=True)
class Dispersion:
    """Initial-state dispersion and geometry of a campaign (module docstring).

    Parameters
    ----------
    flight_path_angle_rad : (float, float), rad
        Range of the flight path angle (30-45 deg).
    envelope_radius_m : float, m
        Radius of the divert envelope at the first frame, from rest (8 m); sets each
        run's divert budget and, with the lander, the map's size.
    initial_offset_sigma_m : float, m
        Lateral offset from the nominal path at the first frame, 1 sigma per axis (1 m).
    initial_rate_sigma_mps : float, m/s
        Lateral offset rate, 1 sigma per axis (0.02 m/s).
    site_margin_m : float, m
        The map stays this far inside the terrain (2 m).

    Examples
    --------
    >>> Dispersion(envelope_radius_m=8.0).envelope_radius_m
    8.0
    """

    flight_path_angle_rad: tuple[float, float] = (math.radians(30.0), math.radians(45.0))
    envelope_radius_m: float = 8.0
    initial_offset_sigma_m: float = 1.0
    initial_rate_sigma_mps: float = 0.02
    site_margin_m: float = 2.0

    def __post_init__(self):
        lo, hi = (float(v) for v in self.flight_path_angle_rad)
        in_range("flight_path_angle_rad[0]", lo, 0.0, math.pi / 2, lo_open=True, hi_open=True)
        in_range("flight_path_angle_rad[1]", hi, lo, math.pi / 2, hi_open=True)
        object.__setattr__(self, "flight_path_angle_rad", (lo, hi))
        positive("envelope_radius_m", self.envelope_radius_m)
        non_negative("initial_offset_sigma_m", self.initial_offset_sigma_m)
        non_negative("initial_rate_sigma_mps", self.initial_rate_sigma_mps)
        non_negative("site_margin_m", self.site_margin_m)


@dataclass(frozen=True)
class DescentCampaignConfig:
    """What a descent campaign runs.

    Parameters
    ----------
    terrains : tuple of str
        Built-in terrains (``scenarios.ALL_SCENARIOS``; default ``CAMPAIGN_TERRAINS``).
    runs : int
        Descents per terrain.
    seed : int
        Master seed of the dispersions, navigation errors and lidar noise.
    terrain_seed : int
        Seed of the terrains (the truth, fixed across runs).
    descent : DescentConfig
        Everything else; its approach azimuth and flight path angle, divert budget,
        ``map_size_m``, ``site_xy_m`` and initial state are replaced per run.
    dispersion : Dispersion
    """

    terrains: tuple[str, ...] = CAMPAIGN_TERRAINS
    runs: int = 10
    seed: int = 0
    terrain_seed: int = 0
    descent: DescentConfig = DescentConfig()
    dispersion: Dispersion = Dispersion()

    def __post_init__(self):
        if not self.terrains:
            raise ValueError("terrains must name at least one terrain")
        for t in self.terrains:
            if t not in ALL_SCENARIOS:
                raise ValueError(f"unknown terrain {t!r}; choose from {', '.join(ALL_SCENARIOS)}")
        if len(set(self.terrains)) != len(self.terrains):
            raise ValueError(f"terrains must be unique, got {list(self.terrains)}")
        positive_int("runs", self.runs, 1)
        if int(self.seed) < 0 or int(self.terrain_seed) < 0:
            raise ValueError(f"seeds must be >= 0, got {self.seed}, {self.terrain_seed}")
        if not isinstance(self.descent, DescentConfig):
            raise TypeError(f"descent must be a DescentConfig, got {type(self.descent).__name__}")
        if not isinstance(self.dispersion, Dispersion):
            raise TypeError(f"dispersion must be a Dispersion, got {type(self.dispersion).__name__}")

    def tasks(self) -> list[tuple[int, int]]:
        return [(i, r) for i in range(len(self.terrains)) for r in range(self.runs)]


# --------------------------------------------------------------------------- one run

def _run_config(cfg: DescentCampaignConfig, scen, rng) -> tuple[DescentConfig, np.ndarray]:
    """The run's DescentConfig and the zone centre's offset from its nominal site."""
    d, base = cfg.dispersion, cfg.descent
    az = float(rng.uniform(-math.pi, math.pi))
    fpa = float(rng.uniform(*d.flight_path_angle_rad))
    ap: Approach = replace(base.approach, azimuth_rad=az, flight_path_angle_rad=fpa)
    T = ap.duration_s
    R = d.envelope_radius_m
    a_max = 6.0 * R / (T * T)
    for _ in range(1000):       # an initial state whose plan to the nominal site is feasible
        off = rng.normal(0.0, d.initial_offset_sigma_m, 2) if d.initial_offset_sigma_m > 0 else np.zeros(2)
        rate = rng.normal(0.0, d.initial_rate_sigma_mps, 2) if d.initial_rate_sigma_mps > 0 else np.zeros(2)
        if reachable(np.zeros(2), off, rate, T, a_max):
            break
    else:
        raise ValueError(f"initial offsets of {d.initial_offset_sigma_m:g} m / rates of {d.initial_rate_sigma_mps:g} "
                         f"m/s (1 sigma) rarely leave the nominal site inside a {R:g} m envelope; lower them")
    # the envelope at the first frame: two discs of radius R (descent.reachable)
    c1, c2 = off + (2.0 / 3.0) * T * rate, off + (1.0 / 3.0) * T * rate
    s = base.cell_size_m
    half = max(np.abs(c1).max(), np.abs(c2).max()) + R + base.lander.extent_m + s
    half = s * math.ceil(half / s)
    x0, x1, y0, y1 = scen.dem.extent_m
    m = half + d.site_margin_m
    zc = np.array(scen.safe_zone.center_m)
    for _ in range(10000):      # the zone's centre uniform inside the envelope, the map on the terrain
        q = c1 + rng.uniform(-R, R, 2)
        site = zc - q
        if (reachable(q, off, rate, T, a_max) and x0 + m <= site[0] <= x1 - m and y0 + m <= site[1] <= y1 - m):
            break
    else:
        raise ValueError(f"terrain {scen.name!r}: a {2 * half:g} m map around a {R:g} m envelope holding its safe "
                         f"zone does not fit on the {x1 - x0:g} x {y1 - y0:g} m terrain; lower envelope_radius_m")
    dv = replace(base.divert, max_accel_mps2=a_max)
    run = replace(base, approach=ap, divert=dv, map_size_m=2.0 * half, site_xy_m=(float(site[0]), float(site[1])),
                  initial_offset_m=tuple(off), initial_rate_mps=tuple(rate))
    return run, q


def run_descent(cfg: DescentCampaignConfig, terrain_index: int, run: int, scenario=None) -> dict:
    """One run: the record of both strategies' touchdowns (``RECORD_KEYS``; module docstring)."""
    import numba

    numba.set_num_threads(1)
    name = cfg.terrains[terrain_index]
    if scenario is None:
        scenario = make_scenario(name, cfg.terrain_seed)
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(terrain_index, run)))
    dcfg, q = _run_config(cfg, scenario, rng)
    res = simulate_descent(scenario.dem, dcfg, rng)
    td, ss, term = res.touchdown, res.single_shot, res.terminal
    pm = res.processing_ms
    zone = scenario.safe_zone
    rec = {
        "terrain": name, "run": run, "site_x_m": dcfg.site_xy_m[0], "site_y_m": dcfg.site_xy_m[1],
        "zone_offset_x_m": float(q[0]), "zone_offset_y_m": float(q[1]),
        "azimuth_deg": math.degrees(dcfg.approach.azimuth_rad),
        "flight_path_angle_deg": math.degrees(dcfg.approach.flight_path_angle_rad),
        "max_accel_mps2": dcfg.divert.max_accel_mps2, "map_size_m": dcfg.map_size_m,
        "n_retargets": res.n_retargets, "divert_m": res.divert_m,
        "final_choice_height_m": res.final_choice_height_m,
        "multi_safe": td.safe, "multi_lander_safe": td.lander_safe, "multi_disc_safe": td.disc_safe,
        "multi_status": res.frames[-1].status, "multi_p_safe": res.frames[-1].p_safe,
        "multi_in_zone": bool(zone.contains(*res.target_xy_m)),
        "single_safe": ss.safe, "single_lander_safe": ss.lander_safe, "single_disc_safe": ss.disc_safe,
        "single_status": res.frames[0].status, "single_p_safe": res.frames[0].p_safe,
        "single_in_zone": bool(zone.contains(*res.single_shot_target_xy_m)),
        "position_error_m": td.position_error_m,
        "n_unreachable_rejections": sum(1 for f in res.frames if f.rejected),
        "lateral_delta_v_mps": term.lateral_delta_v_mps,
        "divert_extra_delta_v_mps": float(sum(r.extra_delta_v_mps for r in res.retargets if r.frame > 0)),
        "max_divert_accel_mps2": term.max_divert_accel_mps2, "propellant_fraction": term.propellant_fraction,
        "terminal_s": term.duration_s,
        "t_median_frame_ms": float(np.median(pm)), "t_max_frame_ms": float(pm.max()),
        "frame_period_ms": 1e3 * dcfg.frame_period_s,
    }
    # the frames after the first, registered to the map or not (``FrameLog``: from the truth)
    later = res.frames[1:]
    med = (lambda v: float(np.nanmedian(v)) if len(v) and np.isfinite(v).any() else None)  # noqa: E731
    rec.update({
        "registration": dcfg.registration,
        "n_frames_registered": sum(1 for f in later if f.registration == "registered"),
        "n_frames_height_only": sum(1 for f in later if f.registration.startswith("height only")),
        "misregistration_rms_m": med(np.array([f.misregistration_rms_m for f in later], float)),
        "residual_rms_m": med(np.array([f.residual_rms_m for f in later], float)),
        "last_disagreement_m": (float(res.frames[-1].disagreement_m)
                                if math.isfinite(res.frames[-1].disagreement_m) else None),
    })
    return {k: rec[k] for k in RECORD_KEYS}


def run_descent_batch(cfg: DescentCampaignConfig, terrain_index: int, runs: tuple[int, ...],
                      scenario) -> list[tuple[int, list[dict]]]:
    """The Dask task (``montecarlo.run_parts``): a few descents of one terrain."""
    return [(r, [run_descent(cfg, terrain_index, r, scenario)]) for r in runs]


# --------------------------------------------------------------------------- the campaign

def _part_name(cfg: DescentCampaignConfig, ti: int, run: int) -> str:
    return f"{cfg.terrains[ti]}__{run:05d}.json"


def _write_part(path: str, records: list[dict]):
    from .io import nan_to_none, write_json

    write_json(path, nan_to_none({"records": records}))


def _read_part(path: str) -> list[dict]:
    with open(path) as fh:
        return json.load(fh)["records"]


def _part_ok(cfg: DescentCampaignConfig, path: str, ti: int, run: int) -> bool:
    recs = _read_part(path)
    return (len(recs) == 1 and tuple(recs[0]) == RECORD_KEYS and recs[0]["terrain"] == cfg.terrains[ti]
            and recs[0]["run"] == run)


def load_descent_runs(out_dir: str) -> list[dict]:
    """The per-descent records of a campaign directory (``runs.json``, else its parts)."""
    path = os.path.join(out_dir, "runs.json")
    if os.path.exists(path):
        with open(path) as fh:
            return json.load(fh)["runs"]
    parts = os.path.join(out_dir, "parts")
    return [r for n in sorted(os.listdir(parts)) if n.endswith(".json") for r in _read_part(os.path.join(parts, n))]


def run_descent_campaign(cfg: DescentCampaignConfig, out_dir: str | None = None, *, workers: int | None = None,
                         scheduler: str | None = None, resume: bool = False, progress: bool = False,
                         _stop_after: int | None = None) -> tuple[list[dict], dict]:
    """Run (or resume) every descent of ``cfg`` into ``out_dir``; (records, summary).

    Parameters
    ----------
    cfg : DescentCampaignConfig
    out_dir : str or None
        Receives ``campaign.json``, ``parts/``, ``runs.json``, ``summary.json`` and
        ``report.md`` (module docstring); None = a temporary directory, removed after.
    workers : int or None
        0 = in this process; None = one Dask worker per core; ignored with ``scheduler``.
    scheduler : str or None
        Address of an existing Dask scheduler.
    resume : bool
        Continue the campaign in ``out_dir`` (its ``campaign.json`` must match ``cfg``).
    progress : bool
        Progress bar on stderr.

    Returns
    -------
    (list of dict, dict)
        The records sorted by terrain and run (``RECORD_KEYS``, NaN as None) and
        ``summarise_descents`` of them.
    """
    if not isinstance(cfg, DescentCampaignConfig):
        raise TypeError(f"cfg must be a DescentCampaignConfig, got {type(cfg).__name__}")
    from .montecarlo import PartsJob, run_parts

    if out_dir is None:
        with tempfile.TemporaryDirectory(prefix="lunarhda-descent-") as tmp:
            return run_descent_campaign(cfg, os.path.join(tmp, "c"), workers=workers, scheduler=scheduler,
                                        progress=progress, _stop_after=_stop_after)

    def prepare():
        scens = [make_scenario(t, cfg.terrain_seed) for t in cfg.terrains]
        for i, scen in enumerate(scens):     # the geometry fails here, before anything is written
            _run_config(cfg, scen, np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(i, 0))))
        return scens

    job = PartsJob(record=campaign_record(cfg), tasks=cfg.tasks(), part_name=functools.partial(_part_name, cfg),
                   write_part=_write_part, part_ok=functools.partial(_part_ok, cfg),
                   run_local=lambda ti, r, scen: [run_descent(cfg, ti, r, scen)],
                   run_batch=run_descent_batch, config=cfg, prepare=prepare, label="descent")
    computed, elapsed = run_parts(job, out_dir, workers=workers, scheduler=scheduler, resume=resume,
                                  progress=progress, _stop_after=_stop_after)
    return _finalise(cfg, out_dir, elapsed, computed)


def _finalise(cfg: DescentCampaignConfig, out_dir: str, elapsed_s: float, computed: int):
    from .io import nan_to_none, write_json, write_text

    parts = os.path.join(out_dir, "parts")
    rows = [r for ti, run in cfg.tasks() for r in _read_part(os.path.join(parts, _part_name(cfg, ti, run)))]
    summary = summarise_descents(rows)
    write_json(os.path.join(out_dir, "runs.json"), nan_to_none({"runs": rows}))
    meta = dict(campaign_record(cfg), cpu_count=os.cpu_count(), computed_this_call=computed, elapsed_s=elapsed_s)
    write_json(os.path.join(out_dir, "summary.json"), nan_to_none({"campaign": meta, "summary": summary}))
    write_text(os.path.join(out_dir, "report.md"), "# Descent campaign\n\n" + "\n".join(report_lines(summary)) + "\n")
    return rows, summary


# --------------------------------------------------------------------------- statistics

def _rate(flags) -> dict:
    from .montecarlo import wilson_interval

    flags = [bool(f) for f in flags]
    k, n = sum(flags), len(flags)
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": k / n if n else math.nan, "ci95": [lo, hi]}


def mcnemar(a, b) -> dict:
    """Exact McNemar test of paired outcomes ``a`` and ``b`` (sequences of bool).

    ``a_only`` / ``b_only``: the discordant pairs; ``p_value``: two-sided
    ``scipy.stats.binomtest(a_only, a_only + b_only, 0.5)`` (1 when there is none).

    Examples
    --------
    >>> round(mcnemar([True] * 6 + [False] * 4, [False] * 6 + [False] * 4)["p_value"], 5)
    0.03125
    """
    from scipy.stats import binomtest

    a, b = [bool(v) for v in a], [bool(v) for v in b]
    if len(a) != len(b):
        raise ValueError(f"mcnemar needs paired outcomes, got {len(a)} and {len(b)}")
    n10 = sum(x and not y for x, y in zip(a, b))
    n01 = sum(y and not x for x, y in zip(a, b))
    p = binomtest(n10, n10 + n01, 0.5).pvalue if n10 + n01 else 1.0
    return {"a_only": n10, "b_only": n01, "p_value": float(p)}


#: the paired outcomes: name -> the per-run flag of one strategy (``multi`` or ``single``)
OUTCOMES = {
    "truly_safe": lambda r, w: r[f"{w}_safe"],
    "false_safe": lambda r, w: r[f"{w}_status"] == "ok" and not r[f"{w}_safe"],
    "no_site": lambda r, w: r[f"{w}_status"] != "ok",
    "lander_rule_safe": lambda r, w: r[f"{w}_lander_safe"],
    "disc_rule_safe": lambda r, w: r[f"{w}_disc_safe"],
}


def summarise_descents(rows: list[dict]) -> dict:
    """Per terrain and over all (module docstring): for each outcome of ``OUTCOMES``
    (truly safe by both rules, false-safe claim, no safe site, and each rule alone) the
    multi-frame and single-shot rates (95 % Wilson) and the paired McNemar test
    (``multi_only`` / ``single_only`` discordant runs, ``p_value``); the claims (runs whose
    last, single shot: first, frame found a site in reach, and the safe fraction of those);
    divert, delta-v, final-choice height, retargets and frame time."""
    def block(rs):
        out = {}
        for name, flag in OUTCOMES.items():
            m, s = [flag(r, "multi") for r in rs], [flag(r, "single") for r in rs]
            t = mcnemar(m, s)
            out[name] = {"multi_frame": _rate(m), "single_shot": _rate(s),
                         "paired": {"multi_only": t["a_only"], "single_only": t["b_only"], "p_value": t["p_value"]}}
        for w, key in (("multi", "multi_frame_claims"), ("single", "single_shot_claims")):
            ok = [r for r in rs if r[f"{w}_status"] == "ok"]
            out[key] = {"claimed_safe": len(ok), "safe_when_claimed": _rate(r[f"{w}_safe"] for r in ok)}
        dvx = [r["divert_extra_delta_v_mps"] for r in rs if r["n_retargets"] > 0]
        out.update({
            "runs": len(rs),
            "multi_in_zone": sum(bool(r["multi_in_zone"]) for r in rs),
            "single_in_zone": sum(bool(r["single_in_zone"]) for r in rs),
            "divert_m_median": float(np.median([r["divert_m"] for r in rs])),
            "divert_m_max": float(np.max([r["divert_m"] for r in rs])),
            "lateral_delta_v_mps_median": float(np.median([r["lateral_delta_v_mps"] for r in rs])),
            "retarget_extra_delta_v_mps_median": float(np.median(dvx)) if dvx else 0.0,
            "max_divert_accel_mps2": float(np.max([r["max_divert_accel_mps2"] for r in rs])),
            "max_accel_mps2_median": float(np.median([r["max_accel_mps2"] for r in rs])),
            "final_choice_height_m_median": float(np.median([r["final_choice_height_m"] for r in rs])),
            "retargets_mean": float(np.mean([r["n_retargets"] for r in rs])),
            "runs_with_unreachable_rejections": sum(r["n_unreachable_rejections"] > 0 for r in rs),
            "map_size_m_median": float(np.median([r["map_size_m"] for r in rs])),
            "frame_ms_median": float(np.median([r["t_median_frame_ms"] for r in rs])),
            "frame_period_ms": float(np.median([r["frame_period_ms"] for r in rs])),
        })
        return out
    out = {t: block([r for r in rows if r["terrain"] == t]) for t in dict.fromkeys(r["terrain"] for r in rows)}
    out["all"] = block(rows)
    return out


def report_lines(summary: dict) -> list[str]:
    """The campaign table as text lines (Markdown): per outcome, multi-frame vs single-shot
    rate [95 % Wilson] and the McNemar test (discordant runs multi only / single only, p)."""
    def pct(b):
        lo, hi = b["ci95"]
        return f"{100 * b['rate']:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]"

    def cell(b):
        p = b["paired"]
        return (f"{pct(b['multi_frame'])} vs {pct(b['single_shot'])} "
                f"({p['multi_only']}/{p['single_only']}, p {p['p_value']:.2g})")

    lines = ["| terrain | runs | truly safe: multi vs single (discordant, McNemar p) | false safe | no safe site | "
             "lander rule safe | divert m (median / max) | lateral dv m/s (median) | retargets / run | "
             "frame ms (median) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for t, b in summary.items():
        lines.append(f"| {t} | {b['runs']} | {cell(b['truly_safe'])} | {cell(b['false_safe'])} | "
                     f"{cell(b['no_site'])} | {cell(b['lander_rule_safe'])} | "
                     f"{b['divert_m_median']:.1f} / {b['divert_m_max']:.1f} | "
                     f"{b['lateral_delta_v_mps_median']:.2f} | {b['retargets_mean']:.1f} | "
                     f"{b['frame_ms_median']:.0f} |")
    return lines


def campaign_record(cfg: DescentCampaignConfig) -> dict:
    """JSON-ready parameters of a campaign (``campaign.json``: a resume must match it)."""
    from .io import nan_to_none

    d = cfg.dispersion
    return json.loads(json.dumps(nan_to_none({
        "terrains": list(cfg.terrains), "runs": cfg.runs, "seed": cfg.seed, "terrain_seed": cfg.terrain_seed,
        "dispersion": {"flight_path_angle_deg": [math.degrees(v) for v in d.flight_path_angle_rad],
                       "envelope_radius_m": d.envelope_radius_m,
                       "initial_offset_sigma_m": d.initial_offset_sigma_m,
                       "initial_rate_sigma_mps": d.initial_rate_sigma_mps, "site_margin_m": d.site_margin_m,
                       "azimuth": "uniform over a full turn",
                       "site": "the safe zone's centre at an offset uniform inside the first frame's envelope",
                       "divert_budget": "6 R / T^2 per run (the first envelope's radius R from rest)"},
        "descent": cfg.descent.to_record(), "workers_independent": True}), default=float))
