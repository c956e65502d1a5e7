"""Batch planning: engines agree with the sequential loop, failures are records, the
result file survives SIGKILL, a dead worker costs only its queries, typed CSV errors."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from typer.testing import CliRunner

from adp_ti import scenes
from adp_ti.batch import (BatchResult, Query, RecordWriter, make_queries, plan_many, read_queries,
                          read_records, write_queries)
from adp_ti.batch.processes import FAULT_ENV
from adp_ti.cli import app
from adp_ti.errors import ConfigError, DependencyError, QueryFileError, ResultFileError

runner = CliRunner()
OPTS = dict(max_expansions=4000)  # small, deterministic budgets: the tests stay fast
HEADER = "id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"


@pytest.fixture(scope="module")
def terrain():
    """The 30 m small scene with a blocked square at (9, 21) and a closed ring of
    obstacles around (20, 20)."""
    t = scenes.small_scene("low", 1)
    X, Y = np.meshgrid(*t.cell_centres())
    d = np.maximum(abs(X - 20), abs(Y - 20))
    ring = (d < 6) & (d > 5)
    block = (abs(X - 9) < 1.5) & (abs(Y - 21) < 1.5)
    return t.with_obstacles(ring | block)


@pytest.fixture(scope="module")
def planner(terrain):
    from adp_ti.planner import Planner

    return Planner(terrain, **OPTS).prepare()


@pytest.fixture(scope="module")
def queries(terrain, planner):
    """Random valid queries plus the bad ones: start in an obstacle, a goal no path
    reaches, a tiny time budget, a start outside the map, and start == goal."""
    good = make_queries(terrain, 8, seed=3, planner=planner)
    bad = [
        Query("in-obstacle", (9.0, 21.0, 0.0), (3.0, 3.0, 0.0)),
        Query("unreachable", (3.0, 3.0, 0.0), (20.0, 20.0, 0.5)),
        Query("tiny-time", good[0].start, good[0].goal, max_time_s=1e-6),
        Query("outside", (-5.0, 3.0, 0.0), (3.0, 3.0, 0.0)),
        Query("here", (3.0, 3.0, 0.0), (3.0, 3.0, 0.0)),
    ]
    return good[:4] + bad + good[4:]


EXPECTED = {"in-obstacle": "START_OCCUPIED", "unreachable": "NO_VALID_PATH", "tiny-time": "TIMED_OUT",
            "outside": "START_OUTSIDE_MAP", "here": "SUCCESS"}


@pytest.fixture(scope="module")
def sequential(planner, queries):
    out = []
    for q in queries:
        if q.max_time_s is not None:
            from adp_ti.planner import Planner

            p = Planner(planner.terrain, max_time_s=q.max_time_s, **OPTS)
            out.append(BatchResult.from_plan(q, p.plan(q.start, q.goal)))
        else:
            out.append(BatchResult.from_plan(q, planner.plan(q.start, q.goal)))
    return out


def assert_same(ref, got):
    assert [r.id for r in got] == [r.id for r in ref]
    for a, b in zip(ref, got):
        assert a.status == b.status, (a.id, a.status, b.status, b.error_msg)
        if a.ok:
            assert math.isclose(a.cost, b.cost, rel_tol=1e-9), a.id
            assert math.isclose(a.length_m, b.length_m, rel_tol=1e-9), a.id
            assert np.array_equal(a.poses, b.poses), a.id
            assert a.expansions == b.expansions, a.id


def test_the_sequential_reference_has_every_kind_of_result(sequential):
    by = {r.id: r for r in sequential}
    for qid, status in EXPECTED.items():
        assert by[qid].status == status, (qid, by[qid].error_msg)
    assert sum(r.ok for r in sequential) >= 7  # most random queries are solved
    for r in sequential:
        if not r.ok:
            assert r.error_code == r.status and r.error_msg and r.cost is None
            assert r.path is None or r.status == "TIMED_OUT"  # a time-out keeps its partial path


def test_local_engine_equals_the_sequential_loop(terrain, queries, sequential):
    got = plan_many(terrain, queries, engine="local", progress=False, **OPTS)
    assert_same(sequential, got)
    # the same through a planner the caller already built, with the callback
    seen = []
    from adp_ti.planner import Planner

    got = plan_many(terrain, queries, planner=Planner(terrain, **OPTS), on_result=seen.append,
                    progress=False)
    assert_same(sequential, got)
    assert sorted(r.id for r in seen) == sorted(q.id for q in queries)


def test_processes_engine_equals_the_sequential_loop(terrain, queries, sequential):
    got = plan_many(terrain, queries, engine="processes", workers=2, chunk_size=3, progress=False, **OPTS)
    assert_same(sequential, got)
    assert all(r.path is not None for r in got if r.ok)


def test_ray_engine_equals_the_sequential_loop_and_survives_a_dead_actor(terrain, queries, sequential,
                                                                         monkeypatch):
    """On a local two-CPU Ray.  Then an actor SIGKILLs itself after 'here' (fault
    injection): its chunk's queries get WORKER_DIED records, a new actor plans the rest."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error")
    try:
        got = plan_many(terrain, queries, engine="ray", workers=2, chunk_size=4, progress=False, **OPTS)
        assert_same(sequential, got)
        good = [q for q in queries if q.id.startswith("q")]
        batch = [Query("here", (3.0, 3.0, 0.0), (3.0, 3.0, 0.0))] + good[:3]
        monkeypatch.setenv(FAULT_ENV, "here")
        got = plan_many(terrain, batch, engine="ray", workers=1, chunk_size=2, progress=False, **OPTS)
    finally:
        ray.shutdown()
    assert [r.status for r in got[:2]] == ["WORKER_DIED"] * 2
    assert "Ray actor died" in got[0].error_msg
    assert all(r.status != "WORKER_DIED" for r in got[2:])


def test_a_killed_worker_costs_only_its_queries(terrain, queries, monkeypatch):
    """The worker SIGKILLs itself right after reporting 'here' (fault injection): the rest
    of its chunk gets WORKER_DIED records, a replacement plans the other chunks.  (The
    workers alone, caller_plans=False: this process would plan 'here' itself.)"""
    good = [q for q in queries if q.id.startswith("q")]
    batch = [Query("here", (3.0, 3.0, 0.0), (3.0, 3.0, 0.0))] + good[:5]
    monkeypatch.setenv(FAULT_ENV, "here")
    got = plan_many(terrain, batch, engine="processes", workers=1, chunk_size=3, progress=False,
                    caller_plans=False, **OPTS)
    status = {r.id: r.status for r in got}
    assert status["here"] == "SUCCESS"
    died = [r for r in got[1:3]]
    assert all(r.status == "WORKER_DIED" for r in died), status
    assert all("SIGKILL" in r.error_msg for r in died)
    assert all(r.status != "WORKER_DIED" for r in got[3:]), status  # the replacement's chunk


def test_cancel_marks_the_rest_cancelled(terrain, queries, sequential):
    got = plan_many(terrain, queries, progress=False, cancel=lambda: True, **OPTS)
    assert [r.status for r in got] == ["CANCELLED"] * len(queries)
    n = {"k": 0}
    got = plan_many(terrain, queries, progress=False, cancel=lambda: n["k"] >= 2,
                    on_result=lambda r: n.__setitem__("k", n["k"] + 1), **OPTS)
    done = [(r, ref) for r, ref in zip(got, sequential) if r.status != "CANCELLED"]
    assert 2 <= len(done) < len(queries)  # an engine may finish a round before it polls
    assert all(r.status == ref.status for r, ref in done)


def test_plan_many_input_errors_are_typed(terrain, monkeypatch):
    pairs = [((3.0, 3.0, 0.0), (3.0, 3.0, 0.0))]
    got = plan_many(terrain, pairs, progress=False)
    assert got[0].id == "0" and got[0].ok
    with pytest.raises(ConfigError, match="engine must be one of"):
        plan_many(terrain, pairs, engine="threads")
    with pytest.raises(ConfigError, match="unique"):
        plan_many(terrain, [Query("a", (3, 3, 0), (4, 4, 0)), Query("a", (3, 3, 0), (5, 5, 0))])
    with pytest.raises(ConfigError, match="workers"):
        plan_many(terrain, pairs, engine="local", workers=2)
    with pytest.raises(ConfigError, match="workers must be an integer"):
        plan_many(terrain, pairs, engine="processes", workers=True)  # not 1 worker
    with pytest.raises(ConfigError, match="three finite"):
        Query("x", (1, 2), (3, 4, 5))
    # a worker that cannot build its planner stops the batch with the worker's typed error
    with pytest.raises(ConfigError, match="unknown planner option"):
        plan_many(terrain, pairs, engine="processes", workers=1, progress=False, no_such_option=1)
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(DependencyError, match=r'pip install "adp-ti\[ray\]"'):
        plan_many(terrain, pairs, engine="ray", progress=False)


def test_workers_memory_map_the_terrain_read_only(terrain, tmp_path):
    from adp_ti.batch.processes import load_shared_terrain, share_terrain

    share_terrain(terrain, tmp_path)
    back = load_shared_terrain(tmp_path)
    for name in ("elevation", "obstacles", "uncertainty"):
        a = getattr(back, name)
        assert isinstance(a.base, np.memmap) and not a.flags.writeable, name  # mapped, not copied
        assert np.array_equal(a, getattr(terrain, name)), name
    assert back.hazards == terrain.hazards and back.resolution_m == terrain.resolution_m
    assert back.origin_m == terrain.origin_m


def test_an_unexpected_exception_is_an_internal_error_record():
    from adp_ti.batch.records import plan_failure
    from adp_ti.errors import NoValidPath

    try:
        {}["missing"]
    except KeyError as exc:
        f = plan_failure(exc)
    assert f.status == "INTERNAL_ERROR" and "KeyError" in f.message and "test_batch.py" in f.message
    f = plan_failure(NoValidPath("walled in"))
    assert (f.status, f.message, f.ok) == ("NO_VALID_PATH", "walled in", False)
    r = BatchResult.from_plan(Query("x", (0, 0, 0), (1, 1, 0)), f)
    assert r.to_record()["error_code"] == "NO_VALID_PATH" and r.to_record()["poses"] == []


def test_the_worker_entry_every_engine_shares(terrain, planner, queries, sequential):
    """The local engine, the pool's workers and the Ray actors plan through one entry
    (adp_ti.batch.local): start_planner builds the planner, plan_chunk reports each
    (batch index, Query) pair's result under its batch index, a query that raises
    getting its own record, and portable_error keeps a typed error's type."""
    from adp_ti.batch.local import plan_chunk, portable_error, start_planner
    from adp_ti.errors import WorkerDied

    built = start_planner(terrain, OPTS)
    assert built.options.max_expansions == OPTS["max_expansions"]
    with pytest.raises(ConfigError, match="unknown planner option"):  # typed, raised as is
        start_planner(terrain, {"no_such_option": 1})

    class Raising:  # the planner, but one query's set-up raises
        def __getattr__(self, name):
            return getattr(planner, name)

        def begin(self, start, goal, **kw):
            if start[0] == 3.125:
                raise KeyError("boom")
            return planner.begin(start, goal, **kw)

    got = {}
    chunk = [(10 + k, q) for k, q in enumerate(queries) if q.max_time_s is None][:6]
    chunk.append((99, Query("raises", (3.125, 3.0, 0.0), (4.0, 4.0, 0.0))))
    plan_chunk(Raising(), chunk, lambda i, r: got.setdefault(i, r))
    assert sorted(got) == sorted(i for i, _ in chunk)
    assert_same([sequential[queries.index(q)] for _, q in chunk[:-1]],
                [BatchResult.from_plan(q, got[i]) for i, q in chunk[:-1]])
    assert got[99].status == "INTERNAL_ERROR" and "KeyError" in got[99].message
    err = ConfigError("bad")
    assert portable_error(err) is err
    died = portable_error(ValueError("boom"))
    assert isinstance(died, WorkerDied) and "ValueError: boom" in str(died)


# ---- files ---------------------------------------------------------------------------


@pytest.mark.parametrize("text, match", [
    ("", "is empty"),
    ("id,start_x,start_y\nq,1,2\n", "lacks the column"),
    (HEADER + "q0,1,2,3,4,5,6\nq0,1,2,3,4,5,6\n", r"row 3, column 'id'.*repeats row 2"),
    (HEADER + "q0,1,two,3,4,5,6\n", r"row 2, column 'start_y' must be a number, got 'two'"),
    (HEADER + "q0,1,2,3,4,5\n", r"row 2, column 'goal_yaw_deg' is empty"),
    (HEADER + "q0,1,2,nan,4,5,6\n", r"row 2, column 'start_yaw_deg' must be finite"),
    (HEADER, "no query rows"),
    (HEADER.strip() + ",max_time_s\nq0,1,2,3,4,5,6,-1\n", r"row 2, column 'max_time_s' must be > 0"),
])
def test_query_file_errors_name_the_row_and_column(tmp_path, text, match):
    p = tmp_path / "q.csv"
    p.write_text(text)
    with pytest.raises(QueryFileError, match=match):
        read_queries(p)
    with pytest.raises(QueryFileError, match="not found"):
        read_queries(tmp_path / "missing.csv")


def test_query_file_round_trip(tmp_path):
    qs = [Query("a", (1.5, 2.0, 0.25), (3.0, 4.0, -1.0)), Query("b b", (5, 6, 0), (7, 8, 3.0), max_time_s=2.5)]
    write_queries(tmp_path / "q.csv", qs)
    back = read_queries(tmp_path / "q.csv")
    assert [q.id for q in back] == ["a", "b b"] and back[1].max_time_s == 2.5 and back[0].max_time_s is None
    for a, b in zip(qs, back):
        assert np.allclose(a.start, b.start, atol=1e-7) and np.allclose(a.goal, b.goal, atol=1e-7)


def _result(i, status="SUCCESS"):
    return BatchResult(f"q{i}", status, None if status == "SUCCESS" else "why", 0.1, 5, 10.0, 12.0,
                       (0, 0, 0), (1, 1, 0), np.zeros((2, 3)))


def test_records_survive_a_torn_last_line(tmp_path):
    out = tmp_path / "r.jsonl"
    with RecordWriter(out) as w:
        for i in range(3):
            w.write(_result(i))
    with open(out, "ab") as fh:  # a write cut by SIGKILL
        fh.write(b'{"id":"q3","status":"SUC')
    assert [d["id"] for d in read_records(out)] == ["q0", "q1", "q2"]
    with RecordWriter(out) as w:  # reopening drops the torn line before appending
        w.write(_result(4, "NO_VALID_PATH"))
    recs = read_records(out)
    assert [d["id"] for d in recs] == ["q0", "q1", "q2", "q4"]
    assert recs[-1]["error_code"] == "NO_VALID_PATH" and recs[-1]["message"] == "why"
    assert out.read_bytes().endswith(b"\n")
    lines = out.read_text().splitlines()
    out.write_text("\n".join([lines[0], "garbage", lines[1]]) + "\n")
    with pytest.raises(ResultFileError, match="line 2"):
        read_records(out)


# ---- the command line -----------------------------------------------------------------


@pytest.fixture(scope="module")
def files(tmp_path_factory, terrain, queries):
    d = tmp_path_factory.mktemp("batch")
    terrain.save(d / "t.npz")
    write_queries(d / "q.csv", queries)
    return d


def test_cli_batch_writes_every_record_and_skips_them_on_rerun(files, sequential):
    out = files / "r1.jsonl"
    # the reference's expansion budget (OPTS): a query it cuts off at 4000 expansions is TIMED_OUT here too
    r = runner.invoke(app, ["batch", str(files / "q.csv"), "--terrain", str(files / "t.npz"), "--out", str(out),
                            "--max-time", "60", "--max-expansions", str(OPTS["max_expansions"])])
    assert r.exit_code == 0, r.output
    recs = read_records(out)
    by = {d["id"]: d for d in recs}
    assert sorted(by) == sorted(q.id for q in sequential)
    for ref in sequential:
        d = by[ref.id]
        assert d["status"] == ref.status
        if ref.ok:
            # the queries' poses are already rounded as the CSV stores them
            assert math.isclose(d["cost"], ref.cost, rel_tol=1e-9), ref.id
            assert math.isclose(d["length_m"], ref.length_m, rel_tol=1e-9), ref.id
            assert np.allclose(d["poses"], ref.poses, atol=1e-6), ref.id
    assert "failed" in r.output and "START_OCCUPIED 1" in r.output
    r = runner.invoke(app, ["batch", str(files / "q.csv"), "--terrain", str(files / "t.npz"), "--out", str(out),
                            "--max-expansions", str(OPTS["max_expansions"])])  # the same settings
    assert r.exit_code == 0 and "nothing to do" in r.output
    assert len(read_records(out)) == len(recs)


def test_cli_batch_validates_before_work(files, tmp_path):
    q, t = str(files / "q.csv"), str(files / "t.npz")
    r = runner.invoke(app, ["batch", q, "--terrain", t, "--out", str(tmp_path)])
    assert r.exit_code == 2 and "is a directory" in r.output and len(r.output.strip().splitlines()) == 1
    other = tmp_path / "other.jsonl"
    other.write_text(json.dumps({"id": "zzz", "status": "SUCCESS"}) + "\n")
    r = runner.invoke(app, ["batch", q, "--terrain", t, "--out", str(other)])
    assert r.exit_code == 2 and "another batch" in r.output
    bad = tmp_path / "bad.csv"
    bad.write_text(HEADER + "a,1,2,3,4,x,6\n")
    r = runner.invoke(app, ["batch", str(bad), "--terrain", t, "--out", str(tmp_path / "r.jsonl")])
    assert r.exit_code == 2 and "row 2, column 'goal_y'" in r.output
    r = runner.invoke(app, ["batch", q, "--terrain", t, "--out", str(tmp_path / "r.jsonl"), "--workers", "2"])
    assert r.exit_code == 2 and "--engine processes or ray" in r.output


def test_cli_make_queries_writes_valid_seeded_queries(files, terrain):
    from adp_ti.planner import Planner

    a, b = files / "m1.csv", files / "m2.csv"
    for p in (a, b):
        r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(files / "t.npz"), "-n", "10",
                                "--seed", "7", "--out", str(p)])
        assert r.exit_code == 0, r.output
    assert a.read_text() == b.read_text()  # seeded
    qs = read_queries(a)
    assert len(qs) == 10 and len({q.id for q in qs}) == 10
    pl = Planner(terrain, terrain_walls=False)
    from adp_ti.batch.query import planner_pose

    for q in qs:
        st, msg, _ = pl._check_endpoints(planner_pose(q.start), planner_pose(q.goal))
        assert st is None, msg
        assert math.hypot(q.start[0] - q.goal[0], q.start[1] - q.goal[1]) >= min(30.0, 0.4 * math.hypot(30, 30)) - 1e-6


def test_cli_batch_killed_with_sigkill_then_rerun_loses_and_duplicates_nothing(files, terrain, tmp_path):
    qs = make_queries(terrain, 40, seed=11)
    csv_path = write_queries(tmp_path / "many.csv", qs)
    out = tmp_path / "r.jsonl"
    cmd = [sys.executable, "-c", "from adp_ti.cli import main; main()", "batch", str(csv_path), "--terrain", str(files / "t.npz"),
           "--out", str(out)]
    env = dict(os.environ, ADP_TI_ARCH="cpu")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        if out.exists() and out.read_bytes().count(b"\n") >= 4:  # the manifest line and 3 records
            break
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the batch finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    n_before = len(read_records(out))
    assert 3 <= n_before < len(qs)
    with open(out, "ab") as fh:  # as if the kill had cut a line in half
        fh.write(b'{"id":"q00039","sta')
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resuming" in r.stdout
    ids = Counter(d["id"] for d in read_records(out))
    assert set(ids) == {q.id for q in qs}
    assert max(ids.values()) == 1


def test_bench_batch_prints_its_table_and_figure(tmp_path):
    """End to end on tiny settings (no timing asserted)."""
    fig = tmp_path / "sweep.png"
    r = runner.invoke(app, ["bench", "batch", "-n", "3", "--density", "low", "--workers", "1",
                            "--ray-workers", "0", "--sweep", "2", "--plot", str(fig)])
    assert r.exit_code == 0, r.output
    assert "plans/s" in r.output and "sequential loop" in r.output
    rows = [l.split() for l in r.output.splitlines()]
    rows = [l for l in rows if len(l) == 7 and l[0] in ("local", "processes")]
    assert len(rows) == 2 and all(l[-1] == "yes" for l in rows), r.output
    assert fig.is_file() and fig.stat().st_size > 1000


def test_a_record_names_the_inflation_its_path_holds():
    """``epsilon`` in a record: the planner's own where the query did not escalate, the
    escalated one where it did, null where no search ran."""
    from adp_ti.planner import Planner

    t = scenes.small_scene()
    q = Query("a", (4.0, 4.0, 0.0), (24.0, 20.0, math.pi / 2))
    plain = Planner(t).plan(q.start, q.goal)
    assert plain.ok and not plain.stats["escalations"]
    assert BatchResult.from_plan(q, plain).to_record()["epsilon"] == 3.0
    early = Planner(t, escalate_after=1).plan(q.start, q.goal)
    assert early.ok and early.stats["escalations"] >= 1
    assert BatchResult.from_plan(q, early).to_record()["epsilon"] == early.stats["epsilon_final"] > 3.0
    off = Query("b", (-5.0, 4.0, 0.0), (24.0, 20.0, 0.0))  # off the map: no search
    assert BatchResult.from_plan(off, Planner(t).plan(off.start, off.goal)).to_record()["epsilon"] is None
