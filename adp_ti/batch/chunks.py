"""The order and the chunks in which an engine hands a batch's queries to its workers."""

from __future__ import annotations

import math

from ..validation import positive_int
from .shared_terrain import is_tiled

__all__ = ["region_order", "default_chunk_size", "split_chunks"]


def region_order(terrain, queries) -> list:
    """The order in which a batch hands out ``queries``: on a
    :class:`~adp_ti.model.tiled.TiledTerrain`, by the tile of each query's start-goal
    midpoint (tiles row by row, in serpentine order; query order within a tile), so that
    a chunk's queries, and a worker's consecutive chunks, read the same tiles from its
    cache; on an in-memory terrain, query order.  A permutation of ``range(len(queries))``
    (results still come back by index)."""
    n = len(queries)
    if not is_tiled(terrain) or n < 2:
        return list(range(n))
    x0, y0 = terrain.origin_m
    res, T = terrain.resolution_m, terrain.tile
    H, W = terrain.shape

    def key(k):
        q = queries[k]
        x = 0.5 * (float(q.start[0]) + float(q.goal[0]))
        y = 0.5 * (float(q.start[1]) + float(q.goal[1]))
        i = min(max(int((y - y0) / res), 0), H - 1) // T
        j = min(max(int((x - x0) / res), 0), W - 1) // T
        return (i, j if i % 2 == 0 else -j, k)

    return sorted(range(n), key=key)


def default_chunk_size(n_queries: int, workers: int) -> int:
    """Small chunks: about four per worker, at most 16 queries each."""
    return int(min(16, max(1, math.ceil(n_queries / (4 * workers)))))


def split_chunks(items: list, workers: int, chunk_size=None) -> list:
    """``items`` cut into the chunks handed to workers, in order.  A given
    ``chunk_size`` cuts them evenly; by default the chunks shrink as the batch drains
    (guided scheduling: each holds a quarter of the remaining queries per worker, at
    most 16), so that the last ones are single queries and no worker waits long for
    another's final chunk: a few queries cost many times the median."""
    if chunk_size is not None:
        chunk_size = positive_int(chunk_size, "chunk_size")
        return [items[a:a + chunk_size] for a in range(0, len(items), chunk_size)]
    out, a = [], 0
    while a < len(items):
        k = default_chunk_size(len(items) - a, workers)
        out.append(items[a:a + k])
        a += k
    return out
