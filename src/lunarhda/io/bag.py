"""``sensor_msgs/PointCloud2`` in ROS 1 and ROS 2 bags, through the pure-Python ``rosbags``.

The decoder reads x, y, z from the message's ``fields`` (name, offset, datatype),
``point_step``, ``row_step`` (rows may be padded) and ``is_bigendian``, each checked
against the data length. Messages are chosen by topic and index (negative indices count
from the end: -1 is the last message, as in Python), or by the time nearest to
``time_ns``; the bag is streamed, never loaded whole. ``iter_bag_points`` yields every
message of a topic in order from one open of the bag (``lunarhda stream``).
``write_pointcloud2_bag`` makes a ROS 2 bag from (N, 3) clouds, for ``lunarhda stream`` or
``designate`` when no bag is at hand.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from .errors import InputError, require

__all__ = ["decode_pointcloud2", "read_bag_points", "iter_bag_points", "write_pointcloud2_bag",
           "POINTFIELD_TYPES"]

#: sensor_msgs/PointField datatypes
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
PC2 = "sensor_msgs/msg/PointCloud2"


def decode_pointcloud2(msg) -> np.ndarray:
    """x, y, z of a PointCloud2 message (any object with its fields) as (N, 3) float64."""
    names = [f.name for f in msg.fields]
    if not all(k in names for k in ("x", "y", "z")):
        raise ValueError(f"PointCloud2 needs x, y, z fields, got {names}")
    end = ">" if msg.is_bigendian else "<"
    step = int(msg.point_step)
    spec = {}
    for f in msg.fields:
        if f.name in ("x", "y", "z"):
            if f.datatype not in POINTFIELD_TYPES:
                raise ValueError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
            size = np.dtype(POINTFIELD_TYPES[f.datatype]).itemsize
            if not 0 <= int(f.offset) <= step - size:
                raise ValueError(f"PointCloud2 field {f.name!r} at offset {f.offset} does not fit "
                                 f"in point_step {step}")
            spec[f.name] = (end + POINTFIELD_TYPES[f.datatype], int(f.offset))
    dt = np.dtype({"names": ["x", "y", "z"], "formats": [spec[k][0] for k in "xyz"],
                   "offsets": [spec[k][1] for k in "xyz"], "itemsize": step})
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes(),
                         np.uint8)
    h, w, row = int(msg.height), int(msg.width), int(msg.row_step)
    if h < 0 or w < 0 or row < w * step or (h > 0 and data.size < (h - 1) * row + w * step):
        raise ValueError(f"PointCloud2 data too short: {data.size} bytes for {h} x {w} points of "
                         f"{step} bytes (row_step {row})")
    if h == 0 or w == 0:
        return np.zeros((0, 3))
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
                    time_ns: int | None = None, max_points: int | None = None) -> tuple[np.ndarray, dict]:
    """Points of one PointCloud2 message of a bag (ROS 1 ``.bag`` or a ROS 2 directory).

    Parameters
    ----------
    path : str
    topic : str or None
        Required when the bag has several PointCloud2 topics.
    index : int
        Message index on the topic; negative counts from the end (-1 = the last).
    time_ns : int or None
        Take the message nearest this bag time instead of ``index``.

    Returns
    -------
    points : (N, 3) float array (NaN rows kept)
    info : dict with topic, index (the resolved, non-negative one), messages (on the
        topic), timestamp_ns, frame_id
    """
    path = os.fspath(path)
    with _open_bag(path) as reader:
        conns, total = _topic_connections(reader, path, topic)
        if time_ns is None:
            if not -total <= index < total:
                raise InputError(f"{path}: message index {index} out of range: topic {conns[0].topic} "
                                 f"has {total} messages (0..{total - 1}, or -{total}..-1 from the end)")
            want = index % total
        chosen = None
        for i, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
            if time_ns is None:
                if i == want:
                    chosen = (i, conn, t, raw)
                    break
            elif chosen is None or abs(t - time_ns) < abs(chosen[2] - time_ns):
                chosen = (i, conn, t, raw)
        if chosen is None:
            raise InputError(f"{path}: topic {conns[0].topic} ended before message {index}")
        i, conn, t, raw = chosen
        if time_ns is not None:
            t_first, t_last = reader.start_time, reader.end_time
            if not t_first - 10 ** 9 <= time_ns <= t_last + 10 ** 9:
                raise InputError(f"{path}: --time-ns {time_ns} is outside the bag's messages "
                                 f"({t_first}..{t_last} ns)")
        return _decoded(reader, path, (i, conn, t, raw), total, max_points)


def _decoded(reader, path: str, message, total: int, max_points, label: str = ""):
    """``(points, info)`` of one ``(index, connection, time, raw)`` message of ``reader``;
    its size is checked against ``max_points`` before decoding."""
    from .errors import check_points

    i, conn, t, raw = message
    msg = reader.deserialize(raw, conn.msgtype)
    check_points(path, int(msg.height) * int(msg.width), max_points)
    try:
        pts = decode_pointcloud2(msg)
    except ValueError as exc:
        raise InputError(f"{path}: {label}{exc}") from None
    return pts, {"topic": conn.topic, "index": i, "messages": total, "timestamp_ns": int(t),
                 "frame_id": getattr(msg.header, "frame_id", "")}


@contextlib.contextmanager
def _open_bag(path: str):
    """One open of a bag with rosbags' ``AnyReader``; a missing bag or any error of the
    reader (its own ReaderError, AnyReaderError, struct errors) as one-line ``InputError``."""
    require("rosbags", "ros", "reading ROS bags")
    from rosbags.highlevel import AnyReader

    if not os.path.exists(path):
        raise InputError(f"bag not found: {path}")
    try:
        with AnyReader([Path(path)], default_typestore=_typestore()) as reader:
            yield reader
    except (InputError, GeneratorExit):
        raise
    except Exception as exc:
        msg_ = " ".join(str(exc).split())
        raise InputError(f"{path}: cannot read bag ({type(exc).__name__}: {msg_})") from None


def _topic_connections(reader, path: str, topic: str | None):
    """The PointCloud2 connections of ``topic`` (or of the bag's only PointCloud2 topic)
    and their message count; an ``InputError`` naming what the bag has otherwise."""
    conns = [c for c in reader.connections if c.msgtype == PC2 and (topic is None or c.topic == topic)]
    if not conns:
        have = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
        what = f"PointCloud2 topic {topic!r}" if topic else "PointCloud2 topic"
        raise InputError(f"{path}: no {what}; the bag has: {', '.join(have) or 'nothing'}")
    if topic is None and len({c.topic for c in conns}) > 1:
        raise InputError(f"{path}: several PointCloud2 topics ({', '.join(sorted({c.topic for c in conns}))}); "
                         "choose one with --topic")
    total = sum(int(c.msgcount) for c in conns)
    if total == 0:
        raise InputError(f"{path}: topic {conns[0].topic} has no messages")
    return conns, total


def iter_bag_points(path, topic: str | None = None, max_points: int | None = None):
    """Every PointCloud2 message of a topic, in bag order, from ONE open of the bag.

    Yields
    ------
    points : (N, 3) float array (NaN rows kept)
    info : dict with topic, index (0-based; ``lunarhda stream`` numbers frames index + 1),
        messages (on the topic), timestamp_ns, frame_id

    The bag stays open while the generator runs (close it, or run it out, to release it).
    Errors are ``InputError`` as in ``read_bag_points``.
    """
    path = os.fspath(path)
    with _open_bag(path) as reader:
        conns, total = _topic_connections(reader, path, topic)
        for i, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
            yield _decoded(reader, path, (i, conn, t, raw), total, max_points,
                           f"topic {conn.topic}, frame {i + 1}/{total}: ")


def write_pointcloud2_bag(path, topic: str, clouds: list[np.ndarray], *, big_endian: bool = False,
                          pad_bytes: int = 0, start_ns: int = 1_000_000_000, period_ns: int = 100_000_000):
    """Write (N, 3) clouds as a ROS 2 bag, one ``sensor_msgs/PointCloud2`` message a cloud.

    The way to a bag for ``lunarhda stream`` (or ``designate --topic``) from clouds in hand,
    e.g. depth frames read with ``lunarhda.read`` (``.points``, camera frame). x, y, z are
    stored as float32, ``frame_id`` "tof", header stamps ``start_ns + k * period_ns``.

    Parameters
    ----------
    path : str or PathLike
        The bag directory to create (it must not exist).
    topic : str
        The topic of every message.
    clouds : list of (N, 3) float arrays, m
        One message each; NaN rows are kept (``is_dense`` False).
    big_endian : bool
        Store big-endian floats (``is_bigendian``).
    pad_bytes : int
        Unused bytes added to every point (``point_step`` > 12), as real drivers do.
    start_ns, period_ns : int
        Time of the first message and between messages, ns.

    Examples
    --------
    >>> import lunarhda as hda                                           # doctest: +SKIP
    >>> from lunarhda.io.bag import write_pointcloud2_bag                # doctest: +SKIP
    >>> frames = [hda.read(f).points for f in ("a.pcd", "b.pcd")]        # doctest: +SKIP
    >>> write_pointcloud2_bag("my_bag", "/tof/points", frames)           # doctest: +SKIP

    then ``lunarhda stream my_bag --out out``.
    """
    require("rosbags", "ros", "writing ROS bags")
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
