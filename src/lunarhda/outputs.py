"""The result set of a designation, as files (what ``lunarhda designate`` writes).

``write_outputs(result, out)`` stages everything and swaps it into ``out`` as one set
(``io.OutputDir``): the maps as Cloud-Optimised GeoTIFFs (``MAPS``, and ``PSAFE_MAPS`` when
P(safe) was computed; ``io.write_cogs``, the writer of ``lunarhda map`` too) in the input's
CRS and units with band descriptions and units, NaN where nothing is known,
``result.json``, the target, footprint and safe zone as ``target.gpkg`` (native CRS) and,
for an Earth CRS, ``target.geojson`` (RFC 7946, WGS 84; ``io.geojson``), and the figures
(PNG, needs the ``plot`` extra). The file names are fixed: other tools read them.
"""
from __future__ import annotations

import numpy as np

from .io import OutputDir, write_geotiff, write_json, write_npy
from .io.errors import MissingExtraError
from .io.geojson import target_features, write_vectors
from .io.geotiff import UNIT_1, UNIT_DEG, UNIT_M
from .viewer import VIEW_NAME, view_hook

__all__ = ["MAPS", "PSAFE_MAPS", "write_maps", "write_outputs"]

#: file -> (attribute path on HdaResult, band description, units)
MAPS = {
    "dem.tif": ("dem.z_m", "uniform DEM elevation (thesis eq. 4)", UNIT_M),
    "smooth_planes.tif": ("planes.z_smooth_m", "smooth-plane elevation at the cell (eq. 11)", UNIT_M),
    "slope_deg.tif": ("planes.slope_deg", "smooth-plane slope (eq. 12)", UNIT_DEG),
    "roughness_m.tif": ("planes.roughness_m", "roughness |Z - Zs| (eq. 13)", UNIT_M),
    "cost_terrain.tif": ("maps.terrain", "terrain cost (eq. 14)", UNIT_1),
    "cost_dtnr.tif": ("maps.dtnr", "distance-to-nearest-rock cost (eq. 15)", UNIT_1),
    "cost_dtns.tif": ("maps.dtns", "distance-to-nearest-slant cost (eq. 15)", UNIT_1),
    "cost_integrated.tif": ("maps.integrated", "integrated cost (eq. 18)", UNIT_1),
}

#: float maps compressed without GDAL's predictor (piecewise: half the size without it;
#: ``io.RasterBand.predictor``)
NO_PREDICTOR = ("cost_dtnr.tif", "cost_dtns.tif")

#: maps written when the result has them (P(safe) was computed: ``HdaResult.safety``)
PSAFE_MAPS = {
    "p_safe.tif": ("p_safe", "P(safe): lander x footprint rule x unresolved rocks, best orientation "
                             "(nodata where the lander's footprint is unknown or leaves the map)", UNIT_1),
    "p_unresolved.tif": ("assessment.unresolved.p", "P(no rock the sampling leaves unresolved breaks the "
                                                    "lander or the footprint rule) (nodata where not "
                                                    "evaluated)", UNIT_1),
    "height_sigma.tif": ("height_sigma_m", "per-node height sigma of the DEM (nodata where unknown)", UNIT_M),
}


def _get(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def _unknown(res, attr: str):
    """Cells of a P(safe) map where nothing was evaluated (written as NaN, not 0), or None.

    ``p_safe``: the lander's body is not inside the map and known (``LanderSafety.evaluated``);
    ``p_unresolved``: besides those, the cells below ``safety.P_FLOOR``, which the
    unresolved-rock factor skips (their P(safe) is known: 0)."""
    from .safety import P_FLOOR

    lander = res.assessment.lander if res.assessment is not None else res.safety
    evaluated = np.asarray(lander.evaluated, bool)
    if attr == "p_safe":
        return ~evaluated
    if attr == "assessment.unresolved.p":
        return ~(evaluated & (res.assessment.p_geometry >= P_FLOOR))
    return None


def write_maps(stage: OutputDir, res) -> list[str]:
    """Write every map of ``MAPS`` into the stage; returns the file names.

    NaN is nodata in every map: an unknown cell of P(safe) is NaN, never 0 (0 reads as
    "certainly unsafe")."""
    for name, (attr, desc, units) in MAPS.items():
        write_geotiff(stage.file(name), res.dem, _get(res, attr), description=desc, units=units,
                      predictor=name not in NO_PREDICTOR)
    names = list(MAPS)
    for name, (attr, desc, units) in PSAFE_MAPS.items():
        if res.safety is None or (attr.startswith("assessment.") and res.assessment is None):
            continue
        value = _get(res, attr)
        if value is not None:
            value = np.where(np.isfinite(value), value, np.nan)   # an unknown sigma is nodata
            unknown = _unknown(res, attr)
            if unknown is not None:
                value[unknown] = np.nan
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
                  record=None, safe_zone=None, reference=None, points=None, extra=None) -> tuple[list[str], dict]:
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
                write_geotiff(stage.file(name), value, description="reference DEM (the truth)", units=UNIT_M)
            files.append(name)
        d = res.designation
        names, warns = write_vectors(
            stage.path, "target", target_features(res, safe_zone=safe_zone), res.dem.crs,
            local_frame="lunarhda level frame (m)" if res.level is not None else "local frame of the input (m)",
            name="lunarhda target", properties={"status": d.status, "strategy": d.strategy})
        files += names
        if warns:
            record["warnings"] = list(record.get("warnings", [])) + warns
        if figures:
            try:
                from .plotting import save_figures
            except (ImportError, MissingExtraError):
                record["warnings"] = list(record.get("warnings", [])) + [
                    "figures skipped: matplotlib is not installed (pip install 'lunarhda[plot]')"]
            else:
                files += save_figures(stage.path, res, reference=reference, points=points, safe_zone=safe_zone)
        files.append("result.json")
        if figures:
            files.append(VIEW_NAME)
        record["files"] = sorted(files)
        write_json(stage.file("result.json"), record)
        if figures:    # the page reads the result set it shows: written last
            view_hook(stage.path, record, stage.file("result.json"))
    return record["files"], record

