"""Simulated powered descent: multi-frame mapping and re-designation (issue 13).

The thesis designates once, from one scan at 500 m. A flight system images the site
again and again as it descends (ALHAT on Morpheus): every flash-lidar frame is fused
into the map, the safety map is re-evaluated, and the target moves while the vehicle
can still reach another site. ``simulate_descent`` flies that loop over a reference DEM.

**Trajectory** (``Approach``). A straight approach in the vertical plane of azimuth
``azimuth_rad`` (direction of travel, from +x towards +y): it starts at slant range
``slant_range_m`` from the nominal site at elevation ``flight_path_angle_rad`` (seen
from the site) and ends ``final_height_m`` above the target, where the terminal
vertical descent (``Terminal``) begins. Speed along the path falls linearly in time
(constant deceleration) from ``initial_speed_mps`` to ``final_speed_mps``. With the
defaults (1000 m at 45 deg, 30 m/s to 2 m/s) the approach lasts 61 s from 707 m.

**Divert model** (``DivertModel``). Retargeting moves the vehicle sideways: its
horizontal offset ``e(t)`` from the nominal path is planned as the trajectory of least
``integral |a|^2 dt`` from the current offset and offset rate to the target with zero
lateral rate at the end of the approach, a cubic in time. A cubic's acceleration is
linear in time, so its peak is at one end: with time to go ``tau``, current offset
``p0`` and rate ``v0``, a site at offset ``p1`` is reachable when

    |6 (p1 - p0) - 4 tau v0| <= a_max tau^2   and   |6 (p1 - p0) - 2 tau v0| <= a_max tau^2,

two discs of radius ``a_max tau^2 / 6`` (from rest, the reach is ``a_max tau^2 / 6``).
The budget is the lateral acceleration the vehicle can spare for diverts
(``max_accel_mps2``); beside it each divert is priced in lateral delta-v
(``plan_delta_v``: ``integral |a| dt`` of the cubic, ``3 d / tau`` from rest to rest over
``d`` in ``tau``), as the new plan's, and as its excess over keeping the old target, and
as the propellant fraction ``1 - exp(-dv / (g0 isp_s))`` at the engine's ``isp_s``. A new target is
taken only when it is better than the current one by ``hysteresis`` (P(safe), or cost
for the thesis strategy), and never below ``commit_height_m``: the target is frozen
there (frames stop being processed). Sites better by the margin but outside the
envelope are recorded as *rejected as unreachable*.

**Navigation** (``NavigationError``). The vehicle knows its pose with an error: a bias
per descent (position, attitude; 1 sigma per axis) plus white jitter per frame. The
lidar is pointed from the estimated pose at the current target; the frame is
ray-traced from the true pose (``sensors.capture``) and mapped with the estimated one,
so a position bias shifts the whole map (and the touchdown with it: hazard-relative,
it largely cancels) while attitude errors move each frame by range times the error.

**Flash lidar** (``FlashLidar``): a ``pixels`` x ``pixels`` TOF array (128^2, like
ALHAT's flash lidar) with zoom optics: each frame's field of view covers the divert
envelope (plus the lander's extent) within the map, clamped to ``[fov_min_rad,
fov_max_rad]`` (1-20 deg): the resolution grows as the envelope shrinks. Range noise is
Gaussian (``range_sigma_m``).

**Per frame** (timed; the ray trace is the simulation and is not): points with the
estimated pose -> ``fusion.DemAccumulator.add`` (with the frame's noise model) -> the
fused map's per-node sigma (the sampling sigma of the fused mean, plus the spread of
the node's returns: ``DescentConfig.spread_in_sigma``) -> ``psafe.lander_safety`` ->
re-designation. The
alternative strategy ``selection="cost"`` runs the thesis instead (fast smooth planes,
hazard maps, the least integrated cost among eligible cells).

**Terminal phase** (``Terminal``), in its simplest honest form: from ``final_height_m``
above the target (where the least-effort plan has brought the lateral rate to zero) the
vehicle descends vertically at ``final_speed_mps``, holding the horizontal position its
navigation gives for the target; nothing is re-designated or corrected below the commit
height. **Touchdown** is judged on the reference DEM: the true touchdown is the target
minus the navigation position error (bias plus that instant's jitter, drawn from the one
``rng``); the disc rule (``truth.touchdown_truth`` with a disk footprint of
the lander's size and the HDA tolerances) and the lander rule (``psafe`` on the
reference, sigma 0, best orientation) both say whether it is safe. The single-shot
baseline is the target chosen at the first frame, frozen: the same measurement, the
same envelope and the same navigation error.

Every random draw comes from the one ``rng``: the result is a function of the seed.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ._validate import as_rng, in_range, non_negative, one_of, positive, positive_int
from .footprint import Footprint
from .fusion import DemAccumulator
from .lander import Lander, get_lander
from .margins import MarginPolicy
from .pipeline import HdaConfig
from .core.threads import kernel_threads
from .psafe import PsafeConfig, lander_safety
from .registration import REGISTRATION_MODES, RegistrationConfig, height_image, register_dems
from .sampling import SamplingModel
from .sensors import R_BODY_CAMERA, Pose, TofCamera, capture
from .terrain import Dem
from .truth import lander_truth, touchdown_truth

__all__ = ["Approach", "DivertModel", "NavigationError", "FlashLidar", "DescentConfig", "FrameLog",
           "Retarget", "Touchdown", "DescentResult", "simulate_descent", "reachable", "lateral_plan",
           "judge_touchdown", "SELECTIONS", "FRAME_TARGET_MS", "Terminal", "plan_delta_v", "plan_peak_accel",
           "STANDARD_GRAVITY_MPS2"]

SELECTIONS = ("psafe", "cost")
#: the real-time frame target of the fast pipeline (issue 5), ms
FRAME_TARGET_MS = 10.0
#: g0 of the rocket equation (the propellant fraction of a divert), m/s^2
STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class Approach:
    """The nominal approach (module docstring).

    Parameters
    ----------
    slant_range_m : float, m
        Distance from the nominal site at the first frame (1000 m).
    flight_path_angle_rad : float, rad
        Elevation of the vehicle seen from the site at the start, in (0, pi/2) (45 deg).
    final_height_m : float, m
        Height above the target at the end of the approach (30 m).
    initial_speed_mps, final_speed_mps : float, m/s
        Speed along the path at the start and the end (30 and 2 m/s).
    azimuth_rad : float, rad
        Direction of travel in the horizontal plane, from +x towards +y (0: flying +x).
    """

    slant_range_m: float = 1000.0
    flight_path_angle_rad: float = math.radians(45.0)
    final_height_m: float = 30.0
    initial_speed_mps: float = 30.0
    final_speed_mps: float = 2.0
    azimuth_rad: float = 0.0

    def __post_init__(self):
        positive("slant_range_m", self.slant_range_m)
        in_range("flight_path_angle_rad", self.flight_path_angle_rad, 0.0, math.pi / 2, lo_open=True,
                 hi_open=True)
        positive("final_height_m", self.final_height_m)
        if not self.final_height_m < self.start_height_m:
            raise ValueError(f"final_height_m must be below the start height {self.start_height_m:g} m "
                             f"(slant range x sin(flight path angle)), got {self.final_height_m!r}")
        positive("initial_speed_mps", self.initial_speed_mps)
        positive("final_speed_mps", self.final_speed_mps)
        if not self.final_speed_mps <= self.initial_speed_mps:
            raise ValueError(f"final_speed_mps must be <= initial_speed_mps ({self.initial_speed_mps:g}), "
                             f"got {self.final_speed_mps!r}")
        in_range("azimuth_rad", self.azimuth_rad, -4 * math.pi, 4 * math.pi)

    @property
    def start_height_m(self) -> float:
        return self.slant_range_m * math.sin(self.flight_path_angle_rad)

    @property
    def start_downrange_m(self) -> float:
        """Horizontal distance from the site at the start, m."""
        return self.slant_range_m * math.cos(self.flight_path_angle_rad)

    @property
    def path_length_m(self) -> float:
        return math.hypot(self.start_downrange_m, self.start_height_m - self.final_height_m)

    @property
    def duration_s(self) -> float:
        return 2.0 * self.path_length_m / (self.initial_speed_mps + self.final_speed_mps)

    @property
    def direction(self) -> np.ndarray:
        """(2,) unit vector of travel in the horizontal plane."""
        return np.array([math.cos(self.azimuth_rad), math.sin(self.azimuth_rad)])

    def fraction(self, t_s) -> np.ndarray:
        """Fraction of the path flown at time ``t_s`` (s since the first frame), in [0, 1]."""
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, self.duration_s)
        v0, v1, T = self.initial_speed_mps, self.final_speed_mps, self.duration_s
        s = v0 * t - 0.5 * (v0 - v1) / T * t * t
        return s / self.path_length_m

    def nominal(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal offset from the nominal site ((..., 2), m) and height above it (m)."""
        f = self.fraction(t_s)
        horiz = -(1.0 - f)[..., None] * self.start_downrange_m * self.direction
        height = (1.0 - f) * self.start_height_m + f * self.final_height_m
        return horiz, height

    def time_at_height(self, height_m: float) -> float:
        """When the nominal height is ``height_m`` (between the final and start heights), s."""
        h0, h1 = self.start_height_m, self.final_height_m
        in_range("height_m", height_m, h1, h0)
        f = (h0 - height_m) / (h0 - h1)
        s = f * self.path_length_m
        v0, v1, T = self.initial_speed_mps, self.final_speed_mps, self.duration_s
        k = 0.5 * (v0 - v1) / T
        if k == 0.0:
            return s / v0
        return float((v0 - math.sqrt(max(v0 * v0 - 4.0 * k * s, 0.0))) / (2.0 * k))


@dataclass(frozen=True)
class DivertModel:
    """Retargeting rules (module docstring).

    Parameters
    ----------
    max_accel_mps2 : float, m/s^2
        Lateral acceleration available for diverts (0.3 m/s^2).
    hysteresis : float
        A new target must beat the current one by this much: P(safe) for
        ``selection="psafe"`` (0.05), integrated cost for ``"cost"``.
    commit_height_m : float, m
        Below this height above the site the target is frozen (100 m).
    min_p_safe : float
        A frame whose best reachable P(safe) is below this reports ``no_safe_site``
        (and keeps its target: the vehicle must land somewhere) (0.5).
    tie_margin : float
        Sites within this of the best score count as equally good; of those, the one
        nearest the current target is taken (least divert) (0.01).
    isp_s : float, s
        Specific impulse of the engine that flies the diverts, for their propellant
        fraction (320 s, about a LOX/methane engine like Morpheus's).
    """

    max_accel_mps2: float = 0.3
    hysteresis: float = 0.05
    commit_height_m: float = 100.0
    min_p_safe: float = 0.5
    tie_margin: float = 0.01
    isp_s: float = 320.0

    def propellant_fraction(self, delta_v_mps: float) -> float:
        """Fraction of the vehicle's mass burnt for ``delta_v_mps`` (rocket equation)."""
        return float(-math.expm1(-float(delta_v_mps) / (STANDARD_GRAVITY_MPS2 * self.isp_s)))

    def __post_init__(self):
        positive("max_accel_mps2", self.max_accel_mps2)
        non_negative("hysteresis", self.hysteresis)
        positive("commit_height_m", self.commit_height_m)
        in_range("min_p_safe", self.min_p_safe, 0.0, 1.0)
        non_negative("tie_margin", self.tie_margin)
        positive("isp_s", self.isp_s)


@dataclass(frozen=True)
class NavigationError:
    """Pose knowledge error: a bias per descent plus white jitter per frame (1 sigma per axis).

    Parameters
    ----------
    position_sigma_m : float, m
        Position bias (1 m).
    attitude_sigma_rad : float, rad
        Attitude bias (0.35 mrad, 0.02 deg).
    position_jitter_m : float, m
        Per-frame position noise (0.05 m).
    attitude_jitter_rad : float, rad
        Per-frame attitude noise (0.05 mrad).
    """

    position_sigma_m: float = 1.0
    attitude_sigma_rad: float = math.radians(0.02)
    position_jitter_m: float = 0.05
    attitude_jitter_rad: float = 5e-5

    def __post_init__(self):
        for f in ("position_sigma_m", "attitude_sigma_rad", "position_jitter_m", "attitude_jitter_rad"):
            non_negative(f, getattr(self, f))
        in_range("attitude_sigma_rad", self.attitude_sigma_rad, 0.0, 0.1)


@dataclass(frozen=True)
class FlashLidar:
    """A flash lidar with zoom optics (module docstring).

    Parameters
    ----------
    pixels : int
        Pixels per side (128).
    range_sigma_m : float, m
        Range noise, 1 sigma (0.05 m).
    fov_min_rad, fov_max_rad : float, rad
        Zoom range of the (square) field of view (1 and 20 deg).
    """

    pixels: int = 128
    range_sigma_m: float = 0.05
    fov_min_rad: float = math.radians(1.0)
    fov_max_rad: float = math.radians(20.0)

    def __post_init__(self):
        positive_int("pixels", self.pixels, 2)
        non_negative("range_sigma_m", self.range_sigma_m)
        in_range("fov_min_rad", self.fov_min_rad, 0.0, math.pi / 2, lo_open=True, hi_open=True)
        in_range("fov_max_rad", self.fov_max_rad, self.fov_min_rad, math.pi / 2, hi_open=True)

    def fov_for(self, half_width_m: float, range_m: float) -> float:
        """Field of view (rad) that spans ``2 half_width_m`` at ``range_m``, within the zoom."""
        want = 2.0 * math.atan(half_width_m / max(range_m, 1e-9))
        return float(min(max(want, self.fov_min_rad), self.fov_max_rad))

    def camera(self, fov_rad: float) -> TofCamera:
        return TofCamera(self.pixels, self.pixels, fov_rad, fov_rad, self.range_sigma_m, 0.0)


@dataclass(frozen=True)
class DescentConfig:
    """Everything a descent depends on besides the terrain and the seed.

    Parameters
    ----------
    approach : Approach
    divert : DivertModel
    navigation : NavigationError
    lidar : FlashLidar
    lander : Lander or preset name
        The lander of the P(safe) rule (``"thesis"``).
    selection : {"psafe", "cost"}
        Re-designation by the largest P(safe) (``lander_safety`` with the fused sigma)
        or by the thesis's least integrated cost (``hda``).
    frames : int or None
        Frames evenly spaced in time from the first one to the commit height (12).
    rate_hz : float or None
        Instead of ``frames``: one frame every ``1 / rate_hz`` s until the commit height.
    map_size_m : float, m
        Side of the square fused map centred on the nominal site (32 m: with the
        zoom it keeps a 128^2 frame at 1000 m and 45 deg finer than two cells along track,
        so that every node of the first frame gets a return on open ground).
    cell_size_m : float, m
        Grid spacing of the fused map (0.25 m).
    site_xy_m : (float, float) or None
        Nominal site; None = the reference DEM's centre.
    hda : HdaConfig
        Thesis pipeline for ``selection="cost"`` (fast planes) and the disc rule's
        tolerances. Its ``margin`` must be ``none``: the margins of ``lunarhda.margins``
        need the sampling geometry of one scan (return spacing, incidence), which a map
        fused from frames of changing zoom and range does not have; the descent's own
        answer to under-sampling is the fused sigma in P(safe).
    psafe : PsafeConfig
    sampling : SamplingModel
    body_margin_m : float or None, m
        The map's P(safe) checks the belly over ``body_radius_m + body_margin_m`` (at
        most the pads' outer edge); None = one map cell. A bilinear splat spreads a
        rock's edge over a cell and blends it with the ground beside it, so the edge of
        a rock on the map is up to a cell off; the truth is judged with the lander as
        given.
    spread_in_sigma : bool
        Add the frames' disagreement to each node's sampling variance (True): the
        weighted variance, over the frames that reached the node, of each frame's own
        mean there (``sum_k W_k (Z_k - Z)^2 / sum_k W_k``). The fused mean of a node half
        covered by a rock, seen coarsely at first and sharply later, is a diluted rock;
        the frames' disagreement says so. Without it, a hazard that appears only in late
        frames is believed low for a few frames and the target creeps away from it. (The
        spread of single returns, ``DemAccumulator.variance_m2``, would also count the
        relief within a node's support, which the sampling model already covers.)
    initial_offset_m, initial_rate_mps : (float, float)
        Horizontal offset and offset rate of the vehicle from the nominal path at the
        first frame (a dispersed initial state, known to navigation; the first plan
        nulls it).
    registration : {"auto", "none"}
        ``"auto"``: each frame after the first is registered to the fused map before it
        is fused (``lunarhda.registration``: shift, yaw, height offset and tilt on the
        overlap), or keeps the navigation pose where the registration refuses
        (``FrameLog.registration`` says why); ``"none"``: every frame is fused with the
        navigation pose.
    registration_config : RegistrationConfig
    """

    approach: Approach = Approach()
    divert: DivertModel = DivertModel()
    navigation: NavigationError = NavigationError()
    lidar: FlashLidar = FlashLidar()
    lander: Lander | str = "thesis"
    selection: str = "psafe"
    frames: int | None = 12
    rate_hz: float | None = None
    map_size_m: float = 32.0
    cell_size_m: float = 0.25
    site_xy_m: tuple[float, float] | None = None
    hda: HdaConfig = HdaConfig(planes=replace(HdaConfig().planes, method="fast"), margin=MarginPolicy("none"))
    psafe: PsafeConfig = PsafeConfig()
    sampling: SamplingModel = SamplingModel()
    body_margin_m: float | None = None
    spread_in_sigma: bool = True
    initial_offset_m: tuple[float, float] = (0.0, 0.0)
    initial_rate_mps: tuple[float, float] = (0.0, 0.0)
    registration: str = "auto"
    registration_config: RegistrationConfig = RegistrationConfig()

    def __post_init__(self):
        for name, cls in (("approach", Approach), ("divert", DivertModel), ("navigation", NavigationError),
                          ("lidar", FlashLidar), ("hda", HdaConfig), ("psafe", PsafeConfig),
                          ("sampling", SamplingModel), ("registration_config", RegistrationConfig)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        object.__setattr__(self, "lander", get_lander(self.lander))
        one_of("selection", self.selection, SELECTIONS)
        one_of("registration", self.registration, REGISTRATION_MODES)
        if self.hda.margin.active:
            raise ValueError("hda.margin must be 'none' for a descent (its fused map has no single-scan "
                             f"sampling geometry), got {self.hda.margin.mode!r}")
        if self.body_margin_m is not None:
            non_negative("body_margin_m", self.body_margin_m)
        if (self.frames is None) == (self.rate_hz is None):
            raise ValueError(f"give exactly one of frames and rate_hz, got frames={self.frames!r}, "
                             f"rate_hz={self.rate_hz!r}")
        if self.frames is not None:
            positive_int("frames", self.frames, 1)
        else:
            positive("rate_hz", self.rate_hz)
        positive("cell_size_m", self.cell_size_m)
        positive("map_size_m", self.map_size_m)
        if self.map_size_m < 4 * self.lander.extent_m:
            raise ValueError(f"map_size_m must be at least 4 x the lander's extent "
                             f"({4 * self.lander.extent_m:g} m), got {self.map_size_m!r}")
        if self.map_size_m / self.cell_size_m > 4000:
            raise ValueError(f"map_size_m / cell_size_m must be <= 4000 nodes across, got "
                             f"{self.map_size_m:g} / {self.cell_size_m:g}")
        a = self.approach
        in_range("divert.commit_height_m", self.divert.commit_height_m, a.final_height_m, a.start_height_m,
                 hi_open=True)
        if self.site_xy_m is not None:
            x, y = (float(v) for v in self.site_xy_m)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"site_xy_m must be finite, got {self.site_xy_m!r}")
            object.__setattr__(self, "site_xy_m", (x, y))
        for name in ("initial_offset_m", "initial_rate_mps"):
            v = tuple(float(u) for u in getattr(self, name))
            if len(v) != 2 or not all(math.isfinite(u) for u in v):
                raise ValueError(f"{name} must be two finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)

    @property
    def map_lander(self) -> Lander:
        """The lander of the map's P(safe): the belly widened by ``body_margin_m``."""
        lan = self.lander
        m = self.cell_size_m if self.body_margin_m is None else self.body_margin_m
        if m == 0:
            return lan
        r = min(lan.body_radius_m + m, lan.pad_radius_m + 0.5 * lan.pad_diameter_m)
        return replace(lan, body_radius_m=r, name=f"{lan.name}+{m:g} m margin")

    @property
    def commit_time_s(self) -> float:
        return self.approach.time_at_height(self.divert.commit_height_m)

    def frame_times_s(self) -> np.ndarray:
        """Times of the processed frames, s (the first at 0, the last at or before commit)."""
        tc = self.commit_time_s
        if self.frames is not None:
            return np.linspace(0.0, tc, self.frames) if self.frames > 1 else np.zeros(1)
        return np.arange(0.0, tc + 1e-9, 1.0 / self.rate_hz)

    @property
    def frame_period_s(self) -> float:
        """Time between frames, s (inf for a single frame)."""
        t = self.frame_times_s()
        return float(t[1] - t[0]) if t.size > 1 else math.inf

    def to_record(self) -> dict:
        """JSON-ready parameters (angles also in degrees)."""
        a, d, n, li = self.approach, self.divert, self.navigation, self.lidar
        return {
            "approach": {"slant_range_m": a.slant_range_m,
                         "flight_path_angle_deg": math.degrees(a.flight_path_angle_rad),
                         "final_height_m": a.final_height_m, "initial_speed_mps": a.initial_speed_mps,
                         "final_speed_mps": a.final_speed_mps, "azimuth_deg": math.degrees(a.azimuth_rad),
                         "start_height_m": a.start_height_m, "duration_s": a.duration_s},
            "divert": {"max_accel_mps2": d.max_accel_mps2, "hysteresis": d.hysteresis,
                       "commit_height_m": d.commit_height_m, "min_p_safe": d.min_p_safe, "tie_margin": d.tie_margin,
                       "isp_s": d.isp_s, "commit_time_s": self.commit_time_s},
            "navigation": {"position_sigma_m": n.position_sigma_m,
                           "attitude_sigma_mrad": 1e3 * n.attitude_sigma_rad,
                           "position_jitter_m": n.position_jitter_m,
                           "attitude_jitter_mrad": 1e3 * n.attitude_jitter_rad},
            "lidar": {"pixels": li.pixels, "range_sigma_m": li.range_sigma_m,
                      "fov_min_deg": math.degrees(li.fov_min_rad), "fov_max_deg": math.degrees(li.fov_max_rad)},
            "lander": self.lander.to_record(), "map_body_radius_m": self.map_lander.body_radius_m,
            "selection": self.selection,
            "frames": int(self.frame_times_s().size), "frame_period_s": self.frame_period_s,
            "map_size_m": self.map_size_m, "cell_size_m": self.cell_size_m,
            "site_xy_m": None if self.site_xy_m is None else list(self.site_xy_m),
            "hda": self.hda.to_record(),
            "psafe": {"orientation_step_deg": math.degrees(self.psafe.orientation_step_rad),
                      "orientation_rule": self.psafe.orientation_rule},
            "spread_in_sigma": self.spread_in_sigma, "relief_slope": self.sampling.relief_slope,
            "initial_offset_m": list(self.initial_offset_m), "initial_rate_mps": list(self.initial_rate_mps),
            "registration": self.registration,
        }


# --------------------------------------------------------------------------- divert kinematics

def lateral_plan(p0, v0, p1, tau_s: float, t_s):
    """Offset (m) and rate (m/s) at ``t_s`` (s after the plan starts) of the least-effort
    cubic from offset ``p0`` / rate ``v0`` to ``p1`` with zero rate after ``tau_s``.

    ``p0, v0, p1`` : (2,) arrays; returns two (2,) arrays.
    """
    p0, v0, p1 = (np.asarray(v, dtype=float) for v in (p0, v0, p1))
    if tau_s <= 0:
        return p1.copy(), np.zeros(2)
    s = float(np.clip(t_s / tau_s, 0.0, 1.0))
    h00, h10, h01 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s, -2 * s ** 3 + 3 * s ** 2
    p = h00 * p0 + h10 * tau_s * v0 + h01 * p1
    v = ((6 * s * s - 6 * s) * p0 + tau_s * (3 * s * s - 4 * s + 1) * v0 + (6 * s - 6 * s * s) * p1) / tau_s
    return p, v


def reachable(p1, p0, v0, tau_s: float, max_accel_mps2: float) -> np.ndarray:
    """Whether offsets ``p1`` ((..., 2), m) are inside the divert envelope (module docstring).

    ``p0`` / ``v0``: the current offset (m) and rate (m/s), ``tau_s`` the time to go.
    """
    p1 = np.asarray(p1, dtype=float)
    d = 6.0 * (p1 - np.asarray(p0, dtype=float))
    lim = max_accel_mps2 * tau_s * tau_s * (1.0 + 1e-9) + 1e-12
    v0 = np.asarray(v0, dtype=float)
    a0 = np.hypot(*np.moveaxis(d - 4.0 * tau_s * v0, -1, 0))
    a1 = np.hypot(*np.moveaxis(d - 2.0 * tau_s * v0, -1, 0))
    return (a0 <= lim) & (a1 <= lim)


def _plan_accel_ends(p0, v0, p1, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration (m/s^2, (2,) each) of the least-effort cubic at its start and end."""
    p0, v0, p1 = (np.asarray(v, dtype=float) for v in (p0, v0, p1))
    d = 6.0 * (p1 - p0)
    return (d - 4.0 * tau_s * v0) / tau_s ** 2, (2.0 * tau_s * v0 - d) / tau_s ** 2


def plan_peak_accel(p0, v0, p1, tau_s: float) -> float:
    """Peak lateral acceleration (m/s^2) of the least-effort cubic (at one of its ends)."""
    if tau_s <= 0:
        return 0.0
    a0, a1 = _plan_accel_ends(p0, v0, p1, tau_s)
    return float(max(np.hypot(*a0), np.hypot(*a1)))


def plan_delta_v(p0, v0, p1, tau_s: float, until_s: float | None = None) -> float:
    """Lateral delta-v (m/s), ``integral |a| dt``, of the least-effort cubic of
    ``lateral_plan`` from its start to ``until_s`` (default: its end, ``tau_s``).

    The acceleration is linear in time, ``a(s) = a0 + (a1 - a0) s``; its norm is
    integrated with the composite Simpson rule on 512 intervals (exact to 1e-9 relative
    unless the acceleration passes through zero, and then to 1e-6). From rest to rest over
    a distance ``d`` the figure is ``3 d / tau_s``.

    Examples
    --------
    >>> round(plan_delta_v((0, 0), (0, 0), (30, 0), 60.0), 9)
    1.5
    """
    if tau_s <= 0:
        return 0.0
    end = 1.0 if until_s is None else float(np.clip(until_s / tau_s, 0.0, 1.0))
    if end == 0.0:
        return 0.0
    a0, a1 = _plan_accel_ends(p0, v0, p1, tau_s)
    s = np.linspace(0.0, end, 513)
    mag = np.hypot(*(a0[:, None] + (a1 - a0)[:, None] * s[None, :]))
    w = np.ones(513)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return float(tau_s * end / 512 / 3.0 * np.dot(w, mag))


# --------------------------------------------------------------------------- results

def _fields_record(obj) -> dict:
    """A result dataclass's fields, JSON-ready (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in obj.__dict__.items()}


@dataclass(frozen=True)
class Retarget:
    """A change of target at a frame (positions in the map frame, m)."""

    frame: int
    height_m: float
    from_xy_m: tuple[float, float]
    to_xy_m: tuple[float, float]
    from_score: float
    to_score: float
    reason: str
    #: lateral delta-v (m/s) of the new plan to the end of the approach, its excess over
    #: keeping the old target from here, its peak acceleration (m/s^2, at most the
    #: bound) and the propellant fraction of the excess (``DivertModel.isp_s``)
    delta_v_mps: float = math.nan
    extra_delta_v_mps: float = math.nan
    peak_accel_mps2: float = math.nan
    extra_propellant_fraction: float = math.nan


@dataclass(frozen=True)
class FrameLog:
    """One processed frame.

    ``score`` is P(safe) (``selection="psafe"``) or the integrated cost (``"cost"``) of
    the target after this frame; ``p_safe`` is the target's P(safe) (NaN for
    ``"cost"``). ``offset_m`` / ``offset_rate_mps``: the vehicle's lateral state
    relative to the nominal path when the frame was taken (the divert envelope's
    origin). ``rejected`` lists the best site outside the envelope that beat the
    chosen one by the margin (``{"x_m", "y_m", "score", "distance_m"}``), if any, and
    ``n_rejected`` how many cells did. Times in ms: ``processing_ms`` is the HDA's share
    (mapping with the estimated pose, registration, fusion, sigma, safety map,
    re-designation); ``capture_ms`` the simulation's ray trace.

    Registration (``DescentConfig.registration``): ``registration`` is ``"registered"``,
    ``"off"``, ``"reference frame"`` (the first frame: the map is anchored to it),
    ``"height only: <why>"`` (the horizontal part refused, featureless ground: the
    navigation position and yaw kept, the height offset and tilt corrected) or
    ``"refused: <why>"`` (too little overlap: the navigation pose kept);
    ``correction_m`` / ``correction_rad`` the applied shift ``(sx, sy, dz)`` and rotation (small angles about x, y, z);
    ``registration_detail`` the fit's record (``Registration.to_record``). From the
    simulation's truth, over the frame's returns: ``misregistration_m`` (mean) and
    ``misregistration_rms_m`` (3-D RMS) of where the navigation pose put them against
    where the first frame's pose would have (the map's own frame), before the correction;
    ``residual_m`` / ``residual_rms_m`` the same after it (what the registration could
    not remove); ``attitude_error_rad`` the attitude error relative to the first frame's
    and ``residual_attitude_rad`` after the correction's rotation; ``position_error_m``
    the mean error of the fused returns against the truth itself (the map's anchor error
    included). ``disagreement_m`` is the median, over the mapped nodes, of the frames'
    disagreement (``DescentConfig.spread_in_sigma``; NaN when off).
    """

    index: int
    t_s: float
    height_m: float
    slant_range_m: float
    fov_deg: float
    reach_radius_m: float
    vehicle_xy_m: tuple[float, float]
    offset_m: tuple[float, float]
    offset_rate_mps: tuple[float, float]
    target_xy_m: tuple[float, float]
    score: float
    p_safe: float
    best_reachable_score: float
    status: str
    retarget: bool
    rejected: dict | None
    n_rejected: int
    n_returns: int
    known_fraction: float
    processing_ms: float
    stage_ms: dict
    capture_ms: float
    registration: str = "off"
    correction_m: tuple = (0.0, 0.0, 0.0)
    correction_rad: tuple = (0.0, 0.0, 0.0)
    misregistration_m: tuple = (math.nan, math.nan, math.nan)
    misregistration_rms_m: float = math.nan
    residual_m: tuple = (math.nan, math.nan, math.nan)
    residual_rms_m: float = math.nan
    attitude_error_rad: tuple = (math.nan, math.nan, math.nan)
    residual_attitude_rad: tuple = (math.nan, math.nan, math.nan)
    position_error_m: tuple = (math.nan, math.nan, math.nan)
    disagreement_m: float = math.nan
    registration_detail: dict | None = None

    def to_record(self) -> dict:
        return _fields_record(self)


@dataclass(frozen=True)
class Touchdown:
    """A touchdown judged on the reference DEM.

    ``xy_m``: true touchdown point; ``position_error_m``: its distance from the target
    (the navigation error at the end); ``disc_*``: the disc rule (``truth``); ``lander_*``:
    the lander rule (``psafe`` on the reference, sigma 0).
    """

    xy_m: tuple[float, float]
    position_error_m: float
    disc_safe: bool
    disc_slope_deg: float
    disc_max_deviation_m: float
    lander_safe: bool
    lander_tilt_deg: float
    lander_clearance_m: float

    @property
    def safe(self) -> bool:
        """Safe by both rules."""
        return bool(self.disc_safe and self.lander_safe)

    def to_record(self) -> dict:
        rec = _fields_record(self)
        rec["safe"] = self.safe
        return rec


@dataclass(frozen=True)
class Terminal:
    """The terminal phase below the end of the approach (module docstring).

    ``duration_s``: ``final_height_m / final_speed_mps``; ``start_t_s`` / ``touchdown_t_s``:
    its start (the end of the approach) and the touchdown, s since the first frame;
    ``navigation_error_m``: the horizontal navigation error at touchdown (true touchdown =
    target - this); ``lateral_delta_v_mps``: the lateral delta-v of the whole approach
    (every plan over the time it was flown) and ``propellant_fraction`` its share of the
    mass; ``max_divert_accel_mps2``: the largest peak acceleration of any plan, beside the
    bound ``max_accel_mps2``.
    """

    start_height_m: float
    rate_mps: float
    duration_s: float
    start_t_s: float
    touchdown_t_s: float
    navigation_error_m: tuple[float, float]
    lateral_delta_v_mps: float
    propellant_fraction: float
    max_divert_accel_mps2: float
    max_accel_mps2: float

    def to_record(self) -> dict:
        return _fields_record(self)


@dataclass(frozen=True, eq=False)
class DescentResult:
    """A simulated descent.

    Attributes
    ----------
    config : DescentConfig
    site_xy_m : (float, float)
        The nominal site (map frame = the estimated world frame, m).
    frames : tuple of FrameLog
    retargets : tuple of Retarget
    target_xy_m : (float, float)
        Final (committed) target.
    final_choice_height_m : float
        Height above the site at which the final target was chosen (the first frame's
        when it never moved).
    divert_m : float
        Distance from the nominal site to the final target.
    touchdown : Touchdown
    single_shot_target_xy_m : (float, float)
        The target chosen at the first frame (the single-shot baseline).
    single_shot : Touchdown
    nav_position_bias_m, nav_attitude_bias_rad : (3,) tuples
    trajectory : dict
        ``t_s``, ``true_m`` ((K, 3)), ``estimated_m`` ((K, 3)) sampled along the flight.
    map : Dem
        The fused map after the last frame.
    height_sigma_m : (rows, cols) float array
    safety_maps : tuple of (rows, cols) arrays or None
        The safety map (P(safe), or cost) after each frame (``keep_maps=True``).
    terminal : Terminal or None
        The terminal phase and the approach's lateral delta-v.
    """

    config: DescentConfig
    site_xy_m: tuple[float, float]
    frames: tuple
    retargets: tuple
    target_xy_m: tuple[float, float]
    final_choice_height_m: float
    divert_m: float
    touchdown: Touchdown
    single_shot_target_xy_m: tuple[float, float]
    single_shot: Touchdown
    nav_position_bias_m: tuple
    nav_attitude_bias_rad: tuple
    trajectory: dict = field(repr=False)
    map: Dem = field(repr=False)
    height_sigma_m: np.ndarray = field(repr=False)
    safety_maps: tuple | None = field(default=None, repr=False)
    terminal: Terminal | None = None

    @property
    def n_retargets(self) -> int:
        """Changes of target after the first designation (frame 0's choice is that)."""
        return sum(r.frame > 0 for r in self.retargets)

    @property
    def processing_ms(self) -> np.ndarray:
        return np.array([f.processing_ms for f in self.frames])

    def to_record(self) -> dict:
        """The ``result.json`` fields."""
        pm = self.processing_ms
        period = self.config.frame_period_s
        return {
            "site_xy_m": list(self.site_xy_m),
            "target_xy_m": list(self.target_xy_m),
            "final_choice_height_m": self.final_choice_height_m,
            "divert_m": self.divert_m,
            "n_retargets": self.n_retargets,
            "retargets": [dict(r.__dict__, from_xy_m=list(r.from_xy_m), to_xy_m=list(r.to_xy_m))
                          for r in self.retargets],
            "terminal": None if self.terminal is None else self.terminal.to_record(),
            "unreachable_rejections": [dict(f.rejected, frame=f.index, height_m=f.height_m,
                                            n_cells=f.n_rejected) for f in self.frames if f.rejected],
            "touchdown": self.touchdown.to_record(),
            "single_shot": {"target_xy_m": list(self.single_shot_target_xy_m),
                            "touchdown": self.single_shot.to_record()},
            "navigation_bias": {"position_m": list(self.nav_position_bias_m),
                                "attitude_rad": list(self.nav_attitude_bias_rad)},
            "frame_time": {"median_processing_ms": float(np.median(pm)), "max_processing_ms": float(pm.max()),
                           "frame_period_ms": 1e3 * period if math.isfinite(period) else None,
                           "real_time_target_ms": FRAME_TARGET_MS,
                           "within_period": bool(pm.max() <= 1e3 * period),
                           "within_target": bool(np.median(pm) <= FRAME_TARGET_MS)},
            "frames": [f.to_record() for f in self.frames],
            "parameters": self.config.to_record(),
        }


# --------------------------------------------------------------------------- truth

def judge_touchdown(reference: Dem, xy_m, target_xy_m, config: DescentConfig) -> Touchdown:
    """The disc rule and the lander rule at the true touchdown point ``xy_m`` (m)."""
    x, y = (float(v) for v in xy_m)
    lan = config.lander
    fp = Footprint(lan.footprint_m, "disk")
    tt = touchdown_truth(reference, x, y, fp, config.hda.thresholds)
    lt = lander_truth(reference, x, y, lan, config.psafe)       # best orientation on the truth
    err = float(math.hypot(x - target_xy_m[0], y - target_xy_m[1]))
    return Touchdown((x, y), err, bool(tt.safe), tt.slope_deg, float(tt.max_deviation_m), lt.safe,
                     lt.tilt_deg, lt.clearance_m)


# --------------------------------------------------------------------------- the descent

def _pointing(eye: np.ndarray, look_at: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of a body whose camera (body -z) looks from ``eye`` at ``look_at``."""
    d = look_at - eye
    yaw = math.atan2(d[1], d[0])
    depression = math.atan2(-d[2], math.hypot(d[0], d[1]))
    return 0.0, -(math.pi / 2 - depression), yaw


def _perturb(rpy, err) -> tuple[float, float, float]:
    return tuple(float(a + b) for a, b in zip(rpy, err))


def _small_angles(R: np.ndarray) -> tuple[float, float, float]:
    """Rotation vector (rad) of a near-identity rotation matrix (its skew part)."""
    return (float(0.5 * (R[2, 1] - R[1, 2])), float(0.5 * (R[0, 2] - R[2, 0])), float(0.5 * (R[1, 0] - R[0, 1])))


def _registration_truth(mapped, fused, in_map, true_pts, R_rel, reg):
    """FrameLog's truth fields: misregistration (mean, RMS) before and after the
    correction against the map's own frame, the relative attitude error before and after,
    the fused returns' mean error against the truth."""
    if mapped.shape[0] == 0:
        nan3 = (math.nan,) * 3
        return nan3, math.nan, nan3, math.nan, nan3, nan3, nan3
    before, after = mapped - in_map, fused - in_map
    att = _small_angles(R_rel)
    rot = reg.correction_rad if reg is not None else (0.0, 0.0, 0.0)
    return (tuple(float(v) for v in before.mean(axis=0)), float(np.sqrt(np.mean(np.sum(before ** 2, axis=1)))),
            tuple(float(v) for v in after.mean(axis=0)), float(np.sqrt(np.mean(np.sum(after ** 2, axis=1)))),
            att, tuple(float(a + b) for a, b in zip(att, rot)),
            tuple(float(v) for v in (fused - true_pts).mean(axis=0)))


class _Selector:
    """Scores of the current map for one selection rule (psafe or cost)."""

    def __init__(self, config: DescentConfig):
        self.config = config
        self.lander = config.map_lander

    def __call__(self, dem: Dem, sigma: np.ndarray):
        """(score map where larger is better, eligible mask, P(safe) map or None, stage ms)."""
        with kernel_threads(dem.z_m.size):      # a descent map is small: one thread (core.threads)
            return self._score(dem, sigma)

    def _score(self, dem: Dem, sigma: np.ndarray):
        cfg = self.config
        t0 = time.perf_counter()
        if cfg.selection == "psafe":
            ls = lander_safety(dem, sigma, self.lander, cfg.psafe)
            score = np.where(ls.evaluated, ls.p_safe, 0.0)
            ok = ls.evaluated & (ls.p_safe >= cfg.divert.min_p_safe)
            return score, ok, ls.p_safe, {"psafe": 1e3 * (time.perf_counter() - t0)}
        from .designation import eligible_cells
        from .hazards import hazard_maps
        from .planes import fit_planes

        h = cfg.hda
        planes = fit_planes(dem, h.planes, 0)
        t1 = time.perf_counter()
        maps = hazard_maps(planes.slope_rad, planes.roughness_m, dem.cell_size_m, h.thresholds, h.strategy,
                           distance_scale_m=h.d0_m, distance_form=h.distance_form, terrain_form=h.terrain_form)
        ok = eligible_cells(planes, maps, clear_footprint=h.clear_footprint)
        score = np.where(ok, -maps.integrated, -np.inf)
        return score, ok, None, {"planes": 1e3 * (t1 - t0), "hazards": 1e3 * (time.perf_counter() - t1)}


def simulate_descent(reference: Dem, config: DescentConfig | None = None, rng=None, *,
                     keep_maps: bool = False, progress=None) -> DescentResult:
    """Fly one descent over ``reference`` (module docstring).

    Parameters
    ----------
    reference : Dem
        The true terrain (m), NaN = no data.
    config : DescentConfig or None (None: the defaults, ``DescentConfig()``)
    rng : Generator, int or None
        Navigation errors and lidar noise.
    keep_maps : bool
        Keep every frame's safety map (for figures).
    progress : callable(message, seconds or None) or None

    Returns
    -------
    DescentResult
    """
    config = DescentConfig() if config is None else config
    if not isinstance(reference, Dem):
        raise TypeError(f"reference must be a lunarhda Dem, got {type(reference).__name__}")
    if not isinstance(config, DescentConfig):
        raise TypeError(f"config must be a DescentConfig, got {type(config).__name__}")
    rng = as_rng(rng)
    cfg, ap, dv, nav = config, config.approach, config.divert, config.navigation
    x_min, x_max, y_min, y_max = reference.extent_m
    site = np.array(cfg.site_xy_m if cfg.site_xy_m is not None else reference.center_m, dtype=float)
    half = 0.5 * cfg.map_size_m
    if site[0] - half < x_min or site[0] + half > x_max or site[1] - half < y_min or site[1] + half > y_max:
        raise ValueError(f"the {cfg.map_size_m:g} m map around the site ({site[0]:g}, {site[1]:g}) leaves the "
                         f"reference DEM (x {x_min:g}..{x_max:g}, y {y_min:g}..{y_max:g} m)")
    z_max = reference.z_range_m[1]
    # a priori height of the site (an orbital map's): the reference's median near it
    s_ref = reference.cell_size_m
    rc = int(round((site[1] - reference.origin_m[1]) / s_ref)), int(round((site[0] - reference.origin_m[0]) / s_ref))
    w = max(1, int(round(5.0 / s_ref)))
    patch = reference.z_m[max(rc[0] - w, 0):rc[0] + w + 1, max(rc[1] - w, 0):rc[1] + w + 1]
    if not np.isfinite(patch).any():
        raise ValueError(f"the reference DEM has no data at the site ({site[0]:g}, {site[1]:g})")
    site_z = float(np.nanmedian(patch))
    if site_z + dv.commit_height_m <= z_max:
        raise ValueError(f"the commit height {dv.commit_height_m:g} m above the site ({site_z:.4g} m) is below "
                         f"the terrain's highest point ({z_max:.4g} m)")

    n = int(round(cfg.map_size_m / cfg.cell_size_m)) + 1
    origin = (float(site[0] - half), float(site[1] - half))
    acc = DemAccumulator(origin, (n, n), cfg.cell_size_m)
    gx = origin[0] + cfg.cell_size_m * np.arange(n)
    gy = origin[1] + cfg.cell_size_m * np.arange(n)
    cell_off = np.stack(np.meshgrid(gx - site[0], gy - site[1]), axis=-1)   # (n, n, 2) offsets from site

    pos_bias = rng.normal(0.0, nav.position_sigma_m, 3) if nav.position_sigma_m > 0 else np.zeros(3)
    att_bias = rng.normal(0.0, nav.attitude_sigma_rad, 3) if nav.attitude_sigma_rad > 0 else np.zeros(3)

    def nav_error():
        dp = pos_bias + (rng.normal(0.0, nav.position_jitter_m, 3) if nav.position_jitter_m > 0 else 0.0)
        da = att_bias + (rng.normal(0.0, nav.attitude_jitter_rad, 3) if nav.attitude_jitter_rad > 0 else 0.0)
        return np.asarray(dp, float), np.asarray(da, float)

    T = ap.duration_s
    # the active lateral plan: (start time, p0, v0, p1)
    plan = (0.0, np.array(cfg.initial_offset_m), np.array(cfg.initial_rate_mps), np.zeros(2))
    if not reachable(plan[3], plan[1], plan[2], T, dv.max_accel_mps2):
        raise ValueError(f"the initial offset {cfg.initial_offset_m} m and rate {cfg.initial_rate_mps} m/s cannot "
                         f"be nulled with max_accel_mps2 = {dv.max_accel_mps2:g} in the {T:.3g} s approach")

    def offset(t):
        t0, p0, v0, p1 = plan
        return lateral_plan(p0, v0, p1, T - t0, t - t0)

    def est_position(t):
        h, z = ap.nominal(t)
        e, _ = offset(t)
        return np.array([site[0] + h[0] + e[0], site[1] + h[1] + e[1], site_z + float(z)])

    select = _Selector(cfg)
    target = site.copy()
    target_score = -math.inf
    chosen_height = ap.start_height_m
    frames, retargets, maps = [], [], []
    traj_t, traj_true, traj_est = [], [], []
    single_shot = None
    times = cfg.frame_times_s()
    sigma = np.full((n, n), np.inf)
    frame_m2 = np.zeros((n, n))
    anchor = None           # the first frame's true and estimated pose: the map's own frame
    for k, t in enumerate(times):
        t = float(t)
        tau = T - t
        est = est_position(t)
        dp, da = nav_error()
        true = est - dp
        look = np.array([target[0], target[1], site_z])
        rng_m = float(np.linalg.norm(look - est))
        e0, v0 = offset(t)
        reach = dv.max_accel_mps2 * tau * tau / 6.0
        fov = cfg.lidar.fov_for(min(reach, half) + cfg.lander.extent_m, rng_m)
        cmd = _pointing(est, look)
        cam = cfg.lidar.camera(fov)
        t0 = time.perf_counter()
        fr = capture(reference, cam, Pose(tuple(true), _perturb(cmd, da)), rng,
                     measured_pose=Pose(tuple(est), cmd))
        t_cap = time.perf_counter() - t0
        if progress is not None:
            last = frames[-1].processing_ms / 1e3 if frames else 2.0
            progress(f"frame {k + 1}/{times.size} at {float(ap.nominal(t)[1]):.0f} m", last)
        # ---- the HDA's share of the frame, timed
        t1 = time.perf_counter()
        ok_pts = fr.valid
        pts = fr.points_world[ok_pts]
        reg = None
        if cfg.registration == "auto" and acc.n_frames > 0 and pts.shape[0]:
            moving = Dem(height_image(pts, origin, (n, n), cfg.cell_size_m), cfg.cell_size_m, origin)
            reg = register_dems(moving, acc.dem(), cfg.registration_config)
            pts = reg.apply(pts)
        t_reg = time.perf_counter()
        E0, W0 = acc.E.copy(), acc.W.copy()
        used = acc.add(pts, noise=fr.noise()) if pts.shape[0] else 0
        if cfg.spread_in_sigma:
            Ek, Wk = acc.E - E0, acc.W - W0
            hit = Wk > 0
            frame_m2[hit] += Ek[hit] ** 2 / Wk[hit]     # sum_k W_k Z_k^2
        t2 = time.perf_counter()
        dem = acc.dem()
        smp = acc.sampling(cfg.sampling)
        sigma = smp.height_sigma_m
        if cfg.spread_in_sigma:
            with np.errstate(invalid="ignore", divide="ignore"):
                spread = np.maximum(frame_m2 / acc.W - dem.z_m ** 2, 0.0)
            sigma = np.sqrt(sigma * sigma + np.where(acc.W > 0, spread, np.inf))
        t3 = time.perf_counter()
        score, ok, p_map, stage = select(dem, sigma)
        t4 = time.perf_counter()
        reach_mask = reachable(cell_off, e0, v0, tau, dv.max_accel_mps2)
        cand = ok & reach_mask
        r_t = int(round((target[1] - origin[1]) / cfg.cell_size_m))
        c_t = int(round((target[0] - origin[0]) / cfg.cell_size_m))
        cur = float(score[r_t, c_t])
        status = "ok"
        retarget = False
        best_reach = -math.inf
        rejected, n_rej = None, 0
        if cand.any():
            sc = np.where(cand, score, -np.inf)
            best_reach = float(sc.max())
            # near-ties: the nearest to the current target (least divert), then row-major
            dist2 = (gx[None, :] - target[0]) ** 2 + (gy[:, None] - target[1]) ** 2
            idx = np.flatnonzero(sc.ravel() >= best_reach - dv.tie_margin)
            b = int(idx[np.argmin(dist2.ravel()[idx])])
            rb, cb = divmod(b, n)
            best_reach = float(sc.ravel()[b])
            cur_ok = bool(ok[r_t, c_t])
            if (not cur_ok and best_reach > cur) or best_reach > cur + dv.hysteresis:
                new = np.array([gx[cb], gy[rb]])
                if not np.allclose(new, target):
                    reason = ("first designation" if k == 0 else
                              "current target no longer eligible" if not cur_ok else "better by the margin")
                    retargets.append(Retarget(k, float(ap.nominal(t)[1]), (float(target[0]), float(target[1])),
                                              (float(new[0]), float(new[1])), cur, best_reach, reason))
                    target = new
                    plan = (t, e0, v0, target - site)
                    chosen_height = float(ap.nominal(t)[1])
                    retarget = True
                    cur = best_reach
        else:
            status = "no_safe_site"
        # better sites outside the envelope
        better = ok & ~reach_mask & (score > max(cur, best_reach) + dv.hysteresis)
        n_rej = int(better.sum())
        if n_rej:
            sb = np.where(better, score, -np.inf)
            j = int(np.argmax(sb))
            rj, cj = divmod(j, n)
            rejected = {"x_m": float(gx[cj]), "y_m": float(gy[rj]), "score": float(score[rj, cj]),
                        "distance_m": float(math.hypot(gx[cj] - target[0], gy[rj] - target[1]))}
        t5 = time.perf_counter()
        target_score = cur
        r_t = int(round((target[1] - origin[1]) / cfg.cell_size_m))
        c_t = int(round((target[0] - origin[0]) / cfg.cell_size_m))
        p_t = float(p_map[r_t, c_t]) if p_map is not None else math.nan
        if cfg.selection == "psafe" and status == "ok" and p_t < dv.min_p_safe:
            status = "no_safe_site"
        stage_ms = {"map_and_fuse": 1e3 * (t2 - t1), "sigma": 1e3 * (t3 - t2), **stage,
                    "designate": 1e3 * (t5 - t4)}
        if cfg.registration == "auto":
            stage_ms["register"] = 1e3 * (t_reg - t1)
        proc = 1e3 * (t5 - t1)
        # ---- the simulation's truth of this frame's registration (not timed)
        R_err = Pose(tuple(est), cmd).rotation @ Pose(tuple(true), _perturb(cmd, da)).rotation.T
        p_true = true + fr.points_camera[ok_pts] @ (Pose(tuple(true), _perturb(cmd, da)).rotation
                                                    @ R_BODY_CAMERA).T
        if anchor is None:
            anchor = (true.copy(), est.copy(), R_err)
        a_true, a_est, a_R = anchor
        in_map = a_est + (p_true - a_true) @ a_R.T          # where the first frame's pose puts them
        if cfg.spread_in_sigma and acc.n_frames:
            known = acc.W > 0
            disagree = float(np.median(np.sqrt(spread[known]))) if known.any() else math.nan
        else:
            disagree = math.nan
        truth = _registration_truth(fr.points_world[ok_pts], pts, in_map, p_true, R_err @ a_R.T, reg)
        reg_status = ("off" if cfg.registration == "none" else "reference frame" if k == 0 else
                      "no returns" if reg is None else reg.reason if reg.applied else f"refused: {reg.reason}")
        frames.append(FrameLog(k, t, float(ap.nominal(t)[1]), rng_m, math.degrees(fov), reach,
                               (float(est[0]), float(est[1])), (float(e0[0]), float(e0[1])),
                               (float(v0[0]), float(v0[1])), (float(target[0]), float(target[1])),
                               target_score if cfg.selection == "psafe" else -target_score, p_t,
                               best_reach if cfg.selection == "psafe" else -best_reach, status, retarget,
                               rejected, n_rej, int(used), float(np.isfinite(dem.z_m).mean()), proc, stage_ms,
                               1e3 * t_cap, reg_status,
                               reg.correction_m if reg is not None else (0.0, 0.0, 0.0),
                               reg.correction_rad if reg is not None else (0.0, 0.0, 0.0),
                               *truth, disagree, reg.to_record() if reg is not None else None))
        if keep_maps:
            maps.append(np.array(p_map if p_map is not None else np.where(np.isfinite(score), -score, np.nan)))
        if k == 0:
            single_shot = target.copy()
        traj_t.append(t)
        traj_true.append(true)
        traj_est.append(est)
    # the rest of the approach on the committed plan, then the touchdown below the target
    for t in np.linspace(times[-1], T, 8)[1:]:
        est = est_position(float(t))
        dp, _ = nav_error()
        traj_t.append(float(t))
        traj_true.append(est - dp)
        traj_est.append(est)
    dp_end, _ = nav_error()
    # the terminal phase: vertical at the final rate above the target, the navigation
    # error at touchdown displacing the touchdown point
    t_term = ap.final_height_m / ap.final_speed_mps
    for f in np.linspace(0.0, 1.0, 5)[1:]:
        est = np.array([target[0], target[1], site_z + (1.0 - f) * ap.final_height_m])
        traj_t.append(float(T + f * t_term))
        traj_true.append(est - dp_end)
        traj_est.append(est)
    td_xy = target - dp_end[:2]
    touchdown = judge_touchdown(reference, td_xy, target, cfg)
    ss_td = judge_touchdown(reference, single_shot - dp_end[:2], single_shot, cfg)
    retargets, dv_total, peak = _price_diverts(cfg, site, frames, retargets, T)
    terminal = Terminal(ap.final_height_m, ap.final_speed_mps, t_term, T, T + t_term,
                        (float(dp_end[0]), float(dp_end[1])), dv_total, dv.propellant_fraction(dv_total),
                        peak, dv.max_accel_mps2)
    return DescentResult(cfg, (float(site[0]), float(site[1])), tuple(frames), tuple(retargets),
                         (float(target[0]), float(target[1])), chosen_height,
                         float(np.hypot(*(target - site))), touchdown,
                         (float(single_shot[0]), float(single_shot[1])), ss_td,
                         tuple(float(v) for v in pos_bias), tuple(float(v) for v in att_bias),
                         {"t_s": np.array(traj_t), "true_m": np.array(traj_true), "estimated_m": np.array(traj_est),
                          "site_z_m": site_z},
                         acc.dem(reference.crs), sigma, tuple(maps) if keep_maps else None, terminal)


def _price_diverts(cfg: DescentConfig, site, frames, retargets, T: float):
    """Each retarget with its delta-v figures, the approach's lateral delta-v and the
    largest peak acceleration of its plans, rebuilt from the frame log (the plan after a
    retarget at frame k starts from that frame's offset and rate)."""
    dv = cfg.divert
    plan = (0.0, np.array(cfg.initial_offset_m), np.array(cfg.initial_rate_mps), np.zeros(2))
    total, peak, out = 0.0, plan_peak_accel(plan[1], plan[2], plan[3], T), []
    for r in retargets:
        f = frames[r.frame]
        t, e0, v0 = f.t_s, np.array(f.offset_m), np.array(f.offset_rate_mps)
        total += plan_delta_v(plan[1], plan[2], plan[3], T - plan[0], t - plan[0])
        new = (t, e0, v0, np.array(r.to_xy_m) - site)
        dv_new = plan_delta_v(e0, v0, new[3], T - t)
        extra = dv_new - plan_delta_v(e0, v0, plan[3], T - t)
        pk = plan_peak_accel(e0, v0, new[3], T - t)
        out.append(replace(r, delta_v_mps=dv_new, extra_delta_v_mps=extra, peak_accel_mps2=pk,
                           extra_propellant_fraction=dv.propellant_fraction(max(extra, 0.0))))
        peak = max(peak, pk)
        plan = new
    total += plan_delta_v(plan[1], plan[2], plan[3], T - plan[0])
    return tuple(out), float(total), float(peak)
