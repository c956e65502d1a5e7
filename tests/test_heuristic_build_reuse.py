"""The per-query heuristic build's fast paths against their references: a query's own
graph (soft walls cleared around its start and goal) patched into the shared graph's
arrays, the strided block reductions, the cost map's seeds and soft-wall fill (their
plain forms in adp_ti.reference.heuristics), and the builder as a whole against graphs
built alone and cost maps of the plain pieces, on queries whose ends lie next to soft
walls so that the per-query graph is the one exercised."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse import random as sparse_random

import adp_ti.heuristics.graph as graph_mod
from adp_ti.batch import make_queries
from adp_ti.heuristics import HolonomicGraph
from adp_ti.heuristics.cost_map import _fill_soft, _seeds
from adp_ti.heuristics.graph import MOVES, _csr_insert, _move_edges, _moves_near
from adp_ti.heuristics.rates import _block_reduce
from adp_ti.reference.heuristics import (block_reduce_reference, cost_map_reference, fill_soft_reference,
                                         seeds_reference)
from adp_ti.model.geometry import vehicle_centre
from adp_ti.planner import Planner
from adp_ti.scenes import paper_scene


# ---- the pieces ---------------------------------------------------------------------------
@pytest.mark.parametrize("c", [1, 2, 3, 7])
def test_block_reduce_equals_its_reshape_form(c):
    rng = np.random.default_rng(c)
    for shape in ((30, 20), (31, 17), (6, 9), (1, 1), (7, 7)):
        f = rng.random(shape)
        f[rng.random(shape) < 0.1] = np.inf
        b = rng.random(shape) < 0.3
        for a, fn, pad in ((f, np.min, np.inf), (b, np.any, False), (b, np.all, True)):
            got, want = _block_reduce(a, c, fn, pad), block_reduce_reference(a, c, fn, pad)
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)


def test_csr_insert_equals_the_sparse_sum():
    rng = np.random.default_rng(3)
    for trial in range(150):
        n = int(rng.integers(1, 40))
        G = sparse_random(n, n, density=float(rng.uniform(0, 0.5)), format="csr",
                          random_state=int(rng.integers(1 << 30)))
        G.data[:] = rng.random(G.nnz) + 0.1
        G.sort_indices()
        dense = G.toarray()
        free = np.argwhere(dense == 0)
        k = int(rng.integers(0, min(len(free), 30) + 1))
        pick = free[rng.choice(len(free), k, replace=False)]
        r, c = pick[:, 0].astype(np.int64), pick[:, 1].astype(np.int64)
        v = rng.random(k) + 0.1
        out = _csr_insert(G, r, c, v)
        out.check_format(full_check=True)
        want = G + csr_matrix((v, (r, c)), shape=G.shape)
        np.testing.assert_array_equal(out.indptr, want.indptr)
        np.testing.assert_array_equal(out.indices, want.indices)
        np.testing.assert_array_equal(out.data, want.data)
    # an explicit zero is an edge (csgraph reads it as one): kept
    G = csr_matrix(np.array([[0, 1.0], [1.0, 0]]))
    out = _csr_insert(G, np.array([0]), np.array([0]), np.array([0.0]))
    assert out.nnz == 3 and out[0, 0] == 0.0


def _edge_set(rows, cols, vals):
    o = np.lexsort((cols, rows))
    return rows[o], cols[o], vals[o]


def test_moves_near_equal_the_per_move_form():
    rng = np.random.default_rng(5)
    for trial in range(60):
        H, W = int(rng.integers(3, 20)), int(rng.integers(3, 20))
        rate = rng.random(H * W) + 0.5
        hard = rng.random(H * W) < 0.1
        wall = hard | (rng.random(H * W) < 0.3)
        soft = wall & ~hard
        # the base: more walls; the cleared cells free some
        freed = rng.choice(H * W, int(rng.integers(1, 6)), replace=False)
        bwall = wall.copy()
        bwall[freed] |= rng.random(freed.size) < 0.8
        old = (bwall, bwall & ~hard)
        want = _edge_set(*(np.concatenate(x) for x in
                           _move_edges(H, W, rate, wall, soft, 0.7, near=freed, old=old)))
        got = _edge_set(*_moves_near(H, W, rate, wall, soft, 0.7, freed, old))
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


@pytest.fixture(scope="module")
def high():
    return paper_scene("high")


def test_seeds_and_soft_fill_equal_their_whole_map_forms(high):
    pl = Planner(high)
    g = pl.heuristics.graph(pl.weights_for(None, None)[0], None, True, ())
    rng = np.random.default_rng(7)
    Hc, Wc = g.rate.shape
    ox, oy = g.origin()
    for k in range(200):
        # goals inside, on the edges and off the map; radii from 0 to a few cells
        gx = ox + rng.uniform(-3, Wc * g.res + 3)
        gy = oy + rng.uniform(-3, Hc * g.res + 3)
        reach = rng.uniform(0, 4) + 0.5 * math.sqrt(2) * g.res
        np.testing.assert_array_equal(_seeds(g, (gx, gy), reach), seeds_reference(g, (gx, gy), reach))
    soft = g.wall & ~g.hard
    assert soft.any()
    for k in range(20):
        d = rng.random((Hc, Wc)) * 50
        d[rng.random((Hc, Wc)) < 0.3] = np.inf
        want = fill_soft_reference(d.copy(), soft)
        np.testing.assert_array_equal(_fill_soft(d.copy(), soft), want)


# ---- the builder as a whole --------------------------------------------------------------
def _soft_wall_ends(t, pl, n, rng):
    """(start, goal) poses whose vehicle centres sit on soft walls (not hard ones)."""
    hb = pl.heuristics
    H, W = t.shape
    soft = hb.soft_walls((0, H, 0, W)) & ~pl.heuristics.graph(pl.weights_for(None, None)[0]).fine_hard
    ii, jj = np.nonzero(soft)
    out = []
    ox, oy = t.origin_m
    res = t.resolution_m
    for k in range(n):
        a, b = rng.choice(ii.size, 2, replace=False)
        poses = []
        for m in (a, b):
            yaw = float(rng.uniform(-math.pi, math.pi))
            cx, cy = ox + (jj[m] + 0.5) * res, oy + (ii[m] + 0.5) * res
            dx, dy = vehicle_centre(0.0, 0.0, yaw, pl.vehicle)
            poses.append((cx - dx, cy - dy, yaw))
        out.append(tuple(poses))
    return out


def _queries(t, pl):
    rng = np.random.default_rng(11)
    qs = [(q.start, q.goal) for q in make_queries(t, 24, seed=1)]
    return qs + _soft_wall_ends(t, pl, 8, rng)


def _mismatches(t, queries, patched_into_shared):
    """Queries whose heuristic differs from its reference: the graph built alone from the
    same soft walls and rates (no shared graph patched), and the cost map's coarse
    values from the plain pieces (adp_ti.reference.heuristics); ``patched_into_shared``
    collects the graphs the builder patched from the shared one."""
    pl = Planner(t)
    bad = 0
    for s, g in queries:
        w = pl.weights_for(s, g)[0]
        a = pl.heuristics.build(s, g, w)
        ga, cm = a.cost_map.graph, a.cost_map
        base = pl.heuristics.graph(ga.weights, ga.window, True, ())
        if ga.soft is not None and ga.graph.nnz > base.graph.nnz:
            patched_into_shared.append(ga)
        alone = HolonomicGraph(t, pl.heuristics.vehicle, pl.heuristics.cost_params, ga.weights, coarsen=ga.c,
                               soft_walls=ga.soft, window=ga.window)
        ref = cost_map_reference(alone, cm.goal_xy, cm.goal_radius_m, cm.limit)
        same = (alone.graph.nnz == ga.graph.nnz and (alone.graph != ga.graph).nnz == 0
                and np.array_equal(alone.wall, ga.wall) and np.array_equal(alone.regions, ga.regions)
                and alone.min_rate == ga.min_rate and alone.leave_factor == ga.leave_factor
                and np.array_equal(ref, cm.coarse))
        bad += not same
    return bad


@pytest.mark.parametrize("density", ["low", "high"])
def test_the_build_equals_its_reference_near_soft_walls(density):
    t = paper_scene(density)
    queries = _queries(t, Planner(t))
    patched = []
    assert _mismatches(t, queries, patched) == 0
    assert len(patched) >= 8  # the per-query graphs were the ones compared
    # and each patched graph is the one built from scratch from its soft walls
    for g in patched[:4]:
        alone = HolonomicGraph(t, Planner(t).vehicle, Planner(t).cost_params, g.weights, coarsen=g.c,
                               soft_walls=g.soft, window=g.window)
        assert alone.graph.nnz == g.graph.nnz and (alone.graph != g.graph).nnz == 0
        np.testing.assert_array_equal(alone.wall, g.wall)
        np.testing.assert_array_equal(alone.regions, g.regions)


def test_the_comparison_catches_a_patch_that_misses_one_cleared_cell(monkeypatch, high):
    """Skipping one freed cell in the fast path (its edges left out) must show."""
    freed_cells = graph_mod._freed_cells
    monkeypatch.setattr(graph_mod, "_freed_cells", lambda *a: freed_cells(*a)[1:])
    queries = _queries(high, Planner(high))
    assert _mismatches(high, queries, []) > 0
