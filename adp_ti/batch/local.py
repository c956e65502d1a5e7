"""The ``local`` batch engine: many queries' searches interleaved in one process; and
the one worker entry that every engine runs where it plans.

The worker entry: :func:`start_planner` sets up a process's planner once (the runtime
configured, the planner built and prepared), :func:`plan_chunk` plans a chunk of
``(batch index, Query)`` pairs with it through :func:`run_local` (each query's error
its own failure record), and :func:`portable_error` turns a start-up error into one the
engine's process can receive and raise.  The ``local`` engine, every worker process of
the ``processes`` engine (:mod:`adp_ti.batch.pool`) and every Ray actor
(:mod:`adp_ti.batch.ray_engine`) plan through these three.

Every round asks each active query's :class:`~adp_ti.search.HybridAStar` stepper for
the parents of its next launch, scores all of them with **one** kernel launch, and
hands each query its slice of the scores.  A query's decisions depend only on its own
state, so every result equals what planning the query alone gives (same path, same
cost, same expansions); only time budgets are shared out (each query is charged its
own Python time and its share of the launches, by parents).

One query's set-up (endpoint checks, heuristic) runs when it enters the pool, so the
heuristic work of one query overlaps with the others' searches.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Callable, Optional, Sequence

import numpy as np

from ..errors import AdpError, WorkerDied
from .engines import ENGINES

# testing hook (fault injection): a worker kills itself with SIGKILL right after it has
# sent the result of the query with this id, as a crashing worker would
FAULT_ENV = "ADP_TI_BATCH_FAULT_AFTER"

#: Queries searched side by side on a GPU (one launch scores up to this x
#: nodes_per_launch parents).
DEFAULT_ACTIVE = 32


def default_active() -> int:
    """Queries interleaved by default: ``DEFAULT_ACTIVE`` on a GPU, 1 on the CPU.

    On the CPU interleaving gains nothing consistent (``adp-ti bench batch``,
    docs/benchmarks.md): a query's Python work per node dominates, and the longest
    queries set the number of rounds, so most shared launches stay small."""
    from ..evaluation import runtime

    return 1 if runtime.info()["arch"] in runtime.CPU_ARCH_NAMES else DEFAULT_ACTIVE


def _endpoints(q):
    """(start, goal, max_time_s or None) of a query object or tuple."""
    if hasattr(q, "start") and hasattr(q, "goal"):
        return q.start, q.goal, getattr(q, "max_time_s", None)
    return q[-2], q[-1], None


def run_local(planner, queries: Sequence, on_result: Callable, *, cancel: Optional[Callable[[], bool]] = None,
              max_active: Optional[int] = None) -> None:
    """Plan every query with ``planner`` (an :class:`adp_ti.Planner`).

    ``queries``: a sequence of :class:`adp_ti.batch.Query` (or objects with ``start`` and
    ``goal``, or ``(start, goal)`` / ``(id, start, goal)`` tuples).  ``on_result(index,
    PlanResult)`` is called as each query finishes (in any order).  A query that raises
    gives its own failure record (:func:`adp_ti.batch.records.plan_failure`) and the others go
    on.  A query's own ``max_time_s`` (``Query.max_time_s``, when not None) replaces the
    planner's time budget for it.  ``cancel()``, polled before the first launch and every
    round, ends the batch early: the queries not finished by then are not reported.
    Exceptions raised by ``on_result`` propagate (a worker whose parent has gone stops).
    ``max_active``: queries searched side by side (default :func:`default_active`; with
    1, each query searches with the planner's reusable closed set when it has one, as
    ``plan`` does)."""
    from ..planner import PlanResult
    from .records import plan_failure

    from ..errors import ConfigError
    from ..validation import positive_int

    max_active = default_active() if max_active is None else positive_int(max_active, "max_active")
    if not callable(on_result):
        raise ConfigError(f"on_result must be a callable (index, PlanResult), got {on_result!r}")
    if cancel is not None and not callable(cancel):
        raise ConfigError(f"cancel must be a callable returning True to stop, or None, got {cancel!r}")
    ev = planner.evaluator
    n = len(queries)
    nxt = 0
    active: list = []  # (index, QueryRun)

    def admit():
        nonlocal nxt
        while len(active) < max_active and nxt < n:
            i = nxt
            nxt += 1
            try:
                s, g, budget = _endpoints(queries[i])
                q = planner.begin(s, g, max_time_s=budget, reuse_bins=max_active == 1)
            except Exception as exc:  # noqa: BLE001 - one bad query must not stop the batch
                on_result(i, plan_failure(exc))
                continue
            if isinstance(q, PlanResult):
                on_result(i, q)
            else:
                active.append((i, q))

    def finish(i, q):
        try:
            r = planner.finish(q)
        except Exception as exc:  # noqa: BLE001
            r = plan_failure(exc)
        on_result(i, r)

    with planner.lock:
        if cancel is not None and cancel():
            return
        admit()
        while active:
            if cancel is not None and cancel():
                return
            parts, owners = [], []
            still = []
            for i, q in active:
                try:
                    p = q.search.next_parents()
                except Exception as exc:  # noqa: BLE001
                    on_result(i, plan_failure(exc))
                    continue
                if p is None:
                    finish(i, q)
                    continue
                parts.append(p)
                owners.append(q)
                still.append((i, q))
            active[:] = still
            if parts:
                sizes = [p.shape[0] for p in parts]
                batch = np.concatenate(parts) if len(parts) > 1 else parts[0]
                tk = time.perf_counter()
                out = ev.evaluate_packed(batch)
                dt = (time.perf_counter() - tk) / batch.shape[0]
                a = 0
                for q, m in zip(owners, sizes):
                    q.search.charge_kernel(dt * m)
                    q.search.add_children(out[a:a + m])
                    a += m
            admit()


# ---- the worker entry ------------------------------------------------------------------


def start_planner(terrain, planner_kwargs=None, *, threads: Optional[int] = None,
                  env: Optional[dict] = None):
    """The planner a batch plans with in this process, for its lifetime: ``env`` (the
    caller's ``ADP_TI_*`` / ``TI_*`` variables, for a worker that does not inherit
    them) set first, then Taichi's CPU ``threads`` (before the first kernel; None: left
    as configured), then ``Planner(terrain, **planner_kwargs).prepare()``.  A bad
    argument raises its own typed error; a worker process hands
    :func:`portable_error` of it to its engine."""
    if env:
        os.environ.update(env)
    if threads is not None:
        from ..evaluation import runtime

        runtime.configure(threads=threads)
    from ..planner import Planner

    return Planner(terrain, **(planner_kwargs or {})).prepare()


def plan_chunk(planner, items: Sequence, on_result: Callable, *, cancel: Optional[Callable[[], bool]] = None,
               fault_hook: bool = False) -> None:
    """Plan ``items``, ``(batch index, Query)`` pairs, with ``planner``
    (:func:`run_local`): ``on_result(batch index, result)`` as each query finishes, a
    query that raises getting its own failure record.  ``fault_hook``: a worker
    process's testing hook (:data:`FAULT_ENV` names a query id after whose result the
    process kills itself)."""
    fault = os.environ.get(FAULT_ENV) if fault_hook else None

    def report(k, res):
        on_result(items[k][0], res)
        if fault is not None and items[k][1].id == fault:
            os.kill(os.getpid(), signal.SIGKILL)

    run_local(planner, [q for _, q in items], report, cancel=cancel)


def portable_error(exc):
    """An exception the engine's process can unpickle and raise (AdpErrors keep their type)."""
    if isinstance(exc, AdpError):
        try:
            import pickle

            pickle.loads(pickle.dumps(exc))
            return exc
        except Exception:  # noqa: BLE001
            pass
        return WorkerDied(f"[{exc.code}] {exc}")
    return WorkerDied(f"a batch worker failed to start: {type(exc).__name__}: {exc}")


def caller_can_plan(planner_kwargs) -> bool:
    """Whether this process should plan a ``processes`` batch beside its workers: yes,
    unless its Taichi runtime already runs on another arch than the one the planner
    arguments ask for (its results would not be the workers')."""
    from ..evaluation import runtime

    kw = planner_kwargs or {}
    if kw.get("evaluator", "taichi") != "taichi":
        return True
    info = runtime.info()
    if not info["initialised"]:
        return True
    want = str(kw.get("arch") or os.environ.get("ADP_TI_ARCH") or "cpu").lower()
    cpu = info["arch"] in runtime.CPU_ARCH_NAMES
    return cpu == (want == "cpu")


@ENGINES.register("local")
def _engine(terrain, queries, on_result, *, planner=None, planner_kwargs=None, cancel=None,
            on_started=None, **_unused) -> None:
    """The ``local`` engine of :func:`adp_ti.batch.plan_many`: ``planner`` or a new
    :class:`~adp_ti.Planner` of ``terrain`` built from ``planner_kwargs``
    (:func:`start_planner`)."""
    if planner is None:
        planner = start_planner(terrain, planner_kwargs)
    if on_started is not None:
        on_started()
    plan_chunk(planner, list(enumerate(queries)), on_result, cancel=cancel)
