"""The ``ray`` engine: long-lived Ray actors, on this machine or on a cluster.

* ``ray.init()`` starts a local Ray (when none is running in this process), or
  ``ray.init(address=...)`` joins an existing cluster; a Ray this engine started is
  shut down when the batch ends, one that was running is left running.
* The terrain is put in Ray's object store once (``ray.put``); every actor receives the
  reference and reads the arrays from the store (zero-copy on the actor's node).
* Each actor holds one Taichi runtime (its CPU threads set before the first kernel) and
  one :class:`~adp_ti.Planner` for its lifetime; chunks of queries are streamed to the
  idle actors and planned with :func:`adp_ti.batch.local.run_local`.
* An actor that dies yields ``WORKER_DIED`` failures for the queries of its chunk, and a
  replacement actor takes over the rest of the work.

Ray is an optional extra: ``pip install "adp-ti[ray]"``.  On a cluster every node needs
adp-ti (same version) installed in the Python that Ray's workers run.
"""

from __future__ import annotations

import os
import signal
import time
from collections import deque

from ..errors import ConfigError, DependencyError, WorkerDied
from ..validation import positive_int
from .processes import FAULT_ENV, _portable, split_chunks
from .records import plan_failure, worker_died

START_TIMEOUT_S = 300.0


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
        os.environ.update(env)
        self.error = None
        self.planner = None
        try:
            from .. import runtime
            from ..planner import Planner

            runtime.configure(threads=threads)
            self.planner = Planner(terrain, **planner_kwargs).prepare()
        except BaseException as exc:  # noqa: BLE001 - reported by ready(), raised by the driver
            self.error = _portable(exc)

    def ready(self):
        return self.error if self.error is not None else os.getpid()

    def plan(self, items):
        from .local import run_local

        fault = os.environ.get(FAULT_ENV)
        out = []

        def on_result(i, res):
            out.append((items[i][0], res))
            if fault is not None and items[i][1].id == fault:
                os.kill(os.getpid(), signal.SIGKILL)

        run_local(self.planner, [q for _, q in items], on_result)
        return out


def run_ray(terrain, queries, on_result, *, workers=None, address=None, threads=None, chunk_size=None,
            planner_kwargs=None, cancel=None, max_start_failures: int = 3,
            start_together: bool = False, on_started=None) -> None:
    """Plan ``queries`` on ``workers`` Ray actors; ``on_result(index, result)`` is called
    in this process as each chunk's results arrive.  ``on_started`` and
    ``start_together``: as for :func:`adp_ti.batch.processes.run_processes`."""
    ray = import_ray()
    from ray.exceptions import RayActorError, RayTaskError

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
        try:
            ray.init(address=address, **kw) if address else ray.init(**kw)
        except ConnectionError as exc:
            raise ConfigError(f"cannot connect to the Ray cluster at {address!r}: {exc}; start one "
                              "with `ray start --head`, or drop --address for a local Ray") from None
        started = True
    actors = []
    try:
        total_cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        workers = total_cpus if workers is None else positive_int(workers, "workers")
        if threads is None:
            threads = max(1, total_cpus // workers)
        items = list(enumerate(queries))
        pending = deque(split_chunks(items, workers, chunk_size))
        workers = min(workers, len(pending))
        env = {k: v for k, v in os.environ.items() if k.startswith(("ADP_TI_", "TI_"))}
        actor_cls = ray.remote(num_cpus=min(threads, total_cpus), max_restarts=0,
                               max_task_retries=0)(_PlannerActor)
        terrain_ref = ray.put(terrain)  # once; every actor reads it from the object store

        starting: dict = {}  # ready() ref -> actor
        t_started = time.monotonic()

        def new_actor():
            a = actor_cls.remote(terrain_ref, planner_kwargs, threads, env)
            actors.append(a)
            starting[a.ready.remote()] = a

        for _ in range(workers):
            new_actor()
        idle: list = []
        inflight: dict = {}  # plan() ref -> (actor, chunk)
        start_failures = 0
        hold, announced = start_together, False
        while pending or inflight:
            if cancel is not None and cancel():
                return
            if not starting and not inflight and not idle:  # pragma: no cover - guarded below
                raise WorkerDied("no Ray actor is left to plan the remaining queries")
            done, _ = ray.wait(list(starting) + list(inflight), num_returns=1, timeout=1.0)
            for ref in done:
                if ref in starting:
                    a = starting.pop(ref)
                    try:
                        v = ray.get(ref)
                    except RayActorError as exc:
                        start_failures += 1
                        if start_failures > max_start_failures:
                            raise WorkerDied(f"Ray actors keep dying at start-up ({start_failures} times): "
                                             f"{_first_line(exc)}") from None
                        new_actor()
                        continue
                    if isinstance(v, BaseException):
                        raise v
                    idle.append(a)
                    continue
                a, chunk = inflight.pop(ref)
                try:
                    out = ray.get(ref)
                except RayActorError as exc:
                    detail = f"Ray actor died: {_first_line(exc)}"
                    for i, _ in chunk:
                        on_result(i, worker_died(detail))
                    _kill(ray, a)
                    if pending:
                        new_actor()
                    continue
                except RayTaskError as exc:  # pragma: no cover - run_local reports per query
                    for i, _ in chunk:
                        on_result(i, plan_failure(exc))
                    idle.append(a)
                    continue
                for i, res in out:
                    on_result(i, res)
                idle.append(a)
            if not announced and not starting:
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
                                 f"{min(threads, total_cpus)} CPU(s); the cluster has {res.get('CPU', 0):g}); "
                                 "lower --workers or the threads per worker")
    finally:
        for a in actors:
            _kill(ray, a)
        if started:
            ray.shutdown()


def _kill(ray, actor):
    try:
        ray.kill(actor)
    except Exception:  # noqa: BLE001 - already dead
        pass


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
