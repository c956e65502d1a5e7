"""The Reeds-Shepp half of the heuristic: goal-frame lookup tables of Reeds-Shepp
lengths at the minimum turning radius, cached per process and on disk next to the
kernel cache."""

from __future__ import annotations

import math
import os
import threading

import numpy as np

_rs_cache: dict = {}

#: Distances (metres) of the far-field table's shells: dense near the square table's
#: edge, where the excess still changes with distance, sparse beyond.
FAR_SHELLS_M = (12.0, 13.0, 14.0, 15.0, 16.0, 18.0, 20.0, 22.0, 25.0, 28.0, 32.0, 36.0, 40.0,
                48.0, 56.0, 64.0, 80.0, 100.0, 130.0, 170.0)
FAR_BINS = 72
_rs_lock = threading.Lock()


class ReedsSheppTable:
    """RS lengths from goal-frame relative start poses on a regular grid.

    ``lookup(dx, dy, dyaw)`` takes start poses expressed in the goal frame; beyond the
    table the Euclidean distance (a lower bound of any path) is used.

    With ``reverse_penalty`` p > 1 the table holds the least *penalised* Reeds-Shepp
    length (forward metres + p x reverse metres; ``inf``: forward only, the Dubins
    length), the search's own measure of a word near the goal.  That is an estimate,
    not a bound (the words that are shortest by length need not be cheapest by the
    penalised measure), so the planner uses it only with epsilon > 1.

    **Far field.**  Beyond the square table, ``lookup(..., far=True)`` adds to the
    Euclidean distance the *excess* of the (penalised) Reeds-Shepp length over it, read
    from a polar table: ``far[k, i, j]`` = length - d for a start at distance
    ``FAR_SHELLS_M[k]`` and bearing ``i`` (goal frame) with heading ``j`` (72 x 72
    bins), the shell at or below the start's distance (the last one beyond it).  A start
    facing away from a goal 80 m off thus costs the turn it needs; the Euclidean
    distance alone made the inflated search flood every heading around such starts.
    The excess at one distance is not a bound of the excess farther out, so this too is
    an estimate for epsilon > 1 only; without ``far`` the lookup stays a lower bound."""

    def __init__(self, radius_m: float, cell_m: float = 0.5, half_extent_m: float = 12.0,
                 n_yaw: int = 72, table: np.ndarray | None = None, reverse_penalty: float = 1.0,
                 far: np.ndarray | None = None):

        self.radius_m, self.cell_m, self.n_yaw = radius_m, cell_m, n_yaw
        self.reverse_penalty = float(reverse_penalty)
        n = int(round(half_extent_m / cell_m))
        self.n = n
        self.half_extent_m = n * cell_m
        if table is not None and table.shape == (2 * n + 1, 2 * n + 1, n_yaw):
            self.table = table  # a stored copy of what the lines below compute
        else:
            c = np.arange(-n, n + 1) * cell_m
            yaw = -math.pi + np.arange(n_yaw) * (2 * math.pi / n_yaw)
            X, Y, Yaw = np.meshgrid(c, c, yaw, indexing="ij")
            starts = np.stack([X.ravel(), Y.ravel(), Yaw.ravel()], 1)
            self.table = self._lengths(starts).reshape(X.shape).astype(np.float32)
        self.far_shells = np.asarray(FAR_SHELLS_M, dtype=np.float64)
        if far is not None and far.shape == (len(FAR_SHELLS_M), FAR_BINS, FAR_BINS):
            self.far = far  # a stored copy of what the lines below compute
        else:
            ang = -math.pi + np.arange(FAR_BINS) * (2 * math.pi / FAR_BINS)
            D, Phi, Yaw = np.meshgrid(self.far_shells, ang, ang, indexing="ij")
            starts = np.stack([(D * np.cos(Phi)).ravel(), (D * np.sin(Phi)).ravel(), Yaw.ravel()], 1)
            self.far = (self._lengths(starts).reshape(D.shape) - D).astype(np.float32)
        #: what nearest-bin lookup may over-estimate by: half a bin diagonal in position
        #: and half a heading bin turned at the minimum radius (driven in reverse at
        #: most: times the penalty, capped at 3 - forward only is discontinuous anyway)
        self.slack_m = (0.5 * math.sqrt(2) * cell_m + radius_m * math.pi / n_yaw) * min(self.reverse_penalty, 3.0)

    def _lengths(self, starts) -> np.ndarray:
        from ..model.reeds_shepp import reeds_shepp_lengths, reeds_shepp_penalised_lengths

        if self.reverse_penalty == 1.0:
            return reeds_shepp_lengths(starts, np.zeros(3), self.radius_m)
        return reeds_shepp_penalised_lengths(starts, np.zeros(3), self.radius_m, self.reverse_penalty)

    def flat(self) -> np.ndarray:
        """The square table and the far table, one flat float32 array (made once)."""
        f = self.__dict__.get("_flat")
        if f is None:
            f = self._flat = np.ascontiguousarray(np.concatenate([self.table.ravel(), self.far.ravel()]),
                                                  dtype=np.float32)
        return f

    def far_excess(self, dx, dy, dyaw) -> np.ndarray:
        """The far-field table's excess over the Euclidean distance (metres, >= 0, the
        lookup slack taken off) for goal-frame relative poses outside the square table."""
        d = np.hypot(dx, dy)
        k = np.maximum(np.searchsorted(self.far_shells, d, side="right") - 1, 0)
        to_bin = FAR_BINS / (2 * math.pi)
        i = np.rint((np.arctan2(dy, dx) + math.pi) * to_bin).astype(np.int64) % FAR_BINS
        j = np.rint((dyaw + math.pi) * to_bin).astype(np.int64) % FAR_BINS
        return np.maximum(self.far[k, i, j] - self.slack_m, 0.0)

    def lookup(self, dx, dy, dyaw, far: bool = False) -> np.ndarray:
        """RS length lower bounds for goal-frame relative poses (arrays); with ``far``,
        the far-field estimate beyond the square table (see the class)."""
        n, inv = self.n, 1.0 / self.cell_m
        ix = np.rint(dx * inv).astype(np.int64) + n
        iy = np.rint(dy * inv).astype(np.int64) + n
        iyaw = np.rint((dyaw + math.pi) * (self.n_yaw / (2 * math.pi))).astype(np.int64) % self.n_yaw
        euclid = np.hypot(dx, dy)
        span = 2 * n
        inside = (ix >= 0) & (ix <= span) & (iy >= 0) & (iy <= span)
        if inside.all():
            return np.maximum(self.table[ix, iy, iyaw] - self.slack_m, euclid)
        out = euclid.copy()
        if far:
            out[~inside] += self.far_excess(dx[~inside], dy[~inside], dyaw[~inside])
        if inside.any():
            t = self.table[ix[inside], iy[inside], iyaw[inside]] - self.slack_m
            out[inside] = np.maximum(t, euclid[inside])
        return out


#: Bump when the Reeds-Shepp solver or the table's layout changes (invalidates the files).
RS_TABLE_VERSION = 1


def _rs_table_file(radius_m: float, cell_m: float, reverse_penalty: float = 1.0, part: str = "rs"):
    from ..evaluation.runtime import cache_dir

    pen = "" if reverse_penalty == 1.0 else f"-p{reverse_penalty:.9g}"
    return cache_dir() / "tables" / f"{part}-v{RS_TABLE_VERSION}-R{radius_m:.9g}-c{cell_m:.9g}{pen}.npy"


def reeds_shepp_table(radius_m: float, cell_m: float = 0.5, reverse_penalty: float = 1.0) -> ReedsSheppTable:
    """Lookup tables (goal-independent), cached per process and on disk next to the
    kernel cache (``runtime.cache_dir() / "tables"``: 0.25 s to build, 5 ms to load); a
    file that does not hold the expected table is rebuilt, an unwritable cache ignored.
    ``reverse_penalty``: see :class:`ReedsSheppTable` (one table per penalty)."""
    key = (round(radius_m, 9), round(cell_m, 9), float(reverse_penalty))
    with _rs_lock:
        if key not in _rs_cache:
            _rs_cache[key] = _load_or_build_rs(radius_m, cell_m, float(reverse_penalty))
        return _rs_cache[key]


def _load_or_build_rs(radius_m: float, cell_m: float, reverse_penalty: float = 1.0) -> ReedsSheppTable:
    files = {part: _rs_table_file(radius_m, cell_m, reverse_penalty, part) for part in ("rs", "rsfar")}
    stored = {}
    for part, f in files.items():
        try:
            t = np.load(f, allow_pickle=False)
            stored[part] = t if t.dtype == np.float32 and t.ndim == 3 and np.all(np.isfinite(t)) else None
        except (OSError, ValueError):
            stored[part] = None
    rs = ReedsSheppTable(radius_m, cell_m, table=stored["rs"], far=stored["rsfar"],
                         reverse_penalty=reverse_penalty)
    for (part, f), built in zip(files.items(), (rs.table, rs.far)):
        if built is not stored[part]:  # built here, not read from the file
            _store(f, built)
    return rs


def _store(f, array) -> None:
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f.name + f".{os.getpid()}.part")
        with open(tmp, "wb") as fh:
            np.save(fh, array)
        os.replace(tmp, f)
    except OSError:
        pass  # a read-only home: build it again next time
