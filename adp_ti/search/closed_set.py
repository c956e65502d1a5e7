"""The closed set of one query: per-bin closed flag, opened flag, best g and best node,
addressed by stable *slots*.

* :class:`ChunkedBins` (the default): chunks of 4 x 4 cells x 8 headings allocated on
  first touch, found through a directory array on maps of up to 1 M chunks and a dict
  beyond, so memory grows with the bins a query touches, not with the map;
* :class:`DenseBins`: one entry per bin of the map, reusable across queries (flags are
  stamped with the query generation, so nothing is cleared between queries); the
  reference the chunked table is tested against.

Both keep the goal zone's finer bins in a small dense block of their own (``zone0`` on).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, InputTooLarge

#: Bytes one bin costs in a table: the closed and opened flags (int32), best g (float64)
#: and best node (int64).
BYTES_PER_BIN = 24


def check_bins(n_bins: int, what: str, fix: str) -> None:
    """Refuse a table of ``n_bins`` bins that would exceed the memory budget
    (:func:`adp_ti.io.common.memory_budget_bytes`, ``ADP_TI_MEMORY_BUDGET_MB``) with a
    one-line :class:`InputTooLarge` naming ``what`` needs them and ``fix``."""
    from ..io.common import memory_budget_bytes

    budget = memory_budget_bytes()
    need = int(n_bins) * BYTES_PER_BIN
    if need > budget:
        raise InputTooLarge(
            f"{what} would need {int(n_bins):,} bins ({need / 1024**3:,.1f} GiB), over the memory "
            f"budget of {budget / 1024**2:,.0f} MiB; {fix}, or raise the budget "
            "(ADP_TI_MEMORY_BUDGET_MB)")


class _BinsBase:
    """Per-bin closed flag, opened flag, best g and best node of one query, addressed by
    *slots* (stable integers; a slot never moves once its bin is touched).

    Slots ``zone0 .. zone0 + zone_bins`` are the goal zone's finer bins (a dense block,
    see :class:`BinGrid`); from ``_base`` on, chunks allocated on first touch (the chunked
    table's bins)."""

    _CELL_SHIFT, _YAW_SHIFT = 2, 3  # chunks of 4 x 4 cells x 8 headings
    CHUNK = 1 << (2 * _CELL_SHIFT + _YAW_SHIFT)

    def __init__(self, nx: int, ny: int, nyaw: int, zone0: int, zone_bins: int, reserve_chunks: int):
        self.nx, self.ny, self.nyaw = nx, ny, nyaw
        self.gen = 1  # the query generation: flags equal to it are this query's
        self.zone0, self.zone_bins = zone0, zone_bins
        self._base = zone0 + zone_bins
        self.index: dict = {}
        self.n_chunks = 0
        self._alloc_arrays(self._base + reserve_chunks * self.CHUNK)

    def _alloc_arrays(self, n):
        # zeros (calloc): pages are mapped when first touched, so a generous reserve
        # costs only the bins a search uses; best_node is read only for opened bins
        self.closed = np.zeros(n, dtype=np.int32)  # == gen: closed in this query
        self.opened = np.zeros(n, dtype=np.int32)  # == gen: opened in this query
        self.best_g = np.zeros(n, dtype=np.float64)
        self.best_node = np.zeros(n, dtype=np.int64)

    @property
    def allocated(self) -> int:
        return self._base + self.n_chunks * self.CHUNK

    @property
    def base(self) -> int:
        """The first slot of the chunks (the goal zone's bins end there)."""
        return self._base

    def reserve_chunks(self, k: int) -> None:
        """Room for ``k`` more chunks without a reallocation (the fused child scoring
        allocates chunks itself)."""
        self._grow(self.allocated + k * self.CHUNK)

    def _grow(self, need=None):
        need = self.allocated if need is None else need
        if need <= self.closed.shape[0]:
            return
        n = max(need, self._base + 4 * (self.closed.shape[0] - self._base))
        old = (self.closed, self.opened, self.best_g, self.best_node)
        self._alloc_arrays(n)
        m = old[0].shape[0]
        self.closed[:m], self.opened[:m], self.best_g[:m], self.best_node[:m] = old

    def chunk_slots(self, ix, iy, iyaw, ncx, nyg):
        """Slots of bins (ix, iy, iyaw) of a grid ``ncx`` chunks wide with ``nyg`` heading
        groups, chunks found through the dict."""
        key, local = self._key_local(ix, iy, iyaw, ncx, nyg)
        uniq, inv = np.unique(key, return_inverse=True)
        index = self.index
        ids = []
        for k in uniq.tolist():
            c = index.get(k)
            if c is None:
                c = index[k] = self.n_chunks
                self.n_chunks += 1
            ids.append(c)
        self._grow()
        return self._base + np.asarray(ids, dtype=np.int64)[inv.ravel()] * self.CHUNK + local

    @classmethod
    def _key_local(cls, ix, iy, iyaw, ncx, nyg):
        """(chunk key, bin index inside the chunk) of bins (ix, iy, iyaw) on a grid
        ``ncx`` chunks wide with ``nyg`` heading groups."""
        cs, ys = cls._CELL_SHIFT, cls._YAW_SHIFT
        key = ((iy >> cs) * ncx + (ix >> cs)) * nyg + (iyaw >> ys)
        cm, ym = (1 << cs) - 1, (1 << ys) - 1
        return key, ((((iy & cm) << cs) | (ix & cm)) << ys) | (iyaw & ym)


class DenseBins(_BinsBase):
    """One entry per bin of the map (nx * ny * nyaw, 24 bytes each): memory grows with the
    map.  Reusable: :meth:`new_query` starts a query without clearing anything (flags are
    stamped with the query generation), so a planner keeps one for its one-at-a-time
    queries (``closed_set="dense"``, and ``"auto"`` from the second query on small
    maps), where it is a little faster than the chunked table; it is also the reference
    of :class:`ChunkedBins` (same decisions, tests)."""

    MAX_BINS = 60_000_000

    def __init__(self, nx, ny, nyaw, zone_bins: int = 0):
        n = nx * ny * nyaw
        if n > self.MAX_BINS:
            raise ConfigError(
                f"the dense closed set would need {n:,} bins (> {self.MAX_BINS:,}); use "
                "closed_set='chunked' (the default) for a map this large")
        check_bins(n + zone_bins, "the dense closed set",
                   "use closed_set='chunked' (the default), a coarser bin_size_m or fewer heading_bins")
        # the goal zone's block follows the map's bins
        super().__init__(nx, ny, nyaw, zone0=n, zone_bins=zone_bins, reserve_chunks=0)

    def slots(self, ix, iy, iyaw):
        return (iy * self.nx + ix) * self.nyaw + iyaw

    def new_query(self, zone_bins: int = 0) -> "DenseBins":
        """Start a query whose goal zone has ``zone_bins`` bins (nothing is cleared)."""
        self.gen += 1
        if zone_bins > self.zone_bins:  # a larger zone than any before: a fresh table
            self.zone_bins = zone_bins
            self._base = self.zone0 + zone_bins
            self._alloc_arrays(self._base)
        return self


class ChunkedBins(_BinsBase):
    """Bins in chunks of 4 x 4 cells x 8 heading bins (128 bins), allocated when a bin of
    the chunk is first touched and found through a directory array (maps of up to
    ``DIRECTORY_MAX`` chunks) or a dict keyed by chunk: memory grows with the bins the
    search touches, and on large maps nothing scales with the map."""

    #: Maps with at most this many chunks find them through a directory array (4 bytes
    #: a chunk, 1/32 byte a bin: 135 kB on the paper maps) instead of the dict.
    DIRECTORY_MAX = 1 << 20

    def __init__(self, nx, ny, nyaw, zone_bins: int = 0):
        # the goal zone's block first, then the chunks; a small first reserve that grows
        # 4x at a time: a fresh multi-megabyte reserve per query was zero-filled (the
        # allocator reuses freed heap memory) and cost ~1 ms a query
        super().__init__(nx, ny, nyaw, zone0=0, zone_bins=zone_bins, reserve_chunks=256)
        self.ncx = -(-nx // (1 << self._CELL_SHIFT))
        self.nyg = -(-nyaw // (1 << self._YAW_SHIFT))
        n_keys = self.ncx * -(-ny // (1 << self._CELL_SHIFT)) * self.nyg
        self._dir = np.full(n_keys, -1, dtype=np.int32) if n_keys <= self.DIRECTORY_MAX else None

    @property
    def directory(self):
        """The chunk directory (int32, -1 for a chunk not allocated), or None on maps
        beyond ``DIRECTORY_MAX`` chunks (a dict then)."""
        return self._dir

    def slots(self, ix, iy, iyaw):
        d = self._dir
        if d is None:
            return self.chunk_slots(ix, iy, iyaw, self.ncx, self.nyg)
        key, local = self._key_local(ix, iy, iyaw, self.ncx, self.nyg)
        c = d[key]
        new = c < 0
        if new.any():  # first touch: number the new chunks in the order first touched
            fresh, first = np.unique(key[new], return_index=True)
            fresh = fresh[np.argsort(first)]
            d[fresh] = self.n_chunks + np.arange(fresh.size, dtype=np.int32)
            self.n_chunks += fresh.size
            self._grow()
            c = d[key]
        return self._base + c.astype(np.int64) * self.CHUNK + local


class BinGrid:
    """The bins of one query: (ix, iy, iyaw) cells of ``bin_size_m`` (default ``step_m``,
    the primitives' sub-step: metres of the vehicle's motion, not of the grid) and ``heading_bins`` headings, and around the goal a **goal zone** of
    finer bins (half the goal tolerance wide, no wider in heading than its angle, out to
    the tolerance + 2 bin diagonals), so that a bin lies wholly inside the tolerance and
    a search reaches the goal by itself, with or without analytic shots.  ``bins`` (a
    :class:`ChunkedBins` or :class:`DenseBins`) holds the per-bin state; the searches of
    one query (the A* and its reachability floods) bin alike."""

    def __init__(self, terrain, options, goal_local, make_bins=None, *, step_m: float):
        import math

        self.res_xy = options.bin_size_m or step_m
        x0, x1, y0, y1 = terrain.extent_m
        self.nx = max(1, int(math.ceil((x1 - x0) / self.res_xy)))
        self.ny = max(1, int(math.ceil((y1 - y0) / self.res_xy)))
        self.nyaw = options.heading_bins
        self.inv_xy = 1.0 / self.res_xy
        self.yaw_scale = self.nyaw / (2 * math.pi)
        self.goal = tuple(float(v) for v in goal_local)
        zb = min(self.res_xy, 0.5 * options.goal_tolerance_m)
        self.z_inv = 1.0 / zb
        self.z_nyaw = max(self.nyaw, int(math.ceil(2 * math.pi / options.goal_tolerance_rad)))
        self.z_yaw_scale = self.z_nyaw / (2 * math.pi)
        r = options.goal_tolerance_m + 2.0 * math.sqrt(2.0) * self.res_xy
        self.zone_r2 = r * r
        # the zone's bins: a dense block over the cells of its bounding square, aligned
        # with the map's origin (cell i covers [i zb, (i + 1) zb))
        self.z_ox, self.z_oy = math.floor((self.goal[0] - r) * self.z_inv), math.floor((self.goal[1] - r) * self.z_inv)
        self.z_nx = math.floor((self.goal[0] + r) * self.z_inv) - self.z_ox + 1
        self.z_ny = math.floor((self.goal[1] + r) * self.z_inv) - self.z_oy + 1
        zone_bins = self.z_nx * self.z_ny * self.z_nyaw
        check_bins(zone_bins, f"the goal zone ({r:.4g} m around the goal in bins {zb:.3g} m and "
                              f"{360.0 / self.z_nyaw:.3g} deg wide: half goal_tolerance_m, at most goal_tolerance_rad)",
                   "use a larger goal_tolerance_m or goal_tolerance_rad, or a smaller bin_size_m")
        # make_bins(nx, ny, nyaw, zone_bins) -> the table (default: a chunked one of its own)
        self.bins = (make_bins or ChunkedBins)(self.nx, self.ny, self.nyaw, zone_bins)
        self.z_base = self.bins.zone0
        #: the squared radius beyond which a pose is surely out of the zone (:meth:`sure`)
        rs = r + self.ZONE_MARGIN
        self.sure_zone_r2 = rs * rs

    #: How far (m) beyond the goal zone's radius a pose lies for its bin to be a map bin
    #: for sure.
    ZONE_MARGIN = 0.05

    def sure(self, x, y, yaw, margin: float) -> np.ndarray:
        """Where flat map-local poses lie ``margin`` (m, rad) or more clear of their bins'
        edges and outside the goal zone's finer bins, so that the same pose computed
        another way to within ``margin`` (the float32 kernel's end pose against a float64
        prediction) has the same bin."""
        fx, fy = x * self.inv_xy, y * self.inv_xy
        fa = (yaw + np.pi) * self.yaw_scale
        ok = (np.abs(fx - np.rint(fx)) >= margin * self.inv_xy) & (np.abs(fy - np.rint(fy)) >= margin * self.inv_xy)
        ok &= np.abs(fa - np.rint(fa)) >= margin * self.yaw_scale
        ok &= (x - self.goal[0]) ** 2 + (y - self.goal[1]) ** 2 > self.sure_zone_r2
        return ok

    def slots(self, xl, yl, yaw):
        """Slots of map-local poses (vectorised; poses on the map).  Poses in the goal
        zone get the zone's finer bins."""
        xl, yl, yaw = np.asarray(xl), np.asarray(yl), np.asarray(yaw)
        # np.minimum / np.maximum: np.clip costs ~9 us a call (numpy 2), this runs per launch
        ix = np.minimum(np.maximum((xl * self.inv_xy).astype(np.int64), 0), self.nx - 1)
        iy = np.minimum(np.maximum((yl * self.inv_xy).astype(np.int64), 0), self.ny - 1)
        iyaw = ((yaw + np.pi) * self.yaw_scale).astype(np.int64) % self.nyaw
        out = self.bins.slots(ix, iy, iyaw)
        zone = (xl - self.goal[0]) ** 2 + (yl - self.goal[1]) ** 2 <= self.zone_r2
        if zone.any():
            zx = np.minimum(np.maximum(np.floor(xl[zone] * self.z_inv).astype(np.int64) - self.z_ox, 0), self.z_nx - 1)
            zy = np.minimum(np.maximum(np.floor(yl[zone] * self.z_inv).astype(np.int64) - self.z_oy, 0), self.z_ny - 1)
            zyaw = ((yaw[zone] + np.pi) * self.z_yaw_scale).astype(np.int64) % self.z_nyaw
            out[zone] = self.z_base + (zy * self.z_nx + zx) * self.z_nyaw + zyaw
        return out
