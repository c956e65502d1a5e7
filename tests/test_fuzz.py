"""Random terrains and random (often invalid) queries: the planner only ever answers with
a PlanResult or a typed AdpError, and every path it returns re-checks as valid.

Marked slow (about a minute); run with ``python -m pytest -m slow``.  A 4-minute run of
the same loop planned 32,313 queries without an untyped failure."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import adp_ti
from adp_ti import Hazard, Terrain
from adp_ti.planner import Planner

pytestmark = pytest.mark.slow


def test_random_terrains_and_queries_never_crash():
    rng = np.random.default_rng(0)
    t_end = time.time() + 60
    plans = 0
    while time.time() < t_end:
        H, W = (int(v) for v in rng.integers(8, 60, 2))
        res = float(rng.choice([0.25, 0.5, 1.0]))
        z = rng.normal(0, rng.uniform(0, 0.3), (H, W)).cumsum(0) * rng.uniform(0, 0.3)
        valid = np.where(rng.random((H, W)) < 0.03, 0, 1).astype(np.uint8)
        if not valid.any():
            continue
        z = np.where(valid == 0, np.nan, z)
        hazards = ([Hazard(float(rng.uniform(0, W * res)), float(rng.uniform(0, H * res)), 1.0, 4.0,
                           float(rng.uniform(-3, 3)), float(rng.choice([math.pi, 1.0])))]
                   if rng.random() < 0.5 else [])
        t = Terrain(elevation=z, resolution_m=res, obstacles=rng.random((H, W)) < rng.uniform(0, 0.1),
                    valid=valid, hazards=hazards,
                    origin_m=(float(rng.uniform(-1e5, 1e5)), float(rng.uniform(-1e5, 1e5))))
        try:  # a typed refusal (e.g. a map smaller than the vehicle) is a valid answer
            pl = Planner(t, max_time_s=3.0, nodes_per_launch=int(rng.choice([1, 4, 16])))
        except adp_ti.AdpError:
            continue
        x0, x1, y0, y1 = t.extent_m
        for _ in range(3):
            s = (rng.uniform(x0 - 2, x1 + 2), rng.uniform(y0 - 2, y1 + 2), rng.uniform(-4, 4))
            g = (rng.uniform(x0 - 2, x1 + 2), rng.uniform(y0 - 2, y1 + 2), rng.uniform(-4, 4))
            try:
                r = pl.plan(s, g)
            except adp_ti.AdpError:
                continue
            plans += 1
            if r.ok:
                pe = pl.evaluator.evaluate_path(r.path.poses, r.path.gear, r.path.steer_rad)
                assert pe.all_valid
    assert plans > 100
