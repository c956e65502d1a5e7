"""The metric suite on hand-made paths with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from adp_ti import ConfigError, Terrain, Vehicle
from adp_ti.model.metrics import (final_turn_radius, implied_steer, reason_map, resample_polyline,
                            score_path, summarise, tangent_heading)
from adp_ti.model.path import curvature
from adp_ti.reference.evaluator import NumpyEvaluator


def flat(width_m=60.0, height_m=40.0, res=0.5, obstacles=None):
    H, W = int(height_m / res), int(width_m / res)
    return Terrain(np.zeros((H, W)), res, obstacles=obstacles, name="flat")


@pytest.fixture(scope="module")
def ev_flat():
    return NumpyEvaluator(flat())


def test_resample_keeps_ends_and_spacing():
    xy = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.2]])
    r = resample_polyline(xy, 0.5)
    assert np.allclose(r[0], xy[0]) and np.allclose(r[-1], xy[-1])
    arc = np.r_[0, np.cumsum(np.hypot(*np.diff(xy, axis=0).T))]
    assert r.shape[0] == 16  # 7.2 m of arc: 15 equal steps of 0.48 m
    steps = np.hypot(*np.diff(r, axis=0).T)
    # chords at the corner are shorter than the 0.48 m of arc, never longer
    assert np.all(steps <= arc[-1] / 15 + 1e-9) and np.all(steps > 0.3)
    assert np.isclose(steps[:5], arc[-1] / 15).all()


def test_resample_rejects_bad_input():
    with pytest.raises(ConfigError):
        resample_polyline(np.zeros((3, 3)), 0.5)
    with pytest.raises(ConfigError):
        resample_polyline(np.array([[0, 0], [np.nan, 1.0]]), 0.5)
    with pytest.raises(ConfigError):
        resample_polyline(np.array([[0, 0], [1.0, 1.0]]), 0.0)


def test_straight_line_has_zero_smoothness_and_full_pass_rate(ev_flat):
    xy = np.array([[5.0, 20.0], [50.0, 20.0]])
    m, path = score_path(ev_flat, xy, time_s=0.25)
    assert m["resampled"] and m["time_s"] == 0.25
    assert m["smoothness"] == pytest.approx(0.0, abs=1e-18)
    assert np.allclose(path.poses[:, 2], 0.0)
    assert m["length_m"] == pytest.approx(45.0)
    assert m["pass_rate"] == 1.0 and m["interference_points"] == 0
    assert m["max_steer_deg"] == pytest.approx(0.0, abs=1e-9)
    assert math.isinf(m["final_turn_radius_m"])
    assert m["gear_shifts"] == 0
    assert m["max_abs_pitch_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["min_clearance_m"] == pytest.approx(Vehicle().ground_clearance_m, abs=1e-6)


@pytest.mark.parametrize("R", [6.0, 12.0])
def test_circle_has_curvature_one_over_r(R):
    th = np.linspace(0, math.pi, 2000)
    xy = np.stack([30 + R * np.cos(th), 5 + R * np.sin(th)], 1)
    r = resample_polyline(xy, 0.5)
    poses = np.column_stack([r, tangent_heading(r)])
    k = curvature(poses)[1:-1]  # the ends: one-sided tangents
    assert np.allclose(np.abs(k), 1.0 / R, rtol=2e-3)
    st = implied_steer(poses, 1.8)[2:-1]
    assert np.allclose(np.abs(st), math.atan(1.8 / R), rtol=3e-3)
    assert final_turn_radius(poses, 10.0) == pytest.approx(R, rel=0.03)
    # a circle has constant curvature: its smoothness is ~0 (only the discretisation)
    ev = NumpyEvaluator(flat(60, 40))
    m, _ = score_path(ev, xy)
    assert m["smoothness"] < 1e-3  # end effects only; a 45 deg corner gives > 1e-2
    assert m["max_steer_deg"] == pytest.approx(math.degrees(math.atan(1.8 / R)), rel=0.02)


def test_a_corner_is_less_smooth_than_a_straight_line(ev_flat):
    m1, _ = score_path(ev_flat, np.array([[5.0, 5.0], [50.0, 5.0]]))
    m2, _ = score_path(ev_flat, np.array([[5.0, 5.0], [25.0, 5.0], [45.0, 25.0]]))
    assert m2["smoothness"] > 1e-2 and m1["smoothness"] < 1e-12
    assert m2["max_steer_deg"] > 30.0 and m2["steer_over_limit_share"] > 0


def test_distance_to_a_known_obstacle():
    res = 0.5
    obst = np.zeros((80, 120), dtype=bool)
    obst[60:, :] = True  # cell centres from y = 30.25 m up
    ev = NumpyEvaluator(flat(60, 40, res, obstacles=obst))
    y = 20.25  # 10 m below the nearest obstacle cell centre
    m, path = score_path(ev, np.array([[5.0, y], [50.0, y]]))
    assert m["mean_obstacle_dist_m"] == pytest.approx(10.0, abs=1e-3)
    assert m["min_obstacle_dist_m"] == pytest.approx(10.0, abs=1e-3)
    assert m["interference_points"] == 0
    # a path into the obstacles: interference points, counted by reason, lower pass rate
    m2, _ = score_path(ev, np.array([[5.0, y], [40.0, 35.0]]))
    assert m2["interference_points"] > 0
    assert m2["interference_collision"] + m2["interference_bounds"] == m2["interference_points"]
    assert m2["pass_rate"] <= 1.0 - m2["interference_share"] + 1e-12


def test_an_adp_path_is_scored_as_given(ev_flat):
    from adp_ti.model.path import Path

    poses = np.array([[5.0 + 0.5 * k, 10.0, 0.0] for k in range(30)])
    gear = np.r_[np.ones(15), -np.ones(15)]
    steer = np.zeros(30)
    p = Path.from_evaluation(ev_flat.evaluate_path(poses, gear, steer))
    m, scored = score_path(ev_flat, p)
    assert not m["resampled"]
    assert np.array_equal(scored.poses, poses)
    assert m["gear_shifts"] == 1


def test_summarise_mean_std_ci():
    s = summarise([1.0, 2.0, 3.0, math.inf, None])
    assert s["n"] == 3 and s["mean"] == 2.0 and s["std"] == 1.0
    assert s["ci95"] == pytest.approx(stats.t.ppf(0.975, 2) / math.sqrt(3))
    assert summarise([])["n"] == 0 and math.isnan(summarise([])["mean"])
    assert summarise([4.0])["std"] == 0.0


def test_taichi_and_numpy_evaluators_score_alike():
    from adp_ti import scenes
    from adp_ti.evaluation.taichi_evaluator import Evaluator

    t = scenes.small_scene("high", seed=2)
    xy = np.array([[3.0, 3.0], [15.0, 12.0], [26.0, 27.0]])
    m_ti, p_ti = score_path(Evaluator(t), xy)
    m_np, p_np = score_path(NumpyEvaluator(t), xy)
    assert np.array_equal(p_ti.valid, p_np.valid)
    for k in ("length_m", "mean_obstacle_dist_m", "max_abs_pitch_deg", "max_abs_roll_deg"):
        assert m_ti[k] == pytest.approx(m_np[k], rel=1e-3, abs=1e-3), k
    assert m_ti["pass_rate"] == pytest.approx(m_np["pass_rate"], abs=0.03)


def test_reason_map_marks_obstacles():
    obst = np.zeros((40, 60), dtype=bool)
    obst[18:22, 28:32] = True
    ev = NumpyEvaluator(flat(30, 20, 0.5, obstacles=obst))
    r = reason_map(ev, 0.0, stride=2)
    assert r.shape == (20, 30)
    assert (r == 2).any() and (r == 0).any() and (r == 1).any()  # collision, free, bounds
