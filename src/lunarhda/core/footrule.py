"""Kernel of the declared footprint rule's probability (``lunarhda.footrule``).

For each cell, the least-squares plane of the DEM nodes under the footprint (offsets
symmetric about the cell, so the plane's gradient components decouple), its gradient's
sigma from the nodes' height sigmas, each node's deviation from the plane, and::

    P = P(|g| <= tan A_thr) * prod_j [Phi((R_thr - d_j) / s_j) - Phi((-R_thr - d_j) / s_j)]

The slope factor integrates the bivariate normal of the gradient (independent
components) over the disc ``|g| <= tan A_thr`` by Gauss-Legendre quadrature along x; a
node whose deviation is further than ``z_cut`` sigmas inside the tolerance counts 1.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .psafe import phi_cdf

#: Gauss-Legendre nodes and weights on [-1, 1] for the slope disc
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


@njit
def slope_probability(mx: float, my: float, vx: float, vy: float, t: float, gl_x, gl_w) -> float:
    """``P(|g| <= t)`` for ``g ~ N((mx, my), diag(vx, vy))``."""
    sx = math.sqrt(vx)
    sy = math.sqrt(vy)
    m = math.hypot(mx, my)
    smax = max(sx, sy)
    if smax == 0.0:
        return 1.0 if m <= t else 0.0
    if m - 7.0 * smax > t:
        return 0.0
    if m + 7.0 * smax < t:
        return 1.0
    if sx == 0.0 or sy == 0.0:
        # a degenerate axis: integrate along the other one
        if sx == 0.0:
            mx, my, sx, sy = my, mx, sy, sx
        # now sy == 0: g_y = my exactly
        if abs(my) >= t:
            return 0.0
        h = math.sqrt(t * t - my * my)
        return phi_cdf((h - mx) / sx) - phi_cdf((-h - mx) / sx)
    # integrate over x in [max(-t, mx - 8 sx), min(t, mx + 8 sx)]
    a = max(-t, mx - 8.0 * sx)
    b = min(t, mx + 8.0 * sx)
    if b <= a:
        return 0.0
    half = 0.5 * (b - a)
    mid = 0.5 * (b + a)
    acc = 0.0
    for i in range(gl_x.shape[0]):
        x = mid + half * gl_x[i]
        h = math.sqrt(max(t * t - x * x, 0.0))
        px = math.exp(-0.5 * ((x - mx) / sx) ** 2) / (sx * math.sqrt(2.0 * math.pi))
        acc += gl_w[i] * px * (phi_cdf((h - my) / sy) - phi_cdf((-h - my) / sy))
    return min(max(acc * half, 0.0), 1.0)


@njit(parallel=True)
def footprint_rule(z: np.ndarray, sig: np.ndarray, dr: np.ndarray, dc: np.ndarray, s: float,
                   tan_tol: float, tol_m: float, z_cut: float, floor: np.ndarray, gl_x, gl_w):
    """P(footprint rule), slope (rad) and largest |deviation| (m) per cell.

    Parameters
    ----------
    z, sig : (rows, cols) float arrays, m
        Heights (NaN unknown) and their sigmas (inf unknown).
    dr, dc : (K,) int arrays
        The footprint's cell offsets (symmetric about 0).
    floor : (rows, cols) bool array
        Cells not to evaluate (their P is 0).

    Returns
    -------
    p, slope, dev : (rows, cols) float arrays (NaN slope / dev where not evaluated)
    """
    rows, cols = z.shape
    K = dr.shape[0]
    sxx = 0.0
    syy = 0.0
    hw = 0
    for k in range(K):
        sxx += (dc[k] * s) ** 2
        syy += (dr[k] * s) ** 2
        hw = max(hw, abs(dr[k]), abs(dc[k]))
    p = np.zeros((rows, cols))
    slope = np.full((rows, cols), np.nan)
    dev = np.full((rows, cols), np.nan)
    for r in prange(hw, rows - hw):
        for c in range(hw, cols - hw):
            if floor[r, c]:
                continue
            z0 = 0.0
            gx = 0.0
            gy = 0.0
            vx = 0.0
            vy = 0.0
            bad = False
            for k in range(K):
                zk = z[r + dr[k], c + dc[k]]
                sk = sig[r + dr[k], c + dc[k]]
                if not (math.isfinite(zk) and math.isfinite(sk)):
                    bad = True
                    break
                x = dc[k] * s
                y = dr[k] * s
                z0 += zk
                gx += x * zk
                gy += y * zk
                vx += x * x * sk * sk
                vy += y * y * sk * sk
            if bad:
                continue
            z0 /= K
            gx /= sxx
            gy /= syy
            vx /= sxx * sxx
            vy /= syy * syy
            lp = 0.0
            dmax = 0.0
            for k in range(K):
                zk = z[r + dr[k], c + dc[k]]
                sk = sig[r + dr[k], c + dc[k]]
                d = zk - (z0 + gx * dc[k] * s + gy * dr[k] * s)
                dmax = max(dmax, abs(d))
                if sk == 0.0:
                    if abs(d) > tol_m:
                        lp = -math.inf
                        break
                    continue
                if abs(d) + z_cut * sk < tol_m:
                    continue
                pk = phi_cdf((tol_m - d) / sk) - phi_cdf((-tol_m - d) / sk)
                if pk <= 0.0:
                    lp = -math.inf
                    break
                lp += math.log(pk)
            ps = slope_probability(gx, gy, vx, vy, tan_tol, gl_x, gl_w)
            p[r, c] = math.exp(lp) * ps if lp > -math.inf else 0.0
            slope[r, c] = math.atan(math.hypot(gx, gy))
            dev[r, c] = dmax
    return p, slope, dev
