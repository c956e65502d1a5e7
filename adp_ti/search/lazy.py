"""Lazy child evaluation for the hybrid A* (``SearchOptions.lazy``): a child is run
through the vehicle model only when the search pops it.

The eager search evaluates all P primitives of every node it expands, though few of
the children it scores are ever expanded.  Here an expanded node's children enter the
open set as **proxies**, unevaluated:

* their end pose predicted in float64 closed form (a primitive turns the heading by a
  constant each sub-step, so its displacement is the parent heading's rotation of
  fixed sums of cosines and sines, the same as :mod:`adp_ti.search.flood` uses);
* their g the parent's plus a **lower bound** of the step's weighted cost: the terms
  the primitive and the parent fix alone (length, steering, gear shift, steering
  change; the reverse penalty applied as :func:`adp_ti.model.costs.step_costs` does),
  the terrain's (unevenness, obstacles, slope, bump) being >= 0;
* their key f = g + eps h, h at the predicted pose.

A launch pops the K best proxies and evaluates just their (parent, primitive) pairs (the
other primitives of their parents masked off in the kernel's skip mask).  A valid one
that improves a bin not closed, cheapest true g first, takes the bin as an eager child
would and is expanded at once (bin closed, goal test, shot, its proxies pushed).  This
is the immediate-expansion form of lazy weighted A* (B. Cohen, M. Phillips, M.
Likhachev, "Planning single-arm manipulations with n-arm robots", RSS 2014): a key
understates its node's true f by one step's terrain terms, so the order departs from
the eager search's by that much (the exact form, which defers a node whose true f
exceeds the open set's least key, makes more and narrower launches).

Dropping a proxy unevaluated because its bin is closed is done only where that is
sure: the predicted pose lies clear of its bin's edges by :data:`BIN_MARGIN` (well above
the float32 kernel's end-pose error) and outside the goal zone's finer bins.  Elsewhere
it is evaluated and its true pose decides, so a run dry is still an exhaustion of the
search's own discretisation (no reachable bin is skipped on a prediction).

:class:`LazyExpander` holds the per-query constants, the NumPy code (the reference)
and the fused kernel (:class:`~adp_ti.search.fused.FusedLazy`, ``kernels/children.py``).
"""

from __future__ import annotations

import numpy as np

from ..kernels import layout as lay
from ..model.costs import N_COSTS, step_costs
from ..model.primitives import ClosedFormEnds
from .expander import Expander
from .fused import FusedLazy
from .nodes import C_DIR, C_G, C_GEAR, C_H, C_PARENT, C_PITCH, C_PRIM, C_ROLL, C_SKIP, C_SLOT, C_STEER, C_X, C_Y, C_YAW

#: How far (m, rad) a predicted end pose must lie from its bin's edges for its bin to be
#: trusted (the float32 kernel's end pose differs by up to 2e-4 m, 1e-4 rad: tests).
BIN_MARGIN = 2e-3


class LazyExpander(Expander):
    """The lazy expansion of one query's search (``search``: its HybridAStar)."""

    name = "lazy"
    FUSED = FusedLazy

    def __init__(self, search, fused: bool = True):
        self.s = search
        ev = search.problem.evaluator
        gear, steer = search.prim_gear, search.prim_steer
        ds, n = float(ev.step_m), int(ev.n_sub)
        #: the proxies' end poses (forward time), in closed form
        self.end_poses = ClosedFormEnds(steer, gear, ds, n, float(ev.vehicle.wheelbase_m))
        length = ds * n
        w = search.w
        rp = np.where(gear < 0, search.reverse_penalty, 1.0)
        #: the lower bound of a step's cost: rp (w_l len + w_s |steer| len + w_th |steer -
        #: parent steer|) + w_g [gear shift]
        self.rp = rp
        self.base = rp * (w[lay.T_L] * length + w[lay.T_S] * np.abs(steer) * length)
        self.w_th = w[lay.T_TH]
        self.w_g = w[lay.T_G]
        self.forward = gear > 0
        self.all_mask = float((1 << search.P) - 1)
        self._row = self._prim = None  # the pending launch's proxies' rows and primitives
        super().__init__(search, fused)

    # ---- the loop's calls ---------------------------------------------------------------
    def seed(self, sid, h0):
        """The start is expanded at once."""
        s = self.s
        s.bins.closed[int(s.nodes.data[sid, C_SLOT])] = s.bins.gen
        s.nodes.data[sid, C_H] = h0
        self.expand(np.array([sid]))

    def pop(self, k):
        s, bins = self.s, self.s.bins
        return s.heap.pop_lazy(k, bins.closed, bins.gen, s.opt.launch_f_band)

    def parents(self, ids, buf):
        nb, self._row, self._prim = self.launch_rows(ids, buf)
        return nb

    def add(self, ids, out):
        """The popped proxies ``ids`` scored in ``out``: the nodes that take a bin
        (:meth:`consume`), best f first: the goal test, the shot from the first in
        range, then their proxies."""
        s = self.s
        st = s.stats
        st.primitive_evaluations += ids.size
        if self.fused is not None:  # the same steps as below
            n0, m, new, goal, shot = self._fused_call(ids, self._row, out)
            if new.size:
                st.expansions += new.size
                s.nearest(new)
            if shot >= 0:
                s.shoot(shot)
            if goal >= 0:
                s.finish("goal", goal)
                return
            if m:
                st.nodes_created += m
                s.heap.push_run(self.fused.work[:m, 1], n0, self.fused.iwork[:m, 1])
            return
        new = self.order(self.consume(ids, self._row, self._prim, out))
        if new.size == 0:
            return
        st.expansions += new.size
        s.nearest(new)
        if s.arrive(new):
            return
        self.expand(new)

    # ---- the reference: a node's proxies ----------------------------------------------
    def step_bound(self, pgear: np.ndarray, psteer: np.ndarray) -> np.ndarray:
        """(k, P) lower bounds of the step costs from parents of gear / steering (k,)."""
        s = self.s
        shift = (pgear[:, None] != 0) & (s.prim_gear[None, :] != pgear[:, None])
        return (self.base[None, :] + self.rp[None, :] * self.w_th * np.abs(s.prim_steer[None, :] - psteer[:, None])
                + self.w_g * shift)

    def sure(self, x, y, yaw) -> np.ndarray:
        """Where a predicted pose's bin is certain (see the module docstring)."""
        return self.s.grid.sure(x, y, yaw, BIN_MARGIN)

    def expand(self, ids: np.ndarray) -> None:
        """Push the proxies of the nodes ``ids`` (their bins just closed), node by node
        and primitive by primitive.  A proxy's open-set slot is -2 - its bin where sure
        (stale once the bin is closed), -1 elsewhere (always evaluated)."""
        s = self.s
        D = s.nodes.data
        P = s.P
        nb = ids.size
        x, y, yaw = self.end_poses(D[ids, 0:3])
        g = (D[ids, C_G][:, None] + self.step_bound(D[ids, C_GEAR], D[ids, C_STEER])).ravel()
        prim = np.tile(np.arange(P), nb)
        par = np.repeat(ids, P)
        if s.opt.forward_only:  # reverse children are not made (nor their bins' chunks)
            fwd = np.flatnonzero(np.tile(self.forward, nb))
            x, y, yaw, g, prim, par = x[fwd], y[fwd], yaw[fwd], g[fwd], prim[fwd], par[fwd]
        cb = s.slots(x, y, yaw)
        sure = self.sure(x, y, yaw)
        sel = np.flatnonzero(~(sure & (s.bins.closed[cb] == s.bins.gen)))
        if sel.size == 0:
            return
        h = s.h(x[sel], y[sel], yaw[sel])
        fin = np.isfinite(h)
        if not fin.all():
            sel, h = sel[fin], h[fin]
            if sel.size == 0:
                return
        m = sel.size
        n0, rows = s.nodes.extend(m)
        rows[:, C_X], rows[:, C_Y], rows[:, C_YAW] = x[sel], y[sel], yaw[sel]
        rows[:, C_GEAR:C_STEER + 1] = s.prim_gear_steer[prim[sel]]
        rows[:, C_PITCH:C_ROLL + 1] = D[par[sel], C_PITCH:C_ROLL + 1]
        rows[:, C_DIR:C_SKIP + 1] = s.dir_skip
        rows[:, C_G] = g[sel]
        rows[:, C_PARENT] = par[sel]
        rows[:, C_PRIM] = prim[sel]
        rows[:, C_SLOT] = cb[sel]
        rows[:, C_H] = h
        s.stats.nodes_created += m
        s.heap.push_run(g[sel] + s.eps * h, n0, np.where(sure[sel], -2 - cb[sel], -1))

    # ---- a launch -----------------------------------------------------------------------
    def launch_rows(self, ids: np.ndarray, buf: np.ndarray):
        """Write the launch's parent rows for the popped proxies ``ids`` into ``buf``:
        each parent once, its skip mask leaving only its popped primitives.  Returns
        (rows written, each proxy's row, each proxy's primitive)."""
        D = self.s.nodes.data
        par = D[ids, C_PARENT].astype(np.int64)
        prim = D[ids, C_PRIM].astype(np.int64)
        upar, row = np.unique(par, return_inverse=True)
        nb = upar.size
        buf[:nb] = D[upar, 0:lay.PARENT_IN]
        # a (parent, primitive) pair is one proxy, so the bits are distinct: their sum is their OR
        want = np.bincount(row, weights=np.ldexp(1.0, prim), minlength=nb)
        buf[:nb, lay.PI_SKIP] = self.all_mask - want
        return nb, row, prim

    def consume(self, ids: np.ndarray, row: np.ndarray, prim: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The popped proxies' scores (``out[row, prim]``), cheapest true g first (stable):
        a valid one that improves a bin not closed (as an eager child must) takes it:
        its row gets the kernel's pose, pitch, roll and its true g, and the bin is closed
        (it is expanded at once).  Rejections are counted into the search's tally.
        Returns the new nodes in order of true g."""
        s = self.s
        bins = s.bins
        o = out[row, prim]
        reason = o[:, lay.PO_REASON].astype(np.int64)
        s.rejected += np.bincount(reason[reason >= 0], minlength=lay.N_REASONS)
        vi = np.flatnonzero(reason == lay.R_OK)
        if vi.size == 0:
            return vi
        D = s.nodes.data
        o = o[vi].astype(np.float64)
        nid = ids[vi]
        g = D[D[nid, C_PARENT].astype(np.int64), C_G] + step_costs(
            o[:, lay.PO_TERMS:lay.PO_TERMS + N_COSTS], s.w, s.prim_gear[prim[vi]], s.reverse_penalty)
        cb = s.slots(o[:, 0], o[:, 1], o[:, 2])
        gen = bins.gen
        keep = []
        for i in np.argsort(g, kind="stable").tolist():
            b = cb[i]
            if bins.closed[b] != gen and (bins.opened[b] != gen or g[i] < bins.best_g[b] - 1e-9):
                bins.opened[b] = gen
                bins.best_g[b] = g[i]
                bins.best_node[b] = nid[i]
                bins.closed[b] = gen
                keep.append(i)
        if not keep:
            return np.zeros(0, dtype=np.int64)
        w = np.array(keep)
        n = nid[w]
        D[n, C_X:C_YAW + 1] = o[w, 0:3]
        D[n, C_PITCH] = o[w, lay.PO_PITCH]
        D[n, C_ROLL] = o[w, lay.PO_ROLL]
        D[n, C_G] = g[w]
        D[n, C_SLOT] = cb[w]
        return n

    def order(self, nid: np.ndarray) -> np.ndarray:
        """``nid`` in order of f = g + eps h (stable)."""
        D = self.s.nodes.data
        f = D[nid, C_G] + self.s.eps * D[nid, C_H]
        return nid[np.argsort(f, kind="stable")]

    def evaluated(self) -> np.ndarray:
        """Ids of the search's nodes that are their bin's best (the start and every
        evaluated node not superseded); the others are proxies or superseded."""
        s = self.s
        n = s.nodes.n
        sl = s.nodes.data[:n, C_SLOT].astype(np.int64)
        b = s.bins
        return np.flatnonzero((b.best_node[sl] == np.arange(n)) & (b.opened[sl] == b.gen))
