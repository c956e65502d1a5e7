"""Batch planning: many queries on one terrain, with a choice of engine.

``plan_many(terrain, queries, engine=...)`` returns one :class:`BatchResult` per query,
in query order, whatever the engine:

* ``local``: every query in this process (:func:`adp_ti.batch.local.run_local`);
* ``processes``: this process and a pool of spawn-started worker processes on this
  machine, started where the batch repays them, the terrain memory-mapped read-only
  (a tiled terrain: opened by each worker from its source) (:mod:`adp_ti.batch.processes`);
* ``ray``: long-lived Ray actors, locally or on a cluster (:mod:`adp_ti.batch.ray_engine`,
  the optional extra ``pip install "adp-ti[ray]"``).

A query that fails (start in an obstacle, no path, time-out, a worker that died) gets
its own failed result; the others go on.  :class:`RecordWriter` writes results to a
JSON-lines file that starts with a manifest (:func:`make_manifest`) and is held by one
writer at a time (:class:`OutputLock`), so that a batch resumes only what it planned
itself.  See ``docs/batch.md``.
"""

from __future__ import annotations

from .query import Query, as_queries, make_queries, read_queries, write_queries
from .records import (RETRY_STATUSES, BatchResult, OutputLock, PlanFailure, RecordWriter, make_manifest,
                      read_manifest, read_records)
from .run import check_engine_args, plan_many
from .pool import Pool  # noqa: F401,E402  (a reusable pool of worker processes)
from .engines import ENGINES
# the engine modules register themselves in ENGINES (name -> engine function); a new
# engine is one module with ``@ENGINES.register("name")`` and one import line here
from . import local, processes, ray_engine  # noqa: F401,E402

__all__ = ["plan_many", "Query", "BatchResult", "PlanFailure", "RecordWriter", "read_records",
           "read_manifest", "make_manifest", "OutputLock", "RETRY_STATUSES",
           "read_queries", "write_queries", "make_queries", "as_queries", "ENGINES",
           "check_engine_args"]
