"""Readers and writers against files of known content."""
import json
import os
import time

import numpy as np
import pytest

from lunarhda.io import InputError, OutputDir, read_dem, read_points, write_geotiff, write_json
from lunarhda.terrain import Dem

PTS = np.array([[0.0, 1.0, 2.0], [3.5, -4.0, 5.25], [1e3, 2e3, -3.0]])


def test_csv_with_and_without_header(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("id,z,x,y\n1,2.0,0.0,1.0\n2,5.25,3.5,-4.0\n3,-3,1000,2000\n")
    np.testing.assert_allclose(read_points(p).points, PTS)
    q = tmp_path / "b.csv"
    np.savetxt(q, PTS, delimiter=",")
    np.testing.assert_allclose(read_points(q).points, PTS)


def _ply_header(fmt, n, extra=""):
    return (f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {n}\n"
            f"property float x\nproperty float y\nproperty double z\nproperty uchar red\n{extra}end_header\n")


def test_ply_ascii_and_binary(tmp_path):
    a = tmp_path / "a.ply"
    a.write_text(_ply_header("ascii", 3) + "".join(f"{x} {y} {z} 7\n" for x, y, z in PTS))
    np.testing.assert_allclose(read_points(a).points, PTS)
    for fmt, end in (("binary_little_endian", "<"), ("binary_big_endian", ">")):
        dt = np.dtype([("x", end + "f4"), ("y", end + "f4"), ("z", end + "f8"), ("red", "u1")])
        rec = np.zeros(3, dt)
        rec["x"], rec["y"], rec["z"] = PTS.T
        b = tmp_path / f"{fmt}.ply"
        b.write_bytes(_ply_header(fmt, 3).encode() + rec.tobytes())
        np.testing.assert_allclose(read_points(b).points, PTS)


def test_truncated_binary_ply(tmp_path):
    b = tmp_path / "t.ply"
    b.write_bytes(_ply_header("binary_little_endian", 10).encode() + b"\0" * 30)
    with pytest.raises(InputError, match=r"declares 10 PLY vertices \(170 bytes\) but the file holds 30 bytes"):
        read_points(b)


def test_npy_points_drop_non_finite_rows(tmp_path):
    p = tmp_path / "p.npy"
    arr = np.vstack([PTS, [[np.nan, 0, 0], [0, np.inf, 0]]])
    np.save(p, arr)
    pc = read_points(p)
    assert pc.n_dropped == 2
    np.testing.assert_allclose(pc.points, PTS)


@pytest.mark.parametrize("name,content,msg", [
    ("x.las", b"", "not a LAS/LAZ file"),
    ("x.xyz", b"1 2 3\n", "unknown input format '.xyz'"),
    ("bad.npy", b"not numpy", "not a readable .npy"),
    ("e.csv", b"", "empty CSV"),
    ("h.csv", b"a,b,c\n1,2,3\n", "needs columns x, y, z"),
    ("n.ply", b"plx\n", "not a PLY file"),
])
def test_bad_point_files(tmp_path, name, content, msg):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError, match=msg):
        read_points(p)


def test_missing_file():
    with pytest.raises(InputError, match="file not found"):
        read_points("/nonexistent/points.npy")


def test_geotiff_round_trip_keeps_orientation_and_nodata(tmp_path):
    z = np.arange(12.0).reshape(3, 4)
    z[1, 2] = np.nan
    dem = Dem(z, 2.0, (100.0, 200.0), "EPSG:32615")
    p = str(tmp_path / "d.tif")
    write_geotiff(p, dem)
    back = read_dem(p)
    np.testing.assert_allclose(back.z_m, z, equal_nan=True)
    assert back.cell_size_m == 2.0 and back.origin_m == pytest.approx((100.0, 200.0))
    assert "32615" in back.crs or "UTM zone 15N" in back.crs
    import rasterio
    with rasterio.open(p) as src:           # north-up on disk: first stored row is the max y
        assert src.read(1)[0, 0] == z[-1, 0]
        assert src.bounds.left == pytest.approx(99.0) and src.bounds.top == pytest.approx(205.0)


def test_real_lidar_dem_reads_with_georeference():
    path = os.path.join(os.path.dirname(__file__), "..", "data", "earth", "lidar_dem_1m.tif")
    dem = read_dem(path)
    assert dem.shape == (400, 400) and dem.cell_size_m == pytest.approx(1.0)
    assert 379.0 < np.nanmin(dem.z_m) and np.nanmax(dem.z_m) < 411.0
    assert dem.crs is not None and "15N" in dem.crs


def test_npy_dem_needs_cell_size(tmp_path):
    p = tmp_path / "z.npy"
    np.save(p, np.zeros((4, 4)))
    with pytest.raises(InputError, match="needs a cell size"):
        read_dem(p)
    assert read_dem(p, 0.5).cell_size_m == 0.5
    np.save(p, np.zeros(4))
    with pytest.raises(InputError, match="2-D array"):
        read_dem(p, 0.5)


def test_output_dir_is_all_or_nothing(tmp_path):
    out = tmp_path / "res"
    with pytest.raises(RuntimeError):
        with OutputDir(out) as st:
            write_json(st.file("a.json"), {"a": 1})
            raise RuntimeError("boom")
    assert not out.exists()
    assert os.listdir(tmp_path) == []
    with OutputDir(out) as st:
        write_json(st.file("a.json"), {"a": 1})
    assert json.loads((out / "a.json").read_text()) == {"a": 1}


def test_flush_behind_hands_the_file_to_the_disk_and_leaves_it_intact(tmp_path, monkeypatch):
    """``flush_behind`` advises DONTNEED on the very file being written, while it is being
    written and once at the end, changes none of its bytes and leaves no thread or fd."""
    import threading

    from lunarhda.io import flush_behind

    path = tmp_path / "big.bin"
    path.write_bytes(b"")
    ino = os.stat(path).st_ino
    calls = []
    real = os.posix_fadvise

    def spy(fd, offset, length, advice):
        calls.append((os.fstat(fd).st_ino, offset, length, advice))
        return real(fd, offset, length, advice)

    monkeypatch.setattr(os, "posix_fadvise", spy)
    data = np.random.default_rng(3).integers(0, 255, 8 << 20, dtype=np.uint8).tobytes()
    fds = len(os.listdir("/proc/self/fd"))
    with flush_behind(path, every_s=0.01), open(path, "ab") as fh:
        for k in range(0, len(data), 1 << 20):
            fh.write(data[k:k + (1 << 20)])
            fh.flush()
            time.sleep(0.02)
    assert path.read_bytes() == data
    assert len(calls) >= 2                                  # periodic calls and the final one
    assert set(calls) == {(ino, 0, 0, os.POSIX_FADV_DONTNEED)}
    assert not [t for t in threading.enumerate() if t.name == "lunarhda-flush-behind"]
    assert len(os.listdir("/proc/self/fd")) == fds
    # an error inside still stops the thread and closes the fd; the error is not hidden
    with pytest.raises(RuntimeError, match="boom"):
        with flush_behind(path, every_s=0.01):
            raise RuntimeError("boom")
    assert not [t for t in threading.enumerate() if t.name == "lunarhda-flush-behind"]
    assert len(os.listdir("/proc/self/fd")) == fds
    # a platform without posix_fadvise: a plain context, the file untouched
    monkeypatch.delattr(os, "posix_fadvise")
    with flush_behind(path):
        pass
    assert path.read_bytes() == data
