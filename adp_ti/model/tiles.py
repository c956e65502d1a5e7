"""Terrain sources read by window: the seam between ingestion and the planner.

A :class:`TileSource` describes a map too large to hold (a DEM, a VRT mosaic, a tiled
on-disk store made by ``adp-ti ingest``) and hands out its *base layers* for any window
of cells, on demand.  The planner side (:class:`adp_ti.model.tiled.TiledTerrain`)
derives what the vehicle model needs from those windows (filled heights, blocked codes,
obstacle distance, the clearance-bound layers) tile by tile, in a cache bounded by a
memory budget; nothing reads the whole map.

Frames are those of :class:`~adp_ti.model.terrain.Terrain`: row 0 south, column 0 west,
cell (i, j) centred at ``origin_m + ((j + 0.5) res, (i + 0.5) res)``, metres.

The contract a source keeps (tested for every source in ``tests/test_tiles*.py``):

* ``read(i0, i1, j0, j1)`` returns the layers of rows ``[i0, i1)`` x columns
  ``[j0, j1)``, a window inside ``[0, H) x [0, W)``;
* **a cell reads the same whatever window holds it**: a source whose layers come from
  neighbourhood filters (hole filling, obstacle tests) computes each window with the halo
  those filters need, so tiles agree at their seams;
* it is cheap to keep open (file handles, no pixels) and may be opened again in another
  process from :meth:`TileSource.spec` (the batch engines do so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class RasterInfo:
    """What a source is, without its pixels.

    Attributes:
        shape: (H, W) cells of the whole map.
        resolution_m: cell size in metres.
        origin_m: (x, y) of the south-west outer corner, metres (the source CRS's
            coordinates times ``unit_m``).
        crs_wkt: the source CRS as WKT, or None when the source has none.
        unit_m: metres per horizontal unit of the source CRS (1 for metres, 0.3048 for
            international feet); coordinates in the CRS are ``metres / unit_m``.
        block: the source's natural block size in cells (reads aligned to it are
            quickest), 0 when it has none.
        name: a short name for summaries.
        metadata: ingestion notes (JSON-serialisable).
    """

    shape: tuple[int, int]
    resolution_m: float
    origin_m: tuple[float, float]
    crs_wkt: str | None = None
    unit_m: float = 1.0
    block: int = 0
    name: str = ""
    metadata: dict = field(default_factory=dict)


@dataclass
class Window:
    """Base layers of one window, each (h, w).

    Attributes:
        elevation: float32 metres; NaN where ``valid == UNKNOWN`` (and only there).
        valid: uint8 ``MEASURED`` / ``FILLED`` / ``UNKNOWN`` codes, or None (all measured).
        obstacles: bool cells the body must not overlap.
        uncertainty: float32 in [0, 1].
    """

    elevation: np.ndarray
    valid: np.ndarray | None
    obstacles: np.ndarray
    uncertainty: np.ndarray


@runtime_checkable
class TileSource(Protocol):
    """A map read by window (see the module docstring for the contract)."""

    info: RasterInfo

    def read(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        """The base layers of rows [i0, i1) x columns [j0, j1)."""
        ...

    def spec(self) -> str:
        """A string that opens this source again (a path, or ``scheme:...``)."""
        ...


class ArraySource:
    """An in-memory :class:`~adp_ti.model.terrain.Terrain` as a :class:`TileSource` (the
    reference every other source and the windowed planner are compared with)."""

    def __init__(self, terrain):
        from .terrain import Terrain

        if not isinstance(terrain, Terrain):
            raise TypeError(f"ArraySource wraps an adp_ti.Terrain, got {type(terrain).__name__}")
        self.terrain = terrain
        self.info = RasterInfo(shape=tuple(terrain.shape), resolution_m=terrain.resolution_m,
                               origin_m=tuple(terrain.origin_m),
                               crs_wkt=getattr(terrain, "crs_wkt", None),
                               unit_m=float(getattr(terrain, "unit_m", 1.0)), block=0,
                               name=terrain.name, metadata=dict(terrain.metadata))

    def read(self, i0: int, i1: int, j0: int, j1: int) -> Window:
        t = self.terrain
        s = (slice(i0, i1), slice(j0, j1))
        return Window(elevation=t.elevation[s], valid=None if t.valid is None else t.valid[s],
                      obstacles=t.obstacles[s], uncertainty=t.uncertainty[s])

    def reference_level(self) -> float:
        """The kernels' reference level of the whole map (:func:`median_level`)."""
        return median_level(self.terrain.elevation_filled)

    def spec(self) -> str:
        raise NotImplementedError("an in-memory terrain has no spec; save it first")


def median_level(elevation_filled: np.ndarray) -> float:
    """A float32 height near the median of a filled (H, W) height grid: the median of the
    grid or, beyond a million cells, of a regular sample of about a million.  The
    kernels store heights relative to it so that float32 keeps millimetres."""
    H, W = elevation_filled.shape
    step = max(1, int(math.ceil(math.sqrt(H * W / 1_000_000))))
    return float(np.float32(np.median(elevation_filled[::step, ::step])))
