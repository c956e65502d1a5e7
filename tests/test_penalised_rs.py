"""Reeds-Shepp lengths with reverse metres penalised (the heuristic's table near the
goal when the search counts reverse motion dearer): the vectorised minimum against the
words one by one, penalty 1 = plain lengths, forward only = no reverse piece, and the
planner's choice of table."""

from __future__ import annotations

import math

import numpy as np
import pytest

import adp_ti
from adp_ti.model.reeds_shepp import reeds_shepp_lengths, reeds_shepp_paths, reeds_shepp_penalised_lengths
from adp_ti.errors import ConfigError

R = 3.3


def _brute(start, p):
    best = math.inf
    for q in reeds_shepp_paths(np.asarray(start), np.zeros(3), R):
        if math.isinf(p) and any(L < -1e-9 for _, L in q.segments):
            continue
        best = min(best, sum(L if L > 0 else p * -L for _, L in q.segments))
    return best


@pytest.mark.parametrize("p", [1.5, 3.0, math.inf])
def test_penalised_lengths_equal_the_cheapest_word(p):
    rng = np.random.default_rng(11)
    S = np.c_[rng.uniform(-12, 12, (250, 2)), rng.uniform(-np.pi, np.pi, 250)]
    got = reeds_shepp_penalised_lengths(S, np.zeros(3), R, p)
    want = np.array([_brute(s, p) for s in S])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    plain = reeds_shepp_lengths(S, np.zeros(3), R)
    assert np.all(got >= plain - 1e-9)
    assert np.any(got > plain + 0.1)  # some cheapest words reverse


def test_penalty_one_is_the_plain_length_and_bad_penalties_are_refused():
    rng = np.random.default_rng(2)
    S = np.c_[rng.uniform(-8, 8, (500, 2)), rng.uniform(-np.pi, np.pi, 500)]
    np.testing.assert_allclose(reeds_shepp_penalised_lengths(S, np.zeros(3), R, 1.0),
                               reeds_shepp_lengths(S, np.zeros(3), R), atol=1e-9)
    for bad in (0.5, float("nan"), -1.0):
        with pytest.raises(ConfigError, match="reverse_penalty"):
            reeds_shepp_penalised_lengths(S, np.zeros(3), R, bad)


def test_a_goal_straight_behind_costs_the_penalty_or_a_turn():
    """A goal 5 m straight behind with the same heading: 5 m in reverse (plain), 15 m at
    penalty 3, and forward only a loop that turns round (more than 2 pi R)."""
    s = np.array([[5.0, 0.0, 0.0]])
    assert reeds_shepp_penalised_lengths(s, np.zeros(3), R, 1.0)[0] == pytest.approx(5.0)
    p3 = reeds_shepp_penalised_lengths(s, np.zeros(3), R, 3.0)[0]
    assert p3 == pytest.approx(min(15.0, _brute(s[0], 3.0)))
    assert reeds_shepp_penalised_lengths(s, np.zeros(3), R, math.inf)[0] > 2 * math.pi * R


def test_the_planner_uses_the_penalised_table_only_with_an_inflated_heuristic(tmp_path, monkeypatch):
    monkeypatch.setenv("ADP_TI_CACHE_DIR", str(tmp_path))
    t = adp_ti.Terrain(elevation=np.zeros((60, 60)), resolution_m=0.5)
    pens = {}
    for name, kw in (("default", {}), ("paper", dict(driving="paper")), ("eps1", dict(epsilon=1.0)),
                     ("forward", dict(forward_only=True))):
        pens[name] = adp_ti.Planner(t, **kw).heuristics.rs_table().reverse_penalty
    assert pens["default"] == adp_ti.model.costs.DEFAULT_REVERSE_PENALTY
    assert pens["paper"] == 1.0 and pens["eps1"] == 1.0 and math.isinf(pens["forward"])


@pytest.mark.parametrize("kw", [dict(reverse_penalty=3.0), dict(forward_only=True)], ids=["penalty", "forward"])
def test_at_epsilon_one_the_heuristic_stays_under_the_cost_left_with_the_driving_options(kw):
    """With a reverse penalty or forward only, epsilon = 1 keeps the plain Reeds-Shepp
    table and the cost map: h at every point of the path found stays under the cost
    left (even counted without the penalty, which only adds)."""
    from conftest import cost_left_and_h

    t = adp_ti.scenes.paper_scene("low")
    pl = adp_ti.Planner(t, epsilon=1.0, nodes_per_launch=1, max_time_s=60.0, goal_side_after=None,
                        terrain_walls=False, **kw)
    assert pl.heuristics.rs_table().reverse_penalty == 1.0
    for s, g in (((68.26, 81.64, 0.1), (84.14, 83.93, -0.35)), ((72.71, 40.03, 1.17), (56.16, 52.67, 1.03))):
        got = cost_left_and_h(pl, s, g)
        assert got is not None
        r, after, h = got
        assert np.all(h <= after + 1e-6), (h - after).max()
