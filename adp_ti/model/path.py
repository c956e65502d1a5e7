"""The path type and the metric suite that scores any planner's path.

:class:`Path` is a pose sequence scored point by point: what the path evaluator returns
(``evaluate_path``), what the planner returns and the batch records read, and what
:func:`adp_ti.model.metrics.score_path` makes of a baseline's polyline.  :func:`path_metrics`
computes the paper's metrics (section 4) plus the vehicle-model ones from it.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Optional

import numpy as np

from .costs import (COST_LABELS, COST_NAMES, DEFAULT_WEIGHTS, I_B, I_L, PASS_UNIT_COST, check_reverse_penalty,
                    step_costs, validate_weights)
from .geometry import vehicle_centre, wrap_angle
from .reasons import R_OK


def pass_rate(unit_costs, valid, threshold: float = PASS_UNIT_COST) -> float:
    """The pass rate of docs/model.md: share of points whose unit cost is below
    ``threshold`` and that have no interference (``valid``); 0 for no points."""
    ok = (np.asarray(unit_costs) < threshold) & np.asarray(valid, dtype=bool)
    return float(ok.mean()) if ok.size else 0.0


def unit_cost(terms: np.ndarray, ds_m: np.ndarray, weights) -> np.ndarray:
    """(M,) weighted cost per metre / w_l of the steps (M, 8) of lengths ds_m (M,); a
    zero-length step (the first point) takes its successor's value, 1.0 if it has none."""
    w = validate_weights(weights)
    step = np.asarray(terms) @ w
    ds = np.asarray(ds_m, dtype=np.float64)
    uc = np.where(ds > 1e-9, step / np.maximum(ds, 1e-9) / w[I_L], np.nan)
    if uc.size > 1 and np.isnan(uc[0]):
        uc[0] = uc[1]
    return np.nan_to_num(uc, nan=1.0)


@dataclass
class Path:
    """A pose sequence of M points scored point by point (the frames of docs/model.md).

    Attributes:
        poses: (M, 3) world x, y, yaw of the rear-axle centre.
        gear: (M,) +1 forward / -1 reverse of the motion arriving at each point.
        steer_rad: (M,) steering angle of that motion.
        ds_m: (M,) distance from the previous point (0 for the first).
        reason: (M,) int8 first failing check per point (0 = valid, ``REASON_NAMES``).
        z_m, pitch_rad, roll_rad, clearance_m: (M,) vehicle state from the evaluator.
        forces_n: (M, 4) spring forces fl, fr, rl, rr.
        obstacle_dist_m: (M,) distance from the vehicle centre to the nearest obstacle.
        terms: (M, 8) the eight cost terms of the step arriving at each point (0 for the
            first; also ``cost_terms``).
        reverse_penalty: the multiplier on reverse steps' cost that :meth:`cost` applies
            by default (the planner sets the one its search used; 1 = the paper's costs).
        scoring_weights: the weights of :attr:`unit_cost` (None: ``DEFAULT_WEIGHTS``).
    """

    poses: np.ndarray
    gear: np.ndarray
    steer_rad: np.ndarray
    ds_m: np.ndarray
    reason: np.ndarray
    z_m: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    forces_n: np.ndarray
    clearance_m: np.ndarray
    obstacle_dist_m: np.ndarray
    terms: np.ndarray
    reverse_penalty: float = 1.0
    scoring_weights: Optional[np.ndarray] = None

    @classmethod
    def from_evaluation(cls, ev: "Path", scoring_weights=None, reverse_penalty: float = 1.0) -> "Path":
        """``ev`` (an evaluator's path) as a planned path: integer gears, these scoring
        weights and this reverse penalty."""
        w = None if scoring_weights is None else validate_weights(scoring_weights)
        return replace(ev, gear=np.asarray(ev.gear).astype(np.int8), scoring_weights=w,
                       reverse_penalty=check_reverse_penalty(reverse_penalty))

    @property
    def cost_terms(self) -> np.ndarray:
        """The cost terms (:attr:`terms`)."""
        return self.terms

    @property
    def valid(self) -> np.ndarray:
        return self.reason == R_OK

    @property
    def all_valid(self) -> bool:
        return bool(np.all(self.valid))

    @cached_property
    def unit_cost(self) -> np.ndarray:
        """(M,) weighted cost per metre / w_l under the scoring weights (no reverse
        penalty: the paper's unit cost)."""
        return self.unit_costs(DEFAULT_WEIGHTS if self.scoring_weights is None else self.scoring_weights)

    def unit_costs(self, weights) -> np.ndarray:
        """(M,) weighted cost per metre / w_l of the step arriving at each point under
        ``weights`` (docs/model.md, unit cost); the first point takes the second's value."""
        return unit_cost(self.terms, self.ds_m, weights)

    def pass_rate(self, weights, threshold: float = PASS_UNIT_COST) -> float:
        """Share of points with unit cost < threshold and no interference."""
        return pass_rate(self.unit_costs(weights), self.valid, threshold)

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
        """The path point by point.  ``obstacle_dist_m`` is empty where no obstacle lies
        within the distance field's horizon (``adp_ti.model.terrain.OBSTACLE_HORIZON_M``,
        75 m): nothing to measure, not a distance."""
        header = ["x_m", "y_m", "yaw_rad", "gear", "steer_rad", "z_m", "pitch_rad", "roll_rad",
                  "clearance_m", "obstacle_dist_m", "unit_cost"] + [f"cost_{n}" for n in COST_NAMES]
        with open(path, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(header)
            for i in range(len(self)):
                od = self.obstacle_dist_m[i]
                wr.writerow([f"{v:.6f}" for v in self.poses[i]] + [int(self.gear[i])] + [
                    f"{v:.6f}" for v in (self.steer_rad[i], self.z_m[i], self.pitch_rad[i],
                                         self.roll_rad[i], self.clearance_m[i])
                ] + [f"{od:.6f}" if measured_distance(od) else ""] + [f"{self.unit_cost[i]:.6f}"]
                  + [f"{v:.6f}" for v in self.cost_terms[i]])


#: Obstacle distances at or beyond this are the distance field's "nothing within its
#: horizon" (``FAR_M`` = 1e6, 75 m horizon: ``adp_ti.model.terrain``), not distances.
NO_OBSTACLE_M = 1e5

#: What the outputs say where no obstacle lies within the horizon.
NO_OBSTACLE_TEXT = "no obstacle within 75 m"


def measured_distance(d) -> np.ndarray:
    """True where an obstacle distance is one (finite, below :data:`NO_OBSTACLE_M`)."""
    d = np.asarray(d, dtype=np.float64)
    return np.isfinite(d) & (d < NO_OBSTACLE_M)


def pass_rate_explained(unit_costs, valid, cost_terms, ds_m, weights,
                        threshold: float = PASS_UNIT_COST) -> dict:
    """Why points fail the pass rate: ``{term: share of the path's points}`` where a
    failing point (unit cost >= ``threshold`` or interference) is counted once, under
    ``"interference"`` when the vehicle model rejects it, else under the cost term
    (``COST_NAMES``) that adds most to its unit cost above the length's 1.0.  The shares
    sum to the failing share, 1 - pass rate.  Terms with no failing point are left out."""
    uc = np.asarray(unit_costs, dtype=np.float64)
    M = uc.shape[0]
    if M == 0:
        return {}
    valid = np.asarray(valid, dtype=bool) if valid is not None else np.ones(M, dtype=bool)
    per_m = per_metre_terms(cost_terms, ds_m, weights)
    fail = ~((uc < threshold) & valid)
    others = per_m.copy()
    others[:, I_L] = -np.inf  # length is the 1.0 every point has
    top = np.argmax(others, axis=1)
    out = {}
    n_int = int(np.count_nonzero(fail & ~valid))
    if n_int:
        out["interference"] = n_int / M
    cost_fail = fail & valid
    for k in np.unique(top[cost_fail]):
        out[COST_NAMES[int(k)]] = int(np.count_nonzero(cost_fail & (top == k))) / M
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def per_metre_terms(cost_terms, ds_m, weights) -> np.ndarray:
    """(M, 8) each term's weighted cost per metre / w_l of the step arriving at each point
    (the unit cost's parts; the first point takes the second's)."""
    w = validate_weights(weights)
    t = np.asarray(cost_terms, dtype=np.float64) * w
    ds = np.asarray(ds_m, dtype=np.float64)
    out = np.where(ds[:, None] > 1e-9, t / np.maximum(ds, 1e-9)[:, None] / w[I_L], np.nan)
    if out.shape[0] > 1 and np.isnan(out[0]).all():
        out[0] = out[1]
    return np.nan_to_num(out, nan=0.0)


def explain_pass_rate(metrics: dict, top: int = 3) -> str:
    """One line: the failing share and the terms that push points over the threshold
    (``metrics["pass_fail_by_term"]``), e.g. ``"79.3 % fail: terrain uncertainty 41.1 %,
    bump 35.2 %"``."""
    by = metrics.get("pass_fail_by_term") or {}
    failing = 1.0 - float(metrics.get("pass_rate", 1.0))
    if not by:
        return "no point fails"
    labels = dict(zip(COST_NAMES, COST_LABELS), interference="interference")
    parts = [f"{labels.get(k, k)} {100 * v:.1f} %" for k, v in list(by.items())[:top]]
    more = len(by) - top
    return f"{100 * failing:.1f} % fail: " + ", ".join(parts) + (f", {more} more" if more > 0 else "")


def curvature(poses: np.ndarray) -> np.ndarray:
    """(M-1,) signed curvature of each step: heading change / step length."""
    if poses.shape[0] < 2:
        return np.zeros(0)
    ds = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    dyaw = wrap_angle(np.diff(poses[:, 2]))
    return np.where(ds > 1e-9, dyaw / np.maximum(ds, 1e-9), 0.0)


def steering_rate(poses, steer, gear=None) -> np.ndarray:
    """(M-1,) |d steer / ds| of each step (rad/m) within a gear; a step that changes gear
    (the vehicle stops: the wheels may turn in place) counts 0."""
    P = np.asarray(poses, dtype=np.float64)
    s = np.asarray(steer, dtype=np.float64)
    if P.shape[0] < 2:
        return np.zeros(0)
    ds = np.hypot(*np.diff(P[:, :2], axis=0).T)
    rate = np.abs(np.diff(s)) / np.maximum(ds, 1e-9)
    if gear is not None:
        g = np.asarray(gear)
        rate[g[1:] != g[:-1]] = 0.0
    rate[0] = 0.0  # the start: the wheels may be set before the vehicle moves
    return rate


def hazard_distances(path: Path, terrain, wheelbase_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(M,) distance from the vehicle centre to the nearest hazard point, and (M,) the
    smallest margin outside a lethal radius (distance - lethal radius), sectors respected;
    inf when the terrain has no hazard covering the point (:func:`path_metrics` reports
    None for a path that no hazard covers)."""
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
    obstacle distance: mean and minimum distance of the points to the nearest obstacle
    over the points with one within the 75 m horizon (None when no point has:
    :data:`NO_OBSTACLE_TEXT`; ``obstacle_free_share`` is the share of points without);
    pass rate: share of points with unit cost < 1.6 and no interference, and
    ``pass_fail_by_term`` the terms that make the others fail (:func:`pass_rate_explained`:
    the shares sum to 1 - pass rate), ``unit_cost_by_term`` each term's mean share of the
    unit cost; ``max_steer_rate_rad_per_m``: the largest steering change per metre within
    a gear (:func:`steering_rate`).  Hazard distances are None when no hazard covers the
    path."""
    kappa = curvature(path.poses)
    dk = np.diff(kappa)
    ds = np.r_[0.0, np.hypot(*np.diff(path.poses[:, :2], axis=0).T)] if len(path) else np.zeros(0)
    w = DEFAULT_WEIGHTS if scoring_weights is None else validate_weights(scoring_weights)
    if scoring_weights is None:
        uc = path.unit_cost
    else:
        uc = unit_cost(path.cost_terms, ds, scoring_weights)
    heading_change = float(np.abs(wrap_angle(np.diff(path.poses[:, 2]))).sum()) if len(path) > 1 else 0.0
    finite = measured_distance(path.obstacle_dist_m)
    valid = path.valid if path.valid is not None else np.ones(len(path), dtype=bool)
    parts = per_metre_terms(path.cost_terms, ds, w) if len(path) else np.zeros((0, len(COST_NAMES)))
    out = {
        "length_m": path.length_m,
        "points": len(path),
        "smoothness": float(np.var(dk)) if dk.size else 0.0,
        "total_heading_change_rad": heading_change,
        "mean_obstacle_dist_m": float(path.obstacle_dist_m[finite].mean()) if finite.any() else None,
        "min_obstacle_dist_m": float(path.obstacle_dist_m[finite].min()) if finite.any() else None,
        "obstacle_free_share": float(1.0 - finite.mean()) if len(path) else 0.0,
        "pass_rate": pass_rate(uc, path.valid),
        "pass_fail_by_term": pass_rate_explained(uc, valid, path.cost_terms, ds, w) if len(path) else {},
        "unit_cost_by_term": ({n: float(parts[:, i].mean()) for i, n in enumerate(COST_NAMES)}
                              if len(path) else {}),
        "max_steer_rate_rad_per_m": float(steering_rate(path.poses, path.steer_rad, path.gear).max(initial=0.0)),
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
        fd = np.isfinite(d)
        out["min_hazard_dist_m"] = float(d.min()) if fd.any() else None
        out["mean_hazard_dist_m"] = float(d[fd].mean()) if fd.any() else None
        out["min_lethal_margin_m"] = float(m.min()) if np.isfinite(m).any() else None
    return out
