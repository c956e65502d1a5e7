"""Direction-masked edges of the cost map (axis masks): which of the graph's move axes
some valid heading allows at a cell.  The Taichi kernel against its float64 twin and
against the definition through the path evaluator; zero masks are exactly the soft
walls; a flank climbable only across its fall line loses the graph's moves along the
contour; and the cost-to-go with masks stays under the cost exact A* finds on hills."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import cost_left_and_h

import adp_ti
from adp_ti import Terrain, scenes
from adp_ti.heuristics.builder import HeuristicBuilder
from adp_ti.heuristics.graph import MOVE_AXIS, MOVES
from adp_ti.reference.evaluator import NumpyEvaluator
from adp_ti.evaluation.softwalls import (
    AXIS_ANGLES, FULL_MASK, axis_cover, axis_masks_by_path, axis_tolerance, headings,
)


@pytest.fixture(scope="module")
def hills():
    return scenes.hills_scene(120.0, 0.5, seed=1, n_hills=4, flank_deg=28.0)


def test_axis_cover_and_the_tolerance():
    v = adp_ti.Vehicle()
    tol = axis_tolerance(v)
    assert math.degrees(tol) == pytest.approx(26.565 + math.degrees(math.atan(0.5 * math.tan(v.max_steer_rad))), abs=1e-3)
    assert axis_cover(0.0, 1e-6) == 1  # axis 0 only
    assert axis_cover(math.pi, 1e-6) == 1  # a heading and its reverse share the axis
    assert axis_cover(0.5 * math.pi, 1e-6) == 1 << 4
    every = np.bitwise_or.reduce(axis_cover(headings(24), tol))
    assert every == FULL_MASK
    assert np.all(axis_cover(headings(24), tol) != 0)  # every heading covers some axis
    # the moves' axes are their directions
    for (di, dj, _), a in zip(MOVES, MOVE_AXIS):
        assert math.atan2(di, dj) % math.pi == pytest.approx(AXIS_ANGLES[a])


def test_the_mask_kernel_matches_its_twin_the_definition_and_the_soft_walls(hills):
    pl = adp_ti.Planner(hills)
    ev = pl.evaluator
    tol = axis_tolerance(pl.vehicle)
    rng = np.random.default_rng(0)
    r = rng.integers(0, hills.shape[0], 1500)
    c = rng.integers(0, hills.shape[1], 1500)
    m = ev.axis_masks(r, c, tol)
    assert m.dtype == np.uint8
    partial = (m != 0) & (m != FULL_MASK)
    assert partial.sum() >= 10 and (m == 0).sum() >= 10 and (m == FULL_MASK).sum() >= 100
    np.testing.assert_array_equal(m == 0, ev.soft_walls(r, c))
    np.testing.assert_array_equal(m[:300], axis_masks_by_path(ev, r[:300], c[:300], tol))
    twin = NumpyEvaluator(hills).axis_masks(r, c, tol)
    # float32 kernel vs float64 twin: threshold flips only, on a few cells
    assert np.mean(twin == m) >= 0.99


def test_a_steep_flank_keeps_the_axes_across_its_fall_line_only(monkeypatch):
    """A plane rising at 26 deg along x (over the 25 deg pitch limit straight up, over
    the 20 deg roll limit along the contour): of the 24 sampled headings only those 30
    deg off the fall line are valid, so the axis along the contour (y, axis 4, 60 deg
    from them) is masked and the fall line's (x, axis 0) is allowed."""
    n, res = 80, 0.5
    X = (np.arange(n) + 0.5) * res
    z = np.tile(X * math.tan(math.radians(26.0)), (n, 1))
    t = Terrain(elevation=z, resolution_m=res)
    pl = adp_ti.Planner(t)
    tol = axis_tolerance(pl.vehicle)
    m = int(pl.evaluator.axis_masks(np.array([40]), np.array([40]), tol)[0])
    assert m & 1 and not m & (1 << 4)
    monkeypatch.setattr(HeuristicBuilder, "AXIS_MASKS", True)
    b = HeuristicBuilder(pl.evaluator, pl.vehicle, pl.cost_params, pl.options)
    b_off = HeuristicBuilder(pl.evaluator, pl.vehicle, pl.cost_params, pl.options)
    b_off._mask = None
    assert b.axis_masks_on
    w = np.ones(8)
    # along the contour the masked graph must zig-zag: its cost-to-go is higher
    goal = (20.0, 8.0)
    g_on = b.graph(w).cost_map(goal, 0.5).cost_to_go
    g_off = b_off.graph(w).cost_map(goal, 0.5).cost_to_go
    i, j = int(32.0 / res), int(20.0 / res)  # 24 m along the contour from the goal
    assert g_on[i, j] > 1.02 * g_off[i, j]
    i, j = int(8.0 / res), int(34.0 / res)  # 14 m up the fall line: no detour
    assert g_on[i, j] == pytest.approx(g_off[i, j], rel=1e-6)


def test_the_masked_cost_to_go_stays_under_exact_a_star_on_hills(monkeypatch):
    """With axis masks (and soft walls: both sampled verdicts), h(start) stays below the
    cost exact A* finds, and at every point of that path h stays below the cost left."""
    monkeypatch.setattr(HeuristicBuilder, "AXIS_MASKS", True)
    t = scenes.hills_scene(120.0, 0.5, seed=2, n_hills=3, flank_deg=28.0)
    exact = adp_ti.Planner(t, epsilon=1.0, nodes_per_launch=1, max_time_s=30.0, goal_side_after=None)
    assert exact.heuristics.axis_masks_on
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(16):
        if checked >= 3:
            break
        P = np.c_[rng.uniform(10, 110, (2, 2)), rng.uniform(-np.pi, np.pi, 2)]
        if not exact.evaluator.evaluate_path(P).valid.all() or np.hypot(*(P[0, :2] - P[1, :2])) < 25:
            continue
        got = cost_left_and_h(exact, P[0], P[1])
        if got is None:
            continue
        r, after, h = got
        assert np.all(h <= after + 1e-6), (h - after).max()
        checked += 1
    assert checked >= 2
