"""Batch commands: ``batch`` (plan a query file, resumable), ``batch make-queries``,
``bench batch``."""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path as FsPath
from typing import List, Optional

import typer
from typer.core import TyperGroup

from ..errors import ConfigError, ResultFileError
from .common import (EPSILON_OPT, ESCALATE_OPT, ESCALATE_STALLED_OPT, FIGURE_EXTS, FORWARD_ONLY_OPT, LAZY_OPT, GOAL_TOLERANCE_OPT,
                     MAX_EXPANSIONS_OPT, MODE_OPT, RESOLUTION_OPT, REVERSE_PENALTY_OPT, VEHICLE_OPT,
                     WEIGHTS_OPT, app, bench_app,
                     check_output, friendly, list_option, number_list, planner_options)


class _BatchGroup(TyperGroup):
    """``adp-ti batch QUERIES.csv ...`` runs the ``run`` subcommand; ``adp-ti batch
    make-queries ...`` the other one."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


batch_app = typer.Typer(
    cls=_BatchGroup, no_args_is_help=True,
    help="Plan a file of queries (adp-ti batch QUERIES.csv --terrain ... --out results.jsonl), "
         "or write one (adp-ti batch make-queries).")
app.add_typer(batch_app, name="batch")


def check_out_path(out: FsPath, what: str = "--out") -> FsPath:
    """A typed error now, before any work, when ``out`` cannot be written; returns the
    file to write (a symbolic link's target).  A directory, device (``/dev/null``,
    ``/dev/full``), FIFO or socket is refused without being opened."""
    from ..io.writers import output_target

    if out.exists() and out.is_dir():
        raise ResultFileError(f"{what} {out} is a directory; give a file name (e.g. {out / 'results.jsonl'})")
    target = output_target(out, what, ResultFileError)
    parent = target.parent if str(target.parent) else FsPath(".")
    if parent.exists() and not parent.is_dir():
        raise ResultFileError(f"{what} {out}: {parent} is a file, not a folder")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        if target.exists():  # a regular file (output_target): opening it cannot block
            with open(target, "ab"):
                pass
        else:  # probe the folder without leaving a file behind
            import tempfile

            with tempfile.NamedTemporaryFile(dir=parent, prefix=".adp_ti_probe_"):
                pass
    except OSError as exc:
        raise ResultFileError(f"{what} {out} cannot be written ({exc.strerror or exc}); choose "
                              "another path") from None
    return target


#: plan_many arguments that choose how results are computed, not what they are
ENGINE_OPTIONS = ("workers", "threads", "chunk_size", "address")


def _weights_arg(weights: Optional[str]):
    if weights is None:
        return None
    try:
        return [float(v) for v in weights.split(",")]
    except ValueError:
        raise ConfigError(f"--weights must be 8 comma-separated numbers, got {weights!r}") from None


@batch_app.command("run")
@friendly
def batch_run(
    queries: FsPath = typer.Argument(..., help="Query CSV: id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg"),
    terrain: str = typer.Option(..., "--terrain", help="FILE (.npz, point cloud, DEM) or scene:paper-low|scene:paper-high"),
    out: FsPath = typer.Option(..., "--out", help="Result file (JSON lines); an existing one is resumed."),
    engine: str = typer.Option("local", help="local | processes | ray"),
    workers: Optional[int] = typer.Option(None, help="Worker processes / Ray actors (default: the cores)."),
    address: Optional[str] = typer.Option(None, help="Ray cluster address (default: a local Ray)."),
    worker_threads: Optional[int] = typer.Option(None, help="Taichi threads per worker (default: cores // workers)."),
    chunk_size: Optional[int] = typer.Option(None, help="Queries handed to a worker at a time."),
    mode: Optional[str] = MODE_OPT,
    weights: Optional[str] = WEIGHTS_OPT,
    max_time: float = typer.Option(60.0, "--max-time", help="Time budget per query (s); a "
                                   "max_time_s column overrides it."),
    resolution: float = RESOLUTION_OPT,
    poses: bool = typer.Option(True, "--poses/--no-poses", help="Store each path's poses in its record."),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="On resume, also plan again the queries "
                                      "whose record is a planning failure (NO_VALID_PATH, TIMED_OUT, ...)."),
    max_expansions: Optional[int] = MAX_EXPANSIONS_OPT,
    goal_tolerance: Optional[float] = GOAL_TOLERANCE_OPT,
    epsilon: Optional[float] = EPSILON_OPT,
    escalate_after: Optional[int] = ESCALATE_OPT,
    escalate_stalled: Optional[int] = ESCALATE_STALLED_OPT,
    reverse_penalty: Optional[float] = REVERSE_PENALTY_OPT,
    forward_only: Optional[bool] = FORWARD_ONLY_OPT,
    lazy: bool = LAZY_OPT,
    vehicle: Optional[FsPath] = VEHICLE_OPT,
    plot: Optional[FsPath] = typer.Option(None, "--plot", help="Also write a figure of all the file's "
                                          "results: starts and goals by status, times (.png, .pdf, .svg)."),
):
    """Plan every query of QUERIES.csv and append one JSON line per result to --out as it
    completes; a re-run with the same --out and the same settings plans only the queries
    without a record (and those whose worker died)."""
    from ..batch import check_engine_args, plan_many, read_queries
    from ..batch.records import (RETRY_STATUSES, SUCCESS, OutputLock, RecordWriter, check_manifest, drop_records,
                                make_manifest, read_manifest, read_records, terrain_fingerprint)
    from ..io.specs import load_terrain_spec

    # the library's engine check, in the command's words (before any work)
    check_engine_args(engine, workers=workers, address=address, threads=worker_threads,
                      chunk_size=chunk_size, cli=True)
    if engine == "ray":
        from ..batch.ray_engine import import_ray

        import_ray()  # the install hint now, not after loading the terrain
    w = _weights_arg(weights)
    popts = planner_options(max_expansions, max_time, goal_tolerance, epsilon, reverse_penalty,
                            forward_only, vehicle, escalate_after, lazy,
                            escalate_stalled=escalate_stalled)  # checked before any work
    qs = read_queries(queries)
    target = check_out_path(out)
    if plot is not None:
        check_output(plot, "--plot", FIGURE_EXTS)
    kw = dict(weights=w, mode=mode, **popts)
    if engine != "local":
        kw.update(workers=workers, threads=worker_threads, chunk_size=chunk_size)
    if engine == "ray":
        kw.update(address=address)
    # the manifest: what the records depend on (not how they are computed: the engines agree)
    manifest = make_manifest(queries=qs, poses=poses,
                             planner={k: v for k, v in kw.items() if k not in ENGINE_OPTIONS})
    with OutputLock(target):  # one batch per --out; held until the last record is written
        old = read_manifest(target)  # None: a new file; a file that is not ours: refused untouched
        if old is not None:  # the cheap checks before the terrain is loaded
            check_manifest(out, old, manifest, keys=("version", "queries", "planner", "poses"))
        t = load_terrain_spec(terrain, resolution)
        manifest["terrain"] = terrain_fingerprint(t)
        if old is not None:
            check_manifest(out, old, manifest)
        done = read_records(target, fields=("id", "status"))
        ids = {q.id for q in qs}
        foreign = [d["id"] for d in done if d["id"] not in ids]
        if foreign:
            raise ResultFileError(f"{out} holds results for {len(foreign)} id(s) that {queries} lacks (e.g. "
                                  f"{foreign[0]!r}): it belongs to another batch; choose another --out")
        redo = Counter(d["status"] for d in done
                       if d["status"] in RETRY_STATUSES or (retry_failed and d["status"] != SUCCESS))
        have = {d["id"] for d in done
                if not (d["status"] in RETRY_STATUSES or (retry_failed and d["status"] != SUCCESS))}
        todo = [q for q in qs if q.id not in have]
        if not todo:
            typer.echo(f"all {len(qs)} queries already have results in {out}; nothing to do")
            _batch_plot(plot, t, target)
            return
        if redo:
            drop_records(target, {d["id"] for d in done if d["id"] not in have})
        if have or redo:
            again = (f" ({sum(redo.values())} planned again: "
                     + ", ".join(f"{c} {n}" for c, n in redo.most_common()) + ")") if redo else ""
            typer.echo(f"resuming: {len(have)} of {len(qs)} queries already in {out}, {len(todo)} to plan"
                       + again)
        t0 = time.perf_counter()
        with RecordWriter(target, poses=poses, manifest=manifest, lock=False) as writer:
            results = plan_many(t, todo, engine=engine, on_result=writer.write, keep_paths=False, **kw)
    elapsed = time.perf_counter() - t0
    codes = Counter(r.status for r in results if not r.ok)
    ok = sum(r.ok for r in results)
    fails = ", ".join(f"{c} {n}" for c, n in codes.most_common())
    typer.echo(f"planned {len(results)} queries in {elapsed:.1f} s ({len(results) / max(elapsed, 1e-9):.1f} "
               f"plans/s, engine {engine}): {ok} succeeded, {len(results) - ok} failed"
               + (f" ({fails})" if fails else ""))
    if have:  # a resume: the whole file's tally, not only this run's
        held = Counter(d["status"] for d in read_records(target, fields=("id", "status")))
        bad = ", ".join(f"{c} {n}" for c, n in held.most_common() if c != SUCCESS)
        typer.echo(f"{out} now holds {sum(held.values())} of {len(qs)} queries: {held[SUCCESS]} "
                   f"succeeded, {sum(held.values()) - held[SUCCESS]} failed" + (f" ({bad})" if bad else ""))
    typer.echo(f"wrote {out}")
    _batch_plot(plot, t, target)


def _batch_plot(plot, terrain, target) -> None:
    """The figure of every record in ``target`` (a resumed batch's too), when asked for."""
    if plot is None:
        return
    from ..batch.records import read_records
    from ..io.writers import atomic_output
    from ..plotting.batch import plot_batch_results

    recs = read_records(target, fields=("id", "status", "time_s", "start", "goal"))
    if len(recs) <= 500:  # few enough to draw their paths too
        recs = read_records(target, fields=("id", "status", "time_s", "start", "goal", "poses"))
    with atomic_output(plot, "--plot") as tmp:
        plot_batch_results(terrain, recs, tmp)
    typer.echo(f"wrote {plot}")


@batch_app.command("make-queries")
@friendly
def batch_make_queries(
    terrain: str = typer.Option(..., "--terrain", help="FILE (.npz, point cloud, DEM) or scene:paper-low|scene:paper-high"),
    n: int = typer.Option(..., "-n", help="Number of queries."),
    out: FsPath = typer.Option(..., "--out", help="Query CSV to write."),
    seed: int = typer.Option(0, help="Random seed."),
    min_dist: Optional[float] = typer.Option(None, help="Least start-goal distance (m); default 30 m, "
                                                       "at most 40 % of the map's diagonal."),
    resolution: float = RESOLUTION_OPT,
):
    """Write N seeded random queries whose start and goal poses pass the planner's
    endpoint check (the vehicle fits; no pitch, roll, clearance or hazard violation)."""
    from ..batch import make_queries, write_queries
    from ..io.specs import load_terrain_spec

    if n < 1:
        raise ConfigError(f"-n must be >= 1, got {n}")
    check_out_path(out)
    t = load_terrain_spec(terrain, resolution)
    qs = make_queries(t, n, seed=seed, min_dist_m=min_dist)
    write_queries(out, qs)
    d = [math.hypot(q.start[0] - q.goal[0], q.start[1] - q.goal[1]) for q in qs]
    typer.echo(f"wrote {len(qs)} queries to {out} (start-goal distance {min(d):.1f}-{max(d):.1f} m, "
               f"seed {seed})")


def _densities(values) -> list:
    """The bench commands' ``--density`` list: each value low or high."""
    density = number_list(values, "--density", str)
    bad = [d for d in density if d not in ("low", "high")]
    if bad:
        raise ConfigError(f"--density must be low or high, got {bad[0]!r}")
    return density


DENSITIES_OPT = list_option(["low", "high"], "--density", help="Paper scenes to plan on.")


@bench_app.command("batch")
@friendly
def bench_batch(
    n: int = typer.Option(256, "-n", help="Seeded queries per scene."),
    density: List[str] = DENSITIES_OPT,
    workers: List[str] = list_option([1, 2], "--workers", help="Worker counts for the processes "
                                      "engine (0: none)."),
    ray_workers: int = typer.Option(2, help="Ray actors (0 skips Ray)."),
    sweep: List[str] = list_option([1, 2, 4, 8, 16, 32, 64], "--sweep",
                                    help="Interleaved queries for the local engine's sweep (0: "
                                         "none)."),
    sweep_n: int = typer.Option(64, help="Queries planned at each point of the sweep."),
    max_expansions: int = typer.Option(20_000, help="Expansion budget per query (deterministic)."),
    seed: int = typer.Option(0, help="Query seed."),
    plot: Optional[FsPath] = typer.Option(None, "--plot", help="Write the sweep's figure here."),
    default_options: bool = typer.Option(True, help="Also plan the queries one by one with default "
                                                    "options (no expansion cap): per status count and time share."),
):
    """Plans per second of a sequential Planner.plan loop and of the local, processes and
    ray engines on the same seeded queries, each engine's ratio to the loop, a check
    that every engine's results agree, plans/s against interleaved queries, and the same
    queries with default options (no expansion cap)."""
    from ..bench.batch import run

    density = _densities(density)
    workers, sweep = number_list(workers, "--workers"), number_list(sweep, "--sweep")
    if plot is not None:
        check_out_path(plot, "--plot")
    if n < 1 or sweep_n < 1:
        raise ConfigError(f"-n and --sweep-n must be >= 1, got {n} and {sweep_n}")
    run(n=n, densities=tuple(density), workers=tuple(w for w in workers if w > 0), ray_workers=ray_workers,
        sweep=tuple(k for k in sweep if k > 0), seed=seed, plot=plot, echo=typer.echo, sweep_n=sweep_n,
        max_expansions=max_expansions, default_options=default_options)


@bench_app.command("guidance")
@friendly
def bench_guidance(
    n: int = typer.Option(256, "-n", help="Seeded queries per paper scene."),
    density: List[str] = DENSITIES_OPT,
    seed: int = typer.Option(0, help="Query seed."),
    hills: bool = typer.Option(True, help="Include the 2 km hills query (~30 s, 1.4 GiB)."),
    lazy: bool = typer.Option(False, "--lazy", help="Plan with lazy=True (children evaluated when popped)."),
):
    """Default options on the queries the heuristic cannot see through: the paper scenes'
    seeded queries (per status count and time share, plans/s, kernel share), walled pits,
    a ridge with a far pass and a 1.6 km query across hills."""
    from ..bench.guidance import run

    density = _densities(density)
    if n < 1:
        raise ConfigError(f"-n must be >= 1, got {n}")
    run(n=n, densities=tuple(density), seed=seed, hills=hills, echo=typer.echo, lazy=lazy)
