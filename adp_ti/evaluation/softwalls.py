"""Soft walls: cells where no heading is valid (no Taichi here).

A cell is a **soft wall** when a vehicle whose *centre* is at the cell centre is invalid
for every one of ``n`` sampled headings yaw_k = -pi + 2 pi k / n (k = 0 .. n-1), by the
vehicle model's verdict (bounds, collision, unknown terrain, lift-off, pitch, roll,
clearance, hazard).  The heuristic treats them as walls.

Three ways to compute them, which agree up to float32 threshold flips (tests):

* :meth:`adp_ti.evaluation.taichi_evaluator.Evaluator.soft_walls` / ``soft_walls_tile`` — the Taichi
  kernel ``kernels/softwalls.py`` (validity only, one thread per cell, first valid
  heading wins);
* :meth:`adp_ti.reference.evaluator.NumpyEvaluator.soft_walls` — the float64 twin;
* :func:`soft_walls_by_path` — the original definition, every heading of every cell
  through an evaluator's ``evaluate_path`` (slow; kept for tests and the benchmark).

This module holds what they share: the heading table, the poses and the argument checks.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..model.geometry import rear_axle
from ..validation import is_integer

#: Headings sampled per cell unless told otherwise (the planner's historical choice).
DEFAULT_HEADINGS = 24
#: More headings than this is certainly a mistake (a 0.5 deg step).
MAX_HEADINGS = 720


def check_headings(n_headings) -> int:
    """``n_headings`` as an int in [1, MAX_HEADINGS], else a ConfigError."""
    if not is_integer(n_headings):
        raise ConfigError(f"n_headings must be an integer (e.g. {DEFAULT_HEADINGS}), got "
                          f"{n_headings!r}")
    n = int(n_headings)
    if not 1 <= n <= MAX_HEADINGS:
        raise ConfigError(f"n_headings must be in [1, {MAX_HEADINGS}], got {n} "
                          f"(the planner uses {DEFAULT_HEADINGS})")
    return n


def headings(n_headings) -> np.ndarray:
    """(n,) float64 yaws -pi + 2 pi k / n."""
    n = check_headings(n_headings)
    return np.arange(n) * (2.0 * math.pi / n) - math.pi


def heading_table(n_headings, wheelbase_m: float) -> np.ndarray:
    """(n, 3) float64: per heading the rear-axle offset from the vehicle centre
    (-L/2 cos yaw, -L/2 sin yaw) and the yaw."""
    yaw = headings(n_headings)
    dx, dy = rear_axle(0.0, 0.0, yaw, wheelbase_m)
    return np.stack([dx, dy, yaw], axis=1)


def _as_index(a, name):
    arr = np.asarray(a)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or (np.issubdtype(arr.dtype, np.floating)
                                     and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)))):
        raise ConfigError(f"{name} must be integer cell indices, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def check_cells(shape, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """Validated int64 (rows, cols) of equal shape, every cell on a map of ``shape``."""
    r, c = _as_index(rows, "rows"), _as_index(cols, "cols")
    try:
        r, c = np.broadcast_arrays(r, c)
    except ValueError:
        raise ConfigError(f"rows and cols must have the same shape, got {np.shape(rows)} "
                          f"and {np.shape(cols)}") from None
    H, W = shape
    bad = (r < 0) | (r >= H) | (c < 0) | (c >= W)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ConfigError(f"cell (row {int(r.flat[k])}, col {int(c.flat[k])}) is off the map of "
                          f"{H} x {W} cells: rows must be in [0, {H}), cols in [0, {W})")
    return r, c


def check_tile(shape, i0, i1, j0, j1) -> tuple[int, int, int, int]:
    """Validated ints of a non-empty tile rows [i0, i1) x cols [j0, j1) on the map."""
    vals = []
    for name, v in (("i0", i0), ("i1", i1), ("j0", j0), ("j1", j1)):
        if not is_integer(v):
            raise ConfigError(f"tile bound {name} must be an integer, got {v!r}")
        vals.append(int(v))
    i0, i1, j0, j1 = vals
    H, W = shape
    if not (0 <= i0 < i1 <= H and 0 <= j0 < j1 <= W):
        raise ConfigError(f"tile rows [{i0}, {i1}) x cols [{j0}, {j1}) is empty or leaves the map "
                          f"of {H} x {W} cells: need 0 <= i0 < i1 <= {H} and 0 <= j0 < j1 <= {W}")
    return i0, i1, j0, j1


def cell_poses(terrain, wheelbase_m: float, rows, cols, n_headings) -> np.ndarray:
    """(N * n, 3) float64 world rear-axle poses, cell-major (the n headings of cell 0,
    then of cell 1, ...), for the N cells (rows, cols) (flattened)."""
    table = heading_table(n_headings, wheelbase_m)
    xs, ys = terrain.cell_centres()
    cx = xs[np.ravel(cols)]
    cy = ys[np.ravel(rows)]
    n = table.shape[0]
    poses = np.empty((cx.size * n, 3))
    poses[:, 0] = np.repeat(cx, n) + np.tile(table[:, 0], cx.size)
    poses[:, 1] = np.repeat(cy, n) + np.tile(table[:, 1], cx.size)
    poses[:, 2] = np.tile(table[:, 2], cx.size)
    return poses


def soft_walls_by_path(evaluator, rows, cols, n_headings=DEFAULT_HEADINGS,
                       chunk_poses: int = 400_000) -> np.ndarray:
    """The original definition: every heading of every cell scored by
    ``evaluator.evaluate_path`` (Taichi or NumPy), a cell a wall when none is valid.
    Returns bool of the shape of ``rows``."""
    n = check_headings(n_headings)
    r, c = check_cells(evaluator.terrain.shape, rows, cols)
    fr, fc = r.ravel(), c.ravel()
    out = np.ones(fr.size, dtype=bool)
    chunk = max(1, chunk_poses // n)
    for a in range(0, fr.size, chunk):
        sl = slice(a, a + chunk)
        poses = cell_poses(evaluator.terrain, evaluator.vehicle.wheelbase_m, fr[sl], fc[sl], n)
        ok = evaluator.evaluate_path(poses).valid.reshape(-1, n)
        out[sl] = ~ok.any(axis=1)
    return out.reshape(r.shape)
