"""``plan_many``, a batch's one entry whatever the engine, and its engine argument check.

The engines are found by name in :data:`adp_ti.batch.engines.ENGINES` (the engine
modules register themselves when :mod:`adp_ti.batch` is imported); this module imports
none of them, so that an engine (the process pool's ``Pool.plan_many``) may call
:func:`plan_many` without an import cycle.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

from ..errors import ConfigError
from ..validation import positive_int
from .engines import ENGINES
from .query import as_queries
from .records import BatchResult, PlanFailure

__all__ = ["plan_many", "check_engine_args"]


def check_engine_args(engine: str, *, workers=None, address=None, threads=None, chunk_size=None,
                      cli: bool = False):
    """The engine arguments of :func:`plan_many` checked before any work, the one check
    ``adp-ti batch run`` uses too; returns the engine's function from :data:`ENGINES`.

    An unknown ``engine`` lists the registered ones; ``workers`` / ``address`` do not
    apply to ``local``, ``address`` only to ``ray``; ``workers``, ``threads`` and
    ``chunk_size``, when given, are integers >= 1 (for every engine).  ``cli=True``: the
    messages name the command's options (``--engine``, ``--workers``, ``--address``,
    ``--worker-threads``), and ``--worker-threads`` is refused with the local engine too."""
    run_engine = ENGINES.get(engine, "--engine" if cli else "engine")  # lists the registered ones
    if cli:
        if engine == "local" and (workers is not None or address is not None or threads is not None):
            raise ConfigError("--workers, --address and --worker-threads apply to --engine processes or ray")
        if engine == "processes" and address is not None:
            raise ConfigError("--address applies to --engine ray only")
    else:
        if engine == "local" and (workers is not None or address is not None):
            raise ConfigError("workers and address apply to the processes and ray engines; the local "
                              "engine plans in this process")
        if engine == "processes" and address is not None:
            raise ConfigError("address applies to the ray engine only")
    for name, value in (("workers", workers), ("threads", threads), ("chunk_size", chunk_size)):
        if value is not None:  # checked for every engine, even one that does not use it
            positive_int(value, name)
    return run_engine


def plan_many(terrain, queries: Sequence, *, engine: str = "local", workers: Optional[int] = None,
              address: Optional[str] = None, threads: Optional[int] = None,
              chunk_size: Optional[int] = None, progress: bool = True,
              on_result: Optional[Callable[[BatchResult], None]] = None,
              cancel: Optional[Callable[[], bool]] = None, planner=None, keep_paths: bool = True,
              on_started: Optional[Callable[[], None]] = None, start_together: bool = False,
              caller_plans: Optional[bool] = None, **planner_kwargs) -> list[BatchResult]:
    """Plan every query on ``terrain``; results in query order.

    Args:
        terrain: an :class:`~adp_ti.Terrain` (or a spec as ``adp-ti plan --terrain``
            takes: ``scene:paper-high``, a ``.npz``, a point cloud or DEM).
        queries: :class:`Query` objects, or (start, goal) pairs of world poses
            (x_m, y_m, yaw_rad) whose ids become "0", "1", ...
        engine: ``local``, ``processes`` or ``ray`` (or any engine registered in
            :data:`ENGINES`, :mod:`adp_ti.batch.engines`).
        workers: worker processes / Ray actors (default: the cores of this machine, or
            of the Ray cluster); not for ``local``.  For ``processes``, where this process
            plans too (``caller_plans``), the most workers to start: only those whose
            start-up the batch can repay are started (none for a short batch).
        address: the Ray cluster (``ray.init(address=...)``; default: a local one).
        threads: Taichi CPU threads per worker (default: cores // workers).
        chunk_size: queries handed to a worker at a time (default: chunks that shrink
            as the batch drains, a quarter of the remaining queries per worker, at most
            16: :func:`adp_ti.batch.chunks.split_chunks`).
        progress: show a tqdm bar (on a terminal).
        on_result: called with each :class:`BatchResult` as it completes (any order).
        cancel: polled between results; True stops the batch, and the queries not yet
            planned come back as ``CANCELLED``.
        planner: an existing :class:`~adp_ti.Planner` for the ``local`` engine (its
            terrain is used; ``planner_kwargs`` must then be empty).
        keep_paths: keep each result's :class:`~adp_ti.model.path.Path` (``False``: only poses).
        on_started: called once the planner(s) are built (every first worker ready), so
            that set-up and planning can be timed apart.
        start_together: hold the first chunk back until every first worker is ready
            (``processes`` / ``ray``; for benchmarks; this process then does not plan).
        caller_plans: ``processes``: this process builds its own planner and plans at
            once, beside the workers, which join as they become ready (default: yes,
            unless its Taichi runtime already runs on another arch); False: the workers
            alone, as many as ``workers``, all started at once.
        **planner_kwargs: :class:`~adp_ti.Planner` arguments (weights, mode, vehicle,
            max_time_s, nodes_per_launch, ...), the same for every worker.
    """
    from tqdm import tqdm

    run_engine = check_engine_args(engine, workers=workers, address=address, threads=threads,
                                   chunk_size=chunk_size)
    qs = as_queries(queries)
    if isinstance(terrain, str):
        from ..io.specs import load_terrain_spec

        terrain = load_terrain_spec(terrain)
    if planner is not None:
        if engine != "local":
            raise ConfigError("planner= works with engine='local' only; the other engines build "
                              "their planners from planner_kwargs in each worker")
        if planner_kwargs:
            raise ConfigError(f"pass either planner= or planner arguments, not both (got "
                              f"{sorted(planner_kwargs)})")
        terrain = planner.terrain

    results: list[Optional[BatchResult]] = [None] * len(qs)
    bar = tqdm(total=len(qs), desc=f"batch ({engine})", unit="plan", disable=None if progress else True,
               leave=False)
    stop = {"flag": False}

    def cancelled() -> bool:
        if cancel is not None and not stop["flag"] and cancel():
            stop["flag"] = True
        return stop["flag"]

    def got(index: int, res) -> None:
        if results[index] is not None:  # pragma: no cover - engines report once
            return
        br = BatchResult.from_plan(qs[index], res, keep_path=keep_paths)
        results[index] = br
        bar.update(1)
        if on_result is not None:
            on_result(br)

    try:
        run_engine(terrain, qs, got, planner=planner, planner_kwargs=planner_kwargs, workers=workers,
                   address=address, threads=threads, chunk_size=chunk_size, cancel=cancelled,
                   start_together=start_together, on_started=on_started, caller_plans=caller_plans)
    finally:
        bar.close()
    for i, r in enumerate(results):
        if r is None:
            failure = (PlanFailure("CANCELLED", "the batch was cancelled before this query was planned")
                       if stop["flag"] else
                       PlanFailure("INTERNAL_ERROR", f"the {engine} engine returned no result for this "
                                   "query; this is a bug in adp_ti, please report it"))
            results[i] = BatchResult.from_plan(qs[i], failure)
    return results
