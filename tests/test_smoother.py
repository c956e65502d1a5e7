"""The smoother after the search (adp_ti.search.smoother): smoothed paths valid by the
float64 reference at sub-step spacing, no costlier than the search's, within the steering
and steering-rate limits (a jump the segments leave is smoothed in a window); an invalid
improvement is refused; the paper preset keeps the search's path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti.errors import ConfigError
from adp_ti.planner import Planner
from adp_ti.reference.evaluator import NumpyEvaluator
from adp_ti.scenes import paper_scene
from adp_ti.search.smoother import SmootherOptions, smooth, steering_rate

#: Queries on the high-density paper scene with turns in them (x, y, yaw_deg).
QUERIES = [((10.0, 10.0, 0.0), (60.0, 40.0, 90.0)),
           ((20.0, 120.0, -90.0), (80.0, 90.0, 0.0))]


def _rad(q):
    return (q[0], q[1], math.radians(q[2]))


@pytest.fixture(scope="module")
def high():
    return paper_scene("high")


@pytest.fixture(scope="module")
def planners(high):
    return Planner(high), Planner(high, smooth=False)


@pytest.fixture(scope="module")
def pairs(planners):
    on, off = planners
    out = []
    for s, g in QUERIES:
        a, b = on.plan(_rad(s), _rad(g)), off.plan(_rad(s), _rad(g))
        assert a.ok and b.ok, (a.message, b.message)
        out.append((a, b))
    return out


def test_smoothed_paths_are_valid_by_the_reference_at_sub_step_spacing(high, planners, pairs):
    on, _ = planners
    ref = NumpyEvaluator(high, on.model_vehicle, cost_params=on.evaluator.cost_params)
    smoothed = 0
    for a, _ in pairs:
        rep = a.stats["smoother"]
        smoothed += rep["segments_smoothed"]
        p = a.path
        ds = np.hypot(*np.diff(p.poses[:, :2], axis=0).T)
        # sub-step spacing (a segment's last step may differ by its end-pose tolerance, 1 mm)
        assert ds.max() <= on.evaluator.step_m + SmootherOptions().end_tolerance_m
        ev = ref.evaluate_path(p.poses, p.gear, p.steer_rad)
        assert ev.all_valid, np.flatnonzero(~ev.valid)
        assert np.abs(p.steer_rad).max() <= on.vehicle.max_steer_rad + 1e-9
    assert smoothed > 0  # the smoother did something on these queries


def test_smoothing_never_raises_the_cost_and_lowers_the_curvature_change(pairs):
    for a, b in pairs:
        rep = a.stats["smoother"]
        assert a.path.cost(a.weights) <= b.path.cost(b.weights) * (1 + 1e-6)
        assert rep["cost_after"] <= rep["cost_before"] * (1 + 1e-6)
        assert rep["cost_before"] == pytest.approx(b.path.cost(b.weights), rel=1e-9)
        assert a.metrics["smoothness"] < b.metrics["smoothness"]
        assert rep["smoothness_after"] == pytest.approx(a.metrics["smoothness"], rel=1e-9)
        # the gear changes stay where the search put them
        assert a.path.gear_shifts == b.path.gear_shifts
        np.testing.assert_array_equal(a.path.poses[-1], b.path.poses[-1])


def test_smoothed_segments_keep_the_steering_rate_limit(planners, pairs):
    on, _ = planners
    lim = on.vehicle.max_steer_rate_rad_per_m
    for a, b in pairs:
        changed = np.any(a.path.poses != b.path.poses, axis=1)
        rate = steering_rate(a.path.poses, a.path.steer_rad, a.path.gear)
        # steps wholly inside smoothed stretches (both ends moved by the smoother)
        inside = changed[1:] & changed[:-1]
        assert inside.any()
        assert rate[inside].max() <= lim * (1 + 1e-6)
        assert a.metrics["max_steer_rate_rad_per_m"] == pytest.approx(rate.max())


def test_the_smoothed_paths_keep_the_steering_rate_limit_everywhere(planners, pairs):
    """On these queries the search's paths break the rate limit (the lattice's jumps of 20
    degrees and more in one sub-step); the smoothed paths keep it at every step, and the
    report counts the steps over it before and after as the path metric sees them."""
    on, _ = planners
    lim = on.vehicle.max_steer_rate_rad_per_m
    for a, b in pairs:
        rep = a.stats["smoother"]
        before = steering_rate(b.path.poses, b.path.steer_rad, b.path.gear)
        after = steering_rate(a.path.poses, a.path.steer_rad, a.path.gear)
        assert (before > lim * (1 + 1e-9)).sum() == rep["steer_rate_violations_before"] > 0
        assert rep["steer_rate_violations"] == 0
        assert after.max() <= lim * (1 + 1e-9)
        assert a.metrics["max_steer_rate_rad_per_m"] <= lim * (1 + 1e-9)
        assert np.abs(a.path.steer_rad).max() <= on.vehicle.max_steer_rad + 1e-9


def test_a_jump_the_segments_leave_is_smoothed_in_a_rate_window(high, planners):
    """Refuse every long candidate (the segments and their halves): the jumps over the
    rate limit are then smoothed in short windows of their own, valid by the float64
    reference at sub-step spacing, no costlier, within the steering limits."""
    on, off = planners
    lim = on.vehicle.max_steer_rate_rad_per_m
    ref = NumpyEvaluator(high, off.model_vehicle, cost_params=off.evaluator.cost_params)
    s, g = QUERIES[0]
    r = off.plan(_rad(s), _rad(g))
    pe = off.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad)
    windows = []

    def refuse_long(a, b, P):
        P = P.copy()
        if b - a + 1 > 24:  # a segment or a half: off the map (the bounds check refuses it)
            P[len(P) // 2, :2] = -50.0
        else:
            windows.append((a, b))
        return P

    out, rep = smooth(off.evaluator, off.model_vehicle, pe, r.weights, off.options.reverse_penalty,
                      _check=refuse_long)
    assert rep["segments_smoothed"] == 0 and windows
    assert rep["rate_fixes"] > 0
    assert rep["steer_rate_violations"] < rep["steer_rate_violations_before"]
    rate = steering_rate(out.poses, out.steer_rad, out.gear)
    assert (rate > lim * (1 + 1e-9)).sum() == rep["steer_rate_violations"]
    changed = np.flatnonzero(np.any(out.poses != pe.poses, axis=1))
    assert changed.size and all(any(a <= k <= b for a, b in windows) for k in changed)
    ev = ref.evaluate_path(out.poses, out.gear, out.steer_rad)
    assert ev.all_valid, np.flatnonzero(~ev.valid)
    assert rep["cost_after"] <= rep["cost_before"] * (1 + 1e-6)
    assert np.abs(out.steer_rad).max() <= off.vehicle.max_steer_rad + 1e-9


@pytest.mark.parametrize("gear", [1.0, -1.0])
def test_the_solver_s_end_jacobian_matches_finite_differences(gear):
    """The Gauss-Newton steps and the end closing use d p_end / d knots; a wrong pivot
    (the pose before the step instead of after it) stalls the closing a few mm short."""
    from adp_ti.search.smoother import _Batch

    rng = np.random.default_rng(3)
    n = 30
    ds = np.full(n, 0.5)
    ds[-1] = 0.31
    item = (np.array([1.0, 2.0, 0.3]), np.ones((n, 3)), gear, ds, rng.uniform(-0.4, 0.4, n), 0.3, None, None)
    bt = _Batch([item], 2.8, 0.52, 0.35, 1.0, 1.0)
    theta = bt.theta0 + rng.normal(0.0, 0.05, bt.theta0.shape)
    P, delta = bt.rollout(theta)
    J = bt._jend(P, bt._c(delta))[0]
    num = np.zeros_like(J)
    for m in range(bt.Mk):
        t2 = theta.copy()
        t2[0, m] += 1e-6
        dp = (bt.rollout(t2)[0][0, -1] - P[0, -1]) / 1e-6
        num[:, m] = dp * np.array([1.0, 1.0, bt.L])
    np.testing.assert_allclose(J, num, atol=1e-5 * np.abs(num).max())


def test_an_invalid_improvement_keeps_the_search_piece(planners):
    """Hand the smoother a candidate with a pose driven into the map's corner (off the
    map): that segment keeps the search's sub-steps exactly, the path stays valid."""
    _, off = planners
    s, g = QUERIES[0]
    r = off.plan(_rad(s), _rad(g))
    pe = off.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad)
    spoiled = []

    def spoil(a, b, P):
        if not spoiled:
            spoiled.append((a, b))
            P = P.copy()
            P[len(P) // 2, :2] = -50.0  # off the map: the bounds check rejects it
        return P

    out, rep = smooth(off.evaluator, off.model_vehicle, pe, r.weights, off.options.reverse_penalty,
                      SmootherOptions(split_depth=0), _check=spoil)
    assert spoiled
    a, b = spoiled[0]
    # only the first attempt was spoiled: its retry may smooth the segment validly, or the
    # segment keeps the search's poses; the spoiled pose never reaches the path
    assert np.all(out.poses[:, 0] > -1.0)
    assert out.all_valid
    assert rep["cost_after"] <= rep["cost_before"] * (1 + 1e-6)

    def spoil_all(a_, b_, P):
        P = P.copy()
        P[len(P) // 2, :2] = -50.0
        return P

    out2, rep2 = smooth(off.evaluator, off.model_vehicle, pe, r.weights, off.options.reverse_penalty,
                        SmootherOptions(split_depth=0), _check=spoil_all)
    assert rep2["segments_smoothed"] == 0 and rep2["kept_reasons"].get("invalid", 0) > 0
    np.testing.assert_array_equal(out2.poses, pe.poses)  # every piece kept as the search made it
    np.testing.assert_array_equal(out2.steer_rad, pe.steer_rad)
    assert rep2["cost_after"] == pytest.approx(rep2["cost_before"], rel=1e-12)


def test_the_paper_preset_keeps_the_search_path_bit_for_bit(high):
    s, g = QUERIES[1]
    paper = Planner(high, driving="paper")
    assert not paper.smooth
    a = paper.plan(_rad(s), _rad(g))
    b = Planner(high, driving="paper", smooth=False).plan(_rad(s), _rad(g))
    assert a.ok and "smoother" not in a.stats
    np.testing.assert_array_equal(a.path.poses, b.path.poses)
    np.testing.assert_array_equal(a.path.cost_terms, b.path.cost_terms)
    # and smoothing can be asked for there too
    assert Planner(high, driving="paper", smooth=True).smooth


def test_bad_smoother_settings_are_one_line_errors(high):
    with pytest.raises(ConfigError, match="smooth must be"):
        Planner(high, smooth="yes")
    for kw, match in (({"knot_m": 0.0}, "knot_m"), ({"cost_tolerance": -1.0}, "cost_tolerance"),
                      ({"iterations": 0}, "iterations"), ({"segment_m": math.nan}, "segment_m"),
                      ({"steer_weight": -1.0}, "steer_weight"), ({"rate_window_scales": ()}, "rate_window_scales"),
                      ({"rate_window_scales": (1.0, 0.0)}, "rate_window_scales")):
        with pytest.raises(ConfigError, match=match):
            SmootherOptions(**kw)


def test_plan_smooth_options(tmp_path):
    import json

    from typer.testing import CliRunner

    from adp_ti.cli import app

    runner = CliRunner()
    s, g = QUERIES[0]
    args = ["plan", "--terrain", "scene:paper-high", "--start", ",".join(map(str, s)),
            "--goal", ",".join(map(str, g))]
    on = runner.invoke(app, args + ["--out", str(tmp_path / "on.json")])
    off = runner.invoke(app, args + ["--out", str(tmp_path / "off.json"), "--no-smooth"])
    assert on.exit_code == 0 and off.exit_code == 0, on.output + off.output
    assert "smoother          " in on.output and "segments smoothed" in on.output
    timing = next(l for l in on.output.splitlines() if l.startswith("planning time"))
    assert "smoother " in timing and "path and metrics" in timing
    assert "smoother" not in off.output
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("on", "off"))
    assert "smoother" in a["stats"] and "smoother" not in b["stats"]
    assert a["stats"]["smoother"]["cost_after"] <= a["stats"]["smoother"]["cost_before"] * (1 + 1e-6)


def test_the_plan_summary_names_the_steps_over_the_rate_limit():
    from adp_ti.cli.plan import smoother_text

    d = dict(segments_kept=1, segments_smoothed=3, cost_before=10.0, cost_after=9.0, smoothness_before=0.1,
             smoothness_after=0.01, max_steer_rate_after=0.5, steer_rate_limit=0.35, time_s=0.004)
    assert "over it" not in smoother_text(d)
    assert "(limit 0.35, 2 steps over it)" in smoother_text({**d, "steer_rate_violations": 2})
    assert "(limit 0.35, 1 step over it)" in smoother_text({**d, "steer_rate_violations": 1})
