"""FMT* and Informed RRT* through OMPL: point masses on the 2-D map, path length only.

Both plan in R^2 over the map's extent with the validity of
:func:`adp_ti.baselines.point_mass_grid` (a state is valid on a free cell), motions checked
every tenth of the grid resolution, the path-length objective and a goal region of one grid cell.
Paths come back raw (no OMPL simplification), as the paper compares the planners' own
output.

Budgets (documented defaults, both deterministic for a seed and a query order):

* **FMT*** draws ``fmt_samples`` = 4000 samples (about one per 3.75 m^2 of the
  100 m x 150 m paper map, the density of a 2 m lattice) in one batch; a wall-clock cap of
  ``time_limit_s`` = 10 s guards the run.
* **Informed RRT*** runs ``rrt_iterations`` = 5000 iterations (one sample each; about a
  second on the paper map), or until ``time_limit_s`` passed, or until its best path is as
  short as the straight line, and returns its best exact solution.

Seeding: OMPL seeds every random generator it creates from one process-wide seed generator;
``OmplPlanner(seed=...)`` sets it (``ompl.util.RNG.setSeed``) once per process, before the
first OMPL planner is made.  With the same seed and the same order of queries the samples,
and so the paths, repeat (an iteration budget rather than a time budget keeps Informed
RRT* deterministic).  A second seed in the same process is refused with a ConfigError.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import ConfigError, DependencyError, NoValidPath, PlannerTimedOut
from ..model.terrain import Terrain
from .common import BaselineResult, check_endpoints, point_mass_grid
from .registry import BASELINES

ALGORITHMS = {"fmt": "FMT*", "informed_rrt_star": "Informed RRT*"}
#: Motions are checked every this fraction of the grid resolution (a segment may clip the
#: corner of a blocked cell by less than that; the path evaluator that scores the paths
#: sees every such clip as a collision of the vehicle).
MOTION_CHECK_FRACTION = 0.1
_PROCESS_SEED: list = []


def _ompl():
    try:
        import ompl.base as ob
        import ompl.geometric as og
        import ompl.util as ou
    except ImportError as exc:
        raise DependencyError(f"the OMPL baselines need the `ompl` package ({exc}); install it "
                              "with `pip install ompl`") from None
    return ob, og, ou


def seed_ompl(seed: int) -> None:
    """Seed OMPL's process-wide generator (once per process; the same seed again is a no-op)."""
    _, _, ou = _ompl()
    seed = int(seed)
    if seed <= 0:
        raise ConfigError(f"the OMPL seed must be a positive integer, got {seed}")
    if _PROCESS_SEED:
        if _PROCESS_SEED[0] != seed:
            raise ConfigError(f"OMPL was already seeded with {_PROCESS_SEED[0]} in this process; "
                              f"it cannot be re-seeded with {seed} (start a new process)")
        return
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(seed)
    _PROCESS_SEED.append(seed)


class OmplPlanner:
    """FMT* (``algorithm="fmt"``) or Informed RRT* (``"informed_rrt_star"``) for a point mass.

    Args:
        terrain: the :class:`~adp_ti.Terrain` (obstacle / unknown layers, lethal hazards).
        algorithm: ``fmt`` or ``informed_rrt_star``.
        seed: OMPL's process-wide seed (see the module docstring).
        fmt_samples: FMT*'s sample count.
        rrt_iterations: Informed RRT*'s budget of iterations.
        time_limit_s: wall-clock cap of either.
        lethal_hazards: block the hazards' lethal discs (default True).
    """

    def __init__(self, terrain: Terrain, algorithm: str = "fmt", seed: int = 1,
                 fmt_samples: int = 4000, rrt_iterations: int = 5000, time_limit_s: float = 10.0,
                 lethal_hazards: bool = True):
        if algorithm not in ALGORITHMS:
            raise ConfigError(f"algorithm must be one of {sorted(ALGORITHMS)}, got {algorithm!r}")
        if not (isinstance(fmt_samples, int) and fmt_samples >= 10):
            raise ConfigError(f"fmt_samples must be an integer >= 10, got {fmt_samples!r}")
        if not (isinstance(rrt_iterations, int) and rrt_iterations >= 10):
            raise ConfigError(f"rrt_iterations must be an integer >= 10, got {rrt_iterations!r}")
        if not (isinstance(time_limit_s, (int, float)) and time_limit_s > 0):
            raise ConfigError(f"time_limit_s must be > 0, got {time_limit_s!r}")
        self.terrain = terrain
        self.algorithm = algorithm
        self.name = ALGORITHMS[algorithm]
        self.fmt_samples, self.rrt_iterations = fmt_samples, rrt_iterations
        self.time_limit_s = float(time_limit_s)
        self.free = point_mass_grid(terrain, lethal_hazards)
        seed_ompl(seed)

    def plan(self, start, goal) -> BaselineResult:
        """A point-mass path from ``start`` to ``goal`` ((x, y[, yaw]); yaw ignored)."""
        cells, err = check_endpoints(self.terrain, self.free, start, goal, self.name)
        if err is not None:
            return BaselineResult.failure(self.name, err)
        ob, og, ou = _ompl()
        t = self.terrain
        x0, x1, y0, y1 = t.extent_m
        H, W = self.free.shape
        free = self.free.ravel().tolist()
        inv = 1.0 / t.resolution_m
        checks = [0]

        def valid(s):
            checks[0] += 1
            j = int((s[0] - x0) * inv)
            i = int((s[1] - y0) * inv)
            return 0 <= i < H and 0 <= j < W and free[i * W + j]

        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, x0)
        bounds.setHigh(0, x1)
        bounds.setLow(1, y0)
        bounds.setHigh(1, y1)
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(MOTION_CHECK_FRACTION * t.resolution_m / space.getMaximumExtent())
        a, b = space.allocState(), space.allocState()
        a[0], a[1] = float(np.ravel(start)[0]), float(np.ravel(start)[1])
        b[0], b[1] = float(np.ravel(goal)[0]), float(np.ravel(goal)[1])
        ss.setStartAndGoalStates(a, b, t.resolution_m)
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        if self.algorithm == "fmt":
            planner = og.FMT(si)
            planner.setNumSamples(self.fmt_samples)
        else:
            planner = og.InformedRRTstar(si)
        ss.setPlanner(planner)
        cap = time.perf_counter() + self.time_limit_s
        rrt = self.algorithm == "informed_rrt_star"
        # Informed RRT* also stops once its best path is as short as the straight line (its
        # informed set is then empty: it would sample nothing until the cap)
        bound = math.hypot(b[0] - a[0], b[1] - a[1]) * (1.0 + 1e-6)
        t0 = time.perf_counter()

        def stop():
            if time.perf_counter() > cap:
                return True
            if rrt:
                if planner.numIterations() >= self.rrt_iterations:
                    return True
                c = planner.bestCost().value()
                return bool(math.isfinite(c) and c <= bound)
            return False

        ptc = ob.PlannerTerminationCondition(stop)
        ss.solve(ptc)
        dt = time.perf_counter() - t0
        info = {"validity_checks": checks[0],
                "samples": self.fmt_samples if not rrt else int(planner.numIterations())}
        if not ss.haveExactSolutionPath():
            if time.perf_counter() > cap:
                e = PlannerTimedOut(f"{self.name}: no exact path within the time cap of "
                                    f"{self.time_limit_s:g} s")
            else:
                e = NoValidPath(f"{self.name}: no exact path to the goal on the 2-D map "
                                f"({checks[0]} validity checks)")
            return BaselineResult.failure(self.name, e, dt, **info)
        p = ss.getSolutionPath()
        xy = np.array([[p.getState(k)[0], p.getState(k)[1]] for k in range(p.getStateCount())])
        info["cost_m"] = float(p.length())
        if np.hypot(*(xy[-1] - b_xy(goal))) > 1e-9:
            xy = np.vstack([xy, b_xy(goal)])
        return BaselineResult(self.name, True, xy, dt, "", info)


def b_xy(p) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64).ravel()
    return a[:2].copy()


def _factory(algorithm: str):
    def make(terrain, seed: int = 1, fmt_samples: int = 4000, rrt_iterations: int = 5000,
             time_limit_s: float = 10.0, lethal_hazards: bool = True, **_other):
        return OmplPlanner(terrain, algorithm, seed=seed, fmt_samples=fmt_samples,
                           rrt_iterations=rrt_iterations, time_limit_s=time_limit_s,
                           lethal_hazards=lethal_hazards)

    make.__doc__ = f"{ALGORITHMS[algorithm]} through OMPL (:class:`OmplPlanner`, ``{algorithm}``)."
    return make


for _algorithm, _name in ALGORITHMS.items():  # FMT*, Informed RRT*
    BASELINES.register(_name, _factory(_algorithm))
del _algorithm, _name
