"""A heading-aware cost-to-go near the goal, for the queries that escalate.

The cost map (:mod:`.cost_map`) is heading-blind: a cell is a wall only when every
sampled heading is rejected there, so a barrier that the vehicle model rejects only at
the headings that would cross it (a crest that lifts a wheel, a ditch) reads as open
ground, and the Reeds-Shepp part ignores terrain.  A query whose goal lies behind one
fills a plateau of small h around the goal, and no inflation lifts it.

:class:`HeadingLattice` is a Dijkstra over (vehicle-centre cell, heading) in a box
around the goal: 16 headings, the directions of the cost-map graph's 16 moves, so that
each node moves along its own heading to the neighbour cell that way (forward) or back
(reverse, times the reverse penalty), and turns to the next heading in place at a cost
of ``turn_factor`` x R_min x the angle (the vehicle cannot turn without travelling: a
turn of dtheta needs at least R_min dtheta of path, part of which the lattice also
counts as translation, hence a factor below 1).  A node exists where the vehicle model
accepts the pose (the kernel's checks, :meth:`evaluate_path`), so a barrier crossable
at no heading that crosses it is a wall in the lattice.

It is an estimate, not a lower bound (poses are checked at cell centres and headings a
sector apart), so only the inflated search reads it: the planner hands it to the search
as the heuristic to switch to at its second escalation, 2,048 expansions by default
(:attr:`adp_ti.search.SearchProblem.escalation_heuristic`); the open set is then re-keyed
with it.  :func:`adp_ti.reference.search.lattice_cost_to_go_reference` is its plain-Python
Dijkstra twin.
"""

from __future__ import annotations

import math

import numpy as np

from ..kernels import layout as lay
from ..model.costs import I_L
from .graph import MOVES

#: The lattice's 16 headings: the cost-map graph's moves both ways, as (dx, dy) cell
#: steps sorted by angle.
STEPS = tuple(sorted([(dj, di) for di, dj, _ in MOVES] + [(-dj, -di) for di, dj, _ in MOVES],
                     key=lambda m: math.atan2(m[1], m[0])))
ANGLES = np.array([math.atan2(dy, dx) for dx, dy in STEPS])


def heading_index(yaw) -> np.ndarray:
    """The lattice heading nearest each yaw (rad)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    d = np.abs((yaw[..., None] - ANGLES + math.pi) % (2 * math.pi) - math.pi)
    return np.argmin(d, axis=-1)


class HeadingLattice:
    """The (cell, heading) cost-to-go of one goal in a ``2 box_m`` square around the
    goal's vehicle centre (clipped to the map), ``cell_m`` cells.

    Attributes:
        cost: (nx, ny, 16) cost-to-go of each node, in the search's cost units (w_l per
            metre; reverse metres times the reverse penalty; turns as above); nodes that
            cannot reach the goal within the box read the largest finite cost.
        valid: (nx, ny, 16) whether the vehicle model accepts the node's pose.
        reached: the share of nodes with a finite cost.
    """

    def __init__(self, evaluator, vehicle, goal, weights, reverse_penalty: float = 1.0,
                 box_m: float = 30.0, cell_m: float = 1.0, turn_factor: float = 0.5):
        from scipy.sparse import csr_matrix  # scipy loads on first use, not on import
        from scipy.sparse.csgraph import dijkstra

        x0, x1, y0, y1 = evaluator.terrain.extent_m
        self.origin = evaluator.terrain.origin_m
        gx, gy, gyaw = (float(v) for v in goal)
        self.half = 0.5 * float(vehicle.wheelbase_m)
        cgx, cgy = gx + self.half * math.cos(gyaw), gy + self.half * math.sin(gyaw)
        self.cell = float(cell_m)
        self.bx0, self.by0 = max(x0, cgx - box_m), max(y0, cgy - box_m)
        self.nx = max(1, int((min(x1, cgx + box_m) - self.bx0) / self.cell))
        self.ny = max(1, int((min(y1, cgy + box_m) - self.by0) / self.cell))
        cx = self.bx0 + (np.arange(self.nx) + 0.5) * self.cell
        cy = self.by0 + (np.arange(self.ny) + 0.5) * self.cell
        CX, CY, A = np.meshgrid(cx, cy, ANGLES, indexing="ij")
        poses = np.stack([CX - self.half * np.cos(A), CY - self.half * np.sin(A), A], -1).reshape(-1, 3)
        self.valid = (evaluator.evaluate_path(poses).reason == lay.R_OK).reshape(self.nx, self.ny, len(STEPS))
        w_l = float(np.asarray(weights)[I_L])
        self.edges = lattice_edges(self.valid, self.cell, w_l, float(reverse_penalty),
                                   float(turn_factor) * float(vehicle.min_turning_radius_m) * w_l)
        self.goal_node = self.node(cgx, cgy, gyaw)
        n = self.valid.size
        src, dst, c = self.edges
        # the reversed graph: distances from the goal node are costs to go to it
        G = csr_matrix((c, (dst, src)), shape=(n, n))
        D = dijkstra(G, indices=[self.goal_node], min_only=True).reshape(self.valid.shape)
        fin = np.isfinite(D)
        self.reached = float(fin.mean())
        D[~fin] = D[fin].max() if fin.any() else 0.0
        self.cost = D

    def node(self, cx, cy, yaw) -> int:
        """The flat node index of a vehicle-centre position and yaw (clipped to the box)."""
        i = min(max(int((cx - self.bx0) / self.cell), 0), self.nx - 1)
        j = min(max(int((cy - self.by0) / self.cell), 0), self.ny - 1)
        return int((i * self.ny + j) * len(STEPS) + int(heading_index(yaw)))

    def lookup(self, xl, yl, yaw) -> np.ndarray:
        """Cost-to-go of map-local rear-axle poses; 0 outside the box."""
        yaw = np.asarray(yaw, dtype=np.float64)
        X = np.asarray(xl, dtype=np.float64) + self.origin[0] + self.half * np.cos(yaw)
        Y = np.asarray(yl, dtype=np.float64) + self.origin[1] + self.half * np.sin(yaw)
        fi, fj = (X - self.bx0) / self.cell, (Y - self.by0) / self.cell
        inside = (fi >= 0) & (fj >= 0) & (fi < self.nx) & (fj < self.ny)
        out = np.zeros(X.shape)
        if inside.any():
            out[inside] = self.cost[fi[inside].astype(np.int64), fj[inside].astype(np.int64),
                                    heading_index(yaw[inside])]
        return out


def lattice_edges(valid, cell_m, w_l, reverse_penalty, turn_cost_per_rad):
    """(src, dst, cost) flat-index arrays of the lattice over ``valid`` (nx, ny, 16):
    each valid node moves along its heading to the neighbour that way (cost w_l x the
    step) and back (times ``reverse_penalty``) where that neighbour's node of the same
    heading is valid, and turns to either adjacent heading where that node is valid."""
    nx, ny, nd = valid.shape
    idx = np.arange(valid.size).reshape(valid.shape)
    src, dst, cost = [], [], []
    for d, (dx, dy) in enumerate(STEPS):
        step = cell_m * math.hypot(dx, dy) * w_l
        for sgn, c in ((1, step), (-1, step * reverse_penalty)):
            ax, ay = sgn * dx, sgn * dy
            a = (slice(max(0, -ax), nx - max(0, ax)), slice(max(0, -ay), ny - max(0, ay)), d)
            b = (slice(max(0, ax), nx - max(0, -ax)), slice(max(0, ay), ny - max(0, -ay)), d)
            if a[0].start >= a[0].stop or a[1].start >= a[1].stop:
                continue
            ok = valid[a] & valid[b]
            src.append(idx[a][ok])
            dst.append(idx[b][ok])
            cost.append(np.full(int(ok.sum()), c))
    for d in range(nd):
        e = (d + 1) % nd
        dth = abs((ANGLES[e] - ANGLES[d] + math.pi) % (2 * math.pi) - math.pi)
        ok = valid[:, :, d] & valid[:, :, e]
        for s, t in ((d, e), (e, d)):
            src.append(idx[:, :, s][ok])
            dst.append(idx[:, :, t][ok])
            cost.append(np.full(int(ok.sum()), turn_cost_per_rad * dth))
    return (np.concatenate(src), np.concatenate(dst), np.concatenate(cost))


class LatticeHeuristic:
    """``max(base(pose), lattice.lookup(pose))``: the heuristic a query switches to at
    its second escalation (other attributes are the base heuristic's)."""

    def __init__(self, base, lattice: HeadingLattice):
        self.base, self.lattice = base, lattice

    def __getattr__(self, name):
        return getattr(self.base, name)

    def __call__(self, xl, yl, yaw) -> np.ndarray:
        return np.maximum(self.base(xl, yl, yaw), self.lattice.lookup(xl, yl, yaw))

    def kernel_params(self):
        """The base heuristic's kernel parameters with the lattice's added (raises as the
        base's does)."""
        from dataclasses import replace

        p = self.base.kernel_params()
        lat = self.lattice
        v = dict(p.slots)
        v.update({lay.H_LAT: 1.0, lay.H_LOX: lat.origin[0], lay.H_LOY: lat.origin[1], lay.H_LBX0: lat.bx0,
                  lay.H_LBY0: lat.by0, lay.H_LCELL: lat.cell, lay.H_LNX: lat.nx, lay.H_LNY: lat.ny,
                  lay.H_LNDIR: len(ANGLES), lay.H_LOFF: p.hmap.size})
        v.update({lay.H_LANG + k: float(a) for k, a in enumerate(ANGLES)})
        hmap = np.ascontiguousarray(np.concatenate([p.hmap, np.asarray(lat.cost, dtype=np.float64).ravel()]))
        return replace(p, slots=v, hmap=hmap)
