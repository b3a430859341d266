"""Frames one at a time: the fused map, P(safe) and the target after each frame.

``FrameStream`` is the drone / robotics entry point. Each frame (an (N, 3) cloud in the
sensor frame with an optional pose, a camera-frame ``PointCloud`` from ``lunarhda.read``,
or a ``sensor_msgs/PointCloud2`` message) is brought
into the level frame (``lunarhda.level``), splatted into one ``fusion.DemAccumulator``
(thesis eq. 3-4 kept across frames: the fused DEM is the weighted mean of every return
that reached a node), and the pipeline (``run_hda``: planes, hazards, P(safe),
designation) runs on the fused DEM. ``add`` returns a ``StreamFrame`` with that result
and the frame's timings.

The grid is fixed by the first frame (its level-frame bounding box grown by ``pad_m``,
at ``config.gsd_m`` or the first frame's mean point spacing) unless ``origin_m`` and
``shape`` are given; returns off the grid are not used (``StreamFrame.n_used``).
Levelling: a frame with a ``pose`` is placed by it; a frame without one takes the level
frame of the first frame (``level_points`` on it: ``level="auto"``, the default, is
designate's levelling rule: a camera looking straight down, a tilted dominant plane kept
as a slope with a warning; ``"estimate"``: its dominant plane declared level, with a
warning when that removes a tilt beyond the slope tolerance; ``"camera-down"``; ``"none"``:
points already in a terrain frame, z up), or of the stream's fixed ``pose``: a sensor
without a pose is taken as static. Poses are ``(position_m, rpy_rad)``: metres and
radians (the command line's ``--pose`` takes degrees and converts). The levelling report's
warnings are every frame's result warnings (``result.warnings``, ``LunarhdaWarning``).

Frames are numbered from 1 (``StreamFrame.number``; every frame given to ``add``
counts, refused ones too), in messages and in ``result.json``. A frame with fewer than
``MIN_POINTS`` finite returns raises ``FrameSkipped`` (a ``ValueError``) and leaves the
stream as it was, so the next frame can be added (``lunarhda stream`` records it as
``status: "skipped"`` with its reason and goes on).

Each frame is splatted with its noise model (``add(..., noise=...)``; by default the
returns' own scatter, ``EmpiricalNoise``, as ``run_hda_points`` does), so the height
sigma of the fused DEM is the fused mean's (``DemAccumulator.sampling``); a frame whose
noise cannot be estimated makes it the pipeline's estimate from the fused DEM.

With ``registration="auto"`` (the default, as in the descent) each frame after the first
is registered to the fused map before it is fused (``lunarhda.registration``: shift, yaw,
height offset and tilt on the overlap), so a drifting pose does not smear the map; where
the registration refuses (too little overlap, featureless ground) the frame keeps its
pose and ``StreamFrame.registration`` says why. ``"none"`` fuses every frame as placed.
The
unresolved-rock model plants its rocks among the returns of every frame, so the stream
keeps their (x, y): 16 bytes a return (4.3 MB a full Kinect frame). With one frame the
answer is ``run_hda_points`` on the same grid; frames fused give the regrid of all their
points. Every random draw comes from one Generator seeded once
(``rng``), so a stream is reproducible.

Examples
--------
>>> import lunarhda as hda
>>> fs = hda.FrameStream(hda.HdaConfig(gsd_m=0.02), rng=0)                     # doctest: +SKIP
>>> for points in frames:                                                       # doctest: +SKIP
...     f = fs.add(points)
...     print(f.number, f.designation.status, f.target, f.timings_ms["total"])
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ._validate import as_rng, one_of
from .fusion import DemAccumulator
from .registration import REGISTRATION_MODES, Registration, height_image, register_dems
from .log import stage, warn_result
from .pipeline import MIN_POINTS, HdaConfig, HdaResult, run_fused
from .regrid import estimate_gsd
from .sampling import EmpiricalNoise, relief_map
from .terrain import Dem

__all__ = ["FrameStream", "StreamFrame", "FrameSkipped", "STREAM_LEVELS"]

#: how a frame without a pose reaches the level frame (module docstring; ``level.LEVEL_MODES``)
STREAM_LEVELS = ("auto", "estimate", "camera-down", "none")


def _radians(pose):
    """``pose`` as given, refused when an angle exceeds 2 pi (degrees passed for radians)."""
    rpy = np.asarray(pose[1], dtype=float)
    if rpy.shape == (3,) and np.isfinite(rpy).all() and np.abs(rpy).max() > 2 * np.pi:
        raise ValueError(f"pose angles are radians (roll, pitch, yaw), got {tuple(float(v) for v in rpy)}: "
                         "beyond 2 pi, so likely degrees; pass numpy.deg2rad(...) of them")
    return pose


class FrameSkipped(ValueError):
    """A frame with too few finite returns: not fused, the stream unchanged.

    Attributes
    ----------
    number : int
        The frame's number (1-based).
    n_points : int
        Its finite returns.
    reason : str
        Why it was skipped, in words.
    """

    def __init__(self, number: int, n_points: int, reason: str):
        super().__init__(f"frame {number} {reason}")
        self.number, self.n_points, self.reason = number, n_points, reason


@dataclass(frozen=True)
class StreamFrame:
    """One frame's answer: the pipeline on the map fused from every frame up to this one.

    Attributes
    ----------
    number : int
        The frame's number, from 1 (every frame given to ``add`` counts, skipped ones too).
    n_points : int
        Finite returns of the frame.
    n_used : int
        Of those, the ones that fell on the grid.
    timestamp_ns : int or None
    result : HdaResult
        The fused DEM's maps, ``p_safe`` and designation.
    timings_ms : dict
        ``level``, ``register``, ``fuse``, ``hda`` and ``total`` (ms, wall time of this frame).
    registration : Registration or None
        The frame's correction to the fused map (None: the first frame, or
        ``registration="none"``).
    """

    number: int
    n_points: int
    n_used: int
    timestamp_ns: int | None
    result: HdaResult
    timings_ms: dict
    registration: Registration | None = None

    @property
    def dem(self):
        """The fused DEM (NaN where no frame has a return)."""
        return self.result.dem

    @property
    def p_safe(self):
        """P(safe) of the fused map, or None where it could not be computed."""
        return self.result.p_safe

    @property
    def designation(self):
        return self.result.designation

    @property
    def target(self) -> tuple[float, float, float] | None:
        """The target (x, y, z) in the level frame, m, or None (no safe site)."""
        d = self.result.designation
        return (float(d.x_m), float(d.y_m), float(d.z_m)) if d.ok else None

    def to_record(self) -> dict:
        """The frame's entry in ``result.json`` (``frames``)."""
        d = self.result.designation
        known = np.isfinite(self.dem.z_m)
        rec = {"frame": self.number, "timestamp_ns": self.timestamp_ns, "points": self.n_points,
               "points_used": self.n_used, "known_fraction": float(known.mean()), "status": d.status,
               "target": None, "cost": None, "p_safe": None, "warnings": list(self.result.warnings),
               "registration": None if self.registration is None else self.registration.to_record(),
               "timings_ms": {k: round(float(v), 3) for k, v in self.timings_ms.items()}}
        if d.ok:
            rec["target"] = {"x": float(d.x_m), "y": float(d.y_m), "z": float(d.z_m)}
            rec["cost"] = float(d.cost)
            if self.p_safe is not None:
                rec["p_safe"] = float(self.p_safe[d.row, d.col])
        return rec


class FrameStream:
    """Frames in, fused map, P(safe) and target out, after every frame (module docstring).

    Mutable by design (it holds the accumulator); not thread-safe.

    Parameters
    ----------
    config : HdaConfig or None
        The pipeline's configuration (None: ``HdaConfig()``); ``gsd_m`` is the grid's
        cell size (None: the first frame's mean point spacing).
    level : {"auto", "estimate", "camera-down", "none"}
        How a frame without a pose reaches the level frame (module docstring); "auto"
        (default) is designate's levelling rule.
    pose : (position_m (3,), rpy_rad (3,)) or None
        A fixed sensor pose for every frame without its own (m; roll, pitch, yaw in
        radians, Z-Y-X, ``level.frame_from_pose``); with ``level`` "auto" or "camera-down".
    origin_m, shape : optional
        A fixed grid (level frame, m); default: the first frame's.
    pad_m : float
        Margin around the first frame's bounding box, m (default grid only).
    rng : Generator, int or None
        Seeds every draw of the stream (levelling RANSAC, LMedS triples).
    registration : {"auto", "none"}
        Register each frame after the first to the fused map before fusing it (module
        docstring).
    """

    def __init__(self, config: HdaConfig | None = None, *, level="auto", pose=None, origin_m=None, shape=None,
                 pad_m=0.0, rng=None, registration="auto"):
        self.config = HdaConfig() if config is None else config
        if not isinstance(self.config, HdaConfig):
            raise TypeError(f"config must be an HdaConfig, got {type(self.config).__name__}")
        self.level = one_of("level", level, STREAM_LEVELS)
        if pose is not None:
            from .level import frame_from_pose

            if self.level not in ("auto", "camera-down"):
                raise ValueError(f"a sensor pose gives the level frame; it cannot be combined with level {level!r} "
                                 "(use level='auto')")
            frame_from_pose(*_radians(pose))   # checked now: 3 finite positions (m) and 3 angles (rad)
        self.pose = pose
        self.registration = one_of("registration", registration, REGISTRATION_MODES)
        if (origin_m is None) != (shape is None):
            raise ValueError("give origin_m and shape together (a fixed grid), or neither (the first frame's)")
        if not (np.isfinite(pad_m) and pad_m >= 0):
            raise ValueError(f"pad_m must be >= 0, got {pad_m!r}")
        self.pad_m = float(pad_m)
        self._grid = None if origin_m is None else (tuple(map(float, origin_m)), tuple(map(int, shape)))
        self.rng = as_rng(rng)
        self.accumulator: DemAccumulator | None = None
        self.level_frame = None          # the first frame's (frames without a pose reuse it)
        self.level_report = None
        self.last: StreamFrame | None = None
        self.n_given = 0                 # frames given to add, skipped ones too (numbers them)
        self.n_used = 0                  # returns on the grid, all frames
        self._xy = np.zeros((0, 2))      # every frame's returns (x, y), grown by doubling
        self._n_xy = 0
        self._relief = None              # (sum W_k r_k, sum W_k, the latest r_k): the fused relief slope

    @property
    def n_frames(self) -> int:
        return 0 if self.accumulator is None else self.accumulator.n_frames

    def _to_level(self, pts: np.ndarray, pose):
        """The frame in the level frame, and the levelling report that applies to it: its own
        (a frame with a pose, or the first frame) or the first frame's (kept, a static sensor)."""
        from .io.pointcloud import PointCloud
        from .level import level_points

        first = self.level_frame is None and self.level != "none"
        if pose is None and first:
            pose = self.pose                   # the stream's fixed pose (or None: self.level decides)
        if pose is not None or first:
            if pose is not None:
                _radians(pose)
            cloud = level_points(PointCloud(pts, "camera"), "auto" if pose is not None else self.level, pose=pose,
                                 rng=self.rng, slope_tolerance_rad=self.config.thresholds.slope_rad)
            if first or self.level_report is None:
                self.level_frame, self.level_report = cloud.level, cloud.level_report
            return cloud.points, cloud.level_report
        if self.level_frame is None:           # level="none": already a terrain frame
            if self.level_report is None:
                self.level_report = {"mode": "none", "frame": "the input's own (terrain, z up)",
                                     "estimated": False, "warnings": []}
            return pts, self.level_report
        return self.level_frame.apply(pts), self.level_report

    def _make_grid(self, pts: np.ndarray):
        s = self.config.gsd_m if self.config.gsd_m is not None else estimate_gsd(pts)
        if self._grid is None:
            lo = pts[:, :2].min(axis=0) - self.pad_m
            hi = pts[:, :2].max(axis=0) + self.pad_m
            shape = (int(np.floor((hi[1] - lo[1]) / s)) + 2, int(np.floor((hi[0] - lo[0]) / s)) + 2)
            self._grid = ((float(lo[0]), float(lo[1])), shape)
        origin, shape = self._grid
        if shape[0] * shape[1] > self.config.max_cells:
            raise ValueError(f"the stream's grid of {shape[0]} x {shape[1]} cells exceeds max_cells "
                             f"{self.config.max_cells}; give a coarser gsd_m or a smaller grid")
        self.accumulator = DemAccumulator(origin, shape, s)

    def add(self, points, pose=None, *, noise=None, timestamp_ns: int | None = None) -> StreamFrame:
        """Fuse one frame and run the pipeline on the fused map.

        Parameters
        ----------
        points : (N, 3) float array, m, or PointCloud
            The frame in the sensor frame (or the terrain frame with ``level="none"``);
            rows with NaN or infinite coordinates are dropped. A ``PointCloud`` from
            ``lunarhda.read`` in the camera frame (PCD, depth image, bag) is levelled as
            the stream's ``level`` says; a terrain-frame one without a CRS is taken with
            ``level="none"``; any other is refused (``ValueError``, one line).
        pose : (position_m (3,), rpy_rad (3,)) or None
            The sensor's pose in the terrain frame: metres, and roll, pitch, yaw in
            radians (``level.frame_from_pose``); None: the stream's ``pose``, else its
            first frame's level frame.
        noise : RayNoise, SensorNoise, EmpiricalNoise or None
            The frame's measurement model, for the fused-mean sigma.
        timestamp_ns : int or None

        Returns
        -------
        StreamFrame

        Raises
        ------
        FrameSkipped
            Fewer than ``MIN_POINTS`` finite returns: the frame is not fused and the stream
            is unchanged (but for the frame count), so the next frame can be added.

        Examples
        --------
        >>> import lunarhda as hda
        >>> fs = hda.FrameStream(hda.HdaConfig(gsd_m=0.02))                       # doctest: +SKIP
        >>> f = fs.add(hda.read("frame.pcd"))          # camera frame, --level auto's rule  # doctest: +SKIP
        >>> f.number, f.designation.status, f.result.warnings                     # doctest: +SKIP
        """
        frame = self._add(points, pose, noise, timestamp_ns)
        warn_result(frame.result.warnings)
        return frame

    def _points(self, points) -> np.ndarray:
        """A frame's (N, 3) array: an array as given, or a ``PointCloud``'s points in metres."""
        from .io.pointcloud import PointCloud

        if isinstance(points, PointCloud):
            where = points.source.get("path", "the PointCloud")
            if points.frame == "camera":
                if self.level == "none":
                    raise ValueError(f"{where} is in a camera frame, but the stream has level='none' (terrain-frame "
                                     "points): give FrameStream(level='auto') (or 'estimate', 'camera-down')")
                return points.points_m()
            if points.crs is not None:
                raise ValueError(f"{where} is georeferenced ({points.crs.name}), but a stream's map has no CRS: "
                                 "designate it with lunarhda.run_hda_points")
            if self.level != "none":
                raise ValueError(f"{where} is in a {points.frame} frame (z up), not a camera frame: stream it with "
                                 "FrameStream(level='none')")
            return points.points_m()
        try:
            pts = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"points must be an (N, 3) float array (m) or a lunarhda PointCloud, got "
                            f"{type(points).__name__}") from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        return pts

    def _add(self, points, pose, noise, timestamp_ns) -> StreamFrame:
        t0 = time.perf_counter()
        self.n_given += 1
        number = self.n_given
        pts = self._points(points)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if pts.shape[0] < MIN_POINTS:
            raise FrameSkipped(number, int(pts.shape[0]),
                               f"has {pts.shape[0]} finite points, need at least {MIN_POINTS}: skipped")
        stage(None, f"frame {number}: levelling {pts.shape[0]} points")
        level, report = self._to_level(pts, pose)
        t1 = time.perf_counter()
        if self.accumulator is None:
            self._make_grid(level)
        acc = self.accumulator
        reg = None
        if self.registration == "auto" and acc.n_frames > 0:
            moving = Dem(height_image(level, acc.origin_m, acc.shape, acc.cell_size_m), acc.cell_size_m,
                         acc.origin_m)
            reg = register_dems(moving, acc.dem())
            level = reg.apply(level)
        t_reg = time.perf_counter()
        used, relief = self._fuse(acc, level, noise)
        t2 = time.perf_counter()
        res = run_fused(acc, self.config, self.rng, n_used=self.n_used, points_xy=self._keep_xy(level),
                        relief_slope_map=relief, progress=lambda m, sec: None, level=self.level_frame,
                        level_report=report)
        t3 = time.perf_counter()
        timings = {"level": 1e3 * (t1 - t0), "register": 1e3 * (t_reg - t1), "fuse": 1e3 * (t2 - t_reg),
                   "hda": 1e3 * (t3 - t2), "total": 1e3 * (t3 - t0)}
        self.last = StreamFrame(number, int(pts.shape[0]), int(used), timestamp_ns, res, timings, reg)
        return self.last

    def _fuse(self, acc: DemAccumulator, pts: np.ndarray, noise):
        """Splat a level-frame frame as ``regrid`` does (the returns' local-plane fields
        computed once, for their sigmas and the relief slope); returns (used, fused relief)."""
        model = self.config.sampling
        if noise is None and (self.config.noise != "none" or self.config.margin.active):
            noise = EmpiricalNoise()        # as run_hda_points: the returns' own scatter
        local = isinstance(noise, EmpiricalNoise) and noise.method == "localplane"
        fields = None
        if noise is not None and (local or model.relief_slope == "auto"):
            try:
                fields = (noise if local else EmpiricalNoise()).local_fields(pts)
            except ValueError:              # too few returns to estimate this frame's noise
                if local:
                    noise = None
        W0 = acc.W.copy()
        used = acc.add(pts, noise=noise, point_sigmas=fields[0] if local and fields is not None else None)
        self.n_used += used
        if noise is None or model.relief_slope != "auto":
            return used, None if self._relief is None else self._fused_relief()
        r = relief_map(pts, *acc.origin_m, acc.cell_size_m, *acc.shape, None if fields is None else fields[1])
        Wk = acc.W - W0
        if self._relief is None:
            self._relief = [np.zeros(acc.shape), np.zeros(acc.shape), r]
        self._relief[0] += Wk * r
        self._relief[1] += Wk
        self._relief[2] = r
        return used, self._fused_relief()

    def _keep_xy(self, pts: np.ndarray) -> np.ndarray:
        """Append a frame's returns to the kept (x, y) and return all of them (a view)."""
        n = self._n_xy + pts.shape[0]
        if n > self._xy.shape[0]:
            grown = np.zeros((max(n, 2 * self._xy.shape[0]), 2))
            grown[:self._n_xy] = self._xy[:self._n_xy]
            self._xy = grown
        self._xy[self._n_xy:n] = pts[:, :2]
        self._n_xy = n
        return self._xy[:n]

    def _fused_relief(self):
        rw, w, latest = self._relief
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(w > 0, rw / np.where(w > 0, w, 1.0), latest)

    def add_message(self, msg, pose=None, *, noise=None) -> StreamFrame:
        """``add`` for a ``sensor_msgs/PointCloud2`` message (any object with its fields,
        ``io.bag.decode_pointcloud2``); its header stamp is the frame's timestamp."""
        from .io.bag import decode_pointcloud2

        stamp = getattr(getattr(msg, "header", None), "stamp", None)
        t = None if stamp is None else int(stamp.sec) * 10 ** 9 + int(stamp.nanosec)
        frame = self._add(decode_pointcloud2(msg), pose, noise, t)
        warn_result(frame.result.warnings)
        return frame
