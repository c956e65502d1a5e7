"""Heuristics of the hybrid A* search (MODEL.md section 5, paper section 2.2).

h(node) = max(h_rs, h_hol), both in cost units:

* ``h_rs``: the Reeds-Shepp length at the minimum turning radius (obstacle-free,
  non-holonomic) from a goal-frame lookup table, minus a slack for the table's bins
  and the goal tolerance, times the per-metre lower bound of the cost on open ground
  (w_l: every term but length can be zero there).
* ``h_hol``: the paper's "heuristic cost map": a Dijkstra cost-to-go computed
  backwards from the goal over the grid (8-connected, ~1 m cells) of **vehicle-centre**
  positions, where the costs f_u, f_o and f_f are evaluated.  Each cell's per-metre
  rate is a lower bound of the weighted cost per metre there; cells where every pose
  collides for certain (an obstacle within the collision rectangle's inscribed disc, a
  lethal radius) are walls, and so, softly, are cells where the vehicle model rejects
  every sampled heading (ridges, steep flanks: the centre of a vehicle crossing them
  must pass such cells).  The grid path over-estimates a straight line by at most
  1/cos(22.5 deg) and the centre travels up to sqrt(1 + (L/2R)^2) times as far as the
  rear axle, so the cost-to-go is divided by both factors.

Both are lower bounds of the path cost up to the discretisation slack, so at epsilon = 1
the search is (empirically, tests/test_planner.py) admissible.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass

import numpy as np

from .geometry import vehicle_centre
from .softwalls import DEFAULT_HEADINGS
from .costs import CostParams, I_F, I_L, I_O, I_S, I_U
from .terrain import Terrain
from .vehicle import Vehicle

GRID_DETOUR = 1.0 / math.cos(math.radians(22.5))  # 8-connected vs Euclidean

_rs_cache: dict = {}
_rs_lock = threading.Lock()


class ReedsSheppTable:
    """RS lengths from goal-frame relative start poses on a regular grid.

    ``lookup(dx, dy, dyaw)`` takes start poses expressed in the goal frame; beyond the
    table the Euclidean distance (a lower bound of any path) is used."""

    def __init__(self, radius_m: float, cell_m: float = 0.5, half_extent_m: float = 12.0,
                 n_yaw: int = 72, table: np.ndarray | None = None):
        from .analytic import reeds_shepp_lengths

        self.radius_m, self.cell_m, self.n_yaw = radius_m, cell_m, n_yaw
        n = int(round(half_extent_m / cell_m))
        self.n = n
        self.half_extent_m = n * cell_m
        if table is not None and table.shape == (2 * n + 1, 2 * n + 1, n_yaw):
            self.table = table  # a stored copy of what the lines below compute
        else:
            c = np.arange(-n, n + 1) * cell_m
            yaw = -math.pi + np.arange(n_yaw) * (2 * math.pi / n_yaw)
            X, Y, Yaw = np.meshgrid(c, c, yaw, indexing="ij")
            starts = np.stack([X.ravel(), Y.ravel(), Yaw.ravel()], 1)
            lengths = reeds_shepp_lengths(starts, np.zeros(3), radius_m)
            self.table = lengths.reshape(X.shape).astype(np.float32)
        #: what nearest-bin lookup may over-estimate by: half a bin diagonal in position
        #: and half a heading bin turned at the minimum radius
        self.slack_m = 0.5 * math.sqrt(2) * cell_m + radius_m * math.pi / n_yaw

    def lookup(self, dx, dy, dyaw) -> np.ndarray:
        """RS length lower bounds for goal-frame relative poses (arrays)."""
        n, inv = self.n, 1.0 / self.cell_m
        ix = np.rint(dx * inv).astype(np.int64) + n
        iy = np.rint(dy * inv).astype(np.int64) + n
        iyaw = np.rint((dyaw + math.pi) * (self.n_yaw / (2 * math.pi))).astype(np.int64) % self.n_yaw
        euclid = np.hypot(dx, dy)
        span = 2 * n
        inside = (ix >= 0) & (ix <= span) & (iy >= 0) & (iy <= span)
        if inside.all():
            return np.maximum(self.table[ix, iy, iyaw] - self.slack_m, euclid)
        out = euclid.copy()
        if inside.any():
            t = self.table[ix[inside], iy[inside], iyaw[inside]] - self.slack_m
            out[inside] = np.maximum(t, euclid[inside])
        return out


#: Bump when the Reeds-Shepp solver or the table's layout changes (invalidates the files).
RS_TABLE_VERSION = 1


def _rs_table_file(radius_m: float, cell_m: float):
    from .runtime import cache_dir

    return cache_dir() / "tables" / f"rs-v{RS_TABLE_VERSION}-R{radius_m:.9g}-c{cell_m:.9g}.npy"


def reeds_shepp_table(radius_m: float, cell_m: float = 0.5) -> ReedsSheppTable:
    """Lookup tables (goal-independent), cached per process and on disk next to the
    kernel cache (``runtime.cache_dir() / "tables"``: 0.25 s to build, 5 ms to load); a
    file that does not hold the expected table is rebuilt, an unwritable cache ignored."""
    key = (round(radius_m, 9), round(cell_m, 9))
    with _rs_lock:
        if key not in _rs_cache:
            _rs_cache[key] = _load_or_build_rs(radius_m, cell_m)
        return _rs_cache[key]


def _load_or_build_rs(radius_m: float, cell_m: float) -> ReedsSheppTable:
    f = _rs_table_file(radius_m, cell_m)
    table = None
    try:
        t = np.load(f, allow_pickle=False)
        table = t if t.dtype == np.float32 and t.ndim == 3 and np.all(np.isfinite(t)) else None
    except (OSError, ValueError):
        pass
    rs = ReedsSheppTable(radius_m, cell_m, table=table)
    if table is None:
        try:
            f.parent.mkdir(parents=True, exist_ok=True)
            tmp = f.with_name(f.name + f".{os.getpid()}.part")
            with open(tmp, "wb") as fh:
                np.save(fh, rs.table)
            os.replace(tmp, f)
        except OSError:
            pass  # a read-only home: build it again next time
    return rs


def cell_rates(terrain: Terrain, vehicle: Vehicle, params: CostParams, weights,
               window=None) -> tuple[np.ndarray, np.ndarray]:
    """(rate, wall bool) for **vehicle-centre** positions, (H, W) or over ``window`` =
    (i0, i1, j0, j1) (rows i0:i1, columns j0:j1 of the terrain).

    ``rate`` is a lower bound of the weighted cost per metre for a vehicle whose centre
    lies anywhere in the cell: w_l + w_u U_min + w_o k_o g_o(d_max) + w_f k_f g_f(d_max),
    the minimum of U over the cell's 3 x 3 neighbourhood (bilinear values lie between
    centres) and the distances at their largest inside the cell.  ``wall`` marks cells
    where every pose collides for certain (:func:`hard_walls`)."""
    from scipy import ndimage

    H, W = terrain.shape
    i0, i1, j0, j1 = window if window is not None else (0, H, 0, W)
    w = np.asarray(weights, dtype=np.float64)
    res = terrain.resolution_m
    half_diag = 0.5 * math.sqrt(2) * res
    rate = np.full((i1 - i0, j1 - j0), w[I_L])
    if w[I_U] > 0:
        # one cell of margin so that the 3 x 3 minimum sees the window's neighbours
        a0, a1, b0, b1 = max(i0 - 1, 0), min(i1 + 1, H), max(j0 - 1, 0), min(j1 + 1, W)
        u = terrain.uncertainty[a0:a1, b0:b1]
        if np.any(u > 0):
            umin = ndimage.grey_erosion(u, size=(3, 3), mode="nearest")
            rate += w[I_U] * umin[i0 - a0:i0 - a0 + i1 - i0, j0 - b0:j0 - b0 + j1 - j0]
    dist = terrain.obstacle_distance_m[i0:i1, j0:j1]
    if w[I_O] > 0 and params.obstacle_gain > 0:
        dmax = dist + half_diag
        lb, A = params.obstacle_near_m, params.obstacle_risk_A
        go = np.where(dmax < lb, A, 1.0 / (np.maximum(dmax - lb, 0.0) ** 3 + 1.0 / A))
        rate += w[I_O] * params.obstacle_gain * go
    wall = hard_walls(terrain, vehicle, (i0, i1, j0, j1))
    if terrain.hazards and w[I_F] > 0 and params.hazard_gain > 0:
        X, Y = _centres(terrain, (i0, i1, j0, j1))
        for h in terrain.hazards:
            if h.sector_half_width_rad < math.pi:
                continue  # a sector hazard gives no bound valid for every heading
            dmax = np.hypot(X - h.x_m, Y - h.y_m) + half_diag
            g = 1.0 / (np.maximum(dmax - h.lethal_radius_m, 0) + 1.0 / params.hazard_risk_F)
            rate += w[I_F] * params.hazard_gain * np.where(dmax < h.general_radius_m, g, 0.0)
    return rate, wall


def _centres(terrain: Terrain, window):
    i0, i1, j0, j1 = window
    ox, oy = terrain.origin_m
    res = terrain.resolution_m
    return np.meshgrid(ox + (np.arange(j0, j1) + 0.5) * res, oy + (np.arange(i0, i1) + 0.5) * res)


def hard_walls(terrain: Terrain, vehicle: Vehicle, window=None) -> np.ndarray:
    """(h, w) bool over ``window`` (default the map): cells where a vehicle whose centre
    lies anywhere in the cell collides for certain, whatever the weights - an obstacle or
    unknown cell, an obstacle cell centre within the collision rectangle's inscribed disc
    (radius W/2 + d_safe around the centre), or a full-circle hazard's lethal radius."""
    H, W = terrain.shape
    i0, i1, j0, j1 = window if window is not None else (0, H, 0, W)
    half_diag = 0.5 * math.sqrt(2) * terrain.resolution_m
    wall = terrain.blocked[i0:i1, j0:j1] != 0
    wall |= terrain.obstacle_distance_m[i0:i1, j0:j1] + half_diag < vehicle.collision_half_width_m
    if terrain.hazards:
        X, Y = _centres(terrain, (i0, i1, j0, j1))
        for h in terrain.hazards:
            if h.sector_half_width_rad >= math.pi:
                wall |= np.hypot(X - h.x_m, Y - h.y_m) + half_diag < h.lethal_radius_m
    return wall


def turn_factor(vehicle: Vehicle) -> float:
    """Lower bound of (rear-axle distance / vehicle-centre distance) along any motion:
    the centre sits L/2 ahead of the rear axle, so it travels sqrt(1 + (L kappa / 2)^2)
    times as far, kappa <= 1 / R_min."""
    return 1.0 / math.sqrt(1.0 + (0.5 * vehicle.wheelbase_m / vehicle.min_turning_radius_m) ** 2)


def _block_reduce(a: np.ndarray, c: int, fn, pad_value) -> np.ndarray:
    """Reduce (H, W) over c x c blocks (the last partial blocks padded)."""
    if c == 1:
        return a
    H, W = a.shape
    Hc, Wc = -(-H // c), -(-W // c)
    p = np.full((Hc * c, Wc * c), pad_value, dtype=a.dtype)
    p[:H, :W] = a
    return fn(fn(p.reshape(Hc, c, Wc, c), axis=3), axis=1)


@dataclass(frozen=True)
class GraphRates:
    """The weight-dependent layers of a :class:`HolonomicGraph` over one window, before
    soft walls: fine ``rate`` and hard walls (:func:`cell_rates`), and their coarse
    cells (minimum rate; a hard wall when all of its cells are).  Queries whose graphs
    differ only in soft walls (those cleared around their start and goal) share them."""

    window: tuple
    c: int
    fine_wall: np.ndarray
    rate: np.ndarray
    hard: np.ndarray

    @classmethod
    def make(cls, terrain, vehicle, params, weights, window, c) -> "GraphRates":
        fine_rate, fine_wall = cell_rates(terrain, vehicle, params, weights, window)
        rate = _block_reduce(fine_rate, c, np.min, np.inf)
        rate = np.where(np.isfinite(rate), rate, fine_rate.max())
        hard = _block_reduce(fine_wall, c, np.all, True)
        for a in (fine_wall, rate, hard):
            a.setflags(write=False)
        return cls(tuple(int(v) for v in window), int(c), fine_wall, rate, hard)


class HolonomicGraph:
    """The grid graph of the cost map for one terrain, vehicle and weight vector over a
    window of the map (default: all of it); :meth:`cost_map` runs one backwards Dijkstra.

    The graph may be coarser than the terrain by an integer ``coarsen`` factor: a
    coarse cell's rate is the minimum of its cells' rates and it is a wall only when all
    of its cells are, so the cost-to-go stays a lower bound (default: cells of about
    1 m, four times fewer nodes than a 0.5 m map, for a ~4x faster Dijkstra).

    Args:
        window: (i0, i1, j0, j1) rows and columns of the terrain; i0, j0 multiples of
            ``coarsen`` are not required (coarse cells start at the window's corner).
        soft_walls: (i1 - i0, j1 - j0) bool over the window (or (H, W) without a window).
    """

    def __init__(self, terrain: Terrain, vehicle: Vehicle, params: CostParams, weights,
                 coarsen: int | None = None, soft_walls: np.ndarray | None = None, window=None,
                 rates: "GraphRates | None" = None):
        from scipy.sparse import csr_matrix

        self.terrain = terrain
        H0, W0 = terrain.shape
        self.window = tuple(int(v) for v in window) if window is not None else (0, H0, 0, W0)
        i0, i1, j0, j1 = self.window
        c = coarsen if coarsen is not None else max(1, int(round(1.0 / terrain.resolution_m)))
        if rates is None:
            rates = GraphRates.make(terrain, vehicle, params, weights, self.window, c)
        elif (rates.window, rates.c) != (self.window, c):
            raise ValueError("rates of another window or cell size")
        fine_wall, rate = rates.fine_wall, rates.rate
        # soft walls (cells where no sampled heading is valid) block the Dijkstra but are
        # not certain, so the search may still enter them (see HolonomicCostMap)
        self.soft = None
        self.c = c
        # a coarse cell is a hard wall only when all its cells are (a lower bound stays
        # one), and a soft wall when any of its cells is (thin ridges must not leak)
        wall = rates.hard
        self.hard = wall.copy()
        if soft_walls is not None:
            self.soft = np.asarray(soft_walls, dtype=bool) & ~fine_wall
            wall = wall | _block_reduce(self.soft, c, np.any, False)
        self.fine_hard = fine_wall
        H, W = rate.shape
        res = terrain.resolution_m * c
        self.res = res
        idx = np.arange(H * W).reshape(H, W)
        flat_rate, flat_wall = rate.ravel(), wall.ravel()
        rows, cols, vals = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            a = idx[0:H - di, max(0, -dj):W - max(0, dj)].ravel()
            b = idx[di:H, max(0, dj):W + min(0, dj)].ravel()
            ok = ~(flat_wall[a] | flat_wall[b])
            cost = res * math.hypot(di, dj) * np.minimum(flat_rate[a], flat_rate[b])
            rows += [a[ok], b[ok]]
            cols += [b[ok], a[ok]]
            vals += [cost[ok], cost[ok]]
        self.graph = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                shape=(H * W, H * W))
        self.rate = rate
        self.wall = wall
        self.min_rate = float(rate[~wall].min()) if np.any(~wall) else float(rate.min())
        self.base_rate = float(np.asarray(weights, dtype=np.float64)[I_L])
        self.turn_factor = turn_factor(vehicle)
        self._regions = None

    @property
    def regions(self) -> np.ndarray:
        """Connected regions of the window's hard-wall-free coarse grid (8-connected):
        vehicle centres in different regions cannot reach each other inside the window
        (the centre moves continuously and cannot enter a cell where every pose
        collides)."""
        if self._regions is None:
            from scipy import ndimage

            self._regions, _ = ndimage.label(~self.hard, structure=np.ones((3, 3)))
        return self._regions

    def coarse_cell(self, x, y) -> tuple[int, int]:
        """(row, column) of the coarse cell holding world point (x, y), clamped."""
        ox, oy = self.origin()
        Hc, Wc = self.rate.shape
        return (int(np.clip((y - oy) // self.res, 0, Hc - 1)),
                int(np.clip((x - ox) // self.res, 0, Wc - 1)))

    def origin(self) -> tuple[float, float]:
        """World (x, y) of the window's lower-left corner."""
        ox, oy = self.terrain.origin_m
        r = self.terrain.resolution_m
        return ox + self.window[2] * r, oy + self.window[0] * r

    def region_of(self, x, y) -> int:
        """Region label of the coarse cell holding world point (x, y) (0 = a wall)."""
        return int(self.regions[self.coarse_cell(x, y)])

    def cost_map(self, goal_xy, goal_radius_m: float, limit: float = np.inf) -> "HolonomicCostMap":
        """Cost-to-go towards the vehicle-centre position ``goal_xy``."""
        return HolonomicCostMap(self, goal_xy, goal_radius_m, limit)


class HolonomicCostMap:
    """Dijkstra cost-to-go to one goal over the graph (the paper's heuristic cost map).

    ``coarse`` holds the values over the graph's coarse cells of its window (inf on
    hard walls of the graph); :meth:`lookup` reads them for fine cells (inf on the fine
    hard walls, the cheapest value around on soft walls) and ``cost_to_go`` expands them
    to the terrain's cells (for tests and figures).

    With a finite ``limit`` the search stops there and every cell beyond it reads
    ``limit`` (still a lower bound of its true cost-to-go, see :class:`Heuristic` for
    windows smaller than the map)."""

    def __init__(self, graph: HolonomicGraph, goal_xy, goal_radius_m: float, limit: float = np.inf):
        from scipy.sparse.csgraph import dijkstra

        self.terrain = graph.terrain
        self.graph = graph
        Hc, Wc = graph.rate.shape
        res = graph.res
        ox, oy = graph.origin()
        xs = ox + (np.arange(Wc) + 0.5) * res
        ys = oy + (np.arange(Hc) + 0.5) * res
        X, Y = np.meshgrid(xs, ys)
        near = np.hypot(X - goal_xy[0], Y - goal_xy[1]) <= goal_radius_m + 0.5 * math.sqrt(2) * res
        seeds = np.flatnonzero(near & ~graph.wall)
        if seeds.size == 0:
            i = int(np.clip((goal_xy[1] - oy) // res, 0, Hc - 1))
            j = int(np.clip((goal_xy[0] - ox) // res, 0, Wc - 1))
            seeds = np.array([i * Wc + j])
        lim = limit * GRID_DETOUR if np.isfinite(limit) else np.inf
        d = dijkstra(graph.graph, directed=True, indices=seeds, min_only=True, limit=lim)
        d = d.reshape(Hc, Wc)
        self.reached_mask = np.isfinite(d)  # coarse cells the Dijkstra settled
        if np.isfinite(limit):
            d[~np.isfinite(d)] = lim
        # a pose anywhere in a coarse cell: up to one cell diagonal at the open-ground
        # rate (a constant, so that adding an obstacle can never lower the map)
        shift = graph.base_rate * math.sqrt(2) * res
        d = np.maximum(d / GRID_DETOUR - shift, 0.0) * graph.turn_factor
        self.limit_value = (max(lim / GRID_DETOUR - shift, 0.0) * graph.turn_factor
                            if np.isfinite(lim) else np.inf)
        soft_coarse = graph.wall & ~graph.hard
        if soft_coarse.any():
            # a soft-wall cell reads the cheapest finite value around it, never inf
            from scipy import ndimage

            fin = np.where(np.isfinite(d), d, np.inf)
            around = ndimage.grey_erosion(fin, size=(3, 3), mode="nearest")
            d = np.where(soft_coarse & ~np.isfinite(d), around, d)
        self.coarse = np.ascontiguousarray(d)
        self._flat = self.coarse.ravel()
        self._cost_to_go = None

    def lookup(self, i, j) -> np.ndarray:
        """Values for fine cells (i, j) (arrays) inside the window."""
        g = self.graph
        i0, _, j0, _ = g.window
        fi, fj = i - i0, j - j0
        Hc, Wc = self.coarse.shape
        v = self._flat[np.minimum(fi // g.c, Hc - 1) * Wc + np.minimum(fj // g.c, Wc - 1)]
        return np.where(g.fine_hard[fi, fj], np.inf, v)

    @property
    def cost_to_go(self) -> np.ndarray:
        """(h, w) values of the window's fine cells (the map's when the window is the map;
        built on first use, then kept)."""
        if self._cost_to_go is None:
            g = self.graph
            h, w = g.fine_hard.shape
            fine = np.repeat(np.repeat(self.coarse, g.c, axis=0), g.c, axis=1)[:h, :w]
            self._cost_to_go = np.where(g.fine_hard, np.inf, fine)
        return self._cost_to_go

    def reached(self, x, y) -> bool:
        """Whether the Dijkstra settled the coarse cell of world point (x, y) within its
        limit (False: the cell reads the limit, or is unreachable, or lies outside)."""
        g = self.graph
        ox, oy = g.origin()
        Hc, Wc = self.coarse.shape
        i, j = (y - oy) // g.res, (x - ox) // g.res
        if not (0 <= i < Hc and 0 <= j < Wc):
            return False
        return bool(self.reached_mask[int(i), int(j)])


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
        # (tests/test_modes.py, measured at eps = 3 and with the term divided by eps);
        # at eps = 1 it cut a flood query from 22,471 to 8,556 expansions (docs/design.md)
        self.turn_rate = (float(w[I_S]) * vehicle.min_turning_radius_m * vehicle.max_steer_rad
                          if epsilon <= 1.0 else 0.0)
        self.yaw_tol = float(yaw_tolerance_rad)
        self.slack = slack_m
        ox, oy = terrain.origin_m
        gxw, gyw, self.gyaw = (float(v) for v in goal)
        self.gx_l, self.gy_l = gxw - ox, gyw - oy
        self.c, self.s = math.cos(self.gyaw), math.sin(self.gyaw)
        self.half = 0.5 * vehicle.wheelbase_m
        self.inv_res = 1.0 / terrain.resolution_m
        self.H, self.W = terrain.shape
        self.reach = rs.half_extent_m * math.sqrt(2.0)  # beyond it the table is Euclidean
        i0, i1, j0, j1 = cost_map.graph.window
        self.window = (i0, i1, j0, j1)
        self.full = (i0, i1, j0, j1) == (0, self.H, 0, self.W)
        self._fine = None
        # map-local vehicle-centre positions of start and goal, for the window bounds
        self.ellipse = float(ellipse_m)
        # per metre lower bound for leaving paths (the turn factor: the centre travels
        # farther than the rear axle; the grid detour does not apply to straight lines)
        self.leave_rate = float(leave_rate) * cost_map.graph.turn_factor
        self.goal_radius = float(goal_radius_m)
        if start_centre is not None:
            self.sc = (start_centre[0] - ox, start_centre[1] - oy)
            self.gc = (goal_centre[0] - ox, goal_centre[1] - oy)

    def __call__(self, xl, yl, yaw) -> np.ndarray:
        dxw, dyw = xl - self.gx_l, yl - self.gy_l
        euclid = np.hypot(dxw, dyw)
        near = euclid < self.reach
        if near.any():
            d = euclid.copy()
            c, s = self.c, self.s
            rx = c * dxw[near] + s * dyw[near]
            ry = c * dyw[near] - s * dxw[near]
            ryaw = yaw[near] - self.gyaw
            ryaw = ryaw - 2 * math.pi * np.floor((ryaw + math.pi) / (2 * math.pi))
            d[near] = self.rs.lookup(rx, ry, ryaw)
        else:
            d = euclid
        h_rs = self.wl * np.maximum(d - self.slack, 0.0)
        h = np.maximum(h_rs, self.holonomic(xl, yl, yaw))
        if self.turn_rate > 0:
            dpsi = np.abs((yaw - self.gyaw + math.pi) % (2 * math.pi) - math.pi)
            h = h + self.turn_rate * np.maximum(dpsi - self.yaw_tol, 0.0)
        return h

    def holonomic(self, xl, yl, yaw) -> np.ndarray:
        """h_hol of map-local rear-axle poses (the cost map is over vehicle centres)."""
        cx = xl + self.half * np.cos(yaw)
        cy = yl + self.half * np.sin(yaw)
        inv = self.inv_res
        i = np.clip((cy * inv).astype(np.int64), 0, self.H - 1)
        j = np.clip((cx * inv).astype(np.int64), 0, self.W - 1)
        if self.full:
            if self._fine is None:  # the cost map at the terrain's cells (small maps)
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


class HeuristicBuilder:
    """Per-planner maker of :class:`Heuristic` objects.  What a query costs grows with
    the query, not with the map:

    * the cost map of a query covers a **window** of the map: the bounding box of the
      ellipse |p - s| + |p - g| <= S around the start's and the goal's vehicle centres,
      S = 1.5 x their distance + 30 m (times the grid detour), so every cell the limited
      Dijkstra could settle from the goal towards the start lies in it; when the start
      lies beyond the limit, the window doubles until the Dijkstra reaches it (or covers
      the map);
    * windows of more than ``MAX_GRAPH_NODES`` coarse cells use coarser cells (an
      admissible aggregate: minimum rates, walls only where every cell is one);
    * soft walls are computed lazily for the tiles of the map that a window touches
      (``TILE`` x ``TILE`` cells, cached), at full resolution for windows up to
      ``SOFT_FULL_CELLS`` cells and at the coarse cells' centres beyond;
    * the hard walls' regions (the "obstacles separate start and goal" verdict) come
      from the window first and from the whole map only when the window separates them.

    Shared across queries and safe to call from several threads: the soft-wall tiles,
    the hard-wall regions, a few graphs and cost maps (LRU), the Reeds-Shepp table.
    """

    TILE = 64
    SOFT_FULL_CELLS = 1_500_000
    #: Maps up to this many cells use one whole-map window (its graph built once per
    #: weight vector and shared by the queries; 13 ms of graph per query saved on the
    #: paper map)
    SMALL_MAP_CELLS = 250_000
    MAX_GRAPH_NODES = 400_000
    CACHE = 8

    def __init__(self, evaluator, vehicle: Vehicle, cost_params: CostParams, options,
                 terrain_walls: bool = True):
        self.ev, self.terrain = evaluator, evaluator.terrain
        self.vehicle, self.cost_params, self.options = vehicle, cost_params, options
        self.terrain_walls = terrain_walls
        H, W = self.terrain.shape
        self._soft = np.zeros((H, W), dtype=bool) if terrain_walls else None
        T = self.TILE
        self._soft_done = np.zeros((-(-H // T), -(-W // T)), dtype=np.int32)  # stride done (0 none)
        self._graphs: dict = {}
        self._rates: dict = {}  # (weights, window, coarsen) -> GraphRates
        self._cost_maps: dict = {}
        self._rs = None
        self._regions = None
        self._lock = threading.RLock()
        self.soft_cells_evaluated = 0

    # ---- shared pieces -------------------------------------------------------------------
    def rs_table(self) -> ReedsSheppTable:
        if self._rs is None:
            self._rs = reeds_shepp_table(self.vehicle.min_turning_radius_m,
                                         min(0.5, self.terrain.resolution_m))
        return self._rs

    def _lru(self, store: dict, key, make):
        v = store.pop(key, None)
        if v is None:
            v = make()
        store[key] = v
        while len(store) > self.CACHE:
            store.pop(next(iter(store)))
        return v

    def soft_walls(self, window=None, stride: int = 1):
        """(h, w) bool soft walls over ``window`` (i0, i1, j0, j1; default the map), or
        None when disabled: cells where a vehicle whose **centre** is at the cell centre
        is invalid for every one of ``DEFAULT_HEADINGS`` (24) headings (the vehicle
        model's verdict, :mod:`adp_ti.softwalls`).  With
        ``stride`` s > 1 only the cells whose row and column are s // 2 modulo s are
        evaluated (the others read False)."""
        if not self.terrain_walls:
            return None
        H, W = self.terrain.shape
        i0, i1, j0, j1 = window if window is not None else (0, H, 0, W)
        T = self.TILE
        with self._lock:
            done = self._soft_done[i0 // T:-(-i1 // T), j0 // T:-(-j1 // T)]
            todo = np.argwhere((done != 1) & (done != stride))
            if todo.size:
                self._compute_tiles(todo + (i0 // T, j0 // T), stride)
            return self._soft[i0:i1, j0:j1]

    #: Cells per soft-wall kernel launch (the tiles of a window are batched).
    SOFT_BATCH = 1 << 20

    def _compute_tiles(self, tiles, stride):
        """Soft walls of the (ti, tj) tiles, all their cells in a few launches."""
        t, T = self.terrain, self.TILE
        H, W = t.shape
        rows, cols = [], []
        for ti, tj in tiles.tolist():
            r = np.arange(ti * T, min((ti + 1) * T, H))
            c = np.arange(tj * T, min((tj + 1) * T, W))
            if stride > 1:
                r, c = r[r % stride == stride // 2], c[c % stride == stride // 2]
            self._soft[ti * T:(ti + 1) * T, tj * T:(tj + 1) * T] = False
            self._soft_done[ti, tj] = stride
            if r.size and c.size:
                I, J = np.meshgrid(r, c, indexing="ij")
                rows.append(I.ravel())
                cols.append(J.ravel())
        if not rows:
            return
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        for a in range(0, rows.size, self.SOFT_BATCH):
            sl = slice(a, a + self.SOFT_BATCH)
            self._soft[rows[sl], cols[sl]] = self._soft_cells(rows[sl], cols[sl])
        self.soft_cells_evaluated += rows.size

    def _soft_cells(self, rows, cols) -> np.ndarray:
        """Soft-wall verdicts of cells (rows, cols): the evaluator's soft-wall kernel."""
        return np.asarray(self.ev.soft_walls(rows, cols, DEFAULT_HEADINGS), dtype=bool)

    def regions(self) -> np.ndarray:
        """(H, W) int32 labels of the map's hard-wall-free cells (8-connected), computed
        on first use."""
        with self._lock:
            if self._regions is None:
                from scipy import ndimage

                free = ~hard_walls(self.terrain, self.vehicle)
                self._regions = ndimage.label(free, structure=np.ones((3, 3)))[0]
            return self._regions

    def prepare(self) -> None:
        """Per-planner work that no query should wait for: the Reeds-Shepp table (once
        per process).  Everything else is per query and grows with it."""
        self.rs_table()

    # ---- windows -------------------------------------------------------------------------
    def _window(self, sc, gc, S, grow: float = 1.0):
        """Rows and columns of the bounding box of the ellipse with foci sc, gc and sum of
        distances S (world metres), grown by ``grow`` about its centre."""
        t = self.terrain
        H, W = t.shape
        res = t.resolution_m
        ox, oy = t.origin_m
        dx, dy = gc[0] - sc[0], gc[1] - sc[1]
        e = math.hypot(dx, dy)
        a = 0.5 * S
        b = math.sqrt(max(a * a - 0.25 * e * e, 0.0))
        ux, uy = (dx / e, dy / e) if e > 0 else (1.0, 0.0)
        hx = math.sqrt((a * ux) ** 2 + (b * uy) ** 2) * grow + 2 * res
        hy = math.sqrt((a * uy) ** 2 + (b * ux) ** 2) * grow + 2 * res
        mx, my = 0.5 * (sc[0] + gc[0]) - ox, 0.5 * (sc[1] + gc[1]) - oy
        j0 = int(np.clip(math.floor((mx - hx) / res), 0, W))
        j1 = int(np.clip(math.ceil((mx + hx) / res), 0, W))
        i0 = int(np.clip(math.floor((my - hy) / res), 0, H))
        i1 = int(np.clip(math.ceil((my + hy) / res), 0, H))
        return (i0, max(i1, i0 + 1), j0, max(j1, j0 + 1))

    def coarsen_for(self, window) -> int:
        """The graph's cell factor for a window: about 1 m cells, coarser when the window
        would have more than ``MAX_GRAPH_NODES`` of them."""
        c = max(1, int(round(1.0 / self.terrain.resolution_m)))
        cells = (window[1] - window[0]) * (window[3] - window[2])
        if cells / (c * c) > self.MAX_GRAPH_NODES:
            c = int(math.ceil(math.sqrt(cells / self.MAX_GRAPH_NODES)))
        return c

    def _graph_key(self, w, window=None, soft: bool = True, clear=()):
        H, W = self.terrain.shape
        window = tuple(int(v) for v in window) if window is not None else (0, H, 0, W)
        soft = bool(soft and self.terrain_walls)
        return (tuple(np.round(np.asarray(w, dtype=np.float64), 12)), window, soft,
                tuple(tuple(round(float(v), 6) for v in c) for c in clear) if soft else ())

    def graph(self, w, window=None, soft: bool = True, clear=()) -> HolonomicGraph:
        """The graph of weights ``w`` over ``window`` (cached, LRU).  ``clear``: discs
        (x, y, r) of world vehicle-centre positions the query is known to occupy (its
        start and goal), where no soft wall is put: the vehicle is there."""
        key = self._graph_key(w, window, soft, clear)
        _, window, soft, clear = key
        c = self.coarsen_for(window)

        def make():
            sw = None
            if soft:
                sw = self.soft_walls(window, self._soft_stride(window))
                if clear:
                    sw = sw.copy()
                    i0, _, j0, _ = window
                    for cx, cy, r in clear:  # only the disc's bounding box
                        box = self._disc_box(cx, cy, r, window)
                        if box is not None:
                            a0, a1, b0, b1 = box
                            X, Y = _centres(self.terrain, box)
                            sw[a0 - i0:a1 - i0, b0 - j0:b1 - j0] &= np.hypot(X - cx, Y - cy) > r
            rk = (key[0], window, c)
            rates = self._lru(self._rates, rk, lambda: GraphRates.make(
                self.terrain, self.vehicle, self.cost_params, w, window, c))
            return HolonomicGraph(self.terrain, self.vehicle, self.cost_params, w, coarsen=c,
                                  soft_walls=sw, window=window, rates=rates)

        with self._lock:
            return self._lru(self._graphs, key, make)

    def build(self, start, goal, w) -> Heuristic:
        """The :class:`Heuristic` of one query (start, goal world poses; weights)."""
        opt, v = self.options, self.vehicle
        w = np.asarray(w, dtype=np.float64)
        gc = vehicle_centre(*goal, v)
        sc = vehicle_centre(*start, v)
        radius = opt.goal_tolerance_m + 0.5 * v.wheelbase_m * opt.goal_tolerance_rad
        e = math.hypot(start[0] - goal[0], start[1] - goal[1])
        H, W = self.terrain.shape
        full = (0, H, 0, W)
        # the vehicle occupies its start and goal: no soft walls within reach of them
        # (a coarse cell and the goal tolerance around the centres)
        near = radius + 2.0 * math.sqrt(2.0) * max(1.0, self.terrain.resolution_m)
        clear = ((sc[0], sc[1], near), (gc[0], gc[1], near))
        soft_cut = False
        with self._lock:
            grow = 1.0
            while True:
                # Dijkstra stops at a generous bound above the start's straight-line cost;
                # the window holds every cell it can settle (cells beyond read the bound)
                S = ((1.5 * e + 30.0) * GRID_DETOUR + 2.0 * radius) * grow
                # small maps: the whole map, whose graph is shared by every query
                window = full if H * W <= self.SMALL_MAP_CELLS else self._window(sc, gc, S)
                cmap = None
                for soft in ((True, False) if self.terrain_walls else (False,)):
                    # only discs that hold a soft wall make a graph of this query's own;
                    # otherwise the queries share the window's graph
                    cl = self._soft_discs(clear, window) if soft else ()
                    graph = self.graph(w, window, soft, cl)
                    limit = graph.min_rate * (1.5 * e + 30.0) * grow
                    key = (self._graph_key(w, window, soft, cl), tuple(np.round(goal, 9)), round(limit, 6))
                    cmap = self._lru(self._cost_maps, key,
                                     lambda: graph.cost_map(gc, radius, limit))
                    if cmap.reached(*sc):
                        break
                    cmap = None
                if cmap is not None:
                    # the soft-walled map missed the start, the hard-walled one reached it:
                    # terrain the vehicle model rejects everywhere stands between them
                    soft_cut = self.terrain_walls and not soft
                    break
                if window == full:
                    # even the whole map leaves the start beyond the limit: no limit
                    graph = self.graph(w, full, False)
                    cmap = self._lru(self._cost_maps, (self._graph_key(w, full, False), tuple(np.round(goal, 9)), None),
                                     lambda: graph.cost_map(gc, radius))
                    break
                grow *= 2.0
            separated = self._separated(graph, sc, gc)
            slack = opt.goal_tolerance_m + v.min_turning_radius_m * opt.goal_tolerance_rad
            h = Heuristic(cmap, self.rs_table(), w, goal, v, slack, separated=separated,
                          start_centre=sc, goal_centre=gc, ellipse_m=S, leave_rate=float(w[I_L]),
                          goal_radius_m=radius, yaw_tolerance_rad=opt.goal_tolerance_rad,
                          epsilon=opt.epsilon)
            h.soft_cut = soft_cut
            return h

    def _soft_stride(self, window) -> int:
        """Soft walls at every cell of windows up to ``SOFT_FULL_CELLS`` cells, at one
        cell per graph cell beyond."""
        cells = (window[1] - window[0]) * (window[3] - window[2])
        return 1 if cells <= self.SOFT_FULL_CELLS else self.coarsen_for(window)

    def _disc_box(self, cx, cy, r, window):
        """(a0, a1, b0, b1) rows and columns of the disc's bounding box inside the
        window, or None when they do not meet."""
        t = self.terrain
        ox, oy = t.origin_m
        res = t.resolution_m
        i0, i1, j0, j1 = window
        a0, a1 = max(int((cy - r - oy) // res), i0), min(int((cy + r - oy) // res) + 1, i1)
        b0, b1 = max(int((cx - r - ox) // res), j0), min(int((cx + r - ox) // res) + 1, j1)
        return (a0, a1, b0, b1) if a0 < a1 and b0 < b1 else None

    def _soft_discs(self, clear, window):
        """The discs of ``clear`` (x, y, r) in which a soft wall lies (within the window)."""
        stride = self._soft_stride(window)
        out = []
        for cx, cy, r in clear:
            box = self._disc_box(cx, cy, r, window)
            if box is not None and self.soft_walls(box, stride).any():
                out.append((cx, cy, r))
        return tuple(out)

    def _separated(self, graph: HolonomicGraph, sc, gc) -> bool:
        rs_, rg_ = graph.region_of(*sc), graph.region_of(*gc)
        if rs_ == rg_ or rs_ == 0 or rg_ == 0:
            return False
        H, W = self.terrain.shape
        if graph.window == (0, H, 0, W):
            return True  # coarse walls are walls of every fine cell: a true separation
        # the window separates them: ask the whole map (fine cells)
        lab = self.regions()
        (i, j), (k, m) = (self._cell(*sc), self._cell(*gc))
        a, b = lab[i, j], lab[k, m]
        return bool(a != b and a > 0 and b > 0)

    def _cell(self, x, y):
        t = self.terrain
        ox, oy = t.origin_m
        H, W = t.shape
        return (int(np.clip((y - oy) // t.resolution_m, 0, H - 1)),
                int(np.clip((x - ox) // t.resolution_m, 0, W - 1)))
