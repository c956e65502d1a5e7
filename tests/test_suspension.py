"""Suspension equilibrium: closed form vs a general nonlinear solve, kernel vs reference,
and the physical properties of MODEL.md 3.1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import root

import adp_ti
from adp_ti import Vehicle
from adp_ti.errors import VehicleError
from adp_ti.reference.physics import suspension_equilibrium, suspension_residuals

VEH = Vehicle()


def general_solve(z, veh):
    """Solve the four original equations (25), (27), (23), (24) for the forces with a
    general root finder (no use of the closed form)."""
    S = veh.weight_n
    sol = root(lambda P: suspension_residuals(P * S, z, veh), np.full(4, 0.25), method="hybr",
               tol=1e-14)
    # judge convergence by the residual itself (MINPACK's xtol flag fires at 1e-16)
    assert np.abs(suspension_residuals(sol.x * S, z, veh)).max() < 1e-13, sol.message
    return sol.x * S


@pytest.mark.parametrize("seed", range(40))
def test_closed_form_matches_general_solve(seed):
    rng = np.random.default_rng(seed)
    veh = Vehicle(com_height_m=rng.uniform(0.1, 0.8), spring_stiffness_n_per_m=rng.uniform(15e3, 6e4),
                  spring_free_length_m=0.6)
    z = rng.normal(0, 0.08, 4) + rng.uniform(-50, 50)
    st_ = suspension_equilibrium(z, veh)
    P = general_solve(z, veh)
    np.testing.assert_allclose(st_.forces_n, P, rtol=1e-9, atol=1e-9 * veh.weight_n)
    np.testing.assert_allclose(suspension_residuals(st_.forces_n, z, veh), 0, atol=1e-12)


def test_flat_ground_is_level_with_quarter_load():
    st_ = suspension_equilibrium(np.full((5, 4), 3.7), VEH)
    np.testing.assert_allclose(st_.pitch_rad, 0, atol=1e-15)
    np.testing.assert_allclose(st_.roll_rad, 0, atol=1e-15)
    np.testing.assert_allclose(st_.forces_n, VEH.weight_n / 4, rtol=1e-12)
    np.testing.assert_allclose(st_.spring_top_z, 3.7 + VEH.spring_free_length_m - VEH.static_deflection_m)


heights = st.lists(st.floats(-0.3, 0.3), min_size=4, max_size=4)


@settings(max_examples=200, deadline=None)
@given(heights, st.floats(-100, 100))
def test_constant_offset_changes_no_angle_or_force(z, c):
    z = np.array(z)
    a, b = suspension_equilibrium(z, VEH), suspension_equilibrium(z + c, VEH)
    np.testing.assert_allclose(a.pitch_rad, b.pitch_rad, atol=1e-12)
    np.testing.assert_allclose(a.roll_rad, b.roll_rad, atol=1e-12)
    np.testing.assert_allclose(a.forces_n, b.forces_n, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(heights)
def test_mirroring_left_right_negates_roll(z):
    z = np.array(z)
    m = z[[1, 0, 3, 2]]  # fl<->fr, rl<->rr
    a, b = suspension_equilibrium(z, VEH), suspension_equilibrium(m, VEH)
    np.testing.assert_allclose(b.roll_rad, -a.roll_rad, atol=1e-12)
    np.testing.assert_allclose(b.pitch_rad, a.pitch_rad, atol=1e-12)
    np.testing.assert_allclose(b.forces_n, a.forces_n[[1, 0, 3, 2]], atol=1e-6)


def test_slope_direction_and_load_transfer():
    # nose up: front wheels higher -> positive pitch, load moves to the rear
    up = suspension_equilibrium(np.array([0.2, 0.2, 0.0, 0.0]), VEH)
    assert up.pitch_rad > 0 and abs(up.roll_rad) < 1e-12
    assert up.forces_n[2] > up.forces_n[0]
    # right side up -> positive roll, load moves to the left
    r = suspension_equilibrium(np.array([0.0, 0.2, 0.0, 0.2]), VEH)
    assert r.roll_rad > 0 and r.forces_n[0] > r.forces_n[1]


def test_lift_off_is_reported():
    # one diagonal raised far: the other diagonal unloads past zero
    st_ = suspension_equilibrium(np.array([0.5, 0.0, 0.0, 0.5]), VEH)
    assert st_.lift_off
    assert st_.forces_n.min() < 0
    assert not suspension_equilibrium(np.zeros(4), VEH).lift_off


def test_public_entry_point_and_shape_error():
    out = adp_ti.suspension_equilibrium(np.zeros((2, 3, 4)), VEH)
    assert out.forces_n.shape == (2, 3, 4) and out.pitch_rad.shape == (2, 3)
    with pytest.raises(adp_ti.ConfigError, match="trailing axis of 4"):
        adp_ti.suspension_equilibrium(np.zeros(3), VEH)


def test_invalid_vehicles_are_rejected():
    with pytest.raises(VehicleError, match="underbody offset"):
        Vehicle(spring_free_length_m=0.3)
    with pytest.raises(VehicleError, match="stability condition"):
        Vehicle(spring_stiffness_n_per_m=1000.0, spring_free_length_m=5.0, com_height_m=2.0)
    with pytest.raises(VehicleError, match="wheelbase_m"):
        Vehicle(wheelbase_m=-1.0)
    with pytest.raises(VehicleError, match="finite"):
        Vehicle(track_m=float("nan"))


def test_kernel_suspension_matches_reference():
    """The Taichi func (through the path kernel on a terrain built to put given heights
    under the wheels) agrees with the float64 closed form at float32 tolerance."""
    from adp_ti import Terrain
    from adp_ti.evaluation.taichi_evaluator import Evaluator
    from adp_ti.reference.evaluator import NumpyEvaluator

    rng = np.random.default_rng(7)
    res = 0.5
    # A smooth random terrain: wheels sample it bilinearly in both implementations.
    z = rng.normal(0, 0.05, (40, 40)).cumsum(0).cumsum(1) * 0.05
    z = z - z.mean()
    t = Terrain(elevation=z, resolution_m=res)
    ev, ref = Evaluator(t), NumpyEvaluator(t)
    M = 300
    poses = np.stack([rng.uniform(6, 14, M), rng.uniform(6, 14, M), rng.uniform(-math.pi, math.pi, M)], 1)
    a, b = ev.evaluate_path(poses), ref.evaluate_path(poses)
    np.testing.assert_allclose(a.pitch_rad, b.pitch_rad, atol=2e-5)
    np.testing.assert_allclose(a.roll_rad, b.roll_rad, atol=2e-5)
    np.testing.assert_allclose(a.forces_n, b.forces_n, rtol=1e-4, atol=2e-4 * VEH.weight_n)
