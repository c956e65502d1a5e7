"""The Reeds-Shepp estimate beyond the square table (the inflated search's far field):
the polar table against lengths computed pose by pose, the lookup without it unchanged,
its disk copy, and that it is what turns a start round that faces away from a far goal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti.heuristics import rs_table as rst
from adp_ti.heuristics.rs_table import FAR_BINS, FAR_SHELLS_M, ReedsSheppTable
from adp_ti.model.reeds_shepp import reeds_shepp_length, reeds_shepp_penalised_lengths

R = 3.3


@pytest.fixture(scope="module")
def tables():
    return {p: ReedsSheppTable(R, 0.5, half_extent_m=6.0, reverse_penalty=p) for p in (1.0, 3.0)}


@pytest.mark.parametrize("p", [1.0, 3.0])
def test_far_table_holds_the_length_minus_the_distance_at_each_bin_centre(tables, p):
    t = tables[p]
    rng = np.random.default_rng(3)
    ks, i, j = rng.integers(0, len(FAR_SHELLS_M), 40), rng.integers(0, FAR_BINS, 40), rng.integers(0, FAR_BINS, 40)
    step = 2 * math.pi / FAR_BINS
    for k, a, b in zip(ks, i, j):
        d, phi, yaw = FAR_SHELLS_M[k], -math.pi + a * step, -math.pi + b * step
        start = (d * math.cos(phi), d * math.sin(phi), yaw)
        r = d * (1 + 1e-9)  # just outside the shell (the lookup reads the shell at or below)
        probe = (r * math.cos(phi), r * math.sin(phi))
        want = (reeds_shepp_length(start, (0.0, 0.0, 0.0), R) if p == 1.0 else
                reeds_shepp_penalised_lengths(np.array([start]), np.zeros(3), R, p)[0])
        assert t.far[k, a, b] == pytest.approx(want - d, abs=1e-4)
        # at a bin centre the estimate is that length less the lookup slack
        got = t.lookup(np.array([probe[0]]), np.array([probe[1]]), np.array([yaw]), far=True)[0]
        assert got == pytest.approx(max(want - t.slack_m, d), abs=1e-4)


def test_far_field_is_used_only_when_asked_and_only_outside_the_square(tables):
    t = tables[3.0]
    rng = np.random.default_rng(5)
    far = np.c_[rng.uniform(-90, 90, (500, 2)), rng.uniform(-np.pi, np.pi, 500)]
    far = far[np.abs(far[:, :2]).max(1) > t.half_extent_m + 1]
    dx, dy, dyaw = far.T
    euclid = np.hypot(dx, dy)
    np.testing.assert_array_equal(t.lookup(dx, dy, dyaw), euclid)  # a bound: Euclidean
    est = t.lookup(dx, dy, dyaw, far=True)
    assert np.all(est >= euclid) and np.any(est > euclid + 5.0)
    near = np.c_[rng.uniform(-5, 5, (300, 2)), rng.uniform(-np.pi, np.pi, 300)]
    np.testing.assert_array_equal(t.lookup(*near.T, far=True), t.lookup(*near.T))


def test_a_start_facing_away_costs_its_turn_beyond_the_square(tables):
    """80 m behind the start's back the estimate holds about a turn round (the
    forward-only loop or the penalised reverse), not the bare distance."""
    t = tables[3.0]
    d = 80.0
    est = t.lookup(np.array([d]), np.array([0.0]), np.array([0.0]), far=True)[0]  # facing away
    ahead = t.lookup(np.array([-d]), np.array([0.0]), np.array([0.0]), far=True)[0]  # facing the goal
    assert ahead == pytest.approx(d, abs=0.5)
    assert est > d + 2 * R


def test_far_table_is_stored_and_read_back(tmp_path, monkeypatch):
    monkeypatch.setenv("ADP_TI_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(rst, "_rs_cache", {})
    built = rst.reeds_shepp_table(2.7, 0.5, 3.0)
    f = rst._rs_table_file(2.7, 0.5, 3.0, "rsfar")
    assert f.exists()
    np.testing.assert_array_equal(np.load(f), built.far)
    monkeypatch.setattr(rst, "_rs_cache", {})
    monkeypatch.setattr(ReedsSheppTable, "_lengths", lambda self, s: pytest.fail("rebuilt"))
    again = rst.reeds_shepp_table(2.7, 0.5, 3.0)
    np.testing.assert_array_equal(again.far, built.far)
    np.testing.assert_array_equal(again.table, built.table)


def _plan(far: bool, monkeypatch, epsilon=3.0, goal=(100.0, 40.0, math.pi)):
    from adp_ti import Terrain
    from adp_ti.heuristics import heuristic as hm
    from adp_ti.planner import Planner

    with monkeypatch.context() as m:
        if not far:
            init = hm.Heuristic.__init__

            def no_far(self, *a, **k):
                init(self, *a, **k)
                self.far = False

            m.setattr(hm.Heuristic, "__init__", no_far)
        flat = Terrain(elevation=np.zeros((160, 240)), resolution_m=0.5)
        return Planner(flat, weights=[1] * 8, epsilon=epsilon).plan((30.0, 40.0, 0.0), goal)


#: Two paper-scene queries whose start faces away from a goal 50-90 m off.
TURN_ROUND = [((72.05, 110.68, 0.7173), (84.87, 22.28, 1.3650)),
              ((71.26, 15.70, -2.2150), (52.43, 59.14, -1.3768))]


def test_the_inflated_search_turns_round_with_the_far_field_not_by_flooding(monkeypatch):
    """Starts facing away from their goals: with the far field the inflated search
    expands a fraction of the nodes it needs with the Euclidean distance beyond the
    square table (measured 460 / 240 against 4,111 / 2,607, escalation off), for paths as
    good."""
    from adp_ti.heuristics import heuristic as hm
    from adp_ti.planner import Planner
    from adp_ti.scenes import paper_scene

    # weight escalation off (both triggers): it would cut the searches without the far
    # field short, at 1,024 expansions or on a shot in hand, and the far field is under test
    off = dict(escalate_after=None, escalate_stalled=None)
    planner = Planner(paper_scene("low"), **off)
    lazy = Planner(paper_scene("low"), lazy=True, **off)  # and the lazy search
    with_far = [planner.plan(s, g) for s, g in TURN_ROUND]
    lazy_far = [lazy.plan(s, g) for s, g in TURN_ROUND]
    init = hm.Heuristic.__init__

    def no_far(self, *a, **k):
        init(self, *a, **k)
        self.far = False

    monkeypatch.setattr(hm.Heuristic, "__init__", no_far)
    without = [planner.plan(s, g) for s, g in TURN_ROUND]
    lazy_without = [lazy.plan(s, g) for s, g in TURN_ROUND]
    for a, b in zip(with_far, without):
        assert a.ok and b.ok
        assert a.stats["expansions"] * 3 < b.stats["expansions"], (a.stats["expansions"], b.stats["expansions"])
        assert a.path.cost(a.weights) <= 1.05 * b.path.cost(b.weights)
    for a, b in zip(lazy_far, lazy_without):
        assert a.ok and b.ok
        assert a.stats["expansions"] < b.stats["expansions"], (a.stats["expansions"], b.stats["expansions"])


def test_the_exact_search_never_uses_the_far_field(monkeypatch):
    """epsilon = 1: every heuristic the planner builds reads the table without its far
    field (a bound); the inflated search's every one with it."""
    from adp_ti.heuristics import heuristic as hm

    seen = []
    orig = hm.Heuristic._finish
    monkeypatch.setattr(hm.Heuristic, "_finish",
                        lambda self, d, *a: seen.append((self.far, self.rs, d, a)) or orig(self, d, *a))
    exact = _plan(True, monkeypatch, epsilon=1.0, goal=(50.0, 45.0, 0.5))
    assert exact.ok and seen and not any(far for far, *_ in seen)
    seen.clear()
    assert _plan(True, monkeypatch).ok and seen and all(far for far, *_ in seen)
