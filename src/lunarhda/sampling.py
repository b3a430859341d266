"""How well the grid knows each height: the sampling model behind P(safe) and the margins.

Every node of the uniform DEM is a weighted mean of the returns around it (thesis eq.
3-4, ``Z = sum w_i z_i / sum w_i``). This module gives each node a height standard
deviation ``sigma_Z`` (m) made of two parts, and the counts behind it.

**Measurement.** A return is ``p = o + rho b`` (sensor ``o``, unit ray ``b``, measured
range ``rho``). A range error ``d rho`` moves it along the ray; a mirror-angle error
moves the ray, and the point is computed from the nominal direction, so it sits
``-rho db`` off the surface (``lidar`` module docstring). The point's error covariance
is therefore::

    Cov(p) = sigma_rho^2 b b^T + rho^2 sigma_a^2 J J^T          (J = db / d(angles))

(isotropic angle error ``rho^2 sigma_a^2 (I - b b^T)`` when the scan geometry is not
known). What matters for a DEM is the error *along the vertical, relative to the
surface*: for a surface with unit normal ``n``, a displacement ``e`` lies
``n.e / n_z`` above it. So a point's height variance is ``n^T Cov(p) n / n_z^2``: at
nadir on level ground it is ``sigma_rho^2``; it grows as the incidence angle (ray vs
normal) opens, and the angle noise enters as ``rho sigma_a`` times the surface's slope
along the error. The node's normal is taken from the DEM itself (Horn's 3 x 3 gradient).

Through the regrid weights (independent point errors)::

    Var_meas Z = sum_i w_i^2 sigma_i^2 / (sum_i w_i)^2 = n^T (sum_i w_i^2 Cov_i) n / (n_z^2 W^2)

``splat_moments`` accumulates ``sum w^2 Cov`` per node in the regrid pass (six maps),
so the normal can be applied afterwards; the effective number of returns is
``n_eff = W^2 / sum w^2``.

**Interpolation** (the term we add). A node is not measured at its own position: its
returns lie up to one cell away, and where they all lie on one side, or far, the node
is an extrapolation. Two parts, both from moments of the same pass:

* *slope bias*: on a locally planar surface of gradient ``g`` the weighted mean is the
  plane's height at the support's weighted centroid ``d_c`` (offset from the node), so
  ``Z`` is off by ``g . d_c``. We do not correct ``Z`` (the DEM stays eq. 4's, bit for
  bit) but count the bias as uncertainty, ``(g . d_c)^2``;
* *unresolved relief*: the terrain between a node and its returns is not measured; we
  model its height change over a distance ``d`` as a random walk of RMS slope
  ``relief_slope``, adding ``(relief_slope d_rms)^2`` with ``d_rms^2 = sum w d^2 / W``,
  the weighted mean squared distance of the returns from the node. It vanishes only
  for returns right on the node, is ``0.58 s relief_slope`` for dense uniform sampling
  (the grid's resolution limit) and grows to ``~1.4 s relief_slope`` for a node
  reached only from its far corners.

``sigma_Z^2 = Var_meas + (g . d_c)^2 + (relief_slope d_rms)^2``; unknown nodes
(``W == 0``) have ``sigma_Z = inf``.

Assumptions, stated: point errors are independent (a Gaussian-filtered TOF range image
violates this, making ``sigma_Z`` optimistic there); the normal is constant over a
point's support; navigation errors (a common offset of all points) are not in
``sigma_Z``; ``relief_slope`` (default 0.1, about 6 deg, the order of lunar RMS slopes
at metre baselines) is a property of the terrain that the Monte Carlo calibration
checks.

**Without a sensor model.** ``SensorNoise`` (range sigma, optional isotropic angle
sigma and the sensor's position) covers any point cloud whose sensor position is known.
``EmpiricalNoise`` estimates one height sigma for the cloud from the returns' residuals
to the bilinear DEM they built (robust, leverage-corrected); it includes sub-cell
relief, so it errs on the large side. There is no silent default: without one of these
no ``sigma_Z`` is computed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import non_negative, positive_int
from .core.regrid import MOM_C, MOM_N, MOM_W2, N_MOMENTS, splat_moments
from .core.sampling import grid_knn, local_plane_fit, node_sigma

__all__ = ["RayNoise", "SensorNoise", "EmpiricalNoise", "SamplingModel", "Sampling",
           "point_covariance", "splat_with_noise", "sampling_from_moments", "surface_normals", "relief_map",
           "estimate_relief_slope",
           "NOISE_MODELS", "vertical_noise"]


def point_covariance(directions: np.ndarray, ranges_m: np.ndarray, range_sigma_m,
                     angle_sigma_rad: float = 0.0, angle_jacobian: np.ndarray | None = None) -> np.ndarray:
    """Per-point error covariance of ray measurements, ``(xx, xy, xz, yy, yz, zz)``.

    Parameters
    ----------
    directions : (N, 3) float array
        Unit ray directions (the nominal ones the points were computed with).
    ranges_m : (N,) float array, m
        Measured ranges.
    range_sigma_m : float or (N,) float array, m
        Range error, 1 sigma.
    angle_sigma_rad : float, rad
        Angle error per axis, 1 sigma.
    angle_jacobian : (N, 3, 2) float array or None
        ``d b / d(angle_1, angle_2)`` per ray (a 2-axis scanner's mirror angles); None =
        isotropic angle error (two orthonormal axes perpendicular to the ray).

    Returns
    -------
    (N, 6) float array, m^2
    """
    b = np.asarray(directions, dtype=float)
    rho = np.asarray(ranges_m, dtype=float)
    sr = np.broadcast_to(np.asarray(range_sigma_m, dtype=float), rho.shape)
    sa = float(angle_sigma_rad)
    C = (sr ** 2)[:, None, None] * b[:, :, None] * b[:, None, :]
    if sa > 0.0:
        if angle_jacobian is None:
            JJ = np.eye(3)[None] - b[:, :, None] * b[:, None, :]
        else:
            J = np.asarray(angle_jacobian, dtype=float)
            JJ = np.einsum("nik,njk->nij", J, J)
        C = C + ((rho * sa) ** 2)[:, None, None] * JJ
    return np.ascontiguousarray(C[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]])


@dataclass(frozen=True, eq=False)
class RayNoise:
    """The measurement geometry of a set of returns, as a sensor model knows it.

    Attributes
    ----------
    directions : (N, 3) float array
        Unit ray directions the points were computed with.
    ranges_m : (N,) float array, m
        Measured ranges.
    range_sigma_m : float, m
    angle_sigma_rad : float, rad
        Per-axis angle error.
    angle_jacobian : (N, 3, 2) float array or None
        ``d b / d angles`` per ray (None: isotropic angle error).
    source : str
        What produced it (for the record).
    covariance_m2 : (N, 6) float array or None
        The per-point covariance when the sensor model computed it already (it then takes
        precedence over the fields above, which it must agree with).
    """

    directions: np.ndarray
    ranges_m: np.ndarray
    range_sigma_m: float
    angle_sigma_rad: float = 0.0
    angle_jacobian: np.ndarray | None = None
    source: str = "rays"
    covariance_m2: np.ndarray | None = None

    def __post_init__(self):
        d = np.asarray(self.directions, dtype=float)
        r = np.asarray(self.ranges_m, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3:
            raise ValueError(f"directions must have shape (N, 3), got {d.shape}")
        if r.shape != (d.shape[0],):
            raise ValueError(f"ranges_m must have shape ({d.shape[0]},), got {r.shape}")
        if not (np.isfinite(d).all() and np.isfinite(r).all()):
            raise ValueError("directions and ranges_m must be finite")
        non_negative("range_sigma_m", self.range_sigma_m)
        non_negative("angle_sigma_rad", self.angle_sigma_rad)
        if self.angle_jacobian is not None and np.shape(self.angle_jacobian) != (d.shape[0], 3, 2):
            raise ValueError(f"angle_jacobian must have shape ({d.shape[0]}, 3, 2), "
                             f"got {np.shape(self.angle_jacobian)}")
        if self.covariance_m2 is not None and np.shape(self.covariance_m2) != (d.shape[0], 6):
            raise ValueError(f"covariance_m2 must have shape ({d.shape[0]}, 6), got {np.shape(self.covariance_m2)}")
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "ranges_m", r)

    @property
    def n(self) -> int:
        return self.ranges_m.shape[0]

    def covariance(self) -> np.ndarray:
        """(N, 6) per-point error covariance, m^2 (``point_covariance``)."""
        if self.covariance_m2 is not None:
            return np.ascontiguousarray(self.covariance_m2, dtype=float)
        return point_covariance(self.directions, self.ranges_m, self.range_sigma_m,
                                self.angle_sigma_rad, self.angle_jacobian)

    def describe(self) -> str:
        return (f"{self.source}: range sigma {self.range_sigma_m:g} m, angle sigma "
                f"{self.angle_sigma_rad:g} rad")


@dataclass(frozen=True)
class SensorNoise:
    """A sensor model for point clouds from a known position (no scan geometry).

    Rays run from ``sensor_m`` to each point; the angle error is isotropic.

    Parameters
    ----------
    range_sigma_m : float, m
        Range error, 1 sigma (> 0 or 0 for a declared noise-free sensor).
    sensor_m : (float, float, float), m
        Sensor position in the points' frame.
    angle_sigma_rad : float, rad
        Pointing error per axis, 1 sigma.
    """

    range_sigma_m: float
    sensor_m: tuple[float, float, float]
    angle_sigma_rad: float = 0.0

    def __post_init__(self):
        non_negative("range_sigma_m", self.range_sigma_m)
        non_negative("angle_sigma_rad", self.angle_sigma_rad)
        o = np.asarray(self.sensor_m, dtype=float)
        if o.shape != (3,) or not np.isfinite(o).all():
            raise ValueError(f"sensor_m must be 3 finite numbers, got {self.sensor_m!r}")
        object.__setattr__(self, "sensor_m", tuple(float(v) for v in o))

    def rays(self, points: np.ndarray) -> RayNoise:
        """``RayNoise`` for ``points`` (N, 3) seen from ``sensor_m``."""
        v = np.asarray(points, dtype=float) - np.asarray(self.sensor_m)
        rho = np.linalg.norm(v, axis=1)
        if not (rho > 0).all():
            raise ValueError(f"{int((rho <= 0).sum())} points coincide with sensor_m {self.sensor_m}")
        return RayNoise(v / rho[:, None], rho, self.range_sigma_m, self.angle_sigma_rad,
                        None, "sensor position")


@dataclass(frozen=True)
class EmpiricalNoise:
    """One height sigma for a whole cloud, estimated from the returns themselves.

    ``method="localplane"`` (default): each return against the least-squares plane of its
    ``neighbours`` nearest returns (horizontally), ``r_i = z_i - plane_i(x_i, y_i)``,
    divided by ``sqrt(1 + h_i)`` with ``h_i`` the plane's leverage at the return (the
    plane's own error); sigma is 1.4826 times the median ``|r_i|`` over the returns whose
    plane is no steeper than ``max_slope_deg`` (the ground a lander could use: steep
    faces, where range walk and footprint smear are largest, do not speak for it). The
    median is not moved by rocks or outliers (they are a few per cent of the returns);
    relief between neighbouring returns counts as noise, so it errs large on ground that
    is rough at the return spacing (about 3 times the sensor's noise on the ``rough``
    terrain, within 25 % on the others, both sensor models). Independent of the grid.

    ``method="residuals"``: each return's residual to the bilinear DEM it helped build,
    ``r_i = z_i - Z(x_i, y_i)``, divided by ``sqrt(1 - h_i)`` with the leverage
    ``h_i = sum_k w_ik^2 / W_k`` (a return alone on its nodes has ``h = 1`` and says
    nothing about noise); sigma is 1.4826 times the median absolute standardised residual
    over returns with ``h_i <= max_leverage``. The pipeline's estimator before the
    local planes; it reads the grid's sub-cell relief as noise (4 times the sensor's
    noise on ``rough``). A variogram nugget (pairs of returns, extrapolated to zero
    distance) was tried and left out: from 0.5 to 4.5 times the truth on our terrains.

    Parameters
    ----------
    min_points : int
        Fewest informative returns accepted (else ``ValueError``: give a sensor model).
    max_leverage : float
        ``residuals``: returns above this leverage are left out.
    method : {"localplane", "residuals"}
    neighbours : int
        ``localplane``: returns in each local plane (>= 4).
    max_slope_deg : float
        ``localplane``: steeper local planes are left out (unless fewer than
        ``min_points`` remain, when all are used).
    max_points : int
        ``localplane``: at most this many returns (an even subsample).
    block_m : float or None
        ``localplane``: the sigma is estimated per block of this size (None: 4 m or 4
        return spacings, whichever is larger) from the returns in it and its eight
        neighbours, so that rough ground and a smooth patch beside it each get their own
        (never below half the cloud's own); 0: one sigma for the cloud.
    """

    min_points: int = 20
    max_leverage: float = 0.8
    method: str = "localplane"
    neighbours: int = 5
    max_slope_deg: float = 15.0
    max_points: int = 60_000
    block_m: float | None = None

    def __post_init__(self):
        positive_int("min_points", self.min_points, 3)
        if not 0.0 < float(self.max_leverage) < 1.0:
            raise ValueError(f"max_leverage must be in (0, 1), got {self.max_leverage!r}")
        if self.method not in ("localplane", "residuals"):
            raise ValueError(f"unknown EmpiricalNoise method {self.method!r}; choose one of 'localplane', "
                             "'residuals'")
        positive_int("neighbours", self.neighbours, 4)
        if not 0.0 < float(self.max_slope_deg) < 90.0:
            raise ValueError(f"max_slope_deg must be in (0, 90), got {self.max_slope_deg!r}")
        positive_int("max_points", self.max_points, 100)
        if self.block_m is not None:
            non_negative("block_m", self.block_m)

    def estimate(self, points: np.ndarray, E: np.ndarray, W: np.ndarray, x0: float, y0: float,
                 s: float) -> float:
        """Robust height sigma (m) of ``points`` (``E``, ``W``: the DEM they built, for
        ``residuals``)."""
        if self.method == "localplane":
            return float(np.median(self.point_sigmas(points)))
        return self._residuals(points, E, W, x0, y0, s)

    def point_sigmas(self, points: np.ndarray) -> np.ndarray:
        """``localplane``: a height sigma per return (m, (N,)): the robust scale of the
        local-plane residuals in the return's block and its neighbours (``block_m``)."""
        return self.local_fields(points)[0]

    def local_fields(self, points: np.ndarray):
        """Per return: the height sigma (m) and the relief slope (``estimate_relief_slope``,
        block by block), ``(sigma (N,), relief (N,))``. A block's estimate pools it with its
        eight neighbours (at least 12 returns, else the cloud's own); the sigma is never
        below half the cloud's, the relief within ``[RELIEF_MIN, RELIEF_MAX]``."""
        pts = np.asarray(points, dtype=float)
        sub = np.arange(pts.shape[0])
        if pts.shape[0] > self.max_points:
            sub = np.linspace(0, pts.shape[0] - 1, self.max_points).astype(np.int64)
        (r5, r12), keep, spacing, (m5, m12) = self._localplane(pts[sub], ks=(self.neighbours, 12))
        if keep.sum() < self.min_points:
            keep = np.ones_like(keep)

        def sigma(ix):
            return 1.4826 * float(np.median(np.abs(r5[ix])))

        def relief(ix):
            v1 = (1.4826 * float(np.median(np.abs(r5[ix])))) ** 2
            v2 = (1.4826 * float(np.median(np.abs(r12[ix])))) ** 2
            d1, d2 = float(np.median(m5[ix])), float(np.median(m12[ix]))
            g = math.sqrt(max(v2 - v1, 0.0) / (d2 - d1)) if d2 > d1 else RELIEF_DEFAULT
            return min(max(g, RELIEF_MIN), RELIEF_MAX)

        allk = np.flatnonzero(keep)
        glob_s, glob_g = sigma(allk), relief(allk)
        B = self.block_m if self.block_m is not None else max(4.0, 4.0 * spacing)
        if B == 0:
            return np.full(pts.shape[0], glob_s), np.full(pts.shape[0], glob_g)
        xy = pts[sub][keep, :2]
        lo = pts[:, :2].min(axis=0)
        ij = np.floor((xy - lo) / B).astype(np.int64)
        nx, ny = (int(v) + 1 for v in np.floor((pts[:, :2].max(axis=0) - lo) / B))
        key = ij[:, 1] * nx + ij[:, 0]
        nb = nx * ny
        cnt = np.bincount(key, minlength=nb).astype(float)
        med = {name: _block_median(key, v, nb) for name, v in
               (("r5", np.abs(r5[keep])), ("r12", np.abs(r12[keep])), ("m5", m5[keep]), ("m12", m12[keep]))}
        # pool each block with its eight neighbours: the count-weighted mean of their medians
        from scipy import ndimage

        def pooled(v):
            w = np.where(np.isfinite(v), cnt, 0.0).reshape(ny, nx)
            num = ndimage.uniform_filter(np.where(np.isfinite(v), v, 0.0).reshape(ny, nx) * w, 3, mode="constant")
            den = ndimage.uniform_filter(w, 3, mode="constant")
            return num, den * 9.0

        (n5, w9), (n12, _), (nm5, _), (nm12, _) = (pooled(med[k]) for k in ("r5", "r12", "m5", "m12"))
        enough = w9 >= 12
        with np.errstate(invalid="ignore", divide="ignore"):
            a5, a12, d5, d12 = (np.where(enough, v / (w9 / 9.0), np.nan) for v in (n5, n12, nm5, nm12))
        sig = np.where(enough, 1.4826 * a5, glob_s)
        with np.errstate(invalid="ignore", divide="ignore"):
            g2 = np.maximum((1.4826 * a12) ** 2 - (1.4826 * a5) ** 2, 0.0) / (d12 - d5)
        rel = np.where(enough & (d12 > d5), np.sqrt(np.where(np.isfinite(g2), g2, 0.0)), glob_g)
        rel = np.clip(rel, RELIEF_MIN, RELIEF_MAX)
        sig = np.maximum(sig, 0.5 * glob_s)
        pij = np.clip(np.floor((pts[:, :2] - lo) / B).astype(np.int64), 0, [nx - 1, ny - 1])
        return sig[pij[:, 1], pij[:, 0]], rel[pij[:, 1], pij[:, 0]]

    def _localplane(self, pts, ks: tuple[int, ...] | None = None):
        """Standardised local-plane residuals for each neighbour count of ``ks`` (default
        ``(neighbours,)``), the gentle mask, the median spacing and, per ``k``, the
        neighbours' mean squared distance per return.

        The gentle mask reads the slope of a 12-neighbour plane: a plane through a few
        close, noisy neighbours is steep by noise alone, and leaving those out would leave
        out the large residuals with them.
        """
        ks = (self.neighbours,) if ks is None else tuple(ks)
        kq = max(max(ks), 12)
        if pts.shape[0] < max(self.min_points, kq + 1):
            raise ValueError(f"cannot estimate the noise from the points: only {pts.shape[0]} returns "
                             f"(need {max(self.min_points, kq + 1)}); give a sensor model (SensorNoise) instead")
        pts = np.ascontiguousarray(pts, dtype=np.float64)
        dist, idx = nearest_neighbours(pts[:, :2], kq)
        spacing = float(np.median(dist[:, 1]))

        def fit(k, good=None):
            g = np.ones(pts.shape[0], dtype=np.bool_) if good is None else np.ascontiguousarray(good)
            return local_plane_fit(pts, idx, k, g)

        # a first pass finds the returns far off their neighbours' plane (a rock, an outlier);
        # the second leaves them out of the others' planes, so that they do not spread
        r0, ok0, _, _ = fit(self.neighbours)
        s0 = 1.4826 * float(np.median(np.abs(r0[ok0]))) if ok0.any() else 0.0
        good = ~(ok0 & (np.abs(r0) > 4.0 * s0)) if s0 > 0 else None

        fits = {k: fit(k, good) for k in sorted(set(ks) | {12})}
        ok = np.logical_and.reduce([fits[k][1] for k in ks])
        if int(ok.sum()) < self.min_points:
            raise ValueError(f"cannot estimate the noise from the points: only {int(ok.sum())} returns have "
                             f"neighbours that span a plane (need {self.min_points}); give a sensor model "
                             "(SensorNoise) instead")
        b12 = fits[12][2]
        gentle = ok & fits[12][1] & (np.hypot(b12[:, 1], b12[:, 2]) <= np.tan(np.radians(self.max_slope_deg)))
        if int(gentle.sum()) < self.min_points:
            gentle = ok
        rs = [fits[k][0] for k in ks]
        msd = [fits[k][3] for k in ks]
        return rs, gentle, spacing, msd

    def _residuals(self, points, E, W, x0, y0, s) -> float:
        rows, cols = W.shape
        fc = (points[:, 0] - x0) / s
        fr = (points[:, 1] - y0) / s
        ok = (fc >= 0) & (fr >= 0) & (fc <= cols - 1) & (fr <= rows - 1)
        fc, fr, z = fc[ok], fr[ok], points[ok, 2]
        c = np.minimum(fc.astype(np.int64), cols - 2)
        r = np.minimum(fr.astype(np.int64), rows - 2)
        q = fc - c
        p = fr - r
        with np.errstate(invalid="ignore", divide="ignore"):
            Z = E / W
        zhat = np.zeros_like(z)
        lev = np.zeros_like(z)
        for dr, dc in ((0, 0), (1, 0), (0, 1), (1, 1)):
            w = (p if dr else 1.0 - p) * (q if dc else 1.0 - q)
            Wk = W[r + dr, c + dc]
            Zk = np.where(w > 0, Z[r + dr, c + dc], 0.0)
            zhat += w * Zk
            lev += np.where(w > 0, w * w / np.where(Wk > 0, Wk, 1.0), 0.0)
        good = lev <= self.max_leverage
        n = int(good.sum())
        if n < self.min_points:
            raise ValueError(f"cannot estimate the noise from the points: only {n} returns share "
                             f"their nodes with others (need {self.min_points}); give a sensor model "
                             f"(SensorNoise) instead")
        t = np.abs(z[good] - zhat[good]) / np.sqrt(1.0 - lev[good])
        return float(1.4826 * np.median(t))

    def estimate_dem(self, z_m: np.ndarray) -> float:
        """Robust height sigma (m) of a gridded DEM's nodes, from the DEM alone.

        A DEM given as such has no returns to compare: each node with four known
        neighbours is compared with their mean, ``r = z - (z_N + z_S + z_E + z_W) / 4``,
        which for independent node errors of sd ``sigma`` has variance
        ``(1 + 4 / 16) sigma^2``; sigma is ``1.4826 median |r| / sqrt(1.25)``. A plane
        (any slope) leaves ``r = 0``; curvature and sub-cell relief count as noise, so the
        estimate errs large, as ``estimate`` does.
        """
        z = np.asarray(z_m, dtype=float)
        if z.ndim != 2 or min(z.shape) < 3:
            raise ValueError(f"cannot estimate the noise of a DEM of shape {z.shape}: need at least 3 x 3 nodes")
        c = z[1:-1, 1:-1]
        r = c - 0.25 * (z[:-2, 1:-1] + z[2:, 1:-1] + z[1:-1, :-2] + z[1:-1, 2:])
        r = r[np.isfinite(r)]
        if r.size < self.min_points:
            raise ValueError(f"cannot estimate the noise of the DEM: only {r.size} nodes have four known "
                             f"neighbours (need {self.min_points}); give its height sigma instead")
        return float(1.4826 * np.median(np.abs(r)) / np.sqrt(1.25))


def vertical_noise(n_points: int, height_sigma_m, source: str = "declared height sigma") -> RayNoise:
    """``RayNoise`` of returns whose only error is vertical, of sd ``height_sigma_m``.

    For points (or a DEM's nodes taken as points) whose height error is declared rather
    than derived from a sensor: each point's covariance is ``diag(0, 0, sigma^2)``.

    Parameters
    ----------
    n_points : int
    height_sigma_m : float or (n_points,) float array, m (>= 0, finite)
    """
    n = int(n_points)
    sig = np.broadcast_to(np.asarray(height_sigma_m, dtype=float), (n,))
    if not (np.isfinite(sig).all() and (sig >= 0).all()):
        raise ValueError("height_sigma_m must be finite and >= 0, got "
                         f"{float(np.min(sig)) if sig.size else height_sigma_m!r}")
    cov = np.zeros((n, 6))
    cov[:, 5] = sig * sig
    dirs = np.zeros((n, 3))
    dirs[:, 2] = -1.0
    desc = float(sig[0]) if sig.size and (sig == sig[0]).all() else float(np.median(sig))
    return RayNoise(dirs, np.ones(n), desc, 0.0, None, source, cov)


NOISE_MODELS = (RayNoise, SensorNoise, EmpiricalNoise)


@dataclass(frozen=True)
class SamplingModel:
    """Parameters of the interpolation term (module docstring).

    Parameters
    ----------
    relief_slope : float or "auto"
        RMS slope (dimensionless, m per m) of the terrain between a node and its returns;
        0 keeps only the slope-bias part. ``"auto"`` (default) estimates it from the
        returns (``estimate_relief_slope``: how much the returns' scatter about local
        planes grows with the planes' size), within ``[RELIEF_MIN, RELIEF_MAX]``; where
        there are no returns to estimate it from (a fused map's moments alone)
        ``RELIEF_DEFAULT``. The fixed 0.1 (about 6 deg) of earlier versions made the
        sigma of a smooth site three times its measurement noise and P(safe) over-cautious
        there (README, "P(safe)").
    """

    relief_slope: float | str = "auto"

    def __post_init__(self):
        if isinstance(self.relief_slope, str):
            if self.relief_slope != "auto":
                raise ValueError(f"relief_slope must be a number >= 0 or 'auto', got {self.relief_slope!r}")
        else:
            non_negative("relief_slope", self.relief_slope)

    @property
    def value(self) -> float:
        """The slope in force: the number, or ``RELIEF_DEFAULT`` for an unresolved ``"auto"``."""
        return RELIEF_DEFAULT if self.relief_slope == "auto" else float(self.relief_slope)

    def resolved(self, points: np.ndarray | None) -> "SamplingModel":
        """This model with ``"auto"`` estimated from ``points`` (N, 3) (unchanged otherwise):
        one value for the cloud (``estimate_relief_slope``); the regrid uses ``relief_map``
        for a value per node."""
        if self.relief_slope != "auto" or points is None:
            return self
        return SamplingModel(estimate_relief_slope(points))


def _block_median(key: np.ndarray, values: np.ndarray, n_blocks: int) -> np.ndarray:
    """The (lower) median of ``values`` per block ``key`` (NaN for an empty block)."""
    order = np.lexsort((values, key))
    ks, vs = key[order], values[order]
    starts = np.searchsorted(ks, np.arange(n_blocks))
    counts = np.bincount(key, minlength=n_blocks)
    mid = np.clip(starts + (counts - 1) // 2, 0, max(vs.size - 1, 0))
    return np.where(counts > 0, vs[mid] if vs.size else np.nan, np.nan)


#: bounds and fallback of the estimated relief slope (``SamplingModel``)
RELIEF_MIN, RELIEF_MAX, RELIEF_DEFAULT = 0.01, 0.3, 0.1


def relief_map(points: np.ndarray, x0: float, y0: float, s: float, rows: int, cols: int,
               point_relief: np.ndarray | None = None) -> np.ndarray:
    """The relief slope at every node (``estimate_relief_slope`` block by block, as
    ``EmpiricalNoise.local_fields``): the mean over the returns nearest each node's cell,
    the cloud's own where a cell has none. ``point_relief``: the returns' relief slopes
    when already known (``local_fields``' second array)."""
    pts = np.asarray(points, dtype=float)
    if point_relief is not None:
        g = np.asarray(point_relief, dtype=float)
    else:
        try:
            _, g = EmpiricalNoise().local_fields(pts)
        except ValueError:
            return np.full((rows, cols), RELIEF_DEFAULT)
    c = np.rint((pts[:, 0] - x0) / s).astype(np.int64)
    r = np.rint((pts[:, 1] - y0) / s).astype(np.int64)
    ok = (c >= 0) & (r >= 0) & (c < cols) & (r < rows)
    num = np.zeros((rows, cols))
    cnt = np.zeros((rows, cols))
    np.add.at(num, (r[ok], c[ok]), g[ok])
    np.add.at(cnt, (r[ok], c[ok]), 1.0)
    from scipy import ndimage

    # cells without a return of their own take their neighbourhood's
    num3 = ndimage.uniform_filter(num, 5, mode="constant")
    cnt3 = ndimage.uniform_filter(cnt, 5, mode="constant")
    glob = float(np.median(g)) if g.size else RELIEF_DEFAULT
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(cnt > 0, num / np.maximum(cnt, 1e-300), np.where(cnt3 > 0, num3 / np.maximum(cnt3, 1e-300), glob))
    return np.clip(out, RELIEF_MIN, RELIEF_MAX)


def estimate_relief_slope(points: np.ndarray, *, max_points: int = 40_000) -> float:
    """RMS relief slope between returns (dimensionless) from the returns alone.

    A return's residual to the plane of its ``k`` nearest neighbours (leverage-corrected,
    ``EmpiricalNoise`` ``localplane``) has variance ``sigma^2 + g^2 d_k^2``: the noise
    and the relief over the neighbours' mean squared distance ``d_k^2``. With ``k = 5``
    and ``k = 12`` on the same (gentle) returns, ``g^2 = (v_12 - v_5) / (d_12^2 - d_5^2)``
    (robust variances: 1.4826 median |r|, squared). Clipped to ``[RELIEF_MIN,
    RELIEF_MAX]``; ``RELIEF_DEFAULT`` when there are too few returns.
    """
    pts = np.asarray(points, dtype=float)
    if pts.shape[0] > max_points:
        pts = pts[np.linspace(0, pts.shape[0] - 1, max_points).astype(np.int64)]
    try:
        rs, keep, _, msds = EmpiricalNoise()._localplane(pts, ks=(5, 12))
    except ValueError:
        return RELIEF_DEFAULT
    (v1, d1), (v2, d2) = [(float((1.4826 * np.median(np.abs(r[keep]))) ** 2), float(np.median(m[keep])))
                          for r, m in zip(rs, msds)]
    if not d2 > d1:
        return RELIEF_DEFAULT
    g2 = max(v2 - v1, 0.0) / (d2 - d1)
    return float(min(max(math.sqrt(g2), RELIEF_MIN), RELIEF_MAX))


@dataclass(frozen=True, eq=False)
class Sampling:
    """Per-node height uncertainty and sampling counts of a uniform DEM.

    Attributes
    ----------
    height_sigma_m : (rows, cols) float array, m
        ``sigma_Z``: measurement and interpolation together; inf where unknown.
    measurement_sigma_m : (rows, cols) float array, m
        The sensor-noise part, ``sqrt(Var_meas Z)`` (inf where unknown).
    interpolation_sigma_m : (rows, cols) float array, m
        The interpolation part (inf where unknown).
    n_returns : (rows, cols) int array
        Returns with a non-zero weight on the node.
    n_effective : (rows, cols) float array
        ``(sum w)^2 / sum w^2`` (0 where unknown).
    support_rms_m : (rows, cols) float array, m
        ``d_rms``, RMS distance of the node's returns (NaN where unknown).
    noise : str
        The noise model used.
    model : SamplingModel
    """

    height_sigma_m: np.ndarray
    measurement_sigma_m: np.ndarray
    interpolation_sigma_m: np.ndarray
    n_returns: np.ndarray
    n_effective: np.ndarray
    support_rms_m: np.ndarray
    noise: str
    model: SamplingModel


def surface_normals(z: np.ndarray, cell_size_m: float) -> np.ndarray:
    """Unit upward normals (rows, cols, 3) from Horn's 3 x 3 gradient of a DEM.

    Where a 3 x 3 neighbour is unknown the central difference along that axis is used,
    then a one-sided one, then 0 (level): a normal is always defined on known nodes. The
    NumPy reference of the gradient that ``core.sampling.node_sigma`` uses.
    """
    z = np.asarray(z, dtype=float)
    s = float(cell_size_m)
    P = np.pad(z, 1, constant_values=np.nan)

    def sh(dr, dc):
        return P[1 + dr:1 + dr + z.shape[0], 1 + dc:1 + dc + z.shape[1]]

    def axis_grad(fwd, bwd, fwd_rows, bwd_rows):
        horn = (sum(wt * r for wt, r in zip((1, 2, 1), fwd_rows))
                - sum(wt * r for wt, r in zip((1, 2, 1), bwd_rows))) / (8.0 * s)
        central = (fwd - bwd) / (2.0 * s)
        g = np.where(np.isfinite(horn), horn, central)
        g = np.where(np.isfinite(g), g, (fwd - z) / s)
        g = np.where(np.isfinite(g), g, (z - bwd) / s)
        return np.where(np.isfinite(g), g, 0.0)

    gx = axis_grad(sh(0, 1), sh(0, -1), [sh(-1, 1), sh(0, 1), sh(1, 1)], [sh(-1, -1), sh(0, -1), sh(1, -1)])
    gy = axis_grad(sh(1, 0), sh(-1, 0), [sh(1, -1), sh(1, 0), sh(1, 1)], [sh(-1, -1), sh(-1, 0), sh(-1, 1)])
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def sampling_from_moments(Z: np.ndarray, W: np.ndarray, moments: np.ndarray, cell_size_m: float,
                          model: SamplingModel = SamplingModel(), noise: str = "",
                          relief_slope_map: np.ndarray | None = None) -> Sampling:
    """Per-node ``sigma_Z`` from the regrid moments (module docstring).

    Parameters
    ----------
    Z : (rows, cols) float array, m
        The DEM (``E / W``, NaN where unknown).
    W : (rows, cols) float array
        Sum of weights.
    moments : (N_MOMENTS, rows, cols) float array
        From ``core.regrid.splat_moments`` (summed over frames when fusing).
    cell_size_m : float, m
    model : SamplingModel
    noise : str
        Description carried into the result.
    relief_slope_map : (rows, cols) float array or None
        A relief slope per node (``relief_map``) in place of ``model``'s one value.

    Returns
    -------
    Sampling
    """
    if not isinstance(model, SamplingModel):
        raise TypeError(f"model must be a SamplingModel, got {type(model).__name__}")
    mom = np.ascontiguousarray(moments, dtype=float)
    if mom.shape != (N_MOMENTS,) + W.shape:
        raise ValueError(f"moments must have shape {(N_MOMENTS,) + W.shape}, got {mom.shape}")
    rs = (np.full(W.shape, model.value) if relief_slope_map is None
          else np.ascontiguousarray(np.broadcast_to(relief_slope_map, W.shape), dtype=float))
    total, meas, interp, neff, drms = node_sigma(np.ascontiguousarray(Z, dtype=float),
                                                 np.ascontiguousarray(W, dtype=float), mom,
                                                 float(cell_size_m), rs)
    return Sampling(total, meas, interp, mom[MOM_N].astype(np.int64), neff, drms, noise, model)


def splat_with_noise(points: np.ndarray, noise, x0: float, y0: float, s: float, rows: int, cols: int,
                     point_sigmas: np.ndarray | None = None):
    """One regrid pass with the sampling moments for a noise model.

    Parameters
    ----------
    points : (N, 3) float array, m (finite)
    noise : RayNoise, SensorNoise or EmpiricalNoise
    x0, y0, s, rows, cols : the grid
    point_sigmas : (N,) float array or None
        ``EmpiricalNoise`` ``localplane``: the returns' sigmas when already known
        (``EmpiricalNoise.local_fields``).

    Returns
    -------
    E, W : (rows, cols) float arrays (as ``splat_bilinear``)
    used : int
    moments : (N_MOMENTS, rows, cols) float array
    description : str
    """
    if isinstance(noise, SensorNoise):
        noise = noise.rays(points)
    if isinstance(noise, RayNoise):
        if noise.n != points.shape[0]:
            raise ValueError(f"noise describes {noise.n} rays but there are {points.shape[0]} points")
        E, W, used, M = splat_moments(points, noise.covariance(), x0, y0, s, rows, cols)
        return E, W, used, M, noise.describe()
    if isinstance(noise, EmpiricalNoise) and noise.method == "localplane":
        sig = noise.point_sigmas(points) if point_sigmas is None else np.asarray(point_sigmas, dtype=float)
        E, W, used, M = splat_moments(points, vertical_noise(points.shape[0], sig).covariance(), x0, y0, s, rows,
                                      cols)
        lo, md, hi = np.percentile(sig, [10, 50, 90])
        return E, W, used, M, (f"empirical: {md:.4g} m from local planes" +
                               (f" (10-90 %: {lo:.3g}-{hi:.3g} m across the map)" if hi > 1.05 * lo else ""))
    if isinstance(noise, EmpiricalNoise):
        E, W, used, M = splat_moments(points, np.zeros((0, 6)), x0, y0, s, rows, cols)
        sigma = noise.estimate(points, E, W, x0, y0, s)
        M[MOM_C + 5] = sigma * sigma * M[MOM_W2]
        return E, W, used, M, f"empirical: {sigma:.4g} m from the residuals"
    raise TypeError("noise must be RayNoise, SensorNoise or EmpiricalNoise, got "
                    f"{type(noise).__name__}")


def local_plane_fit_reference(pts: np.ndarray, idx: np.ndarray, k: int, good: np.ndarray | None = None):
    """The NumPy form of ``core.sampling.local_plane_fit`` (the slow, obvious oracle):
    the normal equations of every return's neighbour plane by ``einsum`` and
    ``numpy.linalg``; same returns."""
    nb = pts[idx[:, 1:k + 1]]                                          # (N, k, 3)
    w = np.ones(nb.shape[:2]) if good is None else good[idx[:, 1:k + 1]].astype(float)
    dx = nb[:, :, 0] - pts[:, None, 0]
    dy = nb[:, :, 1] - pts[:, None, 1]
    X = np.stack([np.ones_like(dx), dx, dy], axis=-1)                  # (N, k, 3)
    A = np.einsum("nk,nki,nkj->nij", w, X, X)
    bz = np.einsum("nk,nki,nk->ni", w, X, nb[:, :, 2])
    det = np.linalg.det(A)
    scale = np.einsum("nii->n", A) ** 3
    ok = (np.abs(det) > 1e-10 * np.maximum(scale, 1e-300)) & (w.sum(axis=1) >= 4)
    inv = np.zeros_like(A)
    inv[ok] = np.linalg.inv(A[ok])
    beta = np.einsum("nij,nj->ni", inv, bz)
    r = np.where(ok, (pts[:, 2] - beta[:, 0]) / np.sqrt(1.0 + np.abs(inv[:, 0, 0])), 0.0)
    return r, ok, beta, np.sum(w * (dx * dx + dy * dy), axis=1) / np.maximum(w.sum(axis=1), 1.0)


#: ``nearest_neighbours`` searches a bucket grid while no bucket holds more points than this
KNN_MAX_BUCKET = 48


def knn_buckets(xy: np.ndarray):
    """The bucket grid of ``core.sampling.grid_knn`` for ``xy`` (about two points a
    bucket): ``(x0, y0, h, nx, ny, most points in one bucket)``, or None when the points
    span no area."""
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    h = math.sqrt(max(float(np.prod(hi - lo)), 1e-300) / xy.shape[0] * 2.0)
    if not (h > 0 and np.all(hi > lo)):
        return None
    nx, ny = (min(int(v) + 1, 1 << 15) for v in (hi - lo) / h)
    h = max((hi[0] - lo[0]) / nx, (hi[1] - lo[1]) / ny) * (1.0 + 1e-12)
    ij = np.minimum(((xy - lo) / h).astype(np.int64), [nx - 1, ny - 1])
    most = int(np.bincount(ij[:, 1] * nx + ij[:, 0]).max())
    return float(lo[0]), float(lo[1]), float(h), int(nx), int(ny), most


def nearest_neighbours(xy: np.ndarray, k: int):
    """The ``k`` nearest other points of each point in the plane: ``(dist, idx)``, both
    ``(N, k + 1)``, column 0 the point itself (``core.sampling.grid_knn``).

    A bucket grid (about two points a bucket) is exact and 2-5x faster than a k-d tree on
    a lidar frame, whose returns are spread evenly; on clustered points (a bucket holding
    more than ``KNN_MAX_BUCKET``) the k-d tree (``scipy.spatial.cKDTree``) answers instead.
    """
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    buckets = knn_buckets(xy)
    if buckets is not None and buckets[-1] <= KNN_MAX_BUCKET:
        return grid_knn(xy, int(k), *buckets[:-1])
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(xy).query(xy, int(k) + 1)
    return dist, np.ascontiguousarray(idx, dtype=np.int64)
