"""Plain forms of the Reeds-Shepp helpers the analytic shot uses
(:mod:`adp_ti.model.reeds_shepp`): tested equal to the fast ones."""

from __future__ import annotations

import numpy as np

from ..model.geometry import wrap_angle
from ..model.reeds_shepp import (
    _STEER, _STEP_MERGE, ReedsSheppPath, _advance, _check_step, _penalised_key, reeds_shepp_paths,
)


def ranked_paths_reference(start, goal, turning_radius_m: float, max_length_m: float, count: int,
                           reverse_penalty: float = 1.0, forward_only: bool = False) -> list[ReedsSheppPath]:
    """The analytic shot's candidate words, the plain way (the reference of
    :func:`adp_ti.model.reeds_shepp.ranked_paths`): every candidate within ``max_length_m``, forward-only words
    alone with ``forward_only``, stably sorted by the penalised length
    (:func:`_penalised_key`), the first ``count``; with penalty 1 and both gears, the
    ``count`` shortest (:func:`reeds_shepp_paths`)."""
    if reverse_penalty == 1.0 and not forward_only:
        return reeds_shepp_paths(start, goal, turning_radius_m, max_length_m=max_length_m,
                                 max_count=count)[:count]
    cands = reeds_shepp_paths(start, goal, turning_radius_m, max_length_m=max_length_m)
    if forward_only:
        cands = [c for c in cands if all(L >= 0 for _, L in c.segments)]
    p = reverse_penalty
    return sorted(cands, key=lambda c: _penalised_key(c.segments, p))[:count]


def sample_many_reference(paths, step_m: float):
    """The plain form of :func:`adp_ti.model.reeds_shepp.sample_many` (its test reference): the same samples.

    Returns ``(poses (N, 3), gear (N,), steer_sign (N,), offsets (len(paths) + 1,))``:
    path ``i``'s samples are rows ``offsets[i]:offsets[i + 1]``, as its own ``sample``
    gives them (to rounding: the arcs are evaluated by array functions).  The analytic
    shot samples its candidates so, for one launch of the path kernel."""
    step = _check_step(step_m)
    S_path, S_kind, S_len, S_sgn, S_x, S_y, S_th = [], [], [], [], [], [], []
    for i, p in enumerate(paths):
        x0, y0, th0 = (float(v) for v in p.start)
        for kind, v in p.segments:
            S_path.append(i)
            S_kind.append(_STEER[kind])
            S_len.append(abs(v))
            S_sgn.append(1.0 if v > 0 else -1.0)
            S_x.append(x0)
            S_y.append(y0)
            S_th.append(th0)
            x0, y0, th0 = _advance(x0, y0, th0, kind, abs(v) * (1.0 if v > 0 else -1.0), p.turning_radius_m)
    P = len(paths)
    radius = np.array([p.turning_radius_m for p in paths], dtype=np.float64)
    if not S_path:
        poses = np.array([p.start for p in paths], dtype=np.float64).reshape(-1, 3)
        poses[:, 2] = wrap_angle(poses[:, 2])
        return poses, np.ones(P, np.int8), np.zeros(P, np.int8), np.arange(P + 1)
    sp, kind = np.array(S_path), np.array(S_kind)
    L, sgn = np.array(S_len), np.array(S_sgn)
    x0, y0, th0 = np.array(S_x), np.array(S_y), np.array(S_th)
    # each segment's samples: k * step (k = 1, 2, ...) short of its end, then its end
    n = np.ceil(L / step).astype(np.int64)
    rep = np.repeat(np.arange(sp.size), n)
    k = np.arange(rep.size) - np.repeat(np.cumsum(n) - n, n) + 1
    d = k * step
    keep = d < (L - _STEP_MERGE * step)[rep]
    seg = np.concatenate([rep[keep], np.arange(sp.size)])
    d = np.concatenate([d[keep], L])
    order = np.lexsort((d, seg))
    seg, d = seg[order], d[order] * sgn[seg[order]]
    r = radius[sp[seg]]
    kd, bx, by, bt = kind[seg], x0[seg], y0[seg], th0[seg]
    pth = np.where(kd == 0, bt, bt + kd * d / r)
    px = np.where(kd == 0, bx + d * np.cos(bt), bx + kd * r * (np.sin(pth) - np.sin(bt)))
    py = np.where(kd == 0, by + d * np.sin(bt), by - kd * r * (np.cos(pth) - np.cos(bt)))
    # every path: its start, then its segments' samples; its goal exactly at the end
    per_path = np.bincount(sp[seg], minlength=P) + 1
    offsets = np.zeros(P + 1, dtype=np.int64)
    np.cumsum(per_path, out=offsets[1:])
    N = offsets[-1]
    poses = np.empty((N, 3))
    gear = np.empty(N, dtype=np.int8)
    steer = np.empty(N, dtype=np.int8)
    body = np.ones(N, dtype=bool)
    body[offsets[:-1]] = False
    poses[body] = np.stack([px, py, pth], 1)
    gear[body] = sgn[seg].astype(np.int8)
    steer[body] = kd.astype(np.int8)
    first_seg = np.searchsorted(sp, np.arange(P))
    has = np.bincount(sp, minlength=P) > 0
    for i, p in enumerate(paths):
        a = offsets[i]
        poses[a] = p.start
        gear[a] = int(sgn[first_seg[i]]) if has[i] else 1
        steer[a] = int(kind[first_seg[i]]) if has[i] else 0
        if has[i]:
            poses[offsets[i + 1] - 1] = p.goal
    poses[:, 2] = wrap_angle(poses[:, 2])
    for i, p in enumerate(paths):  # the ends exactly as given (sample does not wrap them)
        poses[offsets[i]] = p.start
        if has[i]:
            poses[offsets[i + 1] - 1] = p.goal
    return poses, gear, steer, offsets
