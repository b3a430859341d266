"""Exact Euclidean distance transform, parallel over rows and columns.

Why not ``scipy.ndimage.distance_transform_edt``: it is exact but single-threaded, and
at 1024^2 the two transforms of eq. 15 (rocks, slants) took 150 ms, more than the
whole least-squares stage. This is the separable algorithm of Felzenszwalb &
Huttenlocher ("Distance transforms of sampled functions", Theory of Computing 8,
2012): a 1-D squared transform along every column, then along every row, each line
independent (so ``prange``). The tests compare it with scipy's on random masks.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange


@njit
def _edt_1d(f, n, d, v, z):
    """Lower envelope of parabolas: ``d[q] = min_p (q - p)^2 + f[p]`` (all finite)."""
    k = 0
    v[0] = 0
    z[0] = -math.inf
    z[1] = math.inf
    for q in range(1, n):
        p = v[k]
        sq = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
        while sq <= z[k]:          # z[0] = -inf ends the loop at k = 0
            k -= 1
            p = v[k]
            sq = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
        k += 1
        v[k] = q
        z[k] = sq
        z[k + 1] = math.inf
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        d[q] = (q - p) * (q - p) + f[p]


@njit(parallel=True)
def squared_distance_cells(target: np.ndarray) -> np.ndarray:
    """Squared distance, in cells^2, from every cell to the nearest True cell of ``target``.

    ``target`` must hold at least one True cell (the caller handles the empty map).
    """
    rows, cols = target.shape
    big = 4.0 * float(rows + cols) ** 2     # above any true squared distance
    D = np.empty((rows, cols))
    for c in prange(cols):
        f = np.empty(rows)
        d = np.empty(rows)
        v = np.empty(rows, np.int64)
        z = np.empty(rows + 1)
        for r in range(rows):
            f[r] = 0.0 if target[r, c] else big
        _edt_1d(f, rows, d, v, z)
        for r in range(rows):
            D[r, c] = d[r]
    for r in prange(rows):
        f = np.empty(cols)
        d = np.empty(cols)
        v = np.empty(cols, np.int64)
        z = np.empty(cols + 1)
        for c in range(cols):
            f[c] = D[r, c]
        _edt_1d(f, cols, d, v, z)
        for c in range(cols):
            D[r, c] = d[c]
    return D
