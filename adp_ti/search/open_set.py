"""The open set of the hybrid A*: a priority queue of (f, node id, slot) entries that
takes a launch's children in one call.

A launch pushes ~150 children and pops ~16 nodes.  A binary heap of tuples paid one
``heappush`` per child; here a launch's children become one **sorted run** (a NumPy sort, three
``tolist`` calls) and a small heap holds each run's head, so a push costs one heap
operation per launch and a pop one per node popped (a k-way merge).  The pop order is
exactly the binary heap's: entries come out by (f, node id), and node ids are unique
(the goal entries of analytic shots carry id -1 and come out in the order of their f).
"""

from __future__ import annotations

import heapq
import math

import numpy as np


class OpenSet:
    """Entries (f, node id, slot), popped smallest (f, node id) first.

    ``push(f, nid, slot)`` adds one entry, ``push_many(f, nid, slot)`` (arrays) a run of
    them; ``pop()`` removes and returns the smallest, ``min_f()`` reads its f."""

    __slots__ = ("_heads", "_runs", "_next", "n")

    def __init__(self):
        self._heads: list = []  # heap of (f, node id, run id): each run's next entry
        self._runs: dict = {}  # run id -> [f list, id list, slot list, position]
        self._next = 0
        self.n = 0  # entries held (stale ones included)

    def __bool__(self) -> bool:
        return bool(self._heads)

    def __len__(self) -> int:
        return self.n

    def push(self, f: float, nid: int, slot: int) -> None:
        self._add([float(f)], [int(nid)], [int(slot)])

    def push_many(self, f: np.ndarray, nid: np.ndarray, slot: np.ndarray) -> None:
        if f.shape[0] == 0:
            return
        order = np.lexsort((nid, f))  # by f, then by node id
        self._add(f[order].tolist(), nid[order].tolist(), slot[order].tolist())

    def push_run(self, f: np.ndarray, first_id: int, slot: np.ndarray) -> None:
        """``push_many(f, first_id + arange(len(f)), slot)``: node ids that count up
        from ``first_id`` (a launch's new nodes), so a stable sort by f alone gives the
        (f, node id) order."""
        if f.shape[0] == 0:
            return
        order = np.argsort(f, kind="stable")
        self._add(f[order].tolist(), (order + first_id).tolist(), slot[order].tolist())

    def _add(self, fl, nl, sl) -> None:
        rid = self._next
        self._next += 1
        self._runs[rid] = [fl, nl, sl, 0]
        heapq.heappush(self._heads, (fl[0], nl[0], rid))
        self.n += len(fl)

    def entries(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, node id, slot) arrays of every entry held (stale ones included), in no
        particular order."""
        F, I, S = [], [], []
        for fl, nl, sl, pos in self._runs.values():
            F += fl[pos:]
            I += nl[pos:]
            S += sl[pos:]
        return np.array(F, dtype=np.float64), np.array(I, dtype=np.int64), np.array(S, dtype=np.int64)

    def replace_all(self, f: np.ndarray, nid: np.ndarray, slot: np.ndarray) -> None:
        """Hold exactly these entries (one sorted run): what re-keying the open set after
        a change of the heuristic's inflation does (:meth:`entries`, new f, this)."""
        self._heads, self._runs, self.n = [], {}, 0
        self.push_many(np.asarray(f, dtype=np.float64), np.asarray(nid, dtype=np.int64),
                       np.asarray(slot, dtype=np.int64))

    def min_f(self) -> float:
        return self._heads[0][0]

    def pop_live(self, k: int, closed: np.ndarray, best_node: np.ndarray, gen: int, band=None):
        """Pop entries in order until ``k`` live nodes are out; a node is live when its
        slot is not closed (``closed[slot] != gen``) and it is still its slot's best
        (``best_node[slot] == nid``); each live node's slot is closed as it comes out.
        With ``band`` b, stop before an entry whose f exceeds the first live node's
        f + b |f|.  Stops too at a goal entry (node id < 0), which is popped.

        Returns ``(ids, goal)``: the live node ids in order, and whether a goal entry
        came out (the search then ends on it when ``ids`` is empty, else pushes it
        back).  The same as popping one by one with :meth:`pop` (tested)."""
        heads, runs = self._heads, self._runs
        out = []
        f_lim = math.inf
        goal = False
        popped = 0
        while heads and len(out) < k:
            top = heads[0]
            f = top[0]
            if f > f_lim:
                break
            nid, rid = top[1], top[2]
            run = runs[rid]
            i = run[3]
            b = run[2][i]
            i += 1
            fl = run[0]
            if i < len(fl):
                run[3] = i
                heapq.heapreplace(heads, (fl[i], run[1][i], rid))
            else:
                heapq.heappop(heads)
                del runs[rid]
            popped += 1
            if nid < 0:
                goal = True
                break
            if closed[b] == gen or best_node[b] != nid:
                continue  # a stale entry: closed, or superseded in its slot
            closed[b] = gen
            if band is not None and not out:
                f_lim = f + band * abs(f)
            out.append(nid)
        self.n -= popped
        return out, goal

    def pop_lazy(self, k: int, closed: np.ndarray, gen: int, band=None):
        """The lazy search's pop (its entries are proxies, :mod:`adp_ti.search.lazy`):
        entries in order until ``k`` live ones are out.  An entry whose slot is -1 is
        always live, one whose slot is <= -2 while bin -2 - slot is not closed; nothing
        is closed here.  ``band`` and the goal entry as in :meth:`pop_live`.  Returns
        ``(ids, goal)``."""
        heads = self._heads
        out = []
        f_lim = math.inf
        while heads and len(out) < k:
            if heads[0][0] > f_lim:
                break
            f, nid, b = self.pop()
            if nid < 0:
                return out, True
            if b != -1 and closed[-2 - b] == gen:
                continue  # stale: its bin is closed for sure
            if band is not None and not out:
                f_lim = f + band * abs(f)
            out.append(nid)
        return out, False

    def pop(self) -> tuple:
        """(f, node id, slot) of the smallest entry, removed."""
        heads = self._heads
        f, nid, rid = heads[0]
        run = self._runs[rid]
        i = run[3]
        slot = run[2][i]
        i += 1
        if i < len(run[0]):
            run[3] = i
            heapq.heapreplace(heads, (run[0][i], run[1][i], rid))
        else:
            heapq.heappop(heads)
            del self._runs[rid]
        self.n -= 1
        return f, nid, slot
