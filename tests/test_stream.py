"""Issue 24 (drone / robotics user): frames one at a time, and ``lunarhda stream BAG``.

Pinned against paths outside the stream: one frame on a grid is exactly ``run_hda_points``
on that grid; frames fused are exactly the regrid (eq. 1-4) of all their points at once;
a PointCloud2 message gives what its decoded points give; the command reads a bag of
several real Kinect frames (the PCL test frame, written as a ROS 2 bag with the rosbags
writer) once, in order, and records every frame with its timings.
"""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

import lunarhda as hda
from lunarhda.cli import main

pytest.importorskip("rosbags")

DATA = os.path.join(os.path.dirname(__file__), "..", "data")
KINECT = os.path.join(DATA, "depth", "frame_20121214T142255.814212.pcd")
TOPIC = "/kinect/points"
START_NS, PERIOD_NS = 1_000_000_000, 100_000_000
KINECT_OPTS = ["--footprint", "0.2", "--slope-tol", "10", "--roughness-tol", "0.02", "--gsd", "0.02",
               "--method", "fast", "--no-figures"]


def _cfg(**kw):
    return hda.HdaConfig(planes=hda.PlaneFitConfig(footprint=hda.Footprint(0.2), method="fast"),
                         thresholds=hda.HazardThresholds.from_degrees(10, 0.02), **kw)


@pytest.fixture(scope="module")
def kinect_bag(tmp_path_factory):
    """Three Kinect frames (every 4th return of the real frame; frames 1 and 2 with 1 mm of
    extra range noise) on one topic, beside a second PointCloud2 topic."""
    from lunarhda.io.bag import write_pointcloud2_bag

    pts = hda.read(KINECT).points[::4]
    rng = np.random.default_rng(24)
    frames = [pts] + [pts * (1.0 + rng.normal(0.0, 1e-3, (pts.shape[0], 1))) for _ in range(2)]
    path = tmp_path_factory.mktemp("bag") / "kinect"
    write_pointcloud2_bag(path, TOPIC, frames, start_ns=START_NS, period_ns=PERIOD_NS)
    return str(path), frames


@pytest.fixture()
def count_opens(monkeypatch):
    """How many times a bag is opened (rosbags' AnyReader entered)."""
    import rosbags.highlevel as hl

    opened = []

    class Counting(hl.AnyReader):
        def __enter__(self):
            opened.append(self)
            return super().__enter__()

    monkeypatch.setattr(hl, "AnyReader", Counting)
    return opened


def test_cli_streams_every_frame_in_order_in_one_read(kinect_bag, tmp_path, count_opens, capsys):
    path, frames = kinect_bag
    out = tmp_path / "out"
    code = main(["stream", path, "--topic", TOPIC, "--out", str(out), *KINECT_OPTS])
    err = capsys.readouterr().err
    assert code in (0, 3), err
    assert len(count_opens) == 1                         # the whole topic from one open of the bag
    rec = json.loads((out / "result.json").read_text())
    st = rec["stream"]
    assert st["messages"] == st["frames_fused"] == len(st["frames"]) == 3 and st["topic"] == TOPIC
    assert [f["frame"] for f in st["frames"]] == [1, 2, 3] and st["frame_numbering"] == "1-based"
    assert [f["timestamp_ns"] for f in st["frames"]] == [START_NS + k * PERIOD_NS for k in range(3)]
    assert [f["points"] for f in st["frames"]] == [int(np.isfinite(f).all(axis=1).sum()) for f in frames]
    for f in st["frames"]:
        t = f["timings_ms"]
        assert set(t) == {"read", "level", "register", "fuse", "hda", "total"} and all(v >= 0 for v in t.values())
        assert t["total"] >= t["hda"]
    last = st["frames"][-1]
    assert last["status"] == rec["status"]
    if rec["status"] == "ok":
        assert last["target"]["x"] == pytest.approx(rec["target"]["x"])
    for name in ("cost_integrated.tif", "slope_deg.tif", "p_safe.tif", "dem.tif"):   # the last fused map
        assert (out / name).exists(), sorted(os.listdir(out))
    assert (code == 0) == (rec["status"] == "ok")


def test_the_old_way_opens_the_bag_once_a_message(kinect_bag, count_opens):
    """The contrast the stream removes: ``read_bag_points`` rescans the bag per message."""
    from lunarhda.io.bag import read_bag_points

    for k in range(3):
        read_bag_points(kinect_bag[0], TOPIC, k)
    assert len(count_opens) == 3


def test_iter_bag_points_decodes_what_was_written(kinect_bag):
    from lunarhda.io.bag import iter_bag_points

    path, frames = kinect_bag
    got = list(iter_bag_points(path, TOPIC))
    assert [i["index"] for _, i in got] == [0, 1, 2]
    for (pts, _), want in zip(got, frames):
        np.testing.assert_array_equal(pts, want.astype(np.float32).astype(np.float64))


def test_cli_errors_are_one_line(kinect_bag, tmp_path, capsys):
    code = main(["stream", kinect_bag[0], "--topic", "/nope", "--out", str(tmp_path / "o"), *KINECT_OPTS])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith("lunarhda: error: ") and "/nope" in err[0]
    assert not (tmp_path / "o").exists()


def _terrain_points(rng, n=6000, span=12.0):
    x, y = rng.uniform(0, span, n), rng.uniform(0, span, n)
    return np.column_stack([x, y, 0.05 * np.sin(x) + rng.normal(0, 0.01, n)])


def test_one_frame_is_run_hda_points_on_the_same_grid():
    from lunarhda.regrid import grid_for_points

    pts = _terrain_points(np.random.default_rng(1))
    cfg = hda.HdaConfig(gsd_m=0.5)
    origin, shape = grid_for_points(pts, 0.5)
    f = hda.FrameStream(cfg, level="none", origin_m=origin, shape=shape, rng=7).add(pts)
    ref = hda.run_hda_points(pts, cfg, 7, origin_m=origin, shape=shape)
    np.testing.assert_array_equal(f.dem.z_m, ref.dem.z_m)
    np.testing.assert_allclose(f.result.height_sigma, ref.height_sigma, rtol=1e-12)
    assert np.isfinite(ref.height_sigma).any() and ref.p_safe is not None       # the premise: P(safe) computed
    np.testing.assert_allclose(f.p_safe, ref.p_safe, rtol=1e-12, atol=1e-15)
    assert f.designation.status == ref.designation.status
    assert (f.designation.row, f.designation.col) == (ref.designation.row, ref.designation.col)


def test_fused_frames_are_the_regrid_of_all_their_points():
    from lunarhda.regrid import grid_for_points, regrid

    rng = np.random.default_rng(2)
    pts = _terrain_points(rng)
    parts = np.array_split(pts[rng.permutation(pts.shape[0])], 3)
    origin, shape = grid_for_points(pts, 0.5)
    # as placed (registration, the default, would move each frame by its fit to the map)
    fs = hda.FrameStream(hda.HdaConfig(gsd_m=0.5), level="none", origin_m=origin, shape=shape, rng=0,
                         registration="none")
    got = [fs.add(p) for p in parts]
    assert [g.number for g in got] == [1, 2, 3] and fs.n_frames == 3
    want = regrid(pts, 0.5, origin, shape).dem.z_m
    np.testing.assert_allclose(got[-1].dem.z_m, want, rtol=0, atol=1e-12, equal_nan=True)
    # the map fills in as frames arrive
    known = [np.isfinite(g.dem.z_m).sum() for g in got]
    assert known[0] <= known[1] <= known[2]


def test_a_pointcloud2_message_gives_what_its_points_give(kinect_bag):
    from rosbags.highlevel import AnyReader

    from lunarhda.io.bag import _typestore, decode_pointcloud2

    path, _ = kinect_bag
    from pathlib import Path

    with AnyReader([Path(path)], default_typestore=_typestore()) as r:
        conn, t, raw = next(iter(r.messages()))
        msg = r.deserialize(raw, conn.msgtype)
    a = hda.FrameStream(_cfg(gsd_m=0.02), rng=3).add_message(msg)
    b = hda.FrameStream(_cfg(gsd_m=0.02), rng=3).add(decode_pointcloud2(msg), timestamp_ns=START_NS)
    assert a.timestamp_ns == b.timestamp_ns == START_NS
    np.testing.assert_array_equal(a.dem.z_m, b.dem.z_m)
    assert a.designation.status == b.designation.status and a.target == b.target


def test_a_stream_is_reproducible_from_its_seed(kinect_bag):
    _, frames = kinect_bag

    def records(seed):
        fs = hda.FrameStream(_cfg(gsd_m=0.02), rng=seed)
        out = []
        for f in frames[:2]:
            r = fs.add(f).to_record()
            r.pop("timings_ms")
            out.append(r)
        return out

    assert records(5) == records(5)


def test_bad_frames_are_refused():
    fs = hda.FrameStream(level="none")
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fs.add(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="finite points"):
        fs.add(np.full((100, 3), np.nan))
    with pytest.raises(ValueError, match="origin_m and shape together"):
        hda.FrameStream(origin_m=(0, 0))


def test_a_posed_frame_is_placed_by_its_pose():
    """Camera-frame points and the pose they were seen from give the terrain points' map."""
    from lunarhda.level import frame_from_pose
    from lunarhda.regrid import grid_for_points

    pts = _terrain_points(np.random.default_rng(4))
    pose = ((6.0, 5.0, 20.0), tuple(np.deg2rad([2.0, -3.0, 30.0])))
    cam = frame_from_pose(*pose).invert(pts)
    origin, shape = grid_for_points(pts, 0.5)
    cfg = hda.HdaConfig(gsd_m=0.5, noise="none")
    posed = hda.FrameStream(cfg, origin_m=origin, shape=shape, rng=0).add(cam, pose)
    flat = hda.FrameStream(cfg, level="none", origin_m=origin, shape=shape, rng=0).add(pts)
    np.testing.assert_allclose(posed.dem.z_m, flat.dem.z_m, atol=1e-9, equal_nan=True)
    assert posed.result.level_report["mode"] == "pose"


# ---------------------------------------------------------------- issue 27: stream problems 3, 6, 7, 10

LEVEL_WARNING = "tilted 44."          # the Kinect floor, 44 deg off nadir (level.level_points' warnings)


def _bag(tmp_path, clouds, name="bag"):
    from lunarhda.io.bag import write_pointcloud2_bag

    path = tmp_path / name
    write_pointcloud2_bag(path, TOPIC, clouds, start_ns=START_NS, period_ns=PERIOD_NS)
    return str(path)


def _warnings(err):
    return [ln for ln in err.splitlines() if ln.startswith("lunarhda: warning: ")]


@pytest.mark.parametrize("level, says", [("auto", "cannot be told from a slope"),
                                         ("estimate", "--level estimate levelled the cloud on its dominant plane")])
def test_the_levelling_warning_reaches_stderr_once_and_every_frame(kinect_bag, tmp_path, capsys, level, says):
    """Issue 27 (3): the tilted Kinect floor is never levelled (or kept as a slope) silently."""
    out = tmp_path / "out"
    code = main(["stream", kinect_bag[0], "--topic", TOPIC, "--out", str(out), "--level", level, *KINECT_OPTS])
    err = capsys.readouterr().err
    rec = json.loads((out / "result.json").read_text())
    hits = [w for w in _warnings(err) if says in w]
    assert len(hits) == 1 and LEVEL_WARNING in hits[0], err               # once on stderr
    for f in rec["stream"]["frames"]:                                     # in every frame's record
        assert any(says in w and LEVEL_WARNING in w for w in f["warnings"]), f["warnings"]
    assert rec["level"]["mode"] == level and any(says in w for w in rec["warnings"])
    if level == "auto":       # designate's honest answer on this cloud (README): no safe site, saying why
        assert code == 3 and rec["status"] == "no_safe_site"
        assert "cannot be told from a slope" in rec["reason"]


def test_stream_auto_gives_designates_answer_on_the_first_frame(kinect_bag, tmp_path, capsys):
    """--level auto (the default, as designate's): the same status and level report as
    ``designate`` on the same message of the same bag."""
    path = kinect_bag[0]
    assert main(["stream", path, "--topic", TOPIC, "--out", str(tmp_path / "s"), *KINECT_OPTS]) == 3
    capsys.readouterr()
    assert main(["designate", path, "--topic", TOPIC, "--index", "0", "--out", str(tmp_path / "d"),
                 *KINECT_OPTS]) == 3
    capsys.readouterr()
    s = json.loads((tmp_path / "s" / "result.json").read_text())
    d = json.loads((tmp_path / "d" / "result.json").read_text())
    first = s["stream"]["frames"][0]
    assert first["status"] == d["status"] == "no_safe_site"
    assert s["level"]["mode"] == d["level"]["mode"] == "auto"
    assert s["level"]["dominant_plane_tilt_deg"] == pytest.approx(d["level"]["dominant_plane_tilt_deg"], abs=0.5)
    assert [w for w in d["warnings"] if "--level auto" in w][0] in first["warnings"]


def test_the_python_api_warns_the_levelling(kinect_bag):
    with pytest.warns(hda.LunarhdaWarning, match="--level estimate levelled the cloud.*44"):
        f = hda.FrameStream(_cfg(gsd_m=0.02), level="estimate", rng=0).add(kinect_bag[1][0])
    assert any("--level estimate levelled" in w for w in f.result.warnings)
    with pytest.warns(hda.LunarhdaWarning, match="cannot be told from a slope"):
        hda.FrameStream(_cfg(gsd_m=0.02), rng=0).add(kinect_bag[1][0])        # level="auto", the default


def test_a_fixed_pose_places_every_frame(tmp_path, capsys):
    """--pose (degrees) for every frame of a bag gives the map of the terrain points the
    frames were made from (level none), as FrameStream(pose=...) (radians) does."""
    from lunarhda.level import frame_from_pose
    from lunarhda.regrid import grid_for_points

    rng = np.random.default_rng(27)
    pts = _terrain_points(rng)
    parts = np.array_split(pts[rng.permutation(pts.shape[0])], 2)
    deg = (2.0, -3.0, 30.0)
    pose = ((6.0, 5.0, 20.0), tuple(np.deg2rad(deg)))
    cams = [frame_from_pose(*pose).invert(p) for p in parts]
    origin, shape = grid_for_points(pts, 0.5)
    cfg = hda.HdaConfig(gsd_m=0.5, noise="none")
    posed = hda.FrameStream(cfg, pose=pose, origin_m=origin, shape=shape, rng=0)
    flat = hda.FrameStream(cfg, level="none", origin_m=origin, shape=shape, rng=0)
    for c, p in zip(cams, parts):
        a, b = posed.add(c), flat.add(p)
    np.testing.assert_allclose(a.dem.z_m, b.dem.z_m, atol=1e-6, equal_nan=True)
    assert a.result.level_report["mode"] == "pose"
    # the command line: degrees, the bag's float32 points
    path = _bag(tmp_path, cams)
    out = tmp_path / "out"
    code = main(["stream", path, "--out", str(out), "--pose", "6,5,20," + ",".join(map(str, deg)),
                 "--gsd", "0.5", "--noise", "none", "--no-figures"])
    capsys.readouterr()
    rec = json.loads((out / "result.json").read_text())
    assert code in (0, 3) and rec["level"]["mode"] == "pose"
    assert rec["stream"]["pose"] == {"position_m": [6.0, 5.0, 20.0], "rpy_deg": list(deg)}
    ref = hda.FrameStream(cfg, level="none", rng=0)
    for p in cams:
        last = ref.add(frame_from_pose(*pose).apply(p.astype(np.float32).astype(float)))
    assert rec["status"] == last.designation.status
    if last.designation.ok:
        assert rec["target"]["x"] == pytest.approx(last.target[0], abs=1e-3)
    with pytest.raises(ValueError, match="cannot be combined with level 'estimate'"):
        hda.FrameStream(level="estimate", pose=pose)
    with pytest.raises(ValueError, match="pose angles are radians"):            # degrees by mistake
        hda.FrameStream(pose=((6.0, 5.0, 20.0), (2.0, -3.0, 30.0)))
    with pytest.raises(ValueError, match="pose angles are radians"):
        hda.FrameStream(cfg, level="none").add(cams[0], ((6.0, 5.0, 20.0), (2.0, -3.0, 30.0)))
    assert main(["stream", path, "--out", str(tmp_path / "o2"), "--pose", "0,0,1,0,0,0", "--level", "estimate"]) == 2
    assert "--pose" in capsys.readouterr().err and not (tmp_path / "o2").exists()


def test_an_empty_frame_is_recorded_and_skipped(kinect_bag, tmp_path, capsys):
    """Issue 27 (6): an all-NaN and an empty message are recorded as skipped (1-based
    numbers, their reason) and the stream goes on; the map is that of the other frames."""
    frames = kinect_bag[1]
    nan = np.full((500, 3), np.nan)
    path = _bag(tmp_path, [frames[0], nan, np.zeros((0, 3)), frames[1]])
    out = tmp_path / "out"
    code = main(["stream", path, "--topic", TOPIC, "--out", str(out), "--level", "estimate", *KINECT_OPTS])
    err = capsys.readouterr().err
    assert code in (0, 3), err
    st = json.loads((out / "result.json").read_text())["stream"]
    assert [f["frame"] for f in st["frames"]] == [1, 2, 3, 4]
    assert [f["status"] == "skipped" for f in st["frames"]] == [False, True, True, False]
    assert st["frames_fused"] == 2 and st["frames_skipped"] == 2
    assert "0 finite points, need at least 16" in st["frames"][1]["reason"]
    skipped = [w for w in _warnings(err) if "skipped" in w]
    assert len(skipped) == 2 and f"topic {TOPIC}, frame 2/4" in skipped[0] and path in skipped[0]
    # the map is the stream of the two good frames
    fs = hda.FrameStream(_cfg(gsd_m=0.02), level="estimate", rng=0)
    with pytest.warns(hda.LunarhdaWarning):
        fs.add(frames[0].astype(np.float32).astype(float))
        want = fs.add(frames[1].astype(np.float32).astype(float))
    assert st["frames"][3]["status"] == want.designation.status
    assert st["frames"][3]["known_fraction"] == pytest.approx(float(np.isfinite(want.dem.z_m).mean()))


def test_the_python_api_skips_a_frame_and_goes_on():
    pts = _terrain_points(np.random.default_rng(5))
    fs = hda.FrameStream(hda.HdaConfig(gsd_m=0.5), level="none", rng=0)
    a = fs.add(pts[:3000])
    from lunarhda.stream import FrameSkipped

    with pytest.raises(FrameSkipped, match=r"^frame 2 has 3 finite points, need at least 16: skipped$"):
        fs.add(np.vstack([pts[:3], np.full((50, 3), np.nan)]))
    b = fs.add(pts[3000:])
    assert (a.number, b.number, fs.n_frames) == (1, 3, 2)


def test_a_bag_of_empty_frames_is_one_line_naming_bag_and_topic(tmp_path, capsys):
    path = _bag(tmp_path, [np.full((40, 3), np.nan)] * 2)
    code = main(["stream", path, "--out", str(tmp_path / "o"), "--no-figures"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith("lunarhda: error: ")
    assert path in err[0] and TOPIC in err[0] and "every frame skipped" in err[0]
    assert not (tmp_path / "o").exists()


def test_a_frame_error_names_bag_topic_and_frame(kinect_bag, tmp_path, capsys):
    """A frame the levelling refuses (its points behind the camera: the first frame is the
    one levelled) is one line naming the bag, the topic and the frame (1-based)."""
    good = kinect_bag[1][0]
    path = _bag(tmp_path, [good * np.array([1.0, 1.0, -1.0]), good])
    code = main(["stream", path, "--out", str(tmp_path / "o"), "--level", "estimate", *KINECT_OPTS])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert f"{path}: topic {TOPIC}, frame 1/2" in err[0] and "behind the camera" in err[0]


def test_a_pointcloud_is_accepted_or_refused_in_one_line(tmp_path):
    """Issue 27 (7): ``add(hda.read(pcd))`` is the PCD's camera-frame points, levelled as the
    stream says; a terrain cloud with a levelling stream, or a non-array, is one line."""
    cloud = hda.read(KINECT)
    assert cloud.frame == "camera"
    with pytest.warns(hda.LunarhdaWarning):
        a = hda.FrameStream(_cfg(gsd_m=0.02), level="estimate", rng=1).add(cloud)
        b = hda.FrameStream(_cfg(gsd_m=0.02), level="estimate", rng=1).add(cloud.points_m())
    np.testing.assert_array_equal(a.dem.z_m, b.dem.z_m)
    assert a.designation.status == b.designation.status
    from lunarhda.io import PointCloud

    terrain = PointCloud(_terrain_points(np.random.default_rng(3)))
    with pytest.raises(ValueError, match="not a camera frame: stream it with FrameStream\\(level='none'\\)"):
        hda.FrameStream().add(terrain)
    f = hda.FrameStream(hda.HdaConfig(gsd_m=0.5), level="none", rng=0).add(terrain)
    assert f.n_points == terrain.n
    with pytest.raises(ValueError, match="camera frame, but the stream has level='none'"):
        hda.FrameStream(level="none").add(cloud)
    with pytest.raises(TypeError, match="PointCloud, got object"):
        hda.FrameStream().add(object())


def test_help_and_readme_say_how_to_make_a_bag(capsys):
    assert main(["stream", "--help"]) == 0
    out = capsys.readouterr().out
    assert "write_pointcloud2_bag" in out and "--pose" in out and "auto" in out
    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read()
    assert "write_pointcloud2_bag" in readme


def test_a_bag_written_from_clouds_reads_back(tmp_path):
    """The documented route: ``write_pointcloud2_bag`` from ``hda.read(...).points``."""
    from lunarhda.io.bag import iter_bag_points, write_pointcloud2_bag

    clouds = [hda.read(KINECT).points[::50]] * 2
    write_pointcloud2_bag(tmp_path / "b", "/tof/points", clouds)
    got = list(iter_bag_points(tmp_path / "b"))
    assert [i["topic"] for _, i in got] == ["/tof/points"] * 2
    np.testing.assert_array_equal(got[1][0], clouds[1].astype(np.float32).astype(float))


@pytest.mark.parametrize("lander, code", [("nosuch", 2), ("missing.json", 1)])
def test_stream_lander_values(kinect_bag, tmp_path, capsys, lander, code):
    """Issue 27 (10): an unknown preset name is a bad option value (2); a lander file that
    is missing is bad input (1)."""
    got = main(["stream", kinect_bag[0], "--out", str(tmp_path / "o"), "--lander", str(tmp_path / lander)
                if lander.endswith(".json") else lander, *KINECT_OPTS])
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code and len(err) == 1 and err[0].startswith("lunarhda: error: ") and "lander" in err[0]
    assert not (tmp_path / "o").exists()
