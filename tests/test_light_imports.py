"""What a command's start does not import (issue 22: every command's start counts): the
unresolved-rock factor's window sums and credibility cut are written on scipy.fft and
scipy.special, each pinned here to the scipy.signal / scipy.stats function it replaces."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal, stats

from lunarhda.unresolved import RockModel, _disc_kernel, _plausible_cut, _window_sum

SRC = os.path.join(os.path.dirname(__file__), "..", "src")


@pytest.mark.parametrize("shape,radius", [((50, 70), 9.5), ((129, 129), 30.0), ((33, 200), 12.2), ((7, 9), 2.0)])
def test_window_sum_is_fftconvolve_same(shape, radius):
    a = np.random.default_rng(0).random(shape)
    k = _disc_kernel(radius, 400)
    np.testing.assert_allclose(_window_sum(a, k), signal.fftconvolve(a, k, mode="same"), rtol=0, atol=1e-9)


@pytest.mark.parametrize("cred", [0.5, 0.9, 0.95, 0.99])
def test_plausible_cut_is_half_the_chi2_quantile(cred):
    m = RockModel(bound="plausible", credibility=cred)
    assert _plausible_cut(m) == pytest.approx(0.5 * stats.chi2.ppf(cred, 1), rel=1e-12)


def test_designate_imports_neither_scipy_signal_nor_stats(tmp_path):
    rng = np.random.default_rng(0)
    cloud = tmp_path / "c.npy"
    np.save(cloud, np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000), rng.normal(0, 0.02, 3000)]))
    code = ("import json, sys\nfrom lunarhda.cli import main\n"
            f"rc = main(['designate', {str(cloud)!r}, '--out', {str(tmp_path / 'o')!r}, '--no-figures'])\n"
            "print('MODS' + json.dumps([rc, 'scipy.signal' in sys.modules, 'scipy.stats' in sys.modules]))\n")
    env = dict(os.environ, PYTHONPATH=os.path.abspath(SRC) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("MODS"))
    rc, sig, st = json.loads(line[4:])
    assert rc in (0, 3), p.stderr[-2000:]
    assert not sig and not st
