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

from .layout import (
    H_PI, H_TWO_PI, H_INF, H_EPS, H_GEN, H_RP, H_FWD, H_SKIP,
    H_GX, H_GY, H_GYAW, H_C, H_S, H_FAR, H_REACH, H_WL, H_SLACK, H_TURN, H_YAWTOL, H_HALF,
    H_INVRES, H_HH, H_WW, H_FULL, H_I0, H_I1, H_J0, H_J1, H_LEAVE, H_GRAD, H_ELL,
    H_SCX, H_SCY, H_GCX, H_GCY, H_CC, H_HC, H_WC, H_COFF,
    H_RSN, H_RSSIDE, H_RSINV, H_RSNYAW, H_RSYAWBIN, H_RSSLACK, H_NSHELL, H_FARNB, H_FAROFF,
    H_LAT, H_LOX, H_LOY, H_LBX0, H_LBY0, H_LCELL, H_LNX, H_LNY, H_LOFF, H_LNDIR,
    H_INVXY, H_NX, H_NY, H_NYAW, H_YAWSC, H_ZGX, H_ZGY, H_ZR2, H_ZINV, H_ZOX, H_ZOY,
    H_ZNX, H_ZNY, H_ZNYAW, H_ZYAWSC, H_ZBASE, H_DENSE, H_BASE, H_NCX, H_NYG,
    H_TIE, H_W, H_LANG, H_PSTEER, IO_N0, IO_M, IO_NCHUNK, IO_HMIN, IO_NB, IO_REJ,
    K_OFF_PRIM, K_NPRIM, N_COSTS, PO_X, PO_Y, PO_YAW, PO_REASON, PO_PITCH, PO_ROLL, PO_TERMS,
    R_OK, T_G,
)

# node store columns (adp_ti.search.astar.NodeStore.COLS)
C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_DIR, C_SKIP, C_G, C_PARENT, C_PRIM, C_SLOT = range(13)
CHUNK_SHIFT = 2 * 2 + 3  # chunks of 4 x 4 cells x 8 headings (search.closed_set)


@ti.func
def func_rint(x):
    """Round half to even (NumPy's rint) of a float64, as an int64."""
    r = ti.floor(x + 0.5)
    if r - x == 0.5 and ti.cast(r, ti.i64) % 2 != 0:
        r -= 1.0
    return ti.cast(r, ti.i64)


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
def func_rs_lookup(hq, rs: ti.template(), hmap: ti.template(), dx, dy, dyaw, far):
    """Heuristic._rs_lookup of one pose (the square table, its far field beyond it)."""
    n = ti.cast(hq[H_RSN], ti.i64)
    side = ti.cast(hq[H_RSSIDE], ti.i64)
    nyaw = ti.cast(hq[H_RSNYAW], ti.i64)
    ix = func_rint(dx * hq[H_RSINV]) + n
    iy = func_rint(dy * hq[H_RSINV]) + n
    iyaw = func_imod(func_rint((dyaw + hq[H_PI]) * hq[H_RSYAWBIN]), nyaw)
    euclid = ti.sqrt(dx * dx + dy * dy)
    out = euclid
    if 0 <= ix and ix < side and 0 <= iy and iy < side:
        t = ti.cast(rs[(ix * side + iy) * nyaw + iyaw], ti.f64) - hq[H_RSSLACK]
        out = ti.max(t, euclid)
    elif far:
        nb = ti.cast(hq[H_FARNB], ti.i64)
        ns = ti.cast(hq[H_NSHELL], ti.i64)
        k = ti.cast(0, ti.i64)
        for q in range(ti.cast(ns, ti.i32)):  # searchsorted(shells, d, "right") - 1, at least 0
            if hmap[q] <= euclid:
                k = q
        i = func_imod(func_rint((ti.atan2(dy, dx) + hq[H_PI]) * (ti.cast(nb, ti.f64) / hq[H_TWO_PI])), nb)
        fo = ti.cast(hq[H_FAROFF], ti.i64)
        ex = ti.cast(rs[fo + (k * nb + i) * nb + iyaw], ti.f64) - hq[H_RSSLACK]
        out = euclid + ti.max(ex, 0.0)
    return out


@ti.func
def func_holonomic(hq, hmap: ti.template(), hard: ti.template(), xl, yl, yaw):
    """Heuristic.holonomic of one pose (the cost map over vehicle centres)."""
    half = hq[H_HALF]
    cx = xl + half * ti.cos(yaw)
    cy = yl + half * ti.sin(yaw)
    inv = hq[H_INVRES]
    H = ti.cast(hq[H_HH], ti.i64)
    W = ti.cast(hq[H_WW], ti.i64)
    i = ti.min(ti.max(ti.cast(cy * inv, ti.i64), 0), H - 1)
    j = ti.min(ti.max(ti.cast(cx * inv, ti.i64), 0), W - 1)
    i0 = ti.cast(hq[H_I0], ti.i64)
    i1 = ti.cast(hq[H_I1], ti.i64)
    j0 = ti.cast(hq[H_J0], ti.i64)
    j1 = ti.cast(hq[H_J1], ti.i64)
    c = ti.cast(hq[H_CC], ti.i64)
    Hc = ti.cast(hq[H_HC], ti.i64)
    Wc = ti.cast(hq[H_WC], ti.i64)
    co = ti.cast(hq[H_COFF], ti.i64)
    out = hq[H_INF]
    if hq[H_FULL] != 0.0:
        if hard[i, j] == 0:
            out = hmap[co + ti.min(i // c, Hc - 1) * Wc + ti.min(j // c, Wc - 1)]
    else:
        lr = hq[H_LEAVE]
        tx = cx - hq[H_GCX]
        ty = cy - hq[H_GCY]
        out = lr * ti.max(ti.sqrt(tx * tx + ty * ty) - hq[H_GRAD], 0.0)
        if i0 <= i and i < i1 and j0 <= j and j < j1:
            fi = i - i0
            fj = j - j0
            if hard[fi, fj] != 0:
                out = hq[H_INF]
            else:
                v = hmap[co + ti.min(fi // c, Hc - 1) * Wc + ti.min(fj // c, Wc - 1)]
                sx = cx - hq[H_SCX]
                sy = cy - hq[H_SCY]
                cap = lr * ti.max(hq[H_ELL] - ti.sqrt(sx * sx + sy * sy), 0.0)
                out = ti.max(ti.min(v, cap), out)
                if v == hq[H_INF]:
                    out = hq[H_INF]
    return out


@ti.func
def func_lattice(hq, hv: ti.template(), hmap: ti.template(), xl, yl, yaw):
    """HeadingLattice.lookup of one pose (0 outside its box)."""
    half = hq[H_HALF]
    X = xl + hq[H_LOX] + half * ti.cos(yaw)
    Y = yl + hq[H_LOY] + half * ti.sin(yaw)
    fi = (X - hq[H_LBX0]) / hq[H_LCELL]
    fj = (Y - hq[H_LBY0]) / hq[H_LCELL]
    out = ti.cast(0.0, ti.f64)
    if fi >= 0.0 and fj >= 0.0 and fi < hq[H_LNX] and fj < hq[H_LNY]:
        nd = ti.cast(hq[H_LNDIR], ti.i64)
        best = hq[H_INF]
        d = ti.cast(0, ti.i64)
        for q in range(ti.cast(nd, ti.i32)):  # heading_index: the nearest lattice heading, the first on ties
            a = ti.abs(func_fmod(yaw - hv[H_LANG + q] + hq[H_PI], hq[H_TWO_PI]) - hq[H_PI])
            if a < best:
                best = a
                d = q
        ny = ti.cast(hq[H_LNY], ti.i64)
        out = hmap[ti.cast(hq[H_LOFF], ti.i64) + (ti.cast(fi, ti.i64) * ny + ti.cast(fj, ti.i64)) * nd + d]
    return out


@ti.func
def func_h(hq, hv: ti.template(), rs: ti.template(), hmap: ti.template(), hard: ti.template(), xl, yl, yaw):
    """Heuristic.__call__ (and LatticeHeuristic's max with the lattice) of one pose."""
    dxw = xl - hq[H_GX]
    dyw = yl - hq[H_GY]
    c = hq[H_C]
    s = hq[H_S]
    rx = c * dxw + s * dyw
    ry = c * dyw - s * dxw
    ryaw = yaw - hq[H_GYAW]
    ryaw = ryaw - hq[H_TWO_PI] * ti.floor((ryaw + hq[H_PI]) / hq[H_TWO_PI])
    d = ti.cast(0.0, ti.f64)
    if hq[H_FAR] != 0.0:
        d = func_rs_lookup(hq, rs, hmap, rx, ry, ryaw, True)
    else:
        euclid = ti.sqrt(dxw * dxw + dyw * dyw)
        d = euclid
        if euclid < hq[H_REACH]:
            d = func_rs_lookup(hq, rs, hmap, rx, ry, ryaw, False)
    h = ti.max(hq[H_WL] * ti.max(d - hq[H_SLACK], 0.0), func_holonomic(hq, hmap, hard, xl, yl, yaw))
    if hq[H_TURN] > 0.0:
        r = func_fmod(yaw - hq[H_GYAW] + hq[H_PI], hq[H_TWO_PI]) - hq[H_PI]
        if r >= hq[H_PI]:
            r -= hq[H_TWO_PI]
        h = h + hq[H_TURN] * ti.max(ti.abs(r) - hq[H_YAWTOL], 0.0)
    if hq[H_LAT] != 0.0:
        h = ti.max(h, func_lattice(hq, hv, hmap, xl, yl, yaw))
    return h


@ti.func
def func_slot(hq, cdir: ti.template(), io: ti.template(), xl, yl, yaw):
    """BinGrid.slots of one pose: the map bin's slot (a chunk numbered on first touch in
    a chunked table), or the goal zone's finer bin."""
    nx = ti.cast(hq[H_NX], ti.i64)
    ny = ti.cast(hq[H_NY], ti.i64)
    nyaw = ti.cast(hq[H_NYAW], ti.i64)
    ix = ti.min(ti.max(ti.cast(xl * hq[H_INVXY], ti.i64), 0), nx - 1)
    iy = ti.min(ti.max(ti.cast(yl * hq[H_INVXY], ti.i64), 0), ny - 1)
    iyaw = func_imod(ti.cast((yaw + hq[H_PI]) * hq[H_YAWSC], ti.i64), nyaw)
    slot = ti.cast(0, ti.i64)
    if hq[H_DENSE] != 0.0:
        slot = (iy * nx + ix) * nyaw + iyaw
    else:
        ncx = ti.cast(hq[H_NCX], ti.i64)
        nyg = ti.cast(hq[H_NYG], ti.i64)
        key = ((iy >> 2) * ncx + (ix >> 2)) * nyg + (iyaw >> 3)
        local = ((((iy & 3) << 2) | (ix & 3)) << 3) | (iyaw & 7)
        ch = ti.cast(cdir[key], ti.i64)
        if ch < 0:
            ch = io[IO_NCHUNK]
            cdir[key] = ti.cast(ch, ti.i32)
            io[IO_NCHUNK] = ch + 1
        slot = ti.cast(hq[H_BASE], ti.i64) + (ch << CHUNK_SHIFT) + local
    zx0 = xl - hq[H_ZGX]
    zy0 = yl - hq[H_ZGY]
    if zx0 * zx0 + zy0 * zy0 <= hq[H_ZR2]:
        znx = ti.cast(hq[H_ZNX], ti.i64)
        zny = ti.cast(hq[H_ZNY], ti.i64)
        znyaw = ti.cast(hq[H_ZNYAW], ti.i64)
        zx = ti.min(ti.max(ti.cast(ti.floor(xl * hq[H_ZINV]), ti.i64) - ti.cast(hq[H_ZOX], ti.i64), 0), znx - 1)
        zy = ti.min(ti.max(ti.cast(ti.floor(yl * hq[H_ZINV]), ti.i64) - ti.cast(hq[H_ZOY], ti.i64), 0), zny - 1)
        zyaw = func_imod(ti.cast((yaw + hq[H_PI]) * hq[H_ZYAWSC], ti.i64), znyaw)
        slot = ti.cast(hq[H_ZBASE], ti.i64) + (zy * znx + zx) * znyaw + zyaw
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
    ``io[IO_N0]`` (``io[IO_M]`` of them; their f in ``work[:, 1]``; the first of least h
    at ``io[IO_HMIN]``, -1 for none, its h in ``work[0, 0]``).  ``work`` / ``iwork``: (nb * P, 2) scratch."""
    ti.loop_config(serialize=True)
    for _ in range(1):
        # the per-query parameters read once into a local vector: the kernel's stores to
        # other arrays would otherwise make every read of hq a load again
        hp = ti.Vector([hq[i] for i in ti.static(range(H_W + N_COSTS))], dt=ti.f64)
        P = ti.cast(tab[K_NPRIM], ti.i64)
        po = ti.cast(tab[K_OFF_PRIM], ti.i64)
        nb = io[IO_NB]
        gen = ti.cast(hp[H_GEN], ti.i32)
        rp = hp[H_RP]
        m = ti.cast(0, ti.i64)  # candidates: (g, pair index, slot), in pair order
        for q in range(ti.cast(nb * P, ti.i32)):
            b = q // P
            p = q - b * P
            reason = ti.cast(out[b, p, PO_REASON], ti.i64)
            if reason >= 0:
                io[IO_REJ + reason] += 1
            gear = ti.cast(tab[po + 2 * p + 1], ti.f64)
            if reason == R_OK and (hp[H_FWD] == 0.0 or gear > 0.0):
                cst = ti.cast(0.0, ti.f64)
                for k in ti.static(range(N_COSTS)):
                    cst += ti.cast(out[b, p, PO_TERMS + k], ti.f64) * hp[H_W + k]
                if gear < 0.0 and rp != 1.0:
                    shift = ti.cast(out[b, p, PO_TERMS + T_G], ti.f64) * hp[H_W + T_G]
                    cst = shift + (cst - shift) * rp
                g = nodes[ids[b], C_G] + cst
                xl = ti.cast(out[b, p, PO_X], ti.f64)
                yl = ti.cast(out[b, p, PO_Y], ti.f64)
                yaw = ti.cast(out[b, p, PO_YAW], ti.f64)
                s = func_slot(hp, cdir, io, xl, yl, yaw)
                if closed[s] != gen and (opened[s] != gen or g < best_g[s] - hp[H_TIE]):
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
        n0 = io[IO_N0]
        made = ti.cast(0, ti.i64)
        hmin = hp[H_INF]
        imin = ti.cast(-1, ti.i64)
        for k in range(ti.cast(m, ti.i32)):
            q = iwork[k, 0]
            b = q // P
            p = q - b * P
            xl = ti.cast(out[b, p, PO_X], ti.f64)
            yl = ti.cast(out[b, p, PO_Y], ti.f64)
            yaw = ti.cast(out[b, p, PO_YAW], ti.f64)
            h = func_h(hp, hq, rs, hmap, hard, xl, yl, yaw)
            if h < hp[H_INF] and h == h:  # finite (h >= 0)
                nid = n0 + made
                g = work[k, 0]
                s = iwork[k, 1]
                nodes[nid, C_X] = xl
                nodes[nid, C_Y] = yl
                nodes[nid, C_YAW] = yaw
                nodes[nid, C_GEAR] = ti.cast(tab[po + 2 * p + 1], ti.f64)
                nodes[nid, C_STEER] = hq[H_PSTEER + p]
                nodes[nid, C_PITCH] = ti.cast(out[b, p, PO_PITCH], ti.f64)
                nodes[nid, C_ROLL] = ti.cast(out[b, p, PO_ROLL], ti.f64)
                nodes[nid, C_DIR] = 0.0
                nodes[nid, C_SKIP] = hp[H_SKIP]
                nodes[nid, C_G] = g
                nodes[nid, C_PARENT] = ti.cast(ids[b], ti.f64)
                nodes[nid, C_PRIM] = ti.cast(p, ti.f64)
                nodes[nid, C_SLOT] = ti.cast(s, ti.f64)
                opened[s] = gen
                best_g[s] = g
                best_node[s] = nid
                work[made, 1] = g + hp[H_EPS] * h
                if h < hmin:
                    hmin = h
                    imin = made
                made += 1
        io[IO_M] = made
        io[IO_HMIN] = imin
        if made > 0:
            work[0, 0] = hmin  # (the candidates' g are read)
