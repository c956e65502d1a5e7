"""LAS/LAZ to a Terrain without holding the points: two passes over the file.

Pass 1 reads the file chunk by chunk (``laspy.open(...).chunk_iterator``) for the exact
bounds of the kept points, so the grid frame and the z quantisation are the ones the
in-memory path would pick.  Pass 2 turns every chunk into the same 64-bit sort keys
(:class:`adp_ti.io.gridding.KeyMaker`), 8 bytes per point instead of the 24 bytes of
the float64 points plus the 8 of the keys, and the per-cell statistics come from the
same sorted runs.  The layers are therefore identical to the in-memory ones.

When even the keys would exceed the memory budget (a file of billions of points), the
grid is cut into bands of whole rows that each hold at most the budget's worth of keys:
one more pass counts the points per row, then one pass per band collects that band's
keys.  Cells never straddle bands, so the statistics are again the same.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import ConfigError, DegenerateInput, PointCloudReadError
from ..model.terrain import Terrain
from .common import GRID_BYTES_PER_CELL, LAS_EXTS, check_source, memory_budget_bytes
from .gridding import CellGrids, KeyMaker, check_resolution, frame_from_extent, parse_statistic
from .options import IngestOptions
from .points import terrain_from_grids
from .readers import LasSource, LoadReport

#: Smallest key buffer a band gets (points), whatever the budget says.
MIN_BAND_POINTS = 1 << 20


def _bar(total: int, progress):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="pt", unit_scale=True, desc="ingest (streamed)",
                disable=(None if progress is None else not progress), leave=False)


def open_las_stream(path, resolution_m, opts: IngestOptions, fix: str):
    """What every streamed LAS/LAZ ingestion checks and opens first (into memory here,
    into a tile store in :mod:`adp_ti.io.store_ingest`): no filter that needs all points
    (``fix`` says what to do instead), the resolution and statistic, a LAS/LAZ file.
    Returns (resolution, statistic kind, percentile, path, LoadReport, LasSource)."""
    if opts.remove_outliers or opts.voxel_m is not None:
        raise ConfigError(f"remove_outliers and voxel_m need all points in memory; they cannot be "
                          f"streamed: {fix}")
    res = check_resolution(resolution_m)
    kind, pct = parse_statistic(opts.statistic)
    p, ext = check_source(path)
    if ext not in LAS_EXTS:
        raise PointCloudReadError(f"streaming reads LAS/LAZ; {p.name} is {ext}")
    report = LoadReport(path=p.name, format=LAS_EXTS[ext])
    return res, kind, pct, p, report, LasSource(p, LAS_EXTS[ext], opts, report)


def terrain_from_las_streamed(path, resolution_m: float = 0.5, options: IngestOptions | None = None,
                              *, progress: bool | None = None, max_band_points: int | None = None,
                              **kw) -> tuple[Terrain, LoadReport]:
    """A LAS/LAZ file to ``(Terrain, LoadReport)`` in bounded memory.

    Same options and the same layers as ``ingest(path, resolution_m, ...)`` on the
    loaded points (:func:`adp_ti.io.points.terrain_from_points`), except the open3d
    filters (``remove_outliers``, ``voxel_m``), which need every point at once.

    Memory: the rasters (about 96 B per cell, checked against the budget first) plus
    8 B per point for the sort keys, at most ``max_band_points`` (default: what the
    budget leaves after the rasters) at a time; beyond that, bands of rows.  A progress
    bar shows on a terminal (``progress=True``/``False`` forces it)."""
    opts = IngestOptions.from_kwargs(options, **kw)
    t0 = time.perf_counter()
    res, kind, pct, p, report, src = open_las_stream(
        path, resolution_m, opts, "load the points (stream=False) or drop the filters")
    budget = memory_budget_bytes(opts.memory_budget)
    if not opts.name:
        opts = IngestOptions.from_kwargs(opts, name=p.stem)

    bar = _bar(2 * src.n, progress)
    try:
        # pass 1: bounds, class counts, drops
        for _ in src.chunks(count=True, progress=bar):
            pass
        n = src.kept
        if opts.ground_only and n == 0:
            raise DegenerateInput(f"{p} has no ground-class (2) points; drop ground_only")
        if n == 0:
            raise DegenerateInput(f"all {report.points_in_file:,} points of {p.name} are filtered "
                                  "out: nothing to build a terrain from")
        if n < opts.min_points:
            raise DegenerateInput(f"{p.name} gives {n} usable points; at least {opts.min_points} "
                                  "are needed")
        report.points_kept = n
        report.read_s = time.perf_counter() - t0
        ox, oy, H, W = frame_from_extent(src.lo, src.hi, 0, res, opts.bounds, budget)
        cap = max_band_points
        if cap is None:
            cap = max(MIN_BAND_POINTS, int((budget - H * W * GRID_BYTES_PER_CELL) // 8))
        cap = max(1, int(cap))
        t_grid0 = time.perf_counter()
        km = KeyMaker(ox, oy, res, H, W, src.lo[2], src.hi[2])
        grids = CellGrids.empty(H, W)
        binned = None
        if n <= cap:
            # pass 2: every key at once
            key = np.empty(n, dtype=np.int64)
            pos = 0
            for blk in src.chunks(count=False, progress=bar):
                pos += km.keys(blk, key[pos:])
            if pos < n:
                key.resize(pos, refcheck=False)
            gridded, bands = pos, 1
            if pos:
                binned = km.binned(key)
                grids.add(binned, kind, pct)
            del key
            occupied = 0 if binned is None else int(binned.cells.shape[0])
            if opts.obstacle_min_points == 1:
                binned = None
        else:
            if opts.obstacle_min_points > 1:
                raise ConfigError(
                    f"obstacle_min_points > 1 needs the sort keys of all {n:,} points at once "
                    f"({n * 8 / 2**20:,.0f} MiB), more than the memory budget leaves; raise "
                    "memory_budget or use obstacle_min_points=1")
            gridded, bands = _banded(src, km, grids, kind, pct, cap, bar)
            occupied = int(np.count_nonzero(grids.count))
    finally:
        bar.close()
    if gridded < opts.min_points:
        raise DegenerateInput(f"only {gridded} points lie in the grid; at least {opts.min_points} "
                              "are needed")
    if occupied == 1 and opts.bounds is None:
        raise DegenerateInput(f"all points fall in one {res:g} m cell: use a finer resolution")
    meta = {"source": "points", "streamed": True, "passes": 2 if bands == 1 else 3 + bands - 1,
            "bands": bands, "points_given": n, "points_gridded": int(gridded),
            "dropped_nonfinite": int(km.nonfinite), "dropped_outside": int(km.outside),
            "grid_s": round(time.perf_counter() - t_grid0, 6)}
    terrain = terrain_from_grids(grids, res, ox, oy, opts, kind, binned=binned, meta=meta,
                                 report=report, t0=t0)
    return terrain, report


def _banded(src: LasSource, km: KeyMaker, grids: CellGrids, kind, pct, cap: int, bar):
    """Bands of whole rows holding at most ``cap`` points each (a row holding more is a
    band by itself): one pass for the per-row counts, one per band for its keys."""
    H, W, zbits = km.H, km.W, km.zbits
    rows = np.zeros(H, dtype=np.int64)
    bar.total += src.n  # the counting pass
    for blk in src.chunks(count=False, progress=bar):
        rows += np.bincount(km.rows_of(blk), minlength=H)
    bands = []
    r0, acc = 0, 0
    for r in range(H):
        if acc and acc + rows[r] > cap:
            bands.append((r0, r, acc))
            r0, acc = r, 0
        acc += int(rows[r])
    bands.append((r0, H, acc))
    bands = [b for b in bands if b[2] > 0]
    bar.total += src.n * max(0, len(bands) - 1)
    buf = np.empty(km.C, dtype=np.int64)
    gridded = 0
    for r0, r1, m in bands:
        # every band pass sees every point: keep one pass's drop counts
        km.nonfinite = km.outside = 0
        key = np.empty(m, dtype=np.int64)
        lo_cell, hi_cell = np.int64(r0 * W) << zbits, np.int64(r1 * W) << zbits
        pos = 0
        for blk in src.chunks(count=False, progress=bar):
            for s in range(0, blk.shape[0], km.C):
                k = km.keys_block(blk[s:s + km.C], buf)
                kk = buf[:k]
                sel = kk[(kk >= lo_cell) & (kk < hi_cell)]
                key[pos:pos + sel.shape[0]] = sel
                pos += sel.shape[0]
        if pos != m:
            raise PointCloudReadError(f"{src.p} changed while it was read (band rows {r0}..{r1}: "
                                      f"{pos:,} points, {m:,} counted before)")
        grids.add(km.binned(key), kind, pct)
        gridded += pos
        del key
    return gridded, len(bands)
