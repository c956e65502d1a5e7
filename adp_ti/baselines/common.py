"""What every baseline shares: the result type, the point-mass occupancy grid and the
start/goal check (the package's ``__init__`` re-exports them; the planners import
them from here, so the package and its planners import in one direction)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import (ConfigError, GoalOccupied, GoalOutsideMap, NoValidPath, StartOccupied,
                      StartOutsideMap)
from ..planning import Status, as_status
from ..model.terrain import Terrain, hazard_in_sector


@dataclass
class BaselineResult:
    """Outcome of one baseline query.

    Attributes:
        planner: the planner's name (``A*``, ``FMT*``, ``Informed RRT*``).
        ok: a path was found.
        xy: (N, 2) world positions from the start to the goal (empty on failure).
        time_s: wall-clock planning time (the map's graph / validity grid excluded, as it
            is built once per map).
        message: one line naming the cause of a failure.
        info: planner-specific figures (expansions, samples, validity checks, cost).
        error: on failure, the typed error (:mod:`adp_ti.errors`) that
            :meth:`raise_for_status` raises; its ``code`` is the stable failure code.

    It is a :class:`~adp_ti.planning.PlanOutcome`, as ADP's ``PlanResult``: ``status``
    (``"SUCCESS"`` or the code), ``path`` (``xy``, None on failure), ``metrics``.
    """

    planner: str
    ok: bool
    xy: np.ndarray
    time_s: float
    message: str = ""
    info: dict = field(default_factory=dict)
    error: Exception | None = None

    @property
    def error_code(self) -> str | None:
        return None if self.ok else getattr(self.error, "code", "NO_VALID_PATH")

    # the PlanOutcome protocol (adp_ti.planning), shared with ADP's PlanResult
    @property
    def status(self) -> Status | str:
        """``Status.SUCCESS`` or the failure's code (a :class:`~adp_ti.planning.Status`)."""
        return Status.SUCCESS if self.ok else as_status(self.error_code)

    @property
    def path(self) -> np.ndarray | None:
        """The (N, 2) polyline (``xy``) on success, else None."""
        return self.xy if self.ok else None

    @property
    def metrics(self) -> dict:
        """``length_m`` of the polyline on success (empty on failure); the experiments'
        full figures come from :func:`adp_ti.model.metrics.score_path`."""
        if not self.ok:
            return {}
        xy = np.asarray(self.xy, dtype=np.float64)
        return {"length_m": float(np.hypot(*np.diff(xy[:, :2], axis=0).T).sum()) if len(xy) > 1 else 0.0}

    def scored(self, evaluator, scoring_weights=None):
        """(metrics, :class:`~adp_ti.model.path.Path`) of the polyline, resampled at the
        evaluator's sub-step spacing and scored by it (the path type ADP's planner returns;
        :func:`adp_ti.model.metrics.score_path`); None on failure."""
        if not self.ok:
            return None
        from ..model.metrics import score_path

        return score_path(evaluator, self.xy, self.time_s, scoring_weights)

    def raise_for_status(self) -> "BaselineResult":
        if not self.ok:
            raise self.error if self.error is not None else NoValidPath(self.message)
        return self

    @classmethod
    def failure(cls, planner: str, error: Exception, time_s: float = 0.0, **info) -> "BaselineResult":
        return cls(planner, False, np.zeros((0, 2)), time_s, str(error), info, error)


def point_mass_grid(terrain: Terrain, lethal_hazards: bool = True) -> np.ndarray:
    """(H, W) bool: cells a point mass may occupy on the 2-D map -- neither an obstacle nor
    unknown terrain, and (``lethal_hazards``) outside every hazard's lethal radius (the
    paper's baselines see the hazard zones of Fig. 11 as part of the 2-D map).  Height,
    slope and the vehicle's size are ignored, as the paper describes the baselines."""
    if not isinstance(terrain, Terrain):
        from ..evaluation.base import TERRAIN_FIX

        raise ConfigError(f"terrain must be an adp_ti.Terrain, got {type(terrain).__name__}; {TERRAIN_FIX}")
    free = terrain.blocked == 0
    if lethal_hazards and terrain.hazards:
        xs, ys = terrain.cell_centres()
        X, Y = np.meshgrid(xs, ys)
        for h in terrain.hazards:
            inside = (np.hypot(X - h.x_m, Y - h.y_m) < h.lethal_radius_m) & hazard_in_sector(h, X, Y)
            free &= ~inside
    return free


def check_endpoints(terrain: Terrain, free: np.ndarray, start, goal, name: str):
    """((row, col) of the start and the goal, None) or (None, the typed error) when the
    start or goal lies off the map or on a blocked cell of ``free``.  Malformed input
    raises :class:`ConfigError`."""
    out = []
    x0, x1, y0, y1 = terrain.extent_m
    for which, p in (("start", start), ("goal", goal)):
        p = np.asarray(p, dtype=np.float64).ravel()
        if p.shape[0] < 2 or not np.all(np.isfinite(p[:2])):
            raise ConfigError(f"{which} must be (x_m, y_m[, yaw_rad]) finite numbers, got {p!r}")
        if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
            err = StartOutsideMap if which == "start" else GoalOutsideMap
            return None, err(f"{name}: {which} ({p[0]:.2f}, {p[1]:.2f}) is outside the map "
                      f"x in [{x0:.2f}, {x1:.2f}], y in [{y0:.2f}, {y1:.2f}]")
        i, j = terrain.world_to_cell(p[0], p[1])
        i, j = int(np.clip(i, 0, terrain.height - 1)), int(np.clip(j, 0, terrain.width - 1))
        if not free[i, j]:
            err = StartOccupied if which == "start" else GoalOccupied
            return None, err(f"{name}: {which} ({p[0]:.2f}, {p[1]:.2f}) lies on an obstacle, unknown "
                      "terrain or inside a hazard's lethal radius of the 2-D map; move it")
        out.append((i, j))
    return out, None
