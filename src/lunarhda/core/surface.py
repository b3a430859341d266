"""Bilinear evaluation of a node-registered elevation grid.

Grid convention (used by every module of lunarhda): node ``(r, c)`` of an array
``z`` of shape ``(rows, cols)`` sits at ``x = x0 + c * s``, ``y = y0 + r * s`` metres,
z up. Row index grows with y (thesis eq. 2: ``r`` from ``y``, ``c`` from ``x``).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit
def bilinear_at(z: np.ndarray, x0: float, y0: float, s: float, x: float, y: float) -> float:
    """Elevation of the bilinear surface at ``(x, y)``; NaN outside the grid or on nodata."""
    rows, cols = z.shape
    fc = (x - x0) / s
    fr = (y - y0) / s
    if not (fc >= 0.0 and fr >= 0.0 and fc <= cols - 1 and fr <= rows - 1):
        return math.nan
    c = min(int(fc), cols - 2)
    r = min(int(fr), rows - 2)
    q = fc - c
    p = fr - r
    return ((1.0 - p) * (1.0 - q) * z[r, c] + p * (1.0 - q) * z[r + 1, c]
            + (1.0 - p) * q * z[r, c + 1] + p * q * z[r + 1, c + 1])
