"""Golden queries: the search's paths, costs, expansions and statuses, recorded once and
compared exactly, so that a change to the search's code that should not change what it
finds is held to that bit for bit.

The queries cover the paper scenes at default options and ``driving="paper"``, the lazy
and the eager search, an exact (epsilon 1) and a forward-only one, a query that switches
to the lattice heuristic, an infeasible one, a tiled terrain and the NumPy evaluator.
The smoother is off: these are the search's own paths.

Record anew (only when a change is meant to change the search's results):
``python tests/test_golden_search.py --record``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data" / "golden_search.npz"

#: stats compared exactly
STATS = ("expansions", "nodes_created", "kernel_launches", "primitive_evaluations", "escalations",
         "epsilon_final", "shots_tried", "goal_side_expansions", "start_side_expansions")


def _queries():
    """(name, terrain maker, planner options, [(start, goal), ...]) of each group; a group
    plans its queries in order with one planner."""
    from adp_ti.batch.query import make_queries
    from adp_ti.model.tiled import TiledTerrain
    from adp_ti.scenes import paper_scene

    low, high = paper_scene("low"), paper_scene("high")
    ql = [(q.start, q.goal) for q in make_queries(low, 4, seed=4)]
    qh = [(q.start, q.goal) for q in make_queries(high, 3, seed=4)]
    trapped = ((93.098593, 25.851741, 2.6864312224752127), (46.164333, 130.979135, -0.17204914714091982))
    barrier = ((77.561438, 79.695429, -2.073523704706269), (24.979467, 120.733638, -2.200273808496057))
    return [
        ("low_default", low, {}, ql[:3]),
        ("high_default", high, {}, qh[:2]),
        ("low_paper", low, {"driving": "paper"}, ql[1:3]),
        ("high_paper", high, {"driving": "paper"}, qh[:1]),
        ("low_lazy", low, {"lazy": True}, ql[:2]),
        ("high_lazy", high, {"lazy": True}, qh[1:3]),
        ("low_eager_exact", low, {"epsilon": 1.0, "nodes_per_launch": 4}, ql[3:4]),
        ("low_forward_only", low, {"driving": "forward_only"}, ql[2:3]),
        ("low_infeasible", low, {}, [trapped]),
        ("high_lattice", high, {}, [barrier]),
        ("low_tiled", TiledTerrain(low, tile_cells=32), {}, ql[:2]),
        ("low_numpy", low, {"evaluator": "numpy", "max_expansions": 200}, ql[:1]),
    ]


def _plan_all(seen=None):
    from adp_ti import Planner

    out = {}
    for name, terrain, opts, queries in _queries():
        pl = Planner(terrain, smooth=False, **opts)
        for k, (s, g) in enumerate(queries):
            r = pl.plan(s, g)
            key = f"{name}_{k}"
            if seen is not None:
                seen[key] = (r.stats.get("children"), r.stats["fused_launches"], r.stats["kernel_launches"])
            out[f"{key}/status"] = np.array(r.status.value)
            out[f"{key}/stats"] = np.array([float(r.stats[s_]) for s_ in STATS])
            if r.path is not None:
                out[f"{key}/poses"] = np.asarray(r.path.poses, dtype=np.float64)
                out[f"{key}/gear"] = np.asarray(r.path.gear, dtype=np.float64)
                out[f"{key}/steer"] = np.asarray(r.path.steer_rad, dtype=np.float64)
                out[f"{key}/cost"] = np.array(float(r.path.cost(r.weights)))
    return out


@pytest.mark.parametrize("fused", [False, True], ids=["as-planned", "fused"])
def test_golden_queries_are_unchanged(fused, monkeypatch):
    """As a planner plans them (the fused child scoring starts after some launches), and
    with the fused scoring from the first launch of every Taichi query."""
    from adp_ti.evaluation.taichi_evaluator import Evaluator

    if fused:
        monkeypatch.setattr(Evaluator, "FUSE_AFTER_LAUNCHES", 0)
    seen = {}
    planned = _plan_all(seen)
    if fused:
        for key, (children, n_fused, n) in seen.items():
            if "numpy" not in key:
                assert children == "fused" and n_fused == n, key
    want = dict(np.load(DATA))
    assert sorted(planned) == sorted(want)
    statuses = {k: str(v) for k, v in want.items() if k.endswith("/status")}
    assert "NO_VALID_PATH" in statuses.values() and "SUCCESS" in statuses.values()
    for k in sorted(want):
        if k.endswith("/status"):
            assert str(planned[k]) == str(want[k]), k
        elif k.endswith("/stats"):
            got = dict(zip(STATS, planned[k]))
            exp = dict(zip(STATS, want[k]))
            assert got == exp, k
        else:
            np.testing.assert_array_equal(planned[k], want[k], err_msg=k)


if __name__ == "__main__" and "--record" in sys.argv:
    import os

    os.environ.setdefault("ADP_TI_ARCH", "cpu")
    from adp_ti.evaluation import runtime

    runtime.configure(arch="cpu")
    res = _plan_all()
    DATA.parent.mkdir(exist_ok=True)
    np.savez_compressed(DATA, **res)
    for k in sorted(res):
        if k.endswith("/status") or k.endswith("/stats"):
            print(k, res[k])
