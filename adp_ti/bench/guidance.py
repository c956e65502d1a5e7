"""The guidance benchmark (``adp-ti bench guidance``): how many expansions, how much
time and which status the queries that the heuristic cannot see through take, with
**default options** (no expansion cap: hard and infeasible queries count in full).

* the paper scenes: ``n`` seeded queries planned one by one, as ``make_queries`` writes
  them and as it drew them before its enclosure filter (the set with trapped goals):
  per status count and share of the time, plans/s, the kernel's share of planning time
  and the heuristic's build per query (:func:`default_options_batch`, also printed by
  ``adp-ti bench batch``);
* walled pits (:func:`adp_ti.scenes.pit_scene`): into and out of a closed pit (decided
  ``NO_VALID_PATH`` by a flood), and through the gap of an open one;
* a ridge whose pass is a long detour (a cost map limited to 1.5 x the straight line
  used to miss it);
* a 1.6 km query on a 2 km x 2 km map at 0.5 m (:func:`adp_ti.scenes.hills_scene`).
"""

from __future__ import annotations

import resource
import time
from collections import defaultdict

import numpy as np


def _stats_sum(results, key):
    return sum(r.stats.get(key, 0.0) for r in results)


def default_options_batch(density: str = "low", n: int = 256, seed: int = 0, unfiltered: bool = False,
                          echo=None, **options) -> dict:
    """Plan ``n`` seeded paper-scene queries one by one with a default ``Planner`` (or
    one with these ``options``).  ``unfiltered``: the queries ``make_queries`` drew
    before it refused enclosed ends."""
    from .. import search
    from ..batch import make_queries
    from ..planner import Planner
    from ..scenes import paper_scene

    t = paper_scene(density)
    if unfiltered:
        real = search.enclosed
        search.enclosed = lambda *a, **k: False
        try:
            qs = make_queries(t, n + 1, seed=seed)
        finally:
            search.enclosed = real
    else:
        qs = make_queries(t, n + 1, seed=seed)
    warm, qs = qs[-1], qs[:-1]
    pl = Planner(t, **options).prepare()
    pl.plan(warm.start, warm.goal)
    res, times = [], []
    t0 = time.perf_counter()
    for q in qs:
        a = time.perf_counter()
        res.append(pl.plan(q.start, q.goal))
        times.append(time.perf_counter() - a)
    total = time.perf_counter() - t0
    by = defaultdict(lambda: [0, 0.0])
    for r, dt in zip(res, times):
        by[r.status.value][0] += 1
        by[r.status.value][1] += dt
    solved = [dt for r, dt in zip(res, times) if r.ok]
    plan_s = sum(_stats_sum([r], "time_total_s") for r in res)
    out = {"scene": t.name, "n": n, "unfiltered": unfiltered, "total_s": total, "plans_per_s": n / total,
           "by_status": {k: {"count": c, "time_s": s, "share": s / total} for k, (c, s) in by.items()},
           "solved_s": float(sum(solved)),
           "median_ms": 1000 * float(np.median(times)), "p95_ms": 1000 * float(np.percentile(times, 95)),
           "kernel_share": _stats_sum(res, "time_kernel_s") / max(plan_s, 1e-9),
           "children_share": _stats_sum(res, "time_children_s") / max(plan_s, 1e-9),
           "fused_share": _stats_sum(res, "fused_launches") / max(_stats_sum(res, "kernel_launches"), 1),
           "heuristic_ms_per_query": 1000 * _stats_sum(res, "time_heuristic_s") / n,
           # where the wall time went: time_total_s is set-up + heuristic + search + shots,
           # and the search's time holds both kernels' (Planner stats)
           "parts_s": {"primitive kernel": _stats_sum(res, "time_kernel_s"),
                       "child kernel": _stats_sum(res, "time_children_s"),
                       "search's Python": _stats_sum(res, "time_search_s") - _stats_sum(res, "time_kernel_s")
                       - _stats_sum(res, "time_children_s"),
                       "heuristic": _stats_sum(res, "time_heuristic_s"),
                       "shots": _stats_sum(res, "time_shot_s"),
                       "set-up, path and metrics": total - plan_s + _stats_sum(res, "time_setup_s")},
           "launches": int(_stats_sum(res, "kernel_launches")),
           "expansions": int(_stats_sum(res, "expansions")),
           "path_cost": float(sum(r.path.cost(r.weights) for r in res if r.ok)),
           "escalated": sum(1 for r in res if r.stats.get("escalations", 0)),
           "escalated_s": float(sum(dt for r, dt in zip(res, times) if r.stats.get("escalations", 0)))}
    if echo is not None:
        print_batch(out, echo)
    return out


def print_batch(m: dict, echo) -> None:
    draw = "as drawn before the enclosure filter" if m["unfiltered"] else "as make_queries writes them"
    echo(f"{m['scene']}: {m['n']} seeded queries ({draw}), default options, one by one: "
         f"{m['total_s']:.2f} s, {m['plans_per_s']:.1f} plans/s; median {m['median_ms']:.1f} ms, "
         f"p95 {m['p95_ms']:.1f} ms; kernels {100 * (m['kernel_share'] + m['children_share']):.0f} % of "
         f"planning time (primitives {100 * m['kernel_share']:.0f} %, children "
         f"{100 * m['children_share']:.0f} %, fused in {100 * m['fused_share']:.0f} % of the launches); "
         f"heuristic {m['heuristic_ms_per_query']:.1f} ms a query; {m['expansions']:,} expansions")
    parts = ", ".join(f"{k} {100 * v / max(m['total_s'], 1e-9):.0f} %" for k, v in m["parts_s"].items())
    echo(f"  time: {parts}; {m['launches']:,} launches, "
         f"{1e6 * m['total_s'] / max(m['launches'], 1):.0f} us of wall time a launch")
    for k, v in sorted(m["by_status"].items()):
        echo(f"  {k:<16} {v['count']:>5}  {v['time_s']:>8.2f} s  {100 * v['share']:>5.1f} % of the time")
    echo(f"  escalated {m['escalated']} queries ({m['escalated_s']:.2f} s, "
         f"{100 * m['escalated_s'] / max(m['total_s'], 1e-9):.1f} % of the time); "
         f"summed cost of the paths found {m['path_cost']:,.1f}")


def _one(planner, s, g) -> dict:
    t0 = time.perf_counter()
    r = planner.plan(s, g)
    return {"status": r.status.value, "s": time.perf_counter() - t0, "expansions": r.stats["expansions"],
            "flood_states": r.stats["goal_side_expansions"] + r.stats["start_side_expansions"],
            "heuristic_s": r.stats["time_heuristic_s"],
            "kernel_share": r.stats["time_kernel_s"] / max(r.stats["time_total_s"], 1e-9),
            "length_m": r.metrics.get("length_m", float("nan")), "message": r.message}


def _ridge_scene():
    from ..model.terrain import Terrain

    n, res = 200, 0.5
    X = (np.arange(n) + 0.5) * res
    z = np.zeros((n, n), np.float32) + (3.0 * np.exp(-((X - 50.0) / 1.0) ** 2))[None, :].astype(np.float32)
    z *= (np.abs((np.arange(n) + 0.5) * res - 90.0) > 6.0)[:, None]
    return Terrain(elevation=z, resolution_m=res, name="ridge-pass-70m-off")


def cases(hills: bool = True, hills_size_m: float = 2000.0, hills_length_m: float = 1600.0, echo=print,
          **options) -> list:
    from functools import partial

    from ..planner import Planner as _Planner
    from ..scenes import hills_scene, pit_scene
    from .scale import _poses

    Planner = partial(_Planner, **options)

    rows = []

    def row(name, planner, s, g):
        planner.plan(s, g)  # kernels loaded, tiles and tables built: time the query
        d = _one(planner, s, g)
        d["case"] = name
        rows.append(d)
        echo(f"  {name:<38} {d['status']:<14} {d['s']:>7.3f} s {d['expansions']:>8,} exp "
             f"{d['flood_states']:>7,} flood  h {d['heuristic_s']:.3f} s  kernel {100 * d['kernel_share']:.0f} %")

    c = 30.0
    for gap in (False, True):
        pl = Planner(pit_scene(gap))
        tag = "open pit (60 deg gap)" if gap else "closed pit (no obstacle cells)"
        row(f"{tag}: into", pl, (5.0, 5.0, 0.3), (c, c, 0.0))
        row(f"{tag}: out of", pl, (c, c, 0.0), (5.0, 5.0, 0.3))
    row("ridge, pass 70 m off the line", Planner(_ridge_scene()), (30.0, 20.0, 0.0), (70.0, 20.0, 0.0))
    if hills:
        t0 = time.perf_counter()
        t = hills_scene(hills_size_m)
        pl = Planner(t)
        s, g = _poses(pl, hills_length_m, 0)
        pl.prepare()
        setup = time.perf_counter() - t0
        d = _one(pl, s, g)
        d["case"] = f"hills {hills_size_m:g} m map, {hills_length_m:g} m query"
        d["setup_s"] = setup
        d["peak_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
        rows.append(d)
        echo(f"  {d['case']:<38} {d['status']:<14} {d['s']:>7.3f} s {d['expansions']:>8,} exp "
             f"{d['flood_states']:>7,} flood  h {d['heuristic_s']:.3f} s  kernel {100 * d['kernel_share']:.0f} %"
             f"  (first query of a fresh planner; scene + planner {setup:.1f} s; path "
             f"{d['length_m']:.0f} m; peak {d['peak_gib']:.2f} GiB)")
    return rows


def run(n: int = 256, densities=("low", "high"), seed: int = 0, hills: bool = True, echo=print,
        lazy: bool = False) -> dict:
    """The whole benchmark; ``lazy``: every planner with ``lazy=True``."""
    from ..evaluation import runtime

    info = runtime.info()
    opts = {"lazy": True} if lazy else {}
    echo(f"guidance, default options{' but lazy=True' if lazy else ''}; arch {info['arch_requested']}, "
         f"{info['cpu_threads']} Taichi threads")
    out = {"batches": [], "cases": []}
    for density in densities:
        for unfiltered in (True, False):
            out["batches"].append(default_options_batch(density, n, seed, unfiltered, echo=echo, **opts))
    echo("cases (status, time, expansions, flood states, heuristic build, kernel share):")
    out["cases"] = cases(hills=hills, echo=echo, **opts)
    return out
