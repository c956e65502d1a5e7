"""Per-element Taichi ``func``s of the vehicle-terrain model.

Each ``func_*`` has a NumPy float64 twin in ``adp_ti/reference/physics.py`` with the
same name minus the prefix.  All coordinates are map-local (terrain origin at 0,
heights relative to a reference level) so float32 keeps millimetre precision on
UTM-sized coordinates.

Two arrays describe a problem (``ti.types.ndarray`` arguments, so a kernel compiles
once per process whatever the terrain, once for each of terr's two forms):

    terr (N_LAYERS, H, W) f32  (dense: the whole map) or (slots, N_LAYERS, T + 1, T + 1)
                               (paged: an atlas of tiles, ``adp_ti.evaluation.atlas``;
                               :func:`func_locate` finds a cell's slot through the page
                               table in tab; a tile holds one row and column of its
                               neighbours, so the four corners of a bilinear lookup lie
                               in one slot).  The layers L_ELEV (heights, unknown cells filled with their
                               nearest known height), L_BLOCKED (0 free, 1 obstacle,
                               2 unknown), L_DIST (distance from each cell centre to the
                               nearest blocked centre), L_UNC (uncertainty raster U),
                               L_GX, L_GY, L_RDEV (local plane slopes and the bound on
                               the terrain's rise above that plane, for the clearance
                               fast path; built by ``adp_ti.evaluation.taichi_evaluator.clearance_bound_layers``)
    tab (N,) f32               scalar parameters (indices K_* in ``layout``, including
                               the underbody sample grid), then the hazards (x, y,
                               lethal, general, sector heading, sector half width) and
                               primitives (steer, gear) at the offsets K_OFF_*
"""

import taichi as ti

from .layout import (
    K_RES, K_H, K_W, K_L, K_T, K_K, K_L0, K_S, K_ZM, K_E, K_CF, K_CR, K_HALFW,
    K_COLL_R, K_COLL_HW, K_MAXP, K_MAXR, K_A, K_LA, K_LB, K_KO, K_F, K_KF,
    K_CMARGIN, K_NHAZ, K_UB_NU, K_UB_NV, K_UB_U0, K_UB_DU, K_UB_V0, K_UB_DV, K_OFF_HAZ, K_TSH, K_NTX,
    K_OFF_PAGE, L_ELEV, L_BLOCKED, L_DIST, L_UNC, L_GX, L_GY, L_RDEV,
    R_OK, R_BOUNDS, R_COLLISION, R_UNKNOWN, R_LIFTOFF, R_PITCH, R_ROLL, R_CLEARANCE, R_HAZARD,
)

PI = 3.141592653589793
N_CIRCLES = 3  # discs covering the collision rectangle in the fast path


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
def func_grid(prm: ti.template()):
    """Grid constants read once per pose (loads hoisted out of the lookup loops):
    1 / resolution, W - 1, H - 1."""
    return 1.0 / prm[K_RES], prm[K_W] - 1.0, prm[K_H] - 1.0


@ti.func
def func_locate(terr: ti.template(), prm: ti.template(), i, j):
    """(slot, row, column) of map cell (i, j) in ``terr``: (0, i, j) on a dense terrain;
    on a paged one the slot of the cell's tile from the page table and the cell's place
    in it (slot 0 is a sentinel of unknown terrain, for tiles never loaded)."""
    s = 0
    li = i
    lj = j
    if ti.static(len(terr.shape) == 4):
        sh = ti.cast(prm[K_TSH], ti.i32)
        ti_ = i >> sh
        tj = j >> sh
        s = ti.cast(prm[ti.cast(prm[K_OFF_PAGE], ti.i32) + ti_ * ti.cast(prm[K_NTX], ti.i32) + tj], ti.i32)
        li = i - (ti_ << sh)
        lj = j - (tj << sh)
    return s, li, lj


@ti.func
def func_at(terr: ti.template(), layer: ti.template(), s, li, lj):
    """``layer`` at a place found by :func:`func_locate`."""
    if ti.static(len(terr.shape) == 4):
        return terr[s, layer, li, lj]
    else:
        return terr[layer, li, lj]


@ti.func
def func_cell(terr: ti.template(), prm: ti.template(), layer: ti.template(), i, j):
    """``layer`` at map cell (i, j), dense or paged."""
    s, li, lj = func_locate(terr, prm, i, j)
    return func_at(terr, layer, s, li, lj)


@ti.func
def func_bilinear(terr: ti.template(), prm: ti.template(), layer: ti.template(), inv_res, wm1, hm1,
                  x, y):
    """Bilinear lookup of a cell-centred layer, clamped to the centres' span."""
    fx = ti.min(ti.max(x * inv_res - 0.5, 0.0), wm1)
    fy = ti.min(ti.max(y * inv_res - 0.5, 0.0), hm1)
    j0 = ti.min(ti.cast(fx, ti.i32), ti.cast(wm1, ti.i32) - 1)
    i0 = ti.min(ti.cast(fy, ti.i32), ti.cast(hm1, ti.i32) - 1)
    tx = fx - j0
    ty = fy - i0
    s, li, lj = func_locate(terr, prm, i0, j0)
    return (1.0 - ty) * ((1.0 - tx) * func_at(terr, layer, s, li, lj) + tx * func_at(terr, layer, s, li, lj + 1)) + ty * (
        (1.0 - tx) * func_at(terr, layer, s, li + 1, lj) + tx * func_at(terr, layer, s, li + 1, lj + 1)
    )


#: Relative margin of the float32 bounds test (see func_footprint_in_bounds).
BOUNDS_REL_TOL = 1.0e-6


@ti.func
def func_footprint_in_bounds(prm: ti.template(), x, y, yaw):
    """True when all four body corners lie on the map, conservatively: float32 must
    never accept a corner that the float64 reference puts off the map.  The rounding of
    the pose, of cos / sin, of the corner sums and of the map size is below ~5.4e-7 of
    the largest magnitude involved (map size + body size), so a corner must lie
    BOUNDS_REL_TOL x (map width + height + body length + width) inside the edges (0.25
    mm on the 100 m x 150 m paper map; ~4 mm on a 2 km map)."""
    c = ti.cos(yaw)
    s = ti.sin(yaw)
    u0 = -prm[K_CR]
    u1 = prm[K_L] + prm[K_CF]
    hw = prm[K_HALFW]
    xmax = prm[K_W] * prm[K_RES]
    ymax = prm[K_H] * prm[K_RES]
    tol = BOUNDS_REL_TOL * (xmax + ymax + u1 - u0 + 2.0 * hw)
    lo = tol
    hx = xmax - tol
    hy = ymax - tol
    ok = True
    for k in ti.static(range(4)):
        u = u1 if k < 2 else u0
        v = hw if (k == 0 or k == 3) else -hw
        px = x + c * u - s * v
        py = y + s * u + c * v
        if px < lo or px > hx or py < lo or py > hy:
            ok = False
    return ok


@ti.func
def func_rectangle_collision(terr: ti.template(), prm: ti.template(), cx, cy, yaw):
    """0 free, 1 obstacle, 2 unknown: the exact rectangle test of paper 3.2 over every
    blocked cell centre inside the rectangle, behind a distance-field fast path.

    Fast path: the rectangle is covered by N_CIRCLES discs along its axis; the true
    distance from a disc centre p to the nearest blocked centre is at least
    dist[cell(p)] - res / sqrt(2), so when every disc clears its radius the pose is free
    without looking at a single cell."""
    res = prm[K_RES]
    H = ti.cast(prm[K_H], ti.i32)
    W = ti.cast(prm[K_W], ti.i32)
    r = prm[K_COLL_R]
    hw = prm[K_COLL_HW]
    c = ti.cos(yaw)
    s = ti.sin(yaw)
    seg = r / N_CIRCLES
    rho = ti.sqrt(seg * seg + hw * hw) + 0.7072 * res
    free = True
    for k in ti.static(range(N_CIRCLES)):
        u = -r + (2 * k + 1) * seg
        px = cx + c * u
        py = cy + s * u
        ci = ti.min(ti.max(ti.cast(ti.floor(py / res), ti.i32), 0), H - 1)
        cj = ti.min(ti.max(ti.cast(ti.floor(px / res), ti.i32), 0), W - 1)
        if func_cell(terr, prm, L_DIST, ci, cj) < rho:
            free = False
    code = 0
    if not free:
        ex = r * ti.abs(c) + hw * ti.abs(s)
        ey = r * ti.abs(s) + hw * ti.abs(c)
        j_lo = ti.max(ti.cast(ti.ceil((cx - ex) / res - 0.5), ti.i32), 0)
        j_hi = ti.min(ti.cast(ti.floor((cx + ex) / res - 0.5), ti.i32), W - 1)
        i_lo = ti.max(ti.cast(ti.ceil((cy - ey) / res - 0.5), ti.i32), 0)
        i_hi = ti.min(ti.cast(ti.floor((cy + ey) / res - 0.5), ti.i32), H - 1)
        for i in range(i_lo, i_hi + 1):
            for j in range(j_lo, j_hi + 1):
                b = ti.cast(func_cell(terr, prm, L_BLOCKED, i, j), ti.i32)
                if b != 0 and code != 1:
                    ox = (j + 0.5) * res - cx
                    oy = (i + 0.5) * res - cy
                    dx = c * ox + s * oy
                    dy = -s * ox + c * oy
                    if ti.abs(dx) < r and ti.abs(dy) < hw:
                        code = b
    return code


#: |Newton step| (rad) after which func_solve_angle stops; at most NEWTON_MAX steps.
NEWTON_TOL = 1.0e-4
NEWTON_MAX = 5


@ti.func
def func_solve_angle(delta, arm, cst):
    """Root theta of theta = delta / (2 arm) + cst sin(theta) (0 <= cst < 1), and
    sin(theta).

    Starts from the root of the linearised equation, t0 / (1 - cst), which lies on the
    far side of the root (the residual cst (t - sin t) has the sign of t), so Newton's
    steps on this convex-on-each-side function approach it monotonically.  A step d
    leaves an error of about cst |sin t| d^2 / (2 (1 - cst cos t)), under 1e-8 rad once
    |d| <= NEWTON_TOL for cst below ~2/3 (the default vehicle: one step up to ~12
    degrees of roll and ~15 of pitch, two beyond), so the steps stop there: on most
    ground one sine and cosine pair per angle, where two fixed steps and the forces'
    sine took three sines and two cosines.  sin(theta) comes from the angle sum with
    the last step's cubic series (error below |d|^5 / 120)."""
    t0 = delta / (2.0 * arm)
    t = t0 / (1.0 - cst)
    sn = ti.sin(t)
    cs = ti.cos(t)
    d = (t0 + cst * sn - t) / (1.0 - cst * cs)
    for _ in ti.static(range(NEWTON_MAX - 1)):
        if ti.abs(d) > NEWTON_TOL:
            t = t + d
            sn = ti.sin(t)
            cs = ti.cos(t)
            d = (t0 + cst * sn - t) / (1.0 - cst * cs)
    d2 = d * d
    return t + d, sn * (1.0 - 0.5 * d2) + cs * d * (1.0 - d2 / 6.0)


@ti.func
def func_suspension_equilibrium(prm: ti.template(), zfl, zfr, zrl, zrr):
    """Closed-form four-spring equilibrium (docs/model.md).

    Returns pitch, roll, P_fl, P_fr, P_rl, P_rr, mean spring-top height."""
    L = prm[K_L]
    T = prm[K_T]
    k = prm[K_K]
    S = prm[K_S]
    zm = prm[K_ZM]
    D = k * (zfl + zrr - zfr - zrl)
    dp = (zfl - zrl) + (zfr - zrr)
    dr = (zfr - zfl) + (zrr - zrl)
    roll, sin_roll = func_solve_angle(dr, T, S * zm / (k * T * T))
    pitch, sin_pitch = func_solve_angle(dp, L, S * zm / (k * L * L))
    a = 2.0 * S * zm * sin_roll / T
    b = -2.0 * S * zm * sin_pitch / L
    pfl = (S + a + b + D) * 0.25
    pfr = (S - a + b - D) * 0.25
    prl = (S + a - b - D) * 0.25
    prr = (S - a - b + D) * 0.25
    top = 0.25 * (zfl + zfr + zrl + zrr) + prm[K_L0] - S / (4.0 * k)
    return pitch, roll, pfl, pfr, prl, prr, top


@ti.func
def func_underbody_clearance(terr: ti.template(), prm: ti.template(), inv_res, wm1, hm1, x, y,
                             yaw, top, pitch, roll):
    """Minimum clearance of the underbody plane (spring-top plane shifted down by e)."""
    c = ti.cos(yaw)
    s = ti.sin(yaw)
    base = top - prm[K_E] - 0.5 * prm[K_L] * pitch
    best = 1.0e9
    nu = ti.cast(prm[K_UB_NU], ti.i32)
    nv = ti.cast(prm[K_UB_NV], ti.i32)
    u0 = prm[K_UB_U0]
    du = prm[K_UB_DU]
    v0 = prm[K_UB_V0]
    dv = prm[K_UB_DV]
    for iu in range(nu):
        u = u0 + iu * du
        for iv in range(nv):
            v = v0 + iv * dv
            px = x + c * u - s * v
            py = y + s * u + c * v
            plane = base + u * pitch - v * roll
            best = ti.min(best, plane - func_bilinear(terr, prm, L_ELEV, inv_res, wm1, hm1, px, py))
    return best


@ti.func
def func_clearance_lower_bound(terr: ti.template(), prm: ti.template(), inv_res, wm1, hm1,
                               x, y, yaw, cx, cy, top, pitch, roll):
    """A guaranteed lower bound on the underbody clearance from 4 corner evaluations.

    For the cell k holding the vehicle centre, F_k(p) = z_k + g_x (p_x - x_k) +
    g_y (p_y - y_k) is a plane and R_k bounds (terrain - F_k) over every cell centre that
    a bilinear lookup under the underbody can touch; bilinear interpolation reproduces
    planes exactly, so terrain(p) <= F_k(p) + R_k under the whole underbody.  The body
    plane minus F_k is linear, so its minimum over the rectangle is at a corner."""
    res = prm[K_RES]
    i = ti.min(ti.max(ti.cast(ti.floor(cy * inv_res), ti.i32), 0), ti.cast(hm1, ti.i32))
    j = ti.min(ti.max(ti.cast(ti.floor(cx * inv_res), ti.i32), 0), ti.cast(wm1, ti.i32))
    xk = (j + 0.5) * res
    yk = (i + 0.5) * res
    sl, li, lj = func_locate(terr, prm, i, j)
    zk = func_at(terr, L_ELEV, sl, li, lj)
    gx = func_at(terr, L_GX, sl, li, lj)
    gy = func_at(terr, L_GY, sl, li, lj)
    c = ti.cos(yaw)
    s = ti.sin(yaw)
    base = top - prm[K_E] - 0.5 * prm[K_L] * pitch
    u0 = prm[K_UB_U0]
    u1 = u0 + (prm[K_UB_NU] - 1.0) * prm[K_UB_DU]
    v0 = prm[K_UB_V0]
    v1 = v0 + (prm[K_UB_NV] - 1.0) * prm[K_UB_DV]
    best = 1.0e9
    for q in ti.static(range(4)):
        u = u0 if q < 2 else u1
        v = v0 if (q % 2) == 0 else v1
        px = x + c * u - s * v
        py = y + s * u + c * v
        gap = base + u * pitch - v * roll - (zk + gx * (px - xk) + gy * (py - yk))
        best = ti.min(best, gap)
    return best - func_at(terr, L_RDEV, sl, li, lj)


@ti.func
def func_hazard_rate(prm: ti.template(), cx, cy):
    """(sum of g_f over hazards, lethal flag) at a vehicle centre (eq. 16)."""
    rate = 0.0
    lethal = 0
    n = ti.cast(prm[K_NHAZ], ti.i32)
    off = ti.cast(prm[K_OFF_HAZ], ti.i32)
    for h in range(n):
        q = off + 6 * h
        dx = cx - prm[q]
        dy = cy - prm[q + 1]
        d = ti.sqrt(dx * dx + dy * dy)
        active = True
        if prm[q + 5] < PI:
            diff = ti.abs(func_wrap_angle(ti.atan2(dy, dx) - prm[q + 4]))
            active = diff <= prm[q + 5]
        if active:
            if d < prm[q + 2]:
                lethal = 1
            elif d < prm[q + 3]:
                rate += 1.0 / (d - prm[q + 2] + 1.0 / prm[K_F])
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
def func_check_pose(terr: ti.template(), prm: ti.template(), x, y, yaw, full: ti.template(),
                    bound: ti.template()):
    """Every check of docs/model.md (feasibility) in order, and the per-metre cost rates.

    With ``full`` False the checks stop at the first failure (the search's fast path);
    with ``full`` True every quantity is computed for every pose (path profiles).  With
    ``bound`` (and not ``full``) the clearance is first bounded from the L_GX, L_GY,
    L_RDEV layers and computed exactly only when the bound does not clear the margin;
    without it always exactly (the same verdict; a paged terrain's soft walls do so, so
    that their tiles need no bound layers).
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
    inv_res, wm1, hm1 = func_grid(prm)
    if not func_footprint_in_bounds(prm, x, y, yaw):
        reason = R_BOUNDS
    dis = func_bilinear(terr, prm, L_DIST, inv_res, wm1, hm1, cx, cy)
    if ti.static(full) or reason == R_OK:
        code = func_rectangle_collision(terr, prm, cx, cy, yaw)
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
        zfl = func_bilinear(terr, prm, L_ELEV, inv_res, wm1, hm1, x + c * L - s * ht, y + s * L + c * ht)
        zfr = func_bilinear(terr, prm, L_ELEV, inv_res, wm1, hm1, x + c * L + s * ht, y + s * L - c * ht)
        zrl = func_bilinear(terr, prm, L_ELEV, inv_res, wm1, hm1, x - s * ht, y + c * ht)
        zrr = func_bilinear(terr, prm, L_ELEV, inv_res, wm1, hm1, x + s * ht, y - c * ht)
        pitch, roll, pfl, pfr, prl, prr, top = func_suspension_equilibrium(prm, zfl, zfr, zrl, zrr)
        if reason == R_OK:
            if pfl < 0.0 or pfr < 0.0 or prl < 0.0 or prr < 0.0:
                reason = R_LIFTOFF
            elif ti.abs(pitch) > prm[K_MAXP]:
                reason = R_PITCH
            elif ti.abs(roll) > prm[K_MAXR]:
                reason = R_ROLL
        if ti.static(full) or reason == R_OK:
            exact = True
            if ti.static(not full and bound):
                # Fast path: a bound that already clears the margin decides validity; the
                # primitive then reports the bound (a lower bound) instead of the minimum.
                clear = func_clearance_lower_bound(terr, prm, inv_res, wm1, hm1, x, y, yaw,
                                                   cx, cy, top, pitch, roll)
                exact = clear < prm[K_CMARGIN]
            if exact:
                clear = func_underbody_clearance(terr, prm, inv_res, wm1, hm1, x, y, yaw, top,
                                                 pitch, roll)
            if reason == R_OK and clear < prm[K_CMARGIN]:
                reason = R_CLEARANCE
    if ti.static(full) or reason == R_OK:
        hr, lethal = func_hazard_rate(prm, cx, cy)
        if reason == R_OK and lethal != 0:
            reason = R_HAZARD
        f_rate = prm[K_KF] * hr
        o_rate = prm[K_KO] * func_obstacle_rate(prm, dis)
        u_rate = func_bilinear(terr, prm, L_UNC, inv_res, wm1, hm1, cx, cy)
    return reason, pitch, roll, pfl, pfr, prl, prr, clear, dis, u_rate, o_rate, f_rate
