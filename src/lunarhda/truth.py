"""Ground-truth safety of a touchdown, measured on the reference DEM.

The thesis scores a designation by whether it falls in a declared safe zone, a proxy.
This module asks the terrain itself: under a square footprint centred on the target,
fit the least-squares plane to the reference nodes (the lander's resting plane,
approximately), and report its slope and the largest deviation of the terrain from it
(a rock or a hole under the lander). Safe when both are within the tolerances.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import positive
from .hazards import HazardThresholds
from .terrain import Dem

__all__ = ["TouchdownTruth", "touchdown_truth"]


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


def touchdown_truth(dem: Dem, x_m: float, y_m: float, footprint_m: float,
                    thresholds: HazardThresholds = HazardThresholds()) -> TouchdownTruth:
    """True slope and deviation under a ``footprint_m`` square at ``(x_m, y_m)``."""
    fp = positive("footprint_m", footprint_m)
    s = dem.cell_size_m
    x0, y0 = dem.origin_m
    rows, cols = dem.shape
    c0 = int(np.ceil((x_m - 0.5 * fp - x0) / s))
    c1 = int(np.floor((x_m + 0.5 * fp - x0) / s))
    r0 = int(np.ceil((y_m - 0.5 * fp - y0) / s))
    r1 = int(np.floor((y_m + 0.5 * fp - y0) / s))
    inside = c0 >= 0 and r0 >= 0 and c1 < cols and r1 < rows and c1 - c0 >= 2 and r1 - r0 >= 2
    if not inside:
        return TouchdownTruth(np.nan, np.nan, False, False)
    z = dem.z_m[r0:r1 + 1, c0:c1 + 1]
    if not np.isfinite(z).all():
        return TouchdownTruth(np.nan, np.nan, False, True)
    X, Y = np.meshgrid(s * np.arange(c0, c1 + 1) - x_m + x0, s * np.arange(r0, r1 + 1) - y_m + y0)
    A = np.column_stack([X.ravel(), Y.ravel(), np.ones(z.size)])
    coef, *_ = np.linalg.lstsq(A, z.ravel(), rcond=None)
    dev = float(np.max(np.abs(z.ravel() - A @ coef)))
    slope = float(np.arctan(np.hypot(coef[0], coef[1])))
    safe = slope <= thresholds.slope_rad and dev <= thresholds.roughness_m
    return TouchdownTruth(slope, dev, bool(safe), True)
