"""A terrain read by tiles plans exactly as the same map held whole.

:class:`~adp_ti.model.tiled.TiledTerrain` derives its layers tile by tile (with halos)
and the Taichi evaluator reads it through an atlas of tiles with a page table
(:mod:`adp_ti.evaluation.atlas`).  These tests hold the two forms to the same numbers:
layers cell for cell, kernel outputs bit for bit, and whole searches (paths, costs,
expansions, statuses) on the paper scenes and a hilly map, with a cache small enough to
evict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import Planner, Terrain
from adp_ti.batch.query import make_queries
from adp_ti.errors import InputTooLarge
from adp_ti.model.terrain import FAR_M, OBSTACLE_HORIZON_M, UNKNOWN, bilinear
from adp_ti.model.tiled import TiledTerrain
from adp_ti.scenes import hills_scene, paper_scene


def _rough_map(seed=0, H=150, W=230, res=0.5) -> Terrain:
    """Hills, obstacles, a hole of unknown cells, uncertainty: every layer non-trivial."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W] * res
    z = 2.0 * np.sin(x / 9.0) * np.cos(y / 13.0) + 0.05 * rng.standard_normal((H, W))
    obst = np.zeros((H, W), bool)
    obst[40:46, 60:90] = True
    obst[100:104, 150:153] = True
    valid = np.ones((H, W), np.uint8)
    valid[10:30, 180:215] = UNKNOWN
    z[valid == UNKNOWN] = np.nan
    unc = np.clip(rng.uniform(0, 0.4, (H, W)), 0, 1).astype(np.float32)
    return Terrain(z.astype(np.float32), res, origin_m=(500_000.0, 4_200_000.0), obstacles=obst,
                   uncertainty=unc, valid=valid, name="rough")


def test_layers_equal_the_whole_map_cell_for_cell():
    t = _rough_map()
    tt = TiledTerrain(t, tile_cells=32)
    for name in ("elevation_filled", "blocked", "obstacle_distance_m", "uncertainty", "obstacles"):
        whole = np.asarray(getattr(t, name))
        np.testing.assert_array_equal(np.asarray(getattr(tt, name)), whole, err_msg=name)
        np.testing.assert_array_equal(getattr(tt, name)[17:101, 33:190], whole[17:101, 33:190])
    rng = np.random.default_rng(3)
    r, c = rng.integers(0, t.height, 500), rng.integers(0, t.width, 500)
    np.testing.assert_array_equal(tt.blocked[r, c], t.blocked[r, c])
    x0, x1, y0, y1 = t.extent_m
    px, py = rng.uniform(x0 - 3, x1 + 3, 800), rng.uniform(y0 - 3, y1 + 3, 800)
    np.testing.assert_array_equal(tt.height_at(px, py), t.height_at(px, py))
    np.testing.assert_array_equal(tt.obstacle_distance_at(px, py), t.obstacle_distance_at(px, py))
    # the tiles were made on demand, each once
    assert tt.cache_info()["tiles_made"] == tt.n_tiles[0] * tt.n_tiles[1]


def test_obstacle_distance_has_a_horizon():
    """Beyond OBSTACLE_HORIZON_M a cell reads FAR_M, whole or tiled."""
    n = int(2 * OBSTACLE_HORIZON_M / 1.0) + 40
    obst = np.zeros((20, n), bool)
    obst[:, 0] = True
    t = Terrain(np.zeros((20, n), np.float32), 1.0, obstacles=obst)
    d = t.obstacle_distance_m[0]
    assert d[10] == pytest.approx(10.0)
    assert d[int(OBSTACLE_HORIZON_M)] == pytest.approx(OBSTACLE_HORIZON_M)
    assert np.all(d[int(OBSTACLE_HORIZON_M) + 1:] == FAR_M)
    np.testing.assert_array_equal(np.asarray(TiledTerrain(t, tile_cells=16).obstacle_distance_m),
                                  t.obstacle_distance_m)


def test_paged_kernels_equal_dense_bit_for_bit():
    from adp_ti.evaluation.taichi_evaluator import Evaluator

    t = _rough_map(1)
    dense, paged = Evaluator(t), Evaluator(TiledTerrain(t, tile_cells=32))
    assert paged.paged and not dense.paged and paged.z_ref == dense.z_ref
    rng = np.random.default_rng(5)
    x0, x1, y0, y1 = t.extent_m
    P = np.stack([rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300), rng.uniform(-3.1, 3.1, 300)], 1)
    g, s = rng.choice([-1.0, 1.0], 300), rng.uniform(-0.5, 0.5, 300)
    a = dense.evaluate(P, gear=g, steer=s, reverse=P[:, 0] > 0.5 * (x0 + x1))
    b = paged.evaluate(P, gear=g, steer=s, reverse=P[:, 0] > 0.5 * (x0 + x1))
    assert a.valid.any() and (~a.valid).any()
    for f in ("end_poses", "reason", "fail_step", "end_pitch", "end_roll", "min_clearance", "terms"):
        np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f)
    pa, pb = dense.evaluate_path(P), paged.evaluate_path(P)
    for f in ("reason", "z_m", "pitch_rad", "roll_rad", "forces_n", "clearance_m", "obstacle_dist_m", "terms"):
        np.testing.assert_array_equal(getattr(pb, f), getattr(pa, f), err_msg=f)
    rows, cols = rng.integers(0, t.height, 400), rng.integers(0, t.width, 400)
    np.testing.assert_array_equal(paged.soft_walls(rows, cols), dense.soft_walls(rows, cols))
    np.testing.assert_array_equal(paged.soft_walls_tile(3, 90, 40, 200), dense.soft_walls_tile(3, 90, 40, 200))
    assert paged.paging_stats()["tiles_paged"] > 4


def _same_plans(whole: Terrain, tiled: TiledTerrain, queries, **kw):
    pa, pb = Planner(whole, **kw), Planner(tiled, **kw)
    for s, g in queries:
        a, b = pa.plan(s, g), pb.plan(s, g)
        assert (a.status, a.stats["expansions"]) == (b.status, b.stats["expansions"]), (s, g)
        if a.path is None:
            assert b.path is None
            continue
        np.testing.assert_array_equal(b.path.poses, a.path.poses)
        assert b.path.cost(a.weights) == a.path.cost(a.weights)
    return pb


@pytest.mark.parametrize("density", ["low", "high"])
def test_tiled_planner_equals_whole_map_on_the_paper_scenes(density):
    t = paper_scene(density=density)
    qs = make_queries(t, 6, seed=4)
    queries = [(q.start, q.goal) for q in qs]
    queries.append(((6.0, 6.0, math.radians(45)), (92.0, 142.0, math.radians(90))))
    # tiny tiles and budgets: the atlas (0.5 MiB, 17 slots) and the tile cache (0.6 MiB,
    # 43 of the 70 tiles) both evict
    tt = TiledTerrain(t, tile_cells=32, cache_mb=0.6, atlas_mb=0.5)
    pb = _same_plans(t, tt, queries)
    assert pb.evaluator.paging_stats()["tiles_evicted"] > 0
    assert tt.cache_info()["tiles_evicted"] > 0


def test_tiled_planner_equals_whole_map_on_a_hilly_map():
    t = hills_scene(size_m=600.0, res=1.0, seed=2)
    queries = [((50.0, 60.0, 0.3), (520.0, 480.0, 1.2)), ((300.0, 40.0, 1.57), (310.0, 560.0, 1.57))]
    _same_plans(t, TiledTerrain(t, tile_cells=64), queries, max_expansions=4000)


@pytest.mark.slow
def test_tiled_planner_equals_whole_map_on_the_2km_hills():
    t = hills_scene()
    queries = [((100.0, 100.0, 0.5), (1700.0, 1650.0, 0.8))]
    _same_plans(t, TiledTerrain(t), queries)


def test_a_budget_smaller_than_one_tile_is_refused():
    t = paper_scene()
    with pytest.raises(InputTooLarge, match="tile-cache budget"):
        TiledTerrain(t, tile_cells=256, cache_mb=0.5)


def test_whole_layer_refused_beyond_the_budget():
    t = paper_scene()
    tt = TiledTerrain(t, tile_cells=32, cache_mb=0.1)
    with pytest.raises(InputTooLarge, match="read a window"):
        np.asarray(tt.elevation_filled)
    assert tt.elevation_filled[0:10, 0:10].shape == (10, 10)


def test_a_tiled_terrain_pickles_without_its_cache():
    import pickle

    t = paper_scene()
    tt = TiledTerrain(t, tile_cells=64)
    _ = tt.blocked[0:100, 0:100]
    assert tt.cache_info()["tiles"] > 0
    back = pickle.loads(pickle.dumps(tt))
    assert back.cache_info()["tiles"] == 0
    np.testing.assert_array_equal(back.blocked[10:250, 5:190], t.blocked[10:250, 5:190])


@pytest.fixture
def small_dem(tmp_path):
    pytest.importorskip("rasterio")
    from adp_ti.bench.terrain_data import write_dem

    return write_dem(tmp_path / "dem.tif", (300, 340), 1.0, (500000.0, 4200000.0), block=128,
                     progress=False)


def test_specs_open_large_dems_by_tiles_and_plan_alike(small_dem, monkeypatch):
    from adp_ti.io import specs

    whole = specs.load_terrain_spec(str(small_dem))
    assert isinstance(whole, Terrain)
    monkeypatch.setattr(specs, "TILED_ABOVE_CELLS", 1000)
    tiled = specs.load_terrain_spec(str(small_dem))
    assert isinstance(tiled, TiledTerrain) and tiled.crs_wkt and tiled.shape == whole.shape
    s, g = (500040.0, 4200050.0, 0.4), (500290.0, 4200240.0, 1.2)
    a, b = Planner(whole).plan(s, g), Planner(tiled).plan(s, g)
    assert a.ok and (a.status, a.stats["expansions"]) == (b.status, b.stats["expansions"])
    np.testing.assert_array_equal(b.path.poses, a.path.poses)


def test_plan_prints_where_the_set_up_went_and_doctor_the_budget(small_dem, monkeypatch, tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app
    from adp_ti.io import specs

    monkeypatch.setattr(specs, "TILED_ABOVE_CELLS", 1000)
    r = CliRunner().invoke(app, ["plan", "--terrain", str(small_dem), "--start", "500040,4200050,20",
                                 "--goal", "500290,4200240,70", "--out", str(tmp_path / "p.json")])
    assert r.exit_code == 0, r.output
    line = next(ln for ln in r.output.splitlines() if ln.startswith("set-up"))
    assert "open" in line and "planner" in line and "tiles of 256 x 256 made" in line and "paged" in line
    monkeypatch.setenv("ADP_TI_TILE_CACHE_MB", "300")
    d = CliRunner().invoke(app, ["doctor"])
    assert "tile cache        300 MiB" in d.output


def test_the_crs_survives_a_store_a_tiled_plan_and_a_geopackage(small_dem, tmp_path):
    """DEM -> tile store -> --terrain STORE -> GeoPackage in the DEM's CRS; the store plans
    as the DEM read whole."""
    pyogrio = pytest.importorskip("pyogrio")
    from typer.testing import CliRunner

    from adp_ti.cli import app
    from adp_ti.io import specs
    from adp_ti.io.dem_source import DemSource
    from adp_ti.io.tilestore import store_from_source

    store = tmp_path / "store"
    store_from_source(DemSource(small_dem), store, progress=False)
    tiled = specs.load_terrain_spec(str(store))
    assert isinstance(tiled, TiledTerrain)
    whole = specs.load_terrain_spec(str(small_dem))
    s, g = (500040.0, 4200050.0, 0.4), (500290.0, 4200240.0, 1.2)
    a, b = Planner(whole).plan(s, g), Planner(tiled).plan(s, g)
    assert a.ok and a.stats["expansions"] == b.stats["expansions"]
    np.testing.assert_array_equal(b.path.poses, a.path.poses)
    out = tmp_path / "p.gpkg"
    r = CliRunner().invoke(app, ["plan", "--terrain", str(store), "--start", "500040,4200050,20",
                                 "--goal", "500290,4200240,70", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "tiles of" in r.output
    from pyproj import CRS

    assert CRS.from_user_input(pyogrio.read_info(str(out))["crs"]) == CRS.from_wkt(whole.crs_wkt)


def test_the_float64_reference_reads_a_tiled_terrain_as_the_whole_map():
    """The NumPy reference evaluator (adp_ti/reference) on a TiledTerrain equals itself on
    the Terrain held whole, so it is the paged kernels' reference as it is the dense ones'
    (and paged = dense bit for bit, test_paged_kernels_equal_dense_bit_for_bit)."""
    from adp_ti.reference.evaluator import NumpyEvaluator

    t = _rough_map(2)
    a, b = NumpyEvaluator(t), NumpyEvaluator(TiledTerrain(t, tile_cells=32))
    rng = np.random.default_rng(7)
    x0, x1, y0, y1 = t.extent_m
    P = np.stack([rng.uniform(x0, x1, 40), rng.uniform(y0, y1, 40), rng.uniform(-3.1, 3.1, 40)], 1)
    ra, rb = a.evaluate(P), b.evaluate(P)
    assert ra.valid.any() and (~ra.valid).any()
    for f in ("end_poses", "reason", "end_pitch", "end_roll", "min_clearance", "terms"):
        np.testing.assert_array_equal(getattr(rb, f), getattr(ra, f), err_msg=f)
    pa, pb = a.evaluate_path(P), b.evaluate_path(P)
    for f in ("reason", "z_m", "pitch_rad", "roll_rad", "clearance_m", "obstacle_dist_m", "terms"):
        np.testing.assert_array_equal(getattr(pb, f), getattr(pa, f), err_msg=f)
    r, c = rng.integers(0, t.height, 60), rng.integers(0, t.width, 60)
    np.testing.assert_array_equal(b.soft_walls(r, c), a.soft_walls(r, c))


def test_a_path_across_mosaic_seams_equals_the_one_raster(tmp_path, monkeypatch):
    """A 2 x 2 VRT mosaic of an analytic surface and the same surface as one raster plan
    the same path across both seams (tiles read by window, layers made per tile)."""
    pytest.importorskip("rasterio")
    from adp_ti.bench import terrain_data as td
    from adp_ti.io import specs

    ox, oy = td.ORIGIN_M
    vrt = td.write_mosaic(tmp_path / "m", n=2, tile_shape=(160, 160), res=1.0, block=64, progress=False)
    one = td.write_dem(tmp_path / "one.tif", (320, 320), 1.0, td.ORIGIN_M, block=64, progress=False)
    monkeypatch.setattr(specs, "TILED_ABOVE_CELLS", 1000)
    a_t, b_t = specs.load_terrain_spec(str(vrt)), specs.load_terrain_spec(str(one))
    assert isinstance(a_t, TiledTerrain) and a_t.shape == b_t.shape == (320, 320)
    s, g = (ox + 40.0, oy + 50.0, 0.7), (ox + 280.0, oy + 270.0, 0.8)
    a, b = Planner(a_t).plan(s, g), Planner(b_t).plan(s, g)
    assert a.ok, a.message
    xs = a.path.poses[:, 0] - ox
    assert xs.min() < 160.0 < xs.max()  # it crosses the seams
    assert a.stats["expansions"] == b.stats["expansions"]
    np.testing.assert_array_equal(a.path.poses, b.path.poses)
    np.testing.assert_array_equal(a.path.z_m, b.path.z_m)
    # away from the obstacle blocks the heights are the surface's (bilinear of 1 m cells)
    far = td.blocks_z(a.path.poses[:, 0], a.path.poses[:, 1]) == 0
    z = td.surface_z(a.path.poses[far, 0], a.path.poses[far, 1])
    assert np.abs(a.path.z_m[far] - z).max() < 0.05


def test_the_windowed_dem_reader_refuses_what_the_whole_read_refuses(tmp_path):
    """One frame check for both DEM readers (adp_ti.io.dem.raster_frame): a 1e-9 m pixel
    is one line from either, not a halo of billions of cells."""
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    from adp_ti.errors import DegenerateInput
    from adp_ti.io.dem import terrain_from_dem
    from adp_ti.io.dem_source import DemSource

    p = tmp_path / "tiny.tif"
    with rasterio.open(p, "w", driver="GTiff", width=20, height=20, count=1, dtype="float32",
                       crs="EPSG:32610", transform=from_origin(500000, 4200000, 1e-9, 1e-9)) as ds:
        ds.write(np.zeros((1, 20, 20), np.float32))
    for read in (DemSource, terrain_from_dem):
        with pytest.raises(DegenerateInput, match="pixel size is 1e-09 x 1e-09 m"):
            read(p)
