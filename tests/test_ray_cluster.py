"""The ray engine on a two-node Ray cluster started on this machine: a head
(`ray start --head`) and a second node (`ray start --address`), each with one CPU, its own
temporary folder, its own ports and a custom resource naming it.  A batch runs across
both; then the second node is killed (SIGKILL of every process of its `ray start`
session: raylet, agents, log monitor, the actor) after the first result, and the batch
still gives every query exactly one result, equal to planning it alone.

Every cluster process runs in the session of its own `ray start --block` (started with
``start_new_session``), so the node is killed, and the cluster cleaned up, by session
id: nothing else on the machine is touched (`ray stop` would stop every Ray here).
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from adp_ti import scenes  # noqa: E402
from adp_ti.batch import BatchResult, make_queries, plan_many  # noqa: E402
from adp_ti.batch.ray_engine import check_address  # noqa: E402
from adp_ti.errors import WorkerDied  # noqa: E402

OPTS = dict(max_expansions=5000)  # deterministic budgets; ~0.1 s a query here
RAY_BIN = Path(sys.executable).with_name("ray")
if not RAY_BIN.is_file() or not Path("/proc/self/stat").is_file():
    pytest.skip("needs the `ray` command beside this Python and /proc (Linux)", allow_module_level=True)
START_S = 90.0  # the most any wait for the cluster may take
LOG = "adp_ti.batch.ray_engine"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(sid: int) -> list[int]:
    """The live (not zombie) processes of session ``sid``."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            st = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[-1].split()
        except OSError:
            continue
        if int(st[3]) == sid and st[0] != "Z":
            out.append(int(d))
    return out


def _kill_session(sid: int, timeout_s: float = 20.0) -> list[int]:
    """SIGKILL every process of session ``sid`` until none is left; the pids left."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        pids = _session(sid)
        if not pids:
            return []
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        time.sleep(0.1)
    return _session(sid)


class Cluster:
    """A head (``head_cpus`` CPUs) and a second node (one CPU) on this machine."""

    def __init__(self, head_cpus: int = 1):
        self.head_cpus = head_cpus
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.dirs: list[str] = []
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_ADDRESS")}
        self.env["RAY_USAGE_STATS_ENABLED"] = "0"

    def _start(self, name: str, args: list[str], resources: dict, cpus: int = 1) -> None:
        tmp = tempfile.mkdtemp(prefix=f"adp_ray_{name}_", dir="/tmp")  # short: Ray's socket paths
        self.dirs.append(tmp)
        ports = {k: _free_port() for k in ("node-manager-port", "object-manager-port", "metrics-export-port",
                                           "dashboard-agent-listen-port", "dashboard-agent-grpc-port",
                                           "runtime-env-agent-port")}
        cmd = [str(RAY_BIN), "start", "--block", "--node-ip-address=127.0.0.1", f"--num-cpus={cpus}",
               "--resources", json.dumps(resources), f"--temp-dir={tmp}", "--disable-usage-stats",
               *[f"--{k}={v}" for k, v in ports.items()], *args]
        with open(os.path.join(tmp, "ray_start.log"), "w") as out:
            self.procs[name] = subprocess.Popen(cmd, env=self.env, stdin=subprocess.DEVNULL, stdout=out,
                                                stderr=subprocess.STDOUT, start_new_session=True)

    def start(self) -> "Cluster":
        self._start("head", ["--head", f"--port={self.port}", "--include-dashboard=false",
                             f"--dashboard-port={_free_port()}"],
                    {"head_node": 1}, cpus=self.head_cpus)
        self._wait(self._head_answers, "the head to answer")
        self._start("node", [f"--address={self.address}"], {"second_node": 1})
        self._wait(self._node_joined, "the second node to join")
        return self

    def _node_joined(self) -> bool:
        if len(self.alive_nodes()) == 2:
            return True
        time.sleep(0.5)  # each look is a connection: not too often
        return False

    def _head_answers(self) -> bool:
        try:
            check_address(self.address, timeout_s=1.0)
            return True
        except Exception:  # noqa: BLE001 - not up yet
            return False

    def alive_nodes(self) -> list[dict]:
        """The nodes the head lists alive (``ray.nodes()`` through a connection of this
        process, closed again so that the engine makes its own)."""
        assert not ray.is_initialized()
        try:
            ray.init(address=self.address, include_dashboard=False, log_to_driver=False,
                     logging_level="error")
            return [n for n in ray.nodes() if n["Alive"]]
        except Exception:  # noqa: BLE001 - not up yet: the caller's wait has a deadline
            return []
        finally:
            ray.shutdown()

    def _wait(self, ok, what: str) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < START_S:
            for name, p in self.procs.items():
                if p.poll() is not None:
                    log = Path(self.dirs[list(self.procs).index(name)], "ray_start.log").read_text()[-2000:]
                    raise RuntimeError(f"`ray start` of the {name} exited ({p.returncode}):\n{log}")
            if ok():
                return
            time.sleep(0.2)
        raise TimeoutError(f"waited {START_S:.0f} s for {what}")

    def _strays(self) -> list[int]:
        """Live processes whose command line names one of this cluster's folders."""
        out = []
        for d in os.listdir("/proc"):
            if d.isdigit() and int(d) != os.getpid():
                try:
                    cmd = Path(f"/proc/{d}/cmdline").read_bytes().decode(errors="replace")
                    state = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[-1].split()[0]
                except OSError:
                    continue
                if state != "Z" and any(t in cmd for t in self.dirs):
                    out.append(int(d))
        return out

    def sids(self) -> list[int]:
        return [p.pid for p in self.procs.values()]  # each `ray start` leads its own session

    def kill_node(self) -> None:
        """Kill the second node only: every process of its session, at once."""
        assert not _kill_session(self.procs["node"].pid, timeout_s=10.0), "the second node survived SIGKILL"

    def stop(self) -> list[int]:
        """Everything of both nodes killed; the pids that would not die (none)."""
        if ray.is_initialized():
            ray.shutdown()
        left = []
        for sid in self.sids():
            left += _kill_session(sid)
        for pid in self._strays():  # a process of this cluster outside its sessions
            left.append(pid)
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:  # pragma: no cover - killed above
                pass
        for d in self.dirs:
            shutil.rmtree(d, ignore_errors=True)
        return left


TEST_LIMIT_S = 180  # a test still running after this is stopped (its cluster is cleaned up)


@pytest.fixture(autouse=True)
def watchdog(monkeypatch):
    """No hang: SIGALRM raises in the test after TEST_LIMIT_S, so the finalizers run;
    the engine's own wait for an actor to start is cut from 300 s to 60 s."""
    from adp_ti.batch import ray_engine

    def expired(signum, frame):
        raise TimeoutError(f"the test ran past {TEST_LIMIT_S} s")

    monkeypatch.setattr(ray_engine, "START_TIMEOUT_S", 60.0)
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(TEST_LIMIT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture
def cluster(request):
    c = Cluster(**getattr(request, "param", {}))
    try:
        c.start()
        yield c
    finally:
        left = c.stop()
        assert not left, f"Ray processes left after the cluster's clean-up: {left}"


@pytest.fixture(scope="module")
def terrain():
    return scenes.paper_scene("low")


@pytest.fixture(scope="module")
def queries(terrain):
    return make_queries(terrain, 24, seed=5)


@pytest.fixture(scope="module")
def alone(terrain, queries):
    """Each query planned alone by one planner in this process."""
    from adp_ti.planner import Planner

    p = Planner(terrain, **OPTS).prepare()
    return [BatchResult.from_plan(q, p.plan(q.start, q.goal)) for q in queries]


def assert_same(ref, got):
    assert [r.id for r in got] == [r.id for r in ref]  # every query, once, in order
    for a, b in zip(ref, got):
        assert a.status == b.status, (a.id, a.status, b.status, b.error_msg)
        assert a.expansions == b.expansions, a.id
        if a.ok:
            assert math.isclose(a.cost, b.cost, rel_tol=1e-9), a.id
            assert math.isclose(a.length_m, b.length_m, rel_tol=1e-9), a.id


def _node_ids(c: Cluster) -> dict[str, str]:
    """'head' / 'node' -> the node's hex id, from its custom resource."""
    out = {}
    for info in c.alive_nodes():
        res = info["Resources"]
        name = "head" if "head_node" in res else "node" if "second_node" in res else None
        if name:
            out[name] = info["NodeID"]
    return out


def _planned_on(caplog) -> dict[str, int]:
    """Node id -> the queries the actors there returned (the engine's debug log)."""
    out: dict = {}
    for r in caplog.records:
        if r.name == LOG and r.msg.startswith("Ray node %s planned"):
            out[r.args[0]] = out.get(r.args[0], 0) + r.args[1]
    return out


def test_a_batch_across_two_nodes_equals_planning_each_query_alone(cluster, terrain, queries, alone, caplog):
    ids = _node_ids(cluster)
    assert set(ids) == {"head", "node"}
    caplog.set_level(logging.DEBUG, logger=LOG)
    got = plan_many(terrain, queries, engine="ray", address=cluster.address, workers=2, chunk_size=2,
                    progress=False, start_together=True, **OPTS)  # both actors get a first chunk
    assert_same(alone, got)
    planned = _planned_on(caplog)
    assert planned.get(ids["node"], 0) > 0 and planned.get(ids["head"], 0) > 0, planned  # both nodes worked
    assert sum(planned.values()) == len(queries)
    assert not ray.is_initialized()  # the engine's connection is closed, the cluster stays
    assert len(cluster.alive_nodes()) == 2


def _kill_the_node_at_the_first_result(cluster, terrain, queries):
    """A two-actor batch during which the second node is killed at the first result:
    (results, the ids reported in order, the seconds the batch took)."""
    seen = []

    def on_result(r):
        seen.append(r.id)
        if len(seen) == 1:
            cluster.kill_node()

    t0 = time.monotonic()
    # start_together: the first chunks go out once both actors are ready, so the second
    # node holds a chunk when it dies (or is handed one right after, if it answered first)
    got = plan_many(terrain, queries, engine="ray", address=cluster.address, workers=2, chunk_size=2,
                    progress=False, on_result=on_result, start_together=True, **OPTS)
    return got, seen, time.monotonic() - t0


def _lost(caplog):
    return [r for r in caplog.records if r.name == LOG and r.levelno == logging.WARNING]


def test_killing_the_second_node_mid_batch_loses_nothing(cluster, terrain, queries, alone, caplog):
    """The node dies at the first result: the queries its actor held are planned again
    on the head's actor, none is WORKER_DIED, and the head survives.  (The engine before
    this test gave the lost chunk WORKER_DIED records.)"""
    ids = _node_ids(cluster)
    caplog.set_level(logging.DEBUG, logger=LOG)
    got, seen, wall = _kill_the_node_at_the_first_result(cluster, terrain, queries)
    assert sorted(seen) == sorted(q.id for q in queries)  # each query reported exactly once
    assert [r.status for r in got].count("WORKER_DIED") == 0
    assert_same(alone, got)
    lost = _lost(caplog)
    assert lost and all(r.args[0] == ids["node"] for r in lost), [r.getMessage() for r in lost]
    assert sum(r.args[2] for r in lost) > 0  # the node held queries when it died: they were re-planned
    assert not _session(cluster.procs["node"].pid)
    assert cluster.procs["head"].poll() is None and _head_alive(cluster), "the head died with the node"
    assert wall < START_S


@pytest.mark.slow
def test_a_query_lost_with_its_node_past_the_limit_is_worker_died(cluster, terrain, queries, alone, caplog,
                                                                  monkeypatch):
    """With MAX_REPLANS = 0 the lost chunk is not planned again: WORKER_DIED records
    that say why, the other queries as planned alone."""
    from adp_ti.batch import ray_engine

    monkeypatch.setattr(ray_engine, "MAX_REPLANS", 0)
    caplog.set_level(logging.DEBUG, logger=LOG)
    got, seen, _ = _kill_the_node_at_the_first_result(cluster, terrain, queries)
    assert sorted(seen) == sorted(q.id for q in queries)
    died = [r for r in got if r.status == "WORKER_DIED"]
    assert len(died) == 2  # the one chunk (chunk_size=2) the node held
    assert all("lost with its node" in r.error_msg and "MAX_REPLANS" in r.error_msg for r in died)
    assert sum(r.args[2] for r in _lost(caplog)) == 0
    by = {r.id: r for r in got}
    assert_same([a for a in alone if by[a.id].status != "WORKER_DIED"],
                [r for r in got if r.status != "WORKER_DIED"])


def _head_alive(c: Cluster) -> bool:
    return any("head_node" in n["Resources"] for n in c.alive_nodes())


@pytest.mark.parametrize("cluster", [{"head_cpus": 0}], indirect=True)
def test_a_batch_whose_only_node_dies_stops_with_worker_died(cluster, terrain, queries):
    """The head has no CPU, so the one actor runs on the second node; when that node
    dies no actor is left and no node can hold a new one: a WorkerDied naming that,
    at once (not the 300 s start time-out), and the head lives on."""
    def on_result(r):
        if r.id == queries[0].id:
            cluster.kill_node()

    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match="every Ray actor was lost with its node") as info:
        plan_many(terrain, queries, engine="ray", address=cluster.address, workers=1, chunk_size=2,
                  progress=False, on_result=on_result, **OPTS)
    assert time.monotonic() - t0 < START_S
    assert "ray start --address" in str(info.value) and "\n" not in str(info.value)
    assert not ray.is_initialized()
    assert cluster.procs["head"].poll() is None and _head_alive(cluster)
