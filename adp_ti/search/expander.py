"""Child expansion, the one interface between the search loop and how children are
made: :class:`EagerExpander` (every child of an expanded node scored) and
:class:`~adp_ti.search.lazy.LazyExpander` (a child scored when popped).  Each holds its
NumPy code (the reference) and its fused kernel (:mod:`adp_ti.search.fused`) together,
and :func:`make_expander` chooses one once per query; the search's stats say which
(``children``: ``"fused"`` or ``"numpy"``, ``children_note``: why not fused).

The loop (:class:`~adp_ti.search.astar.HybridAStar`) calls, per step: :meth:`Expander.pop`
(the best open entries), :meth:`Expander.popped` (what a pop does before the launch:
the eager search's goal test and shot), :meth:`Expander.parents` (the launch's parent
rows) and, with the launch's scores, :meth:`Expander.add` (the children into the open
set).
"""

from __future__ import annotations

import time

import numpy as np

from ..kernels import layout as lay
from ..model.costs import N_COSTS, step_costs
from .fused import FusedEager, fused_for
from .nodes import C_DIR, C_G, C_GEAR, C_PARENT, C_PITCH, C_PRIM, C_ROLL, C_SKIP, C_SLOT, C_STEER, C_X, C_YAW


class Expander:
    """How one search makes children (see the module docstring)."""

    #: "eager" or "lazy"
    name = ""
    #: the fused variant's class (:mod:`adp_ti.search.fused`)
    FUSED = None

    def __init__(self, search, fused: bool = True):
        self.s = search
        self.fused, why = (None, "asked for the NumPy code") if not fused else self._make_fused()
        search.stats.children = "fused" if self.fused is not None else "numpy"
        search.stats.children_note = why

    def _make_fused(self):
        return fused_for(self.FUSED, self.s, self)

    def seed(self, sid: int, h0: float) -> None:
        """Enter the start node (id ``sid``, heuristic ``h0``)."""
        raise NotImplementedError

    def pop(self, k: int):
        """(the up to ``k`` best live open entries' node ids, whether the best analytic
        shot's goal entry came out)."""
        raise NotImplementedError

    def popped(self, ids: np.ndarray) -> bool:
        """After a pop of ``ids``: True when the search ended."""
        return False

    def parents(self, ids: np.ndarray, buf: np.ndarray) -> int:
        """Write the launch's parent rows for ``ids`` into ``buf``; returns the rows."""
        raise NotImplementedError

    def add(self, ids: np.ndarray, out: np.ndarray) -> None:
        """The launch's scores ``out`` of the parents of ``ids``: their children into the
        node store and the open set."""
        raise NotImplementedError

    def set_heuristic(self, h) -> None:
        """Follow the search's switch of heuristic (the fused variant takes the new
        one's parameters; where it cannot, the NumPy code scores from here and the stats
        say why)."""
        if self.fused is None:
            return
        why = self.fused.set_heuristic(h)
        if why:
            self.take_rejections()
            self.fused = None
            self.s.stats.children = "numpy"
            self.s.stats.children_note = f"after the heuristic's switch: {why}"

    def take_rejections(self) -> None:
        """Move the fused kernel's rejection counts into the search's tally."""
        if self.fused is not None:
            self.s.rejected += self.fused.take_rejections()

    def _fused_call(self, *args):
        st = self.s.stats
        tk = time.perf_counter()
        r = self.fused(*args)
        st.time_children_s += time.perf_counter() - tk
        st.fused_launches += 1
        return r

    def evaluated(self) -> np.ndarray:
        """Ids of the nodes whose poses are the kernel's (every node of the eager
        search)."""
        return np.arange(self.s.nodes.n)


class EagerExpander(Expander):
    """Every primitive of every expanded node is evaluated; a child that improves a bin
    not closed is pushed.  The goal test and the shot come at the pop."""

    name = "eager"
    FUSED = FusedEager

    def seed(self, sid, h0):
        s = self.s
        s.heap.push(s.eps * h0, sid, int(s.nodes.data[sid, C_SLOT]))

    def pop(self, k):
        s, bins = self.s, self.s.bins
        return s.heap.pop_live(k, bins.closed, bins.best_node, bins.gen, s.opt.launch_f_band)

    def popped(self, ids):
        self.s.stats.expansions += ids.size
        return self.s.arrive(ids)

    def parents(self, ids, buf):
        buf[:ids.size] = self.s.nodes.data[ids, 0:lay.PARENT_IN]
        return ids.size

    def add(self, ids, out):
        s = self.s
        st = s.stats
        nb = ids.size
        st.primitive_evaluations += nb * s.P
        if self.fused is not None:
            n0, m, f, imin, hmin = self._fused_call(ids, out)
            if m:
                st.nodes_created += m
                if hmin < s.best_h:
                    s.best_h, s.best_id = hmin, n0 + imin
                s.heap.push_run(f, n0, s.nodes.data[n0:n0 + m, C_SLOT].astype(np.int64))
            return
        self._add_numpy(ids, out)

    def _add_numpy(self, ids, out):
        """:meth:`add` in NumPy (the fused kernel's reference)."""
        s = self.s
        st, bins, P = s.stats, s.bins, s.P
        nb = ids.size
        o = out.reshape(nb * P, lay.PRIM_OUT)
        reason = o[:, lay.PO_REASON].astype(np.int64)
        if s.skip_mask:  # masked pairs (R_SKIPPED < 0) have no reason to count
            s.rejected += np.bincount(reason[reason >= 0], minlength=lay.N_REASONS)
        else:
            s.rejected += np.bincount(reason, minlength=lay.N_REASONS)
        valid = reason == lay.R_OK
        if s.opt.forward_only:
            valid &= np.tile(s.prim_forward, nb)
        vi = np.flatnonzero(valid)
        if vi.size == 0:
            return
        D = s.nodes.data
        flat = o[vi].astype(np.float64)
        k = vi // P
        prim = vi - k * P
        par = ids[k]
        # the step's cost, reverse primitives' times the reverse penalty
        g = D[par, C_G] + step_costs(flat[:, lay.PO_TERMS:lay.PO_TERMS + N_COSTS], s.w,
                                     s.prim_gear[prim], s.reverse_penalty)
        cb = s.slots(flat[:, 0], flat[:, 1], flat[:, 2])
        # keep children that improve an open (not closed) bin
        gen = bins.gen
        keep = bins.closed[cb] != gen
        keep &= (bins.opened[cb] != gen) | (g < bins.best_g[cb] - 1e-9)
        sel = np.flatnonzero(keep)
        if sel.size == 0:
            return
        # costliest first: when children of this batch share a bin, the scatter below
        # leaves the cheapest as the bin's best and the others go stale
        sel = sel[np.argsort(-g[sel], kind="stable")]
        flat, par, prim, g, cb = flat[sel], par[sel], prim[sel], g[sel], cb[sel]
        h = s.h(flat[:, 0], flat[:, 1], flat[:, 2])
        if not np.isfinite(h).all():
            finite = np.isfinite(h)
            flat, par, prim, g, cb, h = (a[finite] for a in (flat, par, prim, g, cb, h))
            if flat.shape[0] == 0:
                return
        m = flat.shape[0]
        n0, rows = s.nodes.extend(m)  # the new nodes, filled in place
        rows[:, C_X:C_YAW + 1] = flat[:, 0:3]
        rows[:, C_GEAR:C_STEER + 1] = s.prim_gear_steer[prim]
        rows[:, C_PITCH:C_ROLL + 1] = flat[:, lay.PO_PITCH:lay.PO_ROLL + 1]
        # forward time (the floods search in reverse time); every primitive
        # (forward_only: the forward ones)
        rows[:, C_DIR:C_SKIP + 1] = s.dir_skip
        rows[:, C_G] = g
        rows[:, C_PARENT] = par
        rows[:, C_PRIM] = prim
        rows[:, C_SLOT] = cb
        st.nodes_created += m
        bins.opened[cb] = gen
        bins.best_g[cb] = g
        bins.best_node[cb] = np.arange(n0, n0 + m)
        f = g + s.eps * h
        hmin = int(np.argmin(h))
        if h[hmin] < s.best_h:
            s.best_h, s.best_id = float(h[hmin]), n0 + hmin
        s.heap.push_run(f, n0, cb)


def make_expander(search, fused: bool = True) -> Expander:
    """The expander of ``search``, chosen once: lazy where ``options.lazy`` and the
    primitive table fits a skip mask, else eager; fused where it applies (``fused``
    False: the NumPy code, the reference)."""
    from .lazy import LazyExpander

    if search.opt.lazy and search.P <= lay.MAX_SKIP_PRIMITIVES:
        return LazyExpander(search, fused)
    return EagerExpander(search, fused)
