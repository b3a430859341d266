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
    Lines are processed in a few chunks, each with its own work buffers. The column
    pass is a two-way sweep (the input is binary); the row pass is the parabola
    envelope.
    """
    rows, cols = target.shape
    big = 4.0 * float(rows + cols) ** 2     # above any true squared distance
    D = np.empty((rows, cols))
    n = max(rows, cols)
    nch = min(8, n)
    for ch in prange(nch):
        f = np.empty(n)
        d = np.empty(n)
        v = np.empty(n, np.int64)
        z = np.empty(n + 1)
        for c in range(ch * cols // nch, (ch + 1) * cols // nch):
            # the first pass is on a binary map: the nearest target in the column by a
            # forward and a backward sweep (no parabolas needed)
            last = -1
            for r in range(rows):
                if target[r, c]:
                    last = r
                d[r] = big if last < 0 else float((r - last) * (r - last))
            last = -1
            for r in range(rows - 1, -1, -1):
                if target[r, c]:
                    last = r
                if last >= 0:
                    dd = float((last - r) * (last - r))
                    if dd < d[r]:
                        d[r] = dd
                D[r, c] = d[r]
    for ch in prange(nch):
        f = np.empty(n)
        d = np.empty(n)
        v = np.empty(n, np.int64)
        z = np.empty(n + 1)
        for r in range(ch * rows // nch, (ch + 1) * rows // nch):
            for c in range(cols):
                f[c] = D[r, c]
            _edt_1d(f, cols, d, v, z)
            for c in range(cols):
                D[r, c] = d[c]
    return D
