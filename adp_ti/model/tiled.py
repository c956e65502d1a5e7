"""A terrain read by tiles: the planner's view of a map too large to hold.

:class:`TiledTerrain` wraps a :class:`~adp_ti.model.tiles.TileSource` (a DEM, a VRT
mosaic, a tiled store, or an in-memory :class:`~adp_ti.model.terrain.Terrain` through
:class:`~adp_ti.model.tiles.ArraySource`) and answers what the planner asks of a
:class:`Terrain` — its frame, and its layers by window — while holding only the tiles
that were asked for, in a cache bounded by a memory budget.

Each tile of ``tile`` x ``tile`` cells derives its layers (filled heights, blocked
codes, obstacle distance) from the source's base layers over the tile plus a **halo**:
the obstacle distance needs :data:`~adp_ti.model.terrain.OBSTACLE_HORIZON_M` of it (the
field is measured to that horizon everywhere, so a tile's cells read exactly what the
whole map gives them), the hole fill of unknown cells a few cells.  So a tiled terrain
and the same map held whole give the planner the same numbers (tested on the paper
scenes and a hilly 2 km map: the same paths, costs, expansions and statuses).  The one
difference: an unknown cell farther than the halo from every known cell takes the
height 0 instead of its nearest known cell's; such cells are blocked, so only poses
already rejected report other values.

The layers are exposed as :class:`LazyLayer` objects that read like arrays for the
access patterns of the planner: ``layer[i0:i1, j0:j1]`` (a window) and
``layer[rows, cols]`` (cells by index).  ``np.asarray(layer)`` materialises the whole
layer, and is refused with :class:`~adp_ti.errors.InputTooLarge` beyond the budget.
"""

from __future__ import annotations

import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import ConfigError, InputTooLarge, TerrainError
from .terrain import (
    FAR_M, OBSTACLE_HORIZON_M, UNKNOWN, Hazard, Terrain, _hazard, blocked_codes, fill_unknown,
    obstacle_distance,
)
from .tiles import ArraySource, RasterInfo, TileSource

#: Default budget of a tiled terrain's caches (its tiles, and the kernels' atlas of
#: them), MiB; ``ADP_TI_TILE_CACHE_MB`` overrides it, ``cache_mb=`` per terrain.
DEFAULT_TILE_CACHE_MB = 1024.0

#: Cells that fill_unknown may look beyond a tile for the nearest known height.
FILL_HALO_CELLS = 8

#: The layers a tile holds, with their dtypes (bytes per cell: at most 14; a layer whose
#: cells are all alike is held as one value).
STORED_LAYERS = {
    "valid": np.uint8, "uncertainty": np.float32, "elevation_filled": np.float32,
    "blocked": np.int8, "obstacle_distance_m": np.float32,
}
BYTES_PER_CELL = sum(np.dtype(d).itemsize for d in STORED_LAYERS.values())
#: Every layer a tiled terrain offers: the stored ones and three derived from them
#: (``elevation``: NaN where unknown; ``obstacles``: blocked code 1; ``unknown``).
TILE_LAYERS = {**STORED_LAYERS, "elevation": np.float32, "obstacles": np.bool_, "unknown": np.bool_}


def tile_cache_bytes(cache_mb: float | None = None) -> int:
    """The tile-cache budget in bytes: ``cache_mb`` if given, else
    ``$ADP_TI_TILE_CACHE_MB``, else :data:`DEFAULT_TILE_CACHE_MB`."""
    src = "cache_mb"
    if cache_mb is None:
        env = os.environ.get("ADP_TI_TILE_CACHE_MB")
        if env:
            src = "ADP_TI_TILE_CACHE_MB"
            try:
                cache_mb = float(env)
            except ValueError:
                raise ConfigError(f"ADP_TI_TILE_CACHE_MB must be a number of MiB, got {env!r}") from None
        else:
            cache_mb = DEFAULT_TILE_CACHE_MB
    try:
        mb = float(cache_mb)
    except (TypeError, ValueError):
        raise ConfigError(f"{src} must be a number of MiB, got {cache_mb!r}") from None
    if not (math.isfinite(mb) and mb > 0):
        raise ConfigError(f"{src} must be > 0 MiB, got {cache_mb!r}")
    return int(mb * 1024**2)


def default_tile_cells(resolution_m: float) -> int:
    """Tile side in cells: a power of two, at least twice the obstacle horizon's halo
    (so that a tile's halo costs at most about its own area), 128..1024."""
    halo = math.ceil(OBSTACLE_HORIZON_M / resolution_m) + 1
    t = 128
    while t < 2 * halo and t < 1024:
        t *= 2
    return t


@dataclass
class _Tile:
    layers: dict
    nbytes: int


class TiledTerrain:
    """A map read by tiles (see the module docstring).

    Args:
        source: a :class:`~adp_ti.model.tiles.TileSource`, or a :class:`Terrain` (read
            through :class:`~adp_ti.model.tiles.ArraySource`).
        hazards: hazard points (a source carries none).
        tile_cells: tile side in cells, a power of two (default
            :func:`default_tile_cells`).
        cache_mb: the budget of the tile cache (MiB; default :func:`tile_cache_bytes`).
        atlas_mb: the budget of the kernels' atlas of tiles
            (:class:`adp_ti.evaluation.atlas.Atlas`), default a quarter of ``cache_mb``
            (it holds what the search reaches; the tile cache also what the heuristic's
            window reads).
    """

    def __init__(self, source, hazards: Sequence = (), *, tile_cells: int | None = None,
                 cache_mb: float | None = None, atlas_mb: float | None = None,
                 name: str | None = None):
        if isinstance(source, Terrain):
            if not hazards:
                hazards = source.hazards
            source = ArraySource(source)
        if not isinstance(source, TileSource):
            raise ConfigError(f"TiledTerrain needs a TileSource or a Terrain, got {type(source).__name__}")
        info: RasterInfo = source.info
        self.source = source
        H, W = (int(v) for v in info.shape)
        if H < 2 or W < 2:
            raise TerrainError(f"a terrain needs at least 2 x 2 cells, the source has {H} x {W}")
        self._shape = (H, W)
        self.resolution_m = float(info.resolution_m)
        self.origin_m = (float(info.origin_m[0]), float(info.origin_m[1]))
        self.crs_wkt = info.crs_wkt
        self.unit_m = float(info.unit_m)
        self.name = info.name if name is None else str(name)
        self.metadata = dict(info.metadata)
        self.hazards = tuple(_hazard(k, h) for k, h in enumerate(hazards))
        T = default_tile_cells(self.resolution_m) if tile_cells is None else int(tile_cells)
        if T < 8 or T & (T - 1):
            raise ConfigError(f"tile_cells must be a power of two >= 8, got {tile_cells!r}")
        self.tile = T
        self.tile_shift = T.bit_length() - 1
        self.n_tiles = (-(-H // T), -(-W // T))
        self.halo = max(math.ceil(OBSTACLE_HORIZON_M / self.resolution_m) + 1, FILL_HALO_CELLS)
        self.budget_bytes = tile_cache_bytes(cache_mb)
        #: the kernels' atlas's budget (adp_ti.evaluation.atlas; default a quarter of the
        #: tile cache's)
        self.atlas_budget_bytes = (self.budget_bytes // 4 if atlas_mb is None
                                   else tile_cache_bytes(atlas_mb))
        if T * T * BYTES_PER_CELL > self.budget_bytes:
            raise InputTooLarge(
                f"one tile of {T} x {T} cells needs {T * T * BYTES_PER_CELL / 1024**2:,.1f} MiB, over "
                f"the tile-cache budget of {self.budget_bytes / 1024**2:,.1f} MiB; raise it "
                "(cache_mb= / ADP_TI_TILE_CACHE_MB) or use smaller tiles (tile_cells=)")
        self._tiles: OrderedDict = OrderedDict()
        self._bytes = 0
        self._lock = threading.RLock()
        self.stats = {"tiles_made": 0, "tiles_evicted": 0, "time_tiles_s": 0.0, "cells_read": 0}
        for name_ in TILE_LAYERS:
            setattr(self, name_, LazyLayer(self, name_))

    # ---- frame (as Terrain's) ---------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self._shape

    @property
    def height(self) -> int:
        return self._shape[0]

    @property
    def width(self) -> int:
        return self._shape[1]

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        ox, oy = self.origin_m
        return (ox, ox + self.width * self.resolution_m, oy, oy + self.height * self.resolution_m)

    contains = Terrain.contains
    world_to_cell = Terrain.world_to_cell
    cell_centres = Terrain.cell_centres
    hazard_array = Terrain.hazard_array

    # ---- tiles ----------------------------------------------------------------------------
    def tile_bounds(self, ti: int, tj: int) -> tuple[int, int, int, int]:
        """(i0, i1, j0, j1): the cells of tile (ti, tj)."""
        T, (H, W) = self.tile, self._shape
        return ti * T, min((ti + 1) * T, H), tj * T, min((tj + 1) * T, W)

    def tile_layers(self, ti: int, tj: int) -> dict:
        """The layers of tile (ti, tj) (made on first use, kept while the budget allows)."""
        key = (ti, tj)
        with self._lock:
            t = self._tiles.get(key)
            if t is not None:
                self._tiles.move_to_end(key)
                return t.layers
        import time

        t0 = time.perf_counter()
        layers = self._make_tile(ti, tj)
        nbytes = sum(_held_bytes(a) for a in layers.values())
        with self._lock:
            if key not in self._tiles:
                self._tiles[key] = _Tile(layers, nbytes)
                self._bytes += nbytes
                self.stats["tiles_made"] += 1
                self.stats["time_tiles_s"] += time.perf_counter() - t0
                while self._bytes > self.budget_bytes and len(self._tiles) > 1:
                    _, old = self._tiles.popitem(last=False)
                    self._bytes -= old.nbytes
                    self.stats["tiles_evicted"] += 1
            return self._tiles[key].layers

    def _make_tile(self, ti: int, tj: int) -> dict:
        H, W = self._shape
        i0, i1, j0, j1 = self.tile_bounds(ti, tj)
        h = self.halo
        a0, a1, b0, b1 = max(0, i0 - h), min(H, i1 + h), max(0, j0 - h), min(W, j1 + h)
        win = self.source.read(a0, a1, b0, b1)
        self.stats["cells_read"] += (a1 - a0) * (b1 - b0)
        shape = (a1 - a0, b1 - b0)
        elev = np.asarray(win.elevation, dtype=np.float32)
        if elev.shape != shape:
            raise TerrainError(f"the terrain source returned a {elev.shape} window for rows "
                               f"{a0}:{a1}, columns {b0}:{b1} ({shape} expected)")
        valid = None if win.valid is None else np.asarray(win.valid, dtype=np.uint8)
        unknown = np.zeros(shape, bool) if valid is None else valid == UNKNOWN
        obst = np.asarray(win.obstacles, dtype=bool)
        unc = np.asarray(win.uncertainty, dtype=np.float32)
        blocked = blocked_codes(obst, unknown)
        filled = fill_unknown(elev, unknown)
        dist = obstacle_distance(blocked, self.resolution_m)
        core = (slice(i0 - a0, i1 - a0), slice(j0 - b0, j1 - b0))
        full_valid = valid if valid is not None else np.ones(shape, np.uint8)
        out = {
            "valid": full_valid[core], "uncertainty": unc[core], "elevation_filled": filled[core],
            "blocked": blocked[core], "obstacle_distance_m": dist[core],
        }
        return {k: _compact(np.ascontiguousarray(v, dtype=STORED_LAYERS[k])) for k, v in out.items()}

    @staticmethod
    def _derive(layer: str, get):
        """``layer`` from the stored layers (``get(name)`` reads one)."""
        if layer == "unknown":
            return get("valid") == UNKNOWN
        if layer == "obstacles":
            return get("blocked") == 1
        if layer == "elevation":
            e = get("elevation_filled").copy()
            e[get("valid") == UNKNOWN] = np.nan
            return e
        if layer not in STORED_LAYERS:
            raise TerrainError(f"a tiled terrain has no layer {layer!r}; layers are {', '.join(TILE_LAYERS)}")
        return get(layer)

    def cache_info(self) -> dict:
        """Tiles held, their bytes and the budget; tiles made and evicted so far."""
        with self._lock:
            return {"tiles": len(self._tiles), "bytes": self._bytes, "budget_bytes": self.budget_bytes,
                    **self.stats}

    # ---- windows --------------------------------------------------------------------------
    def window(self, layer: str, i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
        """Rows [i0, i1) x columns [j0, j1) of ``layer`` (inside the map; refused with
        :class:`InputTooLarge` when the window alone would exceed the budget)."""
        H, W = self._shape
        if not (0 <= i0 <= i1 <= H and 0 <= j0 <= j1 <= W):
            raise TerrainError(f"window rows {i0}:{i1}, columns {j0}:{j1} is outside the map's "
                               f"{H} x {W} cells")
        need = (i1 - i0) * (j1 - j0) * np.dtype(TILE_LAYERS.get(layer, np.float32)).itemsize
        if need > self.budget_bytes:
            raise InputTooLarge(
                f"a {i1 - i0:,} x {j1 - j0:,}-cell window of the {layer} layer needs "
                f"{need / 1024**2:,.0f} MiB, over the tile-cache budget of "
                f"{self.budget_bytes / 1024**2:,.0f} MiB; this operation needs that much of the map "
                "at once (raise ADP_TI_TILE_CACHE_MB, or use a smaller area)")
        return self._derive(layer, lambda name: self._window(name, i0, i1, j0, j1))

    def _window(self, name: str, i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
        out = np.empty((i1 - i0, j1 - j0), dtype=STORED_LAYERS[name])
        if out.size:
            sh = self.tile_shift
            for ti in range((i0 >> sh), ((i1 - 1) >> sh) + 1):
                for tj in range((j0 >> sh), ((j1 - 1) >> sh) + 1):
                    r0, r1, c0, c1 = self.tile_bounds(ti, tj)
                    a0, a1, b0, b1 = max(i0, r0), min(i1, r1), max(j0, c0), min(j1, c1)
                    src = self.tile_layers(ti, tj)[name]
                    out[a0 - i0:a1 - i0, b0 - j0:b1 - j0] = src[a0 - r0:a1 - r0, b0 - c0:b1 - c0]
        return out

    def cells(self, layer: str, rows, cols) -> np.ndarray:
        """``layer`` at cells (rows, cols) (integer arrays of one shape, on the map)."""
        r = np.asarray(rows, dtype=np.int64)
        c = np.asarray(cols, dtype=np.int64)
        r, c = np.broadcast_arrays(r, c)
        H, W = self._shape
        if r.size and (r.min() < 0 or c.min() < 0 or r.max() >= H or c.max() >= W):
            raise TerrainError(f"cell indices outside the map's {H} x {W} cells")
        return self._derive(layer, lambda name: self._cells(name, r, c))

    def _cells(self, name: str, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        out = np.empty(r.shape, dtype=STORED_LAYERS[name])
        if r.size:
            sh = self.tile_shift
            key = (r >> sh) * self.n_tiles[1] + (c >> sh)
            flat_key, flat_r, flat_c = key.ravel(), r.ravel(), c.ravel()
            flat = out.reshape(-1)
            order = np.argsort(flat_key, kind="stable")
            ks = flat_key[order]
            cuts = np.flatnonzero(np.diff(ks)) + 1
            for grp in np.split(order, cuts):
                k = int(flat_key[grp[0]])
                ti, tj = divmod(k, self.n_tiles[1])
                src = self.tile_layers(ti, tj)[name]
                flat[grp] = src[flat_r[grp] - ti * self.tile, flat_c[grp] - tj * self.tile]
        return out

    def bilinear(self, layer: str, x, y) -> np.ndarray:
        """Bilinear ``layer`` at world points (float64), as :func:`adp_ti.model.terrain.bilinear`
        on the whole map: clamped to the span of the cell centres."""
        H, W = self._shape
        res, (ox, oy) = self.resolution_m, self.origin_m
        fx = np.clip((np.asarray(x, dtype=np.float64) - ox) / res - 0.5, 0.0, W - 1.0)
        fy = np.clip((np.asarray(y, dtype=np.float64) - oy) / res - 0.5, 0.0, H - 1.0)
        j0 = np.minimum(np.floor(fx).astype(np.int64), W - 2)
        i0 = np.minimum(np.floor(fy).astype(np.int64), H - 2)
        tx, ty = fx - j0, fy - i0
        g = lambda di, dj: self.cells(layer, i0 + di, j0 + dj).astype(np.float64)  # noqa: E731
        return (1 - ty) * ((1 - tx) * g(0, 0) + tx * g(0, 1)) + ty * ((1 - tx) * g(1, 0) + tx * g(1, 1))

    def height_at(self, x, y) -> np.ndarray:
        return self.bilinear("elevation_filled", x, y)

    def uncertainty_at(self, x, y) -> np.ndarray:
        return self.bilinear("uncertainty", x, y)

    def obstacle_distance_at(self, x, y) -> np.ndarray:
        return self.bilinear("obstacle_distance_m", x, y)

    def reference_level(self) -> float:
        """A float32 height near the map's median (the kernels' reference level)."""
        z = getattr(self.source, "reference_level", None)
        if z is not None:
            return float(np.float32(z()))
        H, W = self._shape
        vals = []
        for fy in (0.5, 0.25, 0.75):
            for fx in (0.5, 0.25, 0.75):
                i, j = int(fy * (H - 1)), int(fx * (W - 1))
                w = self.window("elevation", max(0, i - 16), min(H, i + 16), max(0, j - 16), min(W, j + 16))
                vals.append(w[np.isfinite(w)])
            if sum(v.size for v in vals):
                break
        allv = np.concatenate(vals) if vals else np.zeros(0)
        return float(np.float32(np.median(allv))) if allv.size else 0.0

    # ---- whole-map conveniences (small maps only) -----------------------------------------
    def materialise(self, layer: str) -> np.ndarray:
        """The whole of ``layer`` (refused beyond the budget)."""
        H, W = self._shape
        need = H * W * np.dtype(TILE_LAYERS[layer]).itemsize
        if need > self.budget_bytes:
            raise InputTooLarge(
                f"the whole {layer} layer of this {H:,} x {W:,}-cell terrain needs "
                f"{need / 1024**2:,.0f} MiB, over the tile-cache budget of "
                f"{self.budget_bytes / 1024**2:,.0f} MiB; this operation needs the map held whole "
                "(read a window instead, or raise ADP_TI_TILE_CACHE_MB)")
        return self.window(layer, 0, H, 0, W)

    def to_terrain(self) -> Terrain:
        """The whole map as an in-memory :class:`Terrain` (refused beyond the budget)."""
        return Terrain(elevation=self.materialise("elevation"), resolution_m=self.resolution_m,
                       origin_m=self.origin_m, obstacles=self.materialise("obstacles"),
                       uncertainty=self.materialise("uncertainty"), hazards=self.hazards,
                       valid=self.materialise("valid"), name=self.name, metadata=self.metadata,
                       crs_wkt=self.crs_wkt, unit_m=self.unit_m)

    @property
    def hazard_distance_m(self) -> np.ndarray:
        return self.to_terrain().hazard_distance_m

    def __getstate__(self):
        """Picklable for the batch engines: the source (a file source pickles as its path
        and options; an in-memory one whole) and the options travel, the cache does not."""
        d = dict(self.__dict__)
        d["_tiles"], d["_bytes"], d["_lock"] = OrderedDict(), 0, None
        d["stats"] = {k: 0 if isinstance(v, int) else 0.0 for k, v in self.stats.items()}
        for name_ in TILE_LAYERS:
            d.pop(name_, None)
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)
        self._lock = threading.RLock()
        for name_ in TILE_LAYERS:
            setattr(self, name_, LazyLayer(self, name_))

    def summary(self) -> dict:
        return {"name": self.name, "shape": list(self._shape), "resolution_m": self.resolution_m,
                "extent_m": list(self.extent_m), "tiled": True, "tile_cells": self.tile,
                "hazards": len(self.hazards), "crs": bool(self.crs_wkt)}

    def __repr__(self) -> str:
        return (f"TiledTerrain(name={self.name!r}, shape={self._shape}, resolution_m={self.resolution_m}, "
                f"origin_m={self.origin_m}, tile={self.tile}, hazards={len(self.hazards)})")


def _compact(a: np.ndarray) -> np.ndarray:
    """A layer whose cells are all alike (a DEM's validity and uncertainty, a distance
    field with no obstacle within the horizon) held as one value broadcast to the tile's
    shape (read-only, reads as the full array)."""
    flat = a.reshape(-1)
    if flat.size and np.all(flat == flat[0]) and not (a.dtype.kind == "f" and np.isnan(flat[0])):
        return np.broadcast_to(flat[:1].copy().reshape(1, 1), a.shape)
    return a


def _held_bytes(a: np.ndarray) -> int:
    """Bytes a tile layer holds (one value for a broadcast one)."""
    return a.itemsize if a.size and a.strides == (0, 0) else a.nbytes


class LazyLayer:
    """One layer of a :class:`TiledTerrain`, read like an array by window or by cells."""

    def __init__(self, terrain: TiledTerrain, name: str):
        self._t = terrain
        self.name = name
        self.dtype = np.dtype(TILE_LAYERS[name])

    @property
    def shape(self):
        return self._t.shape

    @property
    def ndim(self) -> int:
        return 2

    def __getitem__(self, key):
        if not isinstance(key, tuple) or len(key) != 2:
            raise TypeError(f"a tiled layer is read by [rows, cols], got {key!r}")
        a, b = key
        if isinstance(a, slice) and isinstance(b, slice):
            H, W = self._t.shape
            i0, i1, si = a.indices(H)
            j0, j1, sj = b.indices(W)
            if si != 1 or sj != 1:
                return self._t.materialise(self.name)[key]
            return self._t.window(self.name, i0, max(i0, i1), j0, max(j0, j1))
        return self._t.cells(self.name, a, b)

    def __array__(self, dtype=None, copy=None):
        arr = self._t.materialise(self.name)
        return arr if dtype is None else arr.astype(dtype)

    def any(self) -> bool:
        return bool(np.asarray(self).any())

    def __repr__(self) -> str:
        return f"LazyLayer({self.name!r}, shape={self.shape})"


__all__ = ["TiledTerrain", "LazyLayer", "tile_cache_bytes", "default_tile_cells", "FAR_M", "Hazard"]
