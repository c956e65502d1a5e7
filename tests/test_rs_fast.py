"""The analytic shot's candidate ranking in plain floats (``ranked_paths``) against its
exact reference (``ranked_paths_pruned``, the earlier form) and the plain form
(``ranked_paths_reference``): the same words in the same order with bit-identical
segment lengths, on random poses and on degenerate ones (zero distance, pure rotation,
straight lines, goals on the solvers' branch boundaries, headings at +-pi), for the
settings the shot uses (paper costs, a reverse penalty, forward only) and others (other
counts, length guards, radii); and a planner with the fast ranking against one with
the reference (statuses, expansions, path bytes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti.model import reeds_shepp as rs

#: (reverse_penalty, forward_only) as the shot passes them: the paper's costs, the
#: default penalty, forward only (with the default penalty, and with penalty 1), others.
SETTINGS = ((1.0, False), (3.0, False), (3.0, True), (1.0, True), (1.5, False), (100.0, False))


def _key(paths):
    """Everything of a list of paths, floats by their bits (so -0.0 != 0.0, NaN == NaN)."""
    def bits(v):
        return float(v).hex()

    return [
        (tuple(map(bits, p.start)), tuple(map(bits, p.goal)), bits(p.turning_radius_m), bits(p.length_m),
         p.word, tuple((k, bits(v)) for k, v in p.segments), p.poses is None)
        for p in paths
    ]


def _check(start, goal, radius, max_len, count, pen, fwd):
    got = rs.ranked_paths(start, goal, radius, max_len, count, pen, fwd)
    want = rs.ranked_paths_pruned(start, goal, radius, max_len, count, pen, fwd)
    assert _key(got) == _key(want), (list(start), list(goal), radius, max_len, count, pen, fwd)
    return got


def _shot_length_guard(start, goal, radius):
    """The shot's guard (expansion.py): 2 x the straight distance + pi R."""
    return 2.0 * math.hypot(goal[0] - start[0], goal[1] - start[1]) + math.pi * radius


def _goal_from_local(start, local, radius):
    """The world goal whose normalised start-frame pose is ``local`` (x, y, phi)."""
    x0, y0, th0 = start
    lx, ly, lphi = local
    c, s = math.cos(th0), math.sin(th0)
    return np.array([x0 + radius * (c * lx - s * ly), y0 + radius * (s * lx + c * ly),
                     rs.wrap_angle(th0 + lphi)])


def test_random_poses_give_the_references_words_bit_for_bit():
    """20,000 random pairs (half near, where the CCC and CCCC words win; goals up to
    40 R away), each setting in turn, the shot's guard and count."""
    rng = np.random.default_rng(7)
    n = 0
    words = 0
    for i in range(20_000):
        radius = (4.0, 0.5, 2.5, 7.0)[i % 4]
        far = 3.0 if i % 2 else 40.0
        start = np.r_[rng.uniform(-30, 30, 2), rng.uniform(-math.pi, math.pi)]
        goal = np.r_[start[:2] + rng.uniform(-far, far, 2) * radius, rng.uniform(-math.pi, math.pi)]
        pen, fwd = SETTINGS[i % len(SETTINGS)]
        words += len(_check(start, goal, radius, _shot_length_guard(start, goal, radius), 12, pen, fwd))
        n += 1
    assert n == 20_000 and words > 150_000


def test_other_counts_guards_and_input_types_agree():
    """Counts from 1 to more than there are words, no length guard and a tight one,
    poses given as lists or float32 arrays (the general pose check)."""
    rng = np.random.default_rng(8)
    for i in range(1500):
        radius = 3.3
        start = np.r_[rng.uniform(-10, 10, 2), rng.uniform(-math.pi, math.pi)]
        goal = np.r_[start[:2] + rng.uniform(-12, 12, 2), rng.uniform(-math.pi, math.pi)]
        pen, fwd = SETTINGS[i % len(SETTINGS)]
        count = (1, 2, 5, 12, 60)[i % 5]
        max_len = (math.inf, _shot_length_guard(start, goal, radius), 0.5 * math.hypot(*(goal[:2] - start[:2])))[i % 3]
        if i % 7 == 0:
            start, goal = list(start), goal.astype(np.float32)
        _check(start, goal, radius, max_len, count, pen, fwd)


def _degenerate_locals():
    """Normalised goals on or beside the solvers' special cases."""
    eps_set = (0.0, 1e-15, -1e-15, 1e-12, -1e-12, 1e-10, -1e-10, 1e-9, -1e-9, 1e-6, -1e-6)
    out = []
    # zero distance and tiny offsets (below and above the zero-length threshold)
    for e in (0.0, 1e-13, -1e-13, 1e-11, -1e-11, 1e-9):
        out += [(e, 0.0, 0.0), (0.0, e, 0.0), (0.0, 0.0, e), (e, e, e)]
    # pure rotation, headings at and beside +-pi, +-pi/2
    for phi in (math.pi, -math.pi, math.pi / 2, -math.pi / 2, 1.0, -2.5, math.pi - 1e-12, -math.pi + 1e-12,
                math.nextafter(math.pi, 0.0), 1e-10):
        out.append((0.0, 0.0, phi))
    # straight ahead / behind, with and without a heading change
    for d in (1e-6, 0.3, 1.0, 2.0, 4.0, 7.5):
        for phi in (0.0, math.pi, -math.pi / 2, 1e-12):
            out += [(d, 0.0, phi), (-d, 0.0, phi), (0.0, d, phi), (0.0, -d, phi)]
    # the circles' centres at the distances where a solver's domain ends: |Gl - A| = 4
    # (LRL), |Gl - A| = 2 and |Gr - A| = 2 (the CSC / CCSC roots; CCu|CuC at r = 2),
    # |Gr - A| = 6 (CCu|CuC), |Gr - A|^2 = 4 or 36 (C|CuCu|C)
    for r in (2.0, 4.0, 6.0):
        for e in eps_set:
            for a in (0.0, 0.7, math.pi / 2, -2.0, math.pi):
                for phi in (0.0, 0.4, -1.3, math.pi / 2, math.pi):
                    rr = r + e
                    sp, cp = math.sin(phi), math.cos(phi)
                    # Gr - A = rr e^{ia}
                    out.append((rr * math.cos(a) - sp, 1.0 + rr * math.sin(a) + cp, phi))
                    # Gl - A = rr e^{ia}
                    out.append((rr * math.cos(a) + sp, 1.0 + rr * math.sin(a) - cp, phi))
    return out


@pytest.mark.parametrize("pen,fwd", SETTINGS)
def test_degenerate_poses_give_the_references_words(pen, fwd):
    rng = np.random.default_rng(9)
    locs = _degenerate_locals()
    assert len(locs) > 1500
    for j, local in enumerate(locs):
        radius = (1.0, 4.0, 0.37)[j % 3]
        start = np.r_[rng.uniform(-20, 20, 2), rng.uniform(-math.pi, math.pi)] if j % 4 else np.zeros(3)
        # the goal built in the start's frame (rounding moves it by ~1e-15), and the
        # normalised local pose itself from the origin at radius 1 (exactly on the case)
        goal = _goal_from_local(start, local, radius)
        _check(start, goal, radius, _shot_length_guard(start, goal, radius), 12, pen, fwd)
        _check(np.zeros(3), np.array(local, dtype=np.float64), 1.0, math.inf, 12, pen, fwd)


def test_the_same_pose_gives_the_zero_length_path_and_far_goals_the_reference():
    s = np.array([1.0, 2.0, 0.5])
    for pen, fwd in SETTINGS:
        got = _check(s, s.copy(), 4.0, 10.0, 12, pen, fwd)
        assert len(got) == 1 and got[0].segments == [] and got[0].length_m == 0.0
        assert _check(s, s.copy(), 4.0, 10.0, 0, pen, fwd) == []
        # normalised coordinates beyond the fast form's bound: the reference itself
        _check(s, np.array([3e150, -1e150, 0.1]), 1.0, math.inf, 12, pen, fwd)
        _check(s, np.array([1e300, 1e300, 2.0]), 1e-3, math.inf, 12, pen, fwd)


def test_the_fast_form_equals_the_plain_reference():
    """The plain form (every candidate verified, then sorted) agrees too."""
    rng = np.random.default_rng(10)
    for i in range(600):
        start = np.r_[rng.uniform(-15, 15, 2), rng.uniform(-3.1, 3.1)]
        goal = np.r_[start[:2] + rng.uniform(-10, 10, 2), rng.uniform(-3.1, 3.1)]
        pen, fwd = SETTINGS[i % len(SETTINGS)]
        ml = _shot_length_guard(start, goal, 4.0)
        got = rs.ranked_paths(start, goal, 4.0, ml, 12, pen, fwd)
        assert _key(got) == _key(rs.ranked_paths_reference(start, goal, 4.0, ml, 12, pen, fwd))


def test_sorted_raw_fast_is_the_solvers_list():
    """Every raw candidate of the plain-float solvers is the solvers' one, in order."""
    rng = np.random.default_rng(11)
    locs = _degenerate_locals()[::7] + [tuple(v) for v in np.c_[rng.uniform(-9, 9, (3000, 2)),
                                                                    rng.uniform(-math.pi, math.pi, 3000)]]
    for x, y, phi in locs:
        x, y, phi = float(x), float(y), rs.wrap_angle(float(phi))
        got = [(t.hex(), k, tuple(v.hex() for v in L)) for t, k, L in rs._sorted_raw_fast(x, y, phi)]
        want = [(t.hex(), k, tuple(float(v).hex() for v in L)) for t, k, L in rs._sorted_raw(x, y, phi)]
        assert got == want, (x, y, phi)


def test_a_planner_with_the_fast_ranking_plans_as_with_the_reference(monkeypatch, tmp_path):
    """Default planner (reverse penalty) and paper driving on paper-scene queries: the
    same statuses, expansions and path bytes with ranked_paths as with the reference."""
    from adp_ti.batch import make_queries
    from adp_ti.planner import Planner
    from adp_ti.scenes import paper_scene
    from adp_ti.search import expansion

    monkeypatch.setenv("ADP_TI_CACHE_DIR", str(tmp_path))
    t = paper_scene("low")
    qs = make_queries(t, 10, seed=1)

    def run(driving):
        pl = Planner(t, driving=driving).prepare()
        out = []
        for q in qs:
            r = pl.plan(q.start, q.goal)
            out.append((r.status, r.stats["expansions"], None if r.path is None else r.path.poses.tobytes()))
        return out

    for driving in ("default", "paper"):
        fast = run(driving)
        monkeypatch.setattr(expansion, "ranked_paths", rs.ranked_paths_pruned)
        ref = run(driving)
        monkeypatch.setattr(expansion, "ranked_paths", rs.ranked_paths)
        assert fast == ref
        assert sum(p is not None for _, _, p in fast) >= 5


def test_crafted_candidate_lists_exercise_the_rules_the_random_poses_rarely_reach(monkeypatch):
    """A candidate list made up for both forms (the solvers' list replaced): a word that
    does not reach the goal (dropped), a near-duplicate pair B, C (lengths 1e-12 apart)
    whose first, B, could not be chosen while its duplicate C, were B left unverified,
    would be (so the pair must be verified together), and a word E whose raw length
    exceeds the count-th penalised length by less than the rounding margin while its own
    penalised length is below it (so it must still be verified)."""
    x, y, phi = -2.0, 1.0, 2.0
    p = 3.0

    def key(lens):
        return sum(abs(v) * (p if v < 0 else 1.0) for v in lens)

    real = []
    for _, kinds, lens in rs._sorted_raw(x, y, phi):
        segs = rs._clean(kinds, lens)
        if len(segs) == len(lens) and rs._reaches(segs, x, y, phi):
            real.append((key(lens), kinds, tuple(lens)))
    real.sort(key=lambda item: item[0])
    k1, kinds1, lens1 = real[0]
    kE, kindsE, lensE = next(r for r in real if r[0] > k1 + 1e-6)
    rev = [r for r in real if any(v < 0 for v in r[2])]
    _, kindsW, W = rev[-1]
    i = next(i for i, v in enumerate(W) if v < 0)

    def bump(eps):
        return tuple(v - eps if j == i else v for j, v in enumerate(W))  # a longer reverse piece

    A2, B, C = bump(0.5e-12), bump(1e-12), W
    kA2 = key(A2)
    assert k1 < kE < key(C) < kA2 < key(B) and kA2 > 3.5, (k1, kE, kA2)
    lists = {
        # the pair: verified together, C is B's duplicate; C alone would displace A2
        "pair": ([(0.5, "LSL", (0.1, 0.2, 0.3)),  # does not reach the goal
                  (1.0, kinds1, lens1), (2.0, kindsW, A2), (3.0, kindsW, B), (3.0 + 1e-12, kindsW, C),
                  (kA2 + 1.0, kindsE, lensE)],  # beyond the count-th length: not verified
                 [lens1, A2]),
        # E's raw length within the margin above the count-th penalised length
        "margin": ([(1.0, kinds1, lens1), (2.0, kindsW, A2), (kA2 + 0.5e-6, kindsE, lensE),
                    (kA2 + 1.0, kindsW, C)],
                   [lens1, lensE]),
    }
    goal = np.array([x, y, phi])
    for name, (crafted, want) in lists.items():
        monkeypatch.setattr(rs, "_sorted_raw", lambda *a: [tuple(c) for c in crafted])
        monkeypatch.setattr(rs, "_sorted_raw_fast", lambda *a: [tuple(c) for c in crafted])
        for count in (1, 2, 3, 4):
            got = _check(np.zeros(3), goal, 1.0, math.inf, count, p, False)
            assert all(q.segments != [("L", 0.1), ("S", 0.2), ("L", 0.3)] for q in got)
        got = rs.ranked_paths(np.zeros(3), goal, 1.0, math.inf, 2, p, False)
        assert [tuple(v for _, v in q.segments) for q in got] == want, name


def test_the_paths_made_without_the_dataclass_init_are_the_dataclass_paths():
    """_path_of sets the fields directly: every field, the values __init__ gives."""
    import dataclasses

    segs = [("L", 0.3), ("R", -1.2), ("S", 2.0), ("L", 1e-12)]
    for lens in (None, tuple(v for _, v in segs)):
        p = rs._path_of((1.0, 2.0, 0.5), (3.0, -1.0, 2.0), 2.5, segs, lens)
        want = rs._make_path((1.0, 2.0, 0.5), (3.0, -1.0, 2.0), 2.5, segs, None)
        assert set(vars(p)) == {f.name for f in dataclasses.fields(rs.ReedsSheppPath)}
        assert _key([p]) == _key([want]) and p == want and repr(p) == repr(want)
        with pytest.raises(dataclasses.FrozenInstanceError):
            p.word = "x"


def test_a_count_of_zero_gives_no_words_and_a_bad_count_is_refused():
    from adp_ti.errors import ConfigError

    s, g = np.zeros(3), np.array([3.0, 1.0, 0.5])
    for pen, fwd in SETTINGS:
        assert rs.ranked_paths(s, g, 4.0, 50.0, 0, pen, fwd) == []
        assert rs.ranked_paths(s, g, 4.0, 50.0, np.int64(3), pen, fwd) == rs.ranked_paths(s, g, 4.0, 50.0, 3, pen, fwd)
        for bad in (-1, 2.5, True, "12", None):
            with pytest.raises(ConfigError, match="count must be an integer"):
                rs.ranked_paths(s, g, 4.0, 50.0, bad, pen, fwd)


@pytest.mark.parametrize("pen,fwd", [(0.5, False), (math.inf, False), (math.inf, True), (1.0 + 1e-15, False)])
def test_penalties_the_shot_never_passes_agree_too(pen, fwd):
    """Below 1, infinite, or next to 1: the skip rule does not rest on the penalty."""
    rng = np.random.default_rng(12)
    for i in range(400):
        s = np.r_[rng.uniform(-10, 10, 2), rng.uniform(-3.1, 3.1)]
        g = np.r_[s[:2] + rng.uniform(-15, 15, 2), rng.uniform(-3.1, 3.1)]
        _check(s, g, 3.0, _shot_length_guard(s, g, 3.0), (12, 3, 30)[i % 3], pen, fwd)
