"""One exception hierarchy for adp_ti.

Every error carries a stable string ``code`` (used in JSON output and
``PlanResult.status``) and a message that names the cause and, where there is
one, the fix.  Planner codes follow the spirit of Nav2's planner error codes.
"""

from __future__ import annotations


class AdpError(Exception):
    """Base class of every error adp_ti raises on purpose."""

    code = "ADP_ERROR"

    def __init__(self, message: str, **details):
        super().__init__(message)
        self.message = message
        self.details = details

    def __str__(self) -> str:  # one clear line
        return self.message


# --- configuration and input validation -------------------------------------------------


class ConfigError(AdpError, ValueError):
    """A parameter set or an input array is invalid (names the field and the fix)."""

    code = "CONFIG_ERROR"


class TerrainError(ConfigError):
    """A terrain layer is malformed (shape, resolution, non-finite values ...)."""

    code = "TERRAIN_ERROR"


class VehicleError(ConfigError):
    """A vehicle parameter set is physically invalid."""

    code = "VEHICLE_ERROR"


class GpuUnavailable(ConfigError):
    """A GPU arch was asked for but no GPU is usable (run on the CPU instead)."""

    code = "GPU_UNAVAILABLE"


class DependencyError(AdpError, ImportError):
    """An optional dependency (open3d, torch, ...) is missing or cannot load."""

    code = "DEPENDENCY_MISSING"


# --- planning ------------------------------------------------------------------------------


class PlannerError(AdpError):
    """Base class of planning failures."""

    code = "PLANNER_ERROR"


class StartOutsideMap(PlannerError):
    code = "START_OUTSIDE_MAP"


class GoalOutsideMap(PlannerError):
    code = "GOAL_OUTSIDE_MAP"


class StartOccupied(PlannerError):
    code = "START_OCCUPIED"


class GoalOccupied(PlannerError):
    code = "GOAL_OCCUPIED"


class NoValidPath(PlannerError):
    code = "NO_VALID_PATH"


class PlannerTimedOut(PlannerError):
    code = "TIMED_OUT"


class PlannerCancelled(PlannerError):
    code = "CANCELLED"


# --- ingestion -----------------------------------------------------------------------------


class PointCloudReadError(AdpError, OSError):
    """A point-cloud or DEM file cannot be read (missing, empty, truncated, unknown type)."""

    code = "READ_ERROR"


class DegenerateInput(AdpError, ValueError):
    """The input is readable but cannot make a terrain (too few points, one cell, ...)."""

    code = "DEGENERATE_INPUT"


class InputTooLarge(AdpError, MemoryError):
    """The requested grid or cloud exceeds the memory budget."""

    code = "INPUT_TOO_LARGE"


# --- batch planning ------------------------------------------------------------------------


class QueryFileError(ConfigError):
    """A batch query file (CSV) is malformed: names the row and the column."""

    code = "QUERY_FILE_ERROR"


class ResultFileError(ConfigError):
    """A batch result file (JSON lines) cannot be resumed or written."""

    code = "RESULT_FILE_ERROR"


class WorkerDied(AdpError):
    """A batch worker process (or Ray actor) died while it held a query."""

    code = "WORKER_DIED"
