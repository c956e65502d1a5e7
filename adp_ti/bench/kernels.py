"""``adp-ti bench kernels``: primitive evaluations per second on the paper scene.

Each figure is the best of five timing windows; the evaluator is warmed up as the
planner uses it (kernels compiled, fast launch on the CPU).

Each thread count runs in a fresh process (Taichi fixes its thread pool at
initialisation), started with ``spawn`` semantics (a new interpreter), so the
figures for 1 and 2 threads are measured side by side in one command.
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import run_with_threads


def _parents(terrain, B, seed=0):
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = terrain.extent_m
    return np.stack(
        [rng.uniform(x0 + 5, x1 - 5, B), rng.uniform(y0 + 5, y1 - 5, B), rng.uniform(-np.pi, np.pi, B)],
        axis=1,
    )


def measure(batches=(1, 64, 4096), density="high", min_time_s=1.0) -> dict:
    """Run in the current process: returns {B: {"us_per_call", "evals_per_s"}}."""
    from ..evaluation.taichi_evaluator import Evaluator
    from ..kernels import layout as lay
    from ..scenes import paper_scene
    from ..evaluation import runtime

    terrain = paper_scene(density)
    ev = Evaluator(terrain)
    ev.warm_up()  # as the planner does: compiled kernels and the fast launch path
    P = ev.n_primitives
    out = {"threads": runtime.info()["cpu_threads"], "arch": runtime.info()["arch"], "P": P, "rows": []}
    for B in batches:
        poses = ev.to_local(_parents(terrain, B))
        packed = np.zeros((B, lay.PARENT_IN), dtype=np.float32)
        packed[:, :3] = poses
        packed[:, lay.PI_GEAR] = 1.0
        ev.evaluate_packed(packed)  # compile / warm
        # the best of 5 windows: this VM's host adds noise of up to 2x between runs
        best = math.inf
        for _ in range(5):
            n, t0 = 0, time.perf_counter()
            while True:
                ev.evaluate_packed(packed)
                n += 1
                el = time.perf_counter() - t0
                if el >= min_time_s / 5 and n >= 3:
                    break
            best = min(best, el / n)
        el, n = best, 1
        us = el / n * 1e6
        valid_share = float((ev.evaluate_packed(packed)[..., lay.PO_REASON] == 0).mean())
        out["rows"].append({"B": B, "us_per_call": us, "evals_per_s": B * P / (el / n),
                            "valid_share": valid_share})
    return out


def run(threads=(1, 2), batches=(1, 64, 4096), density="high", min_time_s=1.0, echo=print) -> list:
    results = [run_with_threads(th, ("from adp_ti.bench.kernels import measure",
                                     f"measure({tuple(batches)!r}, {density!r}, {min_time_s!r})"))
               for th in threads]
    echo(f"primitive evaluation on the paper scene ({density} density), P = {results[0]['P']} "
         f"primitives x 8 sub-steps, arch {results[0]['arch']}")
    echo(f"{'threads':>7} {'B':>6} {'us/call':>10} {'evals/s':>12} {'valid':>6}")
    for r in results:
        for row in r["rows"]:
            echo(f"{r['threads']:>7} {row['B']:>6} {row['us_per_call']:>10.1f} "
                 f"{row['evals_per_s']:>12,.0f} {row['valid_share']:>6.2f}")
    if len(results) > 1:
        a, b = results[0]["rows"][-1], results[-1]["rows"][-1]
        echo(f"speed-up {results[-1]['threads']} vs {results[0]['threads']} threads at B={a['B']}: "
             f"{b['evals_per_s'] / a['evals_per_s']:.2f}x")
    return results
