"""Shared fixtures: Taichi on the CPU once per session, the shared data folder."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("ADP_TI_ARCH", "cpu")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
LIDAR = SHARED / "data" / "lidar"


@pytest.fixture(scope="session")
def lidar_dir() -> Path:
    if not LIDAR.is_dir():
        pytest.skip("../shared/data/lidar is not present beside the checkout")
    return LIDAR


@pytest.fixture(scope="session", autouse=True)
def _taichi_cpu():
    from adp_ti.evaluation import runtime

    runtime.configure(arch=os.environ.get("ADP_TI_ARCH", "cpu"))
    yield


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def cost_left_and_h(planner, start, goal):
    """Plan ``start`` -> ``goal`` step by step and return (result, cost left after each
    point of the path, the search's h at each point), or None when the query is not
    solved: the per-point admissibility check of the heuristic tests."""
    q = planner.begin(start, goal)
    if not hasattr(q, "search"):
        return None
    q.search.run()
    result = planner.finish(q)
    if not result.ok:
        return None
    step = result.path.cost_terms @ result.weights
    after = np.r_[np.cumsum(step[::-1])[::-1][1:], 0.0]  # the steps after each point
    loc = planner.evaluator.to_local(result.path.poses)
    return result, after, q.search.h(loc[:, 0], loc[:, 1], loc[:, 2])


def valid_pairs(planner, n, seed, min_dist=15.0, max_dist=math.inf):
    """``n`` (start, goal) pairs of valid poses drawn on the planner's map, the two
    ends between ``min_dist`` and ``max_dist`` metres apart."""
    t = planner.terrain
    x0, x1, y0, y1 = t.extent_m
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        c = np.stack([rng.uniform(x0 + 4, x1 - 4, 64), rng.uniform(y0 + 4, y1 - 4, 64),
                      rng.uniform(-math.pi, math.pi, 64)], 1)
        ok = c[planner.evaluator.evaluate_path(c).valid]
        for k in range(0, ok.shape[0] - 1, 2):
            d = math.hypot(*(ok[k, :2] - ok[k + 1, :2]))
            if min_dist <= d <= max_dist and len(out) < n:
                out.append((ok[k], ok[k + 1]))
    return out
