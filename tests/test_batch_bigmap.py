"""Batches over a tiled map (issue 29, item 3): the processes and ray workers open the
same source (a VRT mosaic here) from its pickle, nothing of the map is copied per worker
or per task, queries go out by region, and every result equals the loop's."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest

pytest.importorskip("rasterio")

from adp_ti.batch import BatchResult, Query, plan_many  # noqa: E402
from adp_ti.batch import processes as P  # noqa: E402
from adp_ti.batch.processes import TILED_FILE, load_shared_terrain, region_order, share_terrain  # noqa: E402

OPTS = dict(max_expansions=3000)
TILE = 256


@pytest.fixture(scope="module")
def vrt(tmp_path_factory):
    from adp_ti.bench import terrain_data as td

    return td.write_mosaic(tmp_path_factory.mktemp("mosaic"), n=2, tile_shape=(600, 600), res=1.0, block=128)


def tiled(vrt):
    from adp_ti.io.dem_source import DemSource
    from adp_ti.model.tiled import TiledTerrain

    return TiledTerrain(DemSource(vrt, compute_block=256, max_object_m=8.0), tile_cells=TILE)


def mosaic_queries(terrain, n, seed=3, length=40.0):
    """``n`` straight-ish queries of ``length`` m anywhere on the map (seams included)."""
    x0, x1, y0, y1 = terrain.extent_m
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        cx, cy = rng.uniform(x0 + 60, x1 - 60), rng.uniform(y0 + 60, y1 - 60)
        a = float(rng.uniform(-math.pi, math.pi))
        h = 0.5 * length
        out.append(Query(f"m{k:03d}", (cx - h * math.cos(a), cy - h * math.sin(a), a),
                         (cx + h * math.cos(a), cy + h * math.sin(a), a)))
    return out


def loop(terrain, queries):
    from adp_ti.planner import Planner

    p = Planner(terrain, **OPTS)
    return [BatchResult.from_plan(q, p.plan(q.start, q.goal)) for q in queries]


def same(ref, got):
    assert [r.id for r in got] == [r.id for r in ref]
    for a, b in zip(ref, got):
        assert (a.status, a.expansions) == (b.status, b.expansions), (a.id, a.status, b.status, b.error_msg)
        if a.poses is not None or b.poses is not None:
            assert np.array_equal(a.poses, b.poses), a.id
        if a.ok:
            assert math.isclose(a.cost, b.cost, rel_tol=1e-12), (a.id, a.cost, b.cost)


@pytest.fixture(scope="module")
def queries(vrt):
    return mosaic_queries(tiled(vrt), 10)


@pytest.fixture(scope="module")
def reference(vrt, queries):
    return loop(tiled(vrt), queries)


def test_a_tiled_terrain_is_shared_as_its_source_not_its_cells(vrt, tmp_path):
    t = tiled(vrt)
    t.window("elevation", 0, 300, 0, 300)  # a warm cache is not shipped either
    share_terrain(t, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [TILED_FILE]
    assert (tmp_path / TILED_FILE).stat().st_size < 64 * 1024  # 1.44 M cells: a few KiB
    back = load_shared_terrain(tmp_path)
    assert type(back) is type(t) and back.shape == t.shape and back.tile == t.tile
    assert back.cache_info()["tiles"] == 0 and back.source.spec() == t.source.spec()
    np.testing.assert_array_equal(back.window("elevation_filled", 590, 610, 590, 610),
                                  t.window("elevation_filled", 590, 610, 590, 610))


def test_a_tiled_in_memory_map_is_memory_mapped(tmp_path):
    from adp_ti import scenes
    from adp_ti.model.tiled import TiledTerrain
    from adp_ti.model.tiles import ArraySource

    dense = scenes.small_scene("low", 1)
    t = TiledTerrain(dense, tile_cells=32)
    share_terrain(t, tmp_path)
    assert (tmp_path / "elevation.npy").is_file() and len(pickle.dumps(t.source.terrain)) > \
        (tmp_path / TILED_FILE).stat().st_size  # the cells are in the .npy files, not the pickle
    back = load_shared_terrain(tmp_path)
    assert isinstance(back.source, ArraySource) and back.tile == 32
    assert isinstance(back.source.terrain.elevation.base, np.memmap)
    np.testing.assert_array_equal(back.window("blocked", 0, 60, 0, 60), t.window("blocked", 0, 60, 0, 60))


def test_queries_go_out_by_region(vrt):
    t = tiled(vrt)
    qs = mosaic_queries(t, 60, seed=9)
    order = region_order(t, qs)
    assert sorted(order) == list(range(len(qs)))
    x0, _, y0, _ = t.extent_m

    def tile_of(q):
        x = 0.5 * (q.start[0] + q.goal[0])
        y = 0.5 * (q.start[1] + q.goal[1])
        return int((y - y0) // TILE), int((x - x0) // TILE)

    tiles = [tile_of(qs[k]) for k in order]
    runs = sum(1 for a, b in zip(tiles, tiles[1:]) if a != b) + 1
    assert runs == len(set(tiles))  # each tile's queries handed out together
    assert runs < sum(1 for a, b in zip(map(tile_of, qs), map(tile_of, qs[1:])) if a != b) + 1
    from adp_ti import scenes

    dense = scenes.small_scene("low", 1)
    assert region_order(dense, qs[:5]) == list(range(5))  # an in-memory map: query order


def test_processes_workers_open_the_mosaic_and_equal_the_loop(vrt, queries, reference):
    got = plan_many(tiled(vrt), queries, engine="processes", workers=2, chunk_size=2, progress=False,
                    caller_plans=False, **OPTS)
    same(reference, got)


def test_the_hybrid_engine_on_the_mosaic_equals_the_loop(vrt, queries, reference, monkeypatch):
    monkeypatch.setattr(P, "workers_to_start", lambda work, k, s, c: k)  # a worker joins
    monkeypatch.setattr(P, "STOP_LATE_WORKERS", False)
    got = plan_many(tiled(vrt), queries, engine="processes", workers=1, chunk_size=1, progress=False, **OPTS)
    same(reference, got)
    assert P.last_stats["caller_queries"] >= 1


def test_a_missing_mosaic_is_a_typed_error_in_the_workers(vrt, tmp_path):
    """A source the workers cannot open (moved after the terrain was opened) stops the
    batch with the source's own one-line error, not a traceback from a worker."""
    import shutil

    from adp_ti.errors import AdpError

    folder = tmp_path / "moved"
    shutil.copytree(vrt.parent, folder)
    t = tiled(folder / vrt.name)
    shutil.rmtree(folder)
    with pytest.raises(AdpError) as info:
        plan_many(t, mosaic_queries(t, 2), engine="processes", workers=1, progress=False, caller_plans=False,
                  **OPTS)
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_ray_actors_open_the_mosaic_and_equal_the_loop(vrt, queries, reference):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error")
    try:
        got = plan_many(tiled(vrt), queries, engine="ray", workers=2, chunk_size=2, progress=False, **OPTS)
    finally:
        ray.shutdown()
    same(reference, got)


@pytest.mark.slow
def test_256_queries_over_the_mosaic_equal_the_loop(vrt):
    t = tiled(vrt)
    qs = mosaic_queries(t, 256, seed=21)
    ref = loop(tiled(vrt), qs)
    same(ref, plan_many(tiled(vrt), qs, engine="processes", workers=2, progress=False, **OPTS))
    same(ref, plan_many(tiled(vrt), qs, engine="processes", workers=2, progress=False, caller_plans=False,
                        **OPTS))


def test_the_manifest_fingerprints_a_tiled_map_without_reading_it(vrt, tmp_path):
    """``adp-ti batch`` writes a manifest with the terrain's fingerprint: of a tiled map
    it is its source's spec and files, no tile made (it hashed every layer, which a map
    too large to hold refused with a traceback); another file changes it."""
    import shutil

    from adp_ti.batch.records import terrain_fingerprint
    from adp_ti.model.tiled import TiledTerrain
    from adp_ti.scenes import paper_scene

    t = tiled(vrt)
    f = terrain_fingerprint(t)
    assert t.cache_info()["tiles_made"] == 0
    assert terrain_fingerprint(tiled(vrt)) == f  # the same map opened again
    other = tmp_path / "copy"
    shutil.copytree(vrt.parent, other)
    tile0 = sorted(other.glob("*.tif"))[0]
    tile0.write_bytes(tile0.read_bytes())  # the same bytes, a newer file
    moved = tiled(other / vrt.name)
    assert terrain_fingerprint(moved) != f
    # an in-memory source: the terrain it holds
    p = paper_scene("low")
    assert terrain_fingerprint(TiledTerrain(p)) == terrain_fingerprint(TiledTerrain(p, tile_cells=32))
    assert terrain_fingerprint(TiledTerrain(p)) != terrain_fingerprint(TiledTerrain(paper_scene("high")))


def test_the_batch_command_plans_on_a_tiled_map(vrt, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from adp_ti.cli import app
    from adp_ti.io import specs

    monkeypatch.setattr(specs, "TILED_ABOVE_CELLS", 1000)  # open the 1,200 x 1,200 mosaic by tiles
    q = tmp_path / "q.csv"
    q.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                 "a,500300,4200300,45,500340,4200340,45\n")
    out = tmp_path / "r.jsonl"
    r = CliRunner().invoke(app, ["batch", "run", str(q), "--terrain", str(vrt), "--out", str(out),
                                 "--max-expansions", "3000"])
    assert r.exit_code in (0, 1), r.output
    assert "Traceback" not in r.output
    lines = out.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[1])["id"] == "a"
