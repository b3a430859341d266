"""Surface registration of a frame to the fused map (hazard-relative navigation, issue 25).

A descent frame is mapped with the estimated pose; an attitude error of ``a`` rad at
range ``r`` moves it by about ``r a`` (0.35 mrad at 1000 m: 0.35 m, more than a map
cell), so frames taken at different ranges disagree and the fused map blurs. Before it
is fused, each new frame is aligned to the fused map on their overlap.

**Method.** Both are height images on the same grid (the frame splatted alone, the map
``E / W``). The correction is a small rigid motion of the frame: a horizontal shift
``(sx, sy)``, a yaw ``psi`` about the overlap's centroid ``c``, a height offset ``dz``
and a small-angle tilt ``(tx, ty)``::

    q = c + R(psi) (p - c) + s,      z' = z + dz + tx (x - cx) + ty (y - cy)

chosen so that ``z'`` matches the map at ``q``. It is a point-to-plane ICP in height-map
form (the correspondences are vertical, the planes the map's local gradient, as in
DEM-to-DEM least-squares matching): Gauss-Newton on the residual
``z' - Z_map(q)`` with iteratively reweighted robust weights (Huber at the coarse
levels, Tukey's biweight at the last, scale 1.4826 MAD), coarse to fine over a Gaussian
pyramid (both images smoothed alike, ``smoothing_cells``; smoothing commutes with a
shift, so it widens the capture range without biasing the estimate). Phase correlation
was the alternative: it needs a whole, hole-free window and gives the shift only
(heights and tilt by a second fit); the least-squares form takes partial overlap and
holes as they are and gives all six parameters and their information in one solve.

**Refusal.** Too few overlapping nodes (``min_overlap_nodes``) or too small a share of
the frame (``min_overlap_fraction``): nothing is applied (``Registration.applied``
False), the frame keeps its navigation pose. The *horizontal* part is refused on
featureless ground: the terrain's slope in the weakest horizontal direction, after the
height offset and tilt are projected out (the Schur complement of the normal matrix, per
weight), below ``min_texture_ratio`` times the slope that the residual noise alone would
give through the same smoothing and gradient (flat ground, or a uniform slope, whose
shift along the gradient is a height offset); also when the trial shift runs off the
overlap along a direction the terrain does not fix (ridges), without convergence, or for
a shift beyond ``max_shift_m``. The frame then keeps its navigation position and yaw, and only
the height offset and tilt, which flat ground does determine, are fitted and applied
(``horizontal`` False, ``reason`` ``"height only: <why>"``).

Everything here is deterministic (no random draw). ``register_exhaustive`` is the slow,
obviously correct reference for the shift and height offset (a brute-force search over a
grid of shifts).

Examples
--------
>>> import numpy as np
>>> from lunarhda.terrain import Dem
>>> from lunarhda.registration import register_dems
>>> y, x = np.mgrid[0:80, 0:80] * 0.25
>>> z = np.sin(x) * np.cos(0.7 * y)
>>> moved = Dem(np.sin(x + 0.3) * np.cos(0.7 * y) + 0.1, 0.25)   # the same ground, 0.3 m off
>>> reg = register_dems(moved, Dem(z, 0.25))
>>> reg.applied, round(reg.shift_m[0], 2), round(reg.dz_m, 2)
(True, 0.3, -0.1)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._validate import in_range, positive, positive_int
from .core.registration import surface_normal_equations, surface_residuals
from .terrain import Dem

__all__ = ["RegistrationConfig", "Registration", "register_dems", "register_exhaustive", "REGISTRATION_MODES",
           "height_image"]

#: the descent's / stream's registration switch
REGISTRATION_MODES = ("auto", "none")


@dataclass(frozen=True)
class RegistrationConfig:
    """Tuning of ``register_dems`` (module docstring).

    Parameters
    ----------
    max_iterations : int
        Gauss-Newton iterations at the finest level (30; at most 10 at the coarser ones).
    min_overlap_nodes : int
        Fewest nodes of the frame with the map under them (300).
    min_overlap_fraction : float
        Smallest share of the frame's nodes with the map under them (0.3).
    min_texture_ratio : float
        Weakest-direction slope of the terrain over the noise's (2; pure noise gives about 0.7).
    max_shift_m : float, m
        Largest horizontal correction believed (3 m).
    tukey_c, huber_k : float
        Robust weight constants, in robust sigmas (4.685, 1.345: 95 % efficiency).
    smoothing_cells : tuple of float
        Gaussian sigma of each pyramid level, cells, coarse to fine ((4, 2, 1)).
    """

    max_iterations: int = 30
    min_overlap_nodes: int = 300
    min_overlap_fraction: float = 0.3
    min_texture_ratio: float = 2.0
    max_shift_m: float = 3.0
    tukey_c: float = 4.685
    huber_k: float = 1.345
    smoothing_cells: tuple = (4.0, 2.0, 1.0)

    def __post_init__(self):
        sm = tuple(float(v) for v in self.smoothing_cells)
        if not sm or any(not (math.isfinite(v) and v >= 0) for v in sm):
            raise ValueError(f"smoothing_cells must be one or more finite values >= 0, got {self.smoothing_cells!r}")
        object.__setattr__(self, "smoothing_cells", sm)
        positive_int("max_iterations", self.max_iterations, 1)
        positive_int("min_overlap_nodes", self.min_overlap_nodes, 7)
        in_range("min_overlap_fraction", self.min_overlap_fraction, 0.0, 1.0)
        for name in ("min_texture_ratio", "max_shift_m", "tukey_c", "huber_k"):
            positive(name, getattr(self, name))


@dataclass(frozen=True)
class Registration:
    """A frame's correction (module docstring): apply it with ``apply``.

    Attributes
    ----------
    applied : bool
        False: refused (``reason``); ``apply`` is then the identity.
    reason : str
        ``"registered"`` or why not.
    shift_m : (float, float)
    dz_m : float
    tilt : (float, float)
        ``(tx, ty)``, m/m: the height correction's slope in x and y.
    yaw_rad : float
    center_m : (float, float)
        The overlap's centroid, about which tilt and yaw act.
    sigma_m : float
        Robust residual scale after the fit (frame minus map), m.
    n_overlap : int
    overlap_fraction : float
    texture_ratio : float
        Weakest-direction slope of the terrain over the noise's.
    shift_sigma_m : float
        The shift's predicted 1-sigma (largest axis) if the residuals were independent.
    iterations : int
    horizontal : bool
        Whether the horizontal part (shift, yaw) was estimated; False: ``reason`` says
        why it was refused, and only the height offset and tilt are applied.
    """

    applied: bool
    reason: str
    shift_m: tuple = (0.0, 0.0)
    dz_m: float = 0.0
    tilt: tuple = (0.0, 0.0)
    yaw_rad: float = 0.0
    center_m: tuple = (0.0, 0.0)
    sigma_m: float = math.nan
    n_overlap: int = 0
    overlap_fraction: float = 0.0
    texture_ratio: float = math.nan
    shift_sigma_m: float = math.nan
    iterations: int = 0
    horizontal: bool = True

    @property
    def correction_m(self) -> tuple[float, float, float]:
        """``(sx, sy, dz)`` as applied (zeros when refused)."""
        if not self.applied:
            return (0.0, 0.0, 0.0)
        return (float(self.shift_m[0]), float(self.shift_m[1]), float(self.dz_m))

    @property
    def correction_rad(self) -> tuple[float, float, float]:
        """The applied rotation as a small-angle vector about x, y, z (rad): the tilt
        ``z += tx x + ty y`` is a rotation of ``ty`` about x and ``-tx`` about y."""
        if not self.applied:
            return (0.0, 0.0, 0.0)
        return (float(self.tilt[1]), float(-self.tilt[0]), float(self.yaw_rad))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """The corrected copy of ``(N, 3)`` points (m); the points themselves when refused
        (heights only when ``horizontal`` is False)."""
        if not self.applied:
            return points
        p = np.array(points, dtype=float)
        cx, cy = self.center_m
        dx, dy = p[:, 0] - cx, p[:, 1] - cy
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        p[:, 2] += self.dz_m + self.tilt[0] * dx + self.tilt[1] * dy
        if self.horizontal:
            p[:, 0] = cx + c * dx - s * dy + self.shift_m[0]
            p[:, 1] = cy + s * dx + c * dy + self.shift_m[1]
        return p

    def to_record(self) -> dict:
        rec = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}
        for k, v in rec.items():
            if isinstance(v, float) and not math.isfinite(v):
                rec[k] = None
        return rec


# --------------------------------------------------------------------------- pieces

def height_image(points: np.ndarray, origin_m, shape, cell_size_m: float) -> np.ndarray:
    """One frame's height image on a grid: the bilinear splat of its points, ``E / W``
    (NaN where none landed), as ``fusion.DemAccumulator`` fuses them."""
    from .core.regrid import splat_bilinear

    E, W, _ = splat_bilinear(np.ascontiguousarray(points, dtype=float), float(origin_m[0]), float(origin_m[1]),
                             float(cell_size_m), int(shape[0]), int(shape[1]))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(W > 0, E / np.where(W > 0, W, 1.0), np.nan)


def _smooth(z: np.ndarray, sigma_cells: float) -> np.ndarray:
    """NaN-aware Gaussian smoothing (normalised convolution); NaN where under a quarter
    of the kernel's weight had data."""
    if sigma_cells <= 0:
        return z
    from scipy.ndimage import gaussian_filter

    m = np.isfinite(z)
    num = gaussian_filter(np.where(m, z, 0.0), sigma_cells, mode="constant", truncate=3.0)
    den = gaussian_filter(m.astype(float), sigma_cells, mode="constant", truncate=3.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0.25, num / np.where(den > 0, den, 1.0), np.nan)


def _gradients(z: np.ndarray, s: float):
    """Central-difference slopes (m/m) along x (columns) and y (rows); NaN beside holes."""
    gy, gx = np.gradient(z, s)
    return gx, gy


def _noise_gain(sigma_cells: float, s: float) -> float:
    """Slope (m/m) per metre of height noise after ``_smooth`` then ``_gradients``, for
    independent noise per node: the root sum of squares of the operator's impulse
    response over that of the smoothing alone (the residual scale is measured on the
    smoothed images)."""
    n = int(2 * math.ceil(3.0 * max(sigma_cells, 0.5))) + 5
    d = np.zeros((n, n))
    d[n // 2, n // 2] = 1.0
    if sigma_cells > 0:
        from scipy.ndimage import gaussian_filter
        d = gaussian_filter(d, sigma_cells, mode="constant", truncate=3.0)
    gx, _ = _gradients(d, s)
    return float(np.sqrt(np.sum(gx * gx) / np.sum(d * d)))


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``img`` at fractional (column ``u``, row ``v``); NaN outside or beside a hole."""
    rows, cols = img.shape
    j = np.floor(u).astype(np.int64)
    i = np.floor(v).astype(np.int64)
    ok = (i >= 0) & (j >= 0) & (i < rows - 1) & (j < cols - 1)
    i, j = np.where(ok, i, 0), np.where(ok, j, 0)
    fu, fv = u - j, v - i
    out = ((1 - fv) * ((1 - fu) * img[i, j] + fu * img[i, j + 1])
           + fv * ((1 - fu) * img[i + 1, j] + fu * img[i + 1, j + 1]))
    return np.where(ok, out, np.nan)


def _robust_scale(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else math.nan


def _same_grid(moving: Dem, fixed: Dem):
    if not isinstance(moving, Dem) or not isinstance(fixed, Dem):
        raise TypeError(f"moving and fixed must be lunarhda Dems, got {type(moving).__name__}, "
                        f"{type(fixed).__name__}")
    if (moving.shape != fixed.shape or moving.cell_size_m != fixed.cell_size_m
            or not np.allclose(moving.origin_m, fixed.origin_m, atol=1e-9 * fixed.cell_size_m)):
        raise ValueError(f"moving and fixed must share one grid, got {moving.shape} at {moving.cell_size_m:g} m "
                         f"from {moving.origin_m} and {fixed.shape} at {fixed.cell_size_m:g} m from {fixed.origin_m}")


# --------------------------------------------------------------------------- the fit

def register_dems(moving: Dem, fixed: Dem, config: RegistrationConfig | None = None) -> Registration:
    """The correction that brings ``moving`` (a frame's height image) onto ``fixed``
    (the fused map) on the same grid (module docstring).

    Parameters
    ----------
    moving, fixed : Dem
        Same grid; NaN where unknown.
    config : RegistrationConfig or None

    Returns
    -------
    Registration
        ``apply`` it to the frame's points (map frame, m).
    """
    cfg = RegistrationConfig() if config is None else config
    if not isinstance(cfg, RegistrationConfig):
        raise TypeError(f"config must be a RegistrationConfig, got {type(cfg).__name__}")
    _same_grid(moving, fixed)
    s = fixed.cell_size_m
    ox, oy = fixed.origin_m
    zm_raw, zf_raw = moving.z_m, fixed.z_m
    known_m = np.isfinite(zm_raw)
    n_moving = int(known_m.sum())
    both = known_m & np.isfinite(zf_raw)
    n0 = int(both.sum())
    frac0 = n0 / n_moving if n_moving else 0.0
    if n0 < cfg.min_overlap_nodes or frac0 < cfg.min_overlap_fraction:
        return Registration(False, f"overlap too small: {n0} of the frame's {n_moving} nodes lie on the map "
                                   f"(need {cfg.min_overlap_nodes} and {cfg.min_overlap_fraction:.0%})",
                            n_overlap=n0, overlap_fraction=frac0)
    rr, cc = np.nonzero(both)
    cx, cy = float(ox + s * cc.mean()), float(oy + s * rr.mean())
    theta = np.zeros(6)                      # sx, sy, dz, tx, ty, yaw
    iters = 0
    info = None
    converged = False
    wandered = None
    for li, sig in enumerate(cfg.smoothing_cells):
        last = li == len(cfg.smoothing_cells) - 1
        step = 1 if last else max(1, int(sig))      # coarse levels (smooth): every step-th node
        zf, gx_img, gy_img, x, y, z = _level(zm_raw, zf_raw, known_m, sig, step, s, (ox, oy))
        tol = (1e-3 if last else 2e-2) * s
        for _ in range(cfg.max_iterations if last else min(cfg.max_iterations, 10)):
            iters += 1
            res = surface_residuals(zf, gx_img, gy_img, x, y, z, theta, cx, cy, ox, oy, s)
            res = res[np.isfinite(res)]
            need = cfg.min_overlap_nodes if last else max(7, cfg.min_overlap_nodes // (step * step))
            if res.size < need:         # the shift ran off along a direction the terrain does not fix
                wandered = (f"featureless in some direction: the shift wandered to ({theta[0]:.3g}, "
                            f"{theta[1]:.3g}) m, where {res.size * step * step} nodes overlap")
                break
            scale = max(_robust_scale(res), 1e-6)
            H, g, wsum, n_ok = surface_normal_equations(zf, gx_img, gy_img, x, y, z, theta, cx, cy, ox, oy, s,
                                                        scale, last, cfg.tukey_c if last else cfg.huber_k)
            damp = 1e-9 * np.trace(H) / 6.0 + 1e-12
            try:
                delta = -np.linalg.solve(H + damp * np.eye(6), g)
            except np.linalg.LinAlgError:
                return Registration(False, "featureless: the normal equations are singular", n_overlap=int(n_ok),
                                    iterations=iters)
            theta = theta + delta
            info = (H, float(wsum), scale, int(n_ok))
            if math.hypot(delta[0], delta[1]) < tol and abs(delta[2]) < 0.1 * tol and abs(delta[5]) < 1e-6:
                converged = last
                break
        if wandered is not None:
            break
    if wandered is not None:
        zf, gx_img, gy_img, x, y, z = _level(zm_raw, zf_raw, known_m, cfg.smoothing_cells[-1], 1, s, (ox, oy))
        dz, tx, ty, scale, n_ok = _height_fit(zf, gx_img, gy_img, x, y, z, (cx, cy), (ox, oy), s, cfg)
        return Registration(True, f"height only: {wandered}", (0.0, 0.0), dz, (tx, ty), 0.0, (cx, cy), scale, n_ok,
                            n_ok / n_moving, iterations=iters, horizontal=False)
    H, wsum, scale, n_ok = info
    # the shift's information with dz, tilt and yaw projected out (Schur complement)
    Hss, Hso, Hoo = H[:2, :2], H[:2, 2:], H[2:, 2:]
    S = Hss - Hso @ np.linalg.solve(Hoo + 1e-12 * np.eye(4), Hso.T)
    lam = np.linalg.eigvalsh(0.5 * (S + S.T))
    texture = math.sqrt(max(lam[0], 0.0) / max(wsum, 1e-300))
    noise_slope = scale * _noise_gain(cfg.smoothing_cells[-1], s)
    ratio = texture / noise_slope if noise_slope > 0 else math.inf
    shift_sigma = scale / math.sqrt(lam[0]) if lam[0] > 0 else math.inf
    sx, sy, dz, tx, ty, yaw = (float(v) for v in theta)
    common = dict(shift_m=(sx, sy), dz_m=dz, tilt=(tx, ty), yaw_rad=yaw, center_m=(cx, cy), sigma_m=scale,
                  n_overlap=n_ok, overlap_fraction=n_ok / n_moving, texture_ratio=ratio, shift_sigma_m=shift_sigma,
                  iterations=iters)
    why = None
    if ratio < cfg.min_texture_ratio:
        why = (f"featureless: the terrain's weakest-direction slope is {ratio:.2g} x the noise's "
               f"(need {cfg.min_texture_ratio:g})")
    elif not converged:
        why = f"no convergence in {cfg.max_iterations} iterations"
    elif math.hypot(sx, sy) > cfg.max_shift_m:
        why = f"shift ({sx:.3g}, {sy:.3g}) m beyond max_shift_m {cfg.max_shift_m:g}"
    if why is None:
        return Registration(True, "registered", **common)
    # the horizontal part refused: the height offset and tilt alone, at the navigation's place
    dz, tx, ty, scale, n_ok = _height_fit(zf, gx_img, gy_img, x, y, z, (cx, cy), (ox, oy), s, cfg)
    common.update(shift_m=(0.0, 0.0), dz_m=dz, tilt=(tx, ty), yaw_rad=0.0, sigma_m=scale, n_overlap=n_ok,
                  overlap_fraction=n_ok / n_moving)
    return Registration(True, f"height only: {why}", horizontal=False, **common)


def _level(zm_raw, zf_raw, known_m, sigma_cells, step, s, o):
    """One pyramid level: the smoothed map and its slopes, and every ``step``-th known
    node of the smoothed frame (x, y, z as contiguous float arrays)."""
    zm, zf = _smooth(zm_raw, sigma_cells), _smooth(zf_raw, sigma_cells)
    gx, gy = _gradients(zf, s)
    r_i, c_i = np.nonzero(np.isfinite(zm[::step, ::step]) & known_m[::step, ::step])
    r_i, c_i = step * r_i, step * c_i
    x, y, z = (np.ascontiguousarray(a, dtype=float) for a in (o[0] + s * c_i, o[1] + s * r_i, zm[r_i, c_i]))
    return zf, gx, gy, x, y, z


def _height_fit(zf, gx, gy, x, y, z, c, o, s, cfg):
    """Tukey-weighted height offset and tilt of the frame against the map, no shift:
    (dz, tx, ty, robust scale, nodes)."""
    theta = np.zeros(6)
    scale, n_ok = math.nan, 0
    for it in range(cfg.max_iterations):
        res = surface_residuals(zf, gx, gy, x, y, z, theta, c[0], c[1], o[0], o[1], s)
        res = res[np.isfinite(res)]
        if it == 0:                 # start from the median offset: Tukey's weights need a centred start
            theta[2] = -float(np.median(res))
            res = res - np.median(res)
        scale = max(_robust_scale(res), 1e-6)
        H, g, _, n_ok = surface_normal_equations(zf, gx, gy, x, y, z, theta, c[0], c[1], o[0], o[1], s, scale,
                                                 True, cfg.tukey_c)
        delta = -np.linalg.solve(H[2:5, 2:5] + 1e-12 * np.eye(3), g[2:5])
        theta[2:5] += delta
        if abs(delta[0]) < 1e-5 and abs(delta[1]) < 1e-7 and abs(delta[2]) < 1e-7:
            break
    return float(theta[2]), float(theta[3]), float(theta[4]), scale, int(n_ok)


def _residuals_reference(zf, gx, gy, x, y, z, theta, cx, cy, ox, oy, s):
    """Slow, obviously correct ``core.registration.surface_residuals`` (numpy, whole arrays)."""
    sx, sy, dz, tx, ty, yaw = theta
    cs, sn = math.cos(yaw), math.sin(yaw)
    dx, dy = x - cx, y - cy
    rx, ry = cs * dx - sn * dy, sn * dx + cs * dy
    u, v = (cx + rx + sx - ox) / s, (cy + ry + sy - oy) / s
    f, a, b = _bilinear(zf, u, v), _bilinear(gx, u, v), _bilinear(gy, u, v)
    ok = np.isfinite(f) & np.isfinite(a) & np.isfinite(b)
    return np.where(ok, z + dz + tx * dx + ty * dy - f, np.nan)


def _normal_equations_reference(zf, gx, gy, x, y, z, theta, cx, cy, ox, oy, s, scale, tukey, const):
    """Slow, obviously correct ``core.registration.surface_normal_equations``."""
    sx, sy, dz, tx, ty, yaw = theta
    cs, sn = math.cos(yaw), math.sin(yaw)
    dx, dy = x - cx, y - cy
    rx, ry = cs * dx - sn * dy, sn * dx + cs * dy
    u, v = (cx + rx + sx - ox) / s, (cy + ry + sy - oy) / s
    a, b = _bilinear(gx, u, v), _bilinear(gy, u, v)
    r = _residuals_reference(zf, gx, gy, x, y, z, theta, cx, cy, ox, oy, s)
    ok = np.isfinite(r)
    r, a, b, dx, dy, rx, ry = (t[ok] for t in (r, a, b, dx, dy, rx, ry))
    e = np.abs(r) / scale
    if tukey:
        w = np.where(e < const, (1.0 - (e / const) ** 2) ** 2, 0.0)
    else:
        w = np.where(e <= const, 1.0, const / np.maximum(e, 1e-300))
    J = np.column_stack([-a, -b, np.ones(r.size), dx, dy, a * ry - b * rx])
    return J.T @ (J * w[:, None]), (J * w[:, None]).T @ r, float(w.sum()), int(r.size)


def register_exhaustive(moving: Dem, fixed: Dem, *, max_shift_m: float = 1.0, step_m: float = 0.05,
                        smoothing_cells: float = 1.0, min_overlap_nodes: int = 300):
    """Slow, obviously correct reference for the shift and height offset: every shift on
    a ``step_m`` grid within ``max_shift_m``; at each, ``dz`` is the median height
    difference and the cost the median absolute residual; the least cost wins.

    Returns
    -------
    (sx, sy, dz) : floats, m
    """
    _same_grid(moving, fixed)
    s = fixed.cell_size_m
    ox, oy = fixed.origin_m
    zm, zf = _smooth(moving.z_m, smoothing_cells), _smooth(fixed.z_m, smoothing_cells)
    r_i, c_i = np.nonzero(np.isfinite(zm))
    x, y, z = ox + s * c_i, oy + s * r_i, zm[r_i, c_i]
    k = int(math.floor(max_shift_m / step_m + 1e-9))
    best = (math.inf, 0.0, 0.0, 0.0)
    for a in range(-k, k + 1):
        for b in range(-k, k + 1):
            sx, sy = a * step_m, b * step_m
            f = _bilinear(zf, (x + sx - ox) / s, (y + sy - oy) / s)
            ok = np.isfinite(f)
            if ok.sum() < min_overlap_nodes:
                continue
            d = f[ok] - z[ok]
            dz = float(np.median(d))
            cost = float(np.median(np.abs(d - dz)))
            if cost < best[0]:
                best = (cost, sx, sy, dz)
    if not math.isfinite(best[0]):
        raise ValueError(f"no shift within {max_shift_m:g} m leaves {min_overlap_nodes} overlapping nodes")
    return best[1], best[2], best[3]
