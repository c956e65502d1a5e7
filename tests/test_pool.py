"""The reusable process pool (adp_ti.batch.Pool): reuse, no __main__ guard, a parent
killed mid-batch, stale shared-terrain folders."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from adp_ti import scenes
from adp_ti.batch import BatchResult, Pool, Query, make_queries, plan_many
from adp_ti.batch.pool import OWNER_FILE, TEMP_PREFIX, clean_stale_folders
from adp_ti.errors import ConfigError

OPTS = dict(max_expansions=4000)
ENV = dict(os.environ, ADP_TI_ARCH="cpu")


@pytest.fixture(scope="module")
def terrain():
    return scenes.small_scene("low", 1)


@pytest.fixture(scope="module")
def queries(terrain):
    return make_queries(terrain, 6, seed=5) + [Query("outside", (-5.0, 3.0, 0.0), (3.0, 3.0, 0.0))]


@pytest.fixture(scope="module")
def sequential(terrain, queries):
    from adp_ti.planner import Planner

    p = Planner(terrain, **OPTS).prepare()
    return [BatchResult.from_plan(q, p.plan(q.start, q.goal)) for q in queries]


def same(ref, got):
    assert [r.id for r in got] == [r.id for r in ref]
    for a, b in zip(ref, got):
        assert a.status == b.status, (a.id, a.status, b.status, b.error_msg)
        if a.ok:
            assert math.isclose(a.cost, b.cost, rel_tol=1e-9) and np.array_equal(a.poses, b.poses), a.id


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] != "Z"
    except OSError:
        return False


def _wait_gone(pids, folder, timeout=15.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if not any(_alive(p) for p in pids) and not Path(folder).exists():
            return True
        time.sleep(0.05)
    return False


def test_a_pool_keeps_its_workers_across_calls(terrain, queries, sequential):
    with Pool(terrain, workers=2, **OPTS) as pool:
        folder = pool.folder
        assert folder.is_dir() and (folder / OWNER_FILE).is_file()
        pids = sorted(pool.wait_ready().pids())
        assert len(pids) == 2
        same(sequential, pool.plan_many(queries, progress=False, chunk_size=2))
        started = []
        got = pool.plan_many(queries[::-1], progress=False, on_started=lambda: started.append(1))
        same(sequential[::-1], got)
        assert started == [1]
        assert sorted(pool.pids()) == pids  # the same processes planned both calls
        # a cancelled call leaves the pool usable; the stale results are dropped
        part = pool.plan_many(queries, progress=False, cancel=lambda: True)
        assert [r.status for r in part] == ["CANCELLED"] * len(queries)
        same(sequential, pool.plan_many(queries, progress=False))
    assert pool.closed and not folder.exists()
    assert not any(_alive(p) for p in pids)
    with pytest.raises(ConfigError, match="closed"):
        pool.plan_many(queries)


def test_a_pool_replaces_a_dead_worker(terrain, queries, sequential):
    with Pool(terrain, workers=1, **OPTS) as pool:
        (pid,) = pool.wait_ready().pids()
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        got = pool.plan_many(queries, progress=False)
        assert all(r.status != "WORKER_DIED" for r in got)  # it held no query
        same(sequential, got)
        assert pool.pids() and pool.pids() != [pid]


def test_workers_take_the_parents_soft_walls(terrain, queries, sequential):
    """This process runs Taichi on the CPU (the ``sequential`` planner), so a pool makes
    the small map's soft walls once, here, and its workers adopt them instead of
    loading the soft-wall kernel; the results stay the loop's."""
    from adp_ti.batch.pool import _soft_walls_for_workers
    from adp_ti.planner import Planner

    with Pool(terrain, workers=1, **OPTS) as pool:
        (info,) = pool.wait_ready().startup()
        assert info["soft_walls_from_parent"] is True
        assert info["startup_s"] > 0 and info["cpu_s"] > 0
        same(sequential, pool.plan_many(queries, progress=False))
        # the shared terrain's soft walls, in the shared folder, are the terrain's own
        name = _soft_walls_for_workers(pool.folder, OPTS)
        shipped = np.load(pool.folder / name)
        assert shipped.dtype == bool and shipped.any()
        assert np.array_equal(shipped, Planner(terrain, **OPTS).soft_walls())
        # not from another thread (beside its kernels, perhaps)
        import threading

        got = []
        th = threading.Thread(target=lambda: got.append(_soft_walls_for_workers(pool.folder, OPTS)))
        th.start()
        th.join()
        assert got == [None]
    # no soft walls (terrain_walls=False), another arch or evaluator: the workers' own
    with Pool(terrain, workers=1, terrain_walls=False, **OPTS) as pool:
        (info,) = pool.wait_ready().startup()
        assert info["soft_walls_from_parent"] is False
        assert _soft_walls_for_workers(pool.folder, dict(OPTS, terrain_walls=False)) is None
    assert _soft_walls_for_workers(pool.folder, dict(OPTS, arch="gpu")) is None
    assert _soft_walls_for_workers(pool.folder, dict(OPTS, evaluator="numpy")) is None


def test_a_builder_adopts_soft_walls(terrain, sequential):
    from adp_ti.planner import Planner

    ref = Planner(terrain, **OPTS).soft_walls()
    p = Planner(terrain, **OPTS)
    fake = ~ref  # any (H, W) bool array is taken as it is
    assert p.heuristics.adopt_soft_walls(fake) is True
    assert np.array_equal(p.soft_walls(), fake) and p.heuristics.soft_cells_evaluated == 0
    with pytest.raises(ConfigError, match="bool array"):
        p.heuristics.adopt_soft_walls(ref[:-1])
    with pytest.raises(ConfigError, match="bool array"):
        p.heuristics.adopt_soft_walls(ref.astype(np.uint8))
    assert Planner(terrain, terrain_walls=False, **OPTS).heuristics.adopt_soft_walls(ref) is False


def test_pool_arguments_are_checked(terrain):
    with pytest.raises(ConfigError, match="workers must be an integer"):
        Pool(terrain, workers=0)
    with pytest.raises(ConfigError, match="picklable"):
        Pool(terrain, workers=1, weights=lambda: None)
    with pytest.raises(ConfigError, match="cancel"):
        Pool(terrain, workers=1, cancel=lambda: False)
    with pytest.raises(ConfigError, match="unknown planner option"):
        with Pool(terrain, workers=1, no_such_option=1) as pool:
            pool.plan_many([((3.0, 3.0, 0.0), (3.0, 3.0, 0.0))], progress=False)


UNGUARDED = """
print("MAIN RAN", flush=True)
from adp_ti import scenes
from adp_ti.batch import Pool, plan_many
t = scenes.small_scene("low", 1)
pairs = [((3.0, 3.0, 0.0), (3.0, 3.0, 0.0)), ((3.0, 3.0, 0.0), (20.0, 3.0, 0.0))]
r = plan_many(t, pairs, engine="processes", workers=2, progress=False, max_expansions=4000, caller_plans=False)
with Pool(t, workers=1, max_expansions=4000, caller_plans=False) as pool:
    r2 = pool.plan_many(pairs, progress=False)
    from adp_ti.evaluation import runtime
    print("PARENT TAICHI", runtime.info()["initialised"], pool.wait_ready().startup()[0]["soft_walls_from_parent"],
          flush=True)
print("STATUS", [x.status for x in r], [x.status for x in r2], flush=True)
r3 = plan_many(t, pairs, engine="processes", workers=2, progress=False, max_expansions=4000)  # this process plans too
print("HYBRID", [x.status for x in r3], flush=True)
"""


def test_a_script_without_a_main_guard_runs(tmp_path):
    """Workers never import the caller's main module: no guard, no tracebacks."""
    script = tmp_path / "unguarded.py"
    script.write_text(UNGUARDED)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, env=ENV,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.stdout.count("MAIN RAN") == 1, r.stdout
    assert "STATUS ['SUCCESS', 'SUCCESS'] ['SUCCESS', 'SUCCESS']" in r.stdout, r.stdout
    # with caller_plans=False a parent that never ran Taichi is not made to (its workers
    # make their own soft walls); by default it plans too, also without a main guard
    assert "PARENT TAICHI False False" in r.stdout, r.stdout
    assert "HYBRID ['SUCCESS', 'SUCCESS']" in r.stdout, r.stdout


LONG_BATCH = """
import json, sys
from adp_ti import scenes
from adp_ti.batch import Pool, make_queries
t = scenes.paper_scene("low")
qs = make_queries(t, 200, seed=1)
pool = Pool(t, workers=2, max_expansions=200000)
pool.wait_ready()
print("READY " + json.dumps({"folder": str(pool.folder), "pids": pool.pids()}), flush=True)
pool.plan_many(qs, progress=False, on_result=lambda r: print("R", r.id, flush=True))
print("FINISHED", flush=True)
"""


def _start_long_batch(tmp_path):
    script = tmp_path / "long.py"
    script.write_text(LONG_BATCH)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=ENV, cwd=tmp_path)
    info = None
    n = 0
    for line in proc.stdout:
        if line.startswith("READY "):
            info = json.loads(line[6:])
        elif line.startswith("R ") and info is not None:
            n += 1
            if n >= 3:
                break
    assert info is not None and n >= 3, proc.stderr.read()[-3000:]
    assert proc.poll() is None, "the batch finished before it could be stopped"
    return proc, info


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "double-ctrl-c"])
def test_a_parent_killed_mid_batch_leaves_nothing_behind(tmp_path, how):
    """Its workers exit without a BrokenPipeError traceback and the shared terrain
    folder is removed: by the parent (SIGTERM handler, Ctrl-C) or by the workers
    (SIGKILL: they find the pipe closed or a new parent)."""
    proc, info = _start_long_batch(tmp_path)
    if how == "double-ctrl-c":
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
    else:
        proc.send_signal(getattr(signal, how))
    proc.wait(60)
    err = proc.stderr.read()
    if how == "SIGTERM":
        assert proc.returncode == -signal.SIGTERM, err[-3000:]
    assert _wait_gone(info["pids"], info["folder"]), (how, [p for p in info["pids"] if _alive(p)],
                                                      Path(info["folder"]).exists())
    assert "BrokenPipeError" not in err and "EOFError" not in err, err[-3000:]
    if how != "double-ctrl-c":  # Ctrl-C prints the parent's own KeyboardInterrupt
        assert "Traceback" not in err, err[-3000:]


def test_stale_folders_of_dead_owners_are_removed(tmp_path, terrain, monkeypatch):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"{TEMP_PREFIX}{dead.pid}_x"
    live = tmp_path / f"{TEMP_PREFIX}{os.getpid()}_y"
    foreign = tmp_path / f"{TEMP_PREFIX}no_owner"
    for d in (stale, live, foreign):
        d.mkdir()
        (d / "elevation.npy").write_bytes(b"x")
    (stale / OWNER_FILE).write_text(json.dumps({"pid": dead.pid, "start": "1"}))
    (live / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "start": None}))
    reused = tmp_path / f"{TEMP_PREFIX}reused"  # a live pid, but another process's start time
    reused.mkdir()
    (reused / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "start": "-1"}))
    assert sorted(clean_stale_folders(tmp_path)) == sorted([stale, reused])
    assert live.is_dir() and foreign.is_dir() and not stale.exists() and not reused.exists()
    # a new pool cleans them too (in the temporary directory it uses)
    stale.mkdir()
    (stale / OWNER_FILE).write_text(json.dumps({"pid": dead.pid, "start": "1"}))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with Pool(terrain, workers=1, **OPTS) as pool:
        assert pool.folder.parent == tmp_path
        assert not stale.exists()
    assert live.is_dir()


# ---- the ray engine's address and a killed Ray driver ------------------------------------


@pytest.mark.parametrize("address, match", [
    ("127.0.0.1:1", "cannot reach the Ray cluster at 127.0.0.1:1"),  # nothing listens: used to hang
    ("http://127.0.0.1:8265", "is an HTTP address"),
    ("garbage address", "the Ray address must be HOST:PORT"),
    ("host-without-port", "the Ray address must be HOST:PORT"),
    ("127.0.0.1:99999", "the Ray address must be HOST:PORT"),
    ("ray://127.0.0.1:1", "Ray Client|cannot reach"),
])
def test_ray_addresses_are_checked_before_ray_init(terrain, address, match):
    ray = pytest.importorskip("ray")
    from adp_ti.errors import AdpError

    assert not ray.is_initialized()
    t0 = time.monotonic()
    with pytest.raises(AdpError, match=match) as info:
        plan_many(terrain, [((3.0, 3.0, 0.0), (3.0, 3.0, 0.0))], engine="ray", address=address,
                  progress=False)
    assert "\n" not in str(info.value)
    assert time.monotonic() - t0 < 30  # a time-out, not a hang
    assert not ray.is_initialized()


def test_ray_address_that_is_not_a_ray_server(terrain):
    """A port that accepts connections but does not speak gRPC (here: an HTTP server)."""
    import http.server
    import threading

    pytest.importorskip("ray")
    server = http.server.HTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        with pytest.raises(ConfigError, match="not a Ray cluster's address"):
            plan_many(terrain, [((3.0, 3.0, 0.0), (3.0, 3.0, 0.0))], engine="ray",
                      address=f"127.0.0.1:{server.server_port}", progress=False)
    finally:
        server.shutdown()


RAY_BATCH = """
import os
from adp_ti import scenes
from adp_ti.batch import make_queries, plan_many
t = scenes.paper_scene("low")
qs = make_queries(t, 100, seed=1)
plan_many(t, qs, engine="ray", workers=2, progress=False, max_expansions=200000,
          on_result=lambda r: print("R", r.id, flush=True))
"""


def _ray_processes(exclude=()):
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) in exclude:
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[-1].split()[0]
        except OSError:
            continue
        if state != "Z" and ("ray::" in cmd or "raylet" in cmd or "gcs_server" in cmd
                             or "ray/dashboard" in cmd or "log_monitor" in cmd):
            out.append((int(d), cmd[:120]))
    return out


@pytest.mark.slow
def test_a_sigkilled_ray_batch_leaves_no_ray_process(tmp_path):
    """The local Ray the driver started goes with it (Ray's fate sharing, and the
    engine's watcher for the agents that Ray leaves behind)."""
    pytest.importorskip("ray")
    before = {pid for pid, _ in _ray_processes()}
    script = tmp_path / "ray_batch.py"
    script.write_text(RAY_BATCH)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, env=ENV, cwd=tmp_path)
    n = 0
    for line in proc.stdout:
        n += line.startswith("R ")
        if n >= 3:
            break
    assert n >= 3 and proc.poll() is None
    assert [p for p in _ray_processes(before)], "no Ray process seen while the batch ran"
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30 and _ray_processes(before):
        time.sleep(0.2)
    assert not _ray_processes(before)
