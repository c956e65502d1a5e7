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
    tt = TiledTerrain(t, tile_cells=32)
    pl = Planner(tt)
    s, g = (10.0, 10.0, 0.5), (185.0, 185.0, 0.5)
    pl.heuristics.SMALL_MAP_CELLS = 0
    assert not getattr(pl.heuristics.build(s, g, pl.weights_for(s, g)[0]), "regional", False)
    whole = tt.cache_info()["tiles_made"]
    tt2 = TiledTerrain(t, tile_cells=32)
    pl2 = _regional(Planner(tt2), 20_000, 6_400)
    made0 = tt2.cache_info()["tiles_made"]
    h = pl2.heuristics.build(s, g, pl2.weights_for(s, g)[0])
    assert h.regional and h.cost_map.graph.window == pl.heuristics.build(s, g, pl.weights_for(s, g)[0]).cost_map.graph.window
    # only the goal's box was made into tiles (its soft walls, rates and hard walls); the
    # far field read raw heights
    made = tt2.cache_info()["tiles_made"] - made0
    side = math.ceil(math.sqrt(6_400) / 32) + 2
    assert made <= side * side < whole, (made, whole)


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
    # only tiles the window touches, and only those that hold a soft wall, are kept
    assert set(b._soft) <= {(i, j) for i in range(win[0] // T, (win[1] - 1) // T + 1)
                            for j in range(win[2] // T, (win[3] - 1) // T + 1)}
    assert all(a.any() for a in b._soft.values())
    # the whole map, assembled from the tiles, agrees with the window
    np.testing.assert_array_equal(b.soft_walls()[win[0]:win[1], win[2]:win[3]], got)


def test_far_walls_equal_a_cell_by_cell_reference():
    """Slope walls at the sampled centres and step walls anywhere in a coarse cell, as a
    plain loop over the cells computes them (float64)."""
    from adp_ti.heuristics.rates import far_walls

    rng = np.random.default_rng(7)
    n, res, c, k = 90, 0.5, 6, 2
    X, Y = np.meshgrid(np.arange(n) * res, np.arange(n) * res)
    # gentle ground, a steep slope on the right, a ridge, a little noise
    z = (0.1 * X + np.where(X > 30.0, 0.9 * (X - 30.0), 0.0) + 1.5 * np.exp(-((Y - 35.0) / 1.2) ** 2)
         + rng.normal(0, 0.01, (n, n))).astype(np.float32)
    z[40:52, 20:33] += 1.0  # a block: its edge cells step
    z[10, 70] = np.nan  # unknown: no wall from it
    t = Terrain(elevation=np.nan_to_num(z, nan=0.0), resolution_m=res,
                valid=np.where(np.isnan(z), 2, 1).astype(np.uint8), name="far")
    window, L, step, climb = (3, 88, 5, 81), 0.45, 0.3, 0.4
    got = far_walls(t, window, c, k, L, step, climb, band_cells=700)  # several bands
    i0, i1, j0, j1 = window
    e = np.where(np.isnan(z), np.nan, z).astype(np.float64)
    want = np.zeros_like(got)
    for i in range(i0, i1):
        for j in range(j0, j1):
            I, J = (i - i0) // c, (j - j0) // c
            if np.isfinite(e[i, j]):  # step test (4- and diagonal neighbours)
                for di in (-1, 0, 1):
                    for dj in (-1, 0, 1):
                        a, b = i + di, j + dj
                        if (di or dj) and 0 <= a < n and 0 <= b < n and np.isfinite(e[a, b]):
                            run = res * (math.sqrt(2.0) if di and dj else 1.0)
                            if np.float32(z[i, j]) - np.float32(z[a, b]) > step + climb * run:
                                want[I, J] = True
            if i % c == c // 2 and j % c == c // 2:
                def side(a, b):
                    if not (0 <= a < n and 0 <= b < n) or (a, b) == (i, j):
                        return 0.0
                    return abs(e[i, j] - e[a, b]) / (res * max(abs(a - i), abs(b - j)))
                gx = max(side(i, max(j - k, 0)), side(i, min(j + k, n - 1)))
                gy = max(side(max(i - k, 0), j), side(min(i + k, n - 1), j))
                if gx * gx + gy * gy > L * L:
                    want[I, J] = True
    np.testing.assert_array_equal(got, want)
    assert got.any() and not got.all()


def test_the_plane_slope_limit_is_the_vehicle_models_verdict():
    t = generate_scene(60.0, 60.0, 0.5, density="low", seed=1, name="p")
    pl = Planner(t)
    L = pl.heuristics.plane_slope_limit()
    assert 0.2 < L < math.hypot(math.tan(pl.model_vehicle.max_pitch_rad), math.tan(pl.model_vehicle.max_roll_rad))
    for slope, walled in ((0.97 * L, False), (L + 0.08, True)):
        n = 64
        y = (np.arange(n) + 0.5) * 0.5
        plane = Terrain(elevation=np.tile((slope * y)[:, None], (1, n)).astype(np.float32), resolution_m=0.5,
                        name="plane")
        p2 = Planner(plane)
        assert bool(p2.evaluator.soft_walls(np.array([n // 2]), np.array([n // 2]), 24)[0]) is walled, slope


def test_the_regional_heuristic_guides_a_long_query_over_steep_hills():
    """On the 2 km hills (soft walls over a fifth of the map) the far field's slope walls
    stand in for the vehicle model's: the regional search succeeds with about the
    window heuristic's expansions (without them it ran out of its 200,000)."""
    t = hills_scene()
    s, g = (150.0, 1000.0, 0.0), (1850.0, 1000.0, 0.0)
    window = Planner(t).plan(s, g)
    pl = _regional(Planner(t), 1_000_000, 1_000_000)
    r = pl.plan(s, g)
    assert getattr(pl.heuristics.build(s, g, r.weights), "regional", False)
    assert window.status == r.status == Status.SUCCESS
    assert r.stats["expansions"] < 1.5 * window.stats["expansions"]

