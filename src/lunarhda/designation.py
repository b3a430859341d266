"""Landing-point designation: the minimum of the integrated cost over eligible cells.

A cell is eligible when it was fitted, is neither a rock nor a slant, every cell under
its footprint is known and inside the map. "Under its footprint" is the footprint the
planes were fitted with (``SmoothPlanes.footprint``: a square's window, or a disk's
cells). When none is, the answer is ``status="no_safe_site"`` with no target: the tool
never picks a hazard because it had to pick something.

With a lander's P(safe) map (``lunarhda.psafe``, issue 10):

* ``min_psafe`` makes *any* strategy refuse cells whose P(safe) is below it (P is 0
  where the lander's footprint is unknown or leaves the map);
* the ``psafe`` strategy (``Strategy.rank == "p_safe"``) takes the cells whose whole
  footprint is known and inside the map (the thesis's rock and slant classes are not
  applied: the lander rule judges the same ground), keeps those whose P(safe) is within
  ``psafe_margin`` of the largest, and among them picks the least integrated cost
  (eq. 18 over terrain, DTNR and DTNS), first in row-major order on ties. A largest P of
  0 is no safe site. The margin (``PSAFE_MARGIN``, 0.02) lets the thesis's cost choose
  among sites the model cannot tell apart at the accuracy it is calibrated to.

Without these (``p_safe=None`` or a thesis strategy with ``min_psafe=None``) the
designation is the thesis's, bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .hazards import HazardMaps
from .planes import SmoothPlanes
from .terrain import Dem

__all__ = ["Designation", "eligible_cells", "eligible_mask", "designate", "PSAFE_MARGIN", "p_text"]

#: default ``psafe_margin``: sites within this of the largest P(safe) are ranked by cost.
#: P is evaluated to about 1e-4, but it is calibrated against the truth only to a few
#: per cent (``montecarlo.calibration``); finer differences are not evidence. With 1e-3,
#: the Monte Carlo's ``psafe`` designations on lunar-rough gathered on the few cells of
#: the very lowest measured tilt, one of them on a rock smaller than the grid cell
#: (unseen by the scan): 77 % truly safe. Within 0.02 the thesis's distance costs steer
#: the choice away from detected hazards (rocks cluster), and every campaign terrain is
#: then >= 99 % truly safe (README, "Calibration").
PSAFE_MARGIN = 0.02



def p_text(p: float, threshold: float | None = None) -> str:
    """A probability as text, with as many digits as it takes to stay on its side of
    ``threshold``: 0.9497 against 0.95 reads "0.9497", not "0.95" (a refusal that quotes the
    threshold itself as the best value reads as a contradiction). Two decimals otherwise.

    Examples
    --------
    >>> p_text(0.94973, 0.95), p_text(0.9712), p_text(0.951, 0.95)
    ('0.9497', '0.97', '0.95')
    """
    p = float(p)
    if threshold is None or not np.isfinite(p):
        return f"{p:.2f}"
    thr = float(threshold)
    for d in range(2, 8):
        t = f"{p:.{d}f}"
        if (float(t) < thr) == (p < thr):
            return t
    return f"{p:.8g}"

@dataclass(frozen=True)
class Designation:
    """The designated landing point.

    Attributes
    ----------
    status : {"ok", "no_safe_site"}
    strategy : str
    x_m, y_m, z_m : float or None
        Target in the input's frame (z = smooth-plane elevation at the cell).
    row, col : int or None
        Cell of the uniform DEM.
    cost : float or None
        Integrated cost there.
    slope_deg, roughness_m : float or None
    weights : dict
        MapCost weights of eq. 17.
    n_eligible : int
        Cells that could have been chosen (for ``psafe``: with P(safe) > 0, before the
        margin).
    p_safe : float or None
        The lander's P(safe) at the target, when a P(safe) map was given.
    reason : str or None
        Why there is no safe site, in one line (None when ``ok``).
    best_cell : (int, int) or None
        With ``no_safe_site`` because of ``min_psafe``: the candidate cell of largest
        P(safe) (the one that came closest).
    """

    status: str
    strategy: str
    x_m: float | None
    y_m: float | None
    z_m: float | None
    row: int | None
    col: int | None
    cost: float | None
    slope_deg: float | None
    roughness_m: float | None
    weights: dict = field(default_factory=dict)
    n_eligible: int = 0
    p_safe: float | None = None
    reason: str | None = None
    best_cell: tuple[int, int] | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def eligible_cells(planes: SmoothPlanes, maps: HazardMaps, *,
                   clear_footprint: bool = False) -> np.ndarray:
    """Boolean map of the cells a lander may be sent to.

    The footprint's cells are ``planes.footprint``'s at ``planes.cell_size_m``. With
    ``clear_footprint`` no rock or slant may lie under the footprint either (stricter
    than the thesis, which lets the distance costs keep the lander away). Cells that
    the maps' margins rule out for lack of support (``MarginMaps.ineligible``) are not
    eligible either.
    """
    ok = eligible_mask(planes.fitted, maps.rocks, maps.slants, maps.unknown,
                       planes.footprint.mask(planes.cell_size_m), clear_footprint=clear_footprint)
    if maps.margins is not None:
        ok &= ~maps.margins.ineligible
    return ok


def eligible_mask(fitted: np.ndarray, rocks: np.ndarray, slants: np.ndarray, unknown: np.ndarray,
                  footprint_mask: np.ndarray, *, clear_footprint: bool = False) -> np.ndarray:
    """``eligible_cells`` on plain arrays ((rows, cols) bool).

    ``footprint_mask``: ``Footprint.mask`` at the grid's cell size, ``(2 hw + 1)`` square.
    The array's sides are the map's edges: a cell closer than ``hw`` to one is not
    eligible (its footprint leaves the map), and outside counts as unknown. A tile of a
    larger map gets the map's answer on cells ``hw`` or more inside its sides.
    """
    rows, cols = fitted.shape
    mask = np.asarray(footprint_mask, dtype=bool)
    hw = mask.shape[0] // 2
    inside = np.zeros((rows, cols), bool)
    inside[hw:rows - hw, hw:cols - hw] = True

    def under_footprint(m):
        # a full square is separable (fast); any other shape is a general footprint
        kw = {"size": mask.shape} if mask.all() else {"footprint": mask}
        return ndimage.maximum_filter(m, mode="constant", cval=True, **kw)

    ok = inside & fitted & ~rocks & ~slants & ~under_footprint(unknown)
    if clear_footprint:
        ok &= ~under_footprint(rocks | slants)
    return ok


def designate(dem: Dem, planes: SmoothPlanes, maps: HazardMaps, *,
              clear_footprint: bool = False, p_safe=None,
              min_psafe: float | None = None, psafe_margin: float = PSAFE_MARGIN) -> Designation:
    """Pick the eligible cell of least integrated cost (first in row-major order on ties).

    Parameters
    ----------
    dem, planes, maps
        One frame's DEM, smooth planes and cost maps (``maps.strategy`` decides the rule).
    clear_footprint : bool
        No rock or slant under the footprint either (thesis strategies).
    p_safe : (rows, cols) float array or None
        The lander's P(safe) map (``LanderSafety.p_safe``: 0 where unknown); needed by
        the ``psafe`` strategy and by ``min_psafe``.
    min_psafe : float or None
        Refuse cells with P(safe) below this, whatever the strategy.
    psafe_margin : float
        ``psafe`` strategy: cells within this of the largest P(safe) are ranked by cost.
    """
    strat = maps.strategy
    by_p = strat.rank == "p_safe"
    if (by_p or min_psafe is not None) and p_safe is None:
        raise ValueError(f"{'strategy ' + repr(strat.name) if by_p else 'min_psafe'} needs the lander's "
                         "P(safe) map (p_safe), which was not given")
    if p_safe is not None:
        p_safe = np.asarray(p_safe, dtype=float)
        if p_safe.shape != maps.integrated.shape:
            raise ValueError(f"p_safe must have the maps' shape {maps.integrated.shape}, got {p_safe.shape}")
    if by_p:
        z = np.zeros_like(planes.fitted)
        ok = eligible_mask(planes.fitted, z, z, maps.unknown, planes.footprint.mask(planes.cell_size_m))
        if maps.margins is not None:
            ok &= ~maps.margins.ineligible      # too little support to judge, as for every strategy
        p = np.where(np.isfinite(p_safe), p_safe, 0.0)
        ok &= p > 0.0
    else:
        ok = eligible_cells(planes, maps, clear_footprint=clear_footprint)
    best = None
    if min_psafe is not None:
        pv = np.where(np.isfinite(p_safe), p_safe, 0.0)
        if ok.any():
            i = int(np.argmax(np.where(ok, pv, -1.0)))
            best = divmod(i, pv.shape[1])
        ok &= pv >= float(min_psafe)
    n_ok = int(ok.sum())
    if n_ok == 0:
        if best is not None:
            why = (f"no site reaches P(safe) {float(min_psafe):g}: the best has "
                   f"{p_text(p_safe[best], min_psafe)}")
        else:
            why = "every cell is a hazard, unknown, or too close to the map edge"
        return Designation("no_safe_site", strat.name, None, None, None, None, None,
                           None, None, None, dict(maps.weights), 0, None, why,
                           None if best is None else (int(best[0]), int(best[1])))
    if by_p:
        ok &= p >= float(np.max(p[ok])) - float(psafe_margin)
    cost = np.where(ok, maps.integrated, np.inf)
    idx = int(np.argmin(cost))
    r, c = divmod(idx, cost.shape[1])
    x = dem.origin_m[0] + c * dem.cell_size_m
    y = dem.origin_m[1] + r * dem.cell_size_m
    return Designation("ok", strat.name, float(x), float(y),
                       float(planes.z_smooth_m[r, c]), r, c, float(maps.integrated[r, c]),
                       float(np.rad2deg(planes.slope_rad[r, c])), float(planes.roughness_m[r, c]),
                       dict(maps.weights), n_ok, None if p_safe is None else float(p_safe[r, c]))
