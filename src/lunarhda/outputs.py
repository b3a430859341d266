"""The result set of a designation, as files (what ``lunarhda designate`` writes).

``write_outputs(result, out)`` stages everything and swaps it into ``out`` as one set
(``io.OutputDir``): the maps as GeoTIFF (``MAPS``, and ``PSAFE_MAPS`` when P(safe) was
computed) in the input's CRS and units with band
descriptions and units, ``result.json``, ``target.geojson``, and the figures (PNG, needs
the ``plot`` extra). The file names are fixed: other tools read them.
"""
from __future__ import annotations

import numpy as np

from .io import OutputDir, write_geotiff, write_json, write_npy
from .io.errors import MissingExtraError
from .io.geojson import target_geojson
from .io.writers import write_text

__all__ = ["MAPS", "PSAFE_MAPS", "write_maps", "write_outputs"]

#: file -> (attribute path on HdaResult, band description, units)
MAPS = {
    "dem.tif": ("dem.z_m", "uniform DEM elevation (thesis eq. 4)", "metre"),
    "smooth_planes.tif": ("planes.z_smooth_m", "smooth-plane elevation at the cell (eq. 11)", "metre"),
    "slope_deg.tif": ("planes.slope_deg", "smooth-plane slope (eq. 12)", "degree"),
    "roughness_m.tif": ("planes.roughness_m", "roughness |Z - Zs| (eq. 13)", "metre"),
    "cost_terrain.tif": ("maps.terrain", "terrain cost (eq. 14)", "1"),
    "cost_dtnr.tif": ("maps.dtnr", "distance-to-nearest-rock cost (eq. 15)", "1"),
    "cost_dtns.tif": ("maps.dtns", "distance-to-nearest-slant cost (eq. 15)", "1"),
    "cost_integrated.tif": ("maps.integrated", "integrated cost (eq. 18)", "1"),
}

#: maps written when the result has them (P(safe) was computed: ``HdaResult.safety``)
PSAFE_MAPS = {
    "p_safe.tif": ("p_safe", "P(safe): lander x footprint rule x unresolved rocks, best orientation "
                             "(0 where unknown)", "1"),
    "p_unresolved.tif": ("assessment.unresolved.p", "P(no rock the sampling leaves unresolved breaks the "
                                                    "lander or the footprint rule)", "1"),
    "height_sigma.tif": ("height_sigma_m", "per-node height sigma of the DEM (nodata where unknown)", "metre"),
}


def _get(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def write_maps(stage: OutputDir, res) -> list[str]:
    """Write every map of ``MAPS`` into the stage; returns the file names."""
    for name, (attr, desc, units) in MAPS.items():
        write_geotiff(stage.file(name), res.dem, _get(res, attr), description=desc, units=units)
    names = list(MAPS)
    for name, (attr, desc, units) in PSAFE_MAPS.items():
        if res.safety is None or (attr.startswith("assessment.") and res.assessment is None):
            continue
        value = _get(res, attr)
        if value is not None:
            value = np.where(np.isfinite(value), value, np.nan)   # an unknown sigma is nodata
            write_geotiff(stage.file(name), res.dem, value, description=desc, units=units)
            names.append(name)
    return names


def _result_bytes(res, figures: bool, extra) -> int:
    """An upper bound of a result set's size: every map uncompressed as float32, the extra
    arrays, 2 MB a figure and 1 MB of JSON/GeoJSON."""
    cells = int(np.prod(res.dem.shape))
    n = len(MAPS) + len(PSAFE_MAPS)
    extra_bytes = sum(int(getattr(v, "nbytes", 0) or getattr(getattr(v, "z_m", None), "nbytes", 0))
                      for v in (extra or {}).values())
    return 4 * cells * n + extra_bytes + (12 * 2_000_000 if figures else 0) + 1_000_000


def write_outputs(res, out: str, *, figures: bool = True, inputs=(), command: str = "",
                  record: dict | None = None, safe_zone=None, reference=None, points=None,
                  extra: dict | None = None) -> tuple[list[str], dict]:
    """Write a designation's result set into ``out`` (replacing an earlier result set whole).

    Parameters
    ----------
    res : HdaResult
    out : str
        Result directory (see ``io.OutputDir`` for what it may hold).
    figures : bool
        Also draw the PNG figures (needs matplotlib: the ``plot`` extra). When it is
        missing, figures are skipped with a warning in ``result.json`` and the return
        value, never silently.
    inputs : iterable of str
        Input paths: ``out`` may not overlap them.
    command : str
        Recorded in the result set's marker.
    record : dict or None
        ``result.json`` content (default ``res.to_record()``).
    safe_zone, reference, points
        Drawn in the figures / written in ``target.geojson`` when given.
    extra : dict or None
        More files: name -> ndarray (``.npy``), Dem (``.tif``).

    Returns
    -------
    (file names, the record written)
    """
    record = dict(res.to_record() if record is None else record)
    record["files"] = []
    with OutputDir(out, inputs=inputs, command=command, need_bytes=_result_bytes(res, figures, extra)) as stage:
        files = write_maps(stage, res)
        for name, value in (extra or {}).items():
            if name.endswith(".npy"):
                write_npy(stage.file(name), value)
            else:
                write_geotiff(stage.file(name), value, description="reference DEM (the truth)", units="metre")
            files.append(name)
        gj = target_geojson(res, safe_zone=safe_zone)
        write_text(stage.file("target.geojson"), _dumps(gj))
        files.append("target.geojson")
        if figures:
            try:
                from .plotting import save_figures
            except (ImportError, MissingExtraError):
                record["warnings"] = list(record.get("warnings", [])) + [
                    "figures skipped: matplotlib is not installed (pip install 'lunarhda[plot]')"]
            else:
                files += save_figures(stage.path, res, reference=reference, points=points, safe_zone=safe_zone)
        files.append("result.json")
        record["files"] = sorted(files)
        write_json(stage.file("result.json"), record)
    return record["files"], record


def _dumps(obj) -> str:
    import json

    from .io import json_default

    return json.dumps(obj, indent=2, allow_nan=False, default=json_default) + "\n"
