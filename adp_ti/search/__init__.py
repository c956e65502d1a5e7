"""The search: the hybrid A* stepper (:mod:`.astar`) and its closed-set tables
(:mod:`.closed_set`).  It never imports Taichi: any evaluator with ``evaluate_packed``
scores its parents."""

from .astar import (
    C_G, C_GEAR, C_PARENT, C_PITCH, C_PRIM, C_ROLL, C_SLOT, C_STEER, C_X, C_Y, C_YAW,
    HybridAStar, NodeStore, SearchOptions, SearchProblem, SearchStats,
)
from .closed_set import ChunkedBins, DenseBins

__all__ = ["C_G", "C_GEAR", "C_PARENT", "C_PITCH", "C_PRIM", "C_ROLL", "C_SLOT", "C_STEER",
           "C_X", "C_Y", "C_YAW", "ChunkedBins", "DenseBins", "HybridAStar", "NodeStore",
           "SearchOptions", "SearchProblem", "SearchStats"]
