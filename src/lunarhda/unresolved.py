"""Rocks the grid cannot resolve: the second factor of P(safe).

``psafe`` and ``footrule`` judge a site on the DEM as measured: a rock narrower than the
return spacing reaches the DEM only as a fraction of its height (``detection``), so a
site can look flat and hold a rock that breaks the lander. This module gives, per cell,

    P_unresolved = P(no rock that the sampling leaves unresolved breaks a rule at the site | the map)

so that ``P(safe) = P_geometry x P_unresolved`` (``safety``). "Unresolved" covers two
kinds of rock: those the map neither flags nor resolves (undetected), and those it flags
whose height the grid does not measure (a detected bump under the lander).

**Which rocks break a rule.** A rock of diameter ``D`` and height ``H = aspect D`` (a
half-ellipsoid, ``aspect`` 0.5 by default, the hemispherical rock of the rock-abundance
literature and of ``detection``) breaks

* the declared footprint rule (``truth.touchdown_truth``) when ``H`` exceeds the
  roughness tolerance anywhere under the footprint (the plane it lifts is neglected: a
  conservative count);
* the belly when ``H`` exceeds the clearance under the body disc;
* a pad when ``H`` exceeds ``d_p (tan tol - tan tilt)``, the rise that tilts the
  resting plane past the tolerance from the site's own tilt (``d_p`` the pad's lever:
  ``sqrt(2) R`` for four legs, ``1.5 R`` for three; never below a quarter of the level
  value, where P_geometry is already small).

A rock centred outside a region still breaks it where its profile rises above the
critical height inside: the region grows by ``(D / 2) sqrt(1 - (h / H)^2)``. The
*critical area* ``A(D)`` of a site is the union of these grown regions, computed once
per lander, footprint and orientation on a fine raster (``critical_areas``).

**What the sampling sees** (``planted_detectability``). Rocks of each diameter are
planted, block by block, among the returns the cloud actually has (their positions, the
regrid's weights, each node's measurement sigma and the rock map's threshold there):
a plant is *seen* when the rock map would flag it (a rock the grid resolves without
flagging is not: the geometric factor judges only the height it resolves, which is below
the rock map's threshold and so below the tolerance). This is ``detection``'s quadrature without
its lattice: a scanner's phase to the grid, a rosette's dense centre and sparse rim and
a cloud's gaps are in it. Tested against rocks planted in a terrain and scanned.

**The rock population** is Golombek & Rapp's (1997) cumulative fractional area model
(``scenarios.golombek_rapp_diameters``): ``n_k(D) = k q e^{-q D} / (pi D^2 / 4)`` per
m^2 per m, ``q = 1.79 + 0.152 / k``, of rock abundance ``k``. With a site's detection
curve ``p(D)``::

    mu(k)  = int n_k p dD                       detections per m^2
    E_u(k) = int n_k (1 - p) A(D) dD            unseen rocks that break a rule, per site
    q(k)   = int_{H >= h} n_k p dD / mu(k)      the share of detections that break a rule

**Abundance: declared or estimated.** ``RockModel(abundance=k)`` (``--rock-abundance``)
declares it: the same ``k`` everywhere, ``P_unresolved = exp(-E_u(k)) (1 - q)^n`` with
``n`` the detections under the site (``abundance=0``: no rocks but those the map shows,
P_unresolved = 1). ``"auto"`` (default) estimates it from the map, an empirical Bayes
posterior:

* *detections* are the connected components of the rock map whose residual is positive
  (a rock stands up), counted on ground a lander could use (slants and their neighbours
  left out: ridges and toes are relief); the negative components, which no rock makes
  (a hole, a concave fold, noise), measure the false alarms: the map's rate, and each
  window's own count, so that relief that folds both ways does not count as rocks;
* *the field*: the local abundance is ``xi k``, with ``xi = 0`` (rock-free ground) with
  probability ``pi0`` and otherwise Gamma of shape ``alpha`` and mean 1 (rocks cluster);
  ``pi0``, ``alpha`` and the field's rock count are fitted by maximum likelihood to the
  detection counts of windows over the map, each window with its own exposure (its
  known area weighted by the planted detectability);
* *the abundance* ``k``: a log-uniform prior over ``k_range`` (0.001-0.3, the range
  measured at Mars and lunar landing sites) updated by the map's count; a sampling that
  sees few of the rocks that matter leaves it near the prior, and P_unresolved then says
  that the sensor cannot tell;
* *the site*: the detections in a disc of ``window_m`` around it (default 4 lander
  radii) against that disc's exposure update ``xi``::

      P_unresolved = sum_k w_k E[exp(-xi E_u(k)) (1 - q_k)^n | N, k] / sum_k w_k P(N | k)

  in closed form (Poisson-Gamma, ``core.unresolved.local_posterior``; the oracle
  ``local_posterior_reference`` integrates it numerically), ``w_k`` the map's posterior
  of ``k``.

A site in a large rock-free area within a field of detected rocks gets credit for it; a
site whose surroundings the sensor cannot tell from a field of small rocks does not.
Cells whose geometric P(safe) is below ``safety.P_FLOOR`` are not evaluated (0).

**Assumptions, stated.** Rock sizes follow the GR model: a population in a narrow size
band just over the tolerance (a carpet of 0.30-0.45 m rocks, the sparse ejecta of the
``crater-rim`` terrain) is fitted by the ``k`` that gives its detection count, and GR
then puts too few of them at the sizes that break the lander (P_unresolved errs high
there: README, "P(safe)"); rocks sit on locally plane ground and are round in plan
(elongated ones, 0.7 axis ratio, are planted); detections are independent of the
terrain's relief beyond what the negatives measure; a window is one state (a site at the
edge of a clear patch borrows some of the patch's evidence). The Monte Carlo calibration
on two sensor models through the point-cloud path says how far these hold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage, special    # signal and optimize on use: 0.4 s of every command's start

from ._validate import in_range, non_negative, one_of, positive

__all__ = ["RockModel", "UnresolvedRocks", "unresolved_rocks", "critical_areas", "gr_density",
           "ABUNDANCE_RANGE", "parse_rock_abundance"]

#: the log-uniform prior of the estimated abundance (Golombek-Rapp k)
ABUNDANCE_RANGE = (1e-3, 0.3)
_K_GRID = 32
_Q_GRID = 6
#: ``RockModel.shape``
SHAPES = ("free", "golombek-rapp")
#: ``RockModel.bound``
BOUNDS = ("quantile", "plausible")
_N_MAX = 200                                # window counts above this are scored as this many

#: diameters the planted-rock detectability and the population integrals use (m): from
#: below the smallest rock that breaks the lander (``diameters``) to 6 m
D_PLANT = np.geomspace(0.15, 6.0, 16)


def diameters(hazard_height_m: float, aspect: float) -> np.ndarray:
    """The diameter grid (m, 16 values): ``D_PLANT``, started lower for a lander small
    enough that centimetre rocks break it."""
    lo = min(0.15, 0.8 * float(hazard_height_m) / float(aspect))
    return D_PLANT if lo >= 0.15 else np.geomspace(lo, 6.0, 16)



def parse_rock_abundance(text) -> float | str:
    """``"auto"`` or a rock abundance ``k`` in ``[0, 1)`` (command-line text)."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return in_range("rock_abundance", float(text), 0.0, 1.0, hi_open=True)
    t = str(text).strip().lower()
    if t == "auto":
        return "auto"
    try:
        v = float(t)
    except ValueError:
        raise ValueError(f"rock abundance must be auto or a Golombek-Rapp k in [0, 1), got {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v < 1.0):
        raise ValueError(f"rock abundance must be auto or a Golombek-Rapp k in [0, 1), got {text!r}")
    return v


@dataclass(frozen=True)
class RockModel:
    """What P(safe) assumes about rocks the grid cannot resolve (module docstring).

    Parameters
    ----------
    abundance : "auto" or float
        Golombek-Rapp ``k``: ``"auto"`` estimates it from the map; a number declares it
        (0: no rocks below what the map shows).
    aspect : float
        Rock height / diameter (0.5).
    window_m : float or None, m
        Radius of the detection window around a site; None = 4 lander radii (at least
        10 cells).
    k_range : (float, float)
        Log-uniform prior of the estimated ``k``.
    rock_free : bool
        The field model has a rock-free state (zero-inflated); False: Gamma clustering
        only.
    shape : {"free", "golombek-rapp"}
        The population's size decay ``q``: ``"free"`` (default) estimated with ``k``
        (log-uniform over ``q_range``), ``"golombek-rapp"`` tied to it
        (``q = 1.79 + 0.152 / k``).
    bands : float
        Prior share of *banded* populations: rocks in a narrow size band (log-normal,
        0.25 in ln D) around 0.5, 0.7, 1.0 or 1.4 m, of abundance (area covered) ``k``
        (a carpet of near-tolerance rocks, sparse ejecta boulders), beside the exponential
        ones. Detections alone cannot tell such a band from a steep population of small
        rocks where the sampling sees few of the band's rocks: the credible bound then
        says so. 0: exponential populations only.
    q_range : (float, float)
        Prior range of a free ``q`` (1/m).
    credibility : float or None
        P_unresolved is the ``1 - credibility`` quantile, over the rock populations the map
        leaves plausible (their posterior weights), of each population's own P: a credible
        lower bound (0.9: P holds for 90 % of the plausible populations). Where the
        detections pin the population down this is its P; where they cannot (a sampling
        that sees few of the rocks that matter) it is the pessimistic end. None: the
        posterior mean.
    bound : {"quantile", "plausible"}
        How ``credibility`` bounds P_unresolved. ``"quantile"``: the quantile above, under the
        populations' posterior weights (their prior shares count: a population that the
        prior gives less than ``1 - credibility`` escapes it however well it fits).
        ``"plausible"``: the smallest P of every population whose likelihood (the map's count
        and the site's window, the prior left out) is within the ``credibility`` profile-
        likelihood cut of the best (``chi2(1).ppf(credibility) / 2`` in log): what the data do
        not exclude, whatever the prior thought of it.
    """

    abundance: float | str = "auto"
    aspect: float = 0.5
    window_m: float | None = None
    k_range: tuple[float, float] = ABUNDANCE_RANGE
    rock_free: bool = True
    shape: str = "free"
    q_range: tuple[float, float] = (1.8, 20.0)
    credibility: float | None = 0.9
    bands: float = 0.2
    bound: str = "quantile"

    def __post_init__(self):
        one_of("bound", self.bound, BOUNDS)
        if self.shape not in SHAPES:
            raise ValueError(f"unknown rock population shape {self.shape!r}; choose one of "
                             f"{', '.join(map(repr, SHAPES))}")
        qa, qb = (float(v) for v in self.q_range)
        if not 0.0 < qa < qb:
            raise ValueError(f"q_range must be 0 < q_min < q_max, got {self.q_range!r}")
        object.__setattr__(self, "q_range", (qa, qb))
        if self.credibility is not None:
            in_range("credibility", self.credibility, 0.0, 1.0, lo_open=True, hi_open=True)
        in_range("bands", self.bands, 0.0, 1.0, hi_open=True)
        object.__setattr__(self, "abundance", parse_rock_abundance(self.abundance))
        in_range("aspect", self.aspect, 0.05, 2.0)
        if self.window_m is not None:
            positive("window_m", self.window_m)
        lo, hi = (float(v) for v in self.k_range)
        if not 0.0 < lo < hi < 1.0:
            raise ValueError(f"k_range must be 0 < k_min < k_max < 1, got {self.k_range!r}")
        object.__setattr__(self, "k_range", (lo, hi))

    @property
    def declared(self) -> bool:
        return self.abundance != "auto"

    def to_record(self) -> dict:
        return {"abundance": self.abundance, "aspect": self.aspect, "window_m": self.window_m,
                "k_range": list(self.k_range), "rock_free": self.rock_free, "shape": self.shape,
                "q_range": list(self.q_range), "credibility": self.credibility, "bands": self.bands,
                "bound": self.bound}


#: centres (m) and log-width of the banded populations (``RockModel.bands``)
BAND_CENTRES = (0.5, 0.7, 1.0, 1.4)
BAND_WIDTH = 0.25


def band_density(D: np.ndarray, k: float, centre_m: float) -> np.ndarray:
    """Rocks per m^2 per m of a log-normal size band covering ``k`` of the area."""
    D = np.asarray(D, dtype=float)
    if k <= 0.0:
        return np.zeros_like(D)
    pdf = np.exp(-0.5 * ((np.log(D) - math.log(centre_m)) / BAND_WIDTH) ** 2) / (D * BAND_WIDTH * math.sqrt(2 * math.pi))
    mean_area = 0.25 * math.pi * centre_m ** 2 * math.exp(2.0 * BAND_WIDTH ** 2)
    return k / mean_area * pdf


def gr_density(D: np.ndarray, k: float, q: float | None = None) -> np.ndarray:
    """Golombek-Rapp number density ``n_k(D)`` (rocks per m^2 per m of diameter).

    ``q``: the decay of the cumulative fractional area ``k exp(-q D)``; None = Golombek
    and Rapp's ``1.79 + 0.152 / k``.
    """
    D = np.asarray(D, dtype=float)
    if k <= 0.0:
        return np.zeros_like(D)
    q = 1.79 + 0.152 / k if q is None else float(q)
    return k * q * np.exp(-q * D) / (0.25 * math.pi * D * D)


@dataclass(frozen=True)
class _Rules:
    """Critical heights and regions of a site, in the site's frame (m)."""

    footprint_half_m: float
    footprint_disk: bool
    roughness_m: float
    body_radius_m: float
    clearance_m: float
    pad_xy_m: tuple        # per orientation: ((x, y), ...) of the pads
    pad_radius_m: float
    pad_rise_m: float      # rise of one pad that tilts a level lander to the tolerance


def _rules(footprint, thresholds, lander, orientations_rad) -> _Rules:
    R = lander.pad_radius_m
    lever = math.sqrt(2.0) * R if lander.legs == 4 else 1.5 * R
    pads = []
    for o in orientations_rad:
        a = o + 2.0 * math.pi * np.arange(lander.legs) / lander.legs
        pads.append(tuple((float(R * math.cos(t)), float(R * math.sin(t))) for t in a))
    return _Rules(float(footprint.radius_m), footprint.shape == "disk", float(thresholds.roughness_m),
                  float(lander.body_radius_m), float(lander.clearance_m), tuple(pads),
                  0.5 * float(lander.pad_diameter_m), lever * math.tan(float(lander.tilt_tolerance_rad)))


def hazard_height_m(thresholds, lander) -> float:
    """The smallest rock height that breaks a rule at a level site (m): the roughness
    tolerance, the belly clearance or the pad rise that tilts the lander to its tolerance."""
    r = _rules(_NoFootprint, thresholds, lander, ())
    return min(r.roughness_m, r.clearance_m, r.pad_rise_m)


class _NoFootprint:
    """Stands in for the footprint where only the heights of ``_rules`` are wanted."""
    radius_m = math.nan
    shape = "disk"


#: tilt levels of the pad rule: the site's tilt as a fraction of the tolerance, rounded up
TILT_LEVELS = 4


def _critical_raster(rules: _Rules, dgrid: tuple):
    """The oracle's raster: cell size, coordinates and the distance maps (m) to the
    footprint and to the body."""
    step, n = _critical_grid(rules, dgrid)
    u = step * np.arange(-n, n + 1)
    X, Y = np.meshgrid(u, u)
    if rules.footprint_disk:
        fp = np.hypot(X, Y) <= rules.footprint_half_m
    else:
        fp = (np.abs(X) <= rules.footprint_half_m) & (np.abs(Y) <= rules.footprint_half_m)
    body = np.hypot(X, Y) <= rules.body_radius_m
    return step, X, Y, _dist_to(fp, step), _dist_to(body, step)


def _dist_to(region: np.ndarray, step: float) -> np.ndarray:
    return ndimage.distance_transform_edt(~region) * step


def _pad_distance(rules: _Rules, pads, X, Y, step) -> np.ndarray:
    pad = np.zeros(X.shape, dtype=bool)
    for px, py in pads:
        pad |= np.hypot(X - px, Y - py) <= rules.pad_radius_m
    return _dist_to(pad, step)


@lru_cache(maxsize=16)
def _critical_areas_cached(rules: _Rules, aspect: float, dgrid: tuple) -> np.ndarray:
    """``critical_areas`` by the smallest breaking diameter of every raster cell.

    A rock of diameter D and height ``aspect D`` centred at distance d from a region
    breaks a rule of height h there when ``aspect D > h`` and ``d <= (D / 2) sqrt(1 - (h /
    (aspect D))^2)``, that is when ``D >= sqrt(4 d^2 + (h / aspect)^2)`` (strictly above
    ``h / aspect``): the hit set grows with D. So each cell has one smallest breaking
    diameter (the least over the footprint, body and pad rules), and ``A(D)`` counts the
    cells whose diameter is at most D (``core.unresolved.critical_counts``, one pass over
    the raster per orientation, with exact distances to the regions). The oracle,
    ``_critical_areas_loop``, tests the raster diameter by diameter with distance
    transforms: the two agree to the raster's resolution (tests/test_unresolved.py), and
    this one is 20-40x faster on a small lander, whose raster is finest.
    """
    from .core import unresolved as _k

    D_g = np.asarray(dgrid, dtype=np.float64)
    step, n = _critical_grid(rules, dgrid)
    u = step * np.arange(-n, n + 1, dtype=np.float64)
    pads = np.asarray(rules.pad_xy_m, dtype=np.float64).reshape(len(rules.pad_xy_m), -1, 2)
    lo_pad = np.array([rules.pad_rise_m * max(1.0 - (li + 1) / TILT_LEVELS, 0.25) for li in range(TILT_LEVELS)])
    counts = _k.critical_counts(u, rules.footprint_half_m, rules.footprint_disk, rules.body_radius_m, pads,
                             rules.pad_radius_m, rules.roughness_m / aspect, rules.clearance_m / aspect,
                             lo_pad / aspect, D_g)
    out = counts * (step * step)
    out.setflags(write=False)
    return out


def _critical_grid(rules: _Rules, dgrid: tuple) -> tuple[float, int]:
    """The critical-area raster: its cell (m) and half-width (cells)."""
    ext = max(rules.footprint_half_m * (math.sqrt(2.0) if not rules.footprint_disk else 1.0),
              rules.body_radius_m, max(math.hypot(*p) for o in rules.pad_xy_m for p in o) + rules.pad_radius_m)
    step = ext / 60.0
    return step, int(math.ceil((ext + 0.5 * max(dgrid)) / step))


def _critical_areas_loop(rules: _Rules, aspect: float, dgrid: tuple) -> np.ndarray:
    """The rasterised rule tested diameter by diameter (the oracle of ``_critical_areas_cached``)."""
    D_g = np.asarray(dgrid)
    step, X, Y, d_fp, d_body = _critical_raster(rules, dgrid)
    reach = 0.5 * D_g
    H = aspect * D_g
    out = np.zeros((len(rules.pad_xy_m), TILT_LEVELS, D_g.size))
    for oi, pads in enumerate(rules.pad_xy_m):
        d_pad = _pad_distance(rules, pads, X, Y, step)
        for li in range(TILT_LEVELS):
            f = (li + 1) / TILT_LEVELS
            h_pad = rules.pad_rise_m * max(1.0 - f, 0.25)
            for di in range(D_g.size):
                hit = np.zeros(X.shape, dtype=bool)
                for dmap, h in ((d_fp, rules.roughness_m), (d_body, rules.clearance_m), (d_pad, h_pad)):
                    if H[di] > h:
                        hit |= dmap <= reach[di] * math.sqrt(1.0 - (h / H[di]) ** 2)
                out[oi, li, di] = hit.sum() * step * step
    return out


def critical_areas(footprint, thresholds, lander, orientations_rad, aspect: float = 0.5,
                   diameters_m: np.ndarray = D_PLANT) -> np.ndarray:
    """``A(D)`` (m^2): where a rock's centre breaks a rule (module docstring).

    Returns
    -------
    (O, TILT_LEVELS, len(D)) float array
        Per orientation of the sweep, per tilt level (the site's tilt as
        ``(level + 1) / TILT_LEVELS`` of the tolerance, rounded up) and per diameter of
        ``D_PLANT``.
    """
    return _critical_areas_cached(_rules(footprint, thresholds, lander, tuple(float(o) for o in orientations_rad)),
                                  float(aspect), tuple(float(d) for d in diameters_m))


@dataclass(frozen=True, eq=False)
class UnresolvedRocks:
    """The unresolved-rock factor of one map.

    Attributes
    ----------
    p : (rows, cols) float array
        ``P_unresolved`` (0 where unknown).
    p_undetected : (rows, cols) float array
        The part for rocks the map did not flag.
    n_under : (rows, cols) int array
        Detections (positive rock-map components) under each site.
    model : RockModel
    k_mean, k_low, k_high : float
        The abundance's posterior mean and 5-95 % interval (the declared value, thrice).
    pi0, alpha : float
        The field's fitted rock-free share and clustering (nan when declared).
    n_detections, n_false : int
        Positive and negative rock-map components over the map.
    known_area_m2 : float
    window_m : float, m
    hazard_height_m : float, m
        The smallest rock height that breaks a rule (the pad rule of a level site
        included).
    detect_height_m : float, m
        Smallest rock height the sampling detects with probability 0.9 (inf if none up
        to 6 m).
    threshold_m : float, m
        The rock map's threshold the detection curve is computed at.
    """

    p: np.ndarray
    p_undetected: np.ndarray
    n_under: np.ndarray
    model: RockModel
    k_mean: float
    k_low: float
    k_high: float
    pi0: float
    alpha: float
    n_detections: int
    n_false: int
    known_area_m2: float
    window_m: float
    hazard_height_m: float
    detect_height_m: float
    threshold_m: float

    def to_record(self) -> dict:
        def f(v):
            return None if not math.isfinite(v) else float(v)

        return {**self.model.to_record(), "k_mean": f(self.k_mean), "k_90": [f(self.k_low), f(self.k_high)],
                "rock_free_share": f(self.pi0), "clustering_alpha": f(self.alpha),
                "n_detections": self.n_detections, "n_false_alarms": self.n_false,
                "known_area_m2": f(self.known_area_m2), "window_m": f(self.window_m),
                "hazard_height_m": f(self.hazard_height_m), "detect_height_m": f(self.detect_height_m),
                "threshold_m": f(self.threshold_m)}

    def explain(self, p_site: float, threshold: float | None = None) -> str:
        """One line: why the unresolved rocks leave ``p_site`` at a site (quoted with the digits
        that keep it on its side of ``threshold``: ``designation.p_text``)."""
        from .designation import p_text

        lim = ("no rock up to 6 m" if not math.isfinite(self.detect_height_m)
               else f"{self.detect_height_m:.2f} m")
        src = (f"declared rock abundance k = {self.k_mean:g}" if self.model.declared else
               f"rock abundance k = {self.k_mean:.3g} (90 % {self.k_low:.2g}-{self.k_high:.2g}) estimated from "
               f"{self.n_detections} detections ({self.n_false} false alarms)")
        return (f"rocks from {self.hazard_height_m:.2f} m tall break the lander, and this sampling detects rocks "
                f"reliably (90 %) only from {lim}; with {src}, P(no such rock under the lander) is {p_text(p_site, threshold)}")


def _components(rocks: np.ndarray, residual: np.ndarray):
    """Peak cells (K, 2) of the positive and of the negative components of the rock map."""
    lab, n = ndimage.label(rocks, np.ones((3, 3), bool))
    if n == 0:
        return np.zeros((0, 2), int), np.zeros((0, 2), int)
    idx = np.arange(1, n + 1)
    r = np.where(rocks, residual, 0.0)
    peaks = np.array(ndimage.maximum_position(np.abs(r), lab, idx), dtype=int).reshape(-1, 2)
    up = np.asarray(ndimage.mean(r, lab, idx)) > 0
    return peaks[up], peaks[~up]


def _disc_kernel(radius_cells: float, cap: int | None = None) -> np.ndarray:
    """A disc of ``radius_cells``; no wider than ``cap`` cells each side (a window beyond
    the map sees only the map)."""
    n = int(math.floor(radius_cells)) if cap is None else min(int(math.floor(radius_cells)), int(cap))
    u = np.arange(-n, n + 1)
    return (u[:, None] ** 2 + u[None, :] ** 2 <= radius_cells ** 2).astype(float)


def _window_sum(a: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Sums of ``a`` over ``kernel`` centred on each cell (zero outside); FFT for large kernels."""
    if kernel.size <= 81:
        return ndimage.convolve(a, kernel, mode="constant", cval=0.0)
    # scipy.signal.fftconvolve(a, kernel, mode="same"), written on scipy.fft: importing
    # scipy.signal (and the scipy.stats it pulls in) costs 0.5 s of every command's start
    from scipy import fft

    full = [n + m - 1 for n, m in zip(a.shape, kernel.shape)]
    shape = [fft.next_fast_len(n, real=True) for n in full]
    out = fft.irfft2(fft.rfft2(a, shape) * fft.rfft2(kernel, shape), shape)
    i0, j0 = ((m - 1) // 2 for m in kernel.shape)
    return out[i0:i0 + a.shape[0], j0:j0 + a.shape[1]]


def _lse(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """log-sum-exp along ``axis`` (rows of -inf give -inf)."""
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(m, axis) + np.log(np.sum(np.exp(x - m), axis=axis))


def _false_alarm_matrix(N: np.ndarray, N_neg: np.ndarray, a_c: np.ndarray, J: int) -> np.ndarray:
    """``log`` false-alarm term of ``N_g - j`` false alarms (``core.unresolved.log_false_alarms``),
    j = 0..J-1 (-inf for j > N_g), shape (G, J)."""
    j = np.arange(J)
    m = N[:, None] - j[None, :]
    ok = m >= 0
    mm = np.where(ok, m, 0)
    ac = a_c[:, None] + 1e-3
    v = special.gammaln(mm + N_neg[:, None] + ac) - special.gammaln(mm + 1) - mm * math.log(3.0)
    return np.where(ok, v, -np.inf)


def _zinb_fit(N: np.ndarray, N_neg: np.ndarray, a_c: np.ndarray, e: np.ndarray,
              zero_inflated: bool) -> tuple[float, float, float]:
    """ML fit of (pi0, alpha, m) to window counts (module docstring).

    ``N_w = false alarms + rocks``: the false alarms as in ``core.unresolved.log_false_alarms``
    (the window's negative count ``N_neg`` and the map's rate ``a_c``), the rocks 0 with
    probability ``pi0`` and otherwise negative binomial of mean ``m e_w`` and shape
    ``alpha`` (``e_w``: the window's rock exposure, in full reference windows). Windows
    are grouped by their values first.
    """
    N = np.minimum(N.astype(int), _N_MAX)
    key, mult = np.unique(np.column_stack([N, N_neg, np.round(a_c, 3), np.round(e, 3)]), axis=0,
                          return_counts=True)
    Ng, nng, acg, eg = key[:, 0].astype(int), key[:, 1].astype(int), key[:, 2], key[:, 3]
    J = int(Ng.max()) + 1
    off = _false_alarm_matrix(Ng, nng, acg, J)
    clear = off[:, 0]
    j = np.arange(J)
    lgj = special.gammaln(j + 1)

    def nll(theta):
        pi0 = special.expit(theta[0]) if zero_inflated else 0.0
        alpha = math.exp(theta[1])
        m = math.exp(theta[2])
        b = m * eg
        with np.errstate(divide="ignore", invalid="ignore"):
            jl = np.where(j[None, :] == 0, 0.0, j[None, :] * np.log(b)[:, None])
        t = (special.gammaln(alpha + j) - special.gammaln(alpha) - lgj)[None, :] + alpha * math.log(alpha) + jl \
            - (alpha + j)[None, :] * np.log(alpha + b)[:, None]
        field = _lse(off + t)
        # (the false-alarm term is the predictive pmf of the window's positives given its
        # negatives up to a constant of the window, so the likelihood is normalised over N)
        ll = np.logaddexp(math.log(pi0) + clear, math.log1p(-pi0) + field) if zero_inflated else field
        pen = 0.5 * ((theta[1] - 1.0) / 4.0) ** 2 + (0.5 * (theta[0] / 6.0) ** 2 if zero_inflated else 0.0)
        return -float(np.sum(mult * ll)) + pen

    lo = np.array([-9.0, math.log(0.05), math.log(1e-4)])
    hi = np.array([6.0, math.log(1e4), math.log(1e3)])
    m0 = max(float(np.average(np.maximum(Ng - nng, 0), weights=mult))
             / max(float(np.average(eg, weights=mult)), 1e-9), 0.05)
    frac0 = float(np.sum(mult[Ng == 0]) / np.sum(mult))
    from scipy import optimize

    best = None
    for p0 in ((min(max(0.5 * frac0, 0.01), 0.5),) if zero_inflated else (0.5,)):
        for a0 in (0.5, 5.0, 50.0):
            x0 = np.array([special.logit(p0), math.log(a0), math.log(m0)])
            r = optimize.minimize(nll, np.clip(x0, lo, hi), method="Nelder-Mead", bounds=list(zip(lo, hi)),
                                  options={"xatol": 1e-3, "fatol": 1e-4, "maxiter": 600})
            if best is None or r.fun < best.fun:
                best = r
    th = best.x
    pi0 = float(special.expit(th[0])) if zero_inflated else 0.0
    return pi0, float(min(max(math.exp(th[1]), 0.05), 1e4)), float(math.exp(th[2]))


def planted_detectability(points, W, node_sigma_m, threshold_m, origin_m, cell_size_m: float, aspect: float, *,
                          diameters_m=None, axis_ratio=0.7, block=None, positions=3) -> np.ndarray:
    """P(the map sees a rock of diameter D planted here), per cell (``core.unresolved``).

    Seen: the rock map flags it (``core.unresolved.planted_detection``: a rock resolved
    below the threshold is not seen, the geometric factor judging only what it resolves).

    The rock is planted in the sampling the map actually has: the returns' own positions
    and the regrid's weights, each node's measurement sigma and the rock map's threshold
    there. This is ``detection.rock_detection`` without its lattice: the phase of a
    scanner's pattern to the grid, a rosette's dense centre and sparse rim, a cloud's gaps
    are all in it.

    Parameters
    ----------
    points : (N, 3) float array or None, m
        The returns (None: the DEM's own nodes are the samples).
    W : (rows, cols) float array
        Sum of regrid weights (a DEM: 1 on known nodes).
    node_sigma_m : (rows, cols) float array, m
    threshold_m : float or (rows, cols) float array, m
    origin_m, cell_size_m : the grid
    aspect : float
        Rock height / diameter.
    axis_ratio : float
        Short / long horizontal axis of the planted rocks (0.7, the usual elongation of
        boulders; their area is that of a disc of diameter D, the population's D).
    block : int or None
        Cells per side of a block sharing one estimate (None: about 2 m for returns, 8 m
        for a DEM's nodes).
    positions : int
        Plants per block side.

    diameters_m : (ND,) float array, m, or None (None: ``D_PLANT``)
        The rock sizes (``diameters``).

    Returns
    -------
    (ND, rows, cols) float array (NaN where unknown)
    """
    diameters_m = D_PLANT if diameters_m is None else diameters_m
    from .core import unresolved as _k

    s = float(cell_size_m)
    rows, cols = W.shape
    x0, y0 = (float(v) for v in origin_m)
    if points is None:
        rr, cc = np.nonzero(W > 0)
        pts = np.column_stack([x0 + cc * s, y0 + rr * s])
    else:
        pts = np.asarray(points, dtype=float)[:, :2]
    px, py = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    order, start = _k.bucket_points(px, py, x0, y0, s, rows, cols)
    # a cloud's returns change phase to the grid over metres: blocks of about 2 m; a DEM's
    # samples are its nodes, the same lattice everywhere: only the threshold and the sigma
    # change, and blocks of about 8 m follow them
    b = (max(1, int(round((2.0 if points is not None else 8.0) / s))) if block is None else int(block))
    nbr, nbc = -(-rows // b), -(-cols // b)
    Dg = np.ascontiguousarray(diameters_m, dtype=float)
    out = np.empty((Dg.size, nbr, nbc))
    thr = np.ascontiguousarray(np.broadcast_to(np.asarray(threshold_m, dtype=float), (rows, cols)))
    sig = np.ascontiguousarray(np.where(np.isfinite(node_sigma_m), node_sigma_m, np.inf))
    _k.planted_detection(px, py, order, start, np.ascontiguousarray(W, dtype=float), sig, thr, x0, y0, s,
                         Dg, float(aspect), float(axis_ratio), b, int(positions), out)
    full = np.repeat(np.repeat(out, b, axis=1), b, axis=2)[:, :rows, :cols]
    return np.where((W > 0)[None], full, np.nan)


def unresolved_rocks(rocks: np.ndarray, residual_m: np.ndarray, known: np.ndarray, cell_size_m: float,
                     detectability: np.ndarray, footprint, thresholds, lander, orientations_rad,
                     orientation_index: np.ndarray, tilt_rad: np.ndarray, evaluable: np.ndarray,
                     model: RockModel | None = None, threshold_m: float = math.nan,
                     count_mask: np.ndarray | None = None, diameters_m: np.ndarray | None = None) -> UnresolvedRocks:
    """``P_unresolved`` per cell (module docstring).

    Parameters
    ----------
    rocks : (rows, cols) bool array
        The rock map (``HazardMaps.rocks``; unknown cells excluded here).
    residual_m : (rows, cols) float array, m
        ``Z - Z_s`` (signed roughness; NaN where not fitted).
    known : (rows, cols) bool array
        Measured nodes.
    cell_size_m : float, m
    detectability : (ND, rows, cols) float array
        ``planted_detectability`` of the map, at ``diameters_m``.
    footprint, thresholds, lander
        The declared rule and the lander (``HdaConfig``).
    orientations_rad : (O,) float array
        The P(safe) sweep.
    orientation_index, tilt_rad : (rows, cols) arrays
        Each cell's best orientation (index into ``orientations_rad``) and tilt there
        (``psafe.LanderSafety``); used for the pads.
    evaluable : (rows, cols) bool array
        Cells with a geometric P(safe) (others get 0).
    model : RockModel or None (None: the defaults, ``RockModel()``)
    threshold_m : float, m
        The rock map's (median) threshold, for the record.
    count_mask : (rows, cols) bool array or None
        Where detections count as evidence of rocks (and where the exposure is summed):
        ground a lander could use. The pipeline leaves out slants and their neighbours,
        whose ridges and toes the rock map flags as bumps that are relief, not rocks.
        None = every known cell.
    diameters_m : (ND,) float array, m, or None (None: ``D_PLANT``)
        The diameters of ``detectability`` (``diameters``).
    """
    diameters_m = D_PLANT if diameters_m is None else diameters_m
    model = RockModel() if model is None else model
    from .core import unresolved as _k

    s = positive("cell_size_m", cell_size_m)
    known = np.asarray(known, bool)
    cm = known if count_mask is None else (np.asarray(count_mask, bool) & known)
    rocks = np.asarray(rocks, bool) & cm
    shape = known.shape
    aspect = model.aspect
    D = np.asarray(diameters_m, dtype=float)
    H = aspect * D
    dlog = np.gradient(np.log(D))
    A = critical_areas(footprint, thresholds, lander, orientations_rad, aspect, D)    # (O, T, D)
    rules = _rules(footprint, thresholds, lander, ())
    h_break = min(rules.roughness_m, rules.clearance_m, rules.pad_rise_m)
    breaks = H > h_break
    pdet = np.where(np.isfinite(detectability), detectability, 0.0)
    # a site's detectability: the plants' mean over its footprint (where its rocks would be)
    hw = footprint.half_width(s)
    m = 2 * hw + 1
    kn = ndimage.uniform_filter(known.astype(float), m, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        p_site = np.stack([ndimage.uniform_filter(np.where(known, pd, 0.0), m, mode="constant") for pd in pdet]) / kn
    p_site = np.where(np.isfinite(p_site), p_site, 0.0)
    p_ref = np.array([float(np.median(pd[known])) if known.any() else 0.0 for pd in pdet])
    above = np.flatnonzero(p_ref >= 0.9)
    detect_h = float(H[above[0]]) if above.size else math.inf
    lev_t = np.clip(np.ceil(np.tan(np.clip(np.nan_to_num(tilt_rad, nan=0.0), 0.0, None))
                            / math.tan(float(lander.tilt_tolerance_rad)) * TILT_LEVELS) - 1, 0, TILT_LEVELS - 1)
    lev_t = lev_t.astype(np.int64)
    oi = np.clip(np.asarray(orientation_index).astype(np.int64), 0, A.shape[0] - 1)

    peaks, neg = _components(rocks, np.nan_to_num(residual_m))
    n_neg = int(neg.shape[0])
    pk = np.zeros(shape)
    if peaks.size:
        np.add.at(pk, (peaks[:, 0], peaks[:, 1]), 1.0)
    nk = np.zeros(shape)
    if neg.size:
        np.add.at(nk, (neg[:, 0], neg[:, 1]), 1.0)
    # detections under a site: within the footprint rule's or the lander's reach
    reach = max(rules.footprint_half_m * (1.0 if rules.footprint_disk else math.sqrt(2.0)),
                lander.extent_m) + 0.5 * s
    cap = max(shape)
    under = np.rint(_window_sum(pk, _disc_kernel(reach / s, cap))).astype(np.int64)
    area_known = float(cm.sum()) * s * s
    win = model.window_m if model.window_m is not None else max(4.0 * lander.extent_m, 10.0 * s)
    kern = _disc_kernel(win / s, cap)
    full = float(kern.sum()) * s * s
    N = np.rint(_window_sum(pk, kern)).astype(np.int64)
    Nn = np.rint(_window_sum(nk, kern)).astype(np.int64)
    a = np.clip(_window_sum(cm.astype(float), kern), 0.0, None) * s * s
    mu0 = n_neg / area_known if area_known > 0 else 0.0
    n_pos = int(peaks.shape[0])
    psum = np.array([float(np.sum(pd[cm])) for pd in pdet]) * s * s                 # (D,) m^2
    ok = np.asarray(evaluable, bool) & known
    p = np.zeros(shape)
    p_und = np.zeros(shape)

    if model.declared:
        k = float(model.abundance)
        dens = gr_density(D, k) * D * dlog                                             # (D,)
        E = np.take_along_axis(np.einsum("otd,dxy,d->otxy", A, 1.0 - p_site, dens)
                               .reshape(A.shape[0] * A.shape[1], *shape),
                               (oi * A.shape[1] + lev_t)[None], axis=0)[0]
        mu = np.einsum("d,dxy->xy", dens, p_site)
        mb = np.einsum("d,dxy->xy", dens * breaks, p_site)
        q = np.where(mu + mu0 > 0, mb / (mu + mu0 + 1e-300), 0.0)
        p_und = np.where(ok, np.exp(-E), 0.0)
        p = np.where(ok, p_und * (1.0 - q) ** np.minimum(under, 50), 0.0)
        pi0, alpha, k_mean, k_lo, k_hi = math.nan, math.nan, k, k, k
    else:
        kk = np.geomspace(model.k_range[0], model.k_range[1], _K_GRID if model.shape == "golombek-rapp" else 16)
        if model.shape == "golombek-rapp":
            ks, qs = kk, [None] * kk.size
        else:
            qq = np.geomspace(model.q_range[0], model.q_range[1], _Q_GRID)
            ks = np.repeat(kk, qq.size)
            qs = list(np.tile(qq, kk.size))
        dens = [gr_density(D, k, q) * D * dlog for k, q in zip(ks, qs)]
        prior = np.full(len(dens), (1.0 - model.bands) / len(dens))
        if model.bands > 0:
            kb = np.geomspace(model.k_range[0], model.k_range[1], 12)
            band = [band_density(D, k, c) * D * dlog for c in BAND_CENTRES for k in kb]
            dens += band
            prior = np.concatenate([prior, np.full(len(band), model.bands / len(band))])
            ks = np.concatenate([ks, np.tile(kb, len(BAND_CENTRES))])
        dens = np.stack(dens)                                                          # (K, D)
        ks = np.asarray(ks)
        # the map's mean detections per m^2 of each population (the window exposures are
        # relative to it, so that they average to the windows' area)
        p_mean = psum / max(area_known, 1e-300)                                        # (D,)
        mu_ref = dens @ p_mean                                                         # (K,)
        # the abundance, first without the field's structure: log-uniform prior, the count
        w = _k_posterior(n_pos, area_known * mu0 + dens @ psum, 1.0, prior)
        kh = int(np.argmax(w))
        # each cell's rock exposure relative to the reference curve, at that abundance
        rel = np.where(cm, np.einsum("d,dxy->xy", dens[kh], pdet), 0.0) / max(mu_ref[kh], 1e-300)
        e_rock = np.clip(_window_sum(rel, kern), 0.0, None) * s * s                     # m^2 at the reference
        step = max(1, int(round(0.5 * win / s)))
        sel = np.zeros(shape, bool)
        sel[::step, ::step] = True
        sel &= a >= 0.999 * full
        if sel.sum() >= 8:
            pi0, alpha, m_fit = _zinb_fit(N[sel], Nn[sel], mu0 * a[sel], e_rock[sel] / full, model.rock_free)
        else:
            pi0, alpha, m_fit = 0.0, 1.0, max(n_pos - mu0 * area_known, 0.0) / max(area_known, 1.0) * full
        # the abundance again, with the field's rock-free share and overdispersion (the
        # windows' variance deflates the map's count: a quasi-likelihood)
        disp = 1.0 + m_fit / max(alpha, 1e-9)
        w = _k_posterior(n_pos, area_known * mu0 + (1.0 - pi0) * (dens @ psum), disp, prior)
        # the abundance's marginal posterior (over every population of the grid)
        order = np.argsort(ks, kind="stable")
        cdf = np.cumsum(w[order])
        k_mean = float(np.exp(np.sum(w * np.log(ks))))
        k_lo = float(ks[order][min(np.searchsorted(cdf, 0.05), ks.size - 1)])
        k_hi = float(ks[order][min(np.searchsorted(cdf, 0.95), ks.size - 1)])
        J = _N_MAX + 1
        j = np.arange(J)
        lgam = special.gammaln(alpha + j) - special.gammaln(alpha) - special.gammaln(j + 1)
        _k.local_posterior(np.minimum(N, _N_MAX), Nn, np.ascontiguousarray(mu0 * a), np.ascontiguousarray(e_rock),
                           np.ascontiguousarray(p_site), np.log(w + 1e-300), np.ascontiguousarray(dens),
                           np.ascontiguousarray(A), oi, lev_t, breaks, mu_ref, float(mu0), float(alpha),
                           float(pi0), under, lgam,
                           -1.0 if model.credibility is None else 1.0 - float(model.credibility),
                           np.log(prior), _plausible_cut(model), ok, p, p_und)
    return UnresolvedRocks(p, p_und, under, model, k_mean, k_lo, k_hi, pi0, alpha, n_pos, n_neg,
                           area_known, float(win), float(h_break), detect_h, float(threshold_m))


def _plausible_cut(model: RockModel) -> float:
    """``RockModel.bound="plausible"``: the log-likelihood cut (0: the quantile rule)."""
    if model.bound != "plausible" or model.credibility is None:
        return 0.0
    # chi2(1).ppf(q) = ndtri((1 + q) / 2)^2 (a chi-square of one degree is a squared normal):
    # scipy.special, not scipy.stats (0.3 s of every command's start)
    return 0.5 * float(special.ndtri(0.5 * (1.0 + float(model.credibility)))) ** 2


def _k_posterior(n: int, lam: np.ndarray, disp: float, prior: np.ndarray | None = None) -> np.ndarray:
    """Posterior weights of the population grid: ``prior`` (uniform: log-uniform in the
    grid's abundances), Poisson count ``n`` of mean ``lam`` per population, the
    log-likelihood divided by ``disp``."""
    ll = (n * np.log(lam + 1e-300) - lam) / disp
    if prior is not None:
        ll = ll + np.log(prior)
    w = np.exp(ll - ll.max())
    return w / w.sum()


def local_posterior_reference(N: int, N_neg: int, a_c: float, e_rock: float, p_site: np.ndarray,
                              log_w: np.ndarray, dens: np.ndarray, area: np.ndarray, breaks: np.ndarray,
                              mu_ref: np.ndarray, mu0: float, alpha: float, pi0: float,
                              n_under: int, quantile: float | None = None, log_prior: np.ndarray | None = None,
                              cut: float = 0.0) -> tuple[float, float]:
    """One cell of ``core.unresolved.local_posterior`` by numerical integration (the oracle).

    Everything the kernel does in closed form is integrated here with ``scipy.integrate.quad``:
    the false-alarm mean ``c`` (Gamma(``a_c``, 1) a priori, the window's ``N_neg``
    negatives Poisson(c)) and the field's clustering ``xi`` (Gamma(``alpha``, ``alpha``)),
    for each abundance of the grid. Slow; the tests compare the kernel with it.

    Parameters
    ----------
    N, N_neg : int
        Positive and negative detections in the window.
    a_c, e_rock : float
        The window's false-alarm expectation and rock exposure (m^2).
    p_site : (ND,) float array
        The site's detection curve.
    log_w : (K,) float array
        Log weights of the abundance grid.
    dens : (K, ND) float array
        GR density times the diameter step.
    area : (ND,) float array, m^2
        The site's critical areas.
    breaks : (ND,) bool array
    mu_ref : (K,) float array
    mu0, alpha, pi0 : float
    n_under : int
    quantile : float or None
        ``1 - RockModel.credibility``: P is that quantile of the populations' own P under
        their posterior weights (None: the posterior mean).
    log_prior : (K,) float array or None
        The grid's log prior shares (``cut`` > 0).
    cut : float
        > 0: ``RockModel.bound="plausible"``: the smallest own P of the populations whose
        log-likelihood (weight less prior) is within ``cut`` of the largest.

    Returns
    -------
    (P_unresolved, P_undetected)
    """
    from scipy import integrate, stats

    ac = a_c + 1e-3

    def fa(m):            # int Pois(m; c) Pois(N_neg; c) Gamma(c; ac, 1) dc, up to a constant of the window
        f = lambda c: stats.poisson.pmf(m, c) * stats.poisson.pmf(N_neg, c) * stats.gamma.pdf(c, ac)  # noqa: E731
        return integrate.quad(f, 0.0, np.inf, limit=200)[0]

    fas = [fa(m) for m in range(N + 1)]
    num_t, den_t, q_t = 0.0, 0.0, 0.0
    own, weight = [], []
    for k in range(log_w.size):
        E = float(np.sum(dens[k] * (1.0 - p_site) * area))
        mu_site = float(np.sum(dens[k] * p_site))
        mu_b = float(np.sum((dens[k] * p_site)[breaks]))
        b = e_rock * mu_ref[k]

        def field(xi, E_):
            lik = sum(fas[N - j] * stats.poisson.pmf(j, b * xi) for j in range(N + 1))
            return stats.gamma.pdf(xi, alpha, scale=1.0 / alpha) * lik * math.exp(-xi * E_)

        den = pi0 * fas[N] + (1.0 - pi0) * integrate.quad(field, 0.0, np.inf, args=(0.0,), limit=200)[0]
        num = pi0 * fas[N] + (1.0 - pi0) * integrate.quad(field, 0.0, np.inf, args=(E,), limit=200)[0]
        w = math.exp(log_w[k])
        qk = mu_b / (mu_site + mu0) if mu_site + mu0 > 0 else 0.0
        den_t += w * den
        num_t += w * num
        q_t += w * den * qk
        own.append(min(num / den, 1.0) * (1.0 - qk) ** min(n_under, 50))
        weight.append(w * den)
    pu = min(num_t / den_t, 1.0)
    mean = pu * (1.0 - q_t / den_t) ** min(n_under, 50)
    if quantile is None:
        return mean, pu
    if cut > 0.0:
        ll = np.log(np.maximum(np.asarray(weight), 1e-300)) - np.asarray(log_prior)
        keep = ll >= ll.max() - cut
        return min(float(np.min(np.asarray(own)[keep])), mean), pu
    order = np.argsort(own)
    cw = np.cumsum(np.asarray(weight)[order]) / np.sum(weight)
    pq = float(np.asarray(own)[order][min(int(np.searchsorted(cw, quantile - 1e-12)), len(own) - 1)])
    return min(pq, mean), pu
