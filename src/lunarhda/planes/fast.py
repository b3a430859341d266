"""The fast method: O(1) least-squares planes everywhere, robust fits only where needed.

The full-resolution method of issue 5 (``PlaneFitConfig(method="fast")``, options in
``FastOptions``); kernels in ``core.fastplanes`` and ``core.consensus``, their slow
oracles in ``planes.reference``.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..core import consensus as _c
from ..core import fastplanes as _f
from ..core import lmeds as _k
from ..terrain import Dem
from .config import PlaneFitConfig, prepare_fit
from .frame import MapFrame, resolve_frame, window_bounds
from .result import SmoothPlanes

__all__ = ["fit_planes_fast", "robust_blocks"]


def fit_planes_fast(dem: Dem, config: PlaneFitConfig | None = None,
                    rng=None, *, frame: MapFrame | None = None) -> SmoothPlanes:
    """Full-resolution smooth planes: O(1) least squares, robust fits only where needed.

    1. Cells that stick out of their own window's (vertical least-squares) plane by more
       than ``cutoff`` times the window's RMS residual (rocks, holes) are outliers: they
       are left out of the sums and the planes fitted again, ``fast.iterations`` rounds
       at most (``core.fastplanes.box_outliers``). This is eq. 10's inlier selection,
       decided once per cell for all windows instead of per window.
    2. Every window's orthogonal least-squares plane without the outliers, from window
       sums of the point moments (``core.fastplanes.box_planes``: segment prefix and
       suffix sums, each window's from its own cells): cost independent of the footprint.
    3. Windows that are not one plane (a half-size quadrant plane tilted more than
       ``max(fast.planarity_deg, 4 x its noise)`` from the window's: a slope break or a
       crater wall, whose parts are each other's outliers) get a robust fit.
       ``fast.robust="consensus"`` (default, ``core.consensus``): candidate planes shared
       by ``fast.tile``-cell blocks, one LMedS scale per block, the MSAC choice and the
       least-squares refit of every window in O(1) from summed-area tables of the
       candidates' inliers; ``refine_steps > 1`` adds concentration steps window by
       window (``core.fastplanes.concentrate``). ``"window"``: LMedS window by window
       with the same triples, scale and concentration steps as ``fit_planes``, scored
       on a strided sub-grid of at most ``fast.max_points`` points, then refined on the
       whole window (``fast.full_refine``; ``core.fastplanes.lmeds_robust``).

    Agreement with ``fit_planes`` (exact) is tested on the five built-in terrains
    (``tests/test_planes.py``): the exact LMedS with the thesis's t = 4 triples does not
    agree with itself (another seed) to 0.5 deg on most cells, so the test asks the fast
    method to agree with it at least as well as it agrees with itself, on slope and on
    the hazard class. ``benchmarks/bench_fullres.py`` prints the table, and the same
    against a converged LMedS (50 trials, 10 concentration steps).
    ``n_inliers`` counts the points of the final least-squares fit (lattice points where
    the consensus ran). The result carries ``robust_mask`` and ``outlier_mask``.
    ``frame``: ``dem`` is a window of a larger map (``planes.frame``); heights are then
    taken relative to ``frame.z_ref_m``, else to ``midrange_m`` of ``dem``.
    """
    config = PlaneFitConfig(method="fast") if config is None else config
    if isinstance(config, PlaneFitConfig) and config.method != "fast":
        config = replace(config, method="fast")
    fs = prepare_fit(dem, config, rng)
    frame = resolve_frame(dem, frame)
    o = (frame.row0, frame.col0)
    opt = config.fast
    hw, min_points, g = fs.half_width, fs.min_points, fs.gravity
    n_window = fs.off_r.size
    Z = dem.z_m
    s = dem.cell_size_m
    # heights are taken relative to the map's mid-range for conditioning of the moment
    # sums (``planes.frame.midrange_m``: the same number from tiles as from the map)
    z_ref = frame.z_ref_m
    exclude = np.zeros(Z.shape, dtype=np.bool_)
    # a round that changes nothing is a fixed point: stopping there or running the rest
    # gives the same mask (so a tile may stop earlier than the whole map, or later)
    for _ in range(opt.iterations - 1):
        new = _f.box_outliers(Z, s, hw, min_points, exclude, float(config.cutoff),
                              float(opt.outlier_m), z_ref, *o)
        if np.array_equal(new, exclude):
            break
        exclude = new
    normal, z_s, slope, dev, rms, n_pts, n_used, status = _f.box_planes(Z, s, hw, min_points, g,
                                                                        exclude, z_ref, True, *o)
    fitted = status == _k.OK
    hw2 = max(1, hw // 2)
    half_planes = _f.box_planes(Z, s, hw2, 3, g, exclude, z_ref, False, *o)
    half, z_half = half_planes[0], half_planes[1]
    disagree = _f.quadrant_disagreement(normal, half, hw2)
    # a quadrant's normal is noisy: its LS tilt error is about rms / sqrt(sum dx^2), with
    # sum dx^2 = n m^2 s^2 (m^2 - 1) / 12 over an m x m quadrant; allow 4 of those
    m = 2 * hw2 + 1
    noise_rad = rms / (s * np.sqrt(m * m * (m * m - 1) / 12.0))
    with np.errstate(invalid="ignore"):
        robust = fitted & (disagree > np.maximum(np.deg2rad(opt.planarity_deg), 4.0 * noise_rad))
    t = config.trials
    stride = max(1, int(math.ceil(math.sqrt(n_window / opt.max_points))))
    # points used where the fit stayed least-squares: the window's known cells minus outliers
    n_in = np.where(fitted, n_used, 0).astype(np.int32)
    if opt.robust == "window" or config.refine_steps > 1:
        rr, cc = (a.astype(np.int64) for a in np.nonzero(robust))
    if opt.robust == "window":
        sub_min = max(4, min(min_points, ((2 * (hw // stride) + 1) ** 2) // 2))
        _f.lmeds_robust(Z, s, hw, stride, rr, cc, t,
                        t * config.max_draws_factor, fs.key, config.scale_code,
                        float(config.cutoff), sub_min, g, config.refine_steps,
                        opt.full_refine, half, z_half, hw2,
                        normal, z_s, slope, dev, n_in, status, frame.row0, frame.col0,
                        frame.map_shape[1])
    else:
        blocks = robust_blocks(robust, opt.tile, frame)
        # the consensus windows' points: every cell, or a lattice of at most about
        # consensus_points per window
        cstride = max(1, int(math.floor(math.sqrt(n_window / opt.consensus_points))))
        # the choice between candidates is made on a lattice twice as coarse (a quarter
        # of the points) when that still leaves consensus_points / 4 per window
        sel = cstride * 2 if n_window >= 4 * opt.consensus_points else cstride
        tau = np.full(blocks.shape[0], np.nan)
        _c.consensus_planes(Z, s, hw, hw2, opt.tile, cstride, sel, robust, blocks,
                            config.scale_code, float(config.cutoff), t, g, half, z_half,
                            normal, z_s, slope, dev, n_in, tau, frame.row0, frame.col0)
        if config.refine_steps > 1:
            # the consensus step is eq. 10 and one refit; further (concentration) steps
            # are per window, from the consensus plane
            _f.concentrate(Z, s, hw, stride, rr, cc, t, config.scale_code, float(config.cutoff),
                           config.refine_steps - 1, opt.full_refine, g, normal, z_s, slope, dev,
                           n_in)
    return SmoothPlanes(normal, z_s, slope, dev, n_pts, n_in, status, config.footprint, s, t,
                        robust_mask=robust, outlier_mask=exclude)


def robust_blocks(robust: np.ndarray, tile: int, frame: MapFrame | None = None) -> np.ndarray:
    """Blocks ``(B, 4)`` int64 of ``r0, r1, c0, c1`` holding a True cell of ``robust``.

    The map is cut evenly into ``ceil(rows / tile) x ceil(cols / tile)`` blocks of at
    most ``tile`` cells a side (no sliver blocks at the edges: each block costs a
    window-sized margin, whatever its size). With ``frame``, ``robust`` is a window of
    the map: the blocks are the map's, cut at the window's sides.
    """
    rows, cols = robust.shape
    R, C = (rows, cols) if frame is None else frame.map_shape
    r0, c0 = (0, 0) if frame is None else (frame.row0, frame.col0)
    er = window_bounds(np.linspace(0, R, -(-R // tile) + 1).round().astype(np.int64), r0, rows)
    ec = window_bounds(np.linspace(0, C, -(-C // tile) + 1).round().astype(np.int64), c0, cols)
    cnt = np.add.reduceat(np.add.reduceat(robust.astype(np.int32), er[:-1], axis=0), ec[:-1], axis=1)
    br, bc = np.nonzero(cnt)
    return np.ascontiguousarray(np.column_stack([er[br], er[br + 1], ec[bc], ec[bc + 1]]),
                                dtype=np.int64)
