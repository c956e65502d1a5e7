"""The search: the hybrid A* stepper (:mod:`.astar`), its closed-set tables
(:mod:`.closed_set`), its lazy child evaluation (:mod:`.lazy`) and the reachability
floods that decide enclosed queries (:mod:`.flood`).  It never imports Taichi: any
evaluator with ``evaluate_packed`` scores its parents."""

from .astar import (
    C_DIR, C_G, C_GEAR, C_H, C_PARENT, C_PITCH, C_PRIM, C_ROLL, C_SLOT, C_STEER, C_X, C_Y, C_YAW,
    HybridAStar, NodeChain, NodeStore, SearchOptions, SearchProblem, SearchStats,
)
from .closed_set import BinGrid, ChunkedBins, DenseBins
from .flood import (
    FloodSpec, ReachabilityFlood, enclosed, goal_side_flood, goal_zone_poses, start_side_flood,
)

__all__ = ["BinGrid", "C_DIR", "C_G", "C_GEAR", "C_H", "C_PARENT", "C_PITCH", "C_PRIM", "C_ROLL", "C_SLOT",
           "C_STEER", "C_X", "C_Y", "C_YAW", "ChunkedBins", "DenseBins", "FloodSpec", "HybridAStar",
           "NodeChain", "NodeStore", "ReachabilityFlood", "SearchOptions", "SearchProblem", "SearchStats", "enclosed",
           "goal_side_flood", "goal_zone_poses", "start_side_flood"]
