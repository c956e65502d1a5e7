"""The fused child scoring (kernels/children.py, driven by adp_ti.search.fused) against
its reference, the expanders' NumPy code: the same searches, node for node, in every
configuration it applies to, and the NumPy code wherever it does not."""

from __future__ import annotations


import numpy as np
import pytest

from adp_ti import scenes
from adp_ti.batch import make_queries
from adp_ti.evaluation import taichi_evaluator
from adp_ti.evaluation.taichi_evaluator import Evaluator
from adp_ti.planner import Planner
from adp_ti.search import astar, expander
from adp_ti.search.astar import HybridAStar


@pytest.fixture(scope="module")
def low():
    return scenes.paper_scene("low")


@pytest.fixture(scope="module")
def high():
    return scenes.paper_scene("high")


def _searches(make, queries, fused, monkeypatch):
    """(results, node stores) of the queries planned by a new planner ``make()`` with
    the fused kernel on or off."""
    planner = make()
    stores = []
    real, real_init = HybridAStar.finish, HybridAStar.__init__

    def keep(self, outcome, payload):
        stores.append(self.nodes.data[:self.nodes.n].copy())
        return real(self, outcome, payload)

    def init(self, problem, stats=None, fused_=True):
        real_init(self, problem, stats, fused=fused)

    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)
    monkeypatch.setattr(HybridAStar, "finish", keep)
    monkeypatch.setattr(HybridAStar, "__init__", init)
    try:
        out = [planner.plan(s, g) for s, g in queries]
    finally:
        monkeypatch.setattr(HybridAStar, "finish", real)
        monkeypatch.setattr(HybridAStar, "__init__", real_init)
    return out, stores


def _same(make, queries, monkeypatch):
    ref, ref_nodes = _searches(make, queries, False, monkeypatch)
    got, got_nodes = _searches(make, queries, True, monkeypatch)
    assert all(r.stats["fused_launches"] == 0 and r.stats["children"] == "numpy" for r in ref)
    for a, b, na, nb in zip(ref, got, ref_nodes, got_nodes):
        assert a.status == b.status
        for k in ("expansions", "nodes_created", "kernel_launches", "rejected", "escalations",
                  "epsilon_final", "bins_allocated"):
            assert a.stats[k] == b.stats[k], k
        # every node: pose, gear, parent, slot exactly; g to the last bits (the kernel
        # sums the eight terms in order, NumPy's dot product in its own order); the lazy
        # search's h to the float32 Reeds-Shepp table's resolution (the kernel subtracts
        # its slack in float64, NumPy in float32: up to ~2.5e-7 of ~20)
        assert na.shape == nb.shape
        g, h = astar.C_G, astar.C_H
        np.testing.assert_array_equal(np.delete(na, [g, h], axis=1), np.delete(nb, [g, h], axis=1))
        np.testing.assert_allclose(na[:, g], nb[:, g], rtol=1e-13, atol=0)
        np.testing.assert_allclose(na[:, h], nb[:, h], rtol=2e-8, atol=5e-7)
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)
        assert b.stats["fused_launches"] == b.stats["kernel_launches"] > 0
        assert b.stats["children"] == "fused" and b.stats["children_note"] == ""
    return got


def _queries(t, n, seed=0):
    return [(q.start, q.goal) for q in make_queries(t, n, seed=seed)]


def test_default_planner_dense_and_chunked_bins(low, monkeypatch):
    """A planner's first query searches a chunked closed set, its later ones a dense
    one: both, node for node."""
    _same(lambda: Planner(low), _queries(low, 10), monkeypatch)


@pytest.mark.parametrize("scene, opts, n, seed", [("low", {}, 10, 0), ("high", {"closed_set": "chunked"}, 8, 3),
                                                  ("high", {"forward_only": True}, 4, 7),
                                                  ("high", {"driving": "paper", "nodes_per_launch": 3}, 4, 7)])
def test_the_lazy_search_fused_and_numpy(low, high, monkeypatch, scene, opts, n, seed):
    """The lazy search (lazy=True: children evaluated when popped): its fused launch
    (kernel_lazy_children) node for node as its NumPy code (search/lazy.py)."""
    t = low if scene == "low" else high
    got = _same(lambda: Planner(t, lazy=True, **opts), _queries(t, n, seed=seed), monkeypatch)
    P = Planner(t).evaluator.n_primitives
    # lazy: one evaluation per popped child, far fewer than P per expansion
    assert all(0 < r.stats["primitive_evaluations"] * 3 < P * r.stats["expansions"] for r in got)


def test_chunked_closed_set_on_the_high_scene(high, monkeypatch):
    _same(lambda: Planner(high, closed_set="chunked"), _queries(high, 8, seed=3), monkeypatch)


def test_exact_search_with_the_cornering_term(low, monkeypatch):
    """epsilon = 1: the Reeds-Shepp table within its reach, Euclidean beyond, and the
    cornering term (h only at epsilon 1)."""
    got = _same(lambda: Planner(low, epsilon=1.0, max_expansions=1500), _queries(low, 4, seed=5), monkeypatch)
    assert any(r.stats["expansions"] > 100 for r in got)


@pytest.mark.parametrize("opts", [{"forward_only": True}, {"driving": "paper"},
                                  {"nodes_per_launch": 3, "heading_bins": 36}])
def test_driving_and_search_options(high, monkeypatch, opts):
    _same(lambda: Planner(high, **opts), _queries(high, 4, seed=7), monkeypatch)


def test_a_windowed_cost_map(monkeypatch):
    """A map larger than the query: the cost map covers a window, h outside it is the
    straight-line bound and inside it is capped by the ellipse."""
    t = scenes.hills_scene(size_m=600.0, res=1.0, seed=2)
    q = [((60.0, 60.0, 0.3), (170.0, 120.0, 0.0))]
    seen = {}
    real = HybridAStar.__init__

    def spy(self, problem, stats=None, **k):
        real(self, problem, stats, **k)
        seen["full"] = self.h.full

    monkeypatch.setattr(HybridAStar, "__init__", spy)
    _same(lambda: Planner(t), q, monkeypatch)
    assert seen["full"] is False


def test_the_lattice_switch(high, monkeypatch):
    """A query past its second escalation switches to max(h, lattice): the kernel reads
    the lattice too (seed 0's 15th paper-high query, tests/test_lattice.py)."""
    start, goal = (77.561438, 79.695429, -2.073523704706269), (24.979467, 120.733638, -2.200273808496057)
    got = _same(lambda: Planner(high), [(start, goal)], monkeypatch)
    assert got[0].stats["escalations"] == 2


def test_the_numpy_evaluator_and_other_heuristics_keep_the_numpy_code_and_say_why(low, monkeypatch):
    q = _queries(low, 2)
    r = Planner(low, evaluator="numpy", max_expansions=40).plan(*q[0])
    assert r.stats["fused_launches"] == 0 and r.stats["kernel_launches"] > 0
    assert r.stats["children"] == "numpy" and "NumpyEvaluator" in r.stats["children_note"]
    pl = Planner(low).prepare()
    real = HybridAStar.__init__

    def wrapped(self, problem, stats=None):
        base = problem.heuristic
        problem.heuristic = lambda x, y, yaw: base(x, y, yaw)  # not a Heuristic
        real(self, problem, stats)

    monkeypatch.setattr(HybridAStar, "__init__", wrapped)
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)  # else NumPy for want of launches
    ref = Planner(low).plan(*q[1])
    r = pl.plan(*q[1])
    assert r.stats["fused_launches"] == 0 and r.status == ref.status
    assert r.stats["children"] == "numpy" and "kernel_params" in r.stats["children_note"]
    assert r.stats["expansions"] == ref.stats["expansions"]


def test_the_reference_is_what_the_comparison_reads(low, monkeypatch):
    """The comparison can fail: one child's cost off by 1e-6 in the NumPy code shows."""
    q = _queries(low, 1, seed=11)
    real = expander.step_costs

    def off(*a, **k):
        c = real(*a, **k)
        c[0] += 1e-6
        return c

    from adp_ti.search import lazy

    monkeypatch.setattr(expander, "step_costs", off)
    monkeypatch.setattr(lazy, "step_costs", off)
    with pytest.raises(AssertionError):
        _same(lambda: Planner(low), q, monkeypatch)
    with pytest.raises(AssertionError):
        _same(lambda: Planner(low, lazy=True), q, monkeypatch)


def test_the_kernel_starts_once_it_pays(low, monkeypatch):
    """A process that has not made the kernel yet scores children in NumPy until its
    evaluator has made FUSE_AFTER_LAUNCHES launches (a one-off query never pays the
    kernel's materialisation); from then on, and in any later planner, it is fused."""
    q = _queries(low, 3, seed=2)
    monkeypatch.setattr(taichi_evaluator, "_MATERIALISED", False)
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 10 ** 9)
    pl = Planner(low)
    first = pl.plan(*q[0])
    assert first.stats["kernel_launches"] > 0 and first.stats["fused_launches"] == 0
    assert "launches" in first.stats["children_note"]
    n = pl.evaluator.launches
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", n)
    second = pl.plan(*q[1])
    assert second.stats["fused_launches"] == second.stats["kernel_launches"] > 0
    assert taichi_evaluator.child_kernels_materialised()
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 10 ** 9)
    other = Planner(low).plan(*q[2])  # made once: fused at once
    assert other.stats["fused_launches"] == other.stats["kernel_launches"] > 0



def test_starting_the_fused_scoring_leaves_the_parallel_kernel_alone(low, monkeypatch):
    """The switch to the fused scoring needs the serial primitive kernel's fast launch
    alone: the parallel kernel, which a search does not use, is neither self-checked
    nor launched by it (its materialisation cost ~0.2 s inside the query that switched)."""
    q = _queries(low, 1, seed=4)
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)
    pl = Planner(low)
    ev = pl.evaluator
    ev._checked.discard(True)  # as an evaluator that was never warmed up
    ev._fast.pop(True, None)
    assert False not in ev._checked
    r = pl.plan(*q[0])
    assert r.stats["fused_launches"] == r.stats["kernel_launches"] > 0
    assert True in ev._checked and True in ev._fast
    assert False not in ev._checked and False not in ev._fast


def test_the_local_engine_with_the_fused_kernel_equals_numpy_alone(high, monkeypatch):
    """Queries stepped side by side (their parents in one launch, each query's rows a
    slice of the output) score their children with the kernel and come out as the NumPy
    code gives them one by one."""
    from adp_ti.batch.local import run_local

    qs = _queries(high, 6, seed=13)
    real_init = HybridAStar.__init__
    monkeypatch.setattr(HybridAStar, "__init__", lambda self, p, stats=None: real_init(self, p, stats, fused=False))
    alone = [Planner(high).plan(s, g) for s, g in qs]
    assert all(a.stats["fused_launches"] == 0 for a in alone)
    monkeypatch.setattr(HybridAStar, "__init__", real_init)
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)
    got = {}
    run_local(Planner(high), qs, lambda i, r: got.__setitem__(i, r), max_active=4)
    for i, a in enumerate(alone):
        b = got[i]
        assert a.status == b.status and a.stats["expansions"] == b.stats["expansions"]
        assert b.stats["fused_launches"] == b.stats["kernel_launches"] > 0
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)
