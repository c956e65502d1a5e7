"""``adp-ti bench modes``: the four task modes on one scene (paper Fig. 24).

Each mode plans the same seeded queries; the table averages, over the queries every
mode solved, the figures by which the paper tells the modes apart: total heading change
(take-off/landing straightest), gear shifts and bump (conveying fewest / least), and the
distance to the hazards (sweeping nearest, reconnaissance outside every lethal radius
but nearer than conveying).
"""

from __future__ import annotations

import math
import time

import numpy as np

MODES = ("conveying", "reconnaissance", "sweeping", "takeoff_landing")
COLUMNS = (
    ("total_heading_change_rad", "heading chg [rad]"),
    ("gear_shifts", "gear shifts"),
    ("bump", "bump"),
    ("mean_hazard_dist_m", "mean hazard d [m]"),
    ("min_hazard_dist_m", "min hazard d [m]"),
    ("min_lethal_margin_m", "min lethal margin [m]"),
    ("length_m", "length [m]"),
)


def hazard_queries(terrain, n, seed=0, planner=None):
    """Seeded start/goal pairs whose straight line passes within a hazard's general
    radius (so that the modes have something to disagree about)."""
    from .plan import random_queries

    out = []
    k = 0
    while len(out) < n and k < 50:
        for s, g in random_queries(terrain, 4 * n, seed + k, min_dist_m=40.0):
            ts = np.linspace(0, 1, 50)
            pts = s[None, :2] + ts[:, None] * (g[None, :2] - s[None, :2])
            near = any(np.min(np.hypot(pts[:, 0] - h.x_m, pts[:, 1] - h.y_m)) < h.general_radius_m
                       for h in terrain.hazards)
            if near and len(out) < n:
                out.append((s, g))
        k += 1
    return out


def measure(terrain=None, n_queries=8, seed=3, echo=print, **planner_options) -> dict:
    from ..planner import Planner
    from ..scenes import paper_scene

    terrain = terrain if terrain is not None else paper_scene("high")
    queries = hazard_queries(terrain, n_queries, seed)
    results = {}
    for mode in MODES:
        pl = Planner(terrain, mode=mode, **planner_options)
        rows, t0 = [], time.perf_counter()
        for s, g in queries:
            r = pl.plan(s, g)
            rows.append(r.metrics if r.ok else None)
        results[mode] = {"rows": rows, "time_s": time.perf_counter() - t0}
    common = [i for i in range(len(queries)) if all(results[m]["rows"][i] is not None for m in MODES)]
    table = {}
    for mode in MODES:
        table[mode] = {key: float(np.mean([results[mode]["rows"][i][key] for i in common]))
                       if common else math.nan for key, _ in COLUMNS}
        table[mode]["solved"] = sum(r is not None for r in results[mode]["rows"])
        table[mode]["time_s"] = results[mode]["time_s"]
    echo(f"task modes on {terrain.name}: {len(queries)} seeded queries past hazards, "
         f"means over the {len(common)} solved by every mode")
    echo(f"{'mode':<16} {'solved':>6} " + " ".join(f"{lab:>21}" for _, lab in COLUMNS))
    for mode in MODES:
        row = table[mode]
        echo(f"{mode:<16} {row['solved']:>3}/{len(queries):<2} "
             + " ".join(f"{row[key]:>21.2f}" for key, _ in COLUMNS))
    return {"table": table, "n_common": len(common), "n_queries": len(queries)}
