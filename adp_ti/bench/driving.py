"""Reverse driving against the reverse penalty (``python -m adp_ti.bench.driving``).

The paper's eight costs have no reverse term, so with them (``driving="paper"``) a route
may be driven in reverse end to end at no extra cost.  This plans the same seeded queries
(:func:`adp_ti.batch.make_queries`) on the paper scenes with several values of
``reverse_penalty`` and with ``forward_only``, and prints per setting: queries solved,
the mean length driven in reverse and its share of the length, the queries that reverse
at all, the mean paper cost (no penalty: comparable across settings), length, gear
shifts, expansions and the median planning time.  Means are over the queries every
setting solved.
"""

from __future__ import annotations

import math
import time

import numpy as np

#: (label, Planner arguments) of the settings compared.
SETTINGS = (
    ("paper (penalty 1.0)", {"driving": "paper"}),
    ("penalty 1.5", {"reverse_penalty": 1.5}),
    ("penalty 2.0", {"reverse_penalty": 2.0}),
    ("penalty 2.5", {"reverse_penalty": 2.5}),
    ("penalty 3.0", {"reverse_penalty": 3.0}),
    ("penalty 4.0", {"reverse_penalty": 4.0}),
    ("forward only", {"forward_only": True}),
)


def measure(densities=("low", "high"), n_queries: int = 64, seed: int = 0, settings=SETTINGS,
            mode=None, echo=print, **planner_options) -> dict:
    """Plan ``n_queries`` seeded queries per paper scene for each setting; print a table
    per scene and return {density: {label: row}}."""
    from ..batch import make_queries
    from ..planner import Planner
    from ..scenes import paper_scene

    out = {}
    for density in densities:
        terrain = paper_scene(density)
        queries = make_queries(terrain, n_queries, seed=seed)
        runs = {}
        for label, kw in settings:
            pl = Planner(terrain, mode=mode, **kw, **planner_options).prepare()
            rows, times = [], []
            for q in queries:
                t0 = time.perf_counter()
                r = pl.plan(q.start, q.goal)
                times.append(time.perf_counter() - t0)
                if r.ok and r.path is not None:
                    p = r.path
                    rows.append({"reverse_m": p.reverse_length_m, "length_m": p.length_m,
                                 "paper_cost": p.cost(r.weights, 1.0), "cost": p.cost(r.weights),
                                 "gear_shifts": p.gear_shifts, "expansions": r.stats["expansions"]})
                else:
                    rows.append(None)
            runs[label] = (rows, times)
        common = [i for i in range(len(queries)) if all(runs[lab][0][i] is not None for lab, _ in settings)]
        table = {}
        for label, _ in settings:
            rows, times = runs[label]
            sel = [rows[i] for i in common]

            def mean(key):
                return float(np.mean([r[key] for r in sel])) if sel else math.nan

            rev, length = mean("reverse_m"), mean("length_m")
            table[label] = {
                "solved": sum(r is not None for r in rows), "reverse_m": rev,
                "reverse_share": rev / length if length > 0 else math.nan,
                "reversing_queries": sum(r["reverse_m"] > 0.5 for r in sel),
                "paper_cost": mean("paper_cost"), "cost": mean("cost"), "length_m": length,
                "gear_shifts": mean("gear_shifts"), "expansions": mean("expansions"),
                "median_time_ms": 1e3 * float(np.median(times)),
            }
        echo(f"{terrain.name}{' mode ' + str(mode) if mode else ''}: {len(queries)} queries "
             f"(make_queries seed {seed}), means over the {len(common)} solved by every setting")
        echo(f"{'setting':<20} {'solved':>6} {'reverse m':>9} {'rev %':>6} {'rev q':>5} "
             f"{'paper cost':>10} {'cost':>8} {'length m':>8} {'shifts':>6} {'expans':>7} {'med ms':>7}")
        for label, _ in settings:
            t = table[label]
            echo(f"{label:<20} {t['solved']:>6} {t['reverse_m']:>9.1f} {100 * t['reverse_share']:>6.1f} "
                 f"{t['reversing_queries']:>5} {t['paper_cost']:>10.1f} {t['cost']:>8.1f} "
                 f"{t['length_m']:>8.1f} {t['gear_shifts']:>6.2f} {t['expansions']:>7.0f} "
                 f"{t['median_time_ms']:>7.0f}")
        out[density] = table
    return out


if __name__ == "__main__":  # pragma: no cover - a benchmark
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--density", action="append", choices=("low", "high"))
    ap.add_argument("--mode", default=None)
    a = ap.parse_args()
    measure(tuple(a.density or ("low", "high")), a.queries, a.seed, mode=a.mode)
