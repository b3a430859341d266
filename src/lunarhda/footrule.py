"""P(the declared footprint rule holds): the user's rule as a probability.

The ground truth of a touchdown (``truth.touchdown_truth``) is the rule the user
declares with ``--footprint`` and the tolerances: under the footprint, the
least-squares plane of the terrain is tilted no more than ``A_thr`` and no node
deviates from it by more than ``R_thr``. The lander rule (``psafe``) judges pads and
belly instead; P(safe) must cover both (the two can disagree: a 0.35 m rock between two
pads breaks the footprint rule and not the lander). This module gives, for every cell,
the probability that the rule holds given the DEM and each node's height sigma
(``lunarhda.sampling``)::

    P_footprint = P(|grad| <= tan A_thr) * prod_j P(|z_j - plane_j| <= R_thr)

the plane being the least-squares fit of the measured nodes under the footprint
(``Footprint.offsets``), its gradient Gaussian with the sigma propagated from the
nodes (exact for a least-squares fit over a symmetric window), each node's true
deviation Gaussian about the measured one with the node's sigma (the plane's own error
is neglected: it averages all the nodes). Nodes are taken as independent (the same
assumption as ``psafe``); a node far inside the tolerance (``Z_CUT`` sigmas) counts 1.
Unknown nodes under the footprint, or a footprint leaving the map, give 0.

What the grid cannot resolve (a rock narrower than the return spacing) is not in this
factor: ``lunarhda.unresolved`` is.

Examples
--------
>>> import numpy as np
>>> from lunarhda.footrule import footprint_rule_probability
>>> from lunarhda.footprint import Footprint
>>> from lunarhda.hazards import HazardThresholds
>>> z = np.zeros((21, 21)); z[10, 10] = 0.29          # a bump just under 0.3 m
>>> p = footprint_rule_probability(z, np.full(z.shape, 0.02), 0.5, Footprint(5.0), HazardThresholds())
>>> round(float(p.p[10, 10]), 2), float(p.p[0, 0])
(0.73, 0.0)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import positive
from .core import footrule as _k

__all__ = ["FootprintRuleSafety", "footprint_rule_probability", "Z_CUT"]

Z_CUT = 5.0


@dataclass(frozen=True, eq=False)
class FootprintRuleSafety:
    """Per-cell probability of the declared footprint rule.

    Attributes
    ----------
    p : (rows, cols) float array
        0 where the footprint is unknown, leaves the map, or was not evaluated.
    slope_rad : (rows, cols) float array, rad
        The measured least-squares plane's slope (NaN where not evaluated).
    max_deviation_m : (rows, cols) float array, m
        The largest measured |deviation| from it.
    """

    p: np.ndarray
    slope_rad: np.ndarray
    max_deviation_m: np.ndarray


def footprint_rule_probability(z_m, sigma_m, cell_size_m: float, footprint, thresholds, *,
                               skip: np.ndarray | None = None) -> FootprintRuleSafety:
    """P(footprint rule) per cell (module docstring).

    Parameters
    ----------
    z_m : (rows, cols) float array, m
        DEM heights, NaN unknown.
    sigma_m : float or (rows, cols) float array, m
        Node height sigmas (inf unknown).
    cell_size_m : float, m
    footprint : Footprint
    thresholds : HazardThresholds
    skip : (rows, cols) bool array or None
        Cells not to evaluate (their P is reported as 0): cells the other factors have
        already ruled out.
    """
    z = np.ascontiguousarray(z_m, dtype=float)
    if z.ndim != 2:
        raise ValueError(f"z_m must be 2-D, got shape {z.shape}")
    sig = np.ascontiguousarray(np.broadcast_to(np.asarray(sigma_m, dtype=float), z.shape))
    if (sig[np.isfinite(z)] < 0).any():
        raise ValueError("sigma_m must be >= 0 on every known node")
    s = positive("cell_size_m", cell_size_m)
    dr, dc = footprint.offsets(s)
    sk = np.zeros(z.shape, bool) if skip is None else np.ascontiguousarray(skip, dtype=bool)
    p, slope, dev = _k.footprint_rule(z, sig, np.ascontiguousarray(dr, dtype=np.int64),
                                      np.ascontiguousarray(dc, dtype=np.int64), s,
                                      math.tan(float(thresholds.slope_rad)), float(thresholds.roughness_m),
                                      Z_CUT, sk, _k._GL_X, _k._GL_W)
    return FootprintRuleSafety(p, slope, dev)
