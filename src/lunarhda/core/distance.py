"""Exact Euclidean distance transform, parallel over rows and columns.

Why not ``scipy.ndimage.distance_transform_edt``: it is exact but single-threaded, and
at 1024^2 the two transforms of eq. 15 (rocks, slants) took 150 ms, more than the
whole least-squares stage. This is the separable algorithm of Felzenszwalb &
Huttenlocher ("Distance transforms of sampled functions", Theory of Computing 8,
2012): a 1-D squared transform along every column, then along every row, each line
independent (so ``prange``). The tests compare it with scipy's on random masks.

Strips of a larger map (``lunarhda.regionmap``): the column pass only needs, per column,
the nearest target above and below the strip (``up``, ``down``), and the row pass needs
whole rows; so ``squared_distance_strip`` on a full-width band of rows, given those two
vectors, returns exactly the band of the whole map's transform (integers, in float64).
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


def squared_distance_cells(target: np.ndarray) -> np.ndarray:
    """Squared distance, in cells^2, from every cell to the nearest True cell of ``target``.

    ``target`` must hold at least one True cell (the caller handles the empty map).
    """
    rows, cols = target.shape
    none = np.zeros(cols, np.int64)
    return squared_distance_strip(target, none, none, big_distance(rows, cols))


def big_distance(rows: int, cols: int) -> float:
    """A squared distance above any true one on a ``rows x cols`` map (cells^2)."""
    return 4.0 * float(rows + cols) ** 2


@njit(parallel=True)
def squared_distance_strip(target: np.ndarray, up: np.ndarray, down: np.ndarray,
                           big: float) -> np.ndarray:
    """Squared distance (cells^2) to the nearest target, for a full-width band of a map.

    Parameters
    ----------
    target : (rows, cols) bool array
        The band's targets.
    up, down : (cols,) int64 arrays
        Rows from the band's first row up to the nearest target above it (the target
        is at band row ``-up[c]``), and from its last row down to the nearest below
        (band row ``rows - 1 + down[c]``); 0 = none.
    big : float
        Squared distance of a column with no target (``big_distance`` of the map).

    Lines are processed in a few chunks, each with its own work buffers. The column
    pass is a two-way sweep (the input is binary), run row by row over a chunk of
    columns: the array is read and written in memory order, where a sweep down each
    column in turn strides a whole row (128 KiB in a 16 384-wide band) per step and
    waits on memory (``_squared_distance_strip_by_column``, the same arithmetic, is
    kept as the reference). The row pass is the parabola envelope.
    """
    rows, cols = target.shape
    D = np.empty((rows, cols))
    n = max(rows, cols)
    nch = min(8, n)
    for ch in prange(nch):
        a, b = ch * cols // nch, (ch + 1) * cols // nch
        # per column of the chunk: row of the nearest target seen so far (above, then
        # below), and whether there is one
        last = np.empty(b - a, np.int64)
        has = np.empty(b - a, np.bool_)
        for c in range(a, b):
            has[c - a] = up[c] > 0
            last[c - a] = -up[c]
        for r in range(rows):
            for c in range(a, b):
                k = c - a
                if target[r, c]:
                    last[k] = r
                    has[k] = True
                D[r, c] = float((r - last[k]) * (r - last[k])) if has[k] else big
        for c in range(a, b):
            has[c - a] = down[c] > 0
            last[c - a] = rows - 1 + down[c]
        for r in range(rows - 1, -1, -1):
            for c in range(a, b):
                k = c - a
                if target[r, c]:
                    last[k] = r
                    has[k] = True
                if has[k]:
                    dd = float((last[k] - r) * (last[k] - r))
                    if dd < D[r, c]:
                        D[r, c] = dd
    _row_pass(D)
    return D


@njit(parallel=True)
def _row_pass(D):
    """The row pass of the transform, in place: each row's 1-D squared transform."""
    rows, cols = D.shape
    n = max(rows, cols)
    nch = min(8, n)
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


@njit
def _squared_distance_strip_by_column(target, up, down, big):
    """``squared_distance_strip`` with its column pass as a sweep down each column in
    turn (the textbook order, and this module's kernel until 2026-12-21): the reference
    the fast kernel is tested against, bit for bit."""
    rows, cols = target.shape
    D = np.empty((rows, cols))
    d = np.empty(max(rows, cols))
    for c in range(cols):
        has = up[c] > 0
        last = -up[c]
        for r in range(rows):
            if target[r, c]:
                last = r
                has = True
            d[r] = float((r - last) * (r - last)) if has else big
        has = down[c] > 0
        last = rows - 1 + down[c]
        for r in range(rows - 1, -1, -1):
            if target[r, c]:
                last = r
                has = True
            if has:
                dd = float((last - r) * (last - r))
                if dd < d[r]:
                    d[r] = dd
            D[r, c] = d[r]
    _row_pass(D)
    return D
