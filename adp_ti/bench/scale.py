"""``adp-ti bench scale``: how set-up, planning time and memory grow with the map and
with the query.

Every case runs in a fresh process (peak memory is the process's, from
``resource.getrusage``), on :func:`adp_ti.scenes.relief_scene` maps at 0.5 m:

* against map size: a 50 m query on maps of 100 m to 2 km;
* against path length: queries of 50 m to 1.5 km on the largest map.

Per case: ``terrain_s`` (``Terrain(...)`` from the map's arrays and its distance field;
generating the scene is not timed),
``planner_s`` (``Planner(...).prepare()``: evaluator upload, the rise-bound kernel, kernel
loading from the offline cache and the Reeds-Shepp table, the last two once per process),
``first_plan_s`` (the first query, with its heuristic and soft walls), ``warm_plan_s``
(a second query of the same length elsewhere on the map), the expansions, and the peak
resident memory.
"""

from __future__ import annotations

import math

from . import run_with_threads

SIZES_M = (100, 250, 500, 1000, 2000)
LENGTHS_M = (50, 150, 500, 1500)


def _poses(planner, length_m, seed):
    """A valid (start, goal) pair ``length_m`` apart on the map's diagonal band."""
    import numpy as np

    t = planner.terrain
    x0, x1, y0, y1 = t.extent_m
    size = min(x1 - x0, y1 - y0)
    rng = np.random.default_rng(seed)
    for _ in range(400):
        ang = rng.uniform(0, 2 * math.pi)
        cx = x0 + rng.uniform(0.5 * length_m * abs(math.cos(ang)) + 5, size - 0.5 * length_m * abs(math.cos(ang)) - 5) \
            if length_m < size - 12 else x0 + size / 2
        cy = y0 + rng.uniform(0.5 * length_m * abs(math.sin(ang)) + 5, size - 0.5 * length_m * abs(math.sin(ang)) - 5) \
            if length_m < size - 12 else y0 + size / 2
        d = 0.5 * length_m
        s = np.array([cx - d * math.cos(ang), cy - d * math.sin(ang), ang])
        g = np.array([cx + d * math.cos(ang), cy + d * math.sin(ang), ang])
        if not (x0 + 3 < min(s[0], g[0]) and max(s[0], g[0]) < x1 - 3
                and y0 + 3 < min(s[1], g[1]) and max(s[1], g[1]) < y1 - 3):
            continue
        if planner.evaluator.evaluate_path(np.stack([s, g])).valid.all():
            return s, g
    raise RuntimeError(f"no valid pair {length_m} m apart")


def case(size_m: float, length_m: float, res: float = 0.5, seed: int = 0) -> dict:
    """One measurement (run it in a fresh process for a true peak memory)."""
    import resource
    import time

    from ..planner import Planner
    from ..scenes import relief_scene
    from ..model.terrain import Terrain

    made = relief_scene(size_m, res, seed)  # the map's arrays (generation not timed)
    t0 = time.perf_counter()
    terrain = Terrain(elevation=made.elevation, resolution_m=res, obstacles=made.obstacles)
    _ = terrain.obstacle_distance_m
    t1 = time.perf_counter()
    planner = Planner(terrain).prepare()
    t2 = time.perf_counter()
    out = {"size_m": size_m, "length_m": length_m, "cells": terrain.height * terrain.width,
           "terrain_s": t1 - t0, "planner_s": t2 - t1}
    for k, key in enumerate(("first", "warm")):
        s, g = _poses(planner, length_m, seed + 17 * k + 1)
        ta = time.perf_counter()
        r = planner.plan(s, g)
        out[f"{key}_plan_s"] = time.perf_counter() - ta
        out[f"{key}_status"] = r.status.value
        out[f"{key}_expansions"] = r.stats["expansions"]
        out[f"{key}_heuristic_s"] = r.stats["time_heuristic_s"]
    out["to_first_path_s"] = t2 - t0 + out["first_plan_s"]
    out["peak_rss_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    return out


def run(sizes=SIZES_M, lengths=LENGTHS_M, query_m: float = 50.0, threads: int = 2, echo=print,
        plot=None) -> list[dict]:
    """Measure every case (a fresh process each) and print a table; ``plot``: a path for
    the log-log figure."""
    from tqdm import tqdm

    cases = [(float(s), float(query_m)) for s in sizes]
    big = float(max(sizes))
    cases += [(big, float(L)) for L in lengths if L != query_m and L < big * 0.95]
    rows = []
    for size, length in tqdm(cases, desc="scale cases", disable=None):
        rows.append(run_with_threads(threads, (
            "from adp_ti.bench.scale import case", f"case({size!r}, {length!r})")))
    hdr = (f"{'map':>7} {'cells':>11} {'query':>7} {'terrain s':>10} {'planner s':>10} "
           f"{'1st plan s':>11} {'(heur.)':>8} {'exp':>7} {'to path s':>10} {'warm plan s':>12} {'exp':>7} "
           f"{'peak GiB':>9}  status")
    echo(hdr)
    for r in rows:
        echo(f"{r['size_m']:>6g}m {r['cells']:>11,} {r['length_m']:>6g}m {r['terrain_s']:>10.2f} "
             f"{r['planner_s']:>10.2f} {r['first_plan_s']:>11.2f} {r['first_heuristic_s']:>8.2f} "
             f"{r['first_expansions']:>7} {r['to_first_path_s']:>10.2f} {r['warm_plan_s']:>12.2f} "
             f"{r['warm_expansions']:>7} "
             f"{r['peak_rss_gib']:>9.2f}  {r['first_status']}/{r['warm_status']}")
    if plot:
        from ..plotting.scale import plot_scale

        plot_scale(rows, query_m, plot)
        echo(f"figure: {plot}")
    return rows
