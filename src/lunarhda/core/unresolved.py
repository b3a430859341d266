"""Kernels of ``lunarhda.unresolved``: planted-rock detectability and the local posterior.

``bucket_points`` sorts returns by grid cell (CSR); ``planted_detection`` plants virtual
rocks in the sampling the cloud actually has and asks whether the rock map would flag
them; ``local_posterior`` evaluates the Poisson-Gamma posterior of every cell.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange
from .psafe import phi_cdf


@njit
def bucket_points(x: np.ndarray, y: np.ndarray, x0: float, y0: float, s: float, rows: int, cols: int):
    """Return indices sorted by the cell that holds them (``floor`` of the grid position)
    and each cell's start in that order, ``(order, start)`` with ``start`` of length
    ``rows * cols + 1``. Returns off the grid are left out."""
    n = x.shape[0]
    cell = np.empty(n, np.int64)
    count = np.zeros(rows * cols + 1, np.int64)
    for i in range(n):
        c = int(math.floor((x[i] - x0) / s))
        r = int(math.floor((y[i] - y0) / s))
        if 0 <= r < rows and 0 <= c < cols:
            cell[i] = r * cols + c
            count[cell[i] + 1] += 1
        else:
            cell[i] = -1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    order = np.empty(start[-1], np.int64)
    for i in range(n):
        if cell[i] >= 0:
            order[fill[cell[i]]] = i
            fill[cell[i]] += 1
    return order, start


@njit(parallel=True)
def planted_detection(px, py, order, start, W, node_sigma, thr, x0, y0, s, diameters, aspect, ratio,
                      block, positions, out):
    """P(the map sees a planted rock) per block of cells and per diameter.

    Seen: flagged by the rock map (then counted as a detection, and the designation and
    ``P_unresolved``'s detected-rock factor account for it). A rock the grid resolves but
    does not flag is not seen: its resolved height is below the rock map's threshold,
    which is never above the roughness tolerance, and the geometric factor judges only
    that height (a 0.35 m rock resolved to 0.28 m passes a 0.3 m tolerance).

    A half-ellipsoid rock (height ``aspect D``, horizontal axes ``a = D / (2 sqrt(ratio))``
    and ``ratio a``: the area of a disc of diameter ``D``) is planted at ``positions x
    positions`` stratified points of each ``block x block`` block of cells (shifted per
    block by a low-discrepancy offset), each plant turned by another multiple of
    ``pi / positions^2``; each return under it rises by
    ``H sqrt(1 - (u / a)^2 - (v / b)^2)``; through the eq. 3 tent weights
    the nodes rise by ``sum_i w_ik h_i / W_k``; node ``k`` is flagged with probability
    ``1 - Phi((thr_k - rise_k) / sigma_k)`` and the rock with one minus the product of
    the nodes' misses. ``out[d, br, bc]`` is the mean over the block's plants (NaN where
    the block has no known node).

    Parameters
    ----------
    px, py : (N,) float arrays, m
        Return positions.
    order, start : from ``bucket_points``
    W : (rows, cols) float array
        The regrid's sum of weights (0 = unknown).
    node_sigma : (rows, cols) float array, m
        Each node's measurement sigma (inf unknown).
    thr : (rows, cols) float array, m
        The rock map's threshold per node.
    diameters : (ND,) float array, m
    out : (ND, ceil(rows / block), ceil(cols / block)) float array
    """
    rows, cols = W.shape
    nbr, nbc = out.shape[1], out.shape[2]
    ND = diameters.shape[0]
    for bb in prange(nbr * nbc):
        br = bb // nbc
        bc = bb % nbc
        r0 = br * block
        c0 = bc * block
        known = False
        for r in range(r0, min(r0 + block, rows)):
            for c in range(c0, min(c0 + block, cols)):
                if W[r, c] > 0.0:
                    known = True
        if not known:
            for d in range(ND):
                out[d, br, bc] = math.nan
            continue
        amax = 0.5 * diameters[ND - 1] / math.sqrt(ratio)
        Rmax = int(math.ceil(amax / s)) + 2
        rise = np.zeros((2 * Rmax + 2, 2 * Rmax + 2))
        sure = 0
        for d in range(ND):
            if sure >= 2:
                # larger rocks are not harder to see: two diameters in a row flagged with
                # certainty settle the rest
                out[d, br, bc] = 1.0
                continue
            a = 0.5 * diameters[d] / math.sqrt(ratio)
            bax = ratio * a
            H = aspect * diameters[d]
            R = int(math.ceil(a / s)) + 2
            side = 2 * R + 2
            acc = 0.0
            npl = 0
            # stratified plants, shifted per block by a low-discrepancy offset so that no
            # scan lattice keeps one phase to them
            ou = (0.6180339887498949 * (bb + 1)) % 1.0
            ov = (0.7548776662466927 * (bb + 1)) % 1.0
            for iu in range(positions):
                for iv in range(positions):
                    th = math.pi * (iu * positions + iv) / (positions * positions)
                    ct = math.cos(th)
                    st = math.sin(th)
                    X = x0 + (c0 + ((iu + ou) / positions) * block) * s
                    Y = y0 + (r0 + ((iv + ov) / positions) * block) * s
                    cr = int(math.floor((Y - y0) / s))
                    cc = int(math.floor((X - x0) / s))
                    if cr >= rows or cc >= cols:
                        continue
                    for lr in range(side):
                        for lc in range(side):
                            rise[lr, lc] = 0.0
                    for rr in range(max(0, cr - R), min(rows, cr + R + 1)):
                        for c2 in range(max(0, cc - R), min(cols, cc + R + 1)):
                            cell = rr * cols + c2
                            for t in range(start[cell], start[cell + 1]):
                                i = order[t]
                                dx = px[i] - X
                                dy = py[i] - Y
                                u_ = dx * ct + dy * st
                                v_ = -dx * st + dy * ct
                                q = 1.0 - (u_ * u_) / (a * a) - (v_ * v_) / (bax * bax)
                                if q <= 0.0:
                                    continue
                                h = H * math.sqrt(q)
                                fc = (px[i] - x0) / s
                                fr = (py[i] - y0) / s
                                ic = int(math.floor(fc))
                                ir = int(math.floor(fr))
                                u = fc - ic
                                v = fr - ir
                                for k in range(4):
                                    kr = ir + (k // 2)
                                    kc = ic + (k % 2)
                                    wk = (v if k // 2 else 1.0 - v) * (u if k % 2 else 1.0 - u)
                                    lr = kr - cr + R
                                    lc = kc - cc + R
                                    if 0 <= lr < side and 0 <= lc < side:
                                        rise[lr, lc] += wk * h
                    miss = 1.0
                    for lr in range(side):
                        for lc in range(side):
                            if rise[lr, lc] <= 0.0:
                                continue
                            kr = lr - R + cr
                            kc = lc - R + cc
                            if kr < 0 or kc < 0 or kr >= rows or kc >= cols or W[kr, kc] <= 0.0:
                                continue
                            g = rise[lr, lc] / W[kr, kc]
                            sg = node_sigma[kr, kc]
                            t_ = thr[kr, kc]
                            if not math.isfinite(t_):
                                continue
                            if sg > 0.0 and math.isfinite(sg):
                                miss *= phi_cdf((t_ - g) / sg)
                            elif g > t_:
                                miss = 0.0
                    acc += 1.0 - miss
                    npl += 1
            pd = acc / npl if npl else math.nan
            out[d, br, bc] = pd
            sure = sure + 1 if pd >= 0.9995 else 0


@njit
def _logadd(a: float, b: float) -> float:
    if a == -math.inf:
        return b
    if b == -math.inf:
        return a
    return max(a, b) + math.log1p(math.exp(-abs(a - b)))


@njit
def log_false_alarms(m: int, n_neg: int, a_c: float) -> float:
    """``log`` of the false-alarm term for ``m`` positive false alarms in a window, up to a
    constant of the window: the false-alarm mean ``c`` is Gamma(``a_c``, 1) a priori
    (mean ``a_c``, the map's rate over the window) and the window's own ``n_neg``
    negative detections are Poisson(c) too::

        int Pois(m; c) Pois(n_neg; c) Gamma(c; a_c, 1) dc
            ~ Gamma(m + n_neg + a_c) / (m! 3^m)
    """
    return math.lgamma(m + n_neg + a_c) - math.lgamma(m + 1.0) - m * math.log(3.0)


@njit(parallel=True)
def local_posterior(N, N_neg, a_c, e_rock, p_det, lw, dens, Aot, o_idx, t_idx, breaks, mu_ref, mu0, alpha, pi0,
                    n_under, lgam_a, quantile, log_prior, cut, ok, p_out, pu_out):
    """The posterior of every cell (``lunarhda.unresolved`` docstring; ``local_posterior_reference``
    is the plain-Python oracle).

    Parameters
    ----------
    N, N_neg : (rows, cols) int arrays
        Positive and negative detections in the window.
    a_c : (rows, cols) float array
        The map's false-alarm rate times the window's known area (the prior mean of the
        window's false alarms).
    e_rock : (rows, cols) float array, m^2
        Rock exposure of the window (known area weighted by detectability relative to the
        reference curve).
    p_det : (ND, rows, cols) float array
        The site's own detection curve.
    lw : (K,) float array
        Log posterior weights of the abundance grid (the map's count).
    dens : (K, ND) float array
        GR density times the diameter step, rocks per m^2.
    Aot : (O, T, ND) float array, m^2
        Critical areas.
    o_idx, t_idx : (rows, cols) int arrays
        Orientation and tilt level of each cell.
    breaks : (ND,) bool array
        Diameters whose rock breaks a rule.
    mu_ref : (K,) float array
        Detections per m^2 at the reference detectability.
    mu0 : float
        False alarms per m^2 (the share of detections that are not rocks).
    alpha, pi0 : float
        The field's clustering and rock-free share.
    n_under : (rows, cols) int array
        Detections under the site.
    lgam_a : (J,) float array
        ``lgamma(alpha + j) - lgamma(alpha) - lgamma(j + 1)``.
    quantile : float
        In (0, 1): the cell's P is this quantile of the populations' own P under their
        posterior weights (a credible lower bound); 0 or less: the posterior mean.
    log_prior : (K,) float array
        Log prior shares of the grid (``cut`` > 0).
    cut : float
        > 0 (with ``quantile`` > 0): instead of the quantile, the smallest own P of the
        populations whose log-likelihood (``log weight - log_prior``) is within ``cut`` of
        the largest (``RockModel.bound="plausible"``).
    ok : (rows, cols) bool array
        Cells to evaluate (others 0).
    p_out, pu_out : (rows, cols) float arrays, written
        P_unresolved and its undetected part.
    """
    rows, cols = N.shape
    K = lw.shape[0]
    ND = dens.shape[1]
    J = lgam_a.shape[0]
    la = alpha * math.log(alpha)
    lpi = math.log(pi0) if pi0 > 0.0 else -math.inf
    l1 = math.log1p(-min(pi0, 1.0 - 1e-15))
    for r in prange(rows):
        dens_l = np.empty(K)
        num_l = np.empty(K)
        qk = np.empty(K)
        for c in range(cols):
            if not ok[r, c]:
                p_out[r, c] = 0.0
                pu_out[r, c] = 0.0
                continue
            n = min(N[r, c], J - 1)
            nn = N_neg[r, c]
            ac = a_c[r, c] + 1e-3
            o = o_idx[r, c]
            t = t_idx[r, c]
            clear = log_false_alarms(n, nn, ac)
            mden = -math.inf
            for k in range(K):
                E = 0.0
                mu_site = 0.0
                mu_break = 0.0
                for d in range(ND):
                    pd = p_det[d, r, c]
                    if not math.isfinite(pd):
                        pd = 0.0
                    E += dens[k, d] * (1.0 - pd) * Aot[o, t, d]
                    mu_site += dens[k, d] * pd
                    if breaks[d]:
                        mu_break += dens[k, d] * pd
                b = e_rock[r, c] * mu_ref[k]
                lb = math.log(b) if b > 0.0 else -math.inf
                lden_f = -math.inf
                lnum_f = -math.inf
                for j in range(n + 1):
                    if j > 0 and not b > 0.0:
                        break
                    jl = 0.0 if j == 0 else j * lb
                    base = log_false_alarms(n - j, nn, ac) + lgam_a[j] + la + jl
                    lden_f = _logadd(lden_f, base - (alpha + j) * math.log(alpha + b))
                    lnum_f = _logadd(lnum_f, base - (alpha + j) * math.log(alpha + b + E))
                dens_l[k] = _logadd(lpi + clear, l1 + lden_f) + lw[k]
                num_l[k] = _logadd(lpi + clear, l1 + lnum_f) + lw[k]
                qk[k] = mu_break / (mu_site + mu0) if mu_site + mu0 > 0.0 else 0.0
                mden = max(mden, dens_l[k])
            if mden == -math.inf:
                p_out[r, c] = 0.0
                pu_out[r, c] = 0.0
                continue
            sd = 0.0
            sn = 0.0
            sq = 0.0
            for k in range(K):
                wd = math.exp(dens_l[k] - mden)
                sd += wd
                sq += wd * qk[k]
                sn += math.exp(num_l[k] - mden)
            pu = min(sn / sd, 1.0)
            nu = min(n_under[r, c], 50)
            if quantile > 0.0:
                # each population's own P (flagged rocks under the site included), then the
                # weighted quantile
                pk = np.empty(K)
                wk = np.empty(K)
                for k in range(K):
                    wk[k] = math.exp(dens_l[k] - mden) / sd
                    pk[k] = min(math.exp(num_l[k] - dens_l[k]), 1.0) * (1.0 - qk[k]) ** nu
                if cut > 0.0:
                    lmax = -math.inf
                    for k in range(K):
                        lmax = max(lmax, dens_l[k] - log_prior[k])
                    pq = 1.0
                    for k in range(K):
                        if dens_l[k] - log_prior[k] >= lmax - cut:
                            pq = min(pq, pk[k])
                else:
                    order = np.argsort(pk)
                    acc = 0.0
                    pq = pk[order[K - 1]]
                    for i in range(K):
                        acc += wk[order[i]]
                        if acc >= quantile:
                            pq = pk[order[i]]
                            break
                pu_out[r, c] = pu
                p_out[r, c] = min(pq, pu * (1.0 - sq / sd) ** nu)
            else:
                pu_out[r, c] = pu
                p_out[r, c] = pu * (1.0 - sq / sd) ** nu


@njit
def _smallest_breaking(d: float, lo: float) -> float:
    """The least rock diameter that breaks a rule at distance ``d`` from its region, for a
    rule whose rocks must exceed diameter ``lo`` (height / aspect): ``sqrt(4 d^2 + lo^2)``,
    strictly above ``lo`` when ``d`` is 0 (``unresolved._critical_areas_cached``)."""
    if d > 0.0:
        return math.sqrt(4.0 * d * d + lo * lo)
    return lo * (1.0 + 1e-15) + 1e-300


@njit(parallel=True)
def critical_counts(u: np.ndarray, footprint_half_m: float, footprint_disk: bool, body_radius_m: float,
                    pads: np.ndarray, pad_radius_m: float, lo_fp: float, lo_body: float, lo_pad: np.ndarray,
                    D: np.ndarray) -> np.ndarray:
    """Cells of the raster ``u x u`` (m) where a rock of each diameter of ``D`` breaks a rule:
    its smallest breaking diameter (``_smallest_breaking``) over the footprint, the body and
    the pads of each orientation and tilt level, binned on ``D`` and accumulated.

    Distances to the regions are exact (a square or disc footprint, the body disc, the pad
    discs), not a raster's distance transform.

    Parameters
    ----------
    u : (G,) float array, m
    pads : (O, legs, 2) float array, m
    lo_fp, lo_body : float, m
        Height over aspect of the roughness and clearance rules.
    lo_pad : (L,) float array, m
        The pad rule's, per tilt level.
    D : (K,) float array, m, increasing

    Returns
    -------
    (O, L, K) int64 array: cells breaking a rule for a rock of ``D[k]``
    """
    O = pads.shape[0]
    legs = pads.shape[1]
    L = lo_pad.shape[0]
    K = D.shape[0]
    G = u.shape[0]
    out = np.zeros((O, L, K), dtype=np.int64)
    for oi in prange(O):
        cnt = np.zeros((L, K + 1), dtype=np.int64)
        for iy in range(G):
            y = u[iy]
            for ix in range(G):
                x = u[ix]
                if footprint_disk:
                    d_fp = max(math.sqrt(x * x + y * y) - footprint_half_m, 0.0)
                else:
                    ex = max(abs(x) - footprint_half_m, 0.0)
                    ey = max(abs(y) - footprint_half_m, 0.0)
                    d_fp = math.sqrt(ex * ex + ey * ey)
                d_b = max(math.sqrt(x * x + y * y) - body_radius_m, 0.0)
                k_fix = min(_smallest_breaking(d_fp, lo_fp), _smallest_breaking(d_b, lo_body))
                d_p = np.inf
                for g in range(legs):
                    dx = x - pads[oi, g, 0]
                    dy = y - pads[oi, g, 1]
                    d_p = min(d_p, max(math.sqrt(dx * dx + dy * dy) - pad_radius_m, 0.0))
                for li in range(L):
                    k = min(k_fix, _smallest_breaking(d_p, lo_pad[li]))
                    b = np.searchsorted(D, k)          # the first diameter at least k
                    cnt[li, b] += 1
        for li in range(L):
            acc = 0
            for b in range(K):
                acc += cnt[li, b]
                out[oi, li, b] = acc
    return out
