"""Kernels of the lander touchdown rule and its probability (``lunarhda.psafe``).

SI units: lengths and heights in m, slopes as gradients (m/m). The public layer builds
the rasterised geometry (``lunarhda.psafe.LanderGeometry``) and calls, in order:
``footpad_max`` (one map for every orientation), ``box_max`` (tile maxima of the DEM and
of sigma), ``count_in_disc`` (unknown nodes under the body), ``lander_psafe`` (every cell
and orientation) and, when the clearance map is asked for, ``lander_clearance``.

Speed comes from three things: the pad contact heights are one max filter shared by all
orientations, read at fixed offsets; the body's highest point above a resting plane is
bounded from tile maxima (``max over a box of (z - plane) <= box max - min over the box
of the plane``), first for the whole body, then tile by tile, so only tiles that can
matter are visited node by node; the exact clearance (a branch and bound on the same
bounds) is computed only for the orientation reported, and only when asked.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, prange

__all__ = ["footpad_max", "box_max", "box_max_coarse", "disc_max", "count_in_disc", "lander_psafe", "norm_moments", "phi_cdf",
           "joint_probability"]

P_EPS = 1e-4   # the analytic model's P is evaluated to about this accuracy (see lander_psafe)
_Z_EPS = 3.719016485455709   # Phi(-_Z_EPS) = P_EPS
_LOG_TINY = -13.815510557964274  # log(1e-6): a P_clear below this counts as 0
_SQRT1_2 = 0.7071067811865476
_Z_ONE = 8.3   # 1 - Phi(8.3) = 5e-17: Phi(x) == 1.0 in double precision beyond it
_INV_SQRT2PI = 0.3989422804014327


@njit
def phi_cdf(x: float) -> float:
    """Standard normal CDF."""
    return 0.5 * math.erfc(-x * _SQRT1_2)


@njit
def _phi_pdf(x: float) -> float:
    return _INV_SQRT2PI * math.exp(-0.5 * x * x)


@njit
def norm_moments(mx: float, my: float, sxx: float, sxy: float, syy: float):
    """Gaussian approximation of ``|g|`` for a 2-D Gaussian gradient ``g ~ N(m, S)``.

    Along the mean direction ``u`` the norm varies with ``g``'s radial part; the
    perpendicular part only lengthens it: mean ``sqrt(|m|^2 + u_perp^T S u_perp)``,
    sd ``sqrt(u^T S u)``. Exact as ``|m| / sd -> inf``; for a nearly level site it
    puts the mean low and the spread wide, which overstates the upper tail of the tilt
    (conservative). ``u = (1, 0)`` when ``m = 0``.

    Returns
    -------
    mean, sd, ux, uy
    """
    mn = math.sqrt(mx * mx + my * my)
    if mn > 0.0:
        ux = mx / mn
        uy = my / mn
    else:
        ux = 1.0
        uy = 0.0
    sr2 = ux * ux * sxx + 2.0 * ux * uy * sxy + uy * uy * syy
    sp2 = max(sxx + syy - sr2, 0.0)
    return math.sqrt(mn * mn + sp2), math.sqrt(max(sr2, 0.0)), ux, uy


@njit(parallel=True)
def footpad_max(z: np.ndarray, sig: np.ndarray, seg_di: np.ndarray, seg_j0: np.ndarray, seg_j1: np.ndarray):
    """Highest DEM node under a pad centred on every node, and that node's sigma.

    Parameters
    ----------
    z : (rows, cols) float array, m
        DEM, NaN = unknown.
    sig : (rows, cols) float array, m
        Height sigma (finite where ``z`` is).
    seg_di, seg_j0, seg_j1 : (K,) int arrays
        The pad disc as row segments: columns ``j0..j1`` of row offset ``di``.

    Returns
    -------
    F, Fs : (rows, cols) float arrays, m
        ``max z`` over the pad, NaN if a pad node is unknown or off the map; the sigma of
        the node holding the maximum (the largest one on ties).
    """
    rows, cols = z.shape
    F = np.full((rows, cols), np.nan)
    Fs = np.full((rows, cols), np.nan)
    K = seg_di.shape[0]
    for r in prange(rows):
        for c in range(cols):
            best = -np.inf
            bs = 0.0
            ok = True
            for k in range(K):
                rr = r + seg_di[k]
                a = c + seg_j0[k]
                b = c + seg_j1[k]
                if rr < 0 or rr >= rows or a < 0 or b >= cols:
                    ok = False
                    break
                for cc in range(a, b + 1):
                    v = z[rr, cc]
                    if v > best:
                        best = v
                        bs = sig[rr, cc]
                    elif v == best and sig[rr, cc] > bs:
                        bs = sig[rr, cc]
                    elif not (v <= best):
                        ok = False         # NaN: an unknown node under the pad
                        break
                if not ok:
                    break
            if ok:
                F[r, c] = best
                Fs[r, c] = bs
    return F, Fs


@njit(parallel=True)
def box_max(z: np.ndarray, sig: np.ndarray, T: int):
    """Maxima over ``T x T`` boxes anchored at their top-left node, NaN ignored.

    Returns
    -------
    B : (rows, cols) float array, m
        ``max z[r:r+T, c:c+T]`` over the known nodes (``-inf`` if none, or off the map).
    Barg : (rows, cols) int64 array
        Where: ``(a << 8) | b`` for node ``(r + a, c + b)`` (-1 if none; ``T < 256``).
    Bs : (rows, cols) float array, m
        ``max sig`` over the known nodes of the box (0 if none).
    """
    rows, cols = z.shape
    Rv = np.full((rows, cols), -np.inf)
    Ra = np.full((rows, cols), -1, dtype=np.int64)
    Rs = np.zeros((rows, cols))
    for r in prange(rows):
        for c in range(cols):
            best = -np.inf
            arg = -1
            sm = 0.0
            for b in range(min(T, cols - c)):
                v = z[r, c + b]
                if math.isfinite(v):
                    if v > best:
                        best = v
                        arg = b
                    if sig[r, c + b] > sm:
                        sm = sig[r, c + b]
            Rv[r, c] = best
            Ra[r, c] = arg
            Rs[r, c] = sm
    B = np.full((rows, cols), -np.inf)
    Barg = np.full((rows, cols), -1, dtype=np.int64)
    Bs = np.zeros((rows, cols))
    for r in prange(rows):
        for c in range(cols):
            best = -np.inf
            arg = -1
            sm = 0.0
            for a in range(min(T, rows - r)):
                v = Rv[r + a, c]
                if v > best:
                    best = v
                    arg = (a << 8) | Ra[r + a, c]
                if Rs[r + a, c] > sm:
                    sm = Rs[r + a, c]
            B[r, c] = best
            Barg[r, c] = arg
            Bs[r, c] = sm
    return B, Barg, Bs


@njit(parallel=True)
def box_max_coarse(B: np.ndarray, Barg: np.ndarray, Bs: np.ndarray, T: int):
    """``box_max`` over ``3T x 3T`` boxes from the ``T x T`` one (nine look-ups a node).

    Returns ``BB, BBarg, BBs`` as ``box_max`` with box size ``3T`` (``-inf`` / -1 / 0 where
    the box leaves the array).
    """
    rows, cols = B.shape
    BB = np.full((rows, cols), -np.inf)
    BBarg = np.full((rows, cols), -1, dtype=np.int64)
    BBs = np.zeros((rows, cols))
    for r in prange(rows - 2 * T):
        for c in range(cols - 2 * T):
            best = -np.inf
            arg = -1
            sm = 0.0
            for a in range(3):
                for b in range(3):
                    v = B[r + a * T, c + b * T]
                    if v > best:
                        best = v
                        g = Barg[r + a * T, c + b * T]
                        arg = (((g >> 8) + a * T) << 8) | ((g & 255) + b * T)
                    w = Bs[r + a * T, c + b * T]
                    if w > sm:
                        sm = w
            BB[r, c] = best
            BBarg[r, c] = arg
            BBs[r, c] = sm
    return BB, BBarg, BBs


@njit(parallel=True)
def _widen(R: np.ndarray, z: np.ndarray, w: int):
    """``R[r, c] = max(R[r, c], z[r, c - w], z[r, c + w])`` (widen row maxima by one)."""
    rows, cols = z.shape
    for r in prange(rows):
        for c in range(cols):
            v = R[r, c]
            if c - w >= 0 and z[r, c - w] > v:
                v = z[r, c - w]
            if c + w < cols and z[r, c + w] > v:
                v = z[r, c + w]
            R[r, c] = v


@njit(parallel=True)
def _accumulate_shift(acc: np.ndarray, R: np.ndarray, di: int):
    rows, cols = acc.shape
    for r in prange(rows):
        rr = r + di
        if 0 <= rr < rows:
            for c in range(cols):
                if R[rr, c] > acc[r, c]:
                    acc[r, c] = R[rr, c]


def disc_max(z: np.ndarray, seg_di: np.ndarray, seg_w: np.ndarray) -> np.ndarray:
    """Exact maximum of ``z`` over a disc (row segments ``|dj| <= w`` of row offset ``di``)
    around every node; unknown (NaN) nodes are ignored (``-inf`` if none).

    Row maxima are widened one node at a time (``_widen``) and, at each row offset's
    width, folded into the result shifted by that offset: about ``2 w_max + K``
    operations per node for ``K`` row offsets.

    Returns
    -------
    (rows, cols) float array, m
    """
    zv = np.where(np.isfinite(z), z, -np.inf)
    M = np.full(z.shape, -np.inf)
    R = zv.copy()
    for w in range(int(seg_w.max()) + 1):
        if w > 0:
            _widen(R, zv, w)
        for di in seg_di[seg_w == w]:
            _accumulate_shift(M, R, int(di))
    return M


@njit(parallel=True)
def count_in_disc(ind: np.ndarray, seg_di: np.ndarray, seg_j0: np.ndarray, seg_j1: np.ndarray) -> np.ndarray:
    """How many flagged nodes lie in a disc (given as row segments) around every node.

    Row prefix sums: segment ``j0..j1`` of row offset ``di`` costs two look-ups. Nodes
    whose disc leaves the map count the missing part as flagged.

    Returns
    -------
    (rows, cols) int64 array
    """
    rows, cols = ind.shape
    P = np.zeros((rows, cols + 1), dtype=np.int64)
    for r in prange(rows):
        acc = 0
        for c in range(cols):
            acc += 1 if ind[r, c] else 0
            P[r, c + 1] = acc
    out = np.zeros((rows, cols), dtype=np.int64)
    for r in prange(rows):
        for c in range(cols):
            n = 0
            for k in range(seg_di.shape[0]):
                rr = r + seg_di[k]
                a = c + seg_j0[k]
                b = c + seg_j1[k]
                if rr < 0 or rr >= rows or a < 0 or b >= cols:
                    n += 1
                    continue
                n += P[rr, b + 1] - P[rr, a]
            out[r, c] = n
    return out


@njit
def _plane(coef, o, k, h, L):
    z0 = 0.0
    gx = 0.0
    gy = 0.0
    for p in range(L):
        z0 += coef[o, k, 0, p] * h[p]
        gx += coef[o, k, 1, p] * h[p]
        gy += coef[o, k, 2, p] * h[p]
    return z0, gx, gy


@njit
def _tile_bound(B, Bv, rr, cc, t, tile_i, tile_f, z0a, gxa, gya, z0b, gxb, gyb):
    """Upper bound of ``z - roof`` over tile ``t`` of the cell whose padded index is (rr, cc),
    and the tile's ``Bv`` (sigma maximum)."""
    i0 = tile_i[t, 0]
    j0 = tile_i[t, 1]
    xc = tile_f[t, 0]
    yc = tile_f[t, 1]
    hx = tile_f[t, 2]
    hy = tile_f[t, 3]
    ma = z0a + gxa * xc + gya * yc - abs(gxa) * hx - abs(gya) * hy
    mb = z0b + gxb * xc + gyb * yc - abs(gxb) * hx - abs(gyb) * hy
    return B[rr + i0, cc + j0] - min(ma, mb), Bv[rr + i0, cc + j0]


@njit
def _exact_height(z, B, Barg, r, c, P, T, s, body_r2, tile_i, tile_f, tile_in, tile_start, pix,
                  z0a, gxa, gya, z0b, gxb, gyb, ub):
    """Exact ``max (z - roof)`` over the body by branch and bound on the tiles.

    Each tile gives an upper bound (``_tile_bound``) and, from its maximum's node when
    that node is under the body, a value; tiles are opened in order of their bound
    until no unopened bound exceeds the best value.
    """
    NT = tile_i.shape[0]
    best = -np.inf
    for t in range(NT):
        u, _ = _tile_bound(B, B, r + P, c + P, t, tile_i, tile_f, z0a, gxa, gya, z0b, gxb, gyb)
        ub[t] = u
        arg = Barg[r + P + tile_i[t, 0], c + P + tile_i[t, 1]]
        if arg >= 0:
            di = tile_i[t, 0] + (arg >> 8)
            dj = tile_i[t, 1] + (arg & 255)
            if tile_in[t] or di * di + dj * dj <= body_r2:
                x = dj * s
                y = di * s
                v = z[r + di, c + dj] - min(z0a + gxa * x + gya * y, z0b + gxb * x + gyb * y)
                if v > best:
                    best = v
    while True:
        tb = -1
        top = best
        for t in range(NT):
            if ub[t] > top:
                top = ub[t]
                tb = t
        if tb < 0:
            return best
        ub[tb] = -np.inf
        for j in range(tile_start[tb], tile_start[tb + 1]):
            x = pix[j, 1] * s
            y = pix[j, 0] * s
            v = z[r + pix[j, 0], c + pix[j, 1]] - min(z0a + gxa * x + gya * y, z0b + gxb * x + gyb * y)
            if v > best:
                best = v


@njit
def _zscore(margin, sd, det_margin):
    """``margin / sd``, or +-inf by the deterministic margin when ``sd == 0``."""
    if sd > 0.0:
        return margin / sd
    return np.inf if det_margin >= 0.0 else -np.inf


@njit
def _phi_step(zv):
    if zv == np.inf:
        return 1.0
    if zv == -np.inf:
        return 0.0
    return phi_cdf(zv)


_GL_X = np.array([-0.9324695142031521, -0.6612093864662645, -0.2386191860831909,
                  0.2386191860831909, 0.6612093864662645, 0.9324695142031521])
_GL_W = np.array([0.1713244923791704, 0.3607615730481386, 0.4679139345726910,
                  0.4679139345726910, 0.3607615730481386, 0.1713244923791704])


@njit
def joint_probability(zt, amb, n):
    """``P(U <= zt and every margin >= 0)`` for margins that depend on one common factor.

    ``U`` is standard normal; margin ``j`` (``amb[0, j]`` mean, ``amb[1, j]`` sd,
    ``amb[2, j]`` correlation with ``U``, ``|rho| < 1``) is, given ``U = u``,
    ``N(m_j + rho_j s_j u, s_j^2 (1 - rho_j^2))``, the margins otherwise independent.
    The integral over ``u`` in ``[-4.75, min(zt, 4.75)]`` is Gauss-Legendre on segments of
    at most 1.5 (6 nodes each); the part outside weighs less than 1e-6.
    """
    lo = -4.75
    hi = min(zt, 4.75)
    if hi <= lo:
        return 0.0
    nseg = int(math.ceil((hi - lo) / 1.5))
    hw = 0.5 * (hi - lo) / nseg
    # margin j given U = u is Phi(a_j + b_j u) in standard units: a_j, b_j once, not per node
    # of the quadrature (the integrand is evaluated up to 42 n times)
    ca = np.empty(n)
    cb = np.empty(n)
    for j in range(n):
        rj = amb[2, j]
        d = amb[1, j] * math.sqrt(1.0 - rj * rj)
        ca[j] = amb[0, j] / d
        cb[j] = rj * amb[1, j] / d
    total = 0.0
    for k in range(nseg):
        mid = lo + (2 * k + 1) * hw
        for q in range(6):
            u = mid + hw * _GL_X[q]
            f = _phi_pdf(u)
            for j in range(n):
                x = ca[j] + cb[j] * u
                if x < _Z_ONE:      # beyond it Phi(x) is 1 to double precision
                    f *= phi_cdf(x)
                    if f == 0.0:
                        break
            total += hw * _GL_W[q] * f
    return total


_GL20_X = np.array([-0.9931285991850949, -0.9639719272779138, -0.9122344282513259, -0.8391169718222188,
                    -0.7463319064601508, -0.6360536807265150, -0.5108670019508271, -0.3737060887154195,
                    -0.2277858511416451, -0.0765265211334973, 0.0765265211334973, 0.2277858511416451,
                    0.3737060887154195, 0.5108670019508271, 0.6360536807265150, 0.7463319064601508,
                    0.8391169718222188, 0.9122344282513259, 0.9639719272779138, 0.9931285991850949])
_GL20_W = np.array([0.0176140071391521, 0.0406014298003869, 0.0626720483341091, 0.0832767415767048,
                    0.1019301198172404, 0.1181945319615184, 0.1316886384491766, 0.1420961093183820,
                    0.1491729864726037, 0.1527533871307258, 0.1527533871307258, 0.1491729864726037,
                    0.1420961093183820, 0.1316886384491766, 0.1181945319615184, 0.1019301198172404,
                    0.0832767415767048, 0.0626720483341091, 0.0406014298003869, 0.0176140071391521])


@njit
def bvn_cdf(h: float, k: float, rho: float) -> float:
    """``P(X <= h, Y <= k)`` for standard bivariate normal X, Y of correlation ``rho``.

    Drezner & Wesolowsky (1990): ``Phi(h) Phi(k) + (1 / 2 pi) int_0^asin(rho)
    exp(-(h^2 + k^2 - 2 h k sin t) / (2 cos^2 t)) dt``, 20-point Gauss-Legendre
    (``|rho| <= 0.999``, the clamp of ``_clamp_rho``).
    """
    base = phi_cdf(h) * phi_cdf(k)
    if rho == 0.0:
        return base
    tmax = math.asin(rho)
    half = 0.5 * tmax
    acc = 0.0
    hh = h * h + k * k
    hk = 2.0 * h * k
    for q in range(20):
        t = half + half * _GL20_X[q]
        st = math.sin(t)
        ct2 = 1.0 - st * st
        acc += _GL20_W[q] * math.exp(-(hh - hk * st) / (2.0 * ct2))
    return min(max(base + acc * half / (2.0 * math.pi), 0.0), 1.0)


@njit
def _tilt_pair(za, zb, rab, z_cut):
    """``P(both tilt margins >= 0)`` from their z-scores and correlation."""
    if za == -np.inf or zb == -np.inf:
        return 0.0
    if za >= z_cut:
        return _phi_step(zb)
    if zb >= z_cut:
        return _phi_step(za)
    if min(za, zb) >= 0.5 * z_cut:
        # both tails small: P = 1 - P(a fails) - P(b fails) + P(both fail), the last below
        # min of the two tails, ~Phi(-z_cut / 2)^2 -- negligible next to the others
        return phi_cdf(za) + phi_cdf(zb) - 1.0
    return bvn_cdf(za, zb, rab)


@njit
def _clamp_rho(cv, s1, s2):
    if not (s1 > 0.0 and s2 > 0.0):
        return 0.0
    return min(max(cv / (s1 * s2), -0.999), 0.999)


@njit
def _tilt_stats(coef, o, ka, kb, h, sp, cw, cf, L, tan_tol):
    """Both rocking planes of pads ``h`` and their tilts as Gaussians.

    The pads are Gaussian with means ``h`` and covariance ``diag(sp^2) - cf cw cw^T``
    (``cf = 0``: independent; else conditioned on the standing diagonal,
    ``_condition``). Each plane's gradient is then exactly Gaussian; its norm is
    approximated by ``norm_moments``.

    Returns
    -------
    tuple of 19 floats
        ``z0a, gxa, gya, z0b, gxb, gyb`` (the planes), ``ta, tb`` (measured tilt
        gradients), ``ma, sa, uax, uay, mb, sb, ubx, uby`` (``norm_moments`` of each),
        ``rab`` (correlation of the two tilts) and ``za, zb`` (tilt margins in sd).
    """
    z0a, gxa, gya = _plane(coef, o, ka, h, L)
    z0b, gxb, gyb = _plane(coef, o, kb, h, L)
    ta = math.sqrt(gxa * gxa + gya * gya)
    tb = math.sqrt(gxb * gxb + gyb * gyb)
    saxx = 0.0
    saxy = 0.0
    sayy = 0.0
    sbxx = 0.0
    sbxy = 0.0
    sbyy = 0.0
    cxx = 0.0
    cxy = 0.0
    cyx = 0.0
    cyy = 0.0
    awx = 0.0
    awy = 0.0
    bwx = 0.0
    bwy = 0.0
    for p in range(L):
        v2 = sp[p] * sp[p]
        ax = coef[o, ka, 1, p]
        ay = coef[o, ka, 2, p]
        bx = coef[o, kb, 1, p]
        by = coef[o, kb, 2, p]
        saxx += ax * ax * v2
        saxy += ax * ay * v2
        sayy += ay * ay * v2
        sbxx += bx * bx * v2
        sbxy += bx * by * v2
        sbyy += by * by * v2
        cxx += ax * bx * v2
        cxy += ax * by * v2
        cyx += ay * bx * v2
        cyy += ay * by * v2
        awx += ax * cw[p]
        awy += ay * cw[p]
        bwx += bx * cw[p]
        bwy += by * cw[p]
    ma, sa, uax, uay = norm_moments(gxa, gya, saxx - cf * awx * awx, saxy - cf * awx * awy,
                                    sayy - cf * awy * awy)
    za = _zscore(tan_tol - ma, sa, tan_tol - ta)
    if kb == ka:
        return (z0a, gxa, gya, z0b, gxb, gyb, ta, tb, ma, sa, uax, uay, ma, 0.0, uax, uay, 0.0, za, np.inf)
    mb, sb, ubx, uby = norm_moments(gxb, gyb, sbxx - cf * bwx * bwx, sbxy - cf * bwx * bwy,
                                    sbyy - cf * bwy * bwy)
    cov = (uax * ((cxx - cf * awx * bwx) * ubx + (cxy - cf * awx * bwy) * uby)
           + uay * ((cyx - cf * awy * bwx) * ubx + (cyy - cf * awy * bwy) * uby))
    zb = _zscore(tan_tol - mb, sb, tan_tol - tb)
    return (z0a, gxa, gya, z0b, gxb, gyb, ta, tb, ma, sa, uax, uay, mb, sb, ubx, uby,
            _clamp_rho(cov, sa, sb), za, zb)


@njit
def _cov_pads(a, b, sp, cw, cf, L):
    """``a^T Sigma b`` for ``Sigma = diag(sp^2) - cf cw cw^T`` (the pads' covariance)."""
    v = 0.0
    aw = 0.0
    bw = 0.0
    for p in range(L):
        v += a[p] * b[p] * sp[p] * sp[p]
        aw += a[p] * cw[p]
        bw += b[p] * cw[p]
    return v - cf * aw * bw


@njit
def _pair_prob(z, sig, B, Bs, r, c, P, s, coef, o, ka, kb, sp, cw, cf, L, st, sroof2, hub, sb_max, tile_i,
               tile_f, tile_start, pix, blk_m, blk_s, blk_f, blk_start, clearance, z_cut, z_skip, amb, amb_a,
               ga, gb):
    """P(safe) for one pair of rocking planes, where something is uncertain.

    Safety needs every one of these Gaussian margins to be >= 0: the tilt of each
    rocking plane (``st`` from ``_tilt_stats``; linear in the pads through the radial
    direction of its gradient) and, under the body, ``m_j = clearance - (z_j -
    plane(x_j))``, linear in the pads through the plane weights ``lambda(x_j)`` plus the
    node's own noise ``sig_j``. Their correlations all come from the pads (covariance
    ``Sigma = diag(sp^2) - cf cw cw^T``). One-factor model: the margin most likely to fail
    is the common factor ``U`` and every other uncertain margin enters through its
    correlation with ``U`` (``joint_probability``); correlations that do not pass through
    ``U`` are dropped. With a single uncertain margin this is the plain product; with the
    two tilts alone, their bivariate normal probability (``bvn_cdf``). Margins certain
    within ``0.1 P_EPS`` multiply in as they are.

    Returns
    -------
    p_safe : float
    clear : bool
        No body node above the belly (exact, measured pads).
    """
    (z0a, gxa, gya, z0b, gxb, gyb, ta, tb, ma, sa, uax, uay, mb, sb, ubx, uby, rab, za, zb) = st
    two = kb != ka
    for p in range(L):
        ga[p] = -(uax * coef[o, ka, 1, p] + uay * coef[o, ka, 2, p])     # d(tilt margin)/d(pads)
        gb[p] = -(ubx * coef[o, kb, 1, p] + uby * coef[o, kb, 2, p])
    n_amb = 0
    logp = 0.0
    logp_amb = 0.0         # the part of logp from the uncertain nodes (those go in the integral)
    clear = True
    prob = True            # still accumulating (False once P_clear is below 1e-6: P = 0)
    if clearance - hub < z_skip * math.sqrt(sb_max * sb_max + sroof2):
        for k in range(blk_f.shape[0]):
            if not prob and not clear:
                break          # P = 0 and a node above the belly: nothing left to learn
            if _block_gap_ok(blk_m[k], blk_s[k], blk_f, k, z0a, gxa, gya, z0b, gxb, gyb, clearance,
                             z_skip if prob else 0.0, sroof2):
                continue
            for t in range(blk_start[k], blk_start[k + 1]):
                u, bst = _tile_bound(B, Bs, r + P, c + P, t, tile_i, tile_f, z0a, gxa, gya, z0b, gxb, gyb)
                gap = clearance - u
                if gap >= 0.0 and (not prob or gap * gap >= z_skip * z_skip * (bst * bst + sroof2)):
                    continue
                for j in range(tile_start[t], tile_start[t + 1]):
                    x = pix[j, 1] * s
                    y = pix[j, 0] * s
                    pa = z0a + gxa * x + gya * y
                    pb = z0b + gxb * x + gyb * y
                    m = clearance - (z[r + pix[j, 0], c + pix[j, 1]] - min(pa, pb))
                    if m < 0.0:
                        clear = False
                    if not prob:
                        if not clear:
                            break
                        continue
                    sj = sig[r + pix[j, 0], c + pix[j, 1]]
                    if m >= 0.0 and m * m >= z_skip * z_skip * (sj * sj + sroof2):
                        continue       # certainly clear (its sd is at most sqrt(sj^2 + sroof2))
                    kk = ka if pa <= pb else kb
                    for p in range(L):
                        amb_a[n_amb, p] = coef[o, kk, 0, p] + coef[o, kk, 1, p] * x + coef[o, kk, 2, p] * y
                    v = sj * sj + max(_cov_pads(amb_a[n_amb], amb_a[n_amb], sp, cw, cf, L), 0.0)
                    if v > 0.0:
                        sdj = math.sqrt(v)
                        pj = phi_cdf(m / sdj)
                        logp += math.log(pj) if pj > 0.0 else -np.inf
                        if pj < 1.0 - 0.1 * P_EPS:
                            amb[0, n_amb] = m
                            amb[1, n_amb] = sdj
                            n_amb += 1
                            logp_amb += math.log(pj) if pj > 0.0 else -np.inf
                    elif m < 0.0:
                        logp = -np.inf
                    if logp < _LOG_TINY:
                        prob = False
                        logp = -np.inf
                if not prob and not clear:
                    break
    if not prob:
        return 0.0, clear
    # the tilts join the uncertain margins (in standard units: mean z, sd 1)
    ta_amb = za < z_cut and sa > 0.0
    tb_amb = two and zb < z_cut and sb > 0.0
    if za == -np.inf or (two and zb == -np.inf):
        return 0.0, clear
    n_all = n_amb + (1 if ta_amb else 0) + (1 if tb_amb else 0)
    p_tilt = _tilt_pair(za, zb if two else np.inf, rab, z_cut)
    if n_all <= 1 or n_amb == 0:
        return p_tilt * math.exp(logp), clear
    # the factor: the margin of lowest z-score; its loadings on the pads are amb_a[f]
    # (a body node: lambda, plus its own noise) or ga / gb (a tilt)
    f = -1
    zf = np.inf
    for j in range(n_amb):
        zj = amb[0, j] / amb[1, j]
        if zj < zf:
            zf = zj
            f = j
    if ta_amb and za < zf:
        zf = za
        f = -2
    if tb_amb and zb < zf:
        zf = zb
        f = -3
    if f == -2:
        sf = sa
        for p in range(L):
            amb_a[n_amb, p] = ga[p]
    elif f == -3:
        sf = sb
        for p in range(L):
            amb_a[n_amb, p] = gb[p]
    else:
        sf = amb[1, f]
        for p in range(L):
            amb_a[n_amb, p] = amb_a[f, p]
    fa = amb_a[n_amb]
    # U = -(margin_f - mean) / sd_f: margin k's correlation with U is -Cov(k, f) / (s_k s_f)
    n = 0
    for j in range(n_amb):
        if j == f:
            continue
        cv = _cov_pads(amb_a[j], fa, sp, cw, cf, L)
        amb[0, n] = amb[0, j]
        amb[1, n] = amb[1, j]
        amb[2, n] = -_clamp_rho(cv, amb[1, j], sf)
        n += 1
    if ta_amb and f != -2:
        amb[0, n] = za
        amb[1, n] = 1.0
        amb[2, n] = -_clamp_rho(_cov_pads(ga, fa, sp, cw, cf, L), sa, sf)
        n += 1
    if tb_amb and f != -3:
        amb[0, n] = zb
        amb[1, n] = 1.0
        amb[2, n] = -_clamp_rho(_cov_pads(gb, fa, sp, cw, cf, L), sb, sf)
        n += 1
    # margins left out as certain (within 0.1 P_EPS each) multiply in as they are
    p_rest = math.exp(logp - logp_amb)
    if not ta_amb:
        p_rest *= _phi_step(za)
    if two and not tb_amb:
        p_rest *= _phi_step(zb)
    if n == 0:
        return p_rest * phi_cdf(zf), clear
    return p_rest * joint_probability(zf, amb, n), clear


@njit
def _condition(h, sp, cS, q, S, sd, h_out, cw):
    """Pad heights given that the diagonal with ``q S >= 0`` stands (four legs).

    ``S = cS . h`` is Gaussian (sd ``sd``). Conditioned on the truncation ``q S >= 0`` the
    pads' mean moves by ``cw q lambda / sd`` and their covariance loses ``cf cw cw^T``,
    with ``cw = diag(sp^2) cS``, ``beta = q S / sd``, ``lambda = phi(beta) / Phi(beta)``
    and ``cf = lambda (lambda + beta) / sd^2`` (the truncated normal's mean and variance,
    carried to the pads by Gaussian conditioning; the truncated shape is not).

    Returns
    -------
    P, cf : float
        ``P(q S >= 0) = Phi(beta)`` and the covariance factor (``h_out`` and ``cw`` filled).
    """
    beta = q * S / sd
    Pq = phi_cdf(beta)
    lam = _phi_pdf(beta) / Pq if Pq > 0.0 else -beta
    for p in range(4):
        cw[p] = sp[p] * sp[p] * cS[p]
        h_out[p] = h[p] + cw[p] * q * lam / sd
    return Pq, lam * (lam + beta) / (sd * sd)


@njit
def _better(pv, score, best_p, best_score, worst):
    """Orientation choice: higher P (lower for ``worst``), then the larger guaranteed margin
    (smaller for ``worst``), then the first."""
    if worst:
        return pv < best_p or (pv == best_p and score < best_score)
    return pv > best_p or (pv == best_p and score > best_score)


@njit
def _resting(h, diag_t, o, L, cS):
    """The standing diagonal of pads ``h`` (four legs), its rocking planes and the other's.

    The lander stands on the diagonal that is higher where the diagonals cross:
    ``S = cS . h = h02(X) - h13(X)`` (``cS`` filled). Returns ``ka, kb, kc, kd, S``
    (three legs: one plane, ``S = 0``).
    """
    if L != 4:
        return 0, 0, 0, 0, 0.0
    a = diag_t[o, 0]
    b = diag_t[o, 1]
    cS[0] = 1.0 - a
    cS[1] = -(1.0 - b)
    cS[2] = a
    cS[3] = -b
    S = cS[0] * h[0] + cS[1] * h[1] + cS[2] * h[2] + cS[3] * h[3]
    if S >= 0.0:
        return 0, 1, 2, 3, S
    return 2, 3, 0, 1, S


@njit
def _pads(F, Fs, r, c, o, pad_di, pad_dj, L, h, sp):
    """Read the pads of orientation ``o``; returns (known, largest sigma)."""
    rows, cols = F.shape
    known = True
    spmax = 0.0
    for k in range(L):
        rr = r + pad_di[o, k]
        cc = c + pad_dj[o, k]
        if rr < 0 or rr >= rows or cc < 0 or cc >= cols:
            h[k] = np.nan
            sp[k] = 0.0
            known = False
            continue
        h[k] = F[rr, cc]
        sp[k] = Fs[rr, cc]
        if not math.isfinite(h[k]):
            known = False
        elif sp[k] > spmax:
            spmax = sp[k]
    return known, spmax


@njit
def _uncertain_orientation(z, sig, B, Bs, r, c, P, s, o, coef, lam_max, L, h, sp, spmax, ka, kb, kc, kd,
                           S, st, sroof2, hub, mb, sb_max, body_r_m, tile_i, tile_f, tile_start, pix,
                           blk_m, blk_s, blk_f, blk_start, clearance, tan_tol, z_cut, z_skip, hc, cS, cw,
                           cw0, ga, gb, amb, amb_a):
    """P(safe) and the exact body verdict of one orientation where something is uncertain.

    ``_pair_prob`` on the measured diagonal; for four legs, where that P lies in
    ``(P_EPS, 1 - P_EPS)`` and the other diagonal may stand (``|S| < z_cut sd(S)``), the
    sum over both diagonals of P(it stands) P(safe | it stands), the pads conditioned on
    it (``_condition``). Elsewhere the measured diagonal's P is kept: standing on the
    other one, with the pads nearer coplanar, is at least as safe, so this is exact near 1
    and errs low near 0.

    Returns
    -------
    p_safe : float
    clear : bool
    """
    pv, clear = _pair_prob(z, sig, B, Bs, r, c, P, s, coef, o, ka, kb, sp, cw0, 0.0, L, st, sroof2, hub, sb_max,
                           tile_i, tile_f, tile_start, pix, blk_m, blk_s, blk_f, blk_start, clearance, z_cut,
                           z_skip, amb, amb_a, ga, gb)
    if L == 4 and P_EPS < pv < 1.0 - P_EPS:
        sdS = 0.0
        for p in range(L):
            sdS += (cS[p] * sp[p]) ** 2
        sdS = math.sqrt(sdS)
        if sdS > 0.0 and abs(S) < z_cut * sdS:
            q = 1.0 if S >= 0.0 else -1.0
            pv = 0.0
            for branch in range(2):
                qq = q if branch == 0 else -q
                k1 = ka if branch == 0 else kc
                k2 = kb if branch == 0 else kd
                wb, cf = _condition(h, sp, cS, qq, S, sdS, hc, cw)
                stc = _tilt_stats(coef, o, k1, k2, hc, sp, cw, cf, L, tan_tol)
                sr2 = spmax * spmax * max(lam_max[o, k1], lam_max[o, k2])
                hb = mb - min(stc[0] - stc[6] * body_r_m, stc[3] - stc[7] * body_r_m)
                pb_, _ = _pair_prob(z, sig, B, Bs, r, c, P, s, coef, o, k1, k2, sp, cw, cf, L, stc, sr2, hb, sb_max,
                                    tile_i, tile_f, tile_start, pix, blk_m, blk_s, blk_f, blk_start, clearance,
                                    z_cut, z_skip, amb, amb_a, ga, gb)
                pv += wb * pb_
    return pv, clear


@njit
def _block_gap_ok(bm, bs, blk_f, k, z0a, gxa, gya, z0b, gxb, gyb, clearance, z_skip, sroof2):
    """Block ``k`` (maximum ``bm``, largest sigma ``bs``) certainly below the belly by
    ``z_skip`` sd? Its bound is ``bm`` minus the lower plane's minimum over its box."""
    xc = blk_f[k, 0]
    yc = blk_f[k, 1]
    hx = blk_f[k, 2]
    hy = blk_f[k, 3]
    ma = z0a + gxa * xc + gya * yc - abs(gxa) * hx - abs(gya) * hy
    mb = z0b + gxb * xc + gyb * yc - abs(gxb) * hx - abs(gyb) * hy
    gap = clearance - (bm - min(ma, mb))
    return gap >= 0.0 and gap * gap >= z_skip * z_skip * (bs * bs + sroof2)


@njit
def _body_state(z, sig, r, c, s, blk_m, blk_s, blk_f, hi_i, hi_j, n_hi, z0a, gxa, gya, z0b, gxb, gyb,
                clearance, z_cut, z_skip, sroof2):
    """The body from the blocks alone: 1 certainly clear, -1 certainly struck, 0 uncertain.

    Struck: a block's highest node (under the body) stands above the belly by ``z_cut``
    sd (its sd is at most ``sqrt(sig^2 + sroof2)``); clear: every block's bound
    (``_block_gap_ok``) is below it by ``z_skip`` sd.
    """
    for q in range(n_hi):
        x = hi_j[q] * s
        y = hi_i[q] * s
        gap = clearance - (z[r + hi_i[q], c + hi_j[q]] - min(z0a + gxa * x + gya * y, z0b + gxb * x + gyb * y))
        sq = sig[r + hi_i[q], c + hi_j[q]]
        if gap < 0.0 and gap * gap >= z_cut * z_cut * (sq * sq + sroof2):
            return -1
    for k in range(blk_f.shape[0]):
        if not _block_gap_ok(blk_m[k], blk_s[k], blk_f, k, z0a, gxa, gya, z0b, gxb, gyb, clearance,
                             z_skip, sroof2):
            return 0
    return 1


@njit
def _psafe_row(r, z, sig, F, Fs, B, Bs, BB, BBarg, BBs, Mdisc, unk, P, PB, s, pad_di, pad_dj, coef, lam_max, grad_norm, diag_t, legs,
               tile_i, tile_f, tile_start, pix, blk_i, blk_f, blk_start, body_r_m, body_r2, margin, clearance, tan_tol, worst,
               z_cut, z_skip, p_out, o_out, tilt_out, safe_out, eval_out, per_o, p_o, tilt_o, safe_o):
    """One row of ``lander_psafe``.

    A function of its own, and the common per-orientation path written out in its loop:
    calls with many array arguments cost reference counting per call, which would
    dominate the certain cells.
    """
    rows, cols = z.shape
    O = pad_di.shape[0]
    L = legs
    NT = tile_i.shape[0]
    if True:   # (indentation kept from the per-row scope)
        h = np.empty(L)
        sp = np.empty(L)
        hc = np.empty(L)
        cS = np.zeros(L)
        cw = np.zeros(L)
        cw0 = np.zeros(L)
        ga = np.zeros(L)
        gb = np.zeros(L)
        amb = np.empty((3, pix.shape[0] + 3))
        amb_a = np.empty((pix.shape[0] + 3, L))
        NK = blk_f.shape[0]
        blk_m = np.empty(NK)
        blk_s = np.empty(NK)
        hi_i = np.empty(NK, dtype=np.int64)
        hi_j = np.empty(NK, dtype=np.int64)
        for c in range(cols):
            p_out[r, c] = 0.0
            o_out[r, c] = -1
            tilt_out[r, c] = np.nan
            safe_out[r, c] = False
            eval_out[r, c] = False
            if per_o:
                for o in range(O):
                    p_o[o, r, c] = 0.0
                    tilt_o[o, r, c] = np.nan
                    safe_o[o, r, c] = False
            if r < margin or r >= rows - margin or c < margin or c >= cols - margin or unk[r, c] > 0:
                continue
            eval_out[r, c] = True
            # per block (3 x 3 tiles): maximum, largest sigma and, when under the body, the
            # node holding the maximum (a node certainly above the belly decides at once)
            mb = Mdisc[r, c]
            sb = 0.0
            n_hi = np.int64(0)      # not 0: see the note on literals in core._jit
            for k in range(NK):
                bi0 = blk_i[k, 0]
                bj0 = blk_i[k, 1]
                v = BB[r + PB + bi0, c + PB + bj0]
                w = BBs[r + PB + bi0, c + PB + bj0]
                blk_m[k] = v
                blk_s[k] = w
                if w > sb:
                    sb = w
                a = BBarg[r + PB + bi0, c + PB + bj0]
                if a >= 0:
                    di = bi0 + (a >> 8)
                    dj = bj0 + (a & 255)
                    if di * di + dj * dj <= body_r2:
                        hi_i[n_hi] = di
                        hi_j[n_hi] = dj
                        n_hi += 1
            best_p = 2.0 if worst else -1.0
            best_score = 0.0
            best_o = -1
            best_t = np.nan
            any_safe = False
            for o in range(O):
                # the common case (everything certain) stays in this loop; the rest is a call
                known, spmax = _pads(F, Fs, r, c, o, pad_di, pad_dj, L, h, sp)
                if not known:
                    pv = 0.0
                    tdet = np.nan
                    safe = False
                    score = -np.inf
                else:
                    ka, kb, kc, kd, S = _resting(h, diag_t, o, L, cS)
                    z0a, gxa, gya = _plane(coef, o, ka, h, L)
                    z0b, gxb, gyb = _plane(coef, o, kb, h, L)
                    ta = math.sqrt(gxa * gxa + gya * gya)
                    tb = math.sqrt(gxb * gxb + gyb * gyb)
                    tdet = max(ta, tb)
                    sroof2 = spmax * spmax * max(lam_max[o, ka], lam_max[o, kb])
                    hub = mb - min(z0a - ta * body_r_m, z0b - tb * body_r_m)
                    score = min((tan_tol - tdet) / tan_tol, (clearance - hub) / clearance)
                    # certain without the tilt statistics? A tilt's sd is at most
                    # spmax * grad_norm (the plane gradient's coefficient norm) and its
                    # Gaussian mean lies in [|g|, |g| + that]
                    ua = spmax * grad_norm[o, ka]
                    ub = spmax * grad_norm[o, kb]
                    ok_a = tan_tol - ta - ua >= z_cut * ua
                    ok_b = tan_tol - tb - ub >= z_cut * ub
                    fail = (ta > tan_tol and ta - tan_tol >= z_cut * ua) or \
                        (tb > tan_tol and tb - tan_tol >= z_cut * ub)
                    # the body: certainly clear (1), certainly struck (-1) or uncertain (0)?
                    body = 1
                    if not fail and clearance - hub < z_skip * math.sqrt(sb * sb + sroof2):
                        body = _body_state(z, sig, r, c, s, blk_m, blk_s, blk_f, hi_i, hi_j, n_hi,
                                           z0a, gxa, gya, z0b, gxb, gyb, clearance, z_cut, z_skip, sroof2)
                    clear = body >= 0
                    if fail or body < 0:
                        pv = 0.0
                    elif ok_a and ok_b and body > 0:
                        pv = 1.0                            # every margin beyond z_cut sd
                    else:
                        st = _tilt_stats(coef, o, ka, kb, h, sp, cw0, 0.0, L, tan_tol)
                        pv = 0.0
                        if body > 0:
                            pv = _tilt_pair(st[17], st[18], st[16], z_cut)
                        if body == 0 or (L == 4 and P_EPS < pv < 1.0 - P_EPS):
                            pv, clear = _uncertain_orientation(
                                z, sig, B, Bs, r, c, P, s, o, coef, lam_max, L, h, sp, spmax, ka, kb, kc,
                                kd, S, st, sroof2, hub, mb, sb, body_r_m, tile_i, tile_f, tile_start, pix,
                                blk_m, blk_s, blk_f, blk_start, clearance, tan_tol, z_cut, z_skip, hc, cS,
                                cw, cw0, ga, gb, amb, amb_a)
                    safe = tdet <= tan_tol and clear
                if safe:
                    any_safe = True
                if per_o and known:
                    p_o[o, r, c] = pv
                    tilt_o[o, r, c] = math.atan(tdet)
                    safe_o[o, r, c] = safe
                if _better(pv, score, best_p, best_score, worst):
                    best_p = pv
                    best_score = score
                    best_o = o
                    best_t = tdet
            safe_out[r, c] = any_safe
            p_out[r, c] = best_p
            o_out[r, c] = best_o
            if best_score > -np.inf:
                tilt_out[r, c] = math.atan(best_t)


@njit(parallel=True)
def lander_psafe(z, sig, F, Fs, B, Bs, BB, BBarg, BBs, Mdisc, unk, P, PB, s, pad_di, pad_dj, coef, lam_max, grad_norm, diag_t, legs,
                 tile_i, tile_f, tile_start, pix, blk_i, blk_f, blk_start, body_r_m, body_r2, margin, clearance, tan_tol, worst,
                 z_cut, z_skip, p_out, o_out, tilt_out, safe_out, eval_out, per_o, p_o, tilt_o, safe_o):
    """Touchdown rule and analytic P(safe) for every cell and orientation.

    Parameters
    ----------
    z, sig : (rows, cols) float arrays, m
        DEM (NaN = unknown) and height sigma (0 where unknown).
    F, Fs : (rows, cols) float arrays, m
        ``footpad_max`` of ``z`` and the sigma at the maximum.
    B, Bs : (rows + 2P, cols + 2P) float arrays, m
        ``box_max`` of ``z`` and ``sig`` over tiles, padded by ``P`` unknown nodes on each side.
    BB, BBarg, BBs : (rows + 2PB, cols + 2PB) arrays
        The same over blocks (3 x 3 tiles), padded by ``PB``.
    Mdisc : (rows, cols) float array, m
        ``disc_max`` of ``z`` over the body (exact: the whole-body bound; the largest sigma
        comes from the blocks).
    unk : (rows, cols) int array
        Unknown nodes under the body (``count_in_disc``).
    P, PB : int
        Padding of ``B`` and of ``BB`` (nodes).
    s : float, m
        Cell size.
    pad_di, pad_dj : (O, L) int arrays
        Node offset of pad ``k`` in orientation ``o``.
    coef : (O, NTRI, 3, L) float array
        Plane ``t`` of orientation ``o``: ``z0 = coef[.., 0, :] . h``, ``gx = coef[.., 1, :] . h``,
        ``gy = coef[.., 2, :] . h`` (pad heights ``h``; zero for pads not on the plane).
    lam_max : (O, NTRI) float array
        ``max over body nodes of sum_p lambda_p(x)^2`` (bounds the plane's variance).
    grad_norm : (O, NTRI) float array
        ``sqrt(sum_p (coef[.., 1, p]^2 + coef[.., 2, p]^2))`` (bounds the tilt's sd).
    diag_t : (O, 2) float array
        Four legs: where the diagonals 0-2 and 1-3 cross, as fractions along each.
    legs : int
    tile_i : (NT, 2) int array
        Top-left offset (row, column) of each tile's box.
    tile_f : (NT, 4) float array, m
        Box centre (x, y) and half extents (x, y).
    tile_start : (NT + 1,) int array
        Body nodes of tile ``t`` are ``pix[tile_start[t]:tile_start[t + 1]]``.
    pix : (NB, 2) int array
        Body node offsets (row, column), grouped by tile.
    blk_i : (NK, 2) int array
        Top-left offset of each block's box (3 x 3 tiles: the middle level of the bounds).
    blk_f : (NK, 4) float array, m
        Block box centre (x, y) and half extents (x, y).
    blk_start : (NK + 1,) int array
        Tiles of block ``k`` are ``blk_start[k]:blk_start[k + 1]`` (tiles sorted by block).
    body_r_m : float, m
        Largest distance of a body node from the centre.
    body_r2 : float
        Squared body radius in nodes.
    margin : int
        Cells closer to the map edge are not evaluated (the body would leave the map).
    clearance, tan_tol : float
        Belly clearance (m) and ``tan(tilt tolerance)``.
    worst : bool
        Report the worst orientation instead of the best.
    z_cut : float
        Margins further than ``z_cut`` sd from 0 count as certain; the other diagonal
        is weighed in only where P on the measured one lies in ``(P_EPS, 1 - P_EPS)``.
    z_skip : float
        Body nodes more than ``z_skip`` sd clear of the belly are not visited (each
        would change P by less than ``Phi(-z_skip)``).
    p_out, o_out, tilt_out, safe_out, eval_out : (rows, cols) output arrays
        P(safe), orientation index (-1: none), tilt (rad) of the reported orientation,
        deterministically safe in some orientation, evaluated (body inside and known).
    per_o : bool
        Also fill ``p_o``, ``tilt_o``, ``safe_o`` ((O, rows, cols)).
    """
    for r in prange(z.shape[0]):
        # np.int64(r): one specialisation of the row (prange's index is uint64 in the
        # parallel loop and int64 where numba first types it; see core._jit)
        _psafe_row(np.int64(r), z, sig, F, Fs, B, Bs, BB, BBarg, BBs, Mdisc, unk, P, PB, s, pad_di, pad_dj, coef, lam_max, grad_norm, diag_t, legs,
                   tile_i, tile_f, tile_start, pix, blk_i, blk_f, blk_start, body_r_m, body_r2, margin, clearance, tan_tol, worst,
                   z_cut, z_skip, p_out, o_out, tilt_out, safe_out, eval_out, per_o, p_o, tilt_o, safe_o)


@njit(parallel=True)
def lander_clearance(z, F, B, Barg, o_map, P, T, s, pad_di, pad_dj, coef, diag_t, legs, body_r2,
                     tile_i, tile_f, tile_in, tile_start, pix, clearance):
    """Exact belly clearance of each cell in the orientation ``o_map[r, c]``.

    ``clearance - max over body nodes (z - roof)`` with the roof of the measured pads'
    standing diagonal (``_exact_height``); NaN where ``o_map < 0`` or a pad is unknown.

    Returns
    -------
    (rows, cols) float array, m
    """
    rows, cols = z.shape
    L = legs
    NT = tile_i.shape[0]
    out = np.full((rows, cols), np.nan)
    for r in prange(rows):
        h = np.empty(L)
        sp = np.empty(L)
        cS = np.zeros(L)
        ub = np.empty(NT)
        for c in range(cols):
            o = o_map[r, c]
            if o < 0:
                continue
            known, _ = _pads(F, F, np.int64(r), c, o, pad_di, pad_dj, L, h, sp)
            if not known:
                continue
            ka, kb, _, _, _ = _resting(h, diag_t, o, L, cS)
            z0a, gxa, gya = _plane(coef, o, ka, h, L)
            z0b, gxb, gyb = _plane(coef, o, kb, h, L)
            out[r, c] = clearance - _exact_height(z, B, Barg, np.int64(r), c, P, T, s, body_r2, tile_i, tile_f,
                                                  tile_in, tile_start, pix, z0a, gxa, gya, z0b, gxb, gyb, ub)
    return out
