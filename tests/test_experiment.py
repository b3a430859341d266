"""TOF camera, PointCloud2 / bags, quadrotor autopilot, and the chapter-4 mission."""
import json

import numpy as np
import pytest

from lunarhda.cli import main
from lunarhda.experiment import MODEL_X_M, MODEL_Y_M, fly_mission, surface_model
from lunarhda.io import InputError
from lunarhda.quadrotor import Quadrotor
from lunarhda.io.bag import decode_pointcloud2, read_bag_points, write_pointcloud2_bag
from lunarhda.sensors import SR4000, Pose, TofCamera, capture
from lunarhda.terrain import plane


def test_sr4000_preset_table41():
    assert (SR4000.width, SR4000.height) == (176, 144)
    assert np.rad2deg(SR4000.hfov_rad) == pytest.approx(69.0) and SR4000.range_sigma_m == 0.01
    # at 2 m the 69 x 56 deg field is 2.75 x 2.13 m: the surface model's size
    assert 2 * 2.0 * np.tan(SR4000.hfov_rad / 2) == pytest.approx(MODEL_X_M, abs=0.01)
    assert 2 * 2.0 * np.tan(SR4000.vfov_rad / 2) == pytest.approx(MODEL_Y_M, abs=0.01)


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0])
def test_camera_sees_a_floor_at_known_distance_and_tilt(tilt_deg):
    floor = plane((800, 800), 0.01, z0_m=0.0)
    cam = TofCamera(64, 48, range_sigma_m=0.0)
    pose = Pose((4.0, 4.0, 1.5), (np.deg2rad(tilt_deg), 0.0, 0.0))
    f = capture(floor, cam, pose, 0)
    pc = f.points_camera[np.isfinite(f.points_camera).all(axis=1)]
    # the floor in the camera frame: a plane at distance 1.5 cos(tilt)... its normal is
    # tilted by tilt_deg from the optical axis, and it is 1.5 m from the camera
    cen = pc.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((pc - cen).T))
    n = V[:, 0] * np.sign(V[2, 0])
    assert np.degrees(np.arccos(min(1.0, abs(n[2])))) == pytest.approx(tilt_deg, abs=0.05)
    assert abs(n @ cen) == pytest.approx(1.5, abs=1e-4)
    # and through the (exact) pose, back in the level frame, at z = 0
    pw = f.points_world[np.isfinite(f.points_world).all(axis=1)]
    assert np.abs(pw[:, 2]).max() < 1e-5


class _Field:
    def __init__(self, name, offset, datatype):
        self.name, self.offset, self.datatype, self.count = name, offset, datatype, 1


class _Msg:
    pass


@pytest.mark.parametrize("big,pad,dtype,code", [(False, 0, "f4", 7), (True, 4, "f4", 7),
                                                (False, 8, "f8", 8), (True, 0, "f8", 8)])
def test_pointcloud2_decoder_endianness_and_padding(big, pad, dtype, code):
    pts = np.array([[1.0, -2.0, 3.5], [0.25, 0.5, -0.75], [np.nan, 0.0, 1.0]])
    end = ">" if big else "<"
    size = np.dtype(dtype).itemsize
    step = 3 * size + pad
    buf = np.zeros((3, step), np.uint8)
    buf[:, :3 * size] = pts.astype(end + dtype).view(np.uint8).reshape(3, 3 * size)
    m = _Msg()
    m.fields = [_Field(k, i * size, code) for i, k in enumerate("xyz")]
    m.is_bigendian, m.point_step, m.row_step = big, step, 3 * step
    m.height, m.width, m.data = 1, 3, buf.ravel()
    np.testing.assert_allclose(decode_pointcloud2(m), pts, equal_nan=True)
    # an organised 3 x 1 cloud with row padding
    m.height, m.width, m.row_step = 3, 1, step + 5
    padded = np.zeros((3, step + 5), np.uint8)
    padded[:, :step] = buf
    m.data = padded.ravel()
    np.testing.assert_allclose(decode_pointcloud2(m), pts, equal_nan=True)


def test_bag_round_trip_and_errors(tmp_path, capsys):
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-0.5, 0.5, 4000), rng.uniform(-0.5, 0.5, 4000), np.full(4000, 1.2)])
    clouds = [floor + [0, 0, 0.01 * k] for k in range(3)]
    bag = tmp_path / "bag"
    write_pointcloud2_bag(bag, "/tof/points", clouds, big_endian=True, pad_bytes=4)
    pts, info = read_bag_points(bag, "/tof/points", 2)
    np.testing.assert_allclose(pts, clouds[2].astype(np.float32), atol=1e-6)
    assert info["index"] == 2 and info["timestamp_ns"] == 1_200_000_000
    assert read_bag_points(bag, None, time_ns=1_090_000_000)[1]["index"] == 1
    with pytest.raises(InputError, match="no PointCloud2 topic '/lidar'"):
        read_bag_points(bag, "/lidar")
    # the camera looks straight down at a floor 1.2 m away: designate from the bag. A lab
    # floor holds no rocks but those the map shows: declared (the estimate, from no detection
    # at all, leaves P(safe) at its prior for a 20 cm lander that a 1 cm pebble tilts); the
    # chapter-4 tolerance: the 0.3 m default exceeds a 0.2 m lander and is refused (issue 26)
    out = tmp_path / "o"
    assert main(["designate", str(bag), "--topic", "/tof/points", "--out", str(out), "--footprint", "0.2",
                 "--roughness-tol", "0.02", "--gsd", "0.02", "--no-figures", "--rock-abundance", "0"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["status"] == "ok" and rec["input"]["format"] == "bag" and rec["input"]["topic"] == "/tof/points"
    assert rec["input"]["index"] == 0 and rec["level"]["mode"] == "auto"
    # negative indices count from the end, on purpose: -1 is the last message (index 2)
    assert read_bag_points(bag, "/tof/points", -1)[1]["index"] == 2
    assert main(["designate", str(bag), "--index", "-1", "--out", str(tmp_path / "last"), "--footprint", "0.2",
                 "--roughness-tol", "0.02", "--gsd", "0.02", "--no-figures", "--rock-abundance", "0"]) == 0
    assert json.loads((tmp_path / "last" / "result.json").read_text())["input"]["index"] == 2
    with pytest.raises(InputError, match=r"index -4 out of range: topic /tof/points has 3 messages"):
        read_bag_points(bag, "/tof/points", -4)
    capsys.readouterr()
    rc = main(["designate", str(bag), "--topic", "/nope", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "no PointCloud2 topic '/nope'" in err[0]


def test_autopilot_reaches_commanded_point():
    q = Quadrotor([0.0, 0.0, 0.0], rng=1)
    target = np.array([1.0, -0.5, 2.0])
    assert q.fly_to(target, tol_m=0.03, settle_s=0.5, timeout_s=20.0)
    assert np.linalg.norm(q.p - target) < 0.03 and np.linalg.norm(q.v) < 0.1
    assert np.abs(q.rpy[:2]).max() < np.deg2rad(2.0)


def test_mission_end_to_end_combined_strategy_lands_safely():
    dem = surface_model()
    r = fly_mission(dem, "ls+dtnr+dtns", rng=0)
    assert r.status == "landed" and r.safe
    assert r.error_m < 0.02
    assert r.true_slope_deg < 10.0 and r.max_rock_height_m < 0.02
    assert r.touchdown_xy_m[1] > MODEL_Y_M / 3         # not on the slant
    again = fly_mission(dem, "ls+dtnr+dtns", rng=0)
    assert again.touchdown_xy_m == r.touchdown_xy_m     # one seed, one flight


def test_cli_experiment(tmp_path):
    out = tmp_path / "e"
    assert main(["experiment", "--strategy", "ls,ls+dtnr+dtns", "--runs", "1", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert [r["strategy"] for r in s["runs"]] == ["ls", "ls+dtnr+dtns"]
    for name in ("trajectories.png", "tof_points.png", "cost_maps.png", "summary.md"):
        assert (out / name).stat().st_size > 0


def test_designate_bag_with_a_given_tilted_pose(tmp_path):
    # a TOF frame captured from a tilted pose, stored in a bag, levelled by that pose
    dem = surface_model()
    pose = Pose((1.4, 1.1, 2.0), (np.deg2rad(8.0), np.deg2rad(-5.0), np.deg2rad(20.0)))
    f = capture(dem, SR4000, pose, 3)
    cam = f.points_camera[np.isfinite(f.points_camera).all(axis=1)]
    bag = tmp_path / "tilted"
    write_pointcloud2_bag(bag, "/tof", [cam])
    out = tmp_path / "o"
    assert main(["designate", str(bag), "--out", str(out), "--footprint", "0.2", "--slope-tol", "10",
                 "--roughness-tol", "0.02", "--gsd", "0.02", "--no-figures",
                 "--pose", "1.4,1.1,2.0,8,-5,20"]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["level"]["frame"].startswith("given sensor pose") and rec["level"]["mode"] == "pose"
    t = rec["target"]
    # levelled by the pose, the flat floor is at z = 0 and the target is on it
    assert abs(t["z"]) < 0.01 and t["y"] > MODEL_Y_M / 3
    from lunarhda.truth import touchdown_truth
    from lunarhda.experiment import FOOTPRINT, THRESHOLDS
    assert FOOTPRINT.size_m == 0.2
    assert touchdown_truth(dem, t["x"], t["y"], FOOTPRINT, THRESHOLDS).safe


def test_truncated_pcd_on_the_command_line(tmp_path, capsys):
    p = tmp_path / "t.pcd"
    p.write_bytes(b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100\n"
                  b"HEIGHT 1\nPOINTS 100\nDATA binary\n" + b"\0" * 100)
    rc = main(["designate", str(p), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "PCD truncated: 8 of 100 points" in err[0]
    assert not (tmp_path / "o").exists()
