"""The cost-map graph over vehicle-centre positions (16-connected grid, ~1 m cells,
coarser for large windows) and its connected regions, and the backwards Dijkstra over
it (:mod:`.cost_map`)."""

from __future__ import annotations

import math

import numpy as np

from ..model.costs import CostParams, I_L
from ..model.terrain import Terrain
from ..model.vehicle import Vehicle
from .rates import GRID_DETOUR, GraphRates, _block_reduce, length_factor  # noqa: F401

#: The graph's moves: the 8 neighbours and the 8 knight moves (16-connected), each with
#: the cells its segment crosses between its ends (a move is blocked when any of them
#: is a wall and costs the cheapest of their rates).  As (di, dj, crossed) with di >= 0;
#: every move is an edge both ways.
MOVES = (
    (0, 1, ()), (1, 0, ()), (1, 1, ()), (1, -1, ()),
    (1, 2, ((0, 1), (1, 1))), (1, -2, ((0, -1), (1, -1))),
    (2, 1, ((1, 0), (1, 1))), (2, -1, ((1, 0), (1, -1))),
)
# GRID_DETOUR, the longest grid path over the straight line with these moves, lives in
# adp_ti.heuristics.rates, below this module and the cost maps.


class HolonomicGraph:
    """The grid graph of the cost map for one terrain, vehicle and weight vector over a
    window of the map (default: all of it); :meth:`cost_map` runs one backwards Dijkstra.

    The graph may be coarser than the terrain by an integer ``coarsen`` factor: a
    coarse cell's rate is the minimum of its cells' rates and it is a wall only when all
    of its cells are, so the cost-to-go stays a lower bound (default: cells of about
    1 m: four times fewer nodes than a 0.5 m map).

    Args:
        window: (i0, i1, j0, j1) rows and columns of the terrain; i0, j0 multiples of
            ``coarsen`` are not required (coarse cells start at the window's corner).
        soft_walls: (i1 - i0, j1 - j0) bool over the window (or (H, W) without a window).
        coarse_soft: soft walls given at the coarse cells ((Hc, Wc) bool), instead of or
            besides ``soft_walls`` (the regional heuristic's far field).
        base: the graph of the same window and rates whose walls include this one's
            (soft walls cleared around a query's start and goal): this graph is built
            as its edges plus the edges the cleared cells free (the same graph, faster),
            inserted into a copy of the base's CSR arrays, and shares the base's
            regions and length factor.
    """

    def __init__(self, terrain: Terrain, vehicle: Vehicle, params: CostParams, weights,
                 coarsen: int | None = None, soft_walls: np.ndarray | None = None, window=None,
                 rates: "GraphRates | None" = None, base: "HolonomicGraph | None" = None,
                 coarse_soft: np.ndarray | None = None):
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
        if coarse_soft is not None:  # soft walls given at the coarse cells
            wall = wall | (np.asarray(coarse_soft, dtype=bool) & ~rates.hard)
        self.fine_hard = fine_wall
        H, W = rate.shape
        res = terrain.resolution_m * c
        self.res = res
        flat_rate, flat_wall = rate.ravel(), wall.ravel()
        flat_soft = (wall & ~self.hard).ravel()
        weights = np.asarray(weights, dtype=np.float64)
        derived = (base is not None and base.window == self.window and base.c == c
                   and not np.any(wall & ~base.wall))
        if derived:
            # the shared graph of this window with some soft walls cleared: the edges
            # the cleared cells free, inserted into its CSR arrays (the graph built
            # alone, without a base, is the same: tests/test_heuristic_build_reuse.py)
            base_wall = base.wall.ravel()
            freed = _freed_cells(base_wall, flat_wall)
            if freed.size:
                rows, cols, vals = _moves_near(H, W, flat_rate, flat_wall, flat_soft, res, freed,
                                               (base_wall, (base.wall & ~base.hard).ravel()))
                self.graph = _csr_insert(base.graph, rows, cols, vals)
            else:
                self.graph = base.graph  # nothing freed: the same edges (never written to)
        else:
            rows, cols, vals = _move_edges(H, W, flat_rate, flat_wall, flat_soft, res)
            self.graph = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                    shape=(H * W, H * W))
        self.rate = rate
        self.wall = wall
        self.weights = weights
        self.min_rate = float(rate[~wall].min()) if np.any(~wall) else float(rate.min())
        self._regions = None
        if derived and np.array_equal(weights, base.weights) and np.array_equal(self.hard, base.hard):
            # the same hard walls and weights: the base's regions (labelled once, kept
            # by the base; no reference to the base itself) and length factor
            self._regions = base.regions
            self.leave_factor = base.leave_factor
        else:
            #: per-centre-metre cost on open ground over w_l (rates are per centre metre)
            self.leave_factor = length_factor(vehicle, weights)
        self.base_rate = float(weights[I_L]) * self.leave_factor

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

    def cost_map(self, goal_xy, goal_radius_m: float, limit: float = np.inf):
        """A :class:`~adp_ti.heuristics.cost_map.HolonomicCostMap`: cost-to-go towards the
        vehicle-centre position ``goal_xy``."""
        from .cost_map import HolonomicCostMap

        return HolonomicCostMap(self, goal_xy, goal_radius_m, limit)


def _freed_cells(base_wall, wall) -> np.ndarray:
    """Flat indices of the cells where a derived graph differs from its base (flat
    arrays): a wall of the base that is free here."""
    return np.flatnonzero(base_wall & ~wall)


def _csr_insert(G, rows, cols, vals):
    """``G`` (CSR, sorted column indices, no duplicates) with the entries (rows, cols,
    vals) added, none of which it holds: the matrix a sparse sum of G and a matrix of
    them gives (explicit zeros kept).  The entries touch a few short runs of rows (the
    cells around a query's start and goal), so only those runs are merged (one sort)
    and the rest of G's arrays is copied in long slices."""
    from scipy.sparse import csr_matrix

    N = G.shape[0]
    indptr, indices, data = G.indptr, G.indices, G.data
    if rows.size == 0:
        return G.copy()
    touched = np.unique(rows)
    cut = np.flatnonzero(np.diff(touched) != 1) + 1
    r0 = touched[np.concatenate(([0], cut))]
    r1 = touched[np.concatenate((cut - 1, [touched.size - 1]))] + 1
    # the runs' rows and their entries in G
    run_len = r1 - r0
    run_rows = np.repeat(r0 - np.cumsum(np.concatenate(([0], run_len[:-1]))), run_len) + np.arange(run_len.sum())
    per_row = (indptr[run_rows + 1] - indptr[run_rows]).astype(np.intp)
    first = indptr[run_rows].astype(np.intp)
    at = np.repeat(first - np.cumsum(np.concatenate(([0], per_row[:-1]))), per_row) + np.arange(per_row.sum())
    m_rows = np.concatenate((np.repeat(run_rows, per_row), rows))
    m_cols = np.concatenate((indices[at], cols.astype(indices.dtype)))
    m_vals = np.concatenate((data[at], vals.astype(data.dtype)))
    order = np.lexsort((m_cols, m_rows))
    m_cols, m_vals = m_cols[order], m_vals[order]
    # each run's merged entries lie together (runs ascending, rows sorted)
    grown = np.bincount(np.searchsorted(r0, rows, side="right") - 1, minlength=r0.size)
    s, e = indptr[r0].astype(np.intp), indptr[r1].astype(np.intp)
    m_end = np.cumsum((e - s) + grown)
    pieces_i, pieces_d, prev, m0 = [], [], 0, 0
    for k in range(r0.size):
        pieces_i += [indices[prev:s[k]], m_cols[m0:m_end[k]]]
        pieces_d += [data[prev:s[k]], m_vals[m0:m_end[k]]]
        prev, m0 = e[k], m_end[k]
    pieces_i.append(indices[prev:])
    pieces_d.append(data[prev:])
    new_indptr = indptr.copy()
    new_indptr[1:] += np.cumsum(np.bincount(rows, minlength=N)).astype(indptr.dtype)
    out = csr_matrix((np.concatenate(pieces_d), np.concatenate(pieces_i), new_indptr), shape=G.shape, copy=False)
    out.has_sorted_indices = True
    return out


def _move_edges(H, W, flat_rate, flat_wall, flat_soft, res, near=None, old=None):
    """Edges (rows, cols, costs, both ways) of the 16-connected grid between cells that
    are not walls: every cell a move crosses must be free, and no diagonal step passes
    between two wall cells that meet at a
    corner when one of them is soft (a thin soft wall drawn as a staircase must not
    leak).  With ``near`` (cell indices) only the moves touching those cells, and with
    ``old`` (wall, soft of another graph) only the moves that graph lacked."""
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    for di, dj, crossed in MOVES:
        if near is None:
            a = idx[0:H - di, max(0, -dj):W - max(0, dj)].ravel()
        else:
            offs = [0, di * W + dj] + [mi * W + mj for mi, mj in crossed]
            if abs(di) == 1 and abs(dj) == 1:
                offs += [W, dj]
            a = np.unique(np.concatenate([near - o for o in offs]))
            ai, aj = np.divmod(a, W)
            a = a[(a >= 0) & (ai < H - di) & (aj >= max(0, -dj)) & (aj < W - max(0, dj))]
        b = a + di * W + dj
        cells = [a, b] + [a + mi * W + mj for mi, mj in crossed]
        sides = (a + W, a + dj) if abs(di) == 1 and abs(dj) == 1 else None

        def passable(wall, soft):
            ok = ~wall[a]
            for m in cells[1:]:
                ok &= ~wall[m]
            if sides is not None:
                s1, s2 = sides
                ok &= ~(wall[s1] & wall[s2] & (soft[s1] | soft[s2]))
            return ok

        ok = passable(flat_wall, flat_soft)
        if old is not None:
            ok &= ~passable(*old)
        r = flat_rate[a]
        for m in cells[1:]:
            r = np.minimum(r, flat_rate[m])
        cost = res * math.hypot(di, dj) * r
        rows += [a[ok], b[ok]]
        cols += [b[ok], a[ok]]
        vals += [cost[ok], cost[ok]]
    return rows, cols, vals


def _moves_near(H, W, flat_rate, flat_wall, flat_soft, res, near, old):
    """:func:`_move_edges` with ``near`` and ``old`` (its reference), all moves in one
    pass: the few edges a query's cleared cells free, as flat (rows, cols, costs)."""
    HW = H * W
    di = np.array([m[0] for m in MOVES])
    dj = np.array([m[1] for m in MOVES])
    diag = (np.abs(di) == 1) & (np.abs(dj) == 1)
    # each move's cells as offsets from its first end: the other end, the crossed cells
    # (the first end where a move crosses fewer than two), the corner's two sides
    step = di * W + dj
    x1 = np.array([m[2][0][0] * W + m[2][0][1] if m[2] else 0 for m in MOVES])
    x2 = np.array([m[2][1][0] * W + m[2][1][1] if m[2] else 0 for m in MOVES])
    move_of, offs = [], []
    for k, (mi, mj, crossed) in enumerate(MOVES):
        o = [0, mi * W + mj] + [ci * W + cj for ci, cj in crossed] + ([W, mj] if diag[k] else [])
        offs += o
        move_of += [k] * len(o)
    move_of, offs = np.array(move_of), np.array(offs)
    a = (near[:, None] - offs[None, :]).ravel()
    m = np.broadcast_to(move_of, (near.size, move_of.size)).ravel()
    ai, aj = np.divmod(a, W)
    dim, djm = di[m], dj[m]
    keep = (a >= 0) & (ai < H - dim) & (aj >= np.maximum(0, -djm)) & (aj < W - np.maximum(0, djm))
    key = np.unique(m[keep] * HW + a[keep])
    m, a = np.divmod(key, HW)
    b = a + step[m]
    c1, c2 = a + x1[m], a + x2[m]
    d = diag[m]
    s1, s2 = np.where(d, a + W, a), np.where(d, a + dj[m], a)

    def passable(wall, soft):
        ok = ~(wall[a] | wall[b] | wall[c1] | wall[c2])
        ok &= ~(d & wall[s1] & wall[s2] & (soft[s1] | soft[s2]))
        return ok

    ok = passable(flat_wall, flat_soft) & ~passable(*old)
    r = np.minimum(np.minimum(flat_rate[a], flat_rate[b]), np.minimum(flat_rate[c1], flat_rate[c2]))
    length = np.array([res * math.hypot(mi, mj) for mi, mj, _ in MOVES])
    cost = (length[m] * r)[ok]
    a, b = a[ok], b[ok]
    return np.concatenate((a, b)), np.concatenate((b, a)), np.concatenate((cost, cost))
