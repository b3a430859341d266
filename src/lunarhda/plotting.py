"""Every figure of lunarhda (matplotlib, Agg backend, PNG).

* ``save_figures``: one single-shot designation, like thesis Figures 3.3-3.7.
* ``campaign_figures``: the designated points of a Monte Carlo campaign (Figures
  3.8-3.12), for ``report.write_report``.
* ``experiment_figures``: the quadrotor flights of ``experiment.run_experiment``.

Every map is drawn in metres with ``origin="lower"`` (row grows with y, as in the DEM
arrays) and a colour bar with units; strategies have one colour each
(``STRATEGY_COLOURS``). Every PNG is written through ``io.atomic_output``. Only the
outer layer (CLI, report, experiment) imports this module.
"""
from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from .designation import Designation  # noqa: E402
from .hazards import STRATEGIES  # noqa: E402
from .io import atomic_output  # noqa: E402
from .terrain import Dem, SafeZone  # noqa: E402

__all__ = ["plot_map", "plot_points", "overview_figure", "save_figures", "campaign_figures",
           "experiment_figures", "plot_region_sites", "STRATEGY_COLOURS"]

#: one colour per designation strategy, in every figure
STRATEGY_COLOURS = {"ls": "tab:red", "ls+dtnr": "tab:orange", "ls+dtns": "tab:cyan",
                    "ls+dtnr+dtns": "tab:green", "psafe": "tab:purple"}


def _save(fig, path: str, dpi: float) -> str:
    """Write ``fig`` as a PNG atomically, close it, and return the file's name."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    plt.close(fig)
    return os.path.basename(path)


def _extent(dem: Dem):
    s = dem.cell_size_m
    x_min, x_max, y_min, y_max = dem.extent_m
    return (x_min - 0.5 * s, x_max + 0.5 * s, y_min - 0.5 * s, y_max + 0.5 * s)


def _decorate(ax, safe_zone: SafeZone | None, designation: Designation | None):
    if safe_zone is not None:
        ax.add_patch(Rectangle((safe_zone.x_min, safe_zone.y_min),
                               safe_zone.x_max - safe_zone.x_min, safe_zone.y_max - safe_zone.y_min,
                               fill=False, ec="yellow", lw=1.8, label="safe zone"))
    if designation is not None and designation.ok:
        ax.plot(designation.x_m, designation.y_m, marker="*", ms=16, mfc="red", mec="white",
                mew=1.2, ls="none", label=f"target ({designation.strategy})")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")


def plot_map(ax, dem: Dem, values: np.ndarray, title: str, unit: str, *, cmap="viridis",
             vmin=None, vmax=None, safe_zone=None, designation=None):
    """Draw one (rows, cols) map on the DEM's grid with a colour bar."""
    im = ax.imshow(np.ma.masked_invalid(values), origin="lower", extent=_extent(dem),
                   cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    cb = ax.figure.colorbar(im, ax=ax, shrink=0.85)
    cb.set_label(unit)
    ax.set_title(title)
    _decorate(ax, safe_zone, designation)
    return im


def plot_points(ax, points: np.ndarray, title: str = "Lidar measurement", *, safe_zone=None,
                max_points: int = 200_000):
    """Scatter of the measured points coloured by elevation."""
    step = max(1, points.shape[0] // max_points)
    p = points[::step]
    size = float(np.clip(4e4 / max(p.shape[0], 1), 0.3, 6.0))
    sc = ax.scatter(p[:, 0], p[:, 1], c=p[:, 2], s=size, cmap="terrain", linewidths=0)
    cb = ax.figure.colorbar(sc, ax=ax, shrink=0.85)
    cb.set_label("z [m]")
    ax.set_title(title)
    _decorate(ax, safe_zone, None)
    return sc


def _panels(result, reference: Dem | None, points, safe_zone):
    """(name, title, draw-function) for each figure."""
    dem = result.dem
    maps = result.maps
    des = result.designation
    pl = result.planes
    out = []
    if reference is not None:
        out.append(("reference_dem", "Reference DEM", lambda ax: plot_map(
            ax, reference, reference.z_m, "Reference DEM (truth)", "z [m]", cmap="terrain",
            safe_zone=safe_zone)))
    if points is not None:
        out.append(("lidar_points", "Lidar measurement", lambda ax: plot_points(
            ax, points, safe_zone=safe_zone)))
    out += [
        ("dem", "Uniform DEM", lambda ax: plot_map(ax, dem, dem.z_m, "Uniform DEM (regridded)",
                                                    "z [m]", cmap="terrain", safe_zone=safe_zone)),
        ("smooth_planes", "Smooth planes", lambda ax: plot_map(
            ax, dem, pl.z_smooth_m, "DEM of smooth planes", "z [m]", cmap="terrain",
            safe_zone=safe_zone)),
        ("slope", "Slope", lambda ax: plot_map(ax, dem, pl.slope_deg, "Slope", "slope [deg]",
                                               cmap="magma", vmin=0, safe_zone=safe_zone)),
        ("roughness", "Roughness", lambda ax: plot_map(ax, dem, pl.roughness_m, "Roughness",
                                                       "roughness [m]", cmap="magma", vmin=0,
                                                       safe_zone=safe_zone)),
        ("dtnr", "DTNR cost", lambda ax: plot_map(ax, dem, maps.dtnr, "DTNR cost",
                                                  "cost [-]", vmin=0, vmax=1, safe_zone=safe_zone)),
        ("dtns", "DTNS cost", lambda ax: plot_map(ax, dem, maps.dtns, "DTNS cost",
                                                  "cost [-]", vmin=0, vmax=1, safe_zone=safe_zone)),
        ("cost", "Integrated cost", lambda ax: plot_map(
            ax, dem, maps.integrated, f"Integrated cost ({maps.strategy.name})", "cost [-]",
            vmin=0, vmax=1, safe_zone=safe_zone, designation=des)),
    ]
    if getattr(result, "safety", None) is not None:
        what = ("P(safe): geometry x unresolved rocks" if getattr(result, "assessment", None) is not None
                else "Lander P(safe)")
        out.append(("p_safe", "P(safe)", lambda ax: plot_map(
            ax, dem, result.p_safe, f"{what} ({result.safety.lander.name})", "P(safe) [-]",
            cmap="RdYlGn", vmin=0, vmax=1, safe_zone=safe_zone, designation=des)))
    return out


def overview_figure(result, *, reference: Dem | None = None, points=None,
                    safe_zone: SafeZone | None = None):
    """All panels on one figure (the README picture)."""
    return _overview(result, _panels(result, reference, points, safe_zone))[0]


#: overview panel cell (width, height) and the margins inside it for tick labels, axis
#: labels, title and the colour bar's labels (left, right, bottom, top), inches
_CELL_IN = (5.2, 4.4)
_MARGIN_IN = (0.8, 0.75, 0.55, 0.35)
_HEAD_IN = 0.45


def _overview(result, panels):
    """The overview figure and, per panel, its cell ``(x0, y0, x1, y1)`` in figure inches.

    A fixed layout (every panel has the same labels) instead of ``tight_layout``, which
    measured every tick label of every panel and took as long as drawing the figure.
    """
    ncols = 3
    nrows = int(np.ceil(len(panels) / ncols))
    cw, ch = _CELL_IN
    ml, mr, mb, mt = _MARGIN_IN
    W, H = cw * ncols, ch * nrows + _HEAD_IN
    fig = plt.figure(figsize=(W, H))
    cells = []
    for k, (name, _, draw) in enumerate(panels):
        r, c = divmod(k, ncols)
        x0, y0 = c * cw, H - _HEAD_IN - (r + 1) * ch
        ax = fig.add_axes(((x0 + ml) / W, (y0 + mb) / H, (cw - ml - mr) / W, (ch - mb - mt) / H))
        draw(ax)
        ax.title.set_fontsize(11)
        if name == "cost" and result.designation.ok:
            ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
        cells.append((x0, y0, x0 + cw, y0 + ch))
    d = result.designation
    head = ("no safe site" if not d.ok else
            f"target ({d.x_m:.1f}, {d.y_m:.1f}) m, cost {d.cost:.3f}, slope {d.slope_deg:.2f} deg, "
            f"roughness {d.roughness_m:.3f} m")
    fig.suptitle(f"lunarhda: {result.maps.strategy.name}: {head}", fontsize=13, y=1.0 - 0.12 / H, va="top")
    return fig, cells


def _write_png(path: str, rgba: np.ndarray) -> str:
    from PIL import Image

    with atomic_output(path) as tmp:
        # compress_level 1: a few percent larger files, written several times faster
        Image.fromarray(rgba[..., :3]).save(tmp, format="png", compress_level=1)
    return os.path.basename(path)


def save_figures(out_dir: str, result, *, reference: Dem | None = None, points=None,
                 safe_zone: SafeZone | None = None, dpi: int = 110) -> list[str]:
    """Write one PNG per panel plus ``overview.png``; returns the file names.

    The overview is drawn once, at ``dpi``, and each panel's PNG is its part of that
    picture (the axes with their title, labels, legend and colour bar): one layout and
    one rendering instead of one per panel (``benchmarks/bench_cli.py``, warm: the 10 k-point
    cloud's figures 2.4 s -> 0.65 s, the Kinect frame's 3.9 s -> 1.1 s).
    """
    panels = _panels(result, reference, points, safe_zone)
    fig, cells = _overview(result, panels)
    fig.set_dpi(dpi)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    height = rgba.shape[0]
    names = []
    for (name, _, _), (x0, y0, x1, y1) in zip(panels, cells):
        # figure inches grow upwards, image rows downwards
        r0, r1 = height - int(round(y1 * dpi)), height - int(round(y0 * dpi))
        names.append(_write_png(os.path.join(out_dir, f"{name}.png"),
                                rgba[max(0, r0):r1, int(round(x0 * dpi)):int(round(x1 * dpi))]))
    names.append(_write_png(os.path.join(out_dir, "overview.png"), rgba))
    plt.close(fig)
    return names


def campaign_figures(out_dir: str, rows: list[dict], scenarios: dict) -> list[str]:
    """The designated points of every run on each terrain (thesis Figures 3.8-3.12).

    Parameters
    ----------
    out_dir : str
    rows : list of dict
        Per-run records of ``montecarlo.COLUMNS`` (``terrain``, ``strategy``,
        ``status``, ``x_m``, ``y_m``, ``run``).
    scenarios : dict
        Terrain name -> ``Scenario`` (reference DEM and safe zone).

    Returns
    -------
    list of str
        ``fig_<terrain>.png`` for each terrain, then ``campaign.png`` (all of them).
    """
    names = []
    terr = list(scenarios)
    ncol = min(3, len(terr))
    nrow = int(math.ceil(len(terr) / ncol))
    big, axes = plt.subplots(nrow, ncol, figsize=(5.3 * ncol, 4.8 * nrow), squeeze=False)
    for k, t in enumerate(terr):
        sc = scenarios[t]
        tr = [r for r in rows if r["terrain"] == t]
        fig, ax = plt.subplots(figsize=(6.4, 5.6))
        for a in (ax, axes.ravel()[k]):
            im = a.imshow(sc.dem.z_m, origin="lower", extent=_extent(sc.dem), cmap="gray",
                          interpolation="nearest")
            a.figure.colorbar(im, ax=a, shrink=0.8).set_label("z [m]")
            z = sc.safe_zone
            a.add_patch(Rectangle((z.x_min, z.y_min), z.x_max - z.x_min, z.y_max - z.y_min, fill=False,
                                  ec="yellow", lw=1.8, label="safe zone"))
            # one marker per margin policy (the thesis's algorithm, margin none, first where it ran)
            groups = list(dict.fromkeys((r.get("algorithm", "ours"), r.get("margin", "none")) for r in tr))
            thesis = any(g == "thesis" for g, _ in groups)
            for st in STRATEGIES:
                for mk, (g, m) in zip("o^sDv", groups):
                    pts = [(r["x_m"], r["y_m"]) for r in tr if r["strategy"] == st and r["status"] == "ok"
                           and (r.get("algorithm", "ours"), r.get("margin", "none")) == (g, m)]
                    if pts:
                        p = np.array(pts)
                        tag = "" if g == "thesis" or (m == "none" and not thesis) else \
                            (", ours" if thesis else "") + f", margin {m}"
                        a.scatter(p[:, 0], p[:, 1], s=14, c=STRATEGY_COLOURS[st], marker=mk,
                                  label=STRATEGIES[st].label + tag, edgecolors="k", linewidths=0.3)
            a.set_title(f"{t}: {len({r['run'] for r in tr})} runs")
            a.set_xlabel("x [m]")
            a.set_ylabel("y [m]")
            a.set_aspect("equal")
        ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
        fig.tight_layout()
        names.append(_save(fig, os.path.join(out_dir, f"fig_{t}.png"), 100))
    for a in axes.ravel()[len(terr):]:
        a.axis("off")
    axes.ravel()[0].legend(loc="upper left", fontsize=7, framealpha=0.8)
    big.suptitle("Designated landing points of every run (Figures 3.8-3.12)")
    big.tight_layout()
    names.append(_save(big, os.path.join(out_dir, "campaign.png"), 70))
    return names


def experiment_figures(out_dir: str, dem: Dem, results: list, *,
                       model_size_m: tuple[float, float]) -> list[str]:
    """The quadrotor flights: trajectories, the TOF frame, the cost maps (thesis chapter 4).

    Parameters
    ----------
    out_dir : str
    dem : Dem
        The true surface model.
    results : list of experiment.MissionResult
    model_size_m : (float, float), m
        The model's x and y extent (the top view shows it, and the pad below it).

    Returns
    -------
    list of str
        ``trajectories.png``, ``tof_points.png``, ``cost_maps.png``.
    """
    size_x, size_y = model_size_m
    colours = STRATEGY_COLOURS
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 5))
    im = a1.imshow(dem.z_m, origin="lower", extent=_extent(dem), cmap="terrain")
    fig.colorbar(im, ax=a1, shrink=0.8).set_label("z [m]")
    for r in results:
        tr = r.trajectory
        a1.plot(tr[:, 1], tr[:, 2], color=colours.get(r.strategy, "k"), lw=1, alpha=0.7)
        if r.touchdown_xy_m:
            a1.plot(*r.touchdown_xy_m, marker="o" if r.safe else "x", ms=8, mec="k",
                    color=colours.get(r.strategy, "k"), ls="none")
        a2.plot(tr[:, 2], tr[:, 3], color=colours.get(r.strategy, "k"), lw=1, alpha=0.7)
    for st, c in colours.items():
        a1.plot([], [], color=c, label=st)
    a1.legend(fontsize=8, loc="upper right")
    a1.set_title("Top view: trajectories and touchdowns (o safe, x unsafe)")
    a1.set_xlabel("x [m]")
    a1.set_ylabel("y [m]")
    a1.set_xlim(-0.2, size_x + 0.2)
    a1.set_ylim(-0.6, size_y + 0.2)
    a1.set_aspect("equal")
    a2.plot(dem.y_m, dem.z_m[:, dem.shape[1] // 2], color="k", lw=2, label="surface (x = centre)")
    a2.set_title("Side view (y, z)")
    a2.set_xlabel("y [m]")
    a2.set_ylabel("z [m]")
    a2.legend(fontsize=8)
    fig.tight_layout()
    names = [_save(fig, os.path.join(out_dir, "trajectories.png"), 100)]

    fig, ax = plt.subplots(figsize=(6.4, 5))
    p = results[0].frame_points
    sc = ax.scatter(p[:, 0], p[:, 1], c=p[:, 2], s=1, cmap="terrain")
    fig.colorbar(sc, ax=ax).set_label("z [m]")
    ax.set_title("SR4000 frame at 2 m (level frame)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    names.append(_save(fig, os.path.join(out_dir, "tof_points.png"), 100))

    firsts = {}
    for r in results:
        firsts.setdefault(r.strategy, r)
    fig, axes = plt.subplots(1, len(firsts), figsize=(4.6 * len(firsts), 4), squeeze=False)
    for ax, (st, r) in zip(axes[0], firsts.items()):
        h = r.hda
        im = ax.imshow(h.maps.integrated, origin="lower", extent=_extent(h.dem), vmin=0, vmax=1)
        if r.target_xy_m:
            ax.plot(*r.target_xy_m, marker="*", ms=14, mfc="red", mec="w", ls="none")
        ax.set_title(f"{st}: integrated cost")
        ax.set_aspect("equal")
        fig.colorbar(im, ax=ax, shrink=0.8).set_label("cost [-]")
    fig.tight_layout()
    names.append(_save(fig, os.path.join(out_dir, "cost_maps.png"), 90))
    return names


def plot_region_sites(path, elevation_m: np.ndarray, cost: np.ndarray,
                      extent: tuple[float, float, float, float], sites, *,
                      spacing_m: float, title: str = "", dpi: int = 100,
                      figsize: tuple[float, float] = (8.0, 7.0)) -> str:
    """Quick-look of a landing region: shaded relief, integrated cost, ranked sites.

    Parameters
    ----------
    path : str
        PNG to write (atomically).
    elevation_m, cost : (rows, cols) float arrays
        A decimated sample of the DTM (m, NaN = unknown) and of the integrated cost,
        rows growing with y and columns with x.
    extent : (x_min, x_max, y_min, y_max)
        Map coordinates covered, m.
    sites : sequence of (rank, x, y)
    spacing_m : float
        Sample spacing (for the hill shading's slopes).
    """
    from matplotlib.colors import LightSource

    z = np.asarray(elevation_m, dtype=float)
    known = np.isfinite(z)
    filled = np.where(known, z, np.nanmean(z) if known.any() else 0.0)
    shade = LightSource(azdeg=315, altdeg=35).hillshade(filled, vert_exag=3.0, dx=spacing_m,
                                                        dy=spacing_m)
    fig, ax = plt.subplots(figsize=figsize)
    ax.imshow(np.ma.masked_array(shade, ~known), origin="lower", extent=extent, cmap="gray",
              vmin=0, vmax=1, interpolation="bilinear")
    im = ax.imshow(np.ma.masked_invalid(np.where(known, cost, np.nan)), origin="lower",
                   extent=extent, cmap="RdYlGn_r", vmin=0.0, vmax=1.0, alpha=0.45,
                   interpolation="nearest")
    ax.set_facecolor("magenta")          # unknown cells show through as magenta
    cb = fig.colorbar(im, ax=ax, shrink=0.82)
    cb.set_label("integrated cost [-] (unknown: magenta)")
    for rank, x, y in sites:
        ax.plot(x, y, marker="o", ms=11, mfc="none", mec="white", mew=2.2, ls="none")
        ax.plot(x, y, marker="o", ms=11, mfc="none", mec="black", mew=0.8, ls="none")
        ax.annotate(str(rank), (x, y), xytext=(6, 6), textcoords="offset points", color="white",
                    fontsize=10, fontweight="bold",
                    bbox=dict(boxstyle="round,pad=0.15", fc="black", ec="none", alpha=0.6))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.set_title(title or "landing region", fontsize=11)
    fig.tight_layout()
    _save(fig, path, dpi)
    return path
