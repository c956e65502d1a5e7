"""Plain forms of the search's closed forms and of the lattice heuristic's Dijkstra,
written out step by step (float64): the fast ones are tested against these."""

from __future__ import annotations

import heapq
import math

import numpy as np

from ..heuristics.lattice import ANGLES, STEPS


def end_poses_reference(parents: np.ndarray, steer, gear, step_m: float, n_sub: int, wheelbase_m: float,
                        reverse: bool = False):
    """Every primitive's end pose from each parent (k, 3), the kernel's Euler sub-steps
    summed one by one (forward or reverse time): flat (k * P,) x, y, yaw, the twin of
    :class:`adp_ti.model.primitives.ClosedFormEnds`."""
    gear = np.asarray(gear, dtype=np.float64)[None, :]
    steer = np.asarray(steer, dtype=np.float64)[None, :]
    n, ds = int(n_sub), float(step_m)
    dpsi = (gear * ds * np.tan(steer) / float(wheelbase_m))[:, :, None]  # (1, P, 1)
    k = np.arange(1, n + 1) if reverse else np.arange(n)
    ang = parents[:, 2, None, None] + dpsi * k[None, None, :]  # (k, P, n)
    step = (gear * ds)[:, :, None]
    x = (parents[:, 0, None] + (step * np.cos(ang)).sum(axis=2)).ravel()
    y = (parents[:, 1, None] + (step * np.sin(ang)).sum(axis=2)).ravel()
    yaw = np.repeat(parents[:, 2:3], gear.size, 1) + dpsi[:, :, 0] * n
    return x, y, (yaw.ravel() + np.pi) % (2 * np.pi) - np.pi


def lattice_cost_to_go_reference(valid, cell_m, w_l, reverse_penalty, turn_cost_per_rad, goal_node):
    """The lattice's cost-to-go by a plain-Python Dijkstra over the same moves, written
    out node by node (float64): the twin
    :class:`adp_ti.heuristics.lattice.HeadingLattice` is tested against."""
    nx, ny, nd = valid.shape
    incoming = {}  # node -> [(predecessor, cost)]: edges into each node

    def add(a, b, c):
        incoming.setdefault(b, []).append((a, c))

    for i in range(nx):
        for j in range(ny):
            for d, (dx, dy) in enumerate(STEPS):
                if not valid[i, j, d]:
                    continue
                a = (i * ny + j) * nd + d
                step = cell_m * math.hypot(dx, dy) * w_l
                for sgn, c in ((1, step), (-1, step * reverse_penalty)):
                    k, m = i + sgn * dx, j + sgn * dy
                    if 0 <= k < nx and 0 <= m < ny and valid[k, m, d]:
                        add(a, (k * ny + m) * nd + d, c)
                for e in ((d + 1) % nd, (d - 1) % nd):
                    if valid[i, j, e]:
                        dth = abs((ANGLES[e] - ANGLES[d] + math.pi) % (2 * math.pi) - math.pi)
                        add(a, (i * ny + j) * nd + e, turn_cost_per_rad * dth)
    dist = np.full(valid.size, np.inf)
    dist[goal_node] = 0.0
    heap = [(0.0, goal_node)]
    while heap:
        g, b = heapq.heappop(heap)
        if g > dist[b]:
            continue
        for a, c in incoming.get(b, ()):
            if g + c < dist[a]:
                dist[a] = g + c
                heapq.heappush(heap, (g + c, a))
    return dist.reshape(valid.shape)
