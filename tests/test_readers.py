"""Sensor formats and level frames against files of known content."""
import json
import os

import numpy as np
import pytest

from lunarhda.cli import main
from lunarhda.io import InputError, read
from lunarhda.io.depth import Intrinsics, depth_to_points, read_depth_image, read_intrinsics
from lunarhda.io.las import read_las
from lunarhda.io.pcd import lzf_decompress, read_pcd
from lunarhda.level import camera_down_to_terrain, estimate_level_frame, rotation_between

DATA = os.path.join(os.path.dirname(__file__), "..", "data")
FRAME = os.path.join(DATA, "depth", "frame_20121214T142255.814212")


def test_real_kinect_pcd_count_and_bounds():
    # data/README.md: organised 640 x 480, 271,575 finite points
    pts, shape = read_pcd(FRAME + ".pcd")
    assert shape == (480, 640) and pts.shape == (307200, 3)
    good = np.isfinite(pts).all(axis=1)
    assert good.sum() == 271575
    lo, hi = pts[good].min(axis=0), pts[good].max(axis=0)
    assert lo == pytest.approx([-0.9103, -0.7244, 0.671], abs=1e-3)
    assert hi == pytest.approx([0.6177, 0.3218, 1.713], abs=1e-3)


def test_depth_image_back_projection_matches_pcl():
    # PCL wrote the PCD from this very depth image: our pinhole back-projection must agree
    k = read_intrinsics(FRAME + ".xml")
    assert k == Intrinsics(525.0, 525.0, 320.0, 240.0, 0.001)
    depth = read_depth_image(FRAME + "_depth.tiff")
    assert depth.shape == (480, 640) and depth.dtype == np.uint16
    assert (depth > 0).mean() == pytest.approx(0.884, abs=0.001)   # "88 % valid"
    q = depth_to_points(depth, k)
    p, _ = read_pcd(FRAME + ".pcd")
    both = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
    assert both.sum() == 271575
    assert np.abs(p[both] - q[both]).max() < 1e-6


def test_real_laz_scaled_coordinates_in_feet():
    # data/README.md: 110,000 points, Oregon Lambert in international feet, z 406-521 ft
    pts, crs, info = read_las(os.path.join(DATA, "earth", "autzen_trim.laz"))
    assert pts.shape == (110000, 3) and crs.unit_m == 0.3048 and crs.unit_name == "foot"
    assert "Lambert" in crs.name and info["crs_source"].startswith("file")
    assert 406.0 <= pts[:, 2].min() < 407.0 and 520.0 < pts[:, 2].max() <= 521.0
    pc = read(os.path.join(DATA, "earth", "autzen_trim.laz"))
    assert pc.frame == "terrain" and pc.unit_m == 0.3048 and pc.z_unit_m == 0.3048
    np.testing.assert_allclose(pc.points_m(), pts * 0.3048)


def _lzf_literal(data: bytes) -> bytes:
    out = bytearray()
    for i in range(0, len(data), 32):
        chunk = data[i:i + 32]
        out.append(len(chunk) - 1)
        out += chunk
    return bytes(out)


def test_lzf_literals_and_back_references():
    assert lzf_decompress(_lzf_literal(b"hello world" * 7), 77) == b"hello world" * 7
    # 'ab' then a back reference of length 2 + 4 = 6 at distance 2: 'abababab'
    assert lzf_decompress(bytes([1]) + b"ab" + bytes([4 << 5, 1]), 8) == b"abababab"
    with pytest.raises(ValueError, match="corrupt"):
        lzf_decompress(bytes([5]) + b"ab", 7)


def _pcd_header(mode, n, fields="x y z", size="4 4 4", typ="F F F"):
    return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\nTYPE {typ}\nCOUNT 1 1 1\n"
            f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n").encode()


PTS = np.array([[0.5, -1.0, 2.0], [1.5, 2.5, -3.25], [np.nan, np.nan, np.nan]], np.float32)


@pytest.mark.parametrize("mode", ["ascii", "binary", "binary_compressed"])
def test_pcd_modes(tmp_path, mode):
    p = tmp_path / f"{mode}.pcd"
    if mode == "ascii":
        body = "".join(" ".join(f"{v}" for v in row) + "\n" for row in PTS).encode()
    elif mode == "binary":
        body = PTS.astype("<f4").tobytes()
    else:
        soa = PTS.T.astype("<f4").tobytes()         # compressed PCD: one array per field
        comp = _lzf_literal(soa)
        body = np.array([len(comp), len(soa)], "<u4").tobytes() + comp
    p.write_bytes(_pcd_header(mode, 3) + body)
    pts, shape = read_pcd(p)
    np.testing.assert_allclose(pts, PTS, equal_nan=True)
    assert shape == (1, 3)


def test_truncated_pcd_and_bad_files(tmp_path):
    p = tmp_path / "t.pcd"
    p.write_bytes(_pcd_header("binary", 10) + b"\0" * 20)
    with pytest.raises(InputError, match="truncated: 1 of 10"):
        read_pcd(p)
    q = tmp_path / "n.pcd"
    q.write_bytes(_pcd_header("binary", 1, fields="a b c"))
    with pytest.raises(InputError, match="needs x, y, z"):
        read_pcd(q)
    with pytest.raises(InputError, match="not a LAS/LAZ file"):
        (tmp_path / "b.laz").write_bytes(b"LASF" + b"\0" * 10)
        read_las(str(tmp_path / "b.laz"))
    with pytest.raises(InputError, match="intrinsics need fx"):
        (tmp_path / "k.json").write_text(json.dumps({"fx": 1}))
        read_intrinsics(tmp_path / "k.json")


def test_camera_down_and_estimated_level_frame_of_a_tilted_floor():
    # a floor 1.5 m below a camera tilted 30 deg: the estimated level frame finds the tilt
    rng = np.random.default_rng(0)
    g = np.column_stack([rng.uniform(-1, 1, 20000), rng.uniform(-1, 1, 20000), np.zeros(20000)])
    g[:, 2] += rng.normal(0, 0.002, 20000)
    box = g[(np.abs(g[:, 0] - 0.3) < 0.15) & (np.abs(g[:, 1]) < 0.15)] + [0, 0, 0.2]  # an obstacle
    world = np.vstack([g, box])
    cam_pos = np.array([0.0, -0.8, 1.5])
    # camera looking down and tilted 30 deg about x: rotate the down-looking frame
    t = np.deg2rad(30.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    R_cw = Rx @ camera_down_to_terrain().rotation.T    # camera -> world rotation
    cam = (world - cam_pos) @ R_cw                      # world -> camera coordinates
    lf = estimate_level_frame(cam, 0, threshold_m=0.01)
    level = lf.apply(cam)
    assert lf.estimated and lf.tilt_deg == pytest.approx(30.0, abs=0.3)
    floor = level[: g.shape[0]]
    assert np.abs(floor[:, 2]).max() < 0.02            # the floor is at z = 0 ...
    assert level[g.shape[0]:, 2].mean() == pytest.approx(0.2, abs=0.01)   # ... the box 0.2 m up
    assert lf.ground_inlier_fraction > 0.9
    np.testing.assert_allclose(lf.invert(level), cam, atol=1e-9)


def test_rotation_between():
    for a, b in [([0, 0, 1], [0, 0, 1]), ([1, 0, 0], [0, 1, 0]), ([0, 0, 1], [0, 0, -1])]:
        R = rotation_between(np.array(a, float), np.array(b, float))
        np.testing.assert_allclose(R @ a, b, atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def _open_floor_clearance(target_xy):
    """Horizontal distance from a level-frame target to the nearest point 3 cm above the floor."""
    p, _ = read_pcd(FRAME + ".pcd")
    p = p[np.isfinite(p).all(axis=1)]
    lf = estimate_level_frame(p, 0, threshold_m=0.01)
    q = lf.apply(p)
    obstacles = q[q[:, 2] > 0.03]
    assert obstacles.shape[0] > 5000                     # the laptop and the box are there
    return np.hypot(obstacles[:, 0] - target_xy[0], obstacles[:, 1] - target_xy[1]).min()


KINECT = ["--footprint", "0.2", "--slope-tol", "10", "--roughness-tol", "0.02", "--no-figures"]


def test_designate_real_kinect_frame_picks_open_floor(tmp_path):
    out = tmp_path / "k"
    assert main(["designate", FRAME + ".pcd", "--out", str(out), "--level", "estimate", "--gsd", "0.01",
                 *KINECT]) == 0
    rec = json.loads((out / "result.json").read_text())
    assert rec["status"] == "ok" and rec["level"]["estimated"] and rec["level_frame"]["estimated"]
    assert "estimated" in rec["level"]["frame"]
    # the target is in the level frame of the rasters: clear of the laptop and the box
    # (no point more than 3 cm above the floor within 0.2 m)
    t = rec["target"]
    assert _open_floor_clearance((t["x"], t["y"])) > 0.2
    # ... and, in the camera frame, on the floor in front of the camera
    assert rec["target_sensor_frame"]["z"] > 0.6


def test_designate_kinect_default_keeps_the_tilt_as_a_slope(tmp_path, capsys):
    # the camera is 44 deg off nadir, but a lone frame cannot tell that from a 44 deg slope
    # (issue 26: levelling it away would report a hillside as flat): the default (--level
    # auto) keeps the tilt as a slope, finds no safe site and says why and how to level it
    # (--level estimate picks open floor: test_designate_real_kinect_frame_picks_open_floor)
    out = tmp_path / "auto"
    assert main(["designate", FRAME + ".pcd", "--out", str(out), "--gsd", "0.02", *KINECT]) == 3
    printed = capsys.readouterr().out
    rec = json.loads((out / "result.json").read_text())
    assert rec["level"]["mode"] == "auto" and not rec["level"]["estimated"]
    assert "tilted 44.1 deg, is kept as a slope" in rec["level"]["frame"] and "kept as a slope" in printed
    assert rec["level"]["dominant_plane_tilt_deg"] == pytest.approx(44.1, abs=0.5)
    warns = [w for w in rec["warnings"] if not w.startswith("detection limit")]
    assert len(warns) == 1 and "tilt cannot be told from a slope" in warns[0] and "--level estimate" in warns[0]
    assert rec["status"] == "no_safe_site" and rec["reason"].endswith(rec["level"]["no_safe_site_note"])


def test_level_auto_keeps_a_down_looking_camera_over_a_ramp():
    # a camera looking straight down at a level floor (35 %) and a 20 deg ramp (65 %): the
    # ramp dominates, but the level floor says the camera is not tilted; auto keeps
    # camera-down (the ramp stays a 20 deg slope) and says why
    import lunarhda as hda
    from lunarhda.io import PointCloud
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-1, 1, 20000), rng.uniform(-1, 1, 20000)
    zt = np.where(x > -0.3, np.tan(np.deg2rad(20)) * (x + 0.3), 0.0)
    cam = np.column_stack([x, -y, 1.5 - zt])
    lv = hda.level_points(PointCloud(cam, "camera", source={"path": "ramp"}), "auto",
                          slope_tolerance_rad=np.deg2rad(10))
    assert not lv.level_report["estimated"] and "a level plane holds" in lv.level_report["frame"]
    assert lv.level_report["dominant_plane_tilt_deg"] == pytest.approx(20.0, abs=0.5)
    assert len(lv.level_report["warnings"]) == 1 and "pass --pose" in lv.level_report["warnings"][0]
    np.testing.assert_allclose(lv.points[:, 2], zt - 1.5, atol=1e-12)    # camera-down: z = -range


def test_designate_pcd_camera_down_on_request_warns(tmp_path, capsys):
    # an explicit --level camera-down is honoured, but the 44 deg tilt is never silent: the
    # floor is then a 44 deg slope, and there is no safe site on it (exit 3, and why)
    out = tmp_path / "d"
    assert main(["designate", FRAME + ".pcd", "--out", str(out), "--level", "camera-down", "--gsd", "0.02",
                 *KINECT]) == 3
    err = capsys.readouterr().err
    rec = json.loads((out / "result.json").read_text())
    assert rec["level_frame"]["estimated"] is False and "straight down" in rec["level"]["frame"]
    assert rec["level"]["dominant_plane_tilt_deg"] == pytest.approx(44.1, abs=0.5)
    # (beside it, the detection limit: 2 cm cells do not resolve a 2 cm rock, issue 14)
    warns = [w for w in rec["warnings"] if not w.startswith("detection limit")]
    assert len(warns) == 1 and "tilted 44.1 deg" in warns[0]
    assert "warning: the dominant plane" in err
    assert rec["status"] == "no_safe_site" and "slope" in rec["reason"]


def test_designate_real_laz_and_depth_errors(autzen_designated, tmp_path, capsys):
    # designate autzen_trim.laz --gsd 1.0 --no-figures (conftest: run once, shared with test_geo)
    rec = json.loads((autzen_designated / "result.json").read_text())
    assert rec["crs"]["unit_m"] == 0.3048 and rec["crs"]["unit"] == "foot" and rec["status"] == "ok"
    t, tm = rec["target"], rec["target_m"]
    assert t["x"] == pytest.approx(tm["x"] / 0.3048) and 406 < t["z"] < 521     # back in feet
    capsys.readouterr()
    rc = main(["designate", FRAME + "_depth.tiff", "--out", str(tmp_path / "x"), "--fx", "525"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "missing --fy --cx --cy" in err[0]
    rc = main(["designate", FRAME + "_depth.tiff", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and "looks like a depth image" in err[0] and "--intrinsics" in err[0]
    assert not (tmp_path / "x").exists()
