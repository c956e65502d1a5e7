"""Planning commands: ``demo``, ``plan``, ``bench kernels``, ``bench plan``."""

from __future__ import annotations

from typing import List, Optional

import typer

from .cli import app, bench_app, friendly


@bench_app.command("kernels")
@friendly
def bench_kernels(
    threads: List[int] = typer.Option([1, 2], "--threads", "-t", help="Thread counts to compare."),
    batch: List[int] = typer.Option([1, 64, 4096], "--batch", "-b", help="Parents per launch."),
    density: str = typer.Option("high", help="Paper scene density: low or high."),
    min_time: float = typer.Option(1.0, help="Seconds of timing per figure."),
):
    """Primitive evaluations per second on the paper scene (B parents x P primitives)."""
    from .bench.kernels import run

    run(threads=tuple(threads), batches=tuple(batch), density=density, min_time_s=min_time,
        echo=typer.echo)
