"""Surface registration kernels: residuals and robust normal equations of the height-map
ICP (``lunarhda.registration``; the slow reference is there, ``_residuals_reference``
and ``_normal_equations_reference``).

The correction ``theta = (sx, sy, dz, tx, ty, psi)`` moves a frame node ``p = (x, y)``
with height ``z`` to ``q = c + R(psi) (p - c) + s`` with height
``z + dz + tx (x - cx) + ty (y - cy)``; the residual is that height minus the map's
bilinear height at ``q``. Grid: node ``[i, j]`` at ``(ox + j s, oy + i s)``. SI units,
float64; NaN residual where the map (or its slope) is unknown at ``q``.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit

__all__ = ["surface_residuals", "surface_normal_equations"]


@njit
def _sample(img, u, v):
    rows, cols = img.shape
    j = int(math.floor(u))
    i = int(math.floor(v))
    if i < 0 or j < 0 or i >= rows - 1 or j >= cols - 1:
        return math.nan
    fu = u - j
    fv = v - i
    return ((1.0 - fv) * ((1.0 - fu) * img[i, j] + fu * img[i, j + 1])
            + fv * ((1.0 - fu) * img[i + 1, j] + fu * img[i + 1, j + 1]))


@njit
def _moved(x, y, theta, cx, cy, ox, oy, s):
    """(rx, ry, u, v): the rotated offset from the centre and the grid position of q."""
    cs = math.cos(theta[5])
    sn = math.sin(theta[5])
    dx = x - cx
    dy = y - cy
    rx = cs * dx - sn * dy
    ry = sn * dx + cs * dy
    return rx, ry, (cx + rx + theta[0] - ox) / s, (cy + ry + theta[1] - oy) / s


@njit
def surface_residuals(zf, gx, gy, x, y, z, theta, cx, cy, ox, oy, s):
    """(N,) residuals (m) of the frame nodes ``x, y, z`` (m) against the map ``zf``
    (slopes ``gx``, ``gy``); NaN where the map, or a slope, is unknown at ``q``."""
    n = x.shape[0]
    r = np.empty(n)
    for k in range(n):
        rx, ry, u, v = _moved(x[k], y[k], theta, cx, cy, ox, oy, s)
        f = _sample(zf, u, v)
        a = _sample(gx, u, v)
        b = _sample(gy, u, v)
        if math.isnan(f) or math.isnan(a) or math.isnan(b):
            r[k] = math.nan
        else:
            r[k] = z[k] + theta[2] + theta[3] * (x[k] - cx) + theta[4] * (y[k] - cy) - f
    return r


@njit
def surface_normal_equations(zf, gx, gy, x, y, z, theta, cx, cy, ox, oy, s, scale, tukey, const):
    """Robustly weighted Gauss-Newton normal equations ``H = J^T W J``, ``g = J^T W r``.

    Weights of ``a = |r| / scale``: Tukey's biweight ``(1 - (a / const)^2)^2`` for
    ``a < const`` (``tukey`` True), else Huber's ``min(1, const / a)``. Jacobian row
    ``(-gx(q), -gy(q), 1, x - cx, y - cy, gx(q) ry - gy(q) rx)``.

    Returns
    -------
    H : (6, 6), g : (6,), sum of weights, number of nodes used
    """
    H = np.zeros((6, 6))
    g = np.zeros(6)
    J = np.empty(6)
    wsum = 0.0
    used = 0
    for k in range(x.shape[0]):
        rx, ry, u, v = _moved(x[k], y[k], theta, cx, cy, ox, oy, s)
        f = _sample(zf, u, v)
        ga = _sample(gx, u, v)
        gb = _sample(gy, u, v)
        if math.isnan(f) or math.isnan(ga) or math.isnan(gb):
            continue
        dx = x[k] - cx
        dy = y[k] - cy
        r = z[k] + theta[2] + theta[3] * dx + theta[4] * dy - f
        a = abs(r) / scale
        if tukey:
            w = (1.0 - (a / const) ** 2) ** 2 if a < const else 0.0
        else:
            w = 1.0 if a <= const else const / a
        J[0] = -ga
        J[1] = -gb
        J[2] = 1.0
        J[3] = dx
        J[4] = dy
        J[5] = ga * ry - gb * rx
        for i in range(6):
            wi = w * J[i]
            g[i] += wi * r
            for j in range(i, 6):
                H[i, j] += wi * J[j]
        wsum += w
        used += 1
    for i in range(6):
        for j in range(i):
            H[i, j] = H[j, i]
    return H, g, wsum, used
