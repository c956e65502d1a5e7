"""The table of batch engines: ``engine=`` name -> the function that runs a batch.

Every engine is a function::

    run(terrain, queries, on_result, *, planner, planner_kwargs, workers, address,
        threads, chunk_size, cancel, start_together, on_started) -> None

that plans every :class:`~adp_ti.batch.Query` of ``queries`` and calls
``on_result(index, result)`` once per query (a :class:`~adp_ti.planner.PlanResult` or a
:class:`~adp_ti.batch.PlanFailure`), in any order; ``planner`` is an existing planner
(``plan_many(planner=...)``, the ``local`` engine only) or None.  The engine modules
register themselves (``@ENGINES.register("local")`` in :mod:`adp_ti.batch.local`, ...);
a new engine is one module with one such line, imported by :mod:`adp_ti.batch`.
"""

from __future__ import annotations

from ..registry import Registry

#: name -> engine function (``local``, ``processes``, ``ray``, then any registered later)
ENGINES: Registry = Registry("engine")

__all__ = ["ENGINES"]
