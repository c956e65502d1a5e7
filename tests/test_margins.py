"""The user's safety margins (Vehicle.clearance_margin_m, pitch_margin_rad,
roll_margin_rad, obstacle_inflation_m; plan/batch --clearance-margin, ...): applied by the
model in the search, the shot and the smoother alike; the heuristic stays a lower bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import cost_left_and_h, valid_pairs
from typer.testing import CliRunner

from adp_ti.cli import app
from adp_ti.errors import VehicleError
from adp_ti.model.vehicle import Vehicle
from adp_ti.planner import Planner
from adp_ti.reference.evaluator import NumpyEvaluator
from adp_ti.scenes import paper_scene, small_scene

#: The hard paper-high query of issue 32: valid by the limits, 0.01 m of clearance.
HARD_START = (64.79, 109.02, math.radians(-84.6))
HARD_GOAL = (12.81, 133.14, math.radians(-88.1))


@pytest.fixture(scope="module")
def high():
    return paper_scene("high")


def test_no_margins_is_the_vehicle_itself():
    v = Vehicle()
    assert not v.has_margins and v.with_margins_applied() is v
    m = Vehicle(pitch_margin_rad=0.1, roll_margin_rad=0.05, obstacle_inflation_m=0.3,
                clearance_margin_m=0.05).with_margins_applied()
    assert m.max_pitch_rad == pytest.approx(Vehicle().max_pitch_rad - 0.1)
    assert m.max_roll_rad == pytest.approx(Vehicle().max_roll_rad - 0.05)
    assert m.collision_half_width_m == pytest.approx(Vehicle().collision_half_width_m + 0.3)
    assert not m.has_margins  # applied once


def test_bad_margins_are_one_line_vehicle_errors():
    for kw, match in (({"clearance_margin_m": -0.1}, "clearance_margin_m must be >= 0"),
                      ({"clearance_margin_m": 0.3}, "below ground_clearance_m"),
                      ({"pitch_margin_rad": math.radians(25)}, "keep at least 0.5 deg"),
                      ({"roll_margin_rad": math.nan}, "roll_margin_rad"),
                      ({"obstacle_inflation_m": 1e3}, "obstacle_inflation_m must be <= 100"),
                      ({"max_steer_rate_rad_per_m": 0.0}, "max_steer_rate_rad_per_m")):
        with pytest.raises(VehicleError, match=match) as e:
            Vehicle(**kw)
        assert "\n" not in str(e.value)


def test_the_hard_query_gains_clearance_with_a_clearance_margin(high):
    base = Planner(high).plan(HARD_START, HARD_GOAL)
    margin = 0.08
    pl = Planner(high, vehicle=Vehicle(clearance_margin_m=margin))
    r = pl.plan(HARD_START, HARD_GOAL)
    assert base.ok and r.ok, (base.message, r.message)
    assert base.metrics["min_clearance_m"] < margin  # it scraped by
    assert r.metrics["min_clearance_m"] >= margin - 1e-3  # the kernels' float32 rounding
    assert r.metrics["min_clearance_m"] > base.metrics["min_clearance_m"]
    # the float64 reference, with the margin, accepts every pose (smoothed ones included)
    ref = NumpyEvaluator(high, pl.model_vehicle, cost_params=pl.evaluator.cost_params)
    assert ref.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad).valid.mean() > 0.99


def test_pitch_roll_margins_and_inflation_hold_along_the_path(high):
    base = Planner(high).plan(HARD_START, HARD_GOAL)
    # the goal itself stands at 17.2 deg of pitch: a limit of 18 deg still admits it
    v = Vehicle(pitch_margin_rad=math.radians(7), roll_margin_rad=math.radians(5), obstacle_inflation_m=0.3)
    pl = Planner(high, vehicle=v)
    r = pl.plan(HARD_START, HARD_GOAL)
    assert r.ok, r.message
    assert base.metrics["max_abs_pitch_deg"] > 25 - 7  # without the margin it climbs steeper
    assert r.metrics["max_abs_pitch_deg"] <= 25 - 7 + 1e-3
    assert r.metrics["max_abs_roll_deg"] <= 20 - 5 + 1e-3
    # every pose clear of obstacles by the inflated rectangle (the model's own check)
    assert pl.model_vehicle.safety_margin_m == pytest.approx(0.5)
    assert pl.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad).all_valid


def test_the_heuristic_stays_a_lower_bound_with_margins():
    """Along exact-A* paths (eps = 1, no smoother: the search's own poses), h never
    exceeds the cost left, with every margin set."""
    t = small_scene("high", seed=2)
    v = Vehicle(clearance_margin_m=0.05, pitch_margin_rad=math.radians(3),
                roll_margin_rad=math.radians(3), obstacle_inflation_m=0.25)
    pl = Planner(t, vehicle=v, epsilon=1.0, terrain_walls=False, smooth=False)
    checked = 0
    for s, g in valid_pairs(pl, 3, seed=9, min_dist=12.0):
        got = cost_left_and_h(pl, s, g)
        if got is None:
            continue
        _, after, h = got
        assert np.all(h <= after + 1e-6), (h - after).max()
        checked += 1
    assert checked >= 1


def test_cli_margin_options(tmp_path):
    runner = CliRunner()
    args = ["plan", "--terrain", "scene:paper-low", "--start", "10,10,0", "--goal", "30,20,0",
            "--out", str(tmp_path / "o.json")]
    r = runner.invoke(app, args + ["--pitch-margin", "-1"])
    assert r.exit_code == 2 and "--pitch-margin must be a number >= 0" in r.output
    r = runner.invoke(app, args + ["--clearance-margin", "0.5"])
    assert r.exit_code == 2 and "--clearance-margin" in r.output and "ground_clearance_m" in r.output
