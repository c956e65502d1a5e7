"""What every planner shares: the status of a query and the planner protocol.

ADP's :class:`~adp_ti.planner.Planner` and the baselines of :mod:`adp_ti.baselines`
(grid A*, FMT*, Informed RRT*) are all :class:`PlannerProtocol`: ``plan(start, goal)``
returns a :class:`PlanOutcome` with a ``status`` (``"SUCCESS"`` or the failure's stable
code), the ``path``, the path's ``metrics`` and ``raise_for_status()``, as OMPL's
planners share one ``Planner::solve`` interface.  Code that compares planners (the
experiments, a benchmark) needs only this protocol.

:class:`Status` is a ``str`` enum whose value and ``str()`` are the code, so a
:class:`~adp_ti.planner.PlanResult`'s status, a batch record's status (a plain string,
:class:`~adp_ti.batch.BatchResult`) and a baseline's status compare equal and print alike.
"""

from __future__ import annotations

import enum
from typing import Any, Protocol, runtime_checkable

from . import errors as E


class Status(str, enum.Enum):
    """The outcome of one query: ``SUCCESS`` or the stable code of the failure's error
    (:mod:`adp_ti.errors`).  ``Status.SUCCESS == "SUCCESS"`` and
    ``str(Status.SUCCESS) == f"{Status.SUCCESS}" == "SUCCESS"``."""

    SUCCESS = "SUCCESS"
    START_OUTSIDE_MAP = E.StartOutsideMap.code
    GOAL_OUTSIDE_MAP = E.GoalOutsideMap.code
    START_OCCUPIED = E.StartOccupied.code
    GOAL_OCCUPIED = E.GoalOccupied.code
    NO_VALID_PATH = E.NoValidPath.code
    TIMED_OUT = E.PlannerTimedOut.code
    CANCELLED = E.PlannerCancelled.code

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


def as_status(code) -> "Status | str":
    """``code`` as a :class:`Status` when it is one, else the code string itself (the
    batch machinery's own codes, ``WORKER_DIED``, ``CONFIG_ERROR``, ..., are not planning
    outcomes)."""
    try:
        return Status(code)
    except ValueError:
        return str(code)


@runtime_checkable
class PlanOutcome(Protocol):
    """The result of one query, whichever planner planned it.

    Attributes:
        status: ``"SUCCESS"`` or the failure's stable code (a :class:`Status`, or a
            string equal to one).
        ok: ``status == "SUCCESS"``.
        path: the path (ADP: a :class:`~adp_ti.model.path.Path`; a baseline: its (N, 2)
            polyline), None on failure.
        metrics: figures of the path (``length_m`` at least on success; empty on failure).
        message: one line naming the cause of a failure.
    """

    status: Any
    path: Any
    metrics: dict
    message: str

    @property
    def ok(self) -> bool: ...

    def raise_for_status(self) -> Any:
        """Return the result on success; raise the failure's typed error otherwise."""


@runtime_checkable
class PlannerProtocol(Protocol):
    """A planner: ``plan(start, goal)`` with world poses (x_m, y_m[, yaw_rad]) returns a
    :class:`PlanOutcome`."""

    def plan(self, start, goal) -> PlanOutcome: ...


__all__ = ["Status", "as_status", "PlanOutcome", "PlannerProtocol"]
