"""The hybrid processes engine: this process plans beside its workers (issue 33).

Every result equals planning the query alone (status, cost, expansions, poses) whoever
planned it: this process with no worker ready, with one or with two; a worker that dies
during its start-up costs nothing (this process plans its share); the worker count
follows what the batch can repay."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from adp_ti import scenes
from adp_ti.batch import BatchResult, Pool, make_queries, plan_many
from adp_ti.batch import processes as P
from adp_ti.batch.processes import START_FAULT_ENV, Sizer, finish_time, workers_to_start

OPTS = dict(max_expansions=4000)


@pytest.fixture(scope="module")
def terrain():
    return scenes.small_scene("low", 1)


@pytest.fixture(scope="module")
def queries(terrain):
    return make_queries(terrain, 10, seed=11)


@pytest.fixture(scope="module")
def alone(terrain, queries):
    """Each query planned by a fresh planner of its own."""
    from adp_ti.planner import Planner

    out = []
    for q in queries:
        out.append(BatchResult.from_plan(q, Planner(terrain, **OPTS).plan(q.start, q.goal)))
    return out


def same(ref, got):
    assert [r.id for r in got] == [r.id for r in ref]
    for a, b in zip(ref, got):
        assert (a.status, a.expansions) == (b.status, b.expansions), (a.id, a.status, b.status, b.error_msg)
        if a.ok:
            assert math.isclose(a.cost, b.cost, rel_tol=1e-9), (a.id, a.cost, b.cost)
            assert np.array_equal(a.poses, b.poses), a.id


def test_no_worker_ready_this_process_plans_everything(terrain, queries, alone):
    """A batch too short to repay a worker's start-up starts none: this process plans it."""
    got = plan_many(terrain, queries[:4], engine="processes", workers=2, progress=False, **OPTS)
    same(alone[:4], got)
    st = P.last_stats
    assert st["caller_queries"] == 4 and st["worker_queries"] == 0 and st["workers"] == 0, st


@pytest.mark.parametrize("workers", [1, 2])
def test_ready_workers_and_this_process_share_a_batch(terrain, queries, alone, workers):
    """With ``workers`` warm workers and this process planning too (more cores than
    ready workers: pool.cores raised), every query is planned once, by one of them,
    and every result equals planning it alone."""
    with Pool(terrain, workers=workers, **OPTS) as pool:
        pool.wait_ready()
        pool.cores = workers + 2  # this process keeps planning beside the ready workers
        got = pool.plan_many(queries, progress=False, chunk_size=1)
        st = pool.last_run
        assert st["caller_queries"] >= 1 and st["worker_queries"] >= 1, st
        assert st["caller_queries"] + st["worker_queries"] == len(queries)
        same(alone, got)
        # the default: ready workers that fill the cores plan alone
        pool.cores = workers
        same(alone, pool.plan_many(queries, progress=False))
        assert pool.last_run["caller_queries"] == 0


def test_workers_started_during_the_batch_join_it(terrain, queries, alone, monkeypatch):
    """A pool made for the call: the sizer asks for workers after the first query (forced
    here), they start while this process plans, and join when ready."""
    monkeypatch.setattr(P, "workers_to_start", lambda work, k, s, c: k)
    monkeypatch.setattr(P, "STOP_LATE_WORKERS", False)
    seen = []
    got = plan_many(terrain, queries, engine="processes", workers=2, chunk_size=1,
                    progress=False, on_result=seen.append, **OPTS)
    same(alone, got)
    assert sorted(r.id for r in seen) == sorted(q.id for q in queries)  # each reported once
    st = P.last_stats
    assert st["workers"] == 2 and len(st["spawned"]) == 2 and st["sizer"], st
    assert st["caller_queries"] + st["worker_queries"] == len(queries)


def test_a_worker_that_dies_at_start_up_loses_nothing(terrain, queries, alone, monkeypatch, tmp_path):
    """The first worker SIGKILLs itself during its start-up (fault injection): this
    process goes on planning, a replacement starts, no query is lost or failed."""
    flag = tmp_path / "die"
    flag.write_text("x")
    monkeypatch.setenv(START_FAULT_ENV, str(flag))
    monkeypatch.setattr(P, "workers_to_start", lambda work, k, s, c: k)
    monkeypatch.setattr(P, "STOP_LATE_WORKERS", False)
    import time

    calls = []

    def first_result_waits(r, t0=time.monotonic()):
        calls.append(r.id)
        if len(calls) == 3:  # by now a worker was asked for (the sizer decides after 2 or 3)
            while flag.exists() and time.monotonic() - t0 < 120:  # until it has died
                time.sleep(0.05)

    got = plan_many(terrain, queries, engine="processes", workers=1, chunk_size=1, progress=False,
                    on_result=first_result_waits, **OPTS)
    assert not flag.exists()  # a worker took the fault, during the batch
    assert all(r.status != "WORKER_DIED" for r in got)
    same(alone, got)


def test_workers_that_never_start_leave_this_process_planning(terrain, queries, alone, monkeypatch):
    """Every worker fails its start-up (a Python that cannot import adp_ti): past
    max_start_failures no more are started, this process plans the whole batch and a
    RuntimeWarning says so; no query is lost."""
    import adp_ti.batch.pool as pool_mod

    monkeypatch.setattr(pool_mod, "_WORKER_CODE", "import sys; sys.exit(3)")
    monkeypatch.setattr(P, "workers_to_start", lambda work, k, s, c: k)
    monkeypatch.setattr(P, "STOP_LATE_WORKERS", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = plan_many(terrain, queries, engine="processes", workers=2, chunk_size=1, progress=False, **OPTS)
    same(alone, got)
    assert P.last_stats["caller_queries"] == len(queries)
    assert any("planned their share" in str(w.message) for w in caught), [str(w.message) for w in caught]


def test_a_worker_the_batch_cannot_wait_for_is_stopped(terrain, queries, alone, monkeypatch):
    """Started (forced here) on a batch that ends, at this process's pace, before its
    start-up could: it is stopped, and nothing is lost."""
    monkeypatch.setattr(P, "workers_to_start", lambda work, k, s, c: k)
    monkeypatch.setattr(P, "startup_estimate", lambda: 1000.0)  # a start-up no batch here outlasts
    got = plan_many(terrain, queries, engine="processes", workers=1, chunk_size=1, progress=False, **OPTS)
    same(alone, got)
    st = P.last_stats
    assert st.get("stopped_late") == 1 and st["caller_queries"] == len(queries), st


def test_a_bad_planner_argument_is_this_process_s_typed_error(terrain):
    from adp_ti.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown planner option"):
        plan_many(terrain, [((3.0, 3.0, 0.0), (3.0, 3.0, 0.0))], engine="processes", workers=2,
                  progress=False, no_such_option=1)


def test_cancel_in_the_hybrid_engine(terrain, queries, alone):
    n = {"k": 0}
    got = plan_many(terrain, queries, engine="processes", workers=2, progress=False,
                    cancel=lambda: n["k"] >= 3, on_result=lambda r: n.__setitem__("k", n["k"] + 1), **OPTS)
    done = [(r, ref) for r, ref in zip(got, alone) if r.status != "CANCELLED"]
    assert 3 <= len(done) < len(queries)
    assert all(r.status == ref.status and r.expansions == ref.expansions for r, ref in done)


# ---- the worker count ----------------------------------------------------------------------


def test_workers_are_started_only_where_the_batch_repays_them():
    # a second of work cannot repay a 2 s start-up; 10 s can, but on 2 cores only one
    # worker (a second one's start-up would compete with two planners for two cores)
    assert workers_to_start(1.0, 2, 2.0, 2) == 0
    assert workers_to_start(10.0, 2, 2.0, 2) == 1
    assert workers_to_start(40.0, 8, 2.0, 8) >= 4
    assert workers_to_start(40.0, 8, 2.0, 1) == 0  # one core: the caller alone
    assert finish_time(10.0, 0, 2.0, 2) == 10.0
    assert finish_time(10.0, 1, 2.0, 2) == pytest.approx(2.0 + 8.0 / 2)
    assert finish_time(1.0, 1, 2.0, 2) == 1.0  # done before the worker is ready
    s = Sizer(100, 2, cores=2, startup_s=2.0)
    s.start(0.0)
    assert s.update(0.5, 99) == 0  # the first query (the caller's own set-up) decides nothing
    assert s.update(0.6, 98) == 0
    assert s.update(0.7, 97) == 1  # 0.1 s a query, 97 left: ~9.7 s of work
    assert s.decisions and s.decisions[0][2] == 1
    short = Sizer(10, 2, cores=2, startup_s=2.0)
    short.start(0.0)
    assert [short.update(0.1 * k, 10 - k) for k in range(1, 6)] == [0] * 5


def test_this_process_keeps_its_planner_for_the_next_batch(terrain, queries, alone):
    P.forget_caller_planner()
    first = P.caller_planner(terrain, dict(OPTS))
    assert P.caller_planner(terrain, dict(OPTS)) is first  # same terrain, same arguments
    assert P.caller_planner(terrain, dict(OPTS, max_expansions=3999)) is not first
    same(alone[:3], plan_many(terrain, queries[:3], engine="processes", workers=2, progress=False, **OPTS))
    kept = P._caller_cache["entry"][1]
    same(alone[:3], plan_many(terrain, queries[:3], engine="processes", workers=2, progress=False, **OPTS))
    assert P._caller_cache["entry"][1] is kept
    from adp_ti import scenes

    other = scenes.small_scene("low", 2)
    assert P.caller_planner(other, dict(OPTS)).terrain is other
    P.forget_caller_planner()
    assert not P._caller_cache


def test_a_loaded_machine_has_fewer_spare_cores(monkeypatch):
    import os

    monkeypatch.setattr(os, "getloadavg", lambda: (1.0, 1.0, 1.0))  # this process alone
    assert P.spare_cores(2) == 2.0
    monkeypatch.setattr(os, "getloadavg", lambda: (2.5, 1.0, 1.0))
    assert P.spare_cores(2) == 1.0  # others keep a core and a half busy
    assert P.spare_cores(8) == 6.5
    assert workers_to_start(10.0, 2, 2.0, P.spare_cores(2)) == 0  # no core to start a worker on
    s = Sizer(100, 2, startup_s=2.0)  # cores from the load
    s.start(0.0)
    assert [s.update(t, 100 - k) for k, t in enumerate((0.5, 0.6, 0.7), 1)] == [0, 0, 0]


def test_the_tail_of_a_worker_s_chunk_is_planned_here_too(terrain, queries, alone):
    """With the queue empty this process plans the last unplanned queries of a worker's
    chunk too: the first result counts, each query is reported once, all equal
    planning alone."""
    from types import SimpleNamespace

    w = SimpleNamespace(dead=False, chunk=7, order=[4, 2, 9, 5], outstanding={2, 9, 5})
    pool = Pool.__new__(Pool)
    pool._pool = [w]
    assert pool._tail_query({7}, done=set(), stolen=set()) == 5  # the last it would plan
    assert pool._tail_query({7}, done={5}, stolen={9}) == 2
    assert pool._tail_query({8}, done=set(), stolen=set()) is None  # another call's chunk
    with Pool(terrain, workers=1, **OPTS) as pool:
        pool.wait_ready()
        pool.cores = 3
        seen = []
        got = pool.plan_many(queries, progress=False, chunk_size=len(queries) // 2, on_result=seen.append)
        same(alone, got)
        assert sorted(r.id for r in seen) == sorted(q.id for q in queries)
        st = pool.last_run
        assert st["caller_queries"] + st["worker_queries"] == len(queries), st
