"""The motion model follows the vehicle, not the grid (issue: terrain of any resolution).

The sub-step, the primitive length and the closed set's xy bins are metres of the
vehicle's motion (``DEFAULT_STEP_M``); heights and layers are read at any (x, y).  With
the sub-step tied to the cell size, a 30 m DEM planned a straight 180 m query as a 983 m
path with 480 m of reverse and poses 30 m apart."""

from __future__ import annotations

import numpy as np
import pytest

from adp_ti import Planner, PrimitiveTable, Terrain
from adp_ti.model.primitives import DEFAULT_STEP_M


def _flat(res: float, size_m: float = 300.0) -> Terrain:
    n = int(round(size_m / res))
    return Terrain(np.zeros((n, n), np.float32), res)


@pytest.mark.parametrize("res", [30.0, 20.0, 10.0])
def test_coarse_dem_plans_the_straight_line(res):
    r = Planner(_flat(res)).plan((60.0, 150.0, 0.0), (240.0, 150.0, 0.0))
    assert r.ok, r.message
    p = r.path
    steps = np.hypot(*np.diff(p.poses[:, :2], axis=0).T)
    assert r.metrics["length_m"] <= 185.0
    assert r.metrics["reverse_length_m"] == 0.0
    assert steps.max() <= 0.5 + 1e-9
    # nothing turns on a flat, open map: the heading stays within a few degrees
    assert np.abs(p.poses[:, 2]).max() < np.radians(5.0)


def test_the_same_motions_at_any_resolution():
    """A 30 m DEM and a 0.25 m survey of the same flat ground plan with the same
    primitives and find the same path."""
    coarse, fine = Planner(_flat(30.0)), Planner(_flat(0.25, 120.0))
    for pl in (coarse, fine):
        assert pl.evaluator.step_m == DEFAULT_STEP_M
        assert pl.evaluator.n_sub * pl.evaluator.step_m == pytest.approx(8 * DEFAULT_STEP_M)
    a = coarse.plan((20.0, 60.0, 0.0), (80.0, 60.0, 0.0))
    b = fine.plan((20.0, 60.0, 0.0), (80.0, 60.0, 0.0))
    assert a.ok and b.ok
    np.testing.assert_allclose(a.path.poses, b.path.poses, atol=1e-6)


def test_a_table_may_still_choose_its_own_step():
    t = PrimitiveTable.preset("default", step_m=0.25)
    assert t.step_m == 0.25 and t.length_m == pytest.approx(8 * 0.25)
    assert PrimitiveTable.preset("default").step_m == DEFAULT_STEP_M
