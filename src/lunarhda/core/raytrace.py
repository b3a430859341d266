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


@njit
def _box_span(ox, oy, bx, by, xa, ya, xb, yb):
    """Ray parameters (t_in, t_out) over which (ox + bx t, oy + by t) lies in the box
    [xa, xb] x [ya, yb], widened by one part in 1e9; t_in > t_out: never."""
    t_in, t_out = -math.inf, math.inf
    for o, b, lo, hi in ((ox, bx, xa, xb), (oy, by, ya, yb)):
        pad = 1e-9 * (abs(lo) + abs(hi) + (hi - lo))
        if b == 0.0:
            if o < lo - pad or o > hi + pad:
                return 1.0, 0.0
        else:
            u, v = (lo - pad - o) / b, (hi + pad - o) / b
            if u > v:
                u, v = v, u
            t_in, t_out = max(t_in, u), min(t_out, v)
    return t_in, t_out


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
        # march only the steps that can lie over the grid (outside it the gap is NaN and
        # no crossing is taken): the same samples as the whole march, in O(grid side)
        # steps whatever the cell size
        ta, tb = _box_span(ox, oy, bx, by, x0, y0, x0 + (z.shape[1] - 1) * s, y0 + (z.shape[0] - 1) * s)
        if not (ta <= tb and tb >= t0 and ta <= t1):
            continue
        ta, tb = max(ta, t0), min(tb, t1)
        k0 = max(0, int(math.floor((ta - t0) / dt)) - 1)
        k1 = min(nsteps, int(math.ceil((tb - t0) / dt)) + 1)
        tp = t0 + k0 * dt
        fp = _gap(z, x0, y0, s, ox, oy, oz, bx, by, bz, tp)
        for k in range(k0 + 1, k1 + 1):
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
