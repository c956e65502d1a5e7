"""Batch commands: ``batch`` (plan a query file, resumable), ``batch make-queries``,
``bench batch``."""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from pathlib import Path as FsPath
from typing import List, Optional

import typer
from typer.core import TyperGroup

from ..errors import ConfigError, ResultFileError
from .common import (FIGURE_EXTS, PLANNER_ARGS, RESOLUTION_OPT, TERRAIN_OPT, WEIGHT_ARGS, OptionGroup,
                     PlannerArgs, WeightArgs, app, bench_app, check_output, fail, friendly, list_option,
                     number_list, option_groups)


class _BatchGroup(TyperGroup):
    """``adp-ti batch QUERIES.csv ...`` runs the ``run`` subcommand (the word ``run`` may
    be left out); ``adp-ti batch make-queries ...`` the other one.  The usage line says
    so."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["run", *args]
        return super().parse_args(ctx, args)

    def format_usage(self, ctx, formatter):
        formatter.write_usage(ctx.command_path, "[run] QUERIES.csv --terrain SPEC --out RESULTS.jsonl "
                                                "[OPTIONS]")
        formatter.write_usage(ctx.command_path, "make-queries --terrain SPEC -n N --out QUERIES.csv "
                                                "[OPTIONS]", prefix="   or: ")


batch_app = typer.Typer(
    cls=_BatchGroup, no_args_is_help=True,
    help="Plan a file of queries (adp-ti batch QUERIES.csv --terrain ... --out results.jsonl, "
         "the same as adp-ti batch run QUERIES.csv ...), or write one (adp-ti batch "
         "make-queries). Exit codes: 0 done (failed queries are results, recorded in the "
         "file); 2 bad input or a result file that cannot be resumed (one line naming it); "
         "130 interrupted (the results so far are kept: re-run the same command to resume).")
app.add_typer(batch_app, name="batch")


def check_out_path(out: FsPath, what: str = "--out") -> FsPath:
    """A typed error now, before any work, when ``out`` cannot be written; returns the
    file to write (a symbolic link's target).  A directory, device (``/dev/null``,
    ``/dev/full``), FIFO or socket is refused without being opened."""
    from ..io.writers import output_target

    check_name_lengths(out, what)
    try:
        is_dir = out.is_dir()
    except OSError as exc:
        raise ResultFileError(f"{what} {out} cannot be used ({exc.strerror or exc}); choose another "
                              "path") from None
    if is_dir:
        raise ResultFileError(f"{what} {out} is a directory; give a file name (e.g. {out / 'results.jsonl'})")
    target = output_target(out, what, ResultFileError)
    check_name_lengths(target, what)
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


#: the longest suffixes put after an output's name: ``<name>.lock`` (the batch lock) and
#: ``<stem>.<pid>.part<suffix>`` (an atomic write; a pid has at most 7 digits on Linux)
LOCK_SUFFIX, PART_EXTRA = ".lock", len(".4194304.part")


def check_name_lengths(out: FsPath, what: str = "--out") -> None:
    """A typed error, before any work, when a name of ``out`` -- or the lock or
    temporary file written beside it -- is longer than the file system allows
    (``NAME_MAX``, 255 bytes on most), instead of ENAMETOOLONG after the work."""
    import os

    parent = out.parent if str(out.parent) else FsPath(".")
    try:
        limit = os.pathconf(parent if parent.is_dir() else ".", "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    if len(os.fsencode(str(out))) + PART_EXTRA > 4095:  # PATH_MAX
        raise ResultFileError(f"{what}: the path {str(out)[:40]!r}... is {len(os.fsencode(str(out)))} bytes, "
                              "longer than a path may be; choose a shorter path")
    for part in out.parts[:-1]:
        if len(os.fsencode(part)) > limit:
            raise ResultFileError(f"{what}: the folder name {part[:40]!r}... is {len(os.fsencode(part))} bytes, "
                                  f"longer than the {limit} bytes a name may have; choose a shorter path")
    name = os.fsencode(out.name)
    need_len = max(len(name) + len(LOCK_SUFFIX), len(name) + PART_EXTRA)
    if need_len > limit:
        raise ResultFileError(f"{what}: the file name {out.name[:40]!r}... is {len(name)} bytes; with the "
                              f"lock and temporary files written beside it ({out.name[:8]}...{LOCK_SUFFIX}) "
                              f"it must be at most {limit - max(len(LOCK_SUFFIX), PART_EXTRA)} bytes: choose "
                              "a shorter name")


#: seconds between two progress lines when the output is not a terminal (a log file)
PROGRESS_EVERY_S = 5.0


class _Progress:
    """A progress line on stderr every :data:`PROGRESS_EVERY_S` seconds, when stderr is
    not a terminal (the tqdm bar shows on a terminal; a log would stay silent until
    the end)."""

    def __init__(self, total: int):
        import sys

        self.total = total
        self.n = self.ok = 0
        self.t0 = self.last = time.monotonic()
        self.on = not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())

    def __call__(self, result) -> None:
        self.n += 1
        self.ok += bool(result.ok)
        now = time.monotonic()
        if not self.on or self.n >= self.total or now - self.last < PROGRESS_EVERY_S:
            return
        self.last = now
        rate = self.n / max(now - self.t0, 1e-9)
        left = (self.total - self.n) / max(rate, 1e-9)
        typer.echo(f"progress: {self.n} of {self.total} queries planned ({self.ok} succeeded), "
                   f"{rate:.1f} plans/s, about {left:.0f} s left", err=True)


#: plan_many arguments that choose how results are computed, not what they are
ENGINE_OPTIONS = ("workers", "threads", "chunk_size", "address")


@dataclasses.dataclass(frozen=True)
class EngineArgs:
    """The engine options of ``batch run`` as given (:data:`ENGINE_ARGS`)."""

    engine: str = "local"
    workers: Optional[int] = None
    address: Optional[str] = None
    worker_threads: Optional[int] = None
    chunk_size: Optional[int] = None

    def check(self):
        """The library's engine check in the command's words (before any work); with
        ``ray``, Ray's install hint now, not after the terrain is loaded."""
        from ..batch import check_engine_args

        check_engine_args(self.engine, workers=self.workers, address=self.address, threads=self.worker_threads,
                          chunk_size=self.chunk_size, cli=True)
        if self.engine == "ray":
            from ..batch.ray_engine import import_ray

            import_ray()

    def plan_many_kwargs(self) -> dict:
        """The :func:`adp_ti.batch.plan_many` arguments of the options that apply to the engine."""
        kw = {}
        if self.engine != "local":
            kw.update(workers=self.workers, threads=self.worker_threads, chunk_size=self.chunk_size)
        if self.engine == "ray":
            kw.update(address=self.address)
        return kw


#: ``--engine`` and how it runs: ``--workers``, ``--address``, ``--worker-threads``, ``--chunk-size``.
ENGINE_ARGS = OptionGroup(EngineArgs, (
    ("engine", str, typer.Option("local", help="local | processes | ray")),
    ("workers", Optional[int], typer.Option(None, help="Worker processes / Ray actors (default: the cores).")),
    ("address", Optional[str], typer.Option(None, help="Ray cluster address (default: a local Ray).")),
    ("worker_threads", Optional[int], typer.Option(None, help="Taichi threads per worker (default: cores "
                                                               "// workers).")),
    ("chunk_size", Optional[int], typer.Option(None, help="Queries handed to a worker at a time.")),
))


@batch_app.command("run")
@friendly
@option_groups
def batch_run(
    queries: FsPath = typer.Argument(..., help="Query CSV: id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg"),
    terrain: str = TERRAIN_OPT,
    out: FsPath = typer.Option(..., "--out", help="Result file (JSON lines); an existing one is resumed."),
    engine_args: EngineArgs = ENGINE_ARGS,
    weighting: WeightArgs = WEIGHT_ARGS,
    max_time: float = typer.Option(60.0, "--max-time", help="Time budget per query (s); a "
                                   "max_time_s column overrides it."),
    resolution: float = RESOLUTION_OPT,
    poses: bool = typer.Option(True, "--poses/--no-poses", help="Store each path's poses in its record."),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="On resume, also plan again the queries "
                                      "whose record is a planning failure (NO_VALID_PATH, TIMED_OUT, ...)."),
    planner_args: PlannerArgs = PLANNER_ARGS,
    plot: Optional[FsPath] = typer.Option(None, "--plot", help="Also write a figure of all the file's "
                                          "results: starts and goals by status, times (.png, .pdf, .svg)."),
    query_units: Optional[str] = typer.Option(None, "--query-units", help="Units of a query CSV's x "
                                              "and y: crs (the terrain's source CRS units), ft, us-ft, "
                                              "... (default m). QUERIES may also be a .gpkg / .geojson "
                                              "point layer (docs/batch.md)."),
):
    """Plan every query of QUERIES.csv and append one JSON line per result to --out as it
    completes; a re-run with the same --out and the same settings plans only the queries
    without a record (and those whose worker died)."""
    from ..batch import plan_many, read_queries
    from ..batch.records import (RETRY_STATUSES, SUCCESS, OutputLock, RecordWriter, check_manifest, drop_records,
                                make_manifest, read_manifest, read_records, terrain_fingerprint)
    from ..io.specs import load_terrain_spec

    engine_args.check()
    engine = engine_args.engine
    w = weighting.values()
    popts = planner_args.planner_kwargs(max_time)  # checked before any work
    from ..batch.query import POINT_LAYER_EXTS

    # point layers and CRS units are placed on the terrain: it is loaded first for them
    early = queries.suffix.lower() in POINT_LAYER_EXTS or query_units == "crs"
    t_early = load_terrain_spec(terrain, resolution) if early else None
    qs = read_queries(queries, terrain=t_early, units=query_units)
    target = check_out_path(out)
    if plot is not None:
        check_output(plot, "--plot", FIGURE_EXTS)
    kw = dict(weights=w, mode=weighting.mode, **popts, **engine_args.plan_many_kwargs())
    # the manifest: what the records depend on (not how they are computed: the engines agree)
    manifest = make_manifest(queries=qs, poses=poses,
                             planner={k: v for k, v in kw.items() if k not in ENGINE_OPTIONS})
    with OutputLock(target) as lock:  # one batch per --out; held until the last record is written
        old = read_manifest(target)  # None: a new file; a file that is not ours: refused untouched
        if old is not None:  # the cheap checks before the terrain is loaded
            check_manifest(out, old, manifest, keys=("version", "queries", "planner", "poses"))
        t = t_early if t_early is not None else load_terrain_spec(terrain, resolution)
        manifest["terrain"] = terrain_fingerprint(t)
        if old is not None:
            check_manifest(out, old, manifest)
        # each record checked: an id, a known status (and what the figure draws, for --plot)
        done = read_records(target, fields=("id", "status"),
                            check=None if plot is None else ("id", "status", "time_s", "start", "goal", "poses"))
        ids = {q.id for q in qs}
        foreign = [d["id"] for d in done if d["id"] not in ids]
        if foreign:
            raise ResultFileError(f"{out} holds results for {len(foreign)} id(s) that {queries} lacks (e.g. "
                                  f"{foreign[0]!r}): it belongs to another batch; choose another --out")
        seen = Counter(d["id"] for d in done)
        twice = {i for i, c in seen.items() if c > 1}  # one query, several records: trust none
        redo = Counter(d["status"] for d in done
                       if d["id"] not in twice and (d["status"] in RETRY_STATUSES
                                                    or (retry_failed and d["status"] != SUCCESS)))
        have = {d["id"] for d in done if d["id"] not in twice
                and not (d["status"] in RETRY_STATUSES or (retry_failed and d["status"] != SUCCESS))}
        if twice:
            redo["duplicate records"] = len(twice)
        todo = [q for q in qs if q.id not in have]
        if not todo:
            typer.echo(f"all {len(qs)} queries already have results in {out}; nothing to do")
            _batch_plot(plot, t, target)
            return
        if redo:
            drop_records(target, {d["id"] for d in done if d["id"] not in have})
            lock.hold_file()  # the rewritten file is a new one
        if have or redo:
            again = (f" ({sum(redo.values())} planned again: "
                     + ", ".join(f"{c} {n}" for c, n in redo.most_common()) + ")") if redo else ""
            typer.echo(f"resuming: {len(have)} of {len(qs)} queries already in {out}, {len(todo)} to plan"
                       + again)
        t0 = time.perf_counter()
        progress = _Progress(len(todo))
        with RecordWriter(target, poses=poses, manifest=manifest, lock=lock) as writer:
            def on_result(r):
                writer.write(r)
                progress(r)

            try:
                results = plan_many(t, todo, engine=engine, on_result=on_result, keep_paths=False, **kw)
            except KeyboardInterrupt:
                kept = len(have) + writer.written
                fail(f"interrupted: {kept} of {len(qs)} queries have their results kept in {out} "
                     f"({writer.written} planned in this run); re-run the same command to resume with "
                     f"the other {len(qs) - kept}", 130)
            except BaseException:
                if writer.discard():  # the engine failed before any result: leave no file behind
                    typer.echo(f"removed {out}: no query was planned", err=True)
                raise
    elapsed = time.perf_counter() - t0
    codes = Counter(r.status for r in results if not r.ok)
    ok = sum(r.ok for r in results)
    fails = ", ".join(f"{c} {n}" for c, n in codes.most_common())
    typer.echo(f"planned {len(results)} queries in {elapsed:.1f} s ({len(results) / max(elapsed, 1e-9):.1f} "
               f"plans/s, engine {engine}): {ok} succeeded, {len(results) - ok} failed"
               + (f" ({fails})" if fails else ""))
    sm = [r.stats["smoother"] for r in results if r.ok and isinstance(r.stats.get("smoother"), dict)]
    if sm:
        typer.echo(smoother_tally(sm))
    if have:  # a resume: the whole file's tally, not only this run's
        held = {d["id"]: d["status"] for d in read_records(target, fields=("id", "status"))
                if d["id"] in ids}  # one per query: never more records than queries
        tally = Counter(held.values())
        bad = ", ".join(f"{c} {n}" for c, n in tally.most_common() if c != SUCCESS)
        typer.echo(f"{out} now holds {len(held)} of {len(qs)} queries: {tally[SUCCESS]} "
                   f"succeeded, {len(held) - tally[SUCCESS]} failed" + (f" ({bad})" if bad else ""))
    typer.echo(f"wrote {out}")
    _batch_plot(plot, t, target)


def smoother_tally(reports) -> str:
    """One line over the paths' smoother reports (``PlanResult.stats["smoother"]``)."""
    n = len(reports)
    seg = sum(r["segments_smoothed"] for r in reports)
    kept = sum(r["segments_kept"] for r in reports)
    before = sum(r["cost_before"] for r in reports) / n
    after = sum(r["cost_after"] for r in reports) / n
    sb = sum(r["smoothness_before"] for r in reports) / n
    sa = sum(r["smoothness_after"] for r in reports) / n
    t = sum(r["time_s"] for r in reports)
    return (f"smoother: {seg} segments smoothed, {kept} kept, over {n} paths; mean cost {before:.2f} -> "
            f"{after:.2f}, mean smoothness {sb:.4f} -> {sa:.4f} 1/m^2, {t:.2f} s in all")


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
    terrain: str = TERRAIN_OPT,
    n: int = typer.Option(..., "-n", help="Number of queries."),
    out: FsPath = typer.Option(..., "--out", help="Query CSV to write (an existing file is replaced "
                                                  "only when it is a query file, or with --force)."),
    seed: int = typer.Option(0, help="Random seed (>= 0)."),
    min_dist: Optional[float] = typer.Option(None, help="Least start-goal distance (m); default 30 m, "
                                                       "at most 40 % of the map's diagonal."),
    resolution: float = RESOLUTION_OPT,
    any_pairs: bool = typer.Option(False, "--any-pairs", help="Also pair a start and a goal that "
                                   "obstacles separate (such queries end NO_VALID_PATH); default: "
                                   "connected pairs only."),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out that is not a query "
                               "file (never the terrain file itself)."),
):
    """Write N seeded random queries whose start and goal poses pass the planner's
    endpoint check (the vehicle fits; no pitch, roll, clearance or hazard violation) and
    lie in one region that no obstacles cut (unless --any-pairs)."""
    from ..batch import make_queries, write_queries
    from ..io.specs import load_terrain_spec

    if n < 1:
        raise ConfigError(f"-n must be >= 1, got {n}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    target = check_out_path(out)
    _check_not_clobbering(target, out, terrain, force)
    t = load_terrain_spec(terrain, resolution)
    qs = make_queries(t, n, seed=seed, min_dist_m=min_dist, connected=not any_pairs)
    write_queries(out, qs)
    d = [math.hypot(q.start[0] - q.goal[0], q.start[1] - q.goal[1]) for q in qs]
    typer.echo(f"wrote {len(qs)} queries to {out} (start-goal distance {min(d):.1f}-{max(d):.1f} m, "
               f"seed {seed}{', any pairs' if any_pairs else ', connected pairs'})")


def _looks_like_query_file(path: FsPath) -> bool:
    """True when ``path`` is empty or its first line is a query file's header (what
    ``make-queries`` writes)."""
    from ..batch.query import COLUMNS

    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    if not head:
        return True
    first = head.split(b"\n", 1)[0].rstrip(b"\r").lstrip(b"\xef\xbb\xbf")
    cols = [c.strip() for c in first.decode("utf-8", "replace").split(",")]
    return all(c in cols for c in COLUMNS)


def _check_not_clobbering(target: FsPath, out: FsPath, terrain: str, force: bool) -> None:
    """``make-queries --out`` replaces nothing it did not write: the terrain file (its
    input) never; another existing file (a terrain, a point cloud, a result file) only
    with ``--force``."""
    import os

    try:
        st = os.stat(target)
    except OSError:
        return  # nothing there yet
    if not terrain.startswith("scene:"):
        try:
            same = os.path.samefile(terrain, target)
        except OSError:
            same = False
        if same:
            raise ConfigError(f"--out {out} is the terrain file --terrain {terrain}: writing the queries "
                              "there would destroy the terrain; choose another --out (e.g. queries.csv)")
    if force or _looks_like_query_file(target):
        return
    raise ConfigError(f"--out {out} exists and is not a query file ({st.st_size} bytes; a terrain, a point "
                      "cloud or a batch result file?): it is left untouched; choose another --out, or "
                      "add --force to replace it")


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
    hills: bool = typer.Option(True, help="Include the 1.6 km query across hills on a 2 km x 2 km map at 0.5 m."),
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
