"""Gridding: points to per-cell statistics through one sort of 64-bit keys.

``key = cell << zbits | zq`` (cell = row * W + col, zq = z quantised over the z range).
After one in-place sort each occupied cell is a run of keys ordered by z: count, min,
max and percentiles are read off the runs, mean and variance are reduced over them.
The same key arithmetic serves the in-memory path (:func:`bin_points`) and the streamed
path (:func:`chunk_keys` per chunk), so both give the same keys, hence the same layers.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, DegenerateInput, InputTooLarge
from .common import CHUNK_POINTS, GRID_BYTES_PER_CELL, GRID_BYTES_PER_POINT


@dataclass
class Binned:
    """Points sorted by (cell, z), encoded as int64 keys ``cell << zbits | zq``.

    ``z = z0 + zq * q``; ``q`` is the range of z over ``2**zbits - 2`` (at most 2**52, so
    quantisation error is below 1e-9 of the range for grids under 2**30 cells).
    """

    key: np.ndarray          # (n,) int64, sorted
    zbits: int
    z0: float
    q: float
    starts: np.ndarray       # (M,) int64 first key index of each occupied cell
    counts: np.ndarray       # (M,) int64
    cells: np.ndarray        # (M,) int64 flat cell index (row-major, H x W)

    @classmethod
    def from_keys(cls, key: np.ndarray, zbits: int, z0: float, q: float) -> "Binned":
        """Sort ``key`` in place; runs of equal ``key >> zbits`` are the cells."""
        key.sort()
        pos = key.shape[0]
        breaks = []
        for s in range(0, pos - 1, CHUNK_POINTS):
            c = key[s:min(pos, s + CHUNK_POINTS + 1)] >> zbits
            b = np.flatnonzero(c[1:] != c[:-1])
            if b.size:
                breaks.append(b + (s + 1))
        starts = np.concatenate([np.zeros(1, np.int64), *breaks]) if breaks else np.zeros(1, np.int64)
        counts = np.diff(np.append(starts, pos))
        cells = key[starts] >> zbits
        return cls(key=key, zbits=zbits, z0=float(z0), q=float(q), starts=starts, counts=counts,
                   cells=cells)

    @property
    def mask(self) -> int:
        return (1 << self.zbits) - 1

    def zq_at(self, idx) -> np.ndarray:
        return self.key[idx] & self.mask

    def z_at(self, idx) -> np.ndarray:
        return self.z0 + self.zq_at(idx).astype(np.float64) * self.q

    def percentile(self, pct: float) -> np.ndarray:
        """NumPy's 'linear' percentile of each cell's z: rank r = p/100 (n - 1) within the
        run, interpolated between the keys at floor(r) and floor(r) + 1 (in quanta, so
        few float64 temporaries)."""
        c1 = self.counts - 1
        r = c1 * (pct / 100.0)
        rl = np.floor(r)
        np.subtract(r, rl, out=r)  # r is now the fraction
        lo = rl.astype(np.int64)
        del rl
        np.add(lo, self.starts, out=lo)
        hi = lo + (lo < self.starts + c1)
        mask = self.mask
        zl = self.key[lo]
        zl &= mask
        zh = self.key[hi]
        zh &= mask
        del lo, hi
        zh -= zl
        out = zl.astype(np.float64)
        del zl
        r *= zh
        out += r
        out *= self.q
        out += self.z0
        return out

    def mean_var(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-cell mean and sample variance (ddof=1; 0 for single-point cells), from sums
        of (z - the cell's minimum) in float64, chunk by chunk with reused buffers."""
        M = self.starts.shape[0]
        n = self.key.shape[0]
        s1 = np.empty(M)
        s2 = np.empty(M)
        first = np.searchsorted(self.starts, np.arange(0, n, CHUNK_POINTS), side="right") - 1
        bounds = np.append(np.unique(first), M)
        zq_min = self.zq_at(self.starts)
        ibuf = np.empty(0, dtype=np.int64)
        fbuf = np.empty(0, dtype=np.float64)
        mask = self.mask
        for r0, r1 in zip(bounds[:-1], bounds[1:]):
            a = int(self.starts[r0])
            b = int(self.starts[r1]) if r1 < M else n
            m = b - a
            if ibuf.shape[0] < m:
                ibuf = np.empty(m, dtype=np.int64)
                fbuf = np.empty(m, dtype=np.float64)
            d, dz = ibuf[:m], fbuf[:m]
            np.bitwise_and(self.key[a:b], mask, out=d)
            d -= np.repeat(zq_min[r0:r1], self.counts[r0:r1])
            dz[:] = d
            loc = self.starts[r0:r1] - a
            s1[r0:r1] = np.add.reduceat(dz, loc)
            np.multiply(dz, dz, out=dz)
            s2[r0:r1] = np.add.reduceat(dz, loc)
        # in place, few temporaries: s1 -> mean offset, s2 -> variance (both in q units)
        cnt = self.counts.astype(np.float64)
        np.divide(s1, cnt, out=s1)
        tmp = s1 * s1
        tmp *= cnt
        s2 -= tmp
        del tmp
        cnt -= 1.0
        np.maximum(cnt, 1.0, out=cnt)  # single-point cells: s2 is exactly 0 already
        s2 /= cnt
        s2 *= self.q**2
        np.maximum(s2, 0.0, out=s2)
        mean = zq_min.astype(np.float64)
        mean += s1
        mean *= self.q
        mean += self.z0
        return mean, s2

    def fill_grids(self, grids: "CellGrids", kind: str, pct: float | None) -> None:
        """Every per-cell statistic in one pass over the sorted keys, a chunk of about
        CHUNK_POINTS keys (whole runs) at a time, written straight into ``grids``.

        The arithmetic is that of :meth:`mean_var`, :meth:`percentile` and :meth:`z_at`
        (which stay as the readable definitions; a test compares them), but no array of
        one value per cell is ever made: each chunk's keys stay in the cache while its
        count, min, max, mean, variance and percentile are taken, which is faster and
        keeps the streamed path's peak memory down."""
        M = self.starts.shape[0]
        n = self.key.shape[0]
        if M == 0:
            return
        first = np.searchsorted(self.starts, np.arange(0, n, CHUNK_POINTS), side="right") - 1
        bounds = np.append(np.unique(first), M)
        mask, q, z0 = self.mask, self.q, self.z0
        frac_p = None if pct is None else pct / 100.0
        for r0, r1 in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
            a = int(self.starts[r0])
            b = int(self.starts[r1]) if r1 < M else n
            st = self.starts[r0:r1] - a
            cn = self.counts[r0:r1]
            cells = self.cells[r0:r1]
            zq = self.key[a:b] & mask
            zq_min = zq[st]
            last = st + cn - 1
            zq_max = zq[last]
            d = zq - np.repeat(zq_min, cn)
            dz = d.astype(np.float64)
            del d
            s1 = np.add.reduceat(dz, st)
            np.multiply(dz, dz, out=dz)
            s2 = np.add.reduceat(dz, st)
            del dz
            cnt = cn.astype(np.float64)
            np.divide(s1, cnt, out=s1)
            tmp = s1 * s1
            tmp *= cnt
            s2 -= tmp
            cnt -= 1.0
            np.maximum(cnt, 1.0, out=cnt)
            s2 /= cnt
            s2 *= q**2
            np.maximum(s2, 0.0, out=s2)
            grids.var[cells] = s2
            grids.count[cells] = cn
            zmax = zq_max.astype(np.float64)
            zmax *= q
            zmax += z0
            grids.zmax[cells] = zmax
            if kind == "mean":
                mean = zq_min.astype(np.float64)
                mean += s1
                mean *= q
                mean += z0
                grids.E[cells] = mean
            elif kind == "max":
                grids.E[cells] = zmax
            elif kind == "min":
                zc = zq_min.astype(np.float64)
                zc *= q
                zc += z0
                grids.E[cells] = zc
            else:
                c1 = cn - 1
                r = c1 * frac_p
                rl = np.floor(r)
                np.subtract(r, rl, out=r)
                lo = rl.astype(np.int64)
                lo += st
                hi = lo + (lo < last)
                zl = zq[lo]
                zh = zq[hi]
                zh -= zl
                out = zl.astype(np.float64)
                r *= zh
                out += r
                out *= q
                out += z0
                grids.E[cells] = out

    def count_above(self, runs: np.ndarray, z_thr: np.ndarray) -> np.ndarray:
        """Number of points with z > z_thr in each of the given runs (cells)."""
        runs = np.asarray(runs, dtype=np.int64)
        t = np.floor((np.asarray(z_thr, dtype=np.float64) - self.z0) / self.q)
        out = self.counts[runs].copy()
        ok = t >= 0
        tq = np.minimum(t[ok], float(self.mask)).astype(np.int64)
        probe = (self.cells[runs[ok]] << self.zbits) | tq
        idx = np.searchsorted(self.key, probe, side="right")
        out[ok] = self.starts[runs[ok]] + self.counts[runs[ok]] - idx
        return out


def column_min_max(pts: np.ndarray, k: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Per-column min and max of an (N, 3) C-contiguous array (NaN propagates).

    The rows are viewed as (N / k, 3 k) so that the reduction runs over contiguous
    memory (``pts.min(axis=0)`` on (N, 3) and per-column reductions stride through it),
    then the k partial results per column are reduced."""
    pts = np.ascontiguousarray(pts)
    n = pts.shape[0]
    m = n // k * k
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    if m:
        v = pts[:m].reshape(-1, 3 * k)
        lo = v.min(axis=0).reshape(k, 3).min(axis=0)
        hi = v.max(axis=0).reshape(k, 3).max(axis=0)
    if m < n:
        lo = np.minimum(lo, pts[m:].min(axis=0))
        hi = np.maximum(hi, pts[m:].max(axis=0))
    return lo, hi


def grid_frame(pts, res, bounds, budget) -> tuple[float, float, int, int, dict]:
    """Grid origin and shape, and the finite/in-bounds counts.  Origin is snapped to a
    multiple of the resolution so that shifting the points by whole cells shifts only
    the origin."""
    n = pts.shape[0]
    nonfinite = 0
    lo = hi = None
    if bounds is None:
        # fast path: contiguous reductions (no temporaries); a NaN or inf shows up in
        # min/max, and only then is the finite mask built
        lo, hi = column_min_max(pts) if n else (np.full(3, np.nan), np.full(3, np.nan))
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            lo = np.full(3, np.inf)
            hi = np.full(3, -np.inf)
            for s in range(0, n, CHUNK_POINTS):
                blk = pts[s:s + CHUNK_POINTS]
                ok = np.isfinite(blk).all(axis=1)
                k = int(np.count_nonzero(ok))
                nonfinite += blk.shape[0] - k
                if k == 0:
                    continue
                if k < blk.shape[0]:
                    blk = blk[ok]
                lo = np.minimum(lo, blk.min(axis=0))
                hi = np.maximum(hi, blk.max(axis=0))
        if not np.all(np.isfinite(lo)):
            raise DegenerateInput(f"all {n:,} points are NaN or infinite")
    ox, oy, H, W = frame_from_extent(lo, hi, n, res, bounds, budget)
    return ox, oy, H, W, {"nonfinite": nonfinite, "z_lo": None if bounds is not None else float(lo[2]),
                          "z_hi": None if bounds is not None else float(hi[2])}


def frame_from_extent(lo, hi, n: int, res: float, bounds, budget: int) -> tuple[float, float, int, int]:
    """Origin and shape of the grid over points spanning ``lo``..``hi`` (or ``bounds``),
    checked against the memory budget (``n`` sort keys of 8 B plus the rasters)."""
    if bounds is None:
        inv = 1.0 / res
        ox = math.floor(lo[0] / res) * res
        oy = math.floor(lo[1] / res) * res
        if math.floor((lo[0] - ox) * inv) < 0:  # rounding put the snapped origin above lo
            ox -= res
        if math.floor((lo[1] - oy) * inv) < 0:
            oy -= res
        # the same arithmetic as bin_points, so the extreme points land inside
        W = int(math.floor((hi[0] - ox) * inv)) + 1
        H = int(math.floor((hi[1] - oy) * inv)) + 1
    else:
        try:
            x0, y0, x1, y1 = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise ConfigError(f"bounds must be (x_min, y_min, x_max, y_max), got {bounds!r}") from None
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
            raise ConfigError(f"bounds must be finite with x_max > x_min and y_max > y_min, got {bounds!r}")
        ox, oy = x0, y0
        W = int(math.ceil((x1 - x0) / res - 1e-9))
        H = int(math.ceil((y1 - y0) / res - 1e-9))
    cells = float(H) * float(W)
    need = cells * GRID_BYTES_PER_CELL + n * GRID_BYTES_PER_POINT
    if need > budget:
        raise InputTooLarge(
            f"a {res:g} m grid over these points is {H:,} x {W:,} = {cells:,.0f} cells, about "
            f"{need / 1024**2:,.0f} MiB with the sort keys, over the memory budget of "
            f"{budget / 1024**2:,.0f} MiB; use a coarser resolution, crop the cloud, or raise the "
            "budget")
    if H < 2 or W < 2:
        if H * W <= 1:
            raise DegenerateInput(f"all points fall in one {res:g} m cell: use a finer resolution")
        raise DegenerateInput(
            f"the points span only {H} x {W} cells of {res:g} m; a terrain needs at least 2 x 2: "
            "use a finer resolution")
    return ox, oy, H, W


class KeyMaker:
    """Turns chunks of points into sort keys for one grid frame and z range.

    ``zbits = min(52, 62 - ceil(log2(H W)))``, ``q = (z_hi - z_lo) / (2**zbits - 2)``.
    :meth:`keys` writes the keys of a chunk's finite, in-grid points into ``out`` and
    counts the others; the arithmetic is the same for every caller, so the in-memory and
    the streamed paths make identical keys from identical points."""

    def __init__(self, ox, oy, res, H, W, z_lo, z_hi, chunk: int = CHUNK_POINTS):
        self.ox, self.oy, self.res, self.H, self.W = float(ox), float(oy), float(res), int(H), int(W)
        cellbits = max(1, int(math.ceil(math.log2(max(2, H * W)))))
        self.zbits = min(52, 62 - cellbits)
        self.z0 = float(z_lo)
        zr = float(z_hi) - float(z_lo)
        self.q = zr / float((1 << self.zbits) - 2) if zr > 0 else 1.0
        self.inv_q = 1.0 / self.q
        self.inv_res = 1.0 / self.res
        self.zmask = (1 << self.zbits) - 1
        C = self.C = max(1, int(chunk))
        self._f = (np.empty(C), np.empty(C), np.empty(C))
        self._b = (np.empty(C, dtype=bool), np.empty(C, dtype=bool))
        self._i = (np.empty(C, dtype=np.int64), np.empty(C, dtype=np.int64))
        self.nonfinite = self.outside = 0

    def keys(self, pts: np.ndarray, out: np.ndarray) -> int:
        """Keys of the finite in-grid rows of ``pts`` (any length) into ``out[:k]``;
        returns k.  Rows are processed ``self.C`` at a time with reused buffers."""
        pos = 0
        for s in range(0, pts.shape[0], self.C):
            pos += self.keys_block(pts[s:s + self.C], out[pos:])
        return pos

    def keys_block(self, blk: np.ndarray, out: np.ndarray) -> int:
        """Keys of one block of at most ``self.C`` rows into ``out``; returns how many."""
        m = blk.shape[0]
        fx, fy, fz = self._f
        x, y, z = fx[:m], fy[:m], fz[:m]
        W, H, zbits = self.W, self.H, self.zbits
        with np.errstate(invalid="ignore"):
            np.subtract(blk[:, 0], self.ox, out=x)
            np.multiply(x, self.inv_res, out=x)
            np.floor(x, out=x)
            np.subtract(blk[:, 1], self.oy, out=y)
            np.multiply(y, self.inv_res, out=y)
            np.floor(y, out=y)
            np.subtract(blk[:, 2], self.z0, out=z)
            np.multiply(z, self.inv_q, out=z)
            np.rint(z, out=z)
            # valid: z finite (hence in 0..zmask), 0 <= col < W, 0 <= row < H; NaN fails all
            o, t = self._b[0][:m], self._b[1][:m]
            np.greater_equal(z, 0.0, out=o)
            np.less_equal(z, float(self.zmask), out=t)
            o &= t
            np.greater_equal(x, 0.0, out=t)
            o &= t
            np.less(x, float(W), out=t)
            o &= t
            np.greater_equal(y, 0.0, out=t)
            o &= t
            np.less(y, float(H), out=t)
            o &= t
        good = int(np.count_nonzero(o))
        if good < m:
            fin = int(np.count_nonzero(np.isfinite(blk).all(axis=1)))
            self.nonfinite += m - fin
            self.outside += fin - good
        np.multiply(y, float(W), out=y)
        y += x  # flat cell index, exact in float64 below 2**53
        if good == m:
            kk, zz = self._i[0][:m], self._i[1][:m]
            kk[:] = y
            zz[:] = z
            np.left_shift(kk, zbits, out=kk)
            np.bitwise_or(kk, zz, out=out[:m])
        else:
            kk = y[o].astype(np.int64)
            np.left_shift(kk, zbits, out=kk)
            kk |= z[o].astype(np.int64)
            out[:good] = kk
        return good

    def rows_of(self, pts: np.ndarray) -> np.ndarray:
        """Grid row of each finite in-grid point of ``pts`` (others dropped)."""
        with np.errstate(invalid="ignore"):
            r = np.floor((pts[:, 1] - self.oy) * self.inv_res)
            c = np.floor((pts[:, 0] - self.ox) * self.inv_res)
            ok = (r >= 0) & (r < self.H) & (c >= 0) & (c < self.W) & np.isfinite(pts[:, 2])
        return r[ok].astype(np.int64)

    def binned(self, key: np.ndarray) -> "Binned":
        """Sort ``key`` in place and find the runs (one per occupied cell)."""
        return Binned.from_keys(key, self.zbits, self.z0, self.q)


def bin_points(pts, ox, oy, res, H, W, z_lo=None, z_hi=None) -> tuple[Binned, dict]:
    """Sort keys for all finite in-bounds points (chunked, no (N, 3) temporaries)."""
    n = pts.shape[0]
    if z_lo is None or z_hi is None:
        z_lo, z_hi = np.inf, -np.inf
        for s in range(0, n, CHUNK_POINTS):
            z = pts[s:s + CHUNK_POINTS, 2]
            z = z[np.isfinite(z)]
            if z.size:
                z_lo, z_hi = min(z_lo, float(z.min())), max(z_hi, float(z.max()))
        if not math.isfinite(z_lo):
            raise DegenerateInput(f"all {n:,} points are NaN or infinite")
    km = KeyMaker(ox, oy, res, H, W, z_lo, z_hi, chunk=min(CHUNK_POINTS, max(n, 1)))
    key = np.empty(n, dtype=np.int64)
    pos = km.keys(pts, key)
    if pos < n:
        key.resize(pos, refcheck=False)  # in place: no second N-sized buffer
    if pos == 0:
        raise DegenerateInput("no finite point lies inside the grid bounds")
    binned = km.binned(key)
    return binned, {"nonfinite": km.nonfinite, "outside": km.outside, "in_grid": pos}


def parse_statistic(statistic) -> tuple[str, float | None]:
    if isinstance(statistic, (int, float)) and not isinstance(statistic, bool):
        pct = float(statistic)
    elif isinstance(statistic, str):
        s = statistic.strip().lower()
        if s in ("min", "max", "mean"):
            return s, None
        if s == "median":
            return "median", 50.0
        m = re.fullmatch(r"p(?:ercentile)?[_ ]?(\d+(?:\.\d*)?)", s)
        if not m:
            raise ConfigError(f"unknown statistic {statistic!r}; use min, max, mean, median, "
                              "pNN (a percentile such as p10) or a number 0..100")
        pct = float(m.group(1))
    else:
        raise ConfigError(f"statistic must be a name or a percentile, got {statistic!r}")
    if not (0.0 <= pct <= 100.0):
        raise ConfigError(f"percentile must be in 0..100, got {pct:g}")
    return f"p{pct:g}", pct


def check_resolution(resolution_m) -> float:
    """``resolution_m`` as a float > 0 or ConfigError: a finite real number (NumPy scalars
    count; strings such as ``"0.5"`` and ``bool`` do not, :func:`adp_ti.validation.is_real`)."""
    from ..validation import fmt, is_finite

    if not is_finite(resolution_m):
        raise ConfigError(f"resolution_m must be a finite number of metres > 0, got "
                          f"{fmt(resolution_m)} ({type(resolution_m).__name__})")
    res = float(resolution_m)
    if not res > 0:
        raise ConfigError(f"resolution_m must be finite and > 0, got {fmt(resolution_m)}")
    from ..model.terrain import MAX_RESOLUTION_M, MIN_RESOLUTION_M

    if not MIN_RESOLUTION_M <= res <= MAX_RESOLUTION_M:  # a Terrain's bounds (5e-324 overflowed)
        raise ConfigError(f"resolution_m must lie in {fmt(MIN_RESOLUTION_M)}..{fmt(MAX_RESOLUTION_M)} m "
                          f"(a Terrain's bounds), got {fmt(resolution_m)}; resolution is in metres")
    return res


@dataclass
class CellGrids:
    """Per-cell statistics on the full grid (flat, row-major H x W): the elevation
    statistic (float64, NaN where empty), count (int32), variance (float32, m^2) and the
    highest z (float64, -inf where empty; the within-cell obstacle test)."""

    H: int
    W: int
    E: np.ndarray
    count: np.ndarray
    var: np.ndarray
    zmax: np.ndarray

    @classmethod
    def empty(cls, H: int, W: int) -> "CellGrids":
        n = H * W
        return cls(H, W, np.full(n, np.nan), np.zeros(n, dtype=np.int32),
                   np.zeros(n, dtype=np.float32), np.full(n, -np.inf))

    def add(self, binned: Binned, kind: str, pct: float | None) -> None:
        """Write the statistics of ``binned``'s cells (each cell's points must all be in
        ``binned``: bands of whole rows are fine); see :meth:`Binned.fill_grids`."""
        binned.fill_grids(self, kind, pct)

    def rasters(self):
        """(E, count, var, zmax) as (H, W) views."""
        s = (self.H, self.W)
        return self.E.reshape(s), self.count.reshape(s), self.var.reshape(s), self.zmax.reshape(s)
