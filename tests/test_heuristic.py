"""The cost-to-go: the windowed heuristic's admissibility, soft walls, graphs that share
their rate layers, and the Reeds-Shepp table's disk cache."""

from __future__ import annotations

from conftest import cost_left_and_h, valid_pairs


import numpy as np
import pytest

from adp_ti.planner import Planner, Status
from adp_ti.scenes import generate_scene, paper_scene, small_scene


@pytest.fixture(scope="module")
def paper_high():
    return paper_scene("high")




# ---- the windowed heuristic ---------------------------------------------------------------


def test_windowed_heuristic_is_admissible_at_epsilon_one():
    """h(start) <= the cost found at eps = 1, on scenes larger than the query windows."""
    checked = 0
    for seed in (1, 2):
        t = generate_scene(90.0, 90.0, 0.5, density="low", seed=seed, name=f"w{seed}")
        pl = Planner(t, epsilon=1.0, max_time_s=10.0)
        pl.heuristics.SMALL_MAP_CELLS = 0  # windows even on this small map
        for s, g in valid_pairs(pl, 2, seed=seed, min_dist=10.0, max_dist=22.0):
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
    for s, g in valid_pairs(pl, 3, seed=9, min_dist=12.0):
        got = cost_left_and_h(pl, s, g)
        if got is None:
            continue
        _, after, h = got
        assert np.all(h <= after + 1e-6), (h - after).max()


def test_soft_walls_stay_out_of_a_far_away_query():
    t = generate_scene(300.0, 100.0, 0.5, density="low", seed=3, name="long")
    pl = Planner(t)
    pl.heuristics.SMALL_MAP_CELLS = 0  # windows even on this small map
    s, g = valid_pairs(pl, 1, seed=2, min_dist=10.0)[0]
    r = pl.plan(s, g)
    assert r.status in (Status.SUCCESS, Status.NO_VALID_PATH)
    assert pl.heuristics.soft_cells_evaluated < 0.6 * t.height * t.width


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
