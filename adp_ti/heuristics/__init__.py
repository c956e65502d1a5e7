"""Heuristics of the hybrid A* search (docs/model.md, the search; paper section 2.2).

h(node) = max(h_rs, h_hol), both in cost units:

* ``h_rs``: the Reeds-Shepp length at the minimum turning radius (obstacle-free,
  non-holonomic) from a goal-frame lookup table, minus a slack for the table's bins
  and the goal tolerance, times the per-metre lower bound of the cost on open ground
  (w_l: every term but length can be zero there).
* ``h_hol``: the paper's "heuristic cost map": a Dijkstra cost-to-go computed
  backwards from the goal over the grid (16-connected, ~1 m cells) of **vehicle-centre**
  positions, where the costs f_u, f_o and f_f are evaluated.  Each cell's per-metre
  rate is a lower bound of the weighted cost per metre there; cells where every pose
  collides for certain (an obstacle within the collision rectangle's inscribed disc, a
  lethal radius) are walls, and so, softly, are cells where the vehicle model rejects
  every sampled heading (ridges, steep flanks: the centre of a vehicle crossing them
  must pass such cells).  The grid path over-estimates a straight line by at most
  1/cos(13.3 deg), so the cost-to-go is divided by it; rates are per metre of the
  centre, which travels up to sqrt(1 + (L/2R)^2) times as far as the rear axle while
  turning (when the steering weight does not already pay for that,
  :func:`~adp_ti.heuristics.rates.length_factor`).

Both are lower bounds of the path cost up to the discretisation slack, so at epsilon = 1
the search is (empirically, tests/test_planner.py) admissible.
"""

from .builder import HeuristicBuilder
from .cost_map import HolonomicCostMap
from .graph import GRID_DETOUR, HolonomicGraph
from .heuristic import HEURISTICS, Heuristic, KernelParams
from .lattice import HeadingLattice, LatticeHeuristic
from .rates import GraphRates, cell_rates, hard_walls, length_factor, turn_factor
from .rs_table import RS_TABLE_VERSION, ReedsSheppTable, reeds_shepp_table

__all__ = ["GRID_DETOUR", "GraphRates", "HEURISTICS", "HeadingLattice", "Heuristic", "KernelParams", "HeuristicBuilder", "HolonomicCostMap",
           "HolonomicGraph", "LatticeHeuristic", "RS_TABLE_VERSION", "ReedsSheppTable", "cell_rates", "hard_walls", "length_factor",
           "reeds_shepp_table", "turn_factor"]
