"""From a sensor's frame to a level terrain frame (z up along -gravity).

* ``camera_down_to_terrain``: the convention for a depth camera looking straight down:
  terrain ``(X, Y, Z) = (x, -y, -z)`` of the camera's (x right, y down, z forward).
* ``frame_from_pose``: a known sensor pose (position, roll/pitch/yaw of the body, the
  camera looking down at zero attitude).
* ``estimate_level_frame``: where the pose is unknown (a lone depth frame), the ground is
  taken to be the dominant plane of the cloud: RANSAC on a subsample (the plane with the
  most points within ``threshold_m``), an orthogonal least-squares refit on all its
  inliers, then the smallest rotation that turns its normal (towards the sensor) into +z
  and a shift that puts it at z = 0. The result says that it was estimated.
* ``level_points``: the choice between them for a ``PointCloud`` (``LEVEL_MODES``), with
  ``"auto"``, the default for camera data: look straight down (the levelling rule below).
  Whatever the mode, the dominant plane's tilt in the frame used is measured and reported,
  and a warning is raised when it exceeds the slope tolerance: a sensor assumed to look
  straight down that did not would otherwise turn the whole floor into a slope, or hide
  a real one, without a word.

The levelling rule (``"auto"``): a tilt of the dominant plane is removed only when the
input explains it, and a lone camera frame does not: a camera tilted over level ground and
a camera looking straight down at a uniform hillside see the same points. Without a pose
(``--pose``) the cloud is therefore designated as a camera looking straight down would see
it, a slope seen is a slope (the safe reading), and a dominant plane tilted beyond the slope
tolerance gets one warning saying that the tilt cannot be told from a slope and how to level
it if the camera was tilted (``--pose``, or ``--level estimate``); a ``no_safe_site`` reason
says it too (``level_report["no_safe_site_note"]``). Nothing in the scene can stand in for
the pose: a second plane parallel to the first (a table top over a floor) is a bedding step
or a slab on a hillside as well, and a PCD ``VIEWPOINT`` is a convention of the writer (the
real Kinect frame's, a half turn about x, is the straight-down convention, 44 deg from the
camera's attitude), so neither levels. A level plane beside the tilted one (a floor beside a
ramp) confirms the down-looking camera and is named in the report.

A level frame estimated from the data (``"estimate"``, the user's declaration that the
dominant plane is level) measures slopes relative to that plane: a uniformly tilted ground
looks flat in it. Only a known attitude (``--pose``) gives absolute slopes; the report says
which was used.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_points, as_rng, one_of, positive, positive_int

__all__ = ["LevelFrame", "LEVEL_MODES", "camera_down_to_terrain", "frame_from_pose", "dominant_plane",
           "estimate_level_frame", "rotation_between", "level_points"]

#: ways to bring a point cloud into a level frame (``level_points``)
LEVEL_MODES = ("auto", "none", "camera-down", "estimate")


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
        # einsum's own loop, not BLAS: a (N, 3) x (3, 3) product is memory-bound, and a
        # threaded BLAS on busy cores took 0.1-0.2 s for the 271 k-point Kinect frame (30 ms here)
        return np.einsum("ij,kj->ik", points, self.rotation) + self.offset

    def invert(self, points: np.ndarray) -> np.ndarray:
        return np.einsum("ij,jk->ik", points - self.offset, self.rotation)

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


def frame_from_pose(position_m, rpy_rad) -> LevelFrame:
    """The level frame of a camera at a known pose.

    ``position_m`` (3,) is the sensor position in the terrain frame (m) and ``rpy_rad``
    the body's roll, pitch and yaw (Z-Y-X, rad); at zero attitude the camera looks
    straight down with image right = +x (``sensors.R_BODY_CAMERA``).
    """
    from .sensors import R_BODY_CAMERA, rotation_rpy

    pos = np.asarray(position_m, dtype=float)
    rpy = np.asarray(rpy_rad, dtype=float)
    if pos.shape != (3,) or rpy.shape != (3,) or not (np.isfinite(pos).all() and np.isfinite(rpy).all()):
        raise ValueError(f"a pose needs 3 finite position and 3 finite angle values, got {position_m!r}, {rpy_rad!r}")
    R = rotation_rpy(*rpy) @ R_BODY_CAMERA
    return LevelFrame(R, pos, False, tilt_deg=float(np.degrees(np.arccos(np.clip(-R[2, 2], -1, 1)))))


def _triples(S: np.ndarray, trials: int, rng):
    """The RANSAC triples' planes: a point on each (A), its unit normal (N), and which are valid.

    The triples are drawn one by one from ``rng`` exactly as the original loop drew them
    (``_dominant_plane_reference``), so a seed gives the same planes.
    """
    idx = np.empty((trials, 3), dtype=np.int64)
    for k in range(trials):
        idx[k] = rng.choice(S.shape[0], 3, replace=False)
    a, b, c = S[idx[:, 0]], S[idx[:, 1]], S[idx[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    valid = nn >= 1e-12
    N = np.divide(n, nn[:, None], out=np.zeros_like(n), where=valid[:, None])
    return np.ascontiguousarray(a), np.ascontiguousarray(N), valid


def _refit(P: np.ndarray, best_p: np.ndarray, best_n: np.ndarray, thr: float):
    """The reference's refit: inliers of the RANSAC plane, their centroid and smallest axis."""
    inl = np.abs((P - best_p) @ best_n) < thr
    Q = P[inl]
    cen = Q.mean(axis=0)
    _, V = np.linalg.eigh(np.cov((Q - cen).T))
    return V[:, 0], cen, inl


def _refit_fast(P: np.ndarray, best_p: np.ndarray, best_n: np.ndarray, thr: float):
    """``_refit`` from one pass of moments (``core.ransac.plane_inliers``)."""
    from .core.ransac import plane_inliers

    inl, cnt, s, ss = plane_inliers(P, np.ascontiguousarray(best_p), np.ascontiguousarray(best_n), float(thr))
    m = s / cnt
    cov = (ss - cnt * np.outer(m, m)) / max(cnt - 1, 1)
    _, V = np.linalg.eigh(cov)
    return V[:, 0], best_p + m, inl


def dominant_plane(points: np.ndarray, rng=0, *, threshold_m: float = 0.01, trials: int = 300,
                   sample: int = 20000):
    """The plane holding the most points: RANSAC on a subsample, least squares on its inliers.

    ``sample`` points are drawn at random; ``trials`` random triples of them each define
    a plane, and the one with the most sample points within ``threshold_m`` wins (the
    first of equals). Its inliers among all the points get an orthogonal least-squares
    refit. The triples are scored by one parallel kernel (``core.ransac.plane_support``);
    ``_dominant_plane_reference`` is the plain loop it replaces and gives the same answer
    for the same ``rng`` (tested).

    Returns
    -------
    normal : (3,) unit float array
    centroid : (3,) float array, m
    inliers : (N,) bool array
        Points within ``threshold_m`` of the RANSAC plane.

    Examples
    --------
    >>> import numpy as np
    >>> g = np.random.default_rng(0)
    >>> P = np.column_stack([g.uniform(0, 1, 500), g.uniform(0, 1, 500), g.normal(0, 1e-3, 500)])
    >>> n, c, inl = dominant_plane(P, 0)
    >>> bool(abs(n[2]) > 0.999), bool(inl.mean() > 0.9)
    (True, True)
    """
    from .core.ransac import plane_support

    P = as_points("points", points)
    if P.shape[0] < 3:
        raise ValueError(f"need at least 3 points to find the ground plane, got {P.shape[0]}")
    thr = positive("threshold_m", threshold_m)
    rng = as_rng(rng)
    positive_int("trials", trials, 1)
    S = np.ascontiguousarray(P[rng.choice(P.shape[0], size=min(sample, P.shape[0]), replace=False)])
    A, N, valid = _triples(S, trials, rng)
    if not valid.any():
        raise ValueError("no plane found: the points are collinear")
    k = int(np.argmax(plane_support(S, A, N, valid, float(thr))))   # the first of equals
    return _refit_fast(np.ascontiguousarray(P), A[k], N[k], thr)


def _dominant_plane_reference(points: np.ndarray, rng=0, *, threshold_m: float = 0.01,
                              trials: int = 300, sample: int = 20000):
    """``dominant_plane`` as a plain loop over the triples (the slow reference for the tests)."""
    P = as_points("points", points)
    if P.shape[0] < 3:
        raise ValueError(f"need at least 3 points to find the ground plane, got {P.shape[0]}")
    thr = positive("threshold_m", threshold_m)
    rng = as_rng(rng)
    S = P[rng.choice(P.shape[0], size=min(sample, P.shape[0]), replace=False)]
    best, best_n, best_p = -1, None, None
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
    return _refit(P, best_p, best_n, thr)


def estimate_level_frame(points: np.ndarray, rng=0, *, threshold_m: float = 0.01,
                         trials: int = 300, sample: int = 20000,
                         sensor_m: np.ndarray | None = None, up: np.ndarray | None = None) -> LevelFrame:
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
    up : (3,) or None
        Turn the normal towards this direction instead (a terrain-frame cloud: +z),
        which does not depend on where the frame's origin lies.
    """
    n, cen, inl = dominant_plane(points, rng, threshold_m=threshold_m, trials=trials, sample=sample)
    if up is not None:
        if np.dot(n, np.asarray(up, float)) < 0:
            n = -n
    else:
        eye = np.zeros(3) if sensor_m is None else np.asarray(sensor_m, float)
        if np.dot(eye - cen, n) < 0:
            n = -n
    R = rotation_between(n, [0.0, 0.0, 1.0])
    offset = np.zeros(3)  # keep x, y of the sensor frame's origin; only level and drop to z = 0
    offset[2] = -(R @ cen)[2]
    tilt = float(np.degrees(np.arccos(np.clip(np.dot(R @ np.array([0.0, 0.0, 1.0]), [0, 0, -1.0]), -1, 1))))
    return LevelFrame(R, offset, True, float(inl.mean()), tilt)


#: ``--level auto`` keeps a down-looking camera when a level plane holds this share of the points
AUTO_LEVEL_PLANE_FRACTION = 0.2


def _level_plane_fraction(level: np.ndarray, dominant: np.ndarray, tol: float, threshold_m: float, rng) -> float:
    """Share of all points on the largest plane within ``tol`` of level, off the dominant one."""
    rest = level[~dominant]
    if rest.shape[0] < 3 or rest.shape[0] < AUTO_LEVEL_PLANE_FRACTION * level.shape[0]:
        return 0.0
    try:
        n, _, inl = dominant_plane(rest, rng, threshold_m=threshold_m)
    except ValueError:
        return 0.0
    if np.arccos(min(1.0, abs(n[2]))) > tol:
        return 0.0
    return float(inl.sum()) / level.shape[0]


def level_points(cloud, mode: str = "auto", *, pose=None, slope_tolerance_rad: float = float(np.deg2rad(5.0)),
                 threshold_m: float = 0.01, rng=0):
    """Bring a ``PointCloud`` into a level frame, and say how.

    Parameters
    ----------
    cloud : lunarhda.io.PointCloud
        ``frame="camera"`` (PCD, depth images, bags) or ``"terrain"``.
    mode : {"auto", "none", "camera-down", "estimate"}
        See the module docstring. For terrain-frame clouds ``"auto"`` means ``"none"``;
        ``"camera-down"`` applies to camera data only.
    pose : (position_m (3,), rpy_rad (3,)) or None
        A known sensor pose (camera data only); it replaces ``mode``.
    slope_tolerance_rad : float
        The hazard slope tolerance: any frame whose dominant plane is tilted more than
        this gets a warning (under ``"auto"``, the levelling rule's: the tilt is kept as a
        slope, see the module docstring).
    threshold_m : float
        Inlier distance of the dominant-plane fit.
    rng : Generator, int or None
        Seeds the RANSAC of the dominant plane.

    Returns
    -------
    PointCloud
        ``frame="level"`` for camera data (``level`` holds the transform), else the terrain
        cloud; ``level_report`` holds ``mode``, ``frame`` (what was used, in words),
        ``dominant_plane_tilt_deg`` (in the frame used), ``dominant_plane_fraction``,
        ``no_safe_site_note`` (``"auto"`` keeping a tilt as a slope: what a ``no_safe_site``
        reason adds, else None) and ``warnings`` (a list of one-line strings).
    """
    one_of("level mode", mode, LEVEL_MODES)
    tol = positive("slope_tolerance_rad", slope_tolerance_rad)
    rng = as_rng(rng)
    pts = cloud.points_m()
    camera = cloud.frame == "camera"
    warnings = []
    note = None         # what a no_safe_site reason adds (the levelling rule: a tilt kept as a slope)
    if pose is not None:
        if not camera:
            raise ValueError(f"a sensor pose applies to camera data (PCD, depth images, bags), not to "
                             f"{cloud.frame}-frame points from {cloud.source.get('path', 'the input')}")
        if mode not in ("auto", "camera-down"):
            raise ValueError(f"a sensor pose gives the frame; it cannot be combined with level mode {mode!r}")
        frame = frame_from_pose(*pose)
        words, short = "given sensor pose (camera looking down at zero attitude)", "the given pose"
    elif not camera:
        if mode == "camera-down":
            raise ValueError(f"level mode 'camera-down' applies to camera data (PCD, depth images, bags), "
                             f"not to terrain-frame points from {cloud.source.get('path', 'the input')}")
        if mode == "estimate" and cloud.crs is not None:
            raise ValueError(f"{cloud.source.get('path', 'the input')} is georeferenced ({cloud.crs.name}): its z is "
                             "up by definition, and levelling it would rotate it out of its CRS; leave --level out")
        frame = (estimate_level_frame(pts, rng, threshold_m=threshold_m, up=(0.0, 0.0, 1.0))
                 if mode == "estimate" else None)
        words = ("level frame estimated from the dominant ground plane" if frame is not None
                 else "terrain (the input's own frame, z up)")
        short = "estimated level frame" if frame is not None else "the input's own frame"
    elif mode == "none":
        frame, words, short = None, "camera frame taken as it is (--level none)", "the camera frame"
    elif mode == "estimate":
        frame = estimate_level_frame(pts, rng, threshold_m=threshold_m)
        words, short = "level frame estimated from the dominant ground plane", "estimated level frame"
    else:
        frame = camera_down_to_terrain()
        words, short = "camera looking straight down: (x, -y, -z)", "camera looking straight down"
    if camera and mode != "none" and pts.shape[0]:
        behind = float(np.mean(pts[:, 2] <= 0.0))
        if behind > 0.5:
            raise ValueError(f"{100 * behind:.0f} % of the points from {cloud.source.get('path', 'the input')} lie "
                             "at or behind the camera (z <= 0, with z forward): they are not in a camera frame; "
                             "if they are map coordinates, pass --level none")
    level = frame.apply(pts) if frame is not None else pts
    try:
        n, _, inl = dominant_plane(level, rng, threshold_m=threshold_m)
        tilt = float(np.arccos(min(1.0, abs(n[2]))))
        frac = float(inl.mean())
    except ValueError:
        n, inl, tilt, frac = None, None, float("nan"), 0.0
    if camera and pose is None and mode == "auto" and tilt > tol:
        # A camera looking straight down at sloped ground sees a tilted dominant plane
        # too: only when no level plane of some size remains (a down-looking camera's
        # floor) is the camera taken to be tilted.
        level_frac = _level_plane_fraction(level, inl, tol, threshold_m, rng)
        if level_frac >= AUTO_LEVEL_PLANE_FRACTION:
            words = (f"camera looking straight down: (x, -y, -z) (--level auto: a level plane holds "
                     f"{100 * level_frac:.0f} % of the points)")
            warnings.append(f"--level auto: looking straight down, the dominant plane ({100 * frac:.0f} % of the "
                            f"points) is tilted {np.degrees(tilt):.1f} deg, but a level plane holds "
                            f"{100 * level_frac:.0f} %: the camera is taken to look straight down and the "
                            "tilted plane to be sloped ground; pass --pose (or --level estimate) if the "
                            "camera was tilted")
        else:
            note = (f"the ground plane is tilted {np.degrees(tilt):.1f} deg in the camera frame, and without a "
                    "pose that tilt cannot be told from a slope, so --level auto kept it as one: if the camera "
                    "was tilted over level ground, pass --pose x,y,z,roll,pitch,yaw (or --level estimate)")
            words = (f"camera looking straight down: (x, -y, -z) (--level auto: the dominant plane, tilted "
                     f"{np.degrees(tilt):.1f} deg, is kept as a slope: without a pose a tilt cannot be told "
                     "from a slope)")
            warnings.append(f"--level auto: the dominant plane ({100 * frac:.0f} % of the points) is tilted "
                            f"{np.degrees(tilt):.1f} deg in the camera frame, beyond the {np.degrees(tol):g} deg "
                            "slope tolerance, and without a pose the tilt cannot be told from a slope: it is "
                            "designated as a slope seen by a camera looking straight down; if the camera was "
                            "tilted over level ground, pass --pose x,y,z,roll,pitch,yaw (or --level estimate "
                            "to level on that plane)")
    elif tilt > tol and (camera or cloud.crs is None):
        hint = ("pass --pose, or --level estimate" if camera else
                "check that z is up, or pass --level estimate")
        warnings.append(f"the dominant plane ({100 * frac:.0f} % of the points) is tilted {np.degrees(tilt):.1f} deg "
                        f"in the frame used ({short}), beyond the {np.degrees(tol):g} deg slope "
                        f"tolerance: if that plane is level ground, the frame is wrong ({hint})")
    if frame is not None and frame.estimated:
        removed = float(np.arccos(min(1.0, abs(frame.rotation[2, 2]))))  # the plane's tilt before levelling
        if removed > tol:
            warnings.append(f"--level estimate levelled the cloud on its dominant plane, tilted "
                            f"{np.degrees(removed):.1f} deg in the {'camera' if camera else 'input'} frame and "
                            "declared level: slopes are measured relative to that plane, so ground that is "
                            "sloped as a whole looks flat; "
                            + ("pass --pose for absolute slopes" if camera else
                               "leave --level out for the input's own slopes"))
    report = {"mode": mode if pose is None else "pose", "frame": words,
              "estimated": bool(frame is not None and frame.estimated),
              "dominant_plane_tilt_deg": None if not np.isfinite(tilt) else float(np.degrees(tilt)),
              "dominant_plane_fraction": frac, "no_safe_site_note": note, "warnings": warnings}
    if frame is None:
        return cloud.with_points(cloud.points, level_report=report)
    return cloud.with_points(level, frame="level", crs=None, unit_m=1.0, z_unit_m=1.0, level=frame,
                             level_report=report)
