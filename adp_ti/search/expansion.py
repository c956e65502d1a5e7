"""The analytic expansion of the search: a Reeds-Shepp shot to the goal (docs/model.md).

:class:`AnalyticExpansion` is built once per query (goal, weights) and called with a
node's state ``(x, y, yaw map-local, gear, steer)``; it returns a :class:`Shot` or None.
Candidate words (:func:`adp_ti.model.reeds_shepp.reeds_shepp_paths`) are sampled at the
evaluator's sub-step spacing, validated and costed by the same path evaluator and the
same eight costs as the primitives (gear shifts and steering included), reverse steps
times the search's ``reverse_penalty`` (:func:`adp_ti.model.costs.step_costs`), and guarded by
length and unit cost.  With ``forward_only`` a candidate with any reverse segment is
rejected before it is scored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.reeds_shepp import reeds_shepp_paths, sample_many
from ..model.costs import I_L, step_costs
from ..model.geometry import to_world


@dataclass
class Shot:
    """A valid analytic connection from a node to the goal.

    Attributes:
        poses: (M, 3) world poses, the node first; gear (M,), steer_rad (M,).
        cost: weighted cost of the points after the first (reverse steps times the
            reverse penalty).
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
            metre, the reverse penalty left out; ``reverse_penalty``; ``forward_only``).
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
        self.reverse_penalty = float(getattr(options, "reverse_penalty", 1.0))
        self.forward_only = bool(getattr(options, "forward_only", False))

    def __call__(self, state) -> Shot | None:
        """A valid shot from the node ``state`` (x, y, yaw map-local, gear, steer), or None."""
        x, y, yaw, gear0, steer0 = (float(v) for v in state[:5])
        start = to_world(np.array([x, y, yaw]), self.origin)
        if self.stats is not None:
            self.stats.shots_tried += 1
        straight = math.hypot(start[0] - self.goal[0], start[1] - self.goal[1])
        max_len = self.opt.shot_max_length_factor * straight + math.pi * self.R
        ev = self.ev
        if self.reverse_penalty == 1.0 and not self.forward_only:  # the paper's costs
            cands = reeds_shepp_paths(start, self.goal, self.R, max_length_m=max_len,
                                      max_count=self.MAX_CANDIDATES)[: self.MAX_CANDIDATES]
        else:
            # every word within the length guard, cheapest first by the penalised length
            # (a reverse metre counts reverse_penalty metres), forward-only words alone
            # with forward_only: the shortest words mostly reverse somewhere
            cands = reeds_shepp_paths(start, self.goal, self.R, max_length_m=max_len)
            if self.forward_only:
                cands = [c for c in cands if all(L >= 0 for _, L in c.segments)]
            p = self.reverse_penalty
            cands = sorted(cands, key=lambda c: sum(abs(L) * (p if L < 0 else 1.0) for _, L in c.segments))
            cands = cands[: self.MAX_CANDIDATES]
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
                if self.forward_only and (g[1:] < 0).any():
                    continue  # a reverse segment: not for a forward-only vehicle
                group.append((poses, g, s))
            if not group:
                continue
            if self.stats is not None:
                self.stats.shot_candidates += len(group)
            pe = ev.evaluate_path(np.concatenate([c[0] for c in group]),
                                  np.concatenate([c[1] for c in group]),
                                  np.concatenate([c[2] for c in group]))
            step_cost = pe.terms @ self.w
            # the cost the search compares: reverse steps penalised (the same as step_cost
            # with the paper's penalty 1)
            search_cost = step_costs(pe.terms, self.w, pe.gear, self.reverse_penalty)
            ok = pe.valid
            i0 = 0
            for poses, g, s in group:
                i1 = i0 + poses.shape[0]
                if ok[i0:i1].all():
                    length = max(float(pe.ds_m[i0 + 1:i1].sum()), 1e-9)
                    cost = float(step_cost[i0 + 1:i1].sum())
                    if cost / length <= self.max_cost_per_m:
                        return Shot(poses, g, s, float(search_cost[i0 + 1:i1].sum()))
                i0 = i1
        return None
