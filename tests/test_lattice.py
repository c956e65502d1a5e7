"""The heading-aware lattice cost-to-go near the goal (adp_ti.heuristics.lattice) and
the search's switch to it when a query escalates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import scenes
from adp_ti.heuristics.lattice import ANGLES, STEPS, HeadingLattice, LatticeHeuristic, heading_index, lattice_edges
from adp_ti.reference.search import lattice_cost_to_go_reference
from adp_ti.planner import Planner


@pytest.fixture(scope="module")
def high():
    return Planner(scenes.paper_scene("high")).prepare()


def test_the_headings_are_the_graphs_16_moves_in_angle_order():
    assert len(STEPS) == 16 and len(set(STEPS)) == 16
    assert np.all(np.diff(ANGLES) > 0)
    assert heading_index(ANGLES).tolist() == list(range(16))
    assert heading_index(np.array([math.pi - 1e-9, -math.pi + 1e-9])).tolist() == [15, 15]  # +-pi: one heading


def test_the_lattice_equals_its_plain_dijkstra_twin(high):
    """On a box around a goal among obstacles on the paper-high slope: every node's cost,
    the unreached ones included (they read the largest finite cost)."""
    goal = (24.979467, 120.733638, -2.200273808496057)
    w = high.weights_for(goal, goal)[0]
    lat = HeadingLattice(high.evaluator, high.vehicle, goal, w, 3.0, box_m=7.0)
    assert 0.1 < lat.reached < 1.0 and not lat.valid.all()
    turn = 0.5 * high.vehicle.min_turning_radius_m * w[2]
    ref = lattice_cost_to_go_reference(lat.valid, lat.cell, w[2], 3.0, turn, lat.goal_node)
    fin = np.isfinite(ref)
    assert fin.mean() == pytest.approx(lat.reached)
    np.testing.assert_allclose(lat.cost[fin], ref[fin], rtol=1e-12)
    assert np.all(lat.cost[~fin] == ref[fin].max())
    # no edge touches a node the vehicle model rejects
    src, dst, _ = lattice_edges(lat.valid, lat.cell, w[2], 3.0, turn)
    assert lat.valid.ravel()[src].all() and lat.valid.ravel()[dst].all()


def test_the_lookup_reads_the_node_of_a_pose_and_nothing_outside_the_box(high):
    goal = (50.0, 75.0, 0.3)
    w = high.weights_for(goal, goal)[0]
    lat = HeadingLattice(high.evaluator, high.vehicle, goal, w, 3.0, box_m=5.0)
    ox, oy = high.evaluator.terrain.origin_m
    rng = np.random.default_rng(2)
    cx, cy = rng.uniform(40, 60, 200), rng.uniform(65, 85, 200)
    yaw = rng.uniform(-math.pi, math.pi, 200)
    half = 0.5 * high.vehicle.wheelbase_m
    xl, yl = cx - half * np.cos(yaw) - ox, cy - half * np.sin(yaw) - oy  # rear axles, map-local
    got = lat.lookup(xl, yl, yaw)
    want = np.array([lat.cost.ravel()[lat.node(a, b, c)] for a, b, c in zip(cx, cy, yaw)])
    inside = (cx >= lat.bx0) & (cx < lat.bx0 + lat.nx) & (cy >= lat.by0) & (cy < lat.by0 + lat.ny)
    assert inside.any() and not inside.all()
    np.testing.assert_array_equal(got[inside], want[inside])
    assert np.all(got[~inside] == 0.0)
    h = LatticeHeuristic(lambda x, y, t: np.full(np.shape(x), 1.0), lat)
    np.testing.assert_array_equal(h(xl, yl, yaw), np.maximum(1.0, got))


def test_a_goal_behind_a_heading_dependent_barrier_is_found_with_the_lattice():
    """Paper-high, seed 0's 15th query: the goal lies west of a crest that lifts a wheel
    at the headings that would cross it, which the heading-blind cost map does not
    see; escalation alone still fills a plateau east of it (24,745 expansions)."""
    t = scenes.paper_scene("high")
    start, goal = (77.561438, 79.695429, -2.073523704706269), (24.979467, 120.733638, -2.200273808496057)
    # the search's paths compared (the smoother, after the search, is not what this tests)
    r = Planner(t, smooth=False).plan(start, goal)
    assert r.ok and r.stats["escalations"] == 2
    # without the switch: the same search with no escalation heuristic
    pl = Planner(t, smooth=False)
    pl._escalation_heuristic = lambda *a: None
    plain = pl.plan(start, goal)
    assert plain.ok
    assert r.stats["expansions"] * 3 < plain.stats["expansions"]
    assert r.path.cost(r.weights) <= plain.path.cost(plain.weights) * 1.05
