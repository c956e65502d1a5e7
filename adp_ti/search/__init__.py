"""The search: the hybrid A* loop (:mod:`.astar`), its options (:mod:`.options`) and node
store (:mod:`.nodes`), the child expansion it calls (:mod:`.expander`, :mod:`.lazy`,
:mod:`.fused`), the weight escalation (:mod:`.escalation`), its closed-set tables
(:mod:`.closed_set`) and the reachability floods that decide enclosed queries
(:mod:`.flood`).  It never imports Taichi: any evaluator with ``evaluate_packed`` scores
its parents."""

from .astar import HybridAStar, SearchProblem
from .closed_set import BinGrid, ChunkedBins, DenseBins
from .escalation import Escalation
from .expander import EagerExpander, Expander, make_expander
from .flood import (
    Floods, FloodSpec, ReachabilityFlood, enclosed, goal_side_flood, goal_zone_poses, start_side_flood,
)
from .lazy import LazyExpander
from .nodes import (
    C_DIR, C_G, C_GEAR, C_H, C_PARENT, C_PITCH, C_PRIM, C_ROLL, C_SLOT, C_STEER, C_X, C_Y, C_YAW, NodeChain,
    NodeStore,
)
from .options import SearchOptions, SearchStats

__all__ = ["BinGrid", "C_DIR", "C_G", "C_GEAR", "C_H", "C_PARENT", "C_PITCH", "C_PRIM", "C_ROLL", "C_SLOT",
           "C_STEER", "C_X", "C_Y", "C_YAW", "ChunkedBins", "DenseBins", "EagerExpander", "Escalation", "Expander",
           "FloodSpec", "Floods", "HybridAStar", "LazyExpander", "NodeChain", "NodeStore", "ReachabilityFlood",
           "SearchOptions", "SearchProblem", "SearchStats", "enclosed", "goal_side_flood", "goal_zone_poses",
           "make_expander", "start_side_flood"]
