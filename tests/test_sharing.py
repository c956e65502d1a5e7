"""One planner shared: by threads (sequential answers) and by the local batch engine
(equal to planning alone, errors reported per query)."""

from __future__ import annotations

from conftest import valid_pairs

import threading

import numpy as np
import pytest

from adp_ti import Terrain, Vehicle
from adp_ti.batch.local import run_local
from adp_ti.planner import Planner, Status
from adp_ti.scenes import paper_scene, small_scene


@pytest.fixture(scope="module")
def paper_high():
    return paper_scene("high")




# ---- sharing ----------------------------------------------------------------------------


def test_a_planner_shared_by_threads_gives_the_sequential_answers():
    t = Terrain(elevation=np.zeros((80, 80)), resolution_m=1.0)
    p = Planner(t, nodes_per_launch=1).prepare()
    corners = [((5, 5, 0.0), (70, 70, 0.0)), ((70, 5, 3.0), (5, 70, 1.5)),
               ((5, 70, -1.0), (70, 5, 0.0)), ((70, 70, -2.5), (8, 8, -2.5))]
    alone = [p.plan(s, g) for s, g in corners]
    got = [None] * 4

    def work(i):
        got[i] = p.plan(*corners[i])

    th = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for x in th:
        x.start()
    for x in th:
        x.join(timeout=120)
    assert not any(x.is_alive() for x in th)
    for a, b in zip(alone, got):
        assert a.status == b.status
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)
            jumps = np.hypot(*np.diff(b.path.poses[:, :2], axis=0).T)
            assert jumps.max() <= p.evaluator.step_m * 1.001  # no jumps between poses


def test_weights_of_a_mode_see_the_planners_vehicle():
    t = small_scene("low", seed=1)
    stiff = Vehicle(max_pitch_rad=0.15, max_roll_rad=0.15)  # unevenness is relative to these
    a = Planner(t, mode="conveying").weights_for((5, 5, 0), (25, 25, 0))[0]
    b = Planner(t, vehicle=stiff, mode="conveying").weights_for((5, 5, 0), (25, 25, 0))[0]
    from adp_ti.weights.fuzzy import cost_weights

    want = cost_weights("conveying", terrain=t, start=(5, 5, 0), goal=(25, 25, 0), vehicle=stiff).vector
    np.testing.assert_allclose(b, want)
    assert not np.allclose(a, b)  # the vehicle changes the features, so the weights


# ---- the local engine --------------------------------------------------------------------


@pytest.mark.parametrize("max_active", [4, 1])
def test_local_engine_equals_planning_alone(paper_high, max_active):
    pl = Planner(paper_high)
    qs = valid_pairs(pl, 10, seed=11, min_dist=30.0)
    # a query that escalates its inflation (tests/test_guidance.py, the wedged goal)
    qs.append(((19.978946, 123.469378, 1.0467140426339177), (87.072793, 70.509163, 2.5167945741461546)))
    qs.append(((-5.0, 1.0, 0.0), (50.0, 50.0, 0.0)))  # a bad query among them (off the map)
    alone = [pl.plan(s, g) for s, g in qs]
    assert alone[-2].stats["escalations"] >= 1
    got = {}
    run_local(pl, qs, lambda i, r: got.__setitem__(i, r), max_active=max_active)
    assert sorted(got) == list(range(len(qs)))
    for i, a in enumerate(alone):
        b = got[i]
        assert a.status == b.status
        assert a.stats["expansions"] == b.stats["expansions"]
        assert a.stats["escalations"] == b.stats["escalations"]
        if a.ok:
            np.testing.assert_array_equal(a.path.poses, b.path.poses)
    assert got[len(qs) - 1].status is not Status.SUCCESS


def test_local_engine_default_interleaves_on_a_gpu_only(monkeypatch):
    from adp_ti.evaluation import runtime
    from adp_ti.batch import local

    monkeypatch.setattr(runtime, "info", lambda: {"arch": "x64"})
    assert local.default_active() == 1
    monkeypatch.setattr(runtime, "info", lambda: {"arch": "cuda"})
    assert local.default_active() == local.DEFAULT_ACTIVE > 1


def test_guided_chunks_cover_every_query_once_and_shrink():
    from adp_ti.batch.processes import split_chunks

    items = list(range(256))
    ch = split_chunks(items, 2)
    assert [x for c in ch for x in c] == items
    sizes = [len(c) for c in ch]
    assert max(sizes) == 16 and sizes[-1] == 1
    assert sizes == sorted(sizes, reverse=True)  # never grows again
    assert all(len(c) == 5 for c in split_chunks(items[:20], 2, chunk_size=5))
    assert split_chunks([], 2) == []


def test_local_engine_reports_a_query_that_raises_and_goes_on():
    t = small_scene("low", seed=3)
    pl = Planner(t)
    qs = [((4, 4, 0.5), (22, 24, 1.2)), (("x", 1, 2), (3, 4, 5)), ((4, 4, 0.5), (22, 24, 1.2))]
    got = {}
    run_local(pl, qs, lambda i, r: got.__setitem__(i, r))
    assert got[1].status == "CONFIG_ERROR" and "start" in got[1].message
    assert got[0].status == got[2].status
