"""Planner: golden scenarios on hand-built terrains, properties over random scenes, and a
contract test for every failure type."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from adp_ti import (
    DEFAULT_WEIGHTS, ConfigError, GoalOccupied, GoalOutsideMap, NoValidPath, PlannerTimedOut,
    StartOccupied, StartOutsideMap, Terrain, Vehicle,
)
from adp_ti.errors import PlannerCancelled
from adp_ti.heuristics import HolonomicGraph
from adp_ti.model.path import curvature
from adp_ti.planner import Planner, Status
from adp_ti.reference.evaluator import NumpyEvaluator
from adp_ti.scenes import small_scene

RES = 0.5
VEH = Vehicle()


def grid(W_m, H_m):
    W, H = int(W_m / RES), int(H_m / RES)
    xs, ys = (np.arange(W) + 0.5) * RES, (np.arange(H) + 0.5) * RES
    X, Y = np.meshgrid(xs, ys)
    return X, Y


def corridor(length_m=40.0, width_m=3.0, total_w=12.0):
    X, Y = grid(length_m, total_w)
    yc = total_w / 2
    obst = np.abs(Y - yc) > width_m / 2
    return Terrain(elevation=np.zeros(X.shape), resolution_m=RES, obstacles=obst, name="corridor"), yc


def assert_valid_everywhere(terrain, path, planner):
    """Every returned pose is valid under the Taichi path evaluator and the NumPy reference."""
    a = planner.evaluator.evaluate_path(path.poses, path.gear, path.steer_rad)
    assert a.all_valid
    b = NumpyEvaluator(terrain, planner.vehicle, cost_params=planner.cost_params).evaluate_path(
        path.poses, path.gear, path.steer_rad)
    assert b.all_valid, [int(r) for r in b.reason[~b.valid]]


# ---- golden scenarios -------------------------------------------------------------------


def test_straight_corridor():
    t, yc = corridor()
    pl = Planner(t)
    r = pl.plan((3.0, yc, 0.0), (36.0, yc, 0.0), raise_on_failure=True)
    P = r.path.poses
    assert np.abs(P[:, 1] - yc).max() < 0.3  # stays on the centre line
    assert np.abs(P[:, 2]).max() < math.radians(6)
    assert r.path.gear_shifts == 0 and np.all(r.path.gear == 1)
    assert r.path.length_m == pytest.approx(33.0, abs=1.5)
    assert_valid_everywhere(t, r.path, pl)


def test_wall_forces_reversing():
    """A 3 m dead-end corridor: the vehicle faces the wall and its goal is behind it; it
    cannot turn around (R_min = 3.1 m), so it must back up."""
    t, yc = corridor(length_m=30.0)
    obst = t.obstacles.copy()
    X, Y = grid(30.0, 12.0)
    obst |= X > 26.0  # the dead end
    t = t.replace(obstacles=obst)
    pl = Planner(t)
    r = pl.plan((20.0, yc, 0.0), (6.0, yc, 0.0), raise_on_failure=True)
    assert np.any(r.path.gear == -1)
    assert np.all(r.path.poses[:, 0] < 26.0)
    assert_valid_everywhere(t, r.path, pl)


def test_ridge_only_a_detour_avoids():
    """A sharp ridge (scrapes the underbody, pitches past the limit) across the map with
    one gap far to the east: the path goes through the gap."""
    X, Y = grid(40.0, 30.0)
    z = 0.9 * np.exp(-0.5 * ((Y - 15.0) / 0.3) ** 2)
    z[(X > 30.0) & (X < 37.0)] = 0.0
    t = Terrain(elevation=z, resolution_m=RES, name="ridge")
    pl = Planner(t)
    r = pl.plan((8.0, 5.0, math.pi / 2), (8.0, 25.0, math.pi / 2), raise_on_failure=True)
    crossing = np.argmin(np.abs(r.path.poses[:, 1] - 15.0))
    assert r.path.poses[crossing, 0] > 29.0  # crossed in the gap
    assert r.path.length_m > 35.0  # far longer than the 20 m straight line
    assert r.metrics["min_clearance_m"] >= 0
    assert_valid_everywhere(t, r.path, pl)


def test_rock_between_the_wheels_allowed_under_a_wheel_not():
    """A 0.25 m rock on the corridor's centre line: straddled it passes under the 0.3 m
    underbody; under a wheel it would lift the diagonal wheel off (stiff springs)."""
    stiff = Vehicle(spring_stiffness_n_per_m=40000.0, spring_free_length_m=0.4)
    t, yc = corridor(length_m=30.0, width_m=2.4, total_w=12.5)  # yc on a cell centre
    X, Y = grid(30.0, 12.5)
    xr = 15.25  # a cell centre
    z = 0.25 * np.exp(-0.5 * (((X - xr) ** 2 + (Y - yc) ** 2) / 0.35**2))
    t = t.replace(elevation=z)
    pl = Planner(t, vehicle=stiff)
    # under a wheel: invalid (lift-off); straddled: valid
    wheel_on_rock = (xr - stiff.wheelbase_m, yc - stiff.track_m / 2, 0.0)
    assert pl.evaluator.evaluate_path(np.array([wheel_on_rock])).reason[0] != 0
    straddle = (xr - stiff.wheelbase_m / 2, yc, 0.0)
    assert pl.evaluator.evaluate_path(np.array([straddle])).all_valid
    r = pl.plan((3.0, yc, 0.0), (27.0, yc, 0.0), raise_on_failure=True)
    # the path drives straight over the rock, straddling it
    centre = r.path.poses[:, :2] + 0.5 * stiff.wheelbase_m * np.c_[np.cos(r.path.poses[:, 2]),
                                                                    np.sin(r.path.poses[:, 2])]
    assert np.min(np.hypot(centre[:, 0] - xr, centre[:, 1] - yc)) < 0.5
    assert r.metrics["min_clearance_m"] < 0.2  # the rock really was under the body
    assert_valid_everywhere(t, r.path, pl)


def test_numpy_evaluator_plans_the_same_corridor():
    t, yc = corridor(length_m=20.0)
    a = Planner(t).plan((3.0, yc, 0.0), (16.0, yc, 0.0))
    b = Planner(t, evaluator="numpy").plan((3.0, yc, 0.0), (16.0, yc, 0.0))
    assert a.ok and b.ok
    np.testing.assert_allclose(a.path.poses, b.path.poses, atol=1e-3)


# ---- properties over random scenes -------------------------------------------------------


def random_valid_pair(planner, rng, min_dist=10.0):
    t = planner.terrain
    x0, x1, y0, y1 = t.extent_m
    for _ in range(200):
        c = np.stack([rng.uniform(x0 + 3, x1 - 3, 32), rng.uniform(y0 + 3, y1 - 3, 32),
                      rng.uniform(-math.pi, math.pi, 32)], 1)
        ok = c[planner.evaluator.evaluate_path(c).valid]
        for k in range(0, ok.shape[0] - 1, 2):
            if math.hypot(*(ok[k, :2] - ok[k + 1, :2])) >= min_dist:
                return ok[k], ok[k + 1]
    raise RuntimeError("no valid pair")


@pytest.fixture(scope="module")
def scene_planners():
    return [Planner(small_scene(d, seed=s), max_time_s=20.0) for d, s in
            (("low", 1), ("high", 2), ("low", 3))]


def test_random_scenes_paths_are_valid_and_end_at_the_goal(scene_planners):
    rng = np.random.default_rng(2024)
    solved = 0
    for pl in scene_planners:
        for _ in range(4):
            s, g = random_valid_pair(pl, rng)
            r = pl.plan(s, g)
            if not r.ok:
                assert r.status in (Status.NO_VALID_PATH, Status.TIMED_OUT)
                continue
            solved += 1
            P = r.path.poses
            np.testing.assert_allclose(P[0], s, atol=1e-9)
            assert math.hypot(*(P[-1, :2] - g[:2])) <= pl.options.goal_tolerance_m + 1e-6
            assert abs((P[-1, 2] - g[2] + math.pi) % (2 * math.pi) - math.pi) <= pl.options.goal_tolerance_rad + 1e-6
            k = np.abs(curvature(P))
            assert k.max() <= 1.0 / pl.vehicle.min_turning_radius_m + 1e-3
            assert_valid_everywhere(pl.terrain, r.path, pl)
    assert solved >= 8  # the random queries are mostly solvable


def test_heuristic_is_admissible_at_epsilon_one(scene_planners):
    rng = np.random.default_rng(7)
    checked = 0
    for base in scene_planners:
        pl = Planner(base.terrain, epsilon=1.0, max_time_s=20.0)
        for _ in range(3):
            s, g = random_valid_pair(pl, rng, min_dist=6.0)
            r = pl.plan(s, g)
            if not r.ok:
                continue
            h = pl.heuristic(s, g, r.weights)
            cost = r.path.cost(r.weights)
            assert h <= cost + 1e-6, (h, cost)
            assert h > 0
            checked += 1
    assert checked >= 5


def test_adding_an_obstacle_never_lowers_the_cost_to_go():
    t = small_scene("low", seed=4)
    goal = (25.0, 25.0)  # a vehicle-centre position
    base = HolonomicGraph(t, VEH, Planner(t).cost_params, DEFAULT_WEIGHTS).cost_map(goal, 0.5)
    rng = np.random.default_rng(1)
    for _ in range(3):
        extra = np.zeros(t.shape, bool)
        i, j = rng.integers(5, t.height - 8), rng.integers(5, t.width - 8)
        extra[i:i + 6, j:j + 3] = True
        t2 = t.with_obstacles(extra)
        more = HolonomicGraph(t2, VEH, Planner(t).cost_params, DEFAULT_WEIGHTS).cost_map(goal, 0.5)
        both = np.isfinite(base.cost_to_go)
        assert np.all(more.cost_to_go[both] >= base.cost_to_go[both] - 1e-9)


def test_repeated_plans_are_identical(scene_planners):
    pl = scene_planners[0]
    s, g = random_valid_pair(pl, np.random.default_rng(3))
    a, b = pl.plan(s, g), pl.plan(s, g)
    assert a.status == b.status
    if a.ok:
        np.testing.assert_array_equal(a.path.poses, b.path.poses)
        assert a.stats["expansions"] == b.stats["expansions"]


# ---- failures ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def open_planner():
    obst = np.zeros((60, 60), bool)
    obst[40:44, 40:44] = True
    X, Y = grid(30.0, 30.0)
    z = np.where(X > 26.0, np.tan(math.radians(35)) * (X - 26.0), 0.0)  # a steep wall east
    t = Terrain(elevation=z, resolution_m=RES, obstacles=obst)
    return Planner(t, max_expansions=50_000)


@pytest.mark.parametrize("start, goal, status, error, match", [
    ((-5.0, 10.0, 0.0), (10.0, 10.0, 0.0), Status.START_OUTSIDE_MAP, StartOutsideMap, "outside the map"),
    ((10.0, 10.0, 0.0), (10.0, 99.0, 0.0), Status.GOAL_OUTSIDE_MAP, GoalOutsideMap, "outside the map"),
    ((21.0, 21.0, 0.0), (5.0, 5.0, 0.0), Status.START_OCCUPIED, StartOccupied, "overlaps an obstacle"),
    ((5.0, 5.0, 0.0), (27.0, 10.0, 0.0), Status.GOAL_OCCUPIED, GoalOccupied, "pitch"),
    ((5.0, 5.0, 0.0), (0.2, 10.0, 0.0), Status.GOAL_OCCUPIED, GoalOccupied, "leaves the map"),
])
def test_endpoint_failures(open_planner, start, goal, status, error, match):
    r = open_planner.plan(start, goal)
    assert r.status is status and not r.ok and r.path is None
    assert r.error_code == error.code
    assert match in r.message
    with pytest.raises(error, match=match):
        open_planner.plan(start, goal, raise_on_failure=True)


def test_search_exhaustion_names_the_dominant_reasons():
    """Steep ground around the goal (no obstacle encloses it): the search runs dry and
    the message names what rejected the primitives."""
    X, Y = grid(24.0, 24.0)
    z = np.where(np.hypot(X - 16, Y - 16) < 5.0, 0.0, 0.0)
    bowl = np.clip(np.hypot(X - 16, Y - 16) - 3.5, 0.0, None)
    z = np.where(bowl > 0, 1.2 * np.minimum(bowl, 3.0), 0.0)  # a pit with 50 deg walls
    t = Terrain(elevation=z, resolution_m=RES)
    r = Planner(t, max_time_s=60.0).plan((16.0, 16.0, 0.0), (4.0, 4.0, 0.0))
    assert r.status is Status.NO_VALID_PATH
    assert "exhausted" in r.message and "clearance" in r.message  # the bumpers dig into the walls


def test_no_valid_path_when_obstacles_enclose_the_goal():
    """The goal sits in a pocket closed by obstacles: the search exhausts and says why."""
    X, Y = grid(30.0, 30.0)
    ring = (np.abs(np.hypot(X - 20, Y - 20) - 4.5) < 0.6)
    t = Terrain(elevation=np.zeros(X.shape), resolution_m=RES, obstacles=ring)
    pl = Planner(t)
    t0 = time.perf_counter()
    r = pl.plan((5.0, 5.0, 0.0), (20.0, 20.0, 0.0))
    assert r.status is Status.NO_VALID_PATH
    assert "obstacles separate the start from the goal" in r.message
    assert time.perf_counter() - t0 < 5  # decided before any search
    assert r.stats["expansions"] == 0
    # the region test is not over-cautious: a 3.2 m gap (the vehicle needs 2.1 m) lets it in
    gap = ring & (X > 20.0) & (np.abs(Y - 20.0) < 1.6)
    r2 = Planner(t.replace(obstacles=ring & ~gap)).plan((5.0, 5.0, 0.0), (20.0, 20.0, 0.0))
    assert r2.ok
    with pytest.raises(NoValidPath):
        r.raise_for_status()


def test_nothing_valid_terminates_promptly():
    """Start on a small pad; everything around it is too steep: prompt NO_VALID_PATH."""
    X, Y = grid(30.0, 30.0)
    z = 3.0 * np.sin(X * 1.3) * np.cos(Y * 1.1)
    pad = np.hypot(X - 8, Y - 8) < 3.5
    z[pad] = z[pad].mean()
    goal_pad = np.hypot(X - 22, Y - 22) < 3.5
    z[goal_pad] = z[goal_pad].mean()
    t = Terrain(elevation=z, resolution_m=RES)
    pl = Planner(t)
    t0 = time.perf_counter()
    r = pl.plan((7.0, 8.0, 0.0), (21.0, 22.0, 0.0))
    assert r.status in (Status.NO_VALID_PATH, Status.START_OCCUPIED)
    assert time.perf_counter() - t0 < 10


def test_timeout_on_a_one_expansion_budget(open_planner):
    pl = Planner(open_planner.terrain, max_expansions=1)
    r = pl.plan((3.0, 3.0, 0.0), (20.0, 12.0, 1.0))
    assert r.status is Status.TIMED_OUT and "expansion budget" in r.message
    with pytest.raises(PlannerTimedOut):
        r.raise_for_status()


def test_cancel_callback():
    t, yc = corridor()
    pl = Planner(t, cancel=lambda: True)
    r = pl.plan((3.0, yc, 0.0), (36.0, yc, 0.0))
    assert r.status is Status.CANCELLED
    with pytest.raises(PlannerCancelled):
        r.raise_for_status()


def test_start_equal_to_goal_gives_one_pose():
    t, yc = corridor()
    r = Planner(t).plan((10.0, yc, 0.2), (10.0, yc, 0.2), raise_on_failure=True)
    assert len(r.path) == 1 and r.path.length_m == 0.0


def test_bad_options_and_inputs_are_typed():
    t, yc = corridor()
    with pytest.raises(ConfigError, match="unknown planner option"):
        Planner(t, epsilonn=2)
    with pytest.raises(ConfigError, match="epsilon"):
        Planner(t, epsilon=0.5)
    with pytest.raises(ConfigError, match="nodes_per_launch"):
        Planner(t, nodes_per_launch=0)
    with pytest.raises(ConfigError, match="weights"):
        Planner(t, weights=[1, 2, 3])
    with pytest.raises(ConfigError, match="finite"):
        Planner(t, weights=[1, 1, 1, 1, 1, 1, 1, float("nan")])
    with pytest.raises(ConfigError, match="three finite numbers"):
        Planner(t).plan((1.0, 2.0), (3.0, 4.0, 0.0))


def test_exact_astar_with_k_one_launches_once_per_expansion():
    t, yc = corridor(length_m=24.0)
    r = Planner(t, nodes_per_launch=1, epsilon=1.0).plan((3.0, yc, 0.0), (20.0, yc, 0.0))
    assert r.ok
    # one launch per expanded node; the node that ends the search is not expanded further
    assert r.stats["expansions"] - 1 <= r.stats["kernel_launches"] <= r.stats["expansions"]
    # the lazy search: one popped child evaluated a launch, which expands it when valid
    r = Planner(t, nodes_per_launch=1, epsilon=1.0, lazy=True).plan((3.0, yc, 0.0), (20.0, yc, 0.0))
    assert r.ok
    assert r.stats["primitive_evaluations"] == r.stats["kernel_launches"] >= r.stats["expansions"] > 1


def test_soft_walls_that_seal_the_goal_fall_back_to_hard_walls():
    """Soft walls are the vehicle model's guess; if they cut the start off from the goal
    the cost map is rebuilt without them instead of leaving the search unguided."""
    X, Y = grid(30.0, 30.0)
    t = Terrain(elevation=np.zeros(X.shape), resolution_m=RES)
    pl = Planner(t)
    hb = pl.heuristics
    assert hb.adopt_soft_walls(np.abs(np.hypot(X - 22, Y - 22) - 5.0) < 1.0)  # a ring around the goal
    s, g = np.array([5.0, 5.0, 0.0]), np.array([22.0, 22.0, 0.0])
    w = pl.weights_for(s, g)[0]
    h = hb.build(s, g, w)
    assert h.cost_map.reached(5.9, 5.0)
    assert h.cost_map.graph.soft is None  # the map without soft walls
    sealed = hb.graph(w, None, True)
    assert not sealed.cost_map((22.9, 22.0), 0.5).reached(5.9, 5.0)
    assert pl.plan(s, g).ok


def test_metrics_with_explicit_scoring_weights():
    from adp_ti.model.path import path_metrics

    t, yc = corridor()
    r = Planner(t).plan((3.0, yc, 0.0), (36.0, yc, 0.0), raise_on_failure=True)
    same = path_metrics(r.path, scoring_weights=DEFAULT_WEIGHTS)
    assert same["pass_rate"] == pytest.approx(r.metrics["pass_rate"])
    assert same["mean_unit_cost"] == pytest.approx(r.metrics["mean_unit_cost"])
    heavy = path_metrics(r.path, scoring_weights=np.r_[DEFAULT_WEIGHTS[:1], 50.0, DEFAULT_WEIGHTS[2:]])
    assert heavy["mean_unit_cost"] > same["mean_unit_cost"]  # the corridor walls are near


def test_utm_sized_origin_plans_the_same_path():
    """Kernels work in map-local float32 coordinates: a map at UTM-sized coordinates
    plans the same path as the same map at the origin, shifted."""
    t = small_scene("low", seed=3)
    off = np.array([512_345.0, 4_123_456.0])
    import dataclasses

    # the hazards move with the map (world coordinates; once left behind, which made this
    # a comparison of two different maps)
    far = t.replace(origin_m=tuple(off), hazards=[dataclasses.replace(h, x_m=h.x_m + off[0], y_m=h.y_m + off[1])
                                                  for h in t.hazards])
    assert far.hazards and far.hazards[0].x_m > off[0]
    s, g = np.array([4.0, 4.0, 0.5]), np.array([22.0, 24.0, 1.2])
    a = Planner(t).plan(s, g)
    b = Planner(far).plan(s + np.r_[off, 0.0], g + np.r_[off, 0.0])
    assert a.status == b.status
    if a.ok:
        np.testing.assert_allclose(b.path.poses[:, :2] - off, a.path.poses[:, :2], atol=2e-3)
        np.testing.assert_allclose(b.path.pitch_rad, a.path.pitch_rad, atol=1e-4)


def test_soft_walls_are_computed_only_where_the_query_goes():
    """Soft walls are computed lazily, per tile of the map that a query's window touches."""
    X, Y = grid(200.0, 60.0)
    t = Terrain(elevation=np.zeros(X.shape), resolution_m=RES)
    pl = Planner(t)
    hb = pl.heuristics
    hb.SMALL_MAP_CELLS = 0  # windows even on this small map
    assert hb.soft_cells_evaluated == 0  # nothing at construction
    assert pl.plan((5.0, 30.0, 0.0), (25.0, 30.0, 0.0)).ok
    touched = hb.soft_cells_evaluated
    assert 0 < touched < t.height * t.width / 2
    full = pl.soft_walls()  # a tool asking for the whole map gets it
    assert full.shape == t.shape and hb.soft_cells_evaluated == t.height * t.width
