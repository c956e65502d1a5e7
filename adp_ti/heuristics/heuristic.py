"""One query's heuristic: max(Reeds-Shepp, cost map) plus the cornering bound; the
parameters a heuristic hands the fused child kernel; the table of heuristics by name.

A heuristic is ``h(xl, yl, yaw) -> (n,)`` over map-local rear-axle poses.  The search's
fused child scoring (``kernels/children.py``) computes h inside the kernel from the
heuristic's own :meth:`Heuristic.kernel_params`; a heuristic without it (or whose form
the kernel does not compute) is scored by the NumPy code, and the search's stats say so
(``children``, ``children_note``).  :data:`HEURISTICS` maps a name to a maker
``make(builder, start, goal, weights) -> heuristic``: ``Planner(heuristic=name)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kernels import layout as lay
from ..model.costs import I_L, I_S
from ..model.geometry import wrap_angle
from ..model.vehicle import Vehicle
from ..registry import Registry
from .cost_map import HolonomicCostMap
from .rs_table import FAR_BINS, ReedsSheppTable


@dataclass(frozen=True)
class KernelParams:
    """What the fused child kernel reads of a heuristic (``func_h`` of
    ``kernels/children.py``).

    Attributes:
        slots: values of the kernel's parameter vector by layout index (``H_*`` of
            ``kernels/layout.py``).
        rs: the Reeds-Shepp square and far tables, one flat float32 array.
        hmap: float64 blocks: the far table's shells, the coarse cost map, and the
            lattice's cost-to-go when ``slots[H_LAT]`` is 1 (offsets ``H_COFF``,
            ``H_LOFF``).
        hard: (H, W) uint8 hard walls of the cost map's fine cells.
    """

    slots: dict
    rs: np.ndarray
    hmap: np.ndarray
    hard: np.ndarray


class Heuristic:
    """h of one query: ``h(xl, yl, yaw) -> (n,)`` for map-local rear-axle poses,
    max(h_rs, h_hol) in cost units (the module docstring).

    The cost map covers a window of the map around start and goal
    (:class:`HeuristicBuilder`).  Inside it, h_hol is the window's Dijkstra value capped
    by ``leave_rate * (S - |c - s|)``: a path from a vehicle centre ``c`` that leaves the
    window (which contains the ellipse |p - s| + |p - g| <= S around the start's and the
    goal's centres) is at least that long, so the cap keeps the window's value a lower
    bound.  Outside the window h_hol is the straight-line bound ``leave_rate * |c - g|``.

    Attributes:
        cost_map: the :class:`HolonomicCostMap` (h_hol).
        separated: True when hard walls separate the start's region from the goal's.
        soft_cut: True when soft walls do (terrain the vehicle model rejects at every
            sampled heading; not a proof, so the search still runs).
    """

    #: Calls with at most this many poses read the coarse cost map directly until a
    #: larger call has expanded it to the terrain's cells, which a search whose children a kernel scores may never need.
    FEW_POSES = 64

    def __init__(self, cost_map: HolonomicCostMap, rs: ReedsSheppTable, weights, goal,
                 vehicle: Vehicle, slack_m: float, separated: bool = False,
                 start_centre=None, goal_centre=None, ellipse_m: float = np.inf, leave_rate: float = 0.0,
                 goal_radius_m: float = 0.0, yaw_tolerance_rad: float = math.pi, epsilon: float = 1.0):
        self.cost_map, self.rs = cost_map, rs
        self.separated = separated
        terrain = cost_map.terrain
        w = np.asarray(weights, dtype=np.float64)
        self.wl = float(w[I_L])
        # cornering: turning the heading by dpsi costs at least R_min delta_max |dpsi|
        # (|delta| ds >= R_min delta_max |dpsi| since tan(d) / d <= tan(d_max) / d_max),
        # and the goal's heading must be met within its tolerance
        # - used by the exact search (epsilon = 1) only: inflated (f = g + eps h) it pulls
        # the path into the goal's heading early and changed the task modes' paths
        # (tests/test_modes.py, at eps = 3 and with the term divided by eps); at eps = 1
        # it cuts the expansions of queries that must turn (docs/design.md)
        self.turn_rate = (float(w[I_S]) * vehicle.min_turning_radius_m * vehicle.max_steer_rad
                          if epsilon <= 1.0 else 0.0)
        self.yaw_tol = float(yaw_tolerance_rad)
        self.slack = slack_m
        ox, oy = terrain.origin_m
        gxw, gyw, self.gyaw = (float(v) for v in goal)
        self.gx_l, self.gy_l = gxw - ox, gyw - oy
        self.c, self.s = math.cos(self.gyaw), math.sin(self.gyaw)
        self.wheelbase = vehicle.wheelbase_m
        self.inv_res = 1.0 / terrain.resolution_m
        self.H, self.W = terrain.shape
        # inflated (epsilon > 1): the Reeds-Shepp estimate everywhere, its far field
        # beyond the square table; exact: the table's bound, Euclidean beyond it
        self.far = epsilon > 1.0
        self.reach = rs.half_extent_m * math.sqrt(2.0)  # the square table's (exact search)
        i0, i1, j0, j1 = cost_map.graph.window
        self.window = (i0, i1, j0, j1)
        self.full = (i0, i1, j0, j1) == (0, self.H, 0, self.W)
        self._fine = None
        self._rs_flat = self._far_flat = None  # the Reeds-Shepp tables, flat (_rs_lookup)
        # map-local vehicle-centre positions of start and goal, for the window bounds
        self.ellipse = float(ellipse_m)
        # per metre lower bound for leaving paths (the turn factor: the centre travels
        # farther than the rear axle; the grid detour does not apply to straight lines)
        self.leave_rate = float(leave_rate) * cost_map.graph.leave_factor
        self.goal_radius = float(goal_radius_m)
        if start_centre is not None:
            self.sc = (start_centre[0] - ox, start_centre[1] - oy)
            self.gc = (goal_centre[0] - ox, goal_centre[1] - oy)

    def kernel_params(self) -> KernelParams:
        """This heuristic's parameters for the fused child kernel; NotImplementedError
        where the kernel does not compute its form."""
        rs, cm = self.rs, self.cost_map
        if self.far and rs.n_yaw != FAR_BINS:
            raise NotImplementedError(f"a far field of {rs.n_yaw} heading bins (the kernel reads {FAR_BINS})")
        if not self.full and not hasattr(self, "sc"):
            raise NotImplementedError("a windowed cost map without the start's and goal's centres")
        if cm.graph.fine_hard.strides == (0, 0):
            # the regional heuristic's window has no fine hard walls (a broadcast False):
            # the kernel would need the window's cells as an array (hundreds of MiB)
            raise NotImplementedError("a regional cost map (no fine hard walls to upload)")
        i0, i1, j0, j1 = self.window
        v = {lay.H_GX: self.gx_l, lay.H_GY: self.gy_l, lay.H_GYAW: self.gyaw, lay.H_C: self.c, lay.H_S: self.s,
             lay.H_FAR: float(self.far), lay.H_REACH: self.reach, lay.H_WL: self.wl, lay.H_SLACK: self.slack,
             lay.H_TURN: self.turn_rate, lay.H_YAWTOL: self.yaw_tol, lay.H_HALF: 0.5 * float(self.wheelbase),
             lay.H_INVRES: self.inv_res, lay.H_HH: self.H, lay.H_WW: self.W, lay.H_FULL: float(self.full),
             lay.H_I0: i0, lay.H_I1: i1, lay.H_J0: j0, lay.H_J1: j1,
             lay.H_CC: cm.graph.c, lay.H_HC: cm.coarse.shape[0], lay.H_WC: cm.coarse.shape[1],
             lay.H_RSN: rs.n, lay.H_RSSIDE: 2 * rs.n + 1, lay.H_RSNYAW: rs.n_yaw, lay.H_RSINV: 1.0 / rs.cell_m,
             lay.H_RSYAWBIN: rs.n_yaw / (2 * math.pi), lay.H_RSSLACK: rs.slack_m,
             lay.H_NSHELL: rs.far_shells.size, lay.H_FARNB: FAR_BINS, lay.H_FAROFF: rs.table.size,
             lay.H_COFF: rs.far_shells.size, lay.H_LAT: 0.0}
        if not self.full:
            v.update({lay.H_LEAVE: self.leave_rate, lay.H_GRAD: self.goal_radius, lay.H_ELL: self.ellipse,
                      lay.H_SCX: self.sc[0], lay.H_SCY: self.sc[1], lay.H_GCX: self.gc[0], lay.H_GCY: self.gc[1]})
        hmap = np.ascontiguousarray(np.concatenate([rs.far_shells.astype(np.float64), cm.coarse.ravel()]),
                                    dtype=np.float64)
        return KernelParams(v, rs.flat(), hmap, np.ascontiguousarray(cm.graph.fine_hard).view(np.uint8))

    def __call__(self, xl, yl, yaw) -> np.ndarray:
        dxw, dyw = xl - self.gx_l, yl - self.gy_l
        c, s = self.c, self.s
        if self.far:  # the table or its far field everywhere (reach = inf)
            ryaw = yaw - self.gyaw
            ryaw = ryaw - 2 * math.pi * np.floor((ryaw + math.pi) / (2 * math.pi))
            return self._finish(self._rs_lookup(c * dxw + s * dyw, c * dyw - s * dxw, ryaw, True), xl, yl, yaw)
        euclid = np.hypot(dxw, dyw)
        near = euclid < self.reach
        n_near = int(np.count_nonzero(near))
        if n_near == near.size:  # every pose within the table's reach: no masks
            ryaw = yaw - self.gyaw
            ryaw = ryaw - 2 * math.pi * np.floor((ryaw + math.pi) / (2 * math.pi))
            d = self._rs_lookup(c * dxw + s * dyw, c * dyw - s * dxw, ryaw, self.far)
        elif n_near:
            d = euclid.copy()
            rx = c * dxw[near] + s * dyw[near]
            ry = c * dyw[near] - s * dxw[near]
            ryaw = yaw[near] - self.gyaw
            ryaw = ryaw - 2 * math.pi * np.floor((ryaw + math.pi) / (2 * math.pi))
            d[near] = self._rs_lookup(rx, ry, ryaw, self.far)
        else:
            d = euclid
        return self._finish(d, xl, yl, yaw)

    def _finish(self, d, xl, yl, yaw) -> np.ndarray:
        """h from the Reeds-Shepp distance estimates ``d`` of the poses."""
        h_rs = self.wl * np.maximum(d - self.slack, 0.0)
        h = np.maximum(h_rs, self.holonomic(xl, yl, yaw))
        if self.turn_rate > 0:
            dpsi = np.abs(wrap_angle(yaw - self.gyaw))
            h = h + self.turn_rate * np.maximum(dpsi - self.yaw_tol, 0.0)
        return h

    def _rs_lookup(self, dx, dy, dyaw, far: bool = False) -> np.ndarray:
        """``self.rs.lookup(dx, dy, dyaw, far)`` (its reference, tested equal bit for bit)
        with fewer array operations: the tables read through flat indices, the bounds
        checked as unsigned integers (a negative index wraps above the span), no masks
        when every pose is inside the square table or every one beyond it, and the far
        field's distance and heading bin shared with the square table's."""
        rs = self.rs
        flat = self._rs_flat
        if flat is None:
            flat = self._rs_flat = (rs.table.reshape(-1), 2 * rs.n + 1, 1.0 / rs.cell_m,
                                    rs.n_yaw / (2 * math.pi))
        table, side, inv, yaw_bin = flat
        n, n_yaw = rs.n, rs.n_yaw
        ix = np.rint(dx * inv).astype(np.int64) + n
        iy = np.rint(dy * inv).astype(np.int64) + n
        iyaw = np.rint((dyaw + math.pi) * yaw_bin).astype(np.int64) % n_yaw
        euclid = np.hypot(dx, dy)
        span = side - 1
        inside = (ix.view(np.uint64) <= span) & (iy.view(np.uint64) <= span)
        n_in = int(np.count_nonzero(inside))
        if n_in == inside.size:
            return np.maximum(table[(ix * side + iy) * n_yaw + iyaw] - rs.slack_m, euclid)
        if far and n_in == 0:
            return euclid + self._far_excess(dx, dy, dyaw, iyaw, euclid)
        out = euclid.copy()
        if far:
            o = ~inside
            out[o] += self._far_excess(dx[o], dy[o], dyaw[o], iyaw[o], euclid[o])
        if n_in:
            t = table[(ix[inside] * side + iy[inside]) * n_yaw + iyaw[inside]] - rs.slack_m
            out[inside] = np.maximum(t, euclid[inside])
        return out

    def _far_excess(self, dx, dy, dyaw, iyaw, d) -> np.ndarray:
        """``self.rs.far_excess(dx, dy, dyaw)`` given the square table's heading bins
        ``iyaw`` of ``dyaw`` and the distances ``d`` = hypot(dx, dy) (the far table's
        heading bins are the square table's when both have as many)."""
        rs = self.rs
        nb = FAR_BINS
        if rs.n_yaw != nb:
            return rs.far_excess(dx, dy, dyaw)
        k = np.maximum(np.searchsorted(rs.far_shells, d, side="right") - 1, 0)
        i = np.rint((np.arctan2(dy, dx) + math.pi) * (nb / (2 * math.pi))).astype(np.int64) % nb
        far = self._far_flat
        if far is None:
            far = self._far_flat = rs.far.reshape(-1)
        return np.maximum(far[(k * nb + i) * nb + iyaw] - rs.slack_m, 0.0)

    def holonomic(self, xl, yl, yaw) -> np.ndarray:
        """h_hol of map-local rear-axle poses (the cost map is over vehicle centres)."""
        half = 0.5 * float(self.wheelbase)  # vehicle_centre, inline
        cx, cy = xl + half * np.cos(yaw), yl + half * np.sin(yaw)
        inv = self.inv_res
        i = np.minimum(np.maximum((cy * inv).astype(np.int64), 0), self.H - 1)  # (not np.clip: slow)
        j = np.minimum(np.maximum((cx * inv).astype(np.int64), 0), self.W - 1)
        if self.full:
            if self._fine is None:  # the cost map at the terrain's cells (small maps)
                if i.size <= self.FEW_POSES:  # the same values, without the expansion
                    return self.cost_map.lookup(i, j)
                self._fine = self.cost_map.cost_to_go.ravel()
            return self._fine[i * self.W + j]
        i0, i1, j0, j1 = self.window
        inside = (i >= i0) & (i < i1) & (j >= j0) & (j < j1)
        to_goal = np.hypot(cx - self.gc[0], cy - self.gc[1])
        out = self.leave_rate * np.maximum(to_goal - self.goal_radius, 0.0)
        if inside.any():
            v = self.cost_map.lookup(i[inside], j[inside])
            cap = self.leave_rate * np.maximum(
                self.ellipse - np.hypot(cx[inside] - self.sc[0], cy[inside] - self.sc[1]), 0.0)
            out[inside] = np.maximum(np.minimum(v, cap), out[inside])
            # a hard wall stays inf
            out[inside] = np.where(np.isinf(v), np.inf, out[inside])
        return out


#: Heuristics by name: ``make(builder, start, goal, weights) -> heuristic`` with
#: ``builder`` the planner's :class:`~adp_ti.heuristics.builder.HeuristicBuilder` and
#: ``start``, ``goal`` world poses.  A new heuristic is a maker and one registration line,
#: ``@HEURISTICS.register("name")``; ``Planner(heuristic="name")`` plans with it.
HEURISTICS: Registry = Registry("heuristic")


@HEURISTICS.register("default")
def default_heuristic(builder, start, goal, weights) -> Heuristic:
    """max(Reeds-Shepp, cost map) plus the cornering bound (:class:`Heuristic`)."""
    return builder.build(start, goal, weights)
