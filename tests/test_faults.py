"""Faults around the output directories (issue 26): a DTM changed under ``map --resume``,
two runs on one ``--out``, SIGTERM, a full disk, an ``--out`` that cannot be written.

Each refusal keeps the contract of ``test_contract.check``: its exit code, one stderr line
naming the problem, the value and the fix, no traceback, nothing written in or beside
``--out``; a stopped run leaves nothing that looks finished and stays resumable where a
command promises ``--resume``.
"""
import errno
import fcntl
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from test_contract import _run, check, samples  # noqa: F401  (samples: a fixture)
from test_signals import _wait_for_line

from lunarhda.io import writers

EXE = os.path.join(os.path.dirname(sys.executable), "lunarhda")
SRC = os.path.join(os.path.dirname(__file__), "..", "src")
# a Moon DTM (synthdtm): its sites as GeoPackage, no RFC 7946 GeoJSON (issue 24)
MAP_FINALS = ("sites.csv", "sites.gpkg", "quicklook.png", "regionmap.json", "cost_integrated.tif")


@pytest.fixture(scope="module")
def dtm(tmp_path_factory):
    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    p = tmp_path_factory.mktemp("dtm") / "dtm.tif"
    write_synthetic_dtm(str(p), SyntheticDtmConfig(shape=(128, 128), seed=1))
    return p


def _map(dtm, out, *opts):
    return ["map", dtm, "--out", out, "--workers", "0", "--tile", "64", "--sites", "2", "--no-progress", *opts]


def _finals(out):
    return sorted(n for n in MAP_FINALS if (out / n).exists())


# ------------------------------------------------------------------ map --resume identity

def test_resume_refuses_a_dtm_rewritten_in_place_with_the_same_size_and_mtime(dtm, tmp_path):
    src = tmp_path / "in" / "dtm.tif"
    src.parent.mkdir()
    src.write_bytes(dtm.read_bytes())
    out = tmp_path / "out"
    assert _run(_map(src, out))[0] in (0, 3)
    st = os.stat(src)
    data = bytearray(src.read_bytes())
    data[-200:-100] = bytes(100)         # other heights, same header, same size
    src.write_bytes(bytes(data))
    os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert os.stat(src).st_size == st.st_size and os.stat(src).st_mtime_ns == st.st_mtime_ns
    line = check(_map(src, out, "--resume"), 1, "changed in place since the map was started", work=tmp_path,
                 inputs=[src])
    assert "sha256" in line and "another --out" in line and str(src) in line


def test_resume_of_the_same_content_is_accepted_whatever_its_time_stamp(dtm, tmp_path):
    out = tmp_path / "out"
    src = tmp_path / "dtm.tif"
    src.write_bytes(dtm.read_bytes())
    assert _run(_map(src, out))[0] in (0, 3)
    os.utime(src, ns=(0, 10 ** 18))      # touched, not changed
    rc, stdout, err = _run(_map(src, out, "--resume"))
    assert rc in (0, 3) and err == "", err


# ------------------------------------------------------------------ one run at a time

@pytest.fixture
def held_lock(tmp_path):
    """Another run holds ``tmp_path / 'out'``."""
    fd = os.open(tmp_path / ".out.lunarhda-lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    yield
    os.close(fd)


@pytest.mark.parametrize("resume", [False, True])
def test_a_second_map_on_a_locked_out_is_one_line_and_touches_nothing(dtm, tmp_path, resume):
    out = tmp_path / "out"
    if resume:
        assert _run(_map(dtm, out))[0] in (0, 3)
    fd = os.open(tmp_path / ".out.lunarhda-lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        check(_map(dtm, out, *(["--resume"] if resume else [])), 1, "another lunarhda run is writing --out",
              work=tmp_path, inputs=[dtm])
    finally:
        os.close(fd)
    assert out.exists() == resume


def test_a_second_campaign_on_a_locked_out_is_refused(tmp_path, held_lock):
    check(["montecarlo", "--terrain", "steep", "--runs", "1", "--workers", "0", "--out", tmp_path / "out",
           "--no-progress"], 1, "another lunarhda run is writing --out", work=tmp_path)


def test_the_lock_is_released_and_removed_after_a_map(dtm, tmp_path):
    out = tmp_path / "a" / "out"
    assert _run(_map(dtm, out))[0] in (0, 3)
    assert sorted(os.listdir(tmp_path / "a")) == ["out"]
    assert sorted(os.listdir(out)) == sorted(n for n in os.listdir(out) if not n.startswith("."))
    assert "parts" not in os.listdir(out)


# ------------------------------------------------------------------ a full disk

def _fail_replace(monkeypatch, when, exc=None):
    """``os.replace`` of the atomic writer raises ENOSPC (or ``exc``) for the first target
    ``when(name)`` accepts: the write of that file failed for want of space."""
    real = os.replace
    hit = []

    def replace(src, dst, *a, **k):
        if os.path.basename(str(src)).startswith(".tmp-") and not hit and when(os.path.basename(str(dst))):
            hit.append(dst)
            raise exc if exc is not None else OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst, *a, **k)
    monkeypatch.setattr(writers.os, "replace", replace)
    return hit


def _one_disk_line(err, path_part):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, lines
    assert lines[0].startswith("lunarhda: error: no space left on the disk while writing "), lines[0]
    assert path_part in lines[0] and " free there)" in lines[0] and "choose another --out" in lines[0]
    return lines[0]


@pytest.mark.parametrize("nth", [1, 4])
def test_designate_on_a_full_disk(tmp_path, samples, monkeypatch, nth):  # noqa: F811
    seen = []
    hit = _fail_replace(monkeypatch, lambda name: seen.append(name) or len(seen) == nth)
    rc, out, err = _run(["designate", samples / "cloud.npy", "--out", tmp_path / "o", "--no-figures"])
    assert rc == 1 and hit
    _one_disk_line(err, os.path.basename(str(hit[0])))
    assert os.listdir(tmp_path) == []    # no stage, no lock, no result


def test_designate_on_a_full_disk_in_gdal(tmp_path, samples, monkeypatch):  # noqa: F811
    # GDAL says only "Write failed. See previous exception" (and libtiff prints its own
    # lines): with the disk found full, that is the full disk, in one line
    import shutil

    import rasterio.errors

    usage = shutil.disk_usage(tmp_path)
    calls = []   # the first call is the stage's up-front check: the disk fills after it
    monkeypatch.setattr(writers.shutil, "disk_usage",
                        lambda p: usage._replace(free=0) if calls.append(p) or len(calls) > 1 else usage)
    hit = _fail_replace(monkeypatch, lambda name: name.endswith(".tif"),
                        rasterio.errors.RasterioIOError("Write failed. See previous exception for details."))
    rc, out, err = _run(["designate", samples / "cloud.npy", "--out", tmp_path / "o", "--no-figures"])
    assert rc == 1 and hit
    assert "(0 bytes free there)" in _one_disk_line(err, ".tif")
    assert os.listdir(tmp_path) == []


def test_designate_on_a_disk_too_small_is_refused_before_any_file(tmp_path, samples, monkeypatch):  # noqa: F811
    # a result set that cannot fit is refused when the stage is made: no libtiff lines
    import shutil

    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(writers.shutil, "disk_usage", lambda p: usage._replace(free=100_000))
    line = check(["designate", samples / "cloud.npy", "--out", tmp_path / "o", "--no-figures"], 1,
                 "not enough space to write --out", work=tmp_path)
    assert "the result set needs about 1.1 MB, 100.0 kB free in" in line


def test_scan_on_a_full_disk(tmp_path, samples, monkeypatch):  # noqa: F811
    hit = _fail_replace(monkeypatch, lambda name: name == "pts.npy")
    rc, out, err = _run(["scan", samples / "dem.tif", "--out", tmp_path / "pts.npy", "--samples", "40",
                         "--altitude", "20"])
    assert rc == 1 and hit
    _one_disk_line(err, "pts.npy")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("victim", ["quicklook.png", "slope_deg.tif", "regionmap.json"])
def test_map_on_a_full_disk_leaves_nothing_final_and_resumes(dtm, tmp_path, monkeypatch, victim):
    out = tmp_path / "out"
    hit = _fail_replace(monkeypatch, lambda name: name == victim)
    rc, stdout, err = _run(_map(dtm, out))
    assert rc == 1 and hit
    line = _one_disk_line(err, victim)
    assert "rerun the same command with --resume" in line
    assert _finals(out) == [] and [n for n in os.listdir(out) if n != "parts"] == []
    assert sorted(os.listdir(tmp_path)) == ["out"]          # no lock left
    monkeypatch.undo()
    rc, stdout, err = _run(_map(dtm, out, "--resume"))
    assert rc in (0, 3), err
    assert _finals(out) == sorted(MAP_FINALS) and not (out / "parts").exists()


def test_montecarlo_on_a_full_disk_keeps_its_finished_runs(tmp_path, monkeypatch):
    out = tmp_path / "mc"
    hit = _fail_replace(monkeypatch, lambda name: name == "summary.json")
    argv = ["montecarlo", "--terrain", "steep", "--runs", "1", "--workers", "0", "--out", out, "--no-progress"]
    rc, stdout, err = _run(argv)
    assert rc == 1 and hit
    _one_disk_line(err, "summary.json")
    monkeypatch.undo()
    assert _run(argv + ["--resume"])[0] == 0
    assert (out / "summary.json").exists() and (out / "report.md").exists()


# ------------------------------------------------------------------ an --out nobody can write

@pytest.fixture
def read_only(tmp_path, monkeypatch):
    """A directory that cannot be written: by permission where we are not root, else (root
    writes anywhere but on a read-only filesystem) as ``os.access`` finds a read-only mount."""
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() != 0:
        ro.chmod(0o555)
        yield ro
        ro.chmod(0o755)
        return
    real = os.access

    def access(path, mode, *a, **k):
        if mode & os.W_OK and os.path.abspath(os.fspath(path)) == str(ro):
            return False
        return real(path, mode, *a, **k)
    monkeypatch.setattr(os, "access", access)
    yield ro


def _ro_cases(ro, samples, dtm):  # noqa: F811
    return {
        "designate": ["designate", samples / "cloud.npy", "--out", ro / "o", "--no-figures"],
        "scan": ["scan", samples / "dem.tif", "--out", ro / "p.npy"],
        "map": _map(dtm, ro / "o"),
        "map-below": _map(dtm, ro / "a" / "b" / "o"),
        "montecarlo": ["montecarlo", "--terrain", "steep", "--runs", "1", "--workers", "0", "--out", ro / "o"],
        "descent": ["descent", "--terrain", "steep", "--out", ro / "o", "--no-figures"],
        "demo": ["demo", "--out", ro / "o", "--no-figures"],
    }


@pytest.mark.parametrize("command", ["designate", "scan", "map", "map-below", "montecarlo", "descent", "demo"])
def test_an_out_that_cannot_be_written_is_refused_before_the_work(read_only, samples, dtm, command):  # noqa: F811
    argv = _ro_cases(read_only, samples, dtm)[command]
    line = check(argv, 1, "cannot write in", work=read_only.parent, seconds=10.0)
    assert str(read_only) in line and "choose a writable directory" in line


def test_an_existing_map_out_that_cannot_be_written_is_refused(dtm, tmp_path, monkeypatch):
    out = tmp_path / "out"
    assert _run(_map(dtm, out))[0] in (0, 3)
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, m, *a, **k: False if m & os.W_OK and
                        os.path.abspath(os.fspath(p)) == str(out) else real(p, m, *a, **k))
    check(_map(dtm, out, "--resume"), 1, f"cannot write in {out}", work=tmp_path)


# ------------------------------------------------------------------ SIGTERM

def _env():
    return dict(os.environ, PYTHONPATH=os.path.abspath(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _start(argv):
    return subprocess.Popen([sys.executable, "-m", "lunarhda.cli", *map(str, argv)], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _terminate(proc) -> list[str]:
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    rest = proc.stderr.read()
    assert proc.returncode == 143, (proc.returncode, rest)
    assert "Traceback" not in rest and "error" not in rest, rest
    return rest.strip().splitlines()


@pytest.mark.serial
def test_sigterm_during_designate_is_one_line_and_leaves_nothing(tmp_path):
    from lunarhda.io import write_geotiff
    from lunarhda.terrain import Dem

    rng = np.random.default_rng(0)
    write_geotiff(str(tmp_path / "dem.tif"), Dem(rng.normal(0, 0.02, (600, 600)), 0.1))
    proc = _start(["designate", tmp_path / "dem.tif", "--out", tmp_path / "out", "--no-figures", "--method", "exact"])
    _wait_for_line(proc, "fitting smooth planes")
    assert _terminate(proc) == ["lunarhda: terminated (SIGTERM)"]
    assert sorted(os.listdir(tmp_path)) == ["dem.tif"]


@pytest.mark.serial
def test_sigterm_during_scan_leaves_no_points_file(tmp_path, samples):  # noqa: F811
    proc = _start(["scan", samples / "dem.tif", "--out", tmp_path / "p.npy", "--samples", "1500",
                   "--altitude", "20"])
    _wait_for_line(proc, "tracing")
    assert _terminate(proc) == ["lunarhda: terminated (SIGTERM)"]
    assert os.listdir(tmp_path) == []


@pytest.mark.serial
def test_sigterm_during_a_campaign_keeps_its_runs_for_resume(tmp_path):
    out = tmp_path / "mc"
    argv = ["montecarlo", "--terrain", "steep", "--runs", "40", "--out", out, "--workers", "0"]
    proc = _start(argv)
    _wait_for_line(proc, "runs")
    time.sleep(0.3)
    lines = _terminate(proc)
    assert lines[-1].startswith("lunarhda: terminated (SIGTERM)")
    parts = [n for n in os.listdir(out / "parts") if not n.startswith(".")] if (out / "parts").exists() else []
    assert all(n.endswith(".parquet") for n in parts)
    assert not (out / "summary.json").exists()
    assert not (tmp_path / ".mc.lunarhda-lock").exists()


@pytest.mark.serial
def test_sigterm_during_map_keeps_the_tiles_and_resumes(tmp_path):
    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    dtm = tmp_path / "dtm.tif"
    write_synthetic_dtm(str(dtm), SyntheticDtmConfig(shape=(512, 512), seed=1))
    out = tmp_path / "map"
    argv = ["map", dtm, "--out", out, "--workers", "0", "--tile", "64"]
    proc = _start(argv)
    _wait_for_line(proc, "lunarhda map planes")
    lines = _terminate(proc)
    assert lines[-1] == (f"lunarhda: terminated (SIGTERM); finished tiles are kept in {out / 'parts'}: "
                         "rerun the same command with --resume"), lines
    assert _finals(out) == [] and not (tmp_path / ".map.lunarhda-lock").exists()
    r = subprocess.run([sys.executable, "-m", "lunarhda.cli", *map(str, argv), "--resume", "--no-progress"],
                       env=_env(), capture_output=True, text=True)
    assert r.returncode in (0, 3) and "reused" in r.stdout, r.stderr
    assert _finals(out) == sorted(MAP_FINALS)
