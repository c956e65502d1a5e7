"""Driving options: the reverse penalty, forward-only planning and the paper preset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import Planner
from adp_ti.model.costs import DEFAULT_REVERSE_PENALTY, DEFAULT_WEIGHTS, I_G, N_COSTS, step_costs
from adp_ti.errors import ConfigError
from adp_ti.search.expansion import AnalyticExpansion
from adp_ti.planner import DRIVING_PRESETS, driving_options
from adp_ti.scenes import paper_scene
from adp_ti.search import SearchOptions

#: A query that the paper's costs drive in reverse nearly end to end.
START, GOAL = (10.0, 140.0, 0.0), (90.0, 10.0, math.radians(-90.0))


@pytest.fixture(scope="module")
def high():
    return paper_scene("high")


@pytest.fixture(scope="module")
def plans(high):
    """That query planned with the paper's costs, the penalty 1.0 given
    explicitly (and no smoother, as the paper preset has none), the default penalty and
    forward only."""
    out = {}
    for name, kw in (("paper", {"driving": "paper"}), ("one", {"reverse_penalty": 1.0, "smooth": False}),
                     ("default", {}), ("forward", {"forward_only": True})):
        pl = Planner(high, **kw)
        out[name] = (pl, pl.plan(START, GOAL))
    return out


def _reverse_steps_m(path):
    ds = np.hypot(*np.diff(path.poses[:, :2], axis=0).T)
    return float(ds[path.gear[1:] < 0].sum())


def test_the_paper_costs_drive_the_query_in_reverse(plans):
    _, r = plans["paper"]
    assert r.ok
    p = r.path
    assert p.reverse_length_m == pytest.approx(_reverse_steps_m(p))
    assert p.reverse_length_m > 0.9 * p.length_m  # the behaviour a vehicle engineer would not accept


def test_the_default_penalty_drops_the_reverse_length(plans, high):
    _, paper = plans["paper"]
    pl, r = plans["default"]
    assert pl.options.reverse_penalty == DEFAULT_REVERSE_PENALTY > 1.0
    assert r.ok
    assert r.path.reverse_length_m < 0.05 * r.path.length_m
    assert r.path.reverse_length_m < 0.05 * paper.path.reverse_length_m
    assert r.metrics["reverse_length_m"] == pytest.approx(r.path.reverse_length_m)
    # the paper cost of the forward route the search found is higher: the penalty, not a
    # better route (the smoother may then take it below: a continuous path is no lattice's)
    found = Planner(high, smooth=False).plan(START, GOAL)
    assert found.path.cost(found.weights, reverse_penalty=1.0) >= paper.path.cost(paper.weights) - 1e-6
    assert r.path.cost(r.weights) <= found.path.cost(found.weights) * (1 + 1e-6)


def test_the_lazy_search_with_the_paper_costs_also_reverses_and_the_penalty_stops_it(high):
    """With the paper's costs the lazy search too drives part of the query in reverse;
    the default penalty brings that under 5 % of the path."""
    paper = Planner(high, driving="paper", lazy=True).plan(START, GOAL)
    default = Planner(high, lazy=True).plan(START, GOAL)
    assert paper.ok and default.ok
    assert paper.path.reverse_length_m > 0.1 * paper.path.length_m
    assert default.path.reverse_length_m < 0.05 * default.path.length_m


def test_forward_only_never_reverses(plans):
    pl, r = plans["forward"]
    assert pl.options.forward_only
    assert r.ok
    assert r.path.reverse_length_m == 0.0
    assert np.all(r.path.gear[1:] > 0)
    assert r.metrics["reverse_length_m"] == 0.0
    # the masked reverse primitives were not evaluated, so none is counted as rejected
    assert sum(r.stats["rejected"].values()) < r.stats["primitive_evaluations"]


def test_the_paper_setting_is_exactly_the_paper_cost(plans):
    pl_paper, paper = plans["paper"]
    pl_one, one = plans["one"]
    assert pl_paper.options.reverse_penalty == 1.0 and not pl_paper.options.forward_only
    assert paper.ok and one.ok
    np.testing.assert_array_equal(paper.path.poses, one.path.poses)
    assert paper.stats["expansions"] == one.stats["expansions"]
    # the cost as the paper defines it: the sum of the weighted terms, no reverse term
    paper_cost = float((paper.path.cost_terms @ paper.weights).sum())
    assert paper.path.cost(paper.weights) == paper_cost
    assert one.path.cost(one.weights) == paper_cost


def test_the_reported_cost_carries_the_penalty(plans):
    _, r = plans["default"]
    p = r.path
    assert p.reverse_penalty == DEFAULT_REVERSE_PENALTY
    expect = float(step_costs(p.cost_terms, r.weights, p.gear, DEFAULT_REVERSE_PENALTY).sum())
    assert p.cost(r.weights) == pytest.approx(expect)
    _, paper = plans["paper"]
    q = paper.path  # mostly reverse: the penalty raises its cost
    assert q.cost(paper.weights, reverse_penalty=2.0) > 1.5 * q.cost(paper.weights)


def test_step_costs_penalise_reverse_steps_but_not_their_gear_shift():
    rng = np.random.default_rng(0)
    terms = rng.uniform(0, 1, (4, N_COSTS))
    gear = np.array([1, -1, -1, 1])
    w = DEFAULT_WEIGHTS
    plain = terms @ w
    c = step_costs(terms, w, gear, 3.0)
    shift = terms[:, I_G] * w[I_G]
    np.testing.assert_allclose(c[[0, 3]], plain[[0, 3]])
    np.testing.assert_allclose(c[[1, 2]], shift[[1, 2]] + 3.0 * (plain - shift)[[1, 2]])
    assert np.all(c >= plain)
    np.testing.assert_array_equal(step_costs(terms, w, gear, 1.0), plain)


def test_a_forward_only_shot_has_no_reverse_segment(plans):
    pl, _ = plans["paper"]
    ev = pl.evaluator
    goal = np.array([60.0, 60.0, 0.0])
    node = np.array([65.0 - ev.terrain.origin_m[0], 60.0 - ev.terrain.origin_m[1], 0.0, 1.0, 0.0])
    both = AnalyticExpansion(ev, pl.vehicle, goal, DEFAULT_WEIGHTS, SearchOptions(reverse_penalty=1.0))(node)
    assert both is not None and (both.gear[1:] < 0).any()  # straight back is the shortest
    pen = AnalyticExpansion(ev, pl.vehicle, goal, DEFAULT_WEIGHTS, SearchOptions(reverse_penalty=2.0))(node)
    pe = ev.evaluate_path(pen.poses, pen.gear, pen.steer_rad)
    assert pen.cost == pytest.approx(float(step_costs(pe.terms[1:], DEFAULT_WEIGHTS, pe.gear[1:], 2.0).sum()),
                                     rel=1e-6)
    assert pen.cost > both.cost
    fwd = AnalyticExpansion(ev, pl.vehicle, goal, DEFAULT_WEIGHTS, SearchOptions(forward_only=True))(node)
    assert fwd is None or np.all(fwd.gear[1:] > 0)


@pytest.mark.parametrize("bad", [0.5, 0.0, -2.0, float("nan"), float("inf"), True, "2", None])
def test_a_bad_reverse_penalty_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="reverse_penalty"):
        SearchOptions(reverse_penalty=bad)


def test_bad_driving_options_are_config_errors(high):
    with pytest.raises(ConfigError, match="forward_only"):
        SearchOptions(forward_only="yes")
    with pytest.raises(ConfigError, match="forward_only"):
        SearchOptions(forward_only=1)
    with pytest.raises(ConfigError, match="driving must be one of"):
        driving_options("fast")
    with pytest.raises(ConfigError, match="reverse_penalty"):
        Planner(high, reverse_penalty=0.9, evaluator="numpy")
    with pytest.raises(ConfigError, match="driving must be one of"):
        Planner(high, driving=2, evaluator="numpy")


def test_the_presets():
    assert driving_options("paper") == {"reverse_penalty": 1.0, "forward_only": False}
    assert driving_options() == DRIVING_PRESETS["default"]
    t = paper_scene("low")
    for mode in ("conveying", "reconnaissance", "sweeping", "takeoff_landing"):  # the modes' too
        opt = Planner(t, mode=mode, evaluator="numpy").options
        assert opt.reverse_penalty == DEFAULT_REVERSE_PENALTY and not opt.forward_only
    opt = SearchOptions()
    assert opt.reverse_penalty == DEFAULT_REVERSE_PENALTY and not opt.forward_only


def test_explicit_options_override_the_preset():
    t = paper_scene("low")
    pl = Planner(t, driving="paper", reverse_penalty=3.0, evaluator="numpy")
    assert pl.options.reverse_penalty == 3.0
    pl = Planner(t, driving="forward_only", evaluator="numpy")
    assert pl.options.forward_only and pl.options.reverse_penalty == DEFAULT_REVERSE_PENALTY


def test_plan_many_takes_the_driving_options(high, plans):
    from adp_ti.batch import plan_many

    out = plan_many(high, [(START, GOAL)], forward_only=True, progress=False)
    assert out[0].ok and out[0].path.reverse_length_m == 0.0
    out = plan_many(high, [(START, GOAL)], driving="paper", progress=False)
    _, paper = plans["paper"]
    np.testing.assert_array_equal(out[0].poses, paper.path.poses)
    assert out[0].cost == paper.path.cost(paper.weights)


def test_the_experiments_plan_with_the_paper_costs(high):
    from adp_ti.experiments import adp_planner

    for variant in ("ADP", "ADP no u/f terms"):
        pl = adp_planner(high, variant, 5.0)
        assert pl.options.reverse_penalty == 1.0 and not pl.options.forward_only


def test_the_summary_reports_the_reverse_length(plans):
    from adp_ti.cli.plan import summary_lines

    _, r = plans["paper"]
    line = next(ln for ln in summary_lines(r, 0.1) if ln.startswith("reverse"))
    assert f"{r.path.reverse_length_m:.1f} m" in line


def test_a_forward_only_start_facing_the_map_edge_says_so():
    t = paper_scene("low")
    pl = Planner(t, forward_only=True, max_expansions=5000)
    x0, x1, y0, y1 = t.extent_m
    y = 0.5 * (y0 + y1)
    # the first valid pose facing the west edge: its nose touches the edge, so every
    # forward primitive leaves the map
    cand = np.array([(x0 + 0.25 * k, y, math.pi) for k in range(1, 40)])
    start = cand[np.flatnonzero(pl.evaluator.evaluate_path(cand).valid)[0]]
    goal = (0.5 * (x0 + x1), y, 0.0)
    r = pl.plan(start, goal)
    assert r.status.value == "NO_VALID_PATH"
    assert "start side is enclosed" in r.message and "forward_only" in r.message
    both = Planner(t).plan(start, goal)
    assert both.ok and both.path.reverse_length_m > 0  # it backs away from the edge


def test_forward_only_with_a_table_too_large_for_the_skip_mask():
    """Beyond MAX_SKIP_PRIMITIVES the reverse children are dropped after the launch."""
    from adp_ti.kernels.layout import MAX_SKIP_PRIMITIVES
    from adp_ti.model.primitives import PrimitiveTable

    n = MAX_SKIP_PRIMITIVES // 2 + 1
    steer = np.radians(np.linspace(-30.0, 30.0, n))
    table = PrimitiveTable(np.r_[steer, steer], np.r_[np.ones(n), -np.ones(n)].astype(int))
    assert table.steer_rad.size > MAX_SKIP_PRIMITIVES
    t = paper_scene("low")
    # penalty 1 and the goal straight behind: a reverse primitive would be the cheapest way
    pl = Planner(t, primitives=table, forward_only=True, reverse_penalty=1.0, max_expansions=20000)
    q = make_query(pl)
    r = pl.plan(*q)
    assert r.ok and r.path.reverse_length_m == 0.0 and np.all(r.path.gear[1:] > 0)


def make_query(pl):
    """A start and a goal 30 m behind it (the same heading), both valid, on the map."""
    x0, x1, y0, y1 = pl.terrain.extent_m
    rng = np.random.default_rng(3)
    while True:
        x, y = rng.uniform(x0 + 10, x1 - 40), rng.uniform(y0 + 10, y1 - 10)
        c = np.array([(x + 30.0, y, 0.0), (x, y, 0.0)])
        if pl.evaluator.evaluate_path(c).valid.all():
            return tuple(c[0]), tuple(c[1])


def test_batch_records_carry_the_reverse_length():
    """A batch record says how far its path drives in reverse (null on failure)."""
    from adp_ti.batch import Query, plan_many

    t = paper_scene("high")
    qs = [Query("back", (10.0, 140.0, 0.0), (90.0, 10.0, math.radians(-90.0))),
          Query("off", (10.0, 140.0, 0.0), (500.0, 10.0, 0.0))]
    res = {r.id: r for r in plan_many(t, qs, driving="paper", progress=False)}
    assert res["back"].ok and res["back"].reverse_m > 100.0  # the paper's costs back all the way
    assert res["back"].reverse_m == pytest.approx(res["back"].path.reverse_length_m)
    assert res["back"].to_record()["reverse_m"] == pytest.approx(res["back"].reverse_m, abs=1e-5)
    assert not res["off"].ok and res["off"].to_record()["reverse_m"] is None
