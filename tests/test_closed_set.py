"""The closed set of a query: chunked and dense tables, the planner's reused table, and
the goal zone's finer bins (with which a search reaches the goal without shots)."""

from __future__ import annotations

from conftest import valid_pairs

import math

import numpy as np
import pytest

from adp_ti import Terrain
from adp_ti.planner import Planner
from adp_ti.scenes import paper_scene
from adp_ti.search import ChunkedBins, DenseBins


@pytest.fixture(scope="module")
def paper_high():
    return paper_scene("high")




# ---- the closed set ---------------------------------------------------------------------


@pytest.mark.parametrize("directory", [True, False], ids=["directory", "dict"])
def test_chunked_slots_are_distinct_and_stable(directory, monkeypatch):
    if not directory:  # the dict that large maps use
        monkeypatch.setattr(ChunkedBins, "DIRECTORY_MAX", 0)
    rng = np.random.default_rng(0)
    nx, ny, nyaw = 37, 23, 72
    b = ChunkedBins(nx, ny, nyaw, zone_bins=1000)
    assert (b._dir is not None) == directory
    ix, iy, iyaw = rng.integers(0, nx, 5000), rng.integers(0, ny, 5000), rng.integers(0, nyaw, 5000)
    s1 = b.slots(ix, iy, iyaw)
    s2 = b.slots(ix, iy, iyaw)
    np.testing.assert_array_equal(s1, s2)  # a bin keeps its slot
    dense = (iy * nx + ix) * nyaw + iyaw
    # distinct bins <-> distinct slots
    assert len(set(zip(dense.tolist()))) == len(set(s1.tolist()))
    assert np.all(s1 < b.closed.shape[0])
    # the goal zone's block lies below every chunk
    assert b.zone0 == 0 and s1.min() >= 1000


@pytest.mark.parametrize("directory", [True, False], ids=["directory", "dict"])
def test_chunked_closed_set_plans_the_same_paths_as_the_dense_one(paper_high, directory, monkeypatch):
    if not directory:
        monkeypatch.setattr(ChunkedBins, "DIRECTORY_MAX", 0)
    a = Planner(paper_high, closed_set="dense")
    b = Planner(paper_high, closed_set="chunked")
    for s, g in valid_pairs(a, 4, seed=5, min_dist=40.0):
        ra, rb = a.plan(s, g), b.plan(s, g)
        assert ra.status == rb.status
        assert ra.stats["expansions"] == rb.stats["expansions"]
        if ra.ok:
            np.testing.assert_array_equal(ra.path.poses, rb.path.poses)
            assert rb.stats["bins_allocated"] < paper_high.height * paper_high.width * 72 / 4


def test_dense_closed_set_refuses_huge_maps_with_the_fix_named():
    with pytest.raises(Exception, match="closed_set='chunked'"):
        DenseBins(4000, 4000, 72)  # a 2 km map at 0.5 m: 1.15 G bins


# ---- reaching the goal without shots (issue 11, item 2) ----------------------------------


@pytest.mark.parametrize("kw", [
    dict(weights=[1, 1, 0.01, 1, 1, 1, 1, 1]),  # the smallest weight the fuzzy net emits
    dict(shot_distance_m=0),
    dict(uncertainty=True),
])
def test_flat_empty_map_is_solved_without_the_shot(kw):
    unc = kw.pop("uncertainty", None)
    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0,
                uncertainty=np.full((40, 40), 1.0) if unc else None)  # U's largest value
    r = Planner(t, **kw).plan((5, 5, 0), (30, 30, 1))
    assert r.ok, r.message
    end = r.path.poses[-1]
    assert math.hypot(end[0] - 30, end[1] - 30) <= 0.5 + 1e-6
    assert abs((end[2] - 1 + math.pi) % (2 * math.pi) - math.pi) <= math.radians(5) + 1e-6


def test_auto_closed_set_first_query_chunked_then_one_dense_table(paper_high):
    pl = Planner(paper_high)
    s, g = (6.0, 6.0, math.radians(45.0)), (92.0, 142.0, math.radians(90.0))
    kinds = []
    results = []
    for _ in range(3):
        q = pl.begin(s, g, reuse_bins=True)
        kinds.append(type(q.search.bins))
        q.search.run()
        results.append(pl.finish(q))
    assert kinds == [ChunkedBins, DenseBins, DenseBins]
    assert results[0].ok
    for r in results[1:]:
        np.testing.assert_array_equal(r.path.poses, results[0].path.poses)
        assert r.stats["expansions"] == results[0].stats["expansions"]
    assert pl._dense_bins is not None
    assert Planner(paper_high, closed_set="chunked")._reusable_bins() is None


@pytest.mark.parametrize("table", ["chunked", "dense"])
def test_goal_zone_bins_are_distinct_stable_and_apart_from_the_map_bins(table):
    """The goal zone's finer bins (a dense block around the goal) are one slot per
    (zone cell, zone heading), never a map bin's slot, on both tables."""
    from adp_ti.search import SearchOptions
    from adp_ti.search.closed_set import BinGrid

    t = Terrain(elevation=np.zeros((60, 80)), resolution_m=0.5)
    opt = SearchOptions()
    goal = (0.7, 20.3, 0.0)  # near the map's edge: the zone's square leaves the map
    g = BinGrid(t, opt, goal, DenseBins if table == "dense" else ChunkedBins, step_m=0.5)
    rng = np.random.default_rng(1)
    r = np.sqrt(g.zone_r2)
    ang, rad = rng.uniform(-np.pi, np.pi, 4000), r * np.sqrt(rng.uniform(0, 1, 4000))
    x = np.maximum(goal[0] + rad * np.cos(ang), 0.0)
    y = goal[1] + rad * np.sin(ang)
    yaw = rng.uniform(-np.pi, np.pi, 4000)
    s = g.slots(x, y, yaw)
    np.testing.assert_array_equal(s, g.slots(x, y, yaw))
    zone = (x - goal[0]) ** 2 + (y - goal[1]) ** 2 <= g.zone_r2
    assert zone.all()
    assert np.all((s >= g.bins.zone0) & (s < g.bins.zone0 + g.bins.zone_bins))
    # one slot per (fine cell, fine heading bin), as the zone's bin sizes define them
    key = list(zip(np.floor(x * g.z_inv).astype(int), np.floor(y * g.z_inv).astype(int),
                   ((yaw + np.pi) * g.z_yaw_scale).astype(int) % g.z_nyaw))
    assert len(set(key)) == len(set(s.tolist()))
    far = g.slots(np.array([20.0, 30.0]), np.array([5.0, 25.0]), np.array([0.0, 1.0]))
    assert not set(far.tolist()) & set(s.tolist())
