"""The smoother after the search (docs/design.md, smoothing).

The search's path is a chain of constant-steering primitives: the steering jumps between
the lattice's angles every primitive, so the curvature is a staircase.  :func:`smooth`
turns each forward or reverse *piece* of the path (a maximal run of sub-steps in one
gear; the gear changes stay where the search put them) into a continuous steering profile
and keeps it only where the full vehicle model still accepts every pose and the weighted
cost does not rise:

* the profile is piecewise linear in arc length, one knot every ``knot_m`` (curvature
  continuous, the steering rate piecewise constant), the path its kinematic-bicycle
  rollout from the piece's first pose with the sub-steps' own lengths (the Euler steps of
  :func:`adp_ti.model.primitives.rollout_many`, so the lattice's own profile reproduces
  the search's poses);
* the knots minimise a least-squares sum (Gauss-Newton, analytic Jacobian, the end pose a
  linear equality constraint of each step): the steering rate (smoothness) and the
  distance of the knots' poses from the search's (the search's path is known valid: stay
  near it); every step is projected onto ``|steer| <= max_steer_rad`` and
  ``|d steer / ds| <= max_steer_rate_rad_per_m`` (a clip and a rate limiter), and a few
  minimum-norm steps close the end pose (the piece ends where the search's did: where
  pieces join, at the goal);
* every sub-step pose of the smoothed piece is re-evaluated with the planner's evaluator
  (collision, suspension, clearance, hazards: ``evaluate_path``) with one point of context
  on each side (the bump and steering-change terms of the first and last step); it is
  accepted only if every pose is valid, the steering and rate limits hold and the weighted
  cost (:func:`adp_ti.model.costs.step_costs`, the search's weights and reverse penalty)
  is at most the original's times ``1 + cost_tolerance``.  A piece that fails is retried
  once nearer the search's path (a ten times heavier deviation term), then in two halves
  (pinned at the middle pose); what still fails keeps the search's sub-steps.

:func:`smooth` returns the new :class:`~adp_ti.model.path.Path` and a
report (pieces, segments smoothed / kept and why, cost, smoothness and steering rate
before and after, time).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..model.costs import step_costs
from ..model.geometry import wrap_angle
from ..model.path import Path, steering_rate  # noqa: F401  (steering_rate re-exported)
from ..validation import fmt, is_finite


@dataclass(frozen=True)
class SmootherOptions:
    """Settings of :func:`smooth`.

    Attributes:
        knot_m: arc length between the steering profile's knots (m).
        segment_m: a piece is smoothed in segments of at most this length (40 m: about 41
            knots, below the sizes where OpenBLAS threads its products), one after the
            other (each pinned at the search's poses at its ends, its first steering rate
            taken from the previous segment's last steering): small least-squares problems,
            and a failing segment keeps only its own sub-steps.
        deviation_weight: weight of a knot's distance (m) from the search's pose, against
            the steering rate (rad/m).
        retry_deviation_weight: the same for the second attempt at a piece that failed.
        cost_tolerance: a smoothed piece may cost at most ``1 + cost_tolerance`` times the
            search's (0: the cost must not rise).
        segment_cost_tolerance: a segment of a piece may cost up to ``1 +
            segment_cost_tolerance`` times the search's when the piece as a whole keeps
            within ``cost_tolerance`` (else the whole piece keeps the search's sub-steps).
        iterations: Gauss-Newton iterations per attempt.
        min_steps: pieces of fewer sub-steps are kept as they are.
        split_depth: how many times a failing piece is halved and retried.
        end_tolerance_m, end_tolerance_rad: the largest end-pose error a smoothed piece
            may have before its last pose is set to the search's (else it is kept).
    """

    knot_m: float = 1.0
    segment_m: float = 40.0
    deviation_weight: float = 0.3
    retry_deviation_weight: float = 3.0
    cost_tolerance: float = 0.0
    segment_cost_tolerance: float = 0.01
    iterations: int = 2
    min_steps: int = 4
    split_depth: int = 1
    end_tolerance_m: float = 1e-3
    end_tolerance_rad: float = 1e-3

    def __post_init__(self):
        for name in ("knot_m", "segment_m", "deviation_weight", "retry_deviation_weight", "cost_tolerance",
                     "segment_cost_tolerance", "end_tolerance_m", "end_tolerance_rad"):
            v = getattr(self, name)
            zero_ok = name.endswith("cost_tolerance")
            ok = is_finite(v) and (v >= 0 if zero_ok else v > 0)
            if not ok:
                rule = ">= 0" if zero_ok else "> 0"
                raise ConfigError(f"SmootherOptions.{name} must be a finite number {rule}, got {fmt(v)}")
        for name, lo in (("iterations", 1), ("min_steps", 2), ("split_depth", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= 1000):
                raise ConfigError(f"SmootherOptions.{name} must be an integer in {lo}..1000, got {v!r}")


def _rollout(p0, d, ds, delta, L):
    """(n+1, 3) Euler rollout of a piece (position before turn, as rollout_many)."""
    n = delta.shape[0]
    mv = d * ds
    out = np.empty((n + 1, 3))
    out[0] = p0
    np.cumsum(mv * np.tan(delta) / L, out=out[1:, 2])
    out[1:, 2] += p0[2]
    yaw = out[:n, 2]
    np.cumsum(mv * np.cos(yaw), out=out[1:, 0])
    np.cumsum(mv * np.sin(yaw), out=out[1:, 1])
    out[1:, 0] += p0[0]
    out[1:, 1] += p0[1]
    return out


class _Piece:
    """One segment's least-squares problem."""

    def __init__(self, p0, target, d, ds, delta0, L, max_steer, max_rate, knot_m, w_dev, delta_prev):
        self.p0, self.target, self.d, self.ds, self.L = p0, target, d, ds, L
        n = ds.shape[0]
        self.n = n
        s = np.cumsum(ds)  # arc length at each step's end point (points 1..n)
        m = max(2, int(math.ceil(s[-1] / knot_m - 1e-9)) + 1)
        self.knot_s = np.linspace(s[0], s[-1], m)
        # delta = B theta: linear interpolation of the knots at each step's end
        idx = np.clip(np.searchsorted(self.knot_s, s, side="right") - 1, 0, m - 2)
        t = (s - self.knot_s[idx]) / np.maximum(self.knot_s[idx + 1] - self.knot_s[idx], 1e-12)
        B = np.zeros((n, m))
        B[np.arange(n), idx] = 1.0 - t
        B[np.arange(n), idx + 1] += t
        self.B = B
        # knots' poses: the step ends nearest each knot
        self.kp = np.clip(np.searchsorted(s, self.knot_s - 1e-9), 0, n - 1) + 1
        self.h = np.diff(self.knot_s)
        self.max_steer, self.max_rate = max_steer, max_rate
        self.w_dev, self.delta_prev = w_dev, delta_prev
        self.ds_prev = ds[0]
        self.theta0 = np.interp(self.knot_s, s, delta0)

    def _prepare(self):
        m, n = self.theta0.shape[0], self.n
        rows = m - 1 + (self.delta_prev is not None)
        R = np.zeros((rows, m))  # the steering rates, a linear map of the knots
        ar = np.arange(m - 1)
        R[ar, ar], R[ar, ar + 1] = -1.0 / self.h, 1.0 / self.h
        if self.delta_prev is not None:
            R[-1, 0] = 1.0 / self.ds_prev
        self.R = R
        self._step = self.max_rate * self.h * (1.0 - 1e-9)
        self.r0 = np.zeros(rows)
        if self.delta_prev is not None:
            self.r0[-1] = -self.delta_prev / self.ds_prev
        self.kk = np.r_[self.kp, n]
        self.mask = (np.arange(1, n + 1)[None, :] <= self.kk[:, None])

    def residuals(self, theta, with_jac=True, w_end=1e3):
        delta = self.B @ theta
        P = _rollout(self.p0, self.d, self.ds, delta, self.L)
        n, L, m = self.n, self.L, theta.shape[0]
        rate = self.R @ theta + self.r0
        over_r = np.abs(rate) - self.max_rate
        dev = (P[self.kp, :2] - self.target[self.kp - 1, :2]).ravel()
        e = P[n] - self.target[-1]
        e[2] = wrap_angle(e[2]) * L
        hw = 100.0
        r = np.concatenate([rate, hw * np.maximum(over_r, 0.0), self.w_dev * dev, w_end * e])
        if not with_jac:
            return r, P, delta
        # d p_k / d delta_j = c_j perp(p_k - p_{j-1}) for j <= k (steps j = 1..n, points 0..n)
        c = self.d * self.ds / (L * np.cos(delta) ** 2)
        Jhr = (hw * np.sign(rate) * (over_r > 0))[:, None] * self.R
        kk = self.kk
        cm = c[None, :] * self.mask
        Jx = -(P[kk, None, 1] - P[None, :n, 1]) * cm
        Jy = (P[kk, None, 0] - P[None, :n, 0]) * cm
        Jx_t, Jy_t = Jx @ self.B, Jy @ self.B
        K = self.kp.shape[0]
        Jdev = np.empty((2 * K, m))
        Jdev[0::2], Jdev[1::2] = Jx_t[:K], Jy_t[:K]
        Jend = np.vstack([Jx_t[K], Jy_t[K], L * (c @ self.B)])
        J = np.vstack([self.R, Jhr, self.w_dev * Jdev, w_end * Jend])
        return r, P, delta, J, Jend

    def _end(self, theta):
        """(end error (3,), its Jacobian (3, m)) of the knots ``theta``."""
        delta = self.B @ theta
        P = _rollout(self.p0, self.d, self.ds, delta, self.L)
        c = self.d * self.ds / (self.L * np.cos(delta) ** 2)
        n = self.n
        D = P[n, :2] - P[:n, :2]
        Jend = np.vstack([(-D[:, 1] * c) @ self.B, (D[:, 0] * c) @ self.B, self.L * (c @ self.B)])
        e = P[n] - self.target[-1]
        e[2] = wrap_angle(e[2]) * self.L
        return e, Jend

    def _project(self, theta):
        """``theta`` clipped to the steering limit and passed through a rate limiter
        (forward, from the previous segment's steering, then backward), so that every knot
        interval keeps ``|d steer / ds| <= max_rate``."""
        th = np.clip(theta, -self.max_steer, self.max_steer)
        step = self._step
        if self.delta_prev is not None:
            d0 = self.max_rate * self.ds_prev * (1.0 - 1e-9)
            th[0] = min(max(th[0], self.delta_prev - d0), self.delta_prev + d0)
        if np.all(np.abs(np.diff(th)) <= step):  # within the rate limit already
            return th
        for i in range(1, th.shape[0]):
            th[i] = min(max(th[i], th[i - 1] - step[i - 1]), th[i - 1] + step[i - 1])
        for i in range(th.shape[0] - 2, -1, -1):
            th[i] = min(max(th[i], th[i + 1] - step[i]), th[i + 1] + step[i])
        return th

    def solve(self, iterations):
        """Gauss-Newton steps on the least-squares sum with the end pose as a linear
        equality constraint (the KKT system of each linearisation), each step projected
        onto the steering and rate limits; then minimum-norm steps on the end error alone
        (the projection may have moved it)."""
        self._prepare()
        theta = self.theta0.copy()
        m = theta.shape[0]
        K = np.zeros((m + 3, m + 3))
        rhs = np.empty(m + 3)
        for _ in range(iterations):
            r, P, delta, J, Jend = self.residuals(theta, w_end=0.0)
            e = P[self.n] - self.target[-1]
            e[2] = wrap_angle(e[2]) * self.L
            A = J.T @ J
            K[:m, :m] = A
            K[np.arange(m), np.arange(m)] += 1e-4 * np.diag(A) + 1e-9
            K[:m, m:], K[m:, :m] = Jend.T, Jend
            rhs[:m], rhs[m:] = -(J.T @ r), -e
            try:
                step = np.linalg.solve(K, rhs)[:m]
            except np.linalg.LinAlgError:
                break
            theta = self._project(theta + step)  # |steer| <= max, the rate limit
            if np.abs(step).max() < 1e-6:
                break
        # close the end pose: minimum-norm Gauss-Newton steps on its error alone
        delta = self.B @ theta
        P = _rollout(self.p0, self.d, self.ds, delta, self.L)
        e = P[self.n] - self.target[-1]
        e[2] = wrap_angle(e[2]) * self.L
        if np.abs(e).max() < 1e-6:  # closed already: no Jacobian needed
            return P, delta, theta
        for _ in range(4):
            e, Jend = self._end(theta)
            if np.abs(e).max() < 1e-6:
                break
            free = np.abs(theta) < self.max_steer - 1e-12  # knots at the steering limit stay there
            if free.sum() < 3:
                break
            Jf = Jend[:, free]
            try:
                theta[free] -= Jf.T @ np.linalg.solve(Jf @ Jf.T, e)
            except np.linalg.LinAlgError:
                break
            theta = self._project(theta)
        delta = self.B @ theta
        P = _rollout(self.p0, self.d, self.ds, delta, self.L)
        return P, delta, theta


def _smoothness(poses) -> float:
    from ..model.path import curvature

    dk = np.diff(curvature(poses))
    return float(np.var(dk)) if dk.size else 0.0


def smooth(evaluator, vehicle, pe, weights, reverse_penalty: float = 1.0,
           options: SmootherOptions | None = None, _check=None):
    """Smooth the path ``pe`` (a :class:`~adp_ti.model.path.Path` of the
    search's path at sub-step spacing, every pose valid).  Returns (Path, report
    dict).  ``_check`` (tests): a function (start, end, candidate poses) -> poses that may
    alter a candidate before it is evaluated (to hand the smoother an invalid piece)."""
    opt = options or SmootherOptions()
    t0 = time.perf_counter()
    w = np.asarray(weights, dtype=np.float64)
    poses = np.array(pe.poses, dtype=np.float64)
    gear = np.array(pe.gear, dtype=np.float64)
    steer = np.array(pe.steer_rad, dtype=np.float64)
    M = poses.shape[0]
    L = vehicle.wheelbase_m
    max_steer = vehicle.max_steer_rad
    max_rate = vehicle.max_steer_rate_rad_per_m
    cost_before = float(step_costs(pe.terms, w, pe.gear, reverse_penalty).sum())
    report = {
        "pieces": 0, "segments_smoothed": 0, "segments_kept": 0, "segments_straight": 0, "kept_reasons": {},
        "cost_before": cost_before, "cost_after": cost_before,
        "smoothness_before": _smoothness(poses), "smoothness_after": _smoothness(poses),
        "max_steer_rate_before": float(steering_rate(poses, steer, gear).max(initial=0.0)),
        "max_steer_rate_after": None, "steer_rate_limit": float(max_rate), "time_s": 0.0,
    }
    if M < 3:
        report["max_steer_rate_after"] = report["max_steer_rate_before"]
        report["time_s"] = time.perf_counter() - t0
        return pe, report
    # pieces: maximal runs of steps 1..M-1 in one gear
    g = gear[1:]
    cuts = np.flatnonzero(g[1:] != g[:-1]) + 1
    bounds = np.r_[0, cuts, g.size]
    # the current path's per-point state (terms updated as windows are accepted)
    terms = np.array(pe.terms, dtype=np.float64)
    state = {"reason": np.array(pe.reason), "z": np.array(pe.z_m), "pitch": np.array(pe.pitch_rad),
             "roll": np.array(pe.roll_rad), "forces": np.array(pe.forces_n),
             "clear": np.array(pe.clearance_m), "dist": np.array(pe.obstacle_dist_m)}

    accepted = []  # (a, b, cost change) of the current piece's smoothed segments

    def keep(why):
        report["segments_kept"] += 1
        report["kept_reasons"][why] = report["kept_reasons"].get(why, 0) + 1

    def attempt(a, b, w_dev, depth, retried=False):
        """Smooth points a..b (steps arriving at a..b, a >= 1) pinned at poses a-1 and b."""
        n = b - a + 1
        if n < opt.min_steps:
            keep("short")
            return
        first = a - 1 if (a >= 2 and gear[a - 1] == gear[a]) else a
        if np.all(steer[first:b + 1] == steer[a]):
            report["segments_straight"] += 1  # one steering angle throughout: nothing to smooth
            return
        d = float(gear[a])
        ds = np.hypot(*np.diff(poses[a - 1:b + 1, :2], axis=0).T)
        delta_prev = steer[a - 1] if (a >= 2 and gear[a - 1] == gear[a]) else None
        prob = _Piece(poses[a - 1], poses[a:b + 1], d, ds, steer[a:b + 1], L, max_steer, max_rate,
                      opt.knot_m, w_dev, delta_prev)
        P, delta, theta = prob.solve(opt.iterations)
        why = _verdict(P, delta, theta, delta_prev, prob, b)
        if why is None:
            P = P.copy()
            P[-1] = poses[b]
            if _check is not None:
                P = np.array(_check(a, b, P), dtype=np.float64)
            lo, hi = a - 1, min(b + 1, M - 1)
            win = np.concatenate([poses[lo:a], P[1:], poses[b + 1:hi + 1]])
            wst = np.concatenate([steer[lo:a], delta, steer[b + 1:hi + 1]])
            wg = gear[lo:hi + 1]
            ev = evaluator.evaluate_path(win, wg, wst)
            if not bool(np.all(ev.reason[1:] == 0)):
                why = "invalid"
            else:
                old = step_costs(terms[lo + 1:hi + 1], w, gear[lo + 1:hi + 1], reverse_penalty).sum()
                new = step_costs(ev.terms[1:], w, wg[1:], reverse_penalty).sum()
                if new > old * (1.0 + opt.segment_cost_tolerance) + 1e-6 * abs(old):
                    why = "cost"
                else:
                    poses[a:b + 1] = P[1:]
                    steer[a:b + 1] = delta
                    sl = slice(lo + 1, hi + 1)
                    terms[sl] = ev.terms[1:]
                    for key, arr in (("reason", ev.reason), ("z", ev.z_m), ("pitch", ev.pitch_rad),
                                     ("roll", ev.roll_rad), ("forces", ev.forces_n),
                                     ("clear", ev.clearance_m), ("dist", ev.obstacle_dist_m)):
                        state[key][sl] = arr[1:]
                    report["segments_smoothed"] += 1
                    accepted.append((a, b, new - old))
                    return
        if why in ("invalid", "cost") and not retried:
            return attempt(a, b, opt.retry_deviation_weight, depth, True)
        if depth < opt.split_depth and n >= 2 * opt.min_steps:
            mid = a + n // 2
            attempt(a, mid, opt.deviation_weight, depth + 1)
            attempt(mid + 1, b, opt.deviation_weight, depth + 1)
            return
        keep(why)

    def _verdict(P, delta, theta, delta_prev, prob, b):
        if not (np.all(np.isfinite(P)) and np.all(np.isfinite(delta))):
            return "diverged"
        e = P[-1] - poses[b]
        if math.hypot(e[0], e[1]) > opt.end_tolerance_m or abs(wrap_angle(e[2])) > opt.end_tolerance_rad:
            return "end pose"
        if np.abs(delta).max() > max_steer + 1e-9:
            return "steering"
        rate = np.abs(np.diff(theta)) / prob.h
        if delta_prev is not None:
            rate = np.r_[rate, abs(theta[0] - delta_prev) / prob.ds_prev]
        if rate.max(initial=0.0) > max_rate * (1.0 + 1e-6):
            return "steering rate"
        return None

    for k in range(bounds.size - 1):
        a, b = int(bounds[k]) + 1, int(bounds[k + 1])  # points a..b arrive by this piece's steps
        report["pieces"] += 1
        length = float(np.hypot(*np.diff(poses[a - 1:b + 1, :2], axis=0).T).sum())
        nseg = max(1, int(math.ceil(length / opt.segment_m - 1e-9)))
        edges = np.linspace(a - 1, b, nseg + 1).round().astype(int)
        hi = min(b + 1, M - 1)
        before = step_costs(terms[a:hi + 1], w, gear[a:hi + 1], reverse_penalty).sum()
        done = report["segments_smoothed"]
        accepted.clear()
        for lo_, hi_ in zip(edges[:-1], edges[1:]):
            if hi_ > lo_:
                attempt(int(lo_) + 1, int(hi_), opt.deviation_weight, 0)
        limit = before * (1.0 + opt.cost_tolerance) + 1e-6 * abs(before)
        after = step_costs(terms[a:hi + 1], w, gear[a:hi + 1], reverse_penalty).sum()
        if report["segments_smoothed"] > done and after > limit:
            # the piece as a whole costs more: first the segments that cost more go back to
            # the search's sub-steps, then, if the piece still costs more, all of them
            for back in ([s_ for s_ in accepted if s_[2] > 0], accepted):
                for a_, b_, _ in back:
                    poses[a_:b_ + 1], steer[a_:b_ + 1] = pe.poses[a_:b_ + 1], pe.steer_rad[a_:b_ + 1]
                ev = evaluator.evaluate_path(poses[a - 1:hi + 1], gear[a - 1:hi + 1], steer[a - 1:hi + 1])
                sl = slice(a, hi + 1)
                terms[sl] = ev.terms[1:]
                for key, arr in (("reason", ev.reason), ("z", ev.z_m), ("pitch", ev.pitch_rad),
                                 ("roll", ev.roll_rad), ("forces", ev.forces_n),
                                 ("clear", ev.clearance_m), ("dist", ev.obstacle_dist_m)):
                    state[key][sl] = arr[1:]
                n_back = len(back)
                report["segments_smoothed"] -= n_back
                report["segments_kept"] += n_back
                report["kept_reasons"]["piece cost"] = report["kept_reasons"].get("piece cost", 0) + n_back
                after = step_costs(terms[a:hi + 1], w, gear[a:hi + 1], reverse_penalty).sum()
                if after <= limit and bool(np.all(ev.reason[1:] == 0)):
                    break
                if back is not accepted:  # the rest go back too: do not count them twice
                    accepted[:] = [s_ for s_ in accepted if s_[2] <= 0]
    ds_all = np.zeros(M)
    ds_all[1:] = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    out = Path(poses=poses, gear=gear, steer_rad=steer, ds_m=ds_all,
               reason=state["reason"].astype(np.int8), z_m=state["z"], pitch_rad=state["pitch"],
               roll_rad=state["roll"], forces_n=state["forces"], clearance_m=state["clear"],
               obstacle_dist_m=state["dist"], terms=terms)
    report["cost_after"] = float(step_costs(terms, w, gear, reverse_penalty).sum())
    report["smoothness_after"] = _smoothness(poses)
    report["max_steer_rate_after"] = float(steering_rate(poses, steer, gear).max(initial=0.0))
    report["time_s"] = time.perf_counter() - t0
    return out, report

