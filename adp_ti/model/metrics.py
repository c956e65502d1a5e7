"""One metric suite for every planner's path (docs/model.md, docs/experiments.md).

:func:`score_path` takes any planner's output -- an ADP :class:`~adp_ti.model.path.Path`, or a
baseline's (N, 2) polyline without headings -- and

1. resamples a polyline at the sub-step spacing (equal arc-length steps of at most the
   sub-step length, end points kept);
2. takes the heading from the path tangent (central differences) where the planner gives
   none, the gear as forward and the steering angle the curvature implies,
   delta = atan(L kappa);
3. scores the poses with **the same path evaluator** (one vehicle model, one set of cost
   parameters, the default scoring weights of docs/model.md);
4. computes the metrics: the paper's (computation time, smoothness = variance of the
   curvature change between adjacent points, mean / minimum obstacle distance, pass rate,
   length) through :func:`adp_ti.model.path.path_metrics`, plus minimum hazard distance, gear
   shifts, the length driven in reverse, max |pitch| and |roll|, minimum clearance,
   interference (points where the vehicle model says the vehicle could not be: count, share
   and the reasons), the steering the path needs and the turning radius over the final
   segment.

:func:`summarise` gives mean, standard deviation and the 95 % confidence interval of a
column of runs.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from .geometry import wrap_angle
from .path import Path, curvature, path_metrics
from .reasons import REASON_NAMES, R_OK

#: Length of the final path segment over which the turning radius is measured (m).
FINAL_SEGMENT_M = 10.0


def resample_polyline(xy, spacing_m: float) -> np.ndarray:
    """(M, 2) points at equal arc-length steps of at most ``spacing_m`` (the fewest such
    steps) along the polyline ``xy`` (N, 2), first and last point kept."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1 or not np.all(np.isfinite(xy)):
        raise ConfigError(f"a polyline must be an (N, 2) array of finite numbers, got shape {np.shape(xy)}")
    if not spacing_m > 0:
        raise ConfigError(f"spacing_m must be > 0, got {spacing_m}")
    seg = np.hypot(*np.diff(xy, axis=0).T)
    keep = np.r_[True, seg > 1e-12]
    xy, seg = xy[keep], seg[seg > 1e-12]
    if xy.shape[0] == 1:
        return xy.copy()
    s = np.r_[0.0, np.cumsum(seg)]
    n = max(1, int(math.ceil(s[-1] / spacing_m - 1e-9)))
    t = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def tangent_heading(xy) -> np.ndarray:
    """(M,) heading of the tangent at each point: central differences inside, one-sided at
    the ends (0 for a single point)."""
    xy = np.asarray(xy, dtype=np.float64)
    M = xy.shape[0]
    if M < 2:
        return np.zeros(M)
    d = np.empty_like(xy)
    d[1:-1] = xy[2:] - xy[:-2]
    d[0] = xy[1] - xy[0]
    d[-1] = xy[-1] - xy[-2]
    return np.arctan2(d[:, 1], d[:, 0])


def implied_steer(poses, wheelbase_m: float) -> np.ndarray:
    """(M,) steering angle of the motion arriving at each point that the path's curvature
    implies for a bicycle of wheelbase L: atan(L kappa) (the first point takes the second's)."""
    k = curvature(np.asarray(poses, dtype=np.float64))
    if k.size == 0:
        return np.zeros(np.shape(poses)[0])
    steer = np.arctan(wheelbase_m * k)
    return np.r_[steer[0], steer]


def final_turn_radius(poses, segment_m: float = FINAL_SEGMENT_M) -> float:
    """Mean turning radius over the last ``segment_m`` of the path: arc length divided by
    the absolute net heading change over it (inf for a straight end)."""
    P = np.asarray(poses, dtype=np.float64)
    if P.shape[0] < 2:
        return math.inf
    ds = np.hypot(*np.diff(P[:, :2], axis=0).T)
    s = np.r_[0.0, np.cumsum(ds)]
    i0 = int(np.searchsorted(s, s[-1] - segment_m, side="right")) - 1
    i0 = max(0, min(i0, P.shape[0] - 2))
    dyaw = wrap_angle(np.diff(P[i0:, 2]))
    turn = abs(float(dyaw.sum()))
    arc = float(s[-1] - s[i0])
    return arc / turn if turn > 1e-9 else math.inf


def as_poses(path_like, spacing_m: float, wheelbase_m: float):
    """(poses (M, 3), gear (M,), steer (M,), resampled?) from a Path, an (N, 3) pose array
    (kept as given) or an (N, 2) polyline (resampled, heading from the tangent)."""
    if isinstance(path_like, Path):
        return (np.asarray(path_like.poses, dtype=np.float64), np.asarray(path_like.gear, dtype=np.float64),
                np.asarray(path_like.steer_rad, dtype=np.float64), False)
    a = np.asarray(path_like, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3) or a.shape[0] < 1:
        raise ConfigError(f"a path must be an adp_ti Path, (N, 3) poses or an (N, 2) polyline, "
                          f"got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError("path coordinates must be finite")
    if a.shape[1] == 3:
        poses = a.copy()
        resampled = False
    else:
        xy = resample_polyline(a, spacing_m)
        poses = np.column_stack([xy, tangent_heading(xy)])
        resampled = True
    return poses, np.ones(poses.shape[0]), implied_steer(poses, wheelbase_m), resampled


def score_path(evaluator, path_like, time_s: float | None = None, scoring_weights=None,
               final_segment_m: float = FINAL_SEGMENT_M) -> tuple[dict, Path]:
    """Score any planner's path with ``evaluator`` (an :class:`~adp_ti.evaluation.taichi_evaluator.Evaluator`
    or the NumPy one).  Returns (metrics, the scored :class:`~adp_ti.model.path.Path`).

    ``path_like``: an ADP :class:`Path` (its poses, gears and steering are kept), an
    (N, 3) pose array, or an (N, 2) polyline (resampled at the evaluator's sub-step spacing,
    heading from the tangent, forward gear, implied steering)."""
    veh = evaluator.vehicle
    poses, gear, steer, resampled = as_poses(path_like, evaluator.step_m, veh.wheelbase_m)
    ev = evaluator.evaluate_path(poses, gear, steer)
    path = Path.from_evaluation(ev, scoring_weights)
    m = path_metrics(path, scoring_weights, terrain=evaluator.terrain, wheelbase_m=veh.wheelbase_m)
    bad = ~ev.valid
    m["time_s"] = float(time_s) if time_s is not None else math.nan
    m["interference_points"] = int(bad.sum())
    m["interference_share"] = float(bad.mean()) if bad.size else 0.0
    counts = np.bincount(ev.reason.astype(np.int64), minlength=len(REASON_NAMES))
    for k, name in enumerate(REASON_NAMES):
        if k != R_OK:
            m[f"interference_{name}"] = int(counts[k])
    steer_abs = np.abs(steer)
    m["max_steer_deg"] = float(np.degrees(steer_abs.max())) if steer_abs.size else 0.0
    m["steer_over_limit_share"] = float(np.mean(steer_abs > veh.max_steer_rad + 1e-9)) if steer_abs.size else 0.0
    m["final_turn_radius_m"] = final_turn_radius(poses, final_segment_m)
    m.setdefault("min_hazard_dist_m", None)  # no hazard covers the path: nothing to measure
    m["resampled"] = resampled
    return m, path


def summarise(values) -> dict:
    """mean, std (n - 1), 95 % CI half-width (Student t), n over the finite values."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    n = int(v.size)
    if n == 0:
        return {"mean": math.nan, "std": math.nan, "ci95": math.nan, "n": 0}
    mean = float(v.mean())
    if n == 1:
        return {"mean": mean, "std": 0.0, "ci95": math.nan, "n": 1}
    from scipy import stats

    std = float(v.std(ddof=1))
    return {"mean": mean, "std": std, "ci95": float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)), "n": n}


def reason_map(evaluator, yaw_rad: float = 0.0, stride: int = 1) -> np.ndarray:
    """(H', W') int8 first rejection reason (``REASON_NAMES``; 0 = valid) of a vehicle whose
    rear axle sits on every ``stride``-th cell centre with heading ``yaw_rad``: where the
    vehicle model says the vehicle could not be."""
    t = evaluator.terrain
    if not (isinstance(stride, int) and stride >= 1):
        raise ConfigError(f"stride must be an integer >= 1, got {stride!r}")
    xs, ys = t.cell_centres()
    X, Y = np.meshgrid(xs[::stride], ys[::stride])
    poses = np.stack([X.ravel(), Y.ravel(), np.full(X.size, float(yaw_rad))], axis=1)
    return evaluator.evaluate_path(poses).reason.reshape(X.shape).astype(np.int8)
