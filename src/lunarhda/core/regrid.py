"""Bilinear splatting of scattered elevations onto a uniform grid (thesis eq. 3-4)."""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit
def splat_bilinear(points: np.ndarray, x0: float, y0: float, s: float,
                   rows: int, cols: int):
    """Accumulate ``E`` (weighted elevations) and ``W`` (weights) on the nodes.

    Each point adds ``w * z`` to ``E`` and ``w`` to ``W`` of the four nodes around
    it with the bilinear weights of eq. 3; ``Z = E / W`` (eq. 4) is left to the
    caller so that several frames can be accumulated before dividing.

    Parameters
    ----------
    points : (N, 3) float array, m
    x0, y0, s : float, m
        Grid origin (node [0, 0]) and cell size.
    rows, cols : int
        Grid shape (at least 2 x 2).

    Returns
    -------
    E, W : (rows, cols) float arrays (m, and unitless)
    used : int
        Points that fell inside the grid (the others are ignored).
    """
    E = np.zeros((rows, cols))
    W = np.zeros((rows, cols))
    used = 0
    for n in range(points.shape[0]):
        fc = (points[n, 0] - x0) / s
        fr = (points[n, 1] - y0) / s
        zn = points[n, 2]
        if not (fc >= 0.0 and fr >= 0.0 and fc <= cols - 1 and fr <= rows - 1):
            continue
        if not math.isfinite(zn):
            continue
        c = min(int(fc), cols - 2)
        r = min(int(fr), rows - 2)
        q = fc - c
        p = fr - r
        w00 = (1.0 - p) * (1.0 - q)
        w10 = p * (1.0 - q)
        w01 = (1.0 - p) * q
        w11 = p * q
        E[r, c] += w00 * zn
        W[r, c] += w00
        E[r + 1, c] += w10 * zn
        W[r + 1, c] += w10
        E[r, c + 1] += w01 * zn
        W[r, c + 1] += w01
        E[r + 1, c + 1] += w11 * zn
        W[r + 1, c + 1] += w11
        used += 1
    return E, W, used
