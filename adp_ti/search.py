"""Hybrid A* over (x, y, yaw): the Python priority-queue driver (paper Algorithm 1).

The driver never touches Taichi: it hands batches of parent states to an evaluator's
``evaluate_packed`` (Taichi or NumPy) and keeps the open and closed sets itself:

* open set: a binary heap of (f = g + eps h, node id);
* closed set and best-g per bin (ix, iy, iyaw) in flat arrays stamped with a query
  generation, so nothing is cleared between queries and no dict churns per node;
* the K best open nodes are expanded with one kernel launch (K = 1 is exact A*).

One iteration, after the textbook loop:
  1) pop the K best open nodes whose bins are not closed and that are still the best
     of their bin; 2) close their bins; 3) goal test; 4) try the analytic Reeds-Shepp
     shot for nodes near the goal; 5) evaluate all primitives of the K nodes in one
     launch; 6) push every valid child that improves its bin.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .costs import N_COSTS
from .errors import ConfigError
from .kernels import layout as lay

TWO_PI = 2.0 * math.pi


@dataclass
class SearchOptions:
    """Options of the search (validated; units in the names).

    Attributes:
        heading_bins: heading bins of the closed set (72 = 5 degrees).
        epsilon: heuristic inflation; 1 = admissible (optimal up to the discretisation),
            larger = faster and at most epsilon times costlier.
        nodes_per_launch: K, open nodes expanded per kernel launch (1 = exact A*).
        shot_distance_m: try the analytic Reeds-Shepp shot from nodes closer than this.
        shot_interval: try it on every n-th launch that pops a node in range, from the
            best such node (1 = every launch); the wait doubles after each failed shot, up
            to 16 x shot_interval.
        shot_max_length_factor: reject shots longer than this times the straight distance
            plus a half turn at the minimum radius.
        shot_max_unit_cost: reject shots whose mean weighted cost per metre / w_l exceeds it.
        goal_tolerance_m, goal_tolerance_rad: a node within both reaches the goal.
        max_expansions, max_time_s: budgets; exceeding either gives PlannerTimedOut.
        cancel: a callable polled every iteration; returning True cancels the search.
        bin_size_m: xy size of a closed-set bin (None = the terrain resolution).
    """

    heading_bins: int = 72
    epsilon: float = 3.0
    nodes_per_launch: int = 16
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

    def __post_init__(self):
        def need(cond, msg):
            if not cond:
                raise ConfigError(msg)

        need(isinstance(self.heading_bins, int) and 4 <= self.heading_bins <= 720,
             f"heading_bins must be an integer in 4..720, got {self.heading_bins!r}")
        need(_finite(self.epsilon) and self.epsilon >= 1.0, f"epsilon must be >= 1, got {self.epsilon!r}")
        need(isinstance(self.nodes_per_launch, int) and 1 <= self.nodes_per_launch <= 4096,
             f"nodes_per_launch must be an integer in 1..4096, got {self.nodes_per_launch!r}")
        need(_finite(self.shot_distance_m) and self.shot_distance_m >= 0,
             f"shot_distance_m must be >= 0, got {self.shot_distance_m!r}")
        need(isinstance(self.shot_interval, int) and self.shot_interval >= 1,
             f"shot_interval must be a positive integer, got {self.shot_interval!r}")
        need(_finite(self.shot_max_length_factor) and self.shot_max_length_factor >= 1,
             "shot_max_length_factor must be >= 1")
        need(_finite(self.shot_max_unit_cost) and self.shot_max_unit_cost > 0,
             "shot_max_unit_cost must be > 0")
        need(_finite(self.goal_tolerance_m) and self.goal_tolerance_m > 0,
             f"goal_tolerance_m must be > 0, got {self.goal_tolerance_m!r}")
        need(_finite(self.goal_tolerance_rad) and 0 < self.goal_tolerance_rad <= math.pi,
             f"goal_tolerance_rad must be in (0, pi], got {self.goal_tolerance_rad!r}")
        need(isinstance(self.max_expansions, int) and self.max_expansions >= 1,
             f"max_expansions must be a positive integer, got {self.max_expansions!r}")
        need(_finite(self.max_time_s) and self.max_time_s > 0, f"max_time_s must be > 0, got {self.max_time_s!r}")
        need(self.cancel is None or callable(self.cancel), "cancel must be a callable or None")
        need(self.bin_size_m is None or (_finite(self.bin_size_m) and self.bin_size_m > 0),
             "bin_size_m must be > 0")


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass
class SearchStats:
    expansions: int = 0
    primitive_evaluations: int = 0
    kernel_launches: int = 0
    nodes_created: int = 0
    shots_tried: int = 0
    shot_candidates: int = 0
    time_heuristic_s: float = 0.0
    time_search_s: float = 0.0
    time_shot_s: float = 0.0
    time_kernel_s: float = 0.0
    rejected: dict = field(default_factory=dict)
    recheck_failures: int = 0

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["rejected"] = dict(self.rejected)
        total = self.time_heuristic_s + self.time_search_s
        d["time_total_s"] = total
        d["expansions_per_s"] = self.expansions / self.time_search_s if self.time_search_s > 0 else 0.0
        return d


class NodeStore:
    """Growable struct-of-arrays for search nodes (one row per node)."""

    # the first seven columns are the kernel's parent layout (x, y, yaw, gear, steer,
    # pitch, roll), so a batch of parents is one gather
    COLS = ("x", "y", "yaw", "gear", "steer", "pitch", "roll", "g", "parent", "prim", "bin")

    def __init__(self, capacity=4096):
        self.data = np.zeros((capacity, len(self.COLS)), dtype=np.float64)
        self.n = 0

    def reset(self):
        self.n = 0

    def add(self, rows: np.ndarray) -> np.ndarray:
        k = rows.shape[0]
        if self.n + k > self.data.shape[0]:
            new = np.zeros((max(2 * self.data.shape[0], self.n + k), self.data.shape[1]))
            new[: self.n] = self.data[: self.n]
            self.data = new
        ids = np.arange(self.n, self.n + k)
        self.data[self.n:self.n + k] = rows
        self.n += k
        return ids


C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_G, C_PARENT, C_PRIM, C_BIN = range(11)
assert (C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL) == (
    lay.PI_X, lay.PI_Y, lay.PI_YAW, lay.PI_GEAR, lay.PI_STEER, lay.PI_PITCH, lay.PI_ROLL)


class BinTable:
    """Per-bin closed flag, best g and best node, stamped by query generation."""

    MAX_BINS = 60_000_000

    def __init__(self, n_bins: int):
        if n_bins > self.MAX_BINS:
            raise ConfigError(
                f"the closed set would need {n_bins:,} bins (> {self.MAX_BINS:,}); use a coarser "
                "bin_size_m or fewer heading_bins for a map this large")
        self.closed = np.zeros(n_bins, dtype=np.int32)
        self.open_gen = np.zeros(n_bins, dtype=np.int32)
        self.best_g = np.zeros(n_bins, dtype=np.float64)
        self.best_node = np.zeros(n_bins, dtype=np.int64)
        self.gen = 0

    def new_query(self):
        self.gen += 1


class HybridAStar:
    """The search over one evaluator.  Reused across queries (no per-query clearing)."""

    def __init__(self, evaluator, options: SearchOptions):
        self.ev = evaluator
        self.opt = options
        t = evaluator.terrain
        self.res_xy = options.bin_size_m or t.resolution_m
        x0, x1, y0, y1 = t.extent_m
        self.nx = int(math.ceil((x1 - x0) / self.res_xy))
        self.ny = int(math.ceil((y1 - y0) / self.res_xy))
        self.nyaw = options.heading_bins
        self.inv_xy = 1.0 / self.res_xy
        self.yaw_scale = self.nyaw / TWO_PI
        self.bins = BinTable(self.nx * self.ny * self.nyaw)
        self.nodes = NodeStore()
        self.prim_steer = evaluator.primitives.steer_rad.astype(np.float64)
        self.prim_gear = evaluator.primitives.gear.astype(np.float64)

    def bin_of(self, xl, yl, yaw):
        """Bins of map-local poses (vectorised; poses on the map)."""
        ix = np.minimum((np.asarray(xl) * self.inv_xy).astype(np.int64), self.nx - 1)
        iy = np.minimum((np.asarray(yl) * self.inv_xy).astype(np.int64), self.ny - 1)
        iyaw = ((np.asarray(yaw) + math.pi) * self.yaw_scale).astype(np.int64) % self.nyaw
        return (np.maximum(iy, 0) * self.nx + np.maximum(ix, 0)) * self.nyaw + iyaw

    def run(self, start_local, start_state, goal_local, heuristic, weights, shot_fn, stats: SearchStats,
            deadline: float):
        """Search from ``start_local`` (x, y, yaw map-local) to ``goal_local``.

        ``heuristic(xl, yl, yaw) -> (n,)``: cost-to-go lower bounds (map-local poses).
        ``shot_fn(node_id) -> (poses, gear, steer, cost) or None`` tries the analytic
        expansion; a shot's end enters the open set with f = g + cost.
        Returns ("goal", node_id) | ("shot", (node_id, shot)) | ("exhausted", best_id) |
        ("timeout", best_id) | ("cancelled", best_id)."""
        opt, ev, bins, nodes = self.opt, self.ev, self.bins, self.nodes
        bins.new_query()
        gen = bins.gen
        nodes.reset()
        w = np.asarray(weights, dtype=np.float64)
        eps = opt.epsilon
        gx, gy, gyaw = goal_local
        tol2 = opt.goal_tolerance_m ** 2
        pitch0, roll0 = start_state
        row = np.zeros((1, len(NodeStore.COLS)))
        row[0, [C_X, C_Y, C_YAW]] = start_local
        row[0, C_G] = 0.0
        row[0, C_GEAR] = 0.0
        row[0, C_PITCH], row[0, C_ROLL] = pitch0, roll0
        row[0, C_PARENT], row[0, C_PRIM] = -1, -1
        b0 = int(self.bin_of(start_local[0], start_local[1], start_local[2]))
        row[0, C_BIN] = b0
        sid = int(nodes.add(row)[0])
        h0 = float(heuristic(np.array([start_local[0]]), np.array([start_local[1]]),
                             np.array([start_local[2]]))[0])
        bins.open_gen[b0] = gen
        bins.best_g[b0] = 0.0
        bins.best_node[b0] = sid
        heap = [(eps * h0, sid, b0)]  # (f, node id: unique, creation order, bin)
        best_id, best_h = sid, h0
        shot_d2 = opt.shot_distance_m ** 2
        near_launches = 0
        wait = opt.shot_interval
        next_shot = 1
        best_shot = None  # (node id, (poses, gear, steer), total cost)
        P = ev.n_primitives
        K = opt.nodes_per_launch
        parents = np.zeros((K, lay.PARENT_IN), dtype=np.float32)
        rejected = np.zeros(lay.N_REASONS, dtype=np.int64)
        t_kernel = 0.0
        try:
            while heap:
                # budgets
                if stats.expansions >= opt.max_expansions or time.perf_counter() > deadline:
                    return "timeout", best_id
                if opt.cancel is not None and opt.cancel():
                    return "cancelled", best_id
                # 1) pop the K best live nodes, 2) close their bins
                batch = []
                closed, best_node = bins.closed, bins.best_node
                while heap and len(batch) < K:
                    _, nid, b = heapq.heappop(heap)
                    if nid < 0:  # the goal reached by the best analytic shot so far
                        if not batch:
                            return "shot", (best_shot[0], best_shot[1])
                        heapq.heappush(heap, (best_shot[2], -1, -1))  # after this batch
                        break
                    if closed[b] == gen or best_node[b] != nid:
                        continue  # a stale entry: closed, or superseded in its bin
                    closed[b] = gen
                    batch.append(nid)
                if not batch:  # the open set ran dry
                    break
                stats.expansions += len(batch)
                D = nodes.data
                shot_tried = False
                ids = np.asarray(batch)
                bx = D[ids, 0:3].tolist()
                for k, nid in enumerate(batch):  # best f first
                    # 3) goal test
                    x_, y_, yaw_ = bx[k]
                    dx, dy = x_ - gx, y_ - gy
                    d2 = dx * dx + dy * dy
                    if d2 <= tol2 and abs((yaw_ - gyaw + math.pi) % TWO_PI - math.pi) <= opt.goal_tolerance_rad:
                        return "goal", nid
                    # 4) analytic shot, at most one per launch, from the best node in range.
                    #    A valid shot enters the open set as a goal entry (f = g + shot
                    #    cost): the search ends on it only when no open node promises less.
                    #    After a shot that fails or does not improve, the wait (in launches
                    #    with a node in range) doubles, up to 16 x shot_interval.
                    if d2 <= shot_d2 and not shot_tried:
                        shot_tried = True
                        near_launches += 1
                        if near_launches >= next_shot and (
                                best_shot is None or D[nid, C_G] < best_shot[2]):
                            shot = shot_fn(nid)
                            improved = False
                            if shot is not None:
                                total = D[nid, C_G] + shot[3]
                                if best_shot is None or total < best_shot[2]:
                                    best_shot = (nid, shot[:3], total)
                                    heapq.heappush(heap, (total, -1, -1))
                                    improved = True
                            # back off after a shot that fails or does not improve
                            wait = opt.shot_interval if improved else min(2 * wait, 16 * opt.shot_interval)
                            next_shot = near_launches + wait
                # 5) one launch for all primitives of the batch
                nb = len(batch)
                parents[:nb] = D[ids, 0:lay.PARENT_IN]
                tk = time.perf_counter()
                out = ev.evaluate_packed(parents[:nb])
                t_kernel += time.perf_counter() - tk
                stats.kernel_launches += 1
                stats.primitive_evaluations += nb * P
                reason = out[..., lay.PO_REASON].astype(np.int64).ravel()
                rejected += np.bincount(reason, minlength=lay.N_REASONS)
                valid = reason == lay.R_OK
                if not valid.any():
                    continue
                vi = np.flatnonzero(valid)
                flat = out.reshape(nb * P, lay.PRIM_OUT)[vi].astype(np.float64)
                par = ids[vi // P]
                prim = vi % P
                g = D[par, C_G] + flat[:, lay.PO_TERMS:lay.PO_TERMS + N_COSTS] @ w
                cb = self.bin_of(flat[:, 0], flat[:, 1], flat[:, 2])
                # 6) keep children that improve an open (not closed) bin
                keep = bins.closed[cb] != gen
                stale = bins.open_gen[cb] != gen
                keep &= stale | (g < bins.best_g[cb] - 1e-9)
                if not keep.any():
                    continue
                # costliest first: when children of this batch share a bin, the scatter
                # below leaves the cheapest as the bin's best and the others go stale
                sel = np.flatnonzero(keep)
                sel = sel[np.argsort(-g[sel], kind="stable")]
                flat, par, prim, g, cb = flat[sel], par[sel], prim[sel], g[sel], cb[sel]
                h = heuristic(flat[:, 0], flat[:, 1], flat[:, 2])
                finite = np.isfinite(h)
                if not finite.all():
                    flat, par, prim, g, cb, h = (a[finite] for a in (flat, par, prim, g, cb, h))
                    if flat.shape[0] == 0:
                        continue
                rows = np.empty((flat.shape[0], len(NodeStore.COLS)))
                rows[:, C_X:C_YAW + 1] = flat[:, 0:3]
                rows[:, C_GEAR] = self.prim_gear[prim]
                rows[:, C_STEER] = self.prim_steer[prim]
                rows[:, C_PITCH:C_ROLL + 1] = flat[:, lay.PO_PITCH:lay.PO_ROLL + 1]
                rows[:, C_G] = g
                rows[:, C_PARENT] = par
                rows[:, C_PRIM] = prim
                rows[:, C_BIN] = cb
                new_ids = nodes.add(rows)
                stats.nodes_created += new_ids.size
                bins.open_gen[cb] = gen
                bins.best_g[cb] = g
                bins.best_node[cb] = new_ids
                f = g + eps * h
                hmin = int(np.argmin(h))
                if h[hmin] < best_h:
                    best_h, best_id = float(h[hmin]), int(new_ids[hmin])
                push = heapq.heappush
                for entry in zip(f.tolist(), new_ids.tolist(), cb.tolist()):
                    push(heap, entry)
            if best_shot is not None:
                return "shot", (best_shot[0], best_shot[1])
            return "exhausted", best_id
        finally:
            stats.time_kernel_s += t_kernel
            for i in range(1, lay.N_REASONS):
                if rejected[i]:
                    name = lay.REASON_NAMES[i]
                    stats.rejected[name] = stats.rejected.get(name, 0) + int(rejected[i])

    def chain(self, nid: int) -> list[int]:
        """Node ids from the start to ``nid``."""
        out = []
        D = self.nodes.data
        while nid >= 0:
            out.append(nid)
            nid = int(D[nid, C_PARENT])
        return out[::-1]
