"""The levelling rule (issue 26, "sloped ground levelled away").

A camera tilted over level ground and a camera looking straight down at a uniform hillside
see the same points, so ``--level auto`` removes no tilt that the input does not explain:
without a pose the cloud is designated as a down-looking camera sees it (a slope seen is
a slope), with one warning and a ``no_safe_site`` reason that say why and how to level it
(``--pose``, or ``--level estimate``, the user's declaration that the dominant plane is
level). A second plane parallel to the first (a box top over the floor, a slab on a
hillside) does not tell the two apart either, and does not level (``lunarhda.level``).
"""
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_contract import _pcd, _run

import lunarhda as hda
from lunarhda.io import PointCloud
from lunarhda.level import frame_from_pose, level_points

TOL_DEG = 5.0                                   # the default --slope-tol
FAST = ["--no-figures", "--footprint", "0.3", "--gsd", "0.04"]


def _auto_warning(tilt_deg, percent=100):
    return (f"lunarhda: warning: --level auto: the dominant plane ({percent} % of the points) is tilted "
            f"{tilt_deg:.1f} deg in the camera frame, beyond the 5 deg slope tolerance, and without a pose the "
            "tilt cannot be told from a slope: it is designated as a slope seen by a camera looking straight "
            "down; if the camera was tilted over level ground, pass --pose x,y,z,roll,pitch,yaw (or --level "
            "estimate to level on that plane)")


def _auto_note(tilt_deg):
    return (f"the ground plane is tilted {tilt_deg:.1f} deg in the camera frame, and without a pose that tilt "
            "cannot be told from a slope, so --level auto kept it as one: if the camera was tilted over level "
            "ground, pass --pose x,y,z,roll,pitch,yaw (or --level estimate)")


def _hill(deg, azimuth_deg=0.0, range_m=2.0, n=(120, 100), noise_m=0.002, seed=0):
    """Camera-frame points (z = range) of a camera looking straight down at a uniform
    hillside of ``deg`` degrees whose fall line is ``azimuth_deg`` from the image x axis."""
    x, y = np.meshgrid(np.linspace(-1, 1, n[0]), np.linspace(-0.8, 0.8, n[1]))
    a = math.radians(azimuth_deg)
    z = range_m + math.tan(math.radians(deg)) * (math.cos(a) * x + math.sin(a) * y)
    z = z + np.random.default_rng(seed).normal(0, noise_m, x.shape)
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()])


POSE = (0.0, 0.0, 1.5, 25.0, 0.0, 0.0)          # x, y, z (m), roll, pitch, yaw (deg): 25 deg off nadir


def _tilted_camera_over_a_floor(box=True):
    """Camera-frame points of level ground seen from ``POSE``; with ``box`` a 0.7 m square
    box top 0.15 m up: a second plane, parallel to the floor (about 10 % of the points)."""
    rng = np.random.default_rng(1)
    x, y = np.meshgrid(np.linspace(-1.2, 1.2, 140), np.linspace(-1.0, 1.0, 120))
    z = rng.normal(0, 0.002, x.shape)
    if box:
        z = z + np.where((np.abs(x - 0.5) < 0.35) & (np.abs(y) < 0.35), 0.15, 0.0)
    world = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    frame = frame_from_pose(POSE[:3], np.deg2rad(POSE[3:]))
    cam = frame.invert(world)
    assert (cam[:, 2] > 0.5).all()              # all in front of the camera
    return cam


def _designate(tmp_path, points, *opts, name="c.pcd"):
    src = tmp_path / "in" / name
    src.parent.mkdir(exist_ok=True)
    _pcd(src, points)
    rc, out, err = _run(["designate", src, "--out", tmp_path / "out", *FAST, *opts])
    rec = json.loads((tmp_path / "out" / "result.json").read_text()) if (tmp_path / "out").exists() else None
    warnings = [ln for ln in err.splitlines() if ln.startswith("lunarhda: warning: ")]
    assert "Traceback" not in err and "Traceback" not in out
    return rc, out, warnings, rec


def _level_warnings(warnings):
    return [w for w in warnings if "--level" in w or "dominant plane" in w]


@pytest.mark.parametrize("deg", [20.0, 35.0])
def test_hillside_under_auto_is_a_slope_not_flat(tmp_path, deg):
    # the issue's reproduction: before, --level auto levelled the hill away ("--level auto
    # levelled the cloud on its dominant plane (tilted 35.0 deg ...") and could answer ok
    rc, out, warnings, rec = _designate(tmp_path, _hill(deg))
    assert rc == 3
    assert _level_warnings(warnings) == [_auto_warning(deg)]
    assert rec["status"] == "no_safe_site" and rec["reason"].endswith("; " + _auto_note(deg))
    assert rec["level"]["mode"] == "auto" and rec["level"]["estimated"] is False
    assert rec["level_frame"]["estimated"] is False
    assert rec["level"]["dominant_plane_tilt_deg"] == pytest.approx(deg, abs=0.2)
    assert rec["level"]["no_safe_site_note"] == _auto_note(deg)
    assert "NO SAFE SITE: " in out and _auto_note(deg) in out and "kept as a slope" in out
    assert "levelled" not in out


def test_hillside_with_level_estimate_is_levelled_as_declared(tmp_path):
    # --level estimate is the user's declaration that the dominant plane is level: honoured,
    # and the slope it removes is said (a rock-free lab scene: the abundance is declared)
    rc, out, warnings, rec = _designate(tmp_path, _hill(35.0), "--level", "estimate", "--rock-abundance", "0")
    assert rc == 0 and rec["status"] == "ok" and rec["slope_deg"] < 1.0
    assert rec["level"]["mode"] == "estimate" and rec["level"]["estimated"] is True
    assert rec["level"]["no_safe_site_note"] is None
    assert _level_warnings(warnings) == [
        "lunarhda: warning: --level estimate levelled the cloud on its dominant plane, tilted 35.0 deg in the "
        "camera frame and declared level: slopes are measured relative to that plane, so ground that is sloped "
        "as a whole looks flat; pass --pose for absolute slopes"]


def test_tilted_camera_over_level_ground_with_a_pose_is_levelled(tmp_path):
    rc, out, warnings, rec = _designate(tmp_path, _tilted_camera_over_a_floor(),
                                        "--pose", ",".join(f"{v:g}" for v in POSE), "--rock-abundance", "0")
    assert rc == 0 and rec["status"] == "ok" and rec["slope_deg"] < 1.0
    assert rec["level"]["mode"] == "pose" and rec["level"]["dominant_plane_tilt_deg"] < 0.5
    assert _level_warnings(warnings) == []
    t = rec["target"]                           # on the floor, off the box
    assert abs(t["z"]) < 0.02 and not (abs(t["x"] - 0.5) < 0.35 and abs(t["y"]) < 0.35)


def test_tilted_camera_over_level_ground_without_a_pose_is_not_levelled(tmp_path):
    # the box top is a second plane parallel to the floor, but a slab on a hillside or a
    # bedding step is one too: no pose, no levelling; the 25 deg is kept as a slope
    rc, out, warnings, rec = _designate(tmp_path, _tilted_camera_over_a_floor(), "--rock-abundance", "0")
    assert rc == 3 and rec["status"] == "no_safe_site"
    tilt = rec["level"]["dominant_plane_tilt_deg"]
    assert tilt == pytest.approx(25.0, abs=0.3)
    assert _level_warnings(warnings) == [_auto_warning(tilt, round(100 * rec["level"]["dominant_plane_fraction"]))]
    assert rec["reason"].endswith("; " + _auto_note(tilt))
    # ... and --level estimate (the floor declared level) levels it: ok, on the floor
    rc, out, warnings, rec = _designate(tmp_path, _tilted_camera_over_a_floor(), "--level", "estimate",
                                        "--rock-abundance", "0")
    assert rc == 0 and rec["status"] == "ok" and rec["level"]["estimated"] is True
    assert len(_level_warnings(warnings)) == 1 and "tilted 25." in warnings[0]


def test_down_looking_camera_over_level_ground_is_unchanged():
    # nothing to explain: no warning, no note, camera-down
    flat = _hill(0.0)
    lv = level_points(PointCloud(flat, "camera", source={"path": "flat"}), "auto")
    rep = lv.level_report
    assert rep["warnings"] == [] and rep["no_safe_site_note"] is None and not rep["estimated"]
    assert rep["frame"] == "camera looking straight down: (x, -y, -z)"


def _slope_deg(points):
    """Slope of the least-squares plane z = a x + b y + c through ``points``."""
    A = np.column_stack([points[:, 0], points[:, 1], np.ones(points.shape[0])])
    (a, b, _), *_ = np.linalg.lstsq(A, points[:, 2], rcond=None)
    return math.degrees(math.atan(math.hypot(a, b)))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(deg=st.floats(TOL_DEG + 0.5, 70.0), azimuth=st.floats(0.0, 360.0), range_m=st.floats(1.0, 20.0),
       seed=st.integers(0, 2 ** 16))
def test_auto_never_levels_a_single_plane_hill_below_the_tolerance(deg, azimuth, range_m, seed):
    # a camera looking straight down at any single-plane hill steeper than the tolerance:
    # auto keeps every degree of it in the points it hands on, and says so
    cam = _hill(deg, azimuth, range_m + math.tan(math.radians(deg)) * 1.3, n=(40, 32), seed=seed)
    lv = level_points(PointCloud(cam, "camera", source={"path": "hill"}), "auto",
                      slope_tolerance_rad=math.radians(TOL_DEG), rng=seed)
    rep = lv.level_report
    assert rep["mode"] == "auto" and not rep["estimated"]
    assert rep["dominant_plane_tilt_deg"] >= TOL_DEG
    assert rep["dominant_plane_tilt_deg"] == pytest.approx(deg, abs=0.5)
    assert _slope_deg(lv.points) == pytest.approx(deg, abs=0.5)
    assert len(rep["warnings"]) == 1 and "cannot be told from a slope" in rep["warnings"][0]
    assert rep["no_safe_site_note"] is not None


@pytest.mark.parametrize("deg", [6.0, 12.0, 50.0])
def test_auto_designates_no_site_on_a_single_plane_hill(deg):
    # through the pipeline: the slope map keeps the hill's slope, no site, and the reason says why
    cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(method="fast", footprint=hda.Footprint(0.3)), gsd_m=0.04,
                        noise="none")
    lv = level_points(PointCloud(_hill(deg), "camera", source={"path": "hill"}), "auto",
                      slope_tolerance_rad=cfg.thresholds.slope_rad)
    res = hda.run_hda(lv, cfg, rng=0)
    slope = np.degrees(res.planes.slope_rad[res.planes.fitted])
    assert np.median(slope) == pytest.approx(deg, abs=0.5) and np.median(slope) > TOL_DEG
    assert res.designation.status == "no_safe_site"
    assert res.designation.reason.endswith(_auto_note(lv.level_report["dominant_plane_tilt_deg"]))
    assert res.restrategise("ls").designation.reason.endswith(lv.level_report["no_safe_site_note"])
