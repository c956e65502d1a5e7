"""``adp-ti experiments``: the paper's experiments (Section 4) with tables and figures."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import app, fail, friendly


@app.command("experiments")
@friendly
def experiments(
    out: Path = typer.Option(..., "--out", help="Folder for the tables, runs.csv, figures and report.md."),
    runs: int = typer.Option(20, "--runs", min=1, help="Seeded start/goal pairs per scene (the paper: 20)."),
    quick: bool = typer.Option(False, "--quick",
                               help="2 pairs per scene, small sampling budgets, 1 pair on the real "
                                    "tile at 1 m (a CI-sized run)."),
    seed: int = typer.Option(1, "--seed", min=1, help="Seed of the pairs and of OMPL."),
    real: Optional[Path] = typer.Option(
        None, "--real",
        help="Point cloud / DEM of a real terrain for the real-terrain block (default: the "
             "Autzen LiDAR tile shipped with adp_ti, adp_ti/data/autzen_trim.las)."),
    no_real: bool = typer.Option(False, "--no-real", help="Skip the real-terrain block."),
    no_modes: bool = typer.Option(False, "--no-modes", help="Skip the task-mode block."),
    no_ablations: bool = typer.Option(False, "--no-ablations", help="Skip the ablation block."),
    fmt_samples: int = typer.Option(4000, "--fmt-samples", min=10, help="FMT*'s sample count."),
    rrt_iterations: int = typer.Option(5000, "--rrt-iterations", min=10,
                                       help="Informed RRT*'s budget of iterations."),
):
    """Run the comparison (2-D A*, FMT*, Informed RRT*, ADP, ADP with fuzzy weights), the
    vehicle-model ablations and the task modes; write Markdown + CSV tables and figures."""
    from ..experiments import DEFAULT_REAL, ExperimentConfig, run_experiments

    if real is not None and not Path(real).is_file():
        fail(f"--real {real}: no such file; give a point cloud or DEM, or pass --no-real")
    real_path = None if no_real else (str(real) if real is not None else DEFAULT_REAL)
    cfg = ExperimentConfig(runs=runs, quick=quick, seed=seed, real_terrain=real_path,
                           modes=not no_modes, ablations=not no_ablations,
                           fmt_samples=fmt_samples, rrt_iterations=rrt_iterations)
    res = run_experiments(out, cfg, progress=True, echo=typer.echo)
    for f in res["files"]:
        if f.suffix == ".md" and f.name != "report.md":
            typer.echo(f"table: {f}")
    typer.echo(f"report: {Path(out) / 'report.md'}")
