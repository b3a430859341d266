"""Per-cell LMedS smooth planes (thesis section 2.3.2, eq. 5-13): the fast kernel.

The slow, obviously correct oracle is ``lunarhda.planes.reference.fit_planes_reference``;
both draw the same random triples (``core.rng``) so the tests compare them cell by
cell.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .linalg3 import smallest_eigvec_sym3
from .rng import cell_stream, distinct_triple

# status codes (one int8 per cell)
OK = 0
UNKNOWN_CENTRE = 1   # the cell itself has no elevation
TOO_FEW_POINTS = 2   # fewer than min_points known cells in the window
DEGENERATE = 3       # no triple with a non-collinear horizontal projection

SCALE_ROUSSEEUW = 0  # sigma = 1.4826 (1 + 5/(n - p)) sqrt(med r^2); inlier |r| <= k sigma
SCALE_THESIS = 1     # sigma = 1.4826 (1 + 5/(t - 3)) med r^2;      inlier r^2 <= sigma

ROUGH_CELL = 0       # eq. 13: |Z - Zs| at the cell
ROUGH_MAX = 1        # max |Z - Zs| over the footprint window

#: Smallest inlier threshold (m) of eq. 10, shared by every robust kernel and oracle:
#: residuals below 1 nm are float64 noise on exact synthetic planes, never an outlier.
MIN_THRESHOLD_M = 1e-9


@njit
def kth_smallest(a: np.ndarray, n: int, k: int) -> float:
    """k-th smallest (0-based) of ``a[:n]``, partially reordering ``a`` (Hoare select)."""
    lo = 0
    hi = n - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                t = a[i]
                a[i] = a[j]
                a[j] = t
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@njit
def lmeds_search(px, py, pz, npts, work, state, n_trials, max_draws):
    """Best of ``n_trials`` random non-degenerate triples by median squared residual.

    Returns (nx, ny, nz, d, med, good): the plane (unit normal), its median squared
    residual, and how many triples were scored (0 = no valid triple).
    """
    best_med = math.inf
    bnx = 0.0
    bny = 0.0
    bnz = 1.0
    bd = 0.0
    good = 0
    draw = np.int64(0)      # not 0: see the note on literals in core._jit
    h = npts // 2  # Rousseeuw's order statistic h = floor(n/2) + 1, 1-based
    while good < n_trials and draw < max_draws:
        ia, ib, ic = distinct_triple(state, draw, npts)
        draw += 1
        ux = px[ib] - px[ia]
        uy = py[ib] - py[ia]
        uz = pz[ib] - pz[ia]
        vx = px[ic] - px[ia]
        vy = py[ic] - py[ia]
        vz = pz[ic] - pz[ia]
        nz = ux * vy - uy * vx
        # eq. 6; a triple collinear in plan view gives a vertical plane: skip it
        if abs(nz) <= 1e-9 * math.sqrt((ux * ux + uy * uy) * (vx * vx + vy * vy)):
            continue
        nx = uy * vz - uz * vy
        ny = uz * vx - ux * vz
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        nx *= inv
        ny *= inv
        nz *= inv
        d = -(nx * px[ia] + ny * py[ia] + nz * pz[ia])
        below = 0
        for m in range(npts):
            r = nx * px[m] + ny * py[m] + nz * pz[m] + d
            work[m] = r * r  # eq. 7 with a unit normal
            if r * r < best_med:
                below += 1
        good += 1
        # the h-th order statistic beats best_med only if more than h residuals do:
        # skip the selection otherwise (same result, about half the selections)
        if below <= h:
            continue
        med = kth_smallest(work, npts, h)
        if med < best_med:
            best_med = med
            bnx, bny, bnz, bd = nx, ny, nz, d
    return bnx, bny, bnz, bd, best_med, good


@njit
def refine_plane(px, py, pz, npts, res, work, nx, ny, nz, d, med, n_trials,
                 scale_form, cutoff, refine_steps):
    """Inlier selection (eq. 9-10) and orthogonal least-squares refits from a plane.

    ``med`` is the median squared residual of the starting plane. Step 1 is eq. 10 and
    one refit; further steps rescale on the current plane (concentration steps) and stop
    when the inlier count repeats. Returns (nx, ny, nz, d, n_inliers), normal up.
    """
    h = npts // 2
    fnx, fny, fnz, fd = nx, ny, nz, d
    n_in = npts
    prev = -1
    for step in range(refine_steps):
        if step > 0:
            # concentration step: the scale of the current plane, then refit again
            for m in range(npts):
                r = fnx * px[m] + fny * py[m] + fnz * pz[m] + fd
                work[m] = r * r
            med = kth_smallest(work, npts, h)
        if scale_form == SCALE_THESIS:
            thr2 = 1.4826 * (1.0 + 5.0 / (n_trials - 3)) * med
        else:
            sigma = 1.4826 * (1.0 + 5.0 / (npts - 3)) * math.sqrt(med)
            thr2 = (cutoff * sigma) ** 2
        thr2 = max(thr2, MIN_THRESHOLD_M * MIN_THRESHOLD_M)
        # least-squares (orthogonal) refit on the inliers of eq. 10
        n_in = 0
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for m in range(npts):
            r = fnx * px[m] + fny * py[m] + fnz * pz[m] + fd
            res[m] = r * r
            if r * r <= thr2:
                n_in += 1
                sx += px[m]
                sy += py[m]
                sz += pz[m]
        if n_in < 3 or n_in == prev:
            break
        prev = n_in
        cx = sx / n_in
        cy = sy / n_in
        cz = sz / n_in
        cxx = 0.0
        cxy = 0.0
        cxz = 0.0
        cyy = 0.0
        cyz = 0.0
        czz = 0.0
        for m in range(npts):
            if res[m] <= thr2:
                dx = px[m] - cx
                dy = py[m] - cy
                dz = pz[m] - cz
                cxx += dx * dx
                cxy += dx * dy
                cxz += dx * dz
                cyy += dy * dy
                cyz += dy * dz
                czz += dz * dz
        vx, vy, vz, lam, ok = smallest_eigvec_sym3(cxx, cxy, cxz, cyy, cyz, czz)
        if not (ok and abs(vz) > 1e-12):
            break
        fnx, fny, fnz = vx, vy, vz
        fd = -(vx * cx + vy * cy + vz * cz)
    if fnz < 0.0:
        fnx, fny, fnz, fd = -fnx, -fny, -fnz, -fd
    return fnx, fny, fnz, fd, n_in




@njit
def _fit_window(px, py, pz, npts, res, work, state, n_trials, max_draws,
                scale_form, cutoff, refine_steps):
    """LMedS + least-squares refit on one window of ``npts`` local points.

    Returns (nx, ny, nz, d, n_inliers, ok) with the unit normal oriented up.
    """
    nx, ny, nz, d, med, good = lmeds_search(px, py, pz, npts, work, state, n_trials, max_draws)
    if good == 0:
        return 0.0, 0.0, 1.0, 0.0, 0, False
    nx, ny, nz, d, n_in = refine_plane(px, py, pz, npts, res, work, nx, ny, nz, d, med,
                                       n_trials, scale_form, cutoff, refine_steps)
    return nx, ny, nz, d, n_in, True


@njit(parallel=True)
def lmeds_grid(Z: np.ndarray, s: float, off_r: np.ndarray, off_c: np.ndarray,
               n_trials: int, max_draws: int, key: int, scale_form: int,
               cutoff: float, min_points: int, g: np.ndarray, rough_mode: int,
               refine_steps: int = 1, id_row0: int = 0, id_col0: int = 0, id_cols: int = -1):
    """Smooth plane, slope and roughness for every cell of a DEM.

    Parameters
    ----------
    Z : (rows, cols) float array, m
        Uniform DEM, NaN = unknown.
    s : float, m
        Cell size (GSD).
    off_r, off_c : (K,) int arrays
        Row and column offsets of the footprint window.
    n_trials : int
        Non-degenerate random triples per cell (eq. 8's ``t``).
    max_draws : int
        Cap on triples drawn per cell, degenerate ones included.
    key : int
        32-bit key of the counter-based draws (``core.rng``).
    scale_form : int
        ``SCALE_ROUSSEEUW`` or ``SCALE_THESIS`` (eq. 9-10).
    cutoff : float
        Inlier cut-off in robust standard deviations (Rousseeuw form only).
    min_points : int
        Fewest known cells (>= 4) for a fit.
    g : (3,) float array
        Unit gravity vector ``n_g`` of eq. 12.
    rough_mode : int
        ``ROUGH_CELL`` (eq. 13) or ``ROUGH_MAX``.
    refine_steps : int
        Inlier selection + least-squares refits: 1 is the thesis's single refit; more
        are concentration steps that stop when the inlier count repeats.
    id_row0, id_col0, id_cols : int
        Where this array lies in the map (a tile with its margin): a cell's random
        stream is keyed by its index in the map, ``(r + id_row0) * id_cols + c +
        id_col0``, so a tile draws the triples the whole map would. Default: the array
        is the map.

    Returns
    -------
    normal : (rows, cols, 3) float array, unit, z >= 0
    z_smooth : (rows, cols) float array, m (eq. 11 at the cell centre)
    slope : (rows, cols) float array, rad (eq. 12)
    roughness : (rows, cols) float array, m
    n_points, n_inliers : (rows, cols) int32 arrays
    status : (rows, cols) int8 array
    """
    rows, cols = Z.shape
    map_cols = cols if id_cols < 0 else id_cols
    K = off_r.shape[0]
    normal = np.full((rows, cols, 3), math.nan)
    z_smooth = np.full((rows, cols), math.nan)
    slope = np.full((rows, cols), math.nan)
    rough = np.full((rows, cols), math.nan)
    n_points = np.zeros((rows, cols), dtype=np.int32)
    n_inliers = np.zeros((rows, cols), dtype=np.int32)
    status = np.zeros((rows, cols), dtype=np.int8)
    for r in prange(rows):
        px = np.empty(K)
        py = np.empty(K)
        pz = np.empty(K)
        res = np.empty(K)
        work = np.empty(K)
        for c in range(cols):
            zc = Z[r, c]
            if not math.isfinite(zc):
                status[r, c] = UNKNOWN_CENTRE
                continue
            npts = np.int64(0)      # not 0: see the note on literals in core._jit
            for m in range(K):
                rr = r + off_r[m]
                cc = c + off_c[m]
                if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
                    continue
                zz = Z[rr, cc]
                if not math.isfinite(zz):
                    continue
                px[npts] = off_c[m] * s
                py[npts] = off_r[m] * s
                pz[npts] = zz - zc
                npts += 1
            n_points[r, c] = npts
            if npts < min_points:
                status[r, c] = TOO_FEW_POINTS
                continue
            state = cell_stream(key, (r + id_row0) * map_cols + c + id_col0)
            nx, ny, nz, d, n_in, ok = _fit_window(px, py, pz, npts, res, work, state,
                                                   n_trials, max_draws, scale_form, cutoff,
                                                   refine_steps)
            if not ok:
                status[r, c] = DEGENERATE
                continue
            n_inliers[r, c] = n_in
            normal[r, c, 0] = nx
            normal[r, c, 1] = ny
            normal[r, c, 2] = nz
            cosang = abs(nx * g[0] + ny * g[1] + nz * g[2])
            slope[r, c] = math.acos(min(1.0, cosang))
            zloc = -d / nz  # eq. 11 at x = y = 0 (the cell centre)
            z_smooth[r, c] = zc + zloc
            if rough_mode == ROUGH_MAX:
                worst = 0.0
                for m in range(npts):
                    dev = abs(pz[m] + (nx * px[m] + ny * py[m] + d) / nz)
                    if dev > worst:
                        worst = dev
                rough[r, c] = worst
            else:
                rough[r, c] = abs(zloc)
    return normal, z_smooth, slope, rough, n_points, n_inliers, status
