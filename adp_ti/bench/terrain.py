"""``adp-ti bench terrain``: planning on terrain of any size and resolution, as a user runs it.

Each case runs ``adp-ti plan`` in a fresh process (interpreter start-up, imports, opening
the terrain, the planner and the plan all counted) and reports its wall time, its peak
resident memory (the child's ``ru_maxrss``) and what the plan printed:

* ``tile``: a 10 km x 10 km GeoTIFF at 1 m (10,000 x 10,000 cells, deflate, 512 x 512
  blocks, UTM), a 7.4 km query (the issue's standard 1 m LiDAR tile);
* ``mosaic``: an n x n VRT of such tiles, a 14 km query across the seams at 10 km (the
  same query whatever n, n >= 2);
* ``coarse``: a flat 300 m map at 30 m cells (an SRTM-class DEM), a straight 180 m query:
  the path's length, reverse length and largest pose spacing.

The synthetic rasters (:mod:`adp_ti.bench.terrain_data`: smooth hills and obstacle blocks)
are written once into ``--data`` and reused.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

#: The tile case's query: UTM metres and degrees.
TILE_START = (501000.0, 4201000.0, 45.0)
TILE_GOAL = (506000.0, 4206500.0, 0.0)
#: The mosaic case's query, metres from the mosaic's south-west corner along its
#: diagonal: 14 km, across the seams at 10 km of every mosaic of 2 x 2 tiles or more (the
#: same query on a larger mosaic: what it costs must not grow with the map).
MOSAIC_FROM_M, MOSAIC_TO_M = 5050.0, 14950.0


def _plan(terrain: str, start, goal, out: Path, extra=(), timeout_s: float = 1800.0) -> dict:
    """Run ``adp-ti plan`` in a child process; wall time, peak RSS and its JSON."""
    import resource

    cmd = [sys.executable, "-m", "adp_ti.cli", "plan", "--terrain", terrain,
           "--start", ",".join(f"{v:g}" for v in start), "--goal", ",".join(f"{v:g}" for v in goal),
           "--out", str(out), *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    res = {"wall_s": wall, "peak_mib": max(peak, before) / 1024.0, "rc": p.returncode,
           "stdout": p.stdout, "stderr": p.stderr[-2000:]}
    if peak <= before:
        res["peak_note"] = "peak RSS not above an earlier child's (ru_maxrss is a maximum over children)"
    if out.is_file():
        try:
            res["json"] = json.loads(out.read_text())
        except ValueError:
            pass
    return res


def _line(stdout: str, key: str) -> str:
    for ln in stdout.splitlines():
        if ln.startswith(key):
            return re.sub(r"\s+", " ", ln[len(key):]).strip()
    return ""


def _report(name: str, r: dict, echo) -> None:
    j = r.get("json", {})
    m = j.get("metrics") or {}
    echo(f"{name}: {j.get('status', 'no result')} (rc {r['rc']}), wall {r['wall_s']:.1f} s, "
         f"peak RSS {r['peak_mib']:,.0f} MiB" + (f" [{r['peak_note']}]" if "peak_note" in r else ""))
    if m:
        echo(f"  length {m.get('length_m', float('nan')):.1f} m, reverse "
             f"{m.get('reverse_length_m', 0.0):.1f} m, expansions {j.get('expansions')}, "
             f"planning {j.get('planning_time_s', float('nan')):.2f} s")
    for key in ("set-up", "planning time"):
        v = _line(r["stdout"], key)
        if v:
            echo(f"  {key}: {v}")
    if r["rc"] not in (0, 1):
        echo("  " + (r["stderr"].strip().splitlines() or ["(no message)"])[-1])


def run(cases=("coarse", "tile"), data: str | None = None, mosaic: int = 2, echo=print) -> dict:
    """Run the cases; returns their raw results by name."""
    from . import terrain_data as td

    folder = Path(data or os.environ.get("ADP_TI_BENCH_DATA") or Path.cwd() / "bench-terrain")
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    if "coarse" in cases:
        import numpy as np

        from ..model.terrain import Terrain

        npz = folder / "flat_30m.npz"
        if not npz.is_file():
            Terrain(np.zeros((10, 10), np.float32), 30.0, name="flat 30 m").save(npz)
        r = _plan(str(npz), (60.0, 150.0, 0.0), (240.0, 150.0, 0.0), folder / "coarse.json")
        poses = (r.get("json") or {}).get("poses") or []
        if len(poses) > 1:
            xy = np.asarray([p[:2] for p in poses], float)
            r["max_spacing_m"] = float(np.hypot(*np.diff(xy, axis=0).T).max())
        _report("coarse (flat 300 m map, 30 m cells, straight 180 m query)", r, echo)
        if "max_spacing_m" in r:
            echo(f"  poses at most {r['max_spacing_m']:.2f} m apart")
        out["coarse"] = r
    if "tile" in cases:
        tif = folder / "tile_10km_1m.tif"
        if not tif.is_file():
            t0 = time.perf_counter()
            td.write_dem(tif, progress=None)
            echo(f"(wrote {tif.name}: {time.perf_counter() - t0:.0f} s, once)")
        r = _plan(str(tif), TILE_START, TILE_GOAL, folder / "tile.json")
        _report("tile (10 km x 10 km GeoTIFF at 1 m, 7.4 km query)", r, echo)
        out["tile"] = r
    if "mosaic" in cases:
        n = int(mosaic)
        vrt = folder / f"mosaic_{n}x{n}" / "mosaic.vrt"
        if not vrt.is_file():
            t0 = time.perf_counter()
            vrt = td.write_mosaic(folder / f"mosaic_{n}x{n}", n=n, progress=None)
            echo(f"(wrote the {n} x {n} mosaic: {time.perf_counter() - t0:.0f} s, once)")
        ox, oy = td.ORIGIN_M
        s, g = (ox + MOSAIC_FROM_M, oy + MOSAIC_FROM_M, 45.0), (ox + MOSAIC_TO_M, oy + MOSAIC_TO_M, 45.0)
        r = _plan(str(vrt), s, g, folder / f"mosaic_{n}x{n}.json")
        km = (MOSAIC_TO_M - MOSAIC_FROM_M) * math.sqrt(2) / 1000
        _report(f"mosaic ({n} x {n} VRT, {10 * n} km square, {km:.1f} km query across the seams at "
                "10 km)", r, echo)
        out["mosaic"] = r
    return out
