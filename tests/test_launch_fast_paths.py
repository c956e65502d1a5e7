"""The search launch's fast paths against their plain references: the open set's batch
pop (``OpenSet.pop_live``) and consecutive-id push (``push_run``), the node store's
in-place rows, and the heuristic's flat Reeds-Shepp table read (``Heuristic._rs_lookup``
against ``ReedsSheppTable.lookup``), all equal bit for bit."""

from __future__ import annotations

import math

import numpy as np

from adp_ti.heuristics.heuristic import Heuristic
from adp_ti.heuristics.rs_table import ReedsSheppTable
from adp_ti.search.astar import NodeStore
from adp_ti.search.open_set import OpenSet


def _pop_live_by_one(o: OpenSet, k, closed, best_node, gen, band):
    """The search's pop loop as it was, one ``pop`` at a time (the reference)."""
    out, f_lim = [], math.inf
    while o and len(out) < k:
        if o.min_f() > f_lim:
            break
        f, nid, b = o.pop()
        if nid < 0:
            return out, True
        if closed[b] == gen or best_node[b] != nid:
            continue
        closed[b] = gen
        if band is not None and not out:
            f_lim = f + band * abs(f)
        out.append(nid)
    return out, False


def test_pop_live_equals_popping_one_by_one():
    rng = np.random.default_rng(5)
    for band in (None, 0.0, 0.01, 0.2):
        a, b = OpenSet(), OpenSet()
        n_slots = 3000
        ca, cb = np.zeros(n_slots, np.int32), np.zeros(n_slots, np.int32)
        best_a, best_b = np.full(n_slots, -7, np.int64), np.full(n_slots, -7, np.int64)
        nid, gen, popped = 0, 3, 0
        for step in range(250):
            m = int(rng.integers(0, 30))
            f = np.round(rng.uniform(0, 40, m), 1)  # ties in f are common
            slot = rng.integers(0, n_slots, m)
            ids = np.arange(nid, nid + m)
            nid += m
            # a slot's best is its last pushed node, sometimes an older one: stale entries
            for s_, i_ in zip(slot.tolist(), ids.tolist()):
                if rng.random() < 0.8:
                    best_a[s_] = best_b[s_] = i_
            a.push_many(f, ids, slot)
            b.push_run(f, int(ids[0]) if m else 0, slot)
            if step % 9 == 0:
                a.push(20.0, -1, -1)
                b.push(20.0, -1, -1)
            k = int(rng.integers(1, 20))
            ra = _pop_live_by_one(a, k, ca, best_a, gen, band)
            rb = b.pop_live(k, cb, best_b, gen, band)
            assert ra == rb
            popped += len(ra[0])
            assert np.array_equal(ca, cb) and len(a) == len(b) and bool(a) == bool(b)
        assert popped > 100


def test_push_run_equals_push_many_with_counting_ids():
    rng = np.random.default_rng(2)
    a, b = OpenSet(), OpenSet()
    first = 0
    for _ in range(50):
        m = int(rng.integers(1, 40))
        f = np.round(rng.uniform(0, 10, m), 0)  # many ties: broken by node id
        slot = rng.integers(0, 1000, m)
        a.push_many(f, np.arange(first, first + m), slot)
        b.push_run(f, first, slot)
        first += m
    while a:
        assert a.pop() == b.pop()
    assert not b


def test_node_store_extend_fills_rows_in_place_like_add():
    rng = np.random.default_rng(0)
    a, b = NodeStore(capacity=4), NodeStore(capacity=4)
    for _ in range(30):
        rows = rng.normal(size=(int(rng.integers(1, 9)), len(NodeStore.COLS)))
        ids = a.add(rows)
        n0, view = b.extend(rows.shape[0])
        view[:] = rows
        assert np.array_equal(ids, np.arange(n0, n0 + rows.shape[0]))
    assert a.n == b.n and np.array_equal(a.data[:a.n], b.data[:b.n])


def _heuristic_stub(rs):
    h = Heuristic.__new__(Heuristic)
    h.rs, h._rs_flat, h._far_flat = rs, None, None
    return h


def test_flat_table_read_equals_the_tables_lookup():
    rs = ReedsSheppTable(3.2, cell_m=0.5, half_extent_m=4.0, n_yaw=24)
    h = _heuristic_stub(rs)
    rng = np.random.default_rng(7)
    for n in (0, 1, 5, 200):
        for spread in (3.0, 6.0, 20.0, 30.0):  # inside the table, at its edge, beyond
            dx, dy = rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)
            if spread == 30.0:  # every pose beyond the table (4 m): the far field alone
                dx = np.where(dx < 0, dx - 5.0, dx + 5.0)
            dyaw = rng.uniform(-math.pi, math.pi, n)
            for far in (False, True):  # the far field beyond the table (epsilon > 1)
                ref = rs.lookup(dx, dy, dyaw, far=far)
                got = h._rs_lookup(dx, dy, dyaw, far)
                assert got.dtype == ref.dtype and np.array_equal(got, ref)


def _h_reference(h, xl, yl, yaw):
    """The heuristic's Reeds-Shepp part as it was: masks, the table's own lookup."""
    dxw, dyw = xl - h.gx_l, yl - h.gy_l
    euclid = np.hypot(dxw, dyw)
    near = euclid < h.reach
    d = euclid.copy()
    if near.any():
        rx = h.c * dxw[near] + h.s * dyw[near]
        ry = h.c * dyw[near] - h.s * dxw[near]
        ryaw = yaw[near] - h.gyaw
        ryaw = ryaw - 2 * math.pi * np.floor((ryaw + math.pi) / (2 * math.pi))
        d[near] = h.rs.lookup(rx, ry, ryaw, far=h.far)
    return np.maximum(h.wl * np.maximum(d - h.slack, 0.0), h.holonomic(xl, yl, yaw))


def test_heuristic_call_equals_its_masked_form():
    """Every branch (all poses within the table's reach, some, none; the far field's
    shortcut) gives what the masked form with the table's lookup gives."""
    rs = ReedsSheppTable(3.2, cell_m=0.5, half_extent_m=4.0, n_yaw=72)
    h = _heuristic_stub(rs)
    h.gx_l, h.gy_l, h.gyaw = 10.0, 12.0, 0.4
    h.c, h.s = math.cos(h.gyaw), math.sin(h.gyaw)
    h.wl, h.slack, h.turn_rate = 1.3, 0.2, 0.0
    h.holonomic = lambda x, y, yaw: 0.5 * np.abs(x - 10.0)
    rng = np.random.default_rng(1)
    for far in (False, True):
        h.far = far
        h.reach = np.inf if far else rs.half_extent_m * math.sqrt(2.0)
        for spread in (2.0, 6.0, 40.0):
            for n in (1, 300):
                x, y = 10.0 + rng.uniform(-spread, spread, n), 12.0 + rng.uniform(-spread, spread, n)
                yaw = rng.uniform(-math.pi, math.pi, n)
                assert np.array_equal(h(x, y, yaw), _h_reference(h, x, y, yaw))
