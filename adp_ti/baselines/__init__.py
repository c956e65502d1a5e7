"""Baseline planners of the paper's comparison (Section 4): point masses on the 2-D map.

* :class:`GridAStar` -- traditional 8-connected grid A* on the obstacle map, the vehicle
  a point mass, height ignored (:mod:`adp_ti.baselines.astar`);
* :class:`OmplPlanner` -- FMT* and Informed RRT* through OMPL, point-mass validity on the
  same map, path-length objective, seeded (:mod:`adp_ti.baselines.sampling`).

Every baseline returns a :class:`BaselineResult` with an (N, 2) polyline of rear-axle
positions from the start to the goal and no headings; :func:`adp_ti.model.metrics.score_path`
resamples it at the sub-step spacing, takes the heading from the tangent and scores it with
the same path evaluator as the ADP planner's paths.

Every planner is registered by name in :data:`BASELINES` (:mod:`adp_ti.baselines.registry`;
:func:`make_baseline` builds one), and each planner and result satisfies
:class:`adp_ti.planning.PlannerProtocol` / :class:`~adp_ti.planning.PlanOutcome`.
"""

from .astar import GridAStar
from .common import BaselineResult, check_endpoints, point_mass_grid
from .registry import BASELINES, make_baseline
from .sampling import OmplPlanner

__all__ = ["BaselineResult", "GridAStar", "OmplPlanner", "point_mass_grid", "check_endpoints",
           "BASELINES", "make_baseline"]
