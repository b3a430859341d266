"""``lunarhda view RESULT_DIR``: one self-contained HTML page of a result set (issue 24).

The page holds everything it shows (no network at view time): each raster of the result
rendered to a PNG (downsampled to at most ``MAX_SIDE_PX`` on its long side, nodata
transparent) with its colour bar, inlined as ``data:`` URIs, the sites as JSON, and a
small hand-written script (``data/viewer.js``, shipped with the package) that draws the
layers on a canvas at their georeferenced extents (pan with the mouse, zoom with the
wheel), the sites on top with their P(safe), slope, roughness and distance to hazard on
hover, and the site list beside the map.

What each command's folder gives the page:

* ``designate`` / ``demo`` / ``stream`` (``result.json`` + GeoTIFFs): the maps as layers, the
  designated target as the one site (its distance to hazard measured here on the written
  slope and roughness maps against the result's tolerances);

Every coordinate the page draws is in the rasters' CRS units (feet for a feet CRS: the
record's ``target``, not its metric ``target_m``) and every distance in metres.
* ``map`` (``regionmap.json`` + COGs + ``sites.csv``): the maps as layers, the ranked sites;
* ``descent`` (``result.json``): the reference DEM around the site (rebuilt from the
  built-in terrain and seed, or read from the DEM file), the target of every frame, the
  single-shot target and the touchdown;
* ``montecarlo`` (``campaign.json`` + ``runs.parquet``): each terrain's reference DEM and
  every run's designated point.

Only numpy and rasterio are needed (PNGs are encoded here with ``zlib``), so the page is
written whether or not the ``plot`` extra is installed.
"""
from __future__ import annotations

import base64
import csv
import html
import json
import math
import os
import struct
import zlib
from importlib import resources

import numpy as np

__all__ = ["VIEW_NAME", "MAX_SIDE_PX", "write_view", "view_hook", "build_page", "load_result", "check_out",
           "ViewerInputError", "ViewerOutError"]

#: the page's default file name, in the result directory
VIEW_NAME = "view.html"
#: the commands whose --out the page shows
KINDS = "designate, demo, map, stream, descent or montecarlo"
#: what the page calls a site's properties (the rest by their names)
LABELS = {"p_safe": "P(safe)", "slope_deg": "slope [deg]", "roughness_m": "roughness [m]",
          "distance_rock_m": "distance to rock [m]", "distance_slant_m": "distance to slant [m]",
          "cost": "cost", "height_m": "height [m]", "position_error_m": "position error [m]",
          "safe": "safe (disc and lander rules)", "disc_safe": "disc rule safe", "lander_safe": "lander rule safe",
          "disc_slope_deg": "disc rule: slope [deg]", "disc_max_deviation_m": "disc rule: max deviation [m]",
          "lander_tilt_deg": "lander rule: tilt [deg]", "lander_clearance_m": "lander rule: clearance [m]",
          "true_slope_deg": "true slope at touchdown [deg]",
          "true_max_deviation_m": "true max deviation from the plane at touchdown [m]",
          "true_safe": "safe by the truth at touchdown", "algorithm": "algorithm"}
#: the site table's columns (key, header) unless a kind names its own
COLUMNS = (("p_safe", "P(safe)"), ("slope_deg", "slope"), ("roughness_m", "rough m"),
           ("distance_rock_m", "rock m"), ("distance_slant_m", "slant m"))
#: the page's ``<meta name="generator">``: what a later ``write_view`` may replace
GENERATOR = "lunarhda view"
#: longest side of a layer's PNG, pixels
MAX_SIDE_PX = 1024

#: colour ramps (anchor colours, evenly spaced, interpolated linearly to 256 entries):
#: matplotlib's viridis at 17 points, ColorBrewer's RdYlGn for probabilities
RAMPS = {
    "viridis": ("#440154", "#48186a", "#472d7b", "#424086", "#3b528b", "#33638d", "#2c728e", "#26828e", "#21918c",
                "#1fa088", "#28ae80", "#3fbc73", "#5ec962", "#84d44b", "#addc30", "#d8e219", "#fde725"),
    "safety": ("#a50026", "#d73027", "#f46d43", "#fdae61", "#fee08b", "#d9ef8b", "#a6d96a", "#66bd63", "#1a9850",
               "#006837"),
    "terrain": ("#202020", "#f0f0f0"),
    "classes": ("#2c728e", "#fde725"),
}


class ViewerInputError(ValueError):
    """Not a lunarhda result directory, or one that lacks the files its command writes."""


class ViewerOutError(ValueError):
    """An ``out`` the page cannot be written to (a bad option: exit code 2 at the command line)."""


# --------------------------------------------------------------------------- rendering

def ramp(name: str, n: int = 256) -> np.ndarray:
    """(n, 3) uint8 colours of ``RAMPS[name]``."""
    anchors = np.array([[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in RAMPS[name]], float)
    t = np.linspace(0.0, len(anchors) - 1.0, n)
    i = np.minimum(t.astype(int), len(anchors) - 2)
    f = (t - i)[:, None]
    return np.rint(anchors[i] * (1 - f) + anchors[i + 1] * f).astype(np.uint8)


def palette(ramp_name: str) -> np.ndarray:
    """(256, 4) uint8 RGBA: entry 0 transparent (nodata), 1..255 the ramp from low to high."""
    out = np.zeros((256, 4), np.uint8)
    out[1:, :3] = ramp(ramp_name, 255)
    out[1:, 3] = 255
    return out


def quantise(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    """uint8 palette indices: 0 where ``values`` is NaN, else 1..255 over ``[vmin, vmax]``
    (clipped)."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    span = vmax - vmin if vmax > vmin else 1.0
    idx = 1 + np.clip(np.rint((np.where(ok, v, vmin) - vmin) / span * 254.0), 0, 254)
    return np.where(ok, idx, 0).astype(np.uint8)


def colourise(values: np.ndarray, vmin: float, vmax: float, ramp_name: str) -> np.ndarray:
    """(rows, cols, 4) uint8 RGBA the page shows for ``values``; NaN transparent."""
    return palette(ramp_name)[quantise(values, vmin, vmax)]


def encode_png(index: np.ndarray, rgba_palette: np.ndarray) -> bytes:
    """An 8-bit indexed-colour PNG (with transparency) of (rows, cols) uint8 palette indices
    (row 0 on top) and a (256, 4) RGBA palette: a quarter of RGBA's raw bytes."""
    index = np.ascontiguousarray(index, dtype=np.uint8)
    if index.ndim != 2:
        raise ValueError(f"encode_png takes (rows, cols) palette indices, got shape {index.shape}")
    h, w = index.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), index], axis=1).tobytes()   # filter 0 per row

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    pal = np.ascontiguousarray(rgba_palette, dtype=np.uint8)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0))
            + chunk(b"PLTE", pal[:, :3].tobytes()) + chunk(b"tRNS", pal[:, 3].tobytes())
            + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _style(name: str, values: np.ndarray) -> tuple[str, float, float]:
    """Ramp and range of a layer: probabilities and 0..1 costs on their whole range, class
    rasters on theirs, the rest from the 1st to the 99th percentile of the known cells."""
    finite = values[np.isfinite(values)]
    if name.startswith("p_"):
        return "safety", 0.0, 1.0
    if name in ("rocks", "slants", "eligible"):
        return "classes", 0.0, 1.0
    if finite.size == 0:
        return "viridis", 0.0, 1.0
    lo, hi = (float(q) for q in np.percentile(finite, [1, 99]))
    if hi <= lo:
        lo, hi = float(finite.min()), float(finite.max())
    if name.startswith("cost"):
        lo = min(lo, 0.0)
    return ("terrain" if name in ("dem", "smooth_planes", "reference_dem") else "viridis"), lo, max(hi, lo + 1e-12)


def make_layer(name: str, title: str, values: np.ndarray, bounds, units: str = "") -> dict:
    """One layer of the page: ``values`` (row 0 = the top, north edge) spanning
    ``bounds = (left, bottom, right, top)`` in the result's CRS units."""
    values = np.asarray(values, float)
    values = downsample(values, MAX_SIDE_PX)
    ramp_name, lo, hi = _style(name, values)
    pal = palette(ramp_name)
    bar = np.arange(1, 256, dtype=np.uint8)[None, :].repeat(10, 0)
    return {"name": name, "title": title, "units": units, "bounds": [float(b) for b in bounds],
            "shape": list(values.shape), "vmin": lo, "vmax": hi,
            "png": _data_uri(encode_png(quantise(values, lo, hi), pal)), "colourbar": _data_uri(encode_png(bar, pal))}


def downsample(values: np.ndarray, max_side: int) -> np.ndarray:
    """Block means (NaN ignored) by the smallest integer factor that brings the long side
    to at most ``max_side``."""
    k = int(math.ceil(max(values.shape) / max_side))
    if k <= 1:
        return values
    r, c = values.shape
    pad = np.full((-(-r // k) * k, -(-c // k) * k), np.nan)
    pad[:r, :c] = values
    blocks = pad.reshape(pad.shape[0] // k, k, pad.shape[1] // k, k)
    ok = np.isfinite(blocks)
    n = ok.sum(axis=(1, 3))
    s = np.where(ok, blocks, 0.0).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


# --------------------------------------------------------------------------- reading

#: preferred layer order (the first is shown first); any other raster follows by name
ORDER = ("cost_integrated", "p_safe", "slope_deg", "roughness_m", "dem", "smooth_planes", "eligible", "rocks",
         "slants", "distance_rock_m", "distance_slant_m", "cost_terrain", "cost_dtnr", "cost_dtns", "p_unresolved",
         "height_sigma")


def read_raster(path: str, max_side: int = MAX_SIDE_PX):
    """(values with NaN for nodata, row 0 on top; bounds; description; units) of band 1,
    read decimated (GDAL's average, or a COG's overviews) to at most ``max_side``."""
    import rasterio
    from rasterio.enums import Resampling

    with rasterio.open(path) as src:
        t = src.transform
        if t.b != 0 or t.d != 0:
            raise ViewerInputError(f"{path}: a rotated raster (transform {tuple(t)[:6]}) cannot be drawn; "
                                   "the viewer takes north-up rasters")
        k = max(1, int(math.ceil(max(src.height, src.width) / max_side)))
        shape = (max(1, src.height // k), max(1, src.width // k)) if k > 1 else (src.height, src.width)
        classes = src.dtypes[0].startswith(("uint", "int"))
        band = src.read(1, out_shape=shape, masked=True,
                        resampling=Resampling.nearest if classes else Resampling.average)
        values = np.ma.filled(band.astype(float), np.nan)
        b = src.bounds
        bounds = (b.left, min(b.bottom, b.top), b.right, max(b.bottom, b.top))
        if t.e > 0:                      # row 0 at the south edge: flip to north-up
            values = values[::-1]
        desc = (src.descriptions[0] or "") if src.descriptions else ""
        units = (src.units[0] or "") if src.units else ""
        crs = src.crs.to_string() if src.crs else ""
    return values, bounds, desc, units, crs


def _raster_layers(d: str, names) -> list[dict]:
    stems = sorted({n[:-4] for n in names if n.endswith(".tif")},
                   key=lambda s: (ORDER.index(s) if s in ORDER else len(ORDER), s))
    layers = []
    for stem in stems:
        values, bounds, desc, units, _ = read_raster(os.path.join(d, stem + ".tif"))
        layers.append(make_layer(stem, desc or stem, values, bounds, units))
    return layers


def _read_json(path: str) -> dict:
    try:
        with open(path, encoding="utf-8") as fh:
            rec = json.load(fh)
    except ValueError as exc:
        raise ViewerInputError(f"{path} is not valid JSON ({exc}); rerun the command that wrote it") from None
    if not isinstance(rec, dict):
        raise ViewerInputError(f"{path} holds no JSON object; rerun the command that wrote it")
    return rec


def _need(d: str, names, kind: str):
    missing = [n for n in names if not os.path.exists(os.path.join(d, n))]
    if missing:
        raise ViewerInputError(f"{d}: this {kind} result lacks {', '.join(missing)}; rerun the command "
                               "that wrote it")


def _num(v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _hazard_distance_m(d: str, rec: dict, x: float, y: float, unit_m: float = 1.0) -> dict:
    """Distance in metres from (x, y) (in the rasters' CRS units, ``unit_m`` metres each) to
    the nearest cell whose slope or roughness exceeds the result's tolerances, on the
    written full-resolution maps (None where there is none)."""
    import rasterio

    p = rec.get("parameters", {})
    out = {}
    for key, name, tol in (("distance_slant_m", "slope_deg", p.get("slope_tolerance_deg")),
                           ("distance_rock_m", "roughness_m", p.get("roughness_tolerance_m"))):
        path = os.path.join(d, name + ".tif")
        if tol is None or not os.path.exists(path):
            continue
        with rasterio.open(path) as src:
            z = src.read(1, masked=True).filled(np.nan).astype(float)
            rows, cols = np.nonzero(z > tol)
            if rows.size == 0:
                out[key] = None
                continue
            xs, ys = rasterio.transform.xy(src.transform, rows, cols)
        out[key] = unit_m * float(np.min(np.hypot(np.asarray(xs) - x, np.asarray(ys) - y)))
    return out


def _unit_m(rec_crs, raster_crs: str) -> tuple[float, str]:
    """(metres per CRS unit, the unit's name) of a result: its ``crs`` record, else the
    rasters' CRS; (1, "m") for a local frame (no CRS: metres)."""
    if isinstance(rec_crs, dict) and _num(rec_crs.get("unit_m")) is not None:
        return float(rec_crs["unit_m"]), str(rec_crs.get("unit") or "")
    if raster_crs:
        from .io.crs import crs_info

        info = crs_info(raster_crs)
        return info.unit_m, info.unit_name
    return 1.0, "metre"


def _prop(v):
    """A site property as the page shows it: a finite number, None (unknown: NaN, an empty
    CSV field), or a word."""
    if isinstance(v, str):
        if not v.strip():
            return None
        f = _num(v)
        return v if f is None and v.strip().lower() != "nan" else f
    return _num(v)


def _site(label: str, x: float, y: float, **props) -> dict:
    return {"label": label, "x": float(x), "y": float(y), **{k: _prop(v) for k, v in props.items()}}


def _designate(d: str, rec: dict, names) -> dict:
    layers = _raster_layers(d, names)
    if not layers:
        raise ViewerInputError(f"{d}: result.json names no GeoTIFF maps; rerun the command that wrote it")
    first = next(n for n in names if n.endswith(".tif"))
    unit_m, unit = _unit_m(rec.get("crs"), read_raster(os.path.join(d, first), 1)[4])
    sites = []
    # ``target`` is in the rasters' CRS and units; ``target_m`` (metres, the computation
    # frame) only for a result written before ``target`` was
    t = rec.get("target")
    if not (isinstance(t, dict) and _num(t.get("x")) is not None):
        t = rec.get("target_m")
        if isinstance(t, dict) and _num(t.get("x")) is not None:
            t = {"x": float(t["x"]) / unit_m, "y": float(t["y"]) / unit_m}
    if rec.get("status") == "ok" and isinstance(t, dict) and _num(t.get("x")) is not None:
        dist = _hazard_distance_m(d, rec, float(t["x"]), float(t["y"]), unit_m)
        p = rec.get("parameters", {})
        if dist:     # the declared tolerances: a margin's per-cell derated thresholds are not written
            dist["distance_rule"] = (f"to the nearest cell with slope > {p.get('slope_tolerance_deg')} deg or "
                                     f"roughness > {p.get('roughness_tolerance_m')} m")
        sites.append(_site("target", t["x"], t["y"], p_safe=rec.get("p_safe"), slope_deg=rec.get("slope_deg"),
                           roughness_m=rec.get("roughness_m"), cost=rec.get("cost"), **dist))
    crs = (rec.get("crs") or {}).get("name", "") if isinstance(rec.get("crs"), dict) else ""
    status = rec.get("status", "")
    return {"kind": "designate", "title": f"lunarhda designate: {status}, strategy {rec.get('strategy', '')}",
            "crs": crs, "xy_unit": _unit_label(unit, unit_m), "layers": layers, "sites": sites}


def _unit_label(name: str, unit_m: float) -> str:
    """Short label of a CRS's horizontal unit (m, ft, US ft, or pyproj's name)."""
    if unit_m == 1.0:
        return "m"
    if abs(unit_m - 0.3048) < 1e-12:
        return "ft"
    if abs(unit_m - 1200 / 3937) < 1e-12:
        return "US ft"
    return name or f"{unit_m:g} m"


def _map(d: str, rec: dict) -> dict:
    files = rec.get("files") or []
    _need(d, [f for f in files if f.endswith(".tif")] + ["sites.csv"], "map")
    layers = _raster_layers(d, files)
    sites = []
    with open(os.path.join(d, "sites.csv"), newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            sites.append(_site(f"#{row.get('rank', len(sites) + 1)}", row["x"], row["y"],
                               p_safe=row.get("p_safe"), slope_deg=row.get("slope_deg"),
                               roughness_m=row.get("roughness_m"), cost=row.get("cost"),
                               distance_rock_m=row.get("distance_rock_m"),
                               distance_slant_m=row.get("distance_slant_m")))
    crs = ""
    try:
        from pyproj import CRS

        crs = CRS.from_user_input(rec["input"]["crs"]).name if rec.get("input", {}).get("crs") else ""
    except Exception:                  # a CRS pyproj cannot name is only not labelled
        crs = ""
    name = os.path.basename(str(rec.get("input", {}).get("path", "")))
    first = next(f for f in files if f.endswith(".tif"))
    unit_m, unit = _unit_m(None, read_raster(os.path.join(d, first), 1)[4])
    # sites.csv: x, y in the rasters' CRS units, the distances in metres (regionmap.SITE_COLUMNS)
    return {"kind": "map", "title": f"lunarhda map: {name}, {len(sites)} ranked site(s)", "crs": crs,
            "xy_unit": _unit_label(unit, unit_m), "layers": layers, "sites": sites}


def _reference_dem(terrain: str, seed: int, path: str | None):
    from .scenarios import ALL_SCENARIOS, make_scenario

    if path:
        if not os.path.exists(path):
            raise ViewerInputError(f"the terrain DEM {path} of this result is gone; put it back to view the result")
        from .io import read_dem

        return read_dem(path)
    if terrain not in ALL_SCENARIOS:
        raise ViewerInputError(f"unknown terrain {terrain!r} in the result; rerun the command that wrote it")
    return make_scenario(terrain, seed).dem


def _dem_layer(name: str, title: str, dem, window=None) -> dict:
    """A Dem (node (r, c) at (x0 + c*gsd, y0 + r*gsd), row 0 south) as a north-up layer,
    cropped to ``window = (x0, y0, x1, y1)`` when given."""
    z = np.asarray(dem.z_m, float)
    g = float(dem.cell_size_m)
    x0, y0 = (float(v) for v in dem.origin_m)
    r0, c0, r1, c1 = 0, 0, z.shape[0], z.shape[1]
    if window is not None:
        c0 = max(0, int(math.floor((window[0] - x0) / g)))
        r0 = max(0, int(math.floor((window[1] - y0) / g)))
        c1 = min(z.shape[1], int(math.ceil((window[2] - x0) / g)) + 1)
        r1 = min(z.shape[0], int(math.ceil((window[3] - y0) / g)) + 1)
    z = z[r0:r1, c0:c1]
    bounds = (x0 + (c0 - 0.5) * g, y0 + (r0 - 0.5) * g, x0 + (c1 - 0.5) * g, y0 + (r1 - 0.5) * g)
    return make_layer(name, title, z[::-1], bounds, "m")


def _descent(d: str, rec: dict) -> dict:
    terrain = rec.get("terrain")
    if not isinstance(terrain, str):
        raise ViewerInputError(f"{d}/result.json names no terrain; rerun the command that wrote it")
    path = terrain if terrain.lower().endswith((".tif", ".tiff", ".npy")) else None
    dem = _reference_dem(terrain, int(rec.get("seed") or 0), path)
    half = 0.5 * float((rec.get("parameters") or {}).get("map_size_m") or 50.0)
    frames = rec.get("frames") or []
    pts = [(f["target_xy_m"][0], f["target_xy_m"][1]) for f in frames if f.get("target_xy_m")]
    site = rec.get("site_xy_m") or (pts[0] if pts else None)
    window = None
    if site is not None:
        pad = max(10.0, 0.3 * 2 * half)
        window = (site[0] - half - pad, site[1] - half - pad, site[0] + half + pad, site[1] + half + pad)
    layers = [_dem_layer("reference_dem", f"reference elevation ({terrain})", dem, window)]
    sites = []
    for i, f in enumerate(frames):
        if f.get("target_xy_m"):
            sites.append(_site(f"frame {i + 1} target", *f["target_xy_m"][:2], p_safe=f.get("p_safe"),
                               height_m=f.get("height_m"), status=str(f.get("status", ""))))
    ss = rec.get("single_shot_target_xy_m")
    if ss:
        sites.append(_site("single-shot target", ss[0], ss[1], marker="square"))
    td = (rec.get("touchdown") or {}).get("xy_m")
    if td:
        t = rec["touchdown"]
        safe = t.get("safe", bool(t.get("disc_safe")) and bool(t.get("lander_safe")))
        sites.append(_site("touchdown", td[0], td[1], safe=_verdict(safe), disc_safe=_verdict(t.get("disc_safe")),
                           lander_safe=_verdict(t.get("lander_safe")), disc_slope_deg=t.get("disc_slope_deg"),
                           disc_max_deviation_m=t.get("disc_max_deviation_m"),
                           lander_tilt_deg=t.get("lander_tilt_deg"), lander_clearance_m=t.get("lander_clearance_m"),
                           position_error_m=t.get("position_error_m"), marker="diamond"))
    legend = [["circle", "a frame's target (P(safe) of its map)"], ["square", "single-shot target"],
              ["diamond", "touchdown, judged on the reference DEM"]]
    return {"kind": "descent", "title": f"lunarhda descent: {terrain}, {len(frames)} frames", "crs": "",
            "xy_unit": "m", "layers": layers, "sites": sites, "legend": legend,
            "columns": [["p_safe", "P(safe)"], ["height_m", "height m"], ["safe", "safe"],
                        ["disc_safe", "disc"], ["lander_safe", "lander"]]}


def _montecarlo(d: str) -> dict:
    _need(d, ["campaign.json", "runs.parquet"], "montecarlo")
    camp = _read_json(os.path.join(d, "campaign.json"))
    from .montecarlo import load_runs

    rows = load_runs(d)
    cfg = camp.get("config", camp)
    specs = cfg.get("terrains") or []
    tseed = int(cfg.get("terrain_seed") or 0)
    layers, sites = [], []
    for spec in specs:
        name = spec["name"] if isinstance(spec, dict) else str(spec)
        path = spec.get("path") if isinstance(spec, dict) else None
        layers.append(_dem_layer(f"reference_dem_{name}", f"reference elevation ({name})",
                                 _reference_dem(name, tseed, path)))
    for r in rows:
        if r.get("status") != "ok" or _num(r.get("x_m")) is None:
            continue
        # the thesis's algorithm by its strategy's name, ours as the report names it (issue 27)
        alg = r.get("algorithm") or "ours"
        name = r["strategy"] if alg == "thesis" else f"ours:{r['strategy']}+margin:{r.get('margin') or 'none'}"
        # the site's own truth at touchdown (montecarlo.ROW_KEYS): not the map's means
        sites.append(_site(f"{r['terrain']} run {r['run']} {name}", r["x_m"], r["y_m"],
                           p_safe=r.get("p_safe"), true_slope_deg=r.get("true_slope_deg"),
                           true_max_deviation_m=r.get("true_max_deviation_m"), cost=r.get("cost"),
                           true_safe=_verdict(r.get("true_safe")), algorithm=alg,
                           layer=f"reference_dem_{r['terrain']}", marker="square" if alg == "thesis" else "circle"))
    n_runs = len({(r.get("terrain"), r.get("run")) for r in rows})
    n_alg = len({(r.get("algorithm") or "ours", r.get("strategy"), r.get("margin")) for r in rows})
    legend = [["square", "the thesis's algorithm (its strategy)"], ["circle", "ours (strategy + margin policy)"]]
    return {"kind": "montecarlo",
            "title": f"lunarhda montecarlo: {len(specs)} terrain(s), {n_runs} run(s) x {n_alg} "
                     f"strateg{'y' if n_alg == 1 else 'ies'} ({len(rows)} records)",
            "crs": "", "xy_unit": "m", "layers": layers, "sites": sites, "legend": legend,
            "columns": [["p_safe", "P(safe)"], ["true_slope_deg", "true slope"], ["true_max_deviation_m", "true dev m"],
                        ["true_safe", "safe"]]}


def _verdict(v):
    """yes / no of a boolean verdict, None when the result has none."""
    return None if v is None else ("yes" if v else "no")


def load_result(result_dir: str) -> dict:
    """What the page shows of ``result_dir``: ``kind``, ``title``, ``crs``, ``layers``
    (see ``make_layer``) and ``sites`` (label, x, y and their properties)."""
    d = os.fspath(result_dir)
    if not os.path.exists(d):
        raise ViewerInputError(f"result directory not found: {d}; give the --out directory of a {KINDS} run")
    if not os.path.isdir(d):
        raise ViewerInputError(f"{d} is a file, not a result directory; give the --out directory of a {KINDS} run")
    if os.path.exists(os.path.join(d, "regionmap.json")):
        return _map(d, _read_json(os.path.join(d, "regionmap.json")))
    descent_campaign = os.path.exists(os.path.join(d, "runs.json")) and os.path.exists(os.path.join(d, "summary.json"))
    if os.path.exists(os.path.join(d, "campaign.json")) and not descent_campaign:
        # a descent campaign (its parts are .json) that has not finished shares the manifest's name
        parts = os.path.join(d, "parts")
        descent_campaign = os.path.isdir(parts) and any(n.endswith(".json") for n in os.listdir(parts))
        if not descent_campaign:
            return _montecarlo(d)
    if descent_campaign:
        raise ViewerInputError(f"{d} holds a descent campaign: a table of runs, no maps or sites to show; view one "
                               "descent instead (lunarhda descent --terrain NAME --out DIR writes its view.html)")
    if os.path.exists(os.path.join(d, "result.json")):
        rec = _read_json(os.path.join(d, "result.json"))
        if "frames" in rec and "touchdown" in rec:
            return _descent(d, rec)
        names = rec.get("files") or sorted(os.listdir(d))
        _need(d, [n for n in names if n.endswith(".tif")], "designate")
        return _designate(d, rec, names)
    if os.path.exists(os.path.join(d, "summary.json")) and os.path.exists(os.path.join(d, "summary.md")):
        raise ViewerInputError(f"{d} holds a quadrotor experiment (lunarhda experiment): experiments cannot be "
                               "viewed (summary.md and its figures are the result); give the --out directory of "
                               f"a {KINDS} run")
    entries = sorted(os.listdir(d))
    raise ViewerInputError(f"{d} holds no lunarhda result (no result.json, regionmap.json or campaign.json; "
                           f"{len(entries)} entries); give the --out directory of a {KINDS} run")


# --------------------------------------------------------------------------- the page

def _asset(name: str) -> str:
    return resources.files("lunarhda").joinpath("data", name).read_text(encoding="utf-8")


def build_page(result_dir: str) -> str:
    """The HTML page of ``result_dir`` (a string)."""
    data = load_result(result_dir)
    data.setdefault("columns", [list(c) for c in COLUMNS])
    # the legend names the markers the sites use (a circle where a site names none)
    used = {s.get("marker") or "circle" for s in data["sites"]}
    data["legend"] = [e for e in data.get("legend", []) if e[0] in used]
    data.setdefault("xy_unit", "m")
    data["labels"] = LABELS
    payload = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    title = html.escape(data["title"])
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"generator\" content=\"{GENERATOR}\"><title>{title}</title>\n<style>{_asset('viewer.css')}</style></head>\n"
            f"<body data-ready=\"0\"><h1>{title}</h1>\n"
            "<div id=\"app\"><aside id=\"side\"><h2>Layers</h2><div id=\"layers\"></div>"
            "<div id=\"colourbar\"></div><h2>Sites</h2><div id=\"legend\"></div>"
            "<div id=\"sitebox\"><table id=\"sites\"></table></div></aside>"
            "<main><canvas id=\"map\" width=\"900\" height=\"700\"></canvas><div id=\"cursor\"></div></main></div>"
            "<div id=\"tip\" hidden></div>\n"
            f"<script id=\"lunarhda-data\" type=\"application/json\">{payload}</script>\n"
            f"<script>{_asset('viewer.js')}</script>\n</body></html>\n")


def write_view(result_dir: str, out: str | None = None) -> str:
    """Write the page of ``result_dir`` to ``out`` (default ``result_dir/view.html``),
    atomically; returns the path written.

    ``out`` must pass ``check_out``: it never replaces a file of the result nor any file
    but an earlier page.

    Examples
    --------
    >>> write_view("out/demo")                           # doctest: +SKIP
    'out/demo/view.html'
    """
    from .io import write_text

    if out is not None:
        check_out(result_dir, out)
    page = build_page(result_dir)
    path = os.path.join(os.fspath(result_dir), VIEW_NAME) if out is None else os.fspath(out)
    write_text(path, page)
    if os.path.basename(path) == VIEW_NAME and os.path.samefile(os.path.dirname(os.path.abspath(path)), result_dir):
        _adopt(os.fspath(result_dir), VIEW_NAME)
    return path


def _is_page(path: str) -> bool:
    """Whether the file ``path`` is a page ``write_view`` wrote (this version's generator tag,
    or an earlier version's data block, near its start)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except OSError:
        return False
    return head.startswith(b"<!DOCTYPE html>") and (
        f'<meta name="generator" content="{GENERATOR}">'.encode() in head
        or b'<script id="lunarhda-data" type="application/json">' in head)


def check_out(result_dir: str, out: str) -> None:
    """Refuse an ``out`` the page must not be written to (``ViewerOutError``, one line):
    a path inside ``result_dir`` other than its ``view.html`` (the page never replaces a
    file of the result it shows), a name without the ``.html`` / ``.htm`` suffix, a
    directory, a missing parent directory, or an existing file that is not an earlier page.

    Examples
    --------
    >>> check_out("out/demo", "out/demo/dem.tif")          # doctest: +SKIP
    Traceback (most recent call last):
    ...
    lunarhda.viewer.ViewerOutError: --out out/demo/dem.tif is inside the result directory ...
    """
    out = os.fspath(out)
    if not out.strip() or os.path.isdir(out) or out.endswith(os.sep):
        raise ViewerOutError(f"--out must name a file (the HTML page), got {out!r}")
    real = os.path.realpath(out)
    res = os.path.realpath(os.fspath(result_dir))
    if os.path.commonpath([real, res]) == res and real != os.path.join(res, VIEW_NAME):
        raise ViewerOutError(f"--out {out} is inside the result directory {result_dir}, whose files the page "
                             f"must not replace; give {os.path.join(os.fspath(result_dir), VIEW_NAME)} or a path "
                             "outside it")
    if not out.lower().endswith((".html", ".htm")):
        raise ViewerOutError(f"--out {out}: the page is HTML, its name must end in .html or .htm; "
                             f"e.g. {os.path.splitext(out)[0]}.html")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise ViewerOutError(f"--out {out}: the directory {parent} does not exist; create it or choose another --out")
    if os.path.lexists(out) and not (os.path.isfile(out) and _is_page(out)):
        raise ViewerOutError(f"--out {out} exists and is not a lunarhda view page; remove it or choose another "
                             "--out (only an earlier page is replaced)")


def _adopt(result_dir: str, name: str) -> None:
    """List ``name`` in the ``.lunarhda`` marker of ``result_dir`` (when it has one), so that
    the next command writing there replaces it with the rest of the result set instead of
    refusing a file that is not part of it."""
    from .io import write_json
    from .io.writers import OutputDir

    marker = os.path.join(result_dir, OutputDir.MARKER)
    if not os.path.isfile(marker):
        return
    try:
        rec = _read_json(marker)
    except (OSError, ViewerInputError):
        return
    files = list(rec.get("files") or [])
    if name not in files:
        rec["files"] = sorted(files + [name])
        write_json(marker, rec)


def view_hook(result_dir: str, record: dict | None = None, record_path: str | None = None) -> list[str]:
    """Write ``result_dir/view.html`` where a command writes its figures; returns warnings.

    A page that cannot be made never costs the result: the reason is returned as a warning
    and, when ``record`` (listing ``view.html`` in its ``files``) was written to
    ``record_path``, the file is taken off its list and the warning added there.
    """
    try:
        write_view(result_dir)
        return []
    except Exception as exc:      # noqa: BLE001 - the result stands without its page
        msg = f"{VIEW_NAME} skipped: {' '.join(str(exc).split()) or type(exc).__name__}"
    if record is not None and record_path is not None:
        from .io import write_json

        record["files"] = [f for f in record.get("files", []) if f != VIEW_NAME]
        record["warnings"] = list(record.get("warnings", [])) + [msg]
        write_json(record_path, record)
    return [msg]
