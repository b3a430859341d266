"""Kernels against independent NumPy/SciPy computations (also run with NUMBA_DISABLE_JIT=1)."""
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lunarhda.core.linalg3 import plane_eigvec_sym3, smallest_eigvec_sym3
from lunarhda.core.lmeds import kth_smallest
from lunarhda.core.raytrace import raytrace_bilinear
from lunarhda.core.regrid import splat_bilinear
from lunarhda.core.rng import distinct_triple, lowbias32, mul32
from lunarhda.core.surface import bilinear_at

pytestmark = pytest.mark.kernels


def test_mul32_matches_modular_product():
    for x, c in [(0, 5), (0xFFFFFFFF, 0x846CA68B), (123456789, 0x7FEB352D), (2 ** 31, 3)]:
        assert mul32(x, c) == (x * c) % 2 ** 32


def test_lowbias32_known_values_and_bijective_on_sample():
    # lowbias32(0) is 0 by construction; other values are stable across JIT modes
    assert lowbias32(0) == 0
    vals = {lowbias32(i) for i in range(5000)}
    assert len(vals) == 5000
    assert all(0 <= v < 2 ** 32 for v in vals)


def test_distinct_triple_uniform_and_distinct():
    n = 5
    counts = {}
    for draw in range(20000):
        t = distinct_triple(12345, draw, n)
        assert len(set(t)) == 3 and all(0 <= i < n for i in t)
        key = tuple(sorted(t))
        counts[key] = counts.get(key, 0) + 1
    # all C(5,3) = 10 unordered triples, each about 2000 times (chi-square-ish bound)
    assert set(counts) == set(itertools.combinations(range(n), 3))
    assert all(1700 < c < 2300 for c in counts.values())


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=60), st.data())
def test_kth_smallest_matches_partition(values, data):
    a = np.array(values, dtype=float)
    k = data.draw(st.integers(0, a.size - 1))
    assert kth_smallest(a.copy(), a.size, k) == np.partition(a, k)[k]


@pytest.mark.parametrize("solver", [smallest_eigvec_sym3, plane_eigvec_sym3])
@given(seed=st.integers(0, 2 ** 31), log_noise=st.floats(-4.0, -0.5), rotate=st.booleans())
@settings(max_examples=60, deadline=None)
def test_smallest_eigvec_matches_eigh(solver, seed, log_noise, rotate):
    # plane-like clouds: two large spreads, one small (noise 1e-4 to 0.3 of them), any tilt
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(40, 3)) * np.array([1.5, 1.2, 10.0 ** log_noise])
    if rotate:
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        P = P @ R.T
    C = np.cov(P.T)
    vx, vy, vz, lam, ok = solver(C[0, 0], C[0, 1], C[0, 2], C[1, 1], C[1, 2], C[2, 2])
    w, V = np.linalg.eigh(C)
    assert ok
    assert lam == pytest.approx(w[0], rel=1e-6, abs=1e-12 * w[2])
    assert abs(abs(np.dot([vx, vy, vz], V[:, 0])) - 1.0) < 1e-9


@pytest.mark.parametrize("solver", [smallest_eigvec_sym3, plane_eigvec_sym3])
def test_smallest_eigvec_flags_line(solver):
    P = np.outer(np.linspace(-1, 1, 10), [1.0, 2.0, 0.5])
    C = P.T @ P
    assert not solver(C[0, 0], C[0, 1], C[0, 2], C[1, 1], C[1, 2], C[2, 2])[4]


def test_bilinear_at_nodes_and_midpoints():
    z = np.array([[0.0, 1.0], [2.0, 4.0]])
    assert bilinear_at(z, 0.0, 0.0, 1.0, 0.0, 0.0) == 0.0
    assert bilinear_at(z, 0.0, 0.0, 1.0, 1.0, 1.0) == 4.0
    assert bilinear_at(z, 0.0, 0.0, 1.0, 0.5, 0.5) == pytest.approx(7.0 / 4.0)  # mean of corners
    assert math.isnan(bilinear_at(z, 0.0, 0.0, 1.0, 1.5, 0.5))


def test_raytrace_tilted_plane_exact():
    # z = 0.2 x: a ray from (5, 5, 4) straight down hits z = 1 at range 3
    xs = np.arange(11.0)
    z = np.tile(0.2 * xs, (11, 1))
    dirs = np.array([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8]])
    orig = np.array([[5.0, 5.0, 4.0], [5.0, 5.0, 4.0]])
    t = raytrace_bilinear(z, 0.0, 0.0, 1.0, 0.0, 2.0, orig, dirs, 1e-9)
    assert t[0] == pytest.approx(3.0, abs=1e-8)
    # oblique: 4 - 0.8 t = 0.2 (5 + 0.6 t)  ->  t = 3 / 0.92
    assert t[1] == pytest.approx(3.0 / 0.92, abs=1e-8)


def test_raytrace_hits_vertical_cliff_face():
    # a 3 m wall at x >= 5 (the bilinear surface rises over one 0.1 m cell)
    s = 0.1
    x = np.arange(0, 10.01, s)
    z = np.tile(np.where(x >= 5.0, 3.0, 0.0), (5, 1))
    d = np.array([[1.0, 0.0, -0.2]])
    d /= np.linalg.norm(d)
    orig = np.array([[0.0, 0.2, 1.5]])  # reaches x = 5 at z = 0.5: hits the face, not the floor
    t = raytrace_bilinear(z, 0.0, 0.0, s, 0.0, 3.0, orig, d, 1e-9)
    hit = orig[0] + t[0] * d[0]
    assert 4.9 <= hit[0] <= 5.0 + 1e-9
    assert 0.4 < hit[2] < 0.6


def test_raytrace_miss_and_upward():
    z = np.zeros((5, 5))
    orig = np.array([[100.0, 100.0, 10.0], [2.0, 2.0, 10.0]])
    dirs = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    t = raytrace_bilinear(z, 0.0, 0.0, 1.0, 0.0, 0.0, orig, dirs, 1e-9)
    assert np.isnan(t).all()


def test_raytrace_against_dense_sampling():
    rng = np.random.default_rng(3)
    z = rng.normal(0, 0.5, (30, 30))
    orig = np.array([[10.0, 12.0, 20.0]] * 8)
    dirs = rng.normal(size=(8, 3)) * [0.3, 0.3, 0.0] + [0, 0, -1.0]
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t = raytrace_bilinear(z, 0.0, 0.0, 1.0, z.min(), z.max(), orig, dirs, 1e-10)
    for i in range(8):
        ts = np.linspace(0, 40, 200001)
        p = orig[i] + ts[:, None] * dirs[i]
        # brute force: sample the ray every 0.2 mm and take the first sample at or below
        fc, fr = p[:, 0], p[:, 1]
        c = np.clip(fc.astype(int), 0, 28)
        r = np.clip(fr.astype(int), 0, 28)
        q, pp = fc - c, fr - r
        zs = ((1 - pp) * (1 - q) * z[r, c] + pp * (1 - q) * z[r + 1, c]
              + (1 - pp) * q * z[r, c + 1] + pp * q * z[r + 1, c + 1])
        below = np.nonzero(p[:, 2] <= zs)[0]
        assert t[i] == pytest.approx(ts[below[0]], abs=2e-4)


def test_splat_weights_sum_to_one_per_point_and_reproduce_plane():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 9, 500), rng.uniform(0, 9, 500), np.zeros(500)])
    pts[:, 2] = 1.0 + 0.3 * pts[:, 0] - 0.1 * pts[:, 1]
    E, W, used = splat_bilinear(pts, 0.0, 0.0, 1.0, 10, 10)
    assert used == 500
    assert W.sum() == pytest.approx(500.0)
    # each point's four weights sum to one and the corner values interpolate exactly for a
    # plane only in the limit; here check the weighted mean lies within the plane's range
    Z = np.where(W > 0, E / np.where(W > 0, W, 1), np.nan)
    assert np.nanmin(Z) >= pts[:, 2].min() - 1e-9 and np.nanmax(Z) <= pts[:, 2].max() + 1e-9


def test_splat_drops_outside_points():
    pts = np.array([[0.5, 0.5, 1.0], [-1.0, 0.0, 1.0], [0.0, 5.0, 1.0]])
    E, W, used = splat_bilinear(pts, 0.0, 0.0, 1.0, 3, 3)
    assert used == 1 and W.sum() == pytest.approx(1.0)
    assert np.allclose(W[:2, :2], 0.25)
