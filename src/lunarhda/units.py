"""Lengths checked against each other: a number in the wrong unit is refused, naming the unit.

A file in millimetres read as metres is a thousand times too large, and nothing in one
number says so; but lengths that belong together do: the point spacing of a landing
lidar, the lander's size, its tolerances and the relief of the ground under it. These
checks compare them and refuse what is off by a unit factor (issue 26), before any
expensive work. The bounds are physical, and generous, so that real data passes: the
Autzen airborne LAZ (0.36 m spacing), the Kinect frame (1.5 mm spacing over 1.5 m), the
simulator's scans and orbital DTMs (LOLA, metres to kilometres per pixel). Declared
height sigmas are bounded here too (``check_height_sigma``).

* ``MAX_RETURN_SPACING_M`` (100 m): the mean spacing of the returns of a cloud to designate
  on (``sqrt(area / N)``, the default grid spacing), checked where the cloud has no CRS.
  A hazard-detection lidar returns points centimetres to a few metres apart, airborne
  survey lidar tens of centimetres, orbital altimetry tens of metres; a cloud whose
  returns are hundreds of "metres" apart is in millimetres or centimetres.
* ``MIN_FOOTPRINT_CELLS_REFUSED`` (0.1): a footprint smaller than a tenth of a cell is not
  seen by the grid at all (nothing under it is measured); the existing resolution warning
  covers 0.1 to 3 cells.
* ``MAX_FOOTPRINT_OVER_EXTENT`` (100): a lander a hundred times larger than the whole
  input is not looking at it: the input is in kilometres (or the footprint in another
  unit); the "footprint larger than the map" error then names the unit.
* ``MAX_RELIEF_OVER_EXTENT`` (10): the height range (1st to 99th percentile) of terrain
  cannot be ten times its horizontal extent (a mean slope of 84 degrees over the whole
  frame): heights and x, y are in different units.
* roughness (rock) tolerance at most the footprint: a rock tolerance larger than the
  lander is wide is a unit slip (``--roughness-tol 30`` meaning centimetres).
"""
from __future__ import annotations

import math

import numpy as np

from ._validate import in_range

__all__ = ["MAX_RETURN_SPACING_M", "MIN_FOOTPRINT_CELLS_REFUSED", "MAX_FOOTPRINT_OVER_EXTENT",
           "MAX_RELIEF_OVER_EXTENT", "MIN_HEIGHT_SIGMA_M", "MAX_HEIGHT_SIGMA_M", "likely_unit",
           "check_cloud_scale", "check_footprint_scale", "footprint_unit_hint", "check_tolerance_scale",
           "check_relief_scale", "check_height_sigma"]

MAX_RETURN_SPACING_M = 100.0
MIN_FOOTPRINT_CELLS_REFUSED = 0.1
MAX_FOOTPRINT_OVER_EXTENT = 100.0
MAX_RELIEF_OVER_EXTENT = 10.0

#: metres per unit of the units a length may really be in
_UNITS = ((0.001, "millimetres"), (0.01, "centimetres"), (0.3048, "feet"), (1000.0, "kilometres"))


def likely_unit(ratio: float) -> str:
    """The unit whose factor is nearest (in log) to ``ratio`` = value read / plausible
    value in metres: 1000 -> millimetres, 100 -> centimetres, 1/1000 -> kilometres."""
    target = 1.0 / ratio
    return min(_UNITS, key=lambda u: abs(math.log(u[0] / target)))[1]


def check_cloud_scale(pts_m: np.ndarray, spacing_m: float, what: str):
    """Refuse a cloud whose returns are implausibly far apart for a landing lidar.

    Parameters
    ----------
    pts_m : (N, 3) array, m
    spacing_m : float, m
        The cloud's mean point spacing (``regrid.estimate_gsd``: the default grid).
    what : str
        Named in the message (the file).

    Raises
    ------
    ValueError
        Spacing above ``MAX_RETURN_SPACING_M``, naming the spacing, the extent and the
        likely unit.
    """
    if spacing_m > MAX_RETURN_SPACING_M:
        span = pts_m[:, :2].max(axis=0) - pts_m[:, :2].min(axis=0)
        unit = likely_unit(spacing_m / 0.5)
        raise ValueError(f"{what}: the cloud spans {span[0]:.4g} x {span[1]:.4g} with a mean point spacing of "
                         f"{spacing_m:.4g}: as metres no landing lidar returns points that far apart (at most "
                         f"{MAX_RETURN_SPACING_M:g} m); that is {unit} for a lidar frame: convert to metres")


def check_footprint_scale(footprint_m: float, cell_m: float, *, gsd_given: bool, what: str):
    """Refuse a footprint under ``MIN_FOOTPRINT_CELLS_REFUSED`` cells: the grid cannot see it.

    Parameters
    ----------
    footprint_m : float, m
    cell_m : float, m
        The grid spacing (declared with ``gsd_given``, else the data's own).
    gsd_given : bool
        The spacing is the caller's ``--gsd``, not the data's.
    what : str
        Named in the message.
    """
    across = footprint_m / cell_m
    if across < MIN_FOOTPRINT_CELLS_REFUSED:
        if gsd_given:
            raise ValueError(f"the {footprint_m:g} m footprint is {across:.3g} cells of the {cell_m:g} m grid "
                             f"(--gsd): a lander under a tenth of a cell is not seen; give a grid of at most "
                             f"{footprint_m / 3:.3g} m, or the footprint in metres")
        unit = likely_unit(cell_m / (footprint_m / 3))
        raise ValueError(f"{what}: the {footprint_m:g} m footprint is {across:.3g} cells of its {cell_m:.4g} m "
                         f"spacing: a lander under a tenth of a cell is not seen; the data's lengths look like "
                         f"{unit}: convert them to metres (or give --footprint in the data's unit)")


def footprint_unit_hint(footprint_m: float, span_m) -> str:
    """The likely unit of a footprint more than ``MAX_FOOTPRINT_OVER_EXTENT`` times the
    input's extent (appended to the "footprint larger than the map" error), else ``""``."""
    big = float(max(span_m[0], span_m[1]))
    if not (big > 0 and footprint_m > MAX_FOOTPRINT_OVER_EXTENT * big):
        return ""
    return (f"; at {footprint_m / big:.3g} times the input's {span_m[0]:.4g} x {span_m[1]:.4g} m extent, the "
            f"data's lengths look like {likely_unit(big / footprint_m)}: convert them to metres (or give "
            "--footprint in the data's unit)")


def check_relief_scale(z_m: np.ndarray, span_m, what: str):
    """Refuse heights whose range is more than ``MAX_RELIEF_OVER_EXTENT`` times the
    horizontal extent (heights and x, y in different units). ``z_m``: finite heights, m."""
    z = np.asarray(z_m, dtype=float)
    if z.size < 2:
        return
    lo, hi = np.percentile(z, [1.0, 99.0])
    relief = float(hi - lo)
    big = float(max(span_m[0], span_m[1]))
    if big > 0 and relief > MAX_RELIEF_OVER_EXTENT * big:
        unit = likely_unit(relief / (0.1 * big))
        raise ValueError(f"{what}: heights range over {relief:.4g} m (1st to 99th percentile) on an extent of "
                         f"{span_m[0]:.4g} x {span_m[1]:.4g} m: no terrain is {relief / big:.3g} times taller than "
                         f"it is wide; the heights look like {unit} with x, y in metres: declare their unit "
                         "(--z-unit) or convert them")


def check_tolerance_scale(footprint_m: float, roughness_m: float):
    """Refuse a roughness (rock) tolerance larger than the footprint: one of the two is in
    another unit. (A footprint far larger than its tolerance is left to the checks of the
    footprint against the input's cells and extent.)"""
    if roughness_m > footprint_m:
        ratio = roughness_m / (0.06 * footprint_m)       # the thesis: 0.3 m on a 5 m footprint
        why = (f"it reads like {likely_unit(ratio)}: give --roughness-tol in metres" if ratio >= 50 else
               "give a tolerance for this lander (the thesis: 0.3 m for 5 m; chapter 4: 0.02 m for 0.2 m)")
        raise ValueError(f"the roughness tolerance {roughness_m:g} m exceeds the {footprint_m:g} m footprint: a rock "
                         f"taller than the lander is wide is no tolerance; {why}")


#: smallest declared height sigma (m): 0.1 mm, below the range noise of any lidar or depth
#: camera; a sigma of 0 would make P(safe) certain (a 0 m rock threshold, P(safe) = 1)
MIN_HEIGHT_SIGMA_M = 1e-4
#: largest declared height sigma (m)
MAX_HEIGHT_SIGMA_M = 1e3


def check_height_sigma(value, name: str = "height_sigma_m") -> float:
    """A declared height sigma in [``MIN_HEIGHT_SIGMA_M``, ``MAX_HEIGHT_SIGMA_M``] m, else
    ``ValueError`` naming the range and the value (0 is refused: a real sensor has noise)."""
    return in_range(name, value, MIN_HEIGHT_SIGMA_M, MAX_HEIGHT_SIGMA_M)
