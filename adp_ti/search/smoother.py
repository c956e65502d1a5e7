"""The smoother after the search (docs/design.md, smoothing).

The search's path is a chain of constant-steering primitives: the steering jumps between
the lattice's angles every primitive, so the curvature is a staircase.  :func:`smooth`
turns each forward or reverse *piece* of the path (a maximal run of sub-steps in one
gear; the gear changes stay where the search put them) into a continuous steering profile
and keeps it only where the full vehicle model still accepts every pose, the steering and
steering-rate limits hold and the weighted cost does not rise:

* a piece is cut into segments of at most ``segment_m`` at *joins*: points amid a run of
  one steering angle, where the smoothed segments keep the search's pose and steering, so
  that every segment is checked and costed on its own (a point's cost terms need only the
  point before it);
* each segment's profile is piecewise linear in arc length, one knot every ``knot_m``
  (curvature continuous, the steering rate piecewise constant), the path its
  kinematic-bicycle rollout from the segment's first pose with the sub-steps' own lengths
  (the Euler steps of :func:`adp_ti.model.primitives.rollout_many`);
* the knots minimise a least-squares sum by Gauss-Newton steps with the analytic Jacobian
  and the end pose a linear equality constraint of each step: the steering rate
  (smoothness), the steering itself (cornering costs) and the distance of the knots'
  poses from the search's (the search's path is known valid: stay near it).  The limits
  are constraints of each step: a knot the step would take past ``max_steer_rad`` is held
  at it, a rate it would take past ``max_steer_rate_rad_per_m`` is held at the limit (both
  found by re-solving), then the step is projected onto both (a clip and a rate limiter);
  a few minimum-norm steps close the end pose;
* all segments of a path are solved together (padded arrays: one set of NumPy calls),
  their rollouts checked for the limits and the end pose at once, and every sub-step pose
  of all candidates re-evaluated by the planner's evaluator in one call (collision,
  suspension, clearance, hazards: ``evaluate_path``).  A segment is accepted only if every
  pose is valid, the limits hold and its weighted cost (:func:`adp_ti.model.costs.step_costs`,
  the search's weights and reverse penalty) is at most ``1 + segment_cost_tolerance``
  times the search's; one that fails is tried again nearer the search's path (a ten times
  heavier deviation term) and in two halves (both weights); what still fails keeps the
  search's sub-steps.  The path's cost may not rise (``cost_tolerance``): the costliest
  accepted segments go back first;
* steps that still break the steering-rate limit (in kept segments: the lattice's jumps of
  20 degrees and more) are smoothed in short *windows* around them (the path's own poses
  and steering pinned at their ends, widths ``rate_window_m`` times
  ``rate_window_scales``), the narrowest that passes the same checks, cheapest first,
  while the path's cost stays within the budget; a jump no window fixes stays and is
  counted.

:func:`smooth` returns the new :class:`~adp_ti.model.path.Path` and a report (pieces,
segments smoothed / kept and why, rate windows taken / refused and why, cost, smoothness,
the largest steering rate and the steps over the rate limit before and after, time).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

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
        segment_m: a piece is smoothed in segments of about this length at most (40 m:
            about 41 knots), pinned at the search's pose and steering at their joins: small
            least-squares problems, all solved together, and a failing segment keeps only
            its own sub-steps.
        deviation_weight: weight of a knot's distance (m) from the search's pose, against
            the steering rate (rad/m).
        retry_deviation_weight: the same for the second attempt at a segment that failed
            (and for the steering-rate windows).
        steer_weight: weight of the steering angle (rad, per metre of knot spacing)
            against the steering rate: it keeps the smoothed profile from turning more
            than it must (the cornering cost).
        cost_tolerance: the smoothed path may cost at most ``1 + cost_tolerance`` times
            the search's (0: the cost must not rise).
        segment_cost_tolerance: a segment may cost up to ``1 + segment_cost_tolerance``
            times the search's while the path as a whole keeps within ``cost_tolerance``
            (the costliest segments go back first where it does not).
        rate_window_m: the least half width (m) of a window around a step over the
            steering-rate limit that the smoother leaves (each jump also gets 1.5 times
            the length it needs at the limit).
        rate_window_scales: the window widths tried (multiples of the half width; the
            narrowest that passes is taken).
        iterations: Gauss-Newton iterations per attempt.
        min_steps: segments of fewer sub-steps are kept as they are.
        split_depth: how many times a failing segment is halved and retried.
        end_tolerance_m, end_tolerance_rad: the largest end-pose error a smoothed segment
            may have before its last pose is set to the search's (else it is kept).
    """

    knot_m: float = 1.0
    segment_m: float = 40.0
    deviation_weight: float = 0.3
    retry_deviation_weight: float = 3.0
    steer_weight: float = 1.0
    cost_tolerance: float = 0.0
    segment_cost_tolerance: float = 0.01
    rate_window_m: float = 2.0
    rate_window_scales: tuple = (1.0, 2.0, 4.0)
    iterations: int = 2
    min_steps: int = 4
    split_depth: int = 1
    end_tolerance_m: float = 1e-3
    end_tolerance_rad: float = 1e-3

    def __post_init__(self):
        for name in ("knot_m", "segment_m", "deviation_weight", "retry_deviation_weight", "steer_weight",
                     "cost_tolerance", "segment_cost_tolerance", "rate_window_m", "end_tolerance_m",
                     "end_tolerance_rad"):
            v = getattr(self, name)
            zero_ok = name.endswith("cost_tolerance") or name == "steer_weight"
            ok = is_finite(v) and (v >= 0 if zero_ok else v > 0)
            if not ok:
                rule = ">= 0" if zero_ok else "> 0"
                raise ConfigError(f"SmootherOptions.{name} must be a finite number {rule}, got {fmt(v)}")
        sc = self.rate_window_scales
        if not (isinstance(sc, tuple) and 1 <= len(sc) <= 8 and all(is_finite(x) and x > 0 for x in sc)):
            raise ConfigError(f"SmootherOptions.rate_window_scales must be a tuple of 1 to 8 finite numbers > 0, "
                              f"got {sc!r}")
        for name, lo in (("iterations", 1), ("min_steps", 2), ("split_depth", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= 1000):
                raise ConfigError(f"SmootherOptions.{name} must be an integer in {lo}..1000, got {v!r}")


class _Batch:
    """Segment problems solved together: padded arrays, one set of NumPy calls for all.

    Each item: the pinned start pose ``p0``, the search's poses ``target`` (n, 3) of its
    points, its gear ``d``, step lengths ``ds`` (n,), the search's steering ``delta0`` (n,),
    the deviation weight, the previous step's steering ``prev`` (None at a piece's start:
    no rate bound on the first step) and ``pin``, the steering its last step must keep
    (None at a piece's end).  Padding: steps of length 0 (no motion, no Jacobian) and
    knots held at 0."""

    HINGE = 100.0
    CLOSE = 6  # end-closing steps
    CLOSED = 1e-4  # an end error (m, and rad times the wheelbase) below this is closed
    SMOOTH_STEPS = 2  # half width of the starting profile's moving average (steps)
    ACTIVE = 3  # active-set passes of a Gauss-Newton step

    def __init__(self, items, L, max_steer, max_rate, knot_m, w_steer=0.0):
        nb = len(items)
        self.w2_steer = w_steer ** 2 * knot_m
        ns = np.array([it[3].shape[0] for it in items])
        N = int(ns.max())
        self.nb, self.N, self.ns, self.L = nb, N, ns, L
        self.max_steer, self.max_rate = max_steer, max_rate
        real = np.arange(N)[None, :] < ns[:, None]
        ds = np.zeros((nb, N))
        delta0 = np.zeros((nb, N))
        target = np.zeros((nb, N, 3))
        for b, it in enumerate(items):
            ds[b, :ns[b]], delta0[b, :ns[b]], target[b, :ns[b]] = it[3], it[4], it[1]
        s = np.cumsum(ds, axis=1)  # arc length at each step's end
        s0, s1 = s[:, 0], s[np.arange(nb), ns - 1]
        ms = np.maximum(2, np.ceil((s1 - s0) / knot_m - 1e-9).astype(np.int64) + 1)
        Mk = int(ms.max())
        self.Mk, self.ms = Mk, ms
        ar = np.arange(Mk)
        kreal = ar[None, :] < ms[:, None]
        ks = s0[:, None] + (s1 - s0)[:, None] * np.minimum(ar[None, :] / (ms - 1)[:, None], 1.0)
        ks = np.where(ar[None, :] >= (ms - 1)[:, None], s1[:, None], ks)  # the last knot at the end exactly
        s_pad = np.where(real, s, np.inf)
        # each step's knot interval (linear interpolation at the step's end)
        idx = (ks[:, None, :] <= s[:, :, None]).sum(axis=2) - 1
        idx = np.clip(idx, 0, (ms - 2)[:, None])
        bi = np.arange(nb)[:, None]
        k_lo, k_hi = ks[bi, idx], ks[bi, idx + 1]
        t = np.where(real, (s - k_lo) / np.maximum(k_hi - k_lo, 1e-12), 0.0)
        idx = np.where(real, idx, 0)
        self.idx, self.t, self.bi = idx, t, bi
        B = np.zeros((nb, N, Mk))
        ji = np.arange(N)[None, :]
        B[bi, ji, idx] = np.where(real, 1.0 - t, 0.0)
        B[bi, ji, idx + 1] += t
        self.B = B
        # the knots' poses: the step ends nearest each knot (index into the rollout)
        kp = (s_pad[:, None, :] < (ks - 1e-9)[:, :, None]).sum(axis=2)
        kp = np.minimum(kp, (ns - 1)[:, None]) + 1
        kp = np.where(kreal, kp, ns[:, None])
        self.kk = np.concatenate([kp, ns[:, None]], axis=1)  # (nb, Mk+1): knots, then the end
        self.wk = np.where(kreal, np.array([it[5] for it in items])[:, None], 0.0)
        self.tgt = target[bi, np.maximum(kp - 1, 0), :2]
        h = np.where(kreal[:, 1:], np.diff(ks, axis=1), 1.0)
        self.h = h
        # the start: the search's steering through a centred moving average (the jumps
        # become ramps near the rate limit, the heading about kept), at the knots
        theta0 = np.zeros((nb, Mk))
        hwin = self.SMOOTH_STEPS
        box = np.full(2 * hwin + 1, 1.0 / (2 * hwin + 1))
        for b, it in enumerate(items):
            d0 = delta0[b, :ns[b]]
            if hwin:
                left = d0[0] if it[6] is None else it[6]
                right = d0[-1]
                d0 = np.convolve(np.concatenate([np.full(hwin, left), d0, np.full(hwin, right)]), box, mode="valid")
            theta0[b, :ms[b]] = np.interp(ks[b, :ms[b]], s[b, :ns[b]], d0)
        self.p0 = np.array([it[0] for it in items], dtype=np.float64)
        self.d = np.array([it[2] for it in items], dtype=np.float64)
        self.tgt_end = target[np.arange(nb), ns - 1]
        self.has_prev = np.array([it[6] is not None for it in items])
        self.prev = np.array([0.0 if it[6] is None else it[6] for it in items])
        self.has_pin = np.array([it[7] is not None for it in items])
        fixed = ~kreal
        fixval = np.zeros((nb, Mk))
        pb = np.flatnonzero(self.has_pin)
        fixed[pb, ms[pb] - 1] = True
        fixval[pb, ms[pb] - 1] = theta0[pb, ms[pb] - 1] = [items[b][7] for b in pb]
        self.theta0, self.fixed, self.fixval = theta0, fixed, fixval
        self.ds, self.ds_prev = ds, ds[:, 0]
        self.rv = kreal[:, 1:]  # real knot intervals
        # rates R theta + r0: the Mk-1 knot intervals, then the first step from the previous steering
        R = np.zeros((nb, Mk, Mk))
        a1 = np.arange(Mk - 1)
        R[:, a1, a1] = np.where(self.rv, -1.0 / h, 0.0)
        R[:, a1, a1 + 1] = np.where(self.rv, 1.0 / h, 0.0)
        R[:, Mk - 1, 0] = np.where(self.has_prev, 1.0 / self.ds_prev, 0.0)
        self.R = R
        self.r0 = np.zeros((nb, Mk))
        self.r0[:, Mk - 1] = np.where(self.has_prev, -self.prev / self.ds_prev, 0.0)
        # the limiter keeps a margin: the last pose is then set to the search's (an error
        # under end_tolerance_m), and the last step's length may change by as much
        self.lim = max_rate * (1.0 - 5e-3)
        self.step = self.lim * h

    def rollout(self, theta):
        th_lo = theta[self.bi, self.idx]
        th_hi = theta[self.bi, self.idx + 1]
        delta = (1.0 - self.t) * th_lo + self.t * th_hi  # exact at a knot
        mv = self.d[:, None] * self.ds
        nb, N = mv.shape
        P = np.empty((nb, N + 1, 3))
        P[:, 0] = self.p0
        np.cumsum(mv * np.tan(delta) / self.L, axis=1, out=P[:, 1:, 2])
        P[:, 1:, 2] += self.p0[:, 2:3]
        yaw = P[:, :N, 2]
        np.cumsum(mv * np.cos(yaw), axis=1, out=P[:, 1:, 0])
        np.cumsum(mv * np.sin(yaw), axis=1, out=P[:, 1:, 1])
        P[:, 1:, 0] += self.p0[:, 0:1]
        P[:, 1:, 1] += self.p0[:, 1:2]
        return P, delta

    def _c(self, delta):
        return self.d[:, None] * self.ds / (self.L * np.cos(delta) ** 2)

    def _end(self, P):
        e = P[:, self.N] - self.tgt_end
        e[:, 2] = wrap_angle(e[:, 2]) * self.L
        return e

    def _jend(self, P, c):
        """(nb, 3, Mk) Jacobian of the end pose: d p_N / d delta_j = c_j perp(p_N - p_(j+1))
        (step j turns the heading that the steps after it drive on)."""
        N = self.N
        D = P[:, N:N + 1, :2] - P[:, 1:, :2]
        rows = np.stack([-D[:, :, 1] * c, D[:, :, 0] * c, self.L * c], axis=1)  # (nb, 3, N)
        return rows @ self.B

    def project(self, theta):
        """Clip to the steering limit, keep the fixed knots, and pass rows that break the
        rate limit through a rate limiter (forward from the previous steering, back from
        the pinned end)."""
        th = np.clip(theta, -self.max_steer, self.max_steer)
        th[self.fixed] = self.fixval[self.fixed]
        d0 = self.lim * self.ds_prev
        hp = self.has_prev
        th[hp, 0] = np.clip(th[hp, 0], (self.prev - d0)[hp], (self.prev + d0)[hp])
        bad = ((np.abs(th[:, 1:] - th[:, :-1]) > self.step) & self.rv).any(axis=1)
        for b in np.flatnonzero(bad):
            m = int(self.ms[b])
            t = th[b, :m].tolist()
            st = self.step[b, :m - 1].tolist()
            for i in range(1, m):
                t[i] = min(max(t[i], t[i - 1] - st[i - 1]), t[i - 1] + st[i - 1])
            if self.has_pin[b]:
                t[m - 1] = self.fixval[b, m - 1]
            for i in range(m - 2, -1, -1):
                t[i] = min(max(t[i], t[i + 1] - st[i]), t[i + 1] + st[i])
            th[b, :m] = t
        return th

    def solve(self, iterations):
        """Gauss-Newton steps on the least-squares sum (steering rates, their excess over
        the limit, the knots' distance from the search's poses) with the end pose a
        linear equality constraint (the KKT system of each linearisation), each step
        projected onto the limits; then minimum-norm steps on the end error alone.
        Returns (P (nb, N+1, 3), delta (nb, N)); an item whose system was singular has
        NaN poses."""
        nb, Mk, N = self.nb, self.Mk, self.N
        theta = self.theta0.copy()
        hw2 = self.HINGE ** 2
        K = np.zeros((nb, Mk + 3, Mk + 3))
        rhs = np.zeros((nb, Mk + 3))
        ii = np.arange(Mk)
        fb, fi = np.nonzero(self.fixed)
        ok = np.ones(nb, dtype=bool)
        kk, bi = self.kk, self.bi
        for _ in range(iterations):
            P, delta = self.rollout(theta)
            c = self._c(delta)
            rate = _mv(self.R, theta) + self.r0
            over = np.maximum(np.abs(rate) - self.max_rate, 0.0)
            # d p_k / d theta = sum_{j<k} c_j perp(p_k - p_(j+1)) B_j: prefix sums over the steps
            cB = c[:, :, None] * self.B
            C = np.zeros((nb, N + 1, Mk))
            CX, CY = np.zeros_like(C), np.zeros_like(C)
            np.cumsum(cB, axis=1, out=C[:, 1:])
            np.cumsum(P[:, 1:, 0:1] * cB, axis=1, out=CX[:, 1:])
            np.cumsum(P[:, 1:, 1:2] * cB, axis=1, out=CY[:, 1:])
            Ck = C[bi, kk]
            Pk = P[bi, kk]  # (nb, Mk+1, 3)
            Jx = CY[bi, kk] - Pk[:, :, 1:2] * Ck
            Jy = Pk[:, :, 0:1] * Ck - CX[bi, kk]
            wk = self.wk[:, :, None]
            J = np.concatenate([np.sqrt(1.0 + hw2 * (over > 0))[:, :, None] * self.R,
                                wk * Jx[:, :Mk], wk * Jy[:, :Mk]], axis=1)
            dev = wk * (Pk[:, :Mk, :2] - self.tgt)
            u = rate + hw2 * np.sign(rate) * over
            A = np.swapaxes(J, 1, 2) @ J
            g = _tv(self.R, u) + _tv(J[:, Mk:2 * Mk], dev[:, :, 0]) + _tv(J[:, 2 * Mk:], dev[:, :, 1])
            Jend = np.stack([Jx[:, Mk], Jy[:, Mk], self.L * C[:, N]], axis=1)
            A[:, ii, ii] += self.w2_steer
            g += self.w2_steer * theta
            K[:, :Mk, :Mk] = A
            K[:, ii, ii] += 1e-4 * A[:, ii, ii] + 1e-9
            K[:, :Mk, Mk:] = np.swapaxes(Jend, 1, 2)
            K[:, Mk:, :Mk] = Jend
            rhs[:, :Mk], rhs[:, Mk:] = -g, -self._end(P)
            # fixed knots (padding, a pinned end): their step is known
            K[fb, fi, :] = 0.0
            K[fb, fi, fi] = 1.0
            rhs[fb, fi] = self.fixval[fb, fi] - theta[fb, fi]
            step = _solve(K, rhs, ok)[:, :Mk]
            # the limits the step would break hold it (up to ACTIVE passes): a knot the step
            # would take past the steering limit stays at it, a rate it would take past the
            # limit is held there by a stiff spring
            hit_r = np.zeros((nb, Mk), dtype=bool)
            hit_s = np.zeros((nb, Mk), dtype=bool)
            rmask = np.concatenate([self.rv, self.has_prev[:, None]], axis=1)
            for _pass in range(self.ACTIVE):
                new = theta + step
                rnew = _mv(self.R, new) + self.r0
                add_r = (np.abs(rnew) > self.lim * (1 + 1e-6)) & rmask & ~hit_r
                add_s = (np.abs(new) > self.max_steer * (1 + 1e-9)) & ~self.fixed & ~hit_s
                # at least three knots stay free (the end pose has three conditions)
                add_s &= ((~(self.fixed | hit_s | add_s)).sum(axis=1) >= 3)[:, None]
                if not (add_r.any() or add_s.any()):
                    break
                if _pass == 0:
                    tr = np.zeros((nb, Mk))
                    ts = np.zeros((nb, Mk))
                tr = np.where(add_r, np.sign(rnew) * self.lim, tr)  # the rate it is held at
                ts = np.where(add_s, np.sign(new) * self.max_steer, ts)
                hit_r |= add_r
                hit_s |= add_s
                wr = hw2 * hit_r
                K2 = K.copy()
                # R' diag(wr) R: tridiagonal (a knot interval's rate couples its two knots)
                a_ = wr[:, :Mk - 1] * self.rv / self.h ** 2
                dg = np.zeros((nb, Mk))
                dg[:, :-1] += a_
                dg[:, 1:] += a_
                dg[:, 0] += np.where(self.has_prev, wr[:, Mk - 1] / self.ds_prev ** 2, 0.0)
                K2[:, ii, ii] += dg
                K2[:, ii[:-1], ii[1:]] -= a_
                K2[:, ii[1:], ii[:-1]] -= a_
                rhs2 = rhs.copy()
                rhs2[:, :Mk] -= _tv(self.R, wr * (rate - tr))
                hb, hi_ = np.nonzero(self.fixed | hit_s)
                K2[hb, hi_, :] = 0.0
                K2[hb, hi_, hi_] = 1.0
                rhs2[hb, hi_] = np.where(self.fixed, self.fixval, ts)[hb, hi_] - theta[hb, hi_]
                ok2 = np.ones(nb, dtype=bool)
                step2 = _solve(K2, rhs2, ok2)[:, :Mk]
                step = np.where(ok2[:, None], step2, step)  # a singular pass keeps the last step
            theta = self.project(theta + step)
            if np.abs(step).max() < 1e-6:
                break
        # close the end pose: minimum-norm Gauss-Newton steps on its error alone (a knot at
        # the steering limit takes part only where the step moves it back inside); a step
        # that leaves a larger error (the projection undid it) is halved
        P, delta = self.rollout(theta)
        e = self._end(P)
        err = np.abs(e).max(axis=1)
        alpha = np.ones(nb)
        eye3 = np.eye(3)
        for _ in range(self.CLOSE):
            todo = (err >= self.CLOSED) & (alpha >= 0.125)  # a row whose steps keep failing is left
            if not todo.any():
                break
            Jend = self._jend(P, self._c(delta))
            free = ~self.fixed & todo[:, None]
            held = np.zeros((nb, Mk))  # the steps of the knots held at the steering limit
            target = alpha[:, None] * e
            for _pass in range(self.ACTIVE):
                Jf = Jend * free[:, None, :]
                S = Jf @ np.swapaxes(Jf, 1, 2)
                sing = ~todo | (free.sum(axis=1) < 3)
                S[sing] = eye3
                S += 1e-12 * eye3
                rest = target + _mv(Jend, held)  # what the free knots still have to close
                x = _solve3(S, np.where(sing[:, None], 0.0, rest))
                step = held - _tv(Jf, x)
                # a knot the step takes past the limit goes to the limit and is held there
                out = free & (np.abs(theta + step) > self.max_steer) & (step * np.sign(theta + step) > 0)
                out &= ((free & ~out).sum(axis=1) >= 3)[:, None]
                if not out.any():
                    break
                held = np.where(out, np.sign(theta + step) * self.max_steer - theta, held)
                free &= ~out
            new = self.project(theta + step)
            P2, d2 = self.rollout(new)
            e2 = self._end(P2)
            err2 = np.abs(e2).max(axis=1)
            better = todo & (err2 < err)
            alpha = np.where(todo & ~better, 0.5 * alpha, np.minimum(1.0, 2.0 * alpha))
            theta = np.where(better[:, None], new, theta)
            P = np.where(better[:, None, None], P2, P)
            delta = np.where(better[:, None], d2, delta)
            e = np.where(better[:, None], e2, e)
            err = np.where(better, err2, err)
        P[~ok] = np.nan
        return P, delta


def _mv(M, x):
    """(nb, i) ``M @ x`` per item (M (nb, i, j), x (nb, j))."""
    return (M @ x[:, :, None])[:, :, 0]


def _tv(M, x):
    """(nb, j) ``M.T @ x`` per item (M (nb, i, j), x (nb, i))."""
    return (x[:, None, :] @ M)[:, 0, :]


def _solve3(S, e):
    """(nb, 3) solutions of the 3 x 3 systems ``S x = e`` (Cramer's rule; the callers keep
    S well conditioned: identity where nothing is solved, a small ridge otherwise)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = np.moveaxis(S, (1, 2), (0, 1))
    # the inverse's columns are the rows' cross products over the determinant
    bc = np.stack([b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0], axis=1)
    ca = np.stack([c1 * a2 - c2 * a1, c2 * a0 - c0 * a2, c0 * a1 - c1 * a0], axis=1)
    ab = np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)
    det = a0 * bc[:, 0] + a1 * bc[:, 1] + a2 * bc[:, 2]
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    return (bc * e[:, 0:1] + ca * e[:, 1:2] + ab * e[:, 2:3]) / det[:, None]


def _solve(K, rhs, ok, many=False):
    """Batched ``solve(K, rhs)`` (``many``: rhs (nb, n, k), else (nb, n)); a singular item
    gets a zero step and ``ok`` False."""
    try:
        return np.linalg.solve(K, rhs) if many else np.linalg.solve(K, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.zeros_like(rhs)
        for b in range(K.shape[0]):
            try:
                out[b] = np.linalg.solve(K[b], rhs[b])
            except np.linalg.LinAlgError:
                ok[b] = False
        return out


def _smoothness(poses) -> float:
    from ..model.path import curvature

    dk = np.diff(curvature(poses))
    return float(np.var(dk)) if dk.size else 0.0


def _quiet(steer, gear, j) -> bool:
    """Whether point ``j`` may be a join: the steps arriving at and leaving it have the
    same gear and steering (pinning the pose and steering there adds no jump)."""
    return bool(steer[j] == steer[j + 1] and gear[j] == gear[j + 1])


def _join_near(steer, gear, S, lo, hi, s_target, reach_m, max_steer=None):
    """The best join of ``lo..hi`` near the arc length ``s_target`` (None if none within
    ``reach_m``): a quiet point (the steps arriving at and leaving it have one gear and one
    steering angle) preferably amid a run of one steering angle (at least 3 m from a jump
    of it: room for the profile to turn either side) and not at the steering limit."""
    if hi < lo:
        return None
    idx = np.arange(lo, hi + 1)
    q = (steer[idx] == steer[idx + 1]) & (gear[idx] == gear[idx + 1])
    q &= np.abs(S[idx] - s_target) <= reach_m
    if not q.any():
        return None
    cand = idx[q]
    n = steer.shape[0] - 1
    jumps = np.flatnonzero(steer[:n - 1] != steer[1:n])  # point j: the steering changes after it
    if jumps.size:
        sj = S[jumps]
        k = np.clip(np.searchsorted(sj, S[cand]), 1, sj.size - 1) if sj.size > 1 else np.zeros(cand.size, int)
        room = np.minimum(np.abs(S[cand] - sj[k]), np.abs(S[cand] - sj[np.maximum(k - 1, 0)]))
    else:
        room = np.full(cand.size, np.inf)
    score = np.abs(S[cand] - s_target) - 4.0 * np.minimum(room, 3.0)
    if max_steer is not None:
        score += 20.0 * (np.abs(steer[cand]) >= max_steer - 1e-9)
    return int(cand[np.argmin(score)])


def smooth(evaluator, vehicle, pe, weights, reverse_penalty: float = 1.0,
           options: SmootherOptions | None = None, _check=None):
    """Smooth the path ``pe`` (a :class:`~adp_ti.model.path.Path` of the search's path at
    sub-step spacing, every pose valid).  Returns (the path, of ``pe``'s type, report
    dict).  ``_check`` (tests): a function (start, end, candidate poses) -> poses that may
    alter a candidate before it is evaluated (to hand the smoother an invalid piece)."""
    opt = options or SmootherOptions()
    t0 = time.perf_counter()
    w = np.asarray(weights, dtype=np.float64)
    gear = np.array(pe.gear, dtype=np.float64)
    M = gear.shape[0]
    L = vehicle.wheelbase_m
    max_steer = vehicle.max_steer_rad
    max_rate = vehicle.max_steer_rate_rad_per_m
    rate_ok = max_rate * (1.0 + 1e-9)
    # the current path: the search's, then with the accepted stretches written in
    cur = {"poses": np.array(pe.poses, dtype=np.float64), "steer": np.array(pe.steer_rad, dtype=np.float64),
           "terms": np.array(pe.terms, dtype=np.float64), "reason": np.array(pe.reason), "z": np.array(pe.z_m),
           "pitch": np.array(pe.pitch_rad), "roll": np.array(pe.roll_rad), "forces": np.array(pe.forces_n),
           "clear": np.array(pe.clearance_m), "dist": np.array(pe.obstacle_dist_m)}
    pt_cost = step_costs(cur["terms"], w, gear, reverse_penalty)  # each point's step cost
    cost_before = float(pt_cost.sum())
    sm0 = _smoothness(cur["poses"])
    rate0 = steering_rate(cur["poses"], cur["steer"], gear)
    report = {
        "pieces": 0, "segments_smoothed": 0, "segments_kept": 0, "segments_straight": 0, "kept_reasons": {},
        "rate_fixes": 0, "rate_fixes_refused": {},
        "cost_before": cost_before, "cost_after": cost_before, "smoothness_before": sm0, "smoothness_after": sm0,
        "max_steer_rate_before": float(rate0.max(initial=0.0)), "max_steer_rate_after": None,
        "steer_rate_limit": float(max_rate), "steer_rate_violations_before": int((rate0 > rate_ok).sum()),
        "steer_rate_violations": int((rate0 > rate_ok).sum()), "time_s": 0.0,
    }
    if M < 3:
        report["max_steer_rate_after"] = report["max_steer_rate_before"]
        report["time_s"] = time.perf_counter() - t0
        return pe, report
    ds_all = np.zeros(M)
    ds_all[1:] = np.hypot(*np.diff(cur["poses"][:, :2], axis=0).T)
    S = np.cumsum(ds_all)
    gear_x = np.r_[gear, np.nan]
    # pieces: maximal runs of steps in one gear; piece k has start pose a-1 and points a..b
    g = gear[1:]
    cuts = np.flatnonzero(g[1:] != g[:-1]) + 1
    bounds = np.r_[0, cuts, g.size]
    pieces = [(int(bounds[k]), int(bounds[k + 1])) for k in range(bounds.size - 1)]  # (a-1, b)
    piece_of = np.zeros(M, dtype=np.int64)
    for k, (p, q) in enumerate(pieces):
        piece_of[p + 1:q + 1] = k
    report["pieces"] = len(pieces)

    def unit(p, q):
        """(p, q, prev, pin): points p+1..q pinned at pose p and q; ``prev`` the steering of
        the step arriving at p (None at a piece's start), ``pin`` the steering the last
        step keeps (None at a piece's end)."""
        k = piece_of[q]
        prev = None if p == pieces[k][0] else cur["steer"][p]
        pin = None if q == pieces[k][1] else cur["steer"][q]
        return p, q, prev, pin

    def keep(why, n=1):
        report["segments_kept"] += n
        report["kept_reasons"][why] = report["kept_reasons"].get(why, 0) + n

    def run(cands):
        """Solve, check and evaluate candidates [(unit, w_dev)] against the current path,
        all in one batch and one evaluation: a list of (None, why) or (new arrays, (cost
        change, old cost))."""
        nc = len(cands)
        out = [None] * nc
        if not nc:
            return out
        poses, steer = cur["poses"], cur["steer"]
        items = [(poses[p], poses[p + 1:q + 1], float(gear[p + 1]), ds_all[p + 1:q + 1], steer[p + 1:q + 1], wd,
                  prev, pin) for (p, q, prev, pin), wd in cands]
        bt = _Batch(items, L, max_steer, max_rate, opt.knot_m, opt.steer_weight)
        P, delta = bt.solve(opt.iterations)
        # the checks before the model, for the whole batch: finite, the end pose (then set
        # to the search's), the steering and rate limits (the first step's from the
        # previous steering), the pinned last steering
        n = bt.ns
        N = bt.N
        real = np.arange(N)[None, :] < n[:, None]
        e = P[:, N] - bt.tgt_end
        fin = np.isfinite(P).all(axis=(1, 2)) & np.isfinite(delta).all(axis=1)
        e = np.where(fin[:, None], e, 0.0)
        end_ok = fin & (np.hypot(e[:, 0], e[:, 1]) <= opt.end_tolerance_m) & (
            np.abs(wrap_angle(e[:, 2])) <= opt.end_tolerance_rad)
        P[np.arange(N + 1)[None, :] >= n[:, None]] = np.repeat(bt.tgt_end, N + 1 - n, axis=0)
        steer_ok = (np.where(real, np.abs(delta), 0.0).max(axis=1) <= max_steer + 1e-9)
        first = np.where(bt.has_prev, bt.prev, delta[:, 0])
        dd = np.abs(np.diff(np.concatenate([first[:, None], delta], axis=1), axis=1))
        step_len = np.hypot(*np.moveaxis(np.diff(P[:, :, :2], axis=1), 2, 0))
        rate = np.where(real, dd / np.maximum(step_len, 1e-9), 0.0)
        last = delta[np.arange(nc), n - 1]
        pin_ok = ~bt.has_pin | (last == bt.fixval[np.arange(nc), bt.ms - 1])
        rate_okv = (rate.max(axis=1) <= rate_ok) & pin_ok
        win_p, win_g, win_s, spans = [], [], [], []
        off = 0
        for i, (u, _) in enumerate(cands):
            if not fin[i]:
                out[i] = (None, "diverged")
            elif not end_ok[i]:
                out[i] = (None, "end pose")
            elif not steer_ok[i]:
                out[i] = (None, "steering")
            elif not rate_okv[i]:
                out[i] = (None, "steering rate")
            else:
                p, q = u[:2]
                Pc = P[i, :n[i] + 1]
                if _check is not None:
                    Pc = np.array(_check(p + 1, q, Pc.copy()), dtype=np.float64)
                spans.append((i, off))
                off += n[i] + 1
                win_p.append(Pc)
                win_g.append(gear[p:q + 1])
                win_s.append(np.concatenate([steer[p:p + 1], delta[i, :n[i]]]))
        if not spans:
            return out
        ev = evaluator.evaluate_path(np.concatenate(win_p), np.concatenate(win_g), np.concatenate(win_s))
        gcat = np.concatenate(win_g)
        pc = step_costs(ev.terms, w, gcat, reverse_penalty)
        badp = (ev.reason != 0).astype(np.int64)
        cpc = np.concatenate([[0.0], np.cumsum(pc)])
        cbad = np.concatenate([[0], np.cumsum(badp)])
        cold = np.concatenate([[0.0], np.cumsum(pt_cost)])
        for i, o in spans:
            p, q = cands[i][0][:2]
            a_, b_ = o + 1, o + 1 + q - p
            if cbad[b_] - cbad[a_]:
                out[i] = (None, "invalid")
                continue
            new, old = float(cpc[b_] - cpc[a_]), float(cold[q + 1] - cold[p + 1])
            sl = slice(a_, b_)
            out[i] = ({"poses": ev.poses[sl], "steer": ev.steer_rad[sl], "terms": ev.terms[sl],
                       "reason": ev.reason[sl], "z": ev.z_m[sl], "pitch": ev.pitch_rad[sl], "roll": ev.roll_rad[sl],
                       "forces": ev.forces_n[sl], "clear": ev.clearance_m[sl], "dist": ev.obstacle_dist_m[sl]},
                      (new - old, old))
        return out

    def apply(done):
        for u, (arr, _) in done:
            sl = slice(u[0] + 1, u[1] + 1)
            for key, v in arr.items():
                cur[key][sl] = v
            pt_cost[sl] = step_costs(arr["terms"], w, gear[sl], reverse_penalty)

    def seg_ok(res):
        return res[0] is not None and res[1][0] <= res[1][1] * opt.segment_cost_tolerance + 1e-6 * abs(res[1][1])

    def why_not(r):
        return r[1] if r[0] is None else "cost"

    steer0 = cur["steer"]
    steer_x = np.r_[steer0, np.nan]  # steer_x[j + 1] exists for the last point (no join there)

    def trivial(u):
        """Count and drop a unit with nothing to smooth (True) or too few steps."""
        p, q, prev, _ = u
        if q - p < opt.min_steps:
            keep("short")
            return True
        if np.all(steer0[(p if prev is not None else p + 1):q + 1] == steer0[p + 1]):
            report["segments_straight"] += 1  # one steering angle throughout: nothing to smooth
            return True
        return False

    def halves(u):
        p, q = u[:2]
        if q - p < 2 * opt.min_steps:
            return None
        mid = _join_near(steer_x, gear_x, S, p + opt.min_steps, q - opt.min_steps, 0.5 * (S[p] + S[q]),
                         0.5 * (S[q] - S[p]), max_steer)
        return None if mid is None else (unit(p, mid), unit(mid, q))

    # segments of at most segment_m, joined at quiet points (pinned pose and steering:
    # each segment is checked and costed on its own)
    units = []
    for p, q in pieces:
        length = S[q] - S[p]
        nseg = max(1, int(math.ceil(length / opt.segment_m - 1e-9)))
        joins = [p]
        for k in range(1, nseg):
            j = _join_near(steer_x, gear_x, S, joins[-1] + opt.min_steps, q - opt.min_steps,
                           S[p] + k * length / nseg, 0.25 * opt.segment_m, max_steer)
            if j is not None:
                joins.append(j)
        joins.append(q)
        units += [unit(lo, hi) for lo, hi in zip(joins[:-1], joins[1:])]
    accepted = []  # (unit, result)
    units = [u for u in units if not trivial(u)]
    failed = []
    for u, r in zip(units, run([(u, opt.deviation_weight) for u in units])):
        if seg_ok(r):
            accepted.append((u, r))
        else:
            failed.append((u, why_not(r)))
    # a failed segment: again nearer the search's path, and in halves (both weights)
    depth = 0
    while failed:
        cands, plan = [], []
        for u, why in failed:
            hv = halves(u) if depth < opt.split_depth else None
            hv = None if hv is None else [h for h in hv if not trivial(h)]
            retry = depth == 0  # the first retry of a whole segment
            if not retry and not hv:
                keep(why)
                continue
            plan.append((u, why, len(cands), retry, hv or []))
            if retry:
                cands.append((u, opt.retry_deviation_weight))
            for h in hv or []:
                cands += [(h, opt.deviation_weight), (h, opt.retry_deviation_weight)]
        res = run(cands)
        depth += 1
        failed = []
        for u, why, i0, retry, hv in plan:
            if retry:
                r = res[i0]
                if seg_ok(r):
                    accepted.append((u, r))
                    continue
                why, i0 = why_not(r), i0 + 1
            if not hv:
                keep(why)
            for k, h in enumerate(hv):
                r1, r2 = res[i0 + 2 * k], res[i0 + 2 * k + 1]
                if seg_ok(r1) or seg_ok(r2):
                    accepted.append((h, r1 if seg_ok(r1) else r2))
                else:
                    failed.append((h, why_not(r2)))
    # the path's cost must not rise: the costliest accepted segments go back first
    budget = cost_before * opt.cost_tolerance + 1e-6 * abs(cost_before)
    total = sum(r[1][0] for _, r in accepted)
    if total > budget:
        back = set()
        for i in sorted(range(len(accepted)), key=lambda i: -accepted[i][1][1][0]):
            if total <= budget or accepted[i][1][1][0] <= 0:
                break
            back.add(i)
            total -= accepted[i][1][1][0]
        keep("path cost", len(back))
        accepted = [a_ for i, a_ in enumerate(accepted) if i not in back]
    report["segments_smoothed"] = len(accepted)
    apply(accepted)
    # steering-rate windows: steps over the rate limit that stay (in kept segments) are
    # smoothed in short windows of the current path around them (pinned at its poses and
    # steering), the shortest that passes
    rate1 = steering_rate(cur["poses"], cur["steer"], gear)
    bad = [int(k) for k in np.flatnonzero(rate1 > rate_ok)]
    if bad:
        wins = []
        for scale in opt.rate_window_scales:
            for lo_k, hi_k, half in _groups(bad, S, cur["steer"], piece_of, max_rate, opt.rate_window_m * scale):
                a0, b0 = pieces[piece_of[hi_k + 1]]
                lo = max(a0, int(np.searchsorted(S, S[lo_k] - half)))
                lo = a0 if S[lo] - S[a0] < half else min(lo, lo_k)
                hi = min(b0, int(np.searchsorted(S, S[hi_k + 1] + half)))
                hi = b0 if S[b0] - S[hi] < half else max(hi, hi_k + 1)
                while hi < b0 and rate1[hi] > rate_ok:  # the step leaving the window keeps the limit
                    hi += 1
                wins.append(((lo_k, hi_k, scale), unit(lo, hi)))
        res = run([(u, opt.retry_deviation_weight) for _, u in wins])
        # per group of jumps the first window (the smallest) that passes; groups whose
        # windows overlap one already taken wait
        best, refused = {}, {}
        for ((lo_k, hi_k, _), u), r in zip(wins, res):
            key = (lo_k, hi_k)
            if r[0] is None:
                refused.setdefault(key, r[1])
            elif key not in best:
                best[key] = (u, r)
        for key, why in refused.items():
            if key not in best:
                report["rate_fixes_refused"][why] = report["rate_fixes_refused"].get(why, 0) + 1
        taken = []
        for key, (u, r) in sorted(best.items(), key=lambda kv: kv[1][1][1][0]):
            p, q = u[:2]
            if any(not (q <= t[0] or p >= t[1]) for t in taken):
                why = "overlap"
            elif total + r[1][0] > budget:
                why = "cost"
            else:
                total += r[1][0]
                taken.append((p, q))
                apply([(u, r)])
                report["rate_fixes"] += 1
                continue
            report["rate_fixes_refused"][why] = report["rate_fixes_refused"].get(why, 0) + 1
    poses, steer = cur["poses"], cur["steer"]
    ds_new = np.zeros(M)
    ds_new[1:] = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    out = replace(pe, poses=poses, steer_rad=steer, ds_m=ds_new, reason=cur["reason"].astype(np.int8),
                  z_m=cur["z"], pitch_rad=cur["pitch"], roll_rad=cur["roll"], forces_n=cur["forces"],
                  clearance_m=cur["clear"], obstacle_dist_m=cur["dist"], terms=cur["terms"])
    rate1 = steering_rate(poses, steer, gear)
    report["cost_after"] = float(step_costs(cur["terms"], w, gear, reverse_penalty).sum())
    report["smoothness_after"] = _smoothness(poses)
    report["max_steer_rate_after"] = float(rate1.max(initial=0.0))
    report["steer_rate_violations"] = int((rate1 > rate_ok).sum())
    report["time_s"] = time.perf_counter() - t0
    return out, report


def _groups(bad, S, steer, piece_of, max_rate, half_m):
    """Steps over the rate limit grouped into windows: (first step, last step, half width),
    each jump ``half_m`` or the length it needs at the limit (whichever is more) from the
    window's ends; jumps of one piece whose windows touch share one."""
    out = []
    for k in bad:
        need = max(half_m, 1.5 * abs(steer[k + 1] - steer[k]) / max_rate)
        if out and piece_of[k + 1] == piece_of[out[-1][1] + 1] and S[k] - S[out[-1][1] + 1] < out[-1][2] + need:
            out[-1] = (out[-1][0], k, max(out[-1][2], need))
        else:
            out.append((k, k, need))
    return out
