"""Ingestion commands: ``ingest`` and ``bench ingest``.

``adp-ti ingest CLOUD_OR_DEM --resolution 0.5 --out terrain.npz [--plot terrain.png]``
reads a point cloud (PLY, PCD, XYZ, PTS, LAS, LAZ) or a DEM raster, builds the terrain
layers (:mod:`adp_ti.io`), prints a summary and writes the ``.npz`` (and the
figure) only when everything succeeded.  ``--out DIR`` (no suffix, or an existing
directory) or ``--store DIR`` writes a tiled terrain store instead, in bounded memory: a
LAS/LAZ streamed band by band, a DEM / VRT / COG block by block
(:mod:`adp_ti.io.store_ingest`).

``adp-ti bench ingest`` prints gridding throughput (points per second, parsing
excluded) and the time and peak memory of a synthetic cloud written as LAS and ingested
from file in a fresh process.  Figures, not timed tests.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import typer

from .common import FIGURE_EXTS, app, bench_app, check_output, fail, friendly


@app.command("ingest")
@friendly
def ingest_cmd(
    source: Path = typer.Argument(..., help="Point cloud (.ply .pcd .xyz .pts .las .laz) or DEM "
                                            "(.tif .tiff .asc .vrt .img).", show_default=False),
    out: Optional[Path] = typer.Option(
        None, "--out", "-o",
        help="Terrain file to write (.npz), or a directory (a name without a suffix, or an "
             "existing directory) for a tiled terrain store (--terrain opens it like a DEM)."),
    store: Optional[Path] = typer.Option(
        None, "--store", help="Write a tiled terrain store into this directory (same as --out DIR)."),
    tile: int = typer.Option(512, "--tile", min=16, help="Store: cells a tile side."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Store: replace an existing store."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1,
                                          help="Store from a DEM: processes (default: the CPUs, "
                                               "at most 4)."),
    resolution: Optional[float] = typer.Option(
        None, "--resolution", "-r",
        help="Cell size in metres (default 0.5 for clouds; a DEM keeps its pixel size)."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Also draw the layers (PNG/PDF/SVG)."),
    statistic: str = typer.Option("p10", "--statistic",
                                  help="Per-cell elevation: min, max, mean, median or pNN "
                                       "(a percentile; p10 follows ground under vegetation)."),
    ground_only: bool = typer.Option(False, "--ground-only", help="LAS/LAZ: ground class (2) only."),
    units: Optional[str] = typer.Option(None, "--units",
                                        help="File units (m, ft, us-ft ...), overriding the CRS."),
    z_units: Optional[str] = typer.Option(None, "--z-units", help="Vertical units if different."),
    keep_noise: bool = typer.Option(False, "--keep-noise", help="LAS/LAZ: keep noise classes 7 and 18."),
    remove_outliers: bool = typer.Option(False, "--remove-outliers",
                                         help="Statistical outlier removal (open3d, 20 neighbours, 2 std)."),
    voxel: Optional[float] = typer.Option(None, "--voxel", help="Voxel downsampling size in metres (open3d)."),
    no_fill: bool = typer.Option(False, "--no-fill", help="Leave empty cells unknown."),
    max_fill: Optional[float] = typer.Option(None, "--max-fill-m",
                                             help="Fill empty cells up to this distance from data "
                                                  "(default max(2 m, 3 cells))."),
    obstacle_m: Optional[float] = typer.Option(None, "--obstacle-m",
                                               help="Obstacle height above ground (default: the "
                                                    "vehicle's ground clearance)."),
    memory_budget_mb: Optional[float] = typer.Option(None, "--memory-budget-mb",
                                                     help="Memory budget (default 4096 or "
                                                          "$ADP_TI_MEMORY_BUDGET_MB)."),
    stream: Optional[bool] = typer.Option(
        None, "--stream/--no-stream",
        help="LAS/LAZ: read the file in two passes without holding the points (same layers); "
             "default: only when the points would not fit in the memory budget."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """Point cloud or DEM -> terrain layers (.npz): elevation, variance, count, valid,
    obstacles, uncertainty."""
    import warnings

    from .. import io as aio

    if store is None and out is not None and (out.is_dir() or out.suffix == ""):
        store, out = out, None
    if store is not None and out is not None:
        fail("give --out FILE.npz or a store directory (--store DIR / --out DIR), not both")
    if store is None and out is None:
        fail("give --out FILE.npz, or --store DIR / --out DIR for a tiled terrain store")
    if store is not None:
        if plot is not None:
            fail("--plot draws a whole-map terrain; it does not apply to a tiled store")
        return _ingest_store(source, store, resolution, tile=tile, overwrite=overwrite,
                             workers=workers, statistic=statistic, ground_only=ground_only,
                             units=units, z_units=z_units, keep_noise=keep_noise,
                             remove_outliers=remove_outliers, voxel=voxel, no_fill=no_fill,
                             max_fill=max_fill, obstacle_m=obstacle_m,
                             memory_budget_mb=memory_budget_mb, stream=stream, as_json=as_json)
    check_output(out, "--out", (".npz",))  # an existing, writable folder; before any work
    check_output(plot, "--plot", FIGURE_EXTS)
    src, ext = aio.check_source(source)
    is_dem = ext in aio.DEM_EXTS
    if is_dem and (ground_only or keep_noise or remove_outliers or voxel is not None
                   or stream is not None or statistic != "p10"):
        fail("--ground-only, --keep-noise, --remove-outliers, --voxel, --statistic and "
             "--stream/--no-stream apply to point clouds, not to a DEM")
    kw = dict(fill_holes=not no_fill, max_fill_m=max_fill, obstacle_m=obstacle_m, units=units,
              z_units=z_units)
    if memory_budget_mb is not None:
        kw["memory_budget"] = memory_budget_mb * 1024**2
    if not is_dem:
        kw.update(statistic=statistic, ground_only=ground_only, drop_noise=not keep_noise,
                  remove_outliers=remove_outliers, voxel_m=voxel, stream=stream)
    opts = aio.IngestOptions(**kw)
    res = resolution if is_dem else (0.5 if resolution is None else resolution)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # the warnings are in the terrain's metadata and printed with the summary
        warnings.simplefilter("ignore", aio.IngestWarning)
        terrain, report = aio.ingest(src, res, opts)
    elapsed = time.perf_counter() - t0
    lines = aio.summary_lines(terrain, report)
    written = []
    try:
        if plot is not None:
            from ..plotting.ingest import plot_layers

            written.append(plot_layers(terrain, plot))
        written.append(terrain.save(out))
    except OSError as exc:
        for w in written:
            Path(w).unlink(missing_ok=True)
        fail(f"cannot write the output: {exc}")
    warned = terrain.metadata.get("ingest", {}).get("warnings", [])
    if as_json:
        payload = {"terrain": terrain.summary(), "ingest": terrain.metadata.get("ingest", {}),
                   "seconds": round(elapsed, 3), "written": [str(w) for w in written]}
        typer.echo(json.dumps(payload, indent=1, default=str))
        for w in warned:
            typer.echo(f"warning: {w}", err=True)
        return
    for line in lines:
        typer.echo(line)
    typer.echo(f"time      {elapsed:.2f} s")
    for w in written:
        typer.echo(f"wrote     {w}")


def _ingest_store(source, store, resolution, *, tile, overwrite, workers, statistic, ground_only,
                  units, z_units, keep_noise, remove_outliers, voxel, no_fill, max_fill,
                  obstacle_m, memory_budget_mb, stream, as_json):
    """``adp-ti ingest SOURCE --store DIR``: a LAS/LAZ streamed, or a DEM block by block,
    into a tiled terrain store (adp_ti.io.tilestore)."""
    from .. import io as aio
    from ..io import store_ingest

    src, ext = aio.check_source(source)
    is_dem = ext in aio.DEM_EXTS
    if not is_dem and ext not in aio.LAS_EXTS:
        fail(f"a store is made from a LAS/LAZ or a DEM; {src.name} is {ext}: ingest it to .npz")
    if remove_outliers or voxel is not None:
        fail("--remove-outliers and --voxel need all points in memory; a store is streamed")
    if is_dem and (ground_only or keep_noise or stream is not None or statistic != "p10"):
        fail("--ground-only, --keep-noise, --statistic and --stream/--no-stream apply to point "
             "clouds, not to a DEM")
    parent = Path(store).resolve().parent
    if not parent.is_dir():
        fail(f"--store {store}: the folder {parent} does not exist; create it first")
    kw = dict(fill_holes=not no_fill, max_fill_m=max_fill, obstacle_m=obstacle_m, units=units,
              z_units=z_units)
    if memory_budget_mb is not None:
        kw["memory_budget"] = memory_budget_mb * 1024**2
    t0 = time.perf_counter()
    if is_dem:
        st = store_ingest.dem_to_store(src, store, aio.IngestOptions(**kw), tile=tile,
                                       workers=workers, overwrite=overwrite,
                                       resolution_m=resolution)
        report = None
    else:
        kw.update(statistic=statistic, ground_only=ground_only, drop_noise=not keep_noise)
        st, report = store_ingest.las_to_store(src, store, 0.5 if resolution is None else resolution,
                                               aio.IngestOptions(**kw), tile=tile,
                                               overwrite=overwrite)
    elapsed = time.perf_counter() - t0
    H, W = st.info.shape
    meta = st.info.metadata.get("ingest", {})
    if as_json:
        typer.echo(json.dumps({"store": str(st.path), "shape": [H, W],
                               "resolution_m": st.info.resolution_m, "tile": st.tile,
                               "origin_m": list(st.info.origin_m), "ingest": meta,
                               "seconds": round(elapsed, 3)}, indent=1, default=str))
        return
    typer.echo(f"store     {st.path} ({st.tiles_present()} tiles of {st.tile} cells)")
    typer.echo(f"grid      {H:,} x {W:,} cells at {st.info.resolution_m:g} m, origin "
               f"({st.info.origin_m[0]:.3f}, {st.info.origin_m[1]:.3f}) m")
    if report is not None:
        typer.echo(f"points    {report.points_in_file:,} in the file, {report.points_kept:,} kept, "
                   f"{meta.get('points_gridded', 0):,} gridded in {meta.get('bands')} band(s)")
    typer.echo(f"time      {elapsed:.2f} s ({H * W / max(elapsed, 1e-9) / 1e6:.1f} M cells/s)")


# ---------------------------------------------------------------------------------------
# bench ingest
# ---------------------------------------------------------------------------------------


def synthetic_chunks(n: int, density_per_m2: float = 20.0, seed: int = 0, chunk: int = 1 << 20):
    """:func:`synthetic_cloud` chunk by chunk, ``(m, 3)`` arrays of at most ``chunk`` rows
    (the same points as the whole cloud for the default chunk), for clouds larger than
    memory."""
    import numpy as np

    rng = np.random.default_rng(seed)
    side = math.sqrt(n / density_per_m2)
    nb, nt = int(side // 50) + 1, int(side // 12) + 1
    b_on = rng.random((nb, nb)) < 0.4
    b_w, b_h = 8 + 12 * rng.random((nb, nb)), 3 + 6 * rng.random((nb, nb))
    t_on = rng.random((nt, nt)) < 0.15
    t_r, t_h = 2 + 2 * rng.random((nt, nt)), 5 + 10 * rng.random((nt, nt))
    for s in range(0, n, chunk):
        m = min(chunk, n - s)
        x = rng.random(m) * side
        y = rng.random(m) * side
        z = 2.0 * np.sin(x / 97.0) * np.cos(y / 131.0) + 0.01 * x + rng.normal(0.0, 0.05, m)
        i, j = (x // 50).astype(np.int64), (y // 50).astype(np.int64)
        half = b_w[i, j] / 2
        roof = b_on[i, j] & (np.abs(x - (i + 0.5) * 50) < half) & (np.abs(y - (j + 0.5) * 50) < half)
        z[roof] += b_h[i, j][roof]
        i, j = (x // 12).astype(np.int64), (y // 12).astype(np.int64)
        r = np.hypot(x - (i + 0.5) * 12, y - (j + 0.5) * 12)
        crown = t_on[i, j] & ~roof & (r < t_r[i, j]) & (rng.random(m) < 0.7)
        h = t_h[i, j][crown]
        z[crown] += h * (0.6 + 0.4 * (1 - (r[crown] / t_r[i, j][crown]) ** 2))
        yield np.column_stack([x + 500000.0, y + 4000000.0, z + 100.0])


def synthetic_cloud(n: int, density_per_m2: float = 20.0, seed: int = 0):
    """A synthetic airborne-like cloud, (N, 3) float64 metres at UTM-sized coordinates:
    gently rolling ground (a few metres of relief, 5 cm noise), flat-roofed buildings (one
    in 40 % of 50 m blocks, 8-20 m wide, 3-9 m tall) and trees (one in 15 % of 12 m blocks,
    crown radius 2-4 m, 5-15 m tall; 30 % of crown points reach the ground)."""
    import numpy as np

    pts = np.empty((n, 3))
    s = 0
    for blk in synthetic_chunks(n, density_per_m2, seed):
        pts[s:s + blk.shape[0]] = blk
        s += blk.shape[0]
    return pts


#: what both benchmark children start with: imports and the resident-memory probe
_CHILD_PROBE = r"""
import json, resource, sys, time
def rss():
    with open('/proc/self/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
"""

_CHILD_STREAM = _CHILD_PROBE + r"""
from adp_ti.io import terrain_from_las_streamed
base = rss()
t0 = time.perf_counter()
terr, rep = terrain_from_las_streamed(sys.argv[1], float(sys.argv[2]), progress=False)
t1 = time.perf_counter()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
m = terr.metadata['ingest']
print(json.dumps({"base": base, "peak": peak, "s": t1 - t0, "read1_s": rep.read_s,
                  "n": int(m['points_gridded']), "shape": list(terr.shape), "bands": m['bands']}))
"""

_CHILD = _CHILD_PROBE + r"""
import numpy as np
from adp_ti import io as tio
base = rss()
t0 = time.perf_counter()
pts, rep = tio.load_points(sys.argv[1], return_report=True)
t1 = time.perf_counter()
terr = tio.terrain_from_points(pts, float(sys.argv[2]), report=rep)
t2 = time.perf_counter()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"base": base, "peak": peak, "read_s": t1 - t0, "grid_s": t2 - t1,
                  "n": int(pts.shape[0]), "shape": list(terr.shape)}))
"""


def _run_child(code: str, las, resolution_m: float):
    """Run a benchmark child (``code`` with the LAS file and resolution as arguments) in a
    fresh Python: its last stdout line as a dict, and its wall time (s)."""
    from ..bench import BenchmarkError

    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, str(las), str(resolution_m)],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise BenchmarkError(f"bench child failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), wall


def run_stream_bench(points: int, resolution_m: float = 0.5, echo=print, tmpdir=None) -> dict:
    """Write ``points`` synthetic points (20 per m^2) as LAS chunk by chunk, then stream
    the file to a terrain in a fresh process; print and return time, points/s and peak
    RSS."""
    from tqdm.auto import tqdm

    from ..io import write_las_chunks

    with tempfile.TemporaryDirectory(prefix="adp_ti_stream_", dir=tmpdir) as tmp:
        las = Path(tmp) / "stream.las"
        t0 = time.perf_counter()
        bar = tqdm(total=points, unit="pt", unit_scale=True, desc="writing LAS", leave=False,
               disable=None)  # no bar (no \r updates) where stderr is not a terminal

        def chunks():
            for blk in synthetic_chunks(points):
                bar.update(blk.shape[0])
                yield blk

        try:
            write_las_chunks(las, chunks(), offset=(500000.0, 4000000.0, 90.0), scale_m=0.001,
                             epsg=32610)
        finally:
            bar.close()
        write_s = time.perf_counter() - t0
        size = las.stat().st_size
        r, wall = _run_child(_CHILD_STREAM, las, resolution_m)
    H, W = r["shape"]
    res = {"stream_points": points, "stream_las_bytes": size, "stream_write_s": write_s,
           "stream_s": r["s"], "stream_wall_s": wall, "stream_mpts_per_s": points / r["s"] / 1e6,
           "stream_peak_rss_bytes": r["peak"], "stream_baseline_rss_bytes": r["base"],
           "stream_grid_shape": [H, W], "stream_bands": r["bands"]}
    echo(f"streamed  {points:,} points, LAS {size / 1e9:,.2f} GB (written in {write_s:.0f} s) -> "
         f"{H:,} x {W:,} cells ({W * resolution_m / 1000:.2f} km x {H * resolution_m / 1000:.2f} km "
         f"at {resolution_m:g} m), {r['bands']} band(s)")
    echo(f"streamed  file -> terrain (fresh process, excl. imports): {r['s']:.1f} s = "
         f"{res['stream_mpts_per_s']:.1f} M points/s (first pass {r['read1_s']:.1f} s); peak RSS "
         f"{r['peak'] / 2**30:.2f} GiB ({(r['peak'] - r['base']) / 2**30:.2f} GiB over the "
         f"post-import baseline; the points as float64 would be {points * 24 / 2**30:.2f} GiB)")
    return res


def run_bench(points: int = 20_000_000, resolution_m: float = 0.5, repeat: int = 3,
              file_test: bool = True, echo=print) -> dict:
    """Measure and print the ingestion figures; returns them as a dict."""
    import platform
    import statistics
    import warnings

    import numpy as np

    from .. import io as tio
    from ..io import gridding

    echo(f"bench ingest: {points:,} synthetic points (20 per m^2), {resolution_m:g} m cells, "
         f"best/median of {repeat}; {os.cpu_count()} CPUs, {platform.machine()}, numpy {np.__version__}")
    pts = synthetic_cloud(points)
    raw = pts.nbytes
    grid_t, full_t, cpu_t = [], [], []
    shape = None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        ox, oy, H, W, frame = gridding.grid_frame(pts, resolution_m, None, tio.memory_budget_bytes())
        binned, _ = gridding.bin_points(pts, ox, oy, resolution_m, H, W, frame["z_lo"], frame["z_hi"])
        gridding.CellGrids.empty(H, W).add(binned, "p10", 10.0)
        grid_t.append(time.perf_counter() - t0)
        del binned
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tio.IngestWarning)
            terr = tio.terrain_from_points(pts, resolution_m)
        full_t.append(time.perf_counter() - t0)
        cpu_t.append(time.process_time() - c0)
        shape = terr.shape
        del terr
    res = {
        "points": points, "resolution_m": resolution_m, "grid_shape": list(shape),
        "gridding_s_best": min(grid_t), "gridding_s_median": statistics.median(grid_t),
        "gridding_mpts_per_s": points / min(grid_t) / 1e6,
        "terrain_s_best": min(full_t), "terrain_s_median": statistics.median(full_t),
        "terrain_mpts_per_s": points / min(full_t) / 1e6,
        "terrain_cpu_s_best": min(cpu_t), "terrain_cpu_mpts_per_s": points / min(cpu_t) / 1e6,
    }
    echo(f"grid      {shape[0]:,} x {shape[1]:,} cells")
    echo(f"gridding  (bin + sort + per-cell count/mean/variance/p10): best {min(grid_t):.2f} s, "
         f"median {statistics.median(grid_t):.2f} s -> {res['gridding_mpts_per_s']:.1f} M points/s")
    echo(f"terrain   (all layers: + fill, ground filter, obstacles, uncertainty): best "
         f"{min(full_t):.2f} s, median {statistics.median(full_t):.2f} s -> "
         f"{res['terrain_mpts_per_s']:.1f} M points/s; CPU time best {min(cpu_t):.2f} s -> "
         f"{res['terrain_cpu_mpts_per_s']:.1f} M points/s (less sensitive to a loaded machine)")
    if file_test:
        with tempfile.TemporaryDirectory(prefix="adp_ti_bench_") as tmp:
            las = Path(tmp) / "bench.las"
            t0 = time.perf_counter()
            tio.write_points(las, pts, scale_m=0.001, epsg=32610)
            write_s = time.perf_counter() - t0
            del pts
            size = las.stat().st_size
            runs = []
            for _ in range(max(1, repeat)):
                r, wall = _run_child(_CHILD, las, resolution_m)
                r["wall_s"] = wall
                runs.append(r)
            best = min(runs, key=lambda r: r["read_s"] + r["grid_s"])
            peak_extra = max(r["peak"] - r["base"] for r in runs)
            res.update({
                "las_bytes": size, "las_write_s": write_s,
                "file_to_terrain_s_best": best["read_s"] + best["grid_s"],
                "file_to_terrain_s_median": statistics.median(r["read_s"] + r["grid_s"] for r in runs),
                "las_read_s_best": best["read_s"], "file_grid_s_best": best["grid_s"],
                "peak_rss_bytes": max(r["peak"] for r in runs), "baseline_rss_bytes": best["base"],
                "peak_over_baseline_bytes": peak_extra, "raw_points_bytes": raw,
                "peak_over_raw": peak_extra / raw,
            })
            echo(f"LAS file  {size / 1e6:,.0f} MB written in {write_s:.1f} s (point format 0, 1 mm scale)")
            echo(f"file -> terrain (fresh process, excl. imports): best "
                 f"{res['file_to_terrain_s_best']:.2f} s (read {best['read_s']:.2f} s + grid/layers "
                 f"{best['grid_s']:.2f} s), median {res['file_to_terrain_s_median']:.2f} s")
            echo(f"peak memory {res['peak_rss_bytes'] / 2**20:,.0f} MiB RSS, "
                 f"{peak_extra / 2**20:,.0f} MiB over the post-import baseline = "
                 f"{res['peak_over_raw']:.2f} x the raw points ({raw / 2**20:,.0f} MiB as float64)")
    return res


@bench_app.command("ingest")
@friendly
def bench_ingest(
    points: int = typer.Option(20_000_000, "--points", "-n", min=0,
                               help="Synthetic points for the in-memory runs (0 skips them)."),
    resolution: float = typer.Option(0.5, "--resolution", "-r", help="Cell size in metres."),
    repeat: int = typer.Option(3, "--repeat", min=1, help="Repetitions (best and median shown)."),
    no_file: bool = typer.Option(False, "--no-file", help="Skip the LAS file -> terrain run."),
    stream_points: int = typer.Option(
        0, "--stream-points", min=0,
        help="Also write this many synthetic points as LAS, chunk by chunk, and stream the file "
             "to a terrain (time, points/s, peak RSS); e.g. 100000000 (2 GB of disk in the temp "
             "directory). 0 skips it."),
    as_json: bool = typer.Option(False, "--json", help="Also print the figures as JSON."),
):
    """Gridding and all-layer throughput, a synthetic cloud written as LAS -> terrain time and
    peak memory, and (with --stream-points) a streamed file larger than the in-memory path
    would like."""
    res = {}
    if points:
        res = run_bench(points=points, resolution_m=resolution, repeat=repeat,
                        file_test=not no_file, echo=typer.echo)
    if stream_points:
        res.update(run_stream_bench(stream_points, resolution, echo=typer.echo))
    if as_json:
        typer.echo(json.dumps(res, indent=1))


@bench_app.command("store")
@friendly
def bench_store(
    points: int = typer.Option(40_000_000, "--points", "-n", min=0,
                               help="Synthetic LAS points to stream into a store (0 skips)."),
    dem_side: int = typer.Option(10_000, "--dem-side", min=0,
                                 help="Side (cells, 1 m) of the synthetic GeoTIFF ingested into a "
                                      "store (0 skips)."),
    as_json: bool = typer.Option(False, "--json", help="Also print the figures as JSON."),
):
    """Ingest into a tiled store: a synthetic LAS streamed (time, CPU, peak RSS) and a
    synthetic 1 m GeoTIFF (cells/s), each in a fresh process.  Needs disk in the temp
    directory (about 20 B a point and 14 B a cell)."""
    from ..bench.terrain_data import run_store_bench

    res = run_store_bench(points=points, dem_side=dem_side, echo=typer.echo)
    if as_json:
        typer.echo(json.dumps(res, indent=1))
