"""The ``local`` engine: every query planned in this process.

PLACEHOLDER: a plain sequential loop over ``Planner.plan``.  The interleaved version
(many resumable searches, the parents of every active query in one kernel launch)
replaces the body of :func:`run_local` and keeps its signature and contract.
"""

from __future__ import annotations

from .records import plan_failure


def run_local(planner, queries, on_result, *, cancel=None) -> None:
    """Plan every query with `planner` (an adp_ti.Planner). `queries`: a sequence of
    adp_ti.batch.Query. Calls on_result(index, PlanResult) as each finishes (any order).
    A per-query exception must not stop the others: catch AdpError (and Exception) per query
    and report it through on_result as a failed PlanResult-like record (see records.py).

    A query's ``max_time_s`` (when not None) replaces the planner's time budget for that
    query.  ``cancel``: a callable polled between queries; when it returns True the
    remaining queries are not planned (and not reported)."""
    opts = planner.options
    default_time = opts.max_time_s
    for i, q in enumerate(queries):
        if cancel is not None and cancel():
            return
        try:
            opts.max_time_s = default_time if q.max_time_s is None else q.max_time_s
            res = planner.plan(q.start, q.goal)
        except Exception as exc:  # noqa: BLE001 - one query's bug must not stop the batch
            res = plan_failure(exc)
        finally:
            opts.max_time_s = default_time
        on_result(i, res)
