"""Command line: the demo end to end, a scan/designate round trip, every bad-input path."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from lunarhda.cli import main

REQUIRED = {"status", "strategy", "target", "cell", "cost", "slope_deg", "roughness_m", "weights",
            "grid", "parameters"}


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["demo", "--out", str(out)]) == 0
    return out


def test_demo_target_in_safe_zone(demo_dir):
    rec = json.loads((demo_dir / "result.json").read_text())
    assert REQUIRED <= set(rec)
    assert rec["status"] == "ok" and rec["strategy"] == "ls+dtnr+dtns"
    x0, y0, x1, y1 = rec["scenario"]["safe_zone"]
    t = rec["target"]
    assert x0 <= t["x"] <= x1 and y0 <= t["y"] <= y1
    assert rec["scenario"]["inside_safe_zone"] and rec["scenario"]["true_safe"]
    assert set(rec["weights"]) == {"terrain", "dtnr", "dtns"}
    assert sum(rec["weights"].values()) == pytest.approx(1.0)
    assert rec["grid"]["shape"] == [101, 101]
    assert rec["grid"]["gsd_m"] == pytest.approx(0.8749, abs=1e-4)
    assert [s["strategy"] for s in rec["strategies"]] == ["ls", "ls+dtnr", "ls+dtns", "ls+dtnr+dtns", "psafe"]
    for name in ("overview.png", "cost.png", "slope.png", "roughness.png", "dtnr.png", "dtns.png",
                 "reference_dem.png", "lidar_points.png", "dem.png", "cost_integrated.tif",
                 "slope_deg.tif", "roughness_m.tif", "reference_dem.tif", "points.npy"):
        assert (demo_dir / name).stat().st_size > 0, name
    assert not [p for p in os.listdir(demo_dir.parent) if p.startswith(".lunarhda-")]


def test_demo_is_deterministic(demo_dir, tmp_path):
    out = tmp_path / "again"
    assert main(["demo", "--out", str(out), "--no-figures"]) == 0
    a = json.loads((demo_dir / "result.json").read_text())
    b = json.loads((out / "result.json").read_text())
    for key in ("target", "cell", "cost", "weights", "strategies"):
        assert a[key] == b[key]


def test_scan_then_designate_round_trip(demo_dir, tmp_path):
    pts = tmp_path / "pts.npy"
    assert main(["scan", str(demo_dir / "reference_dem.tif"), "--out", str(pts), "--seed", "3"]) == 0
    arr = np.load(pts)
    assert arr.shape == (10000, 3)
    out = tmp_path / "des"
    # the demo's rock field holds rocks this sampling cannot certify against (P(safe) 0.89):
    # the round trip is about the formats, so the P(safe) gate is off
    assert main(["designate", str(pts), "--out", str(out), "--gsd", "0.875", "--no-figures",
                 "--min-psafe", "none"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["status"] == "ok"
    assert 62 <= rec["target"]["x"] <= 80 and 41 <= rec["target"]["y"] <= 59
    # the same from CSV with a header, and from the DEM GeoTIFF directly
    csv = tmp_path / "pts.csv"
    np.savetxt(csv, arr, delimiter=",", header="x,y,z", comments="")
    assert main(["designate", str(csv), "--out", str(tmp_path / "c"), "--gsd", "0.875",
                 "--no-figures", "--min-psafe", "none"]) == 0
    assert json.loads((tmp_path / "c" / "result.json").read_text())["target"] == rec["target"]
    assert main(["designate", str(demo_dir / "dem.tif"), "--out", str(tmp_path / "d")]) == 0
    assert (tmp_path / "d" / "cost.png").exists()
    # the full-resolution method and concentration steps from the command line
    assert main(["designate", str(pts), "--out", str(tmp_path / "f"), "--gsd", "0.875", "--method",
                 "fast", "--refine-steps", "5", "--no-figures", "--min-psafe", "none"]) == 0
    fast = json.loads((tmp_path / "f" / "result.json").read_text())
    assert fast["parameters"]["lmeds"]["method"] == "fast"
    assert fast["parameters"]["lmeds"]["refine_steps"] == 5
    assert fast["parameters"]["lmeds"]["fast_robust"] == "consensus"
    assert 62 <= fast["target"]["x"] <= 80 and 41 <= fast["target"]["y"] <= 59


def test_designate_real_lidar_dem(tmp_path):
    path = os.path.join(os.path.dirname(__file__), "..", "data", "earth", "lidar_dem_1m.tif")
    out = tmp_path / "real"
    assert main(["designate", path, "--out", str(out), "--footprint", "5", "--no-figures"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["grid"]["shape"] == [400, 400] and rec["crs"]["name"] == "NAD83 / UTM zone 15N"
    # prairie-pothole ground has gentle open fields: a site exists, and it is safe on the
    # DEM itself (least-squares plane under the footprint, independent of the LMedS code)
    assert rec["status"] == "ok"
    from lunarhda.footprint import Footprint
    from lunarhda.io import read_dem
    from lunarhda.truth import touchdown_truth
    dem = read_dem(path)
    t = rec["target"]
    tt = touchdown_truth(dem, t["x"], t["y"], Footprint(5.0))
    assert tt.inside_map and tt.safe and tt.slope_deg < 5.0 and tt.max_deviation_m < 0.3
    # the target's pixel in the written cost map holds the reported cost
    import rasterio
    with rasterio.open(out / "cost_integrated.tif") as src:
        row, col = src.index(t["x"], t["y"])
        assert src.read(1)[row, col] == pytest.approx(rec["cost"], rel=1e-6)
        assert src.crs.to_epsg() == 26915


@pytest.fixture
def cloud(tmp_path):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000), rng.normal(0, 0.01, 3000)])
    p = tmp_path / "cloud.npy"
    np.save(p, pts)
    return p, pts


def test_nan_rows_dropped_with_warning(capsys, tmp_path, cloud):
    _, pts = cloud
    p = pts.copy()
    p[:7, 2] = np.inf
    np.save(tmp_path / "w.npy", p)
    assert main(["designate", str(tmp_path / "w.npy"), "--out", str(tmp_path / "w"), "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "warning: dropped 7 rows with NaN or infinite coordinates" in err


@pytest.mark.parametrize("fill,says", [(-9999.0, "30 points at z = -9999 m, a nodata fill"),
                                       (-32768.0, "30 points at z = -32768 m, a nodata fill"),
                                       (1e30, "heights up to 1e+30 m are implausible"),
                                       (-3.4028234663852886e38, "heights up to 3.4e+38 m are implausible")])
def test_nodata_fill_heights_in_a_cloud_are_refused(capsys, tmp_path, cloud, fill, says):
    # an undeclared fill is not ground: one line naming the value, exit 1, nothing written
    import hashlib

    _, pts = cloud
    p = pts.copy()
    p[::100, 2] = fill
    np.save(tmp_path / "f.npy", p)
    before = hashlib.sha256((tmp_path / "f.npy").read_bytes()).hexdigest()
    assert main(["designate", str(tmp_path / "f.npy"), "--out", str(tmp_path / "f"), "--no-figures"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0] and "nodata" in err[0]
    assert not (tmp_path / "f").exists()
    assert hashlib.sha256((tmp_path / "f.npy").read_bytes()).hexdigest() == before


def test_console_script_entry_point(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "lunarhda")
    r = subprocess.run([exe, "designate", str(tmp_path / "nope.ply"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [f"lunarhda: error: file not found: {tmp_path / 'nope.ply'}"]
    assert "Traceback" not in r.stderr
