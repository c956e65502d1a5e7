"""Soft walls: validity only, one thread per cell, stopping at the first valid heading.

A cell is a **soft wall** when a vehicle whose *centre* sits at the cell centre is
invalid for every one of ``n`` sampled headings, by the vehicle model's verdict (bounds,
collision, unknown terrain, lift-off, pitch, roll, clearance, hazard: the checks of
``physics.func_check_pose``).  The headings come in a table ``heads`` (n, 3) float32,
built on the host in float64 (``adp_ti.evaluation.taichi_evaluator.soft_wall_headings``): per heading the
rear-axle offset from the centre (-L/2 cos yaw, -L/2 sin yaw) and the yaw itself, so
that the pose a thread checks is the one the path evaluator would be given.

No cost terms and no per-point outputs are formed: the checks run in their
stop-at-the-first-failure form (``full`` False, with the conservative clearance fast
path) and a thread stops at the first valid heading, so open ground costs one pose.
Two heading-independent checks come first and decide a wall with no pose at all: a
blocked cell centre nearer than the collision rectangle's half width (inside the
rectangle at every heading) and a lethal hazard at the centre.

Two kernels, the same per-cell ``func``:

* :func:`kernel_soft_walls_cells` — a list of cells (N, 2) int32 (row, column);
* :func:`kernel_soft_walls_tile` — the rectangular tile whose top-left cell is
  (i0, j0) and whose size is the output's shape.

Both write one uint8 per cell (1 = soft wall, 0 = some heading is valid); cells off the
map are soft walls (no pose there is valid).

"""

import taichi as ti

from .layout import K_COLL_HW, K_H, K_RES, K_W, L_DIST, R_OK
from .physics import func_cell, func_check_pose, func_hazard_rate


@ti.func
def func_cell_poses(terr: ti.template(), prm: ti.template(), heads: ti.template(), i, j):
    """(cx, cy, n): the centre of cell (i, j) and how many headings of ``heads`` need a
    pose check there - none off the map or when a heading-free check already decides.
    Two checks do not depend on the heading, so they decide a wall without checking a
    single pose: a blocked cell centre nearer than the collision rectangle's half width
    lies inside the rectangle at every heading (|dx|, |dy| <= d < half width <= half
    length), and a centre inside a hazard's lethal radius is lethal at every heading."""
    H = ti.cast(prm[K_H], ti.i32)
    W = ti.cast(prm[K_W], ti.i32)
    res = prm[K_RES]
    cx = (ti.cast(j, ti.f32) + 0.5) * res
    cy = (ti.cast(i, ti.f32) + 0.5) * res
    n = 0
    if 0 <= i < H and 0 <= j < W:
        _rate, lethal = func_hazard_rate(prm, cx, cy)
        if func_cell(terr, prm, L_DIST, i, j) >= prm[K_COLL_HW] and lethal == 0:
            n = heads.shape[0]
    return cx, cy, n


@ti.func
def func_cell_soft_wall(terr: ti.template(), prm: ti.template(), heads: ti.template(), i, j):
    """1 when every heading of ``heads`` is invalid for a vehicle centred on cell (i, j)."""
    wall = 1
    cx, cy, n_heads = func_cell_poses(terr, prm, heads, i, j)
    for k in range(n_heads):
        r, _p, _r, _fl, _fr, _rl, _rr, _c, _d, _u, _o, _f = func_check_pose(
            terr, prm, cx + heads[k, 0], cy + heads[k, 1], heads[k, 2], False,
            ti.static(len(terr.shape) == 3))
        if r == R_OK:
            wall = 0
            break
    return wall


@ti.kernel
def kernel_soft_walls_cells(terr: ti.types.ndarray(), prm: ti.types.ndarray(ndim=1),
                            heads: ti.types.ndarray(ndim=2),
                            cells: ti.types.ndarray(dtype=ti.i32, ndim=2),
                            out: ti.types.ndarray(dtype=ti.u8, ndim=1)):
    """cells (N, 2) int32 (row, column) -> out (N,) uint8, 1 = soft wall."""
    for q in range(cells.shape[0]):
        out[q] = ti.cast(func_cell_soft_wall(terr, prm, heads, cells[q, 0], cells[q, 1]), ti.u8)


@ti.kernel
def kernel_soft_walls_tile(terr: ti.types.ndarray(), prm: ti.types.ndarray(ndim=1),
                           heads: ti.types.ndarray(ndim=2), i0: ti.i32, j0: ti.i32,
                           out: ti.types.ndarray(dtype=ti.u8, ndim=2)):
    """out (h, w) uint8 for the cells (i0 + a, j0 + b), 1 = soft wall."""
    for a, b in ti.ndrange(out.shape[0], out.shape[1]):
        out[a, b] = ti.cast(func_cell_soft_wall(terr, prm, heads, i0 + a, j0 + b), ti.u8)
