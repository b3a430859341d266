"""Multi-frame fusion: successive frames (or a gimbal mosaic) into one DEM with variance.

Eq. 3-4 accumulate ``E = sum w z`` and ``W = sum w`` per node; keeping them (and
``Q = sum w z^2``) across frames fuses the frames: ``Z = E / W`` is the weighted mean of
every measurement that reached a node, ``Q / W - Z^2`` its weighted variance (m^2), a
per-cell measure of disagreement between frames and of noise. The designation is
updated after each frame.

Given each frame's noise model (``add(points, noise=...)``, ``lunarhda.sampling``), the
accumulator also sums the sampling moments, so ``sampling()`` gives the per-cell height
sigma of the *fused mean* by the same formula as a single regrid
(``Var Z = sum w^2 sigma^2 / (sum w)^2`` over every return of every frame, plus the
interpolation term): four frames of equal noise halve it.
"""
from __future__ import annotations

import time

import numpy as np

from ._validate import as_points, positive, positive_int
from .core.regrid import MOM_Q, N_MOMENTS, splat_moments
from .sampling import NOISE_MODELS, Sampling, SamplingModel, sampling_from_moments, splat_with_noise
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
        self.moments = np.zeros((N_MOMENTS,) + self.shape)
        self.n_frames = 0
        self.frames_without_noise: list[int] = []
        self.noise_descriptions: list[str] = []
        self.last_update_ms = 0.0

    def add(self, points: np.ndarray, noise=None, *, point_sigmas=None) -> int:
        """Splat one frame's (N, 3) points (m); returns how many fell on the grid.

        ``noise`` (RayNoise, SensorNoise or EmpiricalNoise, for this frame's points) feeds
        ``sampling()``; a frame added without one makes ``sampling()`` refuse.
        ``point_sigmas``: an ``EmpiricalNoise``'s per-return sigmas when already known
        (``EmpiricalNoise.local_fields``), as ``regrid`` passes them.
        """
        t0 = time.perf_counter()
        pts = as_points("points", points)
        args = (self.origin_m[0], self.origin_m[1], self.cell_size_m, *self.shape)
        if noise is None:
            E, W, used, M = splat_moments(pts, np.zeros((0, 6)), *args)
            self.frames_without_noise.append(self.n_frames)
        elif isinstance(noise, NOISE_MODELS):
            E, W, used, M, desc = splat_with_noise(pts, noise, *args, point_sigmas)
            self.noise_descriptions.append(desc)
        else:
            raise TypeError(f"noise must be None or one of {', '.join(c.__name__ for c in NOISE_MODELS)}, "
                            f"got {type(noise).__name__}")
        self.E += E
        self.W += W
        self.Q += M[MOM_Q]
        self.moments += M
        self.n_frames += 1
        self.last_update_ms = 1e3 * (time.perf_counter() - t0)
        return int(used)

    def sampling(self, model: SamplingModel = SamplingModel(), relief_slope_map=None) -> Sampling:
        """Per-cell height sigma of the fused mean and the return counts (all frames).

        ``relief_slope_map``: the terrain's relief slope per node for the interpolation
        term (``sampling.relief_map``, fused over the frames), as ``regrid`` passes it
        when ``model.relief_slope == "auto"``."""
        if self.frames_without_noise:
            raise ValueError(f"frame(s) {', '.join(map(str, self.frames_without_noise))} were added "
                             f"without a noise model; pass noise= to add() for every frame")
        if self.n_frames == 0:
            raise ValueError("no frame added yet")
        desc = "; ".join(sorted(set(self.noise_descriptions)))
        return sampling_from_moments(self.dem().z_m, self.W, self.moments, self.cell_size_m,
                                     model, f"{self.n_frames} frames ({desc})", relief_slope_map)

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
