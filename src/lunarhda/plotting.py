"""Figures like thesis Figures 3.3-3.7 (matplotlib, Agg backend, PNG).

Every map is drawn in metres with ``origin="lower"`` (row grows with y, as in the DEM
arrays) and a colour bar with units.
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from .designation import Designation  # noqa: E402
from .terrain import Dem, SafeZone  # noqa: E402

__all__ = ["plot_map", "plot_points", "overview_figure", "save_figures"]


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
    return out


def overview_figure(result, *, reference: Dem | None = None, points=None,
                    safe_zone: SafeZone | None = None):
    """All panels on one figure (the README picture)."""
    panels = _panels(result, reference, points, safe_zone)
    ncols = 3
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 4.4 * nrows))
    for ax, (_, _, draw) in zip(axes.ravel(), panels):
        draw(ax)
        ax.title.set_fontsize(11)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    d = result.designation
    head = ("no safe site" if not d.ok else
            f"target ({d.x_m:.1f}, {d.y_m:.1f}) m, cost {d.cost:.3f}, slope {d.slope_deg:.2f} deg, "
            f"roughness {d.roughness_m:.3f} m")
    fig.suptitle(f"lunarhda: {result.maps.strategy.name}: {head}", fontsize=13)
    fig.tight_layout()
    return fig


def save_figures(out_dir: str, result, *, reference: Dem | None = None, points=None,
                 safe_zone: SafeZone | None = None, dpi: int = 110) -> list[str]:
    """Write one PNG per panel plus ``overview.png``; returns the file names."""
    names = []
    for name, _, draw in _panels(result, reference, points, safe_zone):
        fig, ax = plt.subplots(figsize=(6.4, 5.2))
        draw(ax)
        if name == "cost" and result.designation.ok:
            ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
        fig.tight_layout()
        fig.savefig(os.path.join(out_dir, f"{name}.png"), dpi=dpi)
        plt.close(fig)
        names.append(f"{name}.png")
    fig = overview_figure(result, reference=reference, points=points, safe_zone=safe_zone)
    fig.savefig(os.path.join(out_dir, "overview.png"), dpi=80)
    plt.close(fig)
    names.append("overview.png")
    return names
