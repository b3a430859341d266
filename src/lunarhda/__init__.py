"""lunarhda: Lidar-based Hazard Detection and Avoidance for planetary landing.

The pipeline of Lee, "Performance Analysis of Lidar-based Lunar Landing Point
Designation and its Verification Using Quadrotor" (SNU MSc thesis): scanning-lidar
model, uniform DEM by bilinear regridding, LMedS smooth planes (slope, roughness),
terrain / DTNR / DTNS hazard costs with adaptive MapCost weights, and designation.

One module per stage: ``terrain`` -> ``lidar`` -> ``regrid`` -> ``planes`` ->
``hazards`` -> ``designation``; ``pipeline`` composes them; ``regionmap`` runs them
tile by tile over whole DTMs, on Dask; ``footprint`` is the lander
footprint that planes, hazards, designation and ``truth`` share; ``io`` (readers,
writers), ``level`` (sensor frames), ``outputs``, ``plotting`` and ``cli`` are the outer
layer; ``core`` holds the numba kernels. ``planes`` is a package: ``config``,
``result``, ``exact``, ``fast`` and the ``reference`` oracles.

    import lunarhda as hda
    cloud = hda.read("frame.pcd")                         # PointCloud (camera frame)
    level = hda.level_points(cloud, "auto")               # PointCloud (level frame)
    res = hda.run_hda(level, hda.HdaConfig(), rng=0)      # HdaResult
    ds = res.to_xarray()                                  # xarray.Dataset, north-up
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

# Public names and the module that defines each. They are imported on first use (PEP 562):
# ``import lunarhda`` costs nothing, so the command line starts at once and takes Ctrl-C
# from the first moment; ``lunarhda.run_hda`` imports the pipeline when it is touched.
_EXPORTS = {
    ".terrain": ("Dem", "SafeZone", "Scenario", "table31_scenario"),
    ".lidar": ("LidarConfig", "LidarScan", "scan", "gsd_from_fov"),
    ".regrid": ("Regridded", "regrid"),
    ".footprint": ("Footprint",),
    ".planes": ("PlaneFitConfig", "FastOptions", "SmoothPlanes", "fit_planes", "fit_planes_fast",
                "fit_planes_reference", "n_trials_for"),
    ".hazards": ("HazardThresholds", "HazardMaps", "Strategy", "STRATEGIES", "get_strategy", "hazard_maps"),
    ".designation": ("Designation", "designate", "eligible_cells"),
    ".pipeline": ("HdaConfig", "HdaResult", "run_hda", "run_hda_points", "simulate_single_shot"),
    ".truth": ("TouchdownTruth", "touchdown_truth"),
    ".io": ("read", "PointCloud"),
    ".level": ("level_points", "LEVEL_MODES"),
    ".outputs": ("write_outputs",),
    ".regionmap": ("RegionMapConfig", "RegionMapResult", "Site", "map_region"),
    ".lander": ("Lander", "LANDER_PRESETS", "get_lander"),
    ".sampling": ("RayNoise", "SensorNoise", "EmpiricalNoise", "SamplingModel", "Sampling"),
    ".psafe": ("PsafeConfig", "LanderSafety", "lander_safety", "lander_safety_monte_carlo"),
    ".safety": ("SiteSafety", "assess_sites"),
    ".unresolved": ("RockModel", "UnresolvedRocks", "unresolved_rocks", "planted_detectability"),
    ".footrule": ("FootprintRuleSafety", "footprint_rule_probability"),
    ".beamlidar": ("BeamLidarConfig", "BeamScan", "beam_scan"),
    ".descent": ("DescentConfig", "DescentResult", "simulate_descent"),
    ".log": ("LunarhdaWarning",),
    ".stream": ("FrameStream", "StreamFrame"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = [name for names in _EXPORTS.values() for name in names]


def __getattr__(name: str):
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'lunarhda' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
