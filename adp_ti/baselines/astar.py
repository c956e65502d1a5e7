"""Traditional 2-D A* (the paper's baseline): 8-connected grid, point mass, height ignored.

The map is the point-mass grid of :func:`adp_ti.baselines.point_mass_grid` (obstacles,
unknown terrain and lethal hazard discs blocked).  Moves go to the 8 neighbours at a cost of
one or sqrt(2) cells; a diagonal move needs both cells it cuts past to be free (no squeezing
between two blocked corners).  The heuristic is the octile distance, admissible and
consistent, so the path is a shortest 8-connected path (ties broken towards deeper nodes).

The search is a binary-heap A* over flat cell indices of a grid padded with one blocked
border (no bounds tests in the loop); heuristic, neighbour offsets and the free mask are
prepared with NumPy once per query / map.  ``tests/test_baselines.py`` checks its cost
against SciPy's Dijkstra on the same graph (an independent float64 oracle).
"""

from __future__ import annotations

import heapq
import math
import time

import numpy as np

from ..errors import NoValidPath
from ..model.terrain import Terrain
from .common import BaselineResult, check_endpoints, point_mass_grid
from .registry import BASELINES

SQRT2 = math.sqrt(2.0)


class GridAStar:
    """8-connected grid A* for a point mass on the 2-D obstacle map.

    Args:
        terrain: the :class:`~adp_ti.Terrain`; only its obstacle / unknown layers (and the
            hazards' lethal radii) are used.
        lethal_hazards: block the hazards' lethal discs (default True).
        max_expansions: give up (``NoValidPath``) after this many expansions.
    """

    name = "A*"

    def __init__(self, terrain: Terrain, lethal_hazards: bool = True, max_expansions: int = 10_000_000):
        self.terrain = terrain
        self.free = point_mass_grid(terrain, lethal_hazards)
        H, W = self.free.shape
        self.Wp = W + 2
        padded = np.zeros((H + 2, W + 2), dtype=bool)
        padded[1:-1, 1:-1] = self.free
        self._free_p = padded.ravel().tolist()
        self.max_expansions = int(max_expansions)
        Wp = self.Wp
        # (offset, cost in cells, orthogonal offsets a diagonal cuts past)
        self._moves = [(1, 1.0, None), (-1, 1.0, None), (Wp, 1.0, None), (-Wp, 1.0, None),
                       (Wp + 1, SQRT2, (Wp, 1)), (Wp - 1, SQRT2, (Wp, -1)),
                       (-Wp + 1, SQRT2, (-Wp, 1)), (-Wp - 1, SQRT2, (-Wp, -1))]

    def octile(self, gi: int, gj: int) -> np.ndarray:
        """(H + 2, W + 2) octile distance in cells to padded cell (gi, gj)."""
        H, W = self.free.shape
        di = np.abs(np.arange(H + 2)[:, None] - gi).astype(np.float64)
        dj = np.abs(np.arange(W + 2)[None, :] - gj).astype(np.float64)
        return np.maximum(di, dj) + (SQRT2 - 1.0) * np.minimum(di, dj)

    def plan(self, start, goal) -> BaselineResult:
        """Shortest 8-connected path from ``start`` to ``goal`` ((x, y[, yaw]); yaw ignored)."""
        t0 = time.perf_counter()
        cells, err = check_endpoints(self.terrain, self.free, start, goal, self.name)
        if err is not None:
            return BaselineResult.failure(self.name, err)
        (si, sj), (gi, gj) = cells
        Wp = self.Wp
        s = (si + 1) * Wp + sj + 1
        g_idx = (gi + 1) * Wp + gj + 1
        h = self.octile(gi + 1, gj + 1).ravel().tolist()
        free = self._free_p
        n_cells = len(free)
        INF = math.inf
        gbest = [INF] * n_cells
        parent = [-1] * n_cells
        closed = bytearray(n_cells)
        gbest[s] = 0.0
        heap = [(h[s], 0.0, s)]
        moves = self._moves
        expansions = 0
        push, pop = heapq.heappush, heapq.heappop
        found = False
        while heap:
            f, neg_g, n = pop(heap)
            if closed[n]:
                continue
            closed[n] = 1
            if n == g_idx:
                found = True
                break
            expansions += 1
            if expansions > self.max_expansions:
                break
            gn = gbest[n]
            for off, c, cut in moves:
                m = n + off
                if not free[m] or closed[m]:
                    continue
                if cut is not None and not (free[n + cut[0]] and free[n + cut[1]]):
                    continue
                gm = gn + c
                if gm < gbest[m]:
                    gbest[m] = gm
                    parent[m] = n
                    push(heap, (gm + h[m], -gm, m))
        dt = time.perf_counter() - t0
        info = {"expansions": expansions}
        if not found:
            why = (f"expansion budget of {self.max_expansions} reached" if expansions > self.max_expansions
                   else f"the start cannot reach the goal on the 2-D map ({expansions} cells expanded)")
            return BaselineResult.failure(self.name, NoValidPath(f"{self.name}: no path: {why}"), dt, **info)
        chain = [g_idx]
        while chain[-1] != s:
            chain.append(parent[chain[-1]])
        idx = np.array(chain[::-1], dtype=np.int64)
        ii, jj = idx // Wp - 1, idx % Wp - 1
        xs, ys = self.terrain.cell_centres()
        xy = np.stack([xs[jj], ys[ii]], axis=1)
        sx, sy = float(np.ravel(start)[0]), float(np.ravel(start)[1])
        gx, gy = float(np.ravel(goal)[0]), float(np.ravel(goal)[1])
        xy = np.vstack([[sx, sy], xy, [gx, gy]])
        info["cost_cells"] = float(gbest[g_idx])
        info["cost_m"] = float(gbest[g_idx]) * self.terrain.resolution_m
        return BaselineResult(self.name, True, _dedupe(xy), dt, "", info)



@BASELINES.register(GridAStar.name)
def _make(terrain, lethal_hazards: bool = True, max_expansions: int = 10_000_000, **_other) -> GridAStar:
    """Grid A* (:class:`GridAStar`); the other planners' options are ignored."""
    return GridAStar(terrain, lethal_hazards, max_expansions)


def _dedupe(xy: np.ndarray) -> np.ndarray:
    """Drop consecutive duplicate points (start / goal on their cell centre)."""
    keep = np.r_[True, np.hypot(*np.diff(xy, axis=0).T) > 1e-9]
    return xy[keep]
