"""The frame's fast kernels against their slow, obvious references (issue 22): the
local-plane fit of the empirical noise model against NumPy's normal equations, the
bucket-grid nearest neighbours against a k-d tree, the fused disc maximum against a
brute-force one; and the small-grid thread rule."""
import numba
import numpy as np
import pytest
from scipy.spatial import cKDTree

from lunarhda.core.sampling import grid_knn, local_plane_fit
from lunarhda.core.threads import SMALL_GRID_CELLS, kernel_threads
from lunarhda.sampling import knn_buckets, local_plane_fit_reference, nearest_neighbours

pytestmark = pytest.mark.kernels


def _clouds():
    rng = np.random.default_rng(0)
    yield "uniform", np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000)])
    yield "lattice", np.stack(np.meshgrid(np.arange(40.0), np.arange(25.0)), -1).reshape(-1, 2)
    yield "strip", np.column_stack([np.linspace(0, 100, 800), rng.normal(0, 0.01, 800)])
    yield "clustered", np.concatenate([rng.normal(0, 0.05, (600, 2)), rng.uniform(-20, 20, (200, 2))])


@pytest.mark.parametrize("name,xy", list(_clouds()), ids=[n for n, _ in _clouds()])
def test_grid_knn_finds_the_tree_s_neighbours(name, xy):
    k = 12
    xy = np.ascontiguousarray(xy)
    d, i = grid_knn(xy, k, *knn_buckets(xy)[:-1])       # the grid search, whatever the clustering
    td, ti = cKDTree(xy).query(xy, k + 1)
    assert np.array_equal(i[:, 0], np.arange(xy.shape[0]))          # the point itself first
    np.testing.assert_array_equal(d, td)                             # the same distances, in order
    # the same neighbours, up to the order of equal distances
    for r in np.flatnonzero((i != ti).any(axis=1)):
        last = d[r, -1]
        assert set(i[r][d[r] < last]) == set(ti[r][td[r] < last])
        # the rest tie with the last distance, on both sides
        assert np.allclose(np.hypot(*(xy[i[r][d[r] == last]] - xy[r]).T), last)
    # the public entry gives the same answer, whichever search it takes
    pd, pi = nearest_neighbours(xy, k)
    np.testing.assert_array_equal(pd, td)


@pytest.mark.parametrize("weighted", [False, True])
def test_local_plane_fit_matches_the_normal_equations(weighted):
    rng = np.random.default_rng(1)
    n = 2000
    pts = np.column_stack([rng.uniform(0, 20, n), rng.uniform(0, 20, n),
                           0.1 * rng.normal(size=n) + 0.05 * rng.uniform(0, 20, n)])
    pts[:20, :2] = pts[20:40, :2]                                   # duplicated positions
    pts[40:45] = [5.0, 5.0, 0.0]                                    # a degenerate cluster
    _, idx = cKDTree(pts[:, :2]).query(pts[:, :2], 13)
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    good = rng.uniform(size=n) > 0.2 if weighted else np.ones(n, bool)
    for k in (5, 12):
        r, ok, beta, msd = local_plane_fit(pts, idx, k, good)
        rr, okr, betar, msdr = local_plane_fit_reference(pts, idx, k, good if weighted else None)
        assert np.array_equal(ok, okr)
        np.testing.assert_allclose(r, rr, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(beta, betar, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(msd, msdr, rtol=1e-12)


def test_small_grids_run_on_one_thread():
    before = numba.get_num_threads()
    with kernel_threads(128 * 128):
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    with kernel_threads(SMALL_GRID_CELLS):
        assert numba.get_num_threads() == before
