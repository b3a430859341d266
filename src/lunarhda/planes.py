"""Smooth planes by LMedS: slope and roughness (thesis section 2.3, eq. 5-13).

For every cell, the known cells of a lander-footprint window are the points
``x_i = (dc * s, dr * s, Z - Z_centre)`` (local coordinates: the fit is exactly
invariant to shifting x, y or z). LMedS draws ``t`` random triples (eq. 8), takes the
plane through each (eq. 5-6), scores it by the median squared residual (eq. 7) and
keeps the best; the robust scale then separates inliers from outliers (eq. 9-10), and
an orthogonal least-squares plane is refitted on the inliers. Slope is the angle
between that plane's normal and the gravity vector (eq. 12); roughness is
``|Z - Z_s|`` at the cell (eq. 13).

Where this departs from the thesis, and why
-------------------------------------------
* eq. 7 squares ``n . x + d`` with the un-normalised cross product ``n`` of eq. 6, so a
  triple spanning a large triangle scores worse than a small one on the same plane.
  We normalise ``n``: the residual is the orthogonal distance.
* eq. 9 reads ``sigma = 1.4826 (1 + 5/(t - 3)) r_median`` with ``t`` the number of
  trials and ``r_median`` the median *squared* residual; eq. 10 compares a squared
  residual with ``sigma``. The standard robust scale (Rousseeuw & Leroy, *Robust
  Regression and Outlier Detection*, Wiley 1987, eq. 1.3 of ch. 5) is
  ``s0 = 1.4826 (1 + 5/(n - p)) sqrt(med r_i^2)`` with ``n`` points and ``p = 3``
  parameters, and a point is an outlier when ``|r_i| > 2.5 s0``. That is the default
  (``scale="rousseeuw"``, ``cutoff=2.5``); ``scale="thesis"`` keeps the printed form.
* The median is Rousseeuw's order statistic ``h = floor(n/2) + 1`` (1-based) over all
  window points; the thesis leaves out the three that define the plane, which only
  shifts the order statistic by one or two.
* Triples whose horizontal projection is collinear (common on a regular grid) define a
  vertical plane; they are skipped and another triple is drawn, up to ``max_draws``.
  A cell with no valid triple is marked ``DEGENERATE``, not an error.

The random triples come from counter-based draws keyed once from ``rng``
(``core.rng``): results do not depend on the number of threads, and
``fit_planes_reference`` (a per-cell Python loop, the tests' oracle) draws the very
same triples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import as_rng, in_range, one_of, positive, positive_int
from .core import lmeds as _k
from .core.rng import cell_stream, distinct_triple
from .terrain import Dem

__all__ = ["PlaneFitConfig", "SmoothPlanes", "n_trials_for", "footprint_offsets",
           "fit_planes", "fit_planes_reference", "STATUS"]

STATUS = {"ok": _k.OK, "unknown_centre": _k.UNKNOWN_CENTRE,
          "too_few_points": _k.TOO_FEW_POINTS, "degenerate": _k.DEGENERATE}
_SCALES = {"rousseeuw": _k.SCALE_ROUSSEEUW, "thesis": _k.SCALE_THESIS}
_ROUGH = {"cell": _k.ROUGH_CELL, "footprint_max": _k.ROUGH_MAX}
_SHAPES = ("square", "disk")
_ROBUST = ("consensus", "window")


def n_trials_for(p_success: float, outlier_fraction: float) -> int:
    """Number of random triples of eq. 8.

    ``t = ceil(ln(1 - P) / ln(1 - (1 - o)^3))``: with ``t`` triples, at least one is
    outlier-free with probability ``P``. Table 3.1 (P = 0.99, o = 0.1) gives
    ``ln 0.01 / ln 0.271 = 3.53``, so ``t = 4``.
    """
    P = in_range("p_success", p_success, 0.0, 1.0, lo_open=True, hi_open=True)
    o = in_range("outlier_fraction", outlier_fraction, 0.0, 1.0, hi_open=True)
    good = (1.0 - o) ** 3
    if good >= 1.0:
        return 1
    return max(1, int(math.ceil(math.log(1.0 - P) / math.log(1.0 - good))))


@dataclass(frozen=True)
class PlaneFitConfig:
    """LMedS smooth-plane settings (Table 3.1 defaults).

    Parameters
    ----------
    footprint_m : float
        Lander footprint (5 m): the side of the square window, or the disk's diameter.
    p_success : float
        ``P`` of eq. 8 (0.99).
    outlier_fraction : float
        ``o`` of eq. 8, the expected rock fraction (0.1).
    n_trials : int or None
        Override of eq. 8's ``t``.
    scale : {"rousseeuw", "thesis"}
        Robust-scale form (see the module docstring).
    cutoff : float
        Inlier cut-off in robust standard deviations (2.5; Rousseeuw form only).
    min_points : int or None
        Fewest known cells for a fit; None = half the full window (at least 4).
    footprint_shape : {"square", "disk"}
    roughness : {"cell", "footprint_max"}
        ``"cell"`` is eq. 13; ``"footprint_max"`` takes the largest ``|Z - Z_s|`` under
        the footprint (the usual definition in Johnson et al. 2002).
    gravity : (3,) floats
        ``n_g`` of eq. 12 (default straight down).
    max_draws_factor : int
        Triples drawn at most per cell, as a multiple of ``t``.
    refine_steps : int
        Inlier selections with a least-squares refit after LMedS. 1 (default) is eq. 10
        followed by one refit, as in the thesis and in Rousseeuw & Leroy's reweighted
        least squares. More are concentration steps (rescale on the current plane,
        reselect, refit; stop when the inlier count repeats): with few trials (eq. 8
        gives 4) and large windows the single refit depends on which triples were drawn,
        the iterated one much less (see ``benchmarks/bench_fullres.py``).
    method : {"exact", "fast"}
        ``"exact"``: LMedS on every window point (the thesis's algorithm). ``"fast"``:
        sliding-window least-squares planes everywhere with the outlier cells left out,
        and robust fits only where a window is not one plane (``fit_planes_fast``;
        square footprint and ``roughness="cell"`` only).
    fast_max_points : int
        Largest sub-grid the fast method scores LMedS on (stride chosen to fit) with
        ``fast_robust="window"``, and runs the concentration steps on.
    fast_outlier_m : float or None
        Smallest deviation (m) that makes a cell an outlier (default 1 mm); above it a
        cell is an outlier when its deviation from its own window's plane exceeds
        ``cutoff`` times that window's RMS residual (eq. 10's rule).
    fast_iterations : int
        Least-squares rounds at most: ``fast_iterations - 1`` of finding the outliers
        (with those found so far left out), then the final fit without them.
    fast_planarity_deg : float
        A window whose plane differs from any of its four half-size quadrant planes by
        more than this (or than 4 x the quadrant plane's noise) holds a slope break and
        gets a robust fit.
    fast_full_refine : bool
        After the subsampled LMedS, run the concentration steps on the whole window
        (``fast_robust="window"`` only).
    fast_robust : {"consensus", "window"}
        How the fast method fits the windows that need a robust fit. ``"consensus"``
        (default): candidate planes shared by ``fast_tile`` x ``fast_tile`` blocks,
        scored and refitted for every window in O(1) from summed-area tables
        (``core.consensus``). ``"window"``: subsampled LMedS window by window.
    fast_tile : int
        Block side, cells, for ``fast_robust="consensus"``.
    fast_consensus_points : int
        The consensus scores and refits each window on a regular lattice of about this
        many of its points at most (every ``k``-th row and column; 600 points give a
        slope to about 0.03 deg at 2 cm noise over 5 m).
    """

    footprint_m: float = 5.0
    p_success: float = 0.99
    outlier_fraction: float = 0.1
    n_trials: int | None = None
    scale: str = "rousseeuw"
    cutoff: float = 2.5
    min_points: int | None = None
    footprint_shape: str = "square"
    roughness: str = "cell"
    gravity: tuple[float, float, float] = (0.0, 0.0, -1.0)
    max_draws_factor: int = 10
    refine_steps: int = 1
    method: str = "exact"
    fast_max_points: int = 300
    fast_outlier_m: float | None = None
    fast_iterations: int = 4
    fast_planarity_deg: float = 1.0
    fast_full_refine: bool = True
    fast_robust: str = "consensus"
    fast_tile: int = 16
    fast_consensus_points: int = 600

    def __post_init__(self):
        positive("footprint_m", self.footprint_m)
        t = self.trials
        one_of("scale", self.scale, tuple(_SCALES))
        if self.scale == "thesis" and t <= 3:
            raise ValueError(f"scale='thesis' divides by t - 3 (eq. 9), so n_trials must be > 3, got {t}")
        positive("cutoff", self.cutoff)
        if self.min_points is not None:
            positive_int("min_points", self.min_points, 4)
        one_of("footprint_shape", self.footprint_shape, _SHAPES)
        one_of("roughness", self.roughness, tuple(_ROUGH))
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (3,) or not np.isfinite(g).all() or not np.linalg.norm(g) > 0:
            raise ValueError(f"gravity must be a non-zero finite 3-vector, got {self.gravity!r}")
        positive_int("max_draws_factor", self.max_draws_factor, 1)
        positive_int("refine_steps", self.refine_steps, 1)
        one_of("method", self.method, ("exact", "fast"))
        positive_int("fast_max_points", self.fast_max_points, 9)
        if self.fast_outlier_m is not None:
            positive("fast_outlier_m", self.fast_outlier_m)
        positive_int("fast_iterations", self.fast_iterations, 1)
        positive("fast_planarity_deg", self.fast_planarity_deg)
        one_of("fast_robust", self.fast_robust, _ROBUST)
        positive_int("fast_tile", self.fast_tile, 2)
        positive_int("fast_consensus_points", self.fast_consensus_points, 9)
        if self.method == "fast" and (self.footprint_shape != "square" or self.roughness != "cell"):
            raise ValueError("method='fast' needs footprint_shape='square' and roughness='cell', got "
                             f"{self.footprint_shape!r} and {self.roughness!r}")

    @property
    def trials(self) -> int:
        if self.n_trials is not None:
            return positive_int("n_trials", self.n_trials, 1)
        return n_trials_for(self.p_success, self.outlier_fraction)


def footprint_offsets(footprint_m: float, cell_size_m: float, shape: str = "square"):
    """Row and column offsets of the cells under the lander footprint.

    The half-width in cells is ``ceil(footprint / (2 s))`` so that the window covers
    the footprint (conservative: 5 m at 0.875 m gives 7 x 7 cells, 6.1 m).

    Returns
    -------
    off_r, off_c : (K,) int64 arrays
    half_width : int
    """
    fp = positive("footprint_m", footprint_m)
    s = positive("cell_size_m", cell_size_m)
    one_of("footprint_shape", shape, _SHAPES)
    hw = max(1, int(math.ceil(0.5 * fp / s - 1e-9)))
    rr, cc = np.mgrid[-hw:hw + 1, -hw:hw + 1]
    if shape == "disk":
        keep = (rr * s) ** 2 + (cc * s) ** 2 <= (hw * s) ** 2 + 1e-9
        rr, cc = rr[keep], cc[keep]
    return np.ascontiguousarray(rr.ravel(), np.int64), np.ascontiguousarray(cc.ravel(), np.int64), hw


@dataclass(frozen=True, eq=False)
class SmoothPlanes:
    """Per-cell smooth planes and the terrain parameters (all (rows, cols)).

    Attributes
    ----------
    normal : (rows, cols, 3) float array
        Unit plane normal, oriented up (z >= 0); NaN where not fitted.
    z_smooth_m : float array, m
        Smooth-plane elevation at the cell (eq. 11).
    slope_rad : float array, rad
        Eq. 12; NaN where not fitted.
    roughness_m : float array, m
        Eq. 13 (or the footprint maximum); NaN where not fitted.
    n_points, n_inliers : int32 arrays
    status : int8 array
        Codes of ``STATUS``.
    half_width : int
        Footprint half-width in cells.
    cell_size_m : float
    n_trials : int
    """

    normal: np.ndarray
    z_smooth_m: np.ndarray
    slope_rad: np.ndarray
    roughness_m: np.ndarray
    n_points: np.ndarray
    n_inliers: np.ndarray
    status: np.ndarray
    half_width: int
    cell_size_m: float
    n_trials: int

    @property
    def slope_deg(self) -> np.ndarray:
        return np.rad2deg(self.slope_rad)

    @property
    def fitted(self) -> np.ndarray:
        return self.status == _k.OK


def _prepare(dem, config, rng):
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    if not isinstance(config, PlaneFitConfig):
        raise TypeError(f"config must be a PlaneFitConfig, got {type(config).__name__}")
    off_r, off_c, hw = footprint_offsets(config.footprint_m, dem.cell_size_m, config.footprint_shape)
    rows, cols = dem.shape
    if 2 * hw + 1 > min(rows, cols):
        raise ValueError(f"footprint_m {config.footprint_m:g} m spans {2 * hw + 1} cells at "
                         f"{dem.cell_size_m:g} m, larger than the {rows} x {cols} map")
    min_points = config.min_points if config.min_points is not None else max(4, off_r.size // 2)
    key = int(as_rng(rng).integers(0, 2 ** 32))
    g = np.asarray(config.gravity, dtype=float)
    return off_r, off_c, hw, min_points, key, g / np.linalg.norm(g)


def fit_planes(dem: Dem, config: PlaneFitConfig = PlaneFitConfig(), rng=None) -> SmoothPlanes:
    """LMedS smooth plane, slope and roughness for every cell (numba kernel).

    With ``config.method == "fast"`` this is ``fit_planes_fast``.

    Parameters
    ----------
    dem : Dem
        Uniform DEM (NaN = unknown).
    config : PlaneFitConfig
    rng : Generator, int or None
        One 32-bit key is drawn from it; it fixes every triple.

    Returns
    -------
    SmoothPlanes
    """
    if isinstance(config, PlaneFitConfig) and config.method == "fast":
        return fit_planes_fast(dem, config, rng)
    off_r, off_c, hw, min_points, key, g = _prepare(dem, config, rng)
    t = config.trials
    out = _k.lmeds_grid(dem.z_m, dem.cell_size_m, off_r, off_c, t, t * config.max_draws_factor,
                        key, _SCALES[config.scale], float(config.cutoff), min_points, g,
                        _ROUGH[config.roughness], config.refine_steps)
    return SmoothPlanes(*out, half_width=hw, cell_size_m=dem.cell_size_m, n_trials=t)


def fit_planes_fast(dem: Dem, config: PlaneFitConfig = PlaneFitConfig(method="fast"),
                    rng=None) -> SmoothPlanes:
    """Full-resolution smooth planes: O(1) least squares, robust fits only where needed.

    1. Cells that stick out of their own window's (vertical least-squares) plane by more
       than ``cutoff`` times the window's RMS residual (rocks, holes) are outliers: they
       are left out of the sums and the planes fitted again, ``fast_iterations`` rounds
       at most (``core.fastplanes.box_outliers``). This is eq. 10's inlier selection,
       decided once per cell for all windows instead of per window.
    2. Every window's orthogonal least-squares plane without the outliers, from sliding
       window sums of the point moments (``core.fastplanes.box_planes``): cost
       independent of the footprint.
    3. Windows that are not one plane (a half-size quadrant plane tilted more than
       ``max(fast_planarity_deg, 4 x its noise)`` from the window's: a slope break or a
       crater wall, whose parts are each other's outliers) get a robust fit.
       ``fast_robust="consensus"`` (default, ``core.consensus``): candidate planes shared
       by ``fast_tile``-cell blocks, one LMedS scale per block, the MSAC choice and the
       least-squares refit of every window in O(1) from summed-area tables of the
       candidates' inliers; ``refine_steps > 1`` adds concentration steps window by
       window (``core.fastplanes.concentrate``). ``"window"``: LMedS window by window
       with the same triples, scale and concentration steps as ``fit_planes``, scored
       on a strided sub-grid of at most ``fast_max_points`` points, then refined on the
       whole window (``fast_full_refine``).

    Agreement with ``fit_planes`` (exact) is tested on the five built-in terrains
    (``tests/test_planes.py``): the exact LMedS with the thesis's t = 4 triples does not
    agree with itself (another seed) to 0.5 deg on most cells, so the test asks the fast
    method to agree with it at least as well as it agrees with itself, on slope and on
    the hazard class. ``benchmarks/bench_fullres.py`` prints the table, and the same
    against a converged LMedS (50 trials, 10 concentration steps).
    ``n_inliers`` counts the points of the final least-squares fit (lattice points where
    the consensus ran).
    """

    from .core import consensus as _c
    from .core import fastplanes as _f

    if config.method != "fast":
        config = PlaneFitConfig(**{**config.__dict__, "method": "fast"})
    off_r, off_c, hw, min_points, key, g = _prepare(dem, config, rng)
    Z = dem.z_m
    s = dem.cell_size_m
    known = np.isfinite(Z)
    # heights are taken relative to the mean for conditioning of the moment sums
    z_ref = float(Z[known].mean()) if known.any() else 0.0
    exclude = np.zeros(Z.shape, dtype=np.bool_)
    floor = config.fast_outlier_m if config.fast_outlier_m is not None else 1e-3
    for _ in range(config.fast_iterations - 1):
        new = _f.box_outliers(Z, s, hw, min_points, exclude, float(config.cutoff), floor, z_ref)
        if np.array_equal(new, exclude):
            break
        exclude = new
    normal, z_s, slope, dev, rms, n_pts, n_used, status = _f.box_planes(Z, s, hw, min_points, g,
                                                                        exclude, z_ref)
    fitted = status == _k.OK
    hw2 = max(1, hw // 2)
    half_planes = _f.box_planes(Z, s, hw2, 3, g, exclude, z_ref, False)
    half, z_half = half_planes[0], half_planes[1]
    disagree = _f.quadrant_disagreement(normal, half, hw2)
    # a quadrant's normal is noisy: its LS tilt error is about rms / sqrt(sum dx^2), with
    # sum dx^2 = n m^2 s^2 (m^2 - 1) / 12 over an m x m quadrant; allow 4 of those
    m = 2 * hw2 + 1
    noise_rad = rms / (s * np.sqrt(m * m * (m * m - 1) / 12.0))
    with np.errstate(invalid="ignore"):
        robust = fitted & (disagree > np.maximum(np.deg2rad(config.fast_planarity_deg), 4.0 * noise_rad))
    t = config.trials
    stride = max(1, int(math.ceil(math.sqrt(off_r.size / config.fast_max_points))))
    # points used where the fit stayed least-squares: the window's known cells minus outliers
    n_in = np.where(fitted, n_used, 0).astype(np.int32)
    if config.fast_robust == "window" or config.refine_steps > 1:
        rr, cc = (a.astype(np.int64) for a in np.nonzero(robust))
    if config.fast_robust == "window":
        sub_min = max(4, min(min_points, ((2 * (hw // stride) + 1) ** 2) // 2))
        _f.lmeds_robust(Z, s, hw, stride, rr, cc, t,
                        t * config.max_draws_factor, key, _SCALES[config.scale],
                        float(config.cutoff), sub_min, g, config.refine_steps,
                        config.fast_full_refine, half, z_half, hw2,
                        normal, z_s, slope, dev, n_in, status)
    else:
        blocks = robust_blocks(robust, config.fast_tile)
        # the consensus windows' points: every cell, or a lattice of at most about
        # fast_consensus_points per window
        cstride = max(1, int(math.floor(math.sqrt(off_r.size / config.fast_consensus_points))))
        # the choice between candidates is made on a lattice twice as coarse (a quarter
        # of the points) when that still leaves fast_consensus_points / 4 per window
        sel = cstride * 2 if off_r.size >= 4 * config.fast_consensus_points else cstride
        tau = np.full(blocks.shape[0], np.nan)
        _c.consensus_planes(Z, s, hw, hw2, config.fast_tile, cstride, sel, robust, blocks,
                            _SCALES[config.scale], float(config.cutoff), t, g, half, z_half,
                            normal, z_s, slope, dev, n_in, tau)
        if config.refine_steps > 1:
            # the consensus step is eq. 10 and one refit; further (concentration) steps
            # are per window, from the consensus plane
            _f.concentrate(Z, s, hw, stride, rr, cc, t,
                           _SCALES[config.scale], float(config.cutoff), config.refine_steps - 1,
                           config.fast_full_refine, g, normal, z_s, slope, dev, n_in)
    out = SmoothPlanes(normal, z_s, slope, dev, n_pts, n_in, status, hw, s, t)
    object.__setattr__(out, "robust_mask", robust)
    object.__setattr__(out, "outlier_mask", exclude)
    return out


def robust_blocks(robust: np.ndarray, tile: int) -> np.ndarray:
    """Blocks ``(B, 4)`` of ``r0, r1, c0, c1`` holding a True cell of ``robust``.

    The map is cut evenly into ``ceil(rows / tile) x ceil(cols / tile)`` blocks of at
    most ``tile`` cells a side (no sliver blocks at the edges: each block costs a
    window-sized margin, whatever its size).
    """
    rows, cols = robust.shape
    er = np.linspace(0, rows, -(-rows // tile) + 1).round().astype(np.int64)
    ec = np.linspace(0, cols, -(-cols // tile) + 1).round().astype(np.int64)
    cnt = np.add.reduceat(np.add.reduceat(robust.astype(np.int32), er[:-1], axis=0), ec[:-1], axis=1)
    br, bc = np.nonzero(cnt)
    return np.ascontiguousarray(np.column_stack([er[br], er[br + 1], ec[bc], ec[bc + 1]]),
                                dtype=np.int64)


def fit_planes_reference(dem: Dem, config: PlaneFitConfig = PlaneFitConfig(),
                         rng=None) -> SmoothPlanes:
    """The same fit, written as a plain per-cell loop with NumPy (slow; the oracle).

    Independent of the kernel except for the triple draws, which must be the same for
    a cell-by-cell comparison: ``np.cross`` planes, ``np.partition`` order statistic,
    ``np.linalg.eigh`` refit.
    """
    off_r, off_c, hw, min_points, key, g = _prepare(dem, config, rng)
    t = config.trials
    max_draws = t * config.max_draws_factor
    Z = dem.z_m
    s = dem.cell_size_m
    rows, cols = Z.shape
    normal = np.full((rows, cols, 3), np.nan)
    z_s = np.full((rows, cols), np.nan)
    slope = np.full((rows, cols), np.nan)
    rough = np.full((rows, cols), np.nan)
    n_pts = np.zeros((rows, cols), np.int32)
    n_in = np.zeros((rows, cols), np.int32)
    status = np.zeros((rows, cols), np.int8)
    for r in range(rows):
        for c in range(cols):
            if not np.isfinite(Z[r, c]):
                status[r, c] = _k.UNKNOWN_CENTRE
                continue
            rr, cc = r + off_r, c + off_c
            inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
            rr, cc, orr, occ = rr[inside], cc[inside], off_r[inside], off_c[inside]
            zz = Z[rr, cc]
            known = np.isfinite(zz)
            P = np.column_stack([occ[known] * s, orr[known] * s, zz[known] - Z[r, c]])
            n = P.shape[0]
            n_pts[r, c] = n
            if n < min_points:
                status[r, c] = _k.TOO_FEW_POINTS
                continue
            state = cell_stream(key, r * cols + c)
            best = None
            good = 0
            draw = 0
            while good < t and draw < max_draws:
                ia, ib, ic = distinct_triple(state, draw, n)
                draw += 1
                u, v = P[ib] - P[ia], P[ic] - P[ia]
                nv = np.cross(u, v)
                if abs(nv[2]) <= 1e-9 * np.linalg.norm(u[:2]) * np.linalg.norm(v[:2]):
                    continue
                nv = nv / np.linalg.norm(nv)
                d = -nv @ P[ia]
                med = np.partition((P @ nv + d) ** 2, n // 2)[n // 2]
                good += 1
                if best is None or med < best[0]:
                    best = (med, nv, d)
            if best is None:
                status[r, c] = _k.DEGENERATE
                continue
            med, nv, d = best
            prev = -1
            for step in range(config.refine_steps):
                if step > 0:
                    med = np.partition((P @ nv + d) ** 2, n // 2)[n // 2]
                if config.scale == "thesis":
                    thr2 = 1.4826 * (1.0 + 5.0 / (t - 3)) * med
                else:
                    thr2 = (config.cutoff * 1.4826 * (1.0 + 5.0 / (n - 3)) * np.sqrt(med)) ** 2
                thr2 = max(thr2, 1e-18)
                inl = (P @ nv + d) ** 2 <= thr2
                n_in[r, c] = int(inl.sum())
                if inl.sum() < 3 or inl.sum() == prev:
                    break
                prev = int(inl.sum())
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
            normal[r, c] = nv
            slope[r, c] = np.arccos(min(1.0, abs(nv @ g)))
            zloc = -d / nv[2]
            z_s[r, c] = Z[r, c] + zloc
            if config.roughness == "footprint_max":
                rough[r, c] = np.max(np.abs(P[:, 2] + (P[:, :2] @ nv[:2] + d) / nv[2]))
            else:
                rough[r, c] = abs(zloc)
    return SmoothPlanes(normal, z_s, slope, rough, n_pts, n_in, status, hw, s, t)
