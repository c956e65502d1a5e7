"""adp_ti: terrain-aware hybrid A* path planning for unmanned ground vehicles.

Implements the ADP planner of Zhang et al., "Integration of Vehicle-Terrain
Interaction and Fuzzy Cost Adaptation for Robust Path Planning", Sensors 25(17) 5454
(2025), with Taichi kernels for the vehicle-terrain model.

Importing adp_ti is cheap: Taichi, torch and open3d load only when first used.
"""

from ._version import __version__
from .model.costs import COST_NAMES, DEFAULT_WEIGHTS, CostParams
from .errors import (
    AdpError,
    ConfigError,
    DegenerateInput,
    DependencyError,
    GoalOccupied,
    GoalOutsideMap,
    GpuUnavailable,
    InputTooLarge,
    NoValidPath,
    PlannerError,
    PlannerTimedOut,
    PointCloudReadError,
    QueryFileError,
    ResultFileError,
    StartOccupied,
    StartOutsideMap,
    TerrainError,
    VehicleError,
    WorkerDied,
)
from .model.primitives import PrimitiveTable
from .model.terrain import Hazard, Terrain
from .model.vehicle import Vehicle

_LAZY = {
    "Evaluator": ("adp_ti.evaluation.taichi_evaluator", "Evaluator"),
    "NumpyEvaluator": ("adp_ti.reference.evaluator", "NumpyEvaluator"),
    "suspension_equilibrium": ("adp_ti.reference.physics", "suspension_equilibrium"),
    "scenes": ("adp_ti.scenes", None),
    "Planner": ("adp_ti.planner", "Planner"),
    "PlanResult": ("adp_ti.planner", "PlanResult"),
    "reeds_shepp_path": ("adp_ti.model.reeds_shepp", "reeds_shepp_path"),
    "cost_weights": ("adp_ti.weights.fuzzy", "cost_weights"),
    "load_points": ("adp_ti.io", "load_points"),
    "plan_many": ("adp_ti.batch", "plan_many"),
    "Query": ("adp_ti.batch", "Query"),
    "batch": ("adp_ti.batch", None),
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        m = importlib.import_module(mod)
        value = m if attr is None else getattr(m, attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'adp_ti' has no attribute {name!r}")


def __dir__():
    """The module's names, the lazy ones (``Planner``, ``scenes``, ...) included."""
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "__version__", "COST_NAMES", "DEFAULT_WEIGHTS", "CostParams", "PrimitiveTable", "Hazard",
    "Terrain", "Vehicle", "AdpError", "ConfigError", "TerrainError", "VehicleError",
    "DependencyError", "PlannerError", "StartOutsideMap", "GoalOutsideMap", "StartOccupied",
    "GoalOccupied", "GpuUnavailable", "NoValidPath", "PlannerTimedOut", "PointCloudReadError", "DegenerateInput",
    "InputTooLarge", "QueryFileError", "ResultFileError", "WorkerDied", *_LAZY,
]
