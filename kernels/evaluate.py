"""Fused evaluation kernels: a batch of parents x all primitives, and pose sequences.

Layouts of the packed inputs and outputs are in ``layout``.  The problem is two
arrays (``terr``: terrain layers, ``tab``: parameters / underbody / hazards /
primitives; see ``physics``) uploaded once per evaluator as ``ti.ndarray``; the per-call
inputs and outputs are NumPy arrays (zero-copy on the CPU backend).  Every argument
is an ndarray, so each kernel compiles once per process (and is then served by
Taichi's offline cache) whatever the terrain, and a call is one launch with one
read-back.
"""

import taichi as ti

from .layout import (
    K_L, K_SIGMA, K_DS, K_NSUB, K_NPRIM, K_OFF_PRIM, L_ELEV, N_COSTS,
    PI_X, PI_Y, PI_YAW, PI_GEAR, PI_STEER, PI_PITCH, PI_ROLL, PI_DIR, PI_SKIP,
    PO_X, PO_Y, PO_YAW, PO_REASON, PO_FAIL_STEP, PO_PITCH, PO_ROLL, PO_CLEAR, PO_TERMS,
    QO_REASON, QO_PITCH, QO_ROLL, QO_F0, QO_CLEAR, QO_Z, QO_DIST, QO_TERMS,
    R_OK, R_SKIPPED, T_U, T_O, T_L, T_G, T_S, T_TH, T_F, T_B,
)
from .physics import func_bilinear, func_check_pose, func_grid, func_wrap_angle


@ti.func
def func_evaluate_primitive(terr: ti.template(), prm: ti.template(), parents: ti.template(),
                            out: ti.template(), b, p):
    x = parents[b, PI_X]
    y = parents[b, PI_Y]
    yaw = parents[b, PI_YAW]
    pgear = parents[b, PI_GEAR]
    psteer = parents[b, PI_STEER]
    prev_pitch = parents[b, PI_PITCH]
    prev_roll = parents[b, PI_ROLL]
    back = parents[b, PI_DIR] != 0.0
    skipped = (ti.cast(parents[b, PI_SKIP], ti.i32) >> p) & 1 == 1
    po = ti.cast(prm[K_OFF_PRIM], ti.i32) + 2 * p
    steer = prm[po]
    gear = prm[po + 1]
    ds = prm[K_DS]
    L = prm[K_L]
    sigma = prm[K_SIGMA]
    n_sub = ti.cast(prm[K_NSUB], ti.i32)
    reason = R_OK
    if skipped:
        reason = R_SKIPPED
        n_sub = 0
    fail = 0
    t_u = 0.0
    t_o = 0.0
    t_f = 0.0
    t_b = 0.0
    min_clear = 1.0e9
    # one sub-step, branch-free for both time directions: the heading turns by dpsi, the
    # position moves along the heading before the turn (forward, as func_step_pose) or after
    # it (reverse time; the NumPy twin is reference.physics.step_pose_back)
    dpsi = gear * ds * ti.tan(steer) / L
    lead = dpsi if back else 0.0
    for s in range(n_sub):
        x = x + gear * ds * ti.cos(yaw + lead)
        y = y + gear * ds * ti.sin(yaw + lead)
        yaw = func_wrap_angle(yaw + dpsi)
        if reason == R_OK:
            r, pitch, roll, _pfl, _pfr, _prl, _prr, clear, _dis, ur, orate, fr = func_check_pose(
                terr, prm, x, y, yaw, False, True)
            if r != R_OK:
                reason = r
                fail = s + 1
            else:
                t_u += ur * ds
                t_o += orate * ds
                t_f += fr * ds
                t_b += sigma * (ti.abs(pitch - prev_pitch) + ti.abs(roll - prev_roll))
                min_clear = ti.min(min_clear, clear)
                prev_pitch = pitch
                prev_roll = roll
    out[b, p, PO_X] = x
    out[b, p, PO_Y] = y
    out[b, p, PO_YAW] = yaw
    out[b, p, PO_REASON] = ti.cast(reason, ti.f32)
    out[b, p, PO_FAIL_STEP] = ti.cast(fail, ti.f32)
    valid = reason == R_OK
    for c in ti.static(range(N_COSTS)):
        out[b, p, PO_TERMS + c] = 0.0
    out[b, p, PO_PITCH] = 0.0
    out[b, p, PO_ROLL] = 0.0
    out[b, p, PO_CLEAR] = 0.0
    if valid:
        out[b, p, PO_PITCH] = prev_pitch
        out[b, p, PO_ROLL] = prev_roll
        out[b, p, PO_CLEAR] = min_clear
        out[b, p, PO_TERMS + T_U] = t_u
        out[b, p, PO_TERMS + T_O] = t_o
        out[b, p, PO_TERMS + T_L] = ds * n_sub
        out[b, p, PO_TERMS + T_G] = 1.0 if (pgear != 0.0 and gear != pgear) else 0.0
        out[b, p, PO_TERMS + T_S] = ti.abs(steer) * ds * n_sub
        out[b, p, PO_TERMS + T_TH] = ti.abs(steer - psteer)
        out[b, p, PO_TERMS + T_F] = t_f
        out[b, p, PO_TERMS + T_B] = t_b


@ti.kernel
def kernel_evaluate_primitives(terr: ti.types.ndarray(), prm: ti.types.ndarray(ndim=1),
                               parents: ti.types.ndarray(ndim=2), out: ti.types.ndarray(ndim=3)):
    """parents (B, PARENT_IN) -> out (B, P, PRIM_OUT); one thread per (parent, primitive)."""
    n_prim = ti.cast(prm[K_NPRIM], ti.i32)
    for b, p in ti.ndrange(parents.shape[0], n_prim):
        func_evaluate_primitive(terr, prm, parents, out, b, p)


@ti.kernel
def kernel_evaluate_primitives_serial(terr: ti.types.ndarray(),
                                      prm: ti.types.ndarray(ndim=1),
                                      parents: ti.types.ndarray(ndim=2),
                                      out: ti.types.ndarray(ndim=3)):
    """Same as :func:`kernel_evaluate_primitives` on one thread: for small batches the
    thread-pool wake-up costs more than the work."""
    n_prim = ti.cast(prm[K_NPRIM], ti.i32)
    ti.loop_config(serialize=True)
    for q in range(parents.shape[0] * n_prim):
        func_evaluate_primitive(terr, prm, parents, out, q // n_prim, q % n_prim)


@ti.func
def func_path_point(terr: ti.template(), prm: ti.template(), path: ti.template(),
                    out: ti.template(), m):
    """Pass 1 for point m: every check and the per-metre terms."""
    x = path[m, 0]
    y = path[m, 1]
    yaw = path[m, 2]
    r, pitch, roll, pfl, pfr, prl, prr, clear, dis, ur, orate, fr = func_check_pose(
        terr, prm, x, y, yaw, True, False)
    out[m, QO_REASON] = ti.cast(r, ti.f32)
    out[m, QO_PITCH] = pitch
    out[m, QO_ROLL] = roll
    out[m, QO_F0 + 0] = pfl
    out[m, QO_F0 + 1] = pfr
    out[m, QO_F0 + 2] = prl
    out[m, QO_F0 + 3] = prr
    out[m, QO_CLEAR] = clear
    inv_res, wm1, hm1 = func_grid(prm)
    out[m, QO_Z] = func_bilinear(terr, prm, L_ELEV, inv_res, wm1, hm1, x, y)
    out[m, QO_DIST] = dis
    ds = path[m, 5]
    out[m, QO_TERMS + T_U] = ur * ds
    out[m, QO_TERMS + T_O] = orate * ds
    out[m, QO_TERMS + T_L] = ds
    out[m, QO_TERMS + T_S] = ti.abs(path[m, 4]) * ds
    out[m, QO_TERMS + T_F] = fr * ds


@ti.func
def func_path_step_terms(prm: ti.template(), path: ti.template(), out: ti.template(), m):
    """Pass 2 for point m: the terms that need the previous point (gear, steering, bump)."""
    g = 0.0
    th = 0.0
    bump = 0.0
    if m > 0:
        g0 = path[m - 1, 3]
        g1 = path[m, 3]
        if g0 != 0.0 and g1 != 0.0 and g0 != g1:
            g = 1.0
        th = ti.abs(path[m, 4] - path[m - 1, 4])
        bump = prm[K_SIGMA] * (ti.abs(out[m, QO_PITCH] - out[m - 1, QO_PITCH])
                               + ti.abs(out[m, QO_ROLL] - out[m - 1, QO_ROLL]))
    else:
        for c in ti.static(range(N_COSTS)):
            out[m, QO_TERMS + c] = 0.0
    out[m, QO_TERMS + T_G] = g
    out[m, QO_TERMS + T_TH] = th
    out[m, QO_TERMS + T_B] = bump


@ti.kernel
def kernel_evaluate_path(terr: ti.types.ndarray(), prm: ti.types.ndarray(ndim=1),
                         path: ti.types.ndarray(ndim=2), out: ti.types.ndarray(ndim=2)):
    """path (M, PATH_IN: x, y, yaw, gear, steer, ds) -> out (M, PATH_OUT).

    Pass 1 checks every point (in parallel); pass 2 forms the step terms, which need the
    previous point's pitch and roll."""
    for m in range(path.shape[0]):
        func_path_point(terr, prm, path, out, m)
    for m in range(path.shape[0]):
        func_path_step_terms(prm, path, out, m)


@ti.kernel
def kernel_evaluate_path_serial(terr: ti.types.ndarray(), prm: ti.types.ndarray(ndim=1),
                                path: ti.types.ndarray(ndim=2), out: ti.types.ndarray(ndim=2)):
    """:func:`kernel_evaluate_path` on one thread, for short sequences."""
    ti.loop_config(serialize=True)
    for m in range(path.shape[0]):
        func_path_point(terr, prm, path, out, m)
    ti.loop_config(serialize=True)
    for m in range(path.shape[0]):
        func_path_step_terms(prm, path, out, m)
