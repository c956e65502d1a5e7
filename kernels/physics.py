"""Per-element Taichi ``func``s of the vehicle-terrain model.

Each ``func_*`` has a NumPy float64 twin in ``adp_ti/reference/physics.py`` with the
same name minus the prefix.  All coordinates are map-local (terrain origin at 0,
heights relative to a reference level) so float32 keeps millimetre precision on
UTM-sized coordinates.

Fields (passed as ``ti.template()``):
    elev (H, W) f32   heights, unknown cells filled with their nearest known height
    blocked (H, W) i8 0 free, 1 obstacle, 2 unknown terrain
    dist (H, W) f32   distance from each cell centre to the nearest blocked centre
    unc (H, W) f32    uncertainty raster U
    prm (N_PARAMS,) f32  scalar parameters, indices in ``layout``
    ub (NUB, 2) f32   underbody sample points (u, v) in the body frame
    haz (NH, 6) f32   hazards: x, y, lethal, general, sector heading, sector half width
"""

import taichi as ti

from .layout import (
    K_RES, K_H, K_W, K_L, K_T, K_K, K_L0, K_S, K_ZM, K_E, K_CF, K_CR, K_HALFW,
    K_COLL_R, K_COLL_HW, K_MAXP, K_MAXR, K_A, K_LA, K_LB, K_KO, K_F, K_KF,
    K_CMARGIN, K_NUB, K_NHAZ,
    R_OK, R_BOUNDS, R_COLLISION, R_UNKNOWN, R_LIFTOFF, R_PITCH, R_ROLL, R_CLEARANCE, R_HAZARD,
)

PI = 3.141592653589793


@ti.func
def func_wrap_angle(a):
    return a - 2.0 * PI * ti.floor((a + PI) / (2.0 * PI))


@ti.func
def func_step_pose(x, y, yaw, gear, steer, ds, wheelbase):
    nx = x + gear * ds * ti.cos(yaw)
    ny = y + gear * ds * ti.sin(yaw)
    nyaw = func_wrap_angle(yaw + gear * ds * ti.tan(steer) / wheelbase)
    return nx, ny, nyaw


@ti.func
def func_bilinear(g: ti.template(), prm: ti.template(), x, y):
    """Bilinear lookup of a cell-centred grid, clamped to the centres' span."""
    res = prm[K_RES]
    H = ti.cast(prm[K_H], ti.i32)
    W = ti.cast(prm[K_W], ti.i32)
    fx = ti.min(ti.max(x / res - 0.5, 0.0), W - 1.0)
    fy = ti.min(ti.max(y / res - 0.5, 0.0), H - 1.0)
    j0 = ti.min(ti.cast(ti.floor(fx), ti.i32), W - 2)
    i0 = ti.min(ti.cast(ti.floor(fy), ti.i32), H - 2)
    tx = fx - j0
    ty = fy - i0
    return (1.0 - ty) * ((1.0 - tx) * g[i0, j0] + tx * g[i0, j0 + 1]) + ty * (
        (1.0 - tx) * g[i0 + 1, j0] + tx * g[i0 + 1, j0 + 1]
    )


@ti.func
def func_footprint_in_bounds(prm: ti.template(), x, y, yaw):
    c = ti.cos(yaw)
    s = ti.sin(yaw)
    u0 = -prm[K_CR]
    u1 = prm[K_L] + prm[K_CF]
    hw = prm[K_HALFW]
    xmax = prm[K_W] * prm[K_RES]
    ymax = prm[K_H] * prm[K_RES]
    ok = True
    for k in ti.static(range(4)):
        u = u1 if k < 2 else u0
        v = hw if (k == 0 or k == 3) else -hw
        px = x + c * u - s * v
        py = y + s * u + c * v
        if px < 0.0 or px > xmax or py < 0.0 or py > ymax:
            ok = False
    return ok


@ti.func
def func_rectangle_collision(blocked: ti.template(), dist: ti.template(), prm: ti.template(),
                             cx, cy, yaw):
    """0 free, 1 obstacle, 2 unknown: the exact rectangle test of paper 3.2 over every
    blocked cell centre inside the rectangle, behind a distance-field fast path."""
    res = prm[K_RES]
    H = ti.cast(prm[K_H], ti.i32)
    W = ti.cast(prm[K_W], ti.i32)
    r = prm[K_COLL_R]
    hw = prm[K_COLL_HW]
    ci = ti.min(ti.max(ti.cast(ti.floor(cy / res), ti.i32), 0), H - 1)
    cj = ti.min(ti.max(ti.cast(ti.floor(cx / res), ti.i32), 0), W - 1)
    # True distance from c to the nearest blocked centre >= dist[cell] - half diagonal.
    lower = dist[ci, cj] - 0.7072 * res
    code = 0
    if lower * lower < r * r + hw * hw:
        c = ti.cos(yaw)
        s = ti.sin(yaw)
        ex = r * ti.abs(c) + hw * ti.abs(s)
        ey = r * ti.abs(s) + hw * ti.abs(c)
        j_lo = ti.max(ti.cast(ti.ceil((cx - ex) / res - 0.5), ti.i32), 0)
        j_hi = ti.min(ti.cast(ti.floor((cx + ex) / res - 0.5), ti.i32), W - 1)
        i_lo = ti.max(ti.cast(ti.ceil((cy - ey) / res - 0.5), ti.i32), 0)
        i_hi = ti.min(ti.cast(ti.floor((cy + ey) / res - 0.5), ti.i32), H - 1)
        for i in range(i_lo, i_hi + 1):
            for j in range(j_lo, j_hi + 1):
                b = ti.cast(blocked[i, j], ti.i32)
                if b != 0 and code != 1:
                    ox = (j + 0.5) * res - cx
                    oy = (i + 0.5) * res - cy
                    dx = c * ox + s * oy
                    dy = -s * ox + c * oy
                    if ti.abs(dx) < r and ti.abs(dy) < hw:
                        code = b
    return code


@ti.func
def func_solve_angle(delta, arm, cst):
    """Root of theta = delta / (2 arm) + cst sin(theta) (cst < 1), 4 Newton steps."""
    t0 = delta / (2.0 * arm)
    t = t0
    for _ in ti.static(range(4)):
        t = t - (t - t0 - cst * ti.sin(t)) / (1.0 - cst * ti.cos(t))
    return t


@ti.func
def func_suspension_equilibrium(prm: ti.template(), zfl, zfr, zrl, zrr):
    """Closed-form four-spring equilibrium (MODEL.md 3.1).

    Returns pitch, roll, P_fl, P_fr, P_rl, P_rr, mean spring-top height."""
    L = prm[K_L]
    T = prm[K_T]
    k = prm[K_K]
    S = prm[K_S]
    zm = prm[K_ZM]
    D = k * (zfl + zrr - zfr - zrl)
    dp = (zfl - zrl) + (zfr - zrr)
    dr = (zfr - zfl) + (zrr - zrl)
    roll = func_solve_angle(dr, T, S * zm / (k * T * T))
    pitch = func_solve_angle(dp, L, S * zm / (k * L * L))
    a = 2.0 * S * zm * ti.sin(roll) / T
    b = -2.0 * S * zm * ti.sin(pitch) / L
    pfl = (S + a + b + D) * 0.25
    pfr = (S - a + b - D) * 0.25
    prl = (S + a - b - D) * 0.25
    prr = (S - a - b + D) * 0.25
    top = 0.25 * (zfl + zfr + zrl + zrr) + prm[K_L0] - S / (4.0 * k)
    return pitch, roll, pfl, pfr, prl, prr, top


@ti.func
def func_underbody_clearance(elev: ti.template(), prm: ti.template(), ub: ti.template(),
                             x, y, yaw, top, pitch, roll):
    """Minimum clearance of the underbody plane (spring-top plane shifted down by e)."""
    c = ti.cos(yaw)
    s = ti.sin(yaw)
    base = top - prm[K_E]
    half_l = 0.5 * prm[K_L]
    best = 1.0e9
    n = ti.cast(prm[K_NUB], ti.i32)
    for q in range(n):
        u = ub[q, 0]
        v = ub[q, 1]
        px = x + c * u - s * v
        py = y + s * u + c * v
        plane = base + (u - half_l) * pitch - v * roll
        best = ti.min(best, plane - func_bilinear(elev, prm, px, py))
    return best


@ti.func
def func_hazard_rate(haz: ti.template(), prm: ti.template(), cx, cy):
    """(sum of g_f over hazards, lethal flag) at a vehicle centre (eq. 16)."""
    rate = 0.0
    lethal = 0
    n = ti.cast(prm[K_NHAZ], ti.i32)
    for h in range(n):
        dx = cx - haz[h, 0]
        dy = cy - haz[h, 1]
        d = ti.sqrt(dx * dx + dy * dy)
        active = True
        if haz[h, 5] < PI:
            diff = ti.abs(func_wrap_angle(ti.atan2(dy, dx) - haz[h, 4]))
            active = diff <= haz[h, 5]
        if active:
            if d < haz[h, 2]:
                lethal = 1
            elif d < haz[h, 3]:
                rate += 1.0 / (d - haz[h, 2] + 1.0 / prm[K_F])
    return rate, lethal


@ti.func
def func_obstacle_rate(prm: ti.template(), dis):
    A = prm[K_A]
    lb = prm[K_LB]
    g = A
    if dis >= lb:
        e = dis - lb
        g = 1.0 / (e * e * e + 1.0 / A)
    return g


@ti.func
def func_check_pose(elev: ti.template(), blocked: ti.template(), dist: ti.template(),
                    unc: ti.template(), prm: ti.template(), ub: ti.template(),
                    haz: ti.template(), x, y, yaw, full: ti.template()):
    """Every check of MODEL.md section 3 in order, and the per-metre cost rates.

    With ``full`` False the checks stop at the first failure (the search's fast path);
    with ``full`` True every quantity is computed for every pose (path profiles).
    Returns reason, pitch, roll, P_fl, P_fr, P_rl, P_rr, clearance, obstacle distance,
    uncertainty rate, obstacle rate (k_o g_o), hazard rate (k_f g_f)."""
    reason = R_OK
    pitch = 0.0
    roll = 0.0
    pfl = 0.0
    pfr = 0.0
    prl = 0.0
    prr = 0.0
    clear = 0.0
    u_rate = 0.0
    o_rate = 0.0
    f_rate = 0.0
    half_l = 0.5 * prm[K_L]
    cx = x + half_l * ti.cos(yaw)
    cy = y + half_l * ti.sin(yaw)
    if not func_footprint_in_bounds(prm, x, y, yaw):
        reason = R_BOUNDS
    dis = func_bilinear(dist, prm, cx, cy)
    if ti.static(full) or reason == R_OK:
        code = func_rectangle_collision(blocked, dist, prm, cx, cy, yaw)
        if code == 0 and dis < prm[K_LA]:
            code = 1
        if reason == R_OK:
            if code == 1:
                reason = R_COLLISION
            elif code == 2:
                reason = R_UNKNOWN
    if ti.static(full) or reason == R_OK:
        c = ti.cos(yaw)
        s = ti.sin(yaw)
        L = prm[K_L]
        ht = 0.5 * prm[K_T]
        zfl = func_bilinear(elev, prm, x + c * L - s * ht, y + s * L + c * ht)
        zfr = func_bilinear(elev, prm, x + c * L + s * ht, y + s * L - c * ht)
        zrl = func_bilinear(elev, prm, x - s * ht, y + c * ht)
        zrr = func_bilinear(elev, prm, x + s * ht, y - c * ht)
        pitch, roll, pfl, pfr, prl, prr, top = func_suspension_equilibrium(prm, zfl, zfr, zrl, zrr)
        if reason == R_OK:
            if pfl < 0.0 or pfr < 0.0 or prl < 0.0 or prr < 0.0:
                reason = R_LIFTOFF
            elif ti.abs(pitch) > prm[K_MAXP]:
                reason = R_PITCH
            elif ti.abs(roll) > prm[K_MAXR]:
                reason = R_ROLL
        if ti.static(full) or reason == R_OK:
            clear = func_underbody_clearance(elev, prm, ub, x, y, yaw, top, pitch, roll)
            if reason == R_OK and clear < prm[K_CMARGIN]:
                reason = R_CLEARANCE
    if ti.static(full) or reason == R_OK:
        hr, lethal = func_hazard_rate(haz, prm, cx, cy)
        if reason == R_OK and lethal != 0:
            reason = R_HAZARD
        f_rate = prm[K_KF] * hr
        o_rate = prm[K_KO] * func_obstacle_rate(prm, dis)
        u_rate = func_bilinear(unc, prm, cx, cy)
    return reason, pitch, roll, pfl, pfr, prl, prr, clear, dis, u_rate, o_rate, f_rate
