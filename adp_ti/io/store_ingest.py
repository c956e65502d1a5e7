"""Ingest into a tile store (:mod:`adp_ti.io.tilestore`) in bounded memory.

* :func:`las_to_store` -- a LAS/LAZ of any size: pass 1 reads the file for the exact
  bounds of the kept points (so the grid frame and the z quantisation are those of
  :func:`~adp_ti.io.stream.terrain_from_las_streamed`); pass 2 turns each chunk into the
  same 64-bit sort keys and appends them to one temporary file per *band* of whole rows
  (the band plus its halo, so keys of halo rows go to two bands); then each band is
  sorted, gridded (:class:`~adp_ti.io.gridding.CellGrids`), its layers built
  (:func:`~adp_ti.io.layers.build_layers` on band + halo, cropped) and its tiles written.
  Memory: one band's keys and rasters (``band_mb``); disk: the keys once more (8 B per
  point, a little more for the halo rows).
* :func:`dem_to_store` -- a DEM / VRT / COG through :class:`~adp_ti.io.dem_source.DemSource`
  compute blocks, in ``workers`` processes.

Both give the layers of the whole-map path cell for cell (tested).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DegenerateInput, PointCloudReadError
from ..model.tiles import RasterInfo, Window
from .gridding import Binned, CellGrids, KeyMaker, frame_from_extent
from .layers import halo_parts, layers_halo, pmf_windows
from .options import IngestOptions
from .points import point_layers
from .readers import LoadReport
from .stream import open_las_stream
from .tilestore import TILE, TileStoreSource, TileStoreWriter, store_from_source

#: Default memory a band may take (MiB): its sort keys plus its rasters and the layer
#: computation's working set.
BAND_MB = 560
#: Bytes per band cell: the grids (E f8, count i4, var f4, zmax f8 = 24 B) plus the
#: layers' working rasters (about 96 B, docs/ingestion.md).
BAND_BYTES_PER_CELL = 120


def _bar(total: int, progress, desc: str, unit: str = "pt"):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit=unit, unit_scale=True, desc=desc, leave=False,
                disable=(None if progress is None else not progress))


def _plan_bands(H: int, W: int, res: float, opts: IngestOptions, tile: int, band_rows, band_mb,
                points_per_cell: float):
    f, _ = pmf_windows(res, opts.max_object_m or 1.0)
    unit = tile * f // math.gcd(tile, f)
    halo = layers_halo(res, fill_holes=opts.fill_holes, max_fill_m=opts.max_fill_m,
                       max_object_m=opts.max_object_m, points=True)
    halo = -(-halo // f) * f
    if band_rows is None:
        per_row = W * (BAND_BYTES_PER_CELL + 8.0 * points_per_cell)
        rows = int((float(band_mb) * 2**20) // max(per_row, 1.0)) - 2 * halo
        band_rows = max(unit, (rows // unit) * unit)
    else:
        if not (isinstance(band_rows, (int, np.integer)) and band_rows >= 1):
            raise ConfigError(f"band_rows must be a positive integer, got {band_rows!r}")
        band_rows = max(unit, -(-int(band_rows) // unit) * unit)
    bands = [(r, min(H, r + band_rows)) for r in range(0, H, band_rows)]
    return bands, halo, band_rows


def las_to_store(path, out, resolution_m: float = 0.5, options: IngestOptions | None = None, *,
                 tile: int = TILE, band_rows: int | None = None, band_mb: float = BAND_MB,
                 overwrite: bool = False, progress: bool | None = None, tmpdir=None,
                 **kw) -> tuple[TileStoreSource, LoadReport]:
    """Stream a LAS/LAZ into a tile store at ``out`` (see the module docstring).

    Options as for :func:`~adp_ti.io.stream.terrain_from_las_streamed` (no open3d
    filters); ``band_rows`` forces the band height (cells; default: what ``band_mb`` MiB
    holds), ``tmpdir`` the folder of the temporary key files (default: inside ``out``).
    Returns (the store opened, the load report)."""
    opts = IngestOptions.from_kwargs(options, **kw)
    if not (isinstance(band_mb, (int, float)) and math.isfinite(band_mb) and band_mb > 0):
        raise ConfigError(f"band_mb must be > 0 MiB, got {band_mb!r}")
    t0 = time.perf_counter()
    res, kind, pct, p, report, src = open_las_stream(path, resolution_m, opts,
                                                     "drop the filters (a store is streamed)")
    name = opts.name or p.stem
    bar = _bar(2 * src.n, progress, f"ingest {p.name} -> store")
    try:
        for _ in src.chunks(count=True, progress=bar, points=False):
            pass
        n = src.kept
        if n == 0:
            raise DegenerateInput(f"all {report.points_in_file:,} points of {p.name} are filtered "
                                  "out: nothing to build a terrain from")
        if n < opts.min_points:
            raise DegenerateInput(f"{p.name} gives {n} usable points; at least {opts.min_points} "
                                  "are needed")
        report.points_kept = n
        report.read_s = time.perf_counter() - t0
        ox, oy, H, W = frame_from_extent(src.lo, src.hi, 0, res, opts.bounds, 1 << 62)
        km = KeyMaker(ox, oy, res, H, W, src.lo[2], src.hi[2])
        grid_mode = opts.obstacle_min_points == 1
        if grid_mode:
            blocks, halo, band_rows, band_cols = _plan_blocks(H, W, res, opts, tile, band_rows,
                                                              band_mb)
            bands = blocks
        else:
            bands, halo, band_rows = _plan_bands(H, W, res, opts, tile, band_rows, band_mb,
                                                 n / float(H * W))
        if not grid_mode:
            ext_rows = [(max(0, a - halo), min(H, b + halo)) for a, b in bands]
        info = RasterInfo(shape=(H, W), resolution_m=res, origin_m=(ox, oy),
                          crs_wkt=report.crs_wkt, unit_m=float(report.scale_xy_m or 1.0),
                          block=tile, name=name, metadata={})
        writer = TileStoreWriter(out, info, tile=tile, overwrite=overwrite)
        tmp = Path(tempfile.mkdtemp(prefix=".keys_", dir=str(tmpdir or writer.path)))
        try:
            if grid_mode:
                gridded = _spill_grid_layer(src, bar, tmp, blocks, band_rows, band_cols, halo, km,
                                            H, W, res, opts, kind, pct, writer, progress)
            else:
                gridded = _spill_bands(src, bar, tmp, bands, ext_rows, km, W, res, opts, kind,
                                       pct, writer, progress)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    finally:
        bar.close()
    if gridded < opts.min_points:
        raise DegenerateInput(f"only {gridded} points lie in the grid; at least {opts.min_points} "
                              "are needed")
    meta = {"ingest": {"source": "points", "file": p.name, "streamed": True, "store": True,
                       "passes": 2, "bands": len(bands), "band_rows": band_rows,
                       "band_cols": band_cols if grid_mode else W,
                       "blocks_small_halo": getattr(writer, "blocks_small", None),
                       "blocks_full_halo": getattr(writer, "blocks_full", None),
                       "halo_cells": halo, "statistic": kind, "points_given": int(n),
                       "points_gridded": int(gridded), "dropped_nonfinite": int(km.nonfinite),
                       "dropped_outside": int(km.outside), "crs": report.crs,
                       "total_s": round(time.perf_counter() - t0, 6), "load": report.as_dict(),
                       **{k: getattr(opts, k) for k in ("fill_holes", "max_fill_m", "obstacle_m",
                                                         "ground_slope", "dh_max_m",
                                                         "max_object_m")}}}
    writer.close(meta)
    return TileStoreSource(writer.path), report


def _spill_bands(src, bar, tmp, bands, ext_rows, km, W, res, opts, kind, pct, writer, progress):
    """obstacle_min_points > 1 (the within-cell test needs each halo cell's keys): every
    band's keys with its halo rows go to its own file, then each band is gridded whole."""
    files = [open(tmp / f"band{b}.keys", "wb") for b in range(len(bands))]
    counts = np.zeros(len(bands), dtype=np.int64)
    zb = km.zbits
    lims = [(np.int64(a * W) << zb, np.int64(b * W) << zb) for a, b in ext_rows]
    buf = np.empty(0, dtype=np.int64)
    try:
        for blk in src.chunks(count=False, progress=bar):
            if buf.shape[0] < blk.shape[0]:
                buf = np.empty(blk.shape[0], dtype=np.int64)
            k = km.keys(blk, buf)
            kk = buf[:k]
            if len(bands) == 1:
                files[0].write(kk.tobytes())
                counts[0] += k
                continue
            for b, (lo, hi) in enumerate(lims):
                sel = kk[(kk >= lo) & (kk < hi)]
                if sel.shape[0]:
                    files[b].write(sel.tobytes())
                    counts[b] += sel.shape[0]
    finally:
        for fh in files:
            fh.close()
    bar.close()
    return _grid_bands(tmp, bands, ext_rows, counts, km, W, res, opts, kind, pct,
                       writer, progress)


def _prefetch(gen, depth: int = 2):
    """Iterate ``gen`` in a thread, ``depth`` items ahead (reading and decoding the next
    chunk while this one is keyed and spilled); its exceptions are raised here."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    END = object()

    def run():
        try:
            for item in gen:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
            q.put(END)
        except BaseException as exc:  # handed to the consumer
            q.put(exc)

    t = threading.Thread(target=run, name="adp-ti-prefetch", daemon=True)
    t.start()
    try:
        while True:
            item = q.get()
            if item is END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while t.is_alive():
            try:
                q.get(timeout=0.05)
            except Exception:
                pass
        t.join()


def _plan_blocks(H, W, res, opts, tile, band_rows, band_mb):
    """Core blocks whose region (the block plus the halo) holds at most ``band_mb`` MiB of
    rasters: full-width bands of as many rows as fit (the halo costs rows only), else,
    on a map too wide for that, square blocks.  Sizes are multiples of the ground filter's
    pooling factor (tiles cut by a block edge are merged on disk).  Returns
    ([(r0, r1, c0, c1)], halo, block rows, block columns)."""
    f, _ = pmf_windows(res, opts.max_object_m or 1.0)
    _, small, halo = halo_parts(res, fill_holes=opts.fill_holes, max_fill_m=opts.max_fill_m,
                                max_object_m=opts.max_object_m, points=True)
    halo = -(-halo // f) * f
    # sized for the small halo, which most blocks take; a block near a far hole builds on
    # the full one, up to ((b + 2 halo) / (b + 2 small)) times the budget
    plan = -(-small // f) * f
    floor_ = max(f, (MIN_BLOCK // f) * f)
    cells = float(band_mb) * 2**20 / BAND_BYTES_PER_CELL  # region cells that fit
    if band_rows is not None:
        if not (isinstance(band_rows, (int, np.integer)) and band_rows >= 1):
            raise ConfigError(f"band_rows must be a positive integer, got {band_rows!r}")
        rows, cols = -(-int(band_rows) // f) * f, W
    else:
        rows = (int(cells // W) - 2 * plan) // f * f
        if rows >= floor_ or 2 * plan >= H:
            rows, cols = max(rows, floor_), W
        else:
            b = (int(math.sqrt(cells)) - 2 * plan) // f * f
            rows = cols = max(b, floor_)
            if cols >= W:
                cols = W
    blocks = [(r, min(H, r + rows), c, min(W, c + cols))
              for r in range(0, H, rows) for c in range(0, W, cols)]
    return blocks, halo, rows, cols


#: The smallest block side :func:`_plan_blocks` makes (cells), whatever the budget says.
MIN_BLOCK = 128


def _spill_grid_layer(src, bar, tmp: Path, blocks, rows: int, cols: int, halo: int, km: KeyMaker,
                      H: int, W: int, res: float, opts: IngestOptions, kind, pct,
                      writer: TileStoreWriter, progress) -> int:
    """Pass 2 spills every key once, to its core block's file; each block is then sorted
    and gridded alone (its cells' points are all there) and its grids saved; last, each
    block's layers are built on the block plus halo, assembled from its neighbours'
    grids, and its tiles written.  Returns the points gridded."""
    zb = km.zbits
    nbr, nbc = -(-H // rows), -(-W // cols)
    files = {}
    counts = np.zeros((nbr, nbc), dtype=np.int64)
    buf = np.empty(0, dtype=np.int64)
    lims = [(np.int64(bi * rows * W) << zb, np.int64(min(H, (bi + 1) * rows) * W) << zb)
            for bi in range(nbr)]
    try:
        for blk in _prefetch(src.chunks(count=False, progress=bar)):
            if buf.shape[0] < blk.shape[0]:
                buf = np.empty(blk.shape[0], dtype=np.int64)
            k = km.keys(blk, buf)
            kk = buf[:k]
            if nbr * nbc == 1:
                groups = [(0, kk)]
            elif nbc == 1:  # full-width bands: a band is a range of keys
                groups = []
                for b, (lo, hi) in enumerate(lims):
                    sel = kk[(kk >= lo) & (kk < hi)]
                    if sel.shape[0]:
                        groups.append((b, sel))
            else:
                cell = kk >> zb
                bid = (cell // W) // rows * nbc + (cell % W) // cols
                del cell
                order = np.argsort(bid, kind="stable")
                sb = bid[order]
                cuts = np.flatnonzero(np.diff(sb)) + 1
                starts = np.r_[0, cuts]
                groups = [(int(sb[a]), kk[order[a:b]]) for a, b in zip(starts, np.r_[cuts, k])]
            for b, sel in groups:
                fh = files.get(b)
                if fh is None:
                    fh = files[b] = open(tmp / f"block{b}.keys", "wb")
                fh.write(sel.tobytes())
                counts.flat[b] += sel.shape[0]
    finally:
        for fh in files.values():
            fh.close()
    bar.close()
    # grid each block alone, in a thread that runs ahead of the layers (NumPy's sorts and
    # reductions release the GIL: the two share the machine's cores)
    def grid_block(bi: int, bj: int) -> int:
        r0, r1, c0, c1 = bi * rows, min(H, (bi + 1) * rows), bj * cols, min(W, (bj + 1) * cols)
        b = bi * nbc + bj
        h, w = r1 - r0, c1 - c0
        g = np.zeros(h * w, dtype=_GRID_DTYPE)
        g["E"] = np.nan
        g["zmax"] = -np.inf
        n_pts = 0
        if counts[bi, bj]:
            f = tmp / f"block{b}.keys"
            key = np.fromfile(f, dtype=np.int64)
            f.unlink()
            if key.shape[0] != counts[bi, bj]:
                raise PointCloudReadError(f"the temporary key file of block {b} holds "
                                          f"{key.shape[0]:,} keys, {int(counts[bi, bj]):,} "
                                          "written: the disk is full or the folder was "
                                          "changed; free space and retry")
            if w == W:  # a full-width band: the block's cells are a range of the map's
                key -= np.int64(r0 * W) << zb
            else:  # in chunks, in place (no key-sized temporaries)
                for s0 in range(0, key.shape[0], 1 << 20):
                    kk = key[s0:s0 + (1 << 20)]
                    cell = kk >> zb
                    kk &= km.zmask
                    kk |= ((cell // W - r0) * w + (cell % W - c0)) << zb
                del kk, cell
            grids = CellGrids.empty(h, w)
            binned = Binned.from_keys(key, zb, km.z0, km.q)
            grids.add(binned, kind, pct)
            n_pts = int(key.shape[0])
            del key, binned
            g["E"], g["count"], g["var"], g["zmax"] = grids.E, grids.count, grids.var, grids.zmax
            del grids
        np.save(tmp / f"block{b}.grid.npy", g.reshape(h, w), allow_pickle=False)
        return n_pts

    import concurrent.futures as cf

    pool = cf.ThreadPoolExecutor(max_workers=1)
    futs = {(bi, bj): pool.submit(grid_block, bi, bj) for bi in range(nbr) for bj in range(nbc)}
    # layers per block, on the block plus halo (the small halo where no far hole is near)
    from .dem_source import BlockedSource

    halos = BlockedSource()
    f, _ = pmf_windows(res, opts.max_object_m or 1.0)
    halos._set_halos(res, opts, f, points=True)
    assert halos.halo == halo
    lbar = _bar(H * W, progress, "grids, layers -> tiles", unit="cell")
    try:
        _layer_blocks(blocks, futs, rows, cols, nbc, halo, halos, tmp, H, W, res, opts, writer, lbar)
        gridded = sum(f.result() for f in futs.values())
    finally:
        for f in futs.values():
            f.cancel()
        pool.shutdown(wait=True)
        lbar.close()
    writer.blocks_small, writer.blocks_full = halos.blocks_small, halos.blocks_full
    return gridded


def _layer_blocks(blocks, futs, rows, cols, nbc, halo, halos, tmp, H, W, res, opts, writer, lbar):
    """Each block's layers on the block plus halo, from its neighbours' saved grids
    (waiting for the gridding thread where it has not got there yet)."""
    def assemble(a0, a1, b0, b1, fields):
        out = {k: np.empty((a1 - a0, b1 - b0), dtype=_GRID_DTYPE[k]) for k in fields}
        for bi in range(a0 // rows, (a1 - 1) // rows + 1):
            for bj in range(b0 // cols, (b1 - 1) // cols + 1):
                futs[(bi, bj)].result()  # its grids are on disk (or its error is raised)
                g = np.load(tmp / f"block{bi * nbc + bj}.grid.npy", mmap_mode="r")
                s0, s1 = max(a0, bi * rows), min(a1, (bi + 1) * rows)
                t0_, t1_ = max(b0, bj * cols), min(b1, (bj + 1) * cols)
                part = g[s0 - bi * rows:s1 - bi * rows, t0_ - bj * cols:t1_ - bj * cols]
                for k in fields:
                    out[k][s0 - a0:s1 - a0, t0_ - b0:t1_ - b0] = part[k]
                del g, part
        return out

    for (r0, r1, c0, c1) in blocks:
        a0, a1, b0, b1 = max(0, r0 - halo), min(H, r1 + halo), max(0, c0 - halo), min(W, c1 + halo)
        # the counts of the full region decide how much of it the layers need; only that
        # part's grids are assembled
        cnt = assemble(a0, a1, b0, b1, ("count",))["count"]
        rs, cs = halos.layer_box(cnt > 0, (a0, a1, b0, b1), (r0, r1, c0, c1))
        del cnt
        a0, a1 = a0 + (rs.start or 0), a0 + (rs.stop if rs.stop is not None else a1 - a0)
        b0, b1 = b0 + (cs.start or 0), b0 + (cs.stop if cs.stop is not None else b1 - b0)
        reg = assemble(a0, a1, b0, b1, ("E", "count", "var", "zmax"))
        grids = CellGrids(a1 - a0, b1 - b0, reg["E"].ravel(), reg["count"].ravel(),
                          reg["var"].ravel(), reg["zmax"].ravel())
        del reg
        try:
            elev, valid, obst, U, _ = point_layers(grids, res, opts, None)
        except DegenerateInput:  # no finite cell in the region: UNKNOWN tiles
            lbar.update((r1 - r0) * (c1 - c0))
            continue
        del grids
        s = (slice(r0 - a0, r1 - a0), slice(c0 - b0, c1 - b0))
        writer.write(r0, c0, Window(elevation=elev[s], valid=valid[s], obstacles=obst[s],
                                    uncertainty=U[s]))
        del elev, valid, obst, U
        lbar.update((r1 - r0) * (c1 - c0))


#: Per-cell grids of a block on disk: the statistic, the count, the variance, the highest z.
_GRID_DTYPE = np.dtype([("E", "<f8"), ("count", "<i4"), ("var", "<f4"), ("zmax", "<f8")])


def _grid_bands(tmp: Path, bands, ext_rows, counts, km: KeyMaker, W: int, res: float,
                opts: IngestOptions, kind, pct, writer: TileStoreWriter, progress) -> int:
    """Sort, grid, build and write each band; returns the points gridded (core rows)."""
    zb = km.zbits
    gridded = 0
    bar = _bar(int(sum(b - a for a, b in bands)) * W, progress, "layers -> tiles", unit="cell")
    try:
        for b, ((r0, r1), (e0, e1)) in enumerate(zip(bands, ext_rows)):
            f = tmp / f"band{b}.keys"
            if counts[b] == 0:
                f.unlink(missing_ok=True)
                bar.update((r1 - r0) * W)
                continue
            key = np.fromfile(f, dtype=np.int64)
            f.unlink()
            if key.shape[0] != counts[b]:
                raise PointCloudReadError(f"the temporary key file of band {b} holds {key.shape[0]:,} "
                                          f"keys, {int(counts[b]):,} written: the disk is full or "
                                          "the folder was changed; free space and retry")
            key -= np.int64(e0 * W) << zb
            binned = Binned.from_keys(key, zb, km.z0, km.q)
            # points in the core rows (the halo rows' points belong to their own bands)
            c_lo, c_hi = (r0 - e0) * W, (r1 - e0) * W
            inside = (binned.cells >= c_lo) & (binned.cells < c_hi)
            gridded += int(binned.counts[inside].sum())
            grids = CellGrids.empty(e1 - e0, W)
            grids.add(binned, kind, pct)
            if opts.obstacle_min_points == 1:
                binned = None
                del key
            try:
                elev, valid, obst, U, _ = point_layers(grids, res, opts, binned)
            except DegenerateInput:  # no finite cell in the band and its halo: UNKNOWN tiles
                bar.update((r1 - r0) * W)
                continue
            del grids, binned
            s = slice(r0 - e0, r1 - e0)
            writer.write(r0, 0, Window(elevation=elev[s], valid=valid[s], obstacles=obst[s],
                                       uncertainty=U[s]))
            bar.update((r1 - r0) * W)
    finally:
        bar.close()
    return gridded


#: dem_to_store's compute block (cells): larger than DemSource's default, so the halo
#: (201 cells at 1 m where no far hole is near) adds 1.6x the cells instead of 1.9x;
#: a worker's memory grows with the square of the block plus its halo.
DEM_STORE_BLOCK = 1536


def dem_to_store(path, out, options: IngestOptions | None = None, *, tile: int = TILE,
                 workers: int | None = None, compute_block: int | None = None,
                 overwrite: bool = False, progress: bool | None = None, **kw) -> TileStoreSource:
    """A DEM / VRT / COG into a tile store, compute block by compute block (each a whole
    number of tiles), in ``workers`` processes (default: the CPUs, at most 4)."""
    from .dem_source import DemSource

    cb = compute_block or max(tile, (DEM_STORE_BLOCK // tile) * tile)
    if cb % tile:
        cb = -(-cb // tile) * tile
    src = DemSource(path, options, compute_block=cb, cache_blocks=1, **kw)
    if src.compute_block % tile:
        raise ConfigError(f"the compute block ({src.compute_block}) must be a multiple of the tile "
                          f"({tile}); pick a tile that divides it")
    if workers is None:
        workers = max(1, min(4, os.cpu_count() or 1))
    t0 = time.perf_counter()
    H, W = src.info.shape
    st = store_from_source(src, out, tile=tile, overwrite=overwrite, band_rows=src.compute_block,
                           workers=workers, progress=progress,
                           metadata={"ingest": {**src.info.metadata.get("ingest", {}),
                                                "store": True, "workers": int(workers)}})
    st.ingest_s = time.perf_counter() - t0
    st.cells_per_s = H * W / max(st.ingest_s, 1e-9)
    return st
