"""Lidar model (eq. 19-20) and uniform DEM (eq. 1-4)."""
import numpy as np
import pytest

from lunarhda.lidar import LidarConfig, gsd_from_fov, scan, scan_directions
from lunarhda.regrid import estimate_gsd, grid_for_points, grid_for_scan, regrid
from lunarhda.terrain import Dem, plane


def test_gsd_eq1_table31():
    # h = 2 * 500 * tan(5 deg) = 87.4887 m (the thesis's "87.5 m"); s = h / 100
    assert LidarConfig().swath_m == pytest.approx(87.4887, abs=1e-4)
    assert gsd_from_fov(500.0, np.deg2rad(10.0), 100) == pytest.approx(0.874887, abs=1e-6)


def test_scan_directions_eq20():
    b = scan_directions(np.array([np.deg2rad(5.0)]), np.array([0.0]))[0]
    assert np.linalg.norm(b) == pytest.approx(1.0)
    assert b[0] / -b[2] == pytest.approx(np.tan(np.deg2rad(5.0)))


@pytest.mark.kernels
def test_noise_free_scan_of_plane_lies_on_plane():
    dem = plane((201, 201), 0.5, slope_rad=np.deg2rad(4.0), aspect_rad=1.0, z0_m=3.0)
    cfg = LidarConfig(altitude_m=100.0, fov_rad=np.deg2rad(40.0), samples=30, range_sigma_m=0.0)
    sc = scan(dem, cfg, rng=0)
    assert sc.n_missed == 0 and sc.points.shape == (900, 3)
    x, y, z = sc.points.T
    expect = 3.0 + np.tan(np.deg2rad(4.0)) * (np.cos(1.0) * x + np.sin(1.0) * y)
    assert np.abs(z - expect).max() < 1e-5
    np.testing.assert_allclose(sc.points, sc.true_points, atol=1e-9)


def test_range_noise_statistics_and_determinism():
    dem = Dem(np.zeros((101, 101)), 1.0)
    cfg = LidarConfig(altitude_m=50.0, fov_rad=np.deg2rad(20.0), samples=60, range_sigma_m=0.05)
    a = scan(dem, cfg, rng=42)
    b = scan(dem, cfg, rng=42)
    np.testing.assert_array_equal(a.points, b.points)
    err = np.linalg.norm(a.points - a.sensor_m, axis=1) - np.linalg.norm(a.true_points - a.sensor_m, axis=1)
    assert err.std() == pytest.approx(0.05, rel=0.1)
    assert abs(err.mean()) < 0.005


def test_mirror_angle_error_moves_true_points_not_nominal_rays():
    dem = Dem(np.zeros((101, 101)), 1.0)
    cfg = LidarConfig(altitude_m=50.0, fov_rad=np.deg2rad(20.0), samples=20, range_sigma_m=0.0,
                      angle_sigma_rad=np.deg2rad(0.1))
    sc = scan(dem, cfg, rng=1)
    d = np.linalg.norm(sc.points[:, :2] - sc.true_points[:, :2], axis=1)
    # 0.1 deg at ~50 m is ~9 cm per axis
    assert 0.03 < np.median(d) < 0.2


def test_swath_off_the_map_misses():
    dem = Dem(np.zeros((11, 11)), 1.0)
    sc = scan(dem, LidarConfig(nadir_xy_m=(500.0, 500.0)), rng=0)
    assert sc.points.shape[0] == 0 and sc.n_missed == 100 * 100


def test_regrid_reproduces_a_plane():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 20, 4000), rng.uniform(0, 20, 4000), np.zeros(4000)])
    pts[:, 2] = 2.0 + 0.1 * pts[:, 0] - 0.05 * pts[:, 1]
    rg = regrid(pts, 1.0, (0.0, 0.0), (21, 21))
    X, Y = np.meshgrid(rg.dem.x_m, rg.dem.y_m)
    expect = 2.0 + 0.1 * X - 0.05 * Y
    inner = np.s_[1:-1, 1:-1]
    # Z is a weighted mean of nearby points (eq. 4): the error is bounded by the slope
    # (0.11) times the weight imbalance (< 1 cell); with ~10 points per cell it is small
    err = np.abs(rg.dem.z_m[inner] - expect[inner])
    assert err.max() < 0.06 and err.mean() < 0.01
    assert rg.n_used == 4000


@pytest.mark.kernels
def test_regrid_of_cell_centred_lattice_reproduces_plane_exactly():
    # points at cell centres: an interior node gets four symmetric points of weight 1/4,
    # whose mean is the plane's value at the node
    X, Y = np.meshgrid(np.arange(10.0) + 0.5, np.arange(8.0) + 0.5)
    Z = -1.0 + 0.7 * X + 0.4 * Y
    rg = regrid(np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]), 1.0, (0.0, 0.0), (9, 11))
    Xn, Yn = np.meshgrid(rg.dem.x_m, rg.dem.y_m)
    np.testing.assert_allclose(rg.dem.z_m[1:-1, 1:-1], (-1.0 + 0.7 * Xn + 0.4 * Yn)[1:-1, 1:-1],
                               atol=1e-12)


def test_regrid_of_lattice_points_is_exact():
    # points exactly on the nodes: each node gets weight 1 from its own point
    X, Y = np.meshgrid(np.arange(6.0), np.arange(5.0))
    Z = 1.0 + 0.3 * X + 0.2 * Y
    pts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    rg = regrid(pts, 1.0, (0.0, 0.0), (5, 6))
    np.testing.assert_allclose(rg.dem.z_m, Z, atol=1e-12)


@pytest.mark.kernels
def test_regrid_unreached_cells_are_nan():
    pts = np.array([[0.2, 0.2, 1.0], [0.3, 0.1, 1.0]])
    rg = regrid(pts, 1.0, (0.0, 0.0), (4, 4))
    assert np.isfinite(rg.dem.z_m[:2, :2]).all()
    assert np.isnan(rg.dem.z_m[2:, :]).all() and np.isnan(rg.dem.z_m[:, 2:]).all()


def test_grids():
    origin, shape = grid_for_scan((50.0, 40.0), 0.875, 100)
    assert shape == (101, 101)
    assert origin == pytest.approx((50.0 - 43.75, 40.0 - 43.75))
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 4.0, 0.0]])
    o, s = grid_for_points(pts, 1.0)
    assert o == (0.0, 0.0) and s == (6, 12)
    assert estimate_gsd(np.array([[0, 0, 0], [4, 4, 0], [0, 4, 0], [4, 0, 0]], float)) == pytest.approx(2.0)


def test_regrid_validates():
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        regrid(np.zeros((5, 2)), 1.0, (0, 0), (3, 3))
    with pytest.raises(ValueError, match="gsd_m must be > 0"):
        regrid(np.zeros((5, 3)), 0.0, (0, 0), (3, 3))
    with pytest.raises(ValueError, match="NaN or infinite"):
        regrid(np.array([[np.nan, 0, 0]]), 1.0, (0, 0), (3, 3))


def test_position_and_attitude_errors_shift_measured_points():
    dem = Dem(np.zeros((201, 201)), 0.5)
    base = LidarConfig(altitude_m=50.0, fov_rad=np.deg2rad(20.0), samples=10, range_sigma_m=0.0)
    a = scan(dem, base, rng=0)
    # the lander is 1 m further east than it believes: the ground appears 1 m to the west
    b = scan(dem, LidarConfig(**{**base.__dict__, "position_error_m": (1.0, 0.0, 0.0)}), rng=0)
    np.testing.assert_allclose(b.points[:, 0], a.points[:, 0], atol=1e-9)
    np.testing.assert_allclose(b.true_points[:, 0] - a.true_points[:, 0], 1.0, atol=1e-9)
    # a boresight error of 0.01 rad at 50 m moves the true footprint about 0.5 m
    c = scan(dem, LidarConfig(**{**base.__dict__, "attitude_error_rad": (0.01, 0.0)}), rng=0)
    shift = c.true_points[:, 0] - a.true_points[:, 0]
    assert 0.45 < shift.mean() < 0.55
