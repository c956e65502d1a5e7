"""Reachability floods: decide infeasible queries by exhausting, instead of letting the
A* search burn its budget.

A flood is a breadth-first sweep of the bins reachable from its seeds, in the search's
own motions, bins and checks, with no cost, heuristic or goal: a bin is entered once
(its first pose represents it), and the flood *runs dry* when no valid primitive from
any entered pose reaches a bin not yet entered.  Two sides:

* the **goal side** sweeps in reverse time from the goal zone's valid poses.  A forward
  primitive (gear g, steer delta) from pose q' ends at pose q; the kernel's reverse-time
  mode (``PI_DIR = 1``; NumPy twin ``reference.physics.step_pose_back``) integrates from q with gear -g, heading
  first, and lands exactly on q' through the same sub-step poses in reverse order, so it
  checks exactly the poses the forward primitive would.  The primitive table holds every
  steering angle in both gears, so the reverse-time children of q are all the poses from
  which one primitive reaches q: the flood sweeps the states from which the goal zone can
  be reached;
* the **start side** sweeps forward from the start (the A* itself does too, but one
  node at a time in order of f; the flood takes hundreds per launch).

When a side runs dry without meeting the other end, no chain of primitives joins start
and goal: the query ends ``NO_VALID_PATH`` naming the enclosed side and what enclosed it
(the flood's dominant rejections).  This is a verdict of the same kind as the A*'s own
exhaustion, drawn from the vehicle model's checks of every pose, never from sampled soft
walls.  Two boundaries, where the A* could still join the ends though a flood ran dry
(:meth:`Floods.meets`): it may end on an analytic
Reeds-Shepp shot, a curve that is not a chain of primitives, so no enclosure is claimed
while it holds a valid shot or while the start side's states come within the shot
distance of the goal; and a bin's representative pose differs between the floods and
the A*, so the goal side claims none while it shares a bin with the A*'s nodes.

Floods share the A*'s kernel launches: the search's :class:`Floods` appends
``per_launch`` parents of each running flood to every batch (:class:`FloodSpec`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..model.geometry import wrap_angle
from ..model.primitives import ClosedFormEnds
from ..kernels import layout as lay
from .closed_set import BinGrid


@dataclass(frozen=True)
class FloodSpec:
    """A flood to step beside a search: ``make()`` builds it once the search has made
    ``after`` expansions; it then adds up to ``per_launch`` parents to every launch."""

    make: Callable[[], "ReachabilityFlood"]
    after: int
    per_launch: int


class ReachabilityFlood:
    """The bins reachable from ``seeds`` (map-local (n, 3) poses, valid), forward or in
    reverse time, binned by a :class:`BinGrid` around ``goal_local``.

    Drive it like the search: ``p = f.next_parents(m)`` (None once it has run dry or hit
    ``max_states``), score ``p`` with ``evaluate_packed``, ``f.add_children(out)``.
    ``outcome``: None while running, ``"exhausted"`` (ran dry), ``"capped"``
    (``max_states`` entered without running dry: no verdict), ``"stopped"``."""

    def __init__(self, evaluator, options, seeds, goal_local, reverse: bool, side: str,
                 max_states: Optional[int] = None):
        self.side, self.reverse = side, bool(reverse)
        self.grid = BinGrid(evaluator.terrain, options, goal_local, step_m=evaluator.step_m)
        self.max_states = max_states
        self.expansions = 0
        self.rejected = np.zeros(lay.N_REASONS, dtype=np.int64)
        self.outcome: Optional[str] = None
        self.skipped = 0  # parents whose children were all surely in entered bins
        pr = evaluator.primitives
        self._gear = pr.gear.astype(np.float64)[None, :]
        self._steer = pr.steer_rad.astype(np.float64)[None, :]
        self._ds, self._n_sub = float(evaluator.step_m), int(evaluator.n_sub)
        self._L = float(evaluator.vehicle.wheelbase_m)
        # a primitive's end pose from a parent, in closed form (forward or reverse time)
        self._end_poses = ClosedFormEnds(pr.steer_rad, pr.gear, self._ds, self._n_sub, self._L, self.reverse)
        x0, x1, y0, y1 = evaluator.terrain.extent_m
        self._w_m, self._h_m = x1 - x0, y1 - y0
        self._poses = np.zeros((1024, 3))
        self.n = 0  # states entered
        self._head = 0  # next state to expand
        self._buf = np.zeros((0, lay.PARENT_IN), dtype=np.float32)
        self._enter(np.asarray(seeds, dtype=np.float64).reshape(-1, 3))

    def _enter(self, poses):
        """Enter the poses whose bins are new (the first pose of a bin represents it)."""
        if poses.shape[0] == 0:
            return
        bins = self.grid.bins
        s = self.grid.slots(poses[:, 0], poses[:, 1], poses[:, 2])
        new = bins.closed[s] != bins.gen
        if not new.any():
            return
        s, poses = s[new], poses[new]
        _, first = np.unique(s, return_index=True)
        first.sort()
        s, poses = s[first], poses[first]
        bins.closed[s] = bins.gen
        k = poses.shape[0]
        if self.n + k > self._poses.shape[0]:
            grown = np.zeros((max(2 * self._poses.shape[0], self.n + k), 3))
            grown[:self.n] = self._poses[:self.n]
            self._poses = grown
        self._poses[self.n:self.n + k] = poses
        self.n += k

    def states(self) -> np.ndarray:
        """(n, 3) the poses of the states entered so far (one per bin, map-local)."""
        return self._poses[:self.n]

    def next_parents(self, m: int) -> Optional[np.ndarray]:
        """Up to ``m`` parents (rows of the kernel's parent layout, a reused buffer) or
        None when the flood has ended (:attr:`outcome`)."""
        if self.outcome is not None:
            return None
        if self._head >= self.n:
            self.outcome = "exhausted"
            return None
        if self.max_states is not None and self.n > self.max_states:
            self.outcome = "capped"
            return None
        keep, kept = [], 0
        while self._head < self.n and kept < m:
            need = m - kept
            cand = self._poses[self._head:min(self.n, self._head + max(need, 64))]
            # children that land, surely, in entered bins add nothing: the kernel skips
            # them, and a parent with none left is not launched (for a few parents a
            # launch the prediction costs more than it saves)
            entered = (self._children_entered(cand) if m >= self.PREDICT_FROM
                       else np.zeros((cand.shape[0], self._gear.size), dtype=bool))
            idx = np.flatnonzero(~entered.all(axis=1))[:need]
            used = int(idx[-1]) + 1 if idx.size == need else cand.shape[0]
            self._head += used
            self.expansions += used
            self.skipped += used - idx.size
            if idx.size:
                keep.append((cand[idx], entered[idx]))
                kept += idx.size
        if not keep:
            self.outcome = "exhausted"
            return None
        todo = np.concatenate([a for a, _ in keep])
        mask = np.concatenate([b for _, b in keep])
        k = todo.shape[0]
        if self._buf.shape[0] < k:
            self._buf = np.zeros((max(k, 2 * self._buf.shape[0]), lay.PARENT_IN), dtype=np.float32)
        buf = self._buf[:k]
        buf[:] = 0.0
        buf[:, 0:3] = todo
        buf[:, lay.PI_DIR] = 1.0 if self.reverse else 0.0
        if mask.shape[1] <= lay.MAX_SKIP_PRIMITIVES:
            buf[:, lay.PI_SKIP] = mask.astype(np.int64) @ (1 << np.arange(mask.shape[1], dtype=np.int64))
        return buf

    #: Parents per launch from which children are predicted and masked.
    PREDICT_FROM = 32
    #: How far (m, rad) a predicted child must lie from its bin's edges to be trusted:
    #: well above the float32 kernel's end-pose error (2e-4 m, 1e-4 rad, tests).
    BIN_MARGIN = 2e-3

    def _children_entered(self, parents: np.ndarray) -> np.ndarray:
        """(k, P) True where the primitive's end pose from the parent, integrated here in
        float64 exactly as the kernel does, lies in an entered bin and clear of the bin's
        edges (or off the map), so that the kernel's child could add nothing."""
        g = self.grid
        P = self._gear.size
        x, y, yaw = self._end_poses(parents)
        off = (x < 0) | (y < 0) | (x >= self._w_m) | (y >= self._h_m)
        clear = g.sure(x, y, yaw, self.BIN_MARGIN)  # (the zone's finer bins: always ask)
        ok = off.copy()
        inside = clear & ~off
        if inside.any():
            sl = g.slots(x[inside], y[inside], yaw[inside])
            ok[inside] = g.bins.closed[sl] == g.bins.gen
        return ok.reshape(-1, P)

    def add_children(self, out: np.ndarray) -> None:
        """Consume the scores (k, P, PRIM_OUT) of the parents handed out last."""
        flat = out.reshape(-1, lay.PRIM_OUT)
        reason = flat[:, lay.PO_REASON].astype(np.int64)
        self.rejected += np.bincount(reason[reason >= 0], minlength=lay.N_REASONS)
        ok = np.flatnonzero(reason == lay.R_OK)
        if ok.size:
            self._enter(flat[ok, 0:3].astype(np.float64))

    def rejections(self) -> dict:
        return {lay.REASON_NAMES[i]: int(c) for i, c in enumerate(self.rejected) if i and c}

    def record(self, stats) -> None:
        """Write this flood's expansions and outcome into a SearchStats."""
        if self.outcome is None:
            self.outcome = "stopped"
        setattr(stats, f"{self.side}_side_expansions", self.expansions)
        setattr(stats, f"{self.side}_side_outcome", self.outcome)
        if self.outcome == "exhausted":
            stats.enclosure_rejected = self.rejections()

    def run(self, evaluator, per_launch: int = 256) -> str:
        """Sweep to the end alone; returns the outcome."""
        while True:
            p = self.next_parents(per_launch)
            if p is None:
                return self.outcome
            self.add_children(evaluator.evaluate_packed(p))


class Floods:
    """The floods stepped beside one search (its ``problem.floods`` specs): started when
    due, their parents appended to the search's launches, their scores consumed."""

    def __init__(self, specs):
        self.specs = list(specs)  # not started yet
        self.running: list = []  # (flood, parents per launch)
        self.rows: list = []  # (flood, rows) of the pending launch
        #: the most rows they add to a launch
        self.per_launch = sum(f.per_launch for f in self.specs)

    @property
    def active(self) -> bool:
        return bool(self.specs or self.running)

    def step(self, search, buf: np.ndarray, a: int):
        """Start the floods that are due, append their parents to ``buf`` from row
        ``a``; the outcome when one has run dry (a proof), else None.  Returns (the
        outcome or None, the rows after theirs)."""
        st = search.stats
        for spec in list(self.specs):
            if st.expansions >= spec.after:
                self.specs.remove(spec)
                self.running.append((spec.make(), spec.per_launch))
        self.rows = []
        # the side that has entered fewer states is the likelier to be enclosed (an
        # enclosed side stops growing): it gets its full share, the others a quarter
        order = sorted(self.running, key=lambda e: e[0].n)
        for rank, (fl, per) in enumerate(order):
            rp = fl.next_parents(per if rank == 0 else max(1, per // 4))
            if rp is None:
                if fl.outcome == "exhausted" and search.best_shot is None and not self.meets(search, fl):
                    # every state on that side is closed and the other end is not among
                    # them: no chain of primitives joins start and goal
                    return f"{fl.side}_enclosed", a
                fl.record(st)
                self.running.remove((fl, per))  # it ended without a proof
                continue
            m = rp.shape[0]
            buf[a:a + m] = rp
            self.rows.append((fl, m))
            a += m
        return None, a

    def add_children(self, out: np.ndarray, a: int) -> None:
        """The floods' share of the launch's scores, from row ``a``."""
        for fl, m in self.rows:
            fl.add_children(out[a:a + m])
            a += m
        self.rows = []

    def stop(self, stats) -> None:
        """Record every running flood's outcome; none runs after this."""
        for fl, _ in self.running:
            fl.record(stats)
        self.specs, self.running, self.rows = [], [], []

    @staticmethod
    def meets(search, fl) -> bool:
        """Whether a flood that ran dry may still be joined to the other end, so that its
        verdict would not be a proof for ``search``:

        * goal side: it shares a bin with the search's nodes.  The flood's poses (the
          first of each bin, entered in reverse time) are not the search's, so its set
          can miss the start's bin while the search, from the exact start pose, gets
          into a bin the flood entered (a pit that nothing enters never meets it);
        * start side: one of its states lies within the shot distance of the goal, from
          where the search may still end on an analytic shot, a curve that no chain of
          primitives follows (a pocket that far from the goal cannot be left by one)."""
        if fl.side == "goal":
            n = search.nodes.n
            if n == 0:
                return False
            # the evaluated nodes, not the lazy search's proxies' predictions
            D = search.nodes.data[search.expander.evaluated()]
            s = fl.grid.slots(D[:, 0], D[:, 1], D[:, 2])
            return bool(np.any(fl.grid.bins.closed[s] == fl.grid.bins.gen))
        P = fl.states()
        gx, gy = float(search.problem.goal_local[0]), float(search.problem.goal_local[1])
        reach = search.opt.shot_distance_m + search.opt.goal_tolerance_m
        return bool(np.any(np.hypot(P[:, 0] - gx, P[:, 1] - gy) <= reach))


def goal_zone_poses(goal_local, options, bin_m: float) -> np.ndarray:
    """(n, 3) map-local poses within the goal tolerance: positions on the goal zone's bin
    grid (``min(bin_m, tolerance / 2)`` apart) within ``goal_tolerance_m`` of the goal,
    headings a zone heading bin apart within ``goal_tolerance_rad``; the goal first."""
    gx, gy, gyaw = (float(v) for v in goal_local)
    tol, tol_rad = options.goal_tolerance_m, options.goal_tolerance_rad
    zb = min(bin_m, 0.5 * tol)
    n = int(math.floor(tol / zb + 1e-9))
    k = np.arange(-n, n + 1) * zb
    X, Y = np.meshgrid(k, k)
    inside = np.hypot(X, Y) <= tol + 1e-9
    dx, dy = X[inside], Y[inside]
    z_nyaw = max(options.heading_bins, int(math.ceil(2 * math.pi / tol_rad)))
    step = 2 * math.pi / z_nyaw
    m = int(math.floor(tol_rad / step + 1e-9))
    dyaw = np.arange(-m, m + 1) * step
    P = np.stack(np.broadcast_arrays(gx + dx[:, None], gy + dy[:, None], gyaw + dyaw[None, :]), -1).reshape(-1, 3)
    order = np.argsort(np.abs(P[:, 0] - gx) + np.abs(P[:, 1] - gy) + np.abs(P[:, 2] - gyaw), kind="stable")
    P = P[order]
    P[:, 2] = wrap_angle(P[:, 2])
    return P


def goal_side_flood(evaluator, options, goal_local, max_states: Optional[int] = None) -> ReachabilityFlood:
    """The reverse-time flood of a goal's zone (its valid poses as seeds; the goal itself,
    checked by the planner, always)."""
    bin_m = options.bin_size_m or evaluator.step_m
    P = goal_zone_poses(goal_local, options, bin_m)
    ox, oy = evaluator.terrain.origin_m
    ok = evaluator.evaluate_path(P + np.array([ox, oy, 0.0])).reason == lay.R_OK
    ok[0] = True
    return ReachabilityFlood(evaluator, options, P[ok], goal_local, reverse=True, side="goal",
                             max_states=max_states)


def start_side_flood(evaluator, options, start_local, goal_local,
                     max_states: Optional[int] = None) -> ReachabilityFlood:
    """The forward flood from a start pose (binned like the query's A*, around its goal)."""
    return ReachabilityFlood(evaluator, options, np.asarray(start_local, dtype=np.float64)[None, :],
                             goal_local, reverse=False, side="start", max_states=max_states)


#: States within which :func:`enclosed` must run dry to call a pose enclosed.
ENCLOSED_STATES = 512


def enclosed(evaluator, options, pose_local, side: str, max_states: int = ENCLOSED_STATES) -> bool:
    """Whether a start pose's reachable states (``side="start"``), or the states from
    which a goal pose's zone can be reached (``side="goal"``), run dry within
    ``max_states``: a pose in a pocket whose query can only end ``NO_VALID_PATH``
    (``make_queries`` writes no such query).  False means "not enclosed within this
    many states"."""
    if side not in ("start", "goal"):
        raise ValueError(f"side must be 'start' or 'goal', got {side!r}")
    opt = dataclasses.replace(options, cancel=None)
    pose_local = np.asarray(pose_local, dtype=np.float64)
    fl = (goal_side_flood(evaluator, opt, pose_local, max_states) if side == "goal"
          else start_side_flood(evaluator, opt, pose_local, pose_local, max_states))
    return fl.run(evaluator, per_launch=128) == "exhausted"
