"""Cold start (issue 22): ``lunarhda warmup``, one specialisation per kernel, the compile line.

The runs that count compilations are fresh processes on this checkout's numba cache:
numba's dispatcher statistics there (``cache_misses`` = compiled, ``cache_hits`` =
loaded) are what a user's next command would see. The first ``warmup`` of a test run
compiles what the cache lacks (minutes on a cold cache, a few seconds on a warm one);
everything after it must compile nothing.
"""
import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from lunarhda.cli import _Reporter, main
from test_contract import _run

SRC = os.path.join(os.path.dirname(__file__), "..", "src")
JIT = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
needs_jit = pytest.mark.skipif(JIT, reason="counts numba compilations")

#: kernels specialised on purpose, once per constant they are called with: ``_grad``'s axis
#: (0, 1) / (1, 0) and ``mul32``'s three multipliers (numba types a constant argument of a
#: jitted call as its literal value)
LITERAL_SPECIALISED = {"core.sampling._grad": 2, "core.rng.mul32": 3}

# a fresh process: run the commands, print every lunarhda kernel's signatures and stats
_PROBE = textwrap.dedent("""
    import json, sys
    from numba.core.registry import CPUDispatcher
    from lunarhda.cli import main
    codes = [main(argv) for argv in json.loads(sys.argv[1])]
    kernels = {}
    for name, mod in list(sys.modules.items()):
        if name.startswith("lunarhda"):
            for obj in list(vars(mod).values()):
                if isinstance(obj, CPUDispatcher) and obj.__module__ == name and obj.signatures:
                    st = obj.stats
                    kernels[name[9:] + "." + obj.py_func.__qualname__] = {
                        "signatures": [str(s) for s in obj.signatures],
                        "misses": sum(st.cache_misses.values()), "hits": sum(st.cache_hits.values())}
    print("PROBE" + json.dumps({"codes": codes, "kernels": kernels}))
""")


def _probe(*argvs, timeout=1800):
    env = dict(os.environ, PYTHONPATH=os.path.abspath(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", _PROBE, json.dumps([[str(x) for x in a] for a in argvs])],
                       capture_output=True, text=True, env=env, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("PROBE"))
    return json.loads(line[5:]), p.stdout, p.stderr


@pytest.fixture(scope="module")
def warmed():
    """One ``warmup`` (which compiles what the cache lacks) and what it printed."""
    return _probe(["warmup"])


@needs_jit
def test_second_warmup_compiles_nothing(warmed):
    first, out1, _ = warmed
    assert first["codes"] == [0]
    assert "lunarhda warmup:" in out1 and "numba cache:" in out1
    t0 = time.perf_counter()
    again, out, _ = _probe(["warmup"])
    dt = time.perf_counter() - t0
    assert again["codes"] == [0]
    k = again["kernels"]
    # the kernels the second run uses are among those the first compiled or loaded, and
    # all are loaded, none compiled (after a cold first run, the kernels that others call
    # come back inside their callers' cache entries, so fewer dispatchers show)
    assert k and set(k) <= set(first["kernels"])
    assert sum(v["misses"] for v in k.values()) == 0, {n: v for n, v in k.items() if v["misses"]}
    assert all(v["hits"] > 0 for v in k.values())
    assert "0 kernels compiled" in out and "the cache was warm" in out
    # six steps, and the second process where there is one (``--jobs``, two on two cores)
    assert out.count("nothing to compile") == 6 + out.count("in parallel"), out
    # a kernel is compiled in one process only: the second one's (listed under "in
    # parallel") are not compiled again by the first (meaningful when the cache was cold)
    side, main_ = set(), set()
    where = main_
    for ln in out1.splitlines():
        if ln.startswith("  ") and not ln.startswith("    "):
            where = side if ln.strip().startswith("in parallel") else main_
        elif ln.startswith("    ") and " s  core." in ln:
            where.add(ln.split(" s  ", 1)[1].strip())
    assert not side & main_, side & main_
    print(f"warm warmup: {dt:.1f} s")


def test_warmup_jobs_decide_the_second_process():
    code, out, err = _run(["warmup", "scan", "--jobs", "1"])
    assert code == 0, err
    assert "in parallel" not in out
    code, out, err = _run(["warmup", "scan", "--jobs", "2"])
    assert code == 0, err
    assert out.count("in parallel") == 1 and "failed" not in out, out


@needs_jit
def test_commands_after_warmup_compile_nothing_with_one_signature_per_kernel(warmed, tmp_path):
    """The issue's first runs (a 10k-point designate, the demo, map) after ``warmup``: no
    compilation, and every kernel compiled for one set of argument types."""
    rng = np.random.default_rng(1)
    n = 10_000
    pts = np.column_stack([rng.uniform(0, 40, n), rng.uniform(0, 40, n), rng.normal(0, 0.02, n)])
    cloud = tmp_path / "cloud10k.npy"
    np.save(cloud, pts)
    from lunarhda.io import write_geotiff
    from lunarhda.terrain import Dem
    dtm = tmp_path / "dtm.tif"
    write_geotiff(str(dtm), Dem(rng.normal(0, 0.05, (300, 260)), 1.0, (5000.0, 7000.0), "EPSG:32615"))
    res, _, err = _probe(["designate", cloud, "--out", tmp_path / "d", "--no-figures"],
                         ["demo", "--out", tmp_path / "demo", "--no-figures"],
                         ["map", dtm, "--out", tmp_path / "map", "--workers", "0", "--no-progress",
                          "--lander", "thesis"])
    assert all(c in (0, 3) for c in res["codes"]), (res["codes"], err[-2000:])
    k = res["kernels"]
    assert {"core.psafe.lander_psafe", "core.lmeds.lmeds_grid", "core.unresolved.local_posterior",
            "core.consensus.consensus_planes", "core.raytrace.raytrace_bilinear"} <= set(k)
    compiled = {n: v["misses"] for n, v in k.items() if v["misses"]}
    assert not compiled, f"compiled although warmup ran: {compiled}"
    many = {n: v["signatures"] for n, v in k.items()
            if len(v["signatures"]) != LITERAL_SPECIALISED.get(n, 1)}
    assert not many, many
    assert "compiling numba kernel" not in err


@needs_jit
def test_compile_watch_sees_compilations_not_cache_loads():
    from lunarhda.core._jit import compile_watch, njit

    w = compile_watch()
    n0, c0 = len(w.log), w.count

    @njit(cache=False)
    def add_one_cs(x):
        return x + 1

    assert add_one_cs(1) == 2
    assert w.count == c0 + 1 and len(w.log) == n0 + 1
    name, seconds = w.log[-1]
    assert name.endswith("add_one_cs") and seconds > 0
    assert add_one_cs(5) == 6                       # the same types: no compilation
    assert add_one_cs(2.5) == 3.5                   # new types: one more
    assert w.count == c0 + 2 and w.current() is None


class _FakeWatch:
    def __init__(self):
        self.cur = None

    def current(self):
        return self.cur


def test_reporter_names_the_kernel_while_compiling_and_drops_the_estimate(capsys, monkeypatch):
    import lunarhda.cli as cli

    monkeypatch.setattr(cli, "_EXPLAINED", False)
    r = _Reporter(enabled=True)
    r.watch = _FakeWatch()
    r("planes (LMedS)", 8.0)
    t_stage = r.stage[2]
    now = time.monotonic()
    r.watch.cur = ("core.lmeds.lmeds_grid", now - 1.0)
    r.tick()                                        # 1 s: not yet worth a line
    assert capsys.readouterr().err == ""
    r.watch.cur = ("core.lmeds.lmeds_grid", now - 2.0)
    r.tick()
    r.tick()                                        # once per kernel
    r.watch.cur = ("core.psafe.lander_psafe", now - 0.1)
    r.tick()
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("lunarhda: planes: compiling numba kernels (the first run after installing")
    assert "lunarhda warmup" in err[0] and err[0].endswith(": core.lmeds.lmeds_grid")
    assert err[1:] == ["lunarhda: planes: compiling numba kernel core.psafe.lander_psafe"]
    assert not any("about" in e for e in err)       # no estimate while compiling
    # done compiling: the stage's clock leaves the compilation out, and the estimate follows
    r.watch.cur = None
    r.tick()
    assert r.stage[2] - t_stage >= 2.0               # the 2 s since the first compilation began
    r.tick()
    assert capsys.readouterr().err.strip() == "lunarhda: planes (LMedS): about 8 s (Ctrl-C stops)"


def test_reporter_without_compilation_keeps_its_lines(capsys):
    r = _Reporter(enabled=True)
    r.watch = _FakeWatch()
    r("reading x.npy", 3.0)
    r.tick()
    assert capsys.readouterr().err.strip() == "lunarhda: reading x.npy: about 3 s (Ctrl-C stops)"
    q = _Reporter(enabled=True, compiling_only=True)
    q.watch = _FakeWatch()
    q("warmup demo", 30.0)
    q.tick()
    assert capsys.readouterr().err == ""


def test_warmup_refuses_an_unknown_command(tmp_path):
    rc, out, err = _run(["warmup", "designate", "montecarlo"])
    assert rc == 2 and out == ""
    assert err.strip().splitlines() == [
        "lunarhda: error: warmup: unknown command 'montecarlo'; choose from designate, demo, scan, map "
        "(or none: all)"]


def test_make_demo_runs_warmup_first():
    with open(os.path.join(os.path.dirname(__file__), "..", "Makefile")) as fh:
        text = fh.read()
    recipe = text.split("\ndemo:", 1)[1].split("\n\n", 1)[0]
    lines = [ln.strip() for ln in recipe.splitlines()[1:] if ln.strip()]
    assert lines[0].endswith("lunarhda warmup") and lines[-1].endswith("lunarhda demo --out out/demo")
