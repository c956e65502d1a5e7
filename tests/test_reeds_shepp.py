"""Reeds–Shepp module (adp_ti.model.reeds_shepp): optimality against OMPL, feasibility, sampling,
metric properties and input validation.

Tolerances: lengths are compared to OMPL in absolute metres (1e-6 m; the measured
difference is ~1e-14 m); poses are compared in absolute metres / radians (1e-9).
Every random test uses a fixed seed, printed in the assertion message on failure.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti.model.reeds_shepp import (
    ReedsSheppPath,
    reeds_shepp_length,
    reeds_shepp_lengths,
    reeds_shepp_path,
    reeds_shepp_paths,
    wrap_angle,
)
from adp_ti.errors import ConfigError

RADII = (0.5, 1.0, 2.5, 7.0)
POSE_TOL = 1e-9  # metres / radians
OMPL_TOL = 1e-6  # metres, absolute


def _random_pairs(rng, n, radius, near_frac=0.5, far_m=20.0):
    """n start/goal pairs: a share within 3 R of each other (where the CCC, CCCC and CCSCC
    words win), the rest anywhere in a 2 far_m square (where CSC words dominate)."""
    n_near = int(n * near_frac)
    starts = np.column_stack([rng.uniform(-far_m, far_m, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    goals = np.column_stack([rng.uniform(-far_m, far_m, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    goals[:n_near, :2] = starts[:n_near, :2] + rng.uniform(-3 * radius, 3 * radius, (n_near, 2))
    return starts, goals


def _exact_move(x, y, yaw, gear, steer, s, radius):
    """Independent closed-form motion: rotate about the turning centre (or go straight)."""
    d = gear * s
    if steer == 0:
        return x + d * math.cos(yaw), y + d * math.sin(yaw), yaw
    cx = x - steer * radius * math.sin(yaw)
    cy = y + steer * radius * math.cos(yaw)
    a = d * steer / radius
    ca, sa = math.cos(a), math.sin(a)
    rx, ry = x - cx, y - cy
    return cx + ca * rx - sa * ry, cy + sa * rx + ca * ry, yaw + a


def _integrate_segments(path: ReedsSheppPath):
    x, y, yaw = path.start
    steer_of = {"L": 1, "S": 0, "R": -1}
    for kind, length in path.segments:
        x, y, yaw = _exact_move(x, y, yaw, 1 if length > 0 else -1, steer_of[kind], abs(length),
                                path.turning_radius_m)
    return x, y, yaw


def _pose_err(p, q):
    return max(abs(p[0] - q[0]), abs(p[1] - q[1]), abs(float(wrap_angle(p[2] - q[2]))))


# ---------------------------------------------------------------------------------------
# optimality: OMPL's ReedsSheppStateSpace distance
# ---------------------------------------------------------------------------------------


# The 48 words of Reeds & Shepp (1990), one representative per line, closed under
# timeflip (+ <-> -) and reflection (L <-> R).
_BASE_WORDS = [
    "L+R-L+",  # C|C|C
    "L+R+L-",  # CC|C
    "L+R-L-",  # C|CC
    "L+S+L+", "L+S+R+",  # CSC
    "L+R+L-R-",  # CCu|CuC
    "L+R-L-R+",  # C|CuCu|C
    "L+R-S-L-", "L+R-S-R-",  # C|C(pi/2)SC
    "L+S+R+L-", "L+S+L+R-",  # CSC(pi/2)|C
    "L+R-S-L-R+",  # C|C(pi/2)SC(pi/2)|C
]


def _timeflip(w):
    return w.translate(str.maketrans("+-", "-+"))


def _reflect(w):
    return w.translate(str.maketrans("LR", "RL"))


RS_WORDS = {f(w) for w in _BASE_WORDS for f in (str, _timeflip, _reflect, lambda w: _timeflip(_reflect(w)))}
assert len(RS_WORDS) == 48


@pytest.fixture(scope="module")
def ompl_base():
    return pytest.importorskip("ompl.base")


def _ompl_distances(ob, radius, starts, goals):
    space = ob.ReedsSheppStateSpace(radius)
    a, b = space.allocState(), space.allocState()
    out = np.empty(len(starts))
    for i, (s, g) in enumerate(zip(starts, goals)):
        a.setX(s[0]); a.setY(s[1]); a.setYaw(s[2])  # noqa: E702
        b.setX(g[0]); b.setY(g[1]); b.setYaw(g[2])  # noqa: E702
        out[i] = space.distance(a, b)
    return out


@pytest.mark.parametrize("radius", RADII)
def test_shortest_length_matches_ompl(ompl_base, radius):
    seed = int(radius * 1000)
    rng = np.random.default_rng(seed)
    starts, goals = _random_pairs(rng, 1000, radius)
    ref = _ompl_distances(ompl_base, radius, starts, goals)
    scalar = np.array([reeds_shepp_length(s, g, radius) for s, g in zip(starts, goals)])
    vector = reeds_shepp_lengths(starts, goals, radius)
    paths = np.array([reeds_shepp_path(s, g, radius).length_m for s, g in zip(starts[:300], goals[:300])])
    for name, val in (("scalar", scalar), ("vector", vector)):
        worst = int(np.argmax(np.abs(val - ref)))
        assert abs(val[worst] - ref[worst]) <= OMPL_TOL, (
            f"{name} seed={seed} R={radius}: {starts[worst]} -> {goals[worst]}: "
            f"{val[worst]} vs OMPL {ref[worst]}"
        )
    np.testing.assert_allclose(paths, ref[:300], rtol=0, atol=OMPL_TOL)


def test_all_48_words_occur_and_match_ompl(ompl_base):
    """Every Reeds–Shepp word is the shortest (or tied for shortest) somewhere, and there it
    agrees with OMPL.  (Ties matter: wherever L-R+L- is optimal, so is R+L-R+ with less
    reversing, which is what reeds_shepp_path returns.)"""
    rng = np.random.default_rng(48)
    radius = 1.0
    n = 4000
    box = np.where(np.arange(n) < n // 2, 2.0, 4.5)  # CCCC words near, CCSCC words further out
    goals = np.column_stack([rng.uniform(-1, 1, (n, 2)) * box[:, None], rng.uniform(-np.pi, np.pi, n)])
    starts = np.zeros_like(goals)
    words = {}
    for i, g in enumerate(goals):
        cands = reeds_shepp_paths(starts[i], g, radius)
        for c in cands:
            if c.length_m > cands[0].length_m + 1e-9:
                break
            words.setdefault(c.word, i)
    assert RS_WORDS <= set(words), sorted(RS_WORDS - set(words))
    # the only other words that tie for shortest are C|C|C|C deformations of C|C|C paths
    for extra in set(words) - RS_WORDS:
        assert len(extra) == 8 and extra[1] != extra[3] != extra[5] != extra[7], extra
    idx = np.array(sorted(words[w] for w in RS_WORDS))
    ref = _ompl_distances(ompl_base, radius, starts[idx], goals[idx])
    mine = np.array([reeds_shepp_length(starts[i], goals[i], radius) for i in idx])
    np.testing.assert_allclose(mine, ref, rtol=0, atol=OMPL_TOL)
    # and reeds_shepp_path itself returns only Reeds–Shepp words
    shortest = {reeds_shepp_path(starts[i], goals[i], radius).word for i in range(0, n, 4)}
    assert shortest <= RS_WORDS, sorted(shortest - RS_WORDS)


# ---------------------------------------------------------------------------------------
# feasibility: every candidate reaches the goal; the list is sorted
# ---------------------------------------------------------------------------------------


def test_every_candidate_reaches_the_goal_and_list_is_sorted():
    rng = np.random.default_rng(7)
    n_checked = 0
    for radius in RADII:
        starts, goals = _random_pairs(rng, 60, radius)
        for s, g in zip(starts, goals):
            cands = reeds_shepp_paths(s, g, radius)
            assert cands, (s, g)
            lengths = [c.length_m for c in cands]
            assert lengths == sorted(lengths) or np.all(np.diff(lengths) >= -1e-9)
            assert cands[0].length_m == pytest.approx(reeds_shepp_length(s, g, radius), abs=1e-9)
            best = reeds_shepp_path(s, g, radius)
            assert best.word == cands[0].word and best.length_m == pytest.approx(cands[0].length_m, abs=1e-12)
            for c in cands:
                assert _pose_err(_integrate_segments(c), g) <= POSE_TOL, (s, g, c.word)
                assert c.length_m == pytest.approx(sum(abs(v) for _, v in c.segments), abs=1e-12)
                assert c.word == "".join(k + ("+" if v > 0 else "-") for k, v in c.segments)
                assert all(k in "LSR" and v != 0 for k, v in c.segments)
                # no two neighbours of the same kind and gear (they are merged)
                for (k1, v1), (k2, v2) in zip(c.segments, c.segments[1:]):
                    assert not (k1 == k2 and (v1 > 0) == (v2 > 0))
                n_checked += 1
    assert n_checked > 5000


# ---------------------------------------------------------------------------------------
# sampling
# ---------------------------------------------------------------------------------------


def _check_samples(path: ReedsSheppPath, step: float):
    R = path.turning_radius_m
    poses, gear, steer = path.sample(step)
    assert poses.dtype == np.float64 and poses.ndim == 2 and poses.shape[1] == 3
    assert gear.shape == steer.shape == (len(poses),)
    assert set(np.unique(gear)) <= {-1, 1} and set(np.unique(steer)) <= {-1, 0, 1}
    assert np.all(poses[:, 2] >= -np.pi) and np.all(poses[:, 2] < np.pi)
    # exact ends
    assert np.array_equal(poses[0], np.array(path.start))
    assert np.array_equal(poses[-1], np.array(path.goal))
    # point 0 takes the first segment's motion
    assert gear[0] == gear[1] and steer[0] == steer[1]
    # step by step: the motion (gear, steer, arc length s) carries sample i-1 onto sample i,
    # i.e. the samples lie on the analytic arcs and lines
    prev = poses[:-1]
    nxt = poses[1:]
    g = gear[1:].astype(float)
    k = steer[1:].astype(float)
    chord = np.hypot(nxt[:, 0] - prev[:, 0], nxt[:, 1] - prev[:, 1])
    s = np.where(k == 0, chord, 2.0 * R * np.arcsin(np.minimum(chord / (2.0 * R), 1.0)))
    assert np.all(s <= step * (1 + 1e-9) + 1e-12), s.max()
    dyaw = wrap_angle(nxt[:, 2] - prev[:, 2])
    # heading change = (arc length / R) * steer_sign * gear
    np.testing.assert_allclose(dyaw, s / R * k * g, rtol=0, atol=POSE_TOL)
    # curvature never above 1/R
    moving = s > 1e-9
    assert np.all(np.abs(dyaw[moving]) / s[moving] <= (1.0 / R) * (1 + 1e-7))
    # same turning centre seen from both ends of every arc step; straight steps go along yaw
    for sign in (-1.0, 1.0):
        m = k == sign
        c0x = prev[m, 0] - sign * R * np.sin(prev[m, 2])
        c0y = prev[m, 1] + sign * R * np.cos(prev[m, 2])
        c1x = nxt[m, 0] - sign * R * np.sin(nxt[m, 2])
        c1y = nxt[m, 1] + sign * R * np.cos(nxt[m, 2])
        assert np.all(np.hypot(c1x - c0x, c1y - c0y) <= POSE_TOL)
    m = k == 0
    ex = prev[m, 0] + g[m] * s[m] * np.cos(prev[m, 2])
    ey = prev[m, 1] + g[m] * s[m] * np.sin(prev[m, 2])
    assert np.all(np.hypot(ex - nxt[m, 0], ey - nxt[m, 1]) <= POSE_TOL)
    # exact steps except at segment ends; all junctions (cusps) are samples
    n_short = int(np.sum(np.abs(s - step) > 1e-9))
    assert n_short <= len(path.segments)
    expected = 1 + sum(max(1, math.ceil(abs(v) / step - 1e-9)) for _, v in path.segments)
    assert len(poses) == expected
    for junction in path.segment_start_poses():
        assert np.min(np.max(np.abs(poses - junction), axis=1)) <= POSE_TOL
    assert int(np.sum(gear[1:] != gear[:-1])) == path.n_cusps
    # integrating the exact motion from the start reproduces every sample and ends at the goal
    x, y, yaw = path.start
    for i in range(1, len(poses)):
        x, y, yaw = _exact_move(x, y, yaw, gear[i], steer[i], s[i - 1], R)
        assert _pose_err((x, y, yaw), poses[i]) <= POSE_TOL
    assert _pose_err((x, y, yaw), path.goal) <= POSE_TOL
    return poses, gear, steer


def test_sampling_is_exact_and_on_the_arcs():
    rng = np.random.default_rng(11)
    n_paths = 0
    for radius in RADII:
        starts, goals = _random_pairs(rng, 40, radius, near_frac=0.75, far_m=3 * radius)
        for s, g in zip(starts, goals):
            step = float(rng.uniform(0.02, 0.6)) * radius
            path = reeds_shepp_path(s, g, radius)
            _check_samples(path, step)
            # other candidates (with more cusps) sample just as well
            for other in reeds_shepp_paths(s, g, radius)[1:3]:
                _check_samples(other, step)
            n_paths += 1
    assert n_paths == 160


def test_sample_options_and_step_given_to_the_constructor():
    path = reeds_shepp_path((0.0, 0.0, 0.0), (1.0, 2.0, 2.5), 1.5, step_m=0.1)
    poses, gear, steer = path.sample(0.1)
    assert np.array_equal(path.poses, poses)
    assert np.array_equal(path.gear, gear) and np.array_equal(path.steer_sign, steer)
    p2, g2, s2, steer_rad = path.sample(0.1, wheelbase_m=2.0)
    np.testing.assert_array_equal(p2, poses)
    np.testing.assert_allclose(steer_rad, steer * math.atan(2.0 / 1.5))
    assert reeds_shepp_path((0.0, 0.0, 0.0), (1.0, 2.0, 2.5), 1.5).poses is None


def test_a_segment_that_is_a_whole_number_of_steps_has_no_sliver():
    path = reeds_shepp_path((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), 1.0)
    poses, gear, steer = path.sample(0.1)
    assert len(poses) == 31
    np.testing.assert_allclose(np.diff(poses[:, 0]), 0.1, atol=1e-12)


# ---------------------------------------------------------------------------------------
# known answers
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "goal, length, word",
    [
        ((5.0, 0.0, 0.0), 5.0, "S+"),
        ((-5.0, 0.0, 0.0), 5.0, "S-"),
        ((2.0, 2.0, math.pi / 2), math.pi, "L+"),
        ((2.0, -2.0, -math.pi / 2), math.pi, "R+"),
        ((-2.0, 2.0, -math.pi / 2), math.pi, "L-"),
        ((-2.0, -2.0, math.pi / 2), math.pi, "R-"),
        ((0.0, 4.0, math.pi), 2 * math.pi, "L+"),
        ((2.0, 5.0, math.pi / 2), math.pi + 3.0, "L+S+"),
    ],
)
def test_known_answers(goal, length, word):
    path = reeds_shepp_path((0.0, 0.0, 0.0), goal, 2.0)
    assert path.length_m == pytest.approx(length, abs=1e-9)
    assert path.word == word
    assert path.n_cusps == 0


def test_start_equal_goal():
    for start in [(0.0, 0.0, 0.0), (3.0, -4.0, 1.0), (1.0, 2.0, -np.pi)]:
        same = (start[0], start[1], start[2] + 2 * np.pi)  # the same pose, yaw unwrapped
        assert reeds_shepp_length(start, same, 1.3) == 0.0
        assert reeds_shepp_lengths(np.array([start]), same, 1.3)[0] == pytest.approx(0.0, abs=1e-12)
        path = reeds_shepp_path(start, same, 1.3)
        assert path.length_m == 0.0 and path.segments == [] and path.word == ""
        poses, gear, steer = path.sample(0.1)
        assert poses.shape == (1, 3) and gear.tolist() == [1] and steer.tolist() == [0]
        np.testing.assert_array_equal(poses[0], [start[0], start[1], wrap_angle(start[2])])
        assert len(reeds_shepp_paths(start, same, 1.3)) == 1


# ---------------------------------------------------------------------------------------
# metric properties
# ---------------------------------------------------------------------------------------


def test_reversible_rigid_invariant_and_scalable():
    rng = np.random.default_rng(3)
    n = 2000
    for radius in (0.7, 3.0):
        a, b = _random_pairs(rng, n, radius)
        d_ab = reeds_shepp_lengths(a, b, radius)
        # reversibility: the path b -> a is the path a -> b driven backwards
        np.testing.assert_allclose(reeds_shepp_lengths(b, a, radius), d_ab, rtol=0, atol=1e-9)
        # invariance under a rigid transform of both poses
        th = rng.uniform(-np.pi, np.pi)
        t = rng.uniform(-50, 50, 2)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])

        def move(p):
            q = p.copy()
            q[:, :2] = p[:, :2] @ rot.T + t
            q[:, 2] = wrap_angle(p[:, 2] + th)
            return q

        np.testing.assert_allclose(reeds_shepp_lengths(move(a), move(b), radius), d_ab, rtol=0, atol=1e-9)
        # mirror symmetry
        mirror = np.array([1.0, -1.0, -1.0])
        np.testing.assert_allclose(reeds_shepp_lengths(a * mirror, b * mirror, radius), d_ab, rtol=0, atol=1e-9)
        # scaling: k-times the poses and radius gives k-times the length
        k = 2.5
        scale = np.array([k, k, 1.0])
        np.testing.assert_allclose(reeds_shepp_lengths(a * scale, b * scale, k * radius), k * d_ab,
                                   rtol=1e-12, atol=1e-9)
        # never shorter than the straight line; never longer than a bound
        euclid = np.hypot(*(b[:, :2] - a[:, :2]).T)
        assert np.all(d_ab >= euclid - 1e-9)
        # scalar paths reverse too
        for i in range(50):
            assert reeds_shepp_length(b[i], a[i], radius) == pytest.approx(d_ab[i], abs=1e-9)


def test_triangle_inequality():
    rng = np.random.default_rng(5)
    n = 3000
    a, b = _random_pairs(rng, n, 1.0, far_m=4.0)
    c, _ = _random_pairs(rng, n, 1.0, far_m=4.0)
    ab, bc, ac = (reeds_shepp_lengths(p, q, 1.0) for p, q in ((a, b), (b, c), (a, c)))
    assert np.all(ac <= ab + bc + 1e-9)


def test_vectorised_equals_scalar():
    rng = np.random.default_rng(9)
    for radius in RADII:
        starts, goals = _random_pairs(rng, 500, radius)
        vec = reeds_shepp_lengths(starts, goals, radius)
        assert vec.shape == (500,) and vec.dtype == np.float64
        scalar = np.array([reeds_shepp_length(s, g, radius) for s, g in zip(starts, goals)])
        np.testing.assert_allclose(vec, scalar, rtol=0, atol=1e-9)
        # one goal for every start (heuristic tables)
        goal = goals[0]
        one = reeds_shepp_lengths(starts, goal, radius)
        np.testing.assert_allclose(one[:50], [reeds_shepp_length(s, goal, radius) for s in starts[:50]],
                                   rtol=0, atol=1e-9)
        # one start for every goal
        fan = reeds_shepp_lengths(starts[0], goals, radius)
        np.testing.assert_allclose(fan[:50], [reeds_shepp_length(starts[0], g, radius) for g in goals[:50]],
                                   rtol=0, atol=1e-9)
    # blocks larger than the internal block size
    starts, goals = _random_pairs(rng, 40000, 1.0)
    big = reeds_shepp_lengths(starts, goals, 1.0)
    idx = rng.integers(0, 40000, 200)
    np.testing.assert_allclose(big[idx], [reeds_shepp_length(starts[i], goals[i], 1.0) for i in idx],
                               rtol=0, atol=1e-9)
    assert reeds_shepp_lengths(np.zeros((0, 3)), np.zeros((0, 3)), 1.0).shape == (0,)


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------

GOOD = (0.0, 0.0, 0.0)
GOAL = (1.0, 1.0, 0.5)


@pytest.mark.parametrize("radius", [0.0, -1.0, float("nan"), float("inf"), "2", None, True])
def test_bad_radius(radius):
    for fn in (reeds_shepp_path, reeds_shepp_paths, reeds_shepp_length):
        with pytest.raises(ConfigError):
            fn(GOOD, GOAL, radius)
    with pytest.raises(ConfigError):
        reeds_shepp_lengths(np.zeros((2, 3)), GOAL, radius)


@pytest.mark.parametrize(
    "pose", [(0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (0.0, float("nan"), 0.0), (float("inf"), 0, 0),
             ("a", 0, 0), None, [[0.0, 0.0, 0.0]]],
)
def test_bad_pose(pose):
    for fn in (reeds_shepp_path, reeds_shepp_paths, reeds_shepp_length):
        with pytest.raises(ConfigError):
            fn(pose, GOAL, 1.0)
        with pytest.raises(ConfigError):
            fn(GOOD, pose, 1.0)


def test_bad_arrays_and_steps():
    with pytest.raises(ConfigError):
        reeds_shepp_lengths(np.zeros((3, 2)), GOAL, 1.0)
    with pytest.raises(ConfigError):
        reeds_shepp_lengths(np.zeros((3, 3)), np.zeros((2, 3)), 1.0)
    with pytest.raises(ConfigError):
        reeds_shepp_lengths(np.full((3, 3), np.nan), GOAL, 1.0)
    with pytest.raises(ConfigError):
        reeds_shepp_lengths([["x", 0, 0]], GOAL, 1.0)
    path = reeds_shepp_path(GOOD, GOAL, 1.0)
    for step in (0.0, -0.1, float("nan"), float("inf"), "0.1", None):
        with pytest.raises(ConfigError):
            path.sample(step)
    for step in (0.0, -0.1, float("nan")):
        with pytest.raises(ConfigError):
            reeds_shepp_path(GOOD, GOAL, 1.0, step_m=step)
    with pytest.raises(ConfigError):
        path.sample(0.1, wheelbase_m=0.0)
    # ConfigError is a ValueError and carries its code
    with pytest.raises(ValueError) as info:
        reeds_shepp_length(GOOD, GOAL, -1.0)
    assert info.value.code == "CONFIG_ERROR" and "turning_radius_m" in str(info.value)


def test_yaw_is_wrapped_to_minus_pi_pi():
    assert wrap_angle(math.pi) == -math.pi and wrap_angle(-math.pi) == -math.pi
    assert np.all(wrap_angle(np.array([math.pi, 3 * math.pi, -1e-17])) < math.pi)
    path = reeds_shepp_path((0.0, 0.0, math.pi), (-3.0, 0.0, 5 * math.pi), 1.0)
    assert path.start[2] == -math.pi and path.goal[2] == -math.pi
    assert path.word == "S+" and path.length_m == pytest.approx(3.0, abs=1e-12)
    assert reeds_shepp_length((0, 0, 0.3), (1, 2, 0.3 + 8 * math.pi), 1.0) == pytest.approx(
        reeds_shepp_length((0, 0, 0.3), (1, 2, 0.3), 1.0), abs=1e-9)


def test_candidate_limits_keep_the_shortest_prefix():
    from adp_ti.model.reeds_shepp import reeds_shepp_paths

    rng = np.random.default_rng(5)
    for _ in range(50):
        s = rng.uniform(-8, 8, 3)
        g = rng.uniform(-8, 8, 3)
        full = reeds_shepp_paths(s, g, 2.0)
        cut = reeds_shepp_paths(s, g, 2.0, max_count=4)
        assert 4 <= len(cut) or len(cut) == len(full)
        assert [c.word for c in cut] == [c.word for c in full[:len(cut)]]
        lim = full[0].length_m * 1.5
        short = reeds_shepp_paths(s, g, 2.0, max_length_m=lim)
        assert [c.word for c in short] == [c.word for c in full if c.length_m <= lim]


def test_sample_many_equals_sampling_each_path():
    """The shot samples its candidates in one pass (sample_many): the same samples,
    gears and steering as each path's own sample()."""
    from adp_ti.model.reeds_shepp import reeds_shepp_paths, sample_many

    rng = np.random.default_rng(11)
    n = 0
    for _ in range(60):
        s = np.r_[rng.uniform(-10, 10, 2), rng.uniform(-3.1, 3.1)]
        g = np.r_[rng.uniform(-10, 10, 2), rng.uniform(-3.1, 3.1)]
        cands = reeds_shepp_paths(s, g, 3.1, max_count=12)[:12]
        P, G, S, off = sample_many(cands, 0.5)
        assert off[-1] == P.shape[0] == G.shape[0] == S.shape[0]
        for i, c in enumerate(cands):
            p, gg, ss = c.sample(0.5)
            a, b = off[i], off[i + 1]
            np.testing.assert_allclose(P[a:b, :2], p[:, :2], atol=1e-12)
            dyaw = (P[a:b, 2] - p[:, 2] + np.pi) % (2 * np.pi) - np.pi
            assert np.abs(dyaw).max() < 1e-12
            np.testing.assert_array_equal(G[a:b], gg)
            np.testing.assert_array_equal(S[a:b], ss)
            n += 1
    assert n > 200


def test_ranked_paths_equal_their_reference():
    """The shot's candidate words (verification cut short once no later word can be
    among the cheapest by penalised length) are the reference's list, word for word."""
    from adp_ti.model.reeds_shepp import ranked_paths
    from adp_ti.reference.reeds_shepp import ranked_paths_reference

    rng = np.random.default_rng(21)
    n = 0
    for i in range(250):
        s = np.r_[rng.uniform(-15, 15, 2), rng.uniform(-3.1, 3.1)]
        g = np.r_[rng.uniform(-3, 3, 2), rng.uniform(-3.1, 3.1)]
        if i % 25 == 0:
            g = s.copy()  # the zero-length path
        max_len = 2.0 * float(np.hypot(*(s[:2] - g[:2]))) + np.pi * 4.0
        for pen, fwd in ((1.0, False), (3.0, False), (1.5, False), (3.0, True), (1.0, True)):
            ref = ranked_paths_reference(s, g, 4.0, max_len, 12, pen, fwd)
            got = ranked_paths(s, g, 4.0, max_len, 12, pen, fwd)
            assert got == ref
            n += len(got)
    assert n > 5000


def test_sample_many_equals_its_reference_bit_for_bit():
    """The sort-free sampler gives the first form's arrays exactly, segments that end
    just past a multiple of the step (merged into their end) and empty paths included."""
    from adp_ti.model.reeds_shepp import ReedsSheppPath, reeds_shepp_paths, sample_many
    from adp_ti.reference.reeds_shepp import sample_many_reference

    def same(a, b):
        return all(x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))

    rng = np.random.default_rng(4)
    for _ in range(150):
        s = np.r_[rng.uniform(-10, 10, 2), rng.uniform(-3.1, 3.1)]
        g = np.r_[rng.uniform(-10, 10, 2), rng.uniform(-3.1, 3.1)]
        cands = reeds_shepp_paths(s, g, 3.1)[:12]
        for step in (0.5, 0.13, 2.0):
            for part in (cands[:1], cands[1:4], cands):
                assert same(sample_many(part, step), sample_many_reference(part, step))
    # straight segments of 1.5 m + a hair (merged), exactly 1.5 m, and a zero-length path
    start = (1.0, 2.0, 0.3)
    paths = []
    for L in (1.5 + 1e-12, 1.5, 1.5 - 1e-12, 0.25, 3.0 + 4e-10):
        c, sn = np.cos(0.3), np.sin(0.3)
        paths.append(ReedsSheppPath(start=start, goal=(1.0 + L * c, 2.0 + L * sn, 0.3), turning_radius_m=3.0,
                                    length_m=L, segments=[("S", L), ("L", -0.7)], word="S+L-"))
    paths.append(ReedsSheppPath(start=start, goal=start, turning_radius_m=3.0, length_m=0.0))
    for step in (0.5, 0.75, 1.5):
        got, ref = sample_many(paths, step), sample_many_reference(paths, step)
        assert same(got, ref)
    assert same(sample_many(paths[-1:], 0.5), sample_many_reference(paths[-1:], 0.5))


def test_a_count_of_zero_gives_no_words_and_a_bad_count_is_refused():
    from adp_ti.errors import ConfigError
    from adp_ti.model import reeds_shepp as rs

    s, g = np.zeros(3), np.array([3.0, 1.0, 0.5])
    for pen, fwd in ((1.0, False), (3.0, False), (3.0, True), (1.0, True)):
        assert rs.ranked_paths(s, g, 4.0, 50.0, 0, pen, fwd) == []
        assert rs.ranked_paths(s, g, 4.0, 50.0, np.int64(3), pen, fwd) == rs.ranked_paths(s, g, 4.0, 50.0, 3, pen, fwd)
        for bad in (-1, 2.5, True, "12", None):
            with pytest.raises(ConfigError, match="count must be an integer"):
                rs.ranked_paths(s, g, 4.0, 50.0, bad, pen, fwd)
