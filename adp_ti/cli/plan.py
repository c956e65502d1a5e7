"""Planning commands: ``demo``, ``plan``, ``bench kernels``, ``bench plan``."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path as FsPath
from typing import List, Optional

import typer

from ..errors import ConfigError
from .common import (FIGURE_EXTS, PLANNER_ARGS, RESOLUTION_OPT, SMOOTH_OPT, TERRAIN_OPT, WEIGHT_ARGS, PlannerArgs,
                     WeightArgs, app, bench_app, check_output, friendly, list_option, number_list,
                     option_groups)


def _pose_arg(text: str, name: str):
    """``--start`` / ``--goal`` through the one parser of poses (the query files' too):
    :func:`adp_ti.batch.poses.parse_pose`."""
    from ..batch.poses import parse_pose

    return parse_pose(text, f"--{name}")


def summary_lines(result, elapsed_s: float) -> list[str]:
    st, m = result.stats, result.metrics
    setup = st.get("time_setup_s", 0.0)  # endpoint checks and the weights (the fuzzy network)
    sm_s = st.get("time_smooth_s", 0.0)
    rest = max(0.0, elapsed_s - setup - st["time_heuristic_s"] - st["time_search_s"] - st["time_shot_s"] - sm_s)
    lines = [
        f"status            {result.status.value}",
        f"planning time     {elapsed_s * 1e3:.1f} ms (checks and weights {setup * 1e3:.1f} ms, "
        f"heuristic {st['time_heuristic_s'] * 1e3:.1f} ms, search {st['time_search_s'] * 1e3:.1f} ms, "
        f"shot {st['time_shot_s'] * 1e3:.1f} ms, " + (f"smoother {sm_s * 1e3:.1f} ms, " if "smoother" in st else "")
        + f"path and metrics {rest * 1e3:.1f} ms)",
        f"expansions        {st['expansions']} ({st['kernel_launches']} kernel launches, "
        f"{st['primitive_evaluations']} primitive evaluations)",
    ]
    if result.path is not None and st.get("escalations", 0):
        eps = st["epsilon_final"]
        lines.append(f"inflation         escalated to {eps:g} (the path costs at most {eps:g} x the optimum)")
    if result.path is not None and len(result.path) < 2:
        lines.append("path              none (the best partial path is its start point)")
    elif result.path is not None and m:
        lines += [
            f"length            {m['length_m']:.1f} m ({m['points']} points)",
            f"smoothness        {m['smoothness']:.4f} 1/m^2 (variance of curvature change)",
            f"obstacle distance {obstacle_text(m)}",
            f"pass rate         {100 * m['pass_rate']:.1f} % (unit cost < 1.6, no interference)"
            + (f"; {explain_pass_rate(m)}" if m.get("pass_fail_by_term") else ""),
            f"max |pitch|       {m['max_abs_pitch_deg']:.1f} deg, max |roll| {m['max_abs_roll_deg']:.1f} deg",
            f"min clearance     {m['min_clearance_m']:.3f} m",
            f"gear shifts       {m['gear_shifts']}",
            f"reverse           {m.get('reverse_length_m', 0.0):.1f} m "
            f"({100 * m.get('reverse_length_m', 0.0) / max(m['length_m'], 1e-9):.1f} % of the length)",
        ]
    sm = st.get("smoother")
    if result.path is not None and sm:
        lines.append(f"smoother          {smoother_text(sm)}")
    if result.message:
        lines.append(f"message           {result.message}")
    return lines


def obstacle_text(m: dict) -> str:
    """The obstacle distances of a path's metrics, or that none was within the distance
    field's horizon ("no obstacle within 75 m")."""
    from ..model.path import NO_OBSTACLE_TEXT

    if m.get("min_obstacle_dist_m") is None:
        return NO_OBSTACLE_TEXT
    text = f"mean {m['mean_obstacle_dist_m']:.2f} m, min {m['min_obstacle_dist_m']:.2f} m"
    free = m.get("obstacle_free_share", 0.0)
    if free > 0:
        text += f" (over the {100 * (1 - free):.0f} % of points with an obstacle within 75 m)"
    return text


def explain_pass_rate(m: dict) -> str:
    from ..model.path import explain_pass_rate as explain

    return explain(m)


def smoother_text(sm: dict) -> str:
    """One line of what the smoother did (``PlanResult.stats["smoother"]``)."""
    kept = sm["segments_kept"]
    why = ", ".join(f"{k} {v}" for k, v in sm.get("kept_reasons", {}).items())
    rate = sm.get("max_steer_rate_after")
    return (f"{sm['segments_smoothed']} of {sm['segments_smoothed'] + kept + sm.get('segments_straight', 0)} "
            f"segments smoothed ({kept} kept{': ' + why if why else ''}), cost {sm['cost_before']:.2f} -> "
            f"{sm['cost_after']:.2f}, smoothness {sm['smoothness_before']:.4f} -> {sm['smoothness_after']:.4f} "
            f"1/m^2, max steering rate {rate:.2f} rad/m (limit {sm['steer_rate_limit']:.2f}"
            + (f", {over} step{'s' if over != 1 else ''} over it" if (over := sm.get("steer_rate_violations")) else "")
            + f"), {1e3 * sm['time_s']:.1f} ms")


def setup_line(open_s: float, build_s: float, terrain, planner) -> str:
    """Where the set-up before the query went: opening the terrain, building the planner
    (kernels loaded or compiled, the map's layers uploaded) and, on a terrain read by
    tiles, the tiles made from the source and paged into the kernels (during the plan)."""
    line = f"set-up            open {open_s:.2f} s, planner {build_s:.2f} s"
    info = getattr(terrain, "cache_info", None)
    if info is not None:
        c = info()
        line += (f"; {c['tiles_made']} tiles of {terrain.tile} x {terrain.tile} made "
                 f"({c['time_tiles_s']:.2f} s, {c['tiles_evicted']} evicted)")
        pg = planner.evaluator.paging_stats() if hasattr(planner.evaluator, "paging_stats") else {}
        if pg:
            line += f", {pg['tiles_paged']} paged into the kernels ({pg['time_s']:.2f} s)"
    return line


def result_json(result, elapsed_s: float, query: Optional[dict] = None) -> dict:
    """The plan's JSON: its query first (``start`` and ``goal`` as (x_m, y_m, yaw_rad),
    the ``terrain`` spec, as a batch record holds them), then the outcome; ``message``
    is :attr:`PlanResult.message`, the word batch records use too."""
    d = dict(query or {})
    d.update({
        "status": result.status.value,
        "error_code": result.error_code,
        "message": result.message or None,
        "planning_time_s": elapsed_s,
        "expansions": result.stats["expansions"],
        "stats": result.stats,
        "weights": [float(v) for v in result.weights],
        "metrics": result.metrics if _has_path(result) else {},  # none for a lone start point
        "explanation": result.explanation or None,
        "poses": [],
    })
    if result.path is not None:
        d.update(result.path.to_dict())
    return d


def options_json(planner) -> dict:
    """The options the planner searched with, for the result file."""
    import dataclasses

    d = {f.name: getattr(planner.options, f.name) for f in dataclasses.fields(planner.options)
         if f.name != "cancel"}
    for key in ("reverse_penalty", "forward_only"):
        for where in (planner, planner.options):
            if hasattr(where, key):
                d[key] = getattr(where, key)
                break
    d["vehicle"] = planner.vehicle.to_dict()
    return {k: v for k, v in d.items() if isinstance(v, (int, float, str, bool, dict, type(None)))}


def _write_text_atomic(path: FsPath, text: str):
    from ..io.writers import write_text_atomic

    write_text_atomic(path, text, "--out")  # a full disk: a ConfigError, no partial file


def _layer_out(out: FsPath, terrain=None) -> bool:
    """True for ``--out`` .gpkg / .geojson (the path as a line layer, :mod:`adp_ti.io.geo`):
    pyogrio / pyproj present and, given the terrain, a CRS for GeoJSON, checked now."""
    from ..io.geo import check_layer_target, geo_kind

    if geo_kind(out) is None:
        return False
    check_layer_target(out, terrain, "--out")
    return True


def _write_layer(out: FsPath, result, elapsed_s: float, terrain) -> None:
    from ..io.geo import plan_feature, write_path_layer

    write_path_layer(out, [plan_feature(result, "plan", elapsed_s)], terrain, option="--out",
                     note=lambda text: typer.echo(f"note: {text}", err=True))


def _has_path(result) -> bool:
    return result.path is not None and len(result.path) >= 2


@app.command()
@friendly
def demo(
    density: str = typer.Option("high", help="Paper scene: low or high obstacle density."),
    out: FsPath = typer.Option(FsPath("adp_ti_demo.png"), "--out", "-o",
                               help="Figure to write (.png, .pdf or .svg)."),
    seed: int = typer.Option(0, help="Scene seed (>= 0)."),
    mode: Optional[str] = typer.Option(None, help="Task mode for the fuzzy weights."),
):
    """Plan across the embedded paper scene (no files, no downloads), print a summary and
    where the time went, and write a figure of the path with its height, pitch, roll
    and clearance profiles."""
    t_begin = time.perf_counter()
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if density not in ("low", "high"):
        raise ConfigError(f"--density must be low or high, got {density!r}")
    check_output(out, "--out", FIGURE_EXTS)
    if mode is not None:
        from ..weights.fuzzy import resolve_mode

        resolve_mode(mode)
    from ..evaluation import runtime
    from ..planner import Planner
    from ..plotting.path import plot_plan
    from ..scenes import paper_scene

    runtime._import_taichi()
    times = {"imports (planner, Taichi, matplotlib)": time.perf_counter() - t_begin}
    t0 = time.perf_counter()
    runtime.ensure_initialised()
    times["Taichi init"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    terrain = paper_scene(density, seed)
    times["scene"] = time.perf_counter() - t0
    typer.echo(f"scene {terrain.name}: {terrain.width} x {terrain.height} cells at "
               f"{terrain.resolution_m} m, {len(terrain.hazards)} hazards")
    t0 = time.perf_counter()
    planner = Planner(terrain, mode=mode)
    times["kernels (JIT or cache load)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    planner.prepare()
    times["set-up (Reeds-Shepp table)"] = time.perf_counter() - t0
    if mode is not None:  # once per process: torch and the fuzzy network
        from ..weights.fuzzy import _torch, shipped_net

        t0 = time.perf_counter()
        _torch()
        shipped_net()
        times["fuzzy weights (torch import, network)"] = time.perf_counter() - t0
    start, goal = (6.0, 6.0, math.radians(45.0)), (92.0, 142.0, math.radians(90.0))
    t0 = time.perf_counter()
    result = planner.plan(start, goal)
    elapsed = time.perf_counter() - t0
    times["planning"] = elapsed
    lines = summary_lines(result, elapsed)
    typer.echo("\n".join(lines))
    if _has_path(result):
        t0 = time.perf_counter()
        fig = plot_plan(terrain, result.path, planner.vehicle, out,
                        title=f"adp_ti on {terrain.name}: {result.status.value}",
                        summary=figure_summary(result, elapsed, mode or "default weights"), goal=goal)
        times["figure"] = time.perf_counter() - t0
        typer.echo(f"figure            {fig}")
    else:
        typer.echo(f"figure            not written: no path ({result.status.value})")
    times_line(times, time.perf_counter() - t_begin)
    if not result.ok:
        raise typer.Exit(1)


def times_line(times: dict, total: float) -> None:
    rest = max(0.0, total - sum(times.values()))
    typer.echo(f"time              {total:.2f} s in the command: "
               + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()) + f", other {rest:.2f} s")


def figure_summary(result, elapsed_s: float, mode: str) -> list[str]:
    """Short lines for the figure: status, time, expansions, mode, then the metrics."""
    st, m = result.stats, result.metrics
    out = [f"{result.status.value} in {elapsed_s * 1e3:.0f} ms, {st['expansions']} expansions, "
           f"weights: {mode}"]  # first line: status, time, expansions, mode
    if m and _has_path(result):
        out.append(f"length {m['length_m']:.1f} m, pass rate {100 * m['pass_rate']:.0f} %, "
                   f"gear shifts {m['gear_shifts']}, "
                   + (f"min obstacle distance {m['min_obstacle_dist_m']:.2f} m"
                      if m.get("min_obstacle_dist_m") is not None else obstacle_text(m)))
        out.append(f"max |pitch| {m['max_abs_pitch_deg']:.1f} deg, max |roll| "
                   f"{m['max_abs_roll_deg']:.1f} deg, min clearance {m['min_clearance_m']:.2f} m")
    return out


@app.command()
@friendly
@option_groups
def plan(
    terrain: str = TERRAIN_OPT,
    start: str = typer.Option(..., help="x,y,yaw_deg"),
    goal: str = typer.Option(..., help="x,y,yaw_deg"),
    out: FsPath = typer.Option(..., "--out", help="JSON result to write, or the path as a line "
                               "layer: .gpkg (the terrain's CRS) or .geojson (WGS 84)."),
    weighting: WeightArgs = WEIGHT_ARGS,
    csv: Optional[FsPath] = typer.Option(None, "--csv", help="Also write the per-point table."),
    plot: Optional[FsPath] = typer.Option(None, "--plot", help="Also write the figure."),
    resolution: float = RESOLUTION_OPT,
    max_time: float = typer.Option(60.0, "--max-time", help="Time budget (s): checks, heuristic "
                                   "and search."),
    planner_args: PlannerArgs = PLANNER_ARGS,
):
    """Plan one query and write the result as JSON (and optionally CSV and a figure).
    Every output's folder must exist (nothing is created); it is checked before any work.
    The JSON holds the query (start, goal as x, y, yaw_rad; the terrain), the status and
    its message. Exit code: 0 a path was found; 1 a planning failure (no path, time-out,
    an endpoint outside the map or blocked: the JSON and figure are still written); 2
    bad input (one line naming it); 130 interrupted."""
    from ..io.specs import load_terrain_spec
    from ..planner import Planner

    kw = planner_args.planner_kwargs(max_time)
    mode = weighting.mode
    check_output(out, "--out", (".json", ".gpkg", ".geojson"))  # .gpkg/.geojson: the path layer
    layer = _layer_out(out)
    check_output(csv, "--csv", (".csv",))
    check_output(plot, "--plot", FIGURE_EXTS)
    s, g = _pose_arg(start, "start"), _pose_arg(goal, "goal")
    w = weighting.values()
    t_open = time.perf_counter()
    t = load_terrain_spec(terrain, resolution)
    layer and _layer_out(out, t)  # GeoJSON needs the terrain's CRS: refused before planning
    t_build = time.perf_counter()
    planner = Planner(t, weights=w, mode=mode, **kw)
    t0 = time.perf_counter()
    setup = (t_build - t_open, t0 - t_build)
    result = planner.plan(s, g)
    elapsed = time.perf_counter() - t0
    query = {"start": [float(v) for v in s], "goal": [float(v) for v in g], "terrain": terrain,
             "resolution_m": resolution}
    if layer:
        _write_layer(out, result, elapsed, t)
    else:
        _write_text_atomic(out, json.dumps(dict(result_json(result, elapsed, query),
                                                planner_options=options_json(planner)), indent=1))
    lines = summary_lines(result, elapsed) + [setup_line(*setup, t, planner)]
    typer.echo("\n".join(lines))
    typer.echo(f"wrote {out}")
    if _has_path(result):
        from ..io.writers import atomic_output

        if csv is not None:
            with atomic_output(csv, "--csv") as tmp:  # no partial file on a full disk
                result.path.write_csv(tmp)
            typer.echo(f"wrote {csv}")
        if plot is not None:
            from ..plotting.path import plot_plan

            with atomic_output(plot, "--plot") as tmp:
                # the query's own goal: a partial path (TIMED_OUT) does not end there
                plot_plan(t, result.path, planner.vehicle, tmp, title=f"{t.name}: {result.status.value}",
                          summary=figure_summary(result, elapsed, mode or ("given weights" if w else
                                                                           "default weights")),
                          goal=g)
            typer.echo(f"wrote {plot}")
    else:
        if plot is not None:  # no path: the map with the start, the goal and the reason
            from ..io.writers import atomic_output
            from ..plotting.path import plot_failed_plan

            with atomic_output(plot, "--plot") as tmp:
                plot_failed_plan(t, s, g, tmp, planner.vehicle, status=result.status.value,
                                 reason=result.message or "", title=f"{t.name}: no path")
            typer.echo(f"wrote {plot}")
        if csv is not None:
            typer.echo(f"not written: --csv (no path: {result.status.value})")
    if not result.ok:
        raise typer.Exit(1)


@bench_app.command("kernels")
@friendly
def bench_kernels(
    threads: List[str] = list_option([1, 2], "--threads", "-t",
                                      help="Thread counts to compare."),
    batch: List[str] = list_option([1, 64, 4096], "--batch", "-b",
                                    help="Parents per launch."),
    density: str = typer.Option("high", help="Paper scene density: low or high."),
    min_time: float = typer.Option(1.0, help="Seconds of timing per figure."),
):
    """Primitive evaluations per second on the paper scene (B parents x P primitives)."""
    from ..bench.kernels import run

    threads, batch = number_list(threads, "--threads"), number_list(batch, "--batch")
    run(threads=tuple(threads), batches=tuple(batch), density=density, min_time_s=min_time,
        echo=typer.echo)


@bench_app.command("plan")
@friendly
def bench_plan(
    threads: List[str] = list_option([1, 2], "--threads", "-t",
                                      help="Thread counts to compare."),
    queries: int = typer.Option(50, help="Seeded random queries per scene."),
    k: List[str] = list_option([1, 16], "--k", help="Nodes per kernel launch to compare."),
    repeats: int = typer.Option(3, help="Runs per query; the fastest counts."),
    driving: str = typer.Option("default", help="Driving preset: default (reverse motion "
                                "dearer), paper (the paper's costs) or forward_only."),
    smooth: Optional[bool] = SMOOTH_OPT,
):
    """Median / p95 planning time and expansions per second on both paper scenes."""
    from ..bench.plan import run
    from ..planner import driving_options

    threads, k = number_list(threads, "--threads"), number_list(k, "--k")
    driving_options(driving)  # an unknown preset: one line naming the valid ones
    extra = {} if smooth is None else {"smooth": bool(smooth)}
    run(threads=tuple(threads), n_queries=queries, ks=tuple(k), echo=typer.echo, repeats=repeats,
        driving=driving, **extra)


@bench_app.command("modes")
@friendly
def bench_modes(
    density: str = typer.Option("high", help="Paper scene: low or high obstacle density."),
    queries: int = typer.Option(8, help="Seeded queries whose straight line passes a hazard."),
    seed: int = typer.Option(3, help="Query seed."),
):
    """The four task modes on the same queries (paper Fig. 24): heading change, gear
    shifts, bump and hazard distances."""
    from ..bench.modes import measure
    from ..scenes import paper_scene

    measure(paper_scene(density), n_queries=queries, seed=seed, echo=typer.echo)


@bench_app.command("primitives")
@friendly
def bench_primitives(
    density: str = typer.Option("low", help="Paper scene: low or high obstacle density."),
    queries: int = typer.Option(30, help="Seeded queries."),
):
    """Path smoothness with the default primitive table (straight included) vs the
    paper's 12 primitives, on the same queries."""
    from ..bench.plan import compare_presets

    compare_presets(queries, density, echo=typer.echo)
