"""Cost that grows with the query: the chunked closed set, the windowed heuristic, the
goal zone, budgets that count all of a query's time, shared planners and the local
batch engine (issues 8, 9, 11)."""

from __future__ import annotations

from conftest import cost_left_and_h

import math
import threading
import time

import numpy as np
import pytest

from adp_ti import Terrain, Vehicle
from adp_ti.batch.local import run_local
from adp_ti.planner import Planner, Status
from adp_ti.scenes import generate_scene, paper_scene, small_scene
from adp_ti.search import ChunkedBins, DenseBins


def _pairs(planner, n, seed, min_dist=15.0, max_dist=math.inf):
    t = planner.terrain
    x0, x1, y0, y1 = t.extent_m
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        c = np.stack([rng.uniform(x0 + 4, x1 - 4, 64), rng.uniform(y0 + 4, y1 - 4, 64),
                      rng.uniform(-math.pi, math.pi, 64)], 1)
        ok = c[planner.evaluator.evaluate_path(c).valid]
        for k in range(0, ok.shape[0] - 1, 2):
            d = math.hypot(*(ok[k, :2] - ok[k + 1, :2]))
            if min_dist <= d <= max_dist and len(out) < n:
                out.append((ok[k], ok[k + 1]))
    return out


@pytest.fixture(scope="module")
def paper_high():
    return paper_scene("high")


# ---- the closed set ---------------------------------------------------------------------


@pytest.mark.parametrize("directory", [True, False], ids=["directory", "dict"])
def test_chunked_slots_are_distinct_and_stable(directory, monkeypatch):
    if not directory:  # the dict that large maps use
        monkeypatch.setattr(ChunkedBins, "DIRECTORY_MAX", 0)
    rng = np.random.default_rng(0)
    nx, ny, nyaw = 37, 23, 72
    b = ChunkedBins(nx, ny, nyaw, zone_bins=1000)
    assert (b._dir is not None) == directory
    ix, iy, iyaw = rng.integers(0, nx, 5000), rng.integers(0, ny, 5000), rng.integers(0, nyaw, 5000)
    s1 = b.slots(ix, iy, iyaw)
    s2 = b.slots(ix, iy, iyaw)
    np.testing.assert_array_equal(s1, s2)  # a bin keeps its slot
    dense = (iy * nx + ix) * nyaw + iyaw
    # distinct bins <-> distinct slots
    assert len(set(zip(dense.tolist()))) == len(set(s1.tolist()))
    assert np.all(s1 < b.closed.shape[0])
    # the goal zone's block lies below every chunk
    assert b.zone0 == 0 and s1.min() >= 1000


@pytest.mark.parametrize("directory", [True, False], ids=["directory", "dict"])
def test_chunked_closed_set_plans_the_same_paths_as_the_dense_one(paper_high, directory, monkeypatch):
    if not directory:
        monkeypatch.setattr(ChunkedBins, "DIRECTORY_MAX", 0)
    a = Planner(paper_high, closed_set="dense")
    b = Planner(paper_high, closed_set="chunked")
    for s, g in _pairs(a, 4, seed=5, min_dist=40.0):
        ra, rb = a.plan(s, g), b.plan(s, g)
        assert ra.status == rb.status
        assert ra.stats["expansions"] == rb.stats["expansions"]
        if ra.ok:
            np.testing.assert_array_equal(ra.path.poses, rb.path.poses)
            assert rb.stats["bins_allocated"] < paper_high.height * paper_high.width * 72 / 4


def test_dense_closed_set_refuses_huge_maps_with_the_fix_named():
    with pytest.raises(Exception, match="closed_set='chunked'"):
        DenseBins(4000, 4000, 72)  # a 2 km map at 0.5 m: 1.15 G bins


# ---- reaching the goal without shots (issue 11, item 2) ----------------------------------


@pytest.mark.parametrize("kw", [
    dict(weights=[1, 1, 0.01, 1, 1, 1, 1, 1]),  # the smallest weight the fuzzy net emits
    dict(shot_distance_m=0),
    dict(uncertainty=True),
])
def test_flat_empty_map_is_solved_without_the_shot(kw):
    unc = kw.pop("uncertainty", None)
    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0,
                uncertainty=np.full((40, 40), 9.0) if unc else None)
    r = Planner(t, **kw).plan((5, 5, 0), (30, 30, 1))
    assert r.ok, r.message
    end = r.path.poses[-1]
    assert math.hypot(end[0] - 30, end[1] - 30) <= 0.5 + 1e-6
    assert abs((end[2] - 1 + math.pi) % (2 * math.pi) - math.pi) <= math.radians(5) + 1e-6


# ---- the windowed heuristic ---------------------------------------------------------------


def test_windowed_heuristic_is_admissible_at_epsilon_one():
    """h(start) <= the cost found at eps = 1, on scenes larger than the query windows."""
    checked = 0
    for seed in (1, 2):
        t = generate_scene(90.0, 90.0, 0.5, density="low", seed=seed, name=f"w{seed}")
        pl = Planner(t, epsilon=1.0, max_time_s=10.0)
        pl.heuristics.SMALL_MAP_CELLS = 0  # windows even on this small map
        for s, g in _pairs(pl, 2, seed=seed, min_dist=10.0, max_dist=22.0):
            h = pl.heuristics.build(s, g, pl.weights_for(s, g)[0])
            assert h.cost_map.graph.window != (0, t.height, 0, t.width)  # a real window
            r = pl.plan(s, g)
            if not r.ok:
                continue
            hs = pl.heuristic(s, g, r.weights)
            assert 0 < hs <= r.path.cost(r.weights) + 1e-6
            checked += 1
    assert checked >= 2


def test_heuristic_without_soft_walls_is_admissible_along_the_path():
    t = small_scene("high", seed=2)
    pl = Planner(t, epsilon=1.0, terrain_walls=False)
    for s, g in _pairs(pl, 3, seed=9, min_dist=12.0):
        got = cost_left_and_h(pl, s, g)
        if got is None:
            continue
        _, after, h = got
        assert np.all(h <= after + 1e-6), (h - after).max()


def test_soft_walls_stay_out_of_a_far_away_query():
    t = generate_scene(300.0, 100.0, 0.5, density="low", seed=3, name="long")
    pl = Planner(t)
    pl.heuristics.SMALL_MAP_CELLS = 0  # windows even on this small map
    s, g = _pairs(pl, 1, seed=2, min_dist=10.0)[0]
    r = pl.plan(s, g)
    assert r.status in (Status.SUCCESS, Status.NO_VALID_PATH)
    assert pl.heuristics.soft_cells_evaluated < 0.6 * t.height * t.width


# ---- budgets ---------------------------------------------------------------------------


def test_too_fine_a_map_is_refused_with_the_fix_named():
    from adp_ti.errors import ConfigError

    t = Terrain(elevation=np.zeros((2000, 2000)), resolution_m=2e-3)  # 4 m x 4 m at 2 mm
    with pytest.raises(ConfigError, match="resample the terrain"):
        Planner(t)


def test_loose_clearance_bound_still_bounds(monkeypatch):
    """The square-filter bound used on very fine maps is never below the disc bound."""
    import adp_ti.evaluator as E

    rng = np.random.default_rng(4)
    z = rng.normal(0, 0.2, (60, 70)).cumsum(0) * 0.1
    exact = E.clearance_bound_layers(z, 0.5, 2.7)
    monkeypatch.setattr(E, "MAX_DISC_OFFSETS", 10)
    loose = E.clearance_bound_layers(z, 0.5, 2.7)
    np.testing.assert_array_equal(exact[0], loose[0])
    assert np.all(loose[2] >= exact[2] - 1e-5)


def test_max_time_counts_the_heuristic():
    """A budget the query's set-up alone exceeds: TIMED_OUT before the search, with the
    time it really took, and no one-point "path"."""
    t = Terrain(elevation=np.zeros((300, 300)), resolution_m=0.1)
    pl = Planner(t, max_time_s=1e-4)
    t0 = time.perf_counter()
    r = pl.plan((4, 4, 0), (26, 26, 0))
    wall = time.perf_counter() - t0
    assert r.status is Status.TIMED_OUT and "before the search" in r.message
    assert r.stats["expansions"] == 0
    assert 1e-4 < r.stats["time_total_s"] <= wall + 1e-3
    assert r.path is None and r.metrics == {}
    assert pl.plan((4, 4, 0), (26, 26, 0)).status is Status.TIMED_OUT  # every query


# ---- sharing ----------------------------------------------------------------------------


def test_a_planner_shared_by_threads_gives_the_sequential_answers():
    t = Terrain(elevation=np.zeros((80, 80)), resolution_m=1.0)
    p = Planner(t, nodes_per_launch=1).prepare()
    corners = [((5, 5, 0.0), (70, 70, 0.0)), ((70, 5, 3.0), (5, 70, 1.5)),
               ((5, 70, -1.0), (70, 5, 0.0)), ((70, 70, -2.5), (8, 8, -2.5))]
    alone = [p.plan(s, g) for s, g in corners]
    got = [None] * 4

    def work(i):
        got[i] = p.plan(*corners[i])

    th = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for x in th:
        x.start()
    for x in th:
        x.join(timeout=120)
    assert not any(x.is_alive() for x in th)
    for a, b in zip(alone, got):
        assert a.status == b.status
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)
            jumps = np.hypot(*np.diff(b.path.poses[:, :2], axis=0).T)
            assert jumps.max() <= p.evaluator.step_m * 1.001  # no jumps between poses


def test_weights_of_a_mode_see_the_planners_vehicle():
    t = small_scene("low", seed=1)
    stiff = Vehicle(max_pitch_rad=0.15, max_roll_rad=0.15)  # unevenness is relative to these
    a = Planner(t, mode="conveying").weights_for((5, 5, 0), (25, 25, 0))[0]
    b = Planner(t, vehicle=stiff, mode="conveying").weights_for((5, 5, 0), (25, 25, 0))[0]
    from adp_ti.weights import cost_weights

    want = cost_weights("conveying", terrain=t, start=(5, 5, 0), goal=(25, 25, 0), vehicle=stiff).vector
    np.testing.assert_allclose(b, want)
    assert not np.allclose(a, b)  # the vehicle changes the features, so the weights


# ---- the local engine --------------------------------------------------------------------


@pytest.mark.parametrize("max_active", [4, 1])
def test_local_engine_equals_planning_alone(paper_high, max_active):
    pl = Planner(paper_high)
    qs = _pairs(pl, 10, seed=11, min_dist=30.0)
    qs.append(((-5.0, 1.0, 0.0), (50.0, 50.0, 0.0)))  # a bad query among them (off the map)
    alone = [pl.plan(s, g) for s, g in qs]
    got = {}
    run_local(pl, qs, lambda i, r: got.__setitem__(i, r), max_active=max_active)
    assert sorted(got) == list(range(len(qs)))
    for i, a in enumerate(alone):
        b = got[i]
        assert a.status == b.status
        assert a.stats["expansions"] == b.stats["expansions"]
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)
    assert got[len(qs) - 1].status is not Status.SUCCESS


def test_local_engine_default_interleaves_on_a_gpu_only(monkeypatch):
    from adp_ti import runtime
    from adp_ti.batch import local

    monkeypatch.setattr(runtime, "info", lambda: {"arch": "x64"})
    assert local.default_active() == 1
    monkeypatch.setattr(runtime, "info", lambda: {"arch": "cuda"})
    assert local.default_active() == local.DEFAULT_ACTIVE > 1


def test_guided_chunks_cover_every_query_once_and_shrink():
    from adp_ti.batch.processes import split_chunks

    items = list(range(256))
    ch = split_chunks(items, 2)
    assert [x for c in ch for x in c] == items
    sizes = [len(c) for c in ch]
    assert max(sizes) == 16 and sizes[-1] == 1
    assert sizes == sorted(sizes, reverse=True)  # never grows again
    assert all(len(c) == 5 for c in split_chunks(items[:20], 2, chunk_size=5))
    assert split_chunks([], 2) == []


def test_local_engine_reports_a_query_that_raises_and_goes_on():
    t = small_scene("low", seed=3)
    pl = Planner(t)
    qs = [((4, 4, 0.5), (22, 24, 1.2)), (("x", 1, 2), (3, 4, 5)), ((4, 4, 0.5), (22, 24, 1.2))]
    got = {}
    run_local(pl, qs, lambda i, r: got.__setitem__(i, r))
    assert got[1].status == "CONFIG_ERROR" and "start" in got[1].message
    assert got[0].status == got[2].status


def test_rise_bound_kernel_matches_the_float64_loop(monkeypatch):
    """The Taichi rise bound (clearance fast path) is the NumPy float64 loop's value, up
    to float32 rounding and never below it beyond the rounding."""
    import adp_ti.evaluator as E
    from adp_ti.evaluator import RISE_MARGIN_M, clearance_bound_layers, clearance_bound_layers_fast
    from adp_ti import runtime

    monkeypatch.setattr(E, "SMALL_MAP_CELLS", 0)  # the kernel even on this small map
    calls = []
    from adp_ti.kernels import prep

    orig = prep.kernel_rise_bound
    monkeypatch.setattr(prep, "kernel_rise_bound", lambda *a: (calls.append(1), orig(*a)))

    runtime.ensure_initialised()
    rng = np.random.default_rng(8)
    z = (rng.normal(0, 0.05, (70, 90)).cumsum(0).cumsum(1) * 0.02 + 300.0)
    z[30:33, 40:44] += 0.6  # a rock
    gx, gy, r = clearance_bound_layers(z, 0.5, 2.7)
    fx, fy, fr = clearance_bound_layers_fast(z - np.median(z), 0.5, 2.7)
    np.testing.assert_allclose(fx, gx, atol=1e-5)
    np.testing.assert_allclose(fy, gy, atol=1e-5)
    assert calls  # the kernel ran
    assert np.all(fr >= r - 1e-4)
    assert np.all(fr <= r + RISE_MARGIN_M + 1e-4)


def test_weights_that_would_overflow_costs_are_refused():
    from adp_ti.errors import ConfigError

    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0)
    with pytest.raises(ConfigError, match="scale them down"):
        Planner(t, weights=[1e308] * 8)
    with pytest.raises(ConfigError, match="scale them down"):
        Planner(t, weights=[1e12, 1, 1, 1, 1, 1, 1, 1])
    assert Planner(t, weights=[1e6] * 8).plan((5, 5, 0), (30, 30, 1)).ok  # only ratios matter


def test_a_1_km_map_at_1_m_plans_with_default_options():
    """1,000 x 1,000 cells, a 700 m query across the relief: default options (the dense
    closed set of old refused maps over 60 M bins; this one has 72 M)."""
    from adp_ti.bench.scale import _poses
    from adp_ti.scenes import relief_scene

    t = relief_scene(1000.0, 1.0, seed=3)
    pl = Planner(t)
    s, g = _poses(pl, 700.0, 5)
    r = pl.plan(s, g)
    assert r.ok, r.message
    assert r.path.length_m >= 700.0 - 1.0
    assert r.stats["bins_allocated"] < 0.05 * t.height * t.width * 72  # grows with the query
    assert_valid = pl.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad)
    assert assert_valid.all_valid


def test_reeds_shepp_table_is_stored_and_a_bad_file_rebuilt(tmp_path, monkeypatch):
    import adp_ti.heuristics.rs_table as H

    monkeypatch.setenv("ADP_TI_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(H, "_rs_cache", {})
    built = H.reeds_shepp_table(3.3, 0.5)
    f = H._rs_table_file(3.3, 0.5)
    assert f.exists()
    monkeypatch.setattr(H, "_rs_cache", {})
    loaded = H.reeds_shepp_table(3.3, 0.5)
    np.testing.assert_array_equal(loaded.table, built.table)
    f.write_bytes(b"not a table")
    monkeypatch.setattr(H, "_rs_cache", {})
    again = H.reeds_shepp_table(3.3, 0.5)
    np.testing.assert_array_equal(again.table, built.table)


# ---- graphs that share their weight layers -------------------------------------------------


def test_graphs_sharing_rates_equal_graphs_built_alone(paper_high):
    """The builder's per-query graphs (soft walls cleared around start and goal) reuse
    the window's rate layers; the graph and its cost map must be those built alone."""
    from adp_ti.heuristics import HolonomicGraph

    pl = Planner(paper_high)
    hb = pl.heuristics
    w = pl.weights_for((6.0, 6.0, 0.8), (92.0, 142.0, 1.6))[0]
    H, W = paper_high.shape
    window = (0, H, 0, W)
    shared = hb.graph(w, window, True, ())
    # a disc around an obstacle-side position, where soft walls lie
    ys, xs = np.nonzero(hb.soft_walls(window))
    cx, cy = (xs[0] + 0.5) * paper_high.resolution_m, (ys[0] + 0.5) * paper_high.resolution_m
    clear = ((float(cx), float(cy), 3.0),)
    mine = hb.graph(w, window, True, clear)
    assert mine is not shared
    assert len(hb._rates) == 1  # one set of rate layers for both
    sw = hb.soft_walls(window).copy()
    X, Y = np.meshgrid((np.arange(W) + 0.5) * paper_high.resolution_m, (np.arange(H) + 0.5) * paper_high.resolution_m)
    sw &= np.hypot(X - cx, Y - cy) > 3.0
    alone = HolonomicGraph(paper_high, pl.vehicle, pl.cost_params, w, coarsen=mine.c, soft_walls=sw)
    assert (mine.graph != alone.graph).nnz == 0
    np.testing.assert_array_equal(mine.wall, alone.wall)
    assert not np.array_equal(mine.wall, shared.wall)  # the disc did clear soft walls
    goal = (80.0, 120.0)
    np.testing.assert_array_equal(mine.cost_map(goal, 0.5).coarse, alone.cost_map(goal, 0.5).coarse)


def test_auto_closed_set_first_query_chunked_then_one_dense_table(paper_high):
    pl = Planner(paper_high)
    s, g = (6.0, 6.0, math.radians(45.0)), (92.0, 142.0, math.radians(90.0))
    kinds = []
    results = []
    for _ in range(3):
        q = pl.begin(s, g, reuse_bins=True)
        kinds.append(type(q.search.bins))
        q.search.run()
        results.append(pl.finish(q))
    assert kinds == [ChunkedBins, DenseBins, DenseBins]
    assert results[0].ok
    for r in results[1:]:
        np.testing.assert_array_equal(r.path.poses, results[0].path.poses)
        assert r.stats["expansions"] == results[0].stats["expansions"]
    assert pl._dense_bins is not None
    assert Planner(paper_high, closed_set="chunked")._reusable_bins() is None


def test_scale_figure_is_written(tmp_path):
    from adp_ti.plotting.scale import plot_scale

    rows = []
    for size, length in ((100, 50), (500, 50), (2000, 50), (2000, 500), (2000, 1500)):
        rows.append({"size_m": size, "cells": (size * 2) ** 2, "length_m": length,
                     "terrain_s": 0.001 * size, "planner_s": 0.002 * size, "first_plan_s": 0.3 + 0.001 * length,
                     "warm_plan_s": 0.0005 * length, "peak_rss_gib": 0.1 + size / 2000})
    out = tmp_path / "scale.png"
    plot_scale(rows, 50, out)
    assert out.stat().st_size > 10_000


@pytest.mark.parametrize("table", ["chunked", "dense"])
def test_goal_zone_bins_are_distinct_stable_and_apart_from_the_map_bins(table):
    """The goal zone's finer bins (a dense block around the goal) are one slot per
    (zone cell, zone heading), never a map bin's slot, on both tables."""
    from adp_ti.search import SearchOptions
    from adp_ti.search.closed_set import BinGrid

    t = Terrain(elevation=np.zeros((60, 80)), resolution_m=0.5)
    opt = SearchOptions()
    goal = (0.7, 20.3, 0.0)  # near the map's edge: the zone's square leaves the map
    g = BinGrid(t, opt, goal, DenseBins if table == "dense" else ChunkedBins)
    rng = np.random.default_rng(1)
    r = np.sqrt(g.zone_r2)
    ang, rad = rng.uniform(-np.pi, np.pi, 4000), r * np.sqrt(rng.uniform(0, 1, 4000))
    x = np.maximum(goal[0] + rad * np.cos(ang), 0.0)
    y = goal[1] + rad * np.sin(ang)
    yaw = rng.uniform(-np.pi, np.pi, 4000)
    s = g.slots(x, y, yaw)
    np.testing.assert_array_equal(s, g.slots(x, y, yaw))
    zone = (x - goal[0]) ** 2 + (y - goal[1]) ** 2 <= g.zone_r2
    assert zone.all()
    assert np.all((s >= g.bins.zone0) & (s < g.bins.zone0 + g.bins.zone_bins))
    # one slot per (fine cell, fine heading bin), as the zone's bin sizes define them
    key = list(zip(np.floor(x * g.z_inv).astype(int), np.floor(y * g.z_inv).astype(int),
                   ((yaw + np.pi) * g.z_yaw_scale).astype(int) % g.z_nyaw))
    assert len(set(key)) == len(set(s.tolist()))
    far = g.slots(np.array([20.0, 30.0]), np.array([5.0, 25.0]), np.array([0.0, 1.0]))
    assert not set(far.tolist()) & set(s.tolist())
