"""The five Monte Carlo terrains of thesis section 3.3 (Tables 3.2-3.4).

Each is a 100 m x 100 m reference DEM at 0.1 m with a declared safe zone, the same
rectangle middle-right as in Figure 3.3 (x 62-80 m, y 41-59 m), made gentle and
rock-free:

* ``steep``: a flat plain with regularly spaced rock-shaped mounds and an escarpment:
  the "terrain with extreme slope change" of 3.3.1.
* ``rough``: a dense rock field with metre-scale roughness and no slants (3.3.2).
* ``lunar-steep``, ``lunar-rough``, ``lunar-smooth``: "modified LOLA data ...
  horizontal and vertical dimension scaled down" (3.2): crops of the real LRO/LOLA
  south-pole DEM shipped in ``lunarhda/data`` (about 38 km each), resampled (bicubic)
  to 0.1 m over 100 m and scaled vertically to the relief of Table 3.2, then given
  rocks from the Golombek & Rapp (1997) rock-abundance model and small craters.

The thesis does not publish its terrains; these are built so that the slope and
roughness our own pipeline measures land near Table 3.2 (the Monte Carlo report shows
ours beside the thesis's).

``EXTRA_SCENARIOS`` are terrains the thesis does not have, built to test what the grid
can barely see (issue 14, ``lunarhda.detection``, ``lunarhda.margins``):

* ``rock-carpet``, ``rock-carpet-sparse``, ``rock-carpet-dense``: a smooth 2 deg plain
  carpeted with round-ish rocks 0.30-0.45 m tall and 1.6-2.4 times as wide (near the
  0.3 m tolerance, under the 0.875 m Table 3.1 cell) covering 5, 2 and 8 % of the
  area, with one 15 m patch kept clear (``CARPET_ZONE``).
* ``rolling``: rolling ground whose slope over 5 m runs from about 3 to 7 deg around
  the 5 deg tolerance (a 5 deg tilt plus a random field), with a 2 % carpet of the same
  rocks; one 15 m patch (and a footprint's reach around it) levelled to its own plane
  (at most 2 deg) and cleared.
* ``crater-rim``: a 1.5 deg plain with two degraded craters (40 m and 18 m, rims a
  fiftieth of the diameter high: 4-7 deg outer flanks, near the tolerance), whose ejecta
  (out to 1.6 radii) hold sparse rocks just over the tolerance (0.30-0.39 m, 1.5 % cover;
  0.2 % elsewhere); one clear 15 m patch away from the rims.

Their declared patches are truly safe by the disc rule everywhere (``truth``): no rock
within a footprint's reach of the patch, and a plane under 2 deg; the tests check it.

Golombek & Rapp (1997), "Size-frequency distributions of rocks on Mars and Earth
analog sites", JGR 102(E2): the cumulative fractional area covered by rocks of
diameter >= D is ``F_k(D) = k exp(-q(k) D)`` with ``q(k) = 1.79 + 0.152 / k``.
"""
from __future__ import annotations

import functools
import os

import numpy as np
from scipy import ndimage

from ._validate import as_rng, in_range, one_of, positive
from .terrain import Dem, SafeZone, Scenario, add_craters, add_rocks, add_roughness

__all__ = ["SCENARIOS", "EXTRA_SCENARIOS", "ALL_SCENARIOS", "CARPET_ZONE", "THESIS_TABLE_3_2", "THESIS_TABLE_3_3",
           "THESIS_TABLE_3_4", "make_scenario", "golombek_rapp_diameters",
           "scenario_from_dem", "LOLA_PATH"]

LOLA_PATH = os.path.join(os.path.dirname(__file__), "data", "lola_dem_south.tif")
SAFE_ZONE = SafeZone(62.0, 41.0, 80.0, 59.0)
SCENARIOS = ("steep", "rough", "lunar-steep", "lunar-rough", "lunar-smooth")
#: terrains beyond the thesis (module docstring); not in ``--all``
EXTRA_SCENARIOS = ("rock-carpet", "rock-carpet-sparse", "rock-carpet-dense", "rolling", "crater-rim")
ALL_SCENARIOS = SCENARIOS + EXTRA_SCENARIOS
#: the clear patch of the carpets and of the rolling ground
CARPET_ZONE = SafeZone(30.0, 55.0, 45.0, 70.0)
_CARPET_COVER = {"rock-carpet": 0.05, "rock-carpet-sparse": 0.02, "rock-carpet-dense": 0.08, "rolling": 0.02}

# The thesis's values (../shared/reference/thesis.md, section 3.3.4), the only copy in the
# code: the reports and the README's tables read them from here.
#: Table 3.2 of the thesis (p. 36): mean roughness (m) and slope (deg)
THESIS_TABLE_3_2 = {"steep": (0.04, 43.1), "rough": (0.22, 17.4), "lunar-steep": (0.05, 36.1),
                    "lunar-rough": (0.08, 14.8), "lunar-smooth": (0.02, 8.5)}
#: Table 3.3 (p. 37): safe-landing probability (%) per strategy (``hazards.THESIS_STRATEGIES`` order)
THESIS_TABLE_3_3 = {"steep": (88, 100, 100, 100), "rough": (98, 100, 100, 100),
                    "lunar-steep": (92, 98, 100, 100), "lunar-rough": (92, 100, 100, 100),
                    "lunar-smooth": (42, 100, 100, 100)}
#: Table 3.4 (p. 37): RMSE (m) of the target to the safe-zone centre per strategy
THESIS_TABLE_3_4 = {"steep": (5.3, 3.8, 0.9, 1.7), "rough": (29.6, 0.3, 4.9, 0.4),
                    "lunar-steep": (15.5, 9.9, 5.4, 4.1), "lunar-rough": (14.5, 4.1, 5.2, 4.1),
                    "lunar-smooth": (32.1, 15.4, 5.4, 5.4)}

# LOLA crops (row, col of the top-left pixel, 24 x 24 px) and vertical scale factors
_LOLA = {
    "lunar-steep": dict(crop=(232, 460), relief_m=65.0, rock_k=0.03, craters=6, rough_m=0.01),
    "lunar-rough": dict(crop=(664, 76), relief_m=16.5, rock_k=0.25, craters=10, rough_m=0.05),
    "lunar-smooth": dict(crop=(556, 520), relief_m=18.0, rock_k=0.02, craters=4, rough_m=0.005),
}
_CROP_PX = 24
_DESCRIPTIONS = {
    "steep": "flat plain with regularly spaced 52 deg pyramidal mounds (extreme slope change)",
    "rough": "hummocky rock field without abrupt slants",
    "lunar-steep": "LOLA crop, 65 m relief over 100 m, Golombek-Rapp rocks k = 0.03",
    "lunar-rough": "LOLA crop, 16.5 m relief, Golombek-Rapp rocks k = 0.25, craters",
    "lunar-smooth": "LOLA crop, 18 m relief over gentle ground, few rocks (k = 0.02)",
    "rock-carpet": "2 deg plain, rocks 0.30-0.45 m tall covering 5 %, one clear 15 m patch",
    "rock-carpet-sparse": "2 deg plain, rocks 0.30-0.45 m tall covering 2 %, one clear 15 m patch",
    "rock-carpet-dense": "2 deg plain, rocks 0.30-0.45 m tall covering 8 %, one clear 15 m patch",
    "rolling": "rolling ground, 3-7 deg slopes over 5 m, 2 % of 0.30-0.45 m rocks, one levelled 15 m patch",
    "crater-rim": "degraded 40 m and 18 m craters on a 1.5 deg plain, their ejecta strewn with sparse 0.30-0.39 m "
                  "rocks, one clear 15 m patch",
}


def golombek_rapp_diameters(rng, area_m2: float, k: float, d_min_m: float = 0.3,
                            d_max_m: float = 3.0) -> np.ndarray:
    """Rock diameters for rock abundance ``k`` (fraction of area covered by all rocks).

    The number density follows from ``F_k``: rocks in ``[D, D + dD]`` cover
    ``-dF_k`` of the area, i.e. ``n(D) dD = -dF_k / (pi D^2 / 4)``. Diameters are drawn
    by inverse transform of the truncated cumulative number on a fine grid; the count is
    Poisson.

    Returns
    -------
    (K,) float array, m
    """
    rng = as_rng(rng)
    in_range("k", k, 0.0, 1.0, lo_open=True, hi_open=True)
    q = 1.79 + 0.152 / k
    D = np.linspace(positive("d_min_m", d_min_m), positive("d_max_m", d_max_m), 2000)
    dens = k * q * np.exp(-q * D) / (np.pi * D ** 2 / 4.0)        # rocks per m^2 per m
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(D))])
    n = rng.poisson(cum[-1] * positive("area_m2", area_m2))
    return np.interp(rng.random(n) * cum[-1], cum, D)


def _gentle_safe_zone(dem: Dem, zone: SafeZone, margin_m: float = 4.0) -> Dem:
    """Blend the terrain in and around the zone into its own least-squares plane.

    Inside the zone the surface becomes that plane (gentle by construction: the plane is
    tilted at most 2 deg) and the blend fades out over ``margin_m``.
    """
    X, Y = np.meshgrid(dem.x_m, dem.y_m)
    inside = zone.contains(X, Y)
    A = np.column_stack([X[inside], Y[inside], np.ones(inside.sum())])
    coef, *_ = np.linalg.lstsq(A, dem.z_m[inside], rcond=None)
    g = np.hypot(coef[0], coef[1])
    limit = np.tan(np.deg2rad(2.0))
    if g > limit:
        coef[:2] *= limit / g
        coef[2] = np.mean(dem.z_m[inside] - coef[0] * X[inside] - coef[1] * Y[inside])
    pl = coef[0] * X + coef[1] * Y + coef[2]
    dx = np.maximum(np.maximum(zone.x_min - X, X - zone.x_max), 0.0)
    dy = np.maximum(np.maximum(zone.y_min - Y, Y - zone.y_max), 0.0)
    w = np.clip(1.0 - np.hypot(dx, dy) / margin_m, 0.0, 1.0)
    w = w * w * (3 - 2 * w)  # smoothstep
    return dem.with_z(w * pl + (1.0 - w) * dem.z_m)


def _rocks(dem, rng, zone, diameters, height_ratio=(0.3, 0.5)):
    c = rng.uniform(0.0, dem.extent_m[1], size=(diameters.size, 2))
    keep = zone.clear_of(c, 0.5 * diameters + 0.5)
    d, c = diameters[keep], c[keep]
    return add_rocks(dem, c, d, d * rng.uniform(*height_ratio, size=d.size),
                     axis_ratio=rng.uniform(0.6, 1.0, size=d.size),
                     rotation_rad=rng.uniform(0.0, np.pi, size=d.size)), int(d.size)


@functools.lru_cache(maxsize=1)
def _lola() -> np.ndarray:
    import rasterio

    with rasterio.open(LOLA_PATH) as src:
        z = src.read(1, masked=True).astype(float).filled(np.nan)
    return z


def _steep(rng, n, s):
    # rock-shaped mounds on a flat plain: square pyramids with 52 deg faces, 18 m wide,
    # every 20 m on a lattice except around the safe zone; their planar faces give extreme
    # slope with little roughness, and the slope changes abruptly at ridges and toes
    pitch, radius, angle = 20.0, 9.0, np.deg2rad(52.0)
    X, Y = np.meshgrid(s * np.arange(n), s * np.arange(n))
    cx = (np.floor(X / pitch) + 0.5) * pitch
    cy = (np.floor(Y / pitch) + 0.5) * pitch
    d = np.maximum(np.abs(X - cx), np.abs(Y - cy))
    z = np.clip(np.tan(angle) * (radius - d), 0.0, None)
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    z.ravel()[~SAFE_ZONE.clear_of(centres, 0.0)] = 0.0   # only the mound in the zone
    dem = add_roughness(Dem(z, s), rng, 0.01, 0.3)
    g = np.arange(0.5 * pitch, 100.0, pitch)
    lattice = np.array([(a, b) for a in g for b in g])
    return dem, {"mounds": int(SAFE_ZONE.clear_of(lattice, 0.0).sum())}


def _rough(rng, n, s):
    dem = Dem(np.zeros((n, n)), s)
    dem = add_roughness(dem, rng, 1.5, 4.0)      # hummocky ground, no abrupt slants
    dem = add_roughness(dem, rng, 0.3, 0.8)
    d = rng.uniform(0.8, 2.2, size=int(0.16 * 1e4))
    dem, k = _rocks(dem, rng, SAFE_ZONE, d, (0.25, 0.45))
    return dem, {"rocks": k}


def _lunar(name, rng, n, s):
    p = _LOLA[name]
    r0, c0 = p["crop"]
    crop = _lola()[r0:r0 + _CROP_PX, c0:c0 + _CROP_PX]
    if not np.isfinite(crop).all():
        raise ValueError(f"LOLA crop {p['crop']} has nodata")
    crop = crop - crop.mean()
    z = ndimage.zoom(crop, n / _CROP_PX, order=3, mode="nearest")[:n, :n]
    z = z / np.ptp(z) * p["relief_m"]
    dem = Dem(z, s)
    cr = rng.uniform(0.0, 100.0, size=(p["craters"], 2))
    cd = rng.uniform(3.0, 10.0, size=p["craters"])
    keep = SAFE_ZONE.clear_of(cr, 1.5 * cd)
    dem = add_craters(dem, cr[keep], cd[keep])
    dem = add_roughness(dem, rng, p["rough_m"], 0.3)
    dem, k = _rocks(dem, rng, SAFE_ZONE, golombek_rapp_diameters(rng, 1e4, p["rock_k"], 0.3, 3.0))
    return dem, {"lola_crop_px": [r0, c0, _CROP_PX], "relief_m": p["relief_m"],
                 "rock_abundance_k": p["rock_k"], "rocks": k, "craters": int(keep.sum())}


def _carpet(dem: Dem, rng, zone: SafeZone, cover: float):
    """Rocks 0.30-0.45 m tall, 1.6-2.4 times as wide, covering ``cover`` of the area
    outside ``zone`` (and out of a square footprint's reach of it: 3.6 m)."""
    H = rng.uniform(0.30, 0.45, size=200_000)
    D = H * rng.uniform(1.6, 2.4, size=H.size)
    area = (dem.extent_m[1] - dem.extent_m[0]) * (dem.extent_m[3] - dem.extent_m[2])
    k = int(np.searchsorted(np.cumsum(0.25 * np.pi * D * D * rng.uniform(0.6, 1.0, size=D.size)), cover * area))
    H, D = H[:k], D[:k]
    c = rng.uniform(0.0, dem.extent_m[1], size=(k, 2))
    keep = zone.clear_of(c, 0.5 * D + 3.6)
    ratio = rng.uniform(0.6, 1.0, size=k)
    dem = add_rocks(dem, c[keep], D[keep], H[keep], axis_ratio=ratio[keep],
                    rotation_rad=rng.uniform(0.0, np.pi, size=k)[keep])
    return dem, int(keep.sum())


def _carpet_plain(name, rng, n, s):
    X, Y = np.meshgrid(s * np.arange(n), s * np.arange(n))
    g = np.tan(np.deg2rad(2.0))
    dem = add_roughness(Dem(g * (0.8 * X + 0.6 * Y), s), rng, 0.005, 0.3)
    dem, k = _carpet(dem, rng, CARPET_ZONE, _CARPET_COVER[name])
    return dem, {"rocks": k, "rock_cover": _CARPET_COVER[name], "plain_slope_deg": 2.0}


def _rolling(rng, n, s):
    # a 5 deg regional tilt plus a Gaussian random field of 12 m correlation whose slope
    # over the 5 m footprint is 1.5 deg per axis (1 sigma): slopes of about 3 to 7 deg
    base = add_roughness(Dem(np.zeros((n, n)), s), rng, 1.0, 12.0)
    w = int(round(5.0 / s))
    gy, gx = np.gradient(ndimage.uniform_filter(base.z_m, w), s)
    scale = np.tan(np.deg2rad(1.5)) / float(np.sqrt(0.5 * np.mean(gx * gx + gy * gy)))
    X, Y = np.meshgrid(s * np.arange(n), s * np.arange(n))
    t = np.tan(np.deg2rad(5.0))
    dem = base.with_z(base.z_m * scale + t * (0.6 * X - 0.8 * Y))
    z = CARPET_ZONE
    # level the patch and a footprint's reach around it, so that every touchdown in the
    # declared patch is truly safe; the blend fades out over 6 m beyond
    dem = _gentle_safe_zone(dem, SafeZone(z.x_min - 3.6, z.y_min - 3.6, z.x_max + 3.6, z.y_max + 3.6),
                            margin_m=6.0)
    dem, k = _carpet(dem, rng, CARPET_ZONE, _CARPET_COVER["rolling"])
    return dem, {"rocks": k, "rock_cover": _CARPET_COVER["rolling"], "regional_slope_deg": 5.0,
                 "rolling_slope_sigma_deg": 1.5}


def _crater_rim(rng, n, s):
    X, Y = np.meshgrid(s * np.arange(n), s * np.arange(n))
    g = np.tan(np.deg2rad(1.5))
    dem = add_roughness(Dem(g * (0.6 * X - 0.8 * Y), s), rng, 0.01, 0.5)
    centres = np.array([[72.0, 32.0], [22.0, 22.0]])
    diam = np.array([40.0, 18.0])
    dem = add_craters(dem, centres, diam, depth_ratio=0.08, rim_ratio=0.02)
    area = (dem.extent_m[1] - dem.extent_m[0]) * (dem.extent_m[3] - dem.extent_m[2])
    H = rng.uniform(0.30, 0.39, size=20_000)
    D = H * rng.uniform(1.8, 2.4, size=H.size)
    c = rng.uniform(0.0, dem.extent_m[1], size=(H.size, 2))
    # ejecta: 1.5 % cover between the rim and 1.6 radii, 0.2 % elsewhere (thinned by rank)
    r_rel = np.min(np.hypot(c[:, None, 0] - centres[None, :, 0], c[:, None, 1] - centres[None, :, 1])
                   / (0.5 * diam[None, :]), axis=1)
    ejecta = (r_rel >= 0.9) & (r_rel <= 1.6)
    cover = np.where(ejecta, 0.015, 0.002)
    ann = sum(np.pi * ((1.6 * 0.5 * d) ** 2 - (0.9 * 0.5 * d) ** 2) for d in diam)
    share = np.where(ejecta, ann / area, 1.0 - ann / area)
    # keep each rock with the probability that makes its region's cover right
    a_rock = 0.25 * np.pi * D * D
    keep = rng.random(H.size) < cover * area * share / (a_rock.mean() * H.size * share)
    keep &= CARPET_ZONE.clear_of(c, 0.5 * D + 3.6)
    dem = add_rocks(dem, c[keep], D[keep], H[keep], axis_ratio=rng.uniform(0.6, 1.0, size=int(keep.sum())),
                    rotation_rad=rng.uniform(0.0, np.pi, size=int(keep.sum())))
    return dem, {"rocks": int(keep.sum()), "craters_m": diam.tolist(), "ejecta_cover": 0.015,
                 "background_cover": 0.002}


def make_scenario(name: str, rng=0, *, cell_size_m: float = 0.1) -> Scenario:
    """Build one of ``ALL_SCENARIOS`` (seeded; 100 m at ``cell_size_m``)."""
    one_of("terrain", name, ALL_SCENARIOS)
    rng = as_rng(rng)
    s = positive("cell_size_m", cell_size_m)
    n = int(round(100.0 / s))
    if name in EXTRA_SCENARIOS:
        dem, params = (_rolling(rng, n, s) if name == "rolling" else _crater_rim(rng, n, s) if name == "crater-rim"
                       else _carpet_plain(name, rng, n, s))
        return Scenario(name, dem.with_z(dem.z_m + 5.0), CARPET_ZONE, _DESCRIPTIONS[name], params)
    if name == "steep":
        dem, params = _steep(rng, n, s)
    elif name == "rough":
        dem, params = _rough(rng, n, s)
    else:
        dem, params = _lunar(name, rng, n, s)
    dem = _gentle_safe_zone(dem, SAFE_ZONE)
    dem = dem.with_z(dem.z_m + 5.0)  # Figure 3.6: elevations of about 5 to 6.5 m
    return Scenario(name, dem, SAFE_ZONE, _DESCRIPTIONS[name], params)


def scenario_from_dem(path: str, safe_zone: SafeZone, name: str | None = None) -> Scenario:
    """A user DEM (GeoTIFF or .npy) with a safe zone given in its coordinates."""
    from .io import read_dem

    dem = read_dem(path)
    x0, x1, y0, y1 = dem.extent_m
    if not (x0 <= safe_zone.x_min and safe_zone.x_max <= x1 and y0 <= safe_zone.y_min
            and safe_zone.y_max <= y1):
        raise ValueError(f"safe zone {safe_zone.as_tuple()} is not inside the DEM's extent "
                         f"x {x0:g}..{x1:g}, y {y0:g}..{y1:g}")
    return Scenario(name or os.path.splitext(os.path.basename(path))[0], dem, safe_zone,
                    f"user DEM {path}", {})
