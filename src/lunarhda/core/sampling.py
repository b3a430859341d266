"""Kernels of the sampling model (``lunarhda.sampling``): point covariances, node sigma."""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .regrid import MOM_C, MOM_D2, MOM_N, MOM_SX, MOM_SY, MOM_W2

__all__ = ["mirror_point_covariance", "node_sigma"]


@njit(parallel=True)
def mirror_point_covariance(theta: np.ndarray, phi: np.ndarray, rho: np.ndarray, range_sigma: float,
                            angle_sigma: float) -> np.ndarray:
    """Error covariance of eq. 20 lidar points: ``sr^2 b b^T + rho^2 sa^2 J J^T``.

    ``b = v / |v|``, ``v = (tan theta, tan phi, -1)``; ``J = (I - b b^T) diag(sec^2 theta,
    sec^2 phi, 0)[:, :2] / |v|`` (``lidar.scan_direction_jacobian``).

    Returns
    -------
    (N, 6) float array, m^2: ``xx, xy, xz, yy, yz, zz``
    """
    n = theta.shape[0]
    out = np.empty((n, 6))
    for i in prange(n):
        tx = math.tan(theta[i])
        ty = math.tan(phi[i])
        nv = math.sqrt(tx * tx + ty * ty + 1.0)
        b0 = tx / nv
        b1 = ty / nv
        b2 = -1.0 / nv
        st = 1.0 / (math.cos(theta[i]) ** 2 * nv)
        sp = 1.0 / (math.cos(phi[i]) ** 2 * nv)
        # J[:, 0] = (I - b b^T) e_x st, J[:, 1] = (I - b b^T) e_y sp
        j00 = (1.0 - b0 * b0) * st
        j10 = -b1 * b0 * st
        j20 = -b2 * b0 * st
        j01 = -b0 * b1 * sp
        j11 = (1.0 - b1 * b1) * sp
        j21 = -b2 * b1 * sp
        r2 = range_sigma * range_sigma
        a2 = (rho[i] * angle_sigma) ** 2
        out[i, 0] = r2 * b0 * b0 + a2 * (j00 * j00 + j01 * j01)
        out[i, 1] = r2 * b0 * b1 + a2 * (j00 * j10 + j01 * j11)
        out[i, 2] = r2 * b0 * b2 + a2 * (j00 * j20 + j01 * j21)
        out[i, 3] = r2 * b1 * b1 + a2 * (j10 * j10 + j11 * j11)
        out[i, 4] = r2 * b1 * b2 + a2 * (j10 * j20 + j11 * j21)
        out[i, 5] = r2 * b2 * b2 + a2 * (j20 * j20 + j21 * j21)
    return out


@njit
def _grad(Z, r, c, s, dr, dc):
    """Horn's 3 x 3 derivative along ``(dr, dc)`` = (0, 1) (x, columns) or (1, 0) (y,
    rows); where a neighbour is unknown the central, then a one-sided difference, then 0."""
    rows, cols = Z.shape
    acc = 0.0
    ok = True
    for d, wt in ((-1, 1.0), (0, 2.0), (1, 1.0)):
        r1, c1 = r + dr + d * dc, c + dc + d * dr       # the forward neighbour row / column
        r0, c0 = r - dr + d * dc, c - dc + d * dr
        if not (0 <= r0 < rows and 0 <= r1 < rows and 0 <= c0 < cols and 0 <= c1 < cols):
            ok = False
            break
        a = Z[r1, c1]
        b = Z[r0, c0]
        if not (math.isfinite(a) and math.isfinite(b)):
            ok = False
            break
        acc += wt * (a - b)
    if ok:
        return acc / (8.0 * s)
    fwd = Z[r + dr, c + dc] if r + dr < rows and c + dc < cols else np.nan
    bwd = Z[r - dr, c - dc] if r - dr >= 0 and c - dc >= 0 else np.nan
    z0 = Z[r, c]
    if math.isfinite(fwd) and math.isfinite(bwd):
        return (fwd - bwd) / (2.0 * s)
    if math.isfinite(fwd):
        return (fwd - z0) / s
    if math.isfinite(bwd):
        return (z0 - bwd) / s
    return 0.0


@njit(parallel=True)
def node_sigma(Z: np.ndarray, W: np.ndarray, M: np.ndarray, s: float, relief_slope: np.ndarray):
    """Per-node height sigma from the regrid moments (``lunarhda.sampling`` docstring).

    ``relief_slope``: (rows, cols) float array, the relief slope at each node.

    Returns
    -------
    total, meas, interp : (rows, cols) float arrays, m (inf where ``W == 0``)
    n_eff : (rows, cols) float array (0 where unknown)
    d_rms : (rows, cols) float array, m (NaN where unknown)
    """
    rows, cols = Z.shape
    total = np.full((rows, cols), np.inf)
    meas = np.full((rows, cols), np.inf)
    interp = np.full((rows, cols), np.inf)
    neff = np.zeros((rows, cols))
    drms = np.full((rows, cols), np.nan)
    for r in prange(rows):
        for c in range(cols):
            w = W[r, c]
            if not w > 0.0:
                continue
            ri = np.int64(r)    # one specialisation (prange's index: uint64; see core._jit)
            gx = _grad(Z, ri, c, s, 0, 1)
            gy = _grad(Z, ri, c, s, 1, 0)
            # normal (-gx, -gy, 1) / |.|: n^T C n / n_z^2 = (-gx, -gy, 1) C (-gx, -gy, 1)^T
            cxx = M[MOM_C, r, c]
            cxy = M[MOM_C + 1, r, c]
            cxz = M[MOM_C + 2, r, c]
            cyy = M[MOM_C + 3, r, c]
            cyz = M[MOM_C + 4, r, c]
            czz = M[MOM_C + 5, r, c]
            quad = (gx * gx * cxx + gy * gy * cyy + czz
                    + 2.0 * (gx * gy * cxy - gx * cxz - gy * cyz))
            vm = max(quad, 0.0) / (w * w)
            bias = (gx * M[MOM_SX, r, c] + gy * M[MOM_SY, r, c]) / w
            d2 = M[MOM_D2, r, c] / w
            g = relief_slope[r, c]
            vi = bias * bias + g * g * d2
            meas[r, c] = math.sqrt(vm)
            interp[r, c] = math.sqrt(vi)
            total[r, c] = math.sqrt(vm + vi)
            w2 = M[MOM_W2, r, c]
            neff[r, c] = w * w / w2 if w2 > 0.0 else 0.0
            drms[r, c] = math.sqrt(d2)
    return total, meas, interp, neff, drms
