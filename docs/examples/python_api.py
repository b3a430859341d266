"""lunarhda from Python: read real data, designate, open the maps as xarray.

Run it as a script (``python docs/examples/python_api.py OUT_DIR``); the test suite runs it
too (``tests/test_examples.py``). Each step is what the command line does, as a library
call.
"""
import os
import sys

import numpy as np

import lunarhda as hda

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "..", "data")


def main(out_dir: str) -> dict:
    found = {}

    # 1. A Kinect frame (PCD, camera frame). It must be levelled before hazards mean
    #    anything. This camera is 44 deg off nadir over a level lab floor, which the frame
    #    alone cannot tell from a 44 deg slope: "auto" would keep the tilt as a slope (no
    #    safe site); "estimate" declares the dominant plane (the floor) level and levels on it.
    cloud = hda.read(os.path.join(DATA, "depth", "frame_20121214T142255.814212.pcd"))
    cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(footprint=hda.Footprint(0.2)),
                        thresholds=hda.HazardThresholds.from_degrees(10.0, 0.02), gsd_m=0.01)
    level = hda.level_points(cloud, "estimate", slope_tolerance_rad=cfg.thresholds.slope_rad, rng=0)
    kinect = hda.run_hda(level, cfg, rng=0)
    print(cloud, "->", level.level_report["frame"])
    print(kinect)
    found["kinect"] = kinect

    # 2. Airborne lidar (LAZ) in Oregon Lambert, international feet: read in the file's CRS,
    #    computed in metres, written back in feet so that the rasters overlay the source.
    autzen = hda.read(os.path.join(DATA, "earth", "autzen_trim.laz"))
    res = hda.run_hda(autzen, hda.HdaConfig(gsd_m=1.0), rng=0)
    files, record = hda.write_outputs(res, os.path.join(out_dir, "autzen"), figures=False)
    print(autzen.crs.name, autzen.crs.unit_name, "->", record["target"], f"({len(files)} files)")
    found["autzen"] = (res, record)

    # 3. A lidar DEM (GeoTIFF, UTM 15N), and the result as an xarray Dataset (north-up,
    #    rioxarray-compatible CRS), from which the DEM can go round again.
    dem = hda.read(os.path.join(DATA, "earth", "lidar_dem_1m.tif"))
    res = hda.run_hda(dem, hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast")), rng=0)
    ds = res.to_xarray()
    print(ds["slope"].attrs["units"], float(ds["slope"].mean()), ds.attrs["status"])
    again = hda.run_hda(ds["elevation"], hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast")), rng=0)
    assert again.designation == res.designation
    found["dem"] = (res, ds)

    # 4. A bare array with its cell size (row 0 at the smallest y).
    z = np.zeros((80, 80))
    found["array"] = hda.run_hda(z, cell_size_m=0.5)
    return found


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out/python_api")
