"""Terrain ingestion (adp_ti.io): loaders, gridding layers, DEMs, bad input, the
real Autzen tiles and the ``adp-ti ingest`` command.

Analytic terrains have known answers (a plane, a noisy plane, a step, a box); property
tests check invariances (shuffle, whole-cell shifts, NaN rows, counts); every bad input
named in issue 5 must raise its typed error with a clear message.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adp_ti import Terrain, Vehicle
from adp_ti import io as tio
from adp_ti.errors import (
    ConfigError,
    DegenerateInput,
    InputTooLarge,
    PointCloudReadError,
)
from adp_ti.model.terrain import FILLED, MEASURED, UNKNOWN

# sparse test clouds (property tests, a few points per 0.5 m cell at most) rightly get the
# "resolution far finer than the point spacing" warning; it is tested in test_ingest_io.py
pytestmark = pytest.mark.filterwarnings("ignore::adp_ti.io.common.IngestWarning")

RES = 0.5
LAYERS = ("elevation", "variance", "count", "valid", "obstacles", "uncertainty")


# ---------------------------------------------------------------------------------------
# fixture helpers
# ---------------------------------------------------------------------------------------


def cell_points(nx, ny, per_cell, rng, f=lambda x, y: np.zeros_like(x), res=RES, x0=0.0,
                y0=0.0, margin=0.05, noise=0.0):
    """``per_cell`` points at random positions inside every cell of an ny x nx grid
    (kept ``margin`` of a cell away from the edges), z = f(x, y) + N(0, noise)."""
    j, i = np.meshgrid(np.arange(nx), np.arange(ny))
    j = np.repeat(j.ravel(), per_cell)
    i = np.repeat(i.ravel(), per_cell)
    u = margin + (1 - 2 * margin) * rng.random(j.size)
    v = margin + (1 - 2 * margin) * rng.random(j.size)
    x = x0 + (j + u) * res
    y = y0 + (i + v) * res
    z = f(x, y) + (rng.normal(0.0, noise, x.size) if noise else 0.0)
    return np.column_stack([x, y, z])


def centres(nx, ny, res=RES, x0=0.0, y0=0.0):
    xs = x0 + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    return np.meshgrid(xs, ys)


def layers_equal(a: Terrain, b: Terrain):
    for name in LAYERS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.origin_m == b.origin_m and a.shape == b.shape


def write_dem(path, arr, *, left=1000.0, top=2000.0, px=1.0, crs="EPSG:32610", nodata=None):
    """A single-band float32 GeoTIFF, row 0 north."""
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import Affine

    arr = np.asarray(arr, dtype=np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=arr.shape[0], width=arr.shape[1],
                       count=1, dtype="float32", crs=crs, transform=Affine(px, 0.0, left, 0.0, -px, top),
                       nodata=nodata) as ds:
        ds.write(arr, 1)
    return Path(path)


# ---------------------------------------------------------------------------------------
# analytic terrains
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("statistic", ["min", "max", "mean", "median", "p10", 75])
def test_plane_is_exact(statistic):
    """Points at cell centres of z = 0.2 x - 0.1 y + 3: every statistic is the plane."""
    a, b, c = 0.2, -0.1, 3.0
    X, Y = centres(30, 20)
    k = 3
    pts = np.column_stack([np.repeat(X.ravel(), k), np.repeat(Y.ravel(), k),
                           np.repeat((a * X + b * Y + c).ravel(), k)])
    t = tio.terrain_from_points(pts, RES, statistic=statistic)
    assert t.shape == (20, 30) and t.origin_m == (0.0, 0.0)
    np.testing.assert_allclose(t.elevation, a * X + b * Y + c, atol=1e-5)
    assert np.all(t.count == k)
    np.testing.assert_allclose(t.variance, 0.0, atol=1e-9)
    assert np.all(t.valid == MEASURED)
    assert not t.obstacles.any()
    # zero spread: only the density term, n_ref / (n_ref + n) with n_ref = 0.5
    np.testing.assert_allclose(t.uncertainty, 0.5 / (0.5 + k), rtol=1e-5)


def test_statistics_match_a_per_cell_numpy_reference(rng):
    """The one-sort gridding against an obviously-correct loop over cells."""
    nx, ny = 9, 7
    counts = rng.integers(1, 16, size=(ny, nx))
    rows = []
    for i in range(ny):
        for j in range(nx):
            k = counts[i, j]
            rows.append(np.column_stack([(j + 0.05 + 0.9 * rng.random(k)) * RES,
                                         (i + 0.05 + 0.9 * rng.random(k)) * RES,
                                         rng.normal(100.0, 2.0, k)]))
    pts = np.vstack(rows)
    i, j = (pts[:, 1] // RES).astype(int), (pts[:, 0] // RES).astype(int)
    ref = {"min": np.min, "max": np.max, "mean": np.mean, "median": np.median,
           "p10": lambda z: np.percentile(z, 10), 37.5: lambda z: np.percentile(z, 37.5)}
    for stat, fn in ref.items():
        t = tio.terrain_from_points(pts[rng.permutation(len(pts))], RES, statistic=stat)
        want = np.array([[fn(pts[(i == a) & (j == b), 2]) for b in range(nx)] for a in range(ny)])
        np.testing.assert_allclose(t.elevation, want, atol=1e-5, err_msg=str(stat))
    var = np.array([[np.var(pts[(i == a) & (j == b), 2], ddof=1) if counts[a, b] > 1 else 0.0
                     for b in range(nx)] for a in range(ny)])
    np.testing.assert_allclose(t.variance, var, rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(t.count, counts)


def test_noisy_plane_within_three_sigma(rng):
    sigma, a, b = 0.02, 0.05, 0.03
    n = 40
    pts = cell_points(24, 16, n, rng, lambda x, y: a * x + b * y + 10.0, noise=sigma)
    X, Y = centres(24, 16)
    plane = a * X + b * Y + 10.0
    # spread inside a cell: noise plus the plane's slope over a cell (uniform: res^2/12)
    s_tot = math.sqrt(sigma**2 + (a**2 + b**2) * RES**2 / 12)
    mean_t = tio.terrain_from_points(pts, RES, statistic="mean")
    z = np.abs(mean_t.elevation - plane) / (s_tot / math.sqrt(n))  # in standard errors
    # per cell within 3 sigma (99.7 %); over 384 cells allow 1 %, none beyond 4.5 sigma
    assert np.mean(z > 3) < 0.01 and z.max() < 4.5
    default = tio.terrain_from_points(pts, RES)  # p10: biased low by ~1.28 sigma, within 3 sigma
    assert np.max(np.abs(default.elevation - plane)) < 3 * s_tot
    assert np.all(default.elevation < plane + 0.5 * s_tot)
    assert abs(np.median(default.variance) / s_tot**2 - 1) < 0.2
    assert not default.obstacles.any()
    assert np.all(default.valid == MEASURED)
    assert 0 < default.uncertainty.max() < 0.15


@pytest.mark.parametrize("h", [0.2, 1.5])
def test_step_with_two_plateaus(rng, h):
    """z = 0 for x < 10 m, h beyond; a low step stays terrain, a tall one is an obstacle
    only along its upper edge."""
    pts = cell_points(40, 12, 5, rng, lambda x, y: np.where(x < 10.0, 0.0, h))
    t = tio.terrain_from_points(pts, RES)
    left, right = t.elevation[:, :20], t.elevation[:, 20:]
    np.testing.assert_allclose(left, 0.0, atol=1e-6)
    np.testing.assert_allclose(right, h, atol=1e-6)
    cols = np.flatnonzero(t.obstacles.any(axis=0))
    if h < Vehicle().ground_clearance_m:
        assert cols.size == 0
    else:
        assert list(cols) == [20] and t.obstacles[:, 20].all()


def _flat_with_box(rng, x0, x1, y0, y1, height, per_cell=6, size=40):
    pts = cell_points(size, size, per_cell, rng)
    inside = (pts[:, 0] >= x0) & (pts[:, 0] < x1) & (pts[:, 1] >= y0) & (pts[:, 1] < y1)
    pts[inside, 2] += height
    return pts


@pytest.mark.parametrize("aligned", [True, False])
def test_box_on_flat_ground_is_an_obstacle(rng, aligned):
    off = 0.0 if aligned else 0.23
    x0, y0 = 9.0 + off, 8.0 + off
    pts = _flat_with_box(rng, x0, x0 + 2.0, y0, y0 + 2.0, 1.0)
    t = tio.terrain_from_points(pts, RES)
    X, Y = centres(40, 40)
    full = (X - RES / 2 >= x0) & (X + RES / 2 <= x0 + 2) & (Y - RES / 2 >= y0) & (Y + RES / 2 <= y0 + 2)
    touch = (X + RES / 2 > x0) & (X - RES / 2 < x0 + 2) & (Y + RES / 2 > y0) & (Y - RES / 2 < y0 + 2)
    on_box = pts[:, 2] > 0.5
    i, j = t.world_to_cell(pts[on_box, 0], pts[on_box, 1])
    assert t.obstacles[full].all()
    assert t.obstacles[i, j].all()  # every cell holding a point of the box
    assert not t.obstacles[~touch].any()
    # the box top is measured terrain as well: elevation 1 m there, 0 elsewhere
    np.testing.assert_allclose(t.elevation[full], 1.0, atol=1e-6)
    np.testing.assert_allclose(t.elevation[~touch], 0.0, atol=1e-6)


def test_low_box_stays_terrain_and_threshold_follows_the_vehicle(rng):
    pts = _flat_with_box(rng, 9.13, 11.13, 9.13, 11.13, 0.25)
    assert tio.obstacle_height_m() == Vehicle().ground_clearance_m
    t = tio.terrain_from_points(pts, RES)
    assert not t.obstacles.any()
    low = Vehicle(ground_clearance_m=0.15)
    t_low = tio.terrain_from_points(pts, RES, vehicle=low)
    assert t_low.obstacles.any()
    assert t_low.metadata["ingest"]["obstacle_height_m"] == pytest.approx(0.15)
    assert tio.terrain_from_points(pts, RES, obstacle_m=0.1).obstacles.any()


def test_building_becomes_a_solid_obstacle_and_a_mound_does_not(rng):
    """A 10 m x 10 m, 5 m tall flat roof: every roof cell is an obstacle (ground filter
    plus its walls).  A smooth 3 m mound of the same size is driveable terrain."""
    size = 80
    pts = cell_points(size, size, 3, rng, noise=0.01)
    roof = (np.abs(pts[:, 0] - 20) < 5) & (np.abs(pts[:, 1] - 20) < 5)
    pts[roof, 2] += 5.0
    r = np.hypot(pts[:, 0] - 20, pts[:, 1] - 20)
    t = tio.terrain_from_points(pts, RES)
    X, Y = centres(size, size)
    inner = (np.abs(X - 20) < 4.5) & (np.abs(Y - 20) < 4.5)
    outside = (np.abs(X - 20) > 5.6) | (np.abs(Y - 20) > 5.6)
    assert t.obstacles[inner].all()
    assert not t.obstacles[outside].any()
    for per_cell in (1, 3, 10):  # sparse cells make the p10 statistic jitter on slopes
        mound = cell_points(size, size, per_cell, rng, noise=0.02)
        r = np.hypot(mound[:, 0] - 20, mound[:, 1] - 20)
        mound[:, 2] += 3.0 * np.exp(-(r / 6.0) ** 2)  # steepest slope ~0.3
        assert not tio.terrain_from_points(mound, RES).obstacles.any(), per_cell


def test_tree_crown_over_ground_is_an_obstacle(rng):
    pts = cell_points(40, 40, 6, rng, noise=0.02)
    r = np.hypot(pts[:, 0] - 10, pts[:, 1] - 10)
    crown = (r < 2.5) & (rng.random(len(pts)) < 0.6)  # 40 % of crown shots reach the ground
    pts[crown, 2] += 6.0 + rng.random(int(crown.sum()))
    t = tio.terrain_from_points(pts, RES)
    X, Y = centres(40, 40)
    rc = np.hypot(X - 10, Y - 10)
    assert t.obstacles[rc < 2.0].mean() > 0.95
    assert not t.obstacles[rc > 3.5].any()


def test_hole_filling_and_switch(rng):
    f = lambda x, y: 0.1 * x + 0.05 * y  # noqa: E731
    pts = cell_points(30, 30, 4, rng, f)
    X, Y = centres(30, 30)
    hole_c = (np.abs(X - 7.5) < 1.0) & (np.abs(Y - 7.5) < 1.0)  # 4 x 4 cells
    far_c = (X > 12.0) & (Y > 12.0)  # a 6 m x 6 m data gap in the corner
    keep = ~(((np.abs(pts[:, 0] - 7.5) < 1.0) & (np.abs(pts[:, 1] - 7.5) < 1.0))
             | ((pts[:, 0] > 12.0) & (pts[:, 1] > 12.0)))
    t = tio.terrain_from_points(pts[keep], RES, max_fill_m=2.0)
    assert np.all(t.valid[hole_c] == FILLED)
    assert np.all(t.count[hole_c] == 0)
    np.testing.assert_allclose(t.elevation[hole_c], f(X, Y)[hole_c], atol=0.15)
    # the corner gap: filled near the data, unknown (NaN) beyond 2 m of it
    deep = far_c & (X > 14.6) & (Y > 14.6)
    assert np.all(t.valid[deep] == UNKNOWN) and np.all(np.isnan(t.elevation[deep]))
    assert np.all(t.uncertainty[deep] == 1.0)
    fil = t.valid == FILLED
    meas = t.valid == MEASURED
    assert t.uncertainty[fil].min() >= 0.5 > t.uncertainty[meas].max()
    off = tio.terrain_from_points(pts[keep], RES, fill_holes=False)
    assert not np.any(off.valid == FILLED)
    assert np.all(off.valid[hole_c] == UNKNOWN) and np.all(np.isnan(off.elevation[hole_c]))
    np.testing.assert_array_equal(off.elevation[meas], t.elevation[meas])


def test_uncertainty_scale(rng):
    """U is in [0, 1]: grows with spread, shrinks with density, 1 where unknown."""
    sparse = cell_points(20, 20, 1, rng, noise=0.0)
    dense = cell_points(20, 20, 20, rng, noise=0.0)
    rough = cell_points(20, 20, 20, rng, noise=0.1)
    u = [tio.terrain_from_points(p, RES).uncertainty for p in (sparse, dense, rough)]
    for x in u:
        assert x.min() >= 0 and x.max() <= 1
    assert np.median(u[0]) > np.median(u[1])
    assert np.median(u[2]) > np.median(u[1])
    # a 3-sigma spread equal to the ground clearance gives about one half
    assert 0.4 < np.median(u[2]) < 0.6


# ---------------------------------------------------------------------------------------
# properties
# ---------------------------------------------------------------------------------------

_lattice = st.integers(min_value=0, max_value=127)  # 1/8 m lattice over 16 m


@st.composite
def lattice_clouds(draw, min_size=8, max_size=200):
    n = draw(st.integers(min_value=min_size, max_value=max_size))
    ix = draw(st.lists(_lattice, min_size=n, max_size=n))
    iy = draw(st.lists(_lattice, min_size=n, max_size=n))
    iz = draw(st.lists(st.integers(min_value=-40, max_value=40), min_size=n, max_size=n))
    pts = np.column_stack([(np.array(ix) + 0.5) / 8.0, (np.array(iy) + 0.5) / 8.0,
                           np.array(iz) / 16.0])
    # at least two cells along each axis
    pts = np.vstack([pts, [[0.0625, 0.0625, 0.0], [15.9375, 15.9375, 0.0]]])
    return pts


PROP = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@PROP
@given(lattice_clouds(), st.randoms(use_true_random=False))
def test_shuffling_points_changes_nothing(pts, rnd):
    perm = list(range(len(pts)))
    rnd.shuffle(perm)
    layers_equal(tio.terrain_from_points(pts, RES), tio.terrain_from_points(pts[perm], RES))


@PROP
@given(lattice_clouds(), st.integers(-7, 7), st.integers(-7, 7))
def test_shifting_by_whole_cells_shifts_the_layers(pts, kx, ky):
    a = tio.terrain_from_points(pts, RES)
    moved = pts + [kx * RES, ky * RES, 0.0]
    b = tio.terrain_from_points(moved, RES)
    for name in LAYERS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert b.origin_m == (a.origin_m[0] + kx * RES, a.origin_m[1] + ky * RES)
    # in a fixed frame the per-cell layers move by (ky, kx) cells
    bounds = (-4.0, -4.0, 20.0, 20.0)
    fa = tio.terrain_from_points(pts, RES, bounds=bounds)
    fb = tio.terrain_from_points(moved, RES, bounds=bounds)
    ca = np.roll(fa.count, (ky, kx), axis=(0, 1))
    np.testing.assert_array_equal(ca, fb.count)
    m = fb.valid == MEASURED
    np.testing.assert_array_equal(np.roll(fa.elevation, (ky, kx), axis=(0, 1))[m], fb.elevation[m])


@PROP
@given(lattice_clouds(), st.floats(2.0, 12.0), st.floats(2.0, 12.0),
       st.integers(0, 10))
def test_count_sums_to_finite_points_in_bounds(pts, xmax, ymax, n_bad):
    bad = np.full((n_bad, 3), np.nan)
    bad[: n_bad // 2, 0] = np.inf
    cloud = np.vstack([pts, bad])
    bounds = (0.0, 0.0, xmax, ymax)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] < math.ceil(xmax / RES - 1e-9) * RES) & \
             (pts[:, 1] >= 0) & (pts[:, 1] < math.ceil(ymax / RES - 1e-9) * RES)
    if inside.sum() < tio.MIN_POINTS:
        with pytest.raises(DegenerateInput):
            tio.terrain_from_points(cloud, RES, bounds=bounds)
        return
    t = tio.terrain_from_points(cloud, RES, bounds=bounds)
    meta = t.metadata["ingest"]
    assert int(t.count.sum()) == int(inside.sum()) == meta["points_gridded"]
    assert meta["dropped_nonfinite"] == n_bad
    assert meta["dropped_outside"] == len(pts) - int(inside.sum())


@PROP
@given(lattice_clouds(), st.lists(st.sampled_from([np.nan, np.inf, -np.inf]), min_size=1,
                                  max_size=6), st.randoms(use_true_random=False))
def test_nan_rows_change_nothing_but_the_dropped_count(pts, bad_values, rnd):
    rows = []
    for v in bad_values:
        r = pts[rnd.randrange(len(pts))].copy()
        r[rnd.randrange(3)] = v
        rows.append(r)
    dirty = np.vstack([pts, rows])
    order = list(range(len(dirty)))
    rnd.shuffle(order)
    a = tio.terrain_from_points(pts, RES)
    b = tio.terrain_from_points(dirty[order], RES)
    layers_equal(a, b)
    assert a.metadata["ingest"]["dropped_nonfinite"] == 0
    assert b.metadata["ingest"]["dropped_nonfinite"] == len(bad_values)


# ---------------------------------------------------------------------------------------
# readers
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["las", "laz", "ply", "pcd", "xyz", "pts"])
def test_every_format_round_trips(tmp_path, rng, ext):
    pts = cell_points(20, 10, 2, rng, lambda x, y: 0.1 * x, x0=100.0, y0=200.0)
    f = tio.write_points(tmp_path / f"c.{ext}", pts)
    got, rep = tio.load_points(f, return_report=True)
    # PCD as open3d writes it is float32; LAS keeps 1 mm
    tol = {"las": 6e-4, "laz": 6e-4, "pcd": 1e-4}.get(ext, 1e-9)
    np.testing.assert_allclose(got, pts, atol=tol)
    assert rep.points_kept == len(pts) and rep.dropped_total == 0
    assert tio.terrain_from_points(got, RES).count.sum() == len(pts)


def test_open3d_keeps_nan_and_we_drop_and_count_them(tmp_path, rng):
    pts = cell_points(10, 10, 2, rng)
    pts[[3, 17, 42], 1] = np.nan
    pts[5, 2] = np.inf
    f = tio.write_points(tmp_path / "n.ply", pts)
    got, rep = tio.load_points(f, return_report=True)
    assert rep.dropped_nonfinite == 4 and len(got) == len(pts) - 4
    assert np.isfinite(got).all()


def test_las_classes_and_noise(tmp_path, rng):
    pts = cell_points(10, 10, 3, rng)
    cls = np.ones(len(pts), dtype=np.uint8)
    cls[::3] = 2
    cls[1::10] = 7
    f = tio.write_points(tmp_path / "c.las", pts, classification=cls)
    all_, rep = tio.load_points(f, return_report=True)
    assert rep.dropped_noise_class == int((cls == 7).sum()) == len(pts) - len(all_)
    ground, rep_g = tio.load_points(f, ground_only=True, return_report=True)
    assert len(ground) == int((cls == 2).sum())
    assert rep_g.class_counts == {int(c): int((cls == c).sum()) for c in np.unique(cls)}
    kept, _ = tio.load_points(f, drop_noise=False, return_report=True)
    assert len(kept) == len(pts)
    with pytest.raises(ConfigError):
        tio.load_points(tio.write_points(tmp_path / "c.ply", pts), ground_only=True)


def test_las_units_from_crs_and_override(tmp_path, rng):
    pyproj = pytest.importorskip("pyproj")
    pts = cell_points(10, 10, 2, rng, lambda x, y: 100.0 + 0 * x, x0=5000.0, y0=6000.0)
    # EPSG:2992 NAD83 / Oregon GIC Lambert (ft): international feet
    assert pyproj.CRS.from_epsg(2992).axis_info[0].unit_name in ("foot", "international foot")
    ft = tio.write_points(tmp_path / "ft.las", pts, epsg=2992)
    got, rep = tio.load_points(ft, return_report=True)
    np.testing.assert_allclose(got, pts * 0.3048, atol=1e-3)
    assert rep.scale_xy_m == pytest.approx(0.3048) and rep.units_source == "CRS record"
    raw = tio.load_points(ft, units="m")
    np.testing.assert_allclose(raw, pts, atol=1e-3)
    us = tio.load_points(ft, units="us-ft", z_units="m")
    np.testing.assert_allclose(us[:, :2], pts[:, :2] * 1200 / 3937, atol=1e-3)
    np.testing.assert_allclose(us[:, 2], pts[:, 2], atol=1e-3)
    plain = tio.write_points(tmp_path / "none.las", pts)
    _, rep0 = tio.load_points(plain, return_report=True)
    assert rep0.units_source == "assumed" and any("metres assumed" in n for n in rep0.notes)
    with pytest.raises(ConfigError, match="unknown units"):
        tio.load_points(ft, units="furlong")


def test_outlier_removal_and_voxel_downsampling(tmp_path, rng):
    pytest.importorskip("open3d")
    pts = cell_points(20, 20, 4, rng, noise=0.01)
    spike = np.array([[5.0, 5.0, 80.0]])
    f = tio.write_points(tmp_path / "o.ply", np.vstack([pts, spike]))
    clean, rep = tio.load_points(f, remove_outliers=True, return_report=True)
    assert rep.dropped_outliers >= 1 and clean[:, 2].max() < 1.0
    thin, rep_v = tio.load_points(f, voxel_m=1.0, return_report=True)
    # open3d's voxel grid starts half a voxel below the minimum: at most 11 x 11 + the spike
    assert rep_v.removed_by_voxel > 0 and len(thin) <= 11 * 11 + 1
    assert len(thin) + rep_v.removed_by_voxel == len(pts) + 1


# ---------------------------------------------------------------------------------------
# DEMs
# ---------------------------------------------------------------------------------------


def test_dem_row_order_nodata_and_origin(tmp_path):
    H, W = 12, 16
    arr = np.tile(np.arange(H, dtype=np.float32)[::-1, None], (1, W))  # row 0 (north) highest
    arr[5, 7] = -9999.0
    f = write_dem(tmp_path / "d.tif", arr, left=1000.0, top=2000.0, px=2.0, nodata=-9999.0)
    t = tio.terrain_from_dem(f)
    assert t.shape == (H, W) and t.resolution_m == 2.0
    assert t.origin_m == (1000.0, 2000.0 - 2.0 * H)
    np.testing.assert_allclose(t.elevation[0], 0.0)      # south row
    np.testing.assert_allclose(t.elevation[-1], H - 1)   # north row
    i_nd = H - 1 - 5
    assert t.valid[i_nd, 7] == FILLED and t.valid.sum() == (H * W - 1) * MEASURED + FILLED
    assert abs(t.elevation[i_nd, 7] - (H - 1 - 5)) < 1.0
    t_off = tio.terrain_from_dem(f, fill_holes=False)
    assert t_off.valid[i_nd, 7] == UNKNOWN and np.isnan(t_off.elevation[i_nd, 7])
    assert t.height_at(1000.0 + 15.0, 2000.0 - 1.0) == pytest.approx(H - 1, abs=1e-5)


def test_dem_in_feet_and_resampling(tmp_path):
    arr = np.full((10, 10), 328.084, dtype=np.float32)  # 100 m in international feet
    f = write_dem(tmp_path / "ft.tif", arr, left=0.0, top=100.0, px=10.0, crs="EPSG:2992")
    t = tio.terrain_from_dem(f)
    assert t.resolution_m == pytest.approx(3.048)
    np.testing.assert_allclose(t.elevation, 100.0, atol=1e-3)
    r = tio.terrain_from_dem(f, resolution_m=6.096)
    assert r.shape == (5, 5)


def test_dem_wall_is_an_obstacle(tmp_path):
    arr = np.zeros((30, 30), dtype=np.float32)
    arr[10:14, 10:14] = 2.0  # a 4 m block on 1 m pixels
    t = tio.terrain_from_dem(write_dem(tmp_path / "w.tif", arr))
    blk = np.zeros((30, 30), bool)
    blk[10:14, 10:14] = True
    blk = blk[::-1]
    assert t.obstacles[blk].all() and not t.obstacles[~blk].any()


# ---------------------------------------------------------------------------------------
# bad input: each a typed error with a clear message
# ---------------------------------------------------------------------------------------


def test_missing_directory_unknown_and_empty(tmp_path):
    with pytest.raises(PointCloudReadError, match="not found"):
        tio.load_points(tmp_path / "nope.las")
    d = tmp_path / "dir.ply"
    d.mkdir()
    with pytest.raises(PointCloudReadError, match="directory"):
        tio.load_points(d)
    (tmp_path / "cloud.txt").write_text("1 2 3\n")
    with pytest.raises(PointCloudReadError, match="unknown file type"):
        tio.load_points(tmp_path / "cloud.txt")
    for ext in ("ply", "pcd", "las", "laz", "xyz", "pts", "tif"):
        (tmp_path / f"zero.{ext}").write_bytes(b"")
        with pytest.raises(PointCloudReadError, match="empty"):
            tio.load_terrain_any(tmp_path / f"zero.{ext}")


@pytest.mark.parametrize("ext", ["ply", "pcd", "las"])
def test_truncated_files(tmp_path, rng, ext):
    pts = cell_points(20, 20, 5, rng)
    f = tio.write_points(tmp_path / f"t.{ext}", pts)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(PointCloudReadError, match="truncated"):
        tio.load_points(f)


@pytest.mark.parametrize("ext", ["ply", "pcd", "las", "laz", "xyz", "tif"])
def test_corrupted_files(tmp_path, rng, ext):
    f = tmp_path / f"junk.{ext}"
    f.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(PointCloudReadError):
        tio.load_terrain_any(f)


def test_las_header_declares_more_points_than_the_file_holds(tmp_path, rng):
    f = tio.write_points(tmp_path / "h.las", cell_points(10, 10, 2, rng))
    raw = bytearray(f.read_bytes())
    # LAS 1.2 header: legacy point count is a uint32 at byte 107
    raw[107:111] = (10**9).to_bytes(4, "little")
    f.write_bytes(bytes(raw))
    with pytest.raises(PointCloudReadError, match="declares 1,000,000,000 points"):
        tio.load_points(f)


def test_ply_header_declares_more_vertices_than_the_file_holds(tmp_path):
    f = tmp_path / "big.ply"
    f.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 50000000\n"
                  b"property double x\nproperty double y\nproperty double z\nend_header\n"
                  + bytes(240))
    with pytest.raises(PointCloudReadError, match="truncated"):
        tio.load_points(f)


def test_all_points_non_finite(tmp_path):
    pts = np.full((50, 3), np.nan)
    pts[::2, 0] = np.inf
    with pytest.raises(DegenerateInput, match="NaN, infinite"):
        tio.load_points(tio.write_points(tmp_path / "nan.ply", pts))
    with pytest.raises(DegenerateInput, match="NaN or infinite"):
        tio.terrain_from_points(pts, RES)


def test_too_few_points_and_one_cell(tmp_path):
    with pytest.raises(DegenerateInput, match="at least"):
        tio.terrain_from_points(np.array([[0.0, 0.0, 0.0], [3.0, 3.0, 1.0]]), RES)
    with pytest.raises(DegenerateInput, match="one"):
        tio.terrain_from_points(np.array([[0.1, 0.1, 0.0], [0.2, 0.3, 1.0], [0.4, 0.2, 2.0]]), RES)
    with pytest.raises(DegenerateInput, match="at least 2 x 2"):
        tio.terrain_from_points(np.array([[0.1, 0.1, 0.0], [5.2, 0.3, 1.0], [9.4, 0.2, 2.0]]), RES)
    f = tio.write_points(tmp_path / "two.xyz", np.array([[0.0, 0.0, 0.0], [3.0, 3.0, 1.0]]))
    with pytest.raises(DegenerateInput, match="at least 3"):
        tio.load_points(f)


@pytest.mark.parametrize("res", [0.0, -1.0, float("nan"), float("inf"), "fine"])
def test_invalid_resolution(rng, res):
    with pytest.raises(ConfigError, match="resolution"):
        tio.terrain_from_points(cell_points(4, 4, 2, rng), res)


def test_absurd_resolution_is_refused_before_allocating(rng):
    pts = cell_points(8, 8, 2, rng) * 1000.0  # a 4 km x 4 km cloud
    with pytest.raises(InputTooLarge, match="memory budget"):
        tio.terrain_from_points(pts, 1e-4)
    with pytest.raises(InputTooLarge):
        tio.terrain_from_points(pts, 1.0, memory_budget=1024**2)


def test_point_count_over_budget(tmp_path, rng):
    f = tio.write_points(tmp_path / "b.las", cell_points(20, 20, 5, rng))
    with pytest.raises(InputTooLarge, match="declares 2,000 points"):
        tio.load_points(f, memory_budget=10_000)


def test_dem_all_nodata(tmp_path):
    f = write_dem(tmp_path / "nd.tif", np.full((8, 8), -9999.0), nodata=-9999.0)
    with pytest.raises(DegenerateInput, match="nodata"):
        tio.terrain_from_dem(f)


def test_degree_crs_is_refused(tmp_path, rng):
    pytest.importorskip("pyproj")
    pts = cell_points(10, 10, 2, rng, x0=-123.0, y0=44.0, res=0.0001)
    f = tio.write_points(tmp_path / "geo.las", pts, scale_m=1e-7, epsg=4326)
    with pytest.raises(DegenerateInput, match="reproject"):
        tio.load_points(f)
    d = write_dem(tmp_path / "geo.tif", np.zeros((8, 8)), left=-123.0, top=44.0, px=0.001,
                  crs="EPSG:4326")
    with pytest.raises(DegenerateInput, match="reproject"):
        tio.terrain_from_dem(d)
    with pytest.raises(DegenerateInput, match="reproject"):
        tio.load_points(f, units="degree")


def test_load_terrain_any(tmp_path, rng):
    pts = cell_points(10, 10, 3, rng)
    cloud = tio.write_points(tmp_path / "a.ply", pts)
    t = tio.load_terrain_any(cloud, resolution_m=RES)
    saved = t.save(tmp_path / "a.npz")
    back = tio.load_terrain_any(saved)
    layers_equal(t, back)
    assert tio.load_terrain_any(t) is t
    dem = write_dem(tmp_path / "a.tif", np.zeros((6, 6)))
    assert tio.load_terrain_any(dem).shape == (6, 6)


# The import rules (heavy readers only in the ingestion module, nothing heavy at import
# time) are one table in tests/test_cli_and_architecture.py::test_import_boundaries.


# ---------------------------------------------------------------------------------------
# the real Autzen tiles (../shared/data/lidar)
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def autzen_feet(lidar_dir):
    f = lidar_dir / "autzen_trim.las"
    pts, rep = tio.load_points(f, return_report=True)
    return f, pts, rep


def test_feet_tile_comes_out_in_metres(autzen_feet):
    f, pts, rep = autzen_feet
    assert rep.units_xy == "foot" and rep.scale_z_m == pytest.approx(0.3048)
    assert rep.points_kept == rep.points_in_file == len(pts)
    # README: z 406.3 to 520.5 ft = 123.8 to 158.7 m; extent about 359 m x 172 m
    assert 123.0 < pts[:, 2].min() < 125.0 and 157.5 < pts[:, 2].max() < 160.0
    span = pts.max(axis=0) - pts.min(axis=0)
    assert 350 < span[0] < 370 and 165 < span[1] < 180
    t = tio.terrain_from_points(pts, 1.0, report=rep)
    e = t.elevation[np.isfinite(t.elevation)]
    assert 123.0 < e.min() < 126.0 and 145.0 < e.max() < 160.0
    assert t.metadata["ingest"]["load"]["units_xy"] == "foot"
    ground = tio.load_points(f, ground_only=True)
    assert len(ground) == rep.class_counts[2]


def test_metre_tile(lidar_dir):
    pts, rep = tio.load_points(lidar_dir / "autzen-utm.las", return_report=True)
    assert rep.units_xy == "metre" and "UTM zone 10N" in (rep.crs or "")
    assert 123.5 < pts[:, 2].min() < 124.5 and 178.0 < pts[:, 2].max() < 179.0


def test_feet_tile_obstacles_where_buildings_and_trees_are(autzen_feet):
    """Independent truth from the file's own classes: cells holding points more than
    2.5 m above the ground-class surface (roofs, crowns) are obstacles; cells of ground
    returns on bare, flat ground are not."""
    f, pts, rep = autzen_feet
    laspy = pytest.importorskip("laspy")
    cls = np.asarray(laspy.read(str(f)).classification)
    ground = tio.terrain_from_points(pts[cls == 2], 2.0, max_object_m=0, max_fill_m=20.0)
    hag = pts[:, 2] - ground.height_at(pts[:, 0], pts[:, 1])
    t = tio.terrain_from_points(pts, 1.0)
    i, j = t.world_to_cell(pts[:, 0], pts[:, 1])
    flat = i * t.width + j
    tall = np.zeros(t.height * t.width, bool)
    tall[flat[hag > 2.5]] = True
    not_bare = np.zeros_like(tall)
    not_bare[flat[(cls != 2) | (np.abs(hag) > 0.15)]] = True
    bare = ~not_bare & (np.bincount(flat, minlength=tall.size) >= 2)
    ob = t.obstacles.ravel()
    assert tall.sum() > 1000 and bare.sum() > 200
    assert ob[tall].mean() > 0.9
    assert ob[bare].mean() < 0.05


def test_a_path_is_planned_across_the_feet_tile(autzen_feet):
    pytest.importorskip("adp_ti.planner")
    from scipy import ndimage

    import adp_ti

    _, pts, rep = autzen_feet
    t = tio.terrain_from_points(pts, 1.0, report=rep)
    free = (t.valid == MEASURED) & (t.obstacle_distance_m > 6.0)
    lab, _ = ndimage.label(free)
    biggest = np.argmax(np.bincount(lab.ravel())[1:]) + 1
    ii, jj = np.nonzero(lab == biggest)
    xs, ys = t.cell_centres()
    X, Y = xs[jj], ys[ii]
    k0 = int(np.argmin(X))
    d = np.hypot(X - X[k0], Y - Y[k0])
    k1 = int(np.argmin(np.abs(d - 60.0)))
    start, goal = (X[k0], Y[k0], 0.0), (X[k1], Y[k1], 0.0)
    res = adp_ti.Planner(t, max_time_s=30.0).plan(start, goal)
    assert res.ok, f"{res.status}: {res.message}"
    poses = res.path.poses
    np.testing.assert_allclose(poses[0, :2], start[:2], atol=1e-6)
    assert np.hypot(*(poses[-1, :2] - np.asarray(goal[:2]))) < 1.0
    pi, pj = t.world_to_cell(poses[:, 0], poses[:, 1])
    assert not t.obstacles[pi, pj].any() and np.all(t.valid[pi, pj] != UNKNOWN)


# ---------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------


def _runner():
    from typer.testing import CliRunner

    from adp_ti.cli import app

    return CliRunner(), app


def test_cli_ingest_success(tmp_path, rng):
    pytest.importorskip("matplotlib")
    runner, app = _runner()
    pts = _flat_with_box(rng, 9.0, 11.0, 9.0, 11.0, 1.0)
    src = tio.write_points(tmp_path / "box.las", pts)
    out, png = tmp_path / "t.npz", tmp_path / "t.png"
    r = runner.invoke(app, ["ingest", str(src), "--resolution", "0.5", "--out", str(out),
                            "--plot", str(png)])
    assert r.exit_code == 0, r.output
    for word in ("points in file", "dropped", "grid", "measured", "filled", "obstacle",
                 "elevation"):
        assert word in r.output
    t = Terrain.load(out)
    assert t.shape == (40, 40) and t.obstacles.any()
    assert png.stat().st_size > 1000
    assert not list(tmp_path.glob("*.part*"))


def test_cli_ingest_bad_input_is_one_line(tmp_path):
    runner, app = _runner()
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"not a ply file at all")
    out = tmp_path / "x.npz"
    r = runner.invoke(app, ["ingest", str(junk), "--out", str(out)])
    assert r.exit_code == 2
    err = (r.stderr if hasattr(r, "stderr") else r.output).strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: [READ_ERROR]")
    assert "Traceback" not in r.output
    assert not out.exists()


def test_terrain_io_is_a_thin_deprecated_re_export_nothing_inside_uses():
    """``adp_ti.terrain_io`` keeps older imports working (the same objects as
    ``adp_ti.io``), and no module of the package, notebook or other test imports it."""
    import ast
    from pathlib import Path

    import adp_ti.io
    import adp_ti.terrain_io as old

    assert old.__all__ and all(getattr(old, n) is getattr(adp_ti.io, n) for n in old.__all__)
    assert "deprecated" in old.__doc__
    repo = Path(__file__).resolve().parents[1]
    users = []
    for f in list((repo / "adp_ti").rglob("*.py")) + list((repo / "tests").glob("*.py")):
        if f.name in ("terrain_io.py", Path(__file__).name):
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [f"{node.module}.{a.name}" for a in node.names] if isinstance(node, ast.ImportFrom)
                     and node.module else [])
            if any("terrain_io" in n for n in names):
                users.append(f.relative_to(repo).as_posix())
    users += [f.name for f in (repo / "notebooks").glob("*.ipynb") if "terrain_io" in f.read_text()]
    assert not users, users
