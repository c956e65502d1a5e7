"""Hybrid A* over (x, y, yaw): the Python priority-queue driver (paper Algorithm 1).

The search is one object per query, a resumable *stepper*, so that one query can run
alone (:meth:`HybridAStar.run`) or many can share kernel launches (the ``local`` batch
engine): ask it for the parents of its next launch (:meth:`HybridAStar.next_parents`),
score them with any evaluator's ``evaluate_packed`` (Taichi or NumPy), and hand the
scores back (:meth:`HybridAStar.add_children`).  It never touches Taichi.

Everything a query needs comes in one :class:`SearchProblem`: the evaluator, the
:class:`~adp_ti.heuristics.Heuristic`, the
:class:`~adp_ti.search.expansion.AnalyticExpansion` (or None), the options and the weights.

* open set: (f = g + eps h, node id, slot) entries, a launch's children pushed as one
  sorted run (:class:`~adp_ti.search.open_set.OpenSet`);
* closed set and best g per bin (ix, iy, iyaw) in a :class:`ChunkedBins` table whose
  memory grows with the bins the query touches, not with the map (chunks of 4 x 4 cells
  x 8 headings, allocated on first touch, found through a directory array on maps of up
  to 1 M chunks and a dict beyond), or in a map-sized :class:`DenseBins` that a planner
  reuses for its one-at-a-time queries (see ``SearchOptions.closed_set``; flags stamped
  with the query generation, so nothing is cleared between queries);
  the goal zone's finer bins are chunks of either;
* the K best open nodes are expanded with one kernel launch (K = 1 is exact A*).

One step, after the textbook loop:
  1) pop the K best open nodes whose bins are not closed and that are still the best of
     their bin; 2) close their bins; 3) goal test; 4) try the analytic Reeds-Shepp shot
     for a node near the goal; 5) hand the K nodes out for one launch (all primitives);
  6) push every valid child that improves its bin.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ..model.costs import DEFAULT_REVERSE_PENALTY, N_COSTS, check_reverse_penalty, step_costs
from ..model.geometry import to_world
from ..kernels import layout as lay
from ..validation import is_finite as _finite, is_integer as _int, need
from .closed_set import BinGrid, ChunkedBins, DenseBins
from .lazy import LazyChildren
from .open_set import OpenSet

TWO_PI = 2.0 * math.pi


#: Largest analytic-shot distance: its square must stay a float (1e300 overflowed); 1e7 m
#: is beyond any map.
MAX_SHOT_DISTANCE_M = 1e7

#: Bounds of the goal tolerance and the bin size: the goal zone's bins are half the
#: tolerance wide and no wider in heading than its angle, and it reaches two bin diagonals
#: beyond the tolerance, so each size the closed set allocates follows from these; within
#: them, what would still exceed the memory budget is refused when a query's bins are laid
#: out (:func:`adp_ti.search.closed_set.check_bins`).
GOAL_TOLERANCE_M_RANGE = (1e-3, 1e3)
#: 1e-4 rad makes 62,832 goal-zone heading bins
MIN_GOAL_TOLERANCE_RAD = 1e-4
BIN_SIZE_M_RANGE = (1e-2, 1e3)  # 1 cm: the goal zone and its flood seeds grow as 1 / bin^2


@dataclass
class SearchOptions:
    """Options of the search (validated; units in the names).

    Attributes:
        heading_bins: heading bins of the closed set (72 = 5 degrees).
        epsilon: heuristic inflation; 1 = admissible (optimal up to the discretisation),
            larger = faster and at most epsilon times costlier.
        escalate_after: a query still searching after this many expansions has shown
            that its heuristic underestimates badly (typically a goal that only a
            maneuver among obstacles reaches): the inflation doubles then, and again
            at 2x, 4x ... that many expansions, up to ``epsilon_max``; the open set is
            re-keyed each time.  None: never.  The path then
            costs at most ``stats["epsilon_final"]`` times the optimum (docs/design.md,
            weight escalation).
        escalate_stalled: a query that holds a valid analytic shot which has not been
            bettered for this many expansions escalates then too (the same doubling;
            the count restarts after it): its search is proving the bound on a path it
            already has (docs/design.md, weight escalation).  None: only
            ``escalate_after`` escalates.  Inactive where escalation is.
        epsilon_max: the largest inflation escalation reaches (>= epsilon); None = 4 x
            epsilon when epsilon > 1, and no escalation at epsilon = 1 (the exact search
            keeps its bound unless this is set).
        nodes_per_launch: K, open nodes expanded per kernel launch (1 = exact A*).
        launch_f_band: with a value b, a launch takes only the open nodes whose f is
            within (1 + b) x the best one's (at most K of them); None (default) takes the
            K best whatever their f.  Fewer expansions and more launches: on the paper
            scenes b = 0.01 makes 2.2-2.6 x fewer expansions for paths 1.7-1.9 % costlier
            (docs/benchmarks.md, guidance).
        shot_distance_m: try the analytic Reeds-Shepp shot from nodes closer than this
            (0 = never).
        shot_interval: try it on every n-th launch that pops a node in range, from the
            best such node (1 = every launch); the wait doubles after each failed shot, up
            to 16 x shot_interval.
        shot_max_length_factor: reject shots longer than this times the straight distance
            plus a half turn at the minimum radius.
        shot_max_unit_cost: reject shots whose weighted cost per metre exceeds this times
            the length weight w_l.
        goal_tolerance_m, goal_tolerance_rad: a node within both reaches the goal.
        max_expansions, max_time_s: budgets; exceeding either gives PlannerTimedOut.
            ``max_time_s`` counts all of a query's time: checks, heuristic and search.
        cancel: a callable polled every step; returning True cancels the search.
        bin_size_m: xy size of a closed-set bin (None = the primitives' sub-step).
        closed_set: ``"auto"`` (default: a planner's first query is chunked, its later
            one-at-a-time queries on maps of up to 8 M bins reuse one dense table),
            ``"chunked"`` (memory grows with the expansions) or ``"dense"`` (a map-sized
            table, which a planner reuses for its one-at-a-time queries).
        goal_side_after: once the search has made this many expansions, a reverse-time
            flood from the goal zone runs beside it, in the same launches (None: no
            floods at all, the soft-cut ones included).
            When it exhausts the states from which the goal can be reached, the query
            ends ``NO_VALID_PATH`` ("the goal side is enclosed") instead of searching on
            to its budget (:mod:`adp_ti.search.flood`).
        reverse_penalty: multiplier (>= 1) on the cost of reverse motion: a reverse
            primitive's and a reverse analytic-shot step's weighted cost, its gear-shift
            term excepted, times this (:func:`adp_ti.model.costs.step_costs`; after Nav2 Smac's
            ``reverse_penalty``).  1 = the paper's costs (``Planner(driving="paper")``);
            default ``DEFAULT_REVERSE_PENALTY`` (docs/benchmarks.md, driving).
        forward_only: no reverse motion: reverse primitives are not expanded and analytic
            shots with any reverse segment are rejected.
        lazy: evaluate a child only when the search pops it (:mod:`adp_ti.search.lazy`):
            an expanded node's children enter the open set unevaluated, keyed by their
            predicted end pose and a lower bound of their step cost, and a launch runs
            the vehicle model on the popped ones alone (a primitive table of more than
            24 primitives, more than a skip mask holds, searches eagerly).  False:
            every child of every expanded node is evaluated (the eager search).
    """

    heading_bins: int = 72
    epsilon: float = 3.0
    escalate_after: Optional[int] = 1024
    escalate_stalled: Optional[int] = 768
    epsilon_max: Optional[float] = None
    nodes_per_launch: int = 16
    launch_f_band: Optional[float] = None
    shot_distance_m: float = 20.0
    shot_interval: int = 1
    shot_max_length_factor: float = 2.0
    shot_max_unit_cost: float = 10.0
    goal_tolerance_m: float = 0.5
    goal_tolerance_rad: float = math.radians(5.0)
    max_expansions: int = 200_000
    max_time_s: float = 60.0
    cancel: Optional[Callable[[], bool]] = None
    bin_size_m: Optional[float] = None
    closed_set: str = "auto"
    goal_side_after: Optional[int] = 1024
    reverse_penalty: float = DEFAULT_REVERSE_PENALTY
    forward_only: bool = False
    lazy: bool = False

    #: epsilon_max's default, times epsilon (two doublings)
    ESCALATION_RANGE = 4.0

    @property
    def max_epsilon(self) -> float:
        """The largest inflation a query may escalate to (``epsilon`` when it cannot)."""
        if self.escalate_after is None:
            return float(self.epsilon)
        if self.epsilon_max is not None:
            return float(self.epsilon_max)
        return float(self.epsilon) * self.ESCALATION_RANGE if self.epsilon > 1.0 else float(self.epsilon)

    def __post_init__(self):
        need(_int(self.heading_bins) and 4 <= self.heading_bins <= 720,
             f"heading_bins must be an integer in 4..720, got {self.heading_bins!r}")
        need(_finite(self.epsilon) and self.epsilon >= 1.0, f"epsilon must be >= 1, got {self.epsilon!r}")
        need(self.escalate_after is None or (_int(self.escalate_after) and self.escalate_after >= 1),
             f"escalate_after must be a positive integer or None, got {self.escalate_after!r}")
        need(self.escalate_stalled is None or (_int(self.escalate_stalled) and self.escalate_stalled >= 1),
             f"escalate_stalled must be a positive integer or None, got {self.escalate_stalled!r}")
        need(self.epsilon_max is None or (_finite(self.epsilon_max) and self.epsilon_max >= self.epsilon),
             f"epsilon_max must be None or a number >= epsilon ({self.epsilon!r}), got {self.epsilon_max!r}")
        need(_int(self.nodes_per_launch) and 1 <= self.nodes_per_launch <= 4096,
             f"nodes_per_launch must be an integer in 1..4096, got {self.nodes_per_launch!r}")
        need(self.launch_f_band is None or (_finite(self.launch_f_band) and self.launch_f_band >= 0),
             f"launch_f_band must be None or a number >= 0, got {self.launch_f_band!r}")
        need(_finite(self.shot_distance_m) and 0 <= self.shot_distance_m <= MAX_SHOT_DISTANCE_M,
             f"shot_distance_m must be in 0..{MAX_SHOT_DISTANCE_M:g} m, got {self.shot_distance_m!r}")
        need(_int(self.shot_interval) and self.shot_interval >= 1,
             f"shot_interval must be a positive integer, got {self.shot_interval!r}")
        need(_finite(self.shot_max_length_factor) and self.shot_max_length_factor >= 1,
             "shot_max_length_factor must be >= 1")
        need(_finite(self.shot_max_unit_cost) and self.shot_max_unit_cost > 0,
             "shot_max_unit_cost must be > 0")
        lo, hi = GOAL_TOLERANCE_M_RANGE
        need(_finite(self.goal_tolerance_m) and lo <= self.goal_tolerance_m <= hi,
             f"goal_tolerance_m must be > 0, in {lo:g}..{hi:g} m, got {self.goal_tolerance_m!r}")
        need(_finite(self.goal_tolerance_rad) and MIN_GOAL_TOLERANCE_RAD <= self.goal_tolerance_rad <= math.pi,
             f"goal_tolerance_rad must be in (0, pi], at least {MIN_GOAL_TOLERANCE_RAD:g} rad, "
             f"got {self.goal_tolerance_rad!r}")
        need(_int(self.max_expansions) and self.max_expansions >= 1,
             f"max_expansions must be a positive integer, got {self.max_expansions!r}")
        need(_finite(self.max_time_s) and self.max_time_s > 0, f"max_time_s must be > 0, got {self.max_time_s!r}")
        need(self.cancel is None or callable(self.cancel), "cancel must be a callable or None")
        lo, hi = BIN_SIZE_M_RANGE
        need(self.bin_size_m is None or (_finite(self.bin_size_m) and lo <= self.bin_size_m <= hi),
             f"bin_size_m must be > 0, in {lo:g}..{hi:g} m, or None, got {self.bin_size_m!r}")
        need(self.closed_set in ("auto", "chunked", "dense"),
             f"closed_set must be 'auto', 'chunked' or 'dense', got {self.closed_set!r}")
        need(self.goal_side_after is None or (_int(self.goal_side_after) and self.goal_side_after >= 0),
             f"goal_side_after must be an integer >= 0 or None, got {self.goal_side_after!r}")
        self.reverse_penalty = check_reverse_penalty(self.reverse_penalty)
        need(isinstance(self.forward_only, (bool, np.bool_)),
             f"forward_only must be True or False, got {self.forward_only!r}")
        self.forward_only = bool(self.forward_only)
        need(isinstance(self.lazy, (bool, np.bool_)), f"lazy must be True or False, got {self.lazy!r}")
        self.lazy = bool(self.lazy)


@dataclass
class SearchStats:
    expansions: int = 0
    primitive_evaluations: int = 0
    kernel_launches: int = 0
    nodes_created: int = 0
    shots_tried: int = 0
    shot_candidates: int = 0
    time_setup_s: float = 0.0
    time_heuristic_s: float = 0.0
    time_search_s: float = 0.0
    time_shot_s: float = 0.0
    time_kernel_s: float = 0.0
    time_children_s: float = 0.0  # the fused child-scoring kernel's launches (in time_search_s)
    fused_launches: int = 0  # launches whose children the fused kernel scored
    bins_allocated: int = 0
    rejected: dict = field(default_factory=dict)
    recheck_failures: int = 0
    fast_launch_failures: int = 0  # kernels whose fast launch failed its self-check
    epsilon_final: float = 0.0  # the inflation the search ended with
    escalations: int = 0  # times the inflation was doubled (escalate_after, escalate_stalled)
    escalations_stalled: int = 0  # of them, for a shot not bettered (escalate_stalled)
    # reachability floods (adp_ti.search.flood): states expanded and how each ended
    # ("" never ran, "stopped" with the query, "exhausted", "capped")
    goal_side_expansions: int = 0
    goal_side_outcome: str = ""
    start_side_expansions: int = 0
    start_side_outcome: str = ""
    enclosure_rejected: dict = field(default_factory=dict)  # rejections of the flood that ran dry

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["rejected"] = dict(self.rejected)
        d["enclosure_rejected"] = dict(self.enclosure_rejected)
        d["time_total_s"] = self.time_setup_s + self.time_heuristic_s + self.time_search_s + self.time_shot_s
        d["expansions_per_s"] = self.expansions / self.time_search_s if self.time_search_s > 0 else 0.0
        return d


class NodeStore:
    """Growable struct-of-arrays for search nodes (one row per node)."""

    # the first nine columns are the kernel's parent layout (x, y, yaw, gear, steer,
    # pitch, roll, time direction, skip mask), so a batch of parents is one gather
    # and h (written by the lazy search: a proxy's heuristic value, see .lazy)
    COLS = ("x", "y", "yaw", "gear", "steer", "pitch", "roll", "dir", "skip", "g", "parent", "prim", "slot", "h")

    def __init__(self, capacity=1024):
        self.data = np.zeros((capacity, len(self.COLS)), dtype=np.float64)
        self.n = 0

    def add(self, rows: np.ndarray) -> np.ndarray:
        k = rows.shape[0]
        self.reserve(k)
        ids = np.arange(self.n, self.n + k)
        self.data[self.n:self.n + k] = rows
        self.n += k
        return ids

    def reserve(self, k: int) -> None:
        """Room for ``k`` more rows without a reallocation."""
        if self.n + k > self.data.shape[0]:
            new = np.zeros((max(2 * self.data.shape[0], self.n + k), self.data.shape[1]))
            new[: self.n] = self.data[: self.n]
            self.data = new

    def extend(self, k: int) -> tuple[int, np.ndarray]:
        """Append ``k`` rows to be filled in place: (the first new id, the (k, COLS)
        view of the new rows; valid until the next call)."""
        n0 = self.n
        self.reserve(k)
        self.n = n0 + k
        return n0, self.data[n0:n0 + k]


C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_DIR, C_SKIP, C_G, C_PARENT, C_PRIM, C_SLOT, C_H = range(14)
assert (C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_DIR, C_SKIP) == (
    lay.PI_X, lay.PI_Y, lay.PI_YAW, lay.PI_GEAR, lay.PI_STEER, lay.PI_PITCH, lay.PI_ROLL, lay.PI_DIR, lay.PI_SKIP)


@dataclass(frozen=True)
class NodeChain:
    """A chain of search nodes from the start to one node (:meth:`HybridAStar.node_chain`).

    Attributes:
        ids: (N,) node ids, the start first.
        local: (N, 3) map-local rear-axle poses (x, y, yaw) as the search stored them.
        origin_m: the map origin (x, y) that turns ``local`` into world coordinates.
        primitive: (N,) the primitive that reached each node (-1 for the start).
        gear, steer: (N,) that primitive's gear (+1 / -1) and steering angle (0 for the
            start).
        g: (N,) the cost-so-far of each node.
    """

    ids: np.ndarray
    local: np.ndarray
    origin_m: tuple
    primitive: np.ndarray
    gear: np.ndarray
    steer: np.ndarray
    g: np.ndarray

    @property
    def world(self) -> np.ndarray:
        """(N, 3) world rear-axle poses (x, y, yaw)."""
        return to_world(self.local, self.origin_m)

    def __len__(self) -> int:
        return len(self.ids)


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
            switches to at its second escalation (``HybridAStar.SWITCH_AT``; built then,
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
    ``"timeout"``, ``"cancelled"`` (payload: the node nearest the goal by h)."""

    def __init__(self, problem: SearchProblem, stats: SearchStats | None = None):
        t0 = time.perf_counter()
        self.problem = problem
        self.opt = opt = problem.options
        self.stats = stats if stats is not None else SearchStats()
        ev = problem.evaluator
        t = ev.terrain
        if problem.bins is not None:
            make_bins = lambda nx, ny, nyaw, zone_bins: problem.bins.new_query(zone_bins)  # noqa: E731
        else:
            make_bins = DenseBins if opt.closed_set == "dense" else ChunkedBins
        self.grid = grid = BinGrid(t, opt, problem.goal_local, make_bins, step_m=problem.evaluator.step_m)
        self.res_xy, self.nx, self.ny, self.nyaw = grid.res_xy, grid.nx, grid.ny, grid.nyaw
        self.bins = grid.bins
        self.goal = grid.goal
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
        # a new node's gear and steering by primitive, its time direction and skip mask
        self._prim_gear_steer = np.stack([self.prim_gear, self.prim_steer], 1)
        self._dir_skip = np.array([0.0, self.skip_mask])
        self.h = problem.heuristic
        # the inflation, raised by escalation (_escalate) at the expansion counts in
        # self._escalate_at
        self.eps = float(opt.epsilon)
        self.stats.epsilon_final = self.eps
        self._eps_max = opt.max_epsilon
        self._escalate_at = opt.escalate_after if self._eps_max > self.eps else None
        self._shot_at = 0  # expansions at the last better shot or escalation (_ended)
        self._switched = False  # to problem.escalation_heuristic (SWITCH_AT)
        self.shot_fn = problem.expansion if opt.shot_distance_m > 0 else None
        self.tol2 = opt.goal_tolerance_m ** 2
        self.shot_d2 = opt.shot_distance_m ** 2
        self.near_launches = 0
        self.wait = opt.shot_interval
        self.next_shot = 1
        self.best_shot = None  # (node id, (poses, gear, steer), total cost)
        self.rejected = np.zeros(lay.N_REASONS, dtype=np.int64)
        self.outcome: Optional[str] = None
        self.payload = None
        self._flood_specs = list(problem.floods)  # not started yet
        self.floods: list = []  # (flood, parents per launch), running
        self._flood_rows: list = []  # (flood, rows) of the pending launch
        self._n_own = 0  # rows of the pending launch that are this search's own
        self._parents = np.zeros((opt.nodes_per_launch + sum(f.per_launch for f in self._flood_specs),
                                  lay.PARENT_IN), dtype=np.float32)
        self._batch: Optional[np.ndarray] = None
        self.time_used_s = float(problem.time_spent_s)
        self.max_time_s = float(problem.max_time_s if problem.max_time_s is not None else opt.max_time_s)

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
        bins = self.bins
        bins.opened[b0] = bins.gen
        bins.best_g[b0] = 0.0
        bins.best_node[b0] = sid
        self.heap = OpenSet()  # (f, node id: unique, creation order, slot)
        self.best_id, self.best_h = sid, h0
        # lazy: children are evaluated when popped (.lazy); not with more primitives
        # than a skip mask holds
        self._lazy = LazyChildren(self) if opt.lazy and self.P <= lay.MAX_SKIP_PRIMITIVES else None
        if self._lazy is None:
            self.heap.push(self.eps * h0, sid, b0)
        # the evaluator's fused child scoring (one kernel for what _add_children does in
        # NumPy), where it offers one for this search
        make = getattr(ev, "child_kernel", None) if self.FUSED_CHILDREN else None
        self._ck = make(self) if make is not None else None
        if self._lazy is not None:  # the start is expanded at once
            bins.closed[b0] = bins.gen
            self.nodes.data[sid, C_H] = h0
            self._lazy.expand(np.array([sid]))
        self._charge(time.perf_counter() - t0)

    #: Score children with the evaluator's fused kernel where it has one
    #: (``Evaluator.child_kernel``); False: always the NumPy code (its reference).
    FUSED_CHILDREN = True

    # ---- bins --------------------------------------------------------------------------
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

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def _finish(self, outcome, payload):
        self.outcome, self.payload = outcome, payload
        self._batch = None
        st = self.stats
        for fl, _ in self.floods:
            fl.record(st)
        self.floods, self._flood_rows = [], []
        st.bins_allocated = int(self.bins.allocated)
        if self._ck is not None:
            self.rejected += self._ck.take_rejections()
        for i in range(1, lay.N_REASONS):
            if self.rejected[i]:
                name = lay.REASON_NAMES[i]
                st.rejected[name] = st.rejected.get(name, 0) + int(self.rejected[i])
        self.rejected[:] = 0
        return None

    # ---- the step ----------------------------------------------------------------------
    def next_parents(self) -> Optional[np.ndarray]:
        """The parents of the next launch, (nb, PARENT_IN) float32 map-local (a view into
        a buffer of this search, valid until the next call), or None when the search has
        ended (then :attr:`outcome` and :attr:`payload` say how)."""
        if self.outcome is not None:
            return None
        t0 = time.perf_counter()
        try:
            return self._next_parents()
        finally:
            self._charge(time.perf_counter() - t0)

    def _ended(self) -> bool:
        """Before a pop: end the search on a spent budget or a cancel (True), else
        escalate the inflation when due."""
        opt, st = self.opt, self.stats
        if st.expansions >= opt.max_expansions or self.time_used_s > self.max_time_s:
            self._finish("timeout", self.best_id)
            return True
        if opt.cancel is not None and opt.cancel():
            self._finish("cancelled", self.best_id)
            return True
        if self._escalate_at is not None:
            if st.expansions >= self._escalate_at:
                self._escalate()
            elif (opt.escalate_stalled is not None and self.best_shot is not None
                  and st.expansions - self._shot_at >= opt.escalate_stalled):
                # a path in hand, not bettered for that long: the search is spending its
                # expansions on the inflation's proof
                st.escalations_stalled += 1
                self._escalate()
        return False

    def _popped_nothing(self, batch, goal) -> bool:
        """After a pop: end the search when nothing live came out (True): on the best
        analytic shot if it came out or the open set ran dry with one, else exhausted.
        A shot's goal entry popped with live entries goes back, after them."""
        if goal:  # the goal reached by the best analytic shot so far
            if not batch:
                self._finish("shot", (self.best_shot[0], self.best_shot[1]))
                return True
            self.heap.push(self.best_shot[2], -1, -1)  # after this batch
        if not batch:  # the open set ran dry
            if self.best_shot is not None:
                self._finish("shot", (self.best_shot[0], self.best_shot[1]))
            else:
                self._finish("exhausted", self.best_id)
            return True
        return False

    def _next_parents(self):
        if self._lazy is not None:
            return self._next_parents_lazy()
        opt, st, bins, heap = self.opt, self.stats, self.bins, self.heap
        while True:
            if self._ended():
                return None
            # 1) pop the K best live nodes, 2) close their bins
            #    (stale entries, closed or superseded in their bin, are skipped)
            # never past the budget: the last launch pops only what is left of it
            k = min(opt.nodes_per_launch, opt.max_expansions - st.expansions)
            batch, goal = heap.pop_live(k, bins.closed, bins.best_node, bins.gen,
                                        opt.launch_f_band)
            if self._popped_nothing(batch, goal):
                return None
            st.expansions += len(batch)
            D = self.nodes.data
            ids = np.asarray(batch)
            bx = D[ids, 0:3].tolist()
            gx, gy, gyaw = self.goal
            shot_tried = False
            for k, nid in enumerate(batch):  # best f first
                # 3) goal test
                x_, y_, yaw_ = bx[k]
                dx, dy = x_ - gx, y_ - gy
                d2 = dx * dx + dy * dy
                # |wrap_angle(yaw_ - gyaw)| inline (adp_ti.model.geometry): once per popped node
                if d2 <= self.tol2 and abs((yaw_ - gyaw + math.pi) % TWO_PI - math.pi) <= opt.goal_tolerance_rad:
                    return self._finish("goal", nid)
                # 4) analytic shot, at most one per launch, from the best node in range.
                #    A valid shot enters the open set as a goal entry (f = g + shot cost):
                #    the search ends on it only when no open node promises less.  After a
                #    shot that fails or does not improve, the wait (in launches with a
                #    node in range) doubles, up to 16 x shot_interval.
                if self.shot_fn is not None and d2 <= self.shot_d2 and not shot_tried:
                    shot_tried = True
                    self._maybe_shoot(nid, D)
            # 5) hand the batch out for one launch, with the floods' parents when they run
            nb = len(batch)
            self._parents[:nb] = D[ids, 0:lay.PARENT_IN]
            return self._hand_out(ids, nb)

    def _hand_out(self, ids, nb):
        """The launch's parent rows: this search's ``nb`` (for the popped ``ids``), then
        the floods' when they run; None when a flood has run dry (a proof: the search
        ends on it)."""
        self._batch = ids
        self._n_own = nb
        if self._flood_specs or self.floods:
            proof = self._flood_step(nb)
            if proof is not None:
                self._batch = None
                return self._finish(proof, self.best_id)
            nb += sum(m for _, m in self._flood_rows)
        return self._parents[:nb]

    def _next_parents_lazy(self):
        """:meth:`_next_parents` of the lazy search (:mod:`.lazy`): pop the K best live
        proxies and hand out their parents, each masked to its popped primitives.  The
        goal test and the shot come at expansion (:meth:`_add_children_lazy`)."""
        opt, bins = self.opt, self.bins
        if self._ended():
            return None
        k = min(opt.nodes_per_launch, opt.max_expansions - self.stats.expansions)  # never past the budget
        batch, goal = self.heap.pop_lazy(k, bins.closed, bins.gen, opt.launch_f_band)
        if self._popped_nothing(batch, goal):
            return None
        ids = np.asarray(batch, dtype=np.int64)
        nb, self._lz_row, self._lz_prim = self._lazy.parents(ids, self._parents)
        return self._hand_out(ids, nb)

    def _add_children_lazy(self, ids, out):
        """The popped proxies ``ids`` scored in ``out``: the nodes that take a bin
        (:meth:`LazyChildren.consume`), best f first: the goal test, the shot from the
        first in range, then their proxies."""
        st, lz = self.stats, self._lazy
        st.kernel_launches += 1
        st.primitive_evaluations += ids.size
        if self._ck is not None:  # the fused kernel: the same steps as below
            if not (out.flags.c_contiguous and out.dtype == np.float32):
                out = np.ascontiguousarray(out, dtype=np.float32)
            tk = time.perf_counter()
            n0, m, new, goal, shot = self._ck.launch(ids, self._lz_row, out)
            st.time_children_s += time.perf_counter() - tk
            st.fused_launches += 1
            if new.size:
                st.expansions += new.size
                self._nearest(new)
            if shot >= 0:
                self._maybe_shoot(shot, self.nodes.data)
            if goal >= 0:
                self._finish("goal", goal)
                return
            if m:
                st.nodes_created += m
                self.heap.push_run(self._ck.work[:m, 1], n0, self._ck.iwork[:m, 1])
            return
        new = lz.order(lz.consume(ids, self._lz_row, self._lz_prim, out))
        if new.size == 0:
            return
        st.expansions += new.size
        D = self.nodes.data
        self._nearest(new)
        gx, gy, gyaw = self.goal
        shot_tried = False
        for nid, (x_, y_, yaw_) in zip(new.tolist(), D[new, 0:3].tolist()):
            dx, dy = x_ - gx, y_ - gy
            d2 = dx * dx + dy * dy
            if d2 <= self.tol2 and abs((yaw_ - gyaw + math.pi) % TWO_PI - math.pi) <= self.opt.goal_tolerance_rad:
                self._finish("goal", nid)
                return
            if self.shot_fn is not None and d2 <= self.shot_d2 and not shot_tried:
                shot_tried = True
                self._maybe_shoot(nid, D)
        lz.expand(new)

    def _nearest(self, new: np.ndarray) -> None:
        """Keep the node of least h (the first such of ``new``) as the nearest."""
        h = self.nodes.data[new, C_H]
        k = int(np.argmin(h))
        if h[k] < self.best_h:
            self.best_h, self.best_id = float(h[k]), int(new[k])

    #: The escalation (0 = the first) at which the search switches to
    #: ``problem.escalation_heuristic``: the second, at 2,048 expansions by default (at
    #: the first, the paper-low queries that escalate paid ~40 ms of lattice each for
    #: nothing; docs/benchmarks.md, guidance, fourth round).
    SWITCH_AT = 1

    def _escalate(self) -> None:
        """Double the inflation (at most to ``epsilon_max``) and re-key the open set:
        a node's f = g + eps h becomes g + eps' h (its h is (f - g) / eps); an analytic
        shot's goal entry, f = its path's whole cost, keeps it.  The next escalation
        comes after twice as many expansions."""
        new = min(2.0 * self.eps, self._eps_max)
        f, nid, slot = self.heap.entries()
        node = nid >= 0
        D = self.nodes.data
        g = D[nid[node], C_G]
        make = self.problem.escalation_heuristic
        if make is not None and not self._switched and self.stats.escalations >= self.SWITCH_AT:
            # switch to the stronger heuristic: every open node's h anew
            self._switched = True
            t0 = time.perf_counter()
            self.h = make()
            if self._ck is not None and not self._ck.set_heuristic(self.h):
                self.rejected += self._ck.take_rejections()
                self._ck = None  # the NumPy code from here
            x, y, yaw = D[nid[node], 0:3].T
            h = self.h(x, y, yaw)
            D[nid[node], C_H] = h
            dt = time.perf_counter() - t0
            self.stats.time_heuristic_s += dt
            self.stats.time_search_s -= dt  # counted as the heuristic's (and in the budget)
            f[node] = g + new * h
        else:
            f[node] = g + (new / self.eps) * (f[node] - g)
        self.heap.replace_all(f, nid, slot)
        self.eps = new
        self.stats.epsilon_final = new
        self.stats.escalations += 1
        self._escalate_at = 2 * self._escalate_at if new < self._eps_max else None
        self._shot_at = self.stats.expansions  # a stall counts anew at the new inflation

    def _flood_step(self, a: int):
        """Start the floods that are due, append their parents to the launch buffer from
        row ``a``; the outcome when one has run dry (a proof), else None."""
        st = self.stats
        for spec in list(self._flood_specs):
            if st.expansions >= spec.after:
                self._flood_specs.remove(spec)
                self.floods.append((spec.make(), spec.per_launch))
        self._flood_rows = []
        # the side that has entered fewer states is the likelier to be enclosed (an
        # enclosed side stops growing): it gets its full share, the others a quarter
        order = sorted(self.floods, key=lambda e: e[0].n)
        for rank, (fl, per) in enumerate(order):
            rp = fl.next_parents(per if rank == 0 else max(1, per // 4))
            if rp is None:
                if fl.outcome == "exhausted" and self.best_shot is None and not self._meets(fl):
                    # every state on that side is closed and the other end is not among
                    # them: no chain of primitives joins start and goal
                    return f"{fl.side}_enclosed"
                fl.record(st)
                self.floods.remove((fl, per))  # it ended without a proof
                continue
            m = rp.shape[0]
            self._parents[a:a + m] = rp
            self._flood_rows.append((fl, m))
            a += m
        return None

    def _meets(self, fl) -> bool:
        """Whether a flood that ran dry may still be joined to the other end, so that its
        verdict would not be a proof for this search:

        * goal side: it shares a bin with this search's nodes.  The flood's poses (the
          first of each bin, entered in reverse time) are not the search's, so its set
          can miss the start's bin while the search, from the exact start pose, gets
          into a bin the flood entered (a pit that nothing enters never meets it);
        * start side: one of its states lies within the shot distance of the goal, from
          where the search may still end on an analytic shot, a curve that no chain of
          primitives follows (a pocket that far from the goal cannot be left by one)."""
        n = self.nodes.n
        if fl.side == "goal":
            if n == 0:
                return False
            D = self.nodes.data[:n]
            if self._lazy is not None:  # the evaluated nodes, not the proxies' predictions
                D = D[self._lazy.evaluated()]
            s = fl.grid.slots(D[:, C_X], D[:, C_Y], D[:, C_YAW])
            return bool(np.any(fl.grid.bins.closed[s] == fl.grid.bins.gen))
        P = fl.states()
        gx, gy = float(self.problem.goal_local[0]), float(self.problem.goal_local[1])
        reach = self.opt.shot_distance_m + self.opt.goal_tolerance_m
        return bool(np.any(np.hypot(P[:, 0] - gx, P[:, 1] - gy) <= reach))

    def _maybe_shoot(self, nid, D):
        opt = self.opt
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
                self._shot_at = self.stats.expansions
                self.heap.push(total, -1, -1)
                improved = True
        # back off after a shot that fails or does not improve
        self.wait = opt.shot_interval if improved else min(2 * self.wait, 16 * opt.shot_interval)
        self.next_shot = self.near_launches + self.wait

    def add_children(self, out: np.ndarray) -> None:
        """Consume the evaluator's scores (nb, P, PRIM_OUT) of the parents that
        :meth:`next_parents` handed out last."""
        ids = self._batch
        if ids is None:
            raise RuntimeError("add_children() without a pending next_parents() batch")
        self._batch = None
        t0 = time.perf_counter()
        try:
            n = self._n_own
            if self._flood_rows:  # the floods' share of the launch
                a = n
                for fl, m in self._flood_rows:
                    fl.add_children(out[a:a + m])
                    a += m
                self._flood_rows = []
            self._add_children(ids, out[:n])
        finally:
            self._charge(time.perf_counter() - t0)

    def _add_children(self, ids, out):
        if self._lazy is not None:
            return self._add_children_lazy(ids, out)
        st, bins, P = self.stats, self.bins, self.P
        nb = ids.size
        st.kernel_launches += 1
        st.primitive_evaluations += nb * P
        if self._ck is not None:  # the fused kernel: the same steps as below
            if not (out.flags.c_contiguous and out.dtype == np.float32):
                out = np.ascontiguousarray(out, dtype=np.float32)
            tk = time.perf_counter()
            n0, m, f, imin, hmin = self._ck(ids, out)
            st.time_children_s += time.perf_counter() - tk
            st.fused_launches += 1
            if m:
                st.nodes_created += m
                if hmin < self.best_h:
                    self.best_h, self.best_id = hmin, n0 + imin
                self.heap.push_run(f, n0, self.nodes.data[n0:n0 + m, C_SLOT].astype(np.int64))
            return
        o = out.reshape(nb * P, lay.PRIM_OUT)
        reason = o[:, lay.PO_REASON].astype(np.int64)
        if self.skip_mask:  # masked pairs (R_SKIPPED < 0) have no reason to count
            self.rejected += np.bincount(reason[reason >= 0], minlength=lay.N_REASONS)
        else:
            self.rejected += np.bincount(reason, minlength=lay.N_REASONS)
        valid = reason == lay.R_OK
        if self.opt.forward_only:
            valid &= np.tile(self.prim_forward, nb)
        vi = np.flatnonzero(valid)
        if vi.size == 0:
            return
        D = self.nodes.data
        flat = o[vi].astype(np.float64)
        k = vi // P
        prim = vi - k * P
        par = ids[k]
        # the step's cost, reverse primitives' times the reverse penalty (exactly
        # terms @ w with the paper's penalty 1)
        g = D[par, C_G] + step_costs(flat[:, lay.PO_TERMS:lay.PO_TERMS + N_COSTS], self.w,
                                     self.prim_gear[prim], self.reverse_penalty)
        cb = self.slots(flat[:, 0], flat[:, 1], flat[:, 2])
        # 6) keep children that improve an open (not closed) bin
        gen = bins.gen
        keep = bins.closed[cb] != gen
        keep &= (bins.opened[cb] != gen) | (g < bins.best_g[cb] - 1e-9)
        sel = np.flatnonzero(keep)
        if sel.size == 0:
            return
        # costliest first: when children of this batch share a bin, the scatter below
        # leaves the cheapest as the bin's best and the others go stale
        sel = sel[np.argsort(-g[sel], kind="stable")]
        flat, par, prim, g, cb = flat[sel], par[sel], prim[sel], g[sel], cb[sel]
        h = self.h(flat[:, 0], flat[:, 1], flat[:, 2])
        if not np.isfinite(h).all():
            finite = np.isfinite(h)
            flat, par, prim, g, cb, h = (a[finite] for a in (flat, par, prim, g, cb, h))
            if flat.shape[0] == 0:
                return
        m = flat.shape[0]
        n0, rows = self.nodes.extend(m)  # the new nodes, filled in place
        rows[:, C_X:C_YAW + 1] = flat[:, 0:3]
        rows[:, C_GEAR:C_STEER + 1] = self._prim_gear_steer[prim]
        rows[:, C_PITCH:C_ROLL + 1] = flat[:, lay.PO_PITCH:lay.PO_ROLL + 1]
        # forward time (the floods search in reverse time); every primitive
        # (forward_only: the forward ones)
        rows[:, C_DIR:C_SKIP + 1] = self._dir_skip
        rows[:, C_G] = g
        rows[:, C_PARENT] = par
        rows[:, C_PRIM] = prim
        rows[:, C_SLOT] = cb
        st.nodes_created += m
        bins.opened[cb] = gen
        bins.best_g[cb] = g
        bins.best_node[cb] = np.arange(n0, n0 + m)
        f = g + self.eps * h
        hmin = int(np.argmin(h))
        if h[hmin] < self.best_h:
            self.best_h, self.best_id = float(h[hmin]), n0 + hmin
        self.heap.push_run(f, n0, cb)

    # ---- driving it alone ----------------------------------------------------------------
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

    def node_chain(self, nid: int) -> "NodeChain":
        """The searched nodes from the start to node ``nid``: their poses, the primitive
        that reached each and its gear and steering (what a path is assembled from)."""
        ids = np.asarray(self.chain(nid), dtype=np.int64)
        D = self.nodes.data
        prim = D[ids, C_PRIM].astype(np.int64)
        reached = prim >= 0  # the start node has no primitive
        gear, steer = np.zeros(len(ids)), np.zeros(len(ids))
        gear[reached], steer[reached] = self.prim_gear[prim[reached]], self.prim_steer[prim[reached]]
        ox, oy = self.problem.evaluator.terrain.origin_m
        return NodeChain(ids=ids, local=D[ids][:, [C_X, C_Y, C_YAW]].copy(),
                         origin_m=(float(ox), float(oy)), primitive=prim, gear=gear, steer=steer,
                         g=D[ids, C_G].copy())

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
