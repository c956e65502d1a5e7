"""Terrain ingestion: point clouds and DEMs -> :class:`adp_ti.model.terrain.Terrain`.

One module per job; this package is the only part of adp_ti that imports open3d, laspy,
rasterio and pyproj, and it imports them inside the functions that need them, so
``import adp_ti`` stays light.

* :mod:`~adp_ti.io.options` -- :class:`IngestOptions`, every option of every step.
* :mod:`~adp_ti.io.readers` -- header checks and readers: :func:`load_points`.
* :mod:`~adp_ti.io.units` -- LAS / DEM units and CRS (:func:`parse_units`).
* :mod:`~adp_ti.io.gridding` -- points to per-cell statistics (one sort of 64-bit keys).
* :mod:`~adp_ti.io.layers` -- hole filling, ground filter, obstacles, uncertainty.
* :mod:`~adp_ti.io.points` -- :func:`terrain_from_points` (an array in memory).
* :mod:`~adp_ti.io.stream` -- :func:`terrain_from_las_streamed` (a LAS/LAZ file in
  bounded memory, the same layers).
* :mod:`~adp_ti.io.dem` -- :func:`terrain_from_dem`.
* :mod:`~adp_ti.io.writers` -- :func:`write_points`, :func:`write_las_chunks`.
* :mod:`~adp_ti.io.pipeline` -- :func:`ingest`, :func:`load_terrain_any`,
  :func:`summary_lines`.
* :mod:`~adp_ti.io.specs` -- :func:`~adp_ti.io.specs.load_terrain_spec` (``scene:paper-high``,
  a ``.npz``, a cloud or DEM: the command line's ``--terrain``).
* :mod:`~adp_ti.io.dem_source` -- :class:`~adp_ti.io.dem_source.DemSource` (a DEM, COG or
  VRT read by window) and :func:`~adp_ti.io.dem_source.open_source` (any windowed source
  from a path or a spec).
* :mod:`~adp_ti.io.copc` -- :class:`~adp_ti.io.copc.CopcSource` (a COPC gridded by
  spatial query), :func:`~adp_ti.io.copc.write_copc`.
* :mod:`~adp_ti.io.tilestore` -- the tiled on-disk store (``TileStoreWriter``,
  ``TileStoreSource``); :mod:`~adp_ti.io.store_ingest` -- a LAS/LAZ or a DEM into one
  in bounded memory (``adp-ti ingest SOURCE --store DIR``).

The formulas, thresholds and their rationale are in ``docs/ingestion.md``.
"""

from .common import (
    DEM_EXTS,
    LAS_EXTS,
    MIN_POINTS,
    OPEN3D_EXTS,
    POINT_EXTS,
    IngestWarning,
    check_source,
    memory_budget_bytes,
    obstacle_height_m,
)
from .dem import terrain_from_dem
from .options import IngestOptions
from .pipeline import ingest, load_terrain_any, summary_lines
from .points import terrain_from_points
from .readers import LoadReport, load_points
from .stream import terrain_from_las_streamed
from .units import parse_units
from .writers import write_las_chunks, write_points
from . import copc, tilestore  # noqa: F401,E402  (they register their source kinds for open_source)

__all__ = [
    "DEM_EXTS", "LAS_EXTS", "MIN_POINTS", "OPEN3D_EXTS", "POINT_EXTS", "IngestOptions",
    "IngestWarning", "LoadReport", "check_source", "ingest", "load_points", "load_terrain_any",
    "memory_budget_bytes", "obstacle_height_m", "parse_units", "summary_lines",
    "terrain_from_dem", "terrain_from_las_streamed", "terrain_from_points", "write_las_chunks",
    "write_points",
]
