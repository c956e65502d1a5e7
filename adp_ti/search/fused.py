"""The fused child scoring of one query's search: one serial float64 kernel per launch
(``kernels/children.py``) does what the expander's NumPy code does (the step's cost,
closed-set slots, the keep test, the heuristic, the node rows, the bins' scatter).

:class:`FusedEager` is :class:`~adp_ti.search.expander.EagerExpander`'s variant,
:class:`FusedLazy` :class:`~adp_ti.search.lazy.LazyExpander`'s; each expander makes its
own with :func:`fused_for` once per query, and its NumPy code is the reference the tests
compare them with.  The fused scoring applies where the evaluator offers it
(:meth:`~adp_ti.evaluation.base.EvaluatorBase.fused_children_refusal`: the Taichi
evaluator on the CPU backend), the heuristic hands over its parameters
(``kernel_params()``), the closed set is dense or chunked with a directory and the table
has at most 64 primitives; elsewhere :func:`fused_for` says why, and the search's stats
report it (``children``, ``children_note``).  A GPU would copy the node store and the
closed set to the device at every launch, so the GPU backend keeps the NumPy code.

The launch context is made once per query (:class:`~adp_ti.evaluation.taichi_evaluator.
KernelLaunch`); its arrays are re-bound only when one was replaced (a grown node store
or closed set).  This module never imports Taichi.
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels import layout as lay
from .closed_set import ChunkedBins, DenseBins

#: the most primitives the kernel's scratch layout takes
MAX_PRIMITIVES = 64


def heuristic_params(h):
    """``h.kernel_params()``, or (None, why) where ``h`` hands the kernel none."""
    get = getattr(h, "kernel_params", None)
    if get is None:
        return None, f"the heuristic ({type(h).__name__}) has no kernel_params()"
    try:
        return get(), ""
    except NotImplementedError as exc:
        return None, f"the heuristic ({type(h).__name__}) cannot be fused: {exc}"


def fused_for(kind, search, expander):
    """(the fused scoring of class ``kind`` for ``search``, "") or (None, why not)."""
    ev = search.problem.evaluator
    refusal = getattr(ev, "fused_children_refusal", None)
    why = refusal() if refusal is not None else f"{type(ev).__name__} has no fused child kernel"
    if why:
        return None, why
    bins = search.bins
    if not (type(bins) is DenseBins or (type(bins) is ChunkedBins and bins.directory is not None)):
        return None, "a chunked closed set without a directory (a very large map)"
    if search.P > MAX_PRIMITIVES:
        return None, f"more than {MAX_PRIMITIVES} primitives"
    params, why = heuristic_params(search.h)
    if params is None:
        return None, why
    return kind(search, expander, params), ""


class FusedChildren:
    """The launch shared by both variants: the parameter vector (the search's, the bin
    grid's, the heuristic's slots), the scratch arrays and the launch context."""

    KERNEL = ""

    def __init__(self, search, expander, params):
        self.search = search
        bins, grid = search.bins, search.grid
        P = search.P
        rows = search.launch_capacity
        self.work = np.zeros((rows * P, 2), dtype=np.float64)
        self.iwork = np.zeros((rows * P, 2), dtype=np.int64)
        self.io = np.zeros(lay.IO_REJ + lay.N_REASONS, dtype=np.int64)
        self.ids = np.zeros(rows, dtype=np.int64)
        hq = self.hq = np.zeros(lay.H_PSTEER + P, dtype=np.float64)
        hq[lay.H_PI], hq[lay.H_TWO_PI], hq[lay.H_INF] = math.pi, 2.0 * math.pi, math.inf
        hq[lay.H_TIE] = 1e-9
        hq[lay.H_EPS], hq[lay.H_GEN] = search.eps, bins.gen
        hq[lay.H_RP], hq[lay.H_FWD] = search.reverse_penalty, float(search.opt.forward_only)
        hq[lay.H_SKIP] = search.skip_mask
        hq[lay.H_W:lay.H_W + lay.N_COSTS] = search.w
        hq[lay.H_PSTEER:lay.H_PSTEER + P] = search.prim_steer
        hq[lay.H_INVXY], hq[lay.H_NX], hq[lay.H_NY] = grid.inv_xy, grid.nx, grid.ny
        hq[lay.H_NYAW], hq[lay.H_YAWSC] = grid.nyaw, grid.yaw_scale
        hq[lay.H_ZGX], hq[lay.H_ZGY], hq[lay.H_ZR2] = grid.goal[0], grid.goal[1], grid.zone_r2
        hq[lay.H_ZINV], hq[lay.H_ZOX], hq[lay.H_ZOY] = grid.z_inv, grid.z_ox, grid.z_oy
        hq[lay.H_ZNX], hq[lay.H_ZNY], hq[lay.H_ZNYAW] = grid.z_nx, grid.z_ny, grid.z_nyaw
        hq[lay.H_ZYAWSC], hq[lay.H_ZBASE] = grid.z_yaw_scale, grid.z_base
        self._chunked = type(bins) is ChunkedBins
        hq[lay.H_DENSE] = float(not self._chunked)
        if self._chunked:
            hq[lay.H_BASE], hq[lay.H_NCX], hq[lay.H_NYG] = bins.base, bins.ncx, bins.nyg
        cdir = bins.directory if self._chunked else np.zeros(1, dtype=np.int32)
        self._take(params)
        arrays = {"out": np.zeros((1, P, lay.PRIM_OUT), dtype=np.float32), "ids": self.ids,
                  "nodes": search.nodes.data, "closed": bins.closed, "opened": bins.opened,
                  "best_g": bins.best_g, "best_node": bins.best_node, "cdir": cdir, "hq": hq,
                  "rs": self.rs, "hmap": self.hmap, "hard": self.hard, "work": self.work,
                  "iwork": self.iwork, "io": self.io}
        arrays.update(self._extra_args(expander))
        self.k = search.problem.evaluator.kernel_launch(self.KERNEL, arrays)

    def _extra_args(self, expander) -> dict:
        return {}

    def _take(self, params) -> None:
        for i, v in params.slots.items():
            self.hq[i] = v
        self.rs, self.hmap, self.hard = params.rs, params.hmap, params.hard

    def set_heuristic(self, h) -> str:
        """Follow the search's switch of heuristic: "" when taken, else why not (the
        expander then scores with its NumPy code)."""
        params, why = heuristic_params(h)
        if params is None:
            return why
        self._take(params)
        for k in ("rs", "hmap", "hard"):
            self.k.bind(k, getattr(self, k))
        return ""

    def _launch(self, out: np.ndarray, room: int) -> tuple[int, int]:
        """One launch that may add ``room`` nodes (and chunks of bins): the node store and
        the closed set grown first and re-bound when replaced.  Returns (the first new
        id, the nodes made)."""
        s = self.search
        nodes, bins, io, k = s.nodes, s.bins, self.io, self.k
        if not (out.flags.c_contiguous and out.dtype == np.float32):
            out = np.ascontiguousarray(out, dtype=np.float32)
        n0 = nodes.n
        if n0 + room > nodes.data.shape[0]:
            nodes.reserve(room)
        if self._chunked:
            bins.reserve_chunks(room)
            io[lay.IO_NCHUNK] = bins.n_chunks
        io[lay.IO_N0] = n0
        self.hq[lay.H_EPS] = s.eps
        k.bind("nodes", nodes.data)
        if bins.closed is not k.bound("closed"):
            for name in ("closed", "opened", "best_g", "best_node"):
                k.bind(name, getattr(bins, name))
        k.launch(out)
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


class FusedEager(FusedChildren):
    """The eager search's launch (``kernel_add_children``)."""

    KERNEL = "kernel_add_children"

    def __call__(self, ids: np.ndarray, out: np.ndarray):
        """Score the children of parents ``ids`` (out: their (nb, P, PRIM_OUT) rows).
        Returns (first new id, count, f (count,), index of the first of least h or -1,
        that h)."""
        nb = ids.size
        self.ids[:nb] = ids
        self.io[lay.IO_NB] = nb
        n0, m = self._launch(out, nb * self.search.P)
        if m == 0:
            return n0, 0, self.work[:0, 1], -1, math.inf
        return n0, m, self.work[:m, 1], int(self.io[lay.IO_HMIN]), float(self.work[0, 0])


class FusedLazy(FusedChildren):
    """The lazy search's launch (``kernel_lazy_children``: the NumPy steps of
    :meth:`~adp_ti.search.lazy.LazyExpander.add`, ``consume`` then ``expand``)."""

    KERNEL = "kernel_lazy_children"

    def _extra_args(self, lz) -> dict:
        from .lazy import BIN_MARGIN

        search = self.search
        self.rows = np.zeros(search.launch_capacity, dtype=np.int64)
        pk = np.zeros((search.P, 6), dtype=np.float64)
        ends = lz.end_poses
        pk[:, lay.PK_SC], pk[:, lay.PK_SS] = ends.sum_cos, ends.sum_sin
        pk[:, lay.PK_STEP], pk[:, lay.PK_TURN] = ends.step, ends.turn
        pk[:, lay.PK_BASE], pk[:, lay.PK_RP] = lz.base, lz.rp
        self.pk = pk
        hq, grid = self.hq, search.grid
        hq[lay.H_LGX], hq[lay.H_LGY], hq[lay.H_LGYAW] = search.goal
        hq[lay.H_LTOL2], hq[lay.H_LTOLR] = search.tol2, search.opt.goal_tolerance_rad
        hq[lay.H_LSHOT2] = search.shot_d2 if search.shot_fn is not None else -1.0
        hq[lay.H_LMXY], hq[lay.H_LMYAW] = BIN_MARGIN * grid.inv_xy, BIN_MARGIN * grid.yaw_scale
        hq[lay.H_LZR2] = grid.sure_zone_r2
        return {"rows": self.rows, "pk": pk}

    def __call__(self, ids: np.ndarray, rows: np.ndarray, out: np.ndarray):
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
