"""The exact method: LMedS on every point of every footprint window (thesis eq. 5-13).

For every cell, the known cells of the lander footprint's window
(``Footprint.offsets``) are the points ``x_i = (dc * s, dr * s, Z - Z_centre)`` (local
coordinates: the fit is exactly invariant to shifting x, y or z). LMedS draws ``t``
random triples (eq. 8), takes the plane through each (eq. 5-6), scores it by the median
squared residual (eq. 7) and keeps the best; the robust scale then separates inliers
from outliers (eq. 9-10), and an orthogonal least-squares plane is refitted on the
inliers. Slope is the angle between that plane's normal and the gravity vector
(eq. 12); roughness is ``|Z - Z_s|`` at the cell (eq. 13).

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
(``core.rng``): results do not depend on the number of threads, and the slow oracle
``planes.reference.fit_planes_reference`` draws the very same triples. With
``PlaneFitConfig(method="fast")``, ``fit_planes`` hands over to
``planes.fast.fit_planes_fast``.
"""
from __future__ import annotations

from ..core import lmeds as _k
from ..terrain import Dem
from .config import PlaneFitConfig, prepare_fit
from .fast import fit_planes_fast
from .frame import MapFrame, resolve_frame
from .result import SmoothPlanes

__all__ = ["fit_planes"]


def fit_planes(dem: Dem, config: PlaneFitConfig | None = None, rng=None, *,
               frame: MapFrame | None = None) -> SmoothPlanes:
    """LMedS smooth plane, slope and roughness for every cell (thesis eq. 5-13, numba kernel).

    With ``config.method == "fast"`` this is ``fit_planes_fast``; ``"auto"`` (the
    default) is decided for this map by ``PlaneFitConfig.resolved`` (the whole map's
    shape where ``frame`` is given).

    Parameters
    ----------
    dem : Dem
        Uniform DEM (NaN = unknown).
    config : PlaneFitConfig or None (None: the defaults, ``PlaneFitConfig()``)
    rng : Generator, int or None
        One 32-bit key is drawn from it; it fixes every triple.
    frame : MapFrame or None
        ``dem`` is a window of a larger map (``planes.frame``): its cells get the whole
        map's triples. None: ``dem`` is the map.

    Returns
    -------
    SmoothPlanes
    """
    config = PlaneFitConfig() if config is None else config
    if isinstance(config, PlaneFitConfig) and config.method == "auto" and isinstance(dem, Dem):
        config = config.resolved(frame.map_shape if frame is not None else dem.shape, dem.cell_size_m)
    if isinstance(config, PlaneFitConfig) and config.method == "fast":
        return fit_planes_fast(dem, config, rng, frame=frame)
    fs = prepare_fit(dem, config, rng)
    frame = resolve_frame(dem, frame)
    t = config.trials
    out = _k.lmeds_grid(dem.z_m, dem.cell_size_m, fs.off_r, fs.off_c, t, t * config.max_draws_factor,
                        fs.key, config.scale_code, float(config.cutoff), fs.min_points, fs.gravity,
                        config.roughness_code, config.refine_steps, frame.row0, frame.col0,
                        frame.map_shape[1])
    return SmoothPlanes(*out, footprint=config.footprint, cell_size_m=dem.cell_size_m, n_trials=t)
