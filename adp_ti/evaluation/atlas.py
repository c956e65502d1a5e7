"""The kernels' copy of a tiled terrain: an atlas of tiles that grows with the search.

A :class:`~adp_ti.model.tiled.TiledTerrain` is never uploaded whole.  The Taichi
evaluator keeps an **atlas**, a ``(slots, N_LAYERS, T + 1, T + 1)`` float32 array whose
slots each hold the seven kernel layers of one map tile (heights relative to the
reference level, blocked codes, obstacle distance, uncertainty and the clearance-bound
plane and rise), plus one row and one column of the neighbouring tiles so that the four
corners of every bilinear lookup lie in one slot.  A **page table** in the parameter
table maps each map tile to its slot; slot 0 is a sentinel of unknown terrain (a pose
over a tile never loaded is rejected, never accepted).

Before each launch the evaluator asks :meth:`Atlas.ensure` for the tiles within reach of
the launch's poses (a primitive's length plus the body's reach): present tiles cost one
bounding-box test; missing ones are made (from the terrain's tile cache), written into
free slots and paged in.  Slots grow by half (at least 8) up to the budget; past it the least
recently used tiles not needed by the launch are evicted.  The kernels read a paged
cell at the same map coordinates as a dense one, so the two give bit-identical results
(``tests/test_tiled.py``).

[choice] An atlas with a page table rather than a re-centred dense window: a window
holding a 7 km diagonal query's corridor is the corridor's bounding box (27 M cells at
1 m, ~770 MB), where the tiles the search touches are a tenth of it; and a window that
moves thrashes when the open set spans the map (floods, escalations).  A lookup pays a
shift, a mask and one page-table read.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputTooLarge
from ..kernels import layout as lay

#: Slots of a new atlas (grown by half, at least 8, up to the budget).
INITIAL_SLOTS = 16


class Atlas:
    """The paged terrain of one evaluator (see the module docstring)."""

    def __init__(self, evaluator, terrain, z_ref: float, radius_m: float, bound, method: str):
        """``bound``: the evaluator's clearance-bound function (its
        ``clearance_bound_layers_fast``), run on each tile with ``method``, the one the
        whole map would use; both handed over by the evaluator, which this module does
        not import (it makes the atlas)."""
        self.ev = evaluator
        self.bound = bound
        self.t = terrain
        self.z_ref = float(z_ref)
        self.radius_m = float(radius_m)
        self.T = terrain.tile
        self.sh = terrain.tile_shift
        self.nty, self.ntx = terrain.n_tiles
        self.slot_bytes = lay.N_LAYERS * (self.T + 1) ** 2 * 4
        self.budget_bytes = terrain.atlas_budget_bytes
        self.max_slots = max(2, self.budget_bytes // self.slot_bytes)
        if self.max_slots < 5:
            raise InputTooLarge(
                f"the kernels' atlas holds {self.max_slots} tiles of {self.T} x {self.T} cells in "
                f"{self.budget_bytes / 1024**2:,.1f} MiB (TiledTerrain(atlas_mb=)); a launch "
                "may need 4 and a sentinel: raise the budget (ADP_TI_TILE_CACHE_MB) or use smaller tiles")
        self.slot_of = np.zeros((self.nty, self.ntx), dtype=np.int32)  # 0: not loaded
        self.loaded = np.zeros((self.nty, self.ntx), dtype=bool)
        self.bounded = np.zeros((self.nty, self.ntx), dtype=bool)  # its bound layers made
        self.tile_at = [(-1, -1)]  # slot -> tile (slot 0: the sentinel)
        self.last_use = np.zeros(1, dtype=np.int64)  # slot -> the launch clock of its last use
        self.clock = 0
        self.free: list[int] = []
        self.stats = {"tiles_paged": 0, "tiles_bounded": 0, "tiles_evicted": 0, "grows": 0,
                      "time_s": 0.0}
        res = terrain.resolution_m
        # the clearance-bound layers of a tile need this many cells of heights around it
        sigma = max(1.0, 0.5 * self.radius_m / res)
        self.halo = int(4.0 * sigma + 0.5) + 2 + int(math.ceil(self.radius_m / res)) + 1
        self.method = method
        self.arr = None

    # ---- the page table in the parameter table ----------------------------------------------
    def params(self, prm: np.ndarray, tail_len: int) -> np.ndarray:
        """The page-table slots of ``prm`` filled and the page table's entries (all 0)."""
        prm[lay.K_TSH] = self.sh
        prm[lay.K_NTX] = self.ntx
        prm[lay.K_OFF_PAGE] = lay.N_PARAMS + tail_len
        return np.zeros(self.nty * self.ntx, dtype=np.float64)

    def allocate(self, ti):
        """The atlas ndarray with its sentinel slot (called once, by the evaluator)."""
        self.arr = ti.ndarray(ti.f32, shape=(INITIAL_SLOTS, lay.N_LAYERS, self.T + 1, self.T + 1))
        self.free = list(range(INITIAL_SLOTS - 1, 0, -1))
        self.tile_at = [(-1, -1)] * INITIAL_SLOTS
        self.last_use = np.zeros(INITIAL_SLOTS, dtype=np.int64)
        self._put(0, _sentinel(self.T))
        return self.arr

    # ---- coverage -----------------------------------------------------------------------
    def _spans(self, x, y, reach_m: float):
        """Per point, the tile rows and columns within ``reach_m`` (clipped to the map)."""
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        span = self.T * self.t.resolution_m
        lo_j = np.clip(np.floor((x - reach_m) / span), 0, self.ntx - 1).astype(np.int64)
        hi_j = np.clip(np.floor((x + reach_m) / span), 0, self.ntx - 1).astype(np.int64)
        lo_i = np.clip(np.floor((y - reach_m) / span), 0, self.nty - 1).astype(np.int64)
        hi_i = np.clip(np.floor((y + reach_m) / span), 0, self.nty - 1).astype(np.int64)
        return lo_i, hi_i, lo_j, hi_j

    def _resident(self, lo_i, hi_i, lo_j, hi_j, bound: bool) -> bool:
        """True (and the tiles' use stamped) when the bounding box of the spans is loaded
        (with its bound layers, when ``bound``)."""
        a0, a1, b0, b1 = lo_i.min(), hi_i.max(), lo_j.min(), hi_j.max()
        box = (slice(a0, a1 + 1), slice(b0, b1 + 1))
        if (self.bounded if bound else self.loaded)[box].all():
            self.last_use[self.slot_of[box]] = self.clock
            return True
        return False

    @staticmethod
    def _needed(lo_i, hi_i, lo_j, hi_j) -> set:
        need = set()
        for di in range(int((hi_i - lo_i).max()) + 1):
            for dj in range(int((hi_j - lo_j).max()) + 1):
                ii, jj = lo_i + di, lo_j + dj
                ok = (ii <= hi_i) & (jj <= hi_j)
                need.update(zip(ii[ok].tolist(), jj[ok].tolist()))
        return need

    def ranges(self, x, y, reach_m: float, room: int = 0, bound: bool = False) -> list[tuple[int, int]]:
        """Split the points (x, y) into consecutive ranges whose tiles (within
        ``reach_m``) fit in the atlas at once, ``room`` slots spare; usually one range,
        ``[(0, n)]``, already resident.  The caller pages each range in (:meth:`ensure`) before
        launching on it."""
        n = int(np.size(x))
        if n == 0:
            return []
        self.clock += 1
        spans = self._spans(x, y, reach_m)
        if self._resident(*spans, bound):
            return [(0, n)]
        cap = self.max_slots - 1 - room
        need = self._needed(*spans)
        if len(need) <= cap:
            self._page_in(need, bound)
            return [(0, n)]
        lo_i, hi_i, lo_j, hi_j = (a.tolist() for a in spans)
        out, start, cur = [], 0, set()
        for k in range(n):
            tiles = {(i, j) for i in range(lo_i[k], hi_i[k] + 1) for j in range(lo_j[k], hi_j[k] + 1)}
            if len(tiles) > cap:
                raise InputTooLarge(
                    f"one pose reads {len(tiles)} terrain tiles, more than the kernels' atlas holds "
                    f"({cap} in {self.budget_bytes / 1024**2:,.1f} MiB, TiledTerrain(atlas_mb=)); "
                    "raise ADP_TI_TILE_CACHE_MB or use larger tiles")
            if k > start and len(cur | tiles) > cap:
                out.append((start, k))
                start, cur = k, set()
            cur |= tiles
        out.append((start, n))
        return out

    def ensure(self, x, y, reach_m: float, bound: bool = False) -> None:
        """Make every tile within ``reach_m`` of the map-local points (x, y) resident
        (they must fit: see :meth:`ranges`), with the clearance-bound layers when
        ``bound`` (the primitive kernels' fast path reads them; the path and soft-wall
        kernels do not, and a tile without them reads a rise bound of 1e6 m, which sends
        any pose to the exact clearance)."""
        if not np.size(x):
            return
        self.clock += 1
        spans = self._spans(x, y, reach_m)
        if not self._resident(*spans, bound):
            self._page_in(self._needed(*spans), bound)

    def _page_in(self, need: set, bound: bool = False) -> None:
        import time

        t0 = time.perf_counter()
        missing = [k for k in need if not self.loaded[k]]
        if len(need) + 1 > self.max_slots:  # the callers split launches (ranges) first
            raise InputTooLarge(
                f"one launch needs {len(need)} terrain tiles, more than the kernels' atlas holds "
                f"({self.max_slots - 1} in {self.budget_bytes / 1024**2:,.1f} MiB, TiledTerrain(atlas_mb=)"
                "); raise ADP_TI_TILE_CACHE_MB")
        for k in need:
            if self.loaded[k]:
                s = self.slot_of[k]
                self.last_use[s] = self.clock
                if bound and not self.bounded[k]:
                    self._put(s, self._tile_block(*k, bound=True))
                    self.bounded[k] = True
                    self.stats["tiles_bounded"] += 1
        changed = False
        for k in missing:
            s = self._free_slot(need)
            self._put(s, self._tile_block(*k, bound=bound))
            self.slot_of[k] = s
            self.loaded[k] = True
            self.bounded[k] = bound
            self.tile_at[s] = k
            self.last_use[s] = self.clock
            self.stats["tiles_paged"] += 1
            self.stats["tiles_bounded"] += int(bound)
            changed = True
        if changed:
            self.ev._upload_pages()
        self.stats["time_s"] += time.perf_counter() - t0

    def page_table(self) -> np.ndarray:
        return self.slot_of.ravel().astype(np.float64)

    def _free_slot(self, need: set) -> int:
        if self.free:
            return self.free.pop()
        n = self.arr.shape[0]
        if n < self.max_slots:
            self._grow(min(n + max(8, n // 2), self.max_slots))
            return self.free.pop()
        # evict the least recently used tile that this launch does not need
        for s in (np.argsort(self.last_use[1:n], kind="stable") + 1).tolist():
            k = self.tile_at[s]
            if k not in need:
                self.loaded[k] = False
                self.bounded[k] = False
                self.slot_of[k] = 0
                self.tile_at[s] = (-1, -1)
                self.stats["tiles_evicted"] += 1
                return s
        raise InputTooLarge("the kernels' atlas is full of tiles this launch needs; raise "
                            "ADP_TI_TILE_CACHE_MB")  # unreachable: checked in _page_in

    def _grow(self, n_new: int) -> None:
        from ..kernels import prep

        from . import runtime

        ti = runtime.ensure_initialised()
        old = self.arr
        new = ti.ndarray(ti.f32, shape=(n_new, lay.N_LAYERS, self.T + 1, self.T + 1))
        prep.kernel_copy_slots(old, new, old.shape[0])
        n_old = old.shape[0]
        self.free.extend(range(n_new - 1, n_old - 1, -1))
        self.tile_at.extend([(-1, -1)] * (n_new - n_old))
        self.last_use = np.concatenate([self.last_use, np.zeros(n_new - n_old, dtype=np.int64)])
        self.arr = new
        self.stats["grows"] += 1
        self.ev._rebind_terrain(new)

    def _put(self, slot: int, block: np.ndarray) -> None:
        from ..kernels import prep

        prep.kernel_put_slot(self.arr, slot, np.ascontiguousarray(block, dtype=np.float32))

    # ---- one tile's kernel layers ---------------------------------------------------------
    def _tile_block(self, ti_: int, tj: int, bound: bool = True) -> np.ndarray:
        """(N_LAYERS, T + 1, T + 1) float32: the kernel layers of tile (ti, tj) and one
        row and column beyond it (edge values repeated past the map's edge); without
        ``bound`` the clearance-bound layers read a plane of slope 0 and a rise of 1e6 m
        (nothing is decided by them)."""
        t, T = self.t, self.T
        H, W = t.shape
        i0, j0 = ti_ * T, tj * T
        i1, j1 = min(i0 + T + 1, H), min(j0 + T + 1, W)
        h = self.halo if bound else 0
        a0, a1, b0, b1 = max(0, i0 - h), min(H, i1 + h), max(0, j0 - h), min(W, j1 + h)
        z = np.subtract(t.window("elevation_filled", a0, a1, b0, b1), np.float32(self.z_ref),
                        dtype=np.float32)
        if bound:
            gx, gy, rdev = self.bound(z, t.resolution_m, self.radius_m, method=self.method)
        else:
            gx = gy = np.zeros_like(z)
            rdev = np.full_like(z, 1.0e6)
        core = (slice(i0 - a0, i1 - a0), slice(j0 - b0, j1 - b0))
        block = np.empty((lay.N_LAYERS, T + 1, T + 1), dtype=np.float32)
        parts = {
            lay.L_ELEV: z[core], lay.L_BLOCKED: t.window("blocked", i0, i1, j0, j1),
            lay.L_DIST: t.window("obstacle_distance_m", i0, i1, j0, j1),
            lay.L_UNC: t.window("uncertainty", i0, i1, j0, j1),
            lay.L_GX: gx[core], lay.L_GY: gy[core], lay.L_RDEV: rdev[core],
        }
        h1, w1 = i1 - i0, j1 - j0
        for layer, a in parts.items():
            block[layer, :h1, :w1] = a
            if h1 < T + 1:
                block[layer, h1:, :w1] = a[-1:, :]
            if w1 < T + 1:
                block[layer, :, w1:] = block[layer, :, w1 - 1:w1]
        return block


def _sentinel(T: int) -> np.ndarray:
    """Slot 0: unknown terrain everywhere (blocked code 2, distance 0)."""
    b = np.zeros((lay.N_LAYERS, T + 1, T + 1), dtype=np.float32)
    b[lay.L_BLOCKED] = 2.0
    b[lay.L_RDEV] = 1.0e6
    return b

