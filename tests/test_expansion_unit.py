"""The analytic expansion on its own: Reeds-Shepp shots scored by a fake path evaluator
(validity a mask of the plane, the only cost term length), so the shot's choice of
candidate, its guards and its hand-over of the node's state are tested without Taichi
or terrain physics."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from adp_ti.model.reeds_shepp import reeds_shepp_paths
from adp_ti.model.costs import I_L, N_COSTS
from adp_ti.search.expansion import AnalyticExpansion
from adp_ti.kernels import layout as lay
from adp_ti.search import SearchOptions

R_MIN = 3.3


class FakePathEvaluator:
    """``evaluate_path``: a point is valid where ``free(x, y)``; its only cost term is the
    length of the step arriving at it (times ``per_m``)."""

    def __init__(self, free=lambda x, y: np.ones_like(x, dtype=bool), per_m=1.0, origin=(0.0, 0.0)):
        self.step_m = 0.1
        self.terrain = SimpleNamespace(origin_m=origin)
        self.free, self.per_m = free, per_m
        self.calls = []

    def evaluate_path(self, poses, gear=None, steer=None):
        poses = np.asarray(poses, dtype=np.float64)
        self.calls.append((poses, np.asarray(gear), np.asarray(steer)))
        ds = np.r_[0.0, np.hypot(*np.diff(poses[:, :2], axis=0).T)]
        terms = np.zeros((poses.shape[0], N_COSTS))
        terms[:, I_L] = ds * self.per_m
        ok = self.free(poses[:, 0], poses[:, 1])
        return SimpleNamespace(poses=poses, gear=np.asarray(gear, dtype=np.float64),
                               steer_rad=np.asarray(steer, dtype=np.float64), terms=terms, ds_m=ds,
                               reason=np.where(ok, lay.R_OK, lay.R_COLLISION), valid=ok)


def _shot(ev, goal, **opt):
    vehicle = SimpleNamespace(min_turning_radius_m=R_MIN, max_steer_rad=math.radians(30))
    w = np.zeros(N_COSTS)
    w[I_L] = 1.0
    return AnalyticExpansion(ev, vehicle, goal, w, SearchOptions(**opt))


def test_a_free_plane_gets_the_shortest_word_to_the_goal():
    ev = FakePathEvaluator()
    start, goal = (0.0, 0.0, 0.0), (12.0, 4.0, 0.5)
    shot = _shot(ev, goal)((*start, 1.0, 0.1))
    assert shot is not None
    np.testing.assert_allclose(shot.poses[0], start, atol=1e-9)
    np.testing.assert_allclose(shot.poses[-1, :2], goal[:2], atol=1e-6)
    best = reeds_shepp_paths(np.array(start), np.array(goal), R_MIN)[0]
    assert shot.cost == pytest.approx(best.length_m, rel=1e-3)  # length is the only cost
    assert shot.gear[0] == 1.0 and shot.steer_rad[0] == pytest.approx(0.1)  # the node's state
    assert len(ev.calls) == 1  # the shortest candidate alone, in the first launch


def test_a_blocked_shortest_word_falls_back_to_a_longer_valid_one():
    """A wall across the straight line: the first group's candidate fails and a later
    one, going round, is taken; its cost is its own length."""
    wall = lambda x, y: ~((np.abs(x - 6.0) < 0.3) & (np.abs(y) < 1.5))
    ev = FakePathEvaluator(free=wall)
    start, goal = (0.0, 0.0, 0.0), (12.0, 0.0, 0.0)
    shot = _shot(ev, goal)((*start, 1.0, 0.0))
    straight = 12.0
    assert shot is not None
    assert wall(shot.poses[:, 0], shot.poses[:, 1]).all()
    assert shot.cost > straight + 0.1
    assert len(ev.calls) == 2  # the first group (the shortest word) failed
    assert ev.calls[0][0].shape[0] < ev.calls[1][0].shape[0]  # then three candidates at once


def test_the_unit_cost_guard_refuses_a_shot_too_costly_per_metre():
    ev = FakePathEvaluator(per_m=20.0)  # 20 x w_l per metre
    start, goal = (0.0, 0.0, 0.0), (10.0, 0.0, 0.0)
    assert _shot(ev, goal, shot_max_unit_cost=10.0)((*start, 1.0, 0.0)) is None
    assert _shot(ev, goal, shot_max_unit_cost=25.0)((*start, 1.0, 0.0)) is not None


def test_the_shot_works_in_world_coordinates_from_a_map_local_state():
    origin = (500.0, 2000.0)
    ev = FakePathEvaluator(origin=origin)
    goal = (origin[0] + 10.0, origin[1] + 3.0, 0.0)
    shot = _shot(ev, goal)((0.0, 0.0, 0.0, 0.0, 0.0))  # map-local start at the origin
    assert shot is not None
    np.testing.assert_allclose(shot.poses[0, :2], origin, atol=1e-9)
    np.testing.assert_allclose(shot.poses[-1, :2], goal[:2], atol=1e-6)
    assert shot.gear[0] == shot.gear[1]  # no gear yet (0): the first segment's gear
