"""Per-map preparation kernels (run once when an evaluator uploads a terrain, or per tile of
a paged one).

:func:`kernel_rise_bound` — the clearance fast path's rise bound R (see
``adp_ti.evaluation.taichi_evaluator.clearance_bound_layers``, whose NumPy float64 loop is its reference):
for every cell k, the largest (z_n - F_k(p_n)) over the cell centres n within a disc,
F_k the plane through cell k with the slopes (g_x, g_y), plus the slope times one cell.
One thread per cell; rows and columns beyond the map edge repeat the edge (clamped
indices).  Heights come relative to a reference level, so float32 keeps them exact to
well under a millimetre.
"""

import taichi as ti


@ti.kernel
def kernel_rise_bound(z: ti.types.ndarray(ndim=2), gx: ti.types.ndarray(ndim=2),
                      gy: ti.types.ndarray(ndim=2), offs: ti.types.ndarray(dtype=ti.i32, ndim=2),
                      res: ti.f32, margin: ti.f32, out: ti.types.ndarray(ndim=2)):
    H, W = z.shape[0], z.shape[1]
    n = offs.shape[0]
    for i, j in out:
        zk = z[i, j]
        a = gx[i, j]
        b = gy[i, j]
        m = -1.0e30
        for k in range(n):
            di = offs[k, 0]
            dj = offs[k, 1]
            ii = ti.min(ti.max(i + di, 0), H - 1)
            jj = ti.min(ti.max(j + dj, 0), W - 1)
            v = z[ii, jj] - zk - a * (ti.cast(dj, ti.f32) * res) - b * (ti.cast(di, ti.f32) * res)
            m = ti.max(m, v)
        out[i, j] = m + (ti.abs(a) + ti.abs(b)) * res + margin


@ti.kernel
def kernel_put_slot(atlas: ti.types.ndarray(ndim=4), slot: ti.i32, block: ti.types.ndarray(ndim=3)):
    """Write one tile's (N_LAYERS, T + 1, T + 1) block into slot ``slot`` of a paged
    terrain (adp_ti.evaluation.atlas)."""
    for k, i, j in block:
        atlas[slot, k, i, j] = block[k, i, j]


@ti.kernel
def kernel_copy_slots(src: ti.types.ndarray(ndim=4), dst: ti.types.ndarray(ndim=4), n: ti.i32):
    """Copy the first ``n`` slots of an atlas into a larger one (the atlas grew)."""
    for s, k, i, j in ti.ndrange(n, src.shape[1], src.shape[2], src.shape[3]):
        dst[s, k, i, j] = src[s, k, i, j]
