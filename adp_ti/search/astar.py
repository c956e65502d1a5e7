"""Hybrid A* over (x, y, yaw): the search loop (paper Algorithm 1).

The search is one object per query, a resumable *stepper*, so that one query can run
alone (:meth:`HybridAStar.run`) or many can share kernel launches (the ``local`` batch
engine): ask it for the parents of its next launch (:meth:`HybridAStar.next_parents`),
score them with any evaluator's ``evaluate_packed`` (Taichi or NumPy), and hand the
scores back (:meth:`HybridAStar.add_children`).  It never touches Taichi.

Everything a query needs comes in one :class:`SearchProblem`.  The loop's parts are
objects it calls at named points:

* the open set (:class:`~adp_ti.search.open_set.OpenSet`) and the closed set with the
  best g per bin (:class:`~adp_ti.search.closed_set.BinGrid`);
* the child expansion (:mod:`adp_ti.search.expander`: eager or lazy, NumPy or fused),
  chosen once per query;
* the analytic expansion (a Reeds-Shepp shot, :mod:`adp_ti.search.expansion`);
* the weight escalation and the heuristic switch (:mod:`adp_ti.search.escalation`);
* the reachability floods stepped in the search's launches (:mod:`adp_ti.search.flood`).

One step: 1) pop the K best live open entries, 2) close their bins, 3) goal test, 4) try
the analytic shot from the best node in range, 5) hand the K nodes out for one launch
(with the floods' parents), 6) push the children (:meth:`Expander.add`).  The eager
search does 3) and 4) at the pop; the lazy one when a popped child is evaluated.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..kernels import layout as lay
from .closed_set import BinGrid, ChunkedBins, DenseBins
from .escalation import Escalation
from .expander import make_expander
from .flood import Floods
from .nodes import (  # noqa: F401  (re-exported)
    C_DIR, C_G, C_GEAR, C_H, C_PARENT, C_PITCH, C_PRIM, C_ROLL, C_SKIP, C_SLOT, C_STEER, C_X, C_Y, C_YAW,
    NodeChain, NodeStore,
)
from .open_set import OpenSet
from .options import (  # noqa: F401  (re-exported)
    BIN_SIZE_M_RANGE, GOAL_TOLERANCE_M_RANGE, MAX_SHOT_DISTANCE_M, MIN_GOAL_TOLERANCE_RAD, SearchOptions,
    SearchStats,
)

TWO_PI = 2.0 * math.pi


@dataclass
class SearchProblem:
    """Everything one query's search needs.

    Attributes:
        evaluator: scores parents (``evaluate_packed``) and paths.
        heuristic: ``h(xl, yl, yaw) -> (n,)`` cost-to-go lower bounds of map-local
            rear-axle poses (a :class:`~adp_ti.heuristics.Heuristic`).
        expansion: ``expansion(state) -> Shot | None`` with ``state`` a node's (x, y, yaw
            map-local, gear, steer) (an :class:`~adp_ti.search.expansion.AnalyticExpansion`), or
            None for no analytic shots.
        options: the :class:`SearchOptions`.
        weights: the eight cost weights.
        start_local, goal_local: (x, y, yaw) map-local.
        start_state: (pitch, roll) of the start pose.
        time_spent_s: time the query spent before the search (counted against the
            budget).
        max_time_s: this query's time budget (None: ``options.max_time_s``).
        bins: a reusable :class:`DenseBins` to search with (None: a table of its own).
        floods: :class:`~adp_ti.search.flood.FloodSpec` entries: reachability floods
            (the goal side's, the start side's) stepped beside the search in its launches;
            one that exhausts ends the query ``"start_enclosed"`` / ``"goal_enclosed"``.
        escalation_heuristic: None, or a callable making the heuristic the search
            switches to at its second escalation (``Escalation.SWITCH_AT``; built then,
            its time counted as the heuristic's;
            :class:`~adp_ti.heuristics.lattice.LatticeHeuristic`).
    """

    evaluator: object
    heuristic: Callable
    expansion: Optional[Callable]
    options: SearchOptions
    weights: np.ndarray
    start_local: np.ndarray
    goal_local: np.ndarray
    start_state: tuple = (0.0, 0.0)
    time_spent_s: float = 0.0
    max_time_s: Optional[float] = None
    bins: Optional[object] = None
    floods: tuple = ()
    escalation_heuristic: Optional[Callable] = None


class HybridAStar:
    """The search of one query, as a resumable stepper.

    Use :meth:`run` for one query alone, or drive it: ``p = s.next_parents()`` (None when
    the search has ended: :attr:`outcome`, :attr:`payload`), score ``p`` with the
    evaluator's ``evaluate_packed`` and hand the result to :meth:`add_children`.

    Outcomes: ``"goal"`` (payload: node id), ``"shot"`` ((node id, (poses, gear, steer))),
    ``"exhausted"`` (the search ran dry: the start side is enclosed), ``"start_enclosed"``
    / ``"goal_enclosed"`` (a reachability flood ran dry, :mod:`adp_ti.search.flood`),
    ``"timeout"``, ``"cancelled"`` (payload: the node nearest the goal by h).

    ``fused``: False scores children with the expander's NumPy code (the reference)."""

    def __init__(self, problem: SearchProblem, stats: SearchStats | None = None, fused: bool = True):
        t0 = time.perf_counter()
        self.problem = problem
        self.opt = opt = problem.options
        self.stats = stats if stats is not None else SearchStats()
        ev = problem.evaluator
        if problem.bins is not None:
            make_bins = lambda nx, ny, nyaw, zone_bins: problem.bins.new_query(zone_bins)  # noqa: E731
        else:
            make_bins = DenseBins if opt.closed_set == "dense" else ChunkedBins
        self.grid = grid = BinGrid(ev.terrain, opt, problem.goal_local, make_bins, step_m=ev.step_m)
        self.bins, self.goal = grid.bins, grid.goal
        self.nodes = NodeStore()
        self.prim_steer = ev.primitives.steer_rad.astype(np.float64)
        self.prim_gear = ev.primitives.gear.astype(np.float64)
        self.P = ev.n_primitives
        self.reverse_penalty = opt.reverse_penalty
        # forward_only: the reverse primitives are masked out of every parent's launch
        # (not evaluated) where the table is small enough for the mask, and dropped from
        # the children in any case
        self.prim_forward = self.prim_gear > 0
        self.skip_mask = 0.0
        if opt.forward_only and self.P <= lay.MAX_SKIP_PRIMITIVES:
            self.skip_mask = float(sum(1 << p for p in range(self.P) if not self.prim_forward[p]))
        self.w = np.asarray(problem.weights, dtype=np.float64)
        #: a new node's gear and steering by primitive; its time direction and skip mask
        self.prim_gear_steer = np.stack([self.prim_gear, self.prim_steer], 1)
        self.dir_skip = np.array([0.0, self.skip_mask])
        self.h = problem.heuristic
        self.escalation = Escalation(opt, self.stats, problem.escalation_heuristic)
        self.shot_fn = problem.expansion if opt.shot_distance_m > 0 else None
        self.tol2, self.shot_d2 = opt.goal_tolerance_m ** 2, opt.shot_distance_m ** 2
        self.near_launches, self.wait, self.next_shot = 0, opt.shot_interval, 1
        self.best_shot = None  # (node id, (poses, gear, steer), total cost)
        self.rejected = np.zeros(lay.N_REASONS, dtype=np.int64)
        self.outcome: Optional[str] = None
        self.payload = None
        self.floods = Floods(problem.floods)
        self._n_own = 0  # rows of the pending launch that are this search's own
        #: the most parent rows of a launch
        self.launch_capacity = opt.nodes_per_launch + self.floods.per_launch
        self._parents = np.zeros((self.launch_capacity, lay.PARENT_IN), dtype=np.float32)
        self._batch: Optional[np.ndarray] = None
        self.time_used_s = float(problem.time_spent_s)
        self.max_time_s = float(problem.max_time_s if problem.max_time_s is not None else opt.max_time_s)
        # the start node
        sx, sy, syaw = (float(v) for v in problem.start_local)
        row = np.zeros((1, len(NodeStore.COLS)))
        row[0, [C_X, C_Y, C_YAW]] = sx, sy, syaw
        row[0, C_PITCH], row[0, C_ROLL] = problem.start_state
        row[0, C_PARENT], row[0, C_PRIM] = -1, -1
        row[0, C_SKIP] = self.skip_mask
        b0 = int(self.slots(np.array([sx]), np.array([sy]), np.array([syaw]))[0])
        row[0, C_SLOT] = b0
        sid = int(self.nodes.add(row)[0])
        h0 = float(self.h(np.array([sx]), np.array([sy]), np.array([syaw]))[0])
        self.h_start = h0
        self.bins.opened[b0], self.bins.best_g[b0], self.bins.best_node[b0] = self.bins.gen, 0.0, sid
        self.heap = OpenSet()  # (f, node id: unique, creation order, slot)
        self.best_id, self.best_h = sid, h0
        self.expander = make_expander(self, fused)
        self.expander.seed(sid, h0)
        self._charge(time.perf_counter() - t0)

    @property
    def eps(self) -> float:
        """The inflation now (raised by escalation)."""
        return self.escalation.eps

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def slots(self, xl, yl, yaw):
        """Closed-set slots of map-local poses (:meth:`BinGrid.slots`)."""
        return self.grid.slots(xl, yl, yaw)

    def _charge(self, dt):
        self.time_used_s += dt
        self.stats.time_search_s += dt

    def charge_kernel(self, dt: float) -> None:
        """Count ``dt`` seconds of kernel time against this query (a driver calls it
        with the query's share of a launch)."""
        self.time_used_s += dt
        self.stats.time_kernel_s += dt
        self.stats.time_search_s += dt

    def finish(self, outcome, payload) -> None:
        """End the search with ``outcome`` (and its payload)."""
        self.outcome, self.payload = outcome, payload
        self._batch = None
        st = self.stats
        self.floods.stop(st)
        st.bins_allocated = int(self.bins.allocated)
        self.expander.take_rejections()
        for i in range(1, lay.N_REASONS):
            if self.rejected[i]:
                name = lay.REASON_NAMES[i]
                st.rejected[name] = st.rejected.get(name, 0) + int(self.rejected[i])
        self.rejected[:] = 0

    # ---- the step ----------------------------------------------------------------------
    def next_parents(self) -> Optional[np.ndarray]:
        """The parents of the next launch, (nb, PARENT_IN) float32 map-local (a view into
        a buffer of this search, valid until the next call), or None when the search has
        ended (then :attr:`outcome` and :attr:`payload` say how)."""
        if self.outcome is not None:
            return None
        t0 = time.perf_counter()
        try:
            return self._step()
        finally:
            self._charge(time.perf_counter() - t0)

    def _step(self) -> Optional[np.ndarray]:
        opt, st, x = self.opt, self.stats, self.expander
        # the budgets, a cancel, the escalation when due
        if st.expansions >= opt.max_expansions or self.time_used_s > self.max_time_s:
            return self.finish("timeout", self.best_id)
        if opt.cancel is not None and opt.cancel():
            return self.finish("cancelled", self.best_id)
        self.escalation.step(self)
        # 1) pop the K best live entries (never past the budget), 2) close their bins
        batch, goal = x.pop(min(opt.nodes_per_launch, opt.max_expansions - st.expansions))
        if goal:  # the goal reached by the best analytic shot so far
            if not batch:
                return self.finish("shot", self.best_shot[:2])
            self.heap.push(self.best_shot[2], -1, -1)  # back, after this batch
        if not batch:  # the open set ran dry
            if self.best_shot is not None:
                return self.finish("shot", self.best_shot[:2])
            return self.finish("exhausted", self.best_id)
        ids = np.asarray(batch, dtype=np.int64)
        # 3) 4) the goal test and the shot (the eager search's, at the pop)
        if x.popped(ids):
            return None
        # 5) the launch's rows: this search's, then the floods'
        nb = x.parents(ids, self._parents)
        self._batch, self._n_own = ids, nb
        if self.floods.active:
            proof, nb = self.floods.step(self, self._parents, nb)
            if proof is not None:
                return self.finish(proof, self.best_id)
        return self._parents[:nb]

    def add_children(self, out: np.ndarray) -> None:
        """Consume the evaluator's scores (nb, P, PRIM_OUT) of the parents that
        :meth:`next_parents` handed out last: 6) push the children."""
        ids = self._batch
        if ids is None:
            raise RuntimeError("add_children() without a pending next_parents() batch")
        self._batch = None
        t0 = time.perf_counter()
        try:
            n = self._n_own
            self.floods.add_children(out, n)
            self.stats.kernel_launches += 1
            self.expander.add(ids, out[:n])
        finally:
            self._charge(time.perf_counter() - t0)

    def arrive(self, ids: np.ndarray) -> bool:
        """The goal test of nodes ``ids`` (best f first), and the analytic shot from the
        first in range; True when one reached the goal (the search has ended)."""
        D, opt = self.nodes.data, self.opt
        gx, gy, gyaw = self.goal
        shot_tried = False
        for nid, (x_, y_, yaw_) in zip(ids.tolist(), D[ids, 0:3].tolist()):
            dx, dy = x_ - gx, y_ - gy
            d2 = dx * dx + dy * dy
            # |wrap_angle(yaw_ - gyaw)| inline (adp_ti.model.geometry)
            if d2 <= self.tol2 and abs((yaw_ - gyaw + math.pi) % TWO_PI - math.pi) <= opt.goal_tolerance_rad:
                self.finish("goal", nid)
                return True
            # a valid shot enters the open set as a goal entry (f = g + shot cost): the
            # search ends on it only when no open node promises less
            if self.shot_fn is not None and d2 <= self.shot_d2 and not shot_tried:
                shot_tried = True
                self.shoot(nid)
        return False

    def nearest(self, new: np.ndarray) -> None:
        """Keep the node of least h (the first such of ``new``) as the nearest."""
        h = self.nodes.data[new, C_H]
        k = int(np.argmin(h))
        if h[k] < self.best_h:
            self.best_h, self.best_id = float(h[k]), int(new[k])

    def shoot(self, nid: int) -> None:
        """Try the analytic shot from node ``nid`` when due: after a shot that fails or
        does not improve, the wait (in launches with a node in range) doubles, up to 16 x
        ``shot_interval``."""
        opt, D = self.opt, self.nodes.data
        self.near_launches += 1
        g = D[nid, C_G]
        if self.near_launches < self.next_shot or (self.best_shot is not None and g >= self.best_shot[2]):
            return
        t0 = time.perf_counter()
        shot = self.shot_fn(D[nid, 0:lay.PI_STEER + 1])
        dt = time.perf_counter() - t0
        self.stats.time_shot_s += dt
        self.stats.time_search_s -= dt  # counted as shot time, not search time
        improved = False
        if shot is not None:
            total = g + shot.cost
            if self.best_shot is None or total < self.best_shot[2]:
                self.best_shot = (nid, (shot.poses, shot.gear, shot.steer_rad), total)
                self.escalation.shot_at = self.stats.expansions
                self.heap.push(total, -1, -1)
                improved = True
        self.wait = opt.shot_interval if improved else min(2 * self.wait, 16 * opt.shot_interval)
        self.next_shot = self.near_launches + self.wait

    # ---- driving it alone, and its result ----------------------------------------------
    def run(self) -> tuple[str, object]:
        """Step to the end with this problem's evaluator; returns (outcome, payload)."""
        ev = self.problem.evaluator
        while True:
            parents = self.next_parents()
            if parents is None:
                return self.outcome, self.payload
            tk = time.perf_counter()
            out = ev.evaluate_packed(parents)
            self.charge_kernel(time.perf_counter() - tk)
            self.add_children(out)

    def node_chain(self, nid: int) -> NodeChain:
        """The searched nodes from the start to node ``nid``: their poses, the primitive
        that reached each and its gear and steering (what a path is assembled from)."""
        ids = np.asarray(self.chain(nid), dtype=np.int64)
        D = self.nodes.data
        prim = D[ids, C_PRIM].astype(np.int64)
        reached = prim >= 0  # the start node has no primitive
        gear, steer = np.zeros(len(ids)), np.zeros(len(ids))
        gear[reached], steer[reached] = self.prim_gear[prim[reached]], self.prim_steer[prim[reached]]
        ox, oy = self.problem.evaluator.terrain.origin_m
        return NodeChain(ids=ids, local=D[ids][:, [C_X, C_Y, C_YAW]].copy(), origin_m=(float(ox), float(oy)),
                         primitive=prim, gear=gear, steer=steer, g=D[ids, C_G].copy())

    def chain(self, nid: int) -> list[int]:
        """Node ids from the start to ``nid`` (parents always precede their children)."""
        out = []
        D = self.nodes.data
        while nid >= 0:
            out.append(nid)
            parent = int(D[nid, C_PARENT])
            if parent >= nid:
                raise RuntimeError(f"corrupt search tree: node {nid} has parent {parent}")
            nid = parent
        return out[::-1]
