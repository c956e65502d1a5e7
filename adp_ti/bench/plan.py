"""``adp-ti bench plan``: planning time over seeded random queries on the paper scenes.

For each thread count a fresh process (Taichi fixes its pool at initialisation) plans
the same 50 seeded start/goal pairs per scene, for K = 1 and the default K, after one
warm-up query; planning time includes the heuristic (warm = kernels compiled).
"""

from __future__ import annotations

import math
import time

import numpy as np
from tqdm import tqdm

from . import run_with_threads


def random_queries(terrain, n, seed=0, min_dist_m=30.0):
    """n (start, goal) pairs of valid poses at least ``min_dist_m`` apart (seeded)."""
    from ..evaluation.taichi_evaluator import Evaluator

    ev = Evaluator(terrain)
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = terrain.extent_m
    out = []
    while len(out) < n:
        c = np.stack([rng.uniform(x0 + 4, x1 - 4, 64), rng.uniform(y0 + 4, y1 - 4, 64),
                      rng.uniform(-math.pi, math.pi, 64)], 1)
        ok = c[ev.evaluate_path(c).valid]
        for k in range(0, ok.shape[0] - 1, 2):
            if math.hypot(*(ok[k, :2] - ok[k + 1, :2])) >= min_dist_m and len(out) < n:
                out.append((ok[k], ok[k + 1]))
    return out


def measure(n_queries=50, densities=("low", "high"), ks=(1, 8), seed=0, repeats=3, **options) -> dict:
    """Plan every query ``repeats`` times and keep, per query, the fastest run (the host of
    this VM adds noise of up to 2x between runs; the minimum is the reproducible figure)."""
    from ..model.costs import DEFAULT_WEIGHTS
    from ..planner import Planner
    from ..scenes import paper_scene
    from ..evaluation import runtime

    rows = []
    for density in densities:
        terrain = paper_scene(density)
        queries = random_queries(terrain, n_queries, seed)
        for K in ks:
            planner = Planner(terrain, nodes_per_launch=K, **options)
            planner.plan(*queries[0])  # warm-up (compile, tables)
            times, exps, search_s, ok, costs, lengths, smooth_s = [], [], [], 0, [], [], []
            rate_ok, lim = 0, planner.vehicle.max_steer_rate_rad_per_m
            for s, g in tqdm(queries, desc=f"{density} K={K}", leave=False, disable=None):
                best_t, best_search, best_smooth = math.inf, math.inf, math.inf
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    r = planner.plan(s, g)
                    best_t = min(best_t, time.perf_counter() - t0)
                    best_search = min(best_search, r.stats["time_search_s"])
                    best_smooth = min(best_smooth, r.stats.get("time_smooth_s", 0.0))
                times.append(best_t)
                smooth_s.append(best_smooth)
                exps.append(r.stats["expansions"])  # deterministic: the same every run
                search_s.append(best_search)
                ok += r.ok
                if r.ok:
                    costs.append(r.path.cost(DEFAULT_WEIGHTS))
                    lengths.append(r.path.length_m)
                    rate_ok += r.metrics["max_steer_rate_rad_per_m"] <= lim * (1 + 1e-9)
            times = np.array(times)
            rows.append({
                "density": density, "K": K, "n": len(queries), "success": ok,
                "median_ms": float(np.median(times) * 1e3), "p95_ms": float(np.percentile(times, 95) * 1e3),
                "median_smooth_ms": float(np.median(smooth_s) * 1e3),
                "steer_rate_ok": rate_ok,  # successful paths whose steering rate keeps the vehicle's limit
                "mean_expansions": float(np.mean(exps)),
                "expansions_per_s": float(np.sum(exps) / max(np.sum(search_s), 1e-9)),
                "mean_cost": float(np.mean(costs)) if costs else float("nan"),
                "mean_length_m": float(np.mean(lengths)) if lengths else float("nan"),
            })
    info = runtime.info()
    return {"threads": info["cpu_threads"], "arch": info["arch"], "rows": rows}


def run(threads=(1, 2), n_queries=50, ks=(1, 16), echo=print, repeats=3, **options):
    """Run :func:`measure` in a fresh process per thread count and print the table
    (cost: the path's cost under the default weights; length in metres; smoother ms: the
    median of the per-query fastest smoother times; rate ok: the found paths whose
    steering rate keeps the vehicle's limit)."""
    results = [run_with_threads(th, ("from adp_ti.bench.plan import measure",
                                     f"measure({n_queries!r}, ks={tuple(ks)!r}, repeats={repeats!r}, **{options!r})"))
               for th in threads]
    echo(f"planning on the paper scenes, {n_queries} seeded queries each (>= 30 m apart), warm, "
         f"fastest of {repeats} runs per query; driving {options.get('driving') or 'default'}; "
         f"arch {results[0]['arch']}")
    echo(f"{'threads':>7} {'scene':>6} {'K':>4} {'ok':>6} {'median ms':>10} {'p95 ms':>8} "
         f"{'expansions':>11} {'exp/s':>9} {'cost':>7} {'length':>7} {'smoother ms':>11} {'rate ok':>7}")
    for r in results:
        for row in r["rows"]:
            echo(f"{r['threads']:>7} {row['density']:>6} {row['K']:>4} {row['success']:>3}/{row['n']:<2} "
                 f"{row['median_ms']:>10.1f} {row['p95_ms']:>8.1f} {row['mean_expansions']:>11.0f} "
                 f"{row['expansions_per_s']:>9.0f} {row['mean_cost']:>7.1f} {row['mean_length_m']:>7.1f} "
                 f"{row.get('median_smooth_ms', 0.0):>11.1f} {row.get('steer_rate_ok', 0):>3}/{row['success']:<3}")
    return results


def compare_presets(n_queries=30, density="low", seed=0, echo=print) -> dict:
    """Smoothness and heading change of the paths found with the ``default`` primitive
    table (with straight driving) and the paper's 12 (without), same queries."""
    from ..planner import Planner
    from ..model.primitives import PrimitiveTable
    from ..scenes import paper_scene

    terrain = paper_scene(density)
    queries = random_queries(terrain, n_queries, seed)
    out = {}
    for name in ("default", "paper"):
        pl = Planner(terrain, primitives=PrimitiveTable.preset(name))
        sm, hc, ln, ok, t = [], [], [], 0, []
        for s, g in queries:
            t0 = time.perf_counter()
            r = pl.plan(s, g)
            t.append(time.perf_counter() - t0)
            if r.ok:
                ok += 1
                sm.append(r.metrics["smoothness"])
                hc.append(r.metrics["total_heading_change_rad"] / max(r.metrics["length_m"], 1e-9))
                ln.append(r.metrics["length_m"])
        out[name] = {"solved": ok, "smoothness": float(np.mean(sm)), "heading_change_per_m": float(np.mean(hc)),
                     "length_m": float(np.mean(ln)), "median_ms": float(np.median(t) * 1e3),
                     "P": len(pl.evaluator.primitives)}
    echo(f"primitive tables on {terrain.name}, {n_queries} seeded queries")
    echo(f"{'table':<8} {'P':>3} {'solved':>7} {'smoothness':>11} {'heading chg/m':>14} {'length m':>9} {'median ms':>10}")
    for name, r in out.items():
        echo(f"{name:<8} {r['P']:>3} {r['solved']:>4}/{n_queries:<2} {r['smoothness']:>11.5f} "
             f"{r['heading_change_per_m']:>14.4f} {r['length_m']:>9.1f} {r['median_ms']:>10.1f}")
    return out
