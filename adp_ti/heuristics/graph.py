"""The cost-map graph over vehicle-centre positions (16-connected grid, ~1 m cells,
coarser for large windows) and its connected regions, and the backwards Dijkstra over
it (:mod:`.cost_map`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..model.costs import CostParams, I_L
from ..evaluation.softwalls import AXIS_ANGLES, FULL_MASK
from ..model.terrain import Terrain
from ..model.vehicle import Vehicle
from .rates import GraphRates, _block_reduce, length_factor

if TYPE_CHECKING:
    from .cost_map import HolonomicCostMap

#: The graph's moves: the 8 neighbours and the 8 knight moves (16-connected), each with
#: the cells its segment crosses between its ends (a move is blocked when any of them
#: is a wall and costs the cheapest of their rates).  As (di, dj, crossed) with di >= 0;
#: every move is an edge both ways.
MOVES = (
    (0, 1, ()), (1, 0, ()), (1, 1, ()), (1, -1, ()),
    (1, 2, ((0, 1), (1, 1))), (1, -2, ((0, -1), (1, -1))),
    (2, 1, ((1, 0), (1, 1))), (2, -1, ((1, 0), (1, -1))),
)
#: Longest grid path over the straight line: a straight segment splits into the two
#: moves that bracket its direction, at most half the widest angle between moves
#: (atan(1/2) = 26.6 degrees) from either, so the path is at most 1/cos(13.3 deg)
#: longer (the 8-connected grid: 1/cos(22.5 deg) = 1.082).
GRID_DETOUR = 1.0 / math.cos(0.5 * math.atan(0.5))
#: The axis (index into :data:`adp_ti.evaluation.softwalls.AXIS_ANGLES`) of each move.
MOVE_AXIS = tuple(int(np.argmin(np.abs(AXIS_ANGLES - math.atan2(di, dj) % math.pi))) for di, dj, _ in MOVES)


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
        axis_masks: uint8 of the same shape, the axes some valid heading allows at each
            cell (:mod:`adp_ti.evaluation.softwalls`; 0 where not sampled): a move is an edge only
            when its axis is allowed at both its ends (a coarse cell allows the axes any
            of its cells allows).  None: every axis everywhere.
        base: the graph of the same window and rates whose walls include this one's
            (soft walls cleared around a query's start and goal): this graph is built
            as its edges plus the edges the cleared cells free (the same graph, faster).
    """

    def __init__(self, terrain: Terrain, vehicle: Vehicle, params: CostParams, weights,
                 coarsen: int | None = None, soft_walls: np.ndarray | None = None, window=None,
                 rates: "GraphRates | None" = None, base: "HolonomicGraph | None" = None,
                 axis_masks: np.ndarray | None = None):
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
        if axis_masks is not None:
            # a coarse cell allows what any of its cells allows; cells that were not
            # sampled (0, and not soft walls) allow every axis
            am = _block_reduce(np.asarray(axis_masks, dtype=np.uint8), c, np.bitwise_or.reduce, 0)
            am = np.where(am == 0, np.uint8(FULL_MASK), am)
        else:
            am = np.full(wall.shape, FULL_MASK, dtype=np.uint8)
        self.axis_masks = am
        flat_rate, flat_wall, flat_mask = rate.ravel(), wall.ravel(), am.ravel()
        flat_soft = (wall & ~self.hard).ravel()
        if (base is not None and base.window == self.window and base.c == c
                and not np.any(wall & ~base.wall) and not np.any(base.axis_masks & ~am)):
            # the shared graph of this window with some soft walls and axis masks
            # cleared (a query's start and goal discs): its edges plus those the cleared
            # cells free
            freed = np.flatnonzero((base.wall.ravel() & ~flat_wall) | (base.axis_masks.ravel() != flat_mask))
            rows, cols, vals = _move_edges(H, W, flat_rate, flat_wall, flat_soft, res, flat_mask, near=freed,
                                           old=(base.wall.ravel(), (base.wall & ~base.hard).ravel(),
                                                base.axis_masks.ravel()))
            extra = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                               shape=(H * W, H * W))
            self.graph = base.graph + extra
        else:
            rows, cols, vals = _move_edges(H, W, flat_rate, flat_wall, flat_soft, res, flat_mask)
            self.graph = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                    shape=(H * W, H * W))
        self.rate = rate
        self.wall = wall
        self.min_rate = float(rate[~wall].min()) if np.any(~wall) else float(rate.min())
        #: per-centre-metre cost on open ground over w_l (rates are per centre metre)
        self.leave_factor = length_factor(vehicle, weights)
        self.base_rate = float(np.asarray(weights, dtype=np.float64)[I_L]) * self.leave_factor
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
        from .cost_map import HolonomicCostMap

        return HolonomicCostMap(self, goal_xy, goal_radius_m, limit)


def _move_edges(H, W, flat_rate, flat_wall, flat_soft, res, flat_mask, near=None, old=None):
    """Edges (rows, cols, costs, both ways) of the 16-connected grid between cells that
    are not walls: every cell a move crosses must be free, its axis allowed by both its
    ends' axis masks, and no diagonal step passes between two wall cells that meet at a
    corner when one of them is soft (a thin soft wall drawn as a staircase must not
    leak).  With ``near`` (cell indices) only the moves touching those cells, and with
    ``old`` (wall, soft, mask of another graph) only the moves that graph lacked."""
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    for (di, dj, crossed), axis in zip(MOVES, MOVE_AXIS):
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

        bit = np.uint8(1 << axis)

        def passable(wall, soft, mask):
            ok = ((mask[a] & bit) != 0) & ((mask[b] & bit) != 0)
            for m in cells:
                ok &= ~wall[m]
            if sides is not None:
                s1, s2 = sides
                ok &= ~(wall[s1] & wall[s2] & (soft[s1] | soft[s2]))
            return ok

        ok = passable(flat_wall, flat_soft, flat_mask)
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
