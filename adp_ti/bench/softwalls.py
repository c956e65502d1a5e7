"""``adp-ti bench softwalls``: soft-wall cells per second, the kernel against the
original ``evaluate_path`` loop, on the paper map and on a 640 k-cell map.

For each map: the Evaluator's construction (terrain upload and clearance layers, for
context), the kernel's first call (compilation, or the offline cache's load), the whole
map in one launch (best of three) and tile by tile (64 x 64 cells: the median and the
slowest tile, the cost of computing soft walls lazily where the heuristic looks), and
the original loop (every heading of every cell through ``evaluate_path``) on the first
``old_cells`` cells, whose verdicts are compared with the kernel's.

The 640 k-cell map is the high-density paper scene mirrored out to 800 x 800 cells
(elevation, obstacles, uncertainty and hazards; seams are continuous), so it has the
paper map's features at the paper map's density.  Each thread count runs in a fresh
process (Taichi fixes its thread pool at initialisation).
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import run_with_threads


def mirrored_scene(cells: int = 640_000, density: str = "high"):
    """The paper scene mirrored (numpy ``symmetric`` padding) to about ``cells`` cells
    (a square map), hazards mirrored with it."""
    from ..scenes import paper_scene
    from ..model.terrain import Hazard, Terrain

    base = paper_scene(density)
    side = int(round(math.sqrt(cells)))
    H, W = base.shape
    pad = ((0, max(side - H, 0)), (0, max(side - W, 0)))

    def grow(a):
        return np.pad(a, pad, mode="symmetric")[:side, :side]

    res = base.resolution_m
    hm, wm = H * res, W * res
    hz = []
    for a in range(math.ceil(side / H)):
        for b in range(math.ceil(side / W)):
            for h in base.hazards:
                x = b * wm + (wm - h.x_m if b % 2 else h.x_m)
                y = a * hm + (hm - h.y_m if a % 2 else h.y_m)
                if x < side * res and y < side * res:
                    hz.append(Hazard(x, y, h.lethal_radius_m, h.general_radius_m))
    return Terrain(elevation=grow(base.elevation), resolution_m=res, obstacles=grow(base.obstacles),
                   uncertainty=grow(base.uncertainty), hazards=tuple(hz),
                   name=f"paper-{density}-mirrored-{side}x{side}")


def _best(fn, repeats=3):
    best, out = math.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def measure(maps=("paper", "640k"), n_headings: int = 24, tile: int = 64,
            old_cells: int = 60_000) -> dict:
    """Run in the current process; returns the figures as a dict."""
    from ..evaluation import runtime
    from ..evaluation.taichi_evaluator import Evaluator
    from ..scenes import paper_scene
    from ..evaluation.softwalls import soft_walls_by_path

    out = {"threads": runtime.info()["cpu_threads"], "rows": []}
    for name in maps:
        t = paper_scene("high") if name == "paper" else mirrored_scene(640_000)
        H, W = t.shape
        t0 = time.perf_counter()
        ev = Evaluator(t)
        t_setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        ev.soft_walls_tile(0, min(H, 8), 0, min(W, 8), n_headings)
        t_first = time.perf_counter() - t0
        t_map, walls = _best(lambda: ev.soft_walls_tile(0, H, 0, W, n_headings))
        tiles = []
        for i in range(0, H, tile):
            for j in range(0, W, tile):
                t0 = time.perf_counter()
                ev.soft_walls_tile(i, min(i + tile, H), j, min(j + tile, W), n_headings)
                tiles.append(time.perf_counter() - t0)
        tiles = np.array(tiles)
        n_old = min(old_cells, H * W)
        rows_old = -(-n_old // W)  # whole rows
        r, c = np.meshgrid(np.arange(rows_old), np.arange(W), indexing="ij")
        ev.evaluate_path(np.zeros((1024, 3)))  # the path kernel compiled
        t0 = time.perf_counter()
        old = soft_walls_by_path(ev, r, c, n_headings)
        t_old = time.perf_counter() - t0
        out["arch"] = runtime.info()["arch"]
        out["rows"].append({
            "map": f"{name} ({H}x{W})", "cells": H * W, "wall_share": float(walls.mean()),
            "setup_s": t_setup, "first_s": t_first, "map_s": t_map,
            "cells_per_s": H * W / t_map, "tile": tile, "tile_median_ms": float(np.median(tiles) * 1e3),
            "tile_max_ms": float(tiles.max() * 1e3), "tiles_s": float(tiles.sum()),
            "old_cells": r.size, "old_s": t_old, "old_cells_per_s": r.size / t_old,
            "old_mismatch": int(np.count_nonzero(old != walls[:rows_old])),
        })
    return out


def run(threads=(1, 2), maps=("paper", "640k"), n_headings: int = 24, tile: int = 64,
        old_cells: int = 60_000, echo=print) -> list:
    results = [run_with_threads(th, ("from adp_ti.bench.softwalls import measure",
                                     f"measure({tuple(maps)!r}, {n_headings!r}, {tile!r}, "
                                     f"{old_cells!r})"))
               for th in threads]
    echo(f"soft walls ({n_headings} headings), kernel vs the evaluate_path loop, arch "
         f"{results[0].get('arch')}")
    echo(f"{'threads':>7} {'map':>18} {'walls':>6} {'evaluator s':>11} {'1st call s':>10} "
         f"{'map ms':>8} {'cells/s':>11} {'tile ms med/max':>16} {'old cells/s':>11} "
         f"{'speed-up':>8} {'differ':>6}")
    for res in results:
        for r in res["rows"]:
            echo(f"{res['threads']:>7} {r['map']:>18} {r['wall_share']:>6.3f} {r['setup_s']:>11.2f} "
                 f"{r['first_s']:>10.2f} {r['map_s'] * 1e3:>8.1f} {r['cells_per_s']:>11,.0f} "
                 f"{r['tile_median_ms']:>7.2f}/{r['tile_max_ms']:<8.2f} "
                 f"{r['old_cells_per_s']:>11,.0f} {r['cells_per_s'] / r['old_cells_per_s']:>7.1f}x "
                 f"{r['old_mismatch']:>6}")
    echo(f"(tiles of {tile} x {tile} cells; the old loop timed on the first {old_cells:,} cells "
         "(whole rows) of each map; 'differ' counts its cells whose verdict differs)")
    return results
