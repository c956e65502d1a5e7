"""The search's child scoring, fused: one serial float64 kernel per launch that turns the
primitive kernel's packed output into new search nodes.

For the launch's parents (node ids ``ids``) and their (B, P, PRIM_OUT) scores it does what
``HybridAStar._add_children`` does in NumPy (its reference, tested equal): count the
rejections, take the valid children, their cost g (the parent's g plus the step's
weighted terms, reverse steps times the reverse penalty), their closed-set slots
(allocating chunks of a chunked table on first touch), keep those that improve a bin
that is not closed, order them costliest first (stable), evaluate the heuristic h
(Reeds-Shepp table and its far field, the cost map with its window bounds, the cornering
term, the heading lattice after a switch), drop non-finite h, and write the node rows,
the bins' opened / best g / best node, and f = g + eps h.

Every argument is an ndarray; all arithmetic is float64 (the NumPy path's precision).
It runs on one thread: a launch has ~200 children, less work than a thread-pool wake-up.
"""

import taichi as ti

from . import layout as lay  # the slots of hq (lay.H_*) and io (lay.IO_*)
from .layout import PK_BASE, PK_RP, PK_SC, PK_SS, PK_STEP, PK_TURN
from .layout import (
    K_OFF_PRIM, K_NPRIM, N_COSTS, PO_X, PO_Y, PO_YAW, PO_REASON, PO_PITCH, PO_ROLL, PO_TERMS,
    R_OK, T_G,
)

# node store columns (adp_ti.search.astar.NodeStore.COLS)
C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_DIR, C_SKIP, C_G, C_PARENT, C_PRIM, C_SLOT, C_H = range(14)
CHUNK_SHIFT = 2 * 2 + 3  # chunks of 4 x 4 cells x 8 headings (search.closed_set)


@ti.func
def func_rint(x):
    """Round half to even (NumPy's rint) of a float64, as an int64."""
    r = ti.floor(x + 0.5)
    if r - x == 0.5 and ti.cast(r, ti.i64) % 2 != 0:
        r -= 1.0
    return ti.cast(r, ti.i64)


@ti.func
def func_rint_f(x):
    """Round half to even (NumPy's rint) of a float64, as a float64."""
    r = ti.floor(x + 0.5)
    if r - x == 0.5 and ti.cast(r, ti.i64) % 2 != 0:
        r -= 1.0
    return r


@ti.func
def func_imod(a, n):
    """``a mod n`` in 0..n-1 (Python's sign rule) for int64 ``a``, ``n > 0``."""
    r = a % n
    if r < 0:
        r += n
    return r


@ti.func
def func_fmod(a, m):
    """``a mod m`` with Python's sign rule (NumPy's remainder) for m > 0."""
    r = a - m * ti.floor(a / m)
    if r >= m:
        r -= m
    return r


@ti.func
def func_step_cost(hp, out: ti.template(), b, p, gear):
    """A scored primitive's weighted step cost (``adp_ti.model.costs.step_costs``): its
    eight terms times the weights, a reverse step's times the reverse penalty but for
    its gear-shift term."""
    cst = ti.cast(0.0, ti.f64)
    for k in ti.static(range(N_COSTS)):
        cst += ti.cast(out[b, p, PO_TERMS + k], ti.f64) * hp[lay.H_W + k]
    rp = hp[lay.H_RP]
    if gear < 0.0 and rp != 1.0:
        shift = ti.cast(out[b, p, PO_TERMS + T_G], ti.f64) * hp[lay.H_W + T_G]
        cst = shift + (cst - shift) * rp
    return cst


@ti.func
def func_rs_lookup(hq, rs: ti.template(), hmap: ti.template(), dx, dy, dyaw, far):
    """Heuristic._rs_lookup of one pose (the square table, its far field beyond it)."""
    n = ti.cast(hq[lay.H_RSN], ti.i64)
    side = ti.cast(hq[lay.H_RSSIDE], ti.i64)
    nyaw = ti.cast(hq[lay.H_RSNYAW], ti.i64)
    ix = func_rint(dx * hq[lay.H_RSINV]) + n
    iy = func_rint(dy * hq[lay.H_RSINV]) + n
    iyaw = func_imod(func_rint((dyaw + hq[lay.H_PI]) * hq[lay.H_RSYAWBIN]), nyaw)
    euclid = ti.sqrt(dx * dx + dy * dy)
    out = euclid
    if 0 <= ix and ix < side and 0 <= iy and iy < side:
        t = ti.cast(rs[(ix * side + iy) * nyaw + iyaw], ti.f64) - hq[lay.H_RSSLACK]
        out = ti.max(t, euclid)
    elif far:
        nb = ti.cast(hq[lay.H_FARNB], ti.i64)
        ns = ti.cast(hq[lay.H_NSHELL], ti.i64)
        k = ti.cast(0, ti.i64)
        for q in range(ti.cast(ns, ti.i32)):  # searchsorted(shells, d, "right") - 1, at least 0
            if hmap[q] <= euclid:
                k = q
        i = func_imod(func_rint((ti.atan2(dy, dx) + hq[lay.H_PI]) * (ti.cast(nb, ti.f64) / hq[lay.H_TWO_PI])), nb)
        fo = ti.cast(hq[lay.H_FAROFF], ti.i64)
        ex = ti.cast(rs[fo + (k * nb + i) * nb + iyaw], ti.f64) - hq[lay.H_RSSLACK]
        out = euclid + ti.max(ex, 0.0)
    return out


@ti.func
def func_holonomic(hq, hmap: ti.template(), hard: ti.template(), xl, yl, yaw):
    """Heuristic.holonomic of one pose (the cost map over vehicle centres)."""
    half = hq[lay.H_HALF]
    cx = xl + half * ti.cos(yaw)
    cy = yl + half * ti.sin(yaw)
    inv = hq[lay.H_INVRES]
    H = ti.cast(hq[lay.H_HH], ti.i64)
    W = ti.cast(hq[lay.H_WW], ti.i64)
    i = ti.min(ti.max(ti.cast(cy * inv, ti.i64), 0), H - 1)
    j = ti.min(ti.max(ti.cast(cx * inv, ti.i64), 0), W - 1)
    i0 = ti.cast(hq[lay.H_I0], ti.i64)
    i1 = ti.cast(hq[lay.H_I1], ti.i64)
    j0 = ti.cast(hq[lay.H_J0], ti.i64)
    j1 = ti.cast(hq[lay.H_J1], ti.i64)
    c = ti.cast(hq[lay.H_CC], ti.i64)
    Hc = ti.cast(hq[lay.H_HC], ti.i64)
    Wc = ti.cast(hq[lay.H_WC], ti.i64)
    co = ti.cast(hq[lay.H_COFF], ti.i64)
    out = hq[lay.H_INF]
    if hq[lay.H_FULL] != 0.0:
        if hard[i, j] == 0:
            out = hmap[co + ti.min(i // c, Hc - 1) * Wc + ti.min(j // c, Wc - 1)]
    else:
        lr = hq[lay.H_LEAVE]
        tx = cx - hq[lay.H_GCX]
        ty = cy - hq[lay.H_GCY]
        out = lr * ti.max(ti.sqrt(tx * tx + ty * ty) - hq[lay.H_GRAD], 0.0)
        if i0 <= i and i < i1 and j0 <= j and j < j1:
            fi = i - i0
            fj = j - j0
            if hard[fi, fj] != 0:
                out = hq[lay.H_INF]
            else:
                v = hmap[co + ti.min(fi // c, Hc - 1) * Wc + ti.min(fj // c, Wc - 1)]
                sx = cx - hq[lay.H_SCX]
                sy = cy - hq[lay.H_SCY]
                cap = lr * ti.max(hq[lay.H_ELL] - ti.sqrt(sx * sx + sy * sy), 0.0)
                out = ti.max(ti.min(v, cap), out)
                if v == hq[lay.H_INF]:
                    out = hq[lay.H_INF]
    return out


@ti.func
def func_lattice(hq, hv: ti.template(), hmap: ti.template(), xl, yl, yaw):
    """HeadingLattice.lookup of one pose (0 outside its box)."""
    half = hq[lay.H_HALF]
    X = xl + hq[lay.H_LOX] + half * ti.cos(yaw)
    Y = yl + hq[lay.H_LOY] + half * ti.sin(yaw)
    fi = (X - hq[lay.H_LBX0]) / hq[lay.H_LCELL]
    fj = (Y - hq[lay.H_LBY0]) / hq[lay.H_LCELL]
    out = ti.cast(0.0, ti.f64)
    if fi >= 0.0 and fj >= 0.0 and fi < hq[lay.H_LNX] and fj < hq[lay.H_LNY]:
        nd = ti.cast(hq[lay.H_LNDIR], ti.i64)
        best = hq[lay.H_INF]
        d = ti.cast(0, ti.i64)
        for q in range(ti.cast(nd, ti.i32)):  # heading_index: the nearest lattice heading, the first on ties
            a = ti.abs(func_fmod(yaw - hv[lay.H_LANG + q] + hq[lay.H_PI], hq[lay.H_TWO_PI]) - hq[lay.H_PI])
            if a < best:
                best = a
                d = q
        ny = ti.cast(hq[lay.H_LNY], ti.i64)
        out = hmap[ti.cast(hq[lay.H_LOFF], ti.i64) + (ti.cast(fi, ti.i64) * ny + ti.cast(fj, ti.i64)) * nd + d]
    return out


@ti.func
def func_h(hq, hv: ti.template(), rs: ti.template(), hmap: ti.template(), hard: ti.template(), xl, yl, yaw):
    """Heuristic.__call__ (and LatticeHeuristic's max with the lattice) of one pose."""
    dxw = xl - hq[lay.H_GX]
    dyw = yl - hq[lay.H_GY]
    c = hq[lay.H_C]
    s = hq[lay.H_S]
    rx = c * dxw + s * dyw
    ry = c * dyw - s * dxw
    ryaw = yaw - hq[lay.H_GYAW]
    ryaw = ryaw - hq[lay.H_TWO_PI] * ti.floor((ryaw + hq[lay.H_PI]) / hq[lay.H_TWO_PI])
    d = ti.cast(0.0, ti.f64)
    if hq[lay.H_FAR] != 0.0:
        d = func_rs_lookup(hq, rs, hmap, rx, ry, ryaw, True)
    else:
        euclid = ti.sqrt(dxw * dxw + dyw * dyw)
        d = euclid
        if euclid < hq[lay.H_REACH]:
            d = func_rs_lookup(hq, rs, hmap, rx, ry, ryaw, False)
    h = ti.max(hq[lay.H_WL] * ti.max(d - hq[lay.H_SLACK], 0.0), func_holonomic(hq, hmap, hard, xl, yl, yaw))
    if hq[lay.H_TURN] > 0.0:
        r = func_fmod(yaw - hq[lay.H_GYAW] + hq[lay.H_PI], hq[lay.H_TWO_PI]) - hq[lay.H_PI]
        if r >= hq[lay.H_PI]:
            r -= hq[lay.H_TWO_PI]
        h = h + hq[lay.H_TURN] * ti.max(ti.abs(r) - hq[lay.H_YAWTOL], 0.0)
    if hq[lay.H_LAT] != 0.0:
        h = ti.max(h, func_lattice(hq, hv, hmap, xl, yl, yaw))
    return h


@ti.func
def func_slot(hq, cdir: ti.template(), io: ti.template(), xl, yl, yaw):
    """BinGrid.slots of one pose: the map bin's slot (a chunk numbered on first touch in
    a chunked table), or the goal zone's finer bin."""
    nx = ti.cast(hq[lay.H_NX], ti.i64)
    ny = ti.cast(hq[lay.H_NY], ti.i64)
    nyaw = ti.cast(hq[lay.H_NYAW], ti.i64)
    ix = ti.min(ti.max(ti.cast(xl * hq[lay.H_INVXY], ti.i64), 0), nx - 1)
    iy = ti.min(ti.max(ti.cast(yl * hq[lay.H_INVXY], ti.i64), 0), ny - 1)
    iyaw = func_imod(ti.cast((yaw + hq[lay.H_PI]) * hq[lay.H_YAWSC], ti.i64), nyaw)
    slot = ti.cast(0, ti.i64)
    if hq[lay.H_DENSE] != 0.0:
        slot = (iy * nx + ix) * nyaw + iyaw
    else:
        ncx = ti.cast(hq[lay.H_NCX], ti.i64)
        nyg = ti.cast(hq[lay.H_NYG], ti.i64)
        key = ((iy >> 2) * ncx + (ix >> 2)) * nyg + (iyaw >> 3)
        local = ((((iy & 3) << 2) | (ix & 3)) << 3) | (iyaw & 7)
        ch = ti.cast(cdir[key], ti.i64)
        if ch < 0:
            ch = io[lay.IO_NCHUNK]
            cdir[key] = ti.cast(ch, ti.i32)
            io[lay.IO_NCHUNK] = ch + 1
        slot = ti.cast(hq[lay.H_BASE], ti.i64) + (ch << CHUNK_SHIFT) + local
    zx0 = xl - hq[lay.H_ZGX]
    zy0 = yl - hq[lay.H_ZGY]
    if zx0 * zx0 + zy0 * zy0 <= hq[lay.H_ZR2]:
        znx = ti.cast(hq[lay.H_ZNX], ti.i64)
        zny = ti.cast(hq[lay.H_ZNY], ti.i64)
        znyaw = ti.cast(hq[lay.H_ZNYAW], ti.i64)
        zx = ti.min(ti.max(ti.cast(ti.floor(xl * hq[lay.H_ZINV]), ti.i64) - ti.cast(hq[lay.H_ZOX], ti.i64), 0), znx - 1)
        zy = ti.min(ti.max(ti.cast(ti.floor(yl * hq[lay.H_ZINV]), ti.i64) - ti.cast(hq[lay.H_ZOY], ti.i64), 0), zny - 1)
        zyaw = func_imod(ti.cast((yaw + hq[lay.H_PI]) * hq[lay.H_ZYAWSC], ti.i64), znyaw)
        slot = ti.cast(hq[lay.H_ZBASE], ti.i64) + (zy * znx + zx) * znyaw + zyaw
    return slot


@ti.kernel
def kernel_add_children(tab: ti.types.ndarray(ndim=1), out: ti.types.ndarray(ndim=3),
                        ids: ti.types.ndarray(ndim=1), nodes: ti.types.ndarray(ndim=2),
                        closed: ti.types.ndarray(ndim=1), opened: ti.types.ndarray(ndim=1),
                        best_g: ti.types.ndarray(ndim=1), best_node: ti.types.ndarray(ndim=1),
                        cdir: ti.types.ndarray(ndim=1), hq: ti.types.ndarray(ndim=1),
                        rs: ti.types.ndarray(ndim=1), hmap: ti.types.ndarray(ndim=1),
                        hard: ti.types.ndarray(ndim=2), work: ti.types.ndarray(ndim=2),
                        iwork: ti.types.ndarray(ndim=2), io: ti.types.ndarray(ndim=1)):
    """out (>= nb, P, PRIM_OUT) of the parents ``ids[:nb]`` -> new nodes from row
    ``io[lay.IO_N0]`` (``io[lay.IO_M]`` of them; their f in ``work[:, 1]``; the first of least h
    at ``io[lay.IO_HMIN]``, -1 for none, its h in ``work[0, 0]``).  ``work`` / ``iwork``: (nb * P, 2) scratch."""
    ti.loop_config(serialize=True)
    for _ in range(1):
        # the per-query parameters read once into a local vector: the kernel's stores to
        # other arrays would otherwise make every read of hq a load again
        hp = ti.Vector([hq[i] for i in ti.static(range(lay.H_W + N_COSTS))], dt=ti.f64)
        P = ti.cast(tab[K_NPRIM], ti.i64)
        po = ti.cast(tab[K_OFF_PRIM], ti.i64)
        nb = io[lay.IO_NB]
        gen = ti.cast(hp[lay.H_GEN], ti.i32)
        m = ti.cast(0, ti.i64)  # candidates: (g, pair index, slot), in pair order
        for q in range(ti.cast(nb * P, ti.i32)):
            b = q // P
            p = q - b * P
            reason = ti.cast(out[b, p, PO_REASON], ti.i64)
            if reason >= 0:
                io[lay.IO_REJ + reason] += 1
            gear = ti.cast(tab[po + 2 * p + 1], ti.f64)
            if reason == R_OK and (hp[lay.H_FWD] == 0.0 or gear > 0.0):
                g = nodes[ids[b], C_G] + func_step_cost(hp, out, b, p, gear)
                xl = ti.cast(out[b, p, PO_X], ti.f64)
                yl = ti.cast(out[b, p, PO_Y], ti.f64)
                yaw = ti.cast(out[b, p, PO_YAW], ti.f64)
                s = func_slot(hp, cdir, io, xl, yl, yaw)
                if closed[s] != gen and (opened[s] != gen or g < best_g[s] - hp[lay.H_TIE]):
                    # insert costliest first, after the candidates of equal g (stable)
                    k = m
                    while k > 0 and work[k - 1, 0] < g:
                        work[k, 0] = work[k - 1, 0]
                        iwork[k, 0] = iwork[k - 1, 0]
                        iwork[k, 1] = iwork[k - 1, 1]
                        k -= 1
                    work[k, 0] = g
                    iwork[k, 0] = q
                    iwork[k, 1] = s
                    m += 1
        n0 = io[lay.IO_N0]
        made = ti.cast(0, ti.i64)
        hmin = hp[lay.H_INF]
        imin = ti.cast(-1, ti.i64)
        for k in range(ti.cast(m, ti.i32)):
            q = iwork[k, 0]
            b = q // P
            p = q - b * P
            xl = ti.cast(out[b, p, PO_X], ti.f64)
            yl = ti.cast(out[b, p, PO_Y], ti.f64)
            yaw = ti.cast(out[b, p, PO_YAW], ti.f64)
            h = func_h(hp, hq, rs, hmap, hard, xl, yl, yaw)
            if h < hp[lay.H_INF] and h == h:  # finite (h >= 0)
                nid = n0 + made
                g = work[k, 0]
                s = iwork[k, 1]
                nodes[nid, C_X] = xl
                nodes[nid, C_Y] = yl
                nodes[nid, C_YAW] = yaw
                nodes[nid, C_GEAR] = ti.cast(tab[po + 2 * p + 1], ti.f64)
                nodes[nid, C_STEER] = hq[lay.H_PSTEER + p]
                nodes[nid, C_PITCH] = ti.cast(out[b, p, PO_PITCH], ti.f64)
                nodes[nid, C_ROLL] = ti.cast(out[b, p, PO_ROLL], ti.f64)
                nodes[nid, C_DIR] = 0.0
                nodes[nid, C_SKIP] = hp[lay.H_SKIP]
                nodes[nid, C_G] = g
                nodes[nid, C_PARENT] = ti.cast(ids[b], ti.f64)
                nodes[nid, C_PRIM] = ti.cast(p, ti.f64)
                nodes[nid, C_SLOT] = ti.cast(s, ti.f64)
                opened[s] = gen
                best_g[s] = g
                best_node[s] = nid
                work[made, 1] = g + hp[lay.H_EPS] * h
                if h < hmin:
                    hmin = h
                    imin = made
                made += 1
        io[lay.IO_M] = made
        io[lay.IO_HMIN] = imin
        if made > 0:
            work[0, 0] = hmin  # (the candidates' g are read)




@ti.kernel
def kernel_lazy_children(tab: ti.types.ndarray(ndim=1), out: ti.types.ndarray(ndim=3),
                         ids: ti.types.ndarray(ndim=1), nodes: ti.types.ndarray(ndim=2),
                         closed: ti.types.ndarray(ndim=1), opened: ti.types.ndarray(ndim=1),
                         best_g: ti.types.ndarray(ndim=1), best_node: ti.types.ndarray(ndim=1),
                         cdir: ti.types.ndarray(ndim=1), hq: ti.types.ndarray(ndim=1),
                         rs: ti.types.ndarray(ndim=1), hmap: ti.types.ndarray(ndim=1),
                         hard: ti.types.ndarray(ndim=2), work: ti.types.ndarray(ndim=2),
                         iwork: ti.types.ndarray(ndim=2), io: ti.types.ndarray(ndim=1),
                         rows: ti.types.ndarray(ndim=1), pk: ti.types.ndarray(ndim=2)):
    """The lazy search's launch (``LazyChildren.consume``, ``order`` and ``expand``, its
    reference): the popped proxies ``ids[:io[IO_K]]``, scored at ``out[rows[i], prim]``
    -> the nodes that take a bin (``iwork[:io[IO_NW], 0]``, in order of f), the goal
    node and the node to shoot from (``io[IO_GOAL]``, ``io[IO_SHOT]``), and, unless a
    goal was found, their proxies from row ``io[IO_N0]`` (``io[IO_M]``; f in
    ``work[:, 1]``, open-set slot in ``iwork[:, 1]``)."""
    ti.loop_config(serialize=True)
    for _ in range(1):
        hp = ti.Vector([hq[i] for i in ti.static(range(lay.H_W + N_COSTS))], dt=ti.f64)
        P = ti.cast(tab[K_NPRIM], ti.i64)
        po = ti.cast(tab[K_OFF_PRIM], ti.i64)
        k = io[lay.IO_K]
        gen = ti.cast(hp[lay.H_GEN], ti.i32)
        eps = hp[lay.H_EPS]
        # 1) the valid proxies, cheapest g first (stable: pop order on ties)
        m = ti.cast(0, ti.i64)
        for i in range(ti.cast(k, ti.i32)):
            nid = ids[i]
            r = rows[i]
            p = ti.cast(nodes[nid, C_PRIM], ti.i64)
            reason = ti.cast(out[r, p, PO_REASON], ti.i64)
            if reason >= 0:
                io[lay.IO_REJ + reason] += 1
            if reason == R_OK:
                gear = ti.cast(tab[po + 2 * p + 1], ti.f64)
                g = nodes[ti.cast(nodes[nid, C_PARENT], ti.i64), C_G] + func_step_cost(hp, out, r, p, gear)
                s = func_slot(hp, cdir, io, ti.cast(out[r, p, PO_X], ti.f64), ti.cast(out[r, p, PO_Y], ti.f64),
                              ti.cast(out[r, p, PO_YAW], ti.f64))
                q = m
                while q > 0 and work[q - 1, 0] > g:
                    work[q, 0] = work[q - 1, 0]
                    iwork[q, 0] = iwork[q - 1, 0]
                    iwork[q, 1] = iwork[q - 1, 1]
                    q -= 1
                work[q, 0] = g
                iwork[q, 0] = i
                iwork[q, 1] = s
                m += 1
        # 2) one that improves a bin not closed takes it (closed: it is expanded now);
        #    the new nodes kept in order of f (stable)
        nw = ti.cast(0, ti.i64)
        for j in range(ti.cast(m, ti.i32)):
            g = work[j, 0]
            i = iwork[j, 0]
            s = iwork[j, 1]
            if closed[s] != gen and (opened[s] != gen or g < best_g[s] - hp[lay.H_TIE]):
                nid = ids[i]
                r = rows[i]
                p = ti.cast(nodes[nid, C_PRIM], ti.i64)
                nodes[nid, C_X] = ti.cast(out[r, p, PO_X], ti.f64)
                nodes[nid, C_Y] = ti.cast(out[r, p, PO_Y], ti.f64)
                nodes[nid, C_YAW] = ti.cast(out[r, p, PO_YAW], ti.f64)
                nodes[nid, C_PITCH] = ti.cast(out[r, p, PO_PITCH], ti.f64)
                nodes[nid, C_ROLL] = ti.cast(out[r, p, PO_ROLL], ti.f64)
                nodes[nid, C_G] = g
                nodes[nid, C_SLOT] = ti.cast(s, ti.f64)
                opened[s] = gen
                best_g[s] = g
                best_node[s] = nid
                closed[s] = gen
                f = g + eps * nodes[nid, C_H]
                q = nw
                while q > 0 and work[q - 1, 1] > f:
                    work[q, 1] = work[q - 1, 1]
                    iwork[q, 0] = iwork[q - 1, 0]
                    q -= 1
                work[q, 1] = f
                iwork[q, 0] = nid
                nw += 1
        io[lay.IO_NW] = nw
        # 3) the goal test and the node to shoot from (the first in range), in order of f
        goal = ti.cast(-1, ti.i64)
        shot = ti.cast(-1, ti.i64)
        for j in range(ti.cast(nw, ti.i32)):
            nid = iwork[j, 0]
            dx = nodes[nid, C_X] - hq[lay.H_LGX]
            dy = nodes[nid, C_Y] - hq[lay.H_LGY]
            d2 = dx * dx + dy * dy
            dyaw = ti.abs(func_fmod(nodes[nid, C_YAW] - hq[lay.H_LGYAW] + hp[lay.H_PI], hp[lay.H_TWO_PI])
                          - hp[lay.H_PI])
            if goal < 0:
                if d2 <= hq[lay.H_LTOL2] and dyaw <= hq[lay.H_LTOLR]:
                    goal = nid
                elif shot < 0 and d2 <= hq[lay.H_LSHOT2]:
                    shot = nid
        io[lay.IO_GOAL] = goal
        io[lay.IO_SHOT] = shot
        # 4) their proxies, node by node and primitive by primitive
        n0 = io[lay.IO_N0]
        made = ti.cast(0, ti.i64)
        if goal < 0:
            for j in range(ti.cast(nw, ti.i32)):
                u = iwork[j, 0]
                px = nodes[u, C_X]
                py = nodes[u, C_Y]
                pyaw = nodes[u, C_YAW]
                pgear = nodes[u, C_GEAR]
                psteer = nodes[u, C_STEER]
                gu = nodes[u, C_G]
                c0 = ti.cos(pyaw)
                s0 = ti.sin(pyaw)
                for p in range(ti.cast(P, ti.i32)):
                    gear = ti.cast(tab[po + 2 * p + 1], ti.f64)
                    if hp[lay.H_FWD] == 0.0 or gear > 0.0:
                        st = pk[p, PK_STEP]
                        x = px + st * (c0 * pk[p, PK_SC] - s0 * pk[p, PK_SS])
                        y = py + st * (s0 * pk[p, PK_SC] + c0 * pk[p, PK_SS])
                        yaw = func_fmod(pyaw + pk[p, PK_TURN] + hp[lay.H_PI], hp[lay.H_TWO_PI]) - hp[lay.H_PI]
                        shift = 0.0
                        if pgear != 0.0 and gear != pgear:
                            shift = 1.0
                        g = gu + (pk[p, PK_BASE] + pk[p, PK_RP] * hp[lay.H_W + lay.T_TH]
                                  * ti.abs(hq[lay.H_PSTEER + p] - psteer) + hp[lay.H_W + T_G] * shift)
                        s = func_slot(hp, cdir, io, x, y, yaw)
                        # the bin is sure: clear of its edges, out of the goal zone
                        fx = x * hp[lay.H_INVXY]
                        fy = y * hp[lay.H_INVXY]
                        fa = (yaw + hp[lay.H_PI]) * hp[lay.H_YAWSC]
                        zx = x - hp[lay.H_ZGX]
                        zy = y - hp[lay.H_ZGY]
                        sure = (ti.abs(fx - func_rint_f(fx)) >= hq[lay.H_LMXY]
                                and ti.abs(fy - func_rint_f(fy)) >= hq[lay.H_LMXY]
                                and ti.abs(fa - func_rint_f(fa)) >= hq[lay.H_LMYAW]
                                and zx * zx + zy * zy > hq[lay.H_LZR2])
                        if not (sure and closed[s] == gen):
                            h = func_h(hp, hq, rs, hmap, hard, x, y, yaw)
                            if h < hp[lay.H_INF] and h == h:
                                nid = n0 + made
                                nodes[nid, C_X] = x
                                nodes[nid, C_Y] = y
                                nodes[nid, C_YAW] = yaw
                                nodes[nid, C_GEAR] = gear
                                nodes[nid, C_STEER] = hq[lay.H_PSTEER + p]
                                nodes[nid, C_PITCH] = nodes[u, C_PITCH]
                                nodes[nid, C_ROLL] = nodes[u, C_ROLL]
                                nodes[nid, C_DIR] = 0.0
                                nodes[nid, C_SKIP] = hp[lay.H_SKIP]
                                nodes[nid, C_G] = g
                                nodes[nid, C_PARENT] = ti.cast(u, ti.f64)
                                nodes[nid, C_PRIM] = ti.cast(p, ti.f64)
                                nodes[nid, C_SLOT] = ti.cast(s, ti.f64)
                                nodes[nid, C_H] = h
                                work[made, 1] = g + eps * h
                                iwork[made, 1] = ti.select(sure, -2 - s, -1)
                                made += 1
        io[lay.IO_M] = made
