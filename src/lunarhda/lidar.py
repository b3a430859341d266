"""Scanning-lidar model (thesis section 3.1, eq. 19-20, Table 3.1).

A 2-axis gimbaled scanner at altitude ``L`` looks down at the terrain. The field of
view is cut into an ``n x n`` grid of mirror angles ``(theta, phi)``; each ray has
direction (eq. 20, z up, so the ray points to -z)::

    b = [L tan(theta), L tan(phi), -L] / || . ||

The true ray uses the nominal angles plus Gaussian mirror-angle error; it is traced
against the reference DEM (``core.raytrace``); the measured range is the true range
plus Gaussian range error. The points are then computed the way the lander would:
from the *nominal* angles and the *measured* range, in the terrain frame.

Angles are sampled at cell centres, ``theta_i = -f/2 + (i + 1/2) f / n``, so that the
footprint spacing matches the ground sample distance ``s = 2 L tan(f/2) / n`` of eq. 1.

Off-nadir incidence (not in the thesis, which scans at nadir): with
``off_nadir_rad = alpha`` the scanner's boresight ``(0, 0, -1)`` is turned by ``alpha``
towards the azimuth ``off_nadir_azimuth_rad`` (from +x, counter-clockwise), every eq. 20
ray with it (``LidarConfig.boresight_rotation``). The boresight still meets the ground
at ``nadir_xy_m`` (the grid's centre); the sensor stands ``L tan(alpha)`` back from it,
at the same altitude ``L``, so ranges grow to about ``L / cos(alpha)`` and the ground
spacing of the returns to about ``s / cos^2(alpha)`` along the tilt and ``s / cos(alpha)``
across it: fewer returns per cell of the eq. 1 grid, each noisier in height.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_rng, in_range, non_negative, positive, positive_int
from .core.raytrace import raytrace_bilinear
from .core.sampling import mirror_point_covariance
from .sampling import RayNoise
from .terrain import Dem

__all__ = ["LidarConfig", "LidarScan", "scan", "scan_directions", "scan_direction_jacobian",
           "gsd_from_fov"]


def gsd_from_fov(altitude_m: float, fov_rad: float, samples: int) -> float:
    """Ground sample distance of eq. 1: ``s = h / n`` with ``h = 2 L tan(f / 2)``."""
    L = positive("altitude_m", altitude_m)
    f = in_range("fov_rad", fov_rad, 0.0, np.pi, lo_open=True, hi_open=True)
    n = positive_int("samples", samples, 2)
    return 2.0 * L * np.tan(0.5 * f) / n


@dataclass(frozen=True)
class LidarConfig:
    """Scanning lidar of Table 3.1 by default.

    Parameters
    ----------
    altitude_m : float
        Height of the sensor above the terrain's mean elevation (500 m).
    fov_rad : float
        Full field of view, square (10 deg).
    samples : int
        Rays per axis, ``n`` (100, so 100 x 100 rays).
    range_sigma_m : float
        Range error, 1 sigma (0.02 m).
    angle_sigma_rad : float
        Mirror-angle error per axis, 1 sigma (none).
    nadir_xy_m : (float, float) or None
        Ground point under the sensor (with ``off_nadir_rad``: the point the boresight
        looks at); None = the DEM's centre.
    position_error_m : (float, float, float)
        True sensor position minus the position the lander believes (navigation error);
        the rays start from the true position, the points are computed from the believed.
    attitude_error_rad : (float, float)
        Boresight error added to every true mirror angle (theta, phi); unknown to the
        lander, like ``position_error_m``.
    off_nadir_rad : float
        Boresight angle from nadir, rad, in [0, 60 deg) (0: the thesis's nadir scan;
        20-30 deg for an approach trajectory). See the module docstring.
    off_nadir_azimuth_rad : float
        Direction (from +x, counter-clockwise) the boresight is turned towards, rad.
    """

    altitude_m: float = 500.0
    fov_rad: float = float(np.deg2rad(10.0))
    samples: int = 100
    range_sigma_m: float = 0.02
    angle_sigma_rad: float = 0.0
    nadir_xy_m: tuple[float, float] | None = None
    position_error_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_error_rad: tuple[float, float] = (0.0, 0.0)
    off_nadir_rad: float = 0.0
    off_nadir_azimuth_rad: float = 0.0

    def __post_init__(self):
        positive("altitude_m", self.altitude_m)
        in_range("fov_rad", self.fov_rad, 0.0, np.deg2rad(120.0), lo_open=True)
        positive_int("samples", self.samples, 2)
        non_negative("range_sigma_m", self.range_sigma_m)
        non_negative("angle_sigma_rad", self.angle_sigma_rad)
        if self.nadir_xy_m is not None:
            x, y = (float(v) for v in self.nadir_xy_m)
            if not (np.isfinite(x) and np.isfinite(y)):
                raise ValueError(f"nadir_xy_m must be finite, got {self.nadir_xy_m!r}")
        if len(self.position_error_m) != 3 or not np.isfinite(self.position_error_m).all():
            raise ValueError(f"position_error_m must be 3 finite numbers, got {self.position_error_m!r}")
        if len(self.attitude_error_rad) != 2 or not np.isfinite(self.attitude_error_rad).all():
            raise ValueError(f"attitude_error_rad must be 2 finite numbers, got {self.attitude_error_rad!r}")
        in_range("off_nadir_rad", self.off_nadir_rad, 0.0, np.deg2rad(60.0), hi_open=True)
        if not np.isfinite(self.off_nadir_azimuth_rad):
            raise ValueError(f"off_nadir_azimuth_rad must be finite, got {self.off_nadir_azimuth_rad!r}")

    @property
    def boresight_rotation(self) -> np.ndarray:
        """(3, 3) rotation taking the nadir boresight ``(0, 0, -1)`` to the tilted one.

        Rodrigues' rotation by ``off_nadir_rad`` about the horizontal axis
        ``(sin az, -cos az, 0)``, so that the boresight leans towards the azimuth ``az``
        (the sensor stands on the other side of the aim point); the identity at nadir.
        """
        a = float(self.off_nadir_rad)
        if a == 0.0:
            return np.eye(3)
        az = float(self.off_nadir_azimuth_rad)
        k = np.array([np.sin(az), -np.cos(az), 0.0])
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)

    @property
    def mean_range_m(self) -> float:
        """Range along the boresight to level ground at the mean elevation, ``L / cos(alpha)``."""
        return self.altitude_m / np.cos(self.off_nadir_rad)

    @property
    def return_spacing_m(self) -> tuple[float, float]:
        """Ground spacing of neighbouring returns near the boresight on level ground, m:
        along the tilt ``R d / cos(alpha)`` and across it ``R d`` (``R`` the boresight range,
        ``d = f / n`` the angular step); both equal eq. 1's GSD (to first order) at nadir."""
        d = self.fov_rad / self.samples
        return (self.mean_range_m * d / np.cos(self.off_nadir_rad), self.mean_range_m * d)

    @property
    def gsd_m(self) -> float:
        """Ground sample distance of eq. 1 (0.875 m for Table 3.1)."""
        return gsd_from_fov(self.altitude_m, self.fov_rad, self.samples)

    @property
    def swath_m(self) -> float:
        """Horizontal size ``h = 2 L tan(f/2)`` of the scanned area (87.5 m)."""
        return 2.0 * self.altitude_m * np.tan(0.5 * self.fov_rad)


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One scan.

    Attributes
    ----------
    points : (N, 3) float array, m
        Measured points (terrain frame, z up) of the rays that hit.
    sensor_m : (3,) float array, m
        Sensor position.
    nadir_xy_m : (float, float)
        Ground point under the sensor (the centre of the eq. 2 grid).
    hit : (n, n) bool array
        Which rays returned (row = phi index, column = theta index).
    true_points : (N, 3) float array, m
        The true reflection points of the same rays (for evaluation).
    config : LidarConfig
    mirror_angles_rad : (N, 2) float array or None
        Nominal ``(theta, phi)`` of the rays that hit (what the points were computed with).
    ranges_m : (N,) float array or None, m
        Measured ranges of the rays that hit.
    """

    points: np.ndarray
    sensor_m: np.ndarray
    nadir_xy_m: tuple[float, float]
    hit: np.ndarray
    true_points: np.ndarray
    config: LidarConfig
    mirror_angles_rad: np.ndarray | None = None
    ranges_m: np.ndarray | None = None

    @property
    def n_missed(self) -> int:
        return int((~self.hit).sum())

    @property
    def noise(self) -> RayNoise:
        """The measurement model of ``points`` for the sampling model (``lunarhda.sampling``).

        Range and mirror-angle sigma from the config, the nominal rays and their
        derivative with respect to the mirror angles (eq. 20; the covariance is computed
        here, ``core.sampling.mirror_point_covariance``). Navigation errors
        (``position_error_m``, ``attitude_error_rad``) are systematic and not included.
        """
        if self.mirror_angles_rad is None or self.ranges_m is None:
            raise ValueError("this scan carries no ray geometry (mirror_angles_rad / ranges_m)")
        th = np.ascontiguousarray(self.mirror_angles_rad[:, 0])
        ph = np.ascontiguousarray(self.mirror_angles_rad[:, 1])
        cov = mirror_point_covariance(th, ph, np.ascontiguousarray(self.ranges_m), self.config.range_sigma_m,
                                      self.config.angle_sigma_rad)
        b = scan_directions(th, ph)
        if self.config.off_nadir_rad:
            # the scanner's frame is turned as a whole: Cov' = R Cov R^T, b' = R b
            R = self.config.boresight_rotation
            full = cov[:, [[0, 1, 2], [1, 3, 4], [2, 4, 5]]]
            full = np.einsum("ij,njk,lk->nil", R, full, R)
            cov = np.ascontiguousarray(full[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]])
            b = b @ R.T
        return RayNoise(b, self.ranges_m, self.config.range_sigma_m,
                        self.config.angle_sigma_rad, None, "scanning lidar", cov)


def scan_directions(theta_rad: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """Unit ray directions of eq. 20 (z up, pointing down) for angle arrays of one shape.

    Returns
    -------
    (..., 3) float array
    """
    tx = np.tan(theta_rad)
    ty = np.tan(phi_rad)
    b = np.stack([tx, ty, -np.ones_like(tx)], axis=-1)
    return b / np.linalg.norm(b, axis=-1, keepdims=True)


def scan_direction_jacobian(theta_rad: np.ndarray, phi_rad: np.ndarray) -> np.ndarray:
    """Derivative of the eq. 20 unit ray with respect to ``(theta, phi)``.

    With ``v = (tan theta, tan phi, -1)`` and ``b = v / |v|``:
    ``db/dtheta = (I - b b^T) (sec^2 theta, 0, 0) / |v|``, likewise for ``phi``.

    Returns
    -------
    (..., 3, 2) float array, 1/rad
    """
    th = np.asarray(theta_rad, dtype=float)
    ph = np.asarray(phi_rad, dtype=float)
    v = np.stack([np.tan(th), np.tan(ph), -np.ones_like(th)], axis=-1)
    nv = np.linalg.norm(v, axis=-1, keepdims=True)
    b = v / nv
    dv = np.zeros(th.shape + (3, 2))
    dv[..., 0, 0] = 1.0 / np.cos(th) ** 2
    dv[..., 1, 1] = 1.0 / np.cos(ph) ** 2
    proj = np.eye(3) - b[..., :, None] * b[..., None, :]
    return proj @ dv / nv[..., None]


def scan(dem: Dem, config: LidarConfig | None = None, rng=None) -> LidarScan:
    """Simulate one lidar scan of a reference DEM.

    Parameters
    ----------
    dem : Dem
        Reference terrain (the truth).
    config : LidarConfig or None (None: the defaults, ``LidarConfig()``)
    rng : Generator, int or None
        Source of the range and mirror-angle errors.

    Returns
    -------
    LidarScan
    """
    config = LidarConfig() if config is None else config
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    if not isinstance(config, LidarConfig):
        raise TypeError(f"config must be a LidarConfig, got {type(config).__name__}")
    rng = as_rng(rng)
    z = dem.z_m
    z_min, z_max, z_mean = dem.z_range_m
    if not np.isfinite(z_mean):
        raise ValueError("dem has no finite elevation")
    nadir = dem.center_m if config.nadir_xy_m is None else tuple(map(float, config.nadir_xy_m))
    R = config.boresight_rotation
    bore = R @ np.array([0.0, 0.0, -1.0])
    # the sensor stands back from the aim point along the boresight, at altitude L
    back = config.altitude_m * np.tan(config.off_nadir_rad)
    h = np.hypot(bore[0], bore[1])
    dx, dy = ((bore[0] / h, bore[1] / h) if h > 0 else (0.0, 0.0))
    sensor = np.array([nadir[0] - back * dx, nadir[1] - back * dy, z_mean + config.altitude_m])

    n = config.samples
    f = config.fov_rad
    ang = -0.5 * f + (np.arange(n) + 0.5) * f / n
    theta, phi = np.meshgrid(ang, ang)           # row = phi (y), column = theta (x)
    tilted = config.off_nadir_rad != 0.0   # at nadir the rays stay eq. 20's, bit for bit
    b_nom = scan_directions(theta, phi).reshape(-1, 3)
    if tilted:
        b_nom = b_nom @ R.T
    d_theta, d_phi = (float(v) for v in config.attitude_error_rad)
    if config.angle_sigma_rad > 0 or d_theta or d_phi:
        theta_t = theta + d_theta
        phi_t = phi + d_phi
        if config.angle_sigma_rad > 0:
            theta_t = theta_t + rng.normal(0.0, config.angle_sigma_rad, theta.shape)
            phi_t = phi_t + rng.normal(0.0, config.angle_sigma_rad, phi.shape)
        b_true = scan_directions(theta_t, phi_t).reshape(-1, 3)
        if tilted:
            b_true = b_true @ R.T
    else:
        b_true = b_nom
    sensor_true = sensor + np.asarray(config.position_error_m, dtype=float)
    origins = np.broadcast_to(sensor_true, b_true.shape)
    t = raytrace_bilinear(z, dem.origin_m[0], dem.origin_m[1], dem.cell_size_m,
                          z_min, z_max, np.ascontiguousarray(origins),
                          np.ascontiguousarray(b_true), 1e-6)
    hit = np.isfinite(t)
    rho = t[hit] + rng.normal(0.0, config.range_sigma_m, int(hit.sum())) \
        if config.range_sigma_m > 0 else t[hit]
    points = sensor + rho[:, None] * b_nom[hit]
    true_points = sensor_true + t[hit, None] * b_true[hit]
    angles = np.column_stack([theta.ravel()[hit], phi.ravel()[hit]])
    return LidarScan(points, sensor, nadir, hit.reshape(n, n), true_points, config, angles, rho)
