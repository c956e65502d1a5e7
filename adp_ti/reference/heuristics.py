"""Plain forms of the cost map's fast pieces (:mod:`adp_ti.heuristics`), the references
the tests compare them with: block reductions over a reshape, the goal's seed cells over
the whole coarse grid, the soft-wall fill as a whole-map grey erosion, and a cost map's
coarse values from these."""

from __future__ import annotations

import math

import numpy as np


def block_reduce_reference(a: np.ndarray, c: int, fn, pad_value) -> np.ndarray:
    """``fn`` over c x c blocks of (H, W) ``a`` (the last partial blocks padded with
    ``pad_value``) through a (Hc, c, Wc, c) reshape: the plain form of
    :func:`adp_ti.heuristics.rates._block_reduce`."""
    if c == 1:
        return a
    H, W = a.shape
    Hc, Wc = -(-H // c), -(-W // c)
    p = np.full((Hc * c, Wc * c), pad_value, dtype=a.dtype)
    p[:H, :W] = a
    return fn(fn(p.reshape(Hc, c, Wc, c), axis=3), axis=1)


def seeds_reference(graph, goal_xy, reach: float) -> np.ndarray:
    """Flat indices of the coarse cells that are not walls and whose centres lie within
    ``reach`` of ``goal_xy``, every cell's distance computed (the plain form of
    :func:`adp_ti.heuristics.cost_map._seeds`)."""
    Hc, Wc = graph.rate.shape
    res = graph.res
    ox, oy = graph.origin()
    xs = ox + (np.arange(Wc) + 0.5) * res
    ys = oy + (np.arange(Hc) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    near = np.hypot(X - goal_xy[0], Y - goal_xy[1]) <= reach
    return np.flatnonzero(near & ~graph.wall)


def fill_soft_reference(d: np.ndarray, soft: np.ndarray) -> np.ndarray:
    """Soft-wall cells (``soft``) the Dijkstra left at inf read the least finite value of
    their 3 x 3 neighbourhood (edges repeated): a grey erosion of the whole map (the plain
    form of :func:`adp_ti.heuristics.cost_map._fill_soft`)."""
    if soft.any():
        from scipy import ndimage

        fin = np.where(np.isfinite(d), d, np.inf)
        around = ndimage.grey_erosion(fin, size=(3, 3), mode="nearest")
        d = np.where(soft & ~np.isfinite(d), around, d)
    return d


def cost_map_reference(graph, goal_xy, goal_radius_m: float, limit: float = np.inf) -> np.ndarray:
    """The coarse values of :class:`adp_ti.heuristics.cost_map.HolonomicCostMap` on
    ``graph``, from the plain pieces: seeds over the whole grid, one Dijkstra, the
    detour and cell-diagonal roundings out of place, the soft-wall fill by erosion."""
    from scipy.sparse.csgraph import dijkstra

    from ..heuristics.rates import GRID_DETOUR

    Hc, Wc = graph.rate.shape
    res = graph.res
    ox, oy = graph.origin()
    reach = goal_radius_m + 0.5 * math.sqrt(2) * res
    seeds = seeds_reference(graph, goal_xy, reach)
    if seeds.size == 0:
        i = int(np.clip((goal_xy[1] - oy) // res, 0, Hc - 1))
        j = int(np.clip((goal_xy[0] - ox) // res, 0, Wc - 1))
        seeds = np.array([i * Wc + j])
    lim = limit * GRID_DETOUR if np.isfinite(limit) else np.inf
    d = dijkstra(graph.graph, directed=True, indices=seeds, min_only=True, limit=lim).reshape(Hc, Wc)
    if np.isfinite(limit):
        d[~np.isfinite(d)] = lim
    shift = graph.base_rate * math.sqrt(2) * res
    d = np.maximum(d / GRID_DETOUR - shift, 0.0)
    return fill_soft_reference(d, graph.wall & ~graph.hard)
