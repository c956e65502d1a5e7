"""The regional heuristic of long queries on big maps (HeuristicBuilder._build_regional):
a lower bound along the paths it guides, a proof when the goal is walled in, the same
plans on a tiled terrain as on the map held whole, and soft walls held by tile."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import cost_left_and_h, valid_pairs

from adp_ti.model.terrain import Terrain
from adp_ti.model.tiled import TiledTerrain
from adp_ti.planner import Planner, Status
from adp_ti.scenes import generate_scene, hills_scene


def _regional(pl: Planner, regional_cells: int, near_cells: int) -> Planner:
    """Thresholds scaled down so that a small map's long queries take the regional path."""
    b = pl.heuristics
    b.SMALL_MAP_CELLS = 0
    b.REGIONAL_CELLS = regional_cells
    b.NEAR_CELLS = near_cells
    return pl


def test_a_long_query_takes_the_regional_heuristic_only_beyond_the_threshold():
    t = generate_scene(200.0, 200.0, 0.5, density="low", seed=5, name="r")
    pl = Planner(t)
    s, g = (10.0, 10.0, 0.5), (185.0, 185.0, 0.5)
    pl.heuristics.SMALL_MAP_CELLS = 0
    assert not getattr(pl.heuristics.build(s, g, pl.weights_for(s, g)[0]), "regional", False)
    _regional(pl, 20_000, 6_400)
    h = pl.heuristics.build(s, g, pl.weights_for(s, g)[0])
    assert h.regional
    i0, i1, j0, j1 = h.cost_map.graph.window
    assert (i1 - i0) * (j1 - j0) <= 6_400 * 1.1  # the goal's box, not the ellipse's window
    gx, gy = h.gc
    res = t.resolution_m
    assert i0 * res <= gy <= i1 * res and j0 * res <= gx <= j1 * res


@pytest.mark.parametrize("walls", [False, True])
def test_the_regional_heuristic_is_a_lower_bound_along_the_path(walls):
    """h <= the cost left at every point of exact-A* paths whose start lies beyond the box."""
    t = generate_scene(160.0, 160.0, 0.5, density="low", seed=2, name="lb")
    pl = _regional(Planner(t, epsilon=1.0, terrain_walls=walls, max_time_s=20.0), 4_000, 3_600)
    checked = regional = 0
    for s, g in valid_pairs(pl, 4, seed=3, min_dist=40.0, max_dist=70.0):
        regional += bool(getattr(pl.heuristics.build(s, g, pl.weights_for(s, g)[0]), "regional", False))
        got = cost_left_and_h(pl, s, g)
        if got is None:
            continue
        _, after, h = got
        if not walls:
            assert np.all(h <= after + 1e-6), (h - after).max()
        else:
            # soft walls are the vehicle model's verdict at sampled headings: the search
            # may pass where the cost map does not, so only the start's bound is checked
            assert h[0] <= after[0] + 1e-6
        checked += 1
    assert regional == 4 and checked >= 2


def _walled_goal_map(ring: bool) -> Terrain:
    res, n = 0.5, 400  # 200 m x 200 m, flat
    elev = np.zeros((n, n), np.float32)
    obst = np.zeros((n, n), bool)
    if ring:  # a closed square wall 2 m thick around the goal at (150, 150), 20 m across
        c, r = int(150 / res), int(10 / res)
        obst[c - r:c + r, c - r:c - r + 4] = obst[c - r:c + r, c + r - 4:c + r] = True
        obst[c - r:c - r + 4, c - r:c + r] = obst[c + r - 4:c + r, c - r:c + r] = True
    return Terrain(elevation=elev, resolution_m=res, obstacles=obst, name="ring" if ring else "open")


def test_a_goal_walled_in_inside_the_box_is_proved_separated():
    s, g = (20.0, 20.0, 0.0), (150.0, 150.0, 0.0)
    for ring in (False, True):
        pl = _regional(Planner(_walled_goal_map(ring)), 20_000, 10_000)
        h = pl.heuristics.build(s, g, pl.weights_for(s, g)[0])
        assert h.regional and h.separated is ring
    r = pl.plan(s, g)
    assert r.status == Status.NO_VALID_PATH and r.stats["expansions"] == 0
    assert "separate" in r.message


def test_tiled_equals_whole_map_with_the_regional_heuristic():
    t = hills_scene(size_m=600.0, res=1.0, seed=2)
    tt = TiledTerrain(t, tile_cells=64)
    queries = [((50.0, 60.0, 0.3), (520.0, 480.0, 1.2)), ((300.0, 40.0, 1.57), (310.0, 560.0, 1.57))]
    pa = _regional(Planner(t, max_expansions=6000), 40_000, 22_500)
    pb = _regional(Planner(tt, max_expansions=6000), 40_000, 22_500)
    made = []
    for s, g in queries:
        a, b = pa.plan(s, g), pb.plan(s, g)
        made.append(tt.cache_info()["tiles_made"])
        assert getattr(pa.heuristics.build(s, g, a.weights), "regional", False)
        assert (a.status, a.stats["expansions"]) == (b.status, b.stats["expansions"]), (s, g)
        if a.path is not None:
            np.testing.assert_array_equal(b.path.poses, a.path.poses)
            assert b.path.cost(a.weights) == a.path.cost(a.weights)
    # the first query read only the tiles near its goal and along its search
    assert made[0] < 0.8 * math.ceil(600 / 64) ** 2, made  # its ellipse window: every tile


def test_soft_walls_are_held_by_tile_and_equal_the_kernels_verdict():
    t = generate_scene(120.0, 120.0, 0.5, density="high", seed=4, name="sw")
    pl = Planner(t)
    b = pl.heuristics
    win = (30, 170, 40, 200)
    got = b.soft_walls(win)
    rows, cols = np.meshgrid(np.arange(win[0], win[1]), np.arange(win[2], win[3]), indexing="ij")
    want = b._soft_cells(rows.ravel(), cols.ravel()).reshape(rows.shape)
    np.testing.assert_array_equal(got, want)
    T = b.TILE
    touched = {(i // T, j // T) for i in (win[0], win[1] - 1) for j in (win[2], win[3] - 1)}
    assert set(b._soft) <= {(i, j) for i in range(win[0] // T, (win[1] - 1) // T + 1)
                            for j in range(win[2] // T, (win[3] - 1) // T + 1)}
    assert touched  # the window spans tiles; only those that hold a soft wall are kept
    assert all(a.any() for a in b._soft.values())
    # the whole map, assembled from the tiles, agrees with the window
    np.testing.assert_array_equal(b.soft_walls()[win[0]:win[1], win[2]:win[3]], got)
