"""The ``processes`` engine: worker processes on this machine (:class:`adp_ti.batch.Pool`).

* Each worker is a fresh interpreter that runs the package's own entry point
  (:mod:`adp_ti.batch.pool`: it never imports the caller's main module, and it is never
  a fork of a process whose Taichi runtime is running), with its own Taichi runtime
  whose CPU thread count is set before the first kernel (default: the machine's cores
  divided among the workers).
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
* ``plan_many(engine="processes")`` makes a pool for the call; a
  :class:`~adp_ti.batch.Pool` kept across calls pays the start-up once.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import AdpError, ConfigError, WorkerDied
from ..validation import positive_int
from .engines import ENGINES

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
    from ..model.terrain import Hazard, Terrain

    folder = Path(folder)
    meta = json.loads((folder / "meta.json").read_text())
    layers = {name: np.load(folder / f"{name}.npy", mmap_mode="r", allow_pickle=False)
              for name in LAYERS if (folder / f"{name}.npy").exists()}
    hz = np.asarray(meta["hazards"], dtype=float).reshape(-1, 6)
    return Terrain(resolution_m=meta["resolution_m"], origin_m=tuple(meta["origin_m"]),
                   hazards=tuple(Hazard(*row) for row in hz), name=meta["name"],
                   metadata=meta["metadata"], **layers)


# ---- the workers (adp_ti.batch.pool) ----------------------------------------------------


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
    """Plan ``queries`` (a sequence of :class:`~adp_ti.batch.Query`) on ``workers``
    worker processes; ``on_result(index, result)`` is called in this process as results
    arrive (a PlanResult, or a PlanFailure for an error or a dead worker).  ``threads``:
    Taichi CPU threads per worker (default: cores // workers).  ``on_started()`` is
    called once every first worker is ready; ``start_together`` holds the first chunk
    back until then (for benchmarks: the set-up and the planning are timed apart).

    Inside :meth:`adp_ti.batch.Pool.plan_many` the pool's warm workers plan; otherwise a
    :class:`~adp_ti.batch.Pool` is made for this call (at most one worker per chunk) and
    closed at its end."""
    from .pool import Pool, current_pool

    queries = list(queries)
    pool = current_pool()
    if pool is not None:
        pool.run(queries, on_result, chunk_size=chunk_size, cancel=cancel, start_together=start_together,
                 on_started=on_started)
        return
    workers = default_workers() if workers is None else positive_int(workers, "workers")
    planner_kwargs = dict(planner_kwargs or {})
    if "cancel" in planner_kwargs:
        raise ConfigError("the processes engine cannot send a cancel callable to its workers; pass "
                          "cancel= to plan_many instead")
    if not queries:
        return
    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // workers)
    workers = min(workers, len(split_chunks(list(queries), workers, chunk_size)))
    with Pool(terrain, workers, threads=threads, max_start_failures=max_start_failures,
              **planner_kwargs) as pool:
        pool.run(queries, on_result, chunk_size=chunk_size, cancel=cancel, start_together=start_together,
                 on_started=on_started)


@ENGINES.register("processes")
def _engine(terrain, queries, on_result, *, workers=None, threads=None, chunk_size=None,
            planner_kwargs=None, cancel=None, start_together=False, on_started=None, **_unused) -> None:
    """The ``processes`` engine of :func:`adp_ti.batch.plan_many`."""
    run_processes(terrain, queries, on_result, workers=workers, threads=threads, chunk_size=chunk_size,
                  planner_kwargs=planner_kwargs, cancel=cancel, start_together=start_together,
                  on_started=on_started)
