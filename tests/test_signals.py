"""The command line as a process: Ctrl-C, a closed stdout, exit codes.

Ctrl-C (SIGINT) must stop any command within about a second with one line and exit code
130, leaving no partial output; ``| head`` must not turn a success into a failure.
"""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lunarhda.io import write_geotiff
from lunarhda.terrain import Dem

# these tests time a process (Ctrl-C must stop it within 2 s): make test runs them alone
pytestmark = pytest.mark.serial

EXE = os.path.join(os.path.dirname(sys.executable), "lunarhda")

# a suite started in the background by a non-interactive shell (``cmd &``, ``nohup``) inherits
# SIGINT ignored, and so would every command it starts (an ignored signal stays ignored across
# exec): catch it here, so that the commands start with the default that a terminal gives them
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _wait_for_line(proc, needle: str, timeout: float = 120.0) -> str:
    t0 = time.monotonic()
    seen = []
    while time.monotonic() - t0 < timeout:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if needle in line:
            return "".join(seen)
    proc.kill()
    raise AssertionError(f"never saw {needle!r}; stderr so far: {''.join(seen)!r}")


def _interrupt(proc) -> float:
    """SIGINT, then the seconds until the process exits (not until its pipes close)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=30)
    return time.monotonic() - t0


def _leftovers(parent, name):
    return [n for n in os.listdir(parent) if n.startswith(f".{name}.") or n == name]


def test_sigint_during_the_plane_fit(tmp_path):
    # exact LMedS on 600 x 600 cells with a 51 x 51 window: many seconds of numba kernel
    rng = np.random.default_rng(0)
    dem = tmp_path / "dem.tif"
    write_geotiff(str(dem), Dem(rng.normal(0, 0.02, (600, 600)), 0.1))
    proc = subprocess.Popen([EXE, "designate", str(dem), "--out", str(tmp_path / "out"), "--no-figures",
                             "--method", "exact"],          # (--method auto would take the fast fit here)
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    before = _wait_for_line(proc, "fitting smooth planes")
    time.sleep(0.5)                      # well inside the kernel
    dt = _interrupt(proc)
    rest = proc.stderr.read()
    assert proc.returncode == 130 and dt < 2.0, (proc.returncode, dt)
    assert rest.strip().splitlines() == ["lunarhda: interrupted"], rest
    assert "Traceback" not in before + rest
    assert _leftovers(tmp_path, "out") == []


def test_sigint_during_montecarlo_cluster_start_up(tmp_path):
    out = tmp_path / "mc"
    proc = subprocess.Popen([EXE, "montecarlo", "--terrain", "steep", "--runs", "4", "--out", str(out),
                             "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_line(proc, "starting 2 Dask workers")
    dt = _interrupt(proc)
    rest = proc.stderr.read()
    assert proc.returncode == 130 and dt < 2.0, (proc.returncode, dt)
    assert rest.strip().splitlines() == ["lunarhda: interrupted"], rest
    assert not out.exists()


def test_sigint_while_the_map_cluster_starts(tmp_path):
    # `lunarhda map` scans in this process while its LocalCluster starts in a thread:
    # Ctrl-C then kills the worker processes being started and exits at once
    import psutil

    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    dtm = tmp_path / "dtm.tif"
    write_synthetic_dtm(str(dtm), SyntheticDtmConfig(shape=(256, 256), seed=1))
    out = tmp_path / "map"
    proc = subprocess.Popen([EXE, "map", str(dtm), "--out", str(out), "--workers", "2", "--tile", "64"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_line(proc, "lunarhda map scan")
    t0 = time.monotonic()
    kids = []
    while not kids and time.monotonic() - t0 < 10.0:     # the first worker is being spawned
        kids = psutil.Process(proc.pid).children(recursive=True)
        time.sleep(0.05)
    assert kids
    dt = _interrupt(proc)
    rest = proc.stderr.read()
    assert proc.returncode == 130 and dt < 2.0, (proc.returncode, dt)
    assert rest.strip().splitlines()[-1].startswith("lunarhda: interrupted"), rest
    assert "Traceback" not in rest
    _, alive = psutil.wait_procs(kids, timeout=2.0)
    assert alive == []


def test_ctrl_c_at_a_terminal_during_the_map_planes_pass(tmp_path):
    # a terminal's Ctrl-C goes to the whole process group, workers included: they leave it
    # to the client (no traceback from each, no scheduler log of their loss), which kills
    # them and keeps the finished tiles for --resume
    import psutil

    from lunarhda.synthdtm import SyntheticDtmConfig, write_synthetic_dtm

    dtm = tmp_path / "dtm.tif"
    write_synthetic_dtm(str(dtm), SyntheticDtmConfig(shape=(1024, 1024), seed=1))
    out = tmp_path / "map"
    cmd = [EXE, "map", str(dtm), "--out", str(out), "--workers", "2", "--tile", "128"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    _wait_for_line(proc, "lunarhda map planes")
    kids = psutil.Process(proc.pid).children(recursive=True)
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=30)
    dt = time.monotonic() - t0
    rest = proc.stderr.read()
    assert proc.returncode == 130 and dt < 2.0, (proc.returncode, dt, rest)
    assert rest.strip().splitlines()[-1].startswith("lunarhda: interrupted; finished tiles"), rest
    assert "Traceback" not in rest and "ERROR" not in rest, rest
    _, alive = psutil.wait_procs(kids, timeout=2.0)
    assert alive == []
    r = subprocess.run(cmd + ["--resume", "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0 and "reused" in r.stdout, r.stderr


def _dense_cloud(rng):
    # a jittered 0.18 m lattice over 10 m: no gaps, and dense enough that the detection
    # limit (issue 14) has nothing to warn of, so that stderr stays empty
    g = np.arange(0.0, 10.0, 0.18)
    X, Y = np.meshgrid(g, g)
    n = X.size
    return np.column_stack([X.ravel() + rng.uniform(-0.05, 0.05, n), Y.ravel() + rng.uniform(-0.05, 0.05, n),
                            rng.normal(0, 0.01, n)])


def test_closed_stdout_is_not_an_error(tmp_path):
    rng = np.random.default_rng(0)
    pts = _dense_cloud(rng)
    np.save(tmp_path / "c.npy", pts)
    # like `lunarhda designate ... | head -c 0`: the reader is gone before we print
    # --z-unit m: the heights' unit declared, so that no note says it was assumed (issue 26)
    proc = subprocess.Popen([EXE, "designate", str(tmp_path / "c.npy"), "--out", str(tmp_path / "o"),
                             "--no-figures", "--json", "--z-unit", "m"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert proc.returncode == 0, err
    assert err == ""
    assert json.loads((tmp_path / "o" / "result.json").read_text())["status"] == "ok"


def test_no_stdout_at_all_is_not_an_error(tmp_path):
    rng = np.random.default_rng(0)
    np.save(tmp_path / "c.npy", _dense_cloud(rng))
    # like `lunarhda designate ... >&-`: the process starts with stdout closed
    r = subprocess.run(f"{EXE} designate {tmp_path / 'c.npy'} --out {tmp_path / 'o'} --no-figures --z-unit m >&-",
                       shell=True, capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_sigint_during_an_in_process_campaign(tmp_path):
    out = tmp_path / "mc"
    proc = subprocess.Popen([EXE, "montecarlo", "--terrain", "steep", "--runs", "40", "--out", str(out),
                             "--workers", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_line(proc, "runs")            # the progress bar: runs are being computed
    time.sleep(0.3)
    dt = _interrupt(proc)
    rest = proc.stderr.read()
    assert proc.returncode == 130 and dt < 2.0, (proc.returncode, dt, rest)
    lines = rest.strip().splitlines()
    assert lines[-1].startswith("lunarhda: interrupted") and "Traceback" not in rest and "error" not in rest
    # whatever finished is complete and resumable
    parts = [n for n in os.listdir(out / "parts") if not n.startswith(".")] if (out / "parts").exists() else []
    assert all(n.endswith(".parquet") for n in parts)


def _planted_failure(tmp_path, argv_expr: str) -> list[str]:
    """A command line that runs ``designate`` on a small cloud with the plane fit replaced by
    one that raises (an unexpected internal error); ``argv_expr`` builds ``sys.argv`` from
    the cloud (``sys.argv[1]``), the output (``sys.argv[2]``) and extra arguments."""
    code = ("import sys, lunarhda.pipeline as p\n"
            "def boom(*a, **k): raise ZeroDivisionError('planted')\n"
            "p.fit_planes = boom\n"
            "from lunarhda.cli import console_main\n"
            f"sys.argv = {argv_expr}\n"
            "console_main()\n")
    rng = np.random.default_rng(0)
    np.save(tmp_path / "c.npy", np.column_stack([rng.uniform(0, 30, 500), rng.uniform(0, 30, 500),
                                                 np.zeros(500)]))
    return [sys.executable, "-c", code, str(tmp_path / "c.npy"), str(tmp_path / "o")]


def test_internal_error_is_one_line_and_debug_shows_the_traceback(tmp_path):
    # an unexpected exception deep inside: one line pointing to --debug; --debug shows it
    base = _planted_failure(tmp_path, "['lunarhda', 'designate', sys.argv[1], '--out', sys.argv[2], "
                                      "'--no-figures'] + sys.argv[3:]")
    r = subprocess.run(base, capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "lunarhda: internal error: ZeroDivisionError: planted (run with --debug for the traceback)"]
    r = subprocess.run(base + ["--debug"], capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" in r.stderr and "ZeroDivisionError: planted" in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv,code", [(["--version"], 0), (["designate"], 2), (["designate", "x.npy", "--out", "o",
                                                                                   "--footprint", "-1"], 2)])
def test_exit_codes_of_the_console_script(tmp_path, argv, code):
    r = subprocess.run([EXE, *argv], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == code
    assert "Traceback" not in r.stderr
    if code:
        assert len(r.stderr.strip().splitlines()) == 1


def test_debug_before_the_subcommand_and_the_debug_variable_mean_what_they_say(tmp_path):
    # issue 26: `lunarhda --debug designate ...` was ignored and LUNARHDA_DEBUG=0 turned
    # tracebacks on; an unknown value of the variable is one line, exit 2, nothing written
    base = _planted_failure(tmp_path, "['lunarhda'] + sys.argv[3:] + ['designate', sys.argv[1], '--out', "
                                      "sys.argv[2], '--no-figures']")
    env = {k: v for k, v in os.environ.items() if k != "LUNARHDA_DEBUG"}
    r = subprocess.run(base + ["--debug"], capture_output=True, text=True, env=env)
    assert r.returncode == 1 and "Traceback" in r.stderr and "ZeroDivisionError: planted" in r.stderr
    for value, traceback in (("0", False), ("off", False), ("", False), ("1", True), ("TRUE", True)):
        r = subprocess.run(base, capture_output=True, text=True, env={**env, "LUNARHDA_DEBUG": value})
        assert r.returncode == 1 and ("Traceback" in r.stderr) == traceback, (value, r.stderr)
    r = subprocess.run(base, capture_output=True, text=True, env={**env, "LUNARHDA_DEBUG": "maybe"})
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "lunarhda: error: environment variable LUNARHDA_DEBUG='maybe': expected 1/true/yes/on or 0/false/no/off"]
    assert not (tmp_path / "o").exists()
