"""Budgets that count all of a query's time, refusals with the fix named, and maps
large enough that the set-up and the closed set must grow with the query."""

from __future__ import annotations

import time

import numpy as np
import pytest

from adp_ti import Terrain
from adp_ti.planner import Planner, Status




# ---- budgets ---------------------------------------------------------------------------


def test_too_fine_a_map_is_refused_with_the_fix_named():
    from adp_ti.errors import ConfigError

    t = Terrain(elevation=np.zeros((2000, 2000)), resolution_m=2e-3)  # 4 m x 4 m at 2 mm
    with pytest.raises(ConfigError, match="resample the terrain"):
        Planner(t)


def test_loose_clearance_bound_still_bounds(monkeypatch):
    """The square-filter bound used on very fine maps is never below the disc bound."""
    import adp_ti.evaluation.taichi_evaluator as E

    rng = np.random.default_rng(4)
    z = rng.normal(0, 0.2, (60, 70)).cumsum(0) * 0.1
    exact = E.clearance_bound_layers(z, 0.5, 2.7)
    monkeypatch.setattr(E, "MAX_DISC_OFFSETS", 10)
    loose = E.clearance_bound_layers(z, 0.5, 2.7)
    np.testing.assert_array_equal(exact[0], loose[0])
    assert np.all(loose[2] >= exact[2] - 1e-5)


def test_max_time_counts_the_heuristic():
    """A budget the query's set-up alone exceeds: TIMED_OUT before the search, with the
    time it really took, and no one-point "path"."""
    t = Terrain(elevation=np.zeros((300, 300)), resolution_m=0.1)
    pl = Planner(t, max_time_s=1e-4)
    t0 = time.perf_counter()
    r = pl.plan((4, 4, 0), (26, 26, 0))
    wall = time.perf_counter() - t0
    assert r.status is Status.TIMED_OUT and "before the search" in r.message
    assert r.stats["expansions"] == 0
    assert 1e-4 < r.stats["time_total_s"] <= wall + 1e-3
    assert r.path is None and r.metrics == {}
    assert pl.plan((4, 4, 0), (26, 26, 0)).status is Status.TIMED_OUT  # every query


def test_weights_that_would_overflow_costs_are_refused():
    from adp_ti.errors import ConfigError

    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0)
    with pytest.raises(ConfigError, match="scale them down"):
        Planner(t, weights=[1e308] * 8)
    with pytest.raises(ConfigError, match="scale them down"):
        Planner(t, weights=[1e12, 1, 1, 1, 1, 1, 1, 1])
    assert Planner(t, weights=[1e6] * 8).plan((5, 5, 0), (30, 30, 1)).ok  # only ratios matter


def test_a_1_km_map_at_1_m_plans_with_default_options():
    """1,000 x 1,000 cells, a 700 m query across the relief: default options (the dense
    closed set of old refused maps over 60 M bins; this one has 72 M)."""
    from adp_ti.bench.scale import _poses
    from adp_ti.scenes import relief_scene

    t = relief_scene(1000.0, 1.0, seed=3)
    pl = Planner(t)
    s, g = _poses(pl, 700.0, 5)
    r = pl.plan(s, g)
    assert r.ok, r.message
    assert r.path.length_m >= 700.0 - 1.0
    assert r.stats["bins_allocated"] < 0.05 * t.height * t.width * 72  # grows with the query
    assert_valid = pl.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad)
    assert assert_valid.all_valid


def test_scale_figure_is_written(tmp_path):
    from adp_ti.plotting.scale import plot_scale

    rows = []
    for size, length in ((100, 50), (500, 50), (2000, 50), (2000, 500), (2000, 1500)):
        rows.append({"size_m": size, "cells": (size * 2) ** 2, "length_m": length,
                     "terrain_s": 0.001 * size, "planner_s": 0.002 * size, "first_plan_s": 0.3 + 0.001 * length,
                     "warm_plan_s": 0.0005 * length, "peak_rss_gib": 0.1 + size / 2000})
    out = tmp_path / "scale.png"
    plot_scale(rows, 50, out)
    assert out.stat().st_size > 10_000
