"""Synthetic terrain files for benchmarks and tests, written in bounded memory.

Every file samples one analytic surface, :func:`surface_z`, defined in world metres, so
tiles of a mosaic are continuous across their seams and a test can compare any read with
the formula.  The surface is smooth rolling hills (a few sines, about 30 m of relief over
kilometres) plus flat-topped obstacle blocks (3 m tall, 6-20 m wide) on a 100 m lattice,
about one lattice cell in five holding one.

* :func:`write_dem` -- a tiled, deflate-compressed GeoTIFF (UTM by default) written block
  by block (``10_000 x 10_000`` at 1 m is the issue's "1 m LiDAR tile");
* :func:`write_mosaic` -- an ``n x n`` mosaic of such tiles and the VRT that joins them;
* :func:`write_las` -- a LAS/LAZ of N points on the same surface, chunk by chunk.

rasterio and laspy are used through :mod:`adp_ti.io` (the only package that imports them).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

#: Default origin (the south-west corner, metres, UTM 10N-sized coordinates).
ORIGIN_M = (500000.0, 4200000.0)
#: Default CRS (WGS 84 / UTM zone 10N).
EPSG = 32610
#: Obstacle lattice spacing (m), block height (m).
BLOCK_PITCH_M = 100.0
BLOCK_HEIGHT_M = 3.0


def _hash01(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
    """A deterministic pseudo-random number in [0, 1) for each integer lattice cell."""
    h = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(np.float64) / float(1 << 24)


def ground_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The smooth hills (m) at world coordinates (m), without the blocks."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return (100.0 + 8.0 * np.sin(x / 731.0) * np.cos(y / 613.0)
            + 4.0 * np.sin((x + 2.0 * y) / 293.0) + 1.5 * np.cos((x - y) / 157.0))


def blocks_z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Heights (m) the obstacle blocks add at world coordinates (0 off the blocks)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    i = np.floor(x / BLOCK_PITCH_M).astype(np.int64)
    j = np.floor(y / BLOCK_PITCH_M).astype(np.int64)
    on = _hash01(i, j, 1) < 0.2
    half = 3.0 + 7.0 * _hash01(i, j, 2)
    cx = (i + 0.5) * BLOCK_PITCH_M
    cy = (j + 0.5) * BLOCK_PITCH_M
    inside = on & (np.abs(x - cx) < half) & (np.abs(y - cy) < half)
    return np.where(inside, BLOCK_HEIGHT_M, 0.0)


def surface_z(x, y) -> np.ndarray:
    """The whole surface: hills plus blocks (float64 metres)."""
    return ground_z(x, y) + blocks_z(x, y)


def dem_window(x0: float, y_top: float, res: float, h: int, w: int) -> np.ndarray:
    """(h, w) float32 pixels of a north-up raster whose top-left corner is (x0, y_top):
    row 0 north, pixel centres sampled."""
    xs = x0 + (np.arange(w) + 0.5) * res
    ys = y_top - (np.arange(h) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    return surface_z(X, Y).astype(np.float32)


def write_dem(path, shape=(10_000, 10_000), res: float = 1.0, origin=ORIGIN_M, *,
              block: int = 512, epsg: int | None = EPSG, nodata: float | None = -9999.0,
              holes: bool = False, compress: str = "deflate", progress: bool | None = None) -> Path:
    """Write an ``(H, W)`` north-up GeoTIFF of :func:`surface_z` at ``res`` metres, south-west
    corner ``origin``, tiled ``block x block``, block by block (memory: one block).

    ``holes=True`` punches nodata discs (radius 1.5-6 cells) on a 37-cell lattice (about
    1.5 % of the cells), deterministically, to exercise hole filling."""
    from ..io.dem_source import write_geotiff_blocks

    H, W = int(shape[0]), int(shape[1])
    x0, y0 = float(origin[0]), float(origin[1])
    y_top = y0 + H * res

    def block_fn(r, c, h, w):
        a = dem_window(x0 + c * res, y_top - r * res, res, h, w)
        if holes and nodata is not None:
            a = _punch(a, r, c, nodata)
        return a

    return write_geotiff_blocks(path, (H, W), res, (x0, y_top), block_fn, block=block, epsg=epsg,
                                nodata=nodata, compress=compress, progress=progress)


def _punch(a: np.ndarray, r0: int, c0: int, nodata: float) -> np.ndarray:
    """Nodata discs on a 37-cell lattice of the whole raster (global pixel indices, so the
    holes do not depend on the block size)."""
    h, w = a.shape
    ii, jj = np.mgrid[r0:r0 + h, c0:c0 + w]
    bi, bj = ii // 37, jj // 37
    on = _hash01(bi, bj, 3) < 0.35
    rad = 1.5 + 4.5 * _hash01(bi, bj, 4)
    d = np.hypot(ii - (bi * 37 + 18), jj - (bj * 37 + 18))
    a = a.copy()
    a[on & (d <= rad)] = nodata
    return a


def write_mosaic(folder, n: int = 2, tile_shape=(10_000, 10_000), res: float = 1.0,
                 origin=ORIGIN_M, *, block: int = 512, epsg: int | None = EPSG,
                 progress: bool | None = None) -> Path:
    """An ``n x n`` mosaic of :func:`write_dem` tiles (``tile_<row>_<col>.tif``, row 0
    north) and ``mosaic.vrt`` joining them; the surface is continuous across the seams.
    Returns the VRT's path."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    th, tw = int(tile_shape[0]), int(tile_shape[1])
    x0, y0 = float(origin[0]), float(origin[1])
    names = []
    for r in range(n):
        for c in range(n):
            # row r counts from the north: its south edge is (n - 1 - r) tiles up
            o = (x0 + c * tw * res, y0 + (n - 1 - r) * th * res)
            name = f"tile_{r}_{c}.tif"
            write_dem(d / name, (th, tw), res, o, block=block, epsg=epsg, progress=progress)
            names.append((r, c, name))
    return write_vrt(d / "mosaic.vrt", [(d / nm, r * th, c * tw) for r, c, nm in names],
                     (n * th, n * tw), res, (x0, y0 + n * th * res), epsg=epsg, block=block,
                     tile_shape=(th, tw))


def write_vrt(path, tiles, shape, res: float, top_left, *, epsg: int | None = EPSG,
              block: int = 512, tile_shape=None, nodata: float | None = -9999.0) -> Path:
    """A VRT of float32 single-band tiles: ``tiles`` = [(path, row_offset, col_offset)],
    every tile ``tile_shape`` cells (rows from the north); ``top_left`` = the mosaic's
    north-west corner.  Paths are written relative to the VRT."""
    from xml.sax.saxutils import escape

    from ..io.dem_source import crs_wkt

    p = Path(path)
    H, W = int(shape[0]), int(shape[1])
    srs = ""
    if epsg is not None:
        srs = f"  <SRS>{escape(crs_wkt(epsg))}</SRS>\n"
    gt = f"{top_left[0]!r}, {res!r}, 0.0, {top_left[1]!r}, 0.0, {-res!r}"
    parts = [f'<VRTDataset rasterXSize="{W}" rasterYSize="{H}">\n', srs,
             f"  <GeoTransform>{gt}</GeoTransform>\n",
             '  <VRTRasterBand dataType="Float32" band="1">\n']
    if nodata is not None:
        parts.append(f"    <NoDataValue>{nodata!r}</NoDataValue>\n")
    for tp, r, c in tiles:
        th, tw = tile_shape
        try:
            rel = Path(tp).resolve().relative_to(p.parent.resolve())
        except ValueError:
            rel = Path(tp).resolve()
        parts.append(
            "    <SimpleSource>\n"
            f'      <SourceFilename relativeToVRT="{0 if rel.is_absolute() else 1}">{escape(str(rel))}'
            "</SourceFilename>\n"
            "      <SourceBand>1</SourceBand>\n"
            f'      <SourceProperties RasterXSize="{tw}" RasterYSize="{th}" DataType="Float32" '
            f'BlockXSize="{block}" BlockYSize="{block}"/>\n'
            f'      <SrcRect xOff="0" yOff="0" xSize="{tw}" ySize="{th}"/>\n'
            f'      <DstRect xOff="{c}" yOff="{r}" xSize="{tw}" ySize="{th}"/>\n'
            "    </SimpleSource>\n")
    parts.append("  </VRTRasterBand>\n</VRTDataset>\n")
    tmp = p.with_name(p.name + ".part")
    tmp.write_text("".join(parts))
    tmp.replace(p)
    return p


def las_chunks(n: int, extent_m=(1000.0, 1000.0), origin=ORIGIN_M, *, seed: int = 0,
               noise_m: float = 0.03, chunk: int = 1 << 20):
    """N points uniformly over ``extent_m`` (x, y) from ``origin``, z on
    :func:`surface_z` plus Gaussian noise: ``(m, 3)`` float64 chunks."""
    rng = np.random.default_rng(seed)
    ex, ey = float(extent_m[0]), float(extent_m[1])
    x0, y0 = float(origin[0]), float(origin[1])
    for s in range(0, int(n), chunk):
        m = min(chunk, int(n) - s)
        x = x0 + rng.random(m) * ex
        y = y0 + rng.random(m) * ey
        z = surface_z(x, y) + rng.normal(0.0, noise_m, m)
        yield np.column_stack([x, y, z])


def write_las(path, n: int, extent_m=None, origin=ORIGIN_M, *, density_per_m2: float = 20.0,
              seed: int = 0, epsg: int | None = EPSG, progress: bool | None = None) -> Path:
    """A LAS/LAZ of ``n`` points on :func:`surface_z` (``extent_m`` default: the square
    holding ``density_per_m2``), written chunk by chunk (memory: one chunk)."""
    from tqdm.auto import tqdm

    from ..io import write_las_chunks

    if extent_m is None:
        side = math.sqrt(n / density_per_m2)
        extent_m = (side, side)
    bar = tqdm(total=int(n), unit="pt", unit_scale=True, desc=f"writing {Path(path).name}",
               leave=False, disable=(None if progress is None else not progress))

    def chunks():
        for blk in las_chunks(n, extent_m, origin, seed=seed):
            bar.update(blk.shape[0])
            yield blk

    try:
        return write_las_chunks(path, chunks(), offset=(origin[0], origin[1], 0.0), scale_m=0.001,
                                epsg=epsg)
    finally:
        bar.close()


def _timed_child(args, env=None) -> dict:
    """Run ``adp-ti`` with ``args`` in a fresh process: wall and CPU seconds (the child's
    and its workers'), its peak RSS (bytes) and its stdout."""
    import resource
    import subprocess
    import sys
    import time

    code = "import sys; from adp_ti.cli import main; sys.argv = ['adp-ti'] + sys.argv[1:]; main()"
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                          text=True, env=env)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        from . import BenchmarkError

        raise BenchmarkError(f"adp-ti {' '.join(map(str, args))} failed: {proc.stderr.strip()[-2000:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu, "peak_rss_bytes": r1.ru_maxrss * 1024,
            "stdout": proc.stdout}


def run_store_bench(points: int = 40_000_000, dem_side: int = 10_000, tmpdir=None,
                    echo=print) -> dict:
    """Write a ``points``-point LAS and a ``dem_side``² 1 m GeoTIFF (0 skips either) in a
    temporary folder, ingest each into a tile store in a fresh process (``adp-ti ingest
    ... --store``) and print and return wall time, CPU time and peak RSS.  The peak RSS is
    the largest of this process's children so far (run it from a fresh process)."""
    import json
    import os
    import tempfile

    res = {}
    with tempfile.TemporaryDirectory(prefix="adp_ti_store_", dir=tmpdir) as tmp:
        d = Path(tmp)
        if points:
            las = write_las(d / "bench.las", points)
            r = _timed_child(["ingest", las, "--store", d / "las_store", "--json"])
            r["s"] = json.loads(r["stdout"])["seconds"]
            res.update({"las_points": points, "las_store_s": r["s"], "las_store_wall_s": r["wall_s"],
                        "las_store_cpu_s": r["cpu_s"], "las_store_peak_rss_bytes": r["peak_rss_bytes"]})
            echo(f"LAS -> store  {points:,} points: {r['s']:.1f} s ({r['wall_s']:.1f} s with start-up), "
                 f"{r['cpu_s']:.1f} s CPU, "
                 f"peak RSS {r['peak_rss_bytes'] / 2**20:,.0f} MiB (target <= 10 s, <= 1 GiB)")
            las.unlink()
        if dem_side:
            dem = write_dem(d / "bench.tif", (dem_side, dem_side), 1.0)
            r = _timed_child(["ingest", dem, "--store", d / "dem_store", "--json"])
            r["s"] = json.loads(r["stdout"])["seconds"]
            cells = float(dem_side) ** 2
            res.update({"dem_cells": cells, "dem_store_s": r["s"], "dem_store_wall_s": r["wall_s"],
                        "dem_store_cpu_s": r["cpu_s"],
                        "dem_store_mcells_per_s": cells / r["s"] / 1e6,
                        "dem_store_peak_rss_bytes": r["peak_rss_bytes"]})
            echo(f"DEM -> store  {dem_side:,}^2 cells: {r['s']:.1f} s = "
                 f"{cells / r['s'] / 1e6:.1f} M cells/s ({r['cpu_s']:.1f} s CPU, "
                 f"{os.cpu_count()} CPUs; target >= 20 M cells/s)")
    return res
