"""The input contract under abuse: a corpus of bad and unusual inputs over every reader,
option and subcommand.

Each case runs the command line in this process and asserts the contract of
``lunarhda.cli``: the documented exit code, exactly one stderr line naming the problem,
no traceback, nothing written in or beside ``--out``, every input file unchanged (hash),
and a wall-time bound (impossible work is refused up front, not attempted).
"""
import contextlib
import hashlib
import io
import json
import os
import shutil
import socket
import struct
import threading
import time

import numpy as np
import pytest

from lunarhda.cli import main
from lunarhda.io import write_geotiff
from lunarhda.terrain import Dem

DATA = os.path.join(os.path.dirname(__file__), "..", "data")
KINECT = os.path.join(DATA, "depth", "frame_20121214T142255.814212")
AUTZEN = os.path.join(DATA, "earth", "autzen_trim.laz")


# --------------------------------------------------------------------------- samples

def _pcd(path, pts, mode="binary", header_extra=None):
    n = pts.shape[0]
    head = {"VERSION": "0.7", "FIELDS": "x y z", "SIZE": "4 4 4", "TYPE": "F F F", "COUNT": "1 1 1",
            "WIDTH": str(n), "HEIGHT": "1", "VIEWPOINT": "0 0 0 1 0 0 0", "POINTS": str(n), "DATA": mode}
    head.update(header_extra or {})
    text = "".join(f"{k} {v}\n" for k, v in head.items()).encode()
    if mode == "ascii":
        body = "".join(f"{x} {y} {z}\n" for x, y, z in pts).encode()
    else:
        body = pts.astype("<f4").tobytes()
    path.write_bytes(text + body)


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    """Good inputs of every kind (the cases derive bad ones from them)."""
    d = tmp_path_factory.mktemp("samples")
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000), rng.normal(0, 0.01, 3000)])
    np.save(d / "cloud.npy", pts)
    np.savetxt(d / "cloud.csv", pts, delimiter=",", header="x,y,z", comments="")
    write_geotiff(str(d / "dem.tif"), Dem(rng.normal(0, 0.01, (60, 60)), 0.5, (1000.0, 2000.0), "EPSG:32615"))
    floor = np.column_stack([rng.uniform(-0.5, 0.5, 2000), rng.uniform(-0.4, 0.4, 2000), np.full(2000, 1.2)])
    _pcd(d / "floor.pcd", floor)
    from PIL import Image
    depth = np.full((48, 64), 1200, np.uint16)
    Image.fromarray(depth).save(d / "depth.png")
    (d / "k.json").write_text(json.dumps({"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5, "depth_scale": 0.001}))
    from lunarhda.io.bag import write_pointcloud2_bag
    write_pointcloud2_bag(d / "bag", "/tof/points", [floor, floor + [0, 0, 0.01]])
    return d


def _sha(path):
    h = hashlib.sha256()
    if os.path.islink(path):
        h.update(os.readlink(path).encode())
        if not os.path.exists(path):
            return "link:" + h.hexdigest()
    if os.path.isdir(path):
        for root, _, files in sorted(os.walk(path)):
            for f in sorted(files):
                h.update(f.encode())
                with open(os.path.join(root, f), "rb") as fh:
                    h.update(fh.read())
    else:
        with open(path, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()


def _tree(root):
    out = {}
    for dirpath, dirnames, files in os.walk(root):
        for n in dirnames + files:
            p = os.path.join(dirpath, n)
            out[os.path.relpath(p, root)] = None if os.path.isdir(p) else _sha(p)
    return out


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def check(argv, code, fragment, *, work, inputs=(), seconds=20.0):
    """Run ``argv``; assert the contract (see the module docstring)."""
    before = _tree(work)
    hashes = {p: _sha(p) for p in inputs if os.path.exists(p)}
    t0 = time.monotonic()
    rc, out, err = _run(argv)
    dt = time.monotonic() - t0
    lines = err.strip().splitlines()
    assert rc == code, (argv, rc, err)
    assert len(lines) == 1, lines
    assert lines[0].startswith("lunarhda: error: "), lines[0]
    assert fragment in lines[0], (fragment, lines[0])
    assert "Traceback" not in err and "Traceback" not in out
    assert _tree(work) == before, "files appeared or changed in or beside --out"
    for p, h in hashes.items():
        assert _sha(p) == h, f"input {p} changed"
    assert dt < seconds, f"took {dt:.1f} s"
    return lines[0]


# --------------------------------------------------------------------------- the corpus
# Each case: (id, function(samples_dir, work_dir) -> (argv, extra input paths), exit code,
# fragment of the error line). Files a case needs are written into work/in (an input,
# hashed) before the run; --out is work/out.

def _file(work, name, content):
    p = work / "in" / name
    p.parent.mkdir(exist_ok=True)
    if isinstance(content, np.ndarray):
        np.save(p, content)
    elif isinstance(content, str):
        p.write_text(content)
    else:
        p.write_bytes(content)
    return p


def _des(path, work, *opts):
    return ["designate", path, "--out", work / "out", "--no-figures", *opts]


def _ply(n_decl, body=b"", fmt="binary_little_endian", props="property float x\nproperty float y\nproperty float z\n"):
    return f"ply\nformat {fmt} 1.0\nelement vertex {n_decl}\n{props}end_header\n".encode() + body


def _las_header(n_vlrs=0, n_points=10, version=(1, 2), header_size=227, offset=None, fmt=0, rec_len=20,
                scale=0.01, size_pad=0):
    offset = header_size if offset is None else offset
    h = bytearray(227)
    h[0:4] = b"LASF"
    h[24], h[25] = version
    struct.pack_into("<HII", h, 94, header_size, offset, n_vlrs)
    struct.pack_into("<BHI", h, 104, fmt, rec_len, n_points)
    struct.pack_into("<3d", h, 131, scale, scale, scale)
    return bytes(h) + b"\0" * size_pad


def _npy_huge_header():
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10 ** 9, 3)})
    return buf.getvalue() + b"\0" * 64


def _tif(work, name, arr, **kw):
    import rasterio
    p = work / "in" / name
    p.parent.mkdir(exist_ok=True)
    with rasterio.open(p, "w", driver="GTiff", height=arr.shape[0], width=arr.shape[1], count=1,
                       dtype=arr.dtype, **kw) as dst:
        dst.write(arr, 1)
    return p


def _rasterio_transform(a, b, c, d, e, f):
    from affine import Affine
    return Affine(a, b, c, d, e, f)


CASES = []


def case(cid, code, fragment, seconds=20.0):
    def deco(fn):
        CASES.append(pytest.param(fn, code, fragment, seconds, id=cid))
        return fn
    return deco


# ---- files that do not exist or are not files
@case("missing-file", 1, "file not found")
def _(s, w): return _des(w / "in" / "nope.npy", w), []
@case("directory-not-bag", 1, "expected a file or a ROS 2 bag directory")
def _(s, w): (w / "in").mkdir(exist_ok=True); return _des(w / "in", w), []
@case("unknown-extension", 1, "unknown input format '.xyz'")
def _(s, w): return _des(_file(w, "a.xyz", "1 2 3\n"), w), []
@case("dangling-symlink-input", 1, "dangling symbolic link")
def _(s, w):
    (w / "in").mkdir(exist_ok=True); os.symlink(w / "in" / "gone.npy", w / "in" / "l.npy")
    return _des(w / "in" / "l.npy", w), []


# ---- npy
@case("npy-empty-file", 1, "not a readable .npy")
def _(s, w): return _des(_file(w, "e.npy", b""), w), []
@case("npy-garbage", 1, "not a readable .npy")
def _(s, w): return _des(_file(w, "g.npy", b"\x93NUMPY\x01\x00garbage"), w), []
@case("npy-header-declares-1e9-rows", 1, "the header declares 3000000000 array elements", 5.0)
def _(s, w): return _des(_file(w, "h.npy", _npy_huge_header()), w), []
@case("npy-wrong-shape", 1, "shape (N, 3), got (10, 1)")
def _(s, w): return _des(_file(w, "s.npy", np.zeros((10, 1))), w), []
@case("npy-2d-dem-as-points", 1, "is a DEM, not points")
def _(s, w): return _des(_file(w, "d.npy", np.zeros((50, 50))), w), []
@case("npy-1d", 1, "shape (N, 3), got (4,)")
def _(s, w): return _des(_file(w, "o.npy", np.zeros(4)), w), []
@case("npy-object-array", 1, "Python objects")
def _(s, w):
    p = w / "in" / "obj.npy"; p.parent.mkdir(exist_ok=True)
    np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    return _des(p, w), []
@case("npy-strings", 1, "must be numeric")
def _(s, w): return _des(_file(w, "t.npy", np.array([["a", "b", "c"]] * 20)), w), []
@case("npy-too-small", 1, "point cloud too small: 5 points")
def _(s, w): return _des(_file(w, "small.npy", np.zeros((5, 3))), w), []
@case("npy-all-nan", 1, "point cloud too small: 0 points left after dropping 40 rows")
def _(s, w): return _des(_file(w, "nan.npy", np.full((40, 3), np.nan)), w), []
@case("npy-empty-array", 1, "point cloud too small: 0 points")
def _(s, w): return _des(_file(w, "z.npy", np.zeros((0, 3))), w), []
@case("npy-collinear-points", 1, "span no area")
def _(s, w): return _des(_file(w, "line.npy", np.column_stack([np.arange(50.0), np.zeros(50), np.zeros(50)])), w), []

# ---- csv
@case("csv-empty", 1, "empty CSV")
def _(s, w): return _des(_file(w, "e.csv", ""), w), []
@case("csv-header-without-xyz", 1, "needs columns x, y, z")
def _(s, w): return _des(_file(w, "h.csv", "a,b,c\n1,2,3\n"), w), []
@case("csv-text-in-numbers", 1, "cannot parse CSV numbers")
def _(s, w): return _des(_file(w, "t.csv", "x,y,z\n1,2,3\n4,five,6\n"), w), []
@case("csv-two-columns", 1, "needs 3 columns")
def _(s, w): return _des(_file(w, "c.csv", "1,2\n3,4\n"), w), []
@case("csv-header-only", 1, "no data rows")
def _(s, w): return _des(_file(w, "ho.csv", "x,y,z\n"), w), []
@case("csv-ragged-rows", 1, "cannot parse CSV numbers")
def _(s, w): return _des(_file(w, "r.csv", "x,y,z\n1,2,3\n4,5\n"), w), []

# ---- ply
@case("ply-no-magic", 1, "not a PLY file")
def _(s, w): return _des(_file(w, "n.ply", b"plx\n"), w), []
@case("ply-no-end-header", 1, "no end_header")
def _(s, w): return _des(_file(w, "e.ply", b"ply\nformat ascii 1.0\nelement vertex 3\n"), w), []
@case("ply-vertex-count-99999999999", 1, "99,999,999,999 points exceed the limit of 50,000,000", 5.0)
def _(s, w): return _des(_file(w, "big.ply", _ply(99999999999, b"\0" * 120)), w), []
@case("ply-vertex-count-beyond-the-file", 1, "declares 40000000 PLY vertices", 5.0)
def _(s, w): return _des(_file(w, "big2.ply", _ply(40_000_000, b"\0" * 120)), w), []
@case("ply-ascii-count-beyond-the-file", 1, "declares 40000000 PLY lines", 5.0)
def _(s, w): return _des(_file(w, "bigA.ply", _ply(40_000_000, b"1 2 3\n", "ascii")), w), []
@case("ply-truncated-binary", 1, "truncated or corrupt")
def _(s, w): return _des(_file(w, "t.ply", _ply(10, b"\0" * 30)), w), []
@case("ply-unknown-format", 1, "unknown PLY format")
def _(s, w): return _des(_file(w, "f.ply", _ply(3, b"", "binary_middle_endian")), w), []
@case("ply-no-z", 1, "need x, y, z properties")
def _(s, w): return _des(_file(w, "z.ply", _ply(3, b"\0" * 24, props="property float x\nproperty float y\n")), w), []
@case("ply-list-vertex-property", 1, "list properties is not supported")
def _(s, w): return _des(_file(w, "l.ply", _ply(3, b"", props="property float x\nproperty float y\nproperty float z\nproperty list uchar int idx\n")), w), []
@case("ply-bad-element-line", 1, "bad PLY element line")
def _(s, w): return _des(_file(w, "b.ply", b"ply\nformat ascii 1.0\nelement vertex -3\nend_header\n"), w), []
@case("ply-ascii-text", 1, "not numeric")
def _(s, w): return _des(_file(w, "a.ply", _ply(2, b"1 2 3\n4 x 6\n", "ascii")), w), []
@case("ply-header-one-long-line", 1, "no end_header")
def _(s, w): return _des(_file(w, "ll.ply", b"ply\n" + b"x" * 300000), w), []

# ---- pcd
@case("pcd-empty", 1, "not a PCD file")
def _(s, w): return _des(_file(w, "e.pcd", b""), w), []
@case("pcd-no-data-line", 1, "no DATA line")
def _(s, w): return _des(_file(w, "n.pcd", b"VERSION 0.7\nFIELDS x y z\n"), w), []
@case("pcd-points-mismatch", 1, "POINTS 100 but WIDTH x HEIGHT = 10")
def _(s, w):
    p = w / "in" / "m.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.zeros((10, 3)), header_extra={"POINTS": "100"})
    return _des(p, w), []
@case("pcd-truncated-binary", 1, "truncated: 1 of 100")
def _(s, w):
    p = w / "in" / "t.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.ones((100, 3)))
    p.write_bytes(p.read_bytes()[:-1180])
    return _des(p, w), []
@case("pcd-huge-width", 1, "4,000,000,000 points exceed the limit", 5.0)
def _(s, w):
    p = w / "in" / "h.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.ones((2, 3)), header_extra={"WIDTH": "4000000000", "POINTS": "4000000000"})
    return _des(p, w), []
@case("pcd-compressed-lies-about-size", 1, "compressed block says", 5.0)
def _(s, w):
    head = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\nPOINTS 10\nDATA binary_compressed\n"
    return _des(_file(w, "c.pcd", head + struct.pack("<II", 4, 2 ** 31) + b"\0" * 4), w), []
@case("pcd-corrupt-lzf", 1, "corrupt LZF")
def _(s, w):
    head = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\nPOINTS 10\nDATA binary_compressed\n"
    return _des(_file(w, "z.pcd", head + struct.pack("<II", 4, 120) + b"\xff\xff\xff\xff"), w), []
@case("pcd-unknown-data-mode", 1, "unknown PCD DATA mode")
def _(s, w):
    p = w / "in" / "u.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.ones((3, 3)), "zip")
    return _des(p, w), []
@case("pcd-unsupported-type", 1, "unsupported PCD TYPE/SIZE")
def _(s, w):
    p = w / "in" / "ty.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.ones((3, 3)), header_extra={"TYPE": "F F Q"})
    return _des(p, w), []
@case("pcd-no-xyz", 1, "needs x, y, z fields")
def _(s, w):
    p = w / "in" / "f.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.ones((3, 3)), header_extra={"FIELDS": "a b c"})
    return _des(p, w), []
@case("pcd-all-no-return", 1, "0 points left after dropping 50 no-return points")
def _(s, w):
    p = w / "in" / "zero.pcd"; p.parent.mkdir(exist_ok=True)
    _pcd(p, np.zeros((50, 3)))
    return _des(p, w), []
@case("pcd-ascii-missing-values", 1, "missing values")
def _(s, w):
    head = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n"
    return _des(_file(w, "am.pcd", head + b"1 2 3\n4 5    \n"), w), []

# ---- las / laz
@case("las-empty", 1, "not a LAS/LAZ file")
def _(s, w): return _des(_file(w, "e.las", b""), w), []
@case("las-random-bytes-after-LASF", 1, "unsupported LAS version", 5.0)
def _(s, w): return _des(_file(w, "r.las", b"LASF" + np.random.default_rng(1).bytes(371)), w), []
@case("las-2e31-vlrs", 1, "declares 2147483648 VLRs", 5.0)
def _(s, w): return _des(_file(w, "v.las", _las_header(n_vlrs=2 ** 31, size_pad=148)), w), []
@case("las-huge-point-count", 1, "declares 4000000000 points", 5.0)
def _(s, w): return _des(_file(w, "p.las", _las_header(n_points=4_000_000_000, size_pad=200)), w), []
@case("las-offset-past-end", 1, "inconsistent LAS header", 5.0)
def _(s, w): return _des(_file(w, "o.las", _las_header(offset=10 ** 6)), w), []
@case("las-vlr-runs-past-points", 1, "runs past the point data", 5.0)
def _(s, w):
    h = bytearray(_las_header(n_vlrs=1, offset=227 + 54, n_points=0))
    vlr = bytearray(54)
    struct.pack_into("<H", vlr, 20, 60000)
    return _des(_file(w, "vl.las", bytes(h) + bytes(vlr)), w), []
@case("las-zero-scale", 1, "bad LAS scale factors")
def _(s, w): return _des(_file(w, "s.las", _las_header(scale=0.0, n_points=0)), w), []
@case("las-bad-point-format", 1, "bad LAS point format", 5.0)
def _(s, w): return _des(_file(w, "f.las", _las_header(fmt=42, n_points=0)), w), []
@case("laz-truncated-real-file", 1, "cannot read LAS/LAZ", 30.0)
def _(s, w): return _des(_file(w, "t.laz", open(AUTZEN, "rb").read()[:300_000]), w), []
@case("laz-with-pose", 1, "a sensor pose applies to camera data", 30.0)
def _(s, w): return _des(AUTZEN, w, "--gsd", "2", "--pose", "0,0,1,0,0,0"), [AUTZEN]
@case("laz-camera-down", 1, "applies to camera data", 30.0)
def _(s, w): return _des(AUTZEN, w, "--gsd", "2", "--level", "camera-down"), [AUTZEN]
@case("laz-gsd-too-fine", 1, "the limit is 25,000,000 cells", 30.0)
def _(s, w): return _des(AUTZEN, w, "--gsd", "0.005"), [AUTZEN]
@case("laz-max-points", 1, "110000 points exceed the limit of 1000", 10.0)
def _(s, w): return _des(AUTZEN, w, "--max-points", "1000"), [AUTZEN]
@case("laz-declared-geographic-crs", 1, "is geographic (degrees)", 30.0)
def _(s, w): return _des(AUTZEN, w, "--crs", "EPSG:4326"), [AUTZEN]

# ---- depth images and intrinsics
@case("png-without-intrinsics", 1, "needs intrinsics")
def _(s, w): return _des(s / "depth.png", w), []
@case("tiff-depth-without-intrinsics", 1, "looks like a depth image")
def _(s, w): return _des(KINECT + "_depth.tiff", w), [KINECT + "_depth.tiff"]
@case("png-partial-intrinsics", 2, "missing --fy --cx --cy")
def _(s, w): return _des(s / "depth.png", w, "--fx", "60"), []
@case("png-intrinsics-and-flags", 2, "not both")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", s / "k.json", "--fx", "60", "--fy", "60", "--cx", "1", "--cy", "1"), []
@case("png-fx-zero", 2, "--fx: must be >= 1")
def _(s, w): return _des(s / "depth.png", w, "--fx", "0", "--fy", "60", "--cx", "1", "--cy", "1"), []
@case("png-all-no-return", 1, "0 points left after dropping 3072 no-return points")
def _(s, w):
    from PIL import Image
    p = w / "in" / "z.png"; p.parent.mkdir(exist_ok=True)
    Image.fromarray(np.zeros((48, 64), np.uint16)).save(p)
    return _des(p, w, "--intrinsics", s / "k.json"), []
@case("png-rgb", 1, "must be single-channel")
def _(s, w):
    from PIL import Image
    p = w / "in" / "rgb.png"; p.parent.mkdir(exist_ok=True)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(p)
    return _des(p, w, "--intrinsics", s / "k.json"), []
@case("png-garbage", 1, "cannot read depth image")
def _(s, w): return _des(_file(w, "g.png", b"\x89PNG\r\n\x1a\ngarbage"), w, "--intrinsics", s / "k.json"), []
@case("intrinsics-missing-file", 1, "intrinsics file not found")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", w / "none.json"), []
@case("intrinsics-bad-json", 1, "intrinsics need fx, fy, cx, cy")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", _file(w, "b.json", "{not json")), []
@case("intrinsics-missing-key", 1, "intrinsics need fx, fy, cx, cy")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", _file(w, "m.json", json.dumps({"fx": 1}))), []
@case("intrinsics-fx-negative", 1, "intrinsics fx must be > 0")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", _file(w, "n.json", json.dumps({"fx": -1, "fy": 1, "cx": 0, "cy": 0}))), []
@case("intrinsics-not-a-mapping", 1, "must be a mapping")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", _file(w, "l.json", "[1, 2, 3]")), []
@case("intrinsics-xml-without-depth", 1, "need a <depth> element")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", _file(w, "k.xml", "<rgb><focal_length_x>1</focal_length_x></rgb>")), []
@case("intrinsics-wrong-extension", 1, "must be .json, .yaml or .xml")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", _file(w, "k.txt", "fx 1")), []

# ---- ROS bags
@case("bag-unknown-topic", 1, "no PointCloud2 topic '/nope'")
def _(s, w): return _des(s / "bag", w, "--topic", "/nope"), []
@case("bag-index-out-of-range", 1, "message index 5 out of range")
def _(s, w): return _des(s / "bag", w, "--index", "5"), []
@case("bag-negative-index-out-of-range", 1, "message index -3 out of range")
def _(s, w): return _des(s / "bag", w, "--index", "-3"), []
@case("bag-index-and-time", 2, "either --index or --time-ns")
def _(s, w): return _des(s / "bag", w, "--index", "1", "--time-ns", "5"), []
@case("bag-garbage-file", 1, "cannot read bag")
def _(s, w): return _des(_file(w, "g.bag", b"#ROSBAG V2.0\ngarbage" * 10), w), []
@case("bag-pose-and-estimate", 1, "cannot be combined with level mode 'estimate'")
def _(s, w): return _des(s / "bag", w, "--pose", "0,0,1,0,0,0", "--level", "estimate"), []
@case("bag-output-inside-bag", 1, "overlaps the input")
def _(s, w):
    shutil.copytree(s / "bag", w / "in" / "bag")
    return ["designate", w / "in" / "bag", "--out", w / "in" / "bag" / "out", "--no-figures"], []

# ---- GeoTIFF DEMs
@case("tif-garbage", 1, "cannot read GeoTIFF")
def _(s, w): return _des(_file(w, "g.tif", b"II*\0garbage"), w), []
@case("tif-float-without-georeference", 1, "has no geotransform")
def _(s, w): return _des(_tif(w, "f.tif", np.zeros((20, 20), np.float32)), w), []
@case("tif-geographic-crs", 1, "is geographic (degrees)")
def _(s, w):
    from rasterio.transform import from_origin
    return _des(_tif(w, "geo.tif", np.zeros((20, 20), np.float32), crs="EPSG:4326",
                     transform=from_origin(10, 50, 0.001, 0.001)), w), []
@case("tif-rotated", 1, "rotated GeoTIFF transforms")
def _(s, w): return _des(_tif(w, "rot.tif", np.zeros((20, 20), np.float32), crs="EPSG:32615",
                               transform=_rasterio_transform(1, 0.2, 0, 0.2, -1, 0)), w), []
@case("tif-non-square-pixels", 1, "pixels must be square")
def _(s, w):
    from rasterio.transform import from_origin
    return _des(_tif(w, "ns.tif", np.zeros((20, 20), np.float32), crs="EPSG:32615",
                     transform=from_origin(0, 0, 1.0, 2.0)), w), []
@case("tif-one-row", 1, "at least 2 x 2")
def _(s, w):
    from rasterio.transform import from_origin
    return _des(_tif(w, "r.tif", np.zeros((1, 20), np.float32), crs="EPSG:32615",
                     transform=from_origin(0, 0, 1.0, 1.0)), w), []
@case("tif-unknown-band-unit", 1, "unknown elevation unit 'furlong'")
def _(s, w):
    import rasterio
    from rasterio.transform import from_origin
    p = _tif(w, "u.tif", np.zeros((20, 20), np.float32), crs="EPSG:32615", transform=from_origin(0, 0, 1, 1))
    with rasterio.open(p, "r+") as dst:
        dst.units = ("furlong",)
    return _des(p, w), []
@case("tif-gsd-too-fine", 1, "the limit is 25,000,000 cells")
def _(s, w): return _des(s / "dem.tif", w, "--gsd", "0.001"), [s / "dem.tif"]
@case("tif-footprint-1e6", 1, "larger than the 60 x 60 map", 5.0)
def _(s, w): return _des(s / "dem.tif", w, "--footprint", "1e6"), [s / "dem.tif"]
@case("tif-level-on-dem", 2, "--level applies to point clouds")
def _(s, w): return _des(s / "dem.tif", w, "--level", "estimate"), [s / "dem.tif"]
# ---- options
@case("footprint-zero", 2, "--footprint: must be > 0")
def _(s, w): return _des(s / "cloud.npy", w, "--footprint", "0"), []
@case("footprint-nan", 2, "--footprint: must be finite")
def _(s, w): return _des(s / "cloud.npy", w, "--footprint", "nan"), []
@case("footprint-inf", 2, "--footprint: must be finite")
def _(s, w): return _des(s / "cloud.npy", w, "--footprint", "inf"), []
@case("footprint-text", 2, "expected a number, got 'abc'")
def _(s, w): return _des(s / "cloud.npy", w, "--footprint", "abc"), []
@case("footprint-1e6-on-points", 1, "larger than the", 5.0)
def _(s, w): return _des(s / "cloud.npy", w, "--footprint", "1e6"), []
@case("slope-tol-zero", 2, "--slope-tol: must be > 0")
def _(s, w): return _des(s / "cloud.npy", w, "--slope-tol", "0"), []
@case("slope-tol-90", 2, "--slope-tol: must be < 90")
def _(s, w): return _des(s / "cloud.npy", w, "--slope-tol", "90"), []
@case("roughness-tol-negative", 2, "--roughness-tol: must be > 0")
def _(s, w): return _des(s / "cloud.npy", w, "--roughness-tol", "-1"), []
@case("gsd-zero", 2, "--gsd: must be > 0")
def _(s, w): return _des(s / "cloud.npy", w, "--gsd", "0"), []
@case("gsd-points-too-fine", 1, "the limit is 25,000,000 cells", 5.0)
def _(s, w): return _des(s / "cloud.npy", w, "--gsd", "0.005"), []
@case("max-cells-tiny", 1, "the limit is 100 cells")
def _(s, w): return _des(s / "cloud.npy", w, "--max-cells", "100"), []
@case("max-cells-zero", 2, "--max-cells: must be >= 16")
def _(s, w): return _des(s / "cloud.npy", w, "--max-cells", "0"), []
@case("strategy-unknown", 2, "invalid choice: 'ls+rocks'")
def _(s, w): return _des(s / "cloud.npy", w, "--strategy", "ls+rocks"), []
@case("level-unknown", 2, "invalid choice: 'sideways'")
def _(s, w): return _des(s / "cloud.npy", w, "--level", "sideways"), []
@case("method-unknown", 2, "invalid choice: 'magic'")
def _(s, w): return _des(s / "cloud.npy", w, "--method", "magic"), []
@case("format-unknown", 2, "invalid choice: 'xyz'")
def _(s, w): return _des(s / "cloud.npy", w, "--format", "xyz"), []
@case("format-las-on-npy", 1, "not a LAS/LAZ file")
def _(s, w): return _des(s / "cloud.npy", w, "--format", "las"), []
@case("pose-three-numbers", 2, "expected 6 finite numbers")
def _(s, w): return _des(s / "floor.pcd", w, "--pose", "1,2,3"), []
@case("pose-nan", 2, "expected 6 finite numbers")
def _(s, w): return _des(s / "floor.pcd", w, "--pose", "0,0,1,nan,0,0"), []
@case("pose-on-npy", 1, "a sensor pose applies to camera data")
def _(s, w): return _des(s / "cloud.npy", w, "--pose", "0,0,1,0,0,0"), []
@case("camera-down-on-npy", 1, "applies to camera data")
def _(s, w): return _des(s / "cloud.npy", w, "--level", "camera-down"), []
@case("seed-negative", 2, "--seed: must be >= 0")
def _(s, w): return _des(s / "cloud.npy", w, "--seed", "-1"), []
@case("refine-steps-zero", 2, "--refine-steps: must be >= 1")
def _(s, w): return _des(s / "cloud.npy", w, "--refine-steps", "0"), []
@case("depth-scale-zero", 2, "--depth-scale: must be > 0")
def _(s, w): return _des(s / "depth.png", w, "--depth-scale", "0"), []
@case("crs-unreadable", 1, "unreadable CRS")
def _(s, w): return _des(s / "cloud.npy", w, "--crs", "EPSG:not-a-code"), []
@case("crs-geographic-on-points", 1, "is geographic (degrees)")
def _(s, w): return _des(s / "cloud.npy", w, "--crs", "EPSG:4326"), []
@case("crs-on-pcd", 1, "option 'crs' does not apply to pcd input")
def _(s, w): return _des(s / "floor.pcd", w, "--crs", "EPSG:32615"), []
@case("topic-on-npy", 1, "option 'topic' does not apply to npy input")
def _(s, w): return _des(s / "cloud.npy", w, "--topic", "/x"), []
@case("unknown-option", 2, "unrecognized arguments: --frobnicate")
def _(s, w): return _des(s / "cloud.npy", w, "--frobnicate"), []
@case("missing-out", 2, "the following arguments are required: --out")
def _(s, w): return ["designate", s / "cloud.npy"], []

# ---- --out
@case("out-is-a-file", 1, "--out must be a directory, got an existing file")
def _(s, w):
    p = _file(w, "f.txt", "x")
    return ["designate", s / "cloud.npy", "--out", p, "--no-figures"], []
@case("out-dangling-symlink", 1, "is a dangling symbolic link")
def _(s, w):
    (w / "in").mkdir(exist_ok=True); os.symlink(w / "nowhere", w / "in" / "out")
    return ["designate", s / "cloud.npy", "--out", w / "in" / "out", "--no-figures"], []
@case("out-holds-the-input", 1, "overlaps the input")
def _(s, w):
    p = _file(w, "dem.tif", (s / "dem.tif").read_bytes())
    return ["designate", p, "--out", p.parent, "--gsd", "2", "--no-figures"], []
@case("out-not-empty-not-a-result", 1, "is not empty and holds no lunarhda result")
def _(s, w):
    _file(w, "notes.txt", "mine")
    return ["designate", s / "cloud.npy", "--out", w / "in", "--no-figures"], []

# ---- scan
@case("scan-missing-dem", 1, "file not found")
def _(s, w): return ["scan", w / "none.tif", "--out", w / "p.npy"], []
@case("scan-npy-without-cell-size", 1, "needs a cell size")
def _(s, w): return ["scan", _file(w, "dem.npy", np.zeros((50, 50))), "--out", w / "p.npy"], []
@case("scan-out-not-npy", 2, "--out must end in .npy")
def _(s, w): return ["scan", s / "dem.tif", "--out", w / "p.txt"], []
@case("scan-samples-one", 2, "--samples: must be > 1")
def _(s, w): return ["scan", s / "dem.tif", "--out", w / "p.npy", "--samples", "1"], []
@case("scan-samples-100000", 1, "10,000,000,000 rays, more than the limit", 5.0)
def _(s, w): return ["scan", s / "dem.tif", "--out", w / "p.npy", "--samples", "100000"], []
@case("scan-fov-180", 2, "--fov: must be < 120")
def _(s, w): return ["scan", s / "dem.tif", "--out", w / "p.npy", "--fov", "180"], []
@case("scan-altitude-zero", 2, "--altitude: must be > 0")
def _(s, w): return ["scan", s / "dem.tif", "--out", w / "p.npy", "--altitude", "0"], []
@case("scan-out-dir-missing", 1, "output directory does not exist")
def _(s, w): return ["scan", s / "dem.tif", "--out", w / "no" / "p.npy"], []
@case("scan-out-is-input", 1, "is the input DEM")
def _(s, w):
    p = _file(w, "d.npy", np.zeros((50, 50)))
    return ["scan", p, "--cell-size", "1", "--out", p], []
@case("scan-all-nan-dem", 1, "no finite elevation")
def _(s, w): return ["scan", _file(w, "nan.npy", np.full((20, 20), np.nan)), "--cell-size", "1", "--out", w / "p.npy"], []

# ---- montecarlo
def _mc(w, *opts):
    return ["montecarlo", "--out", w / "mc", "--no-progress", *opts]


@case("mc-nothing-to-run", 2, "give --terrain NAME|DEM.tif")
def _(s, w): return _mc(w), []
@case("mc-all-and-terrain", 2, "either --all or --terrain")
def _(s, w): return _mc(w, "--all", "--terrain", "steep"), []
@case("mc-unknown-terrain", 1, "unknown terrain 'moon'")
def _(s, w): return _mc(w, "--terrain", "moon"), []
@case("mc-dem-without-safe-zone", 2, "needs --safe-zone")
def _(s, w): return _mc(w, "--terrain", s / "dem.tif"), []
@case("mc-safe-zone-on-builtin", 2, "applies to a DEM file")
def _(s, w): return _mc(w, "--terrain", "steep", "--safe-zone", "1,1,2,2"), []
@case("mc-safe-zone-inverted", 2, "need x1 > x0")
def _(s, w): return _mc(w, "--terrain", "steep", "--safe-zone", "5,5,1,1"), []
@case("mc-runs-zero", 2, "--runs: must be >= 1")
def _(s, w): return _mc(w, "--terrain", "steep", "--runs", "0"), []
@case("mc-strategy-unknown", 2, "unknown strategy 'magic'")
def _(s, w): return _mc(w, "--terrain", "steep", "--strategies", "ls,magic"), []
@case("mc-workers-negative", 2, "--workers: must be >= 0")
def _(s, w): return _mc(w, "--terrain", "steep", "--workers", "-1"), []
@case("mc-workers-and-scheduler", 2, "either --workers or --scheduler")
def _(s, w): return _mc(w, "--terrain", "steep", "--workers", "1", "--scheduler", "tcp://127.0.0.1:1"), []
@case("mc-dem-missing", 1, "file not found")
def _(s, w): return _mc(w, "--terrain", w / "none.tif", "--safe-zone", "1,1,2,2"), []
@case("mc-dem-garbage", 1, "cannot read GeoTIFF")
def _(s, w): return _mc(w, "--terrain", _file(w, "g.tif", b"II*\0garbage"), "--safe-zone", "1,1,2,2"), []
@case("mc-out-not-a-campaign", 1, "holds no campaign")
def _(s, w):
    _file(w, "notes.txt", "mine")
    return ["montecarlo", "--out", w / "in", "--terrain", "steep", "--runs", "1", "--workers", "0", "--no-progress"], []
@case("mc-scheduler-bad-url", 1, "only tcp://HOST:PORT")
def _(s, w): return _mc(w, "--terrain", "steep", "--runs", "1", "--scheduler", "udp://x:1"), []
@case("mc-scheduler-closed-port", 1, "cannot connect", 10.0)
def _(s, w):
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    return _mc(w, "--terrain", "steep", "--runs", "1", "--scheduler", f"tcp://127.0.0.1:{port}"), []


class _Garbage:
    """A TCP server that answers every connection with garbage (not Dask's protocol)."""

    def __init__(self, payload):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self.payload = payload
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        while True:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            if self.payload:
                with contextlib.suppress(OSError):
                    c.sendall(self.payload)
            time.sleep(0.5)
            c.close()


@case("mc-scheduler-answers-garbage", 1, "does not speak Dask's protocol", 10.0)
def _(s, w):
    srv = _Garbage(b"\xff" * 64)
    return _mc(w, "--terrain", "steep", "--runs", "1", "--scheduler", f"tcp://127.0.0.1:{srv.port}"), []

# ---- experiment and the top level
@case("experiment-runs-zero", 2, "--runs: must be >= 1")
def _(s, w): return ["experiment", "--out", w / "e", "--runs", "0"], []
@case("experiment-strategy-unknown", 2, "unknown strategy 'x'")
def _(s, w): return ["experiment", "--out", w / "e", "--strategy", "x"], []
@case("experiment-out-is-a-file", 1, "--out must be a directory")
def _(s, w): return ["experiment", "--out", _file(w, "f.txt", "x"), "--runs", "1"], []
@case("no-command", 2, "the following arguments are required: command")
def _(s, w): return [], []
@case("unknown-command", 2, "invalid choice: 'frobnicate'")
def _(s, w): return ["frobnicate"], []


# ---- regressions found by trying the tool as a stranger would
@case("depth-scale-on-points", 2, "--depth-scale applies to depth images")
def _(s, w): return _des(s / "cloud.npy", w, "--depth-scale", "0.001"), []
@case("ground-threshold-on-dem", 2, "--ground-threshold applies to point clouds")
def _(s, w): return _des(s / "dem.tif", w, "--ground-threshold", "0.05"), [s / "dem.tif"]
@case("tif-two-bands", 1, "has 2 bands")
def _(s, w):
    from rasterio.transform import from_origin
    p = w / "in" / "two.tif"; p.parent.mkdir(exist_ok=True)
    import rasterio
    with rasterio.open(p, "w", driver="GTiff", height=20, width=20, count=2, dtype="float32", crs="EPSG:32615",
                       transform=from_origin(0, 20, 1, 1)) as dst:
        dst.write(np.zeros((2, 20, 20), np.float32))
    return _des(p, w), []
@case("tif-band-out-of-range", 1, "--band 3 out of range")
def _(s, w): return _des(s / "dem.tif", w, "--band", "3"), [s / "dem.tif"]
@case("tif-crs-but-no-geotransform", 1, "looks like a depth image")
def _(s, w): return _des(_tif(w, "c.tif", np.full((40, 40), 1200, np.uint16), crs="EPSG:32615"), w), []
@case("laz-level-estimate", 1, "is georeferenced", 30.0)
def _(s, w): return _des(AUTZEN, w, "--gsd", "2", "--level", "estimate"), [AUTZEN]
@case("laz-crs-conflict", 1, "conflicts with the file's CRS", 30.0)
def _(s, w): return _des(AUTZEN, w, "--gsd", "2", "--crs", "EPSG:32610"), [AUTZEN]
@case("tif-crs-conflict", 1, "conflicts with the file's CRS")
def _(s, w): return _des(s / "dem.tif", w, "--crs", "EPSG:2992"), [s / "dem.tif"]
@case("npy-four-columns", 1, "keep only the x, y, z columns")
def _(s, w): return _des(_file(w, "xyzi.npy", np.zeros((500, 4))), w), []
@case("ply-more-lines-than-declared", 1, "more lines follow them")
def _(s, w): return _des(_file(w, "more.ply", _ply(2, b"1 2 3\n4 5 6\n7 8 9\n", "ascii")), w), []
@case("ply-binary-wrong-byte-order", 1, "implausible")
def _(s, w):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 30, 500), rng.uniform(0, 30, 500), rng.normal(0, 0.01, 500)])
    return _des(_file(w, "be.ply", _ply(500, pts.astype(">f4").tobytes())), w), []
@case("csv-duplicate-column", 1, "column 'z' more than once")
def _(s, w): return _des(_file(w, "dup.csv", "x,y,z,z\n1,2,3,4\n"), w), []
@case("pcd-points-behind-the-camera", 1, "lie at or behind the camera")
def _(s, w):
    p = w / "in" / "behind.pcd"; p.parent.mkdir(exist_ok=True)
    rng = np.random.default_rng(0)
    _pcd(p, np.column_stack([rng.uniform(-1, 1, 500), rng.uniform(-1, 1, 500), -1.2 + rng.normal(0, 0.01, 500)]))
    return _des(p, w), []
@case("png-8-bit", 1, "an 8-bit image is not a depth image")
def _(s, w):
    from PIL import Image
    p = w / "in" / "e.png"; p.parent.mkdir(exist_ok=True)
    Image.fromarray(np.full((24, 32), 120, np.uint8)).save(p)
    return _des(p, w, "--intrinsics", s / "k.json"), []
@case("bag-time-outside-the-bag", 1, "is outside the bag's messages")
def _(s, w): return _des(s / "bag", w, "--time-ns", "10000000000000000000"), []
@case("npy-max-points", 1, "3,000 points exceed the limit of 100")
def _(s, w): return _des(s / "cloud.npy", w, "--max-points", "100"), []
@case("gsd-subnormal", 1, "the limit is 25,000,000 cells", 5.0)
def _(s, w): return _des(s / "cloud.npy", w, "--gsd", "5e-324"), []
@case("footprint-1e300-gsd-1e-300", 1, "the limit is 25,000,000 cells", 5.0)
def _(s, w): return _des(s / "cloud.npy", w, "--footprint", "1e300", "--gsd", "1e-300"), []
@case("refine-steps-1e9", 2, "--refine-steps: must be <= 100")
def _(s, w): return _des(s / "cloud.npy", w, "--refine-steps", "1000000000"), []
@case("depth-scale-1e300", 2, "--depth-scale: must be <= 1")
def _(s, w): return _des(s / "depth.png", w, "--intrinsics", s / "k.json", "--depth-scale", "1e300"), []
@case("fx-1e-300", 2, "--fx: must be >= 1")
def _(s, w): return _des(s / "depth.png", w, "--fx", "1e-300", "--fy", "60", "--cx", "1", "--cy", "1"), []
@case("pose-1e308", 2, "position within +-1e+07 m")
def _(s, w): return _des(s / "floor.pcd", w, "--pose", "0,0,1e308,0,0,0"), []
@case("point-at-1e300", 1, "implausible")
def _(s, w):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 30, 300), rng.uniform(0, 30, 300), np.zeros(300)])
    pts[7] = [1e300, 0, 0]
    return _des(_file(w, "far.npy", pts), w), []
@case("dem-undeclared-nodata", 1, "cells hold -3.4e+38, a common nodata fill value")
def _(s, w):
    from rasterio.transform import from_origin
    z = np.zeros((30, 30), np.float32)
    z[:5] = -3.4e38
    return _des(_tif(w, "nd.tif", z, crs="EPSG:32615", transform=from_origin(0, 30, 1, 1)), w), []
@case("out-holds-foreign-files", 1, "holds files that are not part of its lunarhda result")
def _(s, w):
    out = w / "in" / "res"
    assert main(["designate", str(s / "cloud.npy"), "--out", str(out), "--no-figures"]) == 0
    (out / "notes.txt").write_text("mine")
    return ["designate", s / "cloud.npy", "--out", out, "--no-figures"], []
@case("out-holds-a-linked-input", 1, "overlaps the input")
def _(s, w):
    out = w / "in" / "res"
    assert main(["designate", str(s / "cloud.npy"), "--out", str(out), "--no-figures"]) == 0
    link = out / "cloud_link.npy"
    os.symlink(s / "cloud.npy", link)
    return ["designate", link, "--out", out, "--no-figures"], []
@case("out-through-a-file", 1, "is a file, not a directory", 5.0)
def _(s, w): return ["designate", s / "cloud.npy", "--out", _file(w, "afile", "x") / "sub", "--no-figures"], []
@case("out-empty-string", 1, "--out must name a directory, got ''")
def _(s, w): return ["designate", s / "cloud.npy", "--out", "", "--no-figures"], []
@case("mc-out-empty-string", 2, "--out must name a directory, got ''")
def _(s, w): return ["montecarlo", "--out", "", "--terrain", "steep", "--runs", "1", "--workers", "0"], []
@case("mc-all-nan-dem", 1, "the DEM has no finite elevation")
def _(s, w):
    from rasterio.transform import from_origin
    return _mc(w, "--terrain", _tif(w, "nan.tif", np.full((60, 60), np.nan, np.float32), crs="EPSG:32615",
                                     transform=from_origin(0, 60, 1, 1)), "--safe-zone", "20,20,40,40",
               "--runs", "1", "--workers", "0"), []
@case("mc-position-sigma-1e9", 1, "reaches far beyond the DEM")
def _(s, w): return _mc(w, "--terrain", "steep", "--runs", "1", "--workers", "0", "--position-sigma", "1e9"), []
@case("mc-sensor-below-terrain", 1, "is below the terrain's highest point")
def _(s, w):
    from rasterio.transform import from_origin
    z = np.zeros((100, 100), np.float32)
    z[50, 50] = 900.0
    return _mc(w, "--terrain", _tif(w, "spike.tif", z, crs="EPSG:32615", transform=from_origin(0, 100, 1, 1)),
               "--safe-zone", "20,20,40,40", "--runs", "1", "--workers", "0"), []
@case("mc-npy-terrain", 1, "montecarlo takes GeoTIFF DEMs")
def _(s, w): return _mc(w, "--terrain", _file(w, "t.npy", np.zeros((50, 50))), "--safe-zone", "1,1,2,2"), []
@case("scan-points-file", 1, "scan needs a DEM")
def _(s, w): return ["scan", AUTZEN, "--out", w / "p.npy"], [AUTZEN]
@case("scan-out-is-a-directory", 1, "is a directory")
def _(s, w):
    (w / "d.npy").mkdir()
    return ["scan", s / "dem.tif", "--out", w / "d.npy"], []


@pytest.mark.parametrize("build,code,fragment,seconds", CASES)
def test_bad_input(build, code, fragment, seconds, samples, tmp_path):
    argv, inputs = build(samples, tmp_path)
    in_dir = tmp_path / "in"
    inputs = list(inputs) + ([in_dir / n for n in os.listdir(in_dir)] if in_dir.is_dir() else [])
    inputs += [samples / n for n in os.listdir(samples)]
    check(argv, code, fragment, work=tmp_path, inputs=inputs, seconds=seconds)


def test_corpus_size():
    assert len(CASES) >= 80


# --------------------------------------------------------------------------- exit codes and outputs

def test_no_safe_site_exits_3(tmp_path, samples):
    # a 20 deg plane: every cell is a slant, the answer is "nowhere" and the exit code says so
    x, y = np.meshgrid(np.arange(0, 30, 0.5), np.arange(0, 30, 0.5))
    pts = np.column_stack([x.ravel(), y.ravel(), np.tan(np.deg2rad(20)) * x.ravel()])
    p = tmp_path / "steep.npy"
    np.save(p, pts)
    rc, out, err = _run(["designate", p, "--out", tmp_path / "o", "--no-figures", "--json"])
    assert rc == 3 and all(line.startswith(("lunarhda: warning: ", "lunarhda: note: ")) for line in err.splitlines())
    rec = json.loads(out)
    assert rec["status"] == "no_safe_site" and rec["target"] is None
    assert json.loads((tmp_path / "o" / "result.json").read_text())["status"] == "no_safe_site"


def test_json_stdout_is_result_json(tmp_path, samples):
    rc, out, err = _run(["designate", samples / "cloud.npy", "--out", tmp_path / "o", "--no-figures", "--json"])
    assert rc == 0
    assert json.loads(out) == json.loads((tmp_path / "o" / "result.json").read_text())


def test_second_run_replaces_the_result_set_whole(tmp_path, samples):
    out = tmp_path / "o"
    assert _run(["designate", samples / "cloud.npy", "--out", out])[0] == 0
    assert (out / "cost.png").exists()
    assert _run(["designate", samples / "cloud.npy", "--out", out, "--no-figures"])[0] == 0
    rec = json.loads((out / "result.json").read_text())
    assert not (out / "cost.png").exists(), "a PNG of the first run survived the second"
    assert sorted(os.listdir(out)) == sorted(rec["files"] + [".lunarhda"])
    assert sorted(os.listdir(tmp_path)) == ["o"]          # no stage or lock left beside it


def test_failed_commit_leaves_the_old_result_and_no_stage(tmp_path, samples, monkeypatch):
    out = tmp_path / "o"
    assert _run(["designate", samples / "cloud.npy", "--out", out, "--no-figures"])[0] == 0
    before = _tree(out)
    from lunarhda.io import writers

    def boom(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(writers, "_exchange", boom)
    monkeypatch.setattr(writers.os, "rename", boom)
    rc, _, err = _run(["designate", samples / "cloud.npy", "--out", out, "--no-figures", "--seed", "3"])
    assert rc == 1 and "No space left on device" in err and len(err.strip().splitlines()) == 1
    assert _tree(out) == before
    assert sorted(os.listdir(tmp_path)) == ["o"]


def test_concurrent_run_on_the_same_out_is_refused(tmp_path, samples):
    import fcntl
    out = tmp_path / "o"
    lock = tmp_path / ".o.lunarhda-lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)      # another run holds --out
    try:
        check(["designate", samples / "cloud.npy", "--out", out, "--no-figures"], 1,
              "another lunarhda run is writing --out", work=tmp_path,
              inputs=[samples / "cloud.npy"])
    finally:
        os.close(fd)
    assert not out.exists()


def test_footprint_under_three_cells_warns(tmp_path, samples, capsys):
    rc, out, err = _run(["designate", samples / "cloud.npy", "--out", tmp_path / "o", "--no-figures",
                         "--gsd", "2.0"])
    assert rc in (0, 3)
    assert "warning: the 5 m footprint spans only 2.5 cells at 2 m" in err
    rec = json.loads((tmp_path / "o" / "result.json").read_text())
    assert any("spans only 2.5 cells" in w for w in rec["warnings"])
