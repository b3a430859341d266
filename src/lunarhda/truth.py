"""Ground-truth safety of a touchdown, measured on the reference DEM.

The thesis scores a designation by whether it falls in a declared safe zone, a proxy.
This module asks the terrain itself: under the footprint centred on the target, fit
the least-squares plane to the reference nodes (the lander's resting plane,
approximately), and report its slope and the largest deviation of the terrain from it
(a rock or a hole under the lander). Safe when both are within the tolerances.

The nodes are the footprint's cells at the target (``Footprint.cells_at`` on the
reference grid: the rule of the HDA's window, slid to the target): the nodes within the
footprint's half-width of the target, in both axes for a square, in distance for a disk.
5 m at 0.1 m: the nodes within 2.5 m of the target in x and y (51 x 51 on a node, 50 x 50
to 51 x 51 between nodes).

``lander_truth`` scores a touchdown with the lander rule of ``lunarhda.psafe`` instead
(pads, rocking planes, belly clearance) on the reference DEM without noise: the
deterministic verdict that the P(safe) of a designation predicts. It is evaluated at the
reference node nearest the touchdown point (at most ``cell_size / sqrt(2)`` away) by
``psafe.lander_safety`` with sigma = 0 on a crop around it (the kernel whose verdicts are
tested against the NumPy oracle ``lander_safety_reference``; sigma = 0 takes none of its
probabilistic shortcuts).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .footprint import Footprint
from .hazards import HazardThresholds
from .lander import get_lander
from .psafe import PsafeConfig, lander_safety
from .terrain import Dem

__all__ = ["TouchdownTruth", "touchdown_truth", "LanderTruth", "lander_truth"]


@dataclass(frozen=True)
class TouchdownTruth:
    """Slope (rad) and largest deviation (m) of the true terrain under the footprint."""

    slope_rad: float
    max_deviation_m: float
    safe: bool
    inside_map: bool

    @property
    def slope_deg(self) -> float:
        return float(np.rad2deg(self.slope_rad))


def touchdown_truth(dem: Dem, x_m: float, y_m: float, footprint: Footprint,
                    thresholds: HazardThresholds | None = None) -> TouchdownTruth:
    """True slope and deviation under ``footprint`` centred at ``(x_m, y_m)`` (m, ``dem``'s frame).

    ``thresholds`` None takes the defaults, ``HazardThresholds()``.

    Not inside the map (the footprint's nodes leave it): ``inside_map=False``, unsafe;
    an unknown node under the footprint, or nodes that hold no plane: unsafe, NaN slope
    and deviation.
    """
    thresholds = HazardThresholds() if thresholds is None else thresholds
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    if not isinstance(footprint, Footprint):
        raise TypeError(f"footprint must be a Footprint, got {type(footprint).__name__} {footprint!r}")
    x, y = float(x_m), float(y_m)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"touchdown x_m, y_m must be finite, got ({x_m!r}, {y_m!r})")
    s = dem.cell_size_m
    x0, y0 = dem.origin_m
    rows, cols = dem.shape
    rr, cc = footprint.cells_at((y - y0) / s, (x - x0) / s, s)
    if rr.min() < 0 or cc.min() < 0 or rr.max() >= rows or cc.max() >= cols:
        return TouchdownTruth(np.nan, np.nan, False, False)
    z = dem.z_m[rr, cc]
    if not np.isfinite(z).all():
        return TouchdownTruth(np.nan, np.nan, False, True)
    # horizontal offsets from the target itself (the fit does not depend on the origin)
    A = np.column_stack([s * cc - x + x0, s * rr - y + y0, np.ones(z.size)])
    coef, _, rank, _ = np.linalg.lstsq(A, z, rcond=None)
    if rank < 3:                 # the nodes are collinear (a footprint of about a cell)
        return TouchdownTruth(np.nan, np.nan, False, True)
    dev = float(np.max(np.abs(z - A @ coef)))
    slope = float(np.arctan(np.hypot(coef[0], coef[1])))
    safe = slope <= thresholds.slope_rad and dev <= thresholds.roughness_m
    return TouchdownTruth(slope, dev, bool(safe), True)


@dataclass(frozen=True)
class LanderTruth:
    """The lander rule on the reference DEM at a touchdown point, without noise.

    Attributes
    ----------
    safe : bool
        Safe in the orientation asked for (or, with none asked, in the best one).
    safe_any : bool
        Safe in at least one orientation of the sweep.
    tilt_rad : float, rad
        Resting-plane tilt in that orientation (NaN outside the map or unknown).
    clearance_m : float, m
        Belly clearance in that orientation (negative: the body strikes).
    orientation_rad : float, rad
        The orientation scored.
    inside_map : bool
    """

    safe: bool
    safe_any: bool
    tilt_rad: float
    clearance_m: float
    orientation_rad: float
    inside_map: bool

    @property
    def tilt_deg(self) -> float:
        return float(np.rad2deg(self.tilt_rad))


def lander_truth(dem: Dem, x_m: float, y_m: float, lander="thesis", config: PsafeConfig = PsafeConfig(),
                 orientation_rad: float | None = None) -> LanderTruth:
    """The deterministic lander verdict at ``(x_m, y_m)`` (m, ``dem``'s frame) on the truth.

    Parameters
    ----------
    dem : Dem
        Reference DEM (the truth; NaN = unknown, which is unsafe).
    lander : Lander, preset name or file
    config : PsafeConfig
        The orientation sweep (the designation's).
    orientation_rad : float or None, rad
        The orientation the lander chose (the designation's best); scored at the sweep's
        orientation nearest it modulo the lander's symmetry. None: the best on the truth
        (the lowest tilt among the safe orientations, else the lowest tilt).
    """
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    lan = get_lander(lander)
    x, y = float(x_m), float(y_m)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"touchdown x_m, y_m must be finite, got ({x_m!r}, {y_m!r})")
    s = dem.cell_size_m
    th = config.orientations_rad(lan)
    if orientation_rad is None:
        o = None
    else:
        d = np.abs((th - float(orientation_rad) + 0.5 * lan.symmetry_rad) % lan.symmetry_rad - 0.5 * lan.symmetry_rad)
        o = int(np.argmin(d))
    r = int(round((y - dem.origin_m[1]) / s))
    c = int(round((x - dem.origin_m[0]) / s))
    k = int(math.ceil(lan.extent_m / s)) + 2
    rows, cols = dem.shape
    nan_o = float(th[o]) if o is not None else math.nan
    if r - k < 0 or c - k < 0 or r + k >= rows or c + k >= cols:
        return LanderTruth(False, False, math.nan, math.nan, nan_o, False)
    crop = Dem(dem.z_m[r - k:r + k + 1, c - k:c + k + 1], s)
    per = lander_safety(crop, 0.0, lan, config, per_orientation=True).per_orientation
    safe, tilt, clr = per["safe"][:, k, k], per["tilt_rad"][:, k, k], per["clearance_m"][:, k, k]
    if o is None:
        cand = np.flatnonzero(safe) if safe.any() else np.flatnonzero(np.isfinite(tilt))
        if cand.size == 0:
            return LanderTruth(False, False, math.nan, math.nan, math.nan, True)
        o = int(cand[np.argmin(tilt[cand])])
    return LanderTruth(bool(safe[o]), bool(safe.any()), float(tilt[o]), float(clr[o]), float(th[o]), True)
