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
import threading

import numpy as np

from .costs import CostParams, I_F, I_L, I_O, I_U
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
                 n_yaw: int = 72):
        from .analytic import reeds_shepp_lengths

        self.radius_m, self.cell_m, self.n_yaw = radius_m, cell_m, n_yaw
        n = int(round(half_extent_m / cell_m))
        self.n = n
        self.half_extent_m = n * cell_m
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


def reeds_shepp_table(radius_m: float, cell_m: float = 0.5) -> ReedsSheppTable:
    """Process-wide cache of lookup tables (goal-independent)."""
    key = (round(radius_m, 9), round(cell_m, 9))
    with _rs_lock:
        if key not in _rs_cache:
            _rs_cache[key] = ReedsSheppTable(radius_m, cell_m)
        return _rs_cache[key]


def cell_rates(terrain: Terrain, vehicle: Vehicle, params: CostParams, weights) -> tuple[np.ndarray, np.ndarray]:
    """(rate (H, W), wall (H, W) bool) for **vehicle-centre** positions.

    ``rate`` is a lower bound of the weighted cost per metre for a vehicle whose centre
    lies anywhere in the cell: w_l + w_u U_min + w_o k_o g_o(d_max) + w_f k_f g_f(d_max),
    the minimum of U over the cell's 3 x 3 neighbourhood (bilinear values lie between
    centres) and the distances at their largest inside the cell.  ``wall`` marks cells
    where every pose collides for certain: an obstacle cell centre within the collision
    rectangle's inscribed disc (radius W/2 + d_safe around the centre), or a full-circle
    hazard's lethal radius."""
    from scipy import ndimage

    w = np.asarray(weights, dtype=np.float64)
    res = terrain.resolution_m
    half_diag = 0.5 * math.sqrt(2) * res
    rate = np.full(terrain.shape, w[I_L])
    if w[I_U] > 0 and np.any(terrain.uncertainty > 0):
        umin = ndimage.grey_erosion(terrain.uncertainty, size=(3, 3), mode="nearest")
        rate += w[I_U] * umin
    dist = terrain.obstacle_distance_m.astype(np.float64)
    if w[I_O] > 0 and params.obstacle_gain > 0:
        dmax = dist + half_diag
        lb, A = params.obstacle_near_m, params.obstacle_risk_A
        go = np.where(dmax < lb, A, 1.0 / (np.maximum(dmax - lb, 0.0) ** 3 + 1.0 / A))
        rate += w[I_O] * params.obstacle_gain * go
    wall = terrain.blocked != 0
    wall |= dist + half_diag < vehicle.collision_half_width_m
    if terrain.hazards:
        xs, ys = terrain.cell_centres()
        X, Y = np.meshgrid(xs, ys)
        for h in terrain.hazards:
            if h.sector_half_width_rad < math.pi:
                continue  # a sector hazard gives no bound valid for every heading
            d = np.hypot(X - h.x_m, Y - h.y_m)
            wall |= d + half_diag < h.lethal_radius_m
            if w[I_F] > 0 and params.hazard_gain > 0:
                dmax = d + half_diag
                g = 1.0 / (np.maximum(dmax - h.lethal_radius_m, 0) + 1.0 / params.hazard_risk_F)
                rate += w[I_F] * params.hazard_gain * np.where(dmax < h.general_radius_m, g, 0.0)
    return rate, wall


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


class HolonomicGraph:
    """The grid graph of the cost map for one terrain, vehicle and weight vector (built
    once per weight vector); :meth:`cost_map` runs one backwards Dijkstra.

    The graph may be coarser than the terrain by an integer ``coarsen`` factor: a
    coarse cell's rate is the minimum of its cells' rates and it is a wall only when all
    of its cells are, so the cost-to-go stays a lower bound (default: cells of about
    1 m, four times fewer nodes than a 0.5 m map, for a ~4x faster Dijkstra)."""

    def __init__(self, terrain: Terrain, vehicle: Vehicle, params: CostParams, weights,
                 coarsen: int | None = None, soft_walls: np.ndarray | None = None):
        from scipy.sparse import csr_matrix

        self.terrain = terrain
        fine_rate, fine_wall = cell_rates(terrain, vehicle, params, weights)
        # soft walls (cells where no sampled heading is valid) block the Dijkstra but are
        # not certain, so the search may still enter them (see HolonomicCostMap)
        self.soft = None
        c = coarsen if coarsen is not None else max(1, int(round(1.0 / terrain.resolution_m)))
        self.c = c
        rate = _block_reduce(fine_rate, c, np.min, np.inf)
        # a coarse cell is a hard wall only when all its cells are (a lower bound stays
        # one), and a soft wall when any of its cells is (thin ridges must not leak)
        wall = _block_reduce(fine_wall, c, np.all, True)
        from scipy import ndimage

        # connected regions of the hard-wall-free grid (8-connected): vehicle centres in
        # different regions cannot reach each other (the centre moves continuously and
        # cannot enter a cell where every pose collides)
        self.regions, _ = ndimage.label(~wall, structure=np.ones((3, 3)))
        if soft_walls is not None:
            self.soft = np.asarray(soft_walls, dtype=bool) & ~fine_wall
            wall = wall | _block_reduce(self.soft, c, np.any, False)
            fine_wall = fine_wall | self.soft
        rate = np.where(np.isfinite(rate), rate, fine_rate.max())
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
        self.fine_wall = fine_wall
        self.min_rate = float(rate[~wall].min()) if np.any(~wall) else float(rate.min())
        self.base_rate = float(np.asarray(weights, dtype=np.float64)[I_L])
        self.turn_factor = turn_factor(vehicle)

    def coarse_cell(self, x, y) -> tuple[int, int]:
        """(row, column) of the coarse cell holding world point (x, y), clamped."""
        ox, oy = self.terrain.origin_m
        Hc, Wc = self.rate.shape
        return (int(np.clip((y - oy) // self.res, 0, Hc - 1)),
                int(np.clip((x - ox) // self.res, 0, Wc - 1)))

    def region_of(self, x, y) -> int:
        """Region label of the coarse cell holding world point (x, y) (0 = a wall)."""
        return int(self.regions[self.coarse_cell(x, y)])

    def cost_map(self, goal_xy, goal_radius_m: float, limit: float = np.inf) -> "HolonomicCostMap":
        """Cost-to-go towards the vehicle-centre position ``goal_xy``."""
        return HolonomicCostMap(self, goal_xy, goal_radius_m, limit)


class HolonomicCostMap:
    """Dijkstra cost-to-go to one goal over the graph (the paper's heuristic cost map),
    expanded back to the terrain's cells in ``cost_to_go`` (H, W).

    With a finite ``limit`` the search stops there and every cell beyond it reads
    ``limit`` (still a lower bound of its true cost-to-go)."""

    def __init__(self, graph: HolonomicGraph, goal_xy, goal_radius_m: float, limit: float = np.inf):
        from scipy.sparse.csgraph import dijkstra

        terrain = graph.terrain
        self.terrain = terrain
        Hc, Wc = graph.rate.shape
        res, c = graph.res, graph.c
        ox, oy = terrain.origin_m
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
        self.graph = graph
        self.reached_mask = np.isfinite(d)  # coarse cells the Dijkstra settled
        if np.isfinite(limit):
            d[~np.isfinite(d)] = lim
        # a pose anywhere in a coarse cell: up to one cell diagonal at the open-ground
        # rate (a constant, so that adding an obstacle can never lower the map)
        d = np.maximum(d / GRID_DETOUR - graph.base_rate * math.sqrt(2) * res, 0.0)
        d *= graph.turn_factor
        H, W = terrain.shape
        fine = np.repeat(np.repeat(d, c, axis=0), c, axis=1)[:H, :W]
        if graph.soft is not None and graph.soft.any():
            # a soft-wall cell reads the cheapest finite value around it, never inf
            from scipy import ndimage

            fin = np.where(np.isfinite(fine), fine, np.inf)
            around = ndimage.grey_erosion(fin, size=(2 * c + 1, 2 * c + 1), mode="nearest")
            fine = np.where(graph.soft & ~np.isfinite(fine), around, fine)
            hard = graph.fine_wall & ~graph.soft
        else:
            hard = graph.fine_wall
        fine = np.where(hard, np.inf, fine)
        self.cost_to_go = np.ascontiguousarray(fine)  # inf on walls (and unreachable cells)

    def reached(self, x, y) -> bool:
        """Whether the Dijkstra settled the coarse cell of world point (x, y) within its
        limit (False: the cell reads the limit, or is unreachable)."""
        return bool(self.reached_mask[self.graph.coarse_cell(x, y)])


def _vehicle_centre(x, y, yaw, vehicle: Vehicle):
    h = 0.5 * vehicle.wheelbase_m
    return x + h * np.cos(yaw), y + h * np.sin(yaw)


class Heuristic:
    """h of one query: ``h(xl, yl, yaw) -> (n,)`` for map-local rear-axle poses,
    max(h_rs, h_hol) in cost units (the module docstring).

    Attributes:
        cost_map: the :class:`HolonomicCostMap` (h_hol).
        separated: True when hard walls separate the start's region from the goal's.
        open_rate: the cheapest weighted cost per metre on open ground (w_l).
    """

    def __init__(self, cost_map: "HolonomicCostMap", rs: ReedsSheppTable, weights, goal,
                 vehicle: Vehicle, slack_m: float, separated: bool = False):
        self.cost_map, self.rs = cost_map, rs
        self.separated = separated
        terrain = cost_map.terrain
        w = np.asarray(weights, dtype=np.float64)
        self.wl = float(w[I_L])
        self.open_rate = self.wl
        self.slack = slack_m
        ox, oy = terrain.origin_m
        gxw, gyw, self.gyaw = (float(v) for v in goal)
        self.gx_l, self.gy_l = gxw - ox, gyw - oy
        self.c, self.s = math.cos(self.gyaw), math.sin(self.gyaw)
        self.half = 0.5 * vehicle.wheelbase_m
        self.inv_res = 1.0 / terrain.resolution_m
        self.H, self.W = terrain.shape
        self.hol_flat = cost_map.cost_to_go.ravel()
        self.reach = rs.half_extent_m * math.sqrt(2.0)  # beyond it the table is Euclidean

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
        # the cost map is over vehicle-centre positions
        H, W, half, inv = self.H, self.W, self.half, self.inv_res
        i = np.minimum(((yl + half * np.sin(yaw)) * inv).astype(np.int64), H - 1)
        j = np.minimum(((xl + half * np.cos(yaw)) * inv).astype(np.int64), W - 1)
        return np.maximum(h_rs, self.hol_flat[np.maximum(i, 0) * W + np.maximum(j, 0)])


class HeuristicBuilder:
    """Per-planner maker of :class:`Heuristic` objects: it owns what queries share (the
    soft walls, a graph per weight vector, cost maps per goal, the Reeds-Shepp table) and
    is safe to call from several threads.

    Args:
        evaluator: the path evaluator (soft walls are the vehicle model's verdict).
        vehicle, cost_params: as the planner's.
        options: the search's :class:`~adp_ti.search.SearchOptions`.
        terrain_walls: compute soft walls (see :meth:`soft_walls`).
    """

    SOFT_WALL_HEADINGS = 24
    SOFT_WALL_POSE_BUDGET = 24_000_000  # ~1 min of path-kernel work on 2 cores

    def __init__(self, evaluator, vehicle: Vehicle, cost_params: CostParams, options,
                 terrain_walls: bool = True):
        self.ev, self.terrain = evaluator, evaluator.terrain
        self.vehicle, self.cost_params, self.options = vehicle, cost_params, options
        self.terrain_walls = terrain_walls
        self._soft_walls = None
        self._graphs: dict = {}
        self._cost_maps: dict = {}
        self._rs = None
        self._lock = threading.RLock()

    def rs_table(self) -> ReedsSheppTable:
        if self._rs is None:
            self._rs = reeds_shepp_table(self.vehicle.min_turning_radius_m,
                                         min(0.5, self.terrain.resolution_m))
        return self._rs

    def graph(self, w, soft: bool = True):
        key = (tuple(np.round(w, 12)), soft)
        with self._lock:
            g = self._graphs.get(key)
            if g is None:
                if len(self._graphs) > 8:
                    self._graphs.clear()
                    self._cost_maps.clear()
                g = self._graphs[key] = HolonomicGraph(
                    self.terrain, self.vehicle, self.cost_params, w,
                    soft_walls=self.soft_walls() if soft else None)
            return key, g

    def soft_walls(self):
        """(H, W) bool: cells where a vehicle whose **centre** is at the cell centre is
        invalid for every one of 24 headings (the vehicle model's verdict, from the path
        evaluator), or None when disabled.  Maps of more than a million cells sample fewer
        headings (down to 8); beyond 3 million cells soft walls are skipped (a warning)."""
        if not self.terrain_walls:
            return None
        with self._lock:
            if self._soft_walls is None:
                self._soft_walls = self._compute_soft_walls()
            return self._soft_walls

    def _compute_soft_walls(self):
        t = self.terrain
        cells = t.height * t.width
        # a budget of poses keeps large maps from spending minutes here: fewer
        # headings first (down to 8), then no soft walls at all
        n = int(min(self.SOFT_WALL_HEADINGS, self.SOFT_WALL_POSE_BUDGET // max(cells, 1)))
        if n < 8:
            import warnings

            warnings.warn(f"terrain walls skipped: {cells:,} cells exceed the budget of "
                          f"{self.SOFT_WALL_POSE_BUDGET:,} poses (pass terrain_walls=False "
                          "to silence this)", RuntimeWarning, stacklevel=4)
            self.terrain_walls = False
            return None
        xs, ys = t.cell_centres()
        X, Y = np.meshgrid(xs, ys)
        invalid = np.ones(t.shape, dtype=bool)
        flat_x, flat_y = X.ravel(), Y.ravel()
        chunk = max(1, 400_000 // n)
        inv = invalid.ravel()
        half = 0.5 * self.vehicle.wheelbase_m
        for a in range(0, flat_x.size, chunk):
            sl = slice(a, a + chunk)
            m = flat_x[sl].size
            poses = np.empty((m * n, 3))
            yaw = np.tile(np.arange(n) * (2 * math.pi / n) - math.pi, m)
            poses[:, 0] = np.repeat(flat_x[sl], n) - half * np.cos(yaw)
            poses[:, 1] = np.repeat(flat_y[sl], n) - half * np.sin(yaw)
            poses[:, 2] = yaw
            ok = self.ev.evaluate_path(poses).valid.reshape(m, n)
            inv[sl] = ~ok.any(axis=1)
        return invalid

    def prepare(self, weights=None) -> None:
        """Per-planner work now: soft walls, the RS table and (given weights) the graph."""
        self.soft_walls()
        self.rs_table()
        if weights is not None:
            self.graph(weights, True)

    def cost_map(self, start, goal, w) -> "HolonomicCostMap":
        """The cost map towards ``goal`` (cached).  Soft walls are heuristic: when they
        cut the start off from the goal, the map is rebuilt from the hard walls only, so
        that a misjudged ridge never leaves the search without guidance."""
        opt, v = self.options, self.vehicle
        centre = _vehicle_centre(*goal, v)
        radius = opt.goal_tolerance_m + 0.5 * v.wheelbase_m * opt.goal_tolerance_rad
        s_centre = _vehicle_centre(*start, v)
        euclid = math.hypot(start[0] - goal[0], start[1] - goal[1])
        with self._lock:
            for soft in ((True, False) if self.terrain_walls else (False,)):
                wkey, graph = self.graph(w, soft)
                # Dijkstra stops at a generous bound above the start's straight-line
                # cost; cells beyond read the bound (still a lower bound of their cost).
                limit = graph.min_rate * (1.5 * euclid + 30.0)
                ckey = (wkey, tuple(np.round(goal, 9)), round(limit, 6))
                cmap = self._cost_maps.get(ckey)
                if cmap is None:
                    if len(self._cost_maps) > 32:
                        self._cost_maps.clear()
                    cmap = self._cost_maps[ckey] = graph.cost_map(centre, radius, limit)
                if cmap.reached(*s_centre):
                    return cmap
            # the start lies beyond the limit even without soft walls: no limit
            ckey = (wkey, tuple(np.round(goal, 9)), None)
            cmap = self._cost_maps.get(ckey)
            if cmap is None:
                cmap = self._cost_maps[ckey] = graph.cost_map(centre, radius)
            return cmap

    def build(self, start, goal, w) -> Heuristic:
        """The :class:`Heuristic` of one query (start, goal world poses; weights)."""
        opt, v = self.options, self.vehicle
        cmap = self.cost_map(start, goal, w)
        _, graph = self.graph(w)
        rs_ = graph.region_of(*_vehicle_centre(*start, v))
        rg_ = graph.region_of(*_vehicle_centre(*goal, v))
        slack = opt.goal_tolerance_m + v.min_turning_radius_m * opt.goal_tolerance_rad
        return Heuristic(cmap, self.rs_table(), w, goal, v, slack,
                         separated=rs_ != rg_ and rs_ > 0 and rg_ > 0)
