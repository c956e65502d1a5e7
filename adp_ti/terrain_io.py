"""Compatibility module (deprecated: import from :mod:`adp_ti.io`): ingestion lives in
the :mod:`adp_ti.io` package (one module per job).  Everything public is re-exported
here, so ``from adp_ti import terrain_io`` and ``from adp_ti.terrain_io import
load_terrain_any`` keep working; nothing inside the package imports this module."""

from .io import (  # noqa: F401
    DEM_EXTS,
    LAS_EXTS,
    MIN_POINTS,
    OPEN3D_EXTS,
    POINT_EXTS,
    IngestOptions,
    IngestWarning,
    LoadReport,
    check_source,
    ingest,
    load_points,
    load_terrain_any,
    memory_budget_bytes,
    obstacle_height_m,
    parse_units,
    summary_lines,
    terrain_from_dem,
    terrain_from_las_streamed,
    terrain_from_points,
    write_las_chunks,
    write_points,
)

__all__ = [
    "DEM_EXTS",
    "LAS_EXTS",
    "MIN_POINTS",
    "OPEN3D_EXTS",
    "POINT_EXTS",
    "IngestOptions",
    "IngestWarning",
    "LoadReport",
    "check_source",
    "ingest",
    "load_points",
    "load_terrain_any",
    "memory_budget_bytes",
    "obstacle_height_m",
    "parse_units",
    "summary_lines",
    "terrain_from_dem",
    "terrain_from_las_streamed",
    "terrain_from_points",
    "write_las_chunks",
    "write_points",
]
