"""Slow, obviously correct oracles of the plane-fitting kernels (plain NumPy, cell by cell).

Every kernel of the plane fit has one here, and the tests compare the two cell by cell:

==================================  =============================
kernel                              oracle
==================================  =============================
``core.lmeds.lmeds_grid``           ``fit_planes_reference``
``core.fastplanes.box_planes``      ``box_planes_reference``
``core.fastplanes.box_outliers``    ``box_outliers_reference``
``core.fastplanes.lmeds_robust``    ``lmeds_robust_reference``
``core.fastplanes.concentrate``     ``concentrate_reference``
``core.consensus.consensus_planes`` ``consensus_reference``
==================================  =============================

They are written apart from the kernels, with ``np.cross`` planes, the
``np.partition`` order statistic and ``np.linalg.eigh`` / ``lstsq`` fits. They share
with the kernels only what defines the method: the counter-based triple draws
(``core.rng``, so that both draw the very same triples), the threshold floor
``core.lmeds.MIN_THRESHOLD_M`` and, for the consensus, each block's candidates and
threshold (``core.consensus.block_setup``).

The oracles take the kernels' arguments (kernel codes for the scale form) and return
new arrays where the kernels write in place.
"""
from __future__ import annotations

import numpy as np

from ..core import lmeds as _k
from ..core.consensus import MAX_CANDIDATES, TIE, block_setup
from ..core.rng import cell_stream, distinct_triple
from ..terrain import Dem
from .config import PlaneFitConfig, prepare_fit
from .result import SmoothPlanes

__all__ = ["fit_planes_reference", "box_planes_reference", "box_outliers_reference",
           "lmeds_robust_reference", "concentrate_reference", "consensus_reference"]


# --------------------------------------------------------------------------- shared steps

def _window(Z, r, c, off_r, off_c, s):
    """Known points of the window at ``(r, c)``: ``(dc s, dr s, Z - Z[r, c])``, in offset order."""
    rows, cols = Z.shape
    rr, cc = r + off_r, c + off_c
    inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
    rr, cc, orr, occ = rr[inside], cc[inside], off_r[inside], off_c[inside]
    zz = Z[rr, cc]
    known = np.isfinite(zz)
    return np.column_stack([occ[known] * s, orr[known] * s, zz[known] - Z[r, c]])


def _sub_grid(Z, r, c, hw, stride, s):
    """Known points of the window's sub-grid of every ``stride``-th row and column."""
    h = (hw // stride) * stride
    d = np.arange(-h, h + 1, stride)
    dr, dc = np.meshgrid(d, d, indexing="ij")
    return _window(Z, r, c, dr.ravel(), dc.ravel(), s)


def _median_sq(P, nv, d):
    """Rousseeuw's order statistic ``h = floor(n/2) + 1`` of the squared residuals."""
    n = P.shape[0]
    return float(np.partition((P @ nv + d) ** 2, n // 2)[n // 2])


def _lmeds_search(P, state, n_trials, max_draws):
    """Best of ``n_trials`` non-degenerate random triples: ``(med, normal, d)`` or None."""
    n = P.shape[0]
    best = None
    good = 0
    draw = 0
    while good < n_trials and draw < max_draws:
        ia, ib, ic = distinct_triple(state, draw, n)
        draw += 1
        u, v = P[ib] - P[ia], P[ic] - P[ia]
        nv = np.cross(u, v)
        if abs(nv[2]) <= 1e-9 * np.linalg.norm(u[:2]) * np.linalg.norm(v[:2]):
            continue              # collinear in plan view: a vertical plane
        nv = nv / np.linalg.norm(nv)
        d = -nv @ P[ia]
        med = _median_sq(P, nv, d)
        good += 1
        if best is None or med < best[0]:
            best = (med, nv, d)
    return best


def _refine(P, nv, d, med, n_trials, scale_form, cutoff, steps):
    """Eq. 9-10 inlier selection and orthogonal refits: ``(normal up, d, n_inliers)``."""
    n = P.shape[0]
    prev = -1
    n_in = n
    for step in range(steps):
        if step > 0:
            med = _median_sq(P, nv, d)
        if scale_form == _k.SCALE_THESIS:
            thr2 = 1.4826 * (1.0 + 5.0 / (n_trials - 3)) * med
        else:
            thr2 = (cutoff * 1.4826 * (1.0 + 5.0 / (n - 3)) * np.sqrt(med)) ** 2
        thr2 = max(thr2, _k.MIN_THRESHOLD_M ** 2)
        inl = (P @ nv + d) ** 2 <= thr2
        n_in = int(inl.sum())
        if n_in < 3 or n_in == prev:
            break
        prev = n_in
        Q = P[inl]
        cen = Q.mean(axis=0)
        w, V = np.linalg.eigh((Q - cen).T @ (Q - cen))
        # a simple smallest eigenvalue defines the plane; a repeated one does not
        if not (w[1] - w[0] > 1e-10 * max(w[2], 1e-300) and abs(V[2, 0]) > 1e-12):
            break
        nv = V[:, 0]
        d = -nv @ cen
    if nv[2] < 0:
        nv, d = -nv, -d
    return nv, d, n_in


def _outputs(shape, n_maps):
    """A kernel's outputs before any fit: NaN normals and maps, two zero counts, OK status."""
    return (np.full((*shape, 3), np.nan), *(np.full(shape, np.nan) for _ in range(n_maps)),
            np.zeros(shape, np.int32), np.zeros(shape, np.int32), np.zeros(shape, np.int8))


def _terrain(nv, d, zc, g):
    """Slope (eq. 12), smooth height at the cell (eq. 11) and eq. 13 roughness."""
    zl = -d / nv[2]
    return float(np.arccos(min(1.0, abs(nv @ g)))), zc + zl, abs(zl)


# --------------------------------------------------------------------------- exact method

def fit_planes_reference(dem: Dem, config: PlaneFitConfig | None = None,
                         rng=None) -> SmoothPlanes:
    """``planes.fit_planes`` (exact method) as a plain per-cell loop (slow; the oracle).

    Draws the same triples as the kernel for the same ``rng``, so the two agree cell
    by cell (``tests/test_planes.py``).
    """
    config = PlaneFitConfig() if config is None else config
    fs = prepare_fit(dem, config, rng)
    t = config.trials
    max_draws = t * config.max_draws_factor
    Z = dem.z_m
    s = dem.cell_size_m
    rows, cols = Z.shape
    normal, z_s, slope, rough, n_pts, n_in, status = _outputs(Z.shape, 3)
    for r in range(rows):
        for c in range(cols):
            if not np.isfinite(Z[r, c]):
                status[r, c] = _k.UNKNOWN_CENTRE
                continue
            P = _window(Z, r, c, fs.off_r, fs.off_c, s)
            n_pts[r, c] = P.shape[0]
            if P.shape[0] < fs.min_points:
                status[r, c] = _k.TOO_FEW_POINTS
                continue
            best = _lmeds_search(P, cell_stream(fs.key, r * cols + c), t, max_draws)
            if best is None:
                status[r, c] = _k.DEGENERATE
                continue
            med, nv, d = best
            nv, d, n_in[r, c] = _refine(P, nv, d, med, t, config.scale_code, config.cutoff,
                                        config.refine_steps)
            normal[r, c] = nv
            slope[r, c], z_s[r, c], rough[r, c] = _terrain(nv, d, Z[r, c], fs.gravity)
            if config.roughness == "footprint_max":
                rough[r, c] = np.max(np.abs(P[:, 2] + (P[:, :2] @ nv[:2] + d) / nv[2]))
    return SmoothPlanes(normal, z_s, slope, rough, n_pts, n_in, status, config.footprint, s, t)


# --------------------------------------------------------------------------- fast method

def _clipped_box(Z, r, c, hw):
    rows, cols = Z.shape
    return np.mgrid[max(0, r - hw):min(rows, r + hw + 1), max(0, c - hw):min(cols, c + hw + 1)]


def box_planes_reference(Z: np.ndarray, s: float, hw: int, min_points: int, g: np.ndarray,
                         exclude: np.ndarray):
    """``core.fastplanes.box_planes``: each window's orthogonal LS plane with ``eigh``.

    The window is the ``(2 hw + 1)^2`` box clipped at the map edge; its known cells not
    in ``exclude`` are fitted. Returns ``(normal, z_s, slope, dev, rms, n_known, n_used,
    status)`` as the kernel does (heights absolute).
    """
    rows, cols = Z.shape
    normal, z_s, slope, dev, rms, n_known, n_used, status = _outputs(Z.shape, 4)
    for r in range(rows):
        for c in range(cols):
            if not np.isfinite(Z[r, c]):
                status[r, c] = _k.UNKNOWN_CENTRE
                continue
            R, C = _clipped_box(Z, r, c, hw)
            known = np.isfinite(Z[R, C])
            use = known & ~exclude[R, C]
            n_known[r, c], n_used[r, c] = known.sum(), use.sum()
            if n_known[r, c] < min_points or n_used[r, c] < 3:
                status[r, c] = _k.TOO_FEW_POINTS
                continue
            P = np.column_stack([C[use] * s, R[use] * s, Z[R, C][use]])
            cen = P.mean(axis=0)
            w, V = np.linalg.eigh((P - cen).T @ (P - cen) / P.shape[0])
            if not (w[1] - w[0] > 1e-10 * max(w[2], 1e-300) and abs(V[2, 0]) > 1e-12):
                status[r, c] = _k.DEGENERATE
                continue
            v = V[:, 0] if V[2, 0] > 0 else -V[:, 0]
            normal[r, c] = v
            z_s[r, c] = cen[2] - (v[0] * (c * s - cen[0]) + v[1] * (r * s - cen[1])) / v[2]
            slope[r, c] = np.arccos(min(1.0, abs(v @ g)))
            dev[r, c] = abs(Z[r, c] - z_s[r, c])
            rms[r, c] = np.sqrt(max(w[0], 0.0))
    return normal, z_s, slope, dev, rms, n_known, n_used, status


def box_outliers_reference(Z: np.ndarray, hw: int, min_points: int, exclude: np.ndarray,
                           cutoff: float, floor_m: float) -> np.ndarray:
    """``core.fastplanes.box_outliers``: eq. 10's rule on each cell's own vertical LS fit.

    A cell is an outlier when its vertical deviation from its window's least-squares
    plane ``z = a x + b y + c`` (fitted with ``lstsq`` on the known cells not in
    ``exclude``) exceeds ``max(cutoff (1 + 5/(n - 3)) rms, floor_m)``.
    """
    rows, cols = Z.shape
    out = np.zeros((rows, cols), bool)
    for r in range(rows):
        for c in range(cols):
            if not np.isfinite(Z[r, c]):
                continue
            R, C = _clipped_box(Z, r, c, hw)
            known = np.isfinite(Z[R, C])
            use = known & ~exclude[R, C]
            n = int(use.sum())
            if known.sum() < min_points or n < 3:
                continue
            x, y, z = C[use].astype(float), R[use].astype(float), Z[R, C][use]
            sxx, syy = np.var(x), np.var(y)
            sxy = np.mean((x - x.mean()) * (y - y.mean()))
            if not sxx * syy - sxy * sxy > 1e-12 * (sxx + syy) ** 2:
                continue          # the used cells are collinear: no plane, no verdict
            A = np.column_stack([x, y, np.ones(n)])
            coef, *_ = np.linalg.lstsq(A, z, rcond=None)
            rm = np.sqrt(np.mean((z - A @ coef) ** 2))
            thr = max(cutoff * (1.0 + 5.0 / max(n - 3.0, 1.0)) * rm, floor_m)
            out[r, c] = abs(Z[r, c] - coef @ [c, r, 1.0]) > thr
    return out


def lmeds_robust_reference(Z, s, hw, stride, cells_r, cells_c, n_trials, max_draws, key,
                           scale_form, cutoff, min_points, g, refine_steps, full_refine,
                           normal_half, z_half, q, normal, z_s, slope, rough, n_inliers, status):
    """``core.fastplanes.lmeds_robust``: LMedS on a sub-grid plus the five LS candidates.

    For each listed cell: the known points of the window's ``stride`` sub-grid; the best
    by median squared residual of the random triples (the same draws as the kernel),
    the window's own least-squares plane and its four quadrant planes (``normal_half``
    at ``(r +- q, c +- q)``, clamped to the map); eq. 10 and ``refine_steps`` refits on
    the sub-grid, then (``full_refine``) on the whole window. Returns new
    ``(normal, z_s, slope, rough, n_inliers, status)``.
    """
    rows, cols = Z.shape
    normal, z_s, slope, rough, n_inliers, status = (
        np.array(a, copy=True) for a in (normal, z_s, slope, rough, n_inliers, status))
    for r, c in zip(cells_r, cells_c):
        P = _sub_grid(Z, r, c, hw, stride, s)
        if P.shape[0] < min_points:
            status[r, c] = _k.TOO_FEW_POINTS
            continue
        zc = Z[r, c]
        cands = []
        found = _lmeds_search(P, cell_stream(key, r * cols + c), n_trials, max_draws)
        if found is not None:
            cands.append((found[1], found[2]))
        if np.isfinite(normal[r, c, 0]):
            # the window's own plane passes through (0, 0, z_s - Z) in the local frame
            nv = normal[r, c].copy()
            cands.append((nv, -nv[2] * (z_s[r, c] - zc)))
        for dr in (-q, q):
            rr = min(max(r + dr, 0), rows - 1)
            for dc in (-q, q):
                cc = min(max(c + dc, 0), cols - 1)
                nv = normal_half[rr, cc].copy()
                if np.isfinite(nv[0]):
                    cands.append((nv, -(nv @ [(cc - c) * s, (rr - r) * s, z_half[rr, cc] - zc])))
        if not cands:
            status[r, c] = _k.DEGENERATE
            continue
        meds = [_median_sq(P, nv, d) for nv, d in cands]
        i = int(np.argmin(meds))          # the first of equal medians, as the kernel keeps
        nv, d = cands[i]
        nv, d, n_in = _refine(P, nv, d, meds[i], n_trials, scale_form, cutoff, refine_steps)
        if full_refine and stride > 1:
            P = _sub_grid(Z, r, c, hw, 1, s)
            nv, d, n_in = _refine(P, nv, d, _median_sq(P, nv, d), n_trials, scale_form, cutoff,
                                  refine_steps)
        status[r, c] = _k.OK
        normal[r, c], n_inliers[r, c] = nv, n_in
        slope[r, c], z_s[r, c], rough[r, c] = _terrain(nv, d, zc, g)
    return normal, z_s, slope, rough, n_inliers, status


def concentrate_reference(Z, s, hw, stride, cells_r, cells_c, n_trials, scale_form, cutoff,
                          steps, full_refine, g, normal, z_s, slope, rough, n_inliers):
    """``core.fastplanes.concentrate``: concentration steps from each cell's current plane.

    ``steps`` rounds of eq. 9-10 and a refit on the window's ``stride`` sub-grid, then
    (``full_refine`` and ``stride > 1``) as many on the whole window. Returns new
    ``(normal, z_s, slope, rough, n_inliers)``.
    """
    normal, z_s, slope, rough, n_inliers = (
        np.array(a, copy=True) for a in (normal, z_s, slope, rough, n_inliers))
    for r, c in zip(cells_r, cells_c):
        nv = normal[r, c].copy()
        if not np.isfinite(nv[0]):
            continue
        zc = Z[r, c]
        d = -nv[2] * (z_s[r, c] - zc)
        n_in = n_inliers[r, c]
        for st in ((stride, 1) if full_refine and stride > 1 else (stride,)):
            P = _sub_grid(Z, r, c, hw, st, s)
            if P.shape[0] < 4:
                break
            nv, d, n_in = _refine(P, nv, d, _median_sq(P, nv, d), n_trials, scale_form, cutoff,
                                  steps)
        normal[r, c], n_inliers[r, c] = nv, n_in
        slope[r, c], z_s[r, c], rough[r, c] = _terrain(nv, d, zc, g)
    return normal, z_s, slope, rough, n_inliers


def _lattice_points(Z, rr, cc, stride, s, rt, ct, zt):
    rr, cc = rr[rr % stride == 0], cc[cc % stride == 0]
    R, C = np.meshgrid(rr, cc, indexing="ij")
    zz = Z[R, C]
    ok = np.isfinite(zz)
    return np.column_stack([(C[ok] - ct) * s, (R[ok] - rt) * s, zz[ok] - zt])


def consensus_reference(Z, s, hw, q, tile, stride, sel_stride, robust, blocks, scale_form,
                        cutoff, n_trials, g, normal_half, z_half, normal, z_s):
    """``core.consensus.consensus_planes`` window by window.

    Candidates and the block threshold come from the same ``block_setup`` (they are the
    method's definition); the MSAC scoring and the refit, which the kernel does through
    summed-area tables, are done here directly on each window's lattice points with
    ``numpy.linalg.eigh``. Returns new ``(normal, slope, rough, n_inliers)`` arrays,
    changed at the robust cells only.
    """
    rows, cols = Z.shape
    normal_in = normal.copy()
    out_n = normal.copy()
    slope = np.full((rows, cols), np.nan)
    rough = np.full((rows, cols), np.nan)
    n_in = np.zeros((rows, cols), np.int64)
    for r0, r1, c0, c1 in blocks:
        cand = np.empty((MAX_CANDIDATES, 4))
        work = np.empty((2 * hw + 1) ** 2)
        k, tau, rt, ct, zt = block_setup(Z, s, robust, r0, r1, c0, c1, hw, q, normal_in, z_s,
                                         normal_half, z_half, scale_form, cutoff, n_trials,
                                         cand, work)
        if k == 0:
            continue
        for r in range(r0, r1):
            for c in range(c0, c1):
                if not robust[r, c]:
                    continue
                rr = np.arange(max(0, r - hw), min(rows, r + hw + 1))
                cc = np.arange(max(0, c - hw), min(cols, c + hw + 1))
                P = _lattice_points(Z, rr, cc, sel_stride, s, rt, ct, zt)
                i, best = 0, np.inf
                for j in range(k):
                    res = P @ cand[j, :3] + cand[j, 3]
                    inl = res * res <= tau * tau
                    score = np.sum(res[inl] ** 2) + (P.shape[0] - inl.sum()) * tau * tau
                    if score < best - TIE * tau * tau:
                        i, best = j, score
                P = _lattice_points(Z, rr, cc, stride, s, rt, ct, zt)
                res = P @ cand[i, :3] + cand[i, 3]
                Q = P[res * res <= tau * tau]
                if Q.shape[0] < 3:
                    continue
                cen = Q.mean(axis=0)
                w, V = np.linalg.eigh((Q - cen).T @ (Q - cen) / Q.shape[0])
                # no plane through collinear inliers, nor a vertical one: the cell keeps
                # its least-squares plane, as in the kernel
                if not (w[1] - w[0] > 1e-10 * max(w[2], 1e-300) and abs(V[2, 0]) > 1e-12):
                    continue
                v = V[:, 0] if V[2, 0] >= 0 else -V[:, 0]
                out_n[r, c] = v
                slope[r, c] = np.arccos(min(1.0, abs(v @ g)))
                x, y = (c - ct) * s, (r - rt) * s
                zl = cen[2] - (v[0] * (x - cen[0]) + v[1] * (y - cen[1])) / v[2]
                rough[r, c] = abs(Z[r, c] - zt - zl)
                n_in[r, c] = Q.shape[0]
    return out_n, slope, rough, n_in
