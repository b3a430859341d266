"""Vector outputs (the target and its footprint, a map's sites) that are right in every GIS.

One set of features, in the rasters' CRS and units, is written twice (``write_vectors``):

* ``<stem>.gpkg``: GeoPackage in the native CRS (written by pyogrio, the ``geo`` extra):
  the input's projected CRS on any body (a Moon or Mars CRS keeps its own WKT), or, for a
  result in a local frame (no CRS: a level frame, an ungeoreferenced DEM), an engineering
  CRS in metres, so that no GIS takes it for degrees on the Earth.
* ``<stem>.geojson``: RFC 7946, only where RFC 7946 can hold it, a CRS of the Earth
  (``is_earth``): longitude/latitude in WGS 84 (pyproj), exterior rings counter-clockwise,
  no ``crs`` member. For another body or a local frame no GeoJSON is written: RFC 7946 has
  no way to say "the Moon" or "a local frame", and a reader would put the features on
  the Earth.
"""
from __future__ import annotations

import math
import os
import struct

import numpy as np

__all__ = ["target_features", "footprint_ring", "is_earth", "to_wgs84", "rfc7946", "write_vectors",
           "write_gpkg", "local_frame_crs", "EARTH_SEMI_MAJOR_M"]

#: semi-major axes (m) of the Earth's ellipsoids and spheres, all within this range
#: (Airy 6 377 563, GRS 80 6 378 137, the authalic sphere 6 371 007); the Moon's is
#: 1 737 400, Mars's 3 396 190
EARTH_SEMI_MAJOR_M = (6.35e6, 6.40e6)


def footprint_ring(cx, cy, half, shape, n=48):
    """Closed ring of a footprint centred at ``(cx, cy)``: a square of half-side ``half``,
    or a disk of radius ``half`` (``n`` vertices), counter-clockwise; coordinates in the
    CRS's units."""
    if shape == "disk":
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        pts = [[cx + half * np.cos(a), cy + half * np.sin(a)] for a in t]
    else:
        pts = [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]]
    return [[float(x), float(y)] for x, y in pts + [pts[0]]]


def _horizontal(crs):
    import pyproj

    c = crs if isinstance(crs, pyproj.CRS) else pyproj.CRS.from_user_input(
        crs.to_wkt() if hasattr(crs, "to_wkt") else crs)
    if c.is_compound:
        c = next((s for s in c.sub_crs_list if not s.is_vertical), c.sub_crs_list[0])
    return c


def is_earth(crs) -> bool:
    """True when ``crs`` (WKT, pyproj or rasterio CRS) is a CRS of the Earth.

    By its ellipsoid: a semi-major axis within ``EARTH_SEMI_MAJOR_M``. A CRS whose
    ellipsoid is unnamed (the LOLA tiles' ``SPHEROID["unknown",1737400,0]``) is told by
    its size alone; None (a local frame) is not the Earth.
    """
    if crs is None:
        return False
    c = _horizontal(crs)
    ell = c.ellipsoid
    if ell is None:
        return False
    lo, hi = EARTH_SEMI_MAJOR_M
    return lo <= float(ell.semi_major_metre) <= hi


def to_wgs84(crs):
    """``f(xs, ys) -> (lons, lats)``: from an Earth CRS (its units) to WGS 84 degrees."""
    import pyproj

    tr = pyproj.Transformer.from_crs(_horizontal(crs), pyproj.CRS.from_epsg(4326), always_xy=True)

    def f(xs, ys):
        lon, lat = tr.transform(np.asarray(xs, float), np.asarray(ys, float))
        lon, lat = np.atleast_1d(lon), np.atleast_1d(lat)
        if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
            raise ValueError("coordinates outside the CRS's area: no WGS 84 position")
        return lon, lat

    return f


def local_frame_crs(name: str) -> str:
    """An engineering CRS (WKT2) for a local frame in metres, x east, y north."""
    name = name.replace('"', "'")
    return (f'ENGCRS["{name}",EDATUM["{name}"],CS[Cartesian,2],'
            'AXIS["x",east,ORDER[1],LENGTHUNIT["metre",1]],AXIS["y",north,ORDER[2],LENGTHUNIT["metre",1]]]')


def target_features(res, *, safe_zone=None, orientation_deg: float | None = None) -> list[dict]:
    """The target (Point), its footprint (Polygon) and the declared safe zone of an
    ``HdaResult``, in the rasters' CRS and units (GeoJSON-like feature dicts).

    The target's properties: status, strategy, cost, slope, roughness, z (the rasters'
    height unit) and the lander orientation when known.
    """
    d = res.designation
    u = res.dem.crs_unit_m
    feats = []
    fp = res.config.footprint.size_m
    shape = res.config.footprint.shape
    if d.ok:
        tx, ty = res.to_crs(d.x_m, d.y_m)
        props = {"kind": "target", "status": d.status, "strategy": d.strategy, "cost": d.cost,
                 "slope_deg": d.slope_deg, "roughness_m": d.roughness_m, "z": d.z_m / res.z_unit_m}
        if orientation_deg is not None:
            props["orientation_deg"] = float(orientation_deg)
        feats.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [tx, ty]},
                      "properties": props})
        feats.append({"type": "Feature",
                      "geometry": {"type": "Polygon", "coordinates": [footprint_ring(tx, ty, 0.5 * fp / u, shape)]},
                      "properties": {"kind": "footprint", "footprint_m": fp, "shape": shape}})
    if safe_zone is not None:
        x0, y0, x1, y1 = (v / u for v in safe_zone.as_tuple())
        feats.append({"type": "Feature",
                      "geometry": {"type": "Polygon",
                                   "coordinates": [[[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]]},
                      "properties": {"kind": "safe_zone"}})
    return feats


def _signed_area(ring) -> float:
    a = np.asarray(ring, float)
    return 0.5 * float(np.sum(a[:-1, 0] * a[1:, 1] - a[1:, 0] * a[:-1, 1]))


def rfc7946(features: list[dict], crs, **members) -> dict:
    """A FeatureCollection of ``features`` (in ``crs``, an Earth CRS) in WGS 84
    longitude/latitude (RFC 7946): exterior rings counter-clockwise, holes clockwise, a
    ``bbox``, ``members`` added as foreign members, NaN properties as null."""
    from .writers import nan_to_none

    f = to_wgs84(crs)
    out, lons, lats = [], [], []
    for feat in features:
        g = feat["geometry"]
        if g["type"] == "Point":
            lon, lat = f([g["coordinates"][0]], [g["coordinates"][1]])
            coords = [float(lon[0]), float(lat[0])]
            lons.append(lon), lats.append(lat)
        elif g["type"] == "Polygon":
            coords = []
            for k, ring in enumerate(g["coordinates"]):
                a = np.asarray(ring, float)
                lon, lat = f(a[:, 0], a[:, 1])
                r = [[float(x), float(y)] for x, y in zip(lon, lat)]
                if (_signed_area(r) < 0) == (k == 0):          # exterior CCW, holes CW
                    r = r[::-1]
                coords.append(r)
                lons.append(lon), lats.append(lat)
        else:
            raise ValueError(f"unsupported geometry {g['type']!r}")
        out.append({"type": "Feature", "geometry": {"type": g["type"], "coordinates": coords},
                    "properties": nan_to_none(dict(feat.get("properties") or {}))})
    doc = {"type": "FeatureCollection", **nan_to_none(members)}
    if lons:
        lo, la = np.concatenate(lons), np.concatenate(lats)
        doc["bbox"] = [float(lo.min()), float(la.min()), float(lo.max()), float(la.max())]
    doc["features"] = out
    return doc


def _wkb(geom: dict) -> bytes:
    """ISO WKB (little endian) of a GeoJSON-like Point or Polygon."""
    if geom["type"] == "Point":
        x, y = geom["coordinates"][:2]
        return struct.pack("<BIdd", 1, 1, float(x), float(y))
    if geom["type"] == "Polygon":
        rings = geom["coordinates"]
        b = [struct.pack("<BII", 1, 3, len(rings))]
        for ring in rings:
            a = np.asarray(ring, "<f8")[:, :2]
            b.append(struct.pack("<I", len(a)) + a.tobytes())
        return b"".join(b)
    raise ValueError(f"unsupported geometry {geom['type']!r}")


def _column(values: list):
    known = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if known and all(isinstance(v, (bool, np.bool_)) for v in known) and len(known) == len(values):
        return np.array(values, dtype=bool)
    if known and all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in known) \
            and len(known) == len(values):
        return np.array(values, dtype=np.int64)
    if known and all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
                     for v in known):
        return np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64)
    return np.array([None if v is None else str(v) for v in values], dtype=object)


def write_gpkg(path, features: list[dict], crs, layer: str):
    """Write ``features`` into a GeoPackage layer at ``path`` (atomically), in ``crs``
    (WKT; the local frame's ``local_frame_crs`` where there is none). Needs pyogrio."""
    from .errors import require
    from .writers import atomic_output

    write = require("pyogrio.raw", "geo", "writing a GeoPackage").write
    names: list[str] = []
    for feat in features:
        for k in feat.get("properties") or {}:
            if k not in names:
                names.append(k)
    geoms = np.array([_wkb(f["geometry"]) for f in features], dtype=object)
    cols = [_column([(f.get("properties") or {}).get(k) for f in features]) for k in names]
    with atomic_output(path) as tmp:
        os.unlink(tmp)                   # GDAL creates the GeoPackage itself
        write(tmp, geoms, cols, names, crs=crs, driver="GPKG", geometry_type="Unknown", layer=layer,
              promote_to_multi=False)


def write_vectors(directory, stem: str, features: list[dict], crs, *, local_frame: str,
                  **members) -> tuple[list[str], list[str]]:
    """Write ``features`` (in ``crs``'s units, or a local frame's metres where ``crs`` is
    None) as ``<stem>.gpkg`` in the native CRS and, for an Earth CRS, ``<stem>.geojson``
    in WGS 84 (module docstring).

    Parameters
    ----------
    directory : str
    stem : str
        File name stem and GeoPackage layer name.
    features : list of dict
        GeoJSON-like features (Point / Polygon geometries).
    crs : str or None
        WKT of the rasters' CRS.
    local_frame : str
        Name of the frame when ``crs`` is None (the GeoPackage's engineering CRS).
    members
        Foreign members of the GeoJSON collection (``name``, ``properties``, ...).

    Returns
    -------
    (file names written, warnings)
        Without pyogrio no GeoPackage is written, and a warning says so.
    """
    from .errors import MissingExtraError
    from .writers import write_text

    files, warns = [], []
    if is_earth(crs):
        import json

        from .writers import json_default

        doc = rfc7946(features, crs, **members)
        write_text(os.path.join(directory, f"{stem}.geojson"),
                   json.dumps(doc, indent=2, allow_nan=False, default=json_default) + "\n")
        files.append(f"{stem}.geojson")
    try:
        write_gpkg(os.path.join(directory, f"{stem}.gpkg"), features,
                   crs if crs is not None else local_frame_crs(local_frame), stem)
        files.append(f"{stem}.gpkg")
    except MissingExtraError:
        where = "" if is_earth(crs) else " (no GeoJSON either: RFC 7946 is for the Earth only)"
        warns.append(f"{stem}.gpkg skipped: pyogrio is not installed (pip install 'lunarhda[geo]'){where}")
    return files, warns
