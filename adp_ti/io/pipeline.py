"""One entry point for files: :func:`ingest` (cloud or DEM, in memory or streamed),
:func:`load_terrain_any` (``.npz`` too) and the summary that ``adp-ti ingest`` prints."""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, PointCloudReadError
from ..model.terrain import FILLED, MEASURED, UNKNOWN, Terrain
from .common import DEM_EXTS, GRID_BYTES_PER_POINT, LAS_EXTS, POINT_EXTS, check_source, memory_budget_bytes
from .dem import terrain_from_dem
from .gridding import check_resolution
from .options import IngestOptions
from .points import terrain_from_points
from .readers import LoadReport, load_points


def ingest(path, resolution_m: float | None = 0.5, options: IngestOptions | None = None,
           **kw) -> tuple[Terrain, LoadReport | None]:
    """A point cloud or DEM file to ``(Terrain, LoadReport or None)``.

    Options: an :class:`~adp_ti.io.options.IngestOptions` and/or its field names as
    keywords.  For a DEM, ``resolution_m=None`` keeps the raster's own pixel size and
    point-cloud-only options are refused.  A LAS/LAZ file is streamed
    (:func:`adp_ti.io.stream.terrain_from_las_streamed`: two passes, the points are never
    held) when ``stream=True``, or when ``stream`` is None and loading its points would
    exceed the memory budget; the layers are the same either way."""
    opts = IngestOptions.from_kwargs(options, **kw)
    p, ext = check_source(path)
    if ext in DEM_EXTS:
        return terrain_from_dem(p, opts, resolution_m=resolution_m), None
    if ext not in POINT_EXTS:
        raise PointCloudReadError(f"{p} is neither a point cloud nor a DEM")
    dem_only = opts.dem_only_set()
    if dem_only:
        raise ConfigError(f"{', '.join(dem_only)} apply to DEMs, not to a point cloud")
    if resolution_m is None:
        raise ConfigError("a point cloud needs a grid resolution (resolution_m)")
    if not opts.name:
        opts = IngestOptions.from_kwargs(opts, name=p.stem)
    if ext in LAS_EXTS and _should_stream(p, opts):
        from .stream import terrain_from_las_streamed

        return terrain_from_las_streamed(p, resolution_m, opts)
    if opts.stream and ext not in LAS_EXTS:
        raise ConfigError(f"streaming reads LAS/LAZ only; {p.name} is {ext}: drop stream=True")
    pts, report = load_points(p, opts, return_report=True)
    terrain = terrain_from_points(pts, resolution_m, opts, report=report)
    return terrain, report


def _should_stream(p, opts: IngestOptions) -> bool:
    if opts.stream is not None:
        if opts.stream and (opts.remove_outliers or opts.voxel_m is not None):
            raise ConfigError("remove_outliers and voxel_m need all points in memory; they "
                              "cannot be streamed: drop stream=True or the filters")
        return bool(opts.stream)
    if opts.remove_outliers or opts.voxel_m is not None:
        return False
    from .readers import check_las_header

    n = check_las_header(p).point_count  # the header checked against the file size, no laspy
    return n * (24 + GRID_BYTES_PER_POINT) > memory_budget_bytes(opts.memory_budget)


def load_terrain_any(path_or_spec, resolution_m: float = 0.5, options: IngestOptions | None = None,
                     **kw) -> Terrain:
    """A Terrain from whatever ``path_or_spec`` is: a :class:`Terrain` (returned as is), a
    ``.npz`` written by :meth:`Terrain.save`, a point cloud (gridded at ``resolution_m``)
    or a DEM (at its own pixel size unless ``dem_resolution_m`` is given).  Other keyword
    arguments as for :func:`ingest`."""
    if isinstance(path_or_spec, Terrain):
        return path_or_spec
    if resolution_m is not None:  # checked for every file type (a .npz ignores it)
        check_resolution(resolution_m)
    p, ext = check_source(path_or_spec)
    if ext == ".npz":
        return Terrain.load(p)
    if ext in DEM_EXTS:
        return ingest(p, kw.pop("dem_resolution_m", None), options, **kw)[0]
    kw.pop("dem_resolution_m", None)
    return ingest(p, resolution_m, options, **kw)[0]


def summary_lines(terrain: Terrain, report: LoadReport | None = None) -> list[str]:
    """The lines ``adp-ti ingest`` prints: points read and dropped, grid, cell shares,
    elevation range."""
    from .readers import units_origin

    lines = list(report.summary_lines()) if report is not None else []
    meta = terrain.metadata.get("ingest", {})
    if meta.get("source") == "dem":
        lines.append(f"read      {meta.get('file')} (DEM band {meta.get('band')}, "
                     f"{meta.get('nodata_cells', 0):,} nodata cells)")
        lines.append(f"units     x/y {meta.get('units_xy')}, z {meta.get('units_z')}; "
                     f"{units_origin(meta.get('units_source'))}" + (f", CRS {meta['crs']}" if meta.get("crs") else ""))
        for note in meta.get("notes", []):
            lines.append(f"note      {note}")
    elif meta:
        extra = []
        if meta.get("dropped_nonfinite"):
            extra.append(f"{meta['dropped_nonfinite']:,} non-finite")
        if meta.get("dropped_outside"):
            extra.append(f"{meta['dropped_outside']:,} outside the bounds")
        if extra:
            lines.append("dropped   " + ", ".join(extra) + " (while gridding)")
        how = ", streamed in two passes" if meta.get("streamed") else ""
        lines.append(f"gridded   {meta.get('points_gridded', 0):,} points, statistic "
                     f"{meta.get('statistic')}, {meta.get('total_s', 0.0):.2f} s{how}")
    H, W = terrain.shape
    x0, x1, y0, y1 = terrain.extent_m
    lines.append(f"grid      {H:,} rows x {W:,} cols at {terrain.resolution_m:g} m "
                 f"({x1 - x0:,.1f} m x {y1 - y0:,.1f} m, origin {x0:.2f}, {y0:.2f})")
    n = H * W
    v = terrain.valid if terrain.valid is not None else np.full(terrain.shape, MEASURED, np.uint8)
    meas, fill = int((v == MEASURED).sum()), int((v == FILLED).sum())
    unk = n - meas - fill
    obst = int(terrain.obstacles.sum())
    lines.append(f"cells     valid {100 * (meas + fill) / n:.1f}% (measured {100 * meas / n:.1f}%, "
                 f"filled {100 * fill / n:.1f}%), unknown {100 * unk / n:.1f}%, "
                 f"obstacle {100 * obst / n:.1f}%")
    e = terrain.elevation[np.isfinite(terrain.elevation)]
    lines.append(f"elevation {float(e.min()):.2f} .. {float(e.max()):.2f} m")
    u = terrain.uncertainty[v != UNKNOWN]
    if u.size:
        lines.append(f"uncert.   mean {float(u.mean()):.3f}, max {float(u.max()):.3f} (valid cells)")
    if meta.get("obstacle_height_m") is not None:
        lines.append(f"obstacles above {meta['obstacle_height_m']:.2f} m (vehicle ground clearance)")
    for w in meta.get("warnings", []):
        lines.append(f"warning   {w}")
    return lines
