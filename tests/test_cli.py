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
    assert [s["strategy"] for s in rec["strategies"]] == ["ls", "ls+dtnr", "ls+dtns", "ls+dtnr+dtns"]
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
    assert main(["designate", str(pts), "--out", str(out), "--gsd", "0.875", "--no-figures"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["status"] == "ok"
    assert 62 <= rec["target"]["x"] <= 80 and 41 <= rec["target"]["y"] <= 59
    # the same from CSV with a header, and from the DEM GeoTIFF directly
    csv = tmp_path / "pts.csv"
    np.savetxt(csv, arr, delimiter=",", header="x,y,z", comments="")
    assert main(["designate", str(csv), "--out", str(tmp_path / "c"), "--gsd", "0.875",
                 "--no-figures"]) == 0
    assert json.loads((tmp_path / "c" / "result.json").read_text())["target"] == rec["target"]
    assert main(["designate", str(demo_dir / "dem.tif"), "--out", str(tmp_path / "d")]) == 0
    assert (tmp_path / "d" / "cost.png").exists()
    # the full-resolution method and concentration steps from the command line
    assert main(["designate", str(pts), "--out", str(tmp_path / "f"), "--gsd", "0.875", "--method",
                 "fast", "--refine-steps", "5", "--no-figures"]) == 0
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
    assert rec["status"] in ("ok", "no_safe_site")
    assert rec["grid"]["shape"] == [400, 400]


def _err(capsys, argv, code=None):
    rc = None
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    if code is not None:
        assert rc == code
    assert len(err) == 1, err
    assert err[0].startswith("lunarhda: error: ")
    return err[0]


@pytest.fixture
def cloud(tmp_path):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000), rng.normal(0, 0.01, 3000)])
    p = tmp_path / "cloud.npy"
    np.save(p, pts)
    return p, pts


def test_bad_inputs_one_line_and_no_output(capsys, tmp_path, cloud):
    good, pts = cloud
    out = tmp_path / "o"
    cases = []

    def case(argv, expect, code=None):
        cases.append((argv, expect, code))

    case(["designate", str(tmp_path / "none.npy"), "--out", str(out)], "file not found")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    case(["designate", str(tmp_path / "x.xyz"), "--out", str(out)], "unknown point-cloud format '.xyz'")
    np.save(tmp_path / "shape.npy", np.zeros((10, 2)))
    case(["designate", str(tmp_path / "shape.npy"), "--out", str(out)], r"shape (N, 3), got (10, 2)")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3)))
    case(["designate", str(tmp_path / "empty.npy"), "--out", str(out)], "point cloud too small: 0 points")
    np.save(tmp_path / "small.npy", pts[:5])
    case(["designate", str(tmp_path / "small.npy"), "--out", str(out)], "point cloud too small: 5 points")
    nan = pts[:20].copy()
    nan[3:, 0] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    case(["designate", str(tmp_path / "nan.npy"), "--out", str(out)], "point cloud too small: 3 points")
    case(["designate", str(good), "--out", str(out), "--footprint", "500"], "larger than the")
    case(["designate", str(good), "--out", str(out), "--slope-tol", "0"], "--slope-tol: must be > 0", 2)
    case(["designate", str(good), "--out", str(out), "--roughness-tol", "-1"], "--roughness-tol: must be > 0", 2)
    case(["designate", str(good), "--out", str(out), "--gsd", "0"], "--gsd: must be > 0", 2)
    case(["designate", str(good), "--out", str(out), "--gsd", "nan"], "--gsd: must be finite", 2)
    case(["designate", str(good), "--out", str(out), "--strategy", "ls+rocks"], "invalid choice: 'ls+rocks'", 2)
    case(["designate", str(good), "--out", str(out), "--footprint", "abc"], "expected a number, got 'abc'", 2)
    (tmp_path / "bad.tif").write_bytes(b"II*\0garbage")
    case(["designate", str(tmp_path / "bad.tif"), "--out", str(out)], "cannot read GeoTIFF")
    case(["scan", str(tmp_path / "none.tif"), "--out", str(tmp_path / "p.npy")], "file not found")
    np.save(tmp_path / "dem.npy", np.zeros((50, 50)))
    case(["scan", str(tmp_path / "dem.npy"), "--out", str(tmp_path / "p.npy")], "needs a cell size")
    case(["scan", str(tmp_path / "dem.npy"), "--cell-size", "1", "--out", str(tmp_path / "p.txt")],
         "--out must end in .npy")
    case(["scan", str(tmp_path / "dem.npy"), "--cell-size", "1", "--samples", "0",
          "--out", str(tmp_path / "p.npy")], "--samples: must be > 1", 2)
    case(["demo", "--out", str(out), "--strategy", "nope"], "invalid choice", 2)
    case(["frobnicate"], "invalid choice", 2)
    for argv, expect, code in cases:
        line = _err(capsys, argv, code)
        assert expect in line, (argv, line)
    assert not out.exists() and not (tmp_path / "p.npy").exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]


def test_nan_rows_dropped_with_warning(capsys, tmp_path, cloud):
    _, pts = cloud
    p = pts.copy()
    p[:7, 2] = np.inf
    np.save(tmp_path / "w.npy", p)
    assert main(["designate", str(tmp_path / "w.npy"), "--out", str(tmp_path / "w"), "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "warning: dropped 7 rows with NaN or infinite coordinates" in err


def test_console_script_entry_point(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "lunarhda")
    r = subprocess.run([exe, "designate", str(tmp_path / "nope.ply"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [f"lunarhda: error: file not found: {tmp_path / 'nope.ply'}"]
    assert "Traceback" not in r.stderr
