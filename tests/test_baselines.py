"""The baselines find paths on simple maps and fail cleanly on impossible ones."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from adp_ti import ConfigError, GoalOccupied, Hazard, NoValidPath, Terrain
from adp_ti.baselines import GridAStar, OmplPlanner, point_mass_grid


def grid_terrain(obst, res=0.5, hazards=()):
    return Terrain(np.zeros(obst.shape), res, obstacles=obst, hazards=hazards, name="grid")


def wall_with_gap(gap=True):
    o = np.zeros((40, 60), dtype=bool)
    o[:, 29:31] = True
    if gap:
        o[30:34, 29:31] = False
    return o


def path_is_free(t, xy, free, step=0.05):
    """Every point of the polyline, sampled every ``step`` m, lies on a free cell."""
    for a, b in zip(xy[:-1], xy[1:]):
        n = max(2, int(np.hypot(*(b - a)) / step) + 1)
        pts = a[None, :] + np.linspace(0, 1, n)[:, None] * (b - a)[None, :]
        i, j = t.world_to_cell(pts[:, 0], pts[:, 1])
        if not free[i, j].all():
            return False
    return True


def longest_blocked_run_m(t, xy, free, step=0.005):
    """Longest stretch (m) of the polyline that lies on blocked cells."""
    worst = 0.0
    for a, b in zip(xy[:-1], xy[1:]):
        n = max(2, int(np.hypot(*(b - a)) / step) + 1)
        pts = a[None, :] + np.linspace(0, 1, n)[:, None] * (b - a)[None, :]
        i, j = t.world_to_cell(pts[:, 0], pts[:, 1])
        bad = ~free[i, j]
        run = 0
        for v in bad:
            run = run + 1 if v else 0
            worst = max(worst, run * np.hypot(*(b - a)) / (n - 1))
    return worst


def dijkstra_cost(free):
    """The 8-connected shortest-path costs (cells) with no corner cutting, from SciPy."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    H, W = free.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = idx[max(0, -di):H - max(0, di), max(0, -dj):W - max(0, dj)]
        i0, j0 = np.divmod(a.ravel(), W)
        i1, j1 = i0 + di, j0 + dj
        ok = (j1 >= 0) & (j1 < W) & (i1 < H)
        i0, j0, i1, j1 = i0[ok], j0[ok], i1[ok], j1[ok]
        ok = free[i0, j0] & free[i1, j1]
        if di and dj:
            ok &= free[i0 + di, j0] & free[i0, j0 + dj]
        rows.append(idx[i0[ok], j0[ok]])
        cols.append(idx[i1[ok], j1[ok]])
        vals.append(np.full(ok.sum(), math.sqrt(2) if di and dj else 1.0))
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    g = coo_matrix((v, (r, c)), shape=(H * W, H * W)).tocsr()
    return lambda s: dijkstra(g, directed=False, indices=s)


def test_astar_goes_through_the_gap():
    t = grid_terrain(wall_with_gap())
    r = GridAStar(t).plan((3.0, 3.0, 0.0), (27.0, 3.0, 0.0))
    assert r.ok and r.error_code is None
    assert np.allclose(r.xy[0], [3, 3]) and np.allclose(r.xy[-1], [27, 3])
    assert path_is_free(t, r.xy, point_mass_grid(t))
    assert r.xy[:, 1].max() > 15.0  # the gap is at y = 15..17 m
    # the optimal 8-connected cost, as A* with an admissible, consistent heuristic gives it
    free = point_mass_grid(t)
    d = dijkstra_cost(free)
    (si, sj), (gi, gj) = (t.world_to_cell(3.0, 3.0), t.world_to_cell(27.0, 3.0))
    ref = d(int(si) * free.shape[1] + int(sj))[int(gi) * free.shape[1] + int(gj)]
    assert r.info["cost_cells"] == pytest.approx(ref, rel=1e-12)


def test_a_baseline_path_is_scored_into_the_planners_path_type():
    """A baseline's polyline becomes the same Path that ADP's planner returns."""
    from adp_ti import Planner
    from adp_ti.model.path import Path

    t = grid_terrain(wall_with_gap())
    r = GridAStar(t).plan((3.0, 3.0, 0.0), (27.0, 3.0, 0.0))
    ev = Planner(t).evaluator
    metrics, path = r.scored(ev)
    assert type(path) is Path and len(path) > len(r.xy)
    assert np.allclose(path.poses[0, :2], r.xy[0]) and np.allclose(path.poses[-1, :2], r.xy[-1])
    assert metrics["length_m"] == pytest.approx(path.length_m)
    from adp_ti.baselines.common import BaselineResult

    assert BaselineResult.failure("A*", NoValidPath("no path")).scored(ev) is None


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_astar_cost_matches_dijkstra_on_random_maps(seed):
    rng = np.random.default_rng(seed)
    obst = rng.random((30, 40)) < 0.3
    obst[0, 0] = obst[-1, -1] = False
    t = grid_terrain(obst)
    free = point_mass_grid(t)
    ref = dijkstra_cost(free)(0)[free.size - 1]
    r = GridAStar(t).plan((0.25, 0.25), (19.75, 14.75))
    if math.isinf(ref):
        assert not r.ok and r.error_code == "NO_VALID_PATH"
    else:
        assert r.ok and r.info["cost_cells"] == pytest.approx(ref, rel=1e-12)
        assert path_is_free(t, r.xy[1:-1], free)


def test_astar_fails_cleanly():
    t = grid_terrain(wall_with_gap(gap=False))
    a = GridAStar(t)
    r = a.plan((3.0, 3.0), (27.0, 3.0))
    assert not r.ok and r.error_code == "NO_VALID_PATH" and "cannot reach" in r.message
    with pytest.raises(NoValidPath):
        r.raise_for_status()
    assert a.plan((3.0, 3.0), (14.75, 3.0)).error_code == "GOAL_OCCUPIED"
    assert a.plan((-1.0, 3.0), (27.0, 3.0)).error_code == "START_OUTSIDE_MAP"
    with pytest.raises(GoalOccupied):
        a.plan((3.0, 3.0), (14.75, 3.0)).raise_for_status()
    with pytest.raises(ConfigError):
        a.plan((np.nan, 3.0), (27.0, 3.0))


def test_point_mass_map_blocks_lethal_hazards_only_when_asked():
    t = grid_terrain(np.zeros((40, 40), dtype=bool), hazards=(Hazard(10.0, 10.0, 3.0, 8.0),))
    free = point_mass_grid(t)
    i, j = t.world_to_cell(10.0, 10.0)
    assert not free[i, j] and free[t.world_to_cell(10.0, 14.0)]
    assert point_mass_grid(t, lethal_hazards=False).all()
    r = GridAStar(t).plan((2.0, 10.0), (18.0, 10.0))
    assert r.ok and np.min(np.hypot(r.xy[:, 0] - 10, r.xy[:, 1] - 10)) >= 3.0 - 0.5


@pytest.mark.parametrize("algorithm", ["fmt", "informed_rrt_star"])
def test_ompl_planners_go_through_the_gap(algorithm):
    pytest.importorskip("ompl")
    t = grid_terrain(wall_with_gap())
    pl = OmplPlanner(t, algorithm, seed=1, fmt_samples=1500, rrt_iterations=3000, time_limit_s=5.0)
    r = pl.plan((3.0, 3.0, 0.0), (27.0, 3.0, 0.0))
    assert r.ok, r.message
    assert np.allclose(r.xy[0], [3, 3]) and np.allclose(r.xy[-1], [27, 3])
    # motions are checked every res / 10: a segment may clip a blocked corner by less
    assert longest_blocked_run_m(t, r.xy, point_mass_grid(t)) <= 0.1 * t.resolution_m + 0.01
    assert r.xy[:, 1].max() > 15.0
    assert r.info["validity_checks"] > 0 and r.info["cost_m"] >= 2 * math.hypot(11.5, 12.0) + 1.0 - 0.1


@pytest.mark.parametrize("algorithm", ["fmt", "informed_rrt_star"])
def test_ompl_planners_fail_cleanly(algorithm):
    pytest.importorskip("ompl")
    t = grid_terrain(wall_with_gap(gap=False))
    pl = OmplPlanner(t, algorithm, seed=1, fmt_samples=300, rrt_iterations=500, time_limit_s=2.0)
    r = pl.plan((3.0, 3.0), (27.0, 3.0))
    assert not r.ok and r.error_code in ("NO_VALID_PATH", "TIMED_OUT") and r.xy.shape == (0, 2)
    assert pl.plan((3.0, 3.0), (14.75, 3.0)).error_code == "GOAL_OCCUPIED"
    with pytest.raises(ConfigError):
        OmplPlanner(t, "prm")
    with pytest.raises(ConfigError):
        OmplPlanner(t, algorithm, seed=2)  # OMPL is seeded once per process


SCRIPT = """
import json, numpy as np
from adp_ti import Terrain
from adp_ti.baselines import OmplPlanner
o = np.zeros((40, 60), dtype=bool); o[:, 29:31] = True; o[30:34, 29:31] = False
t = Terrain(np.zeros(o.shape), 0.5, obstacles=o)
out = {}
for a in ("fmt", "informed_rrt_star"):
    r = OmplPlanner(t, a, seed=5, fmt_samples=800, rrt_iterations=1000).plan((3, 3), (27, 3))
    out[a] = np.round(r.xy, 9).tolist()
print(json.dumps(out))
"""


def test_ompl_planners_repeat_for_a_seed():
    pytest.importorskip("ompl")

    def run():
        p = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr[-2000:]
        return json.loads(p.stdout.strip().splitlines()[-1])

    assert run() == run()


def test_a_baseline_given_no_terrain_names_the_fix():
    from adp_ti.baselines.common import point_mass_grid
    from adp_ti.errors import ConfigError

    with pytest.raises(ConfigError, match=r"got str; load one with adp_ti\.io\.load_terrain_any"):
        point_mass_grid("terrain.npz")
