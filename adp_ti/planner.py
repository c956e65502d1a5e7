"""The planner facade: ``Planner(terrain, ...).plan(start, goal) -> PlanResult``.

Poses are (x_m, y_m, yaw_rad) of the rear-axle centre in world coordinates.
Failures come back as ``PlanResult.status`` (a :class:`~adp_ti.planning.Status`, a
``str`` enum whose value and ``str()`` are the error's stable code) and, for callers who
prefer exceptions, as the typed error of :mod:`adp_ti.errors` from
:meth:`PlanResult.raise_for_status` (or ``plan(..., raise_on_failure=True)``).  The
planner and its result satisfy :class:`~adp_ti.planning.PlannerProtocol` and
:class:`~adp_ti.planning.PlanOutcome`, as the baselines do.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field, fields
from typing import Optional

import numpy as np

from . import errors as E
from .model.costs import DEFAULT_REVERSE_PENALTY, DEFAULT_WEIGHTS, CostParams, validate_weights
from .evaluation.base import PathEvaluation, check_planner_args, rejection_summary
from .search.expansion import AnalyticExpansion
from .heuristics import HEURISTICS, HeuristicBuilder
from .kernels.layout import REASON_NAMES, R_OK
from .model.path import Path, path_metrics
from .planning import Status  # noqa: F401  (re-exported: adp_ti.planner.Status)
from .model.primitives import PrimitiveTable, rollout_many
from .model.geometry import wrap_angle
from .validation import fmt, real_array
from .search import (
    FloodSpec, HybridAStar, SearchOptions, SearchProblem, SearchStats, goal_side_flood,
    start_side_flood,
)
from .model.terrain import Terrain
from .model.vehicle import Vehicle


_ERRORS = {
    Status.START_OUTSIDE_MAP: E.StartOutsideMap,
    Status.GOAL_OUTSIDE_MAP: E.GoalOutsideMap,
    Status.START_OCCUPIED: E.StartOccupied,
    Status.GOAL_OCCUPIED: E.GoalOccupied,
    Status.NO_VALID_PATH: E.NoValidPath,
    Status.TIMED_OUT: E.PlannerTimedOut,
    Status.CANCELLED: E.PlannerCancelled,
}


@dataclass
class PlanResult:
    """Outcome of one query.

    Attributes:
        status: :class:`Status`; ``SUCCESS`` or the failure's stable code.
        path: the :class:`~adp_ti.model.path.Path` (``None`` on failure, or the best partial
            path for a time-out when ``return_partial``).
        stats: expansions, primitive evaluations, kernel launches, time split, rejections.
        weights: the eight weights the search used (paper order).
        message: one line naming the cause of a failure.
        explanation: the fuzzy network's explanation when a task mode chose the weights.
    """

    status: Status
    path: Optional[Path]
    stats: dict
    weights: np.ndarray
    message: str = ""
    explanation: str = ""
    metrics: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status is Status.SUCCESS

    @property
    def error_code(self) -> Optional[str]:
        return None if self.ok else self.status.value

    def raise_for_status(self) -> "PlanResult":
        if not self.ok:
            raise _ERRORS[self.status](self.message, result=self)
        return self


#: Driving presets, ``Planner(driving=...)``: the search's ``reverse_penalty`` and
#: ``forward_only``.  ``paper`` keeps the paper's eight costs exactly (no reverse term: a
#: route may then be driven in reverse end to end); the experiments use it.
DRIVING_PRESETS = {
    "default": {"reverse_penalty": DEFAULT_REVERSE_PENALTY, "forward_only": False},
    "paper": {"reverse_penalty": 1.0, "forward_only": False},
    "forward_only": {"reverse_penalty": DEFAULT_REVERSE_PENALTY, "forward_only": True},
}

#: [choice] The task modes drive the ``default`` preset too: with the paper's costs each
#: mode drove 24-36 % of its length in reverse on the paper scene, with the default penalty
#: 0.4-2 % (docs/benchmarks.md, driving), so no mode is given a preset of its own.


def driving_options(driving=None) -> dict:
    """The search options (``reverse_penalty``, ``forward_only``) of a driving preset by
    name (None: ``default``)."""
    if driving is None:
        driving = "default"
    if not isinstance(driving, str) or driving not in DRIVING_PRESETS:
        raise E.ConfigError(f"driving must be one of {', '.join(repr(k) for k in DRIVING_PRESETS)}, "
                            f"got {driving!r}")
    return dict(DRIVING_PRESETS[driving])


#: The largest |yaw| of a pose, in radians: the batch's four turns
#: (``adp_ti.batch.poses.MAX_YAW_DEG`` = 1440 degrees); anything larger is a unit mistake.
MAX_YAW_RAD = math.radians(1440.0)


def _pose(p, name):
    a = real_array(p, f"{name} (x_m, y_m, yaw_rad)").astype(np.float64).ravel()
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        shown = ", ".join(fmt(v) for v in a[:4]) if a.dtype.kind == "f" else repr(p)
        raise E.ConfigError(f"{name} must be three finite numbers (x_m, y_m, yaw_rad), got ({shown})")
    if abs(a[2]) > MAX_YAW_RAD:
        raise E.ConfigError(f"{name} yaw must be within +-{MAX_YAW_RAD:.4f} rad (+-1440 degrees, four "
                            f"turns), got {fmt(a[2])}; yaw is in radians")
    a[2] = wrap_angle(a[2])
    return a


def _tilt_message(what: str, way: str, angle_rad: float, limit_rad: float) -> str:
    """Why a pose's pitch or roll is refused.  The suspension model's angles are small-angle
    ones (height difference over the wheelbase or track, docs/model.md): past ~1 rad they
    are no angle at all (a 79-degree slope gave "roll 283.6 deg"), so a steep tilt is told
    as the ground's, atan of the model's value."""
    a, lim = float(angle_rad), math.degrees(limit_rad)
    if abs(a) <= 1.0:
        return f"{what} {math.degrees(a):.1f} deg exceeds the limit {lim:.1f} deg"
    return (f"{what} exceeds the limit {lim:.1f} deg: the ground tilts about "
            f"{math.degrees(math.atan(abs(a))):.0f} deg {way} the vehicle")


def _smoother_options(smooth, driving):
    """The :class:`~adp_ti.search.smoother.SmootherOptions` of ``Planner(smooth=...)``, or
    None (no smoothing)."""
    from .search.smoother import SmootherOptions

    if smooth is None:
        smooth = driving != "paper"
    if isinstance(smooth, SmootherOptions):
        return smooth
    if not isinstance(smooth, (bool, np.bool_)):
        raise E.ConfigError(f"smooth must be True, False, None (on unless driving='paper') or a "
                            f"SmootherOptions, got {smooth!r}")
    return SmootherOptions() if smooth else None


class Planner:
    """Terrain-aware hybrid A* (the ADP planner).

    Args:
        terrain: the :class:`~adp_ti.Terrain`.
        vehicle: a :class:`~adp_ti.Vehicle` (default UGV when omitted).
        weights: eight cost weights in the paper's order (u, o, l, g, s, theta, f, b);
            they override ``mode``.
        mode: a task mode (``conveying``, ``reconnaissance``, ``sweeping``,
            ``takeoff_landing`` or 1-4): the fuzzy network chooses the weights from the
            mode and the environment of each query.  Neither given: ``DEFAULT_WEIGHTS``.
        energy, health: the vehicle's energy margin and health (0-100) for the network.
        primitives: a :class:`~adp_ti.PrimitiveTable` (default preset ``default``).
        cost_params: :class:`~adp_ti.CostParams`.
        evaluator: ``"taichi"`` (default) or ``"numpy"`` (the float64 reference; slow).
        arch, threads: Taichi arch (``cpu`` default, ``gpu``) and CPU threads.
        return_partial: on a time-out, return the path to the node nearest the goal.
        driving: a driving preset (``DRIVING_PRESETS``): ``default`` (reverse motion costs
            ``DEFAULT_REVERSE_PENALTY`` times as much), ``paper`` (the paper's costs, no
            reverse penalty) or ``forward_only``; None: ``default``, whatever the task
            mode.  The options ``reverse_penalty`` and ``forward_only``, when given,
            override the preset's.
        terrain_walls: let the heuristic's cost map route around cells where the vehicle
            model rejects every sampled heading (ridges, steep flanks, deep ditches), not
            only around obstacles.
        smooth: smooth the found path (:mod:`adp_ti.search.smoother`; docs/design.md,
            smoothing): True, False, or a :class:`~adp_ti.search.smoother.SmootherOptions`;
            None: on, except in the ``paper`` preset (whose paths stay the paper's).
        heuristic: the name of a heuristic in :data:`adp_ti.heuristics.HEURISTICS`
            (default ``"default"``: max of Reeds-Shepp and the cost map).
        **options: :class:`~adp_ti.search.SearchOptions` fields (heading_bins, epsilon,
            nodes_per_launch, shot_distance_m, goal_tolerance_m, max_expansions,
            max_time_s, reverse_penalty, forward_only, cancel, ...).

    A planner may be shared by threads: its queries are serialised by a lock (each
    query's search state is its own; for throughput use :func:`adp_ti.plan_many`).
    """

    def __init__(self, terrain: Terrain, vehicle: Vehicle | None = None, weights=None, mode=None,
                 *, energy: float = 100.0, health: float = 100.0,
                 primitives: PrimitiveTable | None = None, cost_params: CostParams | None = None,
                 evaluator: str = "taichi", arch: str | None = None, threads: int | None = None,
                 return_partial: bool = True, terrain_walls: bool = True, driving: str | None = None,
                 smooth=None, heuristic: str = "default", **options):
        # the argument types (terrain first) and sizes, checked once, here (the evaluator
        # is built with _checked=True: it checks them itself only when built directly)
        check_planner_args(terrain, vehicle, cost_params, primitives)
        known = {f.name for f in fields(SearchOptions)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise E.ConfigError(f"unknown planner option(s) {unknown}; valid options: {sorted(known)}")
        # the driving preset fills the reverse options not given
        preset = driving_options(driving)
        self.options = SearchOptions(**{**preset, **options})
        self.driving = driving
        self.terrain = terrain
        self.vehicle = vehicle or Vehicle()
        self.cost_params = cost_params or CostParams()
        self.smoother_options = _smoother_options(smooth, driving)
        # the user's margins (Vehicle.clearance_margin_m, ...) tighten the limits the model
        # checks: the evaluator, the heuristic, the shot and the smoother get these
        self.model_vehicle = self.vehicle.with_margins_applied()
        model_params = self.cost_params
        if self.vehicle.clearance_margin_m:
            from dataclasses import replace as _replace

            model_params = _replace(self.cost_params, clearance_margin_m=self.cost_params.clearance_margin_m
                                    + self.vehicle.clearance_margin_m)
        self.explicit_weights = None if weights is None else validate_weights(weights)
        self.mode = mode
        self.energy, self.health = energy, health
        if mode is not None and self.explicit_weights is None:
            from .weights.fuzzy import check_feature, resolve_mode

            resolve_mode(mode)  # typed error now, not at the first query
            check_feature("energy", energy)
            check_feature("health", health)
        self.return_partial = bool(return_partial)
        if evaluator == "taichi":
            from .evaluation.taichi_evaluator import Evaluator

            self.evaluator = Evaluator(terrain, self.model_vehicle, primitives, model_params,
                                       arch=arch, threads=threads, _checked=True)
        elif evaluator == "numpy":
            from .reference.evaluator import NumpyEvaluator

            self.evaluator = NumpyEvaluator(terrain, self.model_vehicle, primitives, model_params,
                                            _checked=True)
        else:
            raise E.ConfigError(f"evaluator must be 'taichi' or 'numpy', got {evaluator!r}")
        self.evaluator.warm_up()
        self.heuristics = HeuristicBuilder(self.evaluator, self.model_vehicle, model_params,
                                           self.options, terrain_walls=bool(terrain_walls))
        self.heuristic_name = heuristic
        self._make_heuristic = HEURISTICS.get(heuristic, "heuristic")
        self._lock = threading.RLock()
        self._dense_bins = None
        self._had_query = False  # closed_set='auto': the first one-at-a-time query is chunked

    @property
    def terrain_walls(self) -> bool:
        return self.heuristics.terrain_walls

    # ---- weights and heuristics -----------------------------------------------------------
    def weights_for(self, start, goal):
        """(weights (8,), explanation) for a query."""
        if self.explicit_weights is not None:
            return self.explicit_weights, ""
        if self.mode is None:
            return DEFAULT_WEIGHTS.copy(), ""
        from .weights.fuzzy import cost_weights

        cw = cost_weights(self.mode, energy=self.energy, health=self.health, terrain=self.terrain,
                          start=start, goal=goal, vehicle=self.vehicle)
        return validate_weights(cw.vector), cw.explain()

    def prepare(self) -> "Planner":
        """Do the once-per-process work now rather than in the first query: the
        Reeds-Shepp table (loaded from the cache folder, or built).  Everything else a
        query needs (its window's graph and soft walls) is made per query."""
        self.heuristics.prepare()
        return self

    @property
    def lock(self) -> threading.RLock:
        """The lock a query holds while it runs (engines that step many queries hold it
        for the whole batch)."""
        return self._lock

    def soft_walls(self):
        """(H, W) bool soft walls of the heuristic (see :class:`~adp_ti.heuristics.HeuristicBuilder`)."""
        return self.heuristics.soft_walls()

    def heuristic(self, pose, goal, weights=None) -> float:
        """The search's h for a world pose towards ``goal`` (for tests and tools)."""
        goal = _pose(goal, "goal")
        pose = _pose(pose, "pose")
        w = validate_weights(weights) if weights is not None else self.weights_for(pose, goal)[0]
        h = self._make_heuristic(self.heuristics, pose, goal, w)
        p = self.evaluator.to_local(pose[None, :])
        return float(h(p[:, 0], p[:, 1], p[:, 2])[0])

    # ---- the query ------------------------------------------------------------------------
    def plan(self, start, goal, raise_on_failure: bool = False) -> PlanResult:
        """Plan from ``start`` to ``goal`` (each (x_m, y_m, yaw_rad))."""
        with self._lock:
            q = self.begin(start, goal, reuse_bins=True)
            if not isinstance(q, PlanResult):
                q.search.run()
                q = self.finish(q)
        if raise_on_failure:
            q.raise_for_status()
        return q

    #: Bins beyond which ``closed_set="auto"`` never makes a dense table (192 MB).
    DENSE_REUSE_MAX_BINS = 8_000_000

    def _reusable_bins(self):
        """The planner's dense closed set for one-at-a-time queries, or None (the query
        gets its own chunked table).

        ``"dense"``: one map-sized table, made on first use and reused (flags stamped per
        query, nothing cleared).  ``"auto"``: the same from the planner's *second*
        one-at-a-time query on, on maps of up to ``DENSE_REUSE_MAX_BINS`` bins; the first
        query searches with a chunked table.  A reused dense table plans warm queries
        faster than the chunked one, but its first touches cost page faults over the
        whole table, which a planner that answers one query (``adp-ti demo``, a fresh
        map) should not pay."""
        opt = self.options
        if opt.closed_set == "chunked":
            return None
        if self._dense_bins is None:
            if opt.closed_set == "auto" and not self._had_query:
                self._had_query = True
                return None
            from .search import DenseBins

            res = opt.bin_size_m or self.evaluator.step_m
            x0, x1, y0, y1 = self.terrain.extent_m
            nx, ny = max(1, math.ceil((x1 - x0) / res)), max(1, math.ceil((y1 - y0) / res))
            if opt.closed_set == "auto" and nx * ny * opt.heading_bins > self.DENSE_REUSE_MAX_BINS:
                self._dense_bins = False
            else:
                self._dense_bins = DenseBins(nx, ny, opt.heading_bins)
        return self._dense_bins or None

    def begin(self, start, goal, max_time_s: float | None = None,
              reuse_bins: bool = False) -> "PlanResult | QueryRun":
        """Open a query: check it, choose its weights, build its heuristic and search.
        Returns a :class:`QueryRun` whose ``search`` is to be stepped (then
        :meth:`finish`), or the :class:`PlanResult` when the query is decided without a
        search (invalid endpoints, start at the goal, separated regions, time-out).
        ``max_time_s`` replaces the planner's time budget for this query;
        ``reuse_bins``: search with the planner's own dense table (one query at a time:
        :meth:`plan` does; engines that interleave queries must not)."""
        t_start = time.perf_counter()
        stats = SearchStats(fast_launch_failures=self.evaluator.fast_launch_stats()["failed"])
        start, goal = _pose(start, "start"), _pose(goal, "goal")
        w, explanation = self.weights_for(start, goal)
        st, msg, both = self._check_endpoints(start, goal)
        if st is not None:
            stats.time_setup_s = time.perf_counter() - t_start
            return self._fail(st, msg, stats, w, explanation=explanation)
        opt = self.options
        budget = opt.max_time_s
        if max_time_s is not None:
            from .validation import real_number

            budget = real_number(max_time_s, "max_time_s")
            if not budget > 0:
                raise E.ConfigError(f"max_time_s must be > 0, got {fmt(budget)}")
        if (math.hypot(start[0] - goal[0], start[1] - goal[1]) <= opt.goal_tolerance_m
                and abs(wrap_angle(start[2] - goal[2])) <= opt.goal_tolerance_rad):
            path = Path.from_evaluation(self.evaluator.evaluate_path(start[None, :]),
                                        reverse_penalty=opt.reverse_penalty)
            stats.time_setup_s = time.perf_counter() - t_start
            return PlanResult(Status.SUCCESS, path, stats.as_dict(), w, "", explanation, self._metrics(path))
        th = time.perf_counter()
        stats.time_setup_s = th - t_start
        h = self._make_heuristic(self.heuristics, start, goal, w)
        stats.time_heuristic_s = time.perf_counter() - th
        if h.separated:
            return self._fail(Status.NO_VALID_PATH,
                              "no valid path: obstacles separate the start from the goal (the "
                              "vehicle, 2 x (W/2 + safety margin) wide, cannot pass between them)",
                              stats, w, explanation=explanation)
        spent = time.perf_counter() - t_start
        if spent > budget:
            return self._fail(Status.TIMED_OUT,
                              f"no path yet: time budget of {budget:g} s spent before the search "
                              f"(checks and heuristic took {spent:.3g} s)", stats, w, explanation=explanation)
        shot = AnalyticExpansion(self.evaluator, self.model_vehicle, goal, w, opt, stats=stats)
        start_local = self.evaluator.to_local(start[None, :])[0]
        goal_local = self.evaluator.to_local(goal[None, :])[0]
        problem = SearchProblem(
            evaluator=self.evaluator, heuristic=h, expansion=shot, options=opt, weights=w,
            start_local=start_local, goal_local=goal_local,
            start_state=(float(both.pitch_rad[0]), float(both.roll_rad[0])),
            time_spent_s=time.perf_counter() - t_start, max_time_s=budget,
            bins=self._reusable_bins() if reuse_bins else None,
            floods=self._floods(h, start_local, goal_local),
            escalation_heuristic=self._escalation_heuristic(h, goal, w))
        return QueryRun(start, goal, w, explanation, HybridAStar(problem, stats), stats)

    #: Half the side of the box of the heading-aware lattice cost-to-go that a query
    #: switches to at its second escalation (:mod:`adp_ti.heuristics.lattice`;
    #: docs/design.md, weight escalation), in metres.
    LATTICE_BOX_M = 30.0

    def _escalation_heuristic(self, h, goal, w):
        opt = self.options
        if opt.max_epsilon <= opt.epsilon:  # it never escalates
            return None
        from .heuristics.lattice import HeadingLattice, LatticeHeuristic

        ev, v, box = self.evaluator, self.model_vehicle, self.LATTICE_BOX_M
        return lambda: LatticeHeuristic(h, HeadingLattice(ev, v, goal, w, opt.reverse_penalty, box_m=box))

    #: Parents per launch of the smaller flood when soft walls already separate start and
    #: goal (the other gets a quarter of it; docs/design.md, reachability floods).
    FLOOD_PARENTS = 768
    #: The largest goal-side pocket looked for when nothing hints at an enclosure.
    POCKET_STATES = 4096

    def _floods(self, h, start_local, goal_local) -> tuple:
        """The reachability floods of a query (:mod:`adp_ti.search.flood`).

        * Normally the goal side's alone, from ``goal_side_after`` expansions on, with a
          quarter of the A*'s parents per launch and at most ``POCKET_STATES`` states: a
          goal in a pocket that no motion leaves is decided within a few launches, and a
          query that is merely hard pays at most that many extra evaluations (the A*
          explores the start side itself).
        * When soft walls separate start and goal (``h.soft_cut``: likely infeasible),
          both sides from the first launch and no cap, ``FLOOD_PARENTS`` parents a launch
          for the side that has entered fewer states (the likelier to be enclosed: it
          stops growing) and a quarter of that for the other, so that an enclosed side
          of any size runs dry in few launches."""
        opt, ev = self.options, self.evaluator
        if opt.goal_side_after is None:
            return ()
        if getattr(h, "soft_cut", False):
            return (FloodSpec(lambda: goal_side_flood(ev, opt, goal_local), 0, self.FLOOD_PARENTS),
                    FloodSpec(lambda: start_side_flood(ev, opt, start_local, goal_local), 0, self.FLOOD_PARENTS))
        return (FloodSpec(lambda: goal_side_flood(ev, opt, goal_local, max_states=self.POCKET_STATES),
                          opt.goal_side_after, max(1, opt.nodes_per_launch // 4)),)

    def finish(self, q: "QueryRun") -> PlanResult:
        """The :class:`PlanResult` of a query whose search has ended."""
        search, stats, w, explanation, opt = q.search, q.stats, q.weights, q.explanation, self.options
        outcome, payload = search.outcome, search.payload
        if outcome is None:
            raise RuntimeError("finish() before the query's search ended")
        if outcome in ("goal", "shot"):
            nid, rs_part = (payload, None) if outcome == "goal" else payload
            path_eval = self._assemble(search, nid, rs_part, q.start)
            if path_eval.all_valid:
                report = None
                if self.smoother_options is not None:
                    from .search.smoother import smooth

                    path_eval, report = smooth(self.evaluator, self.model_vehicle, path_eval, w,
                                               opt.reverse_penalty, self.smoother_options)
                path = Path.from_evaluation(path_eval, reverse_penalty=opt.reverse_penalty)
                sd = stats.as_dict()
                if report is not None:
                    sd["smoother"] = report
                    sd["time_smooth_s"] = report["time_s"]
                return PlanResult(Status.SUCCESS, path, sd, w, "", explanation, self._metrics(path))
            stats.recheck_failures += 1
            bad = REASON_NAMES[int(path_eval.reason[~path_eval.valid][0])]
            return self._fail(Status.NO_VALID_PATH,
                              f"the path found failed the final re-check ({bad}); nothing invalid is returned",
                              stats, w, explanation=explanation)
        partial = None
        if outcome in ("timeout", "cancelled") and self.return_partial and payload is not None:
            pe = self._assemble(search, payload, None, q.start)
            partial = (Path.from_evaluation(pe, reverse_penalty=opt.reverse_penalty)
                       if pe.all_valid and len(pe.poses) > 1 else None)
        hint = ""
        if getattr(search.h, "soft_cut", False):
            hint = ("; terrain that the vehicle model rejects at every sampled heading (steep or "
                    "rough ground, no obstacle cells) separates the start from the goal, so a path "
                    "is unlikely")
        if outcome == "timeout":
            why = (f"expansion budget of {opt.max_expansions} reached"
                   if stats.expansions >= opt.max_expansions else f"time budget of {search.max_time_s:g} s reached")
            return self._fail(Status.TIMED_OUT, f"no path yet: {why} after {stats.expansions} expansions{hint}",
                              stats, w, partial, explanation)
        if outcome == "cancelled":
            return self._fail(Status.CANCELLED, f"cancelled after {stats.expansions} expansions", stats, w,
                              partial, explanation)
        if outcome in ("goal_enclosed", "start_enclosed"):
            sweep = (f"a reverse sweep from the goal zone exhausted all {stats.goal_side_expansions} states "
                     "from which the goal can be reached, and the start is not among them"
                     if outcome == "goal_enclosed" else
                     f"a sweep from the start exhausted all {stats.start_side_expansions} states reachable "
                     "from it, and the goal is not among them")
            return self._fail(Status.NO_VALID_PATH,
                              f"no valid path: the {outcome.split('_')[0]} side is enclosed - {sweep}; dominant "
                              f"rejections there: {rejection_summary(stats.enclosure_rejected)}{hint}",
                              stats, w, explanation=explanation)
        fwd = " by forward motion (forward_only; allow reverse to widen them)" if opt.forward_only else ""
        return self._fail(Status.NO_VALID_PATH,
                          f"no valid path: the start side is enclosed - the search exhausted all "
                          f"{stats.expansions} states reachable from the start{fwd}; "
                          f"dominant rejections: {rejection_summary(stats.rejected)}{hint}",
                          stats, w, explanation=explanation)

    def _metrics(self, path):
        return path_metrics(path, terrain=self.terrain, wheelbase_m=self.vehicle.wheelbase_m)

    @property
    def smooth(self) -> bool:
        """Whether found paths are smoothed (the ``smooth`` argument)."""
        return self.smoother_options is not None

    def _fail(self, status, msg, stats, w, path=None, explanation=""):
        return PlanResult(status, path, stats.as_dict(), w, msg, explanation,
                          self._metrics(path) if path is not None and len(path) > 1 else {})

    def _check_endpoints(self, start, goal):
        """(status, message, PathEvaluation of [start, goal]) - status None when both are valid."""
        t = self.terrain
        x0, x1, y0, y1 = t.extent_m
        for which, pose in (("start", start), ("goal", goal)):
            if not (x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1):
                st = Status.START_OUTSIDE_MAP if which == "start" else Status.GOAL_OUTSIDE_MAP
                return st, (f"{which} ({pose[0]:.2f}, {pose[1]:.2f}) is outside the map "
                            f"x in [{x0:.2f}, {x1:.2f}], y in [{y0:.2f}, {y1:.2f}] (m)"), None
        both = self.evaluator.evaluate_path(np.stack([start, goal]))
        for k, (which, pose) in enumerate((("start", start), ("goal", goal))):
            st, msg = self._endpoint_message(both, k, which, pose)
            if st is not None:
                return st, msg, both
        return None, "", both

    def _endpoint_message(self, pe, k, which, pose):
        r = int(pe.reason[k])
        if r != R_OK:
            st = Status.START_OCCUPIED if which == "start" else Status.GOAL_OCCUPIED
            detail = {
                "bounds": "the vehicle footprint leaves the map",
                "collision": "the vehicle rectangle overlaps an obstacle",
                "unknown_terrain": "the vehicle overlaps unknown terrain",
                "lift_off": "a wheel lifts off (the terrain twists the chassis)",
                "pitch": _tilt_message("pitch", "along", pe.pitch_rad[k], self.model_vehicle.max_pitch_rad),
                "roll": _tilt_message("roll", "across", pe.roll_rad[k], self.model_vehicle.max_roll_rad),
                "clearance": f"the underbody scrapes (clearance {pe.clearance_m[k]:.3f} m)",
                "hazard": "it lies inside a hazard's lethal radius",
            }[REASON_NAMES[r]]
            return st, (f"{which} pose ({fmt(pose[0])}, {fmt(pose[1])}, {math.degrees(pose[2]):.1f} deg) "
                        f"is invalid: {detail}")
        return None, ""

    def _assemble(self, search: HybridAStar, nid: int, rs_part, start) -> PathEvaluation:
        """Poses at sub-step spacing from the start to node ``nid`` (plus a shot), scored
        by the path evaluator."""
        ev = self.evaluator
        chain = search.node_chain(nid)
        W = chain.world
        L = self.vehicle.wheelbase_m
        parts, gears, steers = [start[None, :].copy()], [np.zeros(1)], [np.zeros(1)]
        if len(chain) > 1:
            d, delta = chain.gear[1:].astype(np.float64), chain.steer[1:].astype(np.float64)
            segs = rollout_many(W[:-1, 0], W[:-1, 1], W[:-1, 2], d, delta, ev.step_m, ev.n_sub, L)
            segs[:, -1] = W[1:]  # the searched end poses
            parts.append(segs.reshape(-1, 3))
            gears.append(np.repeat(d, ev.n_sub))
            steers.append(np.repeat(delta, ev.n_sub))
        if rs_part is not None:
            p, g, s = rs_part
            parts.append(p[1:])
            gears.append(np.asarray(g[1:], dtype=float))
            steers.append(np.asarray(s[1:], dtype=float))
        poses, gear, steer = np.concatenate(parts), np.concatenate(gears), np.concatenate(steers)
        if gear.size > 1:
            gear[0] = gear[1]
        return ev.evaluate_path(poses, gear, steer)


@dataclass
class QueryRun:
    """One open query of a :class:`Planner` (from :meth:`Planner.begin`): its search to
    step, then :meth:`Planner.finish`."""

    start: np.ndarray
    goal: np.ndarray
    weights: np.ndarray
    explanation: str
    search: HybridAStar
    stats: SearchStats
