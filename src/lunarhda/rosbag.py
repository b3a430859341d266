"""``sensor_msgs/PointCloud2`` in ROS 1 and ROS 2 bags, through the pure-Python ``rosbags``.

The decoder reads x, y, z from the message's ``fields`` (name, offset, datatype),
``point_step``, ``row_step`` (rows may be padded) and ``is_bigendian``; NaN points are
skipped by the caller. Messages are chosen by topic and index, or by the time nearest
to ``time_ns``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io import InputError

__all__ = ["decode_pointcloud2", "read_bag_points", "write_pointcloud2_bag", "POINTFIELD_TYPES"]

#: sensor_msgs/PointField datatypes
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
PC2 = "sensor_msgs/msg/PointCloud2"


def decode_pointcloud2(msg) -> np.ndarray:
    """x, y, z of a PointCloud2 message (any object with its fields) as (N, 3) float64."""
    names = [f.name for f in msg.fields]
    if not all(k in names for k in ("x", "y", "z")):
        raise ValueError(f"PointCloud2 needs x, y, z fields, got {names}")
    end = ">" if msg.is_bigendian else "<"
    spec = {}
    for f in msg.fields:
        if f.name in ("x", "y", "z"):
            if f.datatype not in POINTFIELD_TYPES:
                raise ValueError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
            spec[f.name] = (end + POINTFIELD_TYPES[f.datatype], f.offset)
    step = int(msg.point_step)
    dt = np.dtype({"names": ["x", "y", "z"], "formats": [spec[k][0] for k in "xyz"],
                   "offsets": [spec[k][1] for k in "xyz"], "itemsize": step})
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes(),
                         np.uint8)
    h, w, row = int(msg.height), int(msg.width), int(msg.row_step)
    if row < w * step or data.size < h * row - (row - w * step):
        raise ValueError(f"PointCloud2 data too short: {data.size} bytes for {h} x {w} points of "
                         f"{step} bytes (row_step {row})")
    rows = []
    for r in range(h):
        chunk = data[r * row:r * row + w * step]
        rec = np.frombuffer(chunk.tobytes(), dt, count=w)
        rows.append(np.column_stack([rec[k].astype(np.float64) for k in "xyz"]))
    return np.vstack(rows) if rows else np.zeros((0, 3))


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def read_bag_points(path, topic: str | None = None, index: int = 0,
                    time_ns: int | None = None) -> tuple[np.ndarray, dict]:
    """Points of one PointCloud2 message of a bag (ROS 1 ``.bag`` or a ROS 2 directory).

    Returns
    -------
    points : (N, 3) float array (NaN rows kept)
    info : dict with topic, index, timestamp_ns, frame_id
    """
    from rosbags.highlevel import AnyReader

    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"bag not found: {path}")
    try:
        with AnyReader([Path(path)], default_typestore=_typestore()) as reader:
            conns = [c for c in reader.connections if c.msgtype == PC2 and (topic is None or c.topic == topic)]
            if not conns:
                have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
                raise InputError(f"{path}: no PointCloud2 topic {topic!r}; the bag has: {', '.join(have) or 'nothing'}"
                                 if topic else f"{path}: no PointCloud2 topic; the bag has: {', '.join(have) or 'nothing'}")
            if topic is None and len({c.topic for c in conns}) > 1:
                raise InputError(f"{path}: several PointCloud2 topics ({', '.join(sorted({c.topic for c in conns}))}); "
                                 "choose one with --topic")
            msgs = list(reader.messages(connections=conns))
            if not msgs:
                raise InputError(f"{path}: topic {conns[0].topic} has no messages")
            if time_ns is not None:
                i = int(np.argmin([abs(t - time_ns) for _, t, _ in msgs]))
            else:
                if not -len(msgs) <= index < len(msgs):
                    raise InputError(f"{path}: message index {index} out of range (topic has {len(msgs)})")
                i = index
            conn, t, raw = msgs[i]
            msg = reader.deserialize(raw, conn.msgtype)
    except InputError:
        raise
    except Exception as exc:  # rosbags raises its own ReaderError, AnyReaderError
        raise InputError(f"{path}: cannot read bag ({type(exc).__name__}: {exc})") from None
    try:
        pts = decode_pointcloud2(msg)
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
    return pts, {"topic": conn.topic, "index": i, "timestamp_ns": int(t),
                 "frame_id": getattr(msg.header, "frame_id", "")}


def write_pointcloud2_bag(path, topic: str, clouds: list[np.ndarray], *, big_endian: bool = False,
                          pad_bytes: int = 0, start_ns: int = 1_000_000_000, period_ns: int = 100_000_000):
    """Write float32 x, y, z clouds as a ROS 2 bag (each cloud one message).

    ``pad_bytes`` adds unused bytes to every point (``point_step`` > 12), as real drivers do.
    """
    from rosbags.rosbag2 import Writer

    ts = _typestore()
    PointCloud2 = ts.types["sensor_msgs/msg/PointCloud2"]
    PointField = ts.types["sensor_msgs/msg/PointField"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    step = 12 + pad_bytes
    end = ">" if big_endian else "<"
    with Writer(Path(path), version=9) as w:
        conn = w.add_connection(topic, PC2, typestore=ts)
        for k, cloud in enumerate(clouds):
            n = cloud.shape[0]
            buf = np.zeros((n, step), np.uint8)
            buf[:, :12] = np.ascontiguousarray(cloud, dtype=end + "f4").view(np.uint8).reshape(n, 12)
            t = start_ns + k * period_ns
            msg = PointCloud2(
                header=Header(stamp=Time(sec=t // 10 ** 9, nanosec=t % 10 ** 9), frame_id="tof"),
                height=1, width=n,
                fields=[PointField(name=nm, offset=4 * i, datatype=7, count=1) for i, nm in enumerate("xyz")],
                is_bigendian=big_endian, point_step=step, row_step=step * n, data=buf.ravel(),
                is_dense=bool(np.isfinite(cloud).all()))
            w.write(conn, t, ts.serialize_cdr(msg, PC2))
