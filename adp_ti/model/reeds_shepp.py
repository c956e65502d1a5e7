"""Reeds–Shepp curves: shortest paths of a car that drives forward and backward.

A car with a minimum turning radius ``R`` that may change gear at will has, between any
two poses, a shortest path made of at most five pieces, each a left arc (L), a right arc
(R) — both of radius ``R`` — or a straight line (S), in one of 48 words (Reeds & Shepp,
"Optimal paths for a car that goes both forwards and backwards", Pacific J. Math.
145(2), 367–393, 1990; the word list was reduced to 46 by Sussmann & Tang 1991, which
this module does not need: it simply takes the shortest of all candidates).

How the module finds them (docs/reeds_shepp.md has the derivations):

* The goal is expressed in the start's frame and divided by ``R`` (the *normalised*
  frame: start at the origin heading along +x, turning radius 1).
* Eight closed-form solvers, one per base word, each in the form "centre of the last
  circle minus centre of the first circle" (a complex-number identity):
  ``LSL``, ``LSR`` (CSC), ``LRL`` (CCC), ``LRLR`` with middle arcs ``(u, -u)`` (CCu|CuC),
  ``LRLR`` with middle arcs ``(u, u)`` (C|CuCu|C), ``LR(pi/2)SL`` and ``LR(pi/2)SR``
  (C|C(pi/2)SC) and ``LR(pi/2)SL(pi/2)R`` (C|C(pi/2)SC(pi/2)|C).
* Each solver is applied to four images of the goal: itself, its *timeflip*
  ``(-x, y, -phi)`` (all lengths negate: forward <-> reverse), its *reflection*
  ``(x, -y, -phi)`` (L <-> R) and both.  The CCC and CCSC solvers are also applied to the
  *backwards* image ``(x cos phi + y sin phi, x sin phi - y cos phi, phi)``, whose
  solution read in reverse order reaches the goal (CC|C from C|CC, CSC(pi/2)|C from
  C|C(pi/2)SC).  8 solvers x 4 images + 3 x 4 backwards images cover all 48 words.
* Every arc length that the geometry fixes only modulo 2 pi is taken in [-pi, pi) (its
  shortest representative) and its sign decides the gear; no word is discarded for its
  sign pattern.  Every candidate produced is therefore a feasible path (the scalar
  solvers re-integrate each candidate and keep only those that reach the goal), the set
  contains every word of the Reeds–Shepp list, and its minimum is the Reeds–Shepp
  distance.

Public API: :func:`reeds_shepp_path`, :func:`reeds_shepp_paths`,
:func:`reeds_shepp_length`, :func:`reeds_shepp_lengths` and :class:`ReedsSheppPath`.
Poses are ``(x_m, y_m, yaw_rad)`` of the rear-axle centre; yaw is wrapped to [-pi, pi).
Signed segment lengths are in metres: positive forward, negative reverse.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from .geometry import wrap_angle, wrap_scalar
from ..validation import is_finite, is_integer

__all__ = [
    "ReedsSheppPath",
    "reeds_shepp_path",
    "reeds_shepp_paths",
    "reeds_shepp_length",
    "reeds_shepp_lengths",
    "wrap_angle",
]

_PI = math.pi
_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi

#: How far (normalised units) a value may overshoot the domain of sqrt/asin/acos and still
#: be clamped onto it (rounding at tangency); beyond that the word has no solution.
_DOMAIN_EPS = 1e-10
#: A candidate must reach the goal within this (normalised units, times max(1, |goal|)).
_END_TOL = 1e-8
#: Normalised segment lengths below this are dropped from a path.
_ZERO_LEN = 1e-12
#: A sample closer than this fraction of a step to a segment's end is merged into the end.
_STEP_MERGE = 1e-9
#: Candidate lengths closer than this (normalised) are ties.
_TIE = 1e-11
#: Pairs per block in the vectorised length (keeps the temporaries in cache).
_BLOCK = 4096

_SWAP_LR = str.maketrans("LR", "RL")
_STEER = {"L": 1, "S": 0, "R": -1}


# --------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------


def _check_radius(turning_radius_m) -> float:
    return _check_step(turning_radius_m, "turning_radius_m")


def _check_step(step_m, name: str = "step_m") -> float:
    """``step_m`` as a float > 0 (the package's rule: adp_ti.validation.is_finite)."""
    if not is_finite(step_m) or float(step_m) <= 0.0:
        raise ConfigError(f"{name} must be a finite number > 0 (metres), got {step_m!r}", field=name)
    return float(step_m)


def _check_pose(pose, name: str) -> tuple[float, float, float]:
    try:
        arr = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{name} must be 3 finite numbers (x_m, y_m, yaw_rad), got {pose!r}", field=name
        ) from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(
            f"{name} must be 3 finite numbers (x_m, y_m, yaw_rad), got {pose!r}", field=name
        )
    return float(arr[0]), float(arr[1]), wrap_angle(float(arr[2]))


def _check_pose_array(poses, name: str) -> np.ndarray:
    try:
        arr = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be an (N, 3) array of finite poses", field=name) from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ConfigError(
            f"{name} must be an (N, 3) array of (x_m, y_m, yaw_rad) or one pose, got shape "
            f"{np.shape(poses)}",
            field=name,
        )
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} contains non-finite values", field=name)
    return arr


def _to_local(start, goal, radius):
    """Goal in the start's frame, divided by the radius: normalised (x, y, phi)."""
    x0, y0, th0 = start
    dx, dy = goal[0] - x0, goal[1] - y0
    c, s = math.cos(th0), math.sin(th0)
    return (c * dx + s * dy) / radius, (-s * dx + c * dy) / radius, wrap_scalar(float(goal[2] - th0))


def _unit(c: float):
    """c clamped onto [-1, 1] when within _DOMAIN_EPS of it, else None."""
    if c > 1.0:
        return 1.0 if c <= 1.0 + _DOMAIN_EPS else None
    if c < -1.0:
        return -1.0 if c >= -1.0 - _DOMAIN_EPS else None
    return c


def _root(v: float):
    """sqrt(v), with v in [-_DOMAIN_EPS, 0) read as 0; None below that."""
    if v >= 0.0:
        return math.sqrt(v)
    return 0.0 if v >= -_DOMAIN_EPS else None


# --------------------------------------------------------------------------------------
# base-word solvers (normalised frame).  Each gets the goal (x, y, phi) with sin/cos of phi
# and returns a list of (kinds, signed lengths).  Notation: A = (0, 1) is the centre of the
# start's left circle, Gl = (x - sin phi, y + cos phi) and Gr = (x + sin phi, y - cos phi)
# the centres of the goal's left and right circles; (r, th) are polar coordinates.
# --------------------------------------------------------------------------------------


def _lsl(x, y, phi, sp, cp):
    # Gl - A = u e^{it};  phi = t + v
    a, b = x - sp, y - 1.0 + cp
    t = math.atan2(b, a)
    return [("LSL", (t, math.hypot(a, b), wrap_scalar(phi - t)))]


def _lsr(x, y, phi, sp, cp):
    # Gr - A = e^{it} (u - 2i);  phi = t - v
    a, b = x + sp, y - 1.0 - cp
    u = _root(a * a + b * b - 4.0)
    if u is None:
        return []
    t = wrap_scalar(math.atan2(b, a) + math.atan2(2.0, u))
    return [("LSR", (t, u, wrap_scalar(t - phi)))]


def _lrl(x, y, phi, sp, cp):
    # Gl - A = 4 sin(u/2) e^{i(t - u/2)};  phi = t - u + v  (C|C|C and C|CC)
    a, b = x - sp, y - 1.0 + cp
    q = _unit(0.25 * math.hypot(a, b))
    if q is None:
        return []
    u = -2.0 * math.asin(q)
    t = wrap_scalar(math.atan2(b, a) + _PI + 0.5 * u)
    return [("LRL", (t, u, wrap_scalar(phi - t + u)))]


def _lrlr_opposite(x, y, phi, sp, cp):
    # L(t) R(u) L(-u) R(v):  Gr - A = -2i e^{i(t-u)} (2 cos u - 1);  phi = t - 2u - v  (CCu|CuC)
    a, b = x + sp, y - 1.0 - cp
    r, th = math.hypot(a, b), math.atan2(b, a)
    out = []
    for c, side in ((0.25 * (2.0 + r), _HALF_PI), (0.25 * (2.0 - r), -_HALF_PI)):
        c = _unit(c)
        if c is None:
            continue
        u = math.acos(c)
        t = wrap_scalar(u + th + side)
        out.append(("LRLR", (t, u, -u, wrap_scalar(t - 2.0 * u - phi))))
    return out


def _lrlr_equal(x, y, phi, sp, cp):
    # L(t) R(s) L(s) R(v):  Gr - A = -2i e^{it} (2 - e^{-is});  phi = t - v  (C|CuCu|C)
    a, b = x + sp, y - 1.0 - cp
    c = _unit((20.0 - (a * a + b * b)) / 16.0)
    if c is None:
        return []
    s = -math.acos(c)
    t = wrap_scalar(math.atan2(b, a) + _HALF_PI - math.atan2(math.sin(s), 2.0 - math.cos(s)))
    return [("LRLR", (t, s, s, wrap_scalar(t - phi)))]


def _lrsl(x, y, phi, sp, cp):
    # L(t) R(-pi/2) S(u) L(v):  Gl - A = e^{it} (-2 + i(u - 2));  phi = t + pi/2 + v
    a, b = x - sp, y - 1.0 + cp
    q = _root(a * a + b * b - 4.0)
    if q is None:
        return []
    th = math.atan2(b, a)
    out = []
    for u in (2.0 - q, 2.0 + q):
        t = wrap_scalar(th - math.atan2(u - 2.0, -2.0))
        out.append(("LRSL", (t, -_HALF_PI, u, wrap_scalar(phi - t - _HALF_PI))))
    return out


def _lrsr(x, y, phi, sp, cp):
    # L(t) R(-pi/2) S(u) R(v):  Gr - A = i (u - 2) e^{it};  phi = t + pi/2 - v
    a, b = x + sp, y - 1.0 - cp
    r, th = math.hypot(a, b), math.atan2(b, a)
    out = []
    for u, t in ((2.0 - r, th + _HALF_PI), (2.0 + r, th - _HALF_PI)):
        t = wrap_scalar(t)
        out.append(("LRSR", (t, -_HALF_PI, u, wrap_scalar(t + _HALF_PI - phi))))
    return out


def _lrslr(x, y, phi, sp, cp):
    # L(t) R(-pi/2) S(u) L(-pi/2) R(v):  Gr - A = e^{it} (-2 + i(u - 4));  phi = t - v
    a, b = x + sp, y - 1.0 - cp
    q = _root(a * a + b * b - 4.0)
    if q is None:
        return []
    th = math.atan2(b, a)
    out = []
    for u in (4.0 - q, 4.0 + q):
        t = wrap_scalar(th - math.atan2(u - 4.0, -2.0))
        out.append(("LRSLR", (t, -_HALF_PI, u, -_HALF_PI, wrap_scalar(t - phi))))
    return out


_FORWARD_SOLVERS = (_lsl, _lsr, _lrl, _lrlr_opposite, _lrlr_equal, _lrsl, _lrsr, _lrslr)
_BACKWARD_SOLVERS = (_lrl, _lrsl, _lrsr)


def _images(x, y, phi):
    """The four symmetric images of a goal: (x, y, phi, timeflip?, reflect?)."""
    return (
        (x, y, phi, False, False),
        (-x, y, -phi, True, False),
        (x, -y, -phi, False, True),
        (-x, -y, phi, True, True),
    )


def _raw_candidates(x, y, phi):
    """All candidate words (kinds, signed normalised lengths) reaching (x, y, phi)."""
    out = []
    cphi, sphi = math.cos(phi), math.sin(phi)
    for solvers, gx, gy, backward in (
        (_FORWARD_SOLVERS, x, y, False),
        (_BACKWARD_SOLVERS, x * cphi + y * sphi, x * sphi - y * cphi, True),
    ):
        for xi, yi, pi_, flip, refl in _images(gx, gy, phi):
            sp, cp = math.sin(pi_), math.cos(pi_)
            for solve in solvers:
                for kinds, lens in solve(xi, yi, pi_, sp, cp):
                    if flip:
                        lens = tuple(-v for v in lens)
                    if refl:
                        kinds = kinds.translate(_SWAP_LR)
                    if backward:
                        kinds, lens = kinds[::-1], lens[::-1]
                    out.append((kinds, lens))
    return out


def _advance(x, y, th, kind, d, radius=1.0):
    """Pose after driving signed arc length d on a segment of the given kind (closed form)."""
    if kind == "S":
        return x + d * math.cos(th), y + d * math.sin(th), th
    if kind == "L":
        th1 = th + d / radius
        return (x + radius * (math.sin(th1) - math.sin(th)),
                y - radius * (math.cos(th1) - math.cos(th)), th1)
    th1 = th - d / radius
    return (x - radius * (math.sin(th1) - math.sin(th)),
            y + radius * (math.cos(th1) - math.cos(th)), th1)


def _clean(kinds, lens):
    """Drop zero-length pieces and merge neighbours of the same kind and gear."""
    segs: list[list] = []
    for k, v in zip(kinds, lens):
        if abs(v) < _ZERO_LEN:
            continue
        if segs and segs[-1][0] == k and (segs[-1][1] > 0) == (v > 0):
            segs[-1][1] += v
        else:
            segs.append([k, v])
    return [(k, v) for k, v in segs]


def _reaches(segs, x, y, phi) -> bool:
    """Whether the cleaned segments, integrated in closed form, reach (x, y, phi)."""
    tol = _END_TOL * max(1.0, math.hypot(x, y))
    px = py = pth = 0.0
    sin, cos = math.sin, math.cos
    for k, v in segs:  # _advance at radius 1, inline (the same arithmetic)
        if k == "S":
            px, py = px + v * cos(pth), py + v * sin(pth)
        elif k == "L":
            th1 = pth + v
            px, py, pth = px + (sin(th1) - sin(pth)), py - (cos(th1) - cos(pth)), th1
        else:
            th1 = pth - v
            px, py, pth = px - (sin(th1) - sin(pth)), py + (cos(th1) - cos(pth)), th1
    return abs(px - x) <= tol and abs(py - y) <= tol and abs(wrap_scalar(pth - phi)) <= tol


def _tie_key(segs):
    """Among equally long paths prefer fewer gear changes, fewer segments, less reversing."""
    cusps = sum(1 for a, b in zip(segs, segs[1:]) if (a[1] > 0) != (b[1] > 0))
    reverse = round(sum(-v for _, v in segs if v < 0), 9)
    return cusps, len(segs), reverse


def _sorted_raw(x, y, phi):
    raw = [(sum(abs(v) for v in lens), kinds, lens) for kinds, lens in _raw_candidates(x, y, phi)]
    raw.sort(key=lambda item: item[0])
    return raw


def _verified_candidates(x, y, phi, max_total=math.inf, max_count=None, stop=None, skip=None):
    """Cleaned, de-duplicated, feasible candidates (total, segs), shortest first; with
    ``max_total`` (in radii) or ``max_count`` the (costly) verification stops early, and
    so it does where ``stop(total, result)`` (the next raw candidate's total, the
    candidates kept so far) says no later candidate matters (:func:`ranked_paths`);
    a raw candidate for which ``skip(lens)`` is true is left out unverified (one the
    caller would discard whatever it is).

    The re-integration cannot fail for the exact formulas (tests check this on a million
    candidates); it guards against rounding at degenerate tangencies.  Paths whose lengths
    agree to _TIE are ordered by :func:`_tie_key`.
    """
    result: list[tuple[float, list]] = []
    for total, kinds, lens in _sorted_raw(x, y, phi):
        if total > max_total:
            break
        if max_count is not None and len(result) >= max_count and total - result[-1][0] > _TIE:
            break
        if stop is not None and stop(total, result):
            break
        if skip is not None and skip(lens):
            continue
        segs = _clean(kinds, lens)
        if not _reaches(segs, x, y, phi):
            continue
        dup = False
        for other_total, other in reversed(result):
            if total - other_total > _TIE:
                break
            if len(other) == len(segs) and all(
                a[0] == b[0] and abs(a[1] - b[1]) < _TIE for a, b in zip(other, segs)
            ):
                dup = True
                break
        if not dup:
            result.append((total, segs))
    # stable re-order inside groups of (nearly) equal length
    out: list[tuple[float, list]] = []
    i = 0
    while i < len(result):
        j = i + 1
        while j < len(result) and result[j][0] - result[i][0] <= _TIE:
            j += 1
        if j == i + 1:  # a word of its own length (most): nothing to order
            out.append(result[i])
        else:
            out.extend(sorted(result[i:j], key=lambda item: _tie_key(item[1])))
        i = j
    return out


def _shortest(x, y, phi):
    """(total, segs) of the shortest feasible candidate, ties broken by :func:`_tie_key`."""
    best = None
    for total, kinds, lens in _sorted_raw(x, y, phi):
        if best is not None and total - best[0] > _TIE:
            break
        segs = _clean(kinds, lens)
        if not _reaches(segs, x, y, phi):
            continue
        if best is None or _tie_key(segs) < _tie_key(best[1]):
            best = (total, segs) if best is None else (best[0], segs)
    return best


# --------------------------------------------------------------------------------------
# the path object
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReedsSheppPath:
    """One Reeds–Shepp path (any candidate word, not necessarily the shortest).

    ``segments`` is a list of ``(kind, signed_length_m)`` with ``kind`` in ``'L', 'S',
    'R'`` and the sign the gear (+ forward, - reverse); ``word`` spells it, e.g.
    ``"L+R-L-"`` (empty for the zero-length path).  ``poses``, ``gear`` and
    ``steer_sign`` hold the samples when the path was made with a ``step_m`` (else None).
    """

    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    turning_radius_m: float
    length_m: float
    segments: list = field(default_factory=list)
    word: str = ""
    poses: np.ndarray | None = field(default=None, repr=False, compare=False)
    gear: np.ndarray | None = field(default=None, repr=False, compare=False)
    steer_sign: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def n_cusps(self) -> int:
        """Number of gear changes along the path."""
        return sum(1 for a, b in zip(self.segments, self.segments[1:]) if (a[1] > 0) != (b[1] > 0))

    @property
    def gears(self) -> list[int]:
        """Gear (+1 forward, -1 reverse) of each segment."""
        return [1 if v > 0 else -1 for _, v in self.segments]

    def segment_start_poses(self) -> np.ndarray:
        """(len(segments) + 1, 3) poses at the segment junctions, start and goal included."""
        x, y, th = self.start
        out = [(x, y, th)]
        for k, v in self.segments:
            x, y, th = _advance(x, y, th, k, v, self.turning_radius_m)
            out.append((x, y, wrap_angle(th)))
        arr = np.array(out, dtype=np.float64)
        arr[-1] = self.goal
        return arr

    def sample(self, step_m: float, wheelbase_m: float | None = None):
        """Sample the path at arc-length spacing ``step_m``.

        Returns ``(poses (M, 3), gear (M,), steer_sign (M,))`` — or, when ``wheelbase_m`` is
        given, ``(poses, gear, steer_sign, steer_rad)`` with ``steer_rad = steer_sign *
        atan(wheelbase_m / turning_radius_m)``.  The first pose is the start, the last the
        goal (both exactly), every segment junction is a sample (cusps exact), and
        consecutive samples are exactly ``step_m`` apart along the path except for the last
        gap of each segment, which is shorter (or, when the segment ends within 1e-9 of a
        step beyond a multiple of the step, longer by at most ``1e-9 * step_m``).
        ``gear[i]``/``steer_sign[i]`` describe the motion arriving at sample i; sample 0
        takes the first segment's.  Yaw is wrapped to [-pi, pi).
        """
        step = _check_step(step_m)
        radius = self.turning_radius_m
        pts = [np.array([self.start], dtype=np.float64)]
        gears = [np.array([self.gears[0] if self.segments else 1], dtype=np.int8)]
        steers = [np.array([_STEER[self.segments[0][0]] if self.segments else 0], dtype=np.int8)]
        x0, y0, th0 = self.start
        for kind, v in self.segments:
            length = abs(v)
            sgn = 1.0 if v > 0 else -1.0
            n = int(math.ceil(length / step))
            d = np.arange(1, n + 1, dtype=np.float64) * step
            d = d[d < length - _STEP_MERGE * step]
            d = np.append(d, length) * sgn
            if kind == "S":
                px = x0 + d * math.cos(th0)
                py = y0 + d * math.sin(th0)
                pth = np.full_like(d, th0)
            elif kind == "L":
                pth = th0 + d / radius
                px = x0 + radius * (np.sin(pth) - math.sin(th0))
                py = y0 - radius * (np.cos(pth) - math.cos(th0))
            else:
                pth = th0 - d / radius
                px = x0 - radius * (np.sin(pth) - math.sin(th0))
                py = y0 + radius * (np.cos(pth) - math.cos(th0))
            pts.append(np.column_stack([px, py, pth]))
            gears.append(np.full(d.size, int(sgn), dtype=np.int8))
            steers.append(np.full(d.size, _STEER[kind], dtype=np.int8))
            x0, y0, th0 = float(px[-1]), float(py[-1]), float(pth[-1])
        poses = np.concatenate(pts)
        poses[:, 2] = wrap_angle(poses[:, 2])
        poses[0] = self.start
        if self.segments:
            poses[-1] = self.goal
        gear = np.concatenate(gears)
        steer = np.concatenate(steers)
        if wheelbase_m is None:
            return poses, gear, steer
        wb = _check_step(wheelbase_m, "wheelbase_m")
        return poses, gear, steer, steer * math.atan(wb / radius)


def _make_path(start, goal, radius, segs, step_m):
    segments = [(k, v * radius) for k, v in segs]
    word = "".join(f"{k}{'+' if v > 0 else '-'}" for k, v in segments)
    path = ReedsSheppPath(
        start=start, goal=goal, turning_radius_m=radius,
        length_m=sum(abs(v) for _, v in segs) * radius, segments=segments, word=word,
    )
    if step_m is not None:
        poses, gear, steer = path.sample(step_m)
        object.__setattr__(path, "poses", poses)
        object.__setattr__(path, "gear", gear)
        object.__setattr__(path, "steer_sign", steer)
    return path


def _prepare(start, goal, turning_radius_m):
    radius = _check_radius(turning_radius_m)
    s = _check_pose(start, "start")
    g = _check_pose(goal, "goal")
    x, y, phi = _to_local(s, g, radius)
    same = abs(x) < _ZERO_LEN and abs(y) < _ZERO_LEN and abs(phi) < _ZERO_LEN
    return radius, s, g, x, y, phi, same


# --------------------------------------------------------------------------------------
# public scalar API
# --------------------------------------------------------------------------------------


def reeds_shepp_paths(start, goal, turning_radius_m: float, max_length_m: float = math.inf,
                      max_count: int | None = None) -> list[ReedsSheppPath]:
    """Every feasible candidate path from ``start`` to ``goal``, shortest first
    (optionally only those up to ``max_length_m``, and about ``max_count`` of them: a
    group of equally long words is never cut).

    The list holds each distinct word the solvers produce (typically 20–50); a planner can
    validate them in order and take the first collision-free one.  The first is the
    Reeds–Shepp shortest path (the same as :func:`reeds_shepp_path`); paths of equal length
    (to 1e-11 R) are ordered by fewer gear changes, then fewer segments, then less reversing.  For
    ``start == goal`` the list is the single zero-length path.
    """
    radius, s, g, x, y, phi, same = _prepare(start, goal, turning_radius_m)
    if same:
        return [_make_path(s, g, radius, [], None)]
    cands = _verified_candidates(x, y, phi, max_length_m / radius, max_count)
    return [_make_path(s, g, radius, segs, None) for _, segs in cands]


def _penalised_key(segments, penalty: float) -> float:
    """Length of (kind, signed length) segments with each reverse metre counted
    ``penalty`` times (the order the shot tries its words in)."""
    return sum(abs(L) * (penalty if L < 0 else 1.0) for _, L in segments)


#: Metres by which a candidate's length must exceed the ``count``-th penalised length
#: before :func:`ranked_paths` stops verifying (a penalised length is never below the
#: plain one; the margin covers rounding, far above it).
_RANK_MARGIN_M = 1e-6


def ranked_paths(start, goal, turning_radius_m: float, max_length_m: float, count: int,
                 reverse_penalty: float = 1.0, forward_only: bool = False) -> list[ReedsSheppPath]:
    """The analytic shot's candidate words: every candidate within ``max_length_m``,
    forward-only words alone with ``forward_only``, stably sorted by the penalised length
    (:func:`_penalised_key`), the first ``count`` (the plain form is
    :func:`adp_ti.reference.reeds_shepp.ranked_paths_reference`, tested equal), for less: candidates are verified
    shortest first only while one could still be among the ``count`` cheapest by
    penalised length (a word's penalised length is at least its length, so once a raw
    candidate is longer than the ``count``-th penalised length found so far, none after
    it can enter), and path objects are made for the ``count`` chosen only.  ``count``
    must be an integer >= 0."""
    if not is_integer(count) or count < 0:
        raise ConfigError(f"count must be an integer >= 0 (how many words to return), got {count!r}",
                          field="count")
    if count == 0:
        return []
    if reverse_penalty == 1.0 and not forward_only:
        radius, s, g, x, y, phi, same = _prepare(start, goal, turning_radius_m)
        if same:
            return [_make_path(s, g, radius, [], None)][:count]
        cands = _verified_candidates(x, y, phi, max_length_m / radius, count)[:count]
        return [_make_path(s, g, radius, segs, None) for _, segs in cands]
    radius, s, g, x, y, phi, same = _prepare(start, goal, turning_radius_m)
    if same:
        return [_make_path(s, g, radius, [], None)][:count]
    p = float(reverse_penalty)
    keys: list[float] = []  # penalised lengths (metres) of the eligible candidates, sorted
    seen = [0]  # candidates of ``result`` already keyed

    def stop(total, result):
        for i in range(seen[0], len(result)):
            segs = result[i][1]
            if forward_only and any(v < 0 for _, v in segs):
                continue
            bisect.insort(keys, _penalised_key([(k, v * radius) for k, v in segs], p))
        seen[0] = len(result)
        if len(keys) < count:
            return False
        kth = keys[count - 1]
        return total * radius > kth + _RANK_MARGIN_M * max(1.0, kth)

    def skip(lens):
        # a word that cannot be among the ``count`` cheapest (its penalised length, summed
        # over the raw pieces, beyond the count-th found so far: that bound only falls) or
        # that a forward-only vehicle cannot drive needs no verification; it would be
        # verified and then dropped, so the list is the same
        if forward_only and any(v < -_ZERO_LEN for v in lens):
            return True
        if len(keys) < count:
            return False
        kth = keys[count - 1]
        key = sum(-v * p if v < 0 else v for v in lens) * radius
        return key > kth + _RANK_MARGIN_M * max(1.0, kth)

    cands = _verified_candidates(x, y, phi, max_length_m / radius, None, stop, skip)
    ranked = []
    for _, segs in cands:
        metres = [(k, v * radius) for k, v in segs]
        if forward_only and not all(L >= 0 for _, L in metres):
            continue
        ranked.append((_penalised_key(metres, p), len(ranked), segs))
    ranked.sort(key=lambda item: (item[0], item[1]))  # stable by key
    return [_make_path(s, g, radius, segs, None) for _, _, segs in ranked[:count]]


def reeds_shepp_path(
    start, goal, turning_radius_m: float, step_m: float | None = None
) -> ReedsSheppPath:
    """The shortest Reeds–Shepp path from ``start`` to ``goal``.

    With ``step_m`` the path also carries its samples (``poses``, ``gear``, ``steer_sign``;
    see :meth:`ReedsSheppPath.sample`).  Among equally short words (C|C|C has equal-length
    C|C|C|C deformations) the one with fewer gear changes, then fewer segments, then less
    reversing is returned.
    """
    if step_m is not None:
        _check_step(step_m)
    radius, s, g, x, y, phi, same = _prepare(start, goal, turning_radius_m)
    if same:
        return _make_path(s, g, radius, [], step_m)
    best = _shortest(x, y, phi)
    if best is None:  # pragma: no cover - LSL always exists
        raise ConfigError("no Reeds-Shepp word reaches the goal (degenerate input)", goal=goal)
    return _make_path(s, g, radius, best[1], step_m)


def reeds_shepp_length(start, goal, turning_radius_m: float) -> float:
    """Length in metres of the shortest Reeds–Shepp path (no path object is built)."""
    radius, _, _, x, y, phi, same = _prepare(start, goal, turning_radius_m)
    if same:
        return 0.0
    best = math.inf
    for _, lens in _raw_candidates(x, y, phi):
        total = 0.0
        for v in lens:
            total += abs(v)
        if total < best:
            best = total
    return best * radius


# --------------------------------------------------------------------------------------
# vectorised length
# --------------------------------------------------------------------------------------


# the wrap of the vectorised lengths, inline for speed (nearest multiple of 2 pi
# subtracted: [-pi, pi], the ends as they fall; adp_ti.model.geometry.wrap_angle is the
# package's wrap to [-pi, pi) everywhere else)
def _vwrap_abs(a):
    """|wrap(a)| for arrays (shortest representative modulo 2 pi)."""
    return np.abs(a - _TWO_PI * np.rint(a * (1.0 / _TWO_PI)))


def _vwrap(a):
    return a - _TWO_PI * np.rint(a * (1.0 / _TWO_PI))


def _lengths_block(x, y, phi):
    """Shortest normalised lengths for 1-D arrays x, y, phi (goal in the start frame):
    :func:`_penalised_lengths_block` with every piece counted once."""
    return _penalised_lengths_block(x, y, phi, 1.0)


def reeds_shepp_lengths(starts, goals, turning_radius_m: float) -> np.ndarray:
    """Shortest Reeds–Shepp lengths (metres) for N pose pairs, vectorised with NumPy.

    ``starts`` is (N, 3); ``goals`` is (N, 3) or a single pose (3,) used for every start
    (as when filling a heuristic look-up table); a single start with (N, 3) goals works
    too.  Returns an (N,) float64 array equal to
    ``reeds_shepp_length`` pair by pair (to rounding).
    """
    radius = _check_radius(turning_radius_m)
    S = _check_pose_array(starts, "starts")
    G = _check_pose_array(goals, "goals")
    if G.shape[0] == 1 and S.shape[0] != 1:
        G = np.broadcast_to(G, S.shape)
    elif S.shape[0] == 1 and G.shape[0] != 1:
        S = np.broadcast_to(S, G.shape)
    elif G.shape[0] != S.shape[0]:
        raise ConfigError(
            f"goals must be one pose or as many as starts ({S.shape[0]}), got {G.shape[0]}",
            field="goals",
        )
    n = S.shape[0]
    out = np.empty(n, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        for i in range(0, n, _BLOCK):
            s = S[i:i + _BLOCK]
            g = G[i:i + _BLOCK]
            c, sn = np.cos(s[:, 2]), np.sin(s[:, 2])
            dx, dy = g[:, 0] - s[:, 0], g[:, 1] - s[:, 1]
            x = (c * dx + sn * dy) / radius
            y = (-sn * dx + c * dy) / radius
            phi = wrap_angle(g[:, 2] - s[:, 2])
            out[i:i + _BLOCK] = _lengths_block(x, y, phi)
    return out * radius


def sample_many(paths, step_m: float):
    """:meth:`ReedsSheppPath.sample` of several paths in one pass of array operations.

    Returns ``(poses (N, 3), gear (N,), steer_sign (N,), offsets (len(paths) + 1,))``:
    path ``i``'s samples are rows ``offsets[i]:offsets[i + 1]``, as its own ``sample``
    gives them (to rounding: the arcs are evaluated by array functions).  The analytic
    shot samples its candidates so, for one launch of the path kernel.  The same
    samples, bit for bit, as :func:`adp_ti.reference.reeds_shepp.sample_many_reference` (tested), with fewer array
    operations: a segment's samples are k * step for k = 1 .. n - 1 (n = ceil(L / step);
    the last of them dropped when it falls within ``_STEP_MERGE`` of the end), then its
    end, already in order, so nothing is sorted."""
    step = _check_step(step_m)
    P = len(paths)
    S_path, S_kind, S_len, S_sgn, S_x, S_y, S_th = [], [], [], [], [], [], []
    starts, goals, first_gear, first_kind = [], [], [], []
    for i, p in enumerate(paths):
        x0, y0, th0 = (float(v) for v in p.start)
        starts.append((x0, y0, th0))
        goals.append(p.goal)
        r = p.turning_radius_m
        segs = p.segments
        if segs:
            first_gear.append(1.0 if segs[0][1] > 0 else -1.0)
            first_kind.append(_STEER[segs[0][0]])
        else:
            first_gear.append(1.0)
            first_kind.append(0)
        for kind, v in segs:
            sg = 1.0 if v > 0 else -1.0
            S_path.append(i)
            S_kind.append(_STEER[kind])
            S_len.append(abs(v))
            S_sgn.append(sg)
            S_x.append(x0)
            S_y.append(y0)
            S_th.append(th0)
            x0, y0, th0 = _advance(x0, y0, th0, kind, abs(v) * sg, r)
    if not S_path:
        poses = np.array([p.start for p in paths], dtype=np.float64).reshape(-1, 3)
        poses[:, 2] = wrap_angle(poses[:, 2])
        return poses, np.ones(P, np.int8), np.zeros(P, np.int8), np.arange(P + 1)
    nseg = len(S_path)
    sp = np.array(S_path)
    kind = np.array(S_kind)
    L, sgn = np.array(S_len), np.array(S_sgn)
    x0, y0, th0 = np.array(S_x), np.array(S_y), np.array(S_th)
    radius = np.array([p.turning_radius_m for p in paths], dtype=np.float64)
    # each segment's samples: k * step (k = 1, 2, ...) short of its end, then its end;
    # k = n (n = ceil(L / step)) is never short of the end: its slot takes the end
    n = np.ceil(L / step).astype(np.int64)
    ends = np.cumsum(n)
    seg = np.repeat(np.arange(nseg), n)
    k = np.arange(seg.size) - np.repeat(ends - n, n) + 1
    d = k * step
    d[ends - 1] = L
    # k = n - 1 may fall within _STEP_MERGE of the end (then merged into it)
    drop = (n >= 2) & ((n - 1) * step >= L - _STEP_MERGE * step)
    if drop.any():
        keep = np.ones(seg.size, dtype=bool)
        keep[(ends - 2)[drop]] = False
        seg, d = seg[keep], d[keep]
    d = d * sgn[seg]
    r = radius[sp[seg]]
    kd, bx, by, bt = kind[seg], x0[seg], y0[seg], th0[seg]
    straight = kd == 0
    pth = np.where(straight, bt, bt + kd * d / r)
    px = np.where(straight, bx + d * np.cos(bt), bx + kd * r * (np.sin(pth) - np.sin(bt)))
    py = np.where(straight, by + d * np.sin(bt), by - kd * r * (np.cos(pth) - np.cos(bt)))
    # every path: its start, then its segments' samples; its goal exactly at the end
    per_path = np.bincount(sp[seg], minlength=P) + 1
    offsets = np.zeros(P + 1, dtype=np.int64)
    np.cumsum(per_path, out=offsets[1:])
    N = int(offsets[-1])
    # sample j of the body goes to row j + (its path's index + 1): one start row per path
    body = np.arange(seg.size) + sp[seg] + 1
    heads = offsets[:-1]
    poses = np.empty((N, 3))
    poses[body, 0], poses[body, 1] = px, py
    poses[body, 2] = wrap_angle(pth)
    gear = np.empty(N, dtype=np.int8)
    steer = np.empty(N, dtype=np.int8)
    gear[body] = sgn[seg].astype(np.int8)
    steer[body] = kd.astype(np.int8)
    gear[heads] = np.array(first_gear).astype(np.int8)
    steer[heads] = np.array(first_kind, dtype=np.int8)
    # the ends exactly as given (sample does not wrap them)
    poses[heads] = starts
    has = per_path > 1
    if has.all():
        poses[offsets[1:] - 1] = goals
    else:
        poses[(offsets[1:] - 1)[has]] = [gl for gl, h in zip(goals, has.tolist()) if h]
    return poses, gear, steer, offsets


def _penalised_lengths_block(x, y, phi, penalty: float):
    """Like :func:`_lengths_block`, with every reverse piece of a word counted
    ``penalty`` times (``inf``: words with a reverse piece are out, so the minimum is
    the forward-only Dubins length).  The families and images are the same; a time-flip
    image drives each piece in the other gear."""
    n = x.size
    sphi, cphi = np.sin(phi), np.cos(phi)
    xb = x * cphi + y * sphi
    yb = x * sphi - y * cphi
    X = np.concatenate([x, -x, x, -x, xb, -xb, xb, -xb])
    Y = np.concatenate([y, y, -y, -y, yb, yb, -yb, -yb])
    P = np.concatenate([phi, -phi, -phi, phi, phi, -phi, -phi, phi])
    SP = np.concatenate([sphi, -sphi, -sphi, sphi, sphi, -sphi, -sphi, sphi])
    m4 = 4 * n
    flip8 = np.tile(np.repeat(np.array([False, True]), n), 4)  # images 1, 3, 5, 7: time-flipped
    flip4 = flip8[:m4]
    inf = np.inf

    def cost(flip, *pieces):
        total = 0.0
        for s in pieces:
            a = np.abs(s)
            if penalty == 1.0:
                total = total + a
                continue
            reverse = (s < 0) != flip
            rev = np.where(a < 1e-12, 0.0, a * penalty) if math.isinf(penalty) else a * penalty
            total = total + np.where(reverse, rev, a)
        return total

    la, lb = X - SP, Y - 1.0 + np.concatenate([cphi] * 8)
    ra, rb = X + SP, Y - 1.0 - np.concatenate([cphi] * 8)
    lr2 = la * la + lb * lb
    lth = np.arctan2(lb, la)
    lr = np.sqrt(lr2)
    rr2_8 = ra * ra + rb * rb
    rr8 = np.sqrt(rr2_8)
    rth8 = np.arctan2(rb, ra)
    P4, rr2, rr, rth = P[:m4], rr2_8[:m4], rr8[:m4], rth8[:m4]
    f = flip4

    best = np.full(m4, inf)
    # LSL: (t, u, phi - t)
    np.minimum(best, cost(f, lth[:m4], lr[:m4], _vwrap(P4 - lth[:m4])), out=best)
    # LSR: (t, u, t - phi)
    q2 = rr2 - 4.0
    ok = q2 >= -_DOMAIN_EPS
    u = np.sqrt(np.maximum(q2, 0.0))
    t = _vwrap(rth + np.arctan2(2.0, u))
    np.minimum(best, np.where(ok, cost(f, t, u, _vwrap(t - P4)), inf), out=best)
    # CCu|CuC: (t, u, -u, t - 2u - phi)
    for c, side in ((0.25 * (2.0 + rr), _HALF_PI), (0.25 * (2.0 - rr), -_HALF_PI)):
        ok = np.abs(c) <= 1.0 + _DOMAIN_EPS
        u = np.arccos(np.clip(c, -1.0, 1.0))
        t = _vwrap(u + rth + side)
        np.minimum(best, np.where(ok, cost(f, t, u, -u, _vwrap(t - 2.0 * u - P4)), inf), out=best)
    # C|CuCu|C: (t, s, s, t - phi)
    c = (20.0 - rr2) * (1.0 / 16.0)
    ok = np.abs(c) <= 1.0 + _DOMAIN_EPS
    s = -np.arccos(np.clip(c, -1.0, 1.0))
    t = _vwrap(rth + _HALF_PI - np.arctan2(np.sin(s), 2.0 - np.cos(s)))
    np.minimum(best, np.where(ok, cost(f, t, s, s, _vwrap(t - P4)), inf), out=best)
    # C|C(pi/2)SC(pi/2)|C: (t, -pi/2, u, -pi/2, t - phi)
    q2 = rr2 - 4.0
    ok = q2 >= -_DOMAIN_EPS
    q = np.sqrt(np.maximum(q2, 0.0))
    for sgn in (-1.0, 1.0):
        u = 4.0 + sgn * q
        t = _vwrap(rth - np.arctan2(sgn * q, -2.0))
        np.minimum(best, np.where(ok, cost(f, t, -_HALF_PI, u, -_HALF_PI, _vwrap(t - P4)), inf), out=best)

    f = flip8
    best8 = np.full(8 * n, inf)
    # C|C|C and C|CC: (t, u, phi - t + u)
    ok = lr <= 4.0 + _DOMAIN_EPS
    u = -2.0 * np.arcsin(np.minimum(0.25 * lr, 1.0))
    t = _vwrap(lth + _PI + 0.5 * u)
    np.minimum(best8, np.where(ok, cost(f, t, u, _vwrap(P - t + u)), inf), out=best8)
    # C|C(pi/2)SL: (t, -pi/2, u, phi - t - pi/2)
    q2 = lr2 - 4.0
    ok = q2 >= -_DOMAIN_EPS
    q = np.sqrt(np.maximum(q2, 0.0))
    for sgn in (-1.0, 1.0):
        u = 2.0 + sgn * q
        t = _vwrap(lth - np.arctan2(sgn * q, -2.0))
        np.minimum(best8, np.where(ok, cost(f, t, -_HALF_PI, u, _vwrap(P - t - _HALF_PI)), inf), out=best8)
    # C|C(pi/2)SR: (t, -pi/2, u, t + pi/2 - phi)
    for u, t in ((2.0 - rr8, rth8 + _HALF_PI), (2.0 + rr8, rth8 - _HALF_PI)):
        t = _vwrap(t)
        np.minimum(best8, cost(f, t, -_HALF_PI, u, _vwrap(t + _HALF_PI - P)), out=best8)

    return np.minimum(best.reshape(4, n).min(axis=0), best8.reshape(8, n).min(axis=0))


def reeds_shepp_penalised_lengths(starts, goal, turning_radius_m: float, reverse_penalty: float) -> np.ndarray:
    """Least Reeds-Shepp cost (metres) from each start (N, 3) to one ``goal`` (3,) with
    every reverse metre counted ``reverse_penalty`` times (>= 1; ``inf``: forward only,
    the Dubins length): the minimum over the Reeds-Shepp words of forward length +
    penalty x reverse length.  With penalty 1 it is :func:`reeds_shepp_lengths`."""
    radius = _check_radius(turning_radius_m)
    p = float(reverse_penalty)
    if not p >= 1.0:
        raise ConfigError(f"reverse_penalty must be >= 1 (or inf), got {reverse_penalty!r}")
    S = _check_pose_array(starts, "starts")
    g = _check_pose_array(goal, "goal")[0]
    out = np.empty(S.shape[0], dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        for i in range(0, S.shape[0], _BLOCK):
            s = S[i:i + _BLOCK]
            c, sn = np.cos(s[:, 2]), np.sin(s[:, 2])
            dx, dy = g[0] - s[:, 0], g[1] - s[:, 1]
            x = (c * dx + sn * dy) / radius
            y = (-sn * dx + c * dy) / radius
            phi = wrap_angle(g[2] - s[:, 2])
            out[i:i + _BLOCK] = _penalised_lengths_block(x, y, phi, p)
    return out * radius
