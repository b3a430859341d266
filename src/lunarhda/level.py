"""From a sensor's frame to a level terrain frame (z up along -gravity).

* ``camera_down_to_terrain``: the default convention for depth cameras, looking straight
  down: terrain ``(X, Y, Z) = (x, -y, -z)`` of the camera's (x right, y down, z forward).
* ``estimate_level_frame``: where the pose is unknown (a lone depth frame), the ground is
  taken to be the dominant plane of the cloud: RANSAC on a subsample (the plane with the
  most points within ``threshold_m``), an orthogonal least-squares refit on all its
  inliers, then the smallest rotation that turns its normal (towards the sensor) into +z
  and a shift that puts it at z = 0. The result says that it was estimated.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_points, as_rng, positive, positive_int

__all__ = ["LevelFrame", "camera_down_to_terrain", "estimate_level_frame", "rotation_between"]


@dataclass(frozen=True, eq=False)
class LevelFrame:
    """``p_level = rotation @ p_sensor + offset``.

    Attributes
    ----------
    rotation : (3, 3) float array
    offset : (3,) float array, m
    estimated : bool
        True when fitted from the data rather than given.
    ground_inlier_fraction : float
        Share of the points on the ground plane (estimated frames only).
    tilt_deg : float
        Angle between the sensor's z axis and the level frame's -z (how far from
        looking straight down the sensor was).
    """

    rotation: np.ndarray
    offset: np.ndarray
    estimated: bool
    ground_inlier_fraction: float = float("nan")
    tilt_deg: float = float("nan")

    def apply(self, points: np.ndarray) -> np.ndarray:
        return points @ self.rotation.T + self.offset

    def invert(self, points: np.ndarray) -> np.ndarray:
        return (points - self.offset) @ self.rotation

    def to_record(self) -> dict:
        def num(v):
            return None if not np.isfinite(v) else float(v)

        return {"estimated": self.estimated, "rotation": self.rotation.tolist(),
                "offset_m": self.offset.tolist(),
                "ground_inlier_fraction": num(self.ground_inlier_fraction),
                "tilt_deg": num(self.tilt_deg)}


_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def camera_down_to_terrain() -> LevelFrame:
    """The default frame of a camera looking straight down (see the module doc)."""
    return LevelFrame(_DOWN.copy(), np.zeros(3), False, tilt_deg=0.0)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:  # opposite: turn by pi about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def estimate_level_frame(points: np.ndarray, rng=0, *, threshold_m: float = 0.01,
                         trials: int = 300, sample: int = 20000,
                         sensor_m: np.ndarray | None = None) -> LevelFrame:
    """Fit the dominant (ground) plane and level it (see the module doc).

    Parameters
    ----------
    points : (N, 3) float array, m (finite)
    rng : Generator, int or None
    threshold_m : float
        Inlier distance to the plane.
    trials : int
        RANSAC triples.
    sample : int
        Points scored per trial (a random subsample).
    sensor_m : (3,) or None
        Sensor position in the points' frame (default the origin); the normal is turned
        to face it so that "up" is towards the sensor.
    """
    P = as_points("points", points)
    if P.shape[0] < 3:
        raise ValueError(f"need at least 3 points to find the ground plane, got {P.shape[0]}")
    thr = positive("threshold_m", threshold_m)
    rng = as_rng(rng)
    positive_int("trials", trials, 1)
    S = P[rng.choice(P.shape[0], size=min(sample, P.shape[0]), replace=False)]
    best, best_n = -1, None
    for _ in range(trials):
        a, b, c = S[rng.choice(S.shape[0], 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-12:
            continue
        n /= nn
        cnt = int((np.abs((S - a) @ n) < thr).sum())
        if cnt > best:
            best, best_n, best_p = cnt, n, a
    if best_n is None:
        raise ValueError("no plane found: the points are collinear")
    inl = np.abs((P - best_p) @ best_n) < thr
    Q = P[inl]
    cen = Q.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((Q - cen).T))
    n = V[:, 0]
    eye = np.zeros(3) if sensor_m is None else np.asarray(sensor_m, float)
    if np.dot(eye - cen, n) < 0:
        n = -n
    R = rotation_between(n, [0.0, 0.0, 1.0])
    offset = -R @ cen
    offset[:2] = 0.0  # keep x, y of the sensor frame's origin; only level and drop to z = 0
    offset[2] = -(R @ cen)[2]
    tilt = float(np.degrees(np.arccos(np.clip(np.dot(R @ np.array([0.0, 0.0, 1.0]), [0, 0, -1.0]), -1, 1))))
    return LevelFrame(R, offset, True, float(inl.mean()), tilt)
