"""Guidance: reachability floods that decide enclosed queries (adp_ti.search.flood),
the enclosure filter of make_queries, and (elsewhere in this file) the heading-aware
cost-to-go."""

from __future__ import annotations

from conftest import cost_left_and_h

import numpy as np
import pytest

import adp_ti
from adp_ti.planner import Status
import adp_ti.search as S
from adp_ti import scenes
from adp_ti.batch import make_queries
from adp_ti.search import ReachabilityFlood, goal_side_flood, goal_zone_poses, start_side_flood

C = 30.0  # the pit scenes' centre


@pytest.fixture(scope="module")
def closed_pit():
    return adp_ti.Planner(scenes.pit_scene(False)).prepare()


@pytest.fixture(scope="module")
def open_pit():
    return adp_ti.Planner(scenes.pit_scene(True)).prepare()


def test_a_goal_in_a_closed_pit_is_decided_by_the_goal_side(closed_pit):
    r = closed_pit.plan((5, 5, 0.3), (C, C, 0.0))
    assert r.status == Status.NO_VALID_PATH
    assert "goal side is enclosed" in r.message
    assert r.stats["goal_side_outcome"] == "exhausted"
    # decided long before the budget, by a sweep that met no way out
    assert r.stats["expansions"] < closed_pit.options.max_expansions // 10
    assert r.stats["goal_side_expansions"] > 1000


def test_a_start_in_a_closed_pit_is_decided_by_the_start_side(closed_pit):
    r = closed_pit.plan((C, C, 0.0), (5, 5, 0.3))
    assert r.status == Status.NO_VALID_PATH
    assert "start side is enclosed" in r.message
    assert r.stats["expansions"] < closed_pit.options.max_expansions // 10


@pytest.mark.parametrize("forward", [True, False])
def test_a_pit_with_a_gap_still_succeeds(open_pit, forward):
    """No feasible query is failed by a flood: the rim's gap is found both ways."""
    s, g = ((5, 5, 0.3), (C, C, 0.0)) if forward else ((C, C, 0.0), (5, 5, 0.3))
    r = open_pit.plan(s, g)
    assert r.ok, r.message
    assert open_pit.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad).all_valid


def test_without_floods_the_closed_pit_burns_its_budget():
    """The test above can fail: with the floods off the same query runs to its budget."""
    pl = adp_ti.Planner(scenes.pit_scene(False), goal_side_after=None, max_expansions=3000)
    r = pl.plan((5, 5, 0.3), (C, C, 0.0))
    assert r.status == Status.TIMED_OUT


def test_a_trapped_goal_on_the_paper_scene_ends_in_a_few_launches():
    """A goal that no motion leaves (the paper scene, a query make_queries drew before its
    enclosure filter): decided by the goal side, without soft walls to hint at it."""
    t = scenes.paper_scene("low")
    pl = adp_ti.Planner(t)
    s, g = (93.098593, 25.851741, 2.6864312224752127), (46.164333, 130.979135, -0.17204914714091982)
    r = pl.plan(s, g)
    assert r.status == Status.NO_VALID_PATH and "goal side is enclosed" in r.message
    assert r.stats["expansions"] < 2000
    off = adp_ti.Planner(t, goal_side_after=None, max_expansions=5000).plan(s, g)
    assert off.status == Status.TIMED_OUT


def test_goal_zone_poses_lie_within_the_tolerance():
    opt = S.SearchOptions()
    P = goal_zone_poses((10.0, 20.0, 3.1), opt, 0.5)
    assert np.allclose(P[0], (10.0, 20.0, 3.1))
    assert np.all(np.hypot(P[:, 0] - 10, P[:, 1] - 20) <= opt.goal_tolerance_m + 1e-9)
    dyaw = np.abs((P[:, 2] - 3.1 + np.pi) % (2 * np.pi) - np.pi)
    assert np.all(dyaw <= opt.goal_tolerance_rad + 1e-9)
    assert len(P) >= 13 * 3  # positions 0.25 m apart, three heading bins


def test_a_flood_enters_each_bin_once_and_its_reverse_states_reach_the_goal(closed_pit):
    """Goal side on the closed pit: every state entered is the exact predecessor of a
    state entered before it (so every one reaches the goal zone by primitives), and no
    bin is entered twice."""
    ev, opt = closed_pit.evaluator, closed_pit.options
    goal = ev.to_local(np.array([[C, C, 0.0]]))[0]
    f = goal_side_flood(ev, opt, goal, max_states=400)
    n_seeds = f.n
    parents_of = {}
    while True:
        p = f.next_parents(32)
        if p is None:
            break
        out = ev.evaluate_packed(p)
        before = f.n
        f.add_children(out)
        for k in range(before, f.n):  # which parent and primitive made state k
            d = np.hypot(out[..., 0] - f._poses[k, 0], out[..., 1] - f._poses[k, 1])
            b, prim = np.unravel_index(np.argmin(d), d.shape)
            parents_of[k] = (p[b, 0:3].astype(float), prim)
    assert f.outcome == "capped" and f.n > n_seeds
    poses = f._poses[:f.n]
    slots = f.grid.slots(poses[:, 0], poses[:, 1], poses[:, 2])
    assert np.unique(slots).size == f.n
    # drive forward from each state with the opposite gear: it lands on its parent
    gear, steer = ev.primitives.gear, ev.primitives.steer_rad
    ks = sorted(parents_of)[:60]
    fwd = ev.evaluate(poses[ks] + np.array([*ev.terrain.origin_m, 0.0]))
    for i, k in enumerate(ks):
        parent, prim = parents_of[k]
        opp = int(np.flatnonzero((gear == -gear[prim]) & np.isclose(steer, steer[prim]))[0])
        assert fwd.valid[i, opp]
        end = ev.to_local(fwd.end_poses[i, opp][None, :])[0]
        assert np.hypot(*(end[:2] - parent[:2])) < 2e-3


def test_floods_run_alone_agree_with_the_planner(closed_pit):
    ev, opt = closed_pit.evaluator, closed_pit.options
    inside = ev.to_local(np.array([[C, C, 0.0]]))[0]
    outside = ev.to_local(np.array([[5.0, 5.0, 0.3]]))[0]
    assert start_side_flood(ev, opt, inside, outside).run(ev) == "exhausted"
    assert goal_side_flood(ev, opt, inside).run(ev) == "exhausted"
    assert start_side_flood(ev, opt, outside, inside, max_states=3000).run(ev) == "capped"


def test_make_queries_writes_no_enclosed_end(monkeypatch):
    t = scenes.pit_scene(False, size_m=30.0, radius_m=4.0)  # a pocket no motion leaves

    def inside(qs):
        return sum(np.hypot(p[0] - 15.0, p[1] - 15.0) < 4.0 for q in qs for p in (q.start, q.goal))

    assert inside(make_queries(t, 40, seed=1, min_dist_m=5.0)) == 0
    monkeypatch.setattr(S, "enclosed", lambda *a, **k: False)  # the filter off: it can fail
    assert inside(make_queries(t, 40, seed=1, min_dist_m=5.0)) > 0


def test_enclosed_names_its_sides():
    t = scenes.pit_scene(False, size_m=30.0, radius_m=4.0)
    pl = adp_ti.Planner(t, terrain_walls=False)
    ev = pl.evaluator
    c = ev.to_local(np.array([[15.0, 15.0, 0.0]]))[0]
    o = ev.to_local(np.array([[3.0, 3.0, 0.0]]))[0]
    assert S.enclosed(ev, pl.options, c, "start") and S.enclosed(ev, pl.options, c, "goal")
    assert not S.enclosed(ev, pl.options, o, "start") and not S.enclosed(ev, pl.options, o, "goal")
    with pytest.raises(ValueError, match="side"):
        S.enclosed(ev, pl.options, c, "middle")


# ---- the cost-to-go: 16-connected, per centre metre, thin soft walls closed -------------


def test_length_factor_is_a_lower_bound_per_centre_metre():
    from adp_ti.model.costs import I_L, I_S
    from adp_ti.heuristics import length_factor, turn_factor

    v = adp_ti.Vehicle()
    w = np.ones(8)
    assert length_factor(v, w) == 1.0  # the default steering weight pays for the centre's travel
    w0 = w.copy()
    w0[I_S] = 0.0
    assert length_factor(v, w0) == pytest.approx(turn_factor(v))
    for ws in (0.0, 0.05, 0.2, 1.0):
        w[I_S] = ws
        phi = length_factor(v, w)
        d = np.linspace(0.0, v.max_steer_rad, 777)
        per_centre_m = (w[I_L] + ws * d) / np.sqrt(1.0 + 0.25 * np.tan(d) ** 2)
        assert np.all(per_centre_m >= w[I_L] * phi - 1e-12)
        assert turn_factor(v) - 1e-12 <= phi <= 1.0


def test_the_graph_is_16_connected_and_within_its_detour_on_open_ground():
    from adp_ti.heuristics import GRID_DETOUR, HolonomicGraph

    t = adp_ti.Terrain(elevation=np.zeros((120, 120), np.float32), resolution_m=0.5)
    pl = adp_ti.Planner(t, terrain_walls=False)
    g = HolonomicGraph(t, pl.vehicle, pl.cost_params, np.ones(8), coarsen=1)
    cm = g.cost_map((30.25, 30.25), 0.1)
    i, j = np.mgrid[0:120, 0:120]
    X, Y = (j + 0.5) * 0.5, (i + 0.5) * 0.5
    e = np.hypot(X - 30.25, Y - 30.25)
    d = cm.coarse
    # the value is the grid distance / detour, minus a cell diagonal: never above the line
    assert np.all(d <= e + 1e-9)
    # and close to it: a knight's move (26.6 deg) costs its own length (an 8-connected
    # grid would charge 8 % more along it, then divide by 1.082)
    far = e > 20
    assert np.all(d[far] >= e[far] / GRID_DETOUR - 0.5 * np.sqrt(2) - 0.2)
    assert GRID_DETOUR == pytest.approx(1.0 / np.cos(0.5 * np.arctan(0.5)))


def test_a_staircase_of_soft_walls_does_not_leak_at_its_corners():
    """A thin diagonal soft wall (cells touching only at corners) blocks the cost map."""
    from adp_ti.heuristics import HolonomicGraph

    n = 60
    t = adp_ti.Terrain(elevation=np.zeros((n, n), np.float32), resolution_m=0.5)
    pl = adp_ti.Planner(t, terrain_walls=False)
    soft = np.zeros((n, n), bool)
    k = np.arange(n)
    soft[k, n - 1 - k] = True  # the anti-diagonal: a staircase
    g = HolonomicGraph(t, pl.vehicle, pl.cost_params, np.ones(8), coarsen=1, soft_walls=soft)
    cm = g.cost_map((5.0, 5.0), 0.1)
    assert not cm.reached_mask[-5, -5]  # across the wall: not reached
    assert cm.reached_mask[5, 5]


def test_heuristic_is_admissible_at_epsilon_one_on_hills():
    """The cost-to-go without soft walls (16-connected, per centre metre: the proven
    part) never exceeds the cost left along the path found by exact A* (eps = 1, one
    node per launch) on a small map of heading-dependent flanks; with soft walls (a
    sampled verdict, not a proof) h(start) stays below the cost found."""
    t = scenes.hills_scene(120.0, 0.5, seed=2, n_hills=3, flank_deg=25.0)
    pl = adp_ti.Planner(t, epsilon=1.0, nodes_per_launch=1, max_time_s=30.0, goal_side_after=None,
                        terrain_walls=False)
    soft = adp_ti.Planner(t, epsilon=1.0, max_time_s=30.0)
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(12):
        if checked >= 3:
            break
        P = np.c_[rng.uniform(10, 110, (2, 2)), rng.uniform(-np.pi, np.pi, 2)]
        if not pl.evaluator.evaluate_path(P).valid.all() or np.hypot(*(P[0, :2] - P[1, :2])) < 25:
            continue
        got = cost_left_and_h(pl, P[0], P[1])
        if got is None:
            continue
        r, after, h = got
        assert np.all(h <= after + 1e-6), (h - after).max()
        assert soft.heuristic(P[0], P[1], r.weights) <= r.path.cost(r.weights) + 1e-6
        checked += 1
    assert checked >= 2


@pytest.mark.slow
def test_a_1_6_km_query_across_hills_and_a_ridge_plans_with_default_options():
    """The guidance benchmark's long query: 2 km x 2 km at 0.5 m, rolling hills with
    heading-dependent flanks, a ridge crossable at two passes, rock fields."""
    from adp_ti.bench.scale import _poses

    t = scenes.hills_scene(2000.0)
    pl = adp_ti.Planner(t)
    s, g = _poses(pl, 1600.0, 0)
    r = pl.plan(s, g)
    assert r.ok, r.message
    assert r.stats["expansions"] <= 100_000


def test_bench_guidance_prints_its_tables():
    """The benchmark runs end to end (tiny settings; no timing is asserted)."""
    from typer.testing import CliRunner

    from adp_ti.cli import app

    r = CliRunner().invoke(app, ["bench", "guidance", "-n", "3", "--density", "low", "--no-hills"])
    assert r.exit_code == 0, r.output
    assert "plans/s" in r.output and "closed pit" in r.output and "NO_VALID_PATH" in r.output
    assert "as drawn before the enclosure filter" in r.output
    assert "primitive kernel" in r.output and "us of wall time a launch" in r.output
    r = CliRunner().invoke(app, ["bench", "guidance", "-n", "2", "--density", "low", "--no-hills", "--lazy"])
    assert r.exit_code == 0, r.output
    assert "but lazy=True" in r.output and "closed pit" in r.output


def test_the_floods_predicted_end_poses_are_the_sub_step_sums_and_the_kernels(closed_pit):
    """The flood predicts each child's end pose in closed form (the parent's heading
    rotating per-primitive sums): equal to summing the sub-steps one by one to 1e-9, and
    to the kernel's float32 end poses well inside the margin the skip trusts."""
    from adp_ti.kernels import layout as lay
    from adp_ti.model.geometry import wrap_angle
    from adp_ti.reference.search import end_poses_reference

    ev, opt = closed_pit.evaluator, closed_pit.options
    rng = np.random.default_rng(5)
    k = 300
    parents = np.stack([rng.uniform(10, 50, k), rng.uniform(10, 50, k), rng.uniform(-np.pi, np.pi, k)], 1)
    goal = ev.to_local(np.array([[C, C, 0.0]]))[0]
    for fl in (goal_side_flood(ev, opt, goal), start_side_flood(ev, opt, goal, goal)):
        x, y, yaw = fl._end_poses(parents)
        pr = ev.primitives
        xr, yr, yawr = end_poses_reference(parents, pr.steer_rad, pr.gear, ev.step_m, ev.n_sub,
                                           ev.vehicle.wheelbase_m, fl.reverse)
        np.testing.assert_allclose(x, xr, atol=1e-9)
        np.testing.assert_allclose(y, yr, atol=1e-9)
        np.testing.assert_allclose(wrap_angle(yaw - yawr), 0.0, atol=1e-12)
        rows = np.zeros((k, lay.PARENT_IN), dtype=np.float32)
        rows[:, 0:3] = parents
        rows[:, lay.PI_DIR] = 1.0 if fl.reverse else 0.0
        out = ev.evaluate_packed(rows).reshape(-1, lay.PRIM_OUT)
        margin = ReachabilityFlood.BIN_MARGIN
        assert np.abs(out[:, 0] - x).max() < 0.2 * margin and np.abs(out[:, 1] - y).max() < 0.2 * margin
        assert np.abs(wrap_angle(out[:, 2] - yaw)).max() < 0.2 * margin


def test_skipping_children_already_entered_changes_nothing(closed_pit, monkeypatch):
    """The flood's skip mask (children predicted in entered bins are not evaluated) enters
    exactly the bins the unmasked flood enters, with fewer evaluations."""
    ev, opt = closed_pit.evaluator, closed_pit.options
    goal = ev.to_local(np.array([[C, C, 0.0]]))[0]
    a = goal_side_flood(ev, opt, goal)
    assert a.run(ev, 192) == "exhausted"
    monkeypatch.setattr(ReachabilityFlood, "BIN_MARGIN", 1e9)  # no child is ever trusted
    b = goal_side_flood(ev, opt, goal)
    assert b.run(ev, 192) == "exhausted"
    assert a.n == b.n and b.skipped == 0 and a.skipped > 0
    sa = np.sort(a.grid.slots(*a._poses[:a.n].T))
    pa = a._poses[:a.n]
    pb = b._poses[:b.n]
    sb_in_a = np.sort(a.grid.slots(pb[:, 0], pb[:, 1], pb[:, 2]))
    np.testing.assert_array_equal(sa, sb_in_a)
    assert pa.shape == pb.shape


def test_a_query_graph_derived_from_the_shared_one_equals_one_built_alone():
    """Soft walls cleared around a query's ends: the graph made from the window's shared
    graph plus the freed edges is the graph built from scratch."""
    from adp_ti.heuristics import HolonomicGraph

    t = scenes.paper_scene("low")
    pl = adp_ti.Planner(t)
    hb = pl.heuristics
    w = pl.weights_for(None, None)[0]
    H, W = t.shape
    full = (0, H, 0, W)
    sw = hb.soft_walls(full)
    base = hb.graph(w, full, True, ())
    ii, jj = np.nonzero(base.soft[10:-10, 10:-10])  # soft walls that are not hard walls
    found = 0
    for k in range(0, ii.size, max(1, ii.size // 40)):  # discs on soft walls
        cx, cy = (jj[k] + 10.5) * 0.5, (ii[k] + 10.5) * 0.5
        clear = ((cx, cy, 3.0),)
        derived = hb.graph(w, full, True, clear)
        assert derived.graph.nnz > base.graph.nnz  # it freed edges
        cleared = sw.copy()
        X, Y = np.meshgrid((np.arange(W) + 0.5) * 0.5, (np.arange(H) + 0.5) * 0.5)
        cleared &= np.hypot(X - cx, Y - cy) > 3.0
        alone = HolonomicGraph(t, pl.vehicle, pl.cost_params, w, coarsen=derived.c, soft_walls=cleared,
                               window=full)
        assert (derived.graph != alone.graph).nnz == 0
        found += 1
        if found >= 3:
            break
    assert found >= 3


@pytest.mark.parametrize("flood_parents", [192, 1536])
def test_a_flood_that_runs_dry_first_does_not_fail_a_query_the_search_solves(monkeypatch, flood_parents):
    """A ring of obstacles around the goal with a 3.2 m gap: soft walls cut it (both
    floods run from the first launch), both floods run dry, and the search still gets in
    (its last piece an analytic shot).  With floods fast enough to run dry long before
    that, neither side may claim an enclosure: the goal side's set shares bins with the
    search's nodes, and the start side's comes within a shot of the goal."""
    from adp_ti import Terrain
    from adp_ti.planner import Planner

    monkeypatch.setattr(Planner, "FLOOD_PARENTS", flood_parents)
    res = 0.5
    xs = (np.arange(60) + 0.5) * res
    X, Y = np.meshgrid(xs, xs)
    ring = np.abs(np.hypot(X - 20, Y - 20) - 4.5) < 0.6
    gap = ring & (X > 20.0) & (np.abs(Y - 20.0) < 1.6)
    t = Terrain(elevation=np.zeros(X.shape), resolution_m=res, obstacles=ring & ~gap)
    # no weight escalation: with it the search gets in before the goal side runs dry,
    # and the race under test is not run
    r = Planner(t, escalate_after=None).plan((5.0, 5.0, 0.0), (20.0, 20.0, 0.0))
    assert r.ok, r.message
    assert r.stats["goal_side_outcome"] == "exhausted"  # it ran dry, and made no claim


def test_weight_escalation_cuts_a_wedged_goal_to_a_few_thousand_expansions():
    """A paper-high query (seed 0's 116th) whose goal sits between two boxes, reached by a
    loop and a short reverse: at epsilon 3 the search fills a 20 m disc around the goal
    (57,883 expansions); escalating after 1,024 expansions (the default) ends it at
    epsilon 6 in under two thousand (1,235 measured; 2,355 with the escalation at
    2,048), for a path a few per cent costlier and within the bound it reports."""
    t = scenes.paper_scene("high")
    start, goal = (19.978946, 123.469378, 1.0467140426339177), (87.072793, 70.509163, 2.5167945741461546)
    r = adp_ti.Planner(t).plan(start, goal)
    plain = adp_ti.Planner(t, escalate_after=None).plan(start, goal)
    assert r.ok and plain.ok
    assert plain.stats["epsilon_final"] == 3.0
    assert r.stats["epsilon_final"] == 6.0 and r.stats["escalations"] == 1 and plain.stats["escalations"] == 0
    from adp_ti.cli.plan import summary_lines

    assert any("escalated to 6 " in line for line in summary_lines(r, 1.0))
    assert not any("escalated" in line for line in summary_lines(plain, 1.0))
    assert r.stats["expansions"] * 10 < plain.stats["expansions"]
    c, c_plain = r.path.cost(r.weights), plain.path.cost(plain.weights)
    assert c <= 1.1 * c_plain
    # the lazy search wedges less deep, and escalation still cuts it by 3 x or more
    r = adp_ti.Planner(t, lazy=True).plan(start, goal)
    plain = adp_ti.Planner(t, escalate_after=None, lazy=True).plan(start, goal)
    # (it escalates twice: the second time for a shot not bettered in 768 expansions)
    assert r.ok and plain.ok and r.stats["escalations"] >= 1
    assert r.stats["expansions"] * 3 < plain.stats["expansions"] < 57_883 // 2
    assert r.path.cost(r.weights) <= 1.1 * plain.path.cost(plain.weights)


def test_a_query_holding_a_shot_it_cannot_better_escalates_before_the_schedule():
    """Paper-low, seed 0's second query: its shot at ~300 expansions is the path it ends
    with, but at epsilon 3 the search goes on proving the bound until a scheduled
    escalation at 2,048 (the default before 1,024; set here, so that the schedule comes
    late).  escalate_stalled (768 by default) escalates it 768 expansions after the
    shot: the same path, in about half the expansions."""
    t = scenes.paper_scene("low")
    start, goal = (89.624535, 49.053862, 1.7188044710608057), (60.237034, 118.309321, 0.005893366018746652)
    r = adp_ti.Planner(t, escalate_after=2048).plan(start, goal)
    plain = adp_ti.Planner(t, escalate_after=2048, escalate_stalled=None).plan(start, goal)
    assert r.ok and plain.ok
    assert r.stats["escalations_stalled"] == 1 and r.stats["epsilon_final"] == 6.0
    assert plain.stats["escalations_stalled"] == 0 and plain.stats["expansions"] > 2048
    assert r.stats["expansions"] < 0.6 * plain.stats["expansions"]
    assert r.path.cost(r.weights) == pytest.approx(plain.path.cost(plain.weights), rel=1e-9)
