"""The backwards Dijkstra over the cost-map graph: one goal's cost-to-go (the paper's
heuristic cost map), read for fine cells with soft walls and hard walls applied."""

from __future__ import annotations

import math

import numpy as np

from .rates import GRID_DETOUR  # the graph (adp_ti.heuristics.graph) makes cost maps: not imported


class HolonomicCostMap:
    """Dijkstra cost-to-go to one goal over the graph (the paper's heuristic cost map).

    ``coarse`` holds the values over the graph's coarse cells of its window (inf on
    hard walls of the graph); :meth:`lookup` reads them for fine cells (inf on the fine
    hard walls, the cheapest value around on soft walls) and ``cost_to_go`` expands them
    to the terrain's cells (for tests and figures).

    With a finite ``limit`` the search stops there and every cell beyond it reads
    ``limit`` (still a lower bound of its true cost-to-go, see :class:`Heuristic` for
    windows smaller than the map)."""

    def __init__(self, graph, goal_xy, goal_radius_m: float, limit: float = np.inf):
        from scipy.sparse.csgraph import dijkstra

        self.terrain = graph.terrain
        self.graph = graph
        self.goal_xy, self.goal_radius_m, self.limit = tuple(goal_xy), float(goal_radius_m), float(limit)
        Hc, Wc = graph.rate.shape
        res = graph.res
        ox, oy = graph.origin()
        reach = goal_radius_m + 0.5 * math.sqrt(2) * res
        seeds = _seeds(graph, goal_xy, reach)
        if seeds.size == 0:
            i = int(np.clip((goal_xy[1] - oy) // res, 0, Hc - 1))
            j = int(np.clip((goal_xy[0] - ox) // res, 0, Wc - 1))
            seeds = np.array([i * Wc + j])
        lim = limit * GRID_DETOUR if np.isfinite(limit) else np.inf
        d = dijkstra(graph.graph, directed=True, indices=seeds, min_only=True, limit=lim)
        d = d.reshape(Hc, Wc)
        self.reached_mask = np.isfinite(d)  # coarse cells the Dijkstra settled
        if np.isfinite(limit):
            d[~self.reached_mask] = lim
        # a pose anywhere in a coarse cell: up to one cell diagonal at the open-ground
        # rate (a constant, so that adding an obstacle can never lower the map)
        shift = graph.base_rate * math.sqrt(2) * res
        d /= GRID_DETOUR  # in place (adp_ti.reference.heuristics: out of place)
        d -= shift
        d = np.maximum(d, 0.0, out=d)
        self.limit_value = (max(lim / GRID_DETOUR - shift, 0.0)
                            if np.isfinite(lim) else np.inf)
        # a soft-wall cell reads the cheapest finite value around it, never inf
        d = _fill_soft(d, graph.wall & ~graph.hard)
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


def _seeds(graph, goal_xy, reach: float) -> np.ndarray:
    """The coarse cells that are not walls and whose centres lie within ``reach`` of
    ``goal_xy`` (flat indices), the distances taken only over the rows and columns
    whose centres lie within ``reach`` + one cell of the goal along that axis (the same
    centre coordinates and arithmetic, so the same verdicts)."""
    Hc, Wc = graph.rate.shape
    res = graph.res
    ox, oy = graph.origin()
    xs = ox + (np.arange(Wc) + 0.5) * res
    ys = oy + (np.arange(Hc) + 0.5) * res
    # the centres ascend: the box's ends by bisection
    b0, b1 = np.searchsorted(xs, (goal_xy[0] - reach - res, goal_xy[0] + reach + res))
    a0, a1 = np.searchsorted(ys, (goal_xy[1] - reach - res, goal_xy[1] + reach + res))
    if b0 >= b1 or a0 >= a1:
        return np.zeros(0, dtype=np.intp)
    # the same differences as the meshgrid's, broadcast
    near = np.hypot(xs[None, b0:b1] - goal_xy[0], ys[a0:a1, None] - goal_xy[1]) <= reach
    near &= ~graph.wall[a0:a1, b0:b1]
    ii, jj = np.nonzero(near)
    return (ii + a0) * Wc + (jj + b0)


def _fill_soft(d: np.ndarray, soft: np.ndarray) -> np.ndarray:
    """Soft-wall cells (``soft``) the Dijkstra left at inf read the least finite value
    of their 3 x 3 neighbourhood (edges repeated), the minimum taken over the nine
    neighbours of the cells it changes only (in place; ``d`` is the caller's own array;
    :func:`adp_ti.reference.heuristics.fill_soft_reference` is the whole-map form)."""
    i, j = np.nonzero(soft & ~np.isfinite(d))
    if i.size:
        Hc, Wc = d.shape
        fin = np.where(np.isfinite(d), d, np.inf)
        around = np.full(i.size, np.inf)
        for di in (-1, 0, 1):
            ii = np.clip(i + di, 0, Hc - 1)
            for dj in (-1, 0, 1):
                np.minimum(around, fin[ii, np.clip(j + dj, 0, Wc - 1)], out=around)
        d[i, j] = around
    return d
