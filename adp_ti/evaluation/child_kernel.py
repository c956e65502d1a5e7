"""The fused child scoring of one query's search (``kernels/children.py``), driven from
:meth:`adp_ti.search.astar.HybridAStar.add_children`.

A launch's ~200 children used to pass through ~40 NumPy calls (their cost, closed-set
slots, the keep test, a sort, the heuristic, the node rows, the bins' scatter); with
them the search spent 412-463 us a launch outside the primitive kernel on the paper
scenes, as much as the kernel itself (245-283 us fused; docs/benchmarks.md).  Here one serial
float64 kernel does it; the NumPy code stays the reference (``HybridAStar.FUSED_CHILDREN
= False``) and the fallback wherever this does not apply.

It applies on the CPU backend when the evaluator's fast launch is active (its self-check
passed: the launch below drives Taichi the same way), to a :class:`Heuristic` (or the
lattice switch's max with it) and to a dense closed set or a chunked one with a
directory.  Elsewhere :meth:`ChildKernel.make` returns None and the NumPy code runs.  A
GPU would copy the node store and the closed set to the device at every launch, so the
GPU backend keeps the NumPy code as well.

The launch context is made once per query and its NumPy arguments re-set only when an
array was replaced (a grown node store or closed set, another output buffer); Taichi's
own call would set all sixteen at every launch (~4 us each).
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels import layout as lay

_COMPILED: dict = {}  # id(evaluator) -> (evaluator, t_kernel, compiled kernel data, program)
_READY = False  # the kernel has been materialised in this process


def materialised() -> bool:
    """Whether this process has made the child-scoring kernel (a further evaluator's
    compile is then a cache lookup)."""
    return _READY


def _compiled(evaluator, args, name="kernel_add_children"):
    """The kernel ``name`` compiled for these argument types, once per evaluator."""
    hit = _COMPILED.get((id(evaluator), name))
    if hit is not None and hit[0] is evaluator:
        return hit[1:]
    from taichi.lang import impl

    from ..kernels import children as kern

    primal = getattr(kern, name)._primal
    key = primal.ensure_compiled(*args)
    t_kernel = primal.compiled_kernels[key]
    prog = impl.get_runtime().prog
    ckd = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
    global _READY
    _READY = True
    if len(_COMPILED) > 16:
        _COMPILED.clear()
    _COMPILED[(id(evaluator), name)] = (evaluator, t_kernel, ckd, prog)
    return t_kernel, ckd, prog


def _base_heuristic(h):
    """(the plain Heuristic, its lattice or None) of ``h``, or (None, None)."""
    from ..heuristics.heuristic import Heuristic
    from ..heuristics.lattice import LatticeHeuristic

    if type(h) is Heuristic:
        return h, None
    if type(h) is LatticeHeuristic and type(h.base) is Heuristic:
        return h.base, h.lattice
    return None, None


class ChildKernel:
    """The fused child scoring of one search (see the module docstring)."""

    #: the kernel and its argument order
    KERNEL = "kernel_add_children"
    ARGS = ("tab", "out", "ids", "nodes", "closed", "opened", "best_g", "best_node", "cdir",
            "hq", "rs", "hmap", "hard", "work", "iwork", "io")

    @classmethod
    def make(cls, evaluator, search) -> "ChildKernel | None":
        """The fused scoring for ``search`` (a HybridAStar), or None where it does not
        apply (the NumPy code then runs)."""
        from ..search.closed_set import ChunkedBins, DenseBins

        if not getattr(evaluator, "_fast", None) or not getattr(evaluator, "_on_cpu", False):
            return None
        base, lattice = _base_heuristic(search.h)
        if base is None or not cls._heuristic_ok(base):
            return None
        bins = search.bins
        table_ok = type(bins) is DenseBins or (type(bins) is ChunkedBins and bins._dir is not None)
        if not table_ok or search.P > 64:
            return None
        return cls(evaluator, search, base, lattice)

    @staticmethod
    def _heuristic_ok(h) -> bool:
        from ..heuristics.rs_table import FAR_BINS

        rs = h.rs
        if h.far and rs.n_yaw != FAR_BINS:
            return False
        return h.full or hasattr(h, "sc")

    def __init__(self, evaluator, search, base, lattice):
        self.search = search
        bins, grid = search.bins, search.grid
        P = search.P
        cap = search._parents.shape[0] * P
        self.work = np.zeros((cap, 2), dtype=np.float64)
        self.iwork = np.zeros((cap, 2), dtype=np.int64)
        self.io = np.zeros(lay.IO_REJ + lay.N_REASONS, dtype=np.int64)
        self.ids = np.zeros(search._parents.shape[0], dtype=np.int64)
        hq = np.zeros(lay.H_PSTEER + P, dtype=np.float64)
        self.hq = hq
        hq[lay.H_PI], hq[lay.H_TWO_PI], hq[lay.H_INF] = math.pi, 2.0 * math.pi, math.inf
        hq[lay.H_TIE] = 1e-9
        hq[lay.H_EPS], hq[lay.H_GEN] = search.eps, bins.gen
        hq[lay.H_RP], hq[lay.H_FWD] = search.reverse_penalty, float(search.opt.forward_only)
        hq[lay.H_SKIP] = search.skip_mask
        hq[lay.H_W:lay.H_W + lay.N_COSTS] = search.w
        hq[lay.H_PSTEER:lay.H_PSTEER + P] = search.prim_steer
        # the bin grid
        hq[lay.H_INVXY], hq[lay.H_NX], hq[lay.H_NY] = grid.inv_xy, grid.nx, grid.ny
        hq[lay.H_NYAW], hq[lay.H_YAWSC] = grid.nyaw, grid.yaw_scale
        hq[lay.H_ZGX], hq[lay.H_ZGY], hq[lay.H_ZR2] = grid.goal[0], grid.goal[1], grid.zone_r2
        hq[lay.H_ZINV], hq[lay.H_ZOX], hq[lay.H_ZOY] = grid.z_inv, grid.z_ox, grid.z_oy
        hq[lay.H_ZNX], hq[lay.H_ZNY], hq[lay.H_ZNYAW] = grid.z_nx, grid.z_ny, grid.z_nyaw
        hq[lay.H_ZYAWSC], hq[lay.H_ZBASE] = grid.z_yaw_scale, grid.z_base
        from ..search.closed_set import ChunkedBins

        self._chunked = type(bins) is ChunkedBins  # else dense (make)
        hq[lay.H_DENSE] = float(not self._chunked)
        if self._chunked:
            hq[lay.H_BASE], hq[lay.H_NCX], hq[lay.H_NYG] = bins._base, bins.ncx, bins.nyg
        self.cdir = bins._dir if self._chunked else np.zeros(1, dtype=np.int32)
        self._set_heuristic(base, lattice)
        args = {"tab": evaluator._tab, "out": np.zeros((1, P, lay.PRIM_OUT), dtype=np.float32),
                "ids": self.ids, "nodes": search.nodes.data, "closed": bins.closed,
                "opened": bins.opened, "best_g": bins.best_g, "best_node": bins.best_node,
                "cdir": self.cdir, "hq": hq, "rs": self.rs, "hmap": self.hmap, "hard": self.hard,
                "work": self.work, "iwork": self.iwork, "io": self.io}
        args.update(self._extra_args(search))
        self.t_kernel, self.ckd, self.prog = _compiled(evaluator, [args[k] for k in self.ARGS], self.KERNEL)
        self.ctx = self.t_kernel.make_launch_context()
        self._tab_arr = evaluator._tab.arr  # set at every launch (__call__)
        self._bound = {"tab": evaluator._tab}
        for k in self.ARGS[1:]:
            self._bind(k, args[k])

    def _extra_args(self, search) -> dict:
        return {}

    def _set_heuristic(self, base, lattice) -> None:
        hq = self.hq
        rs = base.rs
        hq[lay.H_GX], hq[lay.H_GY], hq[lay.H_GYAW] = base.gx_l, base.gy_l, base.gyaw
        hq[lay.H_C], hq[lay.H_S] = base.c, base.s
        hq[lay.H_FAR], hq[lay.H_REACH] = float(base.far), base.reach
        hq[lay.H_WL], hq[lay.H_SLACK] = base.wl, base.slack
        hq[lay.H_TURN], hq[lay.H_YAWTOL] = base.turn_rate, base.yaw_tol
        hq[lay.H_HALF] = 0.5 * float(base.wheelbase)
        hq[lay.H_INVRES], hq[lay.H_HH], hq[lay.H_WW] = base.inv_res, base.H, base.W
        hq[lay.H_FULL] = float(base.full)
        hq[lay.H_I0], hq[lay.H_I1], hq[lay.H_J0], hq[lay.H_J1] = base.window
        if not base.full:
            hq[lay.H_LEAVE], hq[lay.H_GRAD], hq[lay.H_ELL] = base.leave_rate, base.goal_radius, base.ellipse
            hq[lay.H_SCX], hq[lay.H_SCY] = base.sc
            hq[lay.H_GCX], hq[lay.H_GCY] = base.gc
        cm = base.cost_map
        hq[lay.H_CC] = cm.graph.c
        hq[lay.H_HC], hq[lay.H_WC] = cm.coarse.shape
        # the Reeds-Shepp tables (float32, as stored) and the map's float64 blocks
        hq[lay.H_RSN], hq[lay.H_RSSIDE], hq[lay.H_RSNYAW] = rs.n, 2 * rs.n + 1, rs.n_yaw
        hq[lay.H_RSINV], hq[lay.H_RSYAWBIN] = 1.0 / rs.cell_m, rs.n_yaw / (2 * math.pi)
        hq[lay.H_RSSLACK], hq[lay.H_NSHELL] = rs.slack_m, rs.far_shells.size
        from ..heuristics.rs_table import FAR_BINS

        hq[lay.H_FARNB], hq[lay.H_FAROFF] = FAR_BINS, rs.table.size
        self.rs = _rs_flat(rs)
        blocks = [rs.far_shells.astype(np.float64), cm.coarse.ravel()]
        hq[lay.H_COFF] = rs.far_shells.size
        hq[lay.H_LAT] = float(lattice is not None)
        if lattice is not None:
            hq[lay.H_LOX], hq[lay.H_LOY] = lattice.origin
            hq[lay.H_LBX0], hq[lay.H_LBY0], hq[lay.H_LCELL] = lattice.bx0, lattice.by0, lattice.cell
            hq[lay.H_LNX], hq[lay.H_LNY] = lattice.nx, lattice.ny
            from ..heuristics.lattice import ANGLES

            hq[lay.H_LNDIR] = len(ANGLES)
            hq[lay.H_LANG:lay.H_LANG + len(ANGLES)] = ANGLES
            hq[lay.H_LOFF] = rs.far_shells.size + cm.coarse.size
            blocks.append(np.asarray(lattice.cost, dtype=np.float64).ravel())
        self.hmap = np.ascontiguousarray(np.concatenate(blocks), dtype=np.float64)
        self.hard = np.ascontiguousarray(cm.graph.fine_hard).view(np.uint8)

    def set_heuristic(self, h) -> bool:
        """Follow the search's switch of heuristic; False when the new one is not
        supported (the search then drops this object)."""
        base, lattice = _base_heuristic(h)
        if base is None or not self._heuristic_ok(base):
            return False
        self._set_heuristic(base, lattice)
        for k in ("rs", "hmap", "hard"):
            self._bind(k, getattr(self, k))
        return True

    def _bind(self, k, arr) -> None:
        if self._bound.get(k) is arr:
            return
        i = self.ARGS.index(k)
        self.ctx.set_arg_external_array_with_shape((i,), int(arr.ctypes.data), arr.nbytes, arr.shape, 0)
        self._bound[k] = arr

    def __call__(self, ids: np.ndarray, out: np.ndarray):
        """Score the children of parents ``ids`` (out: their (nb, P, PRIM_OUT) rows, C
        contiguous float32).  Returns (first new id, count, f (count,), index of the
        first of least h or -1, that h)."""
        s = self.search
        nb = ids.size
        self.ids[:nb] = ids
        self.io[lay.IO_NB] = nb
        n0, m = self._launch(out, nb * s.P)
        if m == 0:
            return n0, 0, self.work[:0, 1], -1, math.inf
        return n0, m, self.work[:m, 1], int(self.io[lay.IO_HMIN]), float(self.work[0, 0])

    def _launch(self, out: np.ndarray, room: int) -> tuple[int, int]:
        """One launch that may add ``room`` nodes (and chunks of bins): the node store and
        the closed set grown first and re-bound when replaced.  Returns (the first new
        id, the nodes made)."""
        s = self.search
        nodes, bins, io = s.nodes, s.bins, self.io
        n0 = nodes.n
        if n0 + room > nodes.data.shape[0]:
            nodes.reserve(room)
        if self._chunked:
            bins.reserve_chunks(room)
            io[lay.IO_NCHUNK] = bins.n_chunks
        io[lay.IO_N0] = n0
        self.hq[lay.H_EPS] = s.eps
        # the ndarray argument is consumed by a launch (Taichi 1.7): set it every time;
        # the external arrays stay bound until replaced
        ctx = self.ctx
        ctx.set_arg_ndarray((0,), self._tab_arr)
        ctx.set_arg_external_array_with_shape((1,), int(out.ctypes.data), out.nbytes, out.shape, 0)
        if nodes.data is not self._bound["nodes"]:
            self._bind("nodes", nodes.data)
        if bins.closed is not self._bound["closed"]:
            for k in ("closed", "opened", "best_g", "best_node"):
                self._bind(k, getattr(bins, k))
        self.prog.launch_kernel(self.ckd, ctx)
        m = int(io[lay.IO_M])
        if self._chunked:
            bins.n_chunks = int(io[lay.IO_NCHUNK])
        nodes.n = n0 + m
        return n0, m

    def take_rejections(self) -> np.ndarray:
        """The rejection counts by reason since the last call."""
        r = self.io[lay.IO_REJ:lay.IO_REJ + lay.N_REASONS].copy()
        self.io[lay.IO_REJ:] = 0
        return r


class LazyChildKernel(ChildKernel):
    """The lazy search's launch, fused (``kernel_lazy_children``; its reference is
    :class:`adp_ti.search.lazy.LazyChildren`'s ``consume`` then ``expand``)."""

    KERNEL = "kernel_lazy_children"
    ARGS = ChildKernel.ARGS + ("rows", "pk")

    def _extra_args(self, search) -> dict:
        from ..kernels import children as kern
        from ..search.lazy import BIN_MARGIN

        lz = search._lazy
        self.rows = np.zeros(search._parents.shape[0], dtype=np.int64)
        pk = np.zeros((search.P, 6), dtype=np.float64)
        ends = lz.end_poses
        pk[:, kern.PK_SC], pk[:, kern.PK_SS] = ends.sum_cos, ends.sum_sin
        pk[:, kern.PK_STEP], pk[:, kern.PK_TURN] = ends.step, ends.turn
        pk[:, kern.PK_BASE], pk[:, kern.PK_RP] = lz.base, lz.rp
        self.pk = pk
        hq, grid = self.hq, search.grid
        hq[lay.H_LGX], hq[lay.H_LGY], hq[lay.H_LGYAW] = search.goal
        hq[lay.H_LTOL2], hq[lay.H_LTOLR] = search.tol2, search.opt.goal_tolerance_rad
        hq[lay.H_LSHOT2] = search.shot_d2 if search.shot_fn is not None else -1.0
        hq[lay.H_LMXY], hq[lay.H_LMYAW] = BIN_MARGIN * grid.inv_xy, BIN_MARGIN * grid.yaw_scale
        hq[lay.H_LZR2] = grid.sure_zone_r2
        return {"rows": self.rows, "pk": pk}

    def launch(self, ids: np.ndarray, rows: np.ndarray, out: np.ndarray):
        """The popped proxies ``ids``, scored at ``out[rows, prim]`` -> (first new id,
        proxies made, the nodes that took a bin in order of f, the goal node or -1, the
        node to shoot from or -1); the proxies' f and open-set slots are
        ``self.work[:made, 1]`` and ``self.iwork[:made, 1]``."""
        k = ids.size
        self.ids[:k] = ids
        self.rows[:k] = rows
        self.io[lay.IO_K] = k
        n0, m = self._launch(out, k * (self.search.P + 1))  # the proxies; the chunks of the new nodes' bins too
        nw = int(self.io[lay.IO_NW])
        return n0, m, self.iwork[:nw, 0].copy(), int(self.io[lay.IO_GOAL]), int(self.io[lay.IO_SHOT])


_RS_FLAT: dict = {}


def _rs_flat(rs) -> np.ndarray:
    """The table and far table of a Reeds-Shepp table, one float32 array (kept per table)."""
    hit = _RS_FLAT.get(id(rs))
    if hit is not None and hit[0] is rs:
        return hit[1]
    flat = np.ascontiguousarray(np.concatenate([rs.table.ravel(), rs.far.ravel()]), dtype=np.float32)
    if len(_RS_FLAT) > 8:
        _RS_FLAT.clear()
    _RS_FLAT[id(rs)] = (rs, flat)
    return flat
