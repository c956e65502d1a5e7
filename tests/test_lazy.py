"""The lazy search (adp_ti.search.lazy): children evaluated only when popped.  Its
predictions (end pose, step-cost bound, sure bins) against the kernel, its searches
against the eager search's, and its decisions on enclosed and open queries."""

from __future__ import annotations

import numpy as np
import pytest

import adp_ti
from adp_ti import scenes
from adp_ti.batch import make_queries
from adp_ti.kernels import layout as lay
from adp_ti.model.costs import N_COSTS, step_costs
from adp_ti.model.geometry import wrap_angle
from adp_ti.planner import Status
from adp_ti.search import astar
from adp_ti.search.astar import HybridAStar
from adp_ti.search.lazy import BIN_MARGIN

C = 30.0  # the pit scenes' centre


@pytest.fixture(scope="module")
def low():
    return scenes.paper_scene("low")


@pytest.mark.parametrize("driving", ["default", "paper"])
def test_a_proxys_prediction_is_the_kernels_end_pose_and_a_lower_bound_of_its_cost(low, driving):
    """For random parents and every primitive: the closed-form end pose is within a fifth
    of the trusted bin margin of the float32 kernel's, and the step-cost bound never
    exceeds the kernel's step cost (reverse penalty included) where the step is valid."""
    pl = adp_ti.Planner(low, driving=driving, lazy=True).prepare()
    q = make_queries(low, 1, seed=3)[0]
    rng = np.random.default_rng(7)
    k = 200
    ev = pl.evaluator
    P = ev.to_local(np.stack([rng.uniform(20, 130, k), rng.uniform(20, 130, k), rng.uniform(-np.pi, np.pi, k)], 1))
    gear0 = rng.choice([-1.0, 0.0, 1.0], k)
    steer0 = rng.choice(ev.primitives.steer_rad, k)
    rows = np.zeros((k, lay.PARENT_IN), dtype=np.float32)
    rows[:, 0:3] = P
    rows[:, lay.PI_GEAR], rows[:, lay.PI_STEER] = gear0, steer0
    out = ev.evaluate_packed(rows).copy()  # the evaluator's buffer: the search below reuses it
    # a search of this planner supplies the per-query constants
    _, search = _plan_and_keep(pl, q.start, q.goal)
    lz = search.expander
    assert lz.name == "lazy"
    Pr = rows.astype(np.float64)[:, 0:3]
    x, y, yaw = lz.end_poses(Pr)
    o = out.reshape(-1, lay.PRIM_OUT)
    assert np.abs(o[:, 0] - x).max() < 0.2 * BIN_MARGIN and np.abs(o[:, 1] - y).max() < 0.2 * BIN_MARGIN
    assert np.abs(wrap_angle(o[:, 2] - yaw)).max() < 0.2 * BIN_MARGIN
    bound = lz.step_bound(rows[:, lay.PI_GEAR].astype(np.float64), rows[:, lay.PI_STEER].astype(np.float64)).ravel()
    valid = o[:, lay.PO_REASON] == lay.R_OK
    gear = np.tile(search.prim_gear, k)
    true = step_costs(o[:, lay.PO_TERMS:lay.PO_TERMS + N_COSTS].astype(np.float64), search.w, gear,
                      search.reverse_penalty)
    assert valid.sum() > k
    assert np.all(bound[valid] <= true[valid] + 1e-9)
    # and it is tight where the terrain adds nothing: the known terms are the bound
    known = o[:, lay.PO_TERMS:lay.PO_TERMS + N_COSTS].astype(np.float64).copy()
    known[:, [lay.T_U, lay.T_O, lay.T_F, lay.T_B]] = 0.0
    np.testing.assert_allclose(bound[valid], step_costs(known, search.w, gear, search.reverse_penalty)[valid],
                               rtol=1e-6)


def _plan_and_keep(pl, s, g):
    got = []
    real = HybridAStar.__init__

    def keep(self, *a, **k):
        real(self, *a, **k)
        got.append(self)

    HybridAStar.__init__ = keep
    try:
        r = pl.plan(s, g)
    finally:
        HybridAStar.__init__ = real
    return r, got[0]


def test_sure_bins_keep_clear_of_edges_and_of_the_goal_zone(low):
    """Only predictions clear of their bin's edges and outside the goal zone are trusted
    to drop a proxy unevaluated."""
    pl = adp_ti.Planner(low, lazy=True).prepare()
    q = make_queries(low, 1, seed=1)[0]
    _, s = _plan_and_keep(pl, q.start, q.goal)
    lz, g = s.expander, s.grid
    r = g.res_xy
    gx, gy = g.goal[0], g.goal[1]
    i = int((gx + 30.0 if gx + 30.0 < 0.9 * g.nx * r else gx - 30.0) / r)
    j = int(gy / r)
    a = int((0.3 + np.pi) * g.yaw_scale)
    cx, cy, cyaw = (i + 0.5) * r, (j + 0.5) * r, (a + 0.5) / g.yaw_scale - np.pi
    x = np.array([cx, i * r + 1e-4, cx, cx, (int(gx / r) + 0.5) * r])
    y = np.array([cy, cy, j * r + 0.5 * BIN_MARGIN, cy, (int(gy / r) + 0.5) * r])
    yaw = np.array([cyaw, cyaw, cyaw, a / g.yaw_scale - np.pi + 1e-5, cyaw])
    assert lz.sure(x, y, yaw).tolist() == [True, False, False, False, False]


def test_lazy_and_eager_searches_agree_on_the_paper_scene(low):
    """The same statuses on 24 seeded queries; the lazy paths' summed cost within 1 % of
    the eager ones', with a tenth of the evaluations or fewer.  Weight escalation is off:
    its trigger counts expansions, which the two searches make differently, so one of
    them may escalate a query the other does not (seed 5's 10th: the eager search at
    1,024 expansions, for a path 10 % costlier) -- a difference of schedule, not of
    search."""
    qs = make_queries(low, 24, seed=5)
    off = dict(escalate_after=None, escalate_stalled=None)
    lazy = adp_ti.Planner(low, lazy=True, **off).prepare()
    eager = adp_ti.Planner(low, **off).prepare()
    assert lazy.options.lazy and not eager.options.lazy
    cl = ce = 0.0
    el = ee = 0
    for q in qs:
        a, b = lazy.plan(q.start, q.goal), eager.plan(q.start, q.goal)
        assert a.status == b.status, (q, a.message, b.message)
        if a.ok:
            assert lazy.evaluator.evaluate_path(a.path.poses, a.path.gear, a.path.steer_rad).all_valid
            cl += a.path.cost(a.weights)
            ce += b.path.cost(b.weights)
        el += a.stats["primitive_evaluations"]
        ee += b.stats["primitive_evaluations"]
    assert abs(cl - ce) <= 0.01 * ce, (cl, ce)
    assert el * 10 <= ee, (el, ee)


def test_the_lazy_search_decides_the_pits(monkeypatch):
    """A closed pit ends NO_VALID_PATH both ways (goal side by the flood, start side by
    the search's own exhaustion), a pit with a gap succeeds both ways."""
    closed = adp_ti.Planner(scenes.pit_scene(False), lazy=True).prepare()
    assert closed.options.lazy
    r = closed.plan((5, 5, 0.3), (C, C, 0.0))
    assert r.status == Status.NO_VALID_PATH and "goal side is enclosed" in r.message
    r = closed.plan((C, C, 0.0), (5, 5, 0.3))
    assert r.status == Status.NO_VALID_PATH and "start side is enclosed" in r.message
    opened = adp_ti.Planner(scenes.pit_scene(True), lazy=True).prepare()
    for s, g in (((5, 5, 0.3), (C, C, 0.0)), ((C, C, 0.0), (5, 5, 0.3))):
        r = opened.plan(s, g)
        assert r.ok, r.message


def test_a_lazy_search_that_runs_dry_is_closed_under_every_valid_motion():
    """Exhaustion is a proof in the search's discretisation: in a pocket with no way out
    (the start side, floods off), when the lazy search runs dry every valid child of
    every node it expanded, evaluated here by the kernel, lands in a closed bin; the
    children it skipped unevaluated were sure of their bins."""
    t = scenes.pit_scene(False)
    pl = adp_ti.Planner(t, goal_side_after=None, max_expansions=50_000, lazy=True).prepare()
    r, s = _plan_and_keep(pl, (C, C, 0.0), (5, 5, 0.3))
    assert r.status == Status.NO_VALID_PATH and "start side is enclosed" in r.message, r.message
    b = s.bins
    n = s.nodes.n
    D = s.nodes.data[:n]
    sl = D[:, astar.C_SLOT].astype(np.int64)
    expanded = np.flatnonzero((b.best_node[sl] == np.arange(n)) & (b.closed[sl] == b.gen))
    assert expanded.size > 100
    rows = np.ascontiguousarray(D[expanded, 0:lay.PARENT_IN], dtype=np.float32)
    out = pl.evaluator.evaluate_packed(rows).reshape(-1, lay.PRIM_OUT)
    ok = out[:, lay.PO_REASON] == lay.R_OK
    assert ok.any()
    cb = s.slots(out[ok, 0].astype(np.float64), out[ok, 1].astype(np.float64), out[ok, 2].astype(np.float64))
    assert np.all(b.closed[cb] == b.gen)


def test_forward_only_lazy_paths_never_reverse(low):
    pl = adp_ti.Planner(low, forward_only=True, lazy=True).prepare()
    for q in make_queries(low, 6, seed=9):
        r = pl.plan(q.start, q.goal)
        if r.ok:
            assert np.all(r.path.gear >= 0)


def test_the_local_engine_with_the_lazy_search_equals_planning_alone():
    """Lazy queries stepped side by side (their proxies' parents in one launch) come out
    as each planned alone."""
    from adp_ti.batch.local import run_local

    t = scenes.paper_scene("high")
    qs = [(q.start, q.goal) for q in make_queries(t, 6, seed=13)]
    alone = [adp_ti.Planner(t, lazy=True).plan(s, g) for s, g in qs]
    got = {}
    run_local(adp_ti.Planner(t, lazy=True), qs, lambda i, r: got.__setitem__(i, r), max_active=4)
    for i, a in enumerate(alone):
        b = got[i]
        assert a.status == b.status and a.stats["expansions"] == b.stats["expansions"]
        assert a.stats["primitive_evaluations"] == b.stats["primitive_evaluations"]
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)


def test_the_command_line_asks_for_the_lazy_search():
    from adp_ti.cli.common import planner_options

    assert planner_options(lazy=True)["lazy"] is True
    assert "lazy" not in planner_options()


def test_the_process_engine_plans_lazy_queries_as_alone(low):
    """``lazy=True`` reaches the workers: the same results and evaluations as alone."""
    from adp_ti.batch import plan_many

    qs = [(q.start, q.goal) for q in make_queries(low, 3, seed=21)]
    alone = [adp_ti.Planner(low, lazy=True).plan(s, g) for s, g in qs]
    got = plan_many(low, qs, engine="processes", workers=2, lazy=True, progress=False)
    for a, b in zip(alone, got):
        assert a.status.value == b.status and a.stats["expansions"] == b.expansions
        assert a.stats["primitive_evaluations"] == b.stats["primitive_evaluations"]


def test_a_lazy_option_that_is_not_a_bool_is_refused(low):
    from adp_ti.errors import ConfigError

    with pytest.raises(ConfigError, match="lazy must be True or False"):
        adp_ti.Planner(low, lazy="yes")
