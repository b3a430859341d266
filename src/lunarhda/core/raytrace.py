"""Ray tracing against a bilinear DEM surface (thesis section 3.1, range model).

The thesis marches the laser vector "from the point of the maximum elevation to
that of the minimum elevation" and takes the transition where the reference
elevation first exceeds the ray's z. We do the same with a step of at most half a
cell horizontally (so a face cannot be stepped over at any steepness, vertical cliffs
included), then refine the crossing by bisection to ``t_tol_m``.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .surface import bilinear_at


@njit
def _gap(z, x0, y0, s, ox, oy, oz, bx, by, bz, t):
    """Ray height minus surface height at parameter t (m); NaN off the surface."""
    return oz + bz * t - bilinear_at(z, x0, y0, s, ox + bx * t, oy + by * t)


@njit(parallel=True)
def raytrace_bilinear(z: np.ndarray, x0: float, y0: float, s: float,
                      z_min: float, z_max: float, origins: np.ndarray,
                      dirs: np.ndarray, t_tol_m: float) -> np.ndarray:
    """Distance along each ray to its first hit on the bilinear surface.

    Parameters
    ----------
    z : (rows, cols) float array, m
        Node elevations (NaN = nodata, treated as "no surface").
    x0, y0, s : float, m
        Grid origin (node [0, 0]) and cell size.
    z_min, z_max : float, m
        Finite bounds of ``z``; the march runs between these heights.
    origins : (N, 3) float array, m
        Ray origins (the sensor), z up.
    dirs : (N, 3) float array
        Unit ray directions.
    t_tol_m : float, m
        Bisection tolerance on the hit distance.

    Returns
    -------
    (N,) float array, m
        Hit distance, NaN where the ray misses the grid or points upwards.
    """
    n = dirs.shape[0]
    out = np.full(n, math.nan)
    for i in prange(n):
        ox, oy, oz = origins[i, 0], origins[i, 1], origins[i, 2]
        bx, by, bz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        if not bz < 0.0:
            continue
        # 1 mm above the highest node so that a peak at z_max is not missed at t0
        t0 = max(0.0, (oz - (z_max + 1e-3)) / (-bz))
        t1 = (oz - (z_min - 1e-3)) / (-bz)
        if t1 <= t0:
            continue
        h = math.sqrt(bx * bx + by * by)
        dt = t1 - t0 if h * (t1 - t0) <= 0.5 * s else 0.5 * s / h
        nsteps = max(1, int(math.ceil((t1 - t0) / dt)))
        dt = (t1 - t0) / nsteps
        tp = t0
        fp = _gap(z, x0, y0, s, ox, oy, oz, bx, by, bz, tp)
        for k in range(1, nsteps + 1):
            tc = t0 + k * dt
            fc = _gap(z, x0, y0, s, ox, oy, oz, bx, by, bz, tc)
            if fp > 0.0 and fc <= 0.0:
                lo, hi = tp, tc
                while hi - lo > t_tol_m:
                    mid = 0.5 * (lo + hi)
                    fm = _gap(z, x0, y0, s, ox, oy, oz, bx, by, bz, mid)
                    if fm > 0.0:
                        lo = mid
                    else:
                        # NaN cannot occur here: both ends lie on the surface
                        hi = mid
                out[i] = 0.5 * (lo + hi)
                break
            tp = tc
            fp = fc
    return out
