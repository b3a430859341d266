"""A second, independent lidar model: a rosette scanner with a beam footprint and range walk.

``lunarhda.lidar`` samples the terrain at points on a regular lattice of mirror angles
(thesis eq. 19-20), and P(safe) and the margins were first calibrated on it, where the
sampling is known exactly. Real scanners differ, and an estimator that is only right on
the model it was built on is not right. This module simulates one that differs the way
real ones do, so that the point-cloud path (``pipeline.run_hda_points`` on a plain
``.npy``) can be validated on data that our estimators have never seen:

* **Scan pattern: a rosette** (two counter-rotating Risley prisms, as in MEMS-free
  solid-state lidars): the beam direction in the sensor's angular plane is::

      (u, v) = (A / 2) [cos(w1 t) + cos(w2 t), sin(w1 t) - sin(w2 t)],   A = fov / 2

  sampled at ``n_beams`` equal time steps. The pattern is a set of petals through the
  centre: denser at the centre and at the rim than between, and with no lattice phase
  to the grid (``lunarhda.detection`` assumes a lattice).
* **Beam footprint.** Each beam is a cone of full divergence ``divergence_rad``; the
  return is formed over ``footprint_rays`` sub-rays spread over it (a Gaussian beam
  profile, the ``1/e^2`` radius at the cone's edge): ``return_mode="first"`` takes the
  nearest surface in the cone (a leading-edge detector; a rock anywhere in the beam
  lifts the point), ``"mean"`` the energy-weighted mean range (a waveform centroid; it
  smooths sub-footprint relief). Either way the point is not a sample of the surface at
  one position.
* **Range walk.** A leading-edge timing discriminator fires later on a stretched,
  weaker pulse: the range gains ``range_walk * spread`` with ``spread`` the
  energy-weighted standard deviation of the sub-ray ranges (the pulse's stretch on a
  slope or a rock edge). It is a bias, not noise: it pushes points on oblique and steep
  ground down along the ray, and no height sigma of ``lunarhda.sampling`` models it.
* Range noise (Gaussian, per return) and pointing noise (Gaussian jitter of each beam's
  true direction, per axis), as ``lidar``; the points are computed from the *nominal*
  direction and the measured range, as the lander would.

The sensor looks at ``nadir_xy_m`` (default: the DEM's centre) from ``altitude_m`` above
the DEM's mean elevation, the boresight turned ``off_nadir_rad`` towards
``off_nadir_azimuth_rad`` as in ``lidar``. Defaults: the Table 3.1 mean density (10 000
rays over a 10 deg square: ``n_beams`` 7 854 over a 10 deg disc), 0.5 mrad divergence
(a 0.25 m footprint at 500 m), mean return, range walk 0.5.

Examples
--------
>>> import lunarhda as hda
>>> from lunarhda.beamlidar import BeamLidarConfig, beam_scan
>>> dem = hda.table31_scenario(rng=0, cell_size_m=0.2).dem
>>> sc = beam_scan(dem, BeamLidarConfig(n_beams=2000), rng=1)
>>> sc.points.shape[1], sc.points.shape[0] > 1900
(3, True)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import as_rng, in_range, non_negative, one_of, positive, positive_int
from .core.raytrace import raytrace_bilinear
from .lidar import LidarConfig
from .terrain import Dem

__all__ = ["BeamLidarConfig", "BeamScan", "beam_scan", "RETURN_MODES"]

RETURN_MODES = ("first", "mean")
#: the two prisms' angular rates (rad per unit time); their ratio is irrational so that
#: the petals do not retrace each other
_W1, _W2 = 1.0, -(1.0 + math.sqrt(5.0)) * 7.0


@dataclass(frozen=True)
class BeamLidarConfig:
    """The rosette beam scanner (module docstring).

    Parameters
    ----------
    altitude_m : float, m
        Height of the sensor above the DEM's mean elevation (500).
    fov_rad : float, rad
        Full angular diameter of the rosette (10 deg).
    n_beams : int
        Returns per scan (7 854: Table 3.1's density over the disc).
    divergence_rad : float, rad
        Full divergence of a beam (0.5 mrad; 0 = a point sample).
    footprint_rays : int
        Sub-rays per beam (1 = the centre ray only; else a centre ray and rings of 6, 12,
        ... : 7 or 19 are usual).
    return_mode : {"first", "mean"}
    range_walk : float
        Range bias per metre of pulse stretch (dimensionless, >= 0).
    range_sigma_m : float, m
        Range noise, 1 sigma (0.02).
    angle_sigma_rad : float, rad
        Pointing noise per axis, 1 sigma (0.0075 deg).
    nadir_xy_m : (float, float) or None
        Where the boresight meets the ground; None = the DEM's centre.
    off_nadir_rad, off_nadir_azimuth_rad : float, rad
        Boresight tilt from nadir and its direction, as ``LidarConfig``.
    """

    altitude_m: float = 500.0
    fov_rad: float = math.radians(10.0)
    n_beams: int = 7854
    divergence_rad: float = 5e-4
    footprint_rays: int = 19
    return_mode: str = "mean"
    range_walk: float = 0.5
    range_sigma_m: float = 0.02
    angle_sigma_rad: float = math.radians(0.0075)
    nadir_xy_m: tuple[float, float] | None = None
    off_nadir_rad: float = 0.0
    off_nadir_azimuth_rad: float = 0.0

    def __post_init__(self):
        positive("altitude_m", self.altitude_m)
        in_range("fov_rad", self.fov_rad, 0.0, math.radians(90.0), lo_open=True)
        positive_int("n_beams", self.n_beams, 16)
        in_range("divergence_rad", self.divergence_rad, 0.0, 0.05)
        positive_int("footprint_rays", self.footprint_rays, 1)
        one_of("return_mode", self.return_mode, RETURN_MODES)
        non_negative("range_walk", self.range_walk)
        non_negative("range_sigma_m", self.range_sigma_m)
        non_negative("angle_sigma_rad", self.angle_sigma_rad)
        in_range("off_nadir_rad", self.off_nadir_rad, 0.0, math.radians(60.0), hi_open=True)
        if not math.isfinite(self.off_nadir_azimuth_rad):
            raise ValueError(f"off_nadir_azimuth_rad must be finite, got {self.off_nadir_azimuth_rad!r}")
        if self.nadir_xy_m is not None:
            x, y = (float(v) for v in self.nadir_xy_m)
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError(f"nadir_xy_m must be finite, got {self.nadir_xy_m!r}")

    @property
    def boresight_rotation(self) -> np.ndarray:
        """(3, 3) rotation of the nadir boresight to the tilted one (``LidarConfig``'s rule)."""
        return LidarConfig(off_nadir_rad=self.off_nadir_rad,
                           off_nadir_azimuth_rad=self.off_nadir_azimuth_rad).boresight_rotation

    @property
    def footprint_m(self) -> float:
        """Beam footprint diameter on level ground at nadir, m."""
        return 2.0 * self.altitude_m * math.tan(0.5 * self.divergence_rad)


@dataclass(frozen=True, eq=False)
class BeamScan:
    """One rosette scan.

    Attributes
    ----------
    points : (N, 3) float array, m
        Measured points (terrain frame, z up) of the beams that returned.
    sensor_m : (3,) float array, m
        Sensor position (what ``--sensor-position`` would be).
    nadir_xy_m : (float, float)
    directions : (N, 3) float array
        Nominal unit beam directions of the returns.
    ranges_m : (N,) float array, m
        Measured ranges (noise and range walk included).
    true_points : (N, 3) float array, m
        The centre ray's true surface point of each beam (for evaluation).
    n_missed : int
    config : BeamLidarConfig
    """

    points: np.ndarray
    sensor_m: np.ndarray
    nadir_xy_m: tuple[float, float]
    directions: np.ndarray
    ranges_m: np.ndarray
    true_points: np.ndarray
    n_missed: int
    config: BeamLidarConfig


def rosette_angles(n_beams: int, fov_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Angular beam positions ``(u, v)`` (rad, (n_beams,) each) of the rosette pattern."""
    n = positive_int("n_beams", n_beams, 1)
    A = 0.5 * positive("fov_rad", fov_rad)
    # one period of the slower prism, sampled at equal steps (half a step off zero so that
    # no two beams coincide at the centre)
    t = (np.arange(n) + 0.5) * (2.0 * math.pi * 11.0 / n)
    u = 0.5 * A * (np.cos(_W1 * t) + np.cos(_W2 * t))
    v = 0.5 * A * (np.sin(_W1 * t) - np.sin(_W2 * t))
    return u, v


def _sub_rays(n: int, half_angle: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets (rad) and Gaussian weights of ``n`` sub-rays over a cone of ``half_angle``.

    A centre ray, then rings of 6, 12, ... rays at equal radial steps; the weights are a
    Gaussian beam whose 1/e^2 radius is the cone's edge.
    """
    du, dv, r = [0.0], [0.0], [0.0]
    ring = 1
    while len(du) < n:
        k = min(6 * ring, n - len(du))
        a = (np.arange(k) + 0.5 * (ring % 2)) * 2.0 * math.pi / k
        du += list(ring * np.cos(a))
        dv += list(ring * np.sin(a))
        r += [ring] * k
        ring += 1
    rings = max(1, ring - 1)
    scale = half_angle / rings if n > 1 else 0.0
    du, dv, r = (np.asarray(x, dtype=float) * scale for x in (du, dv, r))
    w = np.exp(-2.0 * (r / half_angle) ** 2) if half_angle > 0 and n > 1 else np.ones(len(r))
    return du, dv, w / w.sum()


def _directions(u: np.ndarray, v: np.ndarray, R: np.ndarray | None) -> np.ndarray:
    b = np.stack([np.tan(u), np.tan(v), -np.ones_like(u)], axis=-1)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    return b if R is None else b @ R.T


def beam_scan(dem: Dem, config: BeamLidarConfig | None = None, rng=None) -> BeamScan:
    """Simulate one rosette scan of a reference DEM (module docstring).

    Parameters
    ----------
    dem : Dem
        The truth.
    config : BeamLidarConfig or None (None: the defaults, ``BeamLidarConfig()``)
    rng : Generator, int or None
        Source of the range and pointing noise.

    Returns
    -------
    BeamScan
    """
    config = BeamLidarConfig() if config is None else config
    if not isinstance(dem, Dem):
        raise TypeError(f"dem must be a lunarhda Dem, got {type(dem).__name__}")
    if not isinstance(config, BeamLidarConfig):
        raise TypeError(f"config must be a BeamLidarConfig, got {type(config).__name__}")
    rng = as_rng(rng)
    z_min, z_max, z_mean = dem.z_range_m
    if not math.isfinite(z_mean):
        raise ValueError("dem has no finite elevation")
    nadir = dem.center_m if config.nadir_xy_m is None else tuple(map(float, config.nadir_xy_m))
    R = config.boresight_rotation if config.off_nadir_rad else None
    bore = (R @ np.array([0.0, 0.0, -1.0])) if R is not None else np.array([0.0, 0.0, -1.0])
    back = config.altitude_m * math.tan(config.off_nadir_rad)
    h = math.hypot(bore[0], bore[1])
    dx, dy = (bore[0] / h, bore[1] / h) if h > 0 else (0.0, 0.0)
    sensor = np.array([nadir[0] - back * dx, nadir[1] - back * dy, z_mean + config.altitude_m])

    u, v = rosette_angles(config.n_beams, config.fov_rad)
    n = u.size
    b_nom = _directions(u, v, R)
    # the true beam axis: pointing noise per axis
    if config.angle_sigma_rad > 0:
        ut = u + rng.normal(0.0, config.angle_sigma_rad, n)
        vt = v + rng.normal(0.0, config.angle_sigma_rad, n)
    else:
        ut, vt = u, v
    du, dv, w = _sub_rays(config.footprint_rays, 0.5 * config.divergence_rad)
    m = du.size
    dirs = _directions((ut[:, None] + du[None, :]).ravel(), (vt[:, None] + dv[None, :]).ravel(), R)
    origins = np.broadcast_to(sensor, dirs.shape)
    t = raytrace_bilinear(dem.z_m, dem.origin_m[0], dem.origin_m[1], dem.cell_size_m, z_min, z_max,
                          np.ascontiguousarray(origins), np.ascontiguousarray(dirs), 1e-6).reshape(n, m)
    hit_sub = np.isfinite(t)
    # a beam returns when most of its energy comes back from the surface
    energy = np.where(hit_sub, w[None, :], 0.0).sum(axis=1)
    hit = energy >= 0.5
    tt = np.where(hit_sub, t, 0.0)[hit]
    ww = np.where(hit_sub, w[None, :], 0.0)[hit]
    ww /= ww.sum(axis=1, keepdims=True)
    mean = (ww * tt).sum(axis=1)
    spread = np.sqrt(np.maximum((ww * (tt - mean[:, None]) ** 2).sum(axis=1), 0.0))
    if config.return_mode == "first":
        rho = np.where(hit_sub[hit], t[hit], np.inf).min(axis=1)
    else:
        rho = mean
    rho = rho + config.range_walk * spread
    if config.range_sigma_m > 0:
        rho = rho + rng.normal(0.0, config.range_sigma_m, rho.size)
    points = sensor + rho[:, None] * b_nom[hit]
    centre_t = np.where(hit_sub[hit, 0], t[hit, 0], mean)
    true_pts = sensor + centre_t[:, None] * dirs.reshape(n, m, 3)[hit, 0]
    return BeamScan(points, sensor, nadir, b_nom[hit], rho, true_pts, int((~hit).sum()), config)
