"""Kernels of the sampling model (``lunarhda.sampling``): point covariances, node sigma."""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .regrid import MOM_C, MOM_D2, MOM_N, MOM_SX, MOM_SY, MOM_W2

__all__ = ["mirror_point_covariance", "node_sigma", "local_plane_fit", "grid_knn"]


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


@njit(parallel=True)
def local_plane_fit(pts: np.ndarray, idx: np.ndarray, k: int, good: np.ndarray):
    """Weighted least-squares plane ``z = b0 + b1 dx + b2 dy`` through each return's ``k``
    nearest neighbours (``idx[n, 1:k + 1]``, the return itself excluded), coordinates
    relative to the return (``EmpiricalNoise`` "localplane"; the reference is the NumPy
    form ``lunarhda.sampling.local_plane_fit_reference``).

    Parameters
    ----------
    pts : (N, 3) float array, m
    idx : (N, >= k + 1) int array
        Neighbour indices, nearest first, column 0 the return itself.
    k : int
    good : (N,) bool array
        Weight 1 for good neighbours, 0 for the others (all True: unweighted).

    Returns
    -------
    r : (N,) float array
        ``(z - b0) / sqrt(1 + |A^-1[0, 0]|)``, the standardised residual (0 where not ok).
    ok : (N,) bool array
        The neighbours span a plane: ``|det A| > 1e-10 trace(A)^3`` and at least 4 of
        them have weight 1.
    beta : (N, 3) float array
        Plane coefficients (0 where not ok).
    msd : (N,) float array, m^2
        Weighted mean squared horizontal distance of the neighbours.
    """
    n = pts.shape[0]
    r = np.zeros(n)
    ok = np.zeros(n, dtype=np.bool_)
    beta = np.zeros((n, 3))
    msd = np.zeros(n)
    for i in prange(n):
        x0 = pts[i, 0]
        y0 = pts[i, 1]
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        b0 = b1 = b2 = 0.0
        d2 = 0.0
        for j in range(1, k + 1):
            q = idx[i, j]
            if not good[q]:
                continue
            dx = pts[q, 0] - x0
            dy = pts[q, 1] - y0
            z = pts[q, 2]
            a00 += 1.0
            a01 += dx
            a02 += dy
            a11 += dx * dx
            a12 += dx * dy
            a22 += dy * dy
            b0 += z
            b1 += dx * z
            b2 += dy * z
            d2 += dx * dx + dy * dy
        msd[i] = d2 / max(a00, 1.0)
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        scale = (a00 + a11 + a22) ** 3
        if not (abs(det) > 1e-10 * max(scale, 1e-300) and a00 >= 4.0):
            continue
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        e0 = (c00 * b0 + c01 * b1 + c02 * b2) / det
        e1 = (c01 * b0 + c11 * b1 + c12 * b2) / det
        e2 = (c02 * b0 + c12 * b1 + c22 * b2) / det
        ok[i] = True
        beta[i, 0] = e0
        beta[i, 1] = e1
        beta[i, 2] = e2
        r[i] = (pts[i, 2] - e0) / math.sqrt(1.0 + abs(c00 / det))
    return r, ok, beta, msd


@njit
def _bucket(xy: np.ndarray, h: float, x0: float, y0: float, nx: int, ny: int):
    n = xy.shape[0]
    cell = np.empty(n, dtype=np.int64)
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        cx = min(max(int((xy[i, 0] - x0) / h), 0), nx - 1)
        cy = min(max(int((xy[i, 1] - y0) / h), 0), ny - 1)
        cell[i] = cy * nx + cx
        count[cell[i] + 1] += 1
    for c in range(nx * ny):
        count[c + 1] += count[c]
    order = np.empty(n, dtype=np.int64)
    fill = count[:-1].copy()
    for i in range(n):
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return cell, count, order


@njit(parallel=True)
def grid_knn(xy: np.ndarray, k: int, x0: float, y0: float, h: float, nx: int, ny: int):
    """The ``k`` nearest other points of every point in the plane (exact), by a bucket
    grid searched ring by ring; column 0 is the point itself (distance 0), then its
    neighbours nearest first (ties: the smaller index first).

    Same neighbours as ``scipy.spatial.cKDTree(xy).query(xy, k + 1)`` but for the order of
    equal distances and for duplicated points (a tree may list a duplicate before the
    point itself); the reference in the tests is the tree.

    Parameters
    ----------
    xy : (N, 2) float array, m (N > k)
    k : int
    x0, y0, h : float, m
        The buckets: lower corner and side; ``nx x ny`` of them cover every point
        (``sampling.nearest_neighbours`` chooses them).

    Returns
    -------
    dist : (N, k + 1) float array, m
    idx : (N, k + 1) int64 array
    """
    n = xy.shape[0]
    cell, start, order = _bucket(xy, h, x0, y0, nx, ny)
    dist = np.empty((n, k + 1))
    idx = np.empty((n, k + 1), dtype=np.int64)
    for i in prange(n):
        bd = np.full(k, np.inf)
        bi = np.full(k, n, dtype=np.int64)
        px = xy[i, 0]
        py = xy[i, 1]
        cx = cell[i] % nx
        cy = cell[i] // nx
        ex = min(px - (x0 + cx * h), x0 + (cx + 1) * h - px)
        ey = min(py - (y0 + cy * h), y0 + (cy + 1) * h - py)
        edge = max(min(ex, ey), 0.0)
        r = 0
        while True:
            for gy in range(cy - r, cy + r + 1):
                if gy < 0 or gy >= ny:
                    continue
                ring_row = gy == cy - r or gy == cy + r
                gx = cx - r
                while gx <= cx + r:
                    if 0 <= gx < nx:
                        c = gy * nx + gx
                        for t in range(start[c], start[c + 1]):
                            j = order[t]
                            if j == i:
                                continue
                            dx = xy[j, 0] - px
                            dy = xy[j, 1] - py
                            d = dx * dx + dy * dy
                            if d < bd[k - 1] or (d == bd[k - 1] and j < bi[k - 1]):
                                m = k - 1
                                while m > 0 and (bd[m - 1] > d or (bd[m - 1] == d and bi[m - 1] > j)):
                                    bd[m] = bd[m - 1]
                                    bi[m] = bi[m - 1]
                                    m -= 1
                                bd[m] = d
                                bi[m] = j
                    gx = gx + 1 if ring_row or r == 0 else gx + 2 * r
            # every point beyond ring r lies at least r h + edge away
            reach = r * h + edge
            if bd[k - 1] <= reach * reach or (cx - r <= 0 and cy - r <= 0 and cx + r >= nx - 1
                                               and cy + r >= ny - 1):
                break
            r += 1
        dist[i, 0] = 0.0
        idx[i, 0] = i
        for m in range(k):
            dist[i, m + 1] = math.sqrt(bd[m])
            idx[i, m + 1] = bi[m]
    return dist, idx
