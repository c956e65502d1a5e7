"""The planned path and the metric suite that scores any planner's path.

:class:`Path` holds per-point arrays at sub-step spacing.  :func:`path_metrics`
computes the paper's metrics (section 4) plus the vehicle-model ones, from a
:class:`~adp_ti.evaluation.base.PathEvaluation` produced by the one path evaluator.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from .costs import COST_NAMES, DEFAULT_WEIGHTS, I_B, check_reverse_penalty, step_costs, validate_weights
from ..evaluation.base import PathEvaluation, pass_rate, unit_cost
from .geometry import vehicle_centre, wrap_angle


@dataclass
class Path:
    """A path of M points (the frames of docs/model.md).

    Attributes:
        poses: (M, 3) x, y, yaw of the rear-axle centre.
        gear: (M,) +1 forward / -1 reverse of the motion arriving at each point.
        steer_rad: (M,) steering angle of that motion.
        z_m, pitch_rad, roll_rad, clearance_m: (M,) vehicle state from the evaluator.
        forces_n: (M, 4) spring forces fl, fr, rl, rr.
        obstacle_dist_m: (M,) distance from the vehicle centre to the nearest obstacle.
        cost_terms: (M, 8) the eight cost terms of the step arriving at each point.
        unit_cost: (M,) weighted cost per metre / w_l (scoring weights; no reverse
            penalty: the paper's unit cost).
        reverse_penalty: the multiplier on reverse steps' cost that :meth:`cost` applies
            by default (the planner sets the one its search used; 1 = the paper's costs).
    """

    poses: np.ndarray
    gear: np.ndarray
    steer_rad: np.ndarray
    z_m: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    clearance_m: np.ndarray
    forces_n: np.ndarray
    obstacle_dist_m: np.ndarray
    cost_terms: np.ndarray
    unit_cost: np.ndarray
    valid: np.ndarray = field(default=None)
    reverse_penalty: float = 1.0

    @classmethod
    def from_evaluation(cls, ev: PathEvaluation, scoring_weights=None,
                        reverse_penalty: float = 1.0) -> "Path":
        w = DEFAULT_WEIGHTS if scoring_weights is None else validate_weights(scoring_weights)
        return cls(
            poses=ev.poses, gear=ev.gear.astype(np.int8), steer_rad=ev.steer_rad, z_m=ev.z_m,
            pitch_rad=ev.pitch_rad, roll_rad=ev.roll_rad, clearance_m=ev.clearance_m,
            forces_n=ev.forces_n, obstacle_dist_m=ev.obstacle_dist_m, cost_terms=ev.terms,
            unit_cost=ev.unit_cost(w), valid=ev.valid,
            reverse_penalty=check_reverse_penalty(reverse_penalty),
        )

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def length_m(self) -> float:
        if len(self) < 2:
            return 0.0
        return float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum())

    @property
    def gear_shifts(self) -> int:
        g = self.gear[self.gear != 0]
        return int(np.count_nonzero(g[1:] != g[:-1])) if g.size > 1 else 0

    @property
    def reverse_length_m(self) -> float:
        """Length driven in reverse: the steps whose motion (``gear``) is reverse."""
        if len(self) < 2:
            return 0.0
        ds = np.hypot(*np.diff(self.poses[:, :2], axis=0).T)
        return float(ds[self.gear[1:] < 0].sum())

    def cost(self, weights, reverse_penalty: float | None = None) -> float:
        """The path's weighted cost: the sum of its steps' costs, reverse steps times
        ``reverse_penalty`` (None: the path's own, the one its search used; 1 = the
        paper's cost, ``(cost_terms @ weights).sum()``)."""
        p = self.reverse_penalty if reverse_penalty is None else check_reverse_penalty(reverse_penalty)
        return float(step_costs(self.cost_terms, validate_weights(weights), self.gear, p).sum())

    def to_dict(self) -> dict:
        return {
            "poses": self.poses.round(6).tolist(),
            "gear": self.gear.astype(int).tolist(),
            "steer_rad": self.steer_rad.round(6).tolist(),
            "z_m": self.z_m.round(4).tolist(),
            "pitch_rad": self.pitch_rad.round(6).tolist(),
            "roll_rad": self.roll_rad.round(6).tolist(),
            "clearance_m": self.clearance_m.round(4).tolist(),
            "unit_cost": self.unit_cost.round(5).tolist(),
            "cost_terms": {n: self.cost_terms[:, i].round(6).tolist() for i, n in enumerate(COST_NAMES)},
        }

    def write_csv(self, path) -> None:
        header = ["x_m", "y_m", "yaw_rad", "gear", "steer_rad", "z_m", "pitch_rad", "roll_rad",
                  "clearance_m", "obstacle_dist_m", "unit_cost"] + [f"cost_{n}" for n in COST_NAMES]
        with open(path, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(header)
            for i in range(len(self)):
                wr.writerow([f"{v:.6f}" for v in self.poses[i]] + [int(self.gear[i])] + [
                    f"{v:.6f}" for v in (self.steer_rad[i], self.z_m[i], self.pitch_rad[i],
                                         self.roll_rad[i], self.clearance_m[i],
                                         self.obstacle_dist_m[i], self.unit_cost[i])
                ] + [f"{v:.6f}" for v in self.cost_terms[i]])


def curvature(poses: np.ndarray) -> np.ndarray:
    """(M-1,) signed curvature of each step: heading change / step length."""
    if poses.shape[0] < 2:
        return np.zeros(0)
    ds = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    dyaw = wrap_angle(np.diff(poses[:, 2]))
    return np.where(ds > 1e-9, dyaw / np.maximum(ds, 1e-9), 0.0)


def hazard_distances(path: Path, terrain, wheelbase_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(M,) distance from the vehicle centre to the nearest hazard point, and (M,) the
    smallest margin outside a lethal radius (distance - lethal radius), sectors respected;
    inf when the terrain has no hazard covering the point."""
    from .terrain import hazard_in_sector

    P = path.poses
    cx, cy = vehicle_centre(P[:, 0], P[:, 1], P[:, 2], wheelbase_m)
    dist = np.full(P.shape[0], np.inf)
    margin = np.full(P.shape[0], np.inf)
    for h in terrain.hazards:
        d = np.hypot(cx - h.x_m, cy - h.y_m)
        inside = hazard_in_sector(h, cx, cy)
        dist = np.where(inside, np.minimum(dist, d), dist)
        margin = np.where(inside, np.minimum(margin, d - h.lethal_radius_m), margin)
    return dist, margin


def path_metrics(path: Path, scoring_weights=None, terrain=None, wheelbase_m: float | None = None) -> dict:
    """The metric suite of the experiments (docs/experiments.md), for any planner's path.

    smoothness: variance of the curvature change between adjacent steps (1/m^2);
    obstacle distance: mean and minimum distance of the points to the nearest obstacle;
    pass rate: share of points with unit cost < 1.6 and no interference."""
    kappa = curvature(path.poses)
    dk = np.diff(kappa)
    if scoring_weights is None:
        uc = path.unit_cost
    else:
        ds = np.r_[0.0, np.hypot(*np.diff(path.poses[:, :2], axis=0).T)] if len(path) else np.zeros(0)
        uc = unit_cost(path.cost_terms, ds, scoring_weights)
    heading_change = float(np.abs(wrap_angle(np.diff(path.poses[:, 2]))).sum()) if len(path) > 1 else 0.0
    finite = np.isfinite(path.obstacle_dist_m) & (path.obstacle_dist_m < 1e5)
    out = {
        "length_m": path.length_m,
        "points": len(path),
        "smoothness": float(np.var(dk)) if dk.size else 0.0,
        "total_heading_change_rad": heading_change,
        "mean_obstacle_dist_m": float(path.obstacle_dist_m[finite].mean()) if finite.any() else math.inf,
        "min_obstacle_dist_m": float(path.obstacle_dist_m[finite].min()) if finite.any() else math.inf,
        "pass_rate": pass_rate(uc, path.valid),
        "max_abs_pitch_deg": float(np.degrees(np.abs(path.pitch_rad).max())) if len(path) else 0.0,
        "max_abs_roll_deg": float(np.degrees(np.abs(path.roll_rad).max())) if len(path) else 0.0,
        "min_clearance_m": float(path.clearance_m.min()) if len(path) else 0.0,
        "gear_shifts": path.gear_shifts,
        "reverse_length_m": path.reverse_length_m,
        "mean_unit_cost": float(np.nanmean(uc)) if len(path) else 0.0,
        "bump": float(path.cost_terms[:, I_B].sum()),
    }
    if terrain is not None and terrain.hazards and len(path):
        d, m = hazard_distances(path, terrain, wheelbase_m if wheelbase_m is not None else 0.0)
        out["min_hazard_dist_m"] = float(d.min())
        out["mean_hazard_dist_m"] = float(d[np.isfinite(d)].mean()) if np.isfinite(d).any() else math.inf
        out["min_lethal_margin_m"] = float(m.min())
    return out
