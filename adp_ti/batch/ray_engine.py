"""The ``ray`` engine: long-lived Ray actors, on this machine or on a cluster.

* ``ray.init()`` starts a local Ray (when none is running in this process), or
  ``ray.init(address=...)`` joins an existing cluster; a Ray this engine started is
  shut down when the batch ends, one that was running is left running.
* The terrain is put in Ray's object store once (``ray.put``); every actor receives the
  reference and reads the arrays from the store (zero-copy on the actor's node).  A
  :class:`~adp_ti.model.tiled.TiledTerrain` travels as its source's path and options:
  every actor opens the same DEM / VRT / tile store / COPC and reads only its tiles, so
  the nodes must reach it at the same path (a shared filesystem, or a GDAL remote path
  such as ``/vsis3/...`` for a COG); queries are handed out by region
  (:func:`~adp_ti.batch.chunks.region_order`).
* Each actor holds one Taichi runtime (its CPU threads set before the first kernel) and
  one :class:`~adp_ti.Planner` for its lifetime; chunks of queries are streamed to the
  idle actors and planned with :func:`adp_ti.batch.local.plan_chunk`.
* An actor that dies on a node that stays up (a crash, SIGKILL, out of memory: the query
  itself may be the cause) yields ``WORKER_DIED`` failures for the queries of its chunk,
  and a replacement actor takes over the rest of the work.
* An actor lost with its node (the node's raylet no longer answers, the head has marked
  the node dead, or the actor became unreachable) costs nothing: its chunk is planned
  again on the surviving actors (at most :data:`MAX_REPLANS` times per query), a
  replacement actor is started where the cluster has room, and the batch goes on with
  the survivors meanwhile.  Only when no actor is left and no live node can hold a new
  one does the batch stop, with :class:`~adp_ti.errors.WorkerDied`.

Ray is an optional extra: ``pip install "adp-ti[ray]"``.  On a cluster every node needs
adp-ti (same version) installed in the Python that Ray's workers run.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections import Counter, deque

from ..errors import ConfigError, DependencyError, WorkerDied
from ..validation import positive_int
from .chunks import region_order, split_chunks
from .engines import ENGINES
from .local import plan_chunk, portable_error, start_planner
from .records import plan_failure, worker_died

START_TIMEOUT_S = 300.0
#: Seconds to reach a cluster's address before ``ray.init`` (which otherwise retries
#: an address where nothing listens for minutes).
CONNECT_TIMEOUT_S = 5.0
#: Seconds ``ray.init(address=...)`` may take to join a cluster.  A peer that answers the
#: connection check and then goes silent makes Ray retry for ever ("Failed to get cluster
#: ID"): ``ray.init`` runs in a daemon thread and the batch stops with a
#: :class:`ConfigError` when it has not returned by then (:func:`_init_within`).
INIT_TIMEOUT_S = 60.0

#: Times a query is planned again after its actor was lost with its node; one lost more
#: often than that gets a ``WORKER_DIED`` record.
MAX_REPLANS = 2
#: Seconds to reach a node's raylet when its actor has failed: no answer means the node
#: is gone (the head notices a dead node only after its health checks fail, ~15 s).
NODE_PROBE_S = 1.0

log = logging.getLogger(__name__)

_ADDRESS_FORMS = ("HOST:PORT (the head's GCS address, `ray start --head` prints it; port 6379 by "
                  "default), ray://HOST:PORT (Ray Client, port 10001) or auto (a cluster started on this "
                  "machine)")


def check_address(address, timeout_s: float = CONNECT_TIMEOUT_S) -> str:
    """``address`` as ``ray.init`` takes it, once its form is valid and something
    listens there (a TCP connection within ``timeout_s``): otherwise a
    :class:`ConfigError` (or :class:`DependencyError` for ``ray://`` without Ray
    Client) naming the cause and the fix, never a hang or Ray's ``ValueError``."""
    import socket

    if not isinstance(address, str) or not address.strip():
        raise ConfigError(f"the Ray address must be {_ADDRESS_FORMS}; got {address!r}")
    a = address.strip()
    if a == "auto":
        return a
    low = a.lower()
    if low.startswith(("http://", "https://")):
        raise ConfigError(f"the Ray address {a!r} is an HTTP address (the dashboard or job API); give "
                          f"{_ADDRESS_FORMS}")
    client = low.startswith("ray://")
    rest = a[len("ray://"):] if client else a
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if (not sep or not host or not port.isdigit() or not 0 < int(port) < 65536
            or any(c.isspace() or c in "/?#@" for c in host) or "://" in rest):
        raise ConfigError(f"the Ray address must be {_ADDRESS_FORMS}; got {a!r}")
    if client:
        try:
            import importlib

            importlib.import_module("grpc")  # what Ray Client needs beyond the minimal Ray
        except ImportError:
            raise DependencyError(f"the Ray address {a!r} needs Ray Client: install it with "
                                  '`pip install "ray[client]"`, or give the head\'s HOST:PORT') from None
    # Ray's head (GCS) and Ray Client servers speak gRPC: HTTP/2, whose server answers a
    # client's connection preface with a SETTINGS frame (RFC 9113, section 3.4)
    reply = b""
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            sock.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00")
            while len(reply) < 9:
                got = sock.recv(9 - len(reply))
                if not got:
                    break
                reply += got
    except OSError as exc:
        if not reply:
            why = "timed out" if isinstance(exc, socket.timeout) else (exc.strerror or type(exc).__name__)
            raise ConfigError(f"cannot reach the Ray cluster at {a} ({why}, within {timeout_s:g} s); start "
                              "one with `ray start --head`, check the address and port, or drop --address "
                              "for a local Ray") from None
    if len(reply) < 9 or reply[3] != 0x04:
        seen = ("an HTTP/1 reply" if reply.startswith(b"HTTP/") else
                "no answer" if not reply else f"{len(reply)} bytes that are not gRPC")
        raise ConfigError(f"{a} is not a Ray cluster's address: it accepts connections but gives {seen} "
                          f"where Ray's gRPC server answers; give {_ADDRESS_FORMS}")
    return a


def import_ray():
    """The ``ray`` module, or a :class:`DependencyError` naming the install command."""
    try:
        import ray
    except ImportError as exc:
        raise DependencyError(f"the ray engine needs Ray, which is not installed ({exc}); install it "
                              'with `pip install "adp-ti[ray]"`, or use --engine processes') from None
    return ray


class _PlannerActor:
    """One Taichi runtime and one Planner for the actor's lifetime (wrapped with
    ``ray.remote`` at run time, so that importing this module never imports Ray)."""

    def __init__(self, terrain, planner_kwargs, threads, env):
        self.error = None
        self.planner = None
        try:
            self.planner = start_planner(terrain, planner_kwargs, threads=threads, env=env)
        except BaseException as exc:  # noqa: BLE001 - reported by ready(), raised by the driver
            self.error = portable_error(exc)

    def ready(self):
        if self.error is not None:
            return self.error
        import ray

        return os.getpid(), ray.get_runtime_context().get_node_id()

    def plan(self, items):
        out = []
        plan_chunk(self.planner, items, lambda index, res: out.append((index, res)), fault_hook=True)
        return out


# ---- the reaper: a local Ray outlives a driver killed with SIGKILL ---------------------------

# Ray's own fate sharing stops the head's processes (GCS, raylet, actors) when the driver
# that started them dies, but its agents (ray::DashboardAgent, ray::RuntimeEnvAgent)
# stay, orphaned.  A tiny watcher process (no imports beyond the standard library)
# records the local Ray's processes and their descendants while the driver runs; when
# the driver's pipe closes without the word "done", it SIGKILLs those still alive.
_REAPER = r"""
import os, select, signal, sys, time
fd, roots = int(sys.argv[1]), [int(p) for p in sys.argv[2].split(",") if p]
def start(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[-1].split()[19]
    except OSError:
        return None
def children():
    out = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    out.setdefault(int(fh.read().rsplit(")", 1)[-1].split()[1]), []).append(int(d))
            except OSError:
                pass
    return out
known = {p: start(p) for p in roots}
def scan():
    kids = children()
    todo = list(known)
    while todo:
        for c in kids.get(todo.pop(), []):
            if c not in known and c != os.getpid():
                known[c] = start(c)
                todo.append(c)
signal.signal(signal.SIGINT, signal.SIG_IGN)
data = b""
while True:
    ready, _, _ = select.select([fd], [], [], 1.0)
    if ready:
        got = os.read(fd, 16)
        if not got:
            break
        data += got
        continue
    scan()
if b"done" not in data:
    time.sleep(2.0)  # Ray's own fate sharing first
    for pid, st in known.items():
        if st is not None and start(pid) == st:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
"""


def _start_reaper(ray):
    """The watcher of the local Ray this driver started (best effort: None where it
    cannot be set up); its pipe's write end is returned."""
    import subprocess
    import sys

    try:
        node = ray._private.worker._global_node
        roots = sorted({int(info.process.pid) for infos in node.all_processes.values() for info in infos
                        if getattr(info, "process", None) is not None})
        r, w = os.pipe()
        try:
            subprocess.Popen([sys.executable, "-S", "-c", _REAPER, str(r), ",".join(map(str, roots))],
                             pass_fds=(r,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
        finally:
            os.close(r)
        return w
    except Exception:  # noqa: BLE001 - Ray's internals differ, no /proc, ...
        return None


def _stop_reaper(w) -> None:
    if w is None:
        return
    try:
        os.write(w, b"done")
    except OSError:
        pass
    finally:
        os.close(w)


def run_ray(terrain, queries, on_result, *, workers=None, address=None, threads=None, chunk_size=None,
            planner_kwargs=None, cancel=None, max_start_failures: int = 3,
            start_together: bool = False, on_started=None) -> None:
    """Plan ``queries`` on ``workers`` Ray actors; ``on_result(index, result)`` is called
    in this process as each chunk's results arrive.  ``on_started`` and
    ``start_together``: as for :func:`adp_ti.batch.processes.run_processes`."""
    ray = import_ray()
    from ray.exceptions import RayActorError, RayTaskError

    try:
        from ray.exceptions import ActorUnavailableError
    except ImportError:  # pragma: no cover - Ray before 2.10
        ActorUnavailableError = ()  # noqa: N806

    planner_kwargs = dict(planner_kwargs or {})
    if "cancel" in planner_kwargs:
        raise ConfigError("the ray engine cannot send a cancel callable to its actors; pass cancel= "
                          "to plan_many instead")
    queries = list(queries)
    if not queries:
        return
    started = False
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=False, logging_level="error")
        if address is not None:
            address = check_address(address)
        try:
            _init_within(ray, address, kw, INIT_TIMEOUT_S) if address else ray.init(**kw)
        except (ConnectionError, ValueError) as exc:
            raise ConfigError(f"cannot connect to the Ray cluster at {address!r}: {_first_line(exc)}; start "
                              "one with `ray start --head`, or drop --address for a local Ray") from None
        started = True
    reaper = _start_reaper(ray) if started and address is None else None
    actors = []
    try:
        total_cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        workers = total_cpus if workers is None else positive_int(workers, "workers")
        if threads is None:
            threads = max(1, total_cpus // workers)
        # by region on a tiled terrain (an actor's tile cache serves its next chunk too)
        items = [(i, queries[i]) for i in region_order(terrain, queries)]
        pending = deque(split_chunks(items, workers, chunk_size))
        workers = min(workers, len(pending))
        env = {k: v for k, v in os.environ.items() if k.startswith(("ADP_TI_", "TI_"))}
        cpus = min(threads, total_cpus)
        actor_cls = ray.remote(num_cpus=cpus, max_restarts=0, max_task_retries=0)(_PlannerActor)
        # once; every actor reads it from the object store.  A TiledTerrain pickles as its
        # source's path and options (no cells, no cache): each actor opens the same file
        # or store itself, so every node must see it at that path (docs/batch.md)
        terrain_ref = ray.put(terrain)

        starting: dict = {}  # ready() ref -> actor
        node_of: dict = {}  # ready actor -> its node's id
        lost_nodes: set = set()
        replans: Counter = Counter()  # query index -> times planned again after a lost node
        t_started = time.monotonic()  # since when the batch waits for an actor to start

        def new_actor():
            a = actor_cls.remote(terrain_ref, planner_kwargs, threads, env)
            actors.append(a)
            starting[a.ready.remote()] = a

        def replace():
            """A new actor for one that is gone, while there is work and room for it."""
            if pending and len(starting) + len(idle) + len(inflight) < workers:
                new_actor()

        for _ in range(workers):
            new_actor()
        idle: list = []
        inflight: dict = {}  # plan() ref -> (actor, chunk)
        start_failures = 0
        hold, announced = start_together, False
        while pending or inflight:
            if cancel is not None and cancel():
                return
            if not starting and not inflight and not idle:
                raise WorkerDied(f"no Ray actor is left to plan the remaining {_left(pending)} queries "
                                 f"(actors died at start-up {start_failures} times); check the nodes' logs "
                                 "and re-run")
            refs = list(starting) + list(inflight)
            if refs:
                done = ray.wait(refs, num_returns=1, timeout=1.0)[0]
            else:  # idle actors held back by start_together
                done = []
                time.sleep(0.05)
            for ref in done:
                if ref in starting:
                    a = starting.pop(ref)
                    try:
                        v = ray.get(ref)
                    except RayActorError as exc:
                        _kill(ray, a)
                        start_failures += 1
                        if start_failures <= max_start_failures:
                            replace()
                        elif not idle and not inflight:
                            raise WorkerDied(f"Ray actors keep dying at start-up ({start_failures} times): "
                                             f"{_first_line(exc)}") from None
                        continue  # beyond the limit: the batch goes on with the actors it has
                    if isinstance(v, BaseException):
                        raise v
                    node_of[a] = v[1]
                    log.debug("Ray actor (pid %s) ready on node %s", v[0], v[1])
                    idle.append(a)
                    continue
                a, chunk = inflight.pop(ref)
                try:
                    out = ray.get(ref)
                except RayActorError as exc:
                    node = node_of.get(a)
                    _kill(ray, a)
                    if not (isinstance(exc, ActorUnavailableError) or _node_lost(ray, node, exc)):
                        detail = f"Ray actor died: {_first_line(exc)}"
                        for i, _ in chunk:
                            on_result(i, worker_died(detail))
                        replace()
                        continue
                    # lost with its node (or unreachable): not the queries' doing, plan them again
                    if node is not None:
                        lost_nodes.add(node)
                    gone = [b for b in idle if node_of.get(b) in lost_nodes]
                    for b in gone:  # idle on the lost node: dropped before they are handed work
                        idle.remove(b)
                        _kill(ray, b)
                    again = [it for it in chunk if replans[it[0]] < MAX_REPLANS]
                    for i, _ in chunk:
                        if replans[i] >= MAX_REPLANS:
                            on_result(i, worker_died(f"Ray actor lost with its node, after {MAX_REPLANS} "
                                                     f"re-plans (ray_engine.MAX_REPLANS): {_first_line(exc)}"))
                        replans[i] += 1
                    if again:
                        pending.appendleft(again)
                    log.warning("Ray node %s lost (%s): its %d queries are planned again on the other "
                                "actors", node, _first_line(exc), len(again))
                    if not idle and not inflight:
                        _check_room(ray, cpus, lost_nodes, pending)
                        t_started = time.monotonic()
                    for _ in range(1 + len(gone)):
                        replace()
                    continue
                except RayTaskError as exc:  # pragma: no cover - run_local reports per query
                    for i, _ in chunk:
                        on_result(i, plan_failure(exc))
                    idle.append(a)
                    continue
                log.debug("Ray node %s planned %d queries", node_of.get(a), len(out))
                for i, res in out:
                    on_result(i, res)
                idle.append(a)
            if not announced and (not starting or (idle and time.monotonic() - t_started > START_TIMEOUT_S)):
                announced, hold = True, False
                if on_started is not None:
                    on_started()
            while idle and pending and not hold:
                a = idle.pop()
                chunk = pending.popleft()
                inflight[a.plan.remote(chunk)] = (a, chunk)
            if starting and not idle and not inflight and time.monotonic() - t_started > START_TIMEOUT_S:
                res = ray.cluster_resources()
                raise WorkerDied(f"no Ray actor started within {START_TIMEOUT_S:.0f} s (each asks for "
                                 f"{cpus} CPU(s); the cluster has {res.get('CPU', 0):g}); "
                                 "lower --workers or the threads per worker")
    finally:
        for a in actors:
            _kill(ray, a)
        if started:
            ray.shutdown()
        _stop_reaper(reaper)


def _init_within(ray, address, kw, timeout_s: float) -> None:
    """``ray.init(address=address, **kw)`` with a deadline that holds whatever the peer
    does: Ray's connect runs in a daemon thread (one that never returns does not keep
    the process alive), and a :class:`ConfigError` is raised when it has not returned
    in ``timeout_s``; its own errors are raised here."""
    import threading

    box: dict = {}

    def connect():
        try:
            ray.init(address=address, **kw)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller
            box["exc"] = exc

    th = threading.Thread(target=connect, name="adp_ti-ray-init", daemon=True)
    th.start()
    th.join(timeout_s)
    if th.is_alive():
        raise ConfigError(
            f"cannot connect to the Ray cluster at {address!r}: it accepts the connection but Ray "
            f"could not join it within {timeout_s:g} s; check that the address is the head's GCS "
            "port (`ray status` on the head prints it) and that the head is healthy, or drop "
            "--address for a local Ray")
    if "exc" in box:
        raise box["exc"]


def _left(pending) -> int:
    return sum(len(c) for c in pending)


def _node_lost(ray, node, exc) -> bool:
    """Whether an actor on ``node`` that failed with ``exc`` went with its node: the node
    was pre-empted, the head no longer lists it alive, or its raylet does not answer
    within :data:`NODE_PROBE_S` (the head notices a dead node only after its health
    checks fail, some 15 s later)."""
    if getattr(exc, "preempted", False):
        return True
    if node is None:
        return False
    try:
        info = next((n for n in ray.nodes() if n.get("NodeID") == node), None)
    except Exception:  # noqa: BLE001 - the head is unreachable: the error says it, not this
        return False
    if info is None or not info.get("Alive", False):
        return True
    try:
        with socket.create_connection((info["NodeManagerAddress"], int(info["NodeManagerPort"])),
                                      timeout=NODE_PROBE_S):
            return False
    except (KeyError, TypeError, ValueError):
        return False
    except OSError:
        return True


def _check_room(ray, cpus, lost_nodes, pending) -> None:
    """With every actor lost: a :class:`WorkerDied` unless a live node can hold a new one."""
    try:
        nodes = ray.nodes()
    except Exception:  # noqa: BLE001 - let the start time-out decide
        return
    room = [n for n in nodes if n.get("Alive") and n.get("NodeID") not in lost_nodes
            and n.get("Resources", {}).get("CPU", 0) >= cpus]
    if not room:
        raise WorkerDied(f"every Ray actor was lost with its node ({len(lost_nodes)} node(s) gone) and no "
                         f"node left in the cluster has the {cpus} CPU(s) an actor asks for: "
                         f"{_left(pending)} queries are not planned; start a node (`ray start "
                         "--address HEAD:PORT`) and re-run (a result file given to --out resumes)")


def _kill(ray, actor):
    try:
        ray.kill(actor)
    except Exception:  # noqa: BLE001 - already dead
        pass


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


@ENGINES.register("ray")
def _engine(terrain, queries, on_result, *, workers=None, address=None, threads=None, chunk_size=None,
            planner_kwargs=None, cancel=None, start_together=False, on_started=None, **_unused) -> None:
    """The ``ray`` engine of :func:`adp_ti.batch.plan_many`."""
    run_ray(terrain, queries, on_result, workers=workers, address=address, threads=threads,
            chunk_size=chunk_size, planner_kwargs=planner_kwargs, cancel=cancel,
            start_together=start_together, on_started=on_started)
