"""Hazard cost maps (thesis sections 2.4-2.6, eq. 14-18).

* Terrain cost (eq. 14): 1 where slope or roughness exceeds its tolerance, otherwise
  ``(R * A) / (R_thr * A_thr)``. An unknown cell costs 1.
* Rocks are cells with ``R > R_thr``, slants cells with ``A > A_thr`` (section 2.5);
  unknown cells count as both: no measurement is never evidence of safety.
* DTNR / DTNS (eq. 15): the Euclidean distance in metres from each cell to the nearest
  rock / slant: the exact transform of ``core.distance`` (Felzenszwalb & Huttenlocher,
  parallel; tested against ``scipy.ndimage.distance_transform_edt``). The
  map's border ring counts as a hazard, so the edge costs 1, as the thesis says ("there
  is no clear information whether slants or rocks exist outside the map").
* The thesis asks for a cost "inversely proportional to distance ... normalised" and
  gives no formula. ``distance_form="inverse"`` (default) is literally that, clipped to
  one: ``C = min(1, d0 / I)`` with ``d0`` the footprint radius
  (``Footprint.radius_m``, through ``pipeline.HdaConfig.d0_m``), so a cell whose
  footprint reaches a hazard costs 1 and the cost halves each time the distance
  doubles. ``distance_form="linear"`` is the other common reading,
  ``C = 1 - I / max(I)``.
* Weights (eq. 16-17): ``w_k = MapCost_k / sum_k MapCost_k`` with ``MapCost_k`` the
  sum of map ``k`` over all cells; integrated cost (eq. 18): ``sum_k w_k C_k``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import in_range, one_of, positive
from .core import distance as _dist

__all__ = ["HazardThresholds", "Strategy", "STRATEGIES", "THESIS_STRATEGIES", "get_strategy", "HazardMaps",
           "terrain_cost", "hazard_classes", "distance_to_nearest", "distance_cost",
           "map_weights", "weights_from_totals", "integrated_cost", "hazard_maps",
           "DISTANCE_FORMS", "TERRAIN_FORMS"]

DISTANCE_FORMS = ("inverse", "linear")
TERRAIN_FORMS = ("product", "max")


@dataclass(frozen=True)
class HazardThresholds:
    """Tolerances ``A_THR`` and ``R_THR`` (Table 3.1: 5 deg, 0.3 m)."""

    slope_rad: float = float(np.deg2rad(5.0))
    roughness_m: float = 0.3

    def __post_init__(self):
        in_range("slope_rad", self.slope_rad, 0.0, np.pi / 2, lo_open=True, hi_open=True)
        positive("roughness_m", self.roughness_m)

    @classmethod
    def from_degrees(cls, slope_deg: float, roughness_m: float) -> "HazardThresholds":
        in_range("slope_deg", slope_deg, 0.0, 90.0, lo_open=True, hi_open=True)
        return cls(float(np.deg2rad(slope_deg)), roughness_m)

    @property
    def slope_deg(self) -> float:
        return float(np.rad2deg(self.slope_rad))


@dataclass(frozen=True)
class Strategy:
    """A designation strategy of section 3.3: which cost maps are integrated.

    ``label`` is the thesis's name for it (Tables 3.3-3.4), for reports and figures.
    ``rank`` is what the designation minimises: ``"cost"``, the integrated cost over the
    thesis's eligible cells (rocks and slants excluded); ``"p_safe"``, the lander's
    P(safe) first (``designation`` module docstring), the integrated cost of ``maps``
    only between sites of nearly equal P.
    """

    name: str
    maps: tuple[str, ...]
    label: str
    rank: str = "cost"


STRATEGIES = {
    "ls": Strategy("ls", ("terrain",), "LS"),
    "ls+dtnr": Strategy("ls+dtnr", ("terrain", "dtnr"), "LS+DTNR"),
    "ls+dtns": Strategy("ls+dtns", ("terrain", "dtns"), "LS+DTNS"),
    "ls+dtnr+dtns": Strategy("ls+dtnr+dtns", ("terrain", "dtnr", "dtns"), "LS+DTNR/DTNS"),
    # not the thesis's: lander-aware P(safe) (issue 10), ties broken by the full eq. 18 cost
    "psafe": Strategy("psafe", ("terrain", "dtnr", "dtns"), "P(safe)", "p_safe"),
}

#: the thesis's four strategies (section 3.3), in the order of its tables
THESIS_STRATEGIES = ("ls", "ls+dtnr", "ls+dtns", "ls+dtnr+dtns")


def get_strategy(name) -> Strategy:
    """The strategy called ``name``; unknown names raise ``ValueError``."""
    if isinstance(name, Strategy):
        return name
    return STRATEGIES[one_of("strategy", name, tuple(STRATEGIES))]


def terrain_cost(slope_rad: np.ndarray, roughness_m: np.ndarray,
                 thresholds: HazardThresholds, form: str = "product", *, margins=None) -> np.ndarray:
    """Eq. 14 (``form="product"``); ``"max"`` uses ``max(A/A_thr, R/R_thr)`` instead.

    The product form gives zero cost to a perfectly smooth cell at any slope below the
    tolerance; ``"max"`` does not, which many users will prefer. NaN inputs cost 1.
    With ``margins`` (``lunarhda.margins.MarginMaps``) a cell costs 1 above the derated
    thresholds; below them the cost stays normalised by the tolerances.

    Returns
    -------
    (rows, cols) float array in [0, 1]
    """
    one_of("terrain cost form", form, TERRAIN_FORMS)
    A = np.asarray(slope_rad, dtype=float)
    R = np.asarray(roughness_m, dtype=float)
    a = A / thresholds.slope_rad
    r = R / thresholds.roughness_m
    with np.errstate(invalid="ignore"):
        base = a * r if form == "product" else np.maximum(a, r)
        a_thr, r_thr = _limits(thresholds, margins)
        hazard = ~(np.isfinite(A) & np.isfinite(R)) | (A > a_thr) | (R > r_thr)
    return np.where(hazard, 1.0, np.clip(base, 0.0, 1.0))


def _limits(thresholds: HazardThresholds, margins):
    """Slope and rock thresholds: the tolerances, or the margins' derated maps."""
    if margins is None:
        return thresholds.slope_rad, thresholds.roughness_m
    return margins.slope_threshold_rad, margins.rock_threshold_m


def hazard_classes(slope_rad: np.ndarray, roughness_m: np.ndarray,
                   thresholds: HazardThresholds, *, margins=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rocks, slants and unknown cells (section 2.5; unknown counts as both).

    With ``margins`` (``lunarhda.margins.MarginMaps``) its derated per-cell thresholds
    replace the tolerances.

    Returns
    -------
    rocks, slants, unknown : (rows, cols) bool arrays
        ``R > R_thr``, ``A > A_thr`` and "not fitted" (NaN slope or roughness).
    """
    A = np.asarray(slope_rad, dtype=float)
    R = np.asarray(roughness_m, dtype=float)
    unknown = ~(np.isfinite(A) & np.isfinite(R))
    a_thr, r_thr = _limits(thresholds, margins)
    with np.errstate(invalid="ignore"):
        rocks = unknown | (R > r_thr)
        slants = unknown | (A > a_thr)
    return rocks, slants, unknown


def distance_to_nearest(hazard: np.ndarray, cell_size_m: float, *,
                        edge_is_hazard: bool = True) -> np.ndarray:
    """Eq. 15: Euclidean distance (m) from each cell to the nearest hazard cell.

    With ``edge_is_hazard`` the border ring counts as hazard (section 2.5). Where the
    map holds no hazard at all the distance is ``inf``.
    """
    s = positive("cell_size_m", cell_size_m)
    h = np.asarray(hazard, dtype=bool).copy()
    if h.ndim != 2:
        raise ValueError(f"hazard must be 2-D, got shape {h.shape}")
    if edge_is_hazard:
        h[0, :] = h[-1, :] = True
        h[:, 0] = h[:, -1] = True
    if not h.any():
        return np.full(h.shape, np.inf)
    return np.sqrt(_dist.squared_distance_cells(h)) * s


def distance_cost(distance_m: np.ndarray, form: str = "inverse",
                  d0_m: float | None = None, *, d_max_m: float | None = None) -> np.ndarray:
    """Cost in [0, 1] decreasing with distance to the nearest hazard (see module doc).

    Parameters
    ----------
    distance_m : float array, m
    form : {"inverse", "linear"}
    d0_m : float, m
        ``d0`` of the inverse form, ``min(1, d0 / I)`` (the footprint radius in the
        pipeline: ``HdaConfig.d0_m``); required by it, unused by the linear form.
    d_max_m : float or None, m
        The largest finite distance of the whole map, for the linear form on a part of
        a map (``regionmap``'s tiles); default: that of ``distance_m``.
    """
    one_of("distance cost form", form, DISTANCE_FORMS)
    d = np.asarray(distance_m, dtype=float)
    if form == "inverse":
        if d0_m is None:
            raise ValueError("the inverse distance cost needs d0_m (m), e.g. the footprint radius")
        d0 = positive("d0_m", d0_m)
        with np.errstate(divide="ignore"):
            return np.minimum(1.0, d0 / d)
    if d_max_m is None:
        finite = d[np.isfinite(d)]
        dmax = finite.max() if finite.size else 0.0
    else:
        dmax = float(d_max_m)
    if not dmax > 0:
        return np.where(np.isfinite(d), 1.0, 0.0)
    return np.clip(1.0 - d / dmax, 0.0, 1.0)


def map_weights(maps: dict[str, np.ndarray]) -> dict[str, float]:
    """Eq. 16-17: each map's share of the summed cost of all maps."""
    return weights_from_totals({k: float(np.sum(v)) for k, v in maps.items()})


def weights_from_totals(totals: dict[str, float]) -> dict[str, float]:
    """Eq. 17 from each map's ``MapCost`` (eq. 16, the sum of the map over all cells)."""
    grand = sum(totals.values())
    if not grand > 0:
        return {k: 1.0 / len(totals) for k in totals}
    return {k: t / grand for k, t in totals.items()}


def integrated_cost(maps: dict[str, np.ndarray], weights: dict[str, float]) -> np.ndarray:
    """Eq. 18: ``sum_k w_k C_k`` over the maps of a strategy (in the strategy's order)."""
    return sum(weights[k] * maps[k] for k in maps)


@dataclass(frozen=True, eq=False)
class HazardMaps:
    """All cost maps of one frame ((rows, cols) arrays).

    Attributes
    ----------
    terrain, dtnr, dtns : float arrays in [0, 1]
    integrated : float array
        Eq. 18 for ``strategy``.
    rocks, slants, unknown : bool arrays
    distance_rock_m, distance_slant_m : float arrays, m
    weights : dict
        ``{"terrain": w, "dtnr": w, "dtns": w}``; maps not in the strategy weigh 0.
    strategy : Strategy
    margins : MarginMaps or None
        The derated thresholds the maps were made with (``lunarhda.margins``); its
        ``ineligible`` cells may not be designated.
    """

    terrain: np.ndarray
    dtnr: np.ndarray
    dtns: np.ndarray
    integrated: np.ndarray
    rocks: np.ndarray
    slants: np.ndarray
    unknown: np.ndarray
    distance_rock_m: np.ndarray
    distance_slant_m: np.ndarray
    weights: dict
    strategy: Strategy
    margins: object | None = None


def hazard_maps(slope_rad, roughness_m, cell_size_m, thresholds=None,
                strategy="ls+dtnr+dtns", *, distance_scale_m, distance_form="inverse",
                terrain_form="product", margins=None) -> HazardMaps:
    """Terrain, DTNR, DTNS and integrated cost maps from slope and roughness.

    Parameters
    ----------
    slope_rad, roughness_m : (rows, cols) float arrays (NaN = unknown)
    cell_size_m : float
    thresholds : HazardThresholds or None (None: the defaults, ``HazardThresholds()``)
    strategy : str or Strategy
        ``"ls"``, ``"ls+dtnr"``, ``"ls+dtns"``, ``"ls+dtnr+dtns"`` or ``"psafe"`` (whose
        maps are the last one's).
    distance_scale_m : float, m
        ``d0`` of the inverse form, required: the pipeline passes ``HdaConfig.d0_m``
        (the footprint radius unless set), so that it has one source.
    distance_form : {"inverse", "linear"}
    terrain_form : {"product", "max"}
    margins : lunarhda.margins.MarginMaps or None
        Derated thresholds (None: the thesis's maps).

    Returns
    -------
    HazardMaps
    """
    thresholds = HazardThresholds() if thresholds is None else thresholds
    strat = get_strategy(strategy)
    if not isinstance(thresholds, HazardThresholds):
        raise TypeError(f"thresholds must be HazardThresholds, got {type(thresholds).__name__}")
    A = np.asarray(slope_rad, dtype=float)
    R = np.asarray(roughness_m, dtype=float)
    if A.shape != R.shape or A.ndim != 2:
        raise ValueError(f"slope and roughness must be 2-D of one shape, got {A.shape} and {R.shape}")
    one_of("distance cost form", distance_form, DISTANCE_FORMS)
    positive("distance_scale_m", distance_scale_m)
    rocks, slants, unknown = hazard_classes(A, R, thresholds, margins=margins)
    C_t = terrain_cost(A, R, thresholds, terrain_form, margins=margins)
    d_r = distance_to_nearest(rocks, cell_size_m)
    d_s = distance_to_nearest(slants, cell_size_m)
    C_r = distance_cost(d_r, distance_form, distance_scale_m)
    C_s = distance_cost(d_s, distance_form, distance_scale_m)
    all_maps = {"terrain": C_t, "dtnr": C_r, "dtns": C_s}
    used = {k: all_maps[k] for k in strat.maps}
    w = map_weights(used)
    integrated = integrated_cost(used, w)
    weights = {k: float(w.get(k, 0.0)) for k in all_maps}
    return HazardMaps(C_t, C_r, C_s, integrated, rocks, slants, unknown, d_r, d_s, weights, strat, margins)
