"""The search driver on its own: the hybrid A* stepper and the reachability floods
driven by a fake evaluator (exact kinematics in NumPy, validity a mask of the map), so
the search's logic is tested without Taichi, terrain physics or heuristics."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from adp_ti.kernels import layout as lay
from adp_ti.reference import physics as ph
from adp_ti.search import (
    C_G, C_H, C_PRIM, FloodSpec, HybridAStar, ReachabilityFlood, SearchOptions, SearchProblem, goal_side_flood,
    start_side_flood,
)

RES = 0.5


class FakeEvaluator:
    """Primitives integrated as the kernel does (forward or reverse time, skip mask);
    a sub-step pose is valid when ``free(x, y)``; the only cost is length."""

    def __init__(self, size_m=40.0, free=lambda x, y: np.ones_like(x, dtype=bool)):
        n = int(size_m / RES)
        self.terrain = SimpleNamespace(extent_m=(0.0, size_m, 0.0, size_m), resolution_m=RES,
                                       origin_m=(0.0, 0.0), shape=(n, n))
        steer = np.radians([-30, -15, 0, 15, 30] * 2)
        self.primitives = SimpleNamespace(steer_rad=steer, gear=np.repeat([1.0, -1.0], 5))
        self.n_primitives = steer.size
        self.step_m, self.n_sub = 0.5, 8
        self.vehicle = SimpleNamespace(wheelbase_m=1.8)
        self.free, self.size = free, size_m
        self.pairs = 0

    def _valid(self, x, y):
        inside = (x >= 0) & (y >= 0) & (x < self.size) & (y < self.size)
        return inside & self.free(x, y)

    def evaluate_packed(self, parents):
        B, P = parents.shape[0], self.n_primitives
        out = np.zeros((B, P, lay.PRIM_OUT), dtype=np.float32)
        g, d = self.primitives.gear[None, :], self.primitives.steer_rad[None, :]
        x, y, yaw = (np.repeat(parents[:, k:k + 1].astype(np.float64), P, 1) for k in range(3))
        back = parents[:, lay.PI_DIR:lay.PI_DIR + 1] != 0
        ok = np.ones((B, P), dtype=bool)
        for _ in range(self.n_sub):
            f = ph.step_pose(x, y, yaw, g, d, self.step_m, 1.8)
            b = ph.step_pose_back(x, y, yaw, g, d, self.step_m, 1.8)
            x, y, yaw = (np.where(back, bb, ff) for ff, bb in zip(f, b))
            ok &= self._valid(x, y)
        bits = parents[:, lay.PI_SKIP].astype(np.int64)[:, None]
        skipped = ((bits >> np.arange(P)[None, :]) & 1) == 1
        self.pairs += int((~skipped).sum())
        out[..., 0], out[..., 1], out[..., 2] = x, y, yaw
        out[..., lay.PO_REASON] = np.where(skipped, lay.R_SKIPPED, np.where(ok, lay.R_OK, lay.R_COLLISION))
        out[..., lay.PO_TERMS + lay.T_L] = np.where(ok & ~skipped, self.step_m * self.n_sub, 0.0)
        return out

    def evaluate_path(self, poses):
        poses = np.asarray(poses, dtype=np.float64)
        ok = self._valid(poses[:, 0], poses[:, 1])
        return SimpleNamespace(reason=np.where(ok, lay.R_OK, lay.R_COLLISION))


def euclid_h(goal):
    return lambda x, y, yaw: np.hypot(np.asarray(x) - goal[0], np.asarray(y) - goal[1]) * 0.9


def problem(ev, start, goal, floods=(), **opt):
    o = SearchOptions(shot_distance_m=0.0, **opt)
    w = np.zeros(8)
    w[lay.T_L] = 1.0
    return SearchProblem(evaluator=ev, heuristic=euclid_h(goal), expansion=None, options=o, weights=w,
                         start_local=np.asarray(start, float), goal_local=np.asarray(goal, float),
                         max_time_s=60.0, floods=floods)


def test_the_stepper_reaches_the_goal_and_its_chain_replays():
    ev = FakeEvaluator()
    s = HybridAStar(problem(ev, (5.0, 5.0, 0.0), (25.0, 5.0, 0.0), epsilon=1.0, nodes_per_launch=1))
    outcome, nid = s.run()
    assert outcome == "goal"
    D = s.nodes.data
    chain = s.chain(nid)
    assert chain[0] == 0 and len(chain) >= 6  # 20 m in 4 m primitives
    for a, b in zip(chain[:-1], chain[1:]):  # every child is its primitive from its parent
        k = int(D[b, C_PRIM])
        x, y, yaw = D[a, 0], D[a, 1], D[a, 2]
        for _ in range(ev.n_sub):
            x, y, yaw = ph.step_pose(x, y, yaw, ev.primitives.gear[k], ev.primitives.steer_rad[k], 0.5, 1.8)
        assert np.allclose([x, y], D[b, 0:2], atol=1e-4)
    assert D[nid, C_G] == pytest.approx(4.0 * (len(chain) - 1), abs=1e-4)  # g: length only
    assert D[nid, C_G] <= 20.0 + 4.0 + 1e-6  # straight line and at most one primitive more



def test_the_node_chain_is_the_searched_path_in_world_coordinates():
    """``node_chain`` hands out the path the search found (the facade never reads the
    node table): the primitive, gear and steering that reached each node, and the poses
    shifted by the map origin."""
    ev = FakeEvaluator()
    s = HybridAStar(problem(ev, (5.0, 5.0, 0.0), (25.0, 12.0, 0.0), epsilon=1.0))
    outcome, nid = s.run()
    assert outcome == "goal"
    ev.terrain.origin_m = (1000.0, -50.0)  # the search itself works map-local
    c = s.node_chain(nid)
    assert list(c.ids) == s.chain(nid) and len(c) == len(c.ids) >= 6
    assert c.primitive[0] == -1 and c.gear[0] == 0 and c.steer[0] == 0
    assert np.allclose(c.local[0], (5.0, 5.0, 0.0)) and c.g[0] == 0
    assert np.allclose(c.world[:, :2], c.local[:, :2] + (1000.0, -50.0)) and np.array_equal(c.world[:, 2], c.local[:, 2])
    assert np.all(np.diff(c.g) > 0) and np.any(c.steer != 0)
    for a in range(len(c) - 1):  # each node is its primitive (gear, steer) from the one before
        k = c.primitive[a + 1]
        assert (c.gear[a + 1], c.steer[a + 1]) == (ev.primitives.gear[k], ev.primitives.steer_rad[k])
        x, y, yaw = c.local[a]
        for _ in range(ev.n_sub):
            x, y, yaw = ph.step_pose(x, y, yaw, c.gear[a + 1], c.steer[a + 1], 0.5, 1.8)
        assert np.allclose([x, y], c.local[a + 1, :2], atol=1e-4)

def test_the_stepper_finds_the_way_round_a_wall():
    ev = FakeEvaluator(free=lambda x, y: ~((np.abs(x - 15.0) < 1.0) & (y < 30.0)))
    s = HybridAStar(problem(ev, (5.0, 5.0, 0.0), (25.0, 5.0, 0.0)))
    outcome, nid = s.run()
    assert outcome == "goal"
    ys = s.nodes.data[s.chain(nid), 1]
    assert ys.max() > 26.0  # round the wall's end (y = 30 m; nodes are 4 m apart)


def test_a_walled_in_goal_is_decided_by_the_goal_side_flood():
    ring = lambda x, y: np.abs(np.hypot(x - 25.0, y - 25.0) - 8.0) > 1.0
    ev = FakeEvaluator(free=ring)
    start, goal = (5.0, 5.0, 0.0), (25.0, 25.0, 0.0)
    spec = FloodSpec(lambda: goal_side_flood(ev, SearchOptions(), goal), 0, 64)
    s = HybridAStar(problem(ev, start, goal, floods=(spec,)))
    outcome, _ = s.run()
    assert outcome == "goal_enclosed"
    assert s.stats.goal_side_outcome == "exhausted" and s.stats.expansions < 20_000  # the outside: ~460 k bins
    # the flood alone agrees, and a start inside the ring is enclosed too
    assert goal_side_flood(ev, SearchOptions(), goal).run(ev) == "exhausted"
    assert start_side_flood(ev, SearchOptions(), goal, start).run(ev) == "exhausted"
    assert start_side_flood(ev, SearchOptions(), start, goal, max_states=500).run(ev) == "capped"


def test_a_ring_with_a_gap_is_not_enclosed():
    ring = lambda x, y: (np.abs(np.hypot(x - 25.0, y - 25.0) - 8.0) > 1.0) | (np.abs(y - 25.0) < 3.0)
    ev = FakeEvaluator(free=ring)
    start, goal = (5.0, 25.0, 0.0), (25.0, 25.0, 0.0)
    spec = FloodSpec(lambda: goal_side_flood(ev, SearchOptions(), goal), 0, 64)
    outcome, _ = HybridAStar(problem(ev, start, goal, floods=(spec,))).run()
    assert outcome == "goal"


def test_the_flood_skip_mask_saves_evaluations_and_changes_nothing(monkeypatch):
    ring = lambda x, y: np.abs(np.hypot(x - 20.0, y - 20.0) - 8.0) > 1.0
    goal = (20.0, 20.0, 0.3)
    a_ev = FakeEvaluator(free=ring)
    a = goal_side_flood(a_ev, SearchOptions(), goal)
    assert a.run(a_ev, 128) == "exhausted"
    monkeypatch.setattr(ReachabilityFlood, "BIN_MARGIN", 1e9)
    b_ev = FakeEvaluator(free=ring)
    b = goal_side_flood(b_ev, SearchOptions(), goal)
    assert b.run(b_ev, 128) == "exhausted"
    assert a.n == b.n and a_ev.pairs < 0.8 * b_ev.pairs


def test_budgets_and_cancel_end_the_stepper():
    ev = FakeEvaluator(free=lambda x, y: ~((np.abs(x - 15.0) < 1.0)))  # the goal is cut off
    s = HybridAStar(problem(ev, (5.0, 5.0, 0.0), (25.0, 5.0, 0.0), max_expansions=300))
    assert s.run()[0] in ("timeout", "exhausted")
    s = HybridAStar(problem(ev, (5.0, 5.0, 0.0), (25.0, 5.0, 0.0), cancel=lambda: True))
    assert s.run()[0] == "cancelled"
    with pytest.raises(RuntimeError, match="pending"):
        HybridAStar(problem(ev, (5.0, 5.0, 0.0), (25.0, 5.0, 0.0))).add_children(np.zeros((1, 10, lay.PRIM_OUT)))


def test_the_launch_band_takes_only_nodes_near_the_best_f():
    """With ``launch_f_band`` b every launch's parents have f within (1 + b) x the best
    one's; the search still reaches the goal, with fewer expansions than the K best."""
    ev = FakeEvaluator(free=lambda x, y: ~((np.abs(x - 15.0) < 1.0) & (y < 30.0)))
    start, goal = (5.0, 5.0, 0.0), (25.0, 5.0, 0.0)
    # the paper's costs (reverse_penalty 1): the band's saving was measured with them
    for lazy in (False, True):
        s = HybridAStar(problem(ev, start, goal, launch_f_band=0.01, reverse_penalty=1.0, lazy=lazy))
        h = euclid_h(goal)
        while True:
            parents = s.next_parents()
            if parents is None:
                break
            D = s.nodes.data
            if lazy:  # the popped proxies' keys
                f = D[s._batch, C_G] + s.eps * D[s._batch, C_H]
            else:  # the popped nodes' (the launch's parents)
                f = D[s._batch, C_G] + s.eps * h(parents[:, 0], parents[:, 1], parents[:, 2])
            assert f.max() <= f[0] * 1.01 + 1e-9
            s.add_children(ev.evaluate_packed(parents))
        assert s.outcome == "goal"
        k_best = HybridAStar(problem(FakeEvaluator(free=ev.free), start, goal, reverse_penalty=1.0, lazy=lazy))
        assert k_best.run()[0] == "goal"
        assert s.stats.expansions < k_best.stats.expansions
    with pytest.raises(Exception, match="launch_f_band"):
        SearchOptions(launch_f_band=-1.0)


def test_the_open_set_pops_in_the_order_of_a_binary_heap():
    """Runs pushed in one call each (as a launch's children) come out in exactly the
    order ``heapq`` gives the same entries: by f, then node id."""
    import heapq

    from adp_ti.search.open_set import OpenSet

    rng = np.random.default_rng(3)
    o, ref, nid = OpenSet(), [], 0
    for step in range(300):
        n = int(rng.integers(0, 40))
        f = np.round(rng.uniform(0, 50, n), 1)  # ties in f are common
        ids = np.arange(nid, nid + n)
        nid += n
        slot = rng.integers(0, 10**6, n)
        o.push_many(f, ids, slot)
        for e in zip(f.tolist(), ids.tolist(), slot.tolist()):
            heapq.heappush(ref, e)
        if step % 7 == 0:  # a goal entry of a shot
            o.push(25.0, -1, -1)
            heapq.heappush(ref, (25.0, -1, -1))
        for _ in range(int(rng.integers(0, 30))):
            if not ref:
                break
            assert o.min_f() == ref[0][0]
            assert o.pop() == heapq.heappop(ref)
        assert len(o) == len(ref) and bool(o) == bool(ref)
    while ref:
        assert o.pop() == heapq.heappop(ref)
    assert not o


# ---- weight escalation ---------------------------------------------------------------------

def _wall_problem(**opt):
    """The start and the goal on either side of a wall that the Euclidean heuristic cannot
    see: the search needs hundreds of expansions."""
    ev = FakeEvaluator(free=lambda x, y: ~((np.abs(x - 15.0) < 1.0) & (y < 15.0)))
    start, goal = (5.0, 5.0, 0.0), (25.0, 5.0, 0.0)
    return ev, goal, problem(ev, start, goal, reverse_penalty=1.0, **opt)


def _open_entries_agree(s, h) -> bool:
    """Every node entry of the open set has f = g + eps h with the search's current eps."""
    f, nid, _ = s.heap.entries()
    node = nid >= 0
    D = s.nodes.data[nid[node]]
    want = D[:, C_G] + s.eps * h(D[:, 0], D[:, 1], D[:, 2])
    return bool(np.allclose(f[node], want, rtol=1e-12, atol=1e-9))


def test_escalation_doubles_the_inflation_at_doubling_expansions_and_rekeys_the_open_set():
    ev, goal, prob = _wall_problem(epsilon=1.5, escalate_after=16, nodes_per_launch=4)
    s = HybridAStar(prob)
    h = euclid_h(goal)
    seen = []
    while True:
        before = s.stats.expansions
        parents = s.next_parents()
        if parents is None:
            break
        # thresholds 16, 32 (then epsilon_max = 4 x 1.5 is reached): one escalation a call
        seen.append((before, s.eps))
        assert s.eps == min(1.5 * 2 ** sum(before >= t for t in (16, 32)), 6.0)
        assert _open_entries_agree(s, h)
        s.add_children(ev.evaluate_packed(parents))
        assert _open_entries_agree(s, h)  # the children too, with the current eps
    assert s.outcome == "goal"
    assert s.stats.epsilon_final == 6.0
    assert {e for _, e in seen} == {1.5, 3.0, 6.0}


def test_escalation_that_never_triggers_changes_nothing_and_the_exact_search_keeps_its_bound():
    runs = {}
    for key, opt in (("none", {"escalate_after": None}), ("late", {"escalate_after": 10 ** 6})):
        ev, goal, prob = _wall_problem(**opt)
        s = HybridAStar(prob)
        runs[key] = (s.run()[0], s.stats.expansions, s.nodes.data[:s.nodes.n].copy())
    assert runs["none"][:2] == runs["late"][:2]
    assert np.array_equal(runs["none"][2], runs["late"][2])
    # epsilon = 1: no escalation unless epsilon_max asks for it
    assert SearchOptions(epsilon=1.0).max_epsilon == 1.0
    ev, goal, prob = _wall_problem(epsilon=1.0, escalate_after=16)
    s = HybridAStar(prob)
    assert s.run()[0] == "goal" and s.stats.expansions > 16 and s.stats.epsilon_final == 1.0
    ev, goal, prob = _wall_problem(epsilon=1.0, escalate_after=16, epsilon_max=4.0)
    s = HybridAStar(prob)
    assert s.run()[0] == "goal" and s.stats.epsilon_final == 4.0
    assert SearchOptions().max_epsilon == 4 * SearchOptions().epsilon


@pytest.mark.parametrize("bad", [{"escalate_after": 0}, {"escalate_after": True}, {"escalate_after": 2.5},
                                 {"epsilon_max": 2.0}, {"epsilon_max": float("nan")},
                                 {"epsilon": 2.0, "epsilon_max": 1.5}, {"escalate_stalled": 0},
                                 {"escalate_stalled": False}, {"escalate_stalled": 7.5}])
def test_escalation_options_are_checked(bad):
    with pytest.raises(Exception, match="escalate_after|epsilon_max|escalate_stalled"):
        SearchOptions(**bad)


class _OneShot:
    """An analytic expansion whose third call finds a valid shot of cost ``cost`` and
    whose other calls find none: the search holds a path it never betters.  ``at``: the
    search's expansions when the shot was found (after the start, so the stall counts
    from the shot, not from the start)."""

    def __init__(self, cost):
        self.cost, self.calls, self.search, self.at = cost, 0, None, None

    def __call__(self, state):
        self.calls += 1
        if self.calls != 3:
            return None
        self.at = self.search.stats.expansions
        p = np.asarray(state[:3], dtype=np.float64)[None, :]
        return SimpleNamespace(poses=p, gear=np.ones(1), steer_rad=np.zeros(1), cost=self.cost)


def _stall_run(**opt):
    """The wall problem with a costly shot found at once (never popped: the goal is
    reached by primitives first): (the expansions before each launch and the inflation
    it ran with, the search, the fake expansion)."""
    ev = FakeEvaluator(free=lambda x, y: ~((np.abs(x - 15.0) < 1.0) & (y < 15.0)))
    start, goal = (5.0, 5.0, 0.0), (25.0, 5.0, 0.0)
    w = np.zeros(8)
    w[lay.T_L] = 1.0
    shot = _OneShot(1e4)
    o = SearchOptions(epsilon=1.5, nodes_per_launch=4, shot_distance_m=100.0, reverse_penalty=1.0, **opt)
    prob = SearchProblem(evaluator=ev, heuristic=euclid_h(goal), expansion=shot, options=o, weights=w,
                         start_local=np.asarray(start, float), goal_local=np.asarray(goal, float),
                         max_time_s=60.0)
    s = HybridAStar(prob)
    shot.search = s
    seen = []
    while True:
        before = s.stats.expansions
        parents = s.next_parents()  # escalates first when due
        seen.append((before, s.eps))
        if parents is None:
            break
        s.add_children(ev.evaluate_packed(parents))
    return seen, s, shot


def test_a_shot_not_bettered_escalates_after_escalate_stalled_expansions():
    seen, s, shot = _stall_run(escalate_after=10 ** 6, escalate_stalled=8)
    assert s.outcome == "goal" and shot.at is not None and shot.at >= 8 and shot.calls > 3
    # the inflation doubles at the first launch >= 8 expansions after the shot, and again
    # 8 expansions after that, up to epsilon_max = 6
    first = next(e for e, _ in seen if e >= shot.at + 8)
    second = next(e for e, _ in seen if e >= first + 8)
    for e, eps in seen:
        assert eps == (1.5 if e < first else 3.0 if e < second else 6.0), (e, eps)
    assert s.stats.escalations == s.stats.escalations_stalled == 2
    assert s.stats.epsilon_final == 6.0
    # off, or with escalation off, or without a shot: the inflation stays
    for opt in ({"escalate_after": 10 ** 6, "escalate_stalled": None},
                {"escalate_after": None, "escalate_stalled": 8}):
        seen, s, shot = _stall_run(**opt)
        assert s.outcome == "goal" and shot.at is not None
        assert {eps for _, eps in seen} == {1.5} and s.stats.escalations == 0
    ev, goal, prob = _wall_problem(epsilon=1.5, escalate_after=10 ** 6, escalate_stalled=8)
    s = HybridAStar(prob)
    assert s.run()[0] == "goal" and s.stats.expansions > 16 and s.stats.escalations == 0


def test_the_open_set_keyed_anew_pops_as_a_heap_of_the_new_keys():
    import heapq

    from adp_ti.search.open_set import OpenSet

    rng = np.random.default_rng(5)
    o = OpenSet()
    ref = []
    for r in range(6):
        f = rng.uniform(0, 10, 30)
        o.push_run(f, 100 * r, np.arange(30))
        ref += [(float(v), 100 * r + i, i) for i, v in enumerate(f)]
    heapq.heapify(ref)
    for _ in range(40):  # some out before re-keying
        assert o.pop() == heapq.heappop(ref)
    f, nid, slot = o.entries()
    assert sorted(zip(f.tolist(), nid.tolist(), slot.tolist())) == sorted(ref)
    f2 = f * 2.0 - nid * 1e-3
    o.replace_all(f2, nid, slot)
    ref = [(float(a), int(b), int(c)) for a, b, c in zip(f2, nid, slot)]
    heapq.heapify(ref)
    while ref:
        assert o.pop() == heapq.heappop(ref)
    assert not o and len(o) == 0


def test_the_second_escalation_switches_to_the_escalation_heuristic_and_rekeys_with_it():
    import dataclasses

    ev, goal, prob = _wall_problem(epsilon=1.5, escalate_after=16, nodes_per_launch=4)
    base = euclid_h(goal)
    strong = lambda x, y, yaw: 1.3 * base(x, y, yaw)  # noqa: E731
    made = []
    prob = dataclasses.replace(prob, escalation_heuristic=lambda: made.append(1) or strong)
    s = HybridAStar(prob)
    while True:
        parents = s.next_parents()
        if parents is None:
            break
        # the switch comes with the second escalation (eps 1.5 -> 3 -> 6)
        assert (s.h is strong) == (s.stats.escalations >= 2)
        assert _open_entries_agree(s, strong if s.stats.escalations >= 2 else base)
        s.add_children(ev.evaluate_packed(parents))
        assert _open_entries_agree(s, strong if s.stats.escalations >= 2 else base)
    assert s.outcome == "goal" and s.stats.escalations == 2 and made == [1]
