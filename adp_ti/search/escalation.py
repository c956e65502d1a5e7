"""Weight escalation: a query still searching after ``escalate_after`` expansions (or
holding an analytic shot not bettered for ``escalate_stalled``) doubles its inflation,
up to ``epsilon_max``, and re-keys the open set; at its second escalation it may switch
to a stronger heuristic (``SearchProblem.escalation_heuristic``, the heading lattice of
:mod:`adp_ti.heuristics.lattice`)."""

from __future__ import annotations

import time

from .nodes import C_G, C_H


class Escalation:
    """The inflation of one search and its schedule; :meth:`step` is called before
    every pop."""

    #: The escalation (0 = the first) at which the search switches to
    #: ``problem.escalation_heuristic``: the second (2,048 expansions by default).
    SWITCH_AT = 1

    def __init__(self, options, stats, make_heuristic=None):
        self.opt, self.stats = options, stats
        self.eps = float(options.epsilon)
        stats.epsilon_final = self.eps
        self.eps_max = options.max_epsilon
        self.at = options.escalate_after if self.eps_max > self.eps else None  # the next one's expansions
        self.shot_at = 0  # expansions at the last better shot or escalation
        self.make = make_heuristic
        self.switched = False

    def step(self, search) -> None:
        """Escalate when due."""
        if self.at is None:
            return
        opt, st = self.opt, self.stats
        if st.expansions >= self.at:
            self.escalate(search)
        elif (opt.escalate_stalled is not None and search.best_shot is not None
              and st.expansions - self.shot_at >= opt.escalate_stalled):
            # a path in hand, not bettered for that long: the search is spending its
            # expansions on the inflation's proof
            st.escalations_stalled += 1
            self.escalate(search)

    def escalate(self, search) -> None:
        """Double the inflation (at most to ``epsilon_max``) and re-key the open set:
        a node's f = g + eps h becomes g + eps' h (its h is (f - g) / eps); an analytic
        shot's goal entry, f = its path's whole cost, keeps it.  The next escalation
        comes after twice as many expansions."""
        st = self.stats
        new = min(2.0 * self.eps, self.eps_max)
        f, nid, slot = search.heap.entries()
        node = nid >= 0
        D = search.nodes.data
        g = D[nid[node], C_G]
        if self.make is not None and not self.switched and st.escalations >= self.SWITCH_AT:
            # switch to the stronger heuristic: every open node's h anew
            self.switched = True
            t0 = time.perf_counter()
            search.h = self.make()
            search.expander.set_heuristic(search.h)
            x, y, yaw = D[nid[node], 0:3].T
            h = search.h(x, y, yaw)
            D[nid[node], C_H] = h
            dt = time.perf_counter() - t0
            st.time_heuristic_s += dt
            st.time_search_s -= dt  # counted as the heuristic's (and in the budget)
            f[node] = g + new * h
        else:
            f[node] = g + (new / self.eps) * (f[node] - g)
        search.heap.replace_all(f, nid, slot)
        self.eps = new
        st.epsilon_final = new
        st.escalations += 1
        self.at = 2 * self.at if new < self.eps_max else None
        self.shot_at = st.expansions  # a stall counts anew at the new inflation
