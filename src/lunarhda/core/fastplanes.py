"""Full-resolution smooth planes: O(1) least-squares planes, robust fits where needed.

1. ``box_planes``: for every cell, the orthogonal least-squares plane of its
   ``(2 hw + 1)^2`` window from the point moments (count, x, y, z and their products),
   summed by sliding windows (one row enters and one leaves the column sums per step,
   then a prefix sum along the row), so the cost per cell does not grow with the
   footprint and no map-sized table is stored. It returns the plane, its RMS orthogonal
   residual, and the cell's deviation from its own plane.
2. ``box_outliers``: the same sums with a vertical least-squares fit, returning only
   the cells that stick out of their own window's plane (rocks, holes). The caller
   (``planes.fit_planes_fast``) leaves them out of the sums (``exclude``) and repeats.
3. ``quadrant_disagreement`` compares every window's plane with its four half-size
   quadrant planes to find windows that are not one plane (slope breaks, crater walls).
   Those get a robust fit: ``core.consensus`` (default), or ``lmeds_robust`` here, LMedS
   as in ``core.lmeds`` scored on a strided sub-grid of the window with the
   least-squares planes as extra candidates, then refined on the whole window.
   ``concentrate`` runs further concentration steps from any starting planes.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .linalg3 import plane_eigvec_sym3
from .lmeds import (DEGENERATE, OK, TOO_FEW_POINTS, UNKNOWN_CENTRE, kth_smallest,
                    lmeds_search, refine_plane)
from .rng import cell_stream


# rows per parallel chunk: each chunk first sums a window of rows (about a tenth of its
# work at a 51-row window); small maps still get a few chunks per thread
CHUNK_ROWS = 32


@njit
def _add_row(Z, exclude, r, z_ref, sign, V):
    """Add (sign = 1) or remove (-1) row ``r``'s point moments to the column sums V."""
    cols = Z.shape[1]
    y = float(r)
    for c in range(cols):
        z = Z[r, c]
        if not math.isfinite(z):
            continue
        V[c, 10] += sign
        if exclude[r, c]:
            continue
        z = z - z_ref
        x = float(c)
        V[c, 0] += sign
        V[c, 1] += sign * x
        V[c, 2] += sign * y
        V[c, 3] += sign * z
        V[c, 4] += sign * x * x
        V[c, 5] += sign * x * y
        V[c, 6] += sign * y * y
        V[c, 7] += sign * x * z
        V[c, 8] += sign * y * z
        V[c, 9] += sign * z * z


@njit
def _box_chunk(Z, s, hw, min_points, g, exclude, z_ref, r_start, r_end, full, extras, cutoff,
               floor, normal, z_s, slope, dev, rms, n_known, n_used, status, new_exclude):
    """Rows ``[r_start, r_end)`` of ``box_planes`` / ``box_outliers``.

    Sliding window sums: ``V`` holds, per column, the moments of the rows inside the
    current window (one row enters and one leaves per step), and a prefix sum along
    the row gives each window's moments. Everything lives in two rows of memory, so
    the pass streams ``Z`` instead of reading a map-sized table.
    """
    rows, cols = Z.shape
    V = np.zeros((cols, 11))
    P = np.zeros((cols + 1, 11))
    for rr in range(max(0, r_start - hw), min(rows, r_start + hw + 1)):
        _add_row(Z, exclude, rr, z_ref, 1.0, V)
    for r in range(r_start, r_end):
        if r > r_start:
            if r + hw < rows:
                _add_row(Z, exclude, r + hw, z_ref, 1.0, V)
            if r - hw - 1 >= 0:
                _add_row(Z, exclude, r - hw - 1, z_ref, -1.0, V)
        for c in range(cols):
            for k in range(11):
                P[c + 1, k] = P[c, k] + V[c, k]
        if full:
            # the outputs are allocated empty: each chunk fills its own rows (in parallel)
            for c in range(cols):
                normal[r, c, 0] = math.nan
                normal[r, c, 1] = math.nan
                normal[r, c, 2] = math.nan
                z_s[r, c] = math.nan
                slope[r, c] = math.nan
                dev[r, c] = math.nan
                rms[r, c] = math.nan
                n_known[r, c] = 0
                n_used[r, c] = 0
                status[r, c] = OK
        for c in range(cols):
            if not math.isfinite(Z[r, c]):
                if full:
                    status[r, c] = UNKNOWN_CENTRE
                continue
            c0 = max(0, c - hw)
            c1 = min(cols, c + hw + 1)
            nk = P[c1, 10] - P[c0, 10]
            n = P[c1, 0] - P[c0, 0]
            if full:
                n_known[r, c] = int(nk + 0.5)
                n_used[r, c] = int(n + 0.5)
            if nk < min_points or n < 3:
                if full:
                    status[r, c] = TOO_FEW_POINTS
                continue
            inv_n = 1.0 / n
            mx = (P[c1, 1] - P[c0, 1]) * inv_n
            my = (P[c1, 2] - P[c0, 2]) * inv_n
            mz = (P[c1, 3] - P[c0, 3]) * inv_n
            sxx = (P[c1, 4] - P[c0, 4]) * inv_n - mx * mx
            sxy = (P[c1, 5] - P[c0, 5]) * inv_n - mx * my
            syy = (P[c1, 6] - P[c0, 6]) * inv_n - my * my
            sxz = (P[c1, 7] - P[c0, 7]) * inv_n - mx * mz
            syz = (P[c1, 8] - P[c0, 8]) * inv_n - my * mz
            szz = (P[c1, 9] - P[c0, 9]) * inv_n - mz * mz
            if not full:
                # outlier rounds: the vertical least-squares plane (a 2 x 2 solve; a
                # detector needs no eigen-solver) and eq. 10's rule with the cell's own
                # window as the sample: deviation against cutoff x the window's RMS
                # residual, with Rousseeuw's small-sample factor
                det = sxx * syy - sxy * sxy
                if not det > 1e-12 * (sxx + syy) ** 2:
                    continue
                a = (sxz * syy - syz * sxy) / det
                b = (syz * sxx - sxz * sxy) / det
                rm = math.sqrt(max(szz - a * sxz - b * syz, 0.0))
                dv = abs(Z[r, c] - z_ref - (mz + a * (c - mx) + b * (r - my)))
                thr = max(cutoff * (1.0 + 5.0 / max(n - 3.0, 1.0)) * rm, floor)
                new_exclude[r, c] = dv > thr
                continue
            vx, vy, vz, lam, ok = plane_eigvec_sym3(sxx * s * s, sxy * s * s, sxz * s,
                                                    syy * s * s, syz * s, szz)
            if not ok or abs(vz) <= 1e-12:
                status[r, c] = DEGENERATE
                continue
            if vz < 0:
                vx, vy, vz = -vx, -vy, -vz
            zl = mz - (vx * (c - mx) * s + vy * (r - my) * s) / vz
            normal[r, c, 0] = vx
            normal[r, c, 1] = vy
            normal[r, c, 2] = vz
            z_s[r, c] = zl + z_ref
            if extras:
                slope[r, c] = math.acos(min(1.0, abs(vx * g[0] + vy * g[1] + vz * g[2])))
                dev[r, c] = abs(Z[r, c] - z_ref - zl)
                rms[r, c] = math.sqrt(max(lam, 0.0))


@njit(parallel=True)
def box_planes(Z: np.ndarray, s: float, hw: int, min_points: int, g: np.ndarray,
               exclude: np.ndarray, z_ref: float, extras: bool = True):
    """Orthogonal least-squares plane of every window (clipped at the map edge).

    Cells marked in ``exclude`` (outliers) take no part in any window's fit, but get
    a plane, slope and deviation of their own like every other cell. The window sums
    slide along the rows (``_box_chunk``), one chunk of rows per thread.

    Returns
    -------
    normal : (rows, cols, 3); z_smooth : (rows, cols), m; slope : rad;
    dev : (rows, cols), m, ``|Z - Z_s|`` at the cell (eq. 13 for the LS plane);
    rms : (rows, cols), m, RMS orthogonal residual of the window;
    n_known : int32, known cells in the window; n_used : int32, those not excluded;
    status : int8 (``TOO_FEW_POINTS`` when fewer than ``min_points`` are known)

    ``z_ref`` (m) is subtracted from every height for conditioning (the mean height
    is a good choice); without ``extras`` slope, dev and rms stay NaN.
    """
    rows, cols = Z.shape
    normal = np.empty((rows, cols, 3))
    z_s = np.empty((rows, cols))
    slope = np.empty((rows, cols))
    dev = np.empty((rows, cols))
    rms = np.empty((rows, cols))
    n_known = np.empty((rows, cols), np.int32)
    n_used = np.empty((rows, cols), np.int32)
    status = np.empty((rows, cols), np.int8)
    dummy = np.zeros((1, 1), np.bool_)
    nch = (rows + CHUNK_ROWS - 1) // CHUNK_ROWS
    for k in prange(nch):
        _box_chunk(Z, s, hw, min_points, g, exclude, z_ref, k * rows // nch,
                   (k + 1) * rows // nch, True, extras, 0.0, 0.0, normal, z_s, slope, dev, rms,
                   n_known, n_used, status, dummy)
    return normal, z_s, slope, dev, rms, n_known, n_used, status


@njit(parallel=True)
def box_outliers(Z: np.ndarray, s: float, hw: int, min_points: int, exclude: np.ndarray,
                 cutoff: float, floor: float, z_ref: float) -> np.ndarray:
    """Cells that stick out of their own window's plane, fitted without ``exclude``.

    The plane is the window's vertical least-squares plane (a detector; the planes
    that are reported are orthogonal fits). A cell is an outlier when its vertical
    deviation exceeds ``max(cutoff (1 + 5/(n - 3)) rms, floor)``, ``rms`` the window's
    RMS vertical residual (eq. 10's rule with the window's own scale; the ratio of
    the two is nearly what it is orthogonally, both scaling by the slope's cosine).
    Only the mask is written: the rounds of ``planes.fit_planes_fast`` need nothing
    else.
    """
    rows, cols = Z.shape
    out = np.zeros((rows, cols), np.bool_)
    f2 = np.zeros((1, 1))
    f3 = np.zeros((1, 1, 3))
    i4 = np.zeros((1, 1), np.int32)
    i1 = np.zeros((1, 1), np.int8)
    g = np.zeros(3)
    nch = (rows + CHUNK_ROWS - 1) // CHUNK_ROWS
    for k in prange(nch):
        _box_chunk(Z, s, hw, min_points, g, exclude, z_ref, k * rows // nch,
                   (k + 1) * rows // nch, False, False, cutoff, floor, f3, f2, f2, f2, f2, i4, i4,
                   i1, out)
    return out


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
            worst = 1.0   # the smallest |cos| of the angles, then one acos
            for dr in (-q, q):
                rr = min(max(r + dr, 0), rows - 1)
                for dc in (-q, q):
                    cc = min(max(c + dc, 0), cols - 1)
                    mx = normal_half[rr, cc, 0]
                    if not math.isfinite(mx):
                        continue
                    cosang = abs(nx * mx + ny * normal_half[rr, cc, 1] + nz * normal_half[rr, cc, 2])
                    if cosang < worst:
                        worst = cosang
            out[r, c] = math.acos(min(1.0, worst))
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
def _gather_m(Z, r, c, hw, stride, s, px, py, pz):
    """``_gather`` with the horizontal offsets in metres."""
    npts = _gather(Z, r, c, hw, stride, px, py, pz)
    for m in range(npts):
        px[m] *= s
        py[m] *= s
    return npts


@njit
def _store_plane(r, c, nx, ny, nz, d, zc, n_in, g, normal, z_s, slope, rough, n_inliers):
    """Write a window's plane ``n . p + d = 0`` (local frame around height ``zc``)."""
    n_inliers[r, c] = n_in
    normal[r, c, 0] = nx
    normal[r, c, 1] = ny
    normal[r, c, 2] = nz
    slope[r, c] = math.acos(min(1.0, abs(nx * g[0] + ny * g[1] + nz * g[2])))
    zl = -d / nz
    z_s[r, c] = zc + zl
    rough[r, c] = abs(zl)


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
        npts = _gather_m(Z, r, c, hw, stride, s, px, py, pz)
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
            npts = _gather_m(Z, r, c, hw, 1, s, px, py, pz)
            med = _median_sq(px, py, pz, npts, work, nx, ny, nz, d)
            nx, ny, nz, d, n_in = refine_plane(px, py, pz, npts, res, work, nx, ny, nz, d, med,
                                               n_trials, scale_form, cutoff, refine_steps)
        status[r, c] = OK
        _store_plane(r, c, nx, ny, nz, d, zc, n_in, g, normal, z_s, slope, rough, n_inliers)


@njit(parallel=True)
def concentrate(Z: np.ndarray, s: float, hw: int, stride: int, cells_r: np.ndarray,
                cells_c: np.ndarray, n_trials: int, scale_form: int, cutoff: float,
                steps: int, full_refine: bool, g: np.ndarray,
                normal: np.ndarray, z_s: np.ndarray, slope: np.ndarray,
                rough: np.ndarray, n_inliers: np.ndarray):
    """Concentration steps from each listed cell's current plane (in place).

    ``steps`` rounds of (rescale on the current plane, reselect the inliers of eq. 10,
    refit) on a strided sub-grid of the window, then (``full_refine``) ``steps`` more
    on the whole window; each stops early when the inlier count repeats.
    """
    K = (2 * hw + 1) ** 2
    for i in prange(cells_r.shape[0]):
        r = cells_r[i]
        c = cells_c[i]
        nx = normal[r, c, 0]
        if not math.isfinite(nx):
            continue
        ny = normal[r, c, 1]
        nz = normal[r, c, 2]
        zc = Z[r, c]
        # the plane through (0, 0, z_s - Z) in the window's local frame
        d = -nz * (z_s[r, c] - zc)
        px = np.empty(K)
        py = np.empty(K)
        pz = np.empty(K)
        res = np.empty(K)
        work = np.empty(K)
        n_in = n_inliers[r, c]
        for k in range(2 if full_refine and stride > 1 else 1):
            st = stride if k == 0 else 1
            npts = _gather_m(Z, r, c, hw, st, s, px, py, pz)
            if npts < 4:
                break
            med = _median_sq(px, py, pz, npts, work, nx, ny, nz, d)
            nx, ny, nz, d, n_in = refine_plane(px, py, pz, npts, res, work, nx, ny, nz, d, med,
                                               n_trials, scale_form, cutoff, steps)
        _store_plane(r, c, nx, ny, nz, d, zc, n_in, g, normal, z_s, slope, rough, n_inliers)
