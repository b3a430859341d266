"""Scoring of RANSAC plane hypotheses (``lunarhda.level.dominant_plane``).

``plane_support`` counts, for each candidate plane (a point ``a`` on it and its unit
normal ``n``), the points within ``thr`` of it: ``|(p - a) . n| < thr``, the same
expression, evaluated in the same order, as the NumPy loop it replaces
(``level._dominant_plane_reference``). Trials are independent, so ``prange``.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, prange


@njit(parallel=True)
def plane_support(S, A, N, valid, thr):
    """Inlier count of every candidate plane.

    Parameters
    ----------
    S : (M, 3) float64
        Points scored.
    A, N : (T, 3) float64
        A point on each candidate plane and its unit normal.
    valid : (T,) bool
        False for a degenerate triple (count -1).
    thr : float, m

    Returns
    -------
    (T,) int64
    """
    T = A.shape[0]
    M = S.shape[0]
    out = np.full(T, -1, dtype=np.int64)
    for t in prange(T):
        if not valid[t]:
            continue
        a0, a1, a2 = A[t, 0], A[t, 1], A[t, 2]
        n0, n1, n2 = N[t, 0], N[t, 1], N[t, 2]
        cnt = 0
        for i in range(M):
            d = (S[i, 0] - a0) * n0 + (S[i, 1] - a1) * n1 + (S[i, 2] - a2) * n2
            if abs(d) < thr:
                cnt += 1
        out[t] = cnt
    return out


@njit
def plane_inliers(P, a, n, thr):
    """Points within ``thr`` of the plane through ``a`` with unit normal ``n``, and their moments.

    Returns the mask, the count, the sum of ``q = p - a`` over the inliers (3,) and the
    sum of ``q q^T`` (3, 3): the mean and covariance of the inliers in one pass, taken
    relative to ``a`` (a point on the plane) for conditioning.
    """
    M = P.shape[0]
    inl = np.zeros(M, dtype=np.bool_)
    s = np.zeros(3)
    ss = np.zeros((3, 3))
    cnt = 0
    a0, a1, a2 = a[0], a[1], a[2]
    n0, n1, n2 = n[0], n[1], n[2]
    for i in range(M):
        q0 = P[i, 0] - a0
        q1 = P[i, 1] - a1
        q2 = P[i, 2] - a2
        if abs(q0 * n0 + q1 * n1 + q2 * n2) < thr:
            inl[i] = True
            cnt += 1
            s[0] += q0
            s[1] += q1
            s[2] += q2
            ss[0, 0] += q0 * q0
            ss[0, 1] += q0 * q1
            ss[0, 2] += q0 * q2
            ss[1, 1] += q1 * q1
            ss[1, 2] += q1 * q2
            ss[2, 2] += q2 * q2
    ss[1, 0] = ss[0, 1]
    ss[2, 0] = ss[0, 2]
    ss[2, 1] = ss[1, 2]
    return inl, cnt, s, ss
