"""The search's node store and node chains."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kernels import layout as lay
from ..model.geometry import to_world


class NodeStore:
    """Growable struct-of-arrays for search nodes (one row per node)."""

    # the first nine columns are the kernel's parent layout (x, y, yaw, gear, steer,
    # pitch, roll, time direction, skip mask), so a batch of parents is one gather
    # and h (written by the lazy search: a proxy's heuristic value, see .lazy)
    COLS = ("x", "y", "yaw", "gear", "steer", "pitch", "roll", "dir", "skip", "g", "parent", "prim", "slot", "h")

    def __init__(self, capacity=1024):
        self.data = np.zeros((capacity, len(self.COLS)), dtype=np.float64)
        self.n = 0

    def add(self, rows: np.ndarray) -> np.ndarray:
        k = rows.shape[0]
        self.reserve(k)
        ids = np.arange(self.n, self.n + k)
        self.data[self.n:self.n + k] = rows
        self.n += k
        return ids

    def reserve(self, k: int) -> None:
        """Room for ``k`` more rows without a reallocation."""
        if self.n + k > self.data.shape[0]:
            new = np.zeros((max(2 * self.data.shape[0], self.n + k), self.data.shape[1]))
            new[: self.n] = self.data[: self.n]
            self.data = new

    def extend(self, k: int) -> tuple[int, np.ndarray]:
        """Append ``k`` rows to be filled in place: (the first new id, the (k, COLS)
        view of the new rows; valid until the next call)."""
        n0 = self.n
        self.reserve(k)
        self.n = n0 + k
        return n0, self.data[n0:n0 + k]


C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_DIR, C_SKIP, C_G, C_PARENT, C_PRIM, C_SLOT, C_H = range(14)
assert (C_X, C_Y, C_YAW, C_GEAR, C_STEER, C_PITCH, C_ROLL, C_DIR, C_SKIP) == (
    lay.PI_X, lay.PI_Y, lay.PI_YAW, lay.PI_GEAR, lay.PI_STEER, lay.PI_PITCH, lay.PI_ROLL, lay.PI_DIR, lay.PI_SKIP)


@dataclass(frozen=True)
class NodeChain:
    """A chain of search nodes from the start to one node (:meth:`HybridAStar.node_chain`).

    Attributes:
        ids: (N,) node ids, the start first.
        local: (N, 3) map-local rear-axle poses (x, y, yaw) as the search stored them.
        origin_m: the map origin (x, y) that turns ``local`` into world coordinates.
        primitive: (N,) the primitive that reached each node (-1 for the start).
        gear, steer: (N,) that primitive's gear (+1 / -1) and steering angle (0 for the
            start).
        g: (N,) the cost-so-far of each node.
    """

    ids: np.ndarray
    local: np.ndarray
    origin_m: tuple
    primitive: np.ndarray
    gear: np.ndarray
    steer: np.ndarray
    g: np.ndarray

    @property
    def world(self) -> np.ndarray:
        """(N, 3) world rear-axle poses (x, y, yaw)."""
        return to_world(self.local, self.origin_m)

    def __len__(self) -> int:
        return len(self.ids)
