"""Depth images (16-bit PNG or TIFF) with pinhole intrinsics.

A depth of 0 means "no return" and is never a measurement. Back-projected points are in
the camera frame: x right, y down, z forward (along the optical axis), metres.
"""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from .errors import InputError, check_file, require
from .mappings import DuplicateKeyError, load_json, load_yaml

__all__ = ["Intrinsics", "read_intrinsics", "read_depth_image", "depth_to_points"]

_INTRINSICS_MAX_BYTES = 1 << 20


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels) and the depth scale (metres per depth unit)."""

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale_m: float = 0.001

    def __post_init__(self):
        for k in ("fx", "fy", "cx", "cy", "depth_scale_m"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError(f"intrinsics {k} must be a number, got {type(v).__name__} {v!r}")
            if not np.isfinite(v):
                raise ValueError(f"intrinsics {k} must be finite, got {v!r}")
        for k in ("fx", "fy", "depth_scale_m"):
            if not getattr(self, k) > 0:
                raise ValueError(f"intrinsics {k} must be > 0, got {getattr(self, k)!r}")


def read_intrinsics(path) -> Intrinsics:
    """fx, fy, cx, cy and depth scale from JSON, YAML or the OpenNI/PCL XML of the data."""
    try:
        path = check_file(path)
    except InputError as exc:
        raise InputError(f"intrinsics {exc}") from None
    ext = os.path.splitext(path)[1].lower()
    if os.path.getsize(path) > _INTRINSICS_MAX_BYTES:
        raise InputError(f"{path}: intrinsics file larger than {_INTRINSICS_MAX_BYTES} bytes")
    with open(path, encoding="utf-8", errors="replace") as fh:
        text = fh.read()
    try:
        if ext == ".json":
            d = load_json(text, path)
        elif ext in (".yaml", ".yml"):
            require("yaml", "yaml", "reading YAML intrinsics")
            d = load_yaml(text, path)
        elif ext == ".xml":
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
        if not isinstance(d, dict):
            raise InputError(f"{path}: intrinsics must be a mapping of fx, fy, cx, cy, got {type(d).__name__}")
        return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                          float(d.get("depth_scale", d.get("depth_scale_m", 0.001))))
    except (InputError, DuplicateKeyError):
        raise
    except Exception as exc:  # KeyError, TypeError, ValueError, ParseError, YAMLError
        msg = " ".join(str(exc).split())
        raise InputError(f"{path}: intrinsics need fx, fy, cx, cy (and depth_scale): "
                         f"{type(exc).__name__}: {msg}") from None


def read_depth_image(path) -> np.ndarray:
    """A single-channel integer depth image (PNG or TIFF) as a (H, W) array (0 = no return)."""
    Image = require("PIL.Image", "depth", "reading depth images")
    path = os.fspath(path)
    try:
        with Image.open(path) as im:
            arr = np.array(im)
    except Exception as exc:  # PIL raises UnidentifiedImageError, OSError, DecompressionBombError
        msg = " ".join(str(exc).split())
        raise InputError(f"{path}: cannot read depth image ({type(exc).__name__}: {msg})") from None
    if arr.ndim != 2:
        raise InputError(f"{path}: a depth image must be single-channel, got shape {arr.shape}")
    if arr.dtype.kind not in "ui":
        raise InputError(f"{path}: a depth image must hold integers, got {arr.dtype}")
    if arr.dtype.itemsize < 2:
        raise InputError(f"{path}: an 8-bit image is not a depth image (depth images hold 16- or 32-bit "
                         "distances, e.g. millimetres)")
    if min(arr.shape) < 2:
        raise InputError(f"{path}: depth image of {arr.shape[1]} x {arr.shape[0]} pixels is too small")
    return arr


def depth_to_points(depth: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Back-project a depth image: camera frame (x right, y down, z forward), metres.

    Pixels with depth 0 (no return) or a negative depth become NaN rows (the grid is
    kept: row-major, H x W).
    """
    h, w = depth.shape
    z = depth.astype(np.float64) * k.depth_scale_m
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    x = (u - k.cx) * z / k.fx
    y = (v - k.cy) * z / k.fy
    pts = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    pts[depth.ravel() <= 0] = np.nan
    return pts
