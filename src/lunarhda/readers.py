"""Sensor file formats: PCD, LAS/LAZ, depth images with intrinsics.

Every reader returns points as an (N, 3) float64 array in the *sensor's* frame and
units; ``lunarhda.level`` brings them into a level terrain frame. Problems raise
``lunarhda.io.InputError`` with one line naming the file.

Frame conventions
-----------------
* Depth cameras and PCD files from them (OpenNI, PCL): x right, y down, z forward
  (along the optical axis), metres.
* A depth camera looking straight down at the ground is the default for turning such
  points into a terrain frame (``level.camera_down_to_terrain``): terrain
  ``(X, Y, Z) = (x, -y, -z)``, so image-up is +Y and the ground lies at ``Z = -range``.
"""
from __future__ import annotations

import json
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
from numba import njit

from .io import InputError

__all__ = ["read_pcd", "read_las", "read_depth_image", "Intrinsics", "read_intrinsics",
           "depth_to_points", "lzf_decompress"]


# ----------------------------------------------------------------------------- PCD

@njit(cache=True)
def _lzf(src, out):
    """LZF decompression (liblzf's format, as used by PCL); returns bytes written or -1."""
    ip = 0
    op = 0
    n = src.shape[0]
    m = out.shape[0]
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            ln = ctrl + 1
            if ip + ln > n or op + ln > m:
                return -1
            for k in range(ln):
                out[op + k] = src[ip + k]
            ip += ln
            op += ln
        else:
            ln = ctrl >> 5
            ref = op - ((ctrl & 0x1F) << 8) - 1
            if ln == 7:
                if ip >= n:
                    return -1
                ln += src[ip]
                ip += 1
            if ip >= n:
                return -1
            ref -= src[ip]
            ip += 1
            ln += 2
            if ref < 0 or op + ln > m:
                return -1
            for _ in range(ln):  # byte by byte: the reference may overlap the output
                out[op] = out[ref]
                op += 1
                ref += 1
    return op


def lzf_decompress(data: bytes, size: int) -> bytes:
    """Decompress an LZF block to exactly ``size`` bytes (ValueError if corrupt)."""
    out = np.empty(size, np.uint8)
    n = _lzf(np.frombuffer(data, np.uint8), out)
    if n != size:
        raise ValueError(f"corrupt LZF data: {n} of {size} bytes decoded")
    return out.tobytes()


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4",
              ("U", 8): "u8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8"}


def read_pcd(path) -> tuple[np.ndarray, tuple[int, int]]:
    """Read x, y, z of a PCD file (v0.5-0.7; ascii, binary, binary_compressed).

    Returns
    -------
    points : (N, 3) float array with NaN rows kept (an organised cloud keeps its grid)
    shape : (height, width)
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        raw = fh.read()
    head = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, _, val = line.partition(" ")
        head[key.upper()] = val.split()
        if key.upper() == "DATA":
            break
    try:
        fields = head["FIELDS"]
        sizes = [int(v) for v in head["SIZE"]]
        types = head["TYPE"]
        counts = [int(v) for v in head.get("COUNT", ["1"] * len(fields))]
        width = int(head["WIDTH"][0])
        height = int(head.get("HEIGHT", ["1"])[0])
        npts = int(head.get("POINTS", [str(width * height)])[0])
        mode = head["DATA"][0]
    except (KeyError, ValueError, IndexError):
        raise InputError(f"{path}: PCD header is missing FIELDS, SIZE, TYPE or WIDTH") from None
    if not (len(fields) == len(sizes) == len(types) == len(counts)):
        raise InputError(f"{path}: PCD header FIELDS, SIZE, TYPE and COUNT differ in length")
    if not all(k in fields for k in ("x", "y", "z")):
        raise InputError(f"{path}: PCD needs x, y, z fields, got {fields}")
    try:
        dts = [_PCD_TYPES[(t, s)] for t, s in zip(types, sizes)]
    except KeyError:
        raise InputError(f"{path}: unsupported PCD TYPE/SIZE {list(zip(types, sizes))}") from None
    names = [f if c == 1 else f"{f}_{i}" for f, c in zip(fields, counts) for i in range(c)]
    flat_types = [t for t, c in zip(dts, counts) for _ in range(c)]
    uniq = []
    for i, nme in enumerate(names):  # PCL pads with fields called "_"
        uniq.append(nme if nme not in uniq else f"{nme}__{i}")
    names = uniq
    body = raw[pos:]
    if mode == "ascii":
        rows = [ln.split() for ln in body.decode("ascii", "replace").splitlines() if ln.strip()]
        if len(rows) < npts:
            raise InputError(f"{path}: PCD truncated: {len(rows)} of {npts} points")
        try:
            arr = np.array([r[:len(names)] for r in rows[:npts]], dtype=np.float64)
        except ValueError:
            raise InputError(f"{path}: PCD ascii rows are not numeric") from None
        cols = [arr[:, names.index(k)] for k in ("x", "y", "z")]
    elif mode == "binary":
        dt = np.dtype([(nm, "<" + t) for nm, t in zip(names, flat_types)])
        if len(body) < npts * dt.itemsize:
            raise InputError(f"{path}: PCD truncated: {len(body) // dt.itemsize} of {npts} points")
        rec = np.frombuffer(body, dt, count=npts)
        cols = [rec[k].astype(np.float64) for k in ("x", "y", "z")]
    elif mode == "binary_compressed":
        if len(body) < 8:
            raise InputError(f"{path}: PCD truncated: no compressed block")
        csize, usize = np.frombuffer(body[:8], "<u4")
        if len(body) < 8 + csize:
            raise InputError(f"{path}: PCD truncated: {len(body) - 8} of {csize} compressed bytes")
        try:
            data = lzf_decompress(body[8:8 + int(csize)], int(usize))
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
        # compressed PCD stores each field as one contiguous array (structure of arrays)
        cols_d = {}
        off = 0
        for nm, t in zip(names, flat_types):
            item = np.dtype(t).itemsize
            cols_d[nm] = np.frombuffer(data, "<" + t, count=npts, offset=off)
            off += item * npts
        if off > len(data):
            raise InputError(f"{path}: PCD compressed block holds {len(data)} bytes, need {off}")
        cols = [cols_d[k].astype(np.float64) for k in ("x", "y", "z")]
    else:
        raise InputError(f"{path}: unknown PCD DATA mode {mode!r}")
    pts = np.column_stack(cols)
    pts[~np.isfinite(pts).all(axis=1)] = np.nan
    return pts, (height, width)


# ----------------------------------------------------------------------------- LAS

def read_las(path) -> tuple[np.ndarray, float]:
    """Scaled x, y, z of a LAS/LAZ file (laspy; LAZ through lazrs).

    Returns
    -------
    points : (N, 3) float array in the file's units
    unit_m : float
        Metres per horizontal unit (0.3048 for an international-foot CRS, 1200/3937 for
        US survey feet, 1 otherwise), read from the CRS text in the header.
    """
    import laspy

    path = os.fspath(path)
    try:
        las = laspy.read(path)
    except Exception as exc:  # laspy raises LaspyException, OSError, ValueError
        raise InputError(f"{path}: cannot read LAS/LAZ ({type(exc).__name__}: {exc})") from None
    pts = np.column_stack([np.asarray(las.x, float), np.asarray(las.y, float), np.asarray(las.z, float)])
    text = " ".join(v.string if hasattr(v, "string") else repr(v) for v in las.header.vlrs).lower()
    unit = 1.0
    if re.search(r"us survey foot|foot_us|us_survey_foot|ftus", text):
        unit = 1200.0 / 3937.0
    elif re.search(r"\bfoot\b|\bfeet\b|international foot", text):
        unit = 0.3048
    return pts, unit


# ---------------------------------------------------------------------- depth images

@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels) and the depth scale (metres per depth unit)."""

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale_m: float = 0.001

    def __post_init__(self):
        for k in ("fx", "fy", "depth_scale_m"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"intrinsics {k} must be > 0, got {v!r}")


def read_intrinsics(path) -> Intrinsics:
    """fx, fy, cx, cy and depth scale from JSON, YAML or the OpenNI/PCL XML of the data."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"intrinsics file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".json":
            d = json.load(open(path))
        elif ext in (".yaml", ".yml"):
            import yaml
            d = yaml.safe_load(open(path))
        elif ext == ".xml":
            text = open(path, encoding="utf-8", errors="replace").read()
            text = re.sub(r"<\?xml[^>]*\?>", "", text)
            # OpenNI writes <rgb> and <depth> side by side, with no single root element
            root = ET.fromstring(f"<root>{text}</root>")
            node = root.find("depth")
            if node is None:
                raise InputError(f"{path}: XML intrinsics need a <depth> element")
            g = lambda k: float(node.findtext(k))  # noqa: E731
            d = {"fx": g("focal_length_x"), "fy": g("focal_length_y"),
                 "cx": g("principal_point_x"), "cy": g("principal_point_y"),
                 "depth_scale": float(node.findtext("z_multiplication_factor") or 0.001)}
        else:
            raise InputError(f"{path}: intrinsics must be .json, .yaml or .xml, got {ext!r}")
        return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                          float(d.get("depth_scale", d.get("depth_scale_m", 0.001))))
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, ET.ParseError) as exc:
        raise InputError(f"{path}: intrinsics need fx, fy, cx, cy (and depth_scale): {exc}") from None


def read_depth_image(path) -> np.ndarray:
    """A 16-bit depth image (PNG or TIFF) as a (H, W) uint16 array (0 = no return)."""
    from PIL import Image

    path = os.fspath(path)
    try:
        with Image.open(path) as im:
            arr = np.array(im)
    except Exception as exc:  # PIL raises UnidentifiedImageError, OSError
        raise InputError(f"{path}: cannot read depth image ({type(exc).__name__}: {exc})") from None
    if arr.ndim != 2:
        raise InputError(f"{path}: a depth image must be single-channel, got shape {arr.shape}")
    if arr.dtype.kind not in "ui":
        raise InputError(f"{path}: a depth image must hold integers, got {arr.dtype}")
    return arr


def depth_to_points(depth: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Back-project a depth image: camera frame (x right, y down, z forward), metres.

    Pixels with depth 0 become NaN rows (the grid is kept: row-major, H x W).
    """
    h, w = depth.shape
    z = depth.astype(np.float64) * k.depth_scale_m
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    x = (u - k.cx) * z / k.fx
    y = (v - k.cy) * z / k.fy
    pts = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    pts[(depth.ravel() == 0)] = np.nan
    return pts
