"""Heuristics by name (adp_ti.heuristics.HEURISTICS): a heuristic added through the
registry plans through ``Planner(heuristic=...)``, and the fused child scoring takes it
from its own ``kernel_params()`` (no type check), node for node as the NumPy code."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from adp_ti import scenes
from adp_ti.batch import make_queries
from adp_ti.errors import ConfigError
from adp_ti.evaluation.taichi_evaluator import Evaluator
from adp_ti.heuristics import HEURISTICS
from adp_ti.kernels import layout as lay
from adp_ti.planner import Planner
from adp_ti.search.astar import HybridAStar


class HalfHeuristic:
    """A toy heuristic: half the default one.  Halving is exact in floating point, so
    the kernel computes it from the default's parameters with the per-metre rates and
    the cost map halved."""

    def __init__(self, base):
        self.base, self.separated = base, base.separated

    def __call__(self, xl, yl, yaw):
        return 0.5 * self.base(xl, yl, yaw)

    def kernel_params(self):
        p = self.base.kernel_params()
        v = dict(p.slots)
        for k in (lay.H_WL, lay.H_TURN, lay.H_LEAVE):
            if k in v:
                v[k] = 0.5 * v[k]
        hmap = p.hmap.copy()
        off = int(v[lay.H_COFF])
        hmap[off:] *= 0.5  # the cost map (the far shells before it are distances)
        return replace(p, slots=v, hmap=hmap)


class Opaque:
    """A heuristic that hands the kernel nothing."""

    def __init__(self, base):
        self.base, self.separated = base, base.separated

    def __call__(self, xl, yl, yaw):
        return self.base(xl, yl, yaw)


@pytest.fixture
def registered():
    HEURISTICS.register("half", lambda b, s, g, w: HalfHeuristic(b.build(s, g, w)))
    HEURISTICS.register("opaque", lambda b, s, g, w: Opaque(b.build(s, g, w)))
    yield
    HEURISTICS.unregister("half")
    HEURISTICS.unregister("opaque")


def _plan(t, name, queries, fused, monkeypatch, **kw):
    real = HybridAStar.__init__
    monkeypatch.setattr(HybridAStar, "__init__", lambda self, p, stats=None: real(self, p, stats, fused=fused))
    try:
        pl = Planner(t, heuristic=name, smooth=False, **kw)
        return [pl.plan(s, g) for s, g in queries]
    finally:
        monkeypatch.setattr(HybridAStar, "__init__", real)


@pytest.mark.parametrize("lazy", [False, True])
def test_a_registered_heuristic_is_fused_and_plans_as_its_numpy_code(registered, monkeypatch, lazy):
    t = scenes.paper_scene("low")
    qs = [(q.start, q.goal) for q in make_queries(t, 3, seed=2)]
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)
    kw = {"lazy": True} if lazy else {}
    pl = Planner(t, heuristic="half", smooth=False, **kw)
    s, g = qs[0]
    w = pl.weights_for(s, g)[0]
    assert pl.heuristic(s, g, w) == pytest.approx(0.5 * Planner(t).heuristic(s, g, w))
    ref = _plan(t, "half", qs, False, monkeypatch, **kw)
    got = [pl.plan(s, g) for s, g in qs]
    for a, r in zip(ref, got):
        assert r.stats["children"] == "fused" and r.stats["fused_launches"] == r.stats["kernel_launches"] > 0
        assert a.stats["children"] == "numpy"
        assert (a.status, a.stats["expansions"], a.stats["nodes_created"]) == \
            (r.status, r.stats["expansions"], r.stats["nodes_created"])
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, r.path.poses)
    # the toy differs from the default: a weaker heuristic makes a different search
    default = Planner(t, smooth=False, **kw).plan(*qs[0])
    assert default.stats["expansions"] != got[0].stats["expansions"]


def test_a_heuristic_without_kernel_parameters_is_reported(registered, monkeypatch):
    t = scenes.paper_scene("low")
    q = make_queries(t, 1, seed=2)[0]
    monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)
    r = Planner(t, heuristic="opaque", smooth=False).plan(q.start, q.goal)
    assert r.stats["children"] == "numpy" and r.stats["fused_launches"] == 0
    assert "Opaque" in r.stats["children_note"] and "kernel_params" in r.stats["children_note"]


def test_an_unknown_heuristic_lists_the_registered_ones():
    with pytest.raises(ConfigError, match="default"):
        Planner(scenes.paper_scene("low"), heuristic="nope")
