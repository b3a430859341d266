"""P(safe) of a site, whole: the geometry the DEM shows times the rocks it cannot resolve.

::

    P(safe) = P_geometry x P_unresolved
    P_geometry = P_lander x P_footprint

* ``P_lander`` (``psafe``): pads and belly of the lander on the measured DEM, with each
  node's height sigma;
* ``P_footprint`` (``footrule``): the rule the user declared (footprint, slope and
  roughness tolerances) on the same DEM and sigmas;
* ``P_unresolved`` (``unresolved``): no rock that the sampling leaves unresolved breaks
  either rule at the site, from a rock population whose abundance is estimated from the
  rocks the map detects (or declared).

The two geometric factors judge the same nodes and are positively correlated, so their
product is a lower bound of the joint probability (conservative); the unresolved rocks
are independent of the resolved geometry given the map (a Poisson thinning).

``SiteSafety.explain`` says in one line which factor keeps a site below a threshold:
that is the reason a ``no_safe_site`` answer gives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .designation import p_text
from .footrule import FootprintRuleSafety, footprint_rule_probability
from .hazards import hazard_classes
from .psafe import LanderSafety
from .unresolved import UnresolvedRocks, diameters, hazard_height_m, planted_detectability, unresolved_rocks

__all__ = ["SiteSafety", "assess_sites", "P_FLOOR"]

#: cells whose lander P(safe) is below this are not given a footprint-rule probability
#: (their P(safe) is reported as 0: they can never be designated)
P_FLOOR = 1e-3


@dataclass(frozen=True, eq=False)
class SiteSafety:
    """The factors of P(safe) on one map (module docstring).

    Attributes
    ----------
    p_safe : (rows, cols) float array
        ``P_geometry x P_unresolved`` (0 where unknown).
    p_geometry : (rows, cols) float array
    lander : LanderSafety
    footprint : FootprintRuleSafety
    unresolved : UnresolvedRocks
    evidence : MarginMaps or None
        The thresholds the unresolved factor detected rocks with (``assess_sites``), kept so
        that another rock model reuses them.
    """

    p_safe: np.ndarray
    p_geometry: np.ndarray
    lander: LanderSafety
    footprint: FootprintRuleSafety
    unresolved: UnresolvedRocks
    evidence: object = None

    def at(self, row: int, col: int) -> dict:
        """The factors at one cell (JSON-ready)."""
        def f(a):
            v = float(a[row, col])
            return v if math.isfinite(v) else None
        return {"p_safe": f(self.p_safe), "p_geometry": f(self.p_geometry), "p_lander": f(self.lander.p_safe),
                "p_footprint": f(self.footprint.p), "p_unresolved": f(self.unresolved.p),
                "p_undetected": f(self.unresolved.p_undetected),
                "n_detections_under": int(self.unresolved.n_under[row, col])}

    def best_cell(self, candidates: np.ndarray | None = None) -> tuple[int, int] | None:
        """The cell of largest P(safe) among ``candidates`` (bool map; None = all)."""
        p = self.p_safe if candidates is None else np.where(candidates, self.p_safe, -1.0)
        idx = int(np.argmax(p))
        r, c = divmod(idx, p.shape[1])
        return None if p[r, c] < 0 else (r, c)

    def explain(self, row: int, col: int, threshold: float) -> str:
        """Why the site ``(row, col)`` is below ``threshold``, in one line."""
        at = self.at(row, col)
        p = at["p_safe"] or 0.0
        head = f"no site reaches P(safe) {threshold:g}; the best has P(safe) {p_text(p, threshold)}"
        pu, pl, pf = at["p_unresolved"] or 0.0, at["p_lander"] or 0.0, at["p_footprint"] or 0.0
        worst = min((pu, "u"), (pl, "l"), (pf, "f"))[1]
        if worst == "u":
            n = at["n_detections_under"]
            if n and at["p_undetected"] is not None and at["p_undetected"] > pu + 1e-9 and \
                    (at["p_undetected"] or 0) >= threshold:
                return (f"{head}: {n} rock-like bump(s) under the lander whose height this sampling does not "
                        f"resolve ({self.unresolved.explain(pu, threshold)})")
            return f"{head}: {self.unresolved.explain(pu, threshold)}"
        if worst == "l":
            return (f"{head}: the lander's pads and belly ({self.lander.lander.name}) give P "
                    f"{p_text(pl, threshold)} on the measured DEM (tilt or clearance near the tolerance)")
        return (f"{head}: the declared footprint rule gives P {p_text(pf, threshold)} on the measured DEM "
                f"(slope or deviation near the tolerance)")

    def to_record(self) -> dict:
        return {"unresolved_rocks": self.unresolved.to_record(),
                "n_cells_p_safe_positive": int((self.p_safe > 0).sum())}


def assess_sites(dem, sigma_m, planes, maps, lander: LanderSafety, config, regridded=None, *,
                 evidence=None) -> SiteSafety:
    """All the factors of P(safe) on one map.

    Parameters
    ----------
    dem : Dem
    sigma_m : (rows, cols) float array, m
        Node height sigmas (inf unknown).
    planes : SmoothPlanes
    maps : HazardMaps
        The rock map the unresolved factor counts detections on.
    lander : LanderSafety
        ``psafe.lander_safety`` of the same DEM and sigmas.
    config : HdaConfig
        Footprint, tolerances, lander, rock model.
    regridded : Regridded or None
        The regrid the DEM came from (its returns and weights: where the sampling put
        them); None for a DEM input (its nodes are the samples).
    evidence : MarginMaps or None
        The thresholds the unresolved factor detects rocks (and slants) with; None: those of
        ``maps``. The pipeline passes ``--margin auto``'s whatever the designation's margin
        (``pipeline._evidence``): P(safe) does not depend on the hazard policy.
    """
    fp = config.footprint
    skip = ~(lander.p_safe >= P_FLOOR)
    if skip.all():
        # the lander fits nowhere (or nowhere safely): nothing to certify, and nothing to count
        zero = np.zeros(dem.shape)
        nan = np.full(dem.shape, np.nan)
        foot = FootprintRuleSafety(zero, nan, nan)
        unres = UnresolvedRocks(zero, zero, np.zeros(dem.shape, np.int64), config.rock_model, math.nan, math.nan,
                                math.nan, math.nan, math.nan, 0, 0, 0.0, math.nan, math.nan, math.nan, math.nan)
        return SiteSafety(zero, zero, lander, foot, unres, evidence)
    foot = footprint_rule_probability(dem.z_m, sigma_m, dem.cell_size_m, fp, config.thresholds, skip=skip)
    known = np.isfinite(dem.z_m)
    if evidence is None:
        thr = (maps.margins.rock_threshold_m if maps.margins is not None else float(config.thresholds.roughness_m))
        rocks_e, slants_e, unknown = maps.rocks, maps.slants, maps.unknown
    else:
        thr = evidence.rock_threshold_m
        rocks_e, slants_e, unknown = hazard_classes(planes.slope_rad, planes.roughness_m, config.thresholds,
                                                    margins=evidence)
    rocks_e, slants_e = rocks_e & ~unknown, slants_e & ~unknown
    residual = dem.z_m - planes.z_smooth_m
    model = config.rock_model
    samp = None if regridded is None else regridded.sampling
    node_sig = samp.measurement_sigma_m if samp is not None else np.asarray(sigma_m, dtype=float)
    W = regridded.weight if regridded is not None else known.astype(float)
    pts = None if regridded is None else regridded.points_xy
    dg = diameters(hazard_height_m(config.thresholds, config.lander_model), model.aspect)
    det = planted_detectability(pts, W, np.broadcast_to(node_sig, dem.shape), thr, dem.origin_m, dem.cell_size_m,
                                model.aspect, diameters_m=dg)
    unres = unresolved_rocks(rocks_e, residual, known, dem.cell_size_m, det, fp,
                             config.thresholds, config.lander_model, lander.orientations_rad,
                             lander.orientation_index, lander.tilt_rad,
                             lander.evaluated & (lander.p_safe * foot.p >= P_FLOOR), model,
                             float(np.nanmedian(np.broadcast_to(thr, dem.shape)[known])) if known.any() else math.nan,
                             known & ~ndimage.binary_dilation(slants_e, np.ones((3, 3), bool)),
                             dg)
    geo = lander.p_safe * foot.p
    return SiteSafety(geo * unres.p, geo, lander, foot, unres, evidence)
