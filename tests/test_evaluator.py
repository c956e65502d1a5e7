"""The Taichi evaluator against the NumPy float64 evaluator, and hand-built terrains
whose rejection reasons are known."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from adp_ti import CostParams, Hazard, PrimitiveTable, Terrain, Vehicle
from adp_ti.model.costs import I_B, I_G, I_L, I_O, I_S, I_THETA, N_COSTS
from adp_ti.errors import ConfigError
from adp_ti.evaluation.taichi_evaluator import Evaluator, clearance_bound_layers
from adp_ti.kernels.layout import (
    REASON_NAMES, R_BOUNDS, R_CLEARANCE, R_COLLISION, R_HAZARD, R_LIFTOFF, R_OK, R_PITCH,
    R_ROLL, R_UNKNOWN,
)
from adp_ti.reference.evaluator import NumpyEvaluator
from adp_ti.scenes import small_scene

VEH = Vehicle()
RES = 0.5


def flat(H=60, W=60, z=0.0, **kw):
    return Terrain(elevation=np.full((H, W), z, dtype=np.float32), resolution_m=RES, **kw)


def grid_xy(t):
    xs, ys = t.cell_centres()
    return np.meshgrid(xs, ys)


def random_parents(t, n, rng, margin=3.0):
    x0, x1, y0, y1 = t.extent_m
    return np.stack([rng.uniform(x0 + margin, x1 - margin, n), rng.uniform(y0 + margin, y1 - margin, n),
                     rng.uniform(-math.pi, math.pi, n)], 1)


# Named tolerances of the fused kernels (float32, a whole primitive or path) against the
# float64 reference; the stage-by-stage tests at the end of the file are tighter.
FUSED_POSE_ATOL_M = 2e-4      # end-pose x, y after 8 sub-steps
FUSED_YAW_ATOL_RAD = 1e-4
FUSED_ANGLE_ATOL_RAD = 2e-5   # pitch / roll
FUSED_HEIGHT_ATOL_M = 2e-4    # z, clearance (the kernel's clearance is a lower bound)
FUSED_FORCE_RTOL_OF_WEIGHT = 2e-4
FUSED_TERMS_RTOL, FUSED_TERMS_ATOL = 1e-3, 2e-3
REASON_AGREEMENT = 0.995      # float32 may flip a pose lying exactly on a threshold


@pytest.fixture(scope="module", params=["low", "high"])
def scene_pair(request):
    t = small_scene(request.param, seed=2)
    return t, Evaluator(t), NumpyEvaluator(t)


def test_primitives_match_reference(scene_pair, rng):
    t, ev, ref = scene_pair
    B = 60
    p = random_parents(t, B, rng)
    gear = rng.choice([-1.0, 0.0, 1.0], B)
    steer = rng.uniform(-0.5, 0.5, B)
    pitch, roll = rng.uniform(-0.1, 0.1, B), rng.uniform(-0.1, 0.1, B)
    a = ev.evaluate(p, gear, steer, pitch, roll)
    b = ref.evaluate(p, gear, steer, pitch, roll)
    assert a.end_poses.shape == (B, ev.n_primitives, 3) and a.terms.shape == (B, ev.n_primitives, 8)
    agree = a.reason == b.reason
    # float32 vs float64 can flip a pose sitting exactly on a threshold; nothing more
    assert agree.mean() >= REASON_AGREEMENT, [(REASON_NAMES[i], REASON_NAMES[j]) for i, j in
                                   zip(a.reason[~agree], b.reason[~agree])]
    assert len(set(b.reason.ravel())) >= 3  # the scene exercises several reasons
    np.testing.assert_allclose(a.end_poses[..., :2], b.end_poses[..., :2], atol=FUSED_POSE_ATOL_M)
    dyaw = (a.end_poses[..., 2] - b.end_poses[..., 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dyaw).max() < FUSED_YAW_ATOL_RAD
    v = a.valid & b.valid
    assert v.sum() > 50
    np.testing.assert_allclose(a.terms[v], b.terms[v], rtol=FUSED_TERMS_RTOL, atol=FUSED_TERMS_ATOL)
    np.testing.assert_allclose(a.end_pitch[v], b.end_pitch[v], atol=FUSED_ANGLE_ATOL_RAD)
    np.testing.assert_allclose(a.end_roll[v], b.end_roll[v], atol=FUSED_ANGLE_ATOL_RAD)
    # the kernel's clearance is a guaranteed lower bound (fast path), never above the truth
    assert np.all(a.min_clearance[v] <= b.min_clearance[v] + FUSED_HEIGHT_ATOL_M)
    assert np.all(a.terms[~a.valid] == 0)
    np.testing.assert_array_equal(a.fail_step[agree], b.fail_step[agree])


def test_reverse_time_primitives_match_reference(scene_pair, rng):
    """The goal side's reverse-time mode: kernel against the float64 twin."""
    t, ev, ref = scene_pair
    B = 60
    p = random_parents(t, B, rng)
    a = ev.evaluate(p, reverse=True)
    b = ref.evaluate(p, reverse=True)
    agree = a.reason == b.reason
    assert agree.mean() >= REASON_AGREEMENT
    assert len(set(b.reason.ravel())) >= 3
    np.testing.assert_allclose(a.end_poses[..., :2], b.end_poses[..., :2], atol=FUSED_POSE_ATOL_M)
    dyaw = (a.end_poses[..., 2] - b.end_poses[..., 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dyaw).max() < FUSED_YAW_ATOL_RAD
    np.testing.assert_array_equal(a.fail_step[agree], b.fail_step[agree])
    # reverse time is not forward driving in the other gear (that is a different motion)
    fwd = ref.evaluate(p)
    assert np.abs(fwd.end_poses[..., :2] - b.end_poses[..., :2]).max() > 0.05


def test_skip_mask_matches_reference_and_leaves_the_other_pairs_alone(scene_pair, rng):
    """PI_SKIP: masked pairs are not evaluated (R_SKIPPED), the others are as without it."""
    from adp_ti.kernels import layout as lay

    t, ev, ref = scene_pair
    B, P = 40, ev.n_primitives
    p = random_parents(t, B, rng)
    mask = rng.integers(0, 1 << P, B)
    packed = np.zeros((B, lay.PARENT_IN), dtype=np.float32)
    packed[:, 0:3] = ev.to_local(p)
    packed[:, lay.PI_DIR] = 1.0
    full = ev.evaluate_packed(packed).copy()
    packed[:, lay.PI_SKIP] = mask
    got = ev.evaluate_packed(packed).copy()
    want = ref.evaluate_packed(packed)
    bits = ((mask[:, None] >> np.arange(P)[None, :]) & 1) == 1
    assert np.all(got[..., lay.PO_REASON][bits] == lay.R_SKIPPED)
    assert np.all(want[..., lay.PO_REASON][bits] == lay.R_SKIPPED)
    np.testing.assert_array_equal(got[~bits], full[~bits])
    agree = got[..., lay.PO_REASON][~bits] == want[..., lay.PO_REASON][~bits]
    assert agree.mean() >= REASON_AGREEMENT


def test_reverse_time_child_is_the_exact_predecessor(scene_pair, rng):
    """Every reverse-time child q' of q, driven forward with the opposite gear and the same
    steering, ends on q (float64: to rounding), and the forward primitive is valid exactly
    when the reverse one is (the same swept poses)."""
    t, ev, ref = scene_pair
    B = 40
    q = random_parents(t, B, rng)
    back = ref.evaluate(q, reverse=True)
    P = ref.n_primitives
    gear, steer = ref.primitives.gear, ref.primitives.steer_rad
    agree_valid = 0
    for k in range(P):
        opp = int(np.flatnonzero((gear == -gear[k]) & np.isclose(steer, steer[k]))[0])
        children = back.end_poses[:, k]
        on_map = back.reason[:, k] != R_BOUNDS
        fwd = ref.evaluate(children[on_map])
        end = fwd.end_poses[:, opp]
        np.testing.assert_allclose(end[:, :2], q[on_map, :2], atol=1e-9)
        dyaw = (end[:, 2] - q[on_map, 2] + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(dyaw).max() < 1e-9
        # validity: the reverse run checks poses n-1..0 (0 = q'), the forward run from q'
        # checks 1..n (n = q); for a valid q, the reverse primitive is valid exactly when
        # q' is valid and the forward primitive from it is
        qv = ref.evaluate_path(q[on_map]).reason == R_OK
        cv = ref.evaluate_path(children[on_map]).reason == R_OK
        np.testing.assert_array_equal((fwd.valid[:, opp] & cv)[qv], back.valid[on_map][qv, k])
        agree_valid += int(back.valid[on_map][qv, k].sum())
    assert agree_valid > 50


def test_path_matches_reference(scene_pair, rng):
    t, ev, ref = scene_pair
    M = 400
    p = random_parents(t, M, rng, margin=0.0)
    gear = rng.choice([-1.0, 1.0], M)
    steer = rng.uniform(-0.5, 0.5, M)
    a, b = ev.evaluate_path(p, gear, steer), ref.evaluate_path(p, gear, steer)
    agree = a.reason == b.reason
    assert agree.mean() >= REASON_AGREEMENT
    np.testing.assert_allclose(a.pitch_rad, b.pitch_rad, atol=FUSED_ANGLE_ATOL_RAD)
    np.testing.assert_allclose(a.roll_rad, b.roll_rad, atol=FUSED_ANGLE_ATOL_RAD)
    np.testing.assert_allclose(a.clearance_m, b.clearance_m, atol=FUSED_HEIGHT_ATOL_M)
    np.testing.assert_allclose(a.z_m, b.z_m, atol=FUSED_HEIGHT_ATOL_M)
    np.testing.assert_allclose(a.forces_n, b.forces_n, atol=FUSED_FORCE_RTOL_OF_WEIGHT * VEH.weight_n)
    np.testing.assert_allclose(a.obstacle_dist_m, b.obstacle_dist_m, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(a.terms, b.terms, rtol=FUSED_TERMS_RTOL, atol=FUSED_TERMS_ATOL)


def test_primitive_equals_sum_of_its_path(scene_pair, rng):
    """The path entry point scores a primitive's sub-step poses exactly as the batch kernel
    does: one evaluator, two entry points, the same eight costs."""
    from adp_ti.reference.physics import step_pose

    t, ev, _ = scene_pair
    p = random_parents(t, 30, rng)
    a = ev.evaluate(p, gear=1.0, steer=0.1)
    checked = 0
    for b in range(p.shape[0]):
        for k in range(ev.n_primitives):
            if not a.valid[b, k]:
                continue
            d, delta = ev.primitives.gear[k], ev.primitives.steer_rad[k]
            pts = [p[b]]
            x, y, yaw = p[b]
            for _ in range(ev.n_sub):
                x, y, yaw = step_pose(x, y, yaw, d, delta, ev.step_m, VEH.wheelbase_m)
                pts.append([x, y, yaw])
            pe = ev.evaluate_path(np.array(pts), gear=[1.0] + [d] * ev.n_sub,
                                  steer=[0.1] + [delta] * ev.n_sub)
            assert pe.all_valid
            # the parent's pitch/roll (bump reference) is the path's first point
            a1 = ev.evaluate(p[b:b + 1], 1.0, 0.1, pe.pitch_rad[0], pe.roll_rad[0])
            np.testing.assert_allclose(pe.terms[1:].sum(0), a1.terms[0, k], rtol=1e-4, atol=1e-4)
            checked += 1
            break
    assert checked >= 10


def test_batch_equals_sequential(scene_pair, rng):
    t, ev, _ = scene_pair
    p = random_parents(t, 200, rng)  # above the serial threshold: the parallel kernel
    a = ev.evaluate(p, 1.0)
    for b in rng.choice(200, 8, replace=False):
        one = ev.evaluate(p[b:b + 1], 1.0)  # serial kernel
        np.testing.assert_array_equal(one.reason[0], a.reason[b])
        np.testing.assert_allclose(one.terms[0], a.terms[b], rtol=1e-6, atol=1e-6)


def test_flat_open_ground():
    t = flat()
    ev = Evaluator(t)
    r = ev.evaluate(np.array([[15.0, 15.0, 0.3]]), gear=1.0, steer=0.0)
    assert r.valid.all()
    L = ev.n_sub * ev.step_m
    np.testing.assert_allclose(r.terms[0, :, I_L], L, rtol=1e-6)
    np.testing.assert_allclose(r.terms[0, :, I_S], np.abs(ev.primitives.steer_rad) * L, rtol=1e-5)
    np.testing.assert_allclose(r.terms[0, :, I_G], (ev.primitives.gear == -1).astype(float))
    np.testing.assert_allclose(r.terms[0, :, I_THETA], np.abs(ev.primitives.steer_rad), rtol=1e-5)
    assert np.all(r.terms[0, :, I_B] < 1e-5) and np.all(r.terms[0, :, I_O] < 1e-9)
    pe = ev.evaluate_path(np.array([[15.0, 15.0, 0.3], [16.0, 15.0, 0.3]]))
    np.testing.assert_allclose(pe.pitch_rad, 0, atol=1e-7)
    np.testing.assert_allclose(pe.roll_rad, 0, atol=1e-7)
    np.testing.assert_allclose(pe.forces_n, VEH.weight_n / 4, rtol=1e-5)
    np.testing.assert_allclose(pe.clearance_m, VEH.ground_clearance_m, atol=1e-5)
    # unit cost on flat, certain, open ground driving straight is 1.0
    np.testing.assert_allclose(pe.unit_costs(np.ones(8)), 1.0, atol=1e-6)
    # primitive end poses follow the bicycle model: straight forward moves 4 m
    k = int(np.flatnonzero((ev.primitives.steer_rad == 0) & (ev.primitives.gear == 1))[0])
    np.testing.assert_allclose(r.end_poses[0, k], [15 + L * math.cos(0.3), 15 + L * math.sin(0.3), 0.3],
                               atol=1e-4)


def _reason_at(t, pose, **kw):
    a = Evaluator(t, **kw).evaluate_path(np.array([pose]))
    b = NumpyEvaluator(t, **kw).evaluate_path(np.array([pose]))
    assert a.reason[0] == b.reason[0], (REASON_NAMES[a.reason[0]], REASON_NAMES[b.reason[0]])
    return int(a.reason[0])


def test_reason_bounds():
    assert _reason_at(flat(), (0.3, 15.0, 0.0)) == R_BOUNDS  # rear bumper at x = -0.1
    assert _reason_at(flat(), (0.5, 15.0, 0.0)) == R_OK  # rear bumper at x = 0.1
    assert _reason_at(flat(), (15.0, 15.0, 0.0)) == R_OK


def test_reason_collision_for_a_cell_deep_inside_the_footprint():
    """An obstacle cell strictly inside the rectangle, far from its outline."""
    obst = np.zeros((60, 60), bool)
    obst[30, 31] = True  # centre (15.75, 15.25)
    t = flat(obstacles=obst)
    # rear axle at x=14.85 -> vehicle centre at x=15.75, right over the cell
    assert _reason_at(t, (14.85, 15.25, 0.0)) == R_COLLISION
    # the same cell outside the (rotated) rectangle: free
    assert _reason_at(t, (14.85, 18.0, 0.0)) == R_OK
    # a primitive that drives over it is rejected for collision at the right sub-step
    ev = Evaluator(t)
    r = ev.evaluate(np.array([[10.0, 15.25, 0.0]]), gear=1.0)
    k = int(np.flatnonzero((ev.primitives.steer_rad == 0) & (ev.primitives.gear == 1))[0])
    assert r.reason[0, k] == R_COLLISION and 1 <= r.fail_step[0, k] <= ev.n_sub


def test_collision_exact_at_the_rectangle_edge():
    obst = np.zeros((60, 60), bool)
    obst[30, 30] = True  # centre (15.25, 15.25)
    t = flat(obstacles=obst)
    hw = VEH.collision_half_width_m
    # vehicle centre straight below the cell by hw -/+ 1 cm (heading 0: dy = 15.25 - cy)
    inside = (15.25 - VEH.wheelbase_m / 2, 15.25 - hw + 0.01, 0.0)
    outside = (15.25 - VEH.wheelbase_m / 2, 15.25 - hw - 0.01, 0.0)
    assert _reason_at(t, inside) == R_COLLISION
    assert _reason_at(t, outside) == R_OK


def test_reason_unknown_terrain():
    valid = np.ones((60, 60), np.uint8)
    valid[28:33, 28:33] = 0
    z = np.zeros((60, 60))
    z[28:33, 28:33] = np.nan
    t = Terrain(elevation=z, resolution_m=RES, valid=valid)
    assert _reason_at(t, (14.0, 15.0, 0.0)) == R_UNKNOWN


def test_reason_pitch_and_roll_on_steep_planes():
    t = flat()
    X, Y = grid_xy(t)
    steep = Terrain(elevation=np.tan(math.radians(30)) * X, resolution_m=RES)
    assert _reason_at(steep, (15.0, 15.0, 0.0)) == R_PITCH  # climbing the slope
    assert _reason_at(steep, (15.0, 15.0, math.pi / 2)) == R_ROLL  # across it
    gentle = Terrain(elevation=np.tan(math.radians(10)) * X, resolution_m=RES)
    assert _reason_at(gentle, (15.0, 15.0, 0.0)) == R_OK


def test_reason_lift_off_on_a_twist():
    t = flat()
    X, Y = grid_xy(t)
    # a saddle z = k (x - x0)(y - y0): diagonal wheels high, the other pair low
    twist = Terrain(elevation=0.4 * (X - 15.9) * (Y - 15.0), resolution_m=RES)
    assert _reason_at(twist, (15.0, 15.0, 0.0)) == R_LIFTOFF


def test_rock_between_the_wheels_vs_under_a_wheel():
    t = flat()
    X, Y = grid_xy(t)
    pose = (14.0, 15.0, 0.0)  # vehicle centre (14.9, 15.0); wheels at y = 15 +- 0.7

    def rock(x0, y0, h):
        return Terrain(elevation=h * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * 0.4**2)),
                       resolution_m=RES)

    # a 0.2 m rock between the wheels (on a cell centre) passes under the 0.3 m clearance
    assert _reason_at(rock(14.75, 15.25, 0.2), pose) == R_OK
    # ... a 0.6 m one scrapes
    assert _reason_at(rock(14.75, 15.25, 0.6), pose) == R_CLEARANCE
    # the 0.5 m rock under the front-left wheel tilts the body instead of scraping it
    assert _reason_at(rock(14.0 + VEH.wheelbase_m, 15.7, 0.5), pose) in (R_OK, R_ROLL, R_PITCH,
                                                                          R_LIFTOFF)
    ok = Evaluator(rock(14.0 + VEH.wheelbase_m, 15.7, 0.5)).evaluate_path(np.array([pose]))
    assert ok.roll_rad[0] < -0.05 and ok.pitch_rad[0] > 0.02  # left-front lifted


def test_reason_hazard_inside_lethal_radius():
    t = flat(hazards=[Hazard(20.0, 15.0, 3.0, 10.0)])
    assert _reason_at(t, (18.0, 15.0, 0.0)) == R_HAZARD  # centre 1.1 m from the hazard
    pe = Evaluator(t).evaluate_path(np.array([[10.0, 15.0, 0.0], [11.0, 15.0, 0.0]]))
    assert pe.all_valid and pe.terms[1, 6] > 0  # inside the general radius: a cost


def test_clearance_margin_option():
    t = flat()
    assert _reason_at(t, (15.0, 15.0, 0.0), cost_params=CostParams(clearance_margin_m=0.35)) == R_CLEARANCE


# ---- properties -------------------------------------------------------------------------

_ev_cache = {}


def _bumpy(seed):
    rng = np.random.default_rng(seed)
    z = rng.normal(0, 0.03, (40, 40)).cumsum(0).cumsum(1) * 0.03
    return Terrain(elevation=z - z.mean(), resolution_m=RES)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), h=st.floats(0.01, 0.4), du=st.floats(-0.3, 2.2),
       dv=st.floats(-0.45, 0.45))
def test_raising_terrain_away_from_the_wheels_never_increases_clearance(seed, h, du, dv):
    t = _bumpy(seed % 5)
    pose = np.array([[9.0, 10.0, 0.0]])
    base = Evaluator(t).evaluate_path(pose)
    # a bump under the body that stays clear of the four contact cells
    X, Y = grid_xy(t)
    x0, y0 = 9.0 + du, 10.0 + dv
    bump = h * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * 0.15**2))
    for wx, wy in VEH.wheel_offsets() + [9.0, 10.0]:
        bump[np.hypot(X - wx, Y - wy) < 1.5 * RES] = 0.0
    raised = Evaluator(t.replace(elevation=t.elevation + bump)).evaluate_path(pose)
    np.testing.assert_allclose(raised.pitch_rad, base.pitch_rad, atol=1e-6)
    assert raised.clearance_m[0] <= base.clearance_m[0] + 1e-5


def test_mirroring_the_terrain_negates_roll(rng):
    t = _bumpy(3)
    mirrored = t.replace(elevation=t.elevation[::-1].copy())  # y -> H*res - y
    Hm = t.height * RES
    p = np.stack([rng.uniform(5, 15, 50), rng.uniform(5, 15, 50), rng.uniform(-math.pi, math.pi, 50)], 1)
    q = np.stack([p[:, 0], Hm - p[:, 1], -p[:, 2]], 1)
    a, b = Evaluator(t).evaluate_path(p), Evaluator(mirrored).evaluate_path(q)
    np.testing.assert_allclose(b.roll_rad, -a.roll_rad, atol=2e-5)
    np.testing.assert_allclose(b.pitch_rad, a.pitch_rad, atol=2e-5)


def test_cost_terms_finite_and_non_negative_for_valid_primitives(scene_pair, rng):
    t, ev, _ = scene_pair
    r = ev.evaluate(random_parents(t, 300, rng), rng.choice([-1.0, 1.0], 300),
                    rng.uniform(-0.5, 0.5, 300), rng.uniform(-0.2, 0.2, 300), rng.uniform(-0.2, 0.2, 300))
    tv = r.terms[r.valid]
    assert tv.shape[0] > 100 and tv.shape[1] == N_COSTS
    assert np.all(np.isfinite(tv)) and np.all(tv >= 0)


def test_clearance_bound_layers_bound_the_terrain(rng):
    z = rng.normal(0, 0.2, (30, 40)).cumsum(1) * 0.1
    gx, gy, rdev = clearance_bound_layers(z, 0.5, 2.0)
    H, W = z.shape
    for _ in range(200):
        i, j = rng.integers(0, H), rng.integers(0, W)
        di, dj = rng.integers(-4, 5, 2)
        if (di * di + dj * dj) * 0.25 > 4.0:
            continue
        ii, jj = min(max(i + di, 0), H - 1), min(max(j + dj, 0), W - 1)
        plane = z[i, j] + gx[i, j] * dj * 0.5 + gy[i, j] * di * 0.5
        assert z[ii, jj] - plane <= rdev[i, j] + 1e-5


def test_bad_inputs_are_typed_errors():
    ev = Evaluator(flat())
    with pytest.raises(ConfigError, match=r"\(B, 3\)"):
        ev.evaluate(np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="finite"):
        ev.evaluate(np.array([[np.nan, 1, 0]]))
    with pytest.raises(ConfigError, match=r"\(M, 3\)"):
        ev.evaluate_path(np.zeros((0, 3)))
    with pytest.raises(ConfigError, match="exceeds"):
        Evaluator(flat(), vehicle=Vehicle(max_steer_rad=math.radians(20)))
    with pytest.raises(ConfigError, match="Terrain"):
        Evaluator("not a terrain")


def test_paper_preset_has_twelve_primitives():
    assert len(PrimitiveTable.preset("paper")) == 12
    assert 0.0 not in PrimitiveTable.preset("paper").steer_rad
    assert len(PrimitiveTable.preset("default")) == 14
    with pytest.raises(ConfigError, match="unknown primitive preset"):
        PrimitiveTable.preset("nope")


def test_fast_launch_path_gives_identical_results(scene_pair, rng):
    t, _, _ = scene_pair
    fast, slow = Evaluator(t), Evaluator(t, fast_launch=False)
    fast.warm_up()
    slow.warm_up()
    # warm-up checks what a query uses; the parallel kernels on their first use
    assert set(fast._fast) == {True, ("path", True)} and not slow._fast
    for B in (3, 200):  # the serial and the parallel kernel (200 x 14 >= SERIAL_BELOW)
        p = random_parents(t, B, rng)
        a = fast.evaluate(p, 1.0, 0.2, 0.01, -0.02)
        b = slow.evaluate(p, 1.0, 0.2, 0.01, -0.02)
        np.testing.assert_array_equal(a.reason, b.reason)
        np.testing.assert_array_equal(a.terms, b.terms)
        np.testing.assert_array_equal(a.end_poses, b.end_poses)
    for M in (7, 1100):  # the serial and the parallel path kernel (>= SERIAL_PATH_BELOW)
        p = random_parents(t, M, rng, margin=0.0)
        a, b = fast.evaluate_path(p), slow.evaluate_path(p)
        np.testing.assert_array_equal(a.reason, b.reason)
        np.testing.assert_array_equal(a.terms, b.terms)
        np.testing.assert_array_equal(a.clearance_m, b.clearance_m)


# ---- stage by stage: each Taichi function against its float64 twin ---------------------
# Named tolerances (float32 kernels vs float64 reference), stage by stage:
ANGLE_ATOL_RAD = 2e-6       # pitch / roll from the closed-form suspension
FORCE_RTOL_OF_WEIGHT = 1e-5  # spring forces, relative to the sprung weight S
HEIGHT_ATOL_M = 5e-5        # heights and clearances (float32 on metres-sized relief)
RATE_RTOL = 1e-5            # cost rates g_o, g_f (pure float32 arithmetic)


@pytest.fixture(scope="module")
def stage_kernels():
    """Test-only kernels that run one stage of ``kernels.physics`` on a batch."""
    from adp_ti.evaluation import runtime

    ti = runtime.ensure_initialised()
    from adp_ti.kernels import physics as ph

    nd = ti.types.ndarray

    def kernel(**ndims):
        """ti.kernel with ndarray arguments of these dimensions (set here because this
        file's `from __future__ import annotations` turns annotations into strings)."""
        def deco(f):
            f.__annotations__ = {n: nd(ndim=d) for n, d in ndims.items()}
            return ti.kernel(f)
        return deco

    @kernel(prm=1, z=2, out=2)
    def k_suspension(prm, z, out):
        for i in range(z.shape[0]):
            p, r, f0, f1, f2, f3, top = ph.func_suspension_equilibrium(prm, z[i, 0], z[i, 1],
                                                                       z[i, 2], z[i, 3])
            out[i, 0], out[i, 1], out[i, 2], out[i, 3] = p, r, f0, f1
            out[i, 4], out[i, 5], out[i, 6] = f2, f3, top

    @kernel(terr=3, prm=1, q=2, out=1)
    def k_clearance(terr, prm, q, out):
        for i in range(q.shape[0]):
            inv_res, wm1, hm1 = ph.func_grid(prm)
            out[i] = ph.func_underbody_clearance(terr, prm, inv_res, wm1, hm1, q[i, 0], q[i, 1],
                                                 q[i, 2], q[i, 3], q[i, 4], q[i, 5])

    @kernel(terr=3, prm=1, q=2, out=1)
    def k_collision(terr, prm, q, out):
        for i in range(q.shape[0]):
            out[i] = ph.func_rectangle_collision(terr, prm, q[i, 0], q[i, 1], q[i, 2])

    @kernel(prm=1, q=2, out=2)
    def k_rates(prm, q, out):
        for i in range(q.shape[0]):
            out[i, 0] = ph.func_obstacle_rate(prm, q[i, 2])
            rate, lethal = ph.func_hazard_rate(prm, q[i, 0], q[i, 1])
            out[i, 1] = rate
            out[i, 2] = lethal

    return k_suspension, k_clearance, k_collision, k_rates


def test_stage_suspension(stage_kernels, rng):
    from adp_ti.reference.physics import suspension_equilibrium

    ev = Evaluator(flat(20, 20))
    z = rng.uniform(-0.3, 0.3, (500, 4))
    out = np.zeros((500, 7), dtype=np.float32)
    stage_kernels[0](ev._tab, z.astype(np.float32), out)
    ref = suspension_equilibrium(z, VEH)
    np.testing.assert_allclose(out[:, 0], ref.pitch_rad, atol=ANGLE_ATOL_RAD)
    np.testing.assert_allclose(out[:, 1], ref.roll_rad, atol=ANGLE_ATOL_RAD)
    np.testing.assert_allclose(out[:, 2:6], ref.forces_n, atol=FORCE_RTOL_OF_WEIGHT * VEH.weight_n)
    np.testing.assert_allclose(out[:, 6], ref.mean_top_z, atol=HEIGHT_ATOL_M)


@pytest.mark.parametrize("stiffness, free_length", [(20000.0, 0.45), (2000.0, 1.2), (1300.0, 1.5)])
def test_stage_suspension_soft_springs_and_steep_ground(stage_kernels, rng, stiffness, free_length):
    """The kernel's Newton steps stop after one on gentle ground; soft springs (the
    angle equations' constant S z_m / (k T^2) at 0.05, 0.53, 0.81) and steep ground
    (up to ~60 degrees) must still reach the float64 root."""
    from adp_ti.reference.physics import suspension_equilibrium

    veh = Vehicle(spring_stiffness_n_per_m=stiffness, spring_free_length_m=free_length)
    ev = Evaluator(flat(20, 20), vehicle=veh)
    z = rng.uniform(-0.6, 0.6, (2000, 4))
    z[:200] *= 0.05  # gentle ground: one step
    out = np.zeros((z.shape[0], 7), dtype=np.float32)
    stage_kernels[0](ev._tab, z.astype(np.float32), out)
    ref = suspension_equilibrium(z, veh)
    assert np.abs(ref.roll_rad).max() > 0.7
    np.testing.assert_allclose(out[:, 0], ref.pitch_rad, atol=ANGLE_ATOL_RAD)
    np.testing.assert_allclose(out[:, 1], ref.roll_rad, atol=ANGLE_ATOL_RAD)
    np.testing.assert_allclose(out[:, 2:6], ref.forces_n, atol=FORCE_RTOL_OF_WEIGHT * veh.weight_n)


def test_stage_clearance(stage_kernels, scene_pair, rng):
    from adp_ti.reference.physics import suspension_equilibrium, wheel_heights

    t, ev, ref_ev = scene_pair
    p = random_parents(t, 300, rng)
    susp = suspension_equilibrium(wheel_heights(t, p[:, 0], p[:, 1], p[:, 2], VEH), VEH)
    q = np.stack([p[:, 0], p[:, 1], p[:, 2], susp.mean_top_z - ev.z_ref, susp.pitch_rad,
                  susp.roll_rad], 1)
    q[:, :3] = ev.to_local(q[:, :3])
    out = np.zeros(300, dtype=np.float32)
    stage_kernels[1](ev._terr, ev._tab, q.astype(np.float32), out)
    from adp_ti.reference.physics import underbody_clearance

    want = underbody_clearance(t, p[:, 0], p[:, 1], p[:, 2], VEH, susp, ref_ev.underbody)
    np.testing.assert_allclose(out, want, atol=HEIGHT_ATOL_M)


def test_stage_collision(stage_kernels, scene_pair, rng):
    from adp_ti.model.geometry import vehicle_centre
    from adp_ti.reference.physics import rectangle_collision

    t, ev, _ = scene_pair
    p = random_parents(t, 400, rng)
    cx, cy = vehicle_centre(p[:, 0], p[:, 1], p[:, 2], VEH)
    q = ev.to_local(np.stack([cx, cy, p[:, 2]], 1)).astype(np.float32)
    out = np.zeros(400, dtype=np.float32)
    stage_kernels[2](ev._terr, ev._tab, q, out)
    want = rectangle_collision(t, p[:, 0], p[:, 1], p[:, 2], VEH)
    assert np.count_nonzero(want) > 10 and np.count_nonzero(want == 0) > 10  # both cases
    # float32 may flip a cell centre lying exactly on the rectangle's edge; nothing more
    assert (out.round().astype(int) == want).mean() >= 0.995


def test_stage_cost_rates(stage_kernels, rng):
    from adp_ti.reference.physics import hazard_rate, obstacle_rate

    t = flat(60, 60, hazards=[Hazard(15.0, 15.0, 2.0, 8.0), Hazard(5.0, 25.0, 1.0, 6.0, 0.5, 1.0)])
    ev, cp = Evaluator(t), CostParams()
    q = np.stack([rng.uniform(0, 30, 600), rng.uniform(0, 30, 600), rng.uniform(0, 4, 600)], 1)
    out = np.zeros((600, 3), dtype=np.float32)
    stage_kernels[3](ev._tab, q.astype(np.float32), out)
    rate, lethal = hazard_rate(t, q[:, 0], q[:, 1], cp)
    assert lethal.any() and (rate > 0).any()
    ok = ~lethal
    np.testing.assert_allclose(out[:, 0], obstacle_rate(q[:, 2], cp), rtol=RATE_RTOL)
    np.testing.assert_allclose(out[ok, 1], rate[ok], rtol=RATE_RTOL, atol=1e-6)
    assert (out[:, 2].astype(bool) == lethal).mean() >= 0.995


def test_kernel_cost_columns_follow_costs_order():
    from adp_ti.model import costs
    from adp_ti.kernels import layout

    assert (layout.T_U, layout.T_O, layout.T_L, layout.T_G, layout.T_S, layout.T_TH,
            layout.T_F, layout.T_B) == (costs.I_U, costs.I_O, costs.I_L, costs.I_G, costs.I_S,
                                        costs.I_THETA, costs.I_F, costs.I_B)
    assert layout.N_COSTS == costs.N_COSTS == len(costs.COST_NAMES)


def test_fast_launch_self_check_failure_is_counted_and_warned_once(monkeypatch):
    import adp_ti.evaluation.taichi_evaluator as E

    def wrong(self, a, b):
        b[...] = 1.0  # not what Taichi's own call writes

    monkeypatch.setattr(E._FastLaunch, "__call__", wrong)
    monkeypatch.setattr(E, "_fast_launch_warned", False)
    ev = Evaluator(flat(20, 20))
    with pytest.warns(RuntimeWarning, match="fast kernel launch failed its self-check"):
        ev.warm_up()
    assert ev.fast_launch_stats() == {"eligible": True, "active": 0, "failed": 2}
    ev2 = Evaluator(flat(20, 20))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ev2.warm_up()  # once per process
    assert ev2.fast_launch_stats()["failed"] == 2


def test_geometry_helpers(rng):
    from adp_ti.model.geometry import to_local, to_world, vehicle_centre, wrap_angle

    a = rng.uniform(-50, 50, 1000)
    w = wrap_angle(a)
    assert np.all((w >= -np.pi) & (w < np.pi)) and np.allclose(np.cos(w), np.cos(a))
    assert wrap_angle(3 * np.pi) == pytest.approx(-np.pi) and isinstance(wrap_angle(1.0), float)
    edge = np.nextafter(np.pi, 0.0) - 2 * np.pi  # (edge + pi) % 2pi rounds to 2pi
    assert -np.pi <= wrap_angle(edge) < np.pi and np.all(wrap_angle(np.array([edge])) < np.pi)
    p = rng.uniform(-1e5, 1e5, (20, 3))
    np.testing.assert_allclose(to_world(to_local(p, (1e5, -2e5)), (1e5, -2e5)), p, atol=1e-9)
    assert to_local(p, (1.0, 2.0))[0, 2] == p[0, 2]
    cx, cy = vehicle_centre(1.0, 2.0, np.pi / 2, VEH)
    assert (cx, cy) == pytest.approx((1.0, 2.0 + 0.5 * VEH.wheelbase_m))
    assert vehicle_centre(0.0, 0.0, 0.0, 3.0) == pytest.approx((1.5, 0.0))


def test_rise_bound_kernel_matches_the_float64_loop(monkeypatch):
    """The Taichi rise bound (clearance fast path) is the NumPy float64 loop's value, up
    to float32 rounding and never below it beyond the rounding."""
    import adp_ti.evaluation.taichi_evaluator as E
    from adp_ti.evaluation.taichi_evaluator import RISE_MARGIN_M, clearance_bound_layers, clearance_bound_layers_fast
    from adp_ti.evaluation import runtime

    monkeypatch.setattr(E, "SMALL_MAP_CELLS", 0)  # the kernel even on this small map
    calls = []
    from adp_ti.kernels import prep

    orig = prep.kernel_rise_bound
    monkeypatch.setattr(prep, "kernel_rise_bound", lambda *a: (calls.append(1), orig(*a)))

    runtime.ensure_initialised()
    rng = np.random.default_rng(8)
    z = (rng.normal(0, 0.05, (70, 90)).cumsum(0).cumsum(1) * 0.02 + 300.0)
    z[30:33, 40:44] += 0.6  # a rock
    gx, gy, r = clearance_bound_layers(z, 0.5, 2.7)
    fx, fy, fr = clearance_bound_layers_fast(z - np.median(z), 0.5, 2.7)
    np.testing.assert_allclose(fx, gx, atol=1e-5)
    np.testing.assert_allclose(fy, gy, atol=1e-5)
    assert calls  # the kernel ran
    assert np.all(fr >= r - 1e-4)
    assert np.all(fr <= r + RISE_MARGIN_M + 1e-4)


def test_the_evaluator_interface_declares_what_it_offers(monkeypatch):
    """The planner asks the interface (warm_up, fast_launch_stats,
    fused_children_refusal) instead of probing for Taichi-only attributes: the base class
    answers for an evaluator that has nothing to warm or fuse."""
    from adp_ti import Planner
    from adp_ti.evaluation.base import EvaluatorBase

    class Minimal(EvaluatorBase):
        pass

    t = flat(20, 20)
    m = Minimal(t)
    assert m.warm_up() is None
    assert m.fast_launch_stats() == {"eligible": False, "active": 0, "failed": 0}
    ref = NumpyEvaluator(t)
    assert ref.fast_launch_stats() == m.fast_launch_stats()
    assert "Minimal" in m.fused_children_refusal() and "NumpyEvaluator" in ref.fused_children_refusal()
    calls = []
    monkeypatch.setattr(NumpyEvaluator, "warm_up", lambda self: calls.append("warm"))
    monkeypatch.setattr(NumpyEvaluator, "fast_launch_stats",
                        lambda self: {"eligible": True, "active": 0, "failed": 3})
    pl = Planner(flat(60, 60), evaluator="numpy")
    assert calls == ["warm"]  # on construction, whatever the evaluator
    r = pl.plan((5.0, 5.0, 0.0), (20.0, 8.0, 0.0))
    assert r.stats["fast_launch_failures"] == 3  # what the evaluator reports


def test_rollout_many_is_rollout_primitive_by_primitive(rng):
    from adp_ti.model.primitives import rollout, rollout_many

    m = 200
    x, y, yaw = rng.uniform(-50, 50, m), rng.uniform(-50, 50, m), rng.uniform(-np.pi, np.pi, m)
    yaw[:3] = np.nextafter(np.pi, 0.0) - 2 * np.pi  # where the wrap's modulo rounds onto +pi
    gear = rng.choice([-1.0, 1.0], m)
    steer = rng.uniform(-0.5, 0.5, m)
    steer[:3] = 0.0
    got = rollout_many(x, y, yaw, gear, steer, 0.5, 8, VEH.wheelbase_m)
    want = np.stack([rollout(x[i], y[i], yaw[i], gear[i], steer[i], 0.5, 8, VEH.wheelbase_m) for i in range(m)])
    np.testing.assert_allclose(got[..., :2], want[..., :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[..., 2], want[..., 2], rtol=0, atol=1e-12)
    assert np.all(got[..., 2] < np.pi) and np.all(got[..., 2] >= -np.pi)


def test_one_helper_of_each_kind(rng):
    """The rear axle <-> centre conversion and the angle wrap are the geometry module's:
    ``rear_axle`` inverts ``vehicle_centre``, the soft-wall heading table is built from it,
    and a rollout ends in [-pi, pi) even where the inline modulo rounds onto +pi."""
    from adp_ti.model.geometry import rear_axle, vehicle_centre, wrap_angle
    from adp_ti.model.primitives import rollout
    from adp_ti.evaluation.softwalls import heading_table, headings

    x, y, yaw = rng.uniform(-100, 100, 50), rng.uniform(-100, 100, 50), rng.uniform(-4, 4, 50)
    cx, cy = vehicle_centre(x, y, yaw, VEH)
    np.testing.assert_allclose(rear_axle(cx, cy, yaw, VEH), (x, y), atol=1e-12)
    assert rear_axle(0.0, 0.0, 0.0, 3.0) == pytest.approx((-1.5, 0.0))
    tab = heading_table(24, VEH.wheelbase_m)
    yaws = headings(24)
    np.testing.assert_array_equal(tab[:, 2], yaws)
    np.testing.assert_allclose(tab[:, :2], np.stack(rear_axle(0.0, 0.0, yaws, VEH), 1), atol=0)
    edge = np.nextafter(np.pi, 0.0) - 2 * np.pi  # (edge + pi) % 2pi - pi rounds onto +pi
    assert (edge + math.pi) % (2 * math.pi) - math.pi == math.pi
    seg = rollout(0.0, 0.0, edge, 1.0, 0.0, 0.1, 3, VEH.wheelbase_m)  # straight: yaw stays put
    assert np.all(seg[:, 2] == wrap_angle(edge)) and np.all(seg[:, 2] < math.pi)
