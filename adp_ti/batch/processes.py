"""The ``processes`` engine: a pool of spawn-started worker processes on this machine.

* Workers are started with ``multiprocessing.get_context("spawn")`` (a fresh
  interpreter; never a fork of a process whose Taichi runtime is running), each with
  its own Taichi runtime whose CPU thread count is set before the first kernel
  (default: the machine's cores divided among the workers).
* The terrain is written once, uncompressed, as ``.npy`` files in a temporary folder;
  every worker memory-maps them read-only (the page cache holds one copy), so nothing
  of the terrain is pickled per task.
* Queries go to the workers in small chunks that shrink as the batch drains
  (:func:`split_chunks`), one chunk per worker at a time, and each
  worker plans its chunk with :func:`adp_ti.batch.local.run_local`, sending every
  result back as soon as it is found.
* A worker that dies (SIGKILL, a segfault, out of memory) yields a ``WORKER_DIED``
  failure for each query of its chunk that had no result yet; a replacement worker is
  started and the batch goes on.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import tempfile
from collections import deque
from multiprocessing.connection import wait
from pathlib import Path

import numpy as np

from ..errors import AdpError, ConfigError, WorkerDied
from ..validation import positive_int
from .records import INTERNAL_ERROR, PlanFailure, worker_died

LAYERS = ("elevation", "obstacles", "uncertainty", "valid", "variance", "count")

# testing hook (fault injection): a worker kills itself with SIGKILL right after it has
# sent the result of the query with this id, as a crashing worker would
FAULT_ENV = "ADP_TI_BATCH_FAULT_AFTER"


# ---- the shared terrain ----------------------------------------------------------------


def share_terrain(terrain, folder) -> Path:
    """Write ``terrain`` as memory-mappable ``.npy`` layers + ``meta.json`` in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in LAYERS:
        arr = getattr(terrain, name)
        if arr is not None:
            np.save(folder / f"{name}.npy", np.ascontiguousarray(arr), allow_pickle=False)
    meta = {
        "resolution_m": terrain.resolution_m,
        "origin_m": list(terrain.origin_m),
        "hazards": terrain.hazard_array().tolist(),
        "name": terrain.name,
        "metadata": terrain.metadata,
    }
    (folder / "meta.json").write_text(json.dumps(meta, default=str))
    return folder


def load_shared_terrain(folder):
    """The terrain written by :func:`share_terrain`, its layers memory-mapped read-only."""
    from ..terrain import Hazard, Terrain

    folder = Path(folder)
    meta = json.loads((folder / "meta.json").read_text())
    layers = {name: np.load(folder / f"{name}.npy", mmap_mode="r", allow_pickle=False)
              for name in LAYERS if (folder / f"{name}.npy").exists()}
    hz = np.asarray(meta["hazards"], dtype=float).reshape(-1, 6)
    return Terrain(resolution_m=meta["resolution_m"], origin_m=tuple(meta["origin_m"]),
                   hazards=tuple(Hazard(*row) for row in hz), name=meta["name"],
                   metadata=meta["metadata"], **layers)


# ---- the worker ------------------------------------------------------------------------


def _worker_main(conn, terrain_dir, planner_kwargs, threads):
    """Entry point of a worker process (spawned: a fresh interpreter)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    try:
        from .. import runtime
        from ..planner import Planner
        from .local import run_local

        runtime.configure(threads=threads)
        terrain = load_shared_terrain(terrain_dir)
        planner = Planner(terrain, **planner_kwargs).prepare()
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        try:
            conn.send(("init_error", _portable(exc)))
        except (OSError, ValueError):
            pass  # the parent is gone
        return
    fault = os.environ.get(FAULT_ENV)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if msg is None:
            return
        chunk_id, items = msg

        def on_result(i, res, items=items):
            conn.send(("result", items[i][0], res))
            if fault is not None and items[i][1].id == fault:
                os.kill(os.getpid(), signal.SIGKILL)

        run_local(planner, [q for _, q in items], on_result)
        conn.send(("done", chunk_id))


def _portable(exc):
    """An exception the parent can unpickle and raise (AdpErrors keep their type)."""
    if isinstance(exc, AdpError):
        try:
            import pickle

            pickle.loads(pickle.dumps(exc))
            return exc
        except Exception:  # noqa: BLE001
            pass
        return WorkerDied(f"[{exc.code}] {exc}")
    return WorkerDied(f"a batch worker failed to start: {type(exc).__name__}: {exc}")


class _Worker:
    def __init__(self, ctx, terrain_dir, planner_kwargs, threads):
        parent, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, str(terrain_dir), planner_kwargs, threads),
                                daemon=True, name="adp-ti-batch-worker")
        self.proc.start()
        child.close()
        self.conn = parent
        self.ready = False
        self.chunk = None  # (chunk_id, items) being planned
        self.outstanding: set[int] = set()
        self.dead = False

    def give(self, chunk_id, items) -> bool:
        try:
            self.conn.send((chunk_id, items))
        except (OSError, ValueError):  # it died: the caller hands the chunk to another
            self.dead = True
            return False
        self.chunk = (chunk_id, items)
        self.outstanding = {i for i, _ in items}
        return True

    def stop(self, timeout=5.0):
        if self.proc.is_alive():
            try:
                self.conn.send(None)
            except (OSError, ValueError):
                pass
            self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        if self.proc.is_alive():  # pragma: no cover - a worker stuck in a kernel
            self.proc.kill()
            self.proc.join(2.0)
        self.conn.close()


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def default_chunk_size(n_queries: int, workers: int) -> int:
    """Small chunks: about four per worker, at most 16 queries each."""
    return int(min(16, max(1, math.ceil(n_queries / (4 * workers)))))


def split_chunks(items: list, workers: int, chunk_size=None) -> list:
    """``items`` cut into the chunks handed to workers, in order.  A given
    ``chunk_size`` cuts them evenly; by default the chunks shrink as the batch drains
    (guided scheduling: each holds a quarter of the remaining queries per worker, at
    most 16), so that the last ones are single queries and no worker waits long for
    another's final chunk: a few queries cost 50 times the median."""
    if chunk_size is not None:
        chunk_size = positive_int(chunk_size, "chunk_size")
        return [items[a:a + chunk_size] for a in range(0, len(items), chunk_size)]
    out, a = [], 0
    while a < len(items):
        k = default_chunk_size(len(items) - a, workers)
        out.append(items[a:a + k])
        a += k
    return out


def run_processes(terrain, queries, on_result, *, workers=None, threads=None, chunk_size=None,
                  planner_kwargs=None, cancel=None, max_start_failures: int = 3,
                  start_together: bool = False, on_started=None) -> None:
    """Plan ``queries`` (a sequence of :class:`~adp_ti.batch.Query`) on a pool of
    ``workers`` spawn-started processes; ``on_result(index, result)`` is called in this
    process as results arrive (a PlanResult, or a PlanFailure for an error or a dead
    worker).  ``threads``: Taichi CPU threads per worker (default: cores // workers).
    ``on_started()`` is called once every first worker is ready; ``start_together``
    holds the first chunk back until then (for benchmarks: the set-up and the planning
    are timed apart)."""
    import multiprocessing as mp

    workers = default_workers() if workers is None else positive_int(workers, "workers")
    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // workers)
    planner_kwargs = dict(planner_kwargs or {})
    if "cancel" in planner_kwargs:
        raise ConfigError("the processes engine cannot send a cancel callable to its workers; pass "
                          "cancel= to plan_many instead")
    queries = list(queries)
    if not queries:
        return
    items = list(enumerate(queries))
    pending = deque(enumerate(split_chunks(items, workers, chunk_size)))
    workers = min(workers, len(pending))
    ctx = mp.get_context("spawn")
    tmp = Path(tempfile.mkdtemp(prefix="adp_ti_batch_"))
    pool: list[_Worker] = []
    start_failures = 0
    hold, announced = start_together, False
    clean = False
    try:
        share_terrain(terrain, tmp)
        pool = [_Worker(ctx, tmp, planner_kwargs, threads) for _ in range(workers)]
        while True:
            if cancel is not None and cancel():
                return  # the workers are stopped at once, chunks in progress dropped
            if not pending and not any(w.chunk is not None for w in pool):
                break
            waitables = {}
            for w in pool:
                waitables[w.conn] = w
                waitables[w.proc.sentinel] = w
            for obj in wait(list(waitables), timeout=1.0):
                w = waitables[obj]
                if w.dead:
                    continue
                _drain(w, on_result)
                if w.dead or not w.proc.is_alive():
                    if not w.dead:
                        _drain(w, on_result)  # what it sent before it died
                    w.dead = True
                    _bury(w, on_result)
                    if not w.ready:
                        start_failures += 1
                        if start_failures > max_start_failures:
                            raise WorkerDied(f"batch workers keep dying at start-up ({start_failures} "
                                             f"times, last exit code {w.proc.exitcode}); run one query "
                                             "with `adp-ti plan` to see the error")
            # replace the dead workers while work is left
            alive = []
            for w in pool:
                if not w.dead:
                    alive.append(w)
                    continue
                w.stop(0.1)
                if pending:
                    alive.append(_Worker(ctx, tmp, planner_kwargs, threads))
            pool = alive
            if not announced and all(w.ready for w in pool):
                announced, hold = True, False
                if on_started is not None:
                    on_started()
            if not hold:
                for w in pool:
                    if w.ready and w.chunk is None and pending:
                        _give(w, pending)
        clean = True
    finally:
        for w in pool:  # after an error or Ctrl-C: no waiting for chunks in progress
            w.stop(5.0 if clean else 0.2)
        shutil.rmtree(tmp, ignore_errors=True)


def _give(w: "_Worker", pending) -> None:
    chunk = pending.popleft()
    if not w.give(*chunk):
        pending.appendleft(chunk)  # it never reached the worker: another one plans it


def _drain(w: _Worker, on_result) -> None:
    """Handle every message the worker has sent (also after it died)."""
    while True:
        try:
            if not w.conn.poll():
                return
            msg = w.conn.recv()
        except (EOFError, OSError):
            w.dead = True
            return
        except Exception:  # noqa: BLE001 - a message torn by the worker's death
            w.dead = True
            return
        kind = msg[0]
        if kind == "ready":
            w.ready = True  # the main loop hands it a chunk
        elif kind == "result":
            _, index, res = msg
            if index in w.outstanding:
                w.outstanding.discard(index)
                on_result(index, res)
        elif kind == "done":
            for index in sorted(w.outstanding):  # pragma: no cover - run_local reports every query
                on_result(index, PlanFailure(INTERNAL_ERROR, "the worker finished its chunk without a "
                                             "result for this query; this is a bug in adp_ti"))
            w.outstanding = set()
            w.chunk = None  # the main loop hands it the next one
        elif kind == "init_error":
            raise msg[1]


def _bury(w: _Worker, on_result, detail=None) -> None:
    """Failure records for the queries the worker held without a result."""
    if detail is None:
        if w.proc.exitcode is None:  # the pipe broke first: let the process be reaped
            w.proc.join(timeout=2.0)
        code = w.proc.exitcode
        if code is None:
            detail = "its pipe broke"
        elif code < 0:
            try:
                detail = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                detail = f"killed by signal {-code}"
        else:
            detail = f"exit code {code}"
    for index in sorted(w.outstanding):
        on_result(index, worker_died(detail))
    w.outstanding = set()
    w.chunk = None
