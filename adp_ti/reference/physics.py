"""Slow, obviously-correct NumPy float64 twins of every Taichi ``func`` in ``kernels/``.

Each function here mirrors one kernel stage one-to-one (same inputs, same order of
operations where it matters) so that the kernels can be checked stage by stage.
Shapes: ``...`` is any batch shape; poses are (x, y, yaw) of the rear-axle centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.costs import CostParams, N_COSTS, I_U, I_O, I_L, I_S, I_F, I_B
from ..model.geometry import vehicle_centre, wrap_angle  # noqa: F401  (re-exported: planner, tests)
from ..model.terrain import Terrain, hazard_in_sector
from ..model.vehicle import Vehicle

# Rejection reasons, shared with the kernels (kernels/layout.py holds the same numbers).
from ..kernels.layout import (  # noqa: F401  (re-exported for tests)
    REASON_NAMES,
    R_OK,
    R_BOUNDS,
    R_COLLISION,
    R_UNKNOWN,
    R_LIFTOFF,
    R_PITCH,
    R_ROLL,
    R_CLEARANCE,
    R_HAZARD,
)


def step_pose(x, y, yaw, gear, steer, ds, wheelbase):
    """One sub-step of the kinematic bicycle (docs/model.md, motion primitives)."""
    x = x + gear * ds * np.cos(yaw)
    y = y + gear * ds * np.sin(yaw)
    yaw = wrap_angle(yaw + gear * ds * np.tan(steer) / wheelbase)
    return x, y, yaw


def step_pose_back(x, y, yaw, gear, steer, ds, wheelbase):
    """The exact inverse of :func:`step_pose` with the opposite gear (heading first,
    then position): ``step_pose_back(*step_pose(p, g), -g) == p``."""
    yaw = wrap_angle(yaw + gear * ds * np.tan(steer) / wheelbase)
    x = x + gear * ds * np.cos(yaw)
    y = y + gear * ds * np.sin(yaw)
    return x, y, yaw


def body_to_world(x, y, yaw, u, v):
    """World xy of body-frame points (u forward, v left) of poses (broadcasting)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return x + c * u - s * v, y + s * u + c * v


# ---- suspension ----------------------------------------------------------------------------


@dataclass
class SuspensionState:
    """Result of :func:`suspension_equilibrium` (arrays of the input's batch shape).

    Attributes:
        forces_n: (..., 4) spring forces fl, fr, rl, rr in newtons (negative = lift-off).
        pitch_rad: (...) nose-up positive.
        roll_rad: (...) right-side-up positive.
        spring_top_z: (..., 4) heights of the upper spring mounts z_c.
        lift_off: (...) bool, any force < 0 (the wheel would leave the ground).
    """

    forces_n: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    spring_top_z: np.ndarray
    lift_off: np.ndarray

    @property
    def mean_top_z(self) -> np.ndarray:
        return self.spring_top_z.mean(axis=-1)


def _solve_angle(delta, arm, c, iters=60):
    """Root of theta = delta / (2 arm) + c sin(theta) by Newton (c < 1 => unique root)."""
    t0 = delta / (2.0 * arm)
    t = t0.copy()
    for _ in range(iters):
        g = t - t0 - c * np.sin(t)
        dg = 1.0 - c * np.cos(t)
        step = g / dg
        t = t - step
        if np.all(np.abs(step) < 1e-15):
            break
    return t


def suspension_equilibrium(wheel_z, vehicle: Vehicle) -> SuspensionState:
    """Steady-state four-spring equilibrium (docs/model.md) in closed form, float64.

    Args:
        wheel_z: (..., 4) wheel contact heights in the order fl, fr, rl, rr (metres).
        vehicle: the :class:`~adp_ti.Vehicle`.
    """
    z = np.asarray(wheel_z, dtype=np.float64)
    if z.shape[-1:] != (4,):
        from ..errors import ConfigError

        raise ConfigError(f"wheel_z must have a trailing axis of 4 (fl, fr, rl, rr), got {z.shape}")
    L, T = vehicle.wheelbase_m, vehicle.track_m
    k, l0 = vehicle.spring_stiffness_n_per_m, vehicle.spring_free_length_m
    S, zm = vehicle.weight_n, vehicle.com_height_m
    zfl, zfr, zrl, zrr = z[..., 0], z[..., 1], z[..., 2], z[..., 3]
    D = k * (zfl + zrr - zfr - zrl)
    dp = (zfl - zrl) + (zfr - zrr)
    dr = (zfr - zfl) + (zrr - zrl)
    roll = _solve_angle(dr, T, S * zm / (k * T * T))
    pitch = _solve_angle(dp, L, S * zm / (k * L * L))
    a = 2.0 * S * zm * np.sin(roll) / T
    b = -2.0 * S * zm * np.sin(pitch) / L
    P = np.stack(
        [(S + a + b + D) / 4, (S - a + b - D) / 4, (S + a - b - D) / 4, (S - a - b + D) / 4],
        axis=-1,
    )
    top = z + l0 - P / k
    return SuspensionState(P, pitch, roll, top, np.any(P < 0, axis=-1))


def suspension_residuals(P, wheel_z, vehicle: Vehicle) -> np.ndarray:
    """Residuals of the four original equations (25), (27), (23), (24) for forces P (4,).

    Used by tests with a general nonlinear solver (no closed form involved)."""
    L, T = vehicle.wheelbase_m, vehicle.track_m
    k, l0 = vehicle.spring_stiffness_n_per_m, vehicle.spring_free_length_m
    S, zm = vehicle.weight_n, vehicle.com_height_m
    z = np.asarray(wheel_z, dtype=np.float64)
    zc = z + l0 - np.asarray(P) / k  # (18)
    pitch = ((zc[0] - zc[2]) + (zc[1] - zc[3])) / (2 * L)  # (21)
    roll = ((zc[1] - zc[0]) + (zc[3] - zc[2])) / (2 * T)  # (22)
    Pfl, Pfr, Prl, Prr = P
    return np.array(
        [
            (Pfl + Pfr + Prl + Prr - S) / S,
            (Pfl + Prr - Pfr - Prl - k * (z[0] + z[3] - z[1] - z[2])) / S,
            ((Pfl + Prl) * (T / 2 - zm * np.sin(roll)) - (Pfr + Prr) * (T / 2 + zm * np.sin(roll)))
            / (S * T),
            ((Pfl + Pfr) * (L / 2 + zm * np.sin(pitch)) - (Prl + Prr) * (L / 2 - zm * np.sin(pitch)))
            / (S * L),
        ]
    )


# ---- per-pose checks -----------------------------------------------------------------------


def footprint_in_bounds(terrain: Terrain, x, y, yaw, veh: Vehicle):
    """True where all four body corners lie on the map."""
    ok = np.ones(np.broadcast(x, y, yaw).shape, dtype=bool)
    for u, v in veh.footprint_corners():
        cx, cy = body_to_world(x, y, yaw, u, v)
        ok &= terrain.contains(cx, cy)
    return ok


def rectangle_collision(terrain: Terrain, x, y, yaw, veh: Vehicle) -> np.ndarray:
    """Exact rectangle test (paper 3.2) over every blocked cell centre, for scalar poses
    vectorised by a Python loop.  Returns codes: 0 free, 1 obstacle, 2 unknown."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, yaw)))
    out = np.zeros(x.shape, dtype=np.int8)
    blocked = terrain.blocked
    ii, jj = np.nonzero(blocked)
    if ii.size == 0:
        return out
    xs, ys = terrain.cell_centres()
    ox, oy = xs[jj], ys[ii]
    codes = blocked[ii, jj]
    r, hw = veh.collision_half_length_m, veh.collision_half_width_m
    for idx in np.ndindex(x.shape):
        cx, cy = vehicle_centre(x[idx], y[idx], yaw[idx], veh)
        c, s = math.cos(yaw[idx]), math.sin(yaw[idx])
        dx = c * (ox - cx) + s * (oy - cy)
        dy = -s * (ox - cx) + c * (oy - cy)
        hit = (np.abs(dx) < r) & (np.abs(dy) < hw)
        if np.any(hit):
            out[idx] = 1 if np.any(codes[hit] == 1) else 2
    return out


def wheel_heights(terrain: Terrain, x, y, yaw, veh: Vehicle) -> np.ndarray:
    """(..., 4) terrain heights under the wheel contacts fl, fr, rl, rr."""
    offs = veh.wheel_offsets()
    zs = []
    for u, v in offs:
        wx, wy = body_to_world(x, y, yaw, u, v)
        zs.append(terrain.height_at(wx, wy))
    return np.stack(zs, axis=-1)


def underbody_clearance(terrain: Terrain, x, y, yaw, veh: Vehicle, susp: SuspensionState, samples):
    """Minimum clearance (...) of the underbody plane over the terrain at ``samples``
    (N, 2) body-frame points.  Plane: mean spring top - e + (u - L/2) pitch - v roll."""
    x, y, yaw = (np.asarray(a, dtype=np.float64) for a in (x, y, yaw))
    base = susp.mean_top_z - veh.underbody_offset_m
    best = np.full(np.broadcast(x, y, yaw).shape, np.inf)
    for u, v in samples:
        wx, wy = body_to_world(x, y, yaw, u, v)
        plane = base + (u - 0.5 * veh.wheelbase_m) * susp.pitch_rad - v * susp.roll_rad
        best = np.minimum(best, plane - terrain.height_at(wx, wy))
    return best


def hazard_rate(terrain: Terrain, cx, cy, params: CostParams):
    """(g_f summed over hazards, lethal flag) at vehicle centres (eq. 16)."""
    cx, cy = np.asarray(cx, dtype=np.float64), np.asarray(cy, dtype=np.float64)
    rate = np.zeros(np.broadcast(cx, cy).shape)
    lethal = np.zeros(rate.shape, dtype=bool)
    for h in terrain.hazards:
        d = np.hypot(cx - h.x_m, cy - h.y_m)
        active = hazard_in_sector(h, cx, cy)
        lethal |= active & (d < h.lethal_radius_m)
        g = 1.0 / (np.maximum(d - h.lethal_radius_m, 0.0) + 1.0 / params.hazard_risk_F)
        rate += np.where(active & (d < h.general_radius_m) & (d >= h.lethal_radius_m), g, 0.0)
    return rate, lethal


def obstacle_rate(dis, params: CostParams):
    """g_o of eq. (15) at obstacle distances ``dis`` (float64)."""
    A, lb = params.obstacle_risk_A, params.obstacle_near_m
    beyond = np.maximum(dis - lb, 0.0)
    return np.where(dis < lb, A, 1.0 / (beyond**3 + 1.0 / A))


@dataclass
class PoseCheck:
    """Per-pose result of :func:`check_poses` (arrays of the batch shape)."""

    reason: np.ndarray  # int, R_* codes, first failing check
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    forces_n: np.ndarray  # (..., 4)
    clearance_m: np.ndarray
    z_m: np.ndarray  # terrain height at the rear-axle centre
    obstacle_dist_m: np.ndarray  # bilinear distance field at the vehicle centre
    uncertainty_rate: np.ndarray  # U at the vehicle centre
    obstacle_rate: np.ndarray  # k_o g_o
    hazard_rate: np.ndarray  # k_f g_f (0 where lethal)


def check_poses(terrain: Terrain, veh: Vehicle, params: CostParams, samples, x, y, yaw) -> PoseCheck:
    """All per-pose checks of docs/model.md (feasibility), in order, plus the per-metre cost rates.

    A pose's ``reason`` is the first failing check: bounds, collision / unknown terrain,
    lift-off, pitch, roll, clearance, hazard (lethal radius)."""
    x, y, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, yaw)))
    reason = np.zeros(x.shape, dtype=np.int64)

    def mark(cond, code):
        sel = (reason == R_OK) & cond
        reason[sel] = code

    mark(~footprint_in_bounds(terrain, x, y, yaw, veh), R_BOUNDS)
    coll = rectangle_collision(terrain, x, y, yaw, veh)
    cx, cy = vehicle_centre(x, y, yaw, veh)
    dis = terrain.obstacle_distance_at(cx, cy)
    coll = np.where((coll == 0) & (dis < params.obstacle_collision_m), 1, coll)
    mark(coll == 1, R_COLLISION)
    mark(coll == 2, R_UNKNOWN)
    wz = wheel_heights(terrain, x, y, yaw, veh)
    susp = suspension_equilibrium(wz, veh)
    mark(susp.lift_off, R_LIFTOFF)
    mark(np.abs(susp.pitch_rad) > veh.max_pitch_rad, R_PITCH)
    mark(np.abs(susp.roll_rad) > veh.max_roll_rad, R_ROLL)
    clear = underbody_clearance(terrain, x, y, yaw, veh, susp, samples)
    mark(clear < params.clearance_margin_m, R_CLEARANCE)
    hrate, lethal = hazard_rate(terrain, cx, cy, params)
    mark(lethal, R_HAZARD)
    return PoseCheck(
        reason=reason,
        pitch_rad=susp.pitch_rad,
        roll_rad=susp.roll_rad,
        forces_n=susp.forces_n,
        clearance_m=clear,
        z_m=terrain.height_at(x, y),
        obstacle_dist_m=dis,
        uncertainty_rate=terrain.uncertainty_at(cx, cy),
        obstacle_rate=params.obstacle_gain * obstacle_rate(dis, params),
        hazard_rate=params.hazard_gain * hrate,
    )


def step_terms(chk: PoseCheck, ds, steer, prev_pitch, prev_roll, params: CostParams) -> np.ndarray:
    """(..., 8) per-sub-step cost terms (u, o, l, s, f, b; g and theta are per primitive)."""
    t = np.zeros(np.shape(chk.pitch_rad) + (N_COSTS,))
    t[..., I_U] = chk.uncertainty_rate * ds
    t[..., I_O] = chk.obstacle_rate * ds
    t[..., I_L] = ds
    t[..., I_S] = np.abs(steer) * ds
    t[..., I_F] = chk.hazard_rate * ds
    t[..., I_B] = params.bump_gain * (
        np.abs(chk.pitch_rad - prev_pitch) + np.abs(chk.roll_rad - prev_roll)
    )
    return t
