"""Points (an in-memory array) to a :class:`~adp_ti.model.terrain.Terrain`, and the last step
shared with the streamed path: per-cell grids to layers, warnings and metadata."""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from ..errors import ConfigError, DegenerateInput
from ..model.terrain import Terrain
from ..model.vehicle import Vehicle
from .common import IngestWarning, memory_budget_bytes, obstacle_height_m
from .gridding import Binned, CellGrids, bin_points, check_resolution, grid_frame, parse_statistic
from .layers import build_layers, resolution_advice
from .options import IngestOptions


def terrain_from_points(points, resolution_m: float = 0.5, options: IngestOptions | None = None, *,
                        report=None, **kw) -> Terrain:
    """Grid an (N, 3) point array (metres) into a :class:`Terrain`.

    Cells: origin snapped to a multiple of ``resolution_m`` below the smallest x, y (or
    ``bounds = (x_min, y_min, x_max, y_max)``, points outside dropped and counted); rows
    along +y (row 0 south), columns along +x.

    Layers:

    * ``count``: finite points per cell.  ``variance``: sample variance of their z
      (ddof 1, 0 for one point).
    * ``elevation``: per-cell ``statistic``: 'min', 'max', 'mean', 'median', 'pNN' (a
      percentile, NumPy's linear rule) or a number.  The default 'p10' follows ground
      under vegetation (the lowest returns) but is less sensitive than 'min' to single
      low outliers (multipath, below-ground noise).
    * ``valid``: MEASURED where count > 0; FILLED where an empty cell lies within
      ``max_fill_m`` (default max(2 m, 3 cells), Chebyshev distance) of measured cells and
      ``fill_holes`` is on -- its height is the mean of the measured cells in the smallest
      square window holding any; UNKNOWN (NaN elevation) elsewhere.
    * ``obstacles``, with h = ``obstacle_m`` (default the vehicle's ground clearance,
      :func:`obstacle_height_m`), the union of (1) *within-cell*: at least
      ``obstacle_min_points`` points stand more than h + s * res * sqrt 2 above the
      cell's elevation, s the smallest robust local slope in the 3 x 3 neighbourhood
      (capped at tan(max_pitch)); (2) *step*: the cell's elevation exceeds a
      4-neighbour's by more than h + tan(max_pitch) * res (a diagonal's: ... * res *
      sqrt 2), i.e. by more than the clearance beyond the steepest slope the vehicle may
      climb; (3) *objects*: connected regions that a progressive morphological filter
      (Zhang et al. 2003; ``ground_slope``, ``dh_max_m``, windows up to
      ``max_object_m``) finds standing off the ground, kept where they touch a cell of
      (1) or (2) and stand more than h above the filter's ground -- whole buildings and
      tree crowns become obstacles, smooth mounds do not.
    * ``uncertainty`` U in [0, 1], the raster of the cost f_u (U per metre; weight 1 makes
      U = 1 cost one extra metre per metre): measured cells
      ``1 - (1 - s2/(s2 + sigma_ref^2)) (1 - n_ref/(n_ref + n))`` with s2 the variance, n
      the count, ``sigma_ref`` = clearance / 3 (a 3-sigma spread equal to the clearance
      gives 0.5), ``n_ref`` = ``density_ref``; filled cells 0.5 rising to 1 at the fill
      limit; unknown cells 1.

    Options: an :class:`~adp_ti.io.options.IngestOptions` and/or its field names as
    keywords (``statistic``, ``bounds``, ``fill_holes``, ``max_fill_m``, ``vehicle``,
    ``obstacle_m``, ``obstacle_min_points``, ``ground_slope``, ``dh_max_m``,
    ``max_object_m``, ``sigma_ref_m``, ``density_ref``, ``min_points``,
    ``memory_budget``, ``name``); ``report`` is the :class:`LoadReport` to keep in the
    metadata.

    When the resolution is far finer than the point spacing (fewer than 0.25 points per
    cell over the data), an :class:`~adp_ti.io.common.IngestWarning` names a better
    resolution; the text is also kept in ``metadata["ingest"]["warnings"]``.

    Raises ConfigError (bad parameters), DegenerateInput (too few points, one cell, no
    point in bounds), InputTooLarge (grid over the memory budget, checked first).
    """
    opts = IngestOptions.from_kwargs(options, **kw)
    t0 = time.perf_counter()
    res = check_resolution(resolution_m)
    kind, pct = parse_statistic(opts.statistic)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points must be an (N, 3) array of x, y, z, got shape {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number) or np.issubdtype(pts.dtype, np.complexfloating):
        raise ConfigError(f"points must be real numbers, got dtype {pts.dtype}")
    if pts.dtype != np.float64:
        pts = pts.astype(np.float64)
    budget = memory_budget_bytes(opts.memory_budget)
    n_in = int(pts.shape[0])
    if n_in < opts.min_points:
        raise DegenerateInput(f"{n_in} points given; at least {opts.min_points} are needed")
    t_grid0 = time.perf_counter()
    ox, oy, H, W, frame = grid_frame(pts, res, opts.bounds, budget)
    binned, stats = bin_points(pts, ox, oy, res, H, W, frame["z_lo"], frame["z_hi"])
    if stats["in_grid"] < opts.min_points:
        raise DegenerateInput(f"only {stats['in_grid']} finite points lie in the grid; at least "
                              f"{opts.min_points} are needed")
    if binned.cells.shape[0] == 1 and opts.bounds is None:
        raise DegenerateInput(f"all points fall in one {res:g} m cell: use a finer resolution")
    grids = CellGrids.empty(H, W)
    grids.add(binned, kind, pct)
    t_grid = time.perf_counter() - t_grid0
    if opts.obstacle_min_points == 1:
        binned = None  # the sort keys are not needed any more: free them before the rasters
    meta = {"source": "points", "points_given": n_in, "points_gridded": int(stats["in_grid"]),
            "dropped_nonfinite": int(stats["nonfinite"]), "dropped_outside": int(stats["outside"]),
            "grid_s": round(t_grid, 6)}
    return terrain_from_grids(grids, res, ox, oy, opts, kind, binned=binned, meta=meta,
                              report=report, t0=t0)


def terrain_from_grids(grids: CellGrids, res: float, ox: float, oy: float, opts: IngestOptions,
                       kind: str, *, binned: Binned | None, meta: dict, report=None,
                       t0: float | None = None) -> Terrain:
    """Per-cell grids to the Terrain (layers, resolution warning, metadata).  ``binned``
    holds the sort keys when ``obstacle_min_points > 1`` needs them (else None)."""
    t0 = time.perf_counter() if t0 is None else t0
    elevation, valid, obst, U, info = point_layers(grids, res, opts, binned)
    _, count, var, _ = grids.rasters()
    advice = resolution_advice(count, res)
    warn = [advice] if advice else []
    for w in warn:
        warnings.warn(w, IngestWarning, stacklevel=3)
    meta = {**meta, "statistic": kind, "obstacle_min_points": int(opts.obstacle_min_points),
            "total_s": round(time.perf_counter() - t0, 6), **info, "warnings": warn}
    if report is not None:
        meta["load"] = report.as_dict()
    return Terrain(elevation=elevation, resolution_m=res, origin_m=(ox, oy), obstacles=obst,
                   uncertainty=U, valid=valid, variance=var, count=count, name=opts.name,
                   metadata={"ingest": meta},
                   crs_wkt=None if report is None else report.crs_wkt,  # the source's CRS
                   unit_m=1.0 if report is None else report.scale_xy_m)


def point_layers(grids: CellGrids, res: float, opts: IngestOptions, binned: Binned | None):
    """(elevation, valid, obstacles, uncertainty, info) of gridded points: the layers of
    :func:`~adp_ti.io.layers.build_layers` with the within-cell obstacle test (a cell
    whose highest point, or its ``obstacle_min_points``-th highest, stands more than the
    allowance above the cell's elevation) and the uncertainty references.  The whole-map
    ingestion (:func:`terrain_from_grids`) and the tile store's bands
    (:mod:`adp_ti.io.store_ingest`) both make their layers here.  ``binned`` holds the
    sort keys when ``obstacle_min_points > 1`` needs them (else None)."""
    H, W = grids.H, grids.W
    E, count, var, zmax = grids.rasters()
    v = opts.vehicle or Vehicle()
    sig = (obstacle_height_m(v) / 3.0) if opts.sigma_ref_m is None else float(opts.sigma_ref_m)
    if not (math.isfinite(sig) and sig > 0):
        raise ConfigError(f"sigma_ref_m must be > 0, got {opts.sigma_ref_m!r}")
    min_pts = opts.obstacle_min_points
    if min_pts > 1 and binned is None:
        raise ConfigError("obstacle_min_points > 1 needs the sort keys of every cell")

    def within_fn(E_all, h_cell):
        # cells whose highest point stands more than h above the cell's elevation
        thr_z = E_all + h_cell
        with np.errstate(invalid="ignore"):
            hit = zmax > thr_z
        if min_pts > 1 and hit.any():
            runs = np.flatnonzero(hit.ravel()[binned.cells])
            n_above = binned.count_above(runs, thr_z.ravel()[binned.cells[runs]])
            hit = np.zeros(H * W, dtype=bool)
            hit[binned.cells[runs[n_above >= min_pts]]] = True
            hit = hit.reshape(H, W)
        return hit

    return build_layers(E, count, var, res, fill_holes=opts.fill_holes, max_fill_m=opts.max_fill_m,
                        vehicle=v, obstacle_m=opts.obstacle_m, ground_slope=opts.ground_slope,
                        dh_max_m=opts.dh_max_m, max_object_m=opts.max_object_m, sigma_ref_m=sig,
                        density_ref=opts.density_ref, within_fn=within_fn)
