"""The planner facade: ``Planner(terrain, ...).plan(start, goal) -> PlanResult``.

Poses are (x_m, y_m, yaw_rad) of the rear-axle centre in world coordinates.
Failures come back as ``PlanResult.status`` (a :class:`Status` whose value is the
error's stable code) and, for callers who prefer exceptions, as the typed error of
:mod:`adp_ti.errors` from :meth:`PlanResult.raise_for_status` (or
``plan(..., raise_on_failure=True)``).
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, fields
from typing import Optional

import numpy as np

from . import errors as E
from .costs import DEFAULT_WEIGHTS, CostParams, I_L, validate_weights
from .evaluation import PathEvaluation, rejection_summary
from .heuristics import HolonomicGraph, reeds_shepp_table
from .kernels.layout import REASON_NAMES, R_OK
from .path import Path, path_metrics
from .primitives import PrimitiveTable
from .reference.physics import vehicle_centre
from .search import C_GEAR, C_PRIM, C_STEER, HybridAStar, SearchOptions, SearchStats
from .terrain import Terrain
from .vehicle import Vehicle


class Status(str, enum.Enum):
    SUCCESS = "SUCCESS"
    START_OUTSIDE_MAP = E.StartOutsideMap.code
    GOAL_OUTSIDE_MAP = E.GoalOutsideMap.code
    START_OCCUPIED = E.StartOccupied.code
    GOAL_OCCUPIED = E.GoalOccupied.code
    NO_VALID_PATH = E.NoValidPath.code
    TIMED_OUT = E.PlannerTimedOut.code
    CANCELLED = E.PlannerCancelled.code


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
        path: the :class:`~adp_ti.path.Path` (``None`` on failure, or the best partial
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


def _pose(p, name):
    try:
        a = np.asarray(p, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise E.ConfigError(f"{name} must be (x_m, y_m, yaw_rad), got {p!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise E.ConfigError(f"{name} must be three finite numbers (x_m, y_m, yaw_rad), got {p!r}")
    a[2] = (a[2] + math.pi) % (2 * math.pi) - math.pi
    return a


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
        terrain_walls: let the heuristic's cost map route around cells where the vehicle
            model rejects every sampled heading (ridges, steep flanks, deep ditches), not
            only around obstacles; computed once per planner (~1 s on the paper map).
        **options: :class:`~adp_ti.search.SearchOptions` fields (heading_bins, epsilon,
            nodes_per_launch, shot_distance_m, goal_tolerance_m, max_expansions,
            max_time_s, cancel, ...).
    """

    def __init__(self, terrain: Terrain, vehicle: Vehicle | None = None, weights=None, mode=None,
                 *, energy: float = 100.0, health: float = 100.0,
                 primitives: PrimitiveTable | None = None, cost_params: CostParams | None = None,
                 evaluator: str = "taichi", arch: str | None = None, threads: int | None = None,
                 return_partial: bool = True, terrain_walls: bool = True, **options):
        if not isinstance(terrain, Terrain):
            raise E.ConfigError(f"terrain must be an adp_ti.Terrain, got {type(terrain).__name__}")
        known = {f.name for f in fields(SearchOptions)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise E.ConfigError(f"unknown planner option(s) {unknown}; valid options: {sorted(known)}")
        self.options = SearchOptions(**options)
        self.terrain = terrain
        self.vehicle = vehicle or Vehicle()
        self.cost_params = cost_params or CostParams()
        self.explicit_weights = None if weights is None else validate_weights(weights)
        self.mode = mode
        self.energy, self.health = energy, health
        if mode is not None and self.explicit_weights is None:
            from .weights import check_feature, resolve_mode

            resolve_mode(mode)  # typed error now, not at the first query
            check_feature("energy", energy)
            check_feature("health", health)
        self.return_partial = return_partial
        if evaluator == "taichi":
            from .evaluator import Evaluator

            self.evaluator = Evaluator(terrain, self.vehicle, primitives, self.cost_params,
                                       arch=arch, threads=threads)
        elif evaluator == "numpy":
            from .reference.evaluator import NumpyEvaluator

            self.evaluator = NumpyEvaluator(terrain, self.vehicle, primitives, self.cost_params)
        else:
            raise E.ConfigError(f"evaluator must be 'taichi' or 'numpy', got {evaluator!r}")
        if hasattr(self.evaluator, "warm_up"):
            self.evaluator.warm_up()
        self.search = HybridAStar(self.evaluator, self.options)
        self.terrain_walls = terrain_walls
        self._soft_walls = None
        self._graphs: dict = {}
        self._cost_maps: dict = {}
        self._rs = None

    # ---- weights and heuristics -----------------------------------------------------------
    def weights_for(self, start, goal):
        """(weights (8,), explanation) for a query."""
        if self.explicit_weights is not None:
            return self.explicit_weights, ""
        if self.mode is None:
            return DEFAULT_WEIGHTS.copy(), ""
        from .weights import cost_weights

        cw = cost_weights(self.mode, energy=self.energy, health=self.health, terrain=self.terrain,
                          start=start, goal=goal)
        return validate_weights(cw.vector), cw.explain()

    def _graph(self, w, soft: bool = True):
        key = (tuple(np.round(w, 12)), soft)
        g = self._graphs.get(key)
        if g is None:
            if len(self._graphs) > 8:
                self._graphs.clear()
                self._cost_maps.clear()
            g = self._graphs[key] = HolonomicGraph(self.terrain, self.vehicle, self.cost_params, w,
                                                   soft_walls=self.soft_walls() if soft else None)
        return key, g

    SOFT_WALL_HEADINGS = 24
    SOFT_WALL_POSE_BUDGET = 24_000_000  # ~1 min of path-kernel work on 2 cores

    def prepare(self) -> "Planner":
        """Do the once-per-planner work now rather than in the first query: the soft
        walls, the Reeds-Shepp table (once per process) and, for fixed weights, the cost
        map's graph."""
        self.soft_walls()
        if self._rs is None:
            self._rs = reeds_shepp_table(self.vehicle.min_turning_radius_m,
                                         min(0.5, self.terrain.resolution_m))
        if self.mode is None or self.explicit_weights is not None:
            w = self.weights_for(None, None)[0]
            self._graph(w, True)
        return self

    def soft_walls(self):
        """(H, W) bool: cells where a vehicle whose **centre** is at the cell centre is
        invalid for every one of 24 headings (the vehicle model's verdict, from the path
        evaluator), or None when disabled.  Maps of more than a million cells sample fewer
        headings (down to 8); beyond 3 million cells soft walls are skipped (a warning)."""
        if not self.terrain_walls:
            return None
        if self._soft_walls is None:
            t = self.terrain
            cells = t.height * t.width
            # a budget of poses keeps large maps from spending minutes here: fewer
            # headings first (down to 8), then no soft walls at all
            n = int(min(self.SOFT_WALL_HEADINGS, self.SOFT_WALL_POSE_BUDGET // max(cells, 1)))
            if n < 8:
                import warnings

                warnings.warn(f"terrain walls skipped: {cells:,} cells exceed the budget of "
                              f"{self.SOFT_WALL_POSE_BUDGET:,} poses (pass terrain_walls=False "
                              "to silence this)", RuntimeWarning, stacklevel=3)
                self.terrain_walls = False
                return None
            xs, ys = t.cell_centres()
            X, Y = np.meshgrid(xs, ys)
            invalid = np.ones(t.shape, dtype=bool)
            flat_x, flat_y = X.ravel(), Y.ravel()
            chunk = max(1, 400_000 // n)
            inv = invalid.ravel()
            for a in range(0, flat_x.size, chunk):
                sl = slice(a, a + chunk)
                m = flat_x[sl].size
                poses = np.empty((m * n, 3))
                yaw = np.tile(np.arange(n) * (2 * math.pi / n) - math.pi, m)
                half = 0.5 * self.vehicle.wheelbase_m
                poses[:, 0] = np.repeat(flat_x[sl], n) - half * np.cos(yaw)
                poses[:, 1] = np.repeat(flat_y[sl], n) - half * np.sin(yaw)
                poses[:, 2] = yaw
                ok = self.evaluator.evaluate_path(poses).valid.reshape(m, n)
                inv[sl] = ~ok.any(axis=1)
            self._soft_walls = invalid
        return self._soft_walls

    def _cost_map(self, start, goal, w):
        """The cost map towards ``goal`` (cached).  Soft walls are heuristic: when they
        cut the start off from the goal, the map is rebuilt from the hard walls only, so
        that a misjudged ridge never leaves the search without guidance."""
        centre = vehicle_centre(*goal, self.vehicle)
        radius = (self.options.goal_tolerance_m
                  + 0.5 * self.vehicle.wheelbase_m * self.options.goal_tolerance_rad)
        s_centre = vehicle_centre(*start, self.vehicle)
        euclid = math.hypot(start[0] - goal[0], start[1] - goal[1])
        for soft in ((True, False) if self.terrain_walls else (False,)):
            wkey, graph = self._graph(w, soft)
            # Dijkstra stops at a generous bound above the start's straight-line cost;
            # cells beyond read the bound (still a lower bound of their cost-to-go).
            limit = graph.min_rate * (1.5 * euclid + 30.0)
            ckey = (wkey, tuple(np.round(goal, 9)), round(limit, 6))
            cmap = self._cost_maps.get(ckey)
            if cmap is None:
                if len(self._cost_maps) > 32:
                    self._cost_maps.clear()
                cmap = self._cost_maps[ckey] = graph.cost_map(centre, radius, limit)
            if cmap.reached(*s_centre):
                return cmap
        # the start lies beyond the limit even without soft walls: search without a limit
        ckey = (wkey, tuple(np.round(goal, 9)), None)
        cmap = self._cost_maps.get(ckey)
        if cmap is None:
            cmap = self._cost_maps[ckey] = graph.cost_map(centre, radius)
        return cmap

    def _heuristic(self, start, goal, w):
        cmap = self._cost_map(start, goal, w)
        if self._rs is None:
            self._rs = reeds_shepp_table(self.vehicle.min_turning_radius_m,
                                         min(0.5, self.terrain.resolution_m))
        rs, wl = self._rs, w[I_L]
        slack = self.options.goal_tolerance_m + self.vehicle.min_turning_radius_m * self.options.goal_tolerance_rad
        ox, oy = self.terrain.origin_m
        gxw, gyw, gyaw = goal
        c, s = math.cos(gyaw), math.sin(gyaw)
        hol = cmap.cost_to_go
        res = self.terrain.resolution_m
        H, W = self.terrain.shape

        half = 0.5 * self.vehicle.wheelbase_m
        inv_res = 1.0 / res
        hol_flat = hol.ravel()

        reach = rs.half_extent_m * math.sqrt(2.0)  # beyond it the table is Euclidean

        def h(xl, yl, yaw):
            # xl, yl map-local rear-axle positions
            dxw, dyw = xl + (ox - gxw), yl + (oy - gyw)
            euclid = np.hypot(dxw, dyw)
            near = euclid < reach
            if near.any():
                d = euclid.copy()
                rx = c * dxw[near] + s * dyw[near]
                ry = c * dyw[near] - s * dxw[near]
                ryaw = yaw[near] - gyaw
                ryaw = ryaw - 2 * math.pi * np.floor((ryaw + math.pi) / (2 * math.pi))
                d[near] = rs.lookup(rx, ry, ryaw)
            else:
                d = euclid
            h_rs = wl * np.maximum(d - slack, 0.0)
            # the cost map is over vehicle-centre positions
            i = np.minimum(((yl + half * np.sin(yaw)) * inv_res).astype(np.int64), H - 1)
            j = np.minimum(((xl + half * np.cos(yaw)) * inv_res).astype(np.int64), W - 1)
            return np.maximum(h_rs, hol_flat[np.maximum(i, 0) * W + np.maximum(j, 0)])

        return h

    def heuristic(self, pose, goal, weights=None) -> float:
        """The search's h for a world pose towards ``goal`` (for tests and tools)."""
        goal = _pose(goal, "goal")
        w = validate_weights(weights) if weights is not None else self.weights_for(pose, goal)[0]
        h = self._heuristic(_pose(pose, "pose"), goal, w)
        p = self.evaluator.to_local(np.asarray(pose, dtype=np.float64)[None, :])
        return float(h(p[:, 0], p[:, 1], p[:, 2])[0])

    # ---- the query ------------------------------------------------------------------------
    def plan(self, start, goal, raise_on_failure: bool = False) -> PlanResult:
        """Plan from ``start`` to ``goal`` (each (x_m, y_m, yaw_rad))."""
        res = self._plan(start, goal)
        if raise_on_failure:
            res.raise_for_status()
        return res

    def _metrics(self, path):
        return path_metrics(path, terrain=self.terrain, wheelbase_m=self.vehicle.wheelbase_m)

    def _fail(self, status, msg, stats, w, path=None, explanation=""):
        return PlanResult(status, path, stats.as_dict(), w, msg, explanation,
                          self._metrics(path) if path is not None and len(path) else {})

    def _check_endpoints(self, start, goal):
        """(status, message, PathEvaluation of [start, goal]) - status None when both are valid."""
        t = self.terrain
        x0, x1, y0, y1 = t.extent_m
        for which, pose in (("start", start), ("goal", goal)):
            if not (x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1):
                st = Status.START_OUTSIDE_MAP if which == "start" else Status.GOAL_OUTSIDE_MAP
                return st, (f"{which} ({pose[0]:.2f}, {pose[1]:.2f}) is outside the map "
                            f"x in [{x0:.2f}, {x1:.2f}], y in [{y0:.2f}, {y1:.2f}]"), None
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
                "pitch": f"pitch {math.degrees(pe.pitch_rad[k]):.1f} deg exceeds the limit "
                         f"{math.degrees(self.vehicle.max_pitch_rad):.1f} deg",
                "roll": f"roll {math.degrees(pe.roll_rad[k]):.1f} deg exceeds the limit "
                        f"{math.degrees(self.vehicle.max_roll_rad):.1f} deg",
                "clearance": f"the underbody scrapes (clearance {pe.clearance_m[k]:.3f} m)",
                "hazard": "it lies inside a hazard's lethal radius",
            }[REASON_NAMES[r]]
            return st, (f"{which} pose ({pose[0]:.2f}, {pose[1]:.2f}, {math.degrees(pose[2]):.1f} deg) "
                        f"is invalid: {detail}")
        return None, ""

    def _plan(self, start, goal) -> PlanResult:
        t_start = time.perf_counter()
        start, goal = _pose(start, "start"), _pose(goal, "goal")
        stats = SearchStats()
        w, explanation = self.weights_for(start, goal)
        st, msg, both = self._check_endpoints(start, goal)
        if st is not None:
            return self._fail(st, msg, stats, w, explanation=explanation)
        opt = self.options
        if (math.hypot(start[0] - goal[0], start[1] - goal[1]) <= opt.goal_tolerance_m
                and abs((start[2] - goal[2] + math.pi) % (2 * math.pi) - math.pi) <= opt.goal_tolerance_rad):
            path = Path.from_evaluation(self.evaluator.evaluate_path(start[None, :]))
            stats.time_search_s = time.perf_counter() - t_start
            return PlanResult(Status.SUCCESS, path, stats.as_dict(), w, "", explanation, self._metrics(path))

        th = time.perf_counter()
        h = self._heuristic(start, goal, w)
        stats.time_heuristic_s = time.perf_counter() - th
        _, graph = self._graph(w)
        rs_ = graph.region_of(*vehicle_centre(*start, self.vehicle))
        rg_ = graph.region_of(*vehicle_centre(*goal, self.vehicle))
        if rs_ != rg_ and rs_ > 0 and rg_ > 0:
            return self._fail(Status.NO_VALID_PATH,
                              "no valid path: obstacles separate the start from the goal (the "
                              "vehicle, 2 x (W/2 + safety margin) wide, cannot pass between them)",
                              stats, w, explanation=explanation)
        start_l = self.evaluator.to_local(start[None, :])[0]
        goal_l = self.evaluator.to_local(goal[None, :])[0]
        deadline = t_start + opt.max_time_s
        shot = _ShotMaker(self, goal, w, stats)
        ts = time.perf_counter()
        outcome, payload = self.search.run(
            start_l, (float(both.pitch_rad[0]), float(both.roll_rad[0])), goal_l, h, w,
            shot, stats, deadline)
        stats.time_search_s = time.perf_counter() - ts - stats.time_shot_s
        if outcome in ("goal", "shot"):
            nid, rs_part = (payload, None) if outcome == "goal" else payload
            path_eval = self._assemble(nid, rs_part, start)
            if path_eval.all_valid:
                path = Path.from_evaluation(path_eval)
                return PlanResult(Status.SUCCESS, path, stats.as_dict(), w, "", explanation,
                                  self._metrics(path))
            stats.recheck_failures += 1
            bad = REASON_NAMES[int(path_eval.reason[~path_eval.valid][0])]
            return self._fail(Status.NO_VALID_PATH,
                              f"the path found failed the final re-check ({bad}); nothing invalid is returned",
                              stats, w, explanation=explanation)
        partial = None
        if outcome in ("timeout", "cancelled") and self.return_partial and payload is not None:
            pe = self._assemble(payload, None, start)
            partial = Path.from_evaluation(pe) if pe.all_valid else None
        if outcome == "timeout":
            why = (f"expansion budget of {opt.max_expansions} reached"
                   if stats.expansions >= opt.max_expansions else f"time budget of {opt.max_time_s:g} s reached")
            return self._fail(Status.TIMED_OUT, f"no path yet: {why} after {stats.expansions} expansions",
                              stats, w, partial, explanation)
        if outcome == "cancelled":
            return self._fail(Status.CANCELLED, f"cancelled after {stats.expansions} expansions", stats, w,
                              partial, explanation)
        return self._fail(Status.NO_VALID_PATH,
                          f"no valid path: the search exhausted {stats.expansions} reachable states; "
                          f"dominant rejections: {rejection_summary(stats.rejected)}",
                          stats, w, explanation=explanation)

    def _assemble(self, nid: int, rs_part, start) -> PathEvaluation:
        """Poses at sub-step spacing from the start to node ``nid`` (plus a shot), scored
        by the path evaluator."""
        from .reference.physics import step_pose

        ev, search = self.evaluator, self.search
        D = search.nodes.data
        ids = search.chain(nid)
        ox, oy = self.terrain.origin_m
        poses = [start.copy()]
        gears = [0.0]
        steers = [0.0]
        L = self.vehicle.wheelbase_m
        for a, b in zip(ids[:-1], ids[1:]):
            x, y, yaw = D[a, 0] + ox, D[a, 1] + oy, D[a, 2]
            k = int(D[b, C_PRIM])
            d, delta = float(search.prim_gear[k]), float(search.prim_steer[k])
            for s in range(ev.n_sub):
                x, y, yaw = step_pose(x, y, yaw, d, delta, ev.step_m, L)
                poses.append(np.array([x, y, yaw]))
                gears.append(d)
                steers.append(delta)
            poses[-1] = np.array([D[b, 0] + ox, D[b, 1] + oy, D[b, 2]])  # the searched end pose
        if rs_part is not None:
            p, g, s = rs_part
            poses.extend(p[1:])
            gears.extend(g[1:])
            steers.extend(s[1:])
        if len(gears) > 1:
            gears[0] = gears[1]
        return ev.evaluate_path(np.array(poses), np.array(gears), np.array(steers))


class _ShotMaker:
    """The analytic Reeds-Shepp expansion (MODEL.md section 5): candidate words sampled
    at the sub-step spacing, validated and costed by the same evaluator and eight costs
    (gear shifts and steering included), with length and cost guards."""

    MAX_CANDIDATES = 12

    def __init__(self, planner: Planner, goal, w, stats: SearchStats):
        self.p, self.goal, self.w, self.stats = planner, goal, w, stats
        v = planner.vehicle
        self.R = v.min_turning_radius_m
        self.steer = v.max_steer_rad

    def __call__(self, nid):
        from .analytic import reeds_shepp_paths

        t0 = time.perf_counter()
        try:
            p, opt, st = self.p, self.p.options, self.stats
            D = p.search.nodes.data
            ox, oy = p.terrain.origin_m
            start = np.array([D[nid, 0] + ox, D[nid, 1] + oy, D[nid, 2]])
            gear0, steer0 = float(D[nid, C_GEAR]), float(D[nid, C_STEER])
            st.shots_tried += 1
            straight = math.hypot(start[0] - self.goal[0], start[1] - self.goal[1])
            max_len = opt.shot_max_length_factor * straight + math.pi * self.R
            ev = p.evaluator
            cands = reeds_shepp_paths(start, self.goal, self.R, max_length_m=max_len,
                                      max_count=self.MAX_CANDIDATES)[: self.MAX_CANDIDATES]
            # candidates in growing groups, each group in one launch; a candidate's first
            # point (the node) is only the reference of its second point
            lo = 0
            for size in (1, 3, self.MAX_CANDIDATES - 4):
                group = []
                for cand in cands[lo:lo + size]:
                    poses, gear, sign = cand.sample(ev.step_m)
                    g = np.concatenate([[gear0 if gear0 != 0 else gear[0]], gear[1:]]).astype(float)
                    s = np.concatenate([[steer0], sign[1:] * self.steer])
                    group.append((poses, g, s))
                lo += size
                if not group:
                    break
                st.shot_candidates += len(group)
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
                        if cost / length / self.w[I_L] <= opt.shot_max_unit_cost:
                            return poses, g, s, cost
                    i0 = i1
            return None
        finally:
            self.stats.time_shot_s += time.perf_counter() - t0
