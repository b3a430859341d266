"""Smooth-plane settings: ``PlaneFitConfig``, the fast method's ``FastOptions``, eq. 8.

``prepare_fit`` resolves a configuration against one DEM (the footprint's window in
cells, the fewest points for a fit, the key of the random triples, unit gravity): the
exact method, the fast one and the reference oracle all start from it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .._validate import as_rng, in_range, one_of, positive, positive_int
from ..core import lmeds as _k
from ..footprint import Footprint
from ..terrain import Dem

__all__ = ["PlaneFitConfig", "FastOptions", "FitSetup", "n_trials_for", "prepare_fit",
           "METHODS", "SCALES", "ROUGHNESS", "ROBUST", "AUTO_EXACT_MAX_POINTS"]

METHODS = ("auto", "exact", "fast")
#: ``method="auto"`` runs the exact LMedS up to this many window points in all (cells x
#: footprint window cells: about 0.2-0.5 s on 2 cores), the fast method above. The fast
#: method's agreement with the exact one is tested from 120 x 120 cells with a 51 x 51
#: window (3.7e7 points, ``tests/test_planes.py``), the first size ``auto`` hands to it.
AUTO_EXACT_MAX_POINTS = 20_000_000
SCALES = {"rousseeuw": _k.SCALE_ROUSSEEUW, "thesis": _k.SCALE_THESIS}
ROUGHNESS = {"cell": _k.ROUGH_CELL, "footprint_max": _k.ROUGH_MAX}
ROBUST = ("consensus", "window")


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
class FastOptions:
    """Options of the fast method (``PlaneFitConfig(method="fast")``, ``fit_planes_fast``).

    Parameters
    ----------
    robust : {"consensus", "window"}
        How the windows that need a robust fit are fitted. ``"consensus"`` (default):
        candidate planes shared by ``tile`` x ``tile`` blocks, scored and refitted for
        every window in O(1) from summed-area tables (``core.consensus``). ``"window"``:
        subsampled LMedS window by window (``core.fastplanes.lmeds_robust``).
    planarity_deg : float, degrees
        A window whose plane differs from any of its four half-size quadrant planes by
        more than this (or than 4 x the quadrant plane's noise) holds a slope break and
        gets a robust fit.
    outlier_m : float, m
        Smallest deviation that makes a cell an outlier (1 mm); above it a cell is an
        outlier when its deviation from its own window's plane exceeds ``cutoff`` times
        that window's RMS residual (eq. 10's rule).
    iterations : int
        Least-squares rounds at most: ``iterations - 1`` of finding the outliers (with
        those found so far left out), then the final fit without them.
    tile : int, cells
        Block side for ``robust="consensus"``.
    consensus_points : int
        The consensus scores and refits each window on a regular lattice of about this
        many of its points at most (every ``k``-th row and column; 600 points give a
        slope to about 0.03 deg at 2 cm noise over 5 m).
    max_points : int
        Largest sub-grid that ``robust="window"`` scores LMedS on (stride chosen to fit),
        and that the concentration steps (``refine_steps > 1``) run on.
    full_refine : bool
        After the sub-grid, run the concentration steps on the whole window too.
    """

    robust: str = "consensus"
    planarity_deg: float = 1.0
    outlier_m: float = 1e-3
    iterations: int = 4
    tile: int = 16
    consensus_points: int = 600
    max_points: int = 300
    full_refine: bool = True

    def __post_init__(self):
        one_of("fast robust", self.robust, ROBUST)
        positive("fast planarity_deg", self.planarity_deg)
        positive("fast outlier_m", self.outlier_m)
        positive_int("fast iterations", self.iterations, 1)
        positive_int("fast tile", self.tile, 2)
        positive_int("fast consensus_points", self.consensus_points, 9)
        positive_int("fast max_points", self.max_points, 9)
        if not isinstance(self.full_refine, (bool, np.bool_)):
            raise TypeError(f"fast full_refine must be True or False, got {self.full_refine!r}")

    def to_record(self) -> dict:
        """The ``fast_*`` fields of ``result.json``'s ``parameters.lmeds`` (names fixed)."""
        return {"fast_max_points": self.max_points, "fast_outlier_m": self.outlier_m,
                "fast_iterations": self.iterations, "fast_planarity_deg": self.planarity_deg,
                "fast_full_refine": bool(self.full_refine), "fast_robust": self.robust,
                "fast_tile": self.tile, "fast_consensus_points": self.consensus_points}


@dataclass(frozen=True)
class PlaneFitConfig:
    """LMedS smooth-plane settings (Table 3.1 defaults).

    Parameters
    ----------
    footprint : Footprint
        Lander footprint (5 m square): the fitting window is its cells.
    p_success : float
        ``P`` of eq. 8 (0.99).
    outlier_fraction : float
        ``o`` of eq. 8, the expected rock fraction (0.1).
    n_trials : int or None
        Override of eq. 8's ``t``.
    scale : {"rousseeuw", "thesis"}
        Robust-scale form (see the ``planes`` package docstring).
    cutoff : float
        Inlier cut-off in robust standard deviations (2.5; Rousseeuw form only).
    min_points : int or None
        Fewest known cells for a fit; None = half the full window (at least 4).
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
    method : {"auto", "exact", "fast"}
        ``"exact"``: LMedS on every window point (the thesis's algorithm,
        ``planes.exact``). ``"fast"``: sliding-window least-squares planes everywhere
        with the outlier cells left out, and robust fits only where a window is not one
        plane (``planes.fast``; square footprint and ``roughness="cell"`` only).
        ``"auto"`` (``HdaConfig``'s and the CLI's default): exact while the map's window
        points (cells x window cells) stay within ``AUTO_EXACT_MAX_POINTS``, fast above
        (where the fast method is available); ``resolved`` makes the choice for one map.
        ``fit_planes`` with the default ``"exact"`` stays the thesis's algorithm.
    fast : FastOptions
        The fast method's options (unused by the exact one).
    method_choice : str or None
        Set by ``resolved`` when ``method`` was ``"auto"``: why this method (one line,
        ``result.json``'s ``parameters.lmeds.method_choice``). None: the method was given.

    Examples
    --------
    >>> PlaneFitConfig(method="auto").resolved((101, 101), 0.875).method  # Table 3.1: 7 x 7
    'exact'
    >>> kinect = PlaneFitConfig(footprint=Footprint(0.2), method="auto")   # 0.2 m footprint
    >>> kinect.resolved((158, 165), 0.01).method              # 21 x 21 window: 1.15e7 points
    'exact'
    >>> kinect.resolved((511, 534), 0.003).method             # 69 x 69 window: 1.3e9 points
    'fast'
    """

    footprint: Footprint = Footprint()
    p_success: float = 0.99
    outlier_fraction: float = 0.1
    n_trials: int | None = None
    scale: str = "rousseeuw"
    cutoff: float = 2.5
    min_points: int | None = None
    roughness: str = "cell"
    gravity: tuple[float, float, float] = (0.0, 0.0, -1.0)
    max_draws_factor: int = 10
    refine_steps: int = 1
    method: str = "exact"
    fast: FastOptions = FastOptions()
    method_choice: str | None = None

    def __post_init__(self):
        if not isinstance(self.footprint, Footprint):
            raise TypeError(f"footprint must be a Footprint, got {type(self.footprint).__name__} "
                            f"{self.footprint!r}")
        t = self.trials
        one_of("scale", self.scale, tuple(SCALES))
        if self.scale == "thesis" and t <= 3:
            raise ValueError(f"scale='thesis' divides by t - 3 (eq. 9), so n_trials must be > 3, got {t}")
        positive("cutoff", self.cutoff)
        if self.min_points is not None:
            positive_int("min_points", self.min_points, 4)
        one_of("roughness", self.roughness, tuple(ROUGHNESS))
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (3,) or not np.isfinite(g).all() or not np.linalg.norm(g) > 0:
            raise ValueError(f"gravity must be a non-zero finite 3-vector, got {self.gravity!r}")
        positive_int("max_draws_factor", self.max_draws_factor, 1)
        positive_int("refine_steps", self.refine_steps, 1)
        one_of("method", self.method, METHODS)
        if self.method_choice is not None and not isinstance(self.method_choice, str):
            raise TypeError(f"method_choice must be a string or None, got {self.method_choice!r}")
        if not isinstance(self.fast, FastOptions):
            raise TypeError(f"fast must be FastOptions, got {type(self.fast).__name__} {self.fast!r}")
        if self.method == "fast" and (self.footprint.shape != "square" or self.roughness != "cell"):
            raise ValueError("method='fast' needs a square footprint and roughness='cell', got "
                             f"footprint shape {self.footprint.shape!r} and roughness {self.roughness!r}")

    @property
    def trials(self) -> int:
        """Eq. 8's ``t`` (or ``n_trials`` where given)."""
        if self.n_trials is not None:
            return positive_int("n_trials", self.n_trials, 1)
        return n_trials_for(self.p_success, self.outlier_fraction)

    @property
    def fast_available(self) -> bool:
        """The fast method fits this footprint and roughness (square, ``"cell"``)."""
        return self.footprint.shape == "square" and self.roughness == "cell"

    def resolved(self, shape: tuple[int, int], cell_size_m: float) -> "PlaneFitConfig":
        """This configuration with ``method="auto"`` decided for a ``shape`` map at ``cell_size_m``.

        Exact while ``cells x window cells <= AUTO_EXACT_MAX_POINTS`` or where the fast
        method does not apply (disk footprint, ``roughness="footprint_max"``), fast
        above; ``method_choice`` says why. A given method is returned unchanged.
        """
        if self.method != "auto":
            return self
        side = 2 * self.footprint.half_width(cell_size_m) + 1
        cells = int(shape[0]) * int(shape[1])
        work = cells * side * side
        what = (f"{cells:,} cells x {side} x {side} window = {work:.3g} points")
        if work <= AUTO_EXACT_MAX_POINTS:
            return replace(self, method="exact",
                           method_choice=f"auto: exact LMedS, {what} <= {AUTO_EXACT_MAX_POINTS:.3g}")
        if not self.fast_available:
            return replace(self, method="exact",
                           method_choice=f"auto: exact LMedS, {what}, but the fast method needs a square "
                                         f"footprint and roughness='cell' (footprint {self.footprint.shape}, "
                                         f"roughness {self.roughness!r})")
        return replace(self, method="fast",
                       method_choice=f"auto: fast method, {what} > {AUTO_EXACT_MAX_POINTS:.3g}")

    @property
    def scale_code(self) -> int:
        """``scale`` as the kernels' code (``core.lmeds.SCALE_*``)."""
        return SCALES[self.scale]

    @property
    def roughness_code(self) -> int:
        """``roughness`` as the kernels' code (``core.lmeds.ROUGH_*``)."""
        return ROUGHNESS[self.roughness]

    def to_record(self) -> dict:
        """The ``parameters.lmeds`` fields of ``result.json`` (names fixed: other tools read them).

        ``n_trials`` is the ``t`` used (eq. 8 or the override); ``method`` is the one
        that ran (``"auto"`` only before ``resolved``), ``method_requested`` the one asked
        for, ``method_choice`` why ``auto`` chose (None when the method was given).
        """
        return {"footprint_m": float(self.footprint.size_m), "p_success": self.p_success,
                "outlier_fraction": self.outlier_fraction, "n_trials": self.trials,
                "scale": self.scale, "cutoff": self.cutoff, "min_points": self.min_points,
                "footprint_shape": self.footprint.shape, "roughness": self.roughness,
                "gravity": [float(v) for v in self.gravity],
                "max_draws_factor": self.max_draws_factor, "refine_steps": self.refine_steps,
                "method": self.method, **self.fast.to_record(),
                "method_requested": "auto" if self.method_choice else self.method,
                "method_choice": self.method_choice}


@dataclass(frozen=True, eq=False)
class FitSetup:
    """A configuration resolved against one DEM.

    Attributes
    ----------
    off_r, off_c : (K,) int64 arrays
        Row and column offsets of the footprint's cells (``Footprint.offsets``).
    half_width : int
        Footprint half-width in cells.
    min_points : int
        Fewest known cells for a fit.
    key : int
        32-bit key of the counter-based triple draws (``core.rng``).
    gravity : (3,) float array
        Unit ``n_g`` of eq. 12.
    """

    off_r: np.ndarray
    off_c: np.ndarray
    half_width: int
    min_points: int
    key: int
    gravity: np.ndarray


def prepare_fit(dem: Dem, config: PlaneFitConfig, rng=None) -> FitSetup:
    """Check ``dem`` and ``config``, and resolve the window, key and gravity.

    Raises ``ValueError`` when the footprint window is larger than the map. One 32-bit
    key is drawn from ``rng`` (Generator, int or None): it fixes every triple.
    """
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    if not isinstance(config, PlaneFitConfig):
        raise TypeError(f"config must be a PlaneFitConfig, got {type(config).__name__}")
    fp = config.footprint
    hw = fp.half_width(dem.cell_size_m)
    off_r, off_c = fp.offsets(dem.cell_size_m)
    rows, cols = dem.shape
    if 2 * hw + 1 > min(rows, cols):
        raise ValueError(f"footprint {fp.size_m:g} m spans {2 * hw + 1} cells at "
                         f"{dem.cell_size_m:g} m, larger than the {rows} x {cols} map")
    min_points = config.min_points if config.min_points is not None else max(4, off_r.size // 2)
    key = int(as_rng(rng).integers(0, 2 ** 32))
    g = np.asarray(config.gravity, dtype=float)
    return FitSetup(off_r, off_c, hw, min_points, key, g / np.linalg.norm(g))
