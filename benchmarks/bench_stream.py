"""Streaming a bag (issue 24): every message of a topic in one read, against one read per message.

Run: ``python benchmarks/bench_stream.py [--frames K] [--repeats N]``.

A ROS 2 bag of K real Kinect frames (the PCL test frame, 271,575 returns, written K times
with the rosbags writer) is read two ways, interleaved in one process:

* baseline: ``io.bag.read_bag_points(bag, topic, k)`` for k = 0..K-1, as one
  ``lunarhda designate --index k`` per message does (each call opens the bag and scans to
  message k: the bag is read K times);
* stream: ``io.bag.iter_bag_points(bag, topic)``, one open and one pass (``lunarhda stream``).

The medians of the read time and their ratio are printed, then one ``FrameStream`` pass
over the K frames (Kinect settings: 0.2 m footprint, 10 deg / 0.02 m, 0.01 m grid, fast
planes) with the median of each per-frame stage (level, fuse, hda) after the first frame
(which pays the kernels' first calls).

Measured on this project's shared 2-core machine (2026-12-22, K = 5, 5 repeats, load
average 1.5): read 0.185 s a bag one message at a time against 0.062 s streamed (3.0x);
the ratio grows with K (the rescans are quadratic). FrameStream on the full Kinect frame:
the first frame 3.3 s (first calls of the kernels in the process), then a median 1.49 s a
frame (level 0.016 s, fuse 0.29 s, hda 1.19 s); every frame "ok". A run beside a test
process gave 0.50 / 0.16 s (3.1x) and 4.0 s a frame: the ratio holds, the seconds swing.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time

import numpy as np

import lunarhda as hda
from lunarhda.io.bag import iter_bag_points, read_bag_points, write_pointcloud2_bag

HERE = os.path.dirname(os.path.abspath(__file__))
KINECT = os.path.join(HERE, "..", "data", "depth", "frame_20121214T142255.814212.pcd")
TOPIC = "/kinect/points"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    pts = hda.read(KINECT).points
    tmp = tempfile.mkdtemp()
    try:
        bag = os.path.join(tmp, "kinect")
        write_pointcloud2_bag(bag, TOPIC, [pts] * a.frames)
        per_message, streamed = [], []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            for k in range(a.frames):
                read_bag_points(bag, TOPIC, k)
            per_message.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            n = sum(1 for _ in iter_bag_points(bag, TOPIC))
            streamed.append(time.perf_counter() - t0)
            assert n == a.frames
        b, s = statistics.median(per_message), statistics.median(streamed)
        print(f"read {a.frames} messages: one read per message {b:.3f} s, one read {s:.3f} s "
              f"(median of {a.repeats}); ratio {b / s:.2f}x")
        cfg = hda.HdaConfig(planes=hda.PlaneFitConfig(footprint=hda.Footprint(0.2), method="fast"),
                            thresholds=hda.HazardThresholds.from_degrees(10, 0.02), gsd_m=0.01)
        fs = hda.FrameStream(cfg, level="estimate", rng=0)     # the levelling the figures were measured with
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", hda.LunarhdaWarning)
            frames = [fs.add(p, timestamp_ns=i["timestamp_ns"]) for p, i in iter_bag_points(bag, TOPIC)]
        first = frames[0].timings_ms
        print(f"FrameStream frame 1: {first['total'] / 1e3:.2f} s ({frames[0].designation.status})")
        if len(frames) > 1:
            med = {k: statistics.median(f.timings_ms[k] for f in frames[1:]) / 1e3
                   for k in ("level", "fuse", "hda", "total")}
            print("FrameStream frames 2..: median " + ", ".join(f"{k} {v:.3f} s" for k, v in med.items())
                  + f"; last status {frames[-1].designation.status}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
