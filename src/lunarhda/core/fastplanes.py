"""Full-resolution smooth planes: O(1) least-squares planes plus LMedS where needed.

1. ``box_planes``: for every cell, the orthogonal least-squares plane of its
   ``(2 hw + 1)^2`` window from summed-area tables of the point moments (count, x, y, z
   and their products), so the cost per cell does not grow with the footprint. It
   returns the plane, its RMS orthogonal residual, and the cell's deviation from its own
   plane.
2. The caller (``planes.fit_planes_fast``) marks cells that stick out of their own
   window's plane (rocks, holes) as outliers, leaves them out of the tables and fits
   again (``exclude``); then compares every window's plane with its four half-size
   quadrant planes (``quadrant_disagreement``) to find windows that are not one plane
   (slope breaks), and runs ``lmeds_robust`` on those only: LMedS as in ``core.lmeds``,
   scored on a strided sub-grid of the window with the least-squares planes as extra
   candidates, then refined on the whole window.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .linalg3 import smallest_eigvec_sym3
from .lmeds import (DEGENERATE, OK, TOO_FEW_POINTS, UNKNOWN_CENTRE, kth_smallest,
                    lmeds_search, refine_plane)
from .rng import cell_stream


@njit(parallel=True)
def _sat(Z: np.ndarray, z_ref: float, exclude: np.ndarray):
    """Summed-area tables (rows+1, cols+1, 10) of N, x, y, z, xx, xy, yy, xz, yz, zz.

    x = column index, y = row index (cells), z = Z - z_ref; unknown cells count zero.
    Rows are accumulated in parallel, then columns.
    """
    rows, cols = Z.shape
    S = np.zeros((rows + 1, cols + 1, 10))
    for r in prange(rows):
        acc = np.zeros(10)
        y = float(r)
        for c in range(cols):
            z = Z[r, c]
            if math.isfinite(z) and not exclude[r, c]:
                z = z - z_ref
                x = float(c)
                acc[0] += 1.0
                acc[1] += x
                acc[2] += y
                acc[3] += z
                acc[4] += x * x
                acc[5] += x * y
                acc[6] += y * y
                acc[7] += x * z
                acc[8] += y * z
                acc[9] += z * z
            for k in range(10):
                S[r + 1, c + 1, k] = acc[k]
    for c in prange(cols + 1):
        for r in range(1, rows + 1):
            for k in range(10):
                S[r, c, k] += S[r - 1, c, k]
    return S


@njit(parallel=True)
def box_planes(Z: np.ndarray, s: float, hw: int, min_points: int, g: np.ndarray,
               exclude: np.ndarray):
    """Orthogonal least-squares plane of every window (clipped at the map edge).

    Cells marked in ``exclude`` (outliers) take no part in any window's fit, but get
    a plane, slope and deviation of their own like every other cell.

    Returns
    -------
    normal : (rows, cols, 3); z_smooth : (rows, cols), m; slope : rad;
    dev : (rows, cols), m, ``|Z - Z_s|`` at the cell (eq. 13 for the LS plane);
    rms : (rows, cols), m, RMS orthogonal residual of the window;
    n_points : int32; status : int8
    """
    rows, cols = Z.shape
    z_ref = 0.0
    cnt = 0
    for r in range(rows):
        for c in range(cols):
            if math.isfinite(Z[r, c]):
                z_ref += Z[r, c]
                cnt += 1
    z_ref = z_ref / max(cnt, 1)
    S = _sat(Z, z_ref, exclude)
    normal = np.full((rows, cols, 3), math.nan)
    z_s = np.full((rows, cols), math.nan)
    slope = np.full((rows, cols), math.nan)
    dev = np.full((rows, cols), math.nan)
    rms = np.full((rows, cols), math.nan)
    n_points = np.zeros((rows, cols), np.int32)
    status = np.zeros((rows, cols), np.int8)
    for r in prange(rows):
        r0 = max(0, r - hw)
        r1 = min(rows, r + hw + 1)
        for c in range(cols):
            if not math.isfinite(Z[r, c]):
                status[r, c] = UNKNOWN_CENTRE
                continue
            c0 = max(0, c - hw)
            c1 = min(cols, c + hw + 1)
            n = S[r1, c1, 0] - S[r0, c1, 0] - S[r1, c0, 0] + S[r0, c0, 0]
            n_points[r, c] = int(n + 0.5)
            if n < min_points:
                status[r, c] = TOO_FEW_POINTS
                continue
            mx = (S[r1, c1, 1] - S[r0, c1, 1] - S[r1, c0, 1] + S[r0, c0, 1]) / n
            my = (S[r1, c1, 2] - S[r0, c1, 2] - S[r1, c0, 2] + S[r0, c0, 2]) / n
            mz = (S[r1, c1, 3] - S[r0, c1, 3] - S[r1, c0, 3] + S[r0, c0, 3]) / n
            sxx = (S[r1, c1, 4] - S[r0, c1, 4] - S[r1, c0, 4] + S[r0, c0, 4]) / n - mx * mx
            sxy = (S[r1, c1, 5] - S[r0, c1, 5] - S[r1, c0, 5] + S[r0, c0, 5]) / n - mx * my
            syy = (S[r1, c1, 6] - S[r0, c1, 6] - S[r1, c0, 6] + S[r0, c0, 6]) / n - my * my
            sxz = (S[r1, c1, 7] - S[r0, c1, 7] - S[r1, c0, 7] + S[r0, c0, 7]) / n - mx * mz
            syz = (S[r1, c1, 8] - S[r0, c1, 8] - S[r1, c0, 8] + S[r0, c0, 8]) / n - my * mz
            szz = (S[r1, c1, 9] - S[r0, c1, 9] - S[r1, c0, 9] + S[r0, c0, 9]) / n - mz * mz
            vx, vy, vz, lam, ok = smallest_eigvec_sym3(sxx * s * s, sxy * s * s, sxz * s,
                                                       syy * s * s, syz * s, szz)
            if not ok or abs(vz) <= 1e-12:
                status[r, c] = DEGENERATE
                continue
            if vz < 0:
                vx, vy, vz = -vx, -vy, -vz
            normal[r, c, 0] = vx
            normal[r, c, 1] = vy
            normal[r, c, 2] = vz
            slope[r, c] = math.acos(min(1.0, abs(vx * g[0] + vy * g[1] + vz * g[2])))
            zl = mz - (vx * (c - mx) * s + vy * (r - my) * s) / vz
            z_s[r, c] = zl + z_ref
            dev[r, c] = abs(Z[r, c] - z_ref - zl)
            rms[r, c] = math.sqrt(max(lam, 0.0))
    return normal, z_s, slope, dev, rms, n_points, status


@njit(parallel=True)
def quadrant_disagreement(normal: np.ndarray, normal_half: np.ndarray, q: int) -> np.ndarray:
    """Largest angle (rad) between a window's normal and its four quadrant planes.

    ``normal_half`` are the planes of half-size windows; the quadrants of the window at
    ``(r, c)`` are the half-size windows centred at ``(r +- q, c +- q)``. A single plane
    gives near-zero angles (noise only); a slope break inside the window does not.
    """
    rows, cols = normal.shape[:2]
    out = np.full((rows, cols), math.nan)
    for r in prange(rows):
        for c in range(cols):
            nx = normal[r, c, 0]
            if not math.isfinite(nx):
                continue
            ny = normal[r, c, 1]
            nz = normal[r, c, 2]
            worst = 0.0
            for dr in (-q, q):
                rr = min(max(r + dr, 0), rows - 1)
                for dc in (-q, q):
                    cc = min(max(c + dc, 0), cols - 1)
                    mx = normal_half[rr, cc, 0]
                    if not math.isfinite(mx):
                        continue
                    cosang = nx * mx + ny * normal_half[rr, cc, 1] + nz * normal_half[rr, cc, 2]
                    ang = math.acos(min(1.0, abs(cosang)))
                    if ang > worst:
                        worst = ang
            out[r, c] = worst
    return out


@njit
def _gather(Z, r, c, hw, stride, px, py, pz):
    rows, cols = Z.shape
    zc = Z[r, c]
    npts = 0
    h = (hw // stride) * stride
    for dr in range(-h, h + 1, stride):
        rr = r + dr
        if rr < 0 or rr >= rows:
            continue
        for dc in range(-h, h + 1, stride):
            cc = c + dc
            if cc < 0 or cc >= cols:
                continue
            zz = Z[rr, cc]
            if not math.isfinite(zz):
                continue
            px[npts] = dc
            py[npts] = dr
            pz[npts] = zz - zc
            npts += 1
    return npts


@njit
def _median_sq(px, py, pz, npts, work, nx, ny, nz, d):
    for m in range(npts):
        r = nx * px[m] + ny * py[m] + nz * pz[m] + d
        work[m] = r * r
    return kth_smallest(work, npts, npts // 2)


@njit(parallel=True)
def lmeds_robust(Z: np.ndarray, s: float, hw: int, stride: int, cells_r: np.ndarray,
                 cells_c: np.ndarray, n_trials: int, max_draws: int, key: int,
                 scale_form: int, cutoff: float, min_points: int, g: np.ndarray,
                 refine_steps: int, full_refine: bool, normal_half: np.ndarray,
                 z_half: np.ndarray, q: int,
                 normal: np.ndarray, z_s: np.ndarray, slope: np.ndarray,
                 rough: np.ndarray, n_inliers: np.ndarray, status: np.ndarray):
    """LMedS on the listed cells over a strided sub-grid of the window.

    Candidate planes: the ``n_trials`` random triples of eq. 8 plus five least-squares
    planes that the summed-area tables give for free (the window's own and its four
    half-size quadrants'; across a slope break one quadrant lies on each face). The
    best by median squared residual on the sub-grid is refined by concentration steps
    on the sub-grid, then (``full_refine``) on the whole window. Results in place.
    """
    rows, cols = Z.shape
    K = (2 * hw + 1) ** 2
    for i in prange(cells_r.shape[0]):
        r = cells_r[i]
        c = cells_c[i]
        px = np.empty(K)
        py = np.empty(K)
        pz = np.empty(K)
        res = np.empty(K)
        work = np.empty(K)
        npts = _gather(Z, r, c, hw, stride, px, py, pz)
        for m in range(npts):
            px[m] *= s
            py[m] *= s
        if npts < min_points:
            status[r, c] = TOO_FEW_POINTS
            continue
        zc = Z[r, c]
        state = cell_stream(key, r * cols + c)
        bnx, bny, bnz, bd, best, good = lmeds_search(px, py, pz, npts, work, state, n_trials,
                                                     max_draws)
        if good == 0:
            best = math.inf
        # the window's own least-squares plane, through (0, 0, z_s - Z)
        if math.isfinite(normal[r, c, 0]):
            nx, ny, nz = normal[r, c, 0], normal[r, c, 1], normal[r, c, 2]
            d = -nz * (z_s[r, c] - zc)
            med = _median_sq(px, py, pz, npts, work, nx, ny, nz, d)
            if med < best:
                bnx, bny, bnz, bd, best = nx, ny, nz, d, med
        for dr in (-q, q):
            rr = min(max(r + dr, 0), rows - 1)
            for dc in (-q, q):
                cc = min(max(c + dc, 0), cols - 1)
                nx = normal_half[rr, cc, 0]
                if not math.isfinite(nx):
                    continue
                ny = normal_half[rr, cc, 1]
                nz = normal_half[rr, cc, 2]
                d = -(nx * (cc - c) * s + ny * (rr - r) * s + nz * (z_half[rr, cc] - zc))
                med = _median_sq(px, py, pz, npts, work, nx, ny, nz, d)
                if med < best:
                    bnx, bny, bnz, bd, best = nx, ny, nz, d, med
        if not math.isfinite(best):
            status[r, c] = DEGENERATE
            continue
        nx, ny, nz, d, n_in = refine_plane(px, py, pz, npts, res, work, bnx, bny, bnz, bd, best,
                                           n_trials, scale_form, cutoff, refine_steps)
        if full_refine and stride > 1:
            npts = _gather(Z, r, c, hw, 1, px, py, pz)
            for m in range(npts):
                px[m] *= s
                py[m] *= s
            med = _median_sq(px, py, pz, npts, work, nx, ny, nz, d)
            nx, ny, nz, d, n_in = refine_plane(px, py, pz, npts, res, work, nx, ny, nz, d, med,
                                               n_trials, scale_form, cutoff, refine_steps)
        status[r, c] = OK
        n_inliers[r, c] = n_in
        normal[r, c, 0] = nx
        normal[r, c, 1] = ny
        normal[r, c, 2] = nz
        slope[r, c] = math.acos(min(1.0, abs(nx * g[0] + ny * g[1] + nz * g[2])))
        zl = -d / nz
        z_s[r, c] = zc + zl
        rough[r, c] = abs(zl)
