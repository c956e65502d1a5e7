"""Benchmark commands of no other command group: ``bench softwalls``, ``bench scale``,
``bench terrain``
(``bench kernels``, ``plan``, ``modes`` and ``primitives`` live with planning, ``bench
ingest`` with ingestion, ``bench batch`` and ``guidance`` with the batch commands)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import bench_app, fail, friendly, list_option, number_list


@bench_app.command("softwalls")
@friendly
def bench_softwalls(
    threads: list[str] = list_option([1, 2], "--threads", "-t",
                                      help="Thread counts to compare."),
    maps: list[str] = list_option(["paper", "640k"], "--map", "-m",
                                   help="paper (200 x 300 cells) and/or 640k (800 x 800 cells)."),
    headings: int = typer.Option(24, help="Headings sampled per cell."),
    tile: int = typer.Option(64, help="Tile side (cells) of the lazy per-tile figure."),
    old_cells: int = typer.Option(60_000, help="Cells the old evaluate_path loop is timed on."),
):
    """Soft-wall cells per second: the kernel against the old evaluate_path loop."""
    from ..bench.softwalls import run

    threads, maps = number_list(threads, "--threads"), number_list(maps, "--map", str)
    bad = [m for m in maps if m not in ("paper", "640k")]
    if bad:
        fail(f"--map must be 'paper' or '640k', got {bad[0]!r}")
    if tile < 1 or old_cells < 1:
        fail("--tile and --old-cells must be >= 1")
    run(threads=tuple(threads), maps=tuple(maps), n_headings=headings, tile=tile,
        old_cells=old_cells, echo=typer.echo)


@bench_app.command("scale")
@friendly
def bench_scale(
    sizes: list[str] = list_option([100, 250, 500, 1000, 2000], "--size",
                                    help="Map sides [m] (0.5 m cells)."),
    lengths: list[str] = list_option([50, 150, 500, 1500], "--length",
                                      help="Query lengths [m] on the largest map."),
    query: float = typer.Option(50.0, help="Query length [m] of the map-size sweep."),
    threads: int = typer.Option(2, "--threads", "-t", help="CPU threads of the workers."),
    plot: Optional[Path] = typer.Option(None, help="Write the log-log figure here (.png)."),
):
    """Set-up, first and warm plan time and peak memory against map size and path length."""
    from ..bench.scale import run

    sizes, lengths = number_list(sizes, "--size", float), number_list(lengths, "--length", float)
    if any(s < 20 for s in sizes) or any(v <= 0 for v in lengths) or query <= 0:
        fail("--size must be >= 20 m and --length, --query > 0")
    if plot is not None and plot.suffix.lower() not in (".png", ".pdf", ".svg"):
        fail(f"--plot must end in .png, .pdf or .svg, got {plot.name!r}")
    run(sizes=tuple(sizes), lengths=tuple(lengths), query_m=query, threads=threads, echo=typer.echo,
        plot=str(plot) if plot else None)


@bench_app.command("terrain")
@friendly
def bench_terrain(
    cases: list[str] = list_option(["coarse", "tile"], "--case", "-c",
                                    help="coarse (30 m DEM), tile (10 km 1 m GeoTIFF), mosaic (n x n VRT)."),
    data: Optional[Path] = typer.Option(None, help="Folder of the synthetic rasters (written once, "
                                                  "reused; default ./bench-terrain or $ADP_TI_BENCH_DATA)."),
    mosaic: int = typer.Option(2, help="Tiles a side of the mosaic case."),
):
    """`adp-ti plan` on terrain of any size and resolution, each in a fresh process: wall
    time (start-up included), peak memory, the path, where the set-up went."""
    from ..bench.terrain import run

    cases = number_list(cases, "--case", str)
    bad = [c for c in cases if c not in ("coarse", "tile", "mosaic")]
    if bad:
        fail(f"--case must be coarse, tile or mosaic, got {bad[0]!r}")
    if not 2 <= mosaic <= 8:
        fail(f"--mosaic must be 2..8 tiles a side (its query crosses the seams at 10 km), got {mosaic}")
    run(cases=tuple(cases), data=str(data) if data else None, mosaic=mosaic, echo=typer.echo)
