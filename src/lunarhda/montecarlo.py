"""Monte Carlo campaigns of thesis section 3.3 (Tables 3.2-3.4), on Dask.

A *run* is one lidar scan with fresh noise (range, mirror angle, and optionally lander
position and attitude dispersion) followed by designation with every requested strategy
on that same measurement. Each run's random stream is
``SeedSequence(seed, spawn_key=(terrain_key, run))``: a pure function of the master seed,
the terrain and the run index, so results are identical for any number of workers and
any order of completion.

Execution: ``workers=0`` runs in this process (no Dask); otherwise a Dask
``LocalCluster`` (one single-threaded worker process per core by default) or, with
``scheduler="tcp://host:port"``, an existing cluster. Only the client writes files:
each finished run becomes ``parts/<terrain>__<run>.parquet`` (written to a temporary
name, then renamed), so an interrupted campaign resumes with ``resume=True`` without
recomputing, losing or duplicating a run; tasks lost with a worker are retried.

Each designation is also scored with the lander rule (``truth.lander_truth``: the
reference DEM, no noise, the touchdown point, the orientation the lander chose) beside
its predicted P(safe); ``calibration`` turns these pairs into the reliability table,
the Brier score and the truly-safe fraction of ``psafe`` designations (``summary.json``
``calibration``, and the report). Navigation errors (``position_sigma_m``) move the
touchdown but are not in the predicted P(safe).

With ``CampaignConfig.thesis`` (``lunarhda montecarlo --all`` by default) each measurement is
also designated by the thesis's algorithm (``thesis_result``: margin none, no P(safe)); its
records (``algorithm="thesis"``) fill Tables 3.2-3.4, ours stand beside them.

Dask starts its worker processes with ``spawn``: a script that calls ``run_campaign``
must do so under ``if __name__ == "__main__":``.
"""
from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import sys
import time
import zlib
from dataclasses import asdict, dataclass, replace

import numpy as np

from ._validate import non_negative, one_of, positive_int
from .hazards import STRATEGIES, THESIS_STRATEGIES, get_strategy
from .io.errors import file_sha256
from .lidar import LidarConfig
from .margins import parse_margin
from .lidar import scan
from .pipeline import HdaConfig, run_hda_points, simulate_single_shot
from .scenarios import ALL_SCENARIOS, EXTRA_SCENARIOS, SCENARIOS, make_scenario, scenario_from_dem
from .terrain import SafeZone, Scenario
from .truth import lander_truth, touchdown_truth

__all__ = ["TerrainSpec", "CampaignConfig", "build_scenario", "run_one", "run_batch", "batches",
           "run_campaign", "finalise", "summarise", "wilson_interval", "bootstrap_rmse",
           "load_runs", "COLUMNS", "calibration", "CALIBRATION_EDGES", "CALIBRATION_MIN_RUNS",
           "CALIBRATION_TOLERANCE", "CALIBRATION_RULES", "SENSORS", "PATHS", "ALGORITHMS",
           "thesis_result", "bootstrap_mean", "summary_key", "PartsJob", "run_parts"]

#: reliability-table bins of predicted P(safe): tenths, the top tenth split at 0.95 and 0.99
CALIBRATION_EDGES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0)
#: a bin is judged (observed within ``CALIBRATION_TOLERANCE`` of predicted) from this many runs
CALIBRATION_MIN_RUNS = 100
CALIBRATION_TOLERANCE = 0.05
#: the ground-truth rules P(safe) is scored against: the declared footprint rule
#: (``true_safe``), the lander rule (``lander_true_safe``), and both (``both_true_safe``)
CALIBRATION_RULES = {"footprint": "true_safe", "lander": "lander_true_safe", "both": "both_true_safe"}
#: the sensors a campaign can scan with (``CampaignConfig.sensor``)
SENSORS = ("lidar", "beam")
#: how a scan reaches the pipeline (``CampaignConfig.path``)
PATHS = ("simulator", "cloud")

#: ``algorithm`` column: the thesis's (margin none, no P(safe): ``thesis_result``) or ours
#: (``CampaignConfig.hda`` with its margins, P(safe) and its guard)
ALGORITHMS = ("thesis", "ours")

#: per-run table columns (timing columns ``t_*`` are the only non-deterministic ones)
COLUMNS = ("terrain", "run", "seed", "strategy", "status", "x_m", "y_m", "inside_safe_zone",
           "distance_to_centre_m", "cost", "w_terrain", "w_dtnr", "w_dtns", "true_slope_deg",
           "true_max_deviation_m", "true_safe",
           "p_safe", "p_geometry", "p_unresolved", "orientation_deg", "tilt_deg", "clearance_m", "height_sigma_m",
           "lander_true_safe", "lander_true_safe_any", "lander_true_tilt_deg", "lander_true_clearance_m",
           "both_true_safe", "sensor", "path", "reason",
           "mean_slope_deg", "mean_roughness_m",
           "position_error_x_m", "position_error_y_m", "attitude_error_x_rad",
           "attitude_error_y_rad", "t_scan_ms", "t_regrid_ms", "t_lmeds_ms", "t_hazards_ms",
           "t_psafe_ms", "t_designation_ms", "margin", "algorithm")


@dataclass(frozen=True)
class TerrainSpec:
    """A built-in terrain by name, or a user DEM file with its safe zone."""

    name: str
    path: str | None = None
    safe_zone: tuple[float, float, float, float] | None = None

    def __post_init__(self):
        if self.path is None:
            if self.name not in ALL_SCENARIOS:
                raise ValueError(f"unknown terrain {self.name!r}; choose one of "
                                 f"{', '.join(ALL_SCENARIOS)} or give a DEM file")
        elif self.safe_zone is None:
            raise ValueError(f"terrain {self.path!r} needs a safe zone (--safe-zone x0,y0,x1,y1)")
        if self.safe_zone is not None:
            SafeZone(*self.safe_zone)

    @property
    def key(self) -> int:
        """Stable integer for the seed's spawn key."""
        if self.path is None:
            if self.name in EXTRA_SCENARIOS:
                return 100 + EXTRA_SCENARIOS.index(self.name)
            return SCENARIOS.index(self.name)
        return 1000 + zlib.crc32(os.path.abspath(self.path).encode())


@functools.lru_cache(maxsize=8)
def build_scenario(spec: TerrainSpec, terrain_seed: int) -> Scenario:
    """The terrain of ``spec``: a built-in one from ``terrain_seed``, or the user's DEM file.

    Cached (the terrain is the truth of every run, built once per process).
    """
    if spec.path is None:
        return make_scenario(spec.name, terrain_seed)
    return scenario_from_dem(spec.path, SafeZone(*spec.safe_zone), spec.name)


@dataclass(frozen=True)
class CampaignConfig:
    """What to run.

    Parameters
    ----------
    terrains : tuple of TerrainSpec
    runs : int
        Runs per terrain (the thesis used 50).
    strategies : tuple of str
    seed : int
        Master seed of the measurement noise.
    terrain_seed : int
        Seed of the built-in terrains (fixed across runs: the terrain is the truth).
    lidar : LidarConfig
    hda : HdaConfig
    position_sigma_m : float
        Lander horizontal position dispersion, 1 sigma per axis (unknown to the lander).
    attitude_sigma_rad : float
        Boresight pointing dispersion, 1 sigma per axis.
    margins : tuple of str
        Margin policies (``lunarhda.margins``: ``none``, ``auto``, a value in metres), each
        applied to the same measurement; a summary key is the strategy for ``none`` (or
        for the only policy) and ``STRATEGY+margin:LABEL`` otherwise. The run's
        measurement carries the sampling model when one of them needs it (``hda.margin``
        is replaced by these).
    sensor : {"lidar", "beam"}
        The scanner: ``lunarhda.lidar`` (the thesis's model) or ``lunarhda.beamlidar``
        (a rosette with a beam footprint and range walk, built from ``lidar``'s altitude,
        field of view, density, noise and tilt: ``beam_config``).
    path : {"simulator", "cloud"}
        ``simulator``: the scan's own sampling model reaches the pipeline
        (``simulate_single_shot``); ``cloud``: only the points do, as a user's ``.npy``
        would (``run_hda_points`` on its own grid, noise estimated from the points). The
        beam sensor has only the cloud path.
    thesis : bool
        Also designate every measurement with the thesis's algorithm (``thesis_result``:
        margin ``none``, no P(safe) and no P(safe) guard, the maps and designations of
        ``margins=("none",)`` with ``hda.noise="none"``) for the thesis's strategies among
        ``strategies``. Its records (``algorithm="thesis"``) are summarised under the
        strategy's name, the others (``algorithm="ours"``) under
        ``ours:STRATEGY+margin:LABEL``. ``lunarhda montecarlo --all`` sets it (README).
    """

    terrains: tuple[TerrainSpec, ...]
    runs: int = 50
    strategies: tuple[str, ...] = tuple(STRATEGIES)
    seed: int = 0
    terrain_seed: int = 0
    lidar: LidarConfig = LidarConfig()
    hda: HdaConfig = HdaConfig()
    position_sigma_m: float = 0.0
    attitude_sigma_rad: float = 0.0
    margins: tuple[str, ...] = ("none",)
    sensor: str = "lidar"
    path: str = "simulator"
    thesis: bool = False

    def __post_init__(self):
        one_of("sensor", self.sensor, SENSORS)
        one_of("path", self.path, PATHS)
        if self.sensor == "beam" and self.path != "cloud":
            raise ValueError("the beam sensor has no sampling model in the pipeline: it needs path='cloud'")
        if not self.terrains:
            raise ValueError("terrains must name at least one terrain")
        names = [t.name for t in self.terrains]
        if len(set(names)) != len(names):
            raise ValueError(f"terrain names must be unique, got {names}")
        positive_int("runs", self.runs, 1)
        if not self.strategies:
            raise ValueError("strategies must name at least one strategy")
        for s in self.strategies:
            get_strategy(s)
        if int(self.seed) < 0 or int(self.terrain_seed) < 0:
            raise ValueError(f"seeds must be >= 0, got {self.seed}, {self.terrain_seed}")
        non_negative("position_sigma_m", self.position_sigma_m)
        non_negative("attitude_sigma_rad", self.attitude_sigma_rad)
        if not self.margins:
            raise ValueError("margins must name at least one margin policy (none, auto or metres)")
        labels = [parse_margin(m).label for m in self.margins]
        if len(set(labels)) != len(labels):
            raise ValueError(f"margins must be unique, got {list(self.margins)}")
        object.__setattr__(self, "margins", tuple(labels))
        if self.thesis and not self.thesis_strategies:
            raise ValueError(f"thesis=True needs one of the thesis's strategies ({', '.join(THESIS_STRATEGIES)}) "
                             f"among strategies, got {list(self.strategies)}")

    @property
    def thesis_strategies(self) -> tuple[str, ...]:
        """The strategies designated with the thesis's algorithm (none without ``thesis``)."""
        return tuple(s for s in self.strategies if s in THESIS_STRATEGIES) if self.thesis else ()

    def row_keys(self) -> list[tuple[str, str, str]]:
        """``(algorithm, margin, strategy)`` of a run's records, in their order."""
        return ([("thesis", "none", s) for s in self.thesis_strategies]
                + [("ours", m, s) for m in self.margins for s in self.strategies])

    def tasks(self) -> list[tuple[int, int]]:
        return [(i, r) for i in range(len(self.terrains)) for r in range(self.runs)]

    def to_record(self) -> dict:
        """``campaign.json``: what the runs depend on (a user DEM by its content's hash, so
        that ``--resume`` refuses a file that changed under the same name)."""
        terrains = []
        for t in self.terrains:
            rec = asdict(t)
            if t.path is not None:
                rec["sha256"] = file_sha256(t.path)
            terrains.append(rec)
        return {"terrains": terrains, "runs": self.runs,
                "strategies": list(self.strategies), "seed": self.seed,
                "terrain_seed": self.terrain_seed, "lidar": asdict(self.lidar),
                "hda": self.hda.to_record(), "lander": self.hda.lander_model.to_record(),
                "position_sigma_m": self.position_sigma_m,
                "attitude_sigma_rad": self.attitude_sigma_rad, "margins": list(self.margins),
                "sensor": self.sensor, "path": self.path, "thesis": self.thesis}

    @property
    def beam_config(self):
        """The rosette scanner of ``sensor="beam"``: ``lidar``'s altitude, field of view,
        return density (the square field's rays over the rosette's disc), range and
        pointing noise, and tilt."""
        from .beamlidar import BeamLidarConfig

        L = self.lidar
        return BeamLidarConfig(altitude_m=L.altitude_m, fov_rad=L.fov_rad,
                               n_beams=max(16, int(round(L.samples ** 2 * math.pi / 4.0))),
                               range_sigma_m=L.range_sigma_m,
                               angle_sigma_rad=L.angle_sigma_rad if L.angle_sigma_rad > 0 else BeamLidarConfig().angle_sigma_rad,
                               nadir_xy_m=L.nadir_xy_m, off_nadir_rad=L.off_nadir_rad,
                               off_nadir_azimuth_rad=L.off_nadir_azimuth_rad)


def check_scenario(scen: Scenario, config: CampaignConfig):
    """Refuse a campaign that cannot run on this terrain, before anything is written.

    The DEM must hold elevations; the lidar's swath at the nominal altitude, widened by
    three sigma of position dispersion, must lie on the DEM; the sensor must be above
    the highest terrain.
    """
    dem = scen.dem
    z_min, z_max, z_mean = dem.z_range_m
    if not np.isfinite(z_mean):
        raise ValueError(f"terrain {scen.name!r}: the DEM has no finite elevation")
    x_min, x_max, y_min, y_max = dem.extent_m
    half = 0.5 * config.lidar.swath_m + 3.0 * config.position_sigma_m
    cx, cy = dem.center_m if config.lidar.nadir_xy_m is None else config.lidar.nadir_xy_m
    if cx - half < x_min - 0.5 * (x_max - x_min) or cx + half > x_max + 0.5 * (x_max - x_min) \
            or cy - half < y_min - 0.5 * (y_max - y_min) or cy + half > y_max + 0.5 * (y_max - y_min):
        raise ValueError(f"terrain {scen.name!r}: the lidar swath ({config.lidar.swath_m:.3g} m, plus 3 sigma of "
                         f"position dispersion: {3 * config.position_sigma_m:.3g} m) reaches far beyond the DEM "
                         f"({x_max - x_min:.3g} x {y_max - y_min:.3g} m)")
    if z_mean + config.lidar.altitude_m <= z_max:
        raise ValueError(f"terrain {scen.name!r}: the sensor at {config.lidar.altitude_m:g} m above the mean elevation "
                         f"({z_mean:.4g} m) is below the terrain's highest point ({z_max:.4g} m)")


def run_one(config: CampaignConfig, terrain_index: int, run: int,
            scenario: Scenario | None = None) -> list[dict]:
    """One run: scan with fresh noise, designate with every strategy, score on the truth.

    ``scenario`` is the built terrain (built here from ``config`` when None).
    Returns one record (``COLUMNS``) per strategy.
    """
    spec = config.terrains[terrain_index]
    scen = scenario if scenario is not None else build_scenario(spec, config.terrain_seed)
    ss = np.random.SeedSequence(config.seed, spawn_key=(spec.key, run))
    rng = np.random.default_rng(ss)
    pos = rng.normal(0.0, config.position_sigma_m, 2) if config.position_sigma_m > 0 else np.zeros(2)
    att = rng.normal(0.0, config.attitude_sigma_rad, 2) if config.attitude_sigma_rad > 0 else np.zeros(2)
    lidar = replace(config.lidar, position_error_m=(float(pos[0]), float(pos[1]), 0.0),
                    attitude_error_rad=(float(att[0]), float(att[1])))
    policies = [parse_margin(m) for m in config.margins]
    active = [p for p in policies if p.active]
    # one measurement for every margin: it carries the sampling model when one needs it
    hda = replace(config.hda, margin=active[0] if active else policies[0])
    shot = _measure(config, scen.dem, lidar, hda, rng, pos)
    fitted = shot.planes.fitted
    mean_slope = float(np.nanmean(shot.planes.slope_deg[fitted])) if fitted.any() else math.nan
    mean_rough = float(np.nanmean(shot.planes.roughness_m[fitted])) if fitted.any() else math.nan
    out = []
    if config.thesis:
        out += _score(config, spec, scen, run, thesis_result(shot), "none", pos, att, mean_slope, mean_rough,
                      config.thesis_strategies, "thesis")
    for pol in policies:
        base = shot if pol == shot.config.margin else shot.with_margin(pol)
        out += _score(config, spec, scen, run, base, pol.label, pos, att, mean_slope, mean_rough,
                      config.strategies, "ours")
    return out


def thesis_result(result):
    """The same measurement designated by the thesis's algorithm (section 3.3).

    Margin ``none`` (the tolerances themselves), no P(safe) and so no P(safe) guard: the
    maps and designation of ``HdaConfig(margin="none", noise="none")`` on the planes of
    ``result`` (tested equal to a campaign run with those options).
    """
    cfg = replace(result.config, noise="none", min_psafe=None, strategy=THESIS_STRATEGIES[-1])
    bare = replace(result, config=cfg, safety=None, assessment=None, height_sigma=None,
                   noise="none (the thesis's algorithm)")
    return bare.with_margin("none")


def _measure(config: CampaignConfig, dem, lidar: LidarConfig, hda: HdaConfig, rng, pos):
    """One run's measurement through ``config.path`` (``CampaignConfig``)."""
    if config.path == "simulator":
        return simulate_single_shot(dem, lidar, hda, rng)[1]
    if config.sensor == "lidar":
        points = scan(dem, lidar, rng).points
    else:
        from .beamlidar import beam_scan

        # the navigation error: the points are placed from where the lander believes it is
        points = beam_scan(dem, config.beam_config, rng).points - np.array([pos[0], pos[1], 0.0])
    return run_hda_points(points, hda, rng)


def _score(config, spec, scen, run, base, margin, pos, att, mean_slope, mean_rough, strategies,
           algorithm) -> list[dict]:
    """One record per strategy of one measurement under one margin policy (``run_one``)."""
    zone = scen.safe_zone
    cx, cy = zone.center_m
    out = []
    for name in strategies:
        res = base if name == base.config.strategy else base.restrategise(name)
        d = res.designation
        rec = {"terrain": spec.name, "run": run, "seed": config.seed, "strategy": name, "margin": margin,
               "algorithm": algorithm,
               "status": d.status, "x_m": math.nan, "y_m": math.nan, "inside_safe_zone": False,
               "distance_to_centre_m": math.nan, "cost": math.nan,
               "w_terrain": d.weights.get("terrain", 0.0), "w_dtnr": d.weights.get("dtnr", 0.0),
               "w_dtns": d.weights.get("dtns", 0.0), "true_slope_deg": math.nan,
               "true_max_deviation_m": math.nan, "true_safe": False,
               "p_safe": math.nan, "p_geometry": math.nan, "p_unresolved": math.nan,
               "orientation_deg": math.nan, "tilt_deg": math.nan, "clearance_m": math.nan,
               "height_sigma_m": math.nan, "lander_true_safe": False, "lander_true_safe_any": False,
               "both_true_safe": False, "sensor": config.sensor, "path": config.path, "reason": d.reason or "",
               "lander_true_tilt_deg": math.nan, "lander_true_clearance_m": math.nan,
               "mean_slope_deg": mean_slope, "mean_roughness_m": mean_rough,
               "position_error_x_m": float(pos[0]), "position_error_y_m": float(pos[1]),
               "attitude_error_x_rad": float(att[0]), "attitude_error_y_rad": float(att[1])}
        if d.ok:
            # the lander flies to where it believes the target is; the truth is offset by
            # its navigation error
            tx, ty = d.x_m + pos[0], d.y_m + pos[1]
            tt = touchdown_truth(scen.dem, tx, ty, config.hda.footprint, config.hda.thresholds)
            rec.update(x_m=float(tx), y_m=float(ty), inside_safe_zone=bool(zone.contains(tx, ty)),
                       distance_to_centre_m=float(np.hypot(tx - cx, ty - cy)), cost=d.cost,
                       true_slope_deg=tt.slope_deg, true_max_deviation_m=tt.max_deviation_m,
                       true_safe=bool(tt.safe))
            ts = res.target_safety()
            rec.update({k: math.nan if ts[k] is None else float(ts[k])
                        for k in ("p_safe", "orientation_deg", "tilt_deg", "clearance_m", "height_sigma_m")})
            fac = ts.get("p_safe_factors") or {}
            rec.update({k: math.nan if fac.get(k) is None else float(fac[k]) for k in ("p_geometry", "p_unresolved")})
            # the same lander rule on the truth, without noise, in the orientation the lander chose
            # (calibration of P(safe): ``calibration``)
            o = None if ts["orientation_deg"] is None else math.radians(ts["orientation_deg"])
            lt = lander_truth(scen.dem, tx, ty, config.hda.lander_model, config.hda.psafe, o)
            rec.update(lander_true_safe=lt.safe, lander_true_safe_any=lt.safe_any,
                       lander_true_tilt_deg=lt.tilt_deg, lander_true_clearance_m=lt.clearance_m,
                       both_true_safe=bool(tt.safe) and bool(lt.safe))
        tm = res.timings_ms
        for k in ("scan", "regrid", "lmeds", "hazards", "psafe", "designation"):
            rec[f"t_{k}_ms"] = float(tm.get(k, math.nan))
        out.append(rec)
    return out


def run_batch(config: CampaignConfig, terrain_index: int, runs: tuple[int, ...],
              scenario: Scenario) -> list[tuple[int, list[dict]]]:
    """The Dask task: a few runs of one terrain, single-threaded numba (one worker per core).

    Batching keeps the scheduler's share of two cores small; each run is still written
    (and resumed) on its own. Returns ``(run, records)`` per run (``run_one``).
    """
    import numba

    numba.set_num_threads(1)
    return [(r, run_one(config, terrain_index, r, scenario)) for r in runs]


def batches(todo: list[tuple[int, int]], n_workers: int) -> list[tuple[int, tuple[int, ...]]]:
    """Group pending ``(terrain_index, run)`` pairs by terrain into ``run_batch`` batches.

    At most 5 runs a batch, fewer when few remain for ``n_workers`` (so that every
    worker gets about four batches).
    """
    size = max(1, min(5, len(todo) // max(1, 4 * n_workers)))
    out = []
    for ti in dict.fromkeys(t for t, _ in todo):
        runs = [r for t, r in todo if t == ti]
        out += [(ti, tuple(runs[i:i + size])) for i in range(0, len(runs), size)]
    return out


# --------------------------------------------------------------------------- files

def _part_name(config: CampaignConfig, ti: int, run: int) -> str:
    return f"{config.terrains[ti].name}__{run:05d}.parquet"


def _write_part(path: str, records: list[dict]):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .io import atomic_output

    table = pa.Table.from_pylist([{k: r[k] for k in COLUMNS} for r in records])
    with atomic_output(path) as tmp:
        pq.write_table(table, tmp)


def load_runs(out_dir: str) -> list[dict]:
    """All per-run records of a campaign directory (sorted by terrain, run, strategy)."""
    import pyarrow.parquet as pq

    path = os.path.join(out_dir, "runs.parquet")
    if os.path.exists(path):
        rows = pq.read_table(path).to_pylist()
    else:
        parts = os.path.join(out_dir, "parts")
        rows = []
        for name in sorted(os.listdir(parts)):
            if name.endswith(".parquet"):
                rows += pq.read_table(os.path.join(parts, name)).to_pylist()
    return rows


class _Progress:
    def __init__(self, total: int, done: int, enabled: bool, label: str = "montecarlo"):
        self.total, self.done0, self.done = total, done, done
        self.t0 = time.perf_counter()
        self.enabled = enabled
        self.label = label
        self.tty = sys.stderr.isatty()
        self.last_pct = -1

    def step(self):
        self.done += 1
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        rate = (self.done - self.done0) / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        width = 30
        fill = int(width * self.done / self.total)
        line = (f"{self.label} [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} runs"
                f"  {rate:5.1f} runs/s  ETA {eta:5.0f} s")
        pct = int(100 * self.done / self.total) // 10
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if self.done == self.total else ""))
            sys.stderr.flush()
        elif pct != self.last_pct or self.done == self.total:
            self.last_pct = pct
            sys.stderr.write(line + "\n")


def run_campaign(config: CampaignConfig, out_dir: str, *, workers: int | None = None,
                 scheduler: str | None = None, resume: bool = False, progress: bool = True,
                 _stop_after: int | None = None) -> dict:
    """Run (or resume) a campaign into ``out_dir``; returns the summary.

    Parameters
    ----------
    config : CampaignConfig
    out_dir : str
        Receives ``campaign.json``, ``parts/``, ``runs.parquet``, ``summary.json``,
        ``report.md``, ``report.html`` and the figures.
    workers : int or None
        0 = in this process; None = one Dask worker per core; ignored with ``scheduler``.
    scheduler : str or None
        Address of an existing Dask scheduler.
    resume : bool
        Continue a campaign whose ``campaign.json`` matches ``config``.
    progress : bool
        Progress bar on stderr.
    """
    if not isinstance(config, CampaignConfig):
        raise TypeError(f"config must be a CampaignConfig, got {type(config).__name__}")
    from .io.errors import require

    for module in ("pyarrow", "matplotlib") + (() if workers == 0 and scheduler is None else ("distributed",)):
        require(module, "campaign", "a Monte Carlo campaign")

    def prepare():
        scenarios = [build_scenario(spec, config.terrain_seed) for spec in config.terrains]
        for scen in scenarios:
            check_scenario(scen, config)
        return scenarios

    job = PartsJob(record=config.to_record(), tasks=config.tasks(),
                   part_name=functools.partial(_part_name, config),
                   write_part=_write_part, part_ok=functools.partial(_part_ok, config),
                   run_local=lambda ti, r, data: run_one(config, ti, r),
                   run_batch=run_batch, config=config, prepare=prepare, label="montecarlo")
    written, elapsed = run_parts(job, out_dir, workers=workers, scheduler=scheduler, resume=resume,
                                 progress=progress, _stop_after=_stop_after)
    return finalise(config, out_dir, elapsed_s=elapsed, computed=written)


# --------------------------------------------------------------------------- the resume scheme

@dataclass(frozen=True)
class PartsJob:
    """What ``run_parts`` runs: one part file per ``(terrain_index, run)`` task.

    ``record`` is the campaign's ``campaign.json`` (a resume must match it);
    ``part_name(ti, r)`` names a task's part in ``parts/`` (its extension marks parts);
    ``write_part(path, records)`` writes one atomically (``io.atomic_output``);
    ``part_ok(path, ti, r)`` says whether a part on disk is complete; ``prepare()``
    builds (and checks) the per-terrain data before anything is written;
    ``run_local(ti, r, data[ti])`` computes a task in this process and
    ``run_batch(config, ti, runs, data[ti])`` several on a Dask worker, returning
    ``(run, records)`` pairs; ``config`` is shipped to the workers once.
    """

    record: dict
    tasks: list
    part_name: object
    write_part: object
    part_ok: object
    run_local: object
    run_batch: object
    config: object
    prepare: object
    label: str


def run_parts(job: PartsJob, out_dir: str, *, workers: int | None = None, scheduler: str | None = None,
              resume: bool = False, progress: bool = True, _stop_after: int | None = None) -> tuple[int, float]:
    """Compute every task of ``job`` not yet in ``out_dir/parts`` (the one resume scheme).

    Everything that can fail is checked before anything is written (``job.prepare``, the
    state of ``out_dir``, the cluster); ``out_dir`` is locked (``io.writers.OutLock``); each
    finished task is written at once as its own part, so that a killed campaign resumes
    (``resume=True``) with nothing lost, recomputed or duplicated; temporary, empty or
    corrupt parts are removed and recomputed. Returns (tasks computed, seconds).
    """
    if not str(out_dir).strip():
        raise ValueError(f"--out must name a directory, got {out_dir!r}")
    out_dir = os.path.abspath(out_dir)
    from .io.writers import OutLock, check_writable

    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"--out must be a directory, got an existing file: {out_dir}")
    check_writable(out_dir)
    check_writable(os.path.dirname(out_dir))       # the lock file lies beside --out
    # one campaign at a time on out_dir (a second one is refused, touching nothing)
    made, d = [], os.path.dirname(out_dir)
    while not os.path.lexists(d):
        made.append(d)
        d = os.path.dirname(d)
    lock = OutLock(out_dir).acquire()
    try:
        return _parts_locked(job, out_dir, workers, scheduler, resume, progress, _stop_after)
    finally:
        lock.release()
        for d in made if not os.path.exists(out_dir) else ():   # the lock made them: empty
            with contextlib.suppress(OSError):
                os.rmdir(d)


def _parts_locked(job: PartsJob, out_dir, workers, scheduler, resume, progress, _stop_after):
    """``run_parts`` once it holds ``out_dir``'s lock."""
    data = job.prepare()
    parts = os.path.join(out_dir, "parts")
    manifest = os.path.join(out_dir, "campaign.json")
    record = json.loads(json.dumps(job.record))
    if os.path.exists(manifest):
        try:
            with open(manifest) as fh:
                old = json.load(fh)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{manifest} is unreadable ({exc}); remove it or choose another --out") from None
        if not resume:
            raise ValueError(f"{out_dir} already holds a campaign; use --resume or another --out")
        if old != record:
            changed = [t["path"] for t, u in zip(old.get("terrains", []), record.get("terrains", []))
                       if isinstance(t, dict) and isinstance(u, dict)
                       and t.get("path") and t.get("path") == u.get("path") and t.get("sha256") != u.get("sha256")]
            if changed:
                raise ValueError(f"--resume: the DEM {changed[0]} changed since the campaign in {out_dir} began "
                                 "(its content hash differs); start a new campaign")
            raise ValueError(f"--resume: the campaign in {out_dir} was run with other parameters")
    elif os.path.isdir(out_dir) and os.listdir(out_dir):
        if resume and os.path.isdir(parts) and os.listdir(parts):
            raise ValueError(f"--resume: {out_dir} has parts but no campaign.json")
        shown = ", ".join(repr(e) for e in sorted(os.listdir(out_dir))[:3])
        raise ValueError(f"--out {out_dir} is not empty and holds no campaign ({shown}); choose a new or "
                         "empty directory")
    done = _valid_parts(job, parts) if os.path.isdir(parts) else set()
    todo = [(ti, r) for ti, r in job.tasks if (ti, r) not in done]
    with contextlib.ExitStack() as stack:
        client = None
        if todo and not (workers == 0 and scheduler is None):
            from .cluster import dask_client, probe_scheduler

            if scheduler is not None:
                probe_scheduler(scheduler)      # a wrong address is one line, not "connecting" and then it
            if progress:
                n = workers if workers is not None else (os.cpu_count() or 1)
                sys.stderr.write(f"{job.label}: {'connecting to ' + scheduler if scheduler else f'starting {n} Dask workers'}"
                                 f" for {len(todo)} runs\n")
                sys.stderr.flush()
            client = stack.enter_context(dask_client(workers=workers, scheduler=scheduler))
        created = [p for p in (out_dir, parts, manifest) if not os.path.exists(p)]
        os.makedirs(parts, exist_ok=True)
        if not os.path.exists(manifest):
            from .io import write_json
            write_json(manifest, record)
        # a failure before the first run is written leaves nothing behind (and so does not
        # block a plain rerun with "already holds a campaign")
        ext = os.path.splitext(job.part_name(*job.tasks[0]))[1]
        stack.callback(_remove_if_no_part, created, parts, ext)
        bar = _Progress(len(job.tasks), len(job.tasks) - len(todo), progress, job.label)
        written = 0

        def _done(ti, r, records):
            nonlocal written
            job.write_part(os.path.join(parts, job.part_name(ti, r)), records)
            written += 1
            bar.step()
            if _stop_after is not None and written >= _stop_after:
                raise KeyboardInterrupt(f"stopped after {written} runs (test hook)")

        t0 = time.perf_counter()
        if todo and client is None:
            for ti, r in todo:
                _done(ti, r, job.run_local(ti, r, data[ti]))
        elif todo:
            from dask.distributed import as_completed

            cfg = client.scatter(job.config, broadcast=True)
            dat = client.scatter(list(data), broadcast=True)
            n_w = max(1, len(client.scheduler_info(n_workers=-1)["workers"]))
            futs = {client.submit(job.run_batch, cfg, ti, runs, dat[ti], pure=False, retries=3): ti
                    for ti, runs in batches(todo, n_w)}
            for fut in as_completed(futs):
                for r, records in fut.result():
                    _done(futs[fut], r, records)
        elapsed = time.perf_counter() - t0
    return written, elapsed


def _remove_if_no_part(created: list[str], parts: str, ext: str = ".parquet"):
    if os.path.isdir(parts) and any(n.endswith(ext) for n in os.listdir(parts)):
        return
    import shutil

    for p in reversed(created):  # manifest, parts/, then out_dir if this call made it
        if os.path.isdir(p):
            shutil.rmtree(p, ignore_errors=True)
        elif os.path.exists(p):
            os.unlink(p)


def _valid_parts(job: PartsJob, parts: str) -> set[tuple[int, int]]:
    """Tasks whose part file is complete (``job.part_ok``); temporary, empty or corrupt
    parts are removed (a 0-byte file, a torn write from a killed process, a stray file),
    with a warning, and their runs recomputed."""
    want = {job.part_name(ti, r): (ti, r) for ti, r in job.tasks}
    ok = set()
    for name in sorted(os.listdir(parts)):
        path = os.path.join(parts, name)
        if name.startswith(".tmp-") or name.endswith(".tmp"):
            os.unlink(path)
            continue
        if name not in want:
            continue
        try:
            good = bool(job.part_ok(path, *want[name]))
        except Exception:  # pyarrow raises ArrowInvalid, OSError on torn files; json ValueError
            good = False
        if good:
            ok.add(want[name])
        else:
            print(f"lunarhda: warning: {path} is empty or corrupt; its run is computed again",
                  file=sys.stderr)
            os.unlink(path)
    return ok


def _part_ok(config: CampaignConfig, path: str, ti: int, run: int) -> bool:
    """A Monte Carlo part is complete when it reads as Parquet with the columns of
    ``COLUMNS`` and one row per strategy of the run."""
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    keys = config.row_keys()
    return (t.num_rows == len(keys)
            and list(t.column_names) == list(COLUMNS)
            and list(zip(*(map(str, t.column(c).to_pylist()) for c in ("algorithm", "margin", "strategy"))))
            == keys
            and set(t.column("run").to_pylist()) == {run}
            and set(t.column("terrain").to_pylist()) == {config.terrains[ti].name})


# --------------------------------------------------------------------------- statistics

def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a proportion ``k / n`` (95 % by default).

    ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``; ``(nan, nan)`` for
    ``n = 0``.

    Examples
    --------
    >>> [round(v, 4) for v in wilson_interval(5, 10)]
    [0.2366, 0.7634]
    """
    if n <= 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (max(0.0, float(ci.low)), min(1.0, float(ci.high)))


def _bootstrap(d: np.ndarray, statistic, rng, n_boot: int) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of ``statistic`` (``scipy.stats.bootstrap``)."""
    d = np.asarray(d, dtype=float)
    d = d[np.isfinite(d)]
    if d.size == 0:
        return (math.nan, math.nan)
    if d.size == 1 or np.all(d == d[0]):
        v = float(statistic(d))
        return (v, v)
    from scipy.stats import bootstrap

    res = bootstrap((d,), statistic, n_resamples=n_boot, confidence_level=0.95, method="percentile",
                    vectorized=True, rng=np.random.default_rng(rng))
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def _rmse(d, axis=-1):
    return np.sqrt(np.mean(np.asarray(d) ** 2, axis=axis))


def bootstrap_rmse(d: np.ndarray, rng, n_boot: int = 2000) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of ``sqrt(mean(d^2))`` (``scipy.stats.bootstrap``,
    its resamples drawn from ``numpy.random.default_rng(rng)``)."""
    return _bootstrap(d, _rmse, rng, n_boot)


def bootstrap_mean(d: np.ndarray, rng, n_boot: int = 2000) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of the mean of the finite values of ``d``
    (``scipy.stats.bootstrap``, seeded like ``bootstrap_rmse``)."""
    return _bootstrap(d, np.mean, rng, n_boot)


def summary_key(rec: dict, plain: set, thesis: bool) -> str:
    """The ``summarise`` key of a record: the strategy for the thesis's algorithm, or for
    the margin policies in ``plain`` without thesis rows; ``ours:STRATEGY+margin:LABEL``
    beside thesis rows; ``STRATEGY+margin:LABEL`` otherwise."""
    m = rec.get("margin", "none")
    if rec.get("algorithm", "ours") == "thesis":
        return rec["strategy"]
    if thesis:
        return f"ours:{rec['strategy']}+margin:{m}"
    return rec["strategy"] if m in plain else f"{rec['strategy']}+margin:{m}"


def summarise(rows: list[dict], seed: int = 0) -> dict:
    """Per terrain and strategy: Tables 3.2-3.4 with 95 % intervals.

    ``safe_probability`` (Table 3.3) is the fraction of runs whose target lies in the
    safe zone; a ``no_safe_site`` run counts as not safe. ``rmse_m`` (Table 3.4) is over
    the runs that designated a target. ``mean_slope_deg`` and ``mean_roughness_m``
    (Table 3.2) are the means over the runs of each run's mean over the fitted cells,
    with percentile-bootstrap intervals over the runs (``*_ci95``). ``true_safe_rate`` is the fraction of runs whose
    touchdown is safe on the reference DEM by the declared footprint rule,
    ``lander_true_safe_rate`` by the lander rule, ``both_true_safe_rate`` by both;
    ``designated_safe_rate`` is the share of the designations (not of the runs) safe by
    both. With several margin policies
    (``CampaignConfig.margins``) the records of each one but ``none`` are summarised
    under ``STRATEGY+margin:LABEL``; with one, under the strategy's name. Beside records
    of the thesis's algorithm (``CampaignConfig.thesis``), those take the strategy's name
    and ours ``ours:STRATEGY+margin:LABEL`` (``summary_key``).
    """
    out: dict = {}
    terrains = list(dict.fromkeys(r["terrain"] for r in rows))
    ours = [r for r in rows if r.get("algorithm", "ours") != "thesis"]
    margins = set(r.get("margin", "none") for r in ours)
    plain = margins if len(margins) == 1 else {"none"}
    thesis = len(ours) < len(rows)

    def _summary_key(rec):
        return summary_key(rec, plain, thesis)

    for ti, t in enumerate(terrains):
        tr = [r for r in rows if r["terrain"] == t]
        by_run = {r["run"]: r for r in tr}
        slopes = np.array([r["mean_slope_deg"] for r in by_run.values()], dtype=float)
        roughs = np.array([r["mean_roughness_m"] for r in by_run.values()], dtype=float)
        slope, rough = float(np.nanmean(slopes)), float(np.nanmean(roughs))
        slope_ci = list(bootstrap_mean(slopes, np.random.SeedSequence(seed, spawn_key=(ti, 1000))))
        rough_ci = list(bootstrap_mean(roughs, np.random.SeedSequence(seed, spawn_key=(ti, 1001))))
        out[t] = {}
        for si, s in enumerate(dict.fromkeys(_summary_key(r) for r in tr)):
            sr = sorted((r for r in tr if _summary_key(r) == s), key=lambda r: r["run"])
            n = len(sr)
            k_in = sum(bool(r["inside_safe_zone"]) for r in sr)
            k_true = sum(bool(r["true_safe"]) for r in sr)
            k_lander = sum(bool(r.get("lander_true_safe", False)) for r in sr)
            k_both = sum(bool(r.get("both_true_safe", False)) for r in sr)
            n_ok = sum(r["status"] == "ok" for r in sr)
            d = np.array([r["distance_to_centre_m"] for r in sr if r["status"] == "ok"])
            rmse = float(np.sqrt(np.mean(d ** 2))) if d.size else math.nan
            out[t][s] = {
                "n": n,
                "n_no_safe_site": sum(r["status"] != "ok" for r in sr),
                # designated outside the safe zone, yet safe on the reference DEM (footprint rule)
                "n_outside_true_safe": sum(r["status"] == "ok" and not r["inside_safe_zone"] and bool(r["true_safe"])
                                           for r in sr),
                "safe_probability": k_in / n, "safe_probability_ci95": list(wilson_interval(k_in, n)),
                "rmse_m": rmse,
                "rmse_m_ci95": list(bootstrap_rmse(d, np.random.SeedSequence(seed, spawn_key=(ti, si)))),
                "true_safe_rate": k_true / n, "true_safe_rate_ci95": list(wilson_interval(k_true, n)),
                "lander_true_safe_rate": k_lander / n, "lander_true_safe_rate_ci95": list(wilson_interval(k_lander, n)),
                "both_true_safe_rate": k_both / n, "both_true_safe_rate_ci95": list(wilson_interval(k_both, n)),
                # of the designations (a no-safe-site answer is not a landing)
                "n_designated": n_ok,
                "designated_safe_rate": k_both / n_ok if n_ok else math.nan,
                "designated_safe_rate_ci95": list(wilson_interval(k_both, n_ok)),
                "mean_slope_deg": slope, "mean_roughness_m": rough,
                "mean_slope_deg_ci95": slope_ci, "mean_roughness_m_ci95": rough_ci,
                "algorithm": sr[0].get("algorithm", "ours"),
            }
    return out


def _reliability(p: np.ndarray, y: np.ndarray, edges) -> dict:
    """Reliability table, Brier score of predictions ``p`` against outcomes ``y`` (bool)."""
    bins = []
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        inb = (p >= lo) & ((p < hi) if k < len(edges) - 2 else (p <= hi))
        n = int(inb.sum())
        kk = int(y[inb].sum())
        row = {"lo": lo, "hi": hi, "n": n, "mean_predicted": float(p[inb].mean()) if n else math.nan,
               "observed": kk / n if n else math.nan, "observed_ci95": list(wilson_interval(kk, n))}
        row["judged"] = n >= CALIBRATION_MIN_RUNS
        row["within_tolerance"] = (bool(abs(row["observed"] - row["mean_predicted"]) <= CALIBRATION_TOLERANCE)
                                   if n else None)
        bins.append(row)
    judged = [b for b in bins if b["judged"]]
    return {"n": int(p.size), "brier": float(np.mean((p - y) ** 2)) if p.size else math.nan,
            "mean_predicted": float(p.mean()) if p.size else math.nan,
            "observed": float(y.mean()) if p.size else math.nan, "bins": bins,
            "calibrated": all(b["within_tolerance"] for b in judged) if judged else None}


def calibration(rows: list[dict], edges=CALIBRATION_EDGES, rule: str = "lander") -> dict:
    """Does P(safe) mean what it says? Per terrain and over all of them.

    Every designation (any strategy) with a predicted ``p_safe`` is an event whose
    outcome is the ground truth at the touchdown point (target plus navigation error) by
    ``rule`` (``CALIBRATION_RULES``): ``"lander"`` (the lander rule on the reference DEM,
    without noise, in the orientation the lander chose), ``"footprint"`` (the declared
    footprint rule, ``truth.touchdown_truth``) or ``"both"``. Reported: the reliability
    table (predicted P in ``edges`` bins against the observed safe rate, its 95 % Wilson
    interval, and whether it lies within ``CALIBRATION_TOLERANCE`` of the mean prediction
    where the bin holds at least ``CALIBRATION_MIN_RUNS`` designations), the Brier score,
    and the fraction of ``psafe`` designations truly safe (a ``no_safe_site`` run is not
    a designation; it is counted in ``psafe_no_safe_site``). Give the rows of one margin
    policy (``finalise`` takes the campaign's first): each policy designates the same
    runs again.

    Returns
    -------
    dict
        ``{terrain or "all": {"n", "brier", "mean_predicted", "observed", "bins": [...],
        "calibrated", "psafe": {"n", "true_safe", "rate", "rate_ci95", "no_safe_site"},
        "by_strategy": {strategy: {"n", "brier", "mean_predicted", "observed", "bins", "calibrated"}}}}``
    """
    col = CALIBRATION_RULES[one_of("rule", rule, tuple(CALIBRATION_RULES))]
    out = {}
    terrains = list(dict.fromkeys(r["terrain"] for r in rows))
    for t in terrains + ["all"]:
        tr = [r for r in rows if t == "all" or r["terrain"] == t]
        ev = [r for r in tr if r["status"] == "ok" and r.get("p_safe") is not None
              and math.isfinite(r["p_safe"])]
        p = np.array([r["p_safe"] for r in ev], dtype=float)
        y = np.array([bool(r.get(col, False)) for r in ev], dtype=float)
        rec = _reliability(p, y, edges)
        ps = [r for r in tr if r["strategy"] == "psafe"]
        ok = [r for r in ps if r["status"] == "ok"]
        k = sum(bool(r.get(col, False)) for r in ok)
        rec["psafe"] = {"n": len(ok), "true_safe": k, "rate": k / len(ok) if ok else math.nan,
                        "rate_ci95": list(wilson_interval(k, len(ok))),
                        "no_safe_site": len(ps) - len(ok)}
        rec["by_strategy"] = {}
        for st in dict.fromkeys(r["strategy"] for r in ev):
            sp = np.array([r["p_safe"] for r in ev if r["strategy"] == st])
            sy = np.array([bool(r.get(col, False)) for r in ev if r["strategy"] == st], dtype=float)
            rel = _reliability(sp, sy, edges)
            rec["by_strategy"][st] = {k2: rel[k2] for k2 in ("n", "brier", "mean_predicted", "observed", "bins",
                                                             "calibrated")}
        rec["rule"] = rule
        out[t] = rec
    return out


def finalise(config: CampaignConfig, out_dir: str, *, elapsed_s: float = math.nan,
             computed: int = 0) -> dict:
    """Merge the parts, write ``runs.parquet``, ``summary.json``, the report and figures."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from .io import atomic_output, nan_to_none, write_json
    from .report import write_report

    parts = os.path.join(out_dir, "parts")
    rows = []
    for ti, r in config.tasks():
        rows += pq.read_table(os.path.join(parts, _part_name(config, ti, r))).to_pylist()
    table = pa.Table.from_pylist(rows)
    with atomic_output(os.path.join(out_dir, "runs.parquet")) as tmp:
        pq.write_table(table, tmp)
    summary = summarise(rows, config.seed)
    # one margin policy's designations (the first) by our algorithm: the others are the same
    # runs again, and the thesis's algorithm has no P(safe) to calibrate
    first = [r for r in rows if r.get("margin", config.margins[0]) == config.margins[0]
             and r.get("algorithm", "ours") == "ours"]
    calib = calibration(first)
    calib_rules = {rule: calibration(first, rule=rule) for rule in CALIBRATION_RULES}
    meta = {"runs_per_terrain": config.runs, "strategies": list(config.strategies),
            "seed": config.seed, "computed_this_call": computed, "elapsed_s": elapsed_s,
            "sensor": config.sensor, "path": config.path, "thesis": config.thesis,
            "margins": list(config.margins), "noise": config.hda.noise}
    write_json(os.path.join(out_dir, "summary.json"),
               nan_to_none({"campaign": meta, "terrains": summary, "calibration": calib,
                            "calibration_by_rule": calib_rules}))
    scenarios = {t.name: build_scenario(t, config.terrain_seed) for t in config.terrains}
    write_report(out_dir, summary, rows, scenarios, config, calibration=calib)
    return summary
