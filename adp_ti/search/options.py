"""The search's options and statistics."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from ..model.costs import DEFAULT_REVERSE_PENALTY, check_reverse_penalty
from ..validation import is_finite as _finite, is_integer as _int, need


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
        heading_bins: heading bins of the closed set.
        epsilon: heuristic inflation (f = g + epsilon h); 1 = admissible.
        escalate_after: expansions after which the inflation doubles (and again at 2x,
            4x ... that many), up to ``epsilon_max``; None: never.
        escalate_stalled: expansions without a better analytic shot after which the
            inflation doubles too; None: only ``escalate_after`` escalates.
        epsilon_max: the largest inflation escalation reaches; None = 4 x epsilon when
            epsilon > 1, no escalation at epsilon = 1.
        nodes_per_launch: K, open nodes expanded per kernel launch (1 = exact A*).
        launch_f_band: None (the K best), or b: a launch takes only open nodes whose f
            is within (1 + b) x the best one's.
        shot_distance_m: try the analytic Reeds-Shepp shot from nodes closer than this
            (0 = never).
        shot_interval: launches between shots (doubling after each failed shot, up to
            16 x this).
        shot_max_length_factor: reject shots longer than this times the straight
            distance plus a half turn at the minimum radius.
        shot_max_unit_cost: reject shots whose cost per metre exceeds this times w_l.
        goal_tolerance_m, goal_tolerance_rad: a node within both reaches the goal.
        max_expansions, max_time_s: budgets (the time counts checks, heuristic and
            search); exceeding either times the query out.
        cancel: a callable polled every step; True cancels the search.
        bin_size_m: xy size of a closed-set bin (None = the primitives' sub-step).
        closed_set: ``"auto"`` (a planner's later one-at-a-time queries reuse one dense
            table where it fits), ``"chunked"`` or ``"dense"``.
        goal_side_after: expansions after which a reverse-time flood from the goal zone
            runs beside the search (:mod:`adp_ti.search.flood`); None: no floods.
        reverse_penalty: multiplier (>= 1) on the cost of reverse motion
            (:func:`adp_ti.model.costs.step_costs`).
        forward_only: no reverse primitives and no shots with a reverse segment.
        lazy: evaluate a child only when the search pops it (:mod:`adp_ti.search.lazy`);
            False: every child of an expanded node is evaluated.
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
    children: str = ""  # who scored the children: "fused" or "numpy" (adp_ti.search.expander)
    children_note: str = ""  # why not fused, where not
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
