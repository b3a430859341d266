"""Detection limits: the smallest rock and slope the grid's sampling lets the maps see.

The rock map (thesis section 2.5) flags a cell when its roughness ``|Z - Z_s|``
(eq. 13) exceeds the tolerance ``R_thr``. ``Z`` at a node is the bilinear-weighted mean
of the returns around it (eq. 3-4), so a rock narrower than the return spacing shows up
only through the few returns that hit it, diluted by the others::

    Z_k - ground = H * g_k,     g_k = sum_i w_ik p(x_i - c) / sum_i w_ik

with ``H`` the rock's height, ``p`` its normalised profile (a half-ellipsoid,
``sqrt(1 - (r / a)^2)``, the rocks of ``terrain.add_rocks``), ``c`` its centre and
``w_ik`` the eq. 3 tent weights of return ``i`` on node ``k``. The *gain*
``G = max_k g_k`` is 1 for a rock much wider than the spacing and falls towards 0 for
a narrow one; it depends on where the rock sits relative to the returns (off-peak
sampling). With independent height errors on the returns (``sigma_h`` each) node
``k``'s error has sigma ``sigma_h sqrt(sum w^2) / sum w`` (``lunarhda.sampling``), and
the rock is flagged with probability::

    P_detect(H) = E_c [ 1 - prod_k Phi((R_thr - H g_k) / sigma_k) ]

The expectation is over the rock's position (uniform over a cell) and, where the
returns do not keep a fixed phase to the nodes (off-nadir scans, point clouds), over
that phase too. ``rock_detection`` evaluates it by quadrature on a stratified grid of
positions and phases over a regular lattice of returns: the geometry of a scanning lidar
near its boresight (``SamplingGeometry.from_lidar``), or a lattice of the cloud's mean
density (``SamplingGeometry.from_points``). The *detection limit* at probability ``p``
is the smallest rock height ``H`` (of diameter ``H / aspect``) with ``P_detect >= p``.

The smooth plane ``Z_s`` is taken as the ground under the rock (LMedS rejects a rock
that covers less than half the window) and the terrain as level around it; a rough or
tilted background adds false alarms, not detections. ``simulate_rock_detection`` is the
reference: rocks of known size on level ground, scanned by ``lidar.scan``, regridded and
fitted by the pipeline's own stages; the tests hold the quadrature to its rate.

The slant map flags ``A > A_thr`` with ``A`` the slope of the window's plane. Least
squares over the ``m x m`` window nodes (spacing ``s``, half-width ``hw``) with node
height sigma ``sigma_Z`` gives each gradient component a sigma::

    sigma_g = sigma_Z / (s sqrt(m sum_{j=-hw}^{hw} j^2))

and a true slope ``A`` is flagged with probability ``Phi((A - A_thr) / sigma_A)`` with
``sigma_A = sigma_g`` (for ``A`` well above ``sigma_A``): the slope detection limit at
``p`` is ``A_thr + z_p sigma_A``. LMedS fits a subset, so its sigma is larger; the
formula is the least-squares bound and says so.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

from ._validate import as_rng, in_range, non_negative, positive, positive_int

__all__ = ["SamplingGeometry", "RockDetection", "DetectionLimits", "rock_gains", "rock_detection",
           "rock_detection_limit", "slope_sigma_rad", "detection_limits", "simulate_rock_detection"]

#: default rock shape of the design rock: height / diameter (a hemisphere)
ROCK_ASPECT = 0.5
#: default detection probability of a stated limit
DETECT_PROBABILITY = 0.9
#: a node never holds a rock's full height (its returns are not all on the peak), so the
#: rock limit always lies somewhat above the threshold; a warning needs it this much above
ROCK_SLACK = 0.25
#: likewise for the slope limit (the sigma term of ``A_thr + z_p sigma_A``)
SLOPE_SLACK = 0.1


@dataclass(frozen=True)
class SamplingGeometry:
    """How a grid is sampled, for the detection model.

    Parameters
    ----------
    cell_size_m : float, m
        The DEM's grid spacing ``s``.
    spacing_m : (float, float), m
        Ground spacing of the returns along x and y (a regular lattice).
    return_sigma_m : float, m
        Height error of one return on level ground, 1 sigma (0: noise-free or unknown).
    phases : tuple of (float, float) or None
        Offsets of the return lattice from the nodes, in units of ``spacing_m``, that the
        sampling realises (a nadir scan on its eq. 2 grid: near ``(0.5, 0.5)``, returns
        at cell centres, drifting with ``tan theta`` towards the swath's edges; a DEM's
        own nodes: ``(0, 0)``); the model averages over them. None = uniform.
    source : str
        Where the geometry comes from (for the record).
    parts : tuple of SamplingGeometry
        Sub-geometries the model averages over with equal weight, where one lattice does
        not describe the whole grid (an off-nadir swath: its incidence, so its spacing and
        noise, changes across the field of view); empty = this geometry alone.
    """

    cell_size_m: float
    spacing_m: tuple[float, float]
    return_sigma_m: float = 0.0
    phases: tuple[tuple[float, float], ...] | None = None
    source: str = ""
    parts: tuple = ()

    def __post_init__(self):
        positive("cell_size_m", self.cell_size_m)
        if len(self.spacing_m) != 2:
            raise ValueError(f"spacing_m must be 2 numbers, got {self.spacing_m!r}")
        for v in self.spacing_m:
            positive("spacing_m", v)
        non_negative("return_sigma_m", self.return_sigma_m)
        if self.phases is not None:
            ph = np.asarray(self.phases, dtype=float)
            if ph.ndim != 2 or ph.shape[1] != 2 or not ph.size or not ((ph >= 0) & (ph < 1)).all():
                raise ValueError(f"phases must be pairs of numbers in [0, 1) or None, got {self.phases!r}")
            object.__setattr__(self, "phases", tuple((float(a), float(b)) for a, b in ph))
        object.__setattr__(self, "spacing_m", tuple(float(v) for v in self.spacing_m))
        if not all(isinstance(p, SamplingGeometry) and not p.parts for p in self.parts):
            raise TypeError("parts must be SamplingGeometry objects without parts of their own")
        object.__setattr__(self, "parts", tuple(self.parts))

    @property
    def returns_per_cell(self) -> float:
        """Mean returns per grid cell, ``s^2 / (dx dy)``."""
        return self.cell_size_m ** 2 / (self.spacing_m[0] * self.spacing_m[1])

    @classmethod
    def from_lidar(cls, lidar, cell_size_m: float | None = None) -> "SamplingGeometry":
        """The scanning lidar's returns near its boresight on level ground.

        Spacing ``LidarConfig.return_spacing_m``; height error of a return
        ``sqrt((sigma_r cos a)^2 + (R sigma_a sin a)^2)`` (``sampling`` module: the range
        error projects by the incidence ``a``, the angle error in the tilt plane by its
        sine; at nadir only the range error is left). Grid: eq. 1's GSD unless given.
        """
        s = lidar.gsd_m if cell_size_m is None else positive("cell_size_m", cell_size_m)
        a = float(lidar.off_nadir_rad)
        sig = math.hypot(lidar.range_sigma_m * math.cos(a), lidar.mean_range_m * lidar.angle_sigma_rad * math.sin(a))
        sx, sy = lidar.return_spacing_m
        phases = None
        parts = ()
        if a > 0.0:
            # the incidence runs over the field of view along the tilt: three thirds of it,
            # each with its own range, spacing and noise
            d = lidar.fov_rad / lidar.samples
            parts = []
            for k in range(3):
                ak = a + lidar.fov_rad * ((k + 0.5) / 3.0 - 0.5)
                rk = lidar.altitude_m / math.cos(ak)
                parts.append(cls(s, (rk * d / math.cos(ak), rk * d),
                                 math.hypot(lidar.range_sigma_m * math.cos(ak), rk * lidar.angle_sigma_rad * math.sin(ak)),
                                 None, f"incidence {math.degrees(ak):.3g} deg"))
            parts = tuple(parts)
        if a == 0.0 and abs(sx - s) < 0.02 * s:
            # a nadir scan on its own eq. 2 grid: the returns' offsets from the nodes on level
            # ground, x = L tan(theta), summarised by their quantiles on each axis
            n = lidar.samples
            th = -0.5 * lidar.fov_rad + (np.arange(n) + 0.5) * lidar.fov_rad / n
            f = np.mod(lidar.altitude_m * np.tan(th) / s + 0.5 * n, 1.0)
            q = np.quantile(f, _stratified(_PHASES))
            phases = tuple((float(u), float(v)) for u in q for v in q)
        return cls(s, (sx, sy), sig, phases,
                   f"scanning lidar {lidar.samples} x {lidar.samples} rays at {lidar.altitude_m:g} m, "
                   f"{math.degrees(a):g} deg off nadir", parts)

    @classmethod
    def from_points(cls, cell_size_m: float, n_points: int, area_m2: float, return_sigma_m: float = 0.0,
                    source: str = "point density") -> "SamplingGeometry":
        """A lattice of the cloud's mean density, ``n_points / area_m2``, at uniform phase."""
        n = positive_int("n_points", n_points, 1)
        a = positive("area_m2", area_m2)
        d = math.sqrt(a / n)
        return cls(cell_size_m, (d, d), return_sigma_m, None, source)

    @classmethod
    def from_dem(cls, cell_size_m: float, return_sigma_m: float = 0.0) -> "SamplingGeometry":
        """A DEM's own nodes: one sample per node, on the node."""
        return cls(cell_size_m, (cell_size_m, cell_size_m), return_sigma_m, ((0.0, 0.0),), "DEM nodes")

    def to_record(self) -> dict:
        return {"cell_size_m": self.cell_size_m, "return_spacing_m": list(self.spacing_m),
                "returns_per_cell": self.returns_per_cell, "return_sigma_m": self.return_sigma_m,
                "phases": "uniform" if self.phases is None else len(self.phases), "source": self.source}


#: quadrature points per axis over rock positions and lattice phases
_POSITIONS = 10
_PHASES = 4
#: nodes farther than this many cells from the rock's cell are not scored (``rock_gains``)
_NODE_REACH = 6


def _stratified(n: int) -> np.ndarray:
    return (np.arange(n) + 0.5) / n


def rock_gains(geometry: SamplingGeometry, diameter_m: float, *, positions: int = _POSITIONS,
               phases: int = _PHASES) -> tuple[np.ndarray, np.ndarray]:
    """Node gains ``g_k`` of a round rock of ``diameter_m`` over rock positions and phases.

    The rock's centre runs over a stratified ``positions x positions`` grid of one cell;
    the lattice phase over ``phases x phases`` (or the geometry's phases).

    Returns
    -------
    gains : (C, K) float array
        ``g_k`` (module docstring) of the ``K`` nodes near the rock, per configuration.
    node_sigma : (C, K) float array, m
        ``return_sigma_m sqrt(sum w^2) / sum w``, the node's height sigma; inf where a
        node has no return (it carries no signal). A geometry with ``parts`` gives its
        parts' configurations one after the other.
    """
    g = geometry
    if g.parts:
        got = [rock_gains(p, diameter_m, positions=positions, phases=phases) for p in g.parts]
        K = max(v[0].shape[1] for v in got)
        pad = [(np.pad(a, ((0, 0), (0, K - a.shape[1]))),
                np.pad(b, ((0, 0), (0, K - b.shape[1])), constant_values=np.inf)) for a, b in got]
        return np.concatenate([a for a, _ in pad]), np.concatenate([b for _, b in pad])
    s = g.cell_size_m
    a = 0.5 * positive("diameter_m", diameter_m)
    sx, sy = g.spacing_m
    reach = a + s                               # nodes that can see the rock
    # a rock wider than about 2 _NODE_REACH cells is seen at nearly its full height by the
    # nodes near its centre; leaving the farther ones out can only lower P_detect (the
    # limit errs high, on the safe side) and keeps the cost bounded on fine grids (a
    # 0.6 m rock on a 3 mm depth-camera grid would otherwise span 40 000 nodes)
    kn = min(int(math.ceil(reach / s)) + 1, _NODE_REACH)
    nodes = s * np.arange(-kn, kn + 2)          # around a cell [0, s)
    K = nodes.size
    U = s * _stratified(positions)
    UX, UY = (v.ravel() for v in np.meshgrid(U, U))
    ph = list(g.phases) if g.phases is not None else \
        [(px, py) for px in _stratified(phases) for py in _stratified(phases)]
    out_g, out_n = [], []

    def axis(sp, p):
        # the lattice along one axis, its eq. 3 tent weights on the nodes, and the returns
        # within a radius of some rock position (the only ones that carry signal)
        lo, hi = nodes[0] - s, nodes[-1] + s
        r = (np.arange(math.floor(lo / sp - p) - 1, math.ceil(hi / sp - p) + 2) + p) * sp
        w = np.clip(1.0 - np.abs(r[None, :] - nodes[:, None]) / s, 0.0, None)      # (K, N)
        on = (r > -a) & (r < s + a)
        return r[on], w, w[:, on]

    for px, py in ph:
        # the lattice is a product of two axes, so are the tent weights: w_ik = wx wy
        rx, wx, wx_on = axis(sx, px)
        ry, wy, wy_on = axis(sy, py)
        W = np.outer(wy.sum(axis=1), wx.sum(axis=1)).ravel()                      # node (ky, kx)
        W2 = np.outer((wy * wy).sum(axis=1), (wx * wx).sum(axis=1)).ravel()
        r2 = ((rx[None, None, :] - UX[:, None, None]) ** 2
              + (ry[None, :, None] - UY[:, None, None]) ** 2) / (a * a)
        prof = np.sqrt(np.clip(1.0 - r2, 0.0, None))                             # (P, Ny, Nx)
        # einsum, not BLAS: small products, where a threaded BLAS costs more than it saves
        num = np.einsum("yj,pjx->pyx", wy_on, np.einsum("pji,xi->pjx", prof, wx_on)).reshape(len(UX), K * K)
        with np.errstate(invalid="ignore", divide="ignore"):
            gk = np.where(W > 0, num / np.where(W > 0, W, 1.0), 0.0)
            nk = np.where(W > 0, g.return_sigma_m * np.sqrt(W2) / np.where(W > 0, W, 1.0), np.inf)
        out_g.append(gk)
        out_n.append(np.broadcast_to(nk, gk.shape))
    return np.concatenate(out_g), np.concatenate(out_n)


def _p_detect(gains, node_sigma, height_m, threshold_m) -> float:
    sig_h = height_m * gains
    noisy = np.isfinite(node_sigma) & (node_sigma > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        miss = np.where(noisy, ndtr((threshold_m - sig_h) / np.where(noisy, node_sigma, 1.0)),
                        np.where(np.isfinite(node_sigma), (sig_h <= threshold_m).astype(float), 1.0))
    return float(np.mean(1.0 - np.prod(miss, axis=1)))


@dataclass(frozen=True)
class RockDetection:
    """Detection of rocks of one height and shape at one threshold.

    Attributes
    ----------
    height_m, diameter_m, threshold_m : float, m
    probability : float
        ``P_detect`` (module docstring).
    gain_quantiles : dict
        ``G = max_k g_k`` at the 10, 50 and 90 % quantiles over rock positions.
    """

    height_m: float
    diameter_m: float
    threshold_m: float
    probability: float
    gain_quantiles: dict


@functools.lru_cache(maxsize=64)
def rock_detection(geometry: SamplingGeometry, height_m: float, threshold_m: float, *,
                   aspect: float = ROCK_ASPECT, diameter_m: float | None = None) -> RockDetection:
    """``P_detect`` of a rock of ``height_m`` (diameter ``height_m / aspect`` unless given; cached)."""
    h = positive("height_m", height_m)
    t = positive("threshold_m", threshold_m)
    in_range("aspect", aspect, 0.0, 5.0, lo_open=True)
    D = h / aspect if diameter_m is None else positive("diameter_m", diameter_m)
    gk, nk = rock_gains(geometry, D)
    G = gk.max(axis=1)
    q = {f"p{int(100 * v)}": float(np.quantile(G, v)) for v in (0.1, 0.5, 0.9)}
    return RockDetection(h, D, t, _p_detect(gk, nk, h, t), q)


@functools.lru_cache(maxsize=64)
def rock_detection_limit(geometry: SamplingGeometry, threshold_m: float, *,
                         probability: float = DETECT_PROBABILITY, aspect: float = ROCK_ASPECT,
                         max_height_m: float | None = None) -> float:
    """Smallest rock height (m, diameter ``height / aspect``) detected with ``probability``.

    Bisection on ``P_detect`` (which grows with the rock: taller and wider), bracketed by
    doubling up to ``max_height_m`` (default 20 thresholds); ``inf`` when even that is not
    detected. Cached per geometry and parameters (the Monte Carlo asks once per campaign).
    """
    t = positive("threshold_m", threshold_m)
    p = in_range("probability", probability, 0.0, 1.0, lo_open=True, hi_open=True)
    hi = 20.0 * t if max_height_m is None else positive("max_height_m", max_height_m)

    def P(h):
        gk, nk = rock_gains(geometry, h / aspect)
        return _p_detect(gk, nk, h, t)

    # bracket upwards by doubling from a quarter of the threshold (wide rocks are costly)
    lo, h = 0.0, 0.25 * t
    while P(min(h, hi)) < p:
        if h >= hi:
            return math.inf
        lo, h = h, 2.0 * h
    hi = min(h, hi)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if P(mid) >= p:
            hi = mid
        else:
            lo = mid
        if hi - lo < 5e-3 * t:
            break
    return hi


def slope_sigma_rad(node_sigma_m, cell_size_m: float, half_width: int):
    """Least-squares sigma of a window plane's gradient component (module docstring), rad.

    ``node_sigma_m``: a float or an array (m, >= 0); the result has its shape.
    """
    hw = positive_int("half_width", half_width, 1)
    m = 2 * hw + 1
    sxx = m * hw * (hw + 1) * (2 * hw + 1) / 3.0
    sz = np.asarray(node_sigma_m, dtype=float)
    if (sz < 0).any():
        raise ValueError(f"node_sigma_m must be >= 0, got min {float(sz.min())!r}")
    out = np.arctan(sz / (positive("cell_size_m", cell_size_m) * math.sqrt(sxx)))
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class DetectionLimits:
    """What the grid can see, at ``probability`` (the ``detection_limit`` of result.json).

    Attributes
    ----------
    geometry : SamplingGeometry
    probability : float
    rock_height_m : float, m
        Smallest rock (diameter ``rock_height_m / aspect``) the rock map flags at the
        roughness tolerance with ``probability``; inf when none up to 20 tolerances.
    rock_aspect : float
    tolerance_rock_probability : float
        ``P_detect`` of a rock exactly at the roughness tolerance.
    slope_rad : float, rad
        Smallest slope the slant map flags with ``probability`` (least-squares bound).
    slope_sigma_rad : float, rad
    node_sigma_m : float, m
        Node height sigma used for the slope (the sampling model's median where known).
    roughness_tolerance_m, slope_tolerance_rad : float
    """

    geometry: SamplingGeometry
    probability: float
    rock_height_m: float
    rock_aspect: float
    tolerance_rock_probability: float
    slope_rad: float
    slope_sigma_rad: float
    node_sigma_m: float
    roughness_tolerance_m: float
    slope_tolerance_rad: float

    @property
    def rock_below_limit(self) -> bool:
        """The roughness tolerance is below the smallest rock the map can promise, by more
        than ``ROCK_SLACK`` (a finite grid always needs a rock somewhat taller than the
        threshold to reach it at a node)."""
        return not self.rock_height_m <= (1.0 + ROCK_SLACK) * self.roughness_tolerance_m

    def warnings(self, margin: str = "none") -> list[str]:
        """One line per tolerance the grid cannot honour at ``probability``.

        ``margin``: the margin policy's label (``MarginPolicy.label``), to say what is done;
        ``"psafe"``: a P(safe) threshold guards the designation instead.
        """
        advice = ("use a finer sampling, or --margin auto" if margin == "none" else
                  "P(safe) counts the rocks this sampling may miss (its unresolved-rock factor) and "
                  "refuses sites it cannot certify" if margin == "psafe" else
                  f"--margin {margin} flags smaller bumps, down to the noise floor")
        out = []
        pct = f"{100 * self.probability:g} %"
        if self.rock_below_limit:
            lim = "no rock up to 20 tolerances" if not math.isfinite(self.rock_height_m) else \
                f"rocks from {self.rock_height_m:.2f} m tall ({self.rock_height_m / self.rock_aspect:.2f} m wide)"
            out.append(f"detection limit: the rock map sees {lim} with {pct} probability at this sampling "
                       f"({self.geometry.returns_per_cell:.2f} returns per {self.geometry.cell_size_m:g} m cell); "
                       f"a rock at the {self.roughness_tolerance_m:g} m tolerance is flagged with "
                       f"{100 * self.tolerance_rock_probability:.0f} % by the thesis's rock map: {advice}")
        if self.slope_rad - self.slope_tolerance_rad > SLOPE_SLACK * self.slope_tolerance_rad:
            out.append(f"detection limit: slopes are known to {math.degrees(self.slope_sigma_rad):.2f} deg (1 sigma); "
                       f"the slant map flags {pct} of slopes only from {math.degrees(self.slope_rad):.2f} deg, "
                       f"the tolerance is {math.degrees(self.slope_tolerance_rad):g} deg")
        return out

    def describe(self) -> str:
        r = "none up to 20 tolerances" if not math.isfinite(self.rock_height_m) else f"{self.rock_height_m:.2f} m"
        return (f"rock {r} (P {self.probability:g}; tolerance rock {100 * self.tolerance_rock_probability:.0f} %), "
                f"slope {math.degrees(self.slope_rad):.2f} deg; {self.geometry.returns_per_cell:.2f} returns/cell, "
                f"return sigma {self.geometry.return_sigma_m:.3g} m")

    def to_record(self) -> dict:
        return {"probability": self.probability,
                "rock_height_m": self.rock_height_m if math.isfinite(self.rock_height_m) else None,
                "rock_aspect": self.rock_aspect,
                "tolerance_rock_probability": self.tolerance_rock_probability,
                "slope_deg": math.degrees(self.slope_rad), "slope_sigma_deg": math.degrees(self.slope_sigma_rad),
                "node_sigma_m": self.node_sigma_m,
                "rock_below_limit": self.rock_below_limit,
                "sampling": self.geometry.to_record()}


def detection_limits(geometry: SamplingGeometry, thresholds, half_width: int, *,
                     node_sigma_m: float | None = None, probability: float = DETECT_PROBABILITY,
                     aspect: float = ROCK_ASPECT) -> DetectionLimits:
    """Rock and slope detection limits of a grid at the tolerances ``thresholds``.

    Parameters
    ----------
    geometry : SamplingGeometry
    thresholds : hazards.HazardThresholds
    half_width : int
        The footprint window's half-width in cells.
    node_sigma_m : float or None, m
        Node height sigma for the slope (default: the return sigma over the mean returns
        per node, ``sigma_h / sqrt(returns_per_cell)``).
    probability : float
    aspect : float
        Height / diameter of the design rock.
    """
    p = in_range("probability", probability, 0.0, 1.0, lo_open=True, hi_open=True)
    T = float(thresholds.roughness_m)
    rock = rock_detection_limit(geometry, T, probability=p, aspect=aspect)
    tol = rock_detection(geometry, T, T, aspect=aspect).probability
    sz = (geometry.return_sigma_m / math.sqrt(max(geometry.returns_per_cell, 1.0))
          if node_sigma_m is None else non_negative("node_sigma_m", node_sigma_m))
    sa = slope_sigma_rad(sz, geometry.cell_size_m, half_width)
    return DetectionLimits(geometry, p, rock, aspect, tol, float(thresholds.slope_rad) + float(ndtri(p)) * sa,
                           sa, sz, T, float(thresholds.slope_rad))


def simulate_rock_detection(lidar, height_m: float, threshold_m: float, *, aspect: float = ROCK_ASPECT,
                            scans: int = 2, pitch_m: float = 7.0, reference_cell_m: float = 0.05, rng=None,
                            planes=None) -> tuple[int, int]:
    """Reference: detect rocks of known size on level ground through the pipeline's stages.

    A level plain carries a lattice of round rocks (``height_m``, diameter
    ``height_m / aspect``, pitch ``pitch_m``, each jittered uniformly over a cell);
    ``lidar.scan`` scans it, ``regrid.regrid`` grids it on the eq. 2 grid,
    ``planes.fit_planes`` gives the roughness; a rock is detected when a node within
    ``radius + cell`` of its centre has roughness above ``threshold_m``.

    Returns
    -------
    (detected, total) : (int, int)
    """
    from .planes import PlaneFitConfig, fit_planes
    from .regrid import grid_for_scan, regrid
    from .terrain import Dem, add_rocks
    from .lidar import scan

    rng = as_rng(rng)
    cfg = PlaneFitConfig() if planes is None else planes
    D = positive("height_m", height_m) / aspect
    s = lidar.gsd_m
    half = 0.5 * lidar.swath_m
    size = lidar.swath_m + 10.0
    n = int(round(size / reference_cell_m)) + 1
    det = tot = 0
    for _ in range(positive_int("scans", scans, 1)):
        dem = Dem(np.zeros((n, n)), reference_cell_m)
        cx, cy = dem.center_m
        # rocks inside the grid, a footprint window away from its edges
        edge = (cfg.footprint.half_width(s) + 2) * s
        g = np.arange(-half + edge, half - edge + 1e-9, pitch_m)
        C = np.array([(cx + u, cy + v) for u in g for v in g]) + rng.uniform(0.0, s, size=(g.size ** 2, 2))
        dem = add_rocks(dem, C, np.full(len(C), D), np.full(len(C), float(height_m)))
        sc = scan(dem, lidar, rng)
        origin, shape = grid_for_scan(sc.nadir_xy_m, s, lidar.samples)
        rg = regrid(sc.points, s, origin, shape)
        pl = fit_planes(rg.dem, cfg, rng)
        R = np.where(np.isfinite(pl.roughness_m), pl.roughness_m, 0.0)
        X, Y = np.meshgrid(rg.dem.x_m, rg.dem.y_m)
        hot = R > threshold_m
        for x, y in C:
            near = (X - x) ** 2 + (Y - y) ** 2 <= (0.5 * D + s) ** 2
            det += bool(hot[near].any())
            tot += 1
    return det, tot
