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
    assert [f["index"] for f in st["frames"]] == [0, 1, 2]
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
    assert [g.index for g in got] == [0, 1, 2] and fs.n_frames == 3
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
