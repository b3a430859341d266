"""Units and scales (issue 26): an assumed unit is said, a contradicted one refused, and a
length off by a unit factor against the others is refused naming the likely unit."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_contract import AUTZEN, DATA, KINECT, _file, _run, _tif, check, samples  # noqa: F401

from lunarhda.lander import Lander
from lunarhda.pipeline import HdaConfig

SRC = os.path.join(os.path.dirname(__file__), "..", "src")
LOLA = os.path.join(SRC, "lunarhda", "data", "lola_dem_south.tif")
FAST = ["--no-figures", "--method", "fast", "--noise", "none"]


def _geo_tif(work, name, z, units=None, crs="EPSG:32615"):
    from rasterio.transform import from_origin

    p = _tif(work, name, z.astype("float32"), crs=crs, transform=from_origin(1000.0, 2030.0, 0.5, 0.5))
    if units:
        import rasterio

        with rasterio.open(p, "r+") as dst:
            dst.units = (units,)
    return p


def _cloud(rng, n=3000, size=30.0, slope=0.0):
    x, y = rng.uniform(0, size, n), rng.uniform(0, size, n)
    return np.column_stack([x, y, slope * x + rng.normal(0, 0.01, n)])


def _lines(err):
    return err.strip().splitlines()


# ---------------------------------------------------------------- an assumed z unit is said

def test_metre_crs_without_band_unit_notes_the_assumption(tmp_path):
    rng = np.random.default_rng(0)
    p = _geo_tif(tmp_path, "d.tif", rng.normal(0, 0.01, (60, 60)))
    rc, _, err = _run(["designate", p, "--out", tmp_path / "o", *FAST])
    assert rc in (0, 3), err
    notes = [x for x in _lines(err) if x.startswith("lunarhda: note: ")]
    assert len(notes) == 1 and "--z-unit" in notes[0] and "metre" in notes[0], err
    assert "declares no unit for its heights" in notes[0]
    rec = json.loads((tmp_path / "o" / "result.json").read_text())
    assert rec["input"]["notes"] == [notes[0][len("lunarhda: note: "):]]


def test_declared_or_band_unit_has_no_note(tmp_path):
    rng = np.random.default_rng(0)
    z = rng.normal(0, 0.01, (60, 60))
    p = _geo_tif(tmp_path, "m.tif", z, units="m")
    rc, _, err = _run(["designate", p, "--out", tmp_path / "o", *FAST])
    assert rc in (0, 3) and "note:" not in err, err
    q = _geo_tif(tmp_path, "n.tif", z)
    rc, _, err = _run(["designate", q, "--out", tmp_path / "p", "--z-unit", "m", *FAST])
    assert rc in (0, 3) and "note:" not in err, err


def test_cloud_without_crs_notes_metres(tmp_path):
    np.save(tmp_path / "c.npy", _cloud(np.random.default_rng(1)))
    rc, _, err = _run(["designate", tmp_path / "c.npy", "--out", tmp_path / "o", *FAST])
    assert rc in (0, 3), err
    assert any(x.startswith("lunarhda: note: ") and "taken as metres" in x and "--z-unit" in x
               for x in _lines(err)), err


def test_map_notes_the_assumption_too(tmp_path):
    rng = np.random.default_rng(0)
    p = _geo_tif(tmp_path, "d.tif", rng.normal(0, 0.01, (60, 60)))
    rc, _, err = _run(["map", p, "--out", tmp_path / "m", "--workers", "0", "--no-progress", "--tile", "64"])
    assert rc in (0, 3), err
    assert sum(x.startswith("lunarhda: note: ") and "--z-unit" in x for x in _lines(err)) == 1, err


# ---------------------------------------------------------------- a contradicted unit is refused

def test_z_unit_conflicting_with_the_band_unit_is_refused(samples, tmp_path):
    p = _geo_tif(tmp_path, "m.tif", np.zeros((60, 60)), units="m")
    line = check(["designate", p, "--out", tmp_path / "out", "--no-figures", "--z-unit", "ft"], 1,
                 "--z-unit ft conflicts with the band's unit 'm'", work=tmp_path, inputs=[p])
    assert "drop --z-unit" in line


def test_z_unit_matching_the_band_unit_is_fine(tmp_path):
    from lunarhda.io import read

    p = _geo_tif(tmp_path, "m.tif", np.zeros((60, 60)), units="metre")
    assert read(p, z_unit="m").source["z_unit_source"] == "declared (m)"


# ---------------------------------------------------------------- lengths off by a unit factor

@pytest.mark.parametrize("factor,fragment", [(1000.0, "millimetres"), (100.0, "centimetres"),
                                             (0.001, "kilometres")])
def test_cloud_in_another_unit_is_refused_naming_it(tmp_path, factor, fragment):
    p = _file(tmp_path, "c.npy", _cloud(np.random.default_rng(0)) * factor)
    line = check(["designate", p, "--out", tmp_path / "out", "--no-figures"], 1, fragment,
                 work=tmp_path, inputs=[p])
    assert "convert" in line


def test_millimetre_cloud_message_names_spacing_and_extent(tmp_path):
    p = _file(tmp_path, "c.npy", _cloud(np.random.default_rng(0)) * 1000.0)
    line = check(["designate", p, "--out", tmp_path / "out", "--no-figures"], 1, "mean point spacing of 547",
                 work=tmp_path, inputs=[p])
    assert "2.998e+04 x 2.999e+04" in line and "millimetres for a lidar frame" in line


def test_heights_in_millimetres_over_metres_are_refused(tmp_path):
    p = _file(tmp_path, "c.npy", _cloud(np.random.default_rng(0), slope=0.1) * [1.0, 1.0, 1000.0])
    check(["designate", p, "--out", tmp_path / "out", "--no-figures"], 1, "taller than it is wide",
          work=tmp_path, inputs=[p])


def test_dem_heights_times_1000_are_refused(tmp_path):
    z = np.add.outer(np.zeros(60), np.linspace(0, 3, 60))
    p = _geo_tif(tmp_path, "d.tif", z * 1000.0)
    check(["designate", p, "--out", tmp_path / "out", "--no-figures"], 1, "--z-unit", work=tmp_path, inputs=[p])


def test_footprint_a_fraction_of_the_given_gsd_is_refused(tmp_path):
    p = _file(tmp_path, "c.npy", _cloud(np.random.default_rng(0)))
    check(["designate", p, "--out", tmp_path / "out", "--no-figures", "--footprint", "0.5", "--gsd", "10"], 1,
          "a tenth of a cell", work=tmp_path, inputs=[p])


@pytest.mark.parametrize("argv,fragment", [
    (["--roughness-tol", "30"], "exceeds the 5 m footprint: a rock taller than the lander is wide is no tolerance; "
                                "it reads like centimetres"),
    (["--roughness-tol", "0.3", "--footprint", "0.2"], "give a tolerance for this lander"),
])
def test_tolerance_against_footprint(samples, tmp_path, argv, fragment):
    check(["designate", samples / "cloud.npy", "--out", tmp_path / "out", "--no-figures", *argv], 2, fragment,
          work=tmp_path)


def test_tolerance_against_footprint_in_the_library():
    from lunarhda.hazards import HazardThresholds

    with pytest.raises(ValueError, match="roughness tolerance 30 m exceeds"):
        HdaConfig(thresholds=HazardThresholds.from_degrees(5.0, 30.0))


# ---------------------------------------------------------------- height sigma 0 is refused

@pytest.mark.parametrize("argv", [
    ["designate", "{s}/cloud.npy", "--out", "{w}/out", "--height-sigma", "0"],
    ["designate", "{s}/cloud.npy", "--out", "{w}/out", "--height-sigma", "1e-9"],
    ["designate", "{s}/cloud.npy", "--out", "{w}/out", "--sensor-position", "0,0,100", "--range-sigma", "0"],
    ["map", "{s}/dem.tif", "--out", "{w}/out", "--lander", "thesis", "--height-sigma", "0"],
])
def test_zero_sigma_is_refused_naming_the_range(samples, tmp_path, argv):
    argv = [a.format(s=samples, w=tmp_path) for a in argv]
    line = check(argv, 2, "must be in [0.0001, 1000] m", work=tmp_path)
    assert "a real sensor has noise" in line


def test_zero_sigma_is_refused_in_the_library():
    from lunarhda.psafe import LanderSiteProbability

    with pytest.raises(ValueError, match=r"height_sigma_m must be in \[0.0001, 1000\]"):
        HdaConfig(height_sigma_m=0.0)
    with pytest.raises(ValueError, match="height_sigma_m must be in"):
        LanderSiteProbability("thesis", 0.0)


# ---------------------------------------------------------------- lander and intrinsics files

@pytest.mark.parametrize("name,text", [
    ("l.yaml", "preset: thesis\nclearance_m: 0.3\nclearance_m: 30\n"),
    ("l.json", '{"preset": "thesis", "clearance_m": 0.3, "clearance_m": 30}'),
])
def test_duplicate_keys_in_a_lander_file_are_refused(samples, tmp_path, name, text):
    p = _file(tmp_path, name, text)
    line = check(["designate", samples / "cloud.npy", "--out", tmp_path / "out", "--no-figures", "--lander", p], 1,
                 "the key 'clearance_m' is given twice", work=tmp_path, inputs=[p])
    assert "keep one" in line


def test_yaml_merge_keys_are_not_duplicates():
    from lunarhda.io.mappings import load_yaml

    doc = load_yaml("base: &b {a: 1, b: 2}\nx:\n  <<: *b\n  b: 3\n", "t")
    assert doc["x"] == {"a": 1, "b": 3}


@pytest.mark.parametrize("name,text", [
    ("k.json", '{"fx": 60, "fy": 60, "cx": 31.5, "cy": 23.5, "fx": 600}'),
    ("k.yaml", "fx: 60\nfy: 60\ncx: 31.5\ncy: 23.5\nfx: 600\n"),
])
def test_duplicate_keys_in_intrinsics_are_refused(samples, tmp_path, name, text):
    p = _file(tmp_path, name, text)
    check(["designate", samples / "depth.png", "--out", tmp_path / "out", "--no-figures", "--intrinsics", p], 1,
          "the key 'fx' is given twice", work=tmp_path, inputs=[p])


@pytest.mark.parametrize("clearance", [30.0, 40.0])
def test_a_clearance_in_centimetres_is_refused(samples, tmp_path, clearance):
    p = _file(tmp_path, "l.yaml", f"preset: thesis\nclearance_m: {clearance:g}\n")
    line = check(["designate", samples / "cloud.npy", "--out", tmp_path / "out", "--no-figures", "--lander", p], 1,
                 "more than the lander is wide", work=tmp_path, inputs=[p])
    assert "centimetres" in line


def test_lander_lengths_checked_in_the_library():
    with pytest.raises(ValueError, match="reads like millimetres"):
        Lander(legs=4, pad_radius_m=2.5, pad_diameter_m=0.5, body_radius_m=2.25, clearance_m=300.0,
               tilt_tolerance_rad=0.1)
    with pytest.raises(ValueError, match="under a thousandth"):
        Lander(legs=4, pad_radius_m=2500.0, pad_diameter_m=500.0, body_radius_m=2250.0, clearance_m=0.3,
               tilt_tolerance_rad=0.1)
    Lander(legs=4, pad_radius_m=2.5, pad_diameter_m=0.5, body_radius_m=2.25, clearance_m=3.0,
           tilt_tolerance_rad=0.1)      # a tall lander (clearance above its radius) is fine


# ---------------------------------------------------------------- legitimate data passes

def test_real_data_passes_the_scale_checks():
    from lunarhda.io import read
    from lunarhda.level import level_points
    from lunarhda.pipeline import _check_dem_scale, _check_points_scale
    from lunarhda.regrid import estimate_gsd

    def points(cloud, cfg):
        p = cloud.points_m()
        span = p[:, :2].max(axis=0) - p[:, :2].min(axis=0)
        _check_points_scale(p, estimate_gsd(p), span, cfg, cloud.crs is None, "x")

    points(read(AUTZEN), HdaConfig())                                          # feet, 0.36 m spacing
    kin = level_points(read(KINECT + ".pcd"), "estimate", rng=0)               # 3 mm, 2 m wide
    from lunarhda.hazards import HazardThresholds
    from lunarhda.planes import PlaneFitConfig
    from lunarhda.footprint import Footprint
    quad = HdaConfig(planes=PlaneFitConfig(footprint=Footprint(0.2)),
                     thresholds=HazardThresholds.from_degrees(10.0, 0.02))
    points(kin, quad)
    points(kin, HdaConfig())
    _check_dem_scale(read(os.path.join(DATA, "earth", "lidar_dem_1m.tif")), HdaConfig())
    lola = read(LOLA)                                                          # 1600 m/px, km relief
    _check_dem_scale(lola, HdaConfig(planes=PlaneFitConfig(footprint=Footprint(5000.0)),
                                     thresholds=HazardThresholds.from_degrees(5.0, 50.0)))


def test_simulated_scan_passes():
    import lunarhda as hda

    scen = hda.table31_scenario(rng=0)
    sc, res = hda.simulate_single_shot(scen.dem, hda.LidarConfig(), hda.HdaConfig(noise="none"), rng=1)
    from lunarhda.pipeline import _check_points_scale
    from lunarhda.regrid import estimate_gsd

    p = sc.points
    _check_points_scale(p, estimate_gsd(p), p[:, :2].max(axis=0) - p[:, :2].min(axis=0), HdaConfig(), True, "scan")


# ---------------------------------------------------------------- PROJ: only lunarhda lines

def test_km_crs_prints_no_proj_db_lines(tmp_path):
    import pyproj

    from lunarhda.io import write_geotiff
    from lunarhda.terrain import Dem

    wkt = pyproj.CRS("+proj=utm +zone=15 +units=km").to_wkt()
    z = np.random.default_rng(0).normal(0, 1e-5, (60, 60))
    write_geotiff(str(tmp_path / "km.tif"), Dem(z, 500.0, (1e6, 2e6), wkt, crs_unit_m=1000.0))
    env = {k: v for k, v in os.environ.items() if k not in ("PROJ_DATA", "PROJ_LIB")}
    env["PYTHONPATH"] = os.path.abspath(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-m", "lunarhda.cli", "designate", str(tmp_path / "km.tif"), "--out",
                        str(tmp_path / "o"), "--footprint", "5000", "--roughness-tol", "50", *FAST],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode in (0, 3), r.stderr
    assert "proj.db" not in r.stderr
    assert all(x.startswith("lunarhda") for x in _lines(r.stderr)), r.stderr


# ---------------------------------------------------------------- the property

def _flagged(rc, err):
    lines = _lines(err)
    units = ("--z-unit", "metres", "millimetres", "centimetres", "kilometres", "feet")
    if rc not in (0, 3):
        return len(lines) == 1 and lines[0].startswith("lunarhda: error: ") and any(u in lines[0] for u in units)
    return any(x.startswith("lunarhda: note: ") and "--z-unit" in x for x in lines)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(factor=st.sampled_from([0.3048, 1000.0, 1 / 0.3048, 0.001]), seed=st.integers(0, 100),
       dem=st.booleans())
def test_undeclared_scaling_is_never_silent(tmp_path_factory, factor, seed, dem):
    rng = np.random.default_rng(seed)
    work = tmp_path_factory.mktemp("p")
    if dem:
        z = np.add.outer(np.zeros(60), np.linspace(0, 1.5, 60)) + rng.normal(0, 0.01, (60, 60))
        p = _geo_tif(work, "d.tif", z * factor)
    else:
        p = _file(work, "c.npy", _cloud(rng, slope=0.05) * factor)
    rc, _, err = _run(["designate", p, "--out", work / "out", *FAST])
    assert _flagged(rc, err), (factor, dem, rc, err)
