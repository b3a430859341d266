"""The single-shot HDA pipeline: points (or a DEM) in, designation out.

Stages, each a module of its own: ``lidar.scan`` -> ``regrid.regrid`` ->
``planes.fit_planes`` -> ``hazards.hazard_maps`` -> ``psafe.lander_safety`` ->
``designation.designate``. This module only composes them, times them, and turns the
result into the ``result.json`` record.

**Height sigma and P(safe)** (issue 10). ``HdaConfig.noise`` chooses where each node's
height sigma comes from (``lunarhda.sampling``):

* ``"auto"`` (default): the sensor's own model where the input has one (a simulated
  ``LidarScan`` -> ``LidarScan.noise``; a TOF frame or any cloud given with
  ``run_hda_points(..., noise=...)``); otherwise a declared ``height_sigma_m`` (per
  return, or per node of an input DEM); otherwise ``EmpiricalNoise`` from the data (a
  point cloud: the returns' residuals to the DEM they built; a DEM: its nodes against
  their neighbours). The result says which (``HdaResult.noise``);
* ``"empirical"``: ``EmpiricalNoise`` whatever the input carries;
* ``"none"``: no sigma and no P(safe) (the thesis pipeline alone, fastest); the
  ``psafe`` strategy and ``min_psafe`` then refuse to run.

With a sigma, ``psafe.lander_safety`` gives the lander's P(safe), tilt, clearance and
best orientation on every cell (``HdaResult.safety``); ``min_psafe`` and the ``psafe``
strategy use it (``designation``). Where P(safe) cannot be had in ``"auto"`` mode (too
few returns to estimate the noise, a grid too coarse for the lander's pads) the result
carries a warning saying so and no P(safe); a strategy that needs it is an error.

Called from outside the package, ``run_hda``, ``run_hda_points`` and
``simulate_single_shot`` also issue each of the result's warnings as a
``LunarhdaWarning`` (``lunarhda.log``), and every stage is logged on the ``lunarhda``
logger.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ._validate import as_points, as_rng, in_range, one_of, positive, positive_int
from .designation import PSAFE_MARGIN, Designation, designate
from .detection import DetectionLimits, SamplingGeometry, detection_limits
from .footprint import Footprint
from .hazards import DISTANCE_FORMS, TERRAIN_FORMS, HazardMaps, HazardThresholds, get_strategy, hazard_maps
from .core.threads import kernel_threads
from .lander import Lander, get_lander, lander_for_footprint
from .lidar import LidarConfig, LidarScan, scan
from .log import stage, warn_result
from .margins import MarginPolicy, margin_maps, parse_margin
from .planes import PlaneFitConfig, SmoothPlanes, fit_planes
from .psafe import LanderSafety, PsafeConfig, lander_safety
from .regrid import Regridded, estimate_gsd, grid_for_points, grid_for_scan, regrid
from .safety import SiteSafety, assess_sites
from .sampling import NOISE_MODELS, EmpiricalNoise, Sampling, SamplingModel, vertical_noise
from .terrain import Dem
from .unresolved import RockModel
from .units import (check_cloud_scale, check_footprint_scale, check_height_sigma, check_relief_scale,
                    check_tolerance_scale, footprint_unit_hint)

__all__ = ["HdaConfig", "HdaResult", "run_hda", "run_hda_points", "simulate_single_shot",
           "dem_as_points", "MIN_POINTS", "MAX_CELLS", "BYTES_PER_CELL", "check_grid", "check_span",
           "resolution_warnings",
           "plane_fit_seconds", "NOISE_CHOICES"]

#: ``HdaConfig.noise``: where the per-node height sigma comes from (module docstring)
NOISE_CHOICES = ("auto", "empirical", "none")

#: ``min_psafe="auto"``: every strategy refuses sites below this P(safe) (README, "P(safe)")
MIN_PSAFE_AUTO = 0.95

MIN_POINTS = 16  # fewer points than a 4 x 4 grid cannot hold a footprint window and a margin
#: default size guard: about 7 GB of maps at ``BYTES_PER_CELL``, well inside a 24 GB machine
MAX_CELLS = 25_000_000
#: measured peak memory per grid cell of the whole pipeline (2048^2: 1.1 GB), with margin
BYTES_PER_CELL = 300
#: fewest cells across the footprint for a plane fit to mean anything
MIN_FOOTPRINT_CELLS = 3


@dataclass(frozen=True)
class HdaConfig:
    """Everything after the sensor (Table 3.1 defaults).

    Parameters
    ----------
    planes : PlaneFitConfig
        Footprint (``planes.footprint``, also ``HdaConfig.footprint``), LMedS settings.
        Default ``method="auto"``: the exact LMedS on small maps, the fast method on
        large ones (``PlaneFitConfig.resolved``; the result's config holds the choice).
    thresholds : HazardThresholds
        Slope and roughness tolerances.
    strategy : str
        ``"ls"``, ``"ls+dtnr"``, ``"ls+dtns"`` or ``"ls+dtnr+dtns"``.
    distance_form : {"inverse", "linear"}
        Distance-to-hazard cost (``hazards`` module docstring).
    distance_scale_m : float or None, m
        ``d0`` of the inverse form; None = the footprint radius (``d0_m``).
    terrain_form : {"product", "max"}
        Eq. 14's product, or the maximum of the normalised parameters.
    clear_footprint : bool
        Also forbid targets with a rock or slant under the footprint.
    gsd_m : float or None
        Grid spacing for point input; None = eq. 1 for a scan, else the mean point
        spacing.
    max_cells : int
        Size guard: a uniform grid of more cells is refused before anything is
        allocated (the message gives the grid, the memory it would need and this limit).
    margin : MarginPolicy
        Thresholds derated by the sampling (``lunarhda.margins``); default ``auto``: the
        derated maps where nothing else guards the designation (no P(safe) threshold in
        force: the Monte Carlo figures of issue 14, far safer on near-tolerance rocks and
        slopes), the thesis's maps where a P(safe) threshold does (``derates``: P(safe)
        then carries the sampling's uncertainty, detecting rocks down to the noise floor
        itself, and derated maps only add noise bumps that push the cost optimum off clear
        patches: README, issue 21's campaigns); ``none`` is the thesis's maps, bit for bit;
        a value derates always.
    lander : Lander, str or None
        The lander of the P(safe) rule: a ``Lander``, a preset name or a .json/.yaml
        file (``lander.get_lander``, read here); None = the lander the footprint and
        tolerances stand for (``lander.lander_for_footprint``: the ``thesis`` preset for
        the defaults).
    psafe : PsafeConfig
        Orientation sweep and rule of P(safe).
    noise : {"auto", "empirical", "none"}
        Source of the per-node height sigma (module docstring).
    height_sigma_m : float or None, m
        Declared height sigma of every input sample (a DEM's nodes, or each return of a
        point cloud without a sensor model); used by ``noise="auto"``. A per-node array
        for a DEM goes to ``run_hda(..., height_sigma_m=...)``.
    min_psafe : float, "auto" or None
        Any strategy refuses cells whose P(safe) is below this (0..1); ``"auto"``
        (default) is ``MIN_PSAFE_AUTO`` whenever P(safe) is computed (every strategy: a
        site that cannot be certified is not designated) and nothing with
        ``noise="none"`` (the thesis pipeline alone); None: no threshold.
    psafe_margin : float
        ``psafe`` strategy: sites within this of the largest P(safe) are ranked by the
        integrated cost (``designation`` module docstring).
    sampling : SamplingModel
        Interpolation term of the sampling model (``relief_slope``).
    rock_model : RockModel
        What P(safe) assumes about rocks the grid cannot resolve (``lunarhda.unresolved``:
        abundance estimated from the map by default, or declared).
    """

    planes: PlaneFitConfig = PlaneFitConfig(method="auto")
    thresholds: HazardThresholds = HazardThresholds()
    strategy: str = "ls+dtnr+dtns"
    distance_form: str = "inverse"
    distance_scale_m: float | None = None
    terrain_form: str = "product"
    clear_footprint: bool = False
    gsd_m: float | None = None
    max_cells: int = MAX_CELLS
    margin: MarginPolicy = MarginPolicy("auto")
    lander: Lander | str | None = None
    psafe: PsafeConfig = PsafeConfig()
    noise: str = "auto"
    height_sigma_m: float | None = None
    min_psafe: float | str | None = "auto"
    psafe_margin: float = PSAFE_MARGIN
    sampling: SamplingModel = SamplingModel()
    rock_model: RockModel = RockModel()

    def __post_init__(self):
        strat = get_strategy(self.strategy)
        if self.lander is not None and not isinstance(self.lander, Lander):
            object.__setattr__(self, "lander", get_lander(self.lander))
        if not isinstance(self.psafe, PsafeConfig):
            raise TypeError(f"psafe must be a PsafeConfig, got {type(self.psafe).__name__}")
        if not isinstance(self.sampling, SamplingModel):
            raise TypeError(f"sampling must be a SamplingModel, got {type(self.sampling).__name__}")
        one_of("noise", self.noise, NOISE_CHOICES)
        if self.height_sigma_m is not None:
            check_height_sigma(self.height_sigma_m)
        if isinstance(self.min_psafe, str):
            one_of("min_psafe", self.min_psafe, ("auto",))
        elif self.min_psafe is not None:
            in_range("min_psafe", self.min_psafe, 0.0, 1.0)
        in_range("psafe_margin", self.psafe_margin, 0.0, 1.0)
        if not isinstance(self.rock_model, RockModel):
            raise TypeError(f"rock_model must be a RockModel, got {type(self.rock_model).__name__}")
        if self.noise == "none" and (strat.rank == "p_safe" or self.min_psafe_value is not None):
            raise ValueError(f"{'strategy ' + repr(strat.name) if strat.rank == 'p_safe' else 'min_psafe'} "
                             "needs P(safe), which noise='none' turns off")
        one_of("distance_form", self.distance_form, DISTANCE_FORMS)
        one_of("terrain_form", self.terrain_form, TERRAIN_FORMS)
        if self.distance_scale_m is not None:
            positive("distance_scale_m", self.distance_scale_m)
        if self.gsd_m is not None:
            positive("gsd_m", self.gsd_m)
        positive_int("max_cells", self.max_cells, 16)
        if not isinstance(self.planes, PlaneFitConfig):
            raise TypeError(f"planes must be a PlaneFitConfig, got {type(self.planes).__name__}")
        if not isinstance(self.thresholds, HazardThresholds):
            raise TypeError(f"thresholds must be HazardThresholds, got {type(self.thresholds).__name__}")
        if not isinstance(self.margin, MarginPolicy):
            raise TypeError(f"margin must be a MarginPolicy, got {type(self.margin).__name__}")
        check_tolerance_scale(self.footprint.size_m, self.thresholds.roughness_m)

    @property
    def footprint(self) -> Footprint:
        """The lander footprint (held by ``planes``)."""
        return self.planes.footprint

    @property
    def d0_m(self) -> float:
        """``d0`` (m) of the inverse distance cost: ``distance_scale_m`` or the footprint radius."""
        return self.distance_scale_m if self.distance_scale_m is not None else self.footprint.radius_m

    def with_strategy(self, strategy: str) -> "HdaConfig":
        return replace(self, strategy=strategy)

    @property
    def lander_model(self) -> Lander:
        """The lander of the P(safe) rule (``lander``, or the footprint's)."""
        if self.lander is not None:
            return self.lander
        return lander_for_footprint(self.footprint.size_m, self.thresholds.slope_rad,
                                    self.thresholds.roughness_m)

    @property
    def min_psafe_value(self) -> float | None:
        """The threshold in force: ``min_psafe``, with ``"auto"`` resolved (module docstring)."""
        if self.min_psafe == "auto":
            return None if self.noise == "none" else MIN_PSAFE_AUTO
        return self.min_psafe

    @property
    def derates(self) -> bool:
        """The hazard maps use the margin policy's derated thresholds (``margin``): ``auto``
        only where no P(safe) threshold is in force."""
        if not self.margin.active:
            return False
        return not (self.margin.mode == "auto" and self.min_psafe_value is not None)

    @property
    def needs_psafe(self) -> bool:
        """The designation itself needs P(safe) (the ``psafe`` strategy or an explicit ``min_psafe``)."""
        return get_strategy(self.strategy).rank == "p_safe" or (self.min_psafe is not None
                                                                 and self.min_psafe != "auto")

    def to_record(self) -> dict:
        """The ``parameters`` fields of ``result.json`` (names fixed: other tools read them)."""
        return {
            "strategy": self.strategy,
            "footprint_m": float(self.footprint.size_m),
            "slope_tolerance_deg": self.thresholds.slope_deg,
            "roughness_tolerance_m": self.thresholds.roughness_m,
            "distance_form": self.distance_form,
            "distance_scale_m": self.d0_m,
            "terrain_form": self.terrain_form,
            "clear_footprint": self.clear_footprint,
            "lmeds": self.planes.to_record(),
            "margin": self.margin.to_record(),
            "margin_derates_maps": self.derates,
            "min_psafe": self.min_psafe_value,
            "min_psafe_rule": "auto" if self.min_psafe == "auto" else "declared",
            "rock_model": self.rock_model.to_record(),
            "psafe_margin": self.psafe_margin,
            "noise": self.noise,
            "height_sigma_m": self.height_sigma_m,
            "relief_slope": self.sampling.relief_slope,
            "orientation_step_deg": float(np.rad2deg(self.psafe.orientation_step_rad)),
            "orientation_rule": self.psafe.orientation_rule,
        }


@dataclass(frozen=True, eq=False)
class HdaResult:
    """Every intermediate product of one designation.

    Attributes
    ----------
    dem : Dem
        The uniform DEM the hazards were computed on (metres; its ``crs`` and
        ``crs_unit_m`` say how its coordinates map to the input's CRS).
    regridded : Regridded or None
        Regridding details (None when a DEM was the input).
    planes : SmoothPlanes
    maps : HazardMaps
    designation : Designation
        In the DEM's frame, metres.
    config : HdaConfig
    timings_ms : dict
        Wall time per stage.
    source : dict
        The input (``PointCloud.source`` / ``Dem.source``): path, format, rows dropped,
        unit assumptions; empty for arrays.
    level : LevelFrame or None
        Sensor -> level transform when the input was camera data.
    level_report : dict or None
        How the level frame was chosen (``lunarhda.level.level_points``).
    z_unit_m : float
        Metres per vertical unit of the input (the target's ``z`` is reported in it).
    warnings : tuple of str
        One line each: what the user must know about this answer (resolution too coarse
        for the footprint, a tilted frame, dropped rows, ...).
    detection : DetectionLimits or None
        The smallest rock and slope the sampling lets the maps see (``lunarhda.detection``).
    safety : LanderSafety or None
        The lander's P(safe), tilt, clearance and orientation maps (None when no height
        sigma was had: ``noise`` says why).
    height_sigma : (rows, cols) float array or None, m
        Per-node height sigma behind ``safety`` (inf where unknown).
    sampling : Sampling or None
        The sampling model's parts when the sigma came from a regrid.
    noise : str
        Where the sigma came from, in words (or why there is none).
    assessment : SiteSafety or None
        P(safe) whole: the lander and footprint-rule factors on the DEM times the
        unresolved-rock factor (``lunarhda.safety``); ``p_safe`` is its product.
    """

    dem: Dem
    regridded: Regridded | None
    planes: SmoothPlanes
    maps: HazardMaps
    designation: Designation
    config: HdaConfig
    timings_ms: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)
    level: object | None = None
    level_report: dict | None = None
    z_unit_m: float = 1.0
    warnings: tuple[str, ...] = ()
    detection: DetectionLimits | None = None
    safety: LanderSafety | None = None
    height_sigma: np.ndarray | None = None
    sampling: Sampling | None = None
    noise: str = "none"
    assessment: SiteSafety | None = None

    @property
    def p_safe(self) -> np.ndarray | None:
        """(rows, cols) P(safe) (0 where unknown), or None: ``P_geometry x P_unresolved``
        (``lunarhda.safety``)."""
        if self.assessment is not None:
            return self.assessment.p_safe
        return None if self.safety is None else self.safety.p_safe

    @property
    def height_sigma_m(self) -> np.ndarray | None:
        """(rows, cols) per-node height sigma, m (inf where unknown), or None."""
        return self.height_sigma

    def target_safety(self) -> dict:
        """The lander at the target: ``p_safe``, ``orientation_deg``, ``tilt_deg``,
        ``clearance_m``, ``lander_safe`` (deterministic verdict), ``height_sigma_m``
        (None where not defined or no target)."""
        d = self.designation
        keys = ("p_safe", "orientation_deg", "tilt_deg", "clearance_m", "lander_safe", "height_sigma_m",
                "p_safe_factors")
        out = dict.fromkeys(keys)
        if not d.ok:
            return out
        if self.safety is not None:
            at = self.safety.at(d.row, d.col)
            o = at["orientation_deg"]
            out.update(p_safe=at["p_safe"], orientation_deg=None if o is None else round(o, 9), tilt_deg=at["tilt_deg"],
                       clearance_m=at["clearance_m"], lander_safe=at["safe"])
        if self.assessment is not None:
            fac = self.assessment.at(d.row, d.col)
            out["p_safe"] = fac.pop("p_safe")
            out["p_safe_factors"] = fac
        if self.height_sigma is not None:
            v = float(self.height_sigma[d.row, d.col])
            out["height_sigma_m"] = v if np.isfinite(v) else None
        return out

    def __repr__(self) -> str:
        d = self.designation
        rows, cols = self.dem.shape
        where = (f"target=({d.x_m:.3f}, {d.y_m:.3f}) m, cost={d.cost:.4f}" if d.ok else "no safe site")
        return (f"HdaResult({d.strategy}: {where}; {rows} x {cols} grid at {self.dem.cell_size_m:g} m"
                f"{'; ' + str(len(self.warnings)) + ' warning(s)' if self.warnings else ''})")

    def restrategise(self, strategy: str) -> "HdaResult":
        """The same measurement designated with another strategy (planes are reused)."""
        cfg = self.config.with_strategy(strategy)
        t0 = time.perf_counter()
        maps = _maps(self.planes, self.dem.cell_size_m, cfg, self.maps.margins)
        t1 = time.perf_counter()
        if cfg.needs_psafe and self.safety is None:
            raise ValueError(f"strategy {strategy!r} needs P(safe), which this result does not have "
                             f"({self.noise})")
        des = _designate(self.dem, self.planes, maps, cfg, self.assessment, self.level_report)
        t2 = time.perf_counter()
        tm = dict(self.timings_ms, hazards=1e3 * (t1 - t0), designation=1e3 * (t2 - t1))
        return replace(self, maps=maps, designation=des, config=cfg, timings_ms=tm)

    def with_margin(self, margin) -> "HdaResult":
        """The same measurement under another margin policy (planes are reused).

        ``margin``: a ``MarginPolicy`` or its command-line text (``auto``, ``none``, metres).
        Without the sampling model (a result regridded without a noise model) the margins
        take their noise floor from the roughness map (``lunarhda.margins``).
        """
        pol = parse_margin(margin)
        cfg = replace(self.config, margin=pol)
        t0 = time.perf_counter()
        det, margins = _detection(self.dem, cfg, self.regridded,
                                  None if self.detection is None else self.detection.geometry, self.planes)
        maps = _maps(self.planes, self.dem.cell_size_m, cfg, margins if cfg.derates else None)
        t1 = time.perf_counter()
        assessment = self.assessment
        if self.safety is not None:
            # the designation's thresholds changed; P(safe)'s detections (always the noise-floor
            # thresholds) did not, but the factors are recomputed with the new config's lander
            ev = _evidence(self.dem, cfg, self.regridded, None if self.detection is None else self.detection.geometry,
                           self.planes, margins)
            assessment = assess_sites(self.dem, self.height_sigma, self.planes, maps, self.safety, cfg, self.regridded,
                                      evidence=ev)
        t2 = time.perf_counter()
        des = _designate(self.dem, self.planes, maps, cfg, assessment, self.level_report)
        t3 = time.perf_counter()
        tm = dict(self.timings_ms, hazards=1e3 * (t1 - t0), designation=1e3 * (t3 - t2))
        if self.safety is not None:
            tm["psafe_unresolved"] = 1e3 * (t2 - t1)
        return replace(self, maps=maps, designation=des, config=cfg, timings_ms=tm, detection=det,
                       assessment=assessment)

    def with_rock_model(self, rock_model) -> "HdaResult":
        """The same measurement with another ``RockModel`` (or its command-line text:
        ``auto``, an abundance): the unresolved-rock factor, P(safe) and the designation
        again (planes and maps are reused)."""
        rm = rock_model if isinstance(rock_model, RockModel) else RockModel(rock_model)
        cfg = replace(self.config, rock_model=rm)
        if self.safety is None:
            return replace(self, config=cfg)
        t0 = time.perf_counter()
        ev = (self.assessment.evidence if self.assessment is not None and self.assessment.evidence is not None
              else _evidence(self.dem, cfg, self.regridded,
                             None if self.detection is None else self.detection.geometry, self.planes,
                             self.maps.margins))
        assessment = assess_sites(self.dem, self.height_sigma, self.planes, self.maps, self.safety, cfg,
                                  self.regridded, evidence=ev)
        t1 = time.perf_counter()
        des = _designate(self.dem, self.planes, self.maps, cfg, assessment, self.level_report)
        t2 = time.perf_counter()
        tm = dict(self.timings_ms, psafe_unresolved=1e3 * (t1 - t0), designation=1e3 * (t2 - t1))
        return replace(self, designation=des, config=cfg, timings_ms=tm, assessment=assessment)

    def to_crs(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Grid coordinates (m) to the output CRS's units."""
        u = self.dem.crs_unit_m
        return x_m / u, y_m / u

    def to_record(self) -> dict:
        """The ``result.json`` fields (names fixed: other tools read them).

        ``target`` is in the frame of the output rasters: the input's CRS and units for
        georeferenced input (``z`` in the input's vertical unit), the level frame (m) for
        camera data, which also get ``target_sensor_frame`` (the camera frame, m).
        ``target_m`` is the same point in metres in the computation frame.
        """
        d = self.designation
        rec = {
            "status": d.status,
            "strategy": d.strategy,
            "target": None,
            "target_m": None if not d.ok else {"x": d.x_m, "y": d.y_m, "z": d.z_m},
            "cell": None if not d.ok else {"row": d.row, "col": d.col},
            "cost": d.cost,
            "slope_deg": d.slope_deg,
            "roughness_m": d.roughness_m,
            "weights": {k: d.weights.get(k, 0.0) for k in ("terrain", "dtnr", "dtns")},
            "grid": {"gsd_m": self.dem.cell_size_m, "origin": list(self.dem.origin_m),
                     "shape": list(self.dem.shape),
                     "row_axis": "y increases with row; node (r, c) at (x0 + c*gsd, y0 + r*gsd), metres"},
            "crs": _crs_record(self.dem),
            "n_eligible_cells": d.n_eligible,
            "reason": d.reason,
            "n_unknown_cells": int(self.maps.unknown.sum()),
            "n_rock_cells": int((self.maps.rocks & ~self.maps.unknown).sum()),
            "n_slant_cells": int((self.maps.slants & ~self.maps.unknown).sum()),
            "parameters": self.config.to_record(),
            **self.target_safety(),
            "lander": self.config.lander_model.to_record(),
            "uncertainty": self._uncertainty_record(),
            "warnings": list(self.warnings),
            "timings_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
        }
        if d.ok:
            x, y = self.to_crs(d.x_m, d.y_m)
            rec["target"] = {"x": x, "y": y, "z": d.z_m / self.z_unit_m}
            if self.level is not None:
                back = self.level.invert(np.array([[d.x_m, d.y_m, d.z_m]]))[0]
                rec["target_sensor_frame"] = {"x": float(back[0]), "y": float(back[1]), "z": float(back[2])}
        if self.source:
            rec["input"] = dict(self.source)
        if self.level_report is not None:
            rec["level"] = dict(self.level_report)
        if self.level is not None:
            rec["level_frame"] = self.level.to_record()
        if self.regridded is not None:
            rec["points"] = {"used": self.regridded.n_used, "outside_grid": self.regridded.n_outside}
        if self.detection is not None:
            rec["detection_limit"] = self.detection.to_record()
        if self.maps.margins is not None:
            rec["margins"] = self.maps.margins.to_record()
        return rec

    def _uncertainty_record(self) -> dict:
        sig = self.height_sigma
        rec = {"noise": self.noise, "p_safe_computed": self.safety is not None}
        if sig is not None:
            fin = sig[np.isfinite(sig)]
            if self.sampling is not None:
                rec["relief_slope"] = self.sampling.model.relief_slope
            rec["height_sigma_m"] = ({"median": float(np.median(fin)), "p95": float(np.percentile(fin, 95)),
                                      "max": float(fin.max())} if fin.size else None)
        if self.safety is not None:
            rec["orientations_deg"] = [float(v) for v in np.rad2deg(self.safety.orientations_rad)]
            rec["n_cells_p_safe_positive"] = int((self.p_safe > 0).sum())
            rec["n_cells_lander_safe"] = int(self.safety.safe.sum())
        if self.assessment is not None:
            rec.update(self.assessment.to_record())
            rec["p_safe"] = "P_lander x P_footprint x P_unresolved (lunarhda.safety)"
        return rec

    def to_xarray(self):
        """The maps as an ``xarray.Dataset`` (north-up ``x``/``y`` in the output CRS's
        units, one variable per map with its units, a rioxarray-compatible
        ``spatial_ref``). Needs the ``xarray`` extra."""
        from .io.xarray import result_to_dataset

        return result_to_dataset(self)


def _crs_record(dem: Dem) -> dict | None:
    if dem.crs is None:
        return None
    from .io.crs import crs_info

    return crs_info(dem.crs).to_record()


def _maps(planes: SmoothPlanes, cell_size_m: float, cfg: HdaConfig, margins=None) -> HazardMaps:
    return hazard_maps(planes.slope_rad, planes.roughness_m, cell_size_m, cfg.thresholds,
                       cfg.strategy, distance_scale_m=cfg.d0_m, distance_form=cfg.distance_form,
                       terrain_form=cfg.terrain_form, margins=margins)


def _detection(dem: Dem, config: HdaConfig, regridded, geometry: SamplingGeometry | None, planes=None):
    """Detection limits of this grid and, for an active margin policy, its margin maps."""
    s = dem.cell_size_m
    hw = config.footprint.half_width(s)
    geom = geometry if geometry is not None else SamplingGeometry.from_dem(s)
    samp = regridded.sampling if regridded is not None else None
    node_sigma = None
    if samp is not None:
        f = samp.height_sigma_m[np.isfinite(samp.height_sigma_m)]
        node_sigma = float(np.median(f)) if f.size else None
    pol = config.margin
    det = detection_limits(geom, config.thresholds, hw, node_sigma_m=node_sigma, probability=pol.probability,
                           aspect=pol.rock_aspect)
    def maps_of(policy):
        return margin_maps(policy, config.thresholds, geom, s, hw, dem.shape,
                           height_sigma_m=None if samp is None else samp.height_sigma_m,
                           weight=None if regridded is None else regridded.weight,
                           roughness_m=None if planes is None else planes.roughness_m)

    margins = maps_of(pol) if pol.active else None
    return det, margins


def _evidence(dem: Dem, config: HdaConfig, regridded, geometry: SamplingGeometry | None, planes,
              margins) -> "MarginMaps | None":
    """The thresholds P(safe)'s unresolved-rock factor detects rocks with: ``--margin auto``'s
    (down to the noise floor), whatever margin the designation uses, so that P(safe) is a
    property of the map and not of the hazard policy. The thesis's 0.3 m rock map sees none
    of the rocks at the tolerance, and P(safe) built on it believed the prior (README, "P(safe)
    on anyone's point cloud")."""
    if config.noise == "none":
        return None
    if margins is not None and margins.policy.mode == "auto":
        return margins
    auto = replace(config.margin, mode="auto", rock_margin_m=None)
    _, ev = _detection(dem, replace(config, margin=auto), regridded, geometry, planes)
    return ev


def _designate(dem: Dem, planes: SmoothPlanes, maps: HazardMaps, cfg: HdaConfig,
               assessment: SiteSafety | None, level_report: dict | None = None) -> Designation:
    """The designation, its ``no_safe_site`` reason completed by the level frame's note (a
    tilt that ``--level auto`` kept as a slope, ``lunarhda.level.level_points``)."""
    des = _designate_cells(dem, planes, maps, cfg, assessment)
    note = (level_report or {}).get("no_safe_site_note")
    if des.ok or not note:
        return des
    return replace(des, reason=f"{des.reason}; {note}" if des.reason else note)


def _designate_cells(dem: Dem, planes: SmoothPlanes, maps: HazardMaps, cfg: HdaConfig,
                     assessment: SiteSafety | None) -> Designation:
    thr = cfg.min_psafe_value if assessment is not None else None
    if assessment is None and cfg.min_psafe == "auto" and cfg.noise != "none":
        # no P(safe) to certify a site with: the honest answer is that none is certified
        des = designate(dem, planes, maps, clear_footprint=cfg.clear_footprint, psafe_margin=cfg.psafe_margin)
        return replace(des, status="no_safe_site", x_m=None, y_m=None, z_m=None, row=None, col=None, cost=None,
                       slope_deg=None, roughness_m=None, n_eligible=0,
                       reason="P(safe) could not be computed, so no site can be certified: give the sensor's "
                              "noise (--height-sigma) or designate without it (--min-psafe none)")
    des = designate(dem, planes, maps, clear_footprint=cfg.clear_footprint,
                    p_safe=None if assessment is None else assessment.p_safe, min_psafe=thr,
                    psafe_margin=cfg.psafe_margin)
    if not des.ok and des.best_cell is not None and thr is not None:
        des = replace(des, reason=assessment.explain(*des.best_cell, thr))
    return des


def check_grid(shape: tuple[int, int], cell_size_m: float, config: "HdaConfig") -> None:
    """Refuse a grid before anything is allocated: too many cells, or a footprint wider than it.

    Raises ``ResourceError`` (a ValueError) naming the grid, the memory it would need and
    ``config.max_cells``, or ``ValueError`` when the footprint window does not fit.
    """
    from .io.errors import ResourceError

    rows, cols = (int(v) for v in shape)
    cells = rows * cols
    if cells > config.max_cells:
        raise ResourceError(f"a grid of {rows} x {cols} = {cells:,} cells at {cell_size_m:g} m would need about "
                            f"{_gb(cells)} GB; the limit is {config.max_cells:,} cells "
                            "(--max-cells): use a coarser --gsd or crop the input")
    fp = config.footprint
    across = fp.size_m / cell_size_m  # arithmetic only: nothing of the window's size is allocated
    hint = footprint_unit_hint(fp.size_m, (cols * cell_size_m, rows * cell_size_m))
    if not np.isfinite(across) or across > min(rows, cols):
        raise ValueError(f"footprint_m {fp.size_m:g} m spans {_count(across)} cells at {cell_size_m:g} m, "
                         f"larger than the {rows} x {cols} map{hint}")
    hw = fp.half_width(cell_size_m)
    if 2 * hw + 1 > min(rows, cols):
        raise ValueError(f"footprint_m {fp.size_m:g} m spans {2 * hw + 1} cells at "
                         f"{cell_size_m:g} m, larger than the {rows} x {cols} map{hint}")


def check_lander_fits(lander: Lander, shape: tuple[int, int], cell_size_m: float) -> None:
    """Refuse a lander wider than the map before any P(safe) work (it fits at no site).

    A lander whose extent (pads and body, ``Lander.extent_m`` radius) spans more than the
    map's smaller side has no site to be judged at; most often a length in the wrong
    unit (a lander file in millimetres). Raises ``ValueError`` naming both sizes.
    """
    rows, cols = (int(v) for v in shape)
    side_m = min(rows, cols) * float(cell_size_m)
    across_m = 2.0 * lander.extent_m
    if not across_m <= side_m:
        raise ValueError(f"the lander {lander.name!r} is {across_m:g} m across (pads and body), wider than the "
                         f"{rows * cell_size_m:g} x {cols * cell_size_m:g} m map: it fits at no site (a lander "
                         f"length in the wrong unit, or the wrong map?)")


def check_span(span_m, cell_size_m: float, config: "HdaConfig") -> None:
    """``check_grid`` for an extent (m) before its cell counts are integers.

    Works in floating point so that an absurd spacing (``--gsd 5e-324``) is refused with
    the numbers instead of overflowing an integer conversion.
    """
    from .io.errors import ResourceError

    with np.errstate(over="ignore", divide="ignore"):
        cols = float(span_m[0]) / cell_size_m + 2.0
        rows = float(span_m[1]) / cell_size_m + 2.0
        cells = rows * cols
    if not np.isfinite(cells) or cells > config.max_cells:
        raise ResourceError(f"a grid of {_count(rows)} x {_count(cols)} cells at {cell_size_m:g} m would need "
                            f"about {_gb(cells)} GB; the limit is {config.max_cells:,} cells (--max-cells): use "
                            "a coarser --gsd or crop the input")


def _count(v: float) -> str:
    return f"{int(v):,}" if v < 1e12 else f"{v:.3g}"


def _gb(cells: float) -> str:
    v = cells * BYTES_PER_CELL / 1e9
    return f"{v:.1f}" if v < 1e6 else f"{v:.3g}"


def resolution_warnings(cell_size_m: float, config: "HdaConfig") -> list[str]:
    """Warnings about a grid too coarse for the footprint (one line each)."""
    fp = config.footprint.size_m
    across = fp / cell_size_m
    out = []
    if across < MIN_FOOTPRINT_CELLS:
        out.append(f"the {fp:g} m footprint spans only {across:.1f} cells at {cell_size_m:g} m: slope and "
                   f"roughness are not resolved under it (need at least {MIN_FOOTPRINT_CELLS} cells across, "
                   f"a grid of {fp / MIN_FOOTPRINT_CELLS:.3g} m or finer)")
    return out


def plane_fit_seconds(cells: int, window_cells: int, method: str) -> float:
    """Rough wall time of the plane fit on this machine class (2 cores), for progress lines.

    Measured (``benchmarks/bench_cli.py``): exact 1.2e-8 s per window point (14 s for
    the Kinect frame's 511 x 534 cells x 67 x 67 window on 2 idle cores), fast 1.2-2e-6 s
    per cell. ``_plane_fit_estimate`` corrects the exact one for the machine's load.
    """
    if method == "exact":
        return cells * (1e-6 + 1.2e-8 * window_cells)
    return cells * 1.5e-6


def _plane_fit_estimate(dem: Dem, config: "HdaConfig") -> float:
    """``plane_fit_seconds``, for a long exact fit scaled by a timed probe of the same kernel.

    The static figure assumes idle cores; with the other core busy the exact LMedS took
    3-4 x longer than printed. A fit that the static figure puts at 2 s or more is
    preceded by the same fit on a small synthetic map (a window of at most 41 x 41 cells,
    at least 2e6 window points: about 1 % of such a fit) whose time per window point
    scales the estimate. The exact method fits the known cells only: they are counted.
    """
    rows, cols = dem.shape
    side = 2 * config.footprint.half_width(dem.cell_size_m) + 1
    if config.planes.method != "exact":
        return plane_fit_seconds(rows * cols, side * side, config.planes.method)
    # the exact LMedS fits known cells only (the Kinect frame at its own spacing: 46 %)
    known = int(np.isfinite(dem.z_m).sum())
    est = plane_fit_seconds(known, side * side, "exact")
    if est < 2.0:
        return est
    k = min(side, 41)               # probe window, cells a side
    n = max(2 * k + 1, int(math.sqrt(2e6 / (k * k))) + k)
    g = np.random.default_rng(0)
    yy, xx = np.mgrid[0:n, 0:n] * dem.cell_size_m
    probe = Dem(0.1 * xx + 0.05 * yy + g.normal(0.0, 0.01 * config.footprint.size_m, (n, n)), dem.cell_size_m)
    pc = replace(config.planes, footprint=Footprint((k - 1) * dem.cell_size_m, config.footprint.shape))
    # the first call of a process loads the kernel from numba's cache (0.1-1 s): not timed
    fit_planes(Dem(probe.z_m[:5, :5], dem.cell_size_m), replace(pc, footprint=Footprint(dem.cell_size_m)), 0)
    t0 = time.perf_counter()
    fit_planes(probe, pc, 0)
    per_point = (time.perf_counter() - t0) / (n * n * k * k)
    return max(est, known * (1e-6 + per_point * side * side))


def _note(progress, message: str, seconds: float | None = None):
    stage(progress, message, seconds)


def _announces_warnings(fn):
    """A public entry point: the ``HdaResult`` it returns (alone, or last of a tuple) has
    its warnings issued as ``LunarhdaWarning`` when the caller is outside the package."""
    @functools.wraps(fn)
    def public(*args, **kwargs):
        out = fn(*args, **kwargs)
        warn_result((out[-1] if isinstance(out, tuple) else out).warnings)
        return out
    return public


def _run_dem(dem: Dem, config: HdaConfig, rng, regridded=None, timings=None, progress=None, **kw) -> HdaResult:
    """``_run_dem_stages`` with the kernels' threads chosen by the grid's size
    (``core.threads``: a small frame runs on one thread)."""
    with kernel_threads(dem.z_m.size):
        return _run_dem_stages(dem, config, rng, regridded, timings, progress, **kw)


def _run_dem_stages(dem: Dem, config: HdaConfig, rng, regridded=None, timings=None, progress=None, *,
             source=None, level=None, level_report=None, z_unit_m=1.0, warnings=(),
             geometry: SamplingGeometry | None = None, sigma=None) -> HdaResult:
    """The stages after the DEM. ``sigma``: ``(height_sigma or None, Sampling or None,
    description, warnings)`` from ``_sigma_for_dem`` / ``_regrid_with_sigma``."""
    check_grid(dem.shape, dem.cell_size_m, config)
    if config.noise != "none" and config.lander is not None:   # the footprint's own lander: check_grid
        check_lander_fits(config.lander_model, dem.shape, dem.cell_size_m)
    rng = as_rng(rng)
    timings = dict(timings or {})
    rows, cols = dem.shape
    # method="auto" decided for this map: the result's config (and result.json) says which ran
    config = replace(config, planes=config.planes.resolved(dem.shape, dem.cell_size_m))
    hw = config.footprint.half_width(dem.cell_size_m)
    _note(progress, f"fitting smooth planes on {rows} x {cols} cells ({config.planes.method} method, "
                    f"{2 * hw + 1} x {2 * hw + 1} window)",
          _plane_fit_estimate(dem, config) if progress is not None else None)
    t0 = time.perf_counter()
    planes = fit_planes(dem, config.planes, rng)
    t1 = time.perf_counter()
    _note(progress, "hazard maps and designation")
    det, margins = _detection(dem, config, regridded, geometry, planes)
    maps = _maps(planes, dem.cell_size_m, config, margins if config.derates else None)
    t2 = time.perf_counter()
    sig, samp, noise, sig_warn = sigma if sigma is not None else _sigma_for_dem(dem, config, None)
    safety = None
    if sig is not None:
        _note(progress, f"lander P(safe) ({config.lander_model.name})")
        try:
            safety = lander_safety(dem, sig, config.lander_model, config.psafe)
        except ValueError as exc:           # a grid the lander's pads cannot be placed on
            if config.needs_psafe:
                raise
            sig_warn = tuple(sig_warn) + (f"P(safe) not computed: {exc}",)
            noise = f"{noise}; P(safe) not computed"
        if safety is not None and not np.isfinite(safety.tilt_deg).any():      # no site with every pad known
            lan = config.lander_model
            sig_warn = tuple(sig_warn) + (
                f"P(safe) is 0 everywhere: the lander {lan.name!r} ({lan.extent_m:g} m across) fits at no site "
                f"of the {dem.shape[0] * dem.cell_size_m:g} x {dem.shape[1] * dem.cell_size_m:g} m map with "
                f"every node under it known",)
    assessment = None
    if safety is not None:
        assessment = assess_sites(dem, sig, planes, maps, safety, config, regridded,
                                  evidence=_evidence(dem, config, regridded, geometry, planes, margins))
    t3 = time.perf_counter()
    des = _designate(dem, planes, maps, config, assessment, level_report)
    t4 = time.perf_counter()
    timings.update(lmeds=1e3 * (t1 - t0), hazards=1e3 * (t2 - t1))
    if sig is not None:
        timings["psafe"] = 1e3 * (t3 - t2)
    timings["designation"] = 1e3 * (t4 - t3)
    warns = (tuple(warnings) + tuple(resolution_warnings(dem.cell_size_m, config))
             + tuple(det.warnings(config.margin.label if config.derates or config.min_psafe_value is None
                                  else "psafe")) + tuple(sig_warn))
    return HdaResult(dem, regridded, planes, maps, des, config, timings, dict(source or {}), level,
                     level_report, z_unit_m, warns, det, safety, sig, samp, noise, assessment)


def _no_sigma(config: HdaConfig, why: str):
    """``noise="auto"`` could not get a sigma: a warning, or an error if the designation needs it."""
    if config.needs_psafe:
        raise ValueError(f"{'strategy ' + repr(config.strategy) if get_strategy(config.strategy).rank == 'p_safe' else 'min_psafe'}"
                         f" needs P(safe), but {why}")
    return None, None, f"none: {why}", (f"P(safe) not computed: {why}",)


def _sigma_for_dem(dem: Dem, config: HdaConfig, height_sigma_m) -> tuple:
    """Per-node sigma of a DEM given as such: declared, else estimated from the DEM."""
    if config.noise == "none":
        return None, None, "none (noise='none')", ()
    known = np.isfinite(dem.z_m)
    if height_sigma_m is None:
        height_sigma_m = config.height_sigma_m
    if height_sigma_m is not None and config.noise == "auto":
        sig = np.asarray(height_sigma_m, dtype=float)
        if sig.ndim == 0:
            sig = np.full(dem.shape, float(sig))
        if sig.shape != dem.shape:
            raise ValueError(f"height_sigma_m must be a scalar or have the DEM's shape {dem.shape}, got {sig.shape}")
        if not (sig[known] > 0).all() or np.isnan(sig[known]).any():
            raise ValueError("height_sigma_m must be > 0 (or inf for unknown) on every known node: a real "
                             "sensor has noise, and a sigma of 0 makes every site certain")
        desc = (f"declared: {float(sig.flat[0]):g} m per node" if (sig == sig.flat[0]).all()
                else f"declared per node (median {float(np.median(sig[known])) if known.any() else math.nan:g} m)")
        return np.where(known, sig, np.inf), None, desc, ()
    try:
        s = EmpiricalNoise().estimate_dem(dem.z_m)
    except ValueError as exc:
        if config.noise == "empirical":
            raise
        return _no_sigma(config, str(exc))
    return (np.where(known, s, np.inf), None,
            f"empirical: {s:.4g} m from the DEM's nodes against their neighbours (errs large: relief counts)", ())


def _regrid_with_sigma(pts, gsd, origin, shape, crs, crs_unit, config: HdaConfig, noise, scan_noise=None):
    """Regrid with the noise model ``config.noise`` picks (module docstring).

    With ``noise="none"`` an active margin policy still gets its sampling model (the
    scan's own, else ``EmpiricalNoise``: ``lunarhda.margins``), but no P(safe) sigma.

    Returns
    -------
    (Regridded, sigma tuple for ``_run_dem``, warnings)
    """
    declared = False
    if config.noise == "none":
        model = (scan_noise if scan_noise is not None else EmpiricalNoise()) if config.margin.active else None
    elif config.noise == "empirical":
        model = EmpiricalNoise()
    elif noise is not None:
        if not isinstance(noise, NOISE_MODELS):
            raise TypeError(f"noise must be one of {', '.join(c.__name__ for c in NOISE_MODELS)}, "
                            f"got {type(noise).__name__}")
        model = noise
    elif config.height_sigma_m is not None:
        model = vertical_noise(pts.shape[0], config.height_sigma_m, "declared height sigma per return")
        declared = True
    else:
        model = EmpiricalNoise()   # no sensor model: the returns' own scatter (sampling module)
    off = (None, None, "none (noise='none')", ())
    if model is None:
        return regrid(pts, gsd, origin, shape, crs, crs_unit_m=crs_unit), off, ()
    try:
        rg = regrid(pts, gsd, origin, shape, crs, crs_unit_m=crs_unit, noise=model, sampling_model=config.sampling)
    except ValueError as exc:
        if not isinstance(model, EmpiricalNoise) or config.noise == "empirical" \
                or "cannot estimate the noise" not in str(exc):
            raise
        # said, not silent: the margins take their noise floor from the roughness map, and
        # P(safe) is not computed (an error if the designation needs it)
        rg = regrid(pts, gsd, origin, shape, crs, crs_unit_m=crs_unit)
        warns = ()
        if config.margin.active:
            warns = (f"margins: {exc.args[0].split(': ', 1)[-1].split('; ')[0]}, so the rock threshold's noise "
                     "floor comes from the roughness map and there is no slope margin",)
        return rg, (off if config.noise == "none" else _no_sigma(config, str(exc))), warns
    if config.noise == "none":
        return rg, off, ()
    desc = rg.sampling.noise
    if declared:
        desc = f"declared: {config.height_sigma_m:g} m per return"
    return rg, (rg.height_sigma_m, rg.sampling, desc, ()), ()


def _as_dem(data, cell_size_m) -> Dem:
    if isinstance(data, Dem):
        if cell_size_m is not None:
            raise ValueError("cell_size_m applies to a bare 2-D array, not to a Dem (it has its own)")
        return data
    if type(data).__name__ == "DataArray":
        from .io.xarray import dem_from_dataarray

        return dem_from_dataarray(data, cell_size_m)
    arr = np.asarray(data)
    if arr.ndim == 2 and arr.dtype.kind in "fiu":
        if cell_size_m is None:
            raise ValueError(f"a bare 2-D array of shape {arr.shape} needs cell_size_m (its grid spacing, m); "
                             "its row 0 is the smallest y")
        return Dem(arr, cell_size_m)
    raise TypeError(f"run_hda takes a Dem, a PointCloud, an xarray.DataArray or a 2-D array with cell_size_m, "
                    f"got {type(data).__name__}" + (f" of shape {arr.shape}" if hasattr(arr, "shape") else ""))


@_announces_warnings
def run_hda(data, config: HdaConfig | None = None, rng=None, *, cell_size_m: float | None = None,
            progress=None, height_sigma_m=None, noise=None) -> HdaResult:
    """Slope, roughness, cost maps and designation.

    Parameters
    ----------
    data : Dem, PointCloud, xarray.DataArray or (rows, cols) array
        A uniform DEM (NaN = unknown); a 2-D array needs ``cell_size_m`` (row 0 at the
        smallest y); a DataArray needs ``x``/``y`` coordinates (any order, e.g. north-up,
        as rioxarray reads a GeoTIFF). A ``PointCloud`` (``lunarhda.read``) is regridded
        first (``run_hda_points``); a camera-frame cloud must be levelled first
        (``lunarhda.level.level_points``).
    config : HdaConfig or None (None: the defaults, ``HdaConfig()``)
    rng : Generator, int or None
        Seeds the LMedS triples.
    cell_size_m : float or None
        Grid spacing of a bare array, m.
    progress : callable(message, seconds or None) or None
        Told when each long stage starts, with a rough estimate of its duration.
    height_sigma_m : float or (rows, cols) float array or None, m
        Per-node height sigma of a DEM input (overrides ``config.height_sigma_m``; inf =
        unknown). Not for point input (give ``noise``).
    noise : RayNoise, SensorNoise, EmpiricalNoise or None
        Measurement model of a ``PointCloud`` input (``run_hda_points``).

    Returns
    -------
    HdaResult
    """
    config = HdaConfig() if config is None else config
    if not isinstance(config, HdaConfig):
        raise TypeError(f"config must be an HdaConfig, got {type(config).__name__}")
    from .io.pointcloud import PointCloud

    if isinstance(data, PointCloud):
        if height_sigma_m is not None:
            raise ValueError("height_sigma_m (per node) applies to a DEM input; a point cloud takes noise= "
                             "or config.height_sigma_m (per return)")
        return run_hda_points(data, config, rng, progress=progress, noise=noise)
    if noise is not None:
        raise ValueError("noise= (a measurement model of points) applies to point input, not to a DEM; "
                         "give its height_sigma_m instead")
    dem = _as_dem(data, cell_size_m)
    _check_dem_scale(dem, config)
    if config.gsd_m is not None and not np.isclose(config.gsd_m, dem.cell_size_m):
        if height_sigma_m is not None and np.ndim(height_sigma_m) > 0:
            raise ValueError("a per-node height_sigma_m array cannot follow a DEM onto another grid (gsd_m); "
                             "give a scalar")
        if height_sigma_m is not None:
            config = replace(config, height_sigma_m=float(height_sigma_m))
        return run_hda_points(dem_as_points(dem), config, rng, progress=progress)
    src = dict(dem.source or {})
    return _run_dem(dem, config, rng, progress=progress, source=src, z_unit_m=float(src.get("z_unit_m", 1.0)),
                    warnings=tuple(src.get("warnings", ())), sigma=_sigma_for_dem(dem, config, height_sigma_m))


def dem_as_points(dem: Dem):
    """A DEM's known nodes as a terrain-frame ``PointCloud`` in its CRS's units.

    ``run_hda`` uses it to put a DEM on another grid spacing (``HdaConfig.gsd_m``): the
    nodes are regridded as points by eq. 1-4, like any measurement.
    """
    from .io.crs import crs_info
    from .io.pointcloud import PointCloud

    r, c = np.nonzero(np.isfinite(dem.z_m))
    u = dem.crs_unit_m
    pts = np.column_stack([dem.x_m[c] / u, dem.y_m[r] / u, dem.z_m[r, c]])
    info = crs_info(dem.crs) if dem.crs is not None else None
    return PointCloud(pts, "terrain", info, u, 1.0, dict(dem.source or {}, regridded_from_dem=True))


@_announces_warnings
def run_hda_points(points, config: HdaConfig | None = None, rng=None, *, origin_m=None, shape=None,
                   crs=None, progress=None, noise=None) -> HdaResult:
    """Regrid a point cloud (eq. 1-4), then fit planes, map hazards and designate.

    Parameters
    ----------
    points : (N, 3) float array, m, or PointCloud
        Terrain-frame points, z up, finite. A ``PointCloud`` brings its CRS and units
        (converted to metres; outputs convert back) and its source record; a camera-frame
        one must be levelled first.
    config : HdaConfig or None (None: the defaults, ``HdaConfig()``)
        ``config.gsd_m`` sets the grid spacing (None = mean point spacing).
    rng : Generator, int or None
    origin_m, shape : optional
        A fixed grid (e.g. the eq. 2 grid of a scan); default: the points' bounding box.
    crs : str or None
        CRS of bare metre points (a PointCloud carries its own).
    progress : callable or None
        As in ``run_hda``.
    noise : RayNoise, SensorNoise, EmpiricalNoise or None
        Measurement model of the points (``TofFrame.noise()``, ``LidarScan.noise``,
        ``SensorNoise``); None: ``config.noise`` decides (module docstring).
    """
    config = HdaConfig() if config is None else config
    from .io.pointcloud import PointCloud

    extra = {}
    crs_unit = 1.0
    if isinstance(points, PointCloud):
        pc = points
        if pc.frame == "camera" and pc.n >= MIN_POINTS:
            raise ValueError(f"points from {pc.source.get('path', 'the input')} are in a camera frame: level them "
                             "first (lunarhda.level.level_points, or --level on the command line)")
        if crs is not None:
            raise ValueError("crs is given by the PointCloud; do not pass it again")
        if pc.crs is not None:
            crs, crs_unit = pc.crs.wkt, pc.crs.unit_m
        extra = dict(source=pc.source, level=pc.level, level_report=pc.level_report,
                     z_unit_m=pc.z_unit_m if pc.frame == "terrain" else 1.0,
                     warnings=tuple(pc.source.get("warnings", ()))
                     + tuple((pc.level_report or {}).get("warnings", ())))
        pts = as_points("points", pc.points_m())
    else:
        pts = as_points("points", points)
        if crs is not None:
            from .io.crs import crs_info

            info = crs_info(crs, "crs")
            if info.unit_m != 1.0:
                raise ValueError(f"crs {info.name!r} is in {info.unit_name}, but bare points are metres: pass a "
                                 "PointCloud with its units (lunarhda.read, or PointCloud(points, crs=...)) instead")
            crs = info.wkt
    if pts.shape[0] < MIN_POINTS:
        src = extra.get("source", {})
        dropped = [f"{src[k]} {what}" for k, what in (("rows_dropped", "rows with NaN or infinite coordinates"),
                                                       ("no_return", "no-return points")) if src.get(k)]
        why = f" left after dropping {' and '.join(dropped)}" if dropped else ""
        raise ValueError(f"point cloud too small: {pts.shape[0]} points{why}, need at least {MIN_POINTS}")
    t0 = time.perf_counter()
    gsd = config.gsd_m if config.gsd_m is not None else estimate_gsd(pts)
    if origin_m is None or shape is None:
        span = pts[:, :2].max(axis=0) - pts[:, :2].min(axis=0)
        if not (span > 0).all():
            raise ValueError(f"points span no area in x, y (extent {span[0]:g} x {span[1]:g} m): a line or "
                             "a single point has no slope to measure")
        _check_points_scale(pts, gsd, span, config, crs is None,
                            extra.get("source", {}).get("path", "the points"))
        check_span(span, gsd, config)
        if min(span) >= config.footprint.size_m:   # else check_grid says the map is too small
            _check_strip(pts, config)
        origin_m, shape = grid_for_points(pts, gsd)
    check_grid(shape, gsd, config)
    # measured 0.17 s for 10 k points and 0.9 s for the Kinect's 271 k (most of it the
    # returns' noise estimate); it was pts * 2e-8 (5 ms for the Kinect)
    _note(progress, f"regridding {pts.shape[0]:,} points onto {shape[0]} x {shape[1]} cells at {gsd:g} m",
          0.1 + pts.shape[0] * 3e-6)
    with kernel_threads(int(shape[0]) * int(shape[1])):
        rg, sigma, rg_warn = _regrid_with_sigma(pts, gsd, origin_m, shape, crs, crs_unit, config, noise)
        geom = _points_geometry(rg, pts)
        t1 = time.perf_counter()            # "regrid": the grid, its sigma and the noise estimate
    if rg_warn:
        extra["warnings"] = tuple(extra.get("warnings", ())) + rg_warn
    return _run_dem(rg.dem, config, rng, rg, {"regrid": 1e3 * (t1 - t0)}, progress, geometry=geom,
                    sigma=sigma, **extra)


def run_fused(acc, config: HdaConfig, rng, *, n_used: int, points_xy=None, relief_slope_map=None,
              progress=None, level=None, level_report=None) -> HdaResult:
    """The stages after the regrid on a ``fusion.DemAccumulator``'s fused map
    (``stream.FrameStream``): what ``run_hda_points`` does with its ``Regridded``.

    The sigma is the fused mean's (``acc.sampling``) when every frame was added with a
    noise model, else estimated from the fused DEM (``config.noise``); ``points_xy`` are
    the returns the unresolved-rock model plants among, ``n_used`` the returns on the grid,
    ``relief_slope_map`` the fused relief of the interpolation term (``regrid``'s); the
    levelling report's warnings lead the result's, as in ``run_hda_points``.
    """
    dem = acc.dem()
    check_grid(dem.shape, dem.cell_size_m, config)
    samp = (acc.sampling(config.sampling, relief_slope_map) if acc.n_frames and not acc.frames_without_noise
            else None)
    rg = Regridded(dem, acc.W.copy(), int(n_used), 0, samp, points_xy)
    if config.noise == "none":
        sigma = (None, None, "none (noise='none')", ())
    elif samp is not None:
        sigma = (samp.height_sigma_m, samp, samp.noise, ())
    else:
        sigma = _sigma_for_dem(dem, config, None)
    geom = _points_geometry(rg, np.zeros((0, 3)))
    return _run_dem(dem, config, rng, rg, None, progress, geometry=geom, sigma=sigma, level=level,
                    level_report=level_report, source={"format": "stream", "frames": acc.n_frames},
                    warnings=tuple((level_report or {}).get("warnings", ())))   # as run_hda_points


def _check_strip(pts: np.ndarray, config: "HdaConfig") -> None:
    """Refuse points that lie along a line or a strip narrower than the footprint in any
    direction (the principal axes of x, y), not only along x or y: no site fits on them,
    and a bounding-box grid of a diagonal line is almost all unknown cells."""
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    across = xy @ vecs[:, 0]
    along = xy @ vecs[:, 1]
    width = float(across.max() - across.min())
    size = config.footprint.size_m
    if not width >= size:
        length = float(along.max() - along.min())
        angle = round(float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))) % 180
        raise ValueError(f"the points lie along a strip {width:.3g} m wide and {length:.3g} m long (at "
                         f"{angle:.0f} deg from x), narrower than the {size:g} m footprint: no site fits on it")


def _check_points_scale(pts, gsd, span, config: HdaConfig, units_assumed: bool, what: str):
    """``lunarhda.units``: a cloud's spacing (where no CRS declares its units), footprint and
    relief checked against each other before the regrid."""
    if units_assumed:
        check_cloud_scale(pts, gsd if config.gsd_m is None else estimate_gsd(pts), what)
    check_footprint_scale(config.footprint.size_m, gsd, gsd_given=config.gsd_m is not None, what=what)
    check_relief_scale(pts[:, 2], span, what)


def _check_dem_scale(dem: Dem, config: HdaConfig):
    """``lunarhda.units`` for a DEM: footprint against its cells and extent, relief against
    its extent."""
    what = (dem.source or {}).get("path", "the DEM")
    rows, cols = dem.shape
    span = (cols * dem.cell_size_m, rows * dem.cell_size_m)
    check_footprint_scale(config.footprint.size_m, dem.cell_size_m,
                          gsd_given=config.gsd_m is not None and not np.isclose(config.gsd_m, dem.cell_size_m),
                          what=what)
    check_relief_scale(dem.z_m[np.isfinite(dem.z_m)], span, what)


def _points_geometry(rg: Regridded, pts: np.ndarray) -> SamplingGeometry:
    """The detection model's view of a point cloud: its density over the known cells and
    the returns' height noise (the sampling model's, else estimated from the residuals)."""
    from .sampling import EmpiricalNoise

    s = rg.dem.cell_size_m
    area = float(np.isfinite(rg.dem.z_m).sum()) * s * s
    sigma, how = 0.0, "noise unknown"
    if rg.sampling is not None:
        ms, ne = rg.sampling.measurement_sigma_m, rg.sampling.n_effective
        ok = np.isfinite(ms) & (ne > 0)
        if ok.any():
            sigma, how = float(np.median(ms[ok] * np.sqrt(ne[ok]))), rg.sampling.noise
    else:
        W = rg.weight
        E = np.where(W > 0, np.nan_to_num(rg.dem.z_m) * W, 0.0)
        try:
            sigma = EmpiricalNoise().estimate(pts, E, W, rg.dem.origin_m[0], rg.dem.origin_m[1], s)
            how = "noise from the residuals"
        except ValueError:
            pass
    return SamplingGeometry.from_points(s, max(rg.n_used, 1), max(area, s * s), sigma,
                                        f"point density ({how})")


@_announces_warnings
def simulate_single_shot(reference: Dem, lidar: LidarConfig | None = None,
                         config: HdaConfig | None = None, rng=None) -> tuple[LidarScan, HdaResult]:
    """Scan a reference DEM and run the HDA on the measurement (thesis section 3.2).

    The grid is the eq. 2 grid centred under the sensor at the eq. 1 GSD unless
    ``config.gsd_m`` is set. With ``noise="auto"`` the height sigma is the scan's own
    model (``LidarScan.noise``: range and mirror-angle noise; not the navigation errors).
    ``lidar`` and ``config`` None take the defaults, ``LidarConfig()`` and ``HdaConfig()``.

    Returns
    -------
    (LidarScan, HdaResult)
    """
    config = HdaConfig() if config is None else config
    lidar = LidarConfig() if lidar is None else lidar
    rng = as_rng(rng)
    gsd = config.gsd_m if config.gsd_m is not None else lidar.gsd_m
    check_span((lidar.swath_m, lidar.swath_m), gsd, config)
    n = lidar.samples if config.gsd_m is None else int(np.ceil(lidar.swath_m / gsd))
    check_grid((n + 1, n + 1), gsd, config)
    t0 = time.perf_counter()
    with kernel_threads((n + 1) * (n + 1)):
        sc = scan(reference, lidar, rng)
        t1 = time.perf_counter()
        origin, shape = grid_for_scan(sc.nadir_xy_m, gsd, n)
        if sc.points.shape[0] < MIN_POINTS:
            raise ValueError(f"the scan returned {sc.points.shape[0]} points, need at least {MIN_POINTS}")
        rg, sigma, rg_warn = _regrid_with_sigma(sc.points, gsd, origin, shape, reference.crs,
                                                reference.crs_unit_m, config,
                                                sc.noise if config.noise == "auto" else None, scan_noise=sc.noise)
    t2 = time.perf_counter()
    res = _run_dem(rg.dem, replace(config, gsd_m=gsd), rng, rg,
                   {"scan": 1e3 * (t1 - t0), "regrid": 1e3 * (t2 - t1)},
                   geometry=SamplingGeometry.from_lidar(lidar, gsd), sigma=sigma, warnings=rg_warn)
    return sc, res
