"""Uniform DEM from scattered points by bilinear regridding (thesis section 2.2, eq. 1-4)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_points, positive, positive_int
from .core.regrid import splat_bilinear
from .sampling import (NOISE_MODELS, EmpiricalNoise, Sampling, SamplingModel, relief_map, sampling_from_moments,
                       splat_with_noise)
from .terrain import Dem

__all__ = ["Regridded", "regrid", "grid_for_points", "grid_for_scan", "estimate_gsd"]


@dataclass(frozen=True, eq=False)
class Regridded:
    """A uniform DEM with its accumulated weights.

    Attributes
    ----------
    dem : Dem
        ``Z = E / W`` (eq. 4); NaN where no measurement reached a node (``W == 0``).
        Such a cell is unknown and is never treated as safe downstream.
    weight : (rows, cols) float array
        ``W`` of eq. 4 (sum of bilinear weights), kept for fusing frames.
    n_used : int
        Points that fell inside the grid.
    n_outside : int
        Points outside the grid (ignored).
    sampling : Sampling or None
        Per-node height sigma and return counts (``lunarhda.sampling``); None unless
        ``regrid`` was given a noise model.
    points_xy : (N, 2) float array or None, m
        The returns' horizontal positions (where the sampling actually put them: the
        unresolved-rock model plants its rocks among them, ``lunarhda.unresolved``).
    """

    dem: Dem
    weight: np.ndarray
    n_used: int
    n_outside: int
    sampling: Sampling | None = None
    points_xy: np.ndarray | None = None

    @property
    def height_sigma_m(self) -> np.ndarray | None:
        """(rows, cols) per-node height sigma, m (inf where unknown), or None."""
        return None if self.sampling is None else self.sampling.height_sigma_m


def grid_for_scan(nadir_xy_m: tuple[float, float], gsd_m: float, samples: int):
    """Origin and shape of the eq. 2 grid: ``(r, c) = (y/s + n/2, x/s + n/2)``.

    ``x, y`` are relative to the nadir point; nodes run from 0 to ``n`` inclusive so
    that the whole swath is covered.

    Returns
    -------
    origin_m : (float, float)
    shape : (int, int)
    """
    s = positive("gsd_m", gsd_m)
    n = positive_int("samples", samples, 2)
    return (nadir_xy_m[0] - 0.5 * n * s, nadir_xy_m[1] - 0.5 * n * s), (n + 1, n + 1)


def estimate_gsd(points: np.ndarray) -> float:
    """Mean point spacing ``sqrt(area / N)`` of the points' bounding box, m."""
    pts = as_points("points", points)
    if pts.shape[0] < 2:
        raise ValueError(f"need at least 2 points to estimate a GSD, got {pts.shape[0]}")
    span = pts[:, :2].max(axis=0) - pts[:, :2].min(axis=0)
    area = float(span[0] * span[1])
    if not area > 0:
        raise ValueError(f"points span no area in x, y (extent {span[0]:g} x {span[1]:g} m)")
    return float(np.sqrt(area / pts.shape[0]))


def grid_for_points(points: np.ndarray, gsd_m: float):
    """Origin and shape of the smallest grid of spacing ``gsd_m`` covering the points.

    Returns
    -------
    origin_m : (float, float)
    shape : (int, int)
    """
    pts = as_points("points", points)
    s = positive("gsd_m", gsd_m)
    lo = pts[:, :2].min(axis=0)
    hi = pts[:, :2].max(axis=0)
    cols = int(np.floor((hi[0] - lo[0]) / s)) + 2
    rows = int(np.floor((hi[1] - lo[1]) / s)) + 2
    return (float(lo[0]), float(lo[1])), (rows, cols)


def regrid(points: np.ndarray, gsd_m: float, origin_m: tuple[float, float],
           shape: tuple[int, int], crs: str | None = None, *, crs_unit_m: float = 1.0, noise=None,
           sampling_model: SamplingModel = SamplingModel()) -> Regridded:
    """Bilinear splatting of the elevations onto the grid, ``Z = E / W``.

    Parameters
    ----------
    points : (N, 3) float array, m
    gsd_m : float, m
        Cell size ``s``.
    origin_m : (float, float), m
        ``(x0, y0)`` of node ``[0, 0]``.
    shape : (int, int)
        ``(rows, cols)``, at least 2 x 2.
    crs : str or None
        Carried into the output DEM.
    crs_unit_m : float
        Metres per unit of ``crs`` (the points are in metres; outputs convert back).
    noise : RayNoise, SensorNoise, EmpiricalNoise or None
        Measurement model of the points (``lunarhda.sampling``; a ``LidarScan`` has
        ``.noise``). When given, the same pass also yields the per-node height sigma
        (``Regridded.sampling``); ``Z`` and ``W`` are identical either way.
    sampling_model : SamplingModel
        Interpolation term of the sampling model.

    Returns
    -------
    Regridded
    """
    pts = as_points("points", points)
    s = positive("gsd_m", gsd_m)
    rows = positive_int("shape[0]", shape[0], 2)
    cols = positive_int("shape[1]", shape[1], 2)
    x0, y0 = float(origin_m[0]), float(origin_m[1])
    samp = None
    # the returns' local-plane fields (sigma, relief) serve the empirical noise and the
    # estimated relief slope alike: computed once
    fields = None
    local = isinstance(noise, EmpiricalNoise) and noise.method == "localplane"
    if noise is not None and (local or sampling_model.relief_slope == "auto"):
        try:
            fields = (noise if local else EmpiricalNoise()).local_fields(pts)
        except ValueError:
            if local:
                raise
    if noise is None:
        E, W, used = splat_bilinear(pts, x0, y0, s, rows, cols)
    elif isinstance(noise, NOISE_MODELS):
        E, W, used, M, desc = splat_with_noise(pts, noise, x0, y0, s, rows, cols,
                                               None if not local else fields[0])
    else:
        raise TypeError(f"noise must be None or one of {', '.join(c.__name__ for c in NOISE_MODELS)}, "
                        f"got {type(noise).__name__}")
    with np.errstate(invalid="ignore", divide="ignore"):
        Z = np.where(W > 0.0, E / np.where(W > 0.0, W, 1.0), np.nan)
    if noise is not None:
        rmap = None
        if sampling_model.relief_slope == "auto":
            rmap = relief_map(pts, x0, y0, s, rows, cols, None if fields is None else fields[1])
            known = W > 0
            med = float(np.median(rmap[known])) if known.any() else float("nan")
            desc = f"{desc}; relief slope {med:.3g} (median) estimated from the returns"
        samp = sampling_from_moments(Z, W, M, s, sampling_model, desc, rmap)
    return Regridded(Dem(Z, s, origin_m, crs, crs_unit_m), W, int(used), int(pts.shape[0] - used), samp,
                     np.ascontiguousarray(pts[:, :2]))
