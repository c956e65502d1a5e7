"""The per-planner maker of query heuristics: windows, soft-wall tiles, graph and
cost-map caches."""

from __future__ import annotations

import math
import threading

import numpy as np

from ..model.costs import CostParams, I_L, I_S
from ..model.geometry import vehicle_centre
from ..evaluation.softwalls import DEFAULT_HEADINGS
from ..model.vehicle import Vehicle
from .graph import GRID_DETOUR, HolonomicGraph
from .heuristic import Heuristic
from .rates import GraphRates, _block_reduce, _centres, far_walls, hard_walls, length_factor
from .rs_table import ReedsSheppTable, reeds_shepp_table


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
    #: Queries whose ellipse window would exceed this many cells take the regional
    #: heuristic (:meth:`_build_regional`): the window's layers only in a box of
    #: ``NEAR_CELLS`` cells around the goal, walls of the raw heights beyond.
    REGIONAL_CELLS = 16_000_000
    NEAR_CELLS = 1_000_000
    #: The regional heuristic's ellipse: |p - s| + |p - g| <= (spread e + 60 m) x the grid
    #: detour (the window heuristic's is 1.5 e + 30 m): a path that strays farther reads
    #: the leaving bound; the window's raw heights are the regional set-up's main cost.
    REGIONAL_SPREAD = 1.15
    CACHE = 8

    def __init__(self, evaluator, vehicle: Vehicle, cost_params: CostParams, options,
                 terrain_walls: bool = True):
        self.ev, self.terrain = evaluator, evaluator.terrain
        self.vehicle, self.cost_params, self.options = vehicle, cost_params, options
        self.terrain_walls = terrain_walls
        H, W = self.terrain.shape
        # soft walls by TILE x TILE tile: (ti, tj) -> bool array, only for tiles that hold
        # one (a big map's builder holds what its queries asked for, not the map)
        self._soft: dict = {}
        T = self.TILE
        self._soft_done = np.zeros((-(-H // T), -(-W // T)), dtype=np.int32)  # stride done (0 none)
        self._graphs: dict = {}
        self._rates: dict = {}  # (weights, window, coarsen) -> GraphRates
        self._cost_maps: dict = {}
        self._rs = None
        self._regions = None
        self._plane_limit = None
        self._lock = threading.RLock()
        self.soft_cells_evaluated = 0

    # ---- shared pieces -------------------------------------------------------------------
    def rs_table(self) -> ReedsSheppTable:
        """The Reeds-Shepp table of the planner's options: plain lengths (a lower bound)
        at epsilon = 1, and with epsilon > 1 lengths penalised as the search counts them
        (reverse metres times ``reverse_penalty``; forward only: Dubins lengths), which
        tells the inflated search that a reverse approach is dear."""
        if self._rs is None:
            opt = self.options
            pen = 1.0
            if opt.epsilon > 1.0:
                pen = math.inf if getattr(opt, "forward_only", False) else float(getattr(opt, "reverse_penalty", 1.0))
            self._rs = reeds_shepp_table(self.vehicle.min_turning_radius_m,
                                         min(0.5, self.terrain.resolution_m), pen)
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
        model's verdict, :mod:`adp_ti.evaluation.softwalls`).  With
        ``stride`` s > 1 only the cells whose row and column are s // 2 modulo s are
        evaluated (the others read False)."""
        if not self.terrain_walls:
            return None
        return self._layer(None, window, stride)

    def adopt_soft_walls(self, soft) -> bool:
        """Take the whole map's soft walls computed by another builder of the same terrain,
        vehicle and cost parameters (its :meth:`soft_walls`, e.g. in the process that
        started this one) instead of computing them here; ``soft``: (H, W) bool.  Returns
        False, and keeps nothing, when soft walls are off."""
        if not self.terrain_walls:
            return False
        soft = np.asarray(soft)
        shape = tuple(self.terrain.shape)
        if soft.shape != shape or soft.dtype != np.bool_:
            from ..errors import ConfigError

            raise ConfigError(f"the soft walls to adopt must be a {shape} bool array (the "
                              f"same terrain's soft_walls()), got {soft.shape} {soft.dtype}")
        T = self.TILE
        with self._lock:
            self._soft.clear()
            for ti, tj in np.argwhere(_block_reduce(soft, T, np.any, False)).tolist():
                self._soft[(ti, tj)] = soft[ti * T:(ti + 1) * T, tj * T:(tj + 1) * T].copy()
            self._soft_done[...] = 1
        return True

    def _layer(self, layer, window, stride):
        """The soft walls over ``window`` (``layer`` None), assembled from their tiles,
        the tiles computed first where they are not yet."""
        H, W = self.terrain.shape
        i0, i1, j0, j1 = window if window is not None else (0, H, 0, W)
        T = self.TILE
        with self._lock:
            done = self._soft_done[i0 // T:-(-i1 // T), j0 // T:-(-j1 // T)]
            todo = np.argwhere((done != 1) & (done != stride))
            if todo.size:
                self._compute_tiles(todo + (i0 // T, j0 // T), stride)
            if layer is not None:
                return layer[i0:i1, j0:j1]
            out = np.zeros((i1 - i0, j1 - j0), dtype=bool)
            for (ti, tj), a in self._soft.items():
                r0, c0 = ti * T, tj * T
                if r0 >= i1 or r0 + T <= i0 or c0 >= j1 or c0 + T <= j0:
                    continue
                a0, a1 = max(r0, i0), min(r0 + a.shape[0], i1)
                b0, b1 = max(c0, j0), min(c0 + a.shape[1], j1)
                out[a0 - i0:a1 - i0, b0 - j0:b1 - j0] = a[a0 - r0:a1 - r0, b0 - c0:b1 - c0]
            return out

    #: Cells per soft-wall kernel launch (the tiles of a window are batched).
    SOFT_BATCH = 1 << 20

    def _compute_tiles(self, tiles, stride):
        """Soft walls of the (ti, tj) tiles, all their cells in a few launches."""
        t, T = self.terrain, self.TILE
        H, W = t.shape
        rows, cols, parts = [], [], []
        for ti, tj in tiles.tolist():
            r = np.arange(ti * T, min((ti + 1) * T, H))
            c = np.arange(tj * T, min((tj + 1) * T, W))
            if stride > 1:
                r, c = r[r % stride == stride // 2], c[c % stride == stride // 2]
            self._soft.pop((ti, tj), None)
            self._soft_done[ti, tj] = stride
            if r.size and c.size:
                I, J = np.meshgrid(r, c, indexing="ij")
                rows.append(I.ravel())
                cols.append(J.ravel())
                parts.append((ti, tj, r.size, c.size))
        if not rows:
            return
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        soft = np.empty(rows.size, dtype=bool)
        for a in range(0, rows.size, self.SOFT_BATCH):
            sl = slice(a, a + self.SOFT_BATCH)
            soft[sl] = self._soft_cells(rows[sl], cols[sl])
        # keep the tiles that hold a soft wall
        o = 0
        for ti, tj, nr, nc in parts:
            n = nr * nc
            v = soft[o:o + n]
            if v.any():
                a = np.zeros((min((ti + 1) * T, H) - ti * T, min((tj + 1) * T, W) - tj * T), dtype=bool)
                a[(rows[o:o + n] - ti * T), (cols[o:o + n] - tj * T)] = v
                self._soft[(ti, tj)] = a
            o += n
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
                stride = self._soft_stride(window)
                sw = self._clear_discs(self.soft_walls(window, stride), window, clear)
            rk = (key[0], window, c)
            rates = self._lru(self._rates, rk, lambda: GraphRates.make(
                self.terrain, self.vehicle, self.cost_params, w, window, c))
            # a query's own graph (soft walls cleared around its ends) derives from the
            # window's shared one
            base = self.graph(w, window, soft, ()) if (soft and clear) else None
            return HolonomicGraph(self.terrain, self.vehicle, self.cost_params, w, coarsen=c,
                                  soft_walls=sw, window=window, rates=rates, base=base)

        with self._lock:
            return self._lru(self._graphs, key, make)

    def build(self, start, goal, w) -> Heuristic:
        """The :class:`Heuristic` of one query (start, goal world poses; weights)."""
        opt, v = self.options, self.vehicle
        w = np.asarray(w, dtype=np.float64)
        # the cost map's weights: at epsilon = 1 the cornering bound (Heuristic) claims
        # the steering term, so the cost map must not also spend it on the centre's
        # extra travel (length_factor then falls back to the turn factor)
        wg = w.copy()
        if opt.epsilon <= 1.0:
            wg[I_S] = 0.0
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
        S0 = (1.5 * e + 30.0) * GRID_DETOUR + 2.0 * radius
        if H * W > self.SMALL_MAP_CELLS and _cells(self._window(sc, gc, S0)) > self.REGIONAL_CELLS:
            S1 = (self.REGIONAL_SPREAD * e + 60.0) * GRID_DETOUR + 2.0 * radius
            return self._build_regional(start, goal, w, wg, sc, gc, radius, clear, S1)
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
                    graph = self.graph(wg, window, soft, cl)
                    limit = graph.min_rate * (1.5 * e + 30.0) * grow
                    key = (self._graph_key(wg, window, soft, cl), tuple(np.round(goal, 9)), round(limit, 6))
                    cmap = self._lru(self._cost_maps, key,
                                     lambda: graph.cost_map(gc, radius, limit))
                    if cmap.reached(*sc):
                        break
                    cmap = None
                if cmap is not None:
                    if self.terrain_walls and not soft:
                        # the soft-walled map missed the start within its limit, the
                        # hard-walled one reached it: a detour longer than the limit (a
                        # ridge's pass far off), or terrain the vehicle model rejects
                        # everywhere between them.  The whole map's soft-walled graph,
                        # without a limit, tells which.
                        cl = self._soft_discs(clear, full)
                        whole = self.graph(wg, full, True, cl)
                        key = (self._graph_key(wg, full, True, cl), tuple(np.round(goal, 9)), None)
                        found = self._lru(self._cost_maps, key, lambda: whole.cost_map(gc, radius))
                        if found.reached(*sc):
                            graph, cmap, window, soft = whole, found, full, True
                    soft_cut = self.terrain_walls and not soft
                    break
                if window == full:
                    # even the whole map leaves the start beyond the limit: no limit
                    graph = self.graph(wg, full, False)
                    cmap = self._lru(self._cost_maps, (self._graph_key(wg, full, False), tuple(np.round(goal, 9)), None),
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

    #: Plane bands of the slope-limit calibration (:meth:`plane_slope_limit`), per pass.
    PLANE_BANDS = 96

    def plane_slope_limit(self) -> float:
        """The steepest plane (rise over run) on which a vehicle whose centre is at a
        cell's centre is valid at one of the soft walls' sampled headings, by the
        vehicle model itself: the planner's evaluator kind on a map of plane bands of
        rising slope (each wide enough to hold the vehicle), 96 slopes in [0, 3], then 96
        in the bracket that holds the limit (the lower end kept: steps of about 3e-4).
        Computed once per builder."""
        if self._plane_limit is None:
            from ..model.terrain import Terrain

            t, v = self.terrain, self.vehicle
            res = t.resolution_m
            reach = math.hypot(0.5 * v.wheelbase_m + max(v.front_overhang_m, v.rear_overhang_m),
                               0.5 * max(v.width_m, v.track_m + v.wheel_width_m))
            band = max(4, int(math.ceil(2.5 * reach / res)))  # cells across a band
            lo, hi = 0.0, 3.0
            for _ in range(2):
                n = self.PLANE_BANDS
                slopes = np.linspace(lo, hi, n)
                y = (np.arange(band) + 0.5) * res
                elev = np.concatenate([np.tile((sl * y)[:, None], (1, band)) for sl in slopes], axis=1)
                plane = Terrain(elevation=elev.astype(np.float32), resolution_m=res, name="plane bands")
                ev = type(self.ev)(plane, v, cost_params=self.cost_params, _checked=True)
                walled = np.asarray(ev.soft_walls(np.full(n, band // 2), band // 2 + band * np.arange(n),
                                                  DEFAULT_HEADINGS), dtype=bool)
                first = int(np.argmax(walled)) if walled.any() else n
                if first == 0:
                    lo = hi = 0.0
                    break
                lo, hi = float(slopes[first - 1]), float(slopes[min(first, n - 1)])
                if first == n:
                    break  # valid on every plane tried: no slope walls below the bracket
            self._plane_limit = lo
        return self._plane_limit

    def _build_regional(self, start, goal, w, wg, sc, gc, radius, clear, S) -> Heuristic:
        """The heuristic of a query whose ellipse window exceeds ``REGIONAL_CELLS`` cells
        (a long query on a big map): the window's graph at its coarse cells, made
        without the window's tiles.

        * Around the goal, a **box** of about ``NEAR_CELLS`` cells (whole coarse cells)
          has the window heuristic's layers: minimum rates, hard walls, and soft walls
          (the vehicle model at the coarse cells' centres), so the approach to the goal
          is guided as on a small map.
        * Beyond it the rate is the open-ground floor w_l (a lower bound of every cell's
          rate), there are no hard walls (obstacles are not read there), and the soft
          walls are :func:`~.rates.far_walls` of the raw measured heights: ground steeper
          at a coarse cell's sampled centre than the steepest plane the vehicle model
          holds (:meth:`plane_slope_limit`), and the edges of steps the object filter
          would call obstacles.  On the 2 km hills (the model walls a fifth of the coarse
          cells) they wall 3.1 % more of them and miss 0.002 %.
        Everything else is the window heuristic's: the Dijkstra from the goal with its
        limit, the leaving bound, soft walls cleared when they cut the start off (then
        ``soft_cut``), and ``separated`` only when the box's hard walls enclose the goal
        inside the window."""
        opt, v = self.options, self.vehicle
        t = self.terrain
        H, W = t.shape
        res = t.resolution_m
        e = math.hypot(start[0] - goal[0], start[1] - goal[1])
        window = self._window(sc, gc, S)
        c = self.coarsen_for(window)
        i0, i1, j0, j1 = window
        Hc, Wc = -(-(i1 - i0) // c), -(-(j1 - j0) // c)
        ox, oy = t.origin_m
        # the goal's box, in whole coarse cells of the window
        gi = int(np.clip((gc[1] - oy) / res - i0, 0, i1 - i0 - 1)) // c
        gj = int(np.clip((gc[0] - ox) / res - j0, 0, j1 - j0 - 1)) // c
        half = max(1, int(math.ceil(0.5 * math.sqrt(self.NEAR_CELLS) / c)))
        bi0, bi1 = max(0, gi - half), min(Hc, gi + half + 1)
        bj0, bj1 = max(0, gj - half), min(Wc, gj + half + 1)
        box = (i0 + bi0 * c, min(i1, i0 + bi1 * c), j0 + bj0 * c, min(j1, j0 + bj1 * c))
        wl = float(wg[I_L])
        with self._lock:
            near = GraphRates.make(t, v, self.cost_params, wg, box, c)
            rate = np.full((Hc, Wc), wl * length_factor(v, wg))
            hard = np.zeros((Hc, Wc), dtype=bool)
            rate[bi0:bi1, bj0:bj1] = near.rate
            hard[bi0:bi1, bj0:bj1] = near.hard
            rates = GraphRates(window, c, np.broadcast_to(np.zeros(1, dtype=bool), (i1 - i0, j1 - j0)),
                               rate, hard)
            far = None
            if self.terrain_walls:
                from ..io.common import obstacle_height_m

                k = max(1, int(round(0.25 * (v.wheelbase_m + v.track_m) / res)))
                far = far_walls(t, window, c, k, self.plane_slope_limit(), obstacle_height_m(v),
                                math.tan(v.max_pitch_rad))
            cmap = graph = None
            soft_cut = False
            for soft in ((True, False) if self.terrain_walls else (False,)):
                cs = None
                if soft:
                    # the vehicle occupies its start and goal: no soft walls there, in the
                    # box's cells and in the far field's coarse ones
                    cs = far.copy()
                    sw = self._clear_discs(self.soft_walls(box, c), box, clear)
                    cs[bi0:bi1, bj0:bj1] = _block_reduce(sw & ~near.fine_wall, c, np.any, False)
                    for cx, cy, r in clear:
                        ci = int(np.clip((cy - oy) / res - i0, 0, i1 - i0 - 1)) // c
                        cj = int(np.clip((cx - ox) / res - j0, 0, j1 - j0 - 1)) // c
                        k = int(math.ceil(r / (c * res)))
                        cs[max(0, ci - k):ci + k + 1, max(0, cj - k):cj + k + 1] = False
                graph = HolonomicGraph(t, v, self.cost_params, wg, coarsen=c, window=window, rates=rates,
                                       coarse_soft=cs)
                limit = graph.min_rate * (self.REGIONAL_SPREAD * e + 60.0)
                cmap = graph.cost_map(gc, radius, limit)
                if cmap.reached(*sc):
                    break
                soft_cut = self.terrain_walls and soft
            lab = graph.regions
            rs_, rg_ = graph.region_of(*sc), graph.region_of(*gc)
            # hard walls are only the box's, certain collisions: a region of the goal's
            # that reaches no side of the window inside the map is walled in
            separated = bool(rs_ != rg_ and rs_ > 0 and rg_ > 0
                             and not _label_on_inner_side(lab, rg_, window, (H, W)))
            slack = opt.goal_tolerance_m + v.min_turning_radius_m * opt.goal_tolerance_rad
            h = Heuristic(cmap, self.rs_table(), w, goal, v, slack, separated=separated,
                          start_centre=sc, goal_centre=gc, ellipse_m=S, leave_rate=float(w[I_L]),
                          goal_radius_m=radius, yaw_tolerance_rad=opt.goal_tolerance_rad,
                          epsilon=opt.epsilon)
            h.soft_cut = soft_cut and not separated
            h.regional = True
            return h

    def _soft_stride(self, window) -> int:
        """Soft walls at every cell of windows up to ``SOFT_FULL_CELLS`` cells, at one
        cell per graph cell beyond."""
        cells = (window[1] - window[0]) * (window[3] - window[2])
        return 1 if cells <= self.SOFT_FULL_CELLS else self.coarsen_for(window)

    def _clear_discs(self, sw, window, clear):
        """``sw`` (soft walls over ``window``, the caller's own array) with the cells whose
        centres lie in the discs ``clear`` (x, y, r) cleared, in place."""
        i0, _, j0, _ = window
        for cx, cy, r in clear:  # only the disc's bounding box
            box = self._disc_box(cx, cy, r, window)
            if box is not None:
                a0, a1, b0, b1 = box
                X, Y = _centres(self.terrain, box)
                sw[a0 - i0:a1 - i0, b0 - j0:b1 - j0] &= ~(np.hypot(X - cx, Y - cy) <= r)
        return sw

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
        """The discs of ``clear`` (x, y, r) in which a soft wall lies (within the
        window)."""
        stride = self._soft_stride(window)
        out = []
        for cx, cy, r in clear:
            box = self._disc_box(cx, cy, r, window)
            if box is None:
                continue
            if self.soft_walls(box, stride).any():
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


def _cells(window) -> int:
    return (window[1] - window[0]) * (window[3] - window[2])


def _inner_sides(box, shape):
    """Which sides of a window are inside the map (not the map's own edges): bottom
    row, top row, left column, right column."""
    i0, i1, j0, j1 = box
    H, W = shape
    return i0 > 0, i1 < H, j0 > 0, j1 < W


def _edge_cells(a: np.ndarray, sides) -> np.ndarray:
    """The values of the coarse cells along the inner sides of a window."""
    bottom, top, left, right = sides
    parts = [a[0, :]] if bottom else []
    if top:
        parts.append(a[-1, :])
    if left:
        parts.append(a[:, 0])
    if right:
        parts.append(a[:, -1])
    return np.concatenate(parts) if parts else np.zeros(0, dtype=a.dtype)


def _label_on_inner_side(lab: np.ndarray, label: int, box, shape) -> bool:
    return bool(np.any(_edge_cells(lab, _inner_sides(box, shape)) == label))
