"""Multi-frame fusion: successive frames (or a gimbal mosaic) into one DEM with variance.

Eq. 3-4 accumulate ``E = sum w z`` and ``W = sum w`` per node; keeping them (and
``Q = sum w z^2``) across frames fuses the frames: ``Z = E / W`` is the weighted mean of
every measurement that reached a node, ``Q / W - Z^2`` its weighted variance (m^2), a
per-cell measure of disagreement between frames and of noise. The designation is
updated after each frame.
"""
from __future__ import annotations

import time

import numpy as np

from ._validate import as_points, positive, positive_int
from .core.regrid import splat_bilinear
from .terrain import Dem

__all__ = ["DemAccumulator"]


class DemAccumulator:
    """Running bilinear accumulation on a fixed grid (mutable by design: it is the fuser).

    Parameters
    ----------
    origin_m : (float, float)
    shape : (int, int)
    cell_size_m : float
    """

    def __init__(self, origin_m, shape, cell_size_m: float):
        self.origin_m = (float(origin_m[0]), float(origin_m[1]))
        self.shape = (positive_int("shape[0]", shape[0], 2), positive_int("shape[1]", shape[1], 2))
        self.cell_size_m = positive("cell_size_m", cell_size_m)
        self.E = np.zeros(self.shape)
        self.W = np.zeros(self.shape)
        self.Q = np.zeros(self.shape)
        self.n_frames = 0
        self.last_update_ms = 0.0

    def add(self, points: np.ndarray) -> int:
        """Splat one frame's (N, 3) points (m); returns how many fell on the grid."""
        t0 = time.perf_counter()
        pts = as_points("points", points)
        E, W, used = splat_bilinear(pts, self.origin_m[0], self.origin_m[1], self.cell_size_m,
                                    *self.shape)
        sq = pts.copy()
        sq[:, 2] = pts[:, 2] ** 2
        Q, _, _ = splat_bilinear(sq, self.origin_m[0], self.origin_m[1], self.cell_size_m, *self.shape)
        self.E += E
        self.W += W
        self.Q += Q
        self.n_frames += 1
        self.last_update_ms = 1e3 * (time.perf_counter() - t0)
        return int(used)

    def dem(self, crs: str | None = None) -> Dem:
        """The fused DEM, ``Z = E / W`` (NaN where nothing landed)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            Z = np.where(self.W > 0, self.E / np.where(self.W > 0, self.W, 1.0), np.nan)
        return Dem(Z, self.cell_size_m, self.origin_m, crs)

    def variance_m2(self) -> np.ndarray:
        """Weighted variance of the measurements of each node (NaN where none)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            Wd = np.where(self.W > 0, self.W, 1.0)
            mean = self.E / Wd
            var = np.maximum(self.Q / Wd - mean ** 2, 0.0)
        return np.where(self.W > 0, var, np.nan)
