"""Lander-aware probabilistic safety: P(safe) per cell, ALHAT-class (issue 10).

For every cell of a DEM and every lander orientation of a sweep, the touchdown rule of a
``lunarhda.lander.Lander``:

1. **Pad contacts.** Each pad rests on the highest DEM node under it: one *footpad map*
   (the maximum over the pad disc, every node whose cell overlaps the disc) serves every
   orientation; a pad is read at the node nearest its centre.
2. **Resting plane.** Three legs: the plane through the three contacts. Four legs: the
   lander stands on the diagonal that is higher where the two diagonals cross (the other
   two pads are then not above the plane of any three: it can rock onto either), and
   the rule takes the *worse* of the two rocking planes: the larger tilt, and under the
   body the lower of the two (a roof along the diagonal).
3. **Tilt** ``arctan |grad plane|`` against ``Lander.tilt_tolerance_rad``.
4. **Belly clearance**: ``clearance_m - max over body nodes of (z - resting plane)``; a
   node higher than the clearance above the plane strikes the body.

A site is deterministically safe for an orientation when tilt <= tolerance and
clearance >= 0. The maps report the best orientation (the lander yaws to it before
touchdown; ``orientation_rule="worst"`` reports the worst, as ALHAT's patent and pydem
do when yaw is not controlled). Ties in P go to the larger guaranteed margin.

**P(safe), analytic.** Heights are independent Gaussians with the per-node sigma of
``lunarhda.sampling``. Pad contact heights are Gaussian with the footpad maximum as mean
and the sigma of the node that holds it (ALHAT's footpad map). Then, per orientation:

* a rocking plane's gradient is linear in its three pad heights, so exactly Gaussian;
  its norm is approximated as Gaussian (``core.psafe.norm_moments``: exact as the tilt
  grows against its sd, conservative for a nearly level site);
* a body node's margin ``m_j = clearance - (z_j - plane(x_j))`` is Gaussian, of variance
  ``sigma_j^2 + lambda(x_j)^T Sigma lambda(x_j)`` (``plane(x) = lambda(x) . h``);
* all these margins follow the same pads and are correlated: the margin most likely to
  fail is the common factor ``U``, every other uncertain margin enters through its
  correlation with ``U`` (one-factor model; one Gauss-Legendre quadrature over ``U``,
  ``core.psafe.joint_probability``); with two uncertain tilts only, their bivariate normal
  probability; with one uncertain margin, the plain product;
* four legs: which diagonal stands is uncertain too (``S = h02(X) - h13(X)`` is Gaussian):
  where it matters, ``P = sum over both diagonals of P(it stands) P(safe | it stands)``,
  the pads conditioned on each by Gaussian conditioning on the truncation.

Unknown footprints (an unknown node under the body, a pad off the map or unknown) have
P = 0. The kernel evaluates this model to about ``core.psafe.P_EPS = 1e-4``: margins
beyond ``Z_CUT`` sd count as certain, body nodes beyond ``Z_SKIP`` sd are not visited,
and the bounds that decide it (whole body by its exact disc maximum, blocks and tiles by
their box maxima) are exact; ``lander_safety_reference`` is the per-cell NumPy oracle
without any of these shortcuts. ``lander_safety_monte_carlo`` is the slow reference:
DEM realisations through the deterministic rule.

**Departures from Ivanov, Huertas & Carson (AIAA 2013) and from pydem's ``alhat``.**

* sigma is per node (from the sampling model), not one DEM-wide sigma;
* the slope test is probabilistic too (pydem thresholds the measured slope), and the
  body nodes' variance includes the resting plane's own uncertainty (pydem uses the node
  sigma alone, times the plane normal's z component);
* four legs: both rocking planes, the worse of the two, and the uncertainty of which
  diagonal stands;
* correlations through the pads are modelled by one factor; ALHAT multiplies the nodes'
  probabilities as if independent (its eq. 13), pydem takes their minimum;
* the belly is a disc of ``body_radius_m`` (the same nodes for every orientation); pydem
  checks the square between the pad centres;
* the pad contact keeps ALHAT's footpad map. A Monte Carlo that redraws every node under
  a pad (``pad_noise="dem"``) raises the maximum of several comparable nodes (the
  noisy-max bias) and narrows it; on a measured DEM, whose maximum already carries that
  bias once, this counts the noise twice, so the analytic model does not follow it.
  ``pad_noise="footpad"`` draws the model's own random variables and is what the
  analytic P is checked against;
* ALHAT's smoothing of the safety map by the navigation error is the designation's
  business (phase 2).

Geometry is rasterised at the DEM's cell: pad centres move to the nearest node (at most
``cell_size_m / sqrt(2)``; a known plane is still recovered exactly, because every pad
reads its own footpad maximum the same way) and body nodes are those whose centre lies
within ``body_radius_m``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np

from ._validate import as_rng, in_range, one_of, positive_int
from .core.psafe import (box_max, box_max_coarse, count_in_disc, disc_max, footpad_max, lander_clearance,
                         lander_psafe)
from .lander import Lander, get_lander
from .terrain import Dem

__all__ = ["PsafeConfig", "LanderSafety", "MonteCarloSafety", "LanderGeometry", "lander_geometry",
           "LanderSiteProbability",
           "lander_safety", "lander_safety_reference", "lander_safety_monte_carlo",
           "ORIENTATION_RULES", "PAD_NOISE"]

ORIENTATION_RULES = ("best", "worst")
PAD_NOISE = ("footpad", "dem")
#: finer sweeps than this only repeat orientations (pads are placed on the grid) and
#: cost memory per orientation
MIN_ORIENTATION_STEP_DEG = 0.1
Z_CUT = 4.75   # margins further than this many sd from 0 count as certain (Phi(-4.75) = 1e-6)
Z_SKIP = 5.0   # body nodes this many sd clear of the belly are not visited (Phi(-5) = 3e-7 each)


@dataclass(frozen=True)
class PsafeConfig:
    """Orientation sweep and orientation rule.

    Parameters
    ----------
    orientation_step_rad : float, rad
        Sweep step (15 deg). The sweep covers one symmetry period of the lander
        (``2 pi / legs``): every 15 deg over 360 deg is, for four legs, the six distinct
        orientations 0, 15, ..., 75 deg.
    orientation_rule : {"best", "worst"}
        Which orientation a cell reports: the highest P(safe) (the lander chooses its
        yaw) or the lowest (yaw not controlled).
    """

    orientation_step_rad: float = math.radians(15.0)
    orientation_rule: str = "best"

    def __post_init__(self):
        in_range("orientation_step_rad", self.orientation_step_rad, math.radians(MIN_ORIENTATION_STEP_DEG),
                 2.0 * math.pi / 3.0)
        one_of("orientation_rule", self.orientation_rule, ORIENTATION_RULES)

    def orientations_rad(self, lander: Lander) -> np.ndarray:
        """Orientations of the sweep in ``[0, 2 pi / legs)``, rad."""
        period = lander.symmetry_rad
        n = max(1, int(math.ceil(period / self.orientation_step_rad - 1e-9)))
        return np.arange(n) * self.orientation_step_rad


@dataclass(frozen=True, eq=False)
class LanderGeometry:
    """The lander rasterised on a grid of ``cell_size_m`` for a set of orientations.

    Attributes
    ----------
    orientations_rad : (O,) float array
    pad_di, pad_dj : (O, L) int arrays
        Node offsets (row, column) of each pad centre.
    pad_xy_m : (O, L, 2) float arrays, m
        The same as positions (x = column, y = row).
    pad_mask : (K, 2) int array
        Offsets of the nodes under a pad centred on a node.
    body : (NB, 2) int array
        Offsets of the body nodes.
    triangles : (NTRI, 3) int array
        Pads of each candidate plane (four legs: (0,1,2), (0,2,3) on diagonal 0-2 and
        (0,1,3), (1,2,3) on diagonal 1-3).
    coef : (O, NTRI, 3, L) float array
        Plane value and gradient as linear functions of the pad heights.
    diag_t : (O, 2) float array
        Where the diagonals cross (fractions along 0-2 and 1-3).
    lam_max : (O, NTRI) float array
        ``max over body nodes of sum_p lambda_p(x)^2``.
    margin : int
        Cells closer to the map edge than this (the body radius in nodes) are not
        evaluated; pads off the map make that orientation unknown.
    body_radius_nodes : float
    pad_position_error_m : float, m
        Largest distance between a rasterised pad centre and the true one.
    """

    cell_size_m: float
    orientations_rad: np.ndarray
    pad_di: np.ndarray
    pad_dj: np.ndarray
    pad_xy_m: np.ndarray
    pad_mask: np.ndarray
    body: np.ndarray
    triangles: np.ndarray
    coef: np.ndarray
    diag_t: np.ndarray
    lam_max: np.ndarray
    margin: int
    body_radius_nodes: float
    pad_position_error_m: float

    @property
    def pad_segments(self):
        """The pad mask as row segments ``(di, j0, j1)`` (int arrays), for ``footpad_max``."""
        m = self.pad_mask
        di = np.unique(m[:, 0])
        j0 = np.array([m[m[:, 0] == d, 1].min() for d in di])
        j1 = np.array([m[m[:, 0] == d, 1].max() for d in di])
        return di.astype(np.int64), j0.astype(np.int64), j1.astype(np.int64)

    @property
    def grad_norm(self) -> np.ndarray:
        """(O, NTRI) norm of each plane gradient's coefficients on the pad heights."""
        return np.sqrt(np.sum(self.coef[:, :, 1:, :] ** 2, axis=(2, 3)))



def _triangles(legs: int) -> np.ndarray:
    if legs == 3:
        return np.array([[0, 1, 2]])
    return np.array([[0, 1, 2], [0, 2, 3], [0, 1, 3], [1, 2, 3]])


def _pad_mask(radius_m: float, s: float) -> np.ndarray:
    """Nodes whose cell (side s) overlaps a disc of ``radius_m`` centred on a node."""
    k = int(math.ceil(radius_m / s + 0.5)) + 1
    di, dj = np.mgrid[-k:k + 1, -k:k + 1]
    gx = np.maximum(np.abs(dj) * s - 0.5 * s, 0.0)
    gy = np.maximum(np.abs(di) * s - 0.5 * s, 0.0)
    inside = gx * gx + gy * gy < radius_m * radius_m * (1.0 - 1e-9)
    inside[k, k] = True
    return np.column_stack([di[inside], dj[inside]]).astype(np.int64)


def _body_nodes(radius_m: float, s: float) -> np.ndarray:
    k = int(math.floor(radius_m / s + 1e-9))
    di, dj = np.mgrid[-k:k + 1, -k:k + 1]
    inside = (di * di + dj * dj) * s * s <= radius_m * radius_m * (1.0 + 1e-12)
    return np.column_stack([di[inside], dj[inside]]).astype(np.int64)


@lru_cache(maxsize=32)
def _geometry_cached(lander: Lander, s: float, orients: tuple) -> LanderGeometry:
    L = lander.legs
    th = np.asarray(orients, dtype=float)
    ang = th[:, None] + np.arange(L)[None, :] * lander.symmetry_rad
    x = lander.pad_radius_m * np.cos(ang)
    y = lander.pad_radius_m * np.sin(ang)
    pad_dj = np.rint(x / s).astype(np.int64)
    pad_di = np.rint(y / s).astype(np.int64)
    xy = np.stack([pad_dj * s, pad_di * s], axis=-1)
    pos_err = float(np.max(np.hypot(xy[..., 0] - x, xy[..., 1] - y)))
    tri = _triangles(L)
    O = th.size
    coef = np.zeros((O, tri.shape[0], 3, L))
    body = _body_nodes(lander.body_radius_m, s)
    bx = body[:, 1] * s
    by = body[:, 0] * s
    lam_max = np.zeros((O, tri.shape[0]))
    for o in range(O):
        for t, (a, b, c) in enumerate(tri):
            M = np.array([[1.0, xy[o, p, 0], xy[o, p, 1]] for p in (a, b, c)])
            area2 = abs(np.linalg.det(M))
            ideal = 2.0 * (0.5 * L * lander.pad_radius_m ** 2 * math.sin(lander.symmetry_rad)) / (L - 2)
            if not area2 > 0.25 * ideal:
                raise ValueError(f"cell_size_m {s:g} m is too coarse for a lander with pads at "
                                 f"{lander.pad_radius_m:g} m: its pads collapse on the grid")
            Minv = np.linalg.inv(M)       # rows: value at origin, d/dx, d/dy per pad height
            for i, p in enumerate((a, b, c)):
                coef[o, t, :, p] = Minv[:, i]
            lam = coef[o, t, 0][None, :] + coef[o, t, 1][None, :] * bx[:, None] + coef[o, t, 2][None, :] * by[:, None]
            lam_max[o, t] = float(np.max(np.sum(lam * lam, axis=1)))
    diag_t = np.zeros((O, 2))
    if L == 4:
        for o in range(O):
            p0, p1, p2, p3 = xy[o]
            A = np.column_stack([p2 - p0, -(p3 - p1)])
            ta, tb = np.linalg.solve(A, p1 - p0)
            diag_t[o] = (ta, tb)
    mask = _pad_mask(0.5 * lander.pad_diameter_m, s)
    kb = int(np.max(np.abs(body))) if body.size else 0
    return LanderGeometry(s, th, pad_di, pad_dj, xy, mask, body, tri, coef, diag_t, lam_max,
                          kb, lander.body_radius_m / s, pos_err)


def lander_geometry(lander, cell_size_m: float, config: PsafeConfig = PsafeConfig()) -> LanderGeometry:
    """Rasterise a lander for a grid (cached)."""
    lan = get_lander(lander)
    s = float(cell_size_m)
    return _geometry_cached(lan, s, tuple(config.orientations_rad(lan).tolist()))


def _tiles(body: np.ndarray, T: int, s: float, r2: float):
    """Group body nodes into T x T boxes (tiles) and the tiles into 3 x 3 blocks.

    Returns
    -------
    tile_i : (NT, 2) int array
        Each box's top-left offset (row, column); tiles sorted by block.
    tile_f : (NT, 4) float array, m
        Box centre (x, y) and half extents (x, y).
    tile_in : (NT,) bool array
        The whole box lies under the body.
    tile_start : (NT + 1,) int array
    pix : (NB, 2) int array
        Body nodes grouped by tile.
    blk_i : (NK, 2) int array
        Each block's box top-left offset.
    blk_f : (NK, 4) float array, m
        Block box centre (x, y) and half extents (x, y).
    blk_start : (NK + 1,) int array
        Tiles of block ``k`` are ``blk_start[k]:blk_start[k + 1]``.
    """
    k = int(np.max(np.abs(body))) if body.size else 0
    ti = (body[:, 0] + k) // T
    tj = (body[:, 1] + k) // T
    bi, bj = ti // 3, tj // 3
    order = np.lexsort((body[:, 1], body[:, 0], tj, ti, bj, bi))
    ti, tj, bi, bj = ti[order], tj[order], bi[order], bj[order]
    pix = np.ascontiguousarray(body[order])
    tkey = ti * 100000 + tj
    first = np.flatnonzero(np.r_[True, tkey[1:] != tkey[:-1]])
    tile_start = np.append(first, tkey.size).astype(np.int64)
    i0 = ti[first] * T - k
    j0 = tj[first] * T - k
    half = 0.5 * (T - 1) * s
    tile_f = np.column_stack([(j0 + 0.5 * (T - 1)) * s, (i0 + 0.5 * (T - 1)) * s,
                              np.full(first.size, half), np.full(first.size, half)])
    # a box lies under the body when its farthest corner does
    far_i = np.maximum(np.abs(i0), np.abs(i0 + T - 1))
    far_j = np.maximum(np.abs(j0), np.abs(j0 + T - 1))
    tile_in = far_i * far_i + far_j * far_j <= r2
    bkey = bi[first] * 100000 + bj[first]
    bfirst = np.flatnonzero(np.r_[True, bkey[1:] != bkey[:-1]])
    blk_start = np.append(bfirst, bkey.size).astype(np.int64)
    # a block's box is the whole 3T x 3T square (what its box maximum covers)
    bi0 = bi[first][bfirst] * 3 * T - k
    bj0 = bj[first][bfirst] * 3 * T - k
    bhalf = 0.5 * (3 * T - 1) * s
    blk_f = np.column_stack([(bj0 + 0.5 * (3 * T - 1)) * s, (bi0 + 0.5 * (3 * T - 1)) * s,
                             np.full(bfirst.size, bhalf), np.full(bfirst.size, bhalf)])
    return (np.ascontiguousarray(np.column_stack([i0, j0]).astype(np.int64)), np.ascontiguousarray(tile_f),
            tile_in, tile_start, pix, np.ascontiguousarray(np.column_stack([bi0, bj0]).astype(np.int64)),
            np.ascontiguousarray(blk_f), blk_start)


def _auto_tile(n_body: int) -> int:
    return int(max(1, min(8, round(math.sqrt(n_body) / 10.0))))


@dataclass(frozen=True, eq=False)
class LanderSafety:
    """P(safe) and the touchdown rule on a DEM.

    Attributes
    ----------
    p_safe : (rows, cols) float array
        P(safe) of the reported orientation (best unless ``orientation_rule="worst"``);
        0 where the footprint is unknown or leaves the map.
    orientation_index : (rows, cols) int array
        Index into ``orientations_rad`` of that orientation (-1 where not evaluated).
    tilt_rad : (rows, cols) float array, rad
        Its resting-plane tilt (worse rocking plane), NaN where not evaluated.
    safe : (rows, cols) bool array
        Deterministically safe in at least one orientation.
    evaluated : (rows, cols) bool array
        Body inside the map and known (pads may still be unknown in some orientations).
    orientations_rad : (O,) float array
    per_orientation : dict or None
        ``{"p_safe", "tilt_rad", "clearance_m", "safe"}`` of shape (O, rows, cols) when asked.
    lander : Lander
    config : PsafeConfig
    cell_size_m : float

    ``clearance_m`` (the reported orientation's belly clearance, m) is computed exactly on
    first access (a branch and bound over the body of every cell: about as long again as
    the P(safe) map); ``clearance_at(row, col)`` gives one cell's.
    """

    p_safe: np.ndarray
    orientation_index: np.ndarray
    tilt_rad: np.ndarray
    safe: np.ndarray
    evaluated: np.ndarray
    orientations_rad: np.ndarray
    per_orientation: dict | None
    lander: Lander
    config: PsafeConfig
    cell_size_m: float
    _pre: object = field(default=None, repr=False)
    _F: object = field(default=None, repr=False)

    @property
    def orientation_rad(self) -> np.ndarray:
        """(rows, cols) reported orientation, rad (NaN where none)."""
        o = self.orientation_index
        return np.where(o >= 0, self.orientations_rad[np.maximum(o, 0)], np.nan)

    @property
    def orientation_deg(self) -> np.ndarray:
        return np.rad2deg(self.orientation_rad)

    @property
    def tilt_deg(self) -> np.ndarray:
        return np.rad2deg(self.tilt_rad)

    @cached_property
    def clearance_m(self) -> np.ndarray:
        """(rows, cols) belly clearance of the reported orientation, m: ``clearance -
        max(z - resting plane)`` under the body (negative: the body strikes); NaN where
        not evaluated."""
        o = np.where(np.isfinite(self.tilt_rad), self.orientation_index, -1)
        return _clearance(self._pre, self._F, o)

    def clearance_at(self, row: int, col: int) -> float:
        """Belly clearance (m) of one cell in its reported orientation (NaN if none)."""
        rows, cols = self.p_safe.shape
        o = np.full((rows, cols), -1, dtype=np.int64)
        if np.isfinite(self.tilt_rad[row, col]):
            o[row, col] = self.orientation_index[row, col]
        return float(_clearance(self._pre, self._F, o)[row, col])

    def at(self, row: int, col: int) -> dict:
        """JSON-ready values of one cell: ``p_safe``, ``orientation_deg``, ``tilt_deg``,
        ``clearance_m``, ``safe`` (None where not defined)."""
        def f(v):
            v = float(v)
            return v if math.isfinite(v) else None
        return {"p_safe": f(self.p_safe[row, col]), "orientation_deg": f(self.orientation_deg[row, col]),
                "tilt_deg": f(self.tilt_deg[row, col]), "clearance_m": f(self.clearance_at(row, col)),
                "safe": bool(self.safe[row, col])}


def _prepare(dem, sigma_m):
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    z = dem.z_m
    sig = np.asarray(sigma_m, dtype=float)
    if sig.ndim == 0:
        sig = np.full(z.shape, float(sig))
    if sig.shape != z.shape:
        raise ValueError(f"sigma_m must be a scalar or have the DEM's shape {z.shape}, got {sig.shape}")
    if (sig < 0).any():
        raise ValueError(f"sigma_m must be >= 0, got {int((sig < 0).sum())} negative values "
                         f"(min {float(np.nanmin(sig)):g})")
    unknown = ~np.isfinite(z) | ~np.isfinite(sig)
    zk = np.where(unknown, np.nan, z)
    sk = np.where(unknown, 0.0, sig)
    return np.ascontiguousarray(zk), np.ascontiguousarray(sk)


@dataclass(frozen=True, eq=False)
class _Prepared:
    """What the kernels need for one DEM, lander and sweep."""

    zk: np.ndarray
    sk: np.ndarray
    geo: LanderGeometry
    lander: Lander
    T: int
    P: int
    B: np.ndarray
    Barg: np.ndarray
    Bs: np.ndarray
    PB: int
    BB: np.ndarray
    BBarg: np.ndarray
    BBs: np.ndarray
    Md: np.ndarray
    unk: np.ndarray
    tiles: tuple
    body_r_m: float
    r2: float


def _prepare_kernels(zk, sk, geo: LanderGeometry, lan: Lander, tile_nodes: int | None) -> _Prepared:
    body = geo.body
    T = positive_int("tile_nodes", tile_nodes, 1) if tile_nodes is not None else _auto_tile(body.shape[0])
    r2 = geo.body_radius_nodes ** 2 * (1.0 + 1e-12)
    tiles = _tiles(body, T, geo.cell_size_m, r2)
    if T > 85:
        raise ValueError(f"tile_nodes must be <= 85, got {T}")
    P = 3 * T                   # both box maps share one padding (the blocks' reach)
    B, Barg, Bs = box_max(np.pad(zk, P, constant_values=np.nan), np.pad(sk, P, constant_values=0.0), T)
    PB = P
    BB, BBarg, BBs = box_max_coarse(B, Barg, Bs, T)
    kb = int(np.max(np.abs(body)))
    seg_di = np.arange(-kb, kb + 1)
    seg_w = np.array([int(np.max(np.abs(body[body[:, 0] == d, 1]))) for d in seg_di])
    unknown = ~np.isfinite(zk)
    unk = count_in_disc(unknown, seg_di, -seg_w, seg_w) if unknown.any() else np.zeros(zk.shape, np.int64)
    Md = disc_max(zk, seg_di, seg_w)
    body_r_m = float(np.max(np.hypot(body[:, 0], body[:, 1]))) * geo.cell_size_m
    return _Prepared(zk, sk, geo, lan, T, P, B, Barg, Bs, PB, BB, BBarg, BBs, Md, unk, tiles, body_r_m, r2)


def _psafe(pre: _Prepared, F, Fs, cfg: PsafeConfig, per_orientation: bool):
    geo, lan = pre.geo, pre.lander
    rows, cols = pre.zk.shape
    O = geo.orientations_rad.size
    shape = (rows, cols)
    p_out = np.zeros(shape)
    o_out = np.full(shape, -1, dtype=np.int64)
    tilt_out = np.full(shape, np.nan)
    safe_out = np.zeros(shape, dtype=np.bool_)
    eval_out = np.zeros(shape, dtype=np.bool_)
    po_shape = (O, rows, cols) if per_orientation else (1, 1, 1)
    p_o = np.zeros(po_shape)
    tilt_o = np.full(po_shape, np.nan)
    safe_o = np.zeros(po_shape, dtype=np.bool_)
    tile_i, tile_f, _, tile_start, pix, blk_i, blk_f, blk_start = pre.tiles
    lander_psafe(pre.zk, pre.sk, F, Fs, pre.B, pre.Bs, pre.BB, pre.BBarg, pre.BBs, pre.Md, pre.unk,
                 pre.P, pre.PB,
                 geo.cell_size_m, geo.pad_di,
                 geo.pad_dj, geo.coef, geo.lam_max, geo.grad_norm, geo.diag_t, lan.legs, tile_i, tile_f,
                 tile_start, pix, blk_i, blk_f, blk_start, pre.body_r_m, pre.r2, geo.margin, lan.clearance_m, math.tan(lan.tilt_tolerance_rad),
                 cfg.orientation_rule == "worst", Z_CUT, Z_SKIP, p_out, o_out, tilt_out, safe_out,
                 eval_out, per_orientation, p_o, tilt_o, safe_o)
    return p_out, o_out, tilt_out, safe_out, eval_out, (p_o, tilt_o, safe_o)


def _clearance(pre: _Prepared, F, o_map) -> np.ndarray:
    geo, lan = pre.geo, pre.lander
    tile_i, tile_f, tile_in, tile_start, pix, _, _, _ = pre.tiles
    return lander_clearance(pre.zk, F, pre.B, pre.Barg, np.ascontiguousarray(o_map, dtype=np.int64), pre.P,
                            pre.T, geo.cell_size_m, geo.pad_di, geo.pad_dj, geo.coef, geo.diag_t, lan.legs,
                            pre.r2, tile_i, tile_f, tile_in, tile_start, pix, lan.clearance_m)


def lander_safety(dem: Dem, sigma_m, lander="thesis", config=None, *,
                  per_orientation: bool = False, tile_nodes: int | None = None) -> LanderSafety:
    """P(safe) of a lander on every cell of a DEM (module docstring).

    Parameters
    ----------
    dem : Dem
        Uniform DEM, NaN = unknown.
    sigma_m : float or (rows, cols) float array, m
        Per-node height sigma (``Regridded.height_sigma_m``, ``DemAccumulator.sampling()``)
        or one value for the whole DEM; inf or NaN marks a node unknown.
    lander : Lander, preset name or .json/.yaml path
    config : PsafeConfig or None
        None: ``PsafeConfig()`` (every 15 deg, best orientation).
    per_orientation : bool
        Also return every orientation's P(safe), tilt, clearance and verdict.
    tile_nodes : int or None
        Tile size of the body bounds, nodes (speed only: tilt, clearance and verdicts do
        not depend on it, P within ``core.psafe.P_EPS``); None chooses.

    Returns
    -------
    LanderSafety
    """
    lan = get_lander(lander)
    config = PsafeConfig() if config is None else config
    if not isinstance(config, PsafeConfig):
        raise TypeError(f"config must be a PsafeConfig, got {type(config).__name__}")
    zk, sk = _prepare(dem, sigma_m)
    geo = lander_geometry(lan, dem.cell_size_m, config)
    F, Fs = footpad_max(zk, sk, *geo.pad_segments)
    pre = _prepare_kernels(zk, sk, geo, lan, tile_nodes)
    p, o, tilt, safe, ev, per = _psafe(pre, F, Fs, config, per_orientation)
    per_d = None
    if per_orientation:
        O = geo.orientations_rad.size
        clr = np.stack([_clearance(pre, F, np.where(np.isfinite(per[1][k]), k, -1)) for k in range(O)])
        per_d = {"p_safe": per[0], "tilt_rad": per[1], "clearance_m": clr, "safe": per[2]}
    return LanderSafety(p, o, tilt, safe, ev, geo.orientations_rad, per_d, lan, config, dem.cell_size_m,
                        pre, F)


@dataclass(frozen=True, eq=False)
class MonteCarloSafety:
    """Monte Carlo P(safe): the fraction of DEM realisations in which the rule says safe.

    Attributes
    ----------
    p_safe : (rows, cols) float array
        Best (or worst) orientation's fraction.
    p_orientation : (O, rows, cols) float array
        Each orientation's fraction.
    stderr : (O, rows, cols) float array
        Binomial standard error of ``p_orientation``, ``sqrt(p (1 - p) / n)``.
    n_samples : int
    pad_noise : str
    """

    p_safe: np.ndarray
    p_orientation: np.ndarray
    stderr: np.ndarray
    n_samples: int
    pad_noise: str


def lander_safety_monte_carlo(dem: Dem, sigma_m, lander="thesis", config=None, *,
                              n_samples: int = 2000, rng=None, pad_noise: str = "footpad") -> MonteCarloSafety:
    """Slow reference for the analytic P(safe): realisations through the deterministic rule.

    Each realisation draws every node ``z + sigma eps`` (independent standard normals)
    and applies the rule of ``lander_safety`` with no uncertainty; P is the fraction of
    safe realisations per orientation, and the map takes the best (worst) orientation's
    fraction.

    Parameters
    ----------
    dem, sigma_m, lander
        As in ``lander_safety``.
    config : PsafeConfig or None
        None: ``PsafeConfig()`` (every 15 deg, best orientation).
    pad_noise : {"footpad", "dem"}
        ``"footpad"``: pad contacts are the footpad maxima of the *measured* DEM plus
        ``sigma_at_max eps`` (the analytic model's random variables); ``"dem"``: pad
        contacts are the maxima of the realised DEM (counts the noisy-max bias, see the
        module docstring).
    n_samples : int
    rng : Generator, int or None

    Returns
    -------
    MonteCarloSafety
    """
    lan = get_lander(lander)
    config = PsafeConfig() if config is None else config
    if not isinstance(config, PsafeConfig):
        raise TypeError(f"config must be a PsafeConfig, got {type(config).__name__}")
    one_of("pad_noise", pad_noise, PAD_NOISE)
    n = positive_int("n_samples", n_samples, 1)
    rng = as_rng(rng)
    zk, sk = _prepare(dem, sigma_m)
    geo = lander_geometry(lan, dem.cell_size_m, config)
    F0, Fs0 = footpad_max(zk, sk, *geo.pad_segments)
    rows, cols = zk.shape
    O = geo.orientations_rad.size
    # realisations side by side in one mosaic, separated by unknown columns wider than
    # any footprint, so that one kernel call serves many (each block sees only itself)
    reach = int(np.max(np.abs(geo.pad_mask))) + int(max(np.max(np.abs(geo.pad_di)), np.max(np.abs(geo.pad_dj))))
    gap = max(geo.margin, reach) + 1
    width = cols + gap
    per_batch = int(max(1, min(n, 2_000_000 // (rows * width))))
    count = np.zeros((O, rows, cols))
    done = 0
    while done < n:
        k = min(per_batch, n - done)
        zr = np.full((rows, k * width), np.nan)
        Fr = np.full((rows, k * width), np.nan)
        for b in range(k):
            blk = np.s_[:, b * width:b * width + cols]
            zr[blk] = zk + sk * rng.standard_normal(zk.shape)
            if pad_noise == "footpad":
                Fr[blk] = F0 + np.where(np.isfinite(F0), Fs0, 0.0) * rng.standard_normal(zk.shape)
        zero = np.zeros_like(zr)
        if pad_noise == "dem":
            Fr, _ = footpad_max(zr, zero, *geo.pad_segments)
        *_, per = _psafe(_prepare_kernels(zr, zero, geo, lan, None), Fr, zero, config, True)
        safe = per[2]
        for b in range(k):
            count += safe[:, :, b * width:b * width + cols]
        done += k
    p_o = count / n
    p = p_o.min(axis=0) if config.orientation_rule == "worst" else p_o.max(axis=0)
    return MonteCarloSafety(p, p_o, np.sqrt(p_o * (1.0 - p_o) / n), n, pad_noise)


def lander_safety_reference(dem: Dem, sigma_m, lander="thesis", config: PsafeConfig = PsafeConfig(),
                            cells=None) -> dict:
    """Slow per-cell NumPy oracle of ``lander_safety`` (every orientation, no pruning).

    Written from the definitions, independently of the kernel: pad nodes by the
    cell-overlaps-disc test, the resting diagonal by "the fourth pad is not above the
    plane of the other three", planes by ``numpy.linalg.inv``, the body maximum over every
    body node, and the analytic P as one ``scipy.integrate.quad`` over the common factor
    with every body node in it (the kernel skips what cannot matter: it agrees to about
    ``1e-4``).

    Parameters
    ----------
    cells : iterable of (row, col) or None
        Cells to evaluate (default: all).

    Returns
    -------
    dict
        ``{(row, col): {"p_safe": (O,), "tilt_rad": (O,), "clearance_m": (O,), "safe": (O,)}}``,
        NaN / False / 0 where the footprint is not evaluable.
    """
    from scipy.special import ndtr

    lan = get_lander(lander)
    zk, sk = _prepare(dem, sigma_m)
    s = dem.cell_size_m
    rows, cols = zk.shape
    th = config.orientations_rad(lan)
    O = th.size
    L = lan.legs
    rp = 0.5 * lan.pad_diameter_m
    t_tol = math.tan(lan.tilt_tolerance_rad)
    C = lan.clearance_m
    ii, jj = np.mgrid[0:rows, 0:cols]
    if cells is None:
        cells = [(r, c) for r in range(rows) for c in range(cols)]
    out = {}
    for r, c in cells:
        res = {"p_safe": np.zeros(O), "tilt_rad": np.full(O, np.nan), "clearance_m": np.full(O, np.nan),
               "safe": np.zeros(O, bool)}
        out[(r, c)] = res
        dx = (jj - c) * s
        dy = (ii - r) * s
        body = dx * dx + dy * dy <= lan.body_radius_m ** 2 * (1 + 1e-12)
        kb = int(math.floor(lan.body_radius_m / s + 1e-9))
        if r - kb < 0 or c - kb < 0 or r + kb >= rows or c + kb >= cols or not np.isfinite(zk[body]).all():
            continue
        for o in range(O):
            ang = th[o] + np.arange(L) * 2 * math.pi / L
            pj = np.rint(lan.pad_radius_m * np.cos(ang) / s).astype(int)
            pi_ = np.rint(lan.pad_radius_m * np.sin(ang) / s).astype(int)
            h = np.zeros(L)
            sp = np.zeros(L)
            ok = True
            reach = int(math.ceil(rp / s + 0.5)) + 1
            for k in range(L):
                rc, cc = r + pi_[k], c + pj[k]
                vals, sigs = [], []
                for a in range(rc - reach, rc + reach + 1):
                    for b in range(cc - reach, cc + reach + 1):
                        ga = max(abs(b - cc) * s - 0.5 * s, 0.0)
                        gb = max(abs(a - rc) * s - 0.5 * s, 0.0)
                        if not (ga * ga + gb * gb < rp * rp * (1 - 1e-9) or (a == rc and b == cc)):
                            continue
                        if not (0 <= a < rows and 0 <= b < cols) or not np.isfinite(zk[a, b]):
                            ok = False          # a pad node off the map or unknown
                            break
                        vals.append(zk[a, b])
                        sigs.append(sk[a, b])
                    if not ok:
                        break
                if not ok:
                    break
                vals, sigs = np.array(vals), np.array(sigs)
                h[k] = vals.max()
                sp[k] = sigs[vals == h[k]].max()
            if not ok:
                continue
            X = np.column_stack([pj * s, pi_ * s])
            if L == 3:
                pairs = [((0, 1, 2),)]
            else:
                # rest on diagonal 0-2 unless pad 3 rises above the plane of pads 0, 1, 2
                M = np.column_stack([np.ones(3), X[[0, 1, 2]]])
                co = np.linalg.solve(M, h[[0, 1, 2]])
                on02 = not h[3] > co[0] + co[1] * X[3, 0] + co[2] * X[3, 1]
                pairs = [((0, 1, 2), (0, 2, 3)), ((0, 1, 3), (1, 2, 3))]
                if not on02:
                    pairs = pairs[::-1]
            lams = [[_plane_weights(X, tri, L) for tri in pair] for pair in pairs]
            grads = [lam[1:] @ h for lam in lams[0]]
            tdet = max(float(np.hypot(*g)) for g in grads)
            bx, by = dx[body], dy[body]
            zb, sb = zk[body], sk[body]
            roof = np.min([lam[0] @ h + (lam[1] @ h) * bx + (lam[2] @ h) * by for lam in lams[0]], axis=0)
            height = zb - roof
            res["tilt_rad"][o] = math.atan(tdet)
            res["clearance_m"][o] = C - float(height.max())
            res["safe"][o] = tdet <= t_tol and height.max() <= C
            Sig = np.diag(sp ** 2)
            p0 = _pair_probability(h, Sig, lams[0], bx, by, zb, sb, C, t_tol)
            if L == 4:
                a_, b_ = _diagonal_crossing(X)
                cS = np.array([1 - a_, -(1 - b_), a_, -b_])
                S = float(cS @ h)
                sdS = math.sqrt(float(cS @ Sig @ cS))
                if sdS > 0 and _P_EPS < p0 < 1 - _P_EPS and abs(S) < Z_CUT * sdS:
                    q = 1.0 if S >= 0 else -1.0
                    p0 = 0.0
                    for qq, lam in ((q, lams[0]), (-q, lams[1])):
                        beta = qq * S / sdS
                        lam_t = float(ndtr_pdf(beta) / ndtr(beta)) if ndtr(beta) > 0 else -beta
                        cw = Sig @ cS
                        hq = h + cw * qq * lam_t / sdS
                        Sq = Sig - lam_t * (lam_t + beta) / sdS ** 2 * np.outer(cw, cw)
                        p0 += float(ndtr(beta)) * _pair_probability(hq, Sq, lam, bx, by, zb, sb, C, t_tol)
            res["p_safe"][o] = p0
    return out


_P_EPS = 1e-4   # as core.psafe.P_EPS (the oracle states the model; this is its one shortcut)


def ndtr_pdf(x):
    return math.exp(-0.5 * x * x) / math.sqrt(2.0 * math.pi)


def _plane_weights(X: np.ndarray, tri, L: int) -> np.ndarray:
    """(3, L): plane value at the origin and gradient as linear functions of the pad heights."""
    M = np.column_stack([np.ones(3), X[list(tri)]])
    lam = np.zeros((3, L))
    lam[:, list(tri)] = np.linalg.inv(M)
    return lam


def _diagonal_crossing(X: np.ndarray):
    """Fractions along 0->2 and 1->3 where the diagonals of four pads cross."""
    A = np.column_stack([X[2] - X[0], -(X[3] - X[1])])
    return np.linalg.solve(A, X[1] - X[0])


def _norm_gauss(g, G):
    """Gaussian approximation of |g| for g ~ N(g, G) (as core.psafe.norm_moments)."""
    mn = float(np.hypot(*g))
    u = g / mn if mn > 0 else np.array([1.0, 0.0])
    sr2 = float(u @ G @ u)
    return math.sqrt(mn * mn + max(float(np.trace(G)) - sr2, 0.0)), math.sqrt(max(sr2, 0.0)), u


def _pair_probability(h, Sig, lam_pair, bx, by, zb, sb, C, t_tol) -> float:
    """The analytic model for one pair of rocking planes, every body node, by quadrature.

    Margins: each plane's tilt (a Gaussian norm, linear in the pads through its radial
    direction) and each body node's ``C - (z - roof)`` (linear through the plane weights,
    plus the node's noise). The margin of lowest z-score is the common factor ``U``; every
    other one is conditioned on ``U`` through its correlation; ``scipy.integrate.quad``.
    """
    from scipy.integrate import quad
    from scipy.special import ndtr

    margins = []                      # (mean, sd, loading on the pads, own noise var, det)
    for lam in lam_pair:
        A = lam[1:]
        g = A @ h
        m, sd, u = _norm_gauss(g, A @ Sig @ A.T)
        margins.append((t_tol - m, sd, -(u @ A), 0.0, t_tol - float(np.hypot(*g))))
    vals = [lam[0] @ h + (lam[1] @ h) * bx + (lam[2] @ h) * by for lam in lam_pair]
    pick = np.argmin(np.vstack(vals), axis=0)
    for j in range(bx.size):
        lam = lam_pair[pick[j]]
        lx = lam[0] + lam[1] * bx[j] + lam[2] * by[j]
        mj = C - (zb[j] - float(lx @ h))
        vj = sb[j] ** 2 + float(lx @ Sig @ lx)
        margins.append((mj, math.sqrt(vj), lx, sb[j] ** 2, mj))
    p = 1.0
    live = []
    for mj, sdj, a, e, det in margins:
        if sdj == 0:
            p *= float(det >= 0)
        else:
            live.append((mj, sdj, a))
    if not live or p == 0.0:
        return p
    f = int(np.argmin([mj / sdj for mj, sdj, a in live]))
    mf, sf, af = live[f]
    others = []
    for k, (mj, sdj, a) in enumerate(live):
        if k == f:
            continue
        rho = -float(a @ Sig @ af) / (sdj * sf)
        others.append((mj, sdj, min(max(rho, -0.999), 0.999)))

    def integrand(uu):
        v = ndtr_pdf(uu)
        for mj, sdj, r_ in others:
            v *= float(ndtr((mj + r_ * sdj * uu) / (sdj * math.sqrt(1 - r_ * r_))))
        return v
    hi = min(mf / sf, 12.0)
    if hi <= -12.0:
        return 0.0
    val, _ = quad(integrand, -12.0, hi, limit=200, epsabs=1e-10)
    return p * float(val)


@dataclass(frozen=True)
class LanderSiteProbability:
    """P(safe) of a lander at a region-map site (``regionmap.SiteProbability``).

    ``regionmap.map_region(..., site_probability=LanderSiteProbability("thesis"))`` fills
    the sites' ``p_safe`` column: the patch of the DTM around each site goes through
    ``lander_safety`` and the site's node is read (best orientation).

    Parameters
    ----------
    lander : Lander, preset name or file
    height_sigma_m : float or None, m
        Height sigma of the DTM's nodes; None = ``EmpiricalNoise().estimate_dem`` of each
        patch (errs large: relief counts as noise).
    config : PsafeConfig
    margin_m : float, m
        Patch radius beyond the lander's extent.
    """

    lander: object = "thesis"
    height_sigma_m: float | None = None
    config: PsafeConfig = PsafeConfig()
    margin_m: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "lander", get_lander(self.lander))
        if self.height_sigma_m is not None:
            from .units import check_height_sigma

            check_height_sigma(self.height_sigma_m)
        in_range("margin_m", self.margin_m, 0.0, 1e6)

    @property
    def patch_radius_m(self) -> float:
        return self.lander.extent_m + self.margin_m

    def __call__(self, site, patch: Dem) -> float:
        from .sampling import EmpiricalNoise

        s = patch.cell_size_m
        u = patch.crs_unit_m
        r = int(round((site.y * u - patch.origin_m[1]) / s))
        c = int(round((site.x * u - patch.origin_m[0]) / s))
        rows, cols = patch.shape
        if not (0 <= r < rows and 0 <= c < cols):
            raise ValueError(f"site ({site.x}, {site.y}) lies outside its patch")
        sigma = (self.height_sigma_m if self.height_sigma_m is not None
                 else EmpiricalNoise().estimate_dem(patch.z_m))
        return float(lander_safety(patch, sigma, self.lander, self.config).p_safe[r, c])
