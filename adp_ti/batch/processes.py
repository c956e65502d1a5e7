"""The ``processes`` engine: this process and worker processes on this machine
(:class:`adp_ti.batch.Pool`).

* This process plans at once, with its own planner, from the same queue of chunks as the
  workers (:meth:`adp_ti.batch.Pool._run_hybrid`); workers are started only where the
  batch can repay their start-up (:class:`Sizer`), join as they become ready, and a
  worker that dies or fails during its start-up costs nothing.  ``caller_plans=False``:
  the workers alone, as below.

* Each worker is a fresh interpreter that runs the package's own entry point
  (:mod:`adp_ti.batch.pool`: it never imports the caller's main module, and it is never
  a fork of a process whose Taichi runtime is running), with its own Taichi runtime
  whose CPU thread count is set before the first kernel (default: the machine's cores
  divided among the workers).
* The terrain is written once, uncompressed, as ``.npy`` files in a temporary folder;
  every worker memory-maps them read-only (the page cache holds one copy), so nothing
  of the terrain is pickled per task.  A :class:`~adp_ti.model.tiled.TiledTerrain` is
  written as its pickle (its source's path and options): every worker opens the same
  source and reads its own tiles (:mod:`adp_ti.batch.shared_terrain`); queries go out
  by region (:func:`~adp_ti.batch.chunks.region_order`).
* Queries go to the workers in small chunks that shrink as the batch drains
  (:func:`~adp_ti.batch.chunks.split_chunks`), one chunk per worker at a time, and each
  worker plans its chunk through the worker entry every engine shares
  (:func:`adp_ti.batch.local.start_planner`, :func:`~adp_ti.batch.local.plan_chunk`),
  sending every result back as soon as it is found.
* A worker that dies (SIGKILL, a segfault, out of memory) yields a ``WORKER_DIED``
  failure for each query of its chunk that had no result yet; a replacement worker is
  started and the batch goes on.
* ``plan_many(engine="processes")`` makes a pool for the call; a
  :class:`~adp_ti.batch.Pool` kept across calls pays the start-up once.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..errors import ConfigError
from ..validation import positive_int
from .engines import ENGINES
from .local import caller_can_plan, start_planner
from .pool import Pool, current_pool
from .shared_terrain import LAYERS, is_tiled

# the engine's parts that live below the pool (which imports none of this module), named
# here too for callers and tests that know them from this engine
from .chunks import default_chunk_size, region_order, split_chunks  # noqa: F401,E402
from .local import FAULT_ENV  # noqa: F401,E402
from .pool import START_FAULT_ENV  # noqa: F401,E402
from .shared_terrain import TILED_FILE, load_shared_terrain, share_terrain  # noqa: F401,E402


# ---- how many workers a batch repays ----------------------------------------------------


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


#: A worker's start-up before this process has seen one: seconds from its start to its
#: ready message (interpreter, imports, Taichi, kernels from the offline cache, the
#: planner); a prior, replaced by the starts this process sees (docs/batch.md).
DEFAULT_STARTUP_S = 2.5
#: What a worker's first query costs beyond a warm process's (first imports of SciPy's
#: graph code, first launches), in seconds of CPU.
FIRST_QUERY_S = 0.3
#: A worker is started only where the model says it shortens the batch by this much.
REPAY_MARGIN = 0.85
#: Stop a started worker that is not ready when the rest of the batch, at this process's
#: pace, would end before its start-up does (it would only take CPU from this process).
STOP_LATE_WORKERS = True
#: With the queue empty, this process plans the last unplanned queries of a worker's
#: chunk too instead of waiting for it (the first result counts: both equal planning
#: the query alone).
PLAN_WORKERS_TAIL = True
#: The caller decides on workers once it has planned this many queries (or two, the
#: second taking :data:`SIZE_AFTER_S` seconds), from its own pace.
SIZE_AFTER_QUERIES = 3
SIZE_AFTER_S = 0.3

#: How the last hybrid batch of this process went (``Pool.last_run``: queries planned
#: here and by the workers, workers started and when, start-up hidden, ...).
last_stats: dict = {}
_seen_startup: list = []  # start-ups of this process's workers (s), the latest last


def note_startup(seconds) -> None:
    """Record a worker's measured start-up for :func:`startup_estimate`."""
    if seconds is not None and math.isfinite(seconds) and seconds > 0:
        _seen_startup.append(float(seconds))
        del _seen_startup[:-8]


def startup_estimate() -> float:
    """Seconds a new worker takes to be of use: the median of this process's last
    workers' start-ups (wall time, so a loaded machine counts), else
    :data:`DEFAULT_STARTUP_S`; plus :data:`FIRST_QUERY_S`."""
    base = float(np.median(_seen_startup)) if _seen_startup else DEFAULT_STARTUP_S
    return base + FIRST_QUERY_S


def spare_cores(cores=None) -> float:
    """The cores this batch may count on: the machine's, less what other processes keep
    busy (the 1-minute load average, less this process itself), at least 1.  A worker
    started on a machine with no spare core takes its CPU from this process."""
    cores = max(1, int(cores or os.cpu_count() or 1))
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # pragma: no cover - no load average here
        return float(cores)
    return float(min(cores, max(1.0, cores - max(0.0, load - 1.0))))


def finish_time(work_s: float, k: int, startup_s: float, cores: float) -> float:
    """The modelled wall time of ``work_s`` seconds of planning (at the caller's pace)
    with the caller and ``k`` new workers on ``cores`` cores: while the workers start,
    the caller plans with its share of the cores (all of one, or cores / (k + 1) when
    the processes outnumber them) and each worker's start-up stretches by as much;
    then min(k + 1, cores) processes plan what is left."""
    if k <= 0:
        return work_s
    share = min(1.0, cores / (k + 1))
    ready = startup_s / share
    left = work_s - ready * share
    if left <= 0:  # the batch is done before a worker is ready: it only slowed the caller
        return work_s / share
    return ready + left / max(1.0, min(k + 1, cores))


def workers_to_start(work_s: float, max_workers: int, startup_s: float, cores: float) -> int:
    """The number of workers (0 .. ``max_workers``) whose start-up the remaining
    ``work_s`` seconds of planning repay: the one that minimises :func:`finish_time`,
    and 0 unless it beats the caller alone by :data:`REPAY_MARGIN`."""
    best, t_best = 0, work_s
    for k in range(1, max_workers + 1):
        t = finish_time(work_s, k, startup_s, cores)
        if t < t_best - 1e-9:
            best, t_best = k, t
    return best if best and t_best < REPAY_MARGIN * work_s else 0


class Sizer:
    """The worker count of a batch whose caller plans too: asked after each of the
    caller's results, it says how many workers should be running by now (never fewer
    than before).  Its pace is the caller's own mean time per query, the first query
    (the caller planner's first-query set-up) left out once there are more; its cores
    are :func:`spare_cores` at each decision (``cores`` fixes them)."""

    def __init__(self, n_queries: int, max_workers: int, cores=None, startup_s=None):
        self.n = int(n_queries)
        self.max = int(max_workers)
        self.cores = float(cores) if cores is not None else None  # None: spare_cores() at each decision
        self.startup_s = startup_estimate() if startup_s is None else float(startup_s)
        self.t0 = None
        self.first = None
        self.done = 0
        self.wanted = 0
        self.decisions: list = []  # (caller's queries done, remaining work s, workers wanted)

    def start(self, now: float) -> None:
        self.t0 = now

    def pace(self, now: float) -> float:
        if self.done >= 2 and self.first is not None:
            return (now - self.first) / (self.done - 1)
        return (now - self.t0) / max(1, self.done)

    def update(self, now: float, remaining: int) -> int:
        """The caller finished one more query at ``now``; ``remaining`` queries are not
        yet handed out.  Returns the workers wanted."""
        self.done += 1
        if self.first is None:
            self.first = now
        if self.wanted >= self.max or remaining <= 0:
            return self.wanted
        # the first query (the caller planner's own first-query set-up) is no pace
        if self.done < 2 or (self.done < SIZE_AFTER_QUERIES and now - self.first < SIZE_AFTER_S):
            return self.wanted
        work = remaining * self.pace(now)
        cores = spare_cores() if self.cores is None else self.cores
        k = workers_to_start(work, self.max, self.startup_s, cores)
        if k > self.wanted:
            self.decisions.append((self.done, round(work, 3), k, round(cores, 2)))
            self.wanted = k
        return self.wanted


_caller_cache: dict = {}  # the last hybrid batch's planner of this process: key -> Planner


def caller_planner(terrain, planner_kwargs):
    """This process's planner for a hybrid batch: the last batch's when it was made for
    the same terrain object and the same arguments (its kernels, soft walls and cost
    maps warm: a second batch on one map pays no planner set-up here), else a new one,
    which replaces it.  :func:`forget_caller_planner` drops it."""
    import pickle

    try:
        key = (id(terrain), _fingerprint(terrain), pickle.dumps(sorted(planner_kwargs.items())))
    except Exception:  # noqa: BLE001 - unpicklable arguments: the Pool's check says so
        key = None
    hit = _caller_cache.get("entry")
    if key is not None and hit is not None and hit[0] == key and hit[1].terrain is terrain:
        return hit[1]
    _caller_cache.pop("entry", None)
    planner = start_planner(terrain, planner_kwargs)  # a bad argument raises here, typed
    if key is not None:
        _caller_cache["entry"] = (key, planner)
    return planner


def _fingerprint(terrain) -> str:
    """A digest of an in-memory terrain's layers and frame (a map changed in place between
    two batches gets a new planner); a tiled terrain: its source's spec and tiling."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    if is_tiled(terrain):
        try:
            h.update(str(terrain.source.spec()).encode())
        except Exception:  # noqa: BLE001 - an in-memory source
            src = terrain.source.terrain
            h.update(_fingerprint(src).encode())
        h.update(repr((terrain.tile, terrain.budget_bytes, terrain.hazards)).encode())
        return h.hexdigest()
    for name in LAYERS:
        arr = getattr(terrain, name, None)
        if arr is not None:
            a = np.ascontiguousarray(arr)
            h.update(repr((name, a.dtype.str, a.shape)).encode())
            h.update(memoryview(a).cast("B"))
    h.update(repr((terrain.resolution_m, tuple(terrain.origin_m), terrain.hazard_array().tolist())).encode())
    return h.hexdigest()


def forget_caller_planner() -> None:
    """Drop the planner :func:`caller_planner` keeps for the next batch."""
    _caller_cache.clear()


def run_processes(terrain, queries, on_result, *, workers=None, threads=None, chunk_size=None,
                  planner_kwargs=None, cancel=None, max_start_failures: int = 3,
                  start_together: bool = False, on_started=None, caller_plans=None) -> None:
    """Plan ``queries`` (a sequence of :class:`~adp_ti.batch.Query`) on worker processes
    and, unless ``caller_plans`` is False, in this process too; ``on_result(index,
    result)`` is called in this process as results arrive (a PlanResult, or a
    PlanFailure for an error or a dead worker).

    * This process plans at once with its own planner (:func:`caller_planner`: the
      previous batch's, for the same terrain and arguments), taking chunks from the
      same queue as the workers.  Workers are started only when the batch can repay
      their start-up (:class:`Sizer`, from this process's own pace; at most
      ``workers``, default the machine's cores), join as they become ready, and this
      process stops taking chunks while the ready workers fill the cores.
    * ``caller_plans=False``, or ``start_together`` (the benchmarks' mode: the first
      chunk held back until every first worker is ready), or a Taichi runtime on
      another arch here: the ``workers`` processes alone, all started at once.

    ``threads``: Taichi CPU threads per worker (default: cores // workers).
    ``on_started()`` is called once planning starts: at once when this process plans,
    else when every first worker is ready.  On a tiled terrain the queries are handed
    out by region (:func:`region_order`).

    Inside :meth:`adp_ti.batch.Pool.plan_many` the pool's warm workers plan; otherwise a
    :class:`~adp_ti.batch.Pool` is made for this call and closed at its end."""
    queries = list(queries)
    pool = current_pool()
    if pool is not None:
        pool.run(queries, on_result, chunk_size=chunk_size, cancel=cancel, start_together=start_together,
                 on_started=on_started, caller_plans=caller_plans, **_rules())
        return
    max_workers = default_workers() if workers is None else positive_int(workers, "workers")
    planner_kwargs = dict(planner_kwargs or {})
    if "cancel" in planner_kwargs:
        raise ConfigError("the processes engine cannot send a cancel callable to its workers; pass "
                          "cancel= to plan_many instead")
    if not queries:
        return
    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // max_workers)
    hybrid = (caller_plans is not False and not start_together and caller_can_plan(planner_kwargs))
    if caller_plans and not hybrid and not start_together:
        raise ConfigError("caller_plans=True, but this process's Taichi runtime runs on another arch than "
                          "the planner arguments ask for; drop caller_plans or the arch")
    if hybrid:
        caller = caller_planner(terrain, planner_kwargs)
        sizer = Sizer(len(queries), max_workers)
        with Pool(terrain, max_workers, threads=threads, max_start_failures=max_start_failures,
                  start=False, **planner_kwargs) as pool:
            try:
                pool.run(queries, on_result, chunk_size=chunk_size, cancel=cancel, on_started=on_started,
                         caller=caller, sizer=sizer, **_rules())
            finally:
                last_stats.clear()
                last_stats.update(pool.last_run)
        return
    max_workers = min(max_workers, len(split_chunks(list(queries), max_workers, chunk_size)))
    with Pool(terrain, max_workers, threads=threads, max_start_failures=max_start_failures,
              **planner_kwargs) as pool:
        pool.run(queries, on_result, chunk_size=chunk_size, cancel=cancel, start_together=start_together,
                 on_started=on_started, caller_plans=False, **_rules())


def _rules() -> dict:
    """This engine's rules for the pool's hybrid loop (:meth:`adp_ti.batch.Pool.run`),
    read at each batch: :data:`STOP_LATE_WORKERS`, :data:`PLAN_WORKERS_TAIL`, and
    :func:`note_startup` for each worker's measured start-up."""
    return {"stop_late": STOP_LATE_WORKERS, "plan_tail": PLAN_WORKERS_TAIL, "on_startup": note_startup}


@ENGINES.register("processes")
def _engine(terrain, queries, on_result, *, workers=None, threads=None, chunk_size=None,
            planner_kwargs=None, cancel=None, start_together=False, on_started=None, caller_plans=None,
            **_unused) -> None:
    """The ``processes`` engine of :func:`adp_ti.batch.plan_many`."""
    run_processes(terrain, queries, on_result, workers=workers, threads=threads, chunk_size=chunk_size,
                  planner_kwargs=planner_kwargs, cancel=cancel, start_together=start_together,
                  on_started=on_started, caller_plans=caller_plans)
