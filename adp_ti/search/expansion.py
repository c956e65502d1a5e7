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

from ..model.reeds_shepp import ranked_paths, sample_many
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
        # with the paper's costs the shortest words; else every word within the length
        # guard, cheapest first by the penalised length (a reverse metre counts
        # reverse_penalty metres), forward-only words alone with forward_only: the
        # shortest words mostly reverse somewhere (the plain form is
        # adp_ti.reference.reeds_shepp.ranked_paths_reference)
        cands = ranked_paths(start, self.goal, self.R, max_len, self.MAX_CANDIDATES,
                             self.reverse_penalty, self.forward_only)
        if not cands:
            return None
        # candidates in growing groups, each group in one launch; a candidate's first
        # point (the node) is only the reference of its second point.  The first group
        # is sampled alone, the others in one pass (most shots that pass the first
        # group's launch fail the second's too)
        sampled = [sample_many(cands[:1], ev.step_m)]
        lo = 0
        for size in (1, 3, self.MAX_CANDIDATES - 4):
            if lo >= len(cands):
                break
            if lo == 1:
                sampled.append(sample_many(cands[1:], ev.step_m))
            allp, allg, alls, off = sampled[-1]
            base = 0 if lo == 0 else 1  # the first candidate of this sampling pass
            a, b = lo - base, min(lo + size, len(cands)) - base
            lo += size
            r0, r1 = off[a], off[b]
            poses = allp[r0:r1]
            heads = off[a:b] - r0
            # gear and steering of the motion arriving at each point: the candidate's
            # first point carries the node's state (gear 0: the word's first gear)
            g = allg[r0:r1].astype(float)
            sg = alls[r0:r1] * self.steer
            if gear0 != 0:
                g[heads] = gear0
            sg[heads] = steer0
            bounds = np.append(heads, r1 - r0).tolist()
            group = [(bounds[i], bounds[i + 1]) for i in range(b - a)]
            if self.forward_only:  # a reverse segment: not for a forward-only vehicle
                group = [(i0, i1) for i0, i1 in group if not (g[i0 + 1:i1] < 0).any()]
            if not group:
                continue
            if self.stats is not None:
                self.stats.shot_candidates += len(group)
            if len(group) == b - a:
                pp, gg, ss = poses, g, sg
            else:
                pp = np.concatenate([poses[i0:i1] for i0, i1 in group])
                gg = np.concatenate([g[i0:i1] for i0, i1 in group])
                ss = np.concatenate([sg[i0:i1] for i0, i1 in group])
                lens = [i1 - i0 for i0, i1 in group]
                starts = np.concatenate([[0], np.cumsum(lens)]).tolist()
                group = [(starts[i], starts[i + 1]) for i in range(len(lens))]
            pe = ev.evaluate_path(pp, gg, ss)
            step_cost = pe.terms @ self.w
            # the cost the search compares: reverse steps penalised (the same as step_cost
            # with the paper's penalty 1)
            search_cost = step_costs(pe.terms, self.w, pe.gear, self.reverse_penalty)
            ok = pe.valid
            for i0, i1 in group:
                if ok[i0:i1].all():
                    length = max(float(pe.ds_m[i0 + 1:i1].sum()), 1e-9)
                    cost = float(step_cost[i0 + 1:i1].sum())
                    if cost / length <= self.max_cost_per_m:
                        return Shot(pp[i0:i1], gg[i0:i1], ss[i0:i1], float(search_cost[i0 + 1:i1].sum()))
        return None
