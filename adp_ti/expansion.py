"""The analytic expansion of the search: a Reeds-Shepp shot to the goal (docs/model.md).

:class:`AnalyticExpansion` is built once per query (goal, weights) and called with a
node's state ``(x, y, yaw map-local, gear, steer)``; it returns a :class:`Shot` or None.
Candidate words (:func:`adp_ti.analytic.reeds_shepp_paths`) are sampled at the
evaluator's sub-step spacing, validated and costed by the same path evaluator and the
same eight costs as the primitives (gear shifts and steering included), and guarded by
length and unit cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .analytic import reeds_shepp_paths, sample_many
from .costs import I_L


@dataclass
class Shot:
    """A valid analytic connection from a node to the goal.

    Attributes:
        poses: (M, 3) world poses, the node first; gear (M,), steer_rad (M,).
        cost: weighted cost of the points after the first.
    """

    poses: np.ndarray
    gear: np.ndarray
    steer_rad: np.ndarray
    cost: float


class AnalyticExpansion:
    """Reeds-Shepp shots towards one goal.

    Args:
        evaluator: the path evaluator (``evaluate_path``, ``step_m``, ``terrain``).
        vehicle: the :class:`~adp_ti.Vehicle` (turning radius, steering limit).
        goal: (x, y, yaw) world.
        weights: the eight cost weights.
        options: the search's :class:`~adp_ti.search.SearchOptions` (length and
            unit-cost guards: a shot may cost at most ``shot_max_unit_cost`` x w_l per
            metre).
        stats: a :class:`~adp_ti.search.SearchStats` to count shots in (optional).
    """

    MAX_CANDIDATES = 12

    def __init__(self, evaluator, vehicle, goal, weights, options, stats=None):
        self.ev, self.goal, self.opt, self.stats = evaluator, np.asarray(goal, dtype=np.float64), options, stats
        self.w = np.asarray(weights, dtype=np.float64)
        self.R = vehicle.min_turning_radius_m
        self.steer = vehicle.max_steer_rad
        self.origin = np.array(evaluator.terrain.origin_m, dtype=np.float64)
        self.max_cost_per_m = options.shot_max_unit_cost * self.w[I_L]

    def __call__(self, state) -> Shot | None:
        """A valid shot from the node ``state`` (x, y, yaw map-local, gear, steer), or None."""
        x, y, yaw, gear0, steer0 = (float(v) for v in state[:5])
        start = np.array([x + self.origin[0], y + self.origin[1], yaw])
        if self.stats is not None:
            self.stats.shots_tried += 1
        straight = math.hypot(start[0] - self.goal[0], start[1] - self.goal[1])
        max_len = self.opt.shot_max_length_factor * straight + math.pi * self.R
        ev = self.ev
        cands = reeds_shepp_paths(start, self.goal, self.R, max_length_m=max_len,
                                  max_count=self.MAX_CANDIDATES)[: self.MAX_CANDIDATES]
        # candidates in growing groups, each group in one launch; a candidate's first
        # point (the node) is only the reference of its second point
        lo = 0
        for size in (1, 3, self.MAX_CANDIDATES - 4):
            part = cands[lo:lo + size]
            lo += size
            if not part:
                break
            # the group's candidates sampled in one pass, scored in one launch
            allp, allg, alls, off = sample_many(part, ev.step_m)
            group = []
            for a, b in zip(off[:-1], off[1:]):
                poses, gear, sign = allp[a:b], allg[a:b], alls[a:b]
                g = np.concatenate([[gear0 if gear0 != 0 else gear[0]], gear[1:]]).astype(float)
                s = np.concatenate([[steer0], sign[1:] * self.steer])
                group.append((poses, g, s))
            if self.stats is not None:
                self.stats.shot_candidates += len(group)
            pe = ev.evaluate_path(np.concatenate([c[0] for c in group]),
                                  np.concatenate([c[1] for c in group]),
                                  np.concatenate([c[2] for c in group]))
            step_cost = pe.terms @ self.w
            ok = pe.valid
            i0 = 0
            for poses, g, s in group:
                i1 = i0 + poses.shape[0]
                if ok[i0:i1].all():
                    length = max(float(pe.ds_m[i0 + 1:i1].sum()), 1e-9)
                    cost = float(step_cost[i0 + 1:i1].sum())
                    if cost / length <= self.max_cost_per_m:
                        return Shot(poses, g, s, cost)
                i0 = i1
        return None
