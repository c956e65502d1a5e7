"""The Taichi evaluator: the hot path of the planner.

``Evaluator(terrain, vehicle, primitives, cost_params)`` uploads the terrain once
(heights relative to a reference level, coordinates relative to the map origin, so
float32 keeps millimetres on UTM-sized maps) and then answers, with one kernel launch
and one read-back per call:

* :meth:`Evaluator.evaluate` — B parent states x all P primitives;
* :meth:`Evaluator.evaluate_path` — any pose sequence (M, 3).

This module and ``adp_ti.kernels`` are the only importers of Taichi.
"""

from __future__ import annotations

import math

import numpy as np

from . import runtime
from ..model.costs import N_COSTS, cost_param_values
from ..model.path import Path
from .base import EvaluatorBase, PrimitiveBatch
from ..model.geometry import to_world
from ..kernels import layout as lay

#: Below this many (parent, primitive) pairs the serial kernel is used: on the 2-core CI
#: machine the parallel launch lost at the sizes below this (docs/design.md).
SERIAL_BELOW = 2048
#: Below this many poses the serial path kernel is used: the analytic shot's candidate
#: groups (up to ~1,000 poses) stay serial, so a single query never loads the parallel
#: path kernel (a load once per process).
SERIAL_PATH_BELOW = 1024


class Evaluator(EvaluatorBase):
    """Batched primitive and path evaluation in Taichi (float32).

    Args:
        terrain: the :class:`~adp_ti.Terrain`.
        vehicle: a :class:`~adp_ti.Vehicle` (default: the default UGV).
        primitives: a :class:`~adp_ti.PrimitiveTable` (default preset ``default``).
        cost_params: :class:`~adp_ti.CostParams`.
        clearance_spacing_m: underbody sample spacing (default and maximum: the
            terrain resolution).
        arch, threads: passed to :func:`adp_ti.evaluation.runtime.configure` before the first
            kernel runs (``cpu`` default, ``gpu`` when asked).
        fast_launch: after :meth:`warm_up`, launch the primitive kernels through
            :class:`_FastLaunch` on the CPU (self-checked; False = always Taichi's call).
    """


    def __init__(self, terrain, vehicle=None, primitives=None, cost_params=None,
                 clearance_spacing_m=None, arch: str | None = None, threads: int | None = None,
                 fast_launch: bool = True, *, _checked: bool = False):
        super().__init__(terrain, vehicle, primitives, cost_params, clearance_spacing_m,
                         _checked=_checked)
        v = self.vehicle
        # Every bilinear corner under the underbody lies within this radius of the centre
        # of the cell holding the vehicle centre: underbody half-diagonal + the centre's
        # offset in its cell (res / sqrt 2) + a bilinear square's diagonal (res sqrt 2).
        half_len = 0.5 * v.wheelbase_m + max(v.front_overhang_m, v.rear_overhang_m)
        self.clearance_bound_radius_m = (math.hypot(half_len, v.underbody_half_width_m)
                                         + 1.5 * math.sqrt(2.0) * terrain.resolution_m)
        if arch is not None or threads is not None:
            runtime.configure(arch=arch, threads=threads)
        ti = runtime.ensure_initialised()
        from ..kernels import evaluate as kern

        self._kern = kern
        t, v, cp = self.terrain, self.vehicle, self.cost_params
        H, W = t.shape
        from ..model.tiled import TiledTerrain
        from ..model.tiles import median_level

        #: the paged form (an atlas of tiles, adp_ti.evaluation.atlas) for a tiled terrain
        self.paged = isinstance(t, TiledTerrain)
        # the reference level: a float32 value (so that float32 differences are exact
        # roundings) near the map's median
        self.z_ref = t.reference_level() if self.paged else median_level(t.elevation_filled)
        haz = t.hazard_array()
        if haz.shape[0]:
            haz = haz.copy()
            haz[:, 0] -= self.origin[0]
            haz[:, 1] -= self.origin[1]
        prims = np.stack([self.primitives.steer_rad, self.primitives.gear.astype(np.float64)], 1)
        prm = np.zeros(lay.N_PARAMS, dtype=np.float64)
        prm[lay.K_RES] = t.resolution_m
        prm[lay.K_H], prm[lay.K_W] = H, W
        prm[lay.K_L], prm[lay.K_T] = v.wheelbase_m, v.track_m
        prm[lay.K_K], prm[lay.K_L0] = v.spring_stiffness_n_per_m, v.spring_free_length_m
        prm[lay.K_S], prm[lay.K_ZM], prm[lay.K_E] = v.weight_n, v.com_height_m, v.underbody_offset_m
        prm[lay.K_CF], prm[lay.K_CR] = v.front_overhang_m, v.rear_overhang_m
        prm[lay.K_HALFW] = 0.5 * v.width_m
        prm[lay.K_COLL_R], prm[lay.K_COLL_HW] = v.collision_half_length_m, v.collision_half_width_m
        prm[lay.K_MAXP], prm[lay.K_MAXR] = v.max_pitch_rad, v.max_roll_rad
        prm[lay.K_COST_PARAMS] = cost_param_values(cp)  # the cost block, in CostParams order
        prm[lay.K_DS], prm[lay.K_NSUB] = self.step_m, self.n_sub
        prm[lay.K_NUB] = self.underbody.shape[0]
        g = self.underbody_grid
        prm[lay.K_UB_NU], prm[lay.K_UB_NV] = g["nu"], g["nv"]
        prm[lay.K_UB_U0], prm[lay.K_UB_DU] = g["u0"], g["du"]
        prm[lay.K_UB_V0], prm[lay.K_UB_DV] = g["v0"], g["dv"]
        prm[lay.K_NHAZ] = haz.shape[0]
        prm[lay.K_NPRIM] = self.n_primitives
        prm[lay.K_OFF_HAZ] = lay.N_PARAMS
        prm[lay.K_OFF_PRIM] = lay.N_PARAMS + haz.size
        tail = [haz.ravel(), prims.ravel()]
        prm[lay.K_OFF_PAGE] = lay.N_PARAMS + haz.size + prims.size
        if self.paged:
            from .atlas import Atlas

            radius = self.clearance_bound_radius_m
            self._atlas = Atlas(self, t, self.z_ref, radius, bound=clearance_bound_layers_fast,
                                method=bound_method(t.shape, t.resolution_m, radius))
            tail.append(self._atlas.params(prm, haz.size + prims.size))
        self._tab_host = np.concatenate([prm, *tail]).astype(np.float32)
        #: how far from a parent (map-local rear-axle point) a launch reads terrain: a
        #: primitive's length plus the body's reach (the paged form's coverage test)
        self.body_reach_m = body_reach_m(v, t.resolution_m)
        self.primitive_reach_m = self.n_sub * self.step_m + self.body_reach_m

        def upload(arr):
            nd = ti.ndarray(ti.f32, shape=arr.shape)
            nd.from_numpy(np.ascontiguousarray(arr, dtype=np.float32))
            return nd

        if self.paged:
            self._terr = self._atlas.allocate(ti)
        else:
            terr = np.empty((lay.N_LAYERS, H, W), dtype=np.float32)
            np.subtract(t.elevation_filled, np.float32(self.z_ref), out=terr[lay.L_ELEV], dtype=np.float32)
            terr[lay.L_BLOCKED] = t.blocked
            terr[lay.L_DIST] = t.obstacle_distance_m
            terr[lay.L_UNC] = t.uncertainty
            terr[lay.L_GX], terr[lay.L_GY], terr[lay.L_RDEV] = clearance_bound_layers_fast(
                terr[lay.L_ELEV], t.resolution_m, self.clearance_bound_radius_m)
            self._terr = upload(terr)
            del terr
        self._tab = upload(self._tab_host)
        self._fields = (self._terr, self._tab)
        self._fast: dict = {}  # serial? -> _FastLaunch (see warm_up)
        # the serial kernels are a CPU device; a GPU always gets the parallel ones
        self._on_cpu = runtime.info()["arch"] in runtime.CPU_ARCH_NAMES
        self.fast_launch = fast_launch
        self._parents_buf = np.zeros((0, lay.PARENT_IN), dtype=np.float32)
        self._out_buf = np.zeros((0, self.n_primitives, lay.PRIM_OUT), dtype=np.float32)
        self.launches = 0
        self.fast_launch_failures: list[str] = []  # self-checks that failed (see warm_up)
        self._checked: set = set()  # kernels whose fast launch was self-checked

    def warm_up(self) -> None:
        """Launch the kernel variants that a query uses (compilation, or the offline
        cache's load) and enable their fast launch where its self-check passes: the
        serial primitive kernel and both path kernels.  The parallel primitive kernel
        (batches of 2,048 pairs and more: the batch engines) loads and self-checks on its
        first use, so that a single query does not wait for its load.  The
        planner calls this on construction."""
        self.evaluate_packed(np.zeros((1, lay.PARENT_IN), dtype=np.float32))
        self.evaluate_path(np.zeros((1, 3)))

    def _fast_cases(self):
        k = self._kern
        n_big = max(SERIAL_BELOW // self.n_primitives + 1, 1)
        return {
            True: (k.kernel_evaluate_primitives_serial, 2, lay.PARENT_IN, (self.n_primitives, lay.PRIM_OUT)),
            False: (k.kernel_evaluate_primitives, n_big, lay.PARENT_IN, (self.n_primitives, lay.PRIM_OUT)),
            ("path", True): (k.kernel_evaluate_path_serial, 5, lay.PATH_IN, (lay.PATH_OUT,)),
            ("path", False): (k.kernel_evaluate_path, SERIAL_PATH_BELOW + 8, lay.PATH_IN, (lay.PATH_OUT,)),
        }

    def _enable_fast_launch(self, keys=None) -> None:
        """Self-check the fast launch of the kernels ``keys`` (default: all four) on random
        map-local poses (parents gear +1; path points 0.5 m apart) and keep those that
        write exactly what Taichi's own call writes.  :meth:`_launch` calls it for each
        kernel on its first use."""
        x0, x1, y0, y1 = self.terrain.extent_m
        rng = np.random.default_rng(0)
        cases = self._fast_cases()
        failed_before = len(self.fast_launch_failures)
        for key in (list(cases) if keys is None else keys):
            self._checked.add(key)
            kern, n, width, out_shape = cases[key]
            pin = np.zeros((n, width), dtype=np.float32)
            pin[:, 0] = rng.uniform(0, x1 - x0, n)
            pin[:, 1] = rng.uniform(0, y1 - y0, n)
            pin[:, 2] = rng.uniform(-3.1, 3.1, n)
            pin[:, 3] = 1.0  # gear
            if width == lay.PATH_IN:
                pin[:, 5] = 0.5  # ds
            ref = np.zeros((n,) + out_shape, dtype=np.float32)
            got = np.full_like(ref, -7.0)
            try:
                kern(*self._fields, pin, ref)
                fast = _FastLaunch(kern, self._fields, pin, got)
                fast(pin, got)
                same = bool(np.array_equal(ref, got))
            except Exception as exc:  # Taichi's internals differ: keep its normal call
                same, why = False, f"{type(exc).__name__}: {exc}"
            else:
                why = "its output differs from Taichi's call"
            if same:
                self._fast[key] = fast
            else:
                self.fast_launch_failures.append(f"{getattr(kern, '__name__', key)}: {why}")
        if len(self.fast_launch_failures) > failed_before:
            _warn_fast_launch_once(self.fast_launch_failures)

    def fast_launch_stats(self) -> dict:
        """``eligible`` (CPU backend and asked for), ``active`` kernels on the fast launch,
        ``failed`` self-checks (those kernels use Taichi's normal call)."""
        return {"eligible": bool(self.fast_launch and self._on_cpu), "active": len(self._fast),
                "failed": len(self.fast_launch_failures)}

    # ---- buffers --------------------------------------------------------------------------
    def _buffers(self, B):
        if self._parents_buf.shape[0] < B:
            cap = max(B, 2 * self._parents_buf.shape[0], 16)
            self._parents_buf = np.zeros((cap, lay.PARENT_IN), dtype=np.float32)
            self._out_buf = np.zeros((cap, self.n_primitives, lay.PRIM_OUT), dtype=np.float32)
        return self._parents_buf[:B], self._out_buf[:B]

    def evaluate_packed(self, parents_local: np.ndarray) -> np.ndarray:
        """Low-level entry: ``parents_local`` (B, PARENT_IN) float32 in map-local
        coordinates -> packed (B, P, PRIM_OUT) float32 (a view into a reused buffer,
        valid until the next call).  The search driver uses this to avoid copies."""
        B = parents_local.shape[0]
        pin, out = self._buffers(B)
        pin[...] = parents_local
        parts = [(0, B)]
        if self.paged:
            parts = self._atlas.ranges(pin[:, 0], pin[:, 1], self.primitive_reach_m, bound=True)
        for a, b in parts:
            if len(parts) > 1:
                self._atlas.ensure(pin[a:b, 0], pin[a:b, 1], self.primitive_reach_m, bound=True)
            serial = self._on_cpu and (b - a) * self.n_primitives < SERIAL_BELOW
            self._launch(serial, self._kern.kernel_evaluate_primitives_serial if serial
                         else self._kern.kernel_evaluate_primitives, pin[a:b], out[a:b])
        return out

    #: The fused child scoring starts once this evaluator has made this many launches
    #: (or at once where the process has made its kernel before): Taichi materialises a
    #: kernel in every process (its Python source transformed again even from the
    #: offline cache), which the time saved a launch repays only after many launches; a
    #: one-off query (``adp-ti plan``, ``demo``) never pays it.
    FUSE_AFTER_LAUNCHES = 1500

    def fused_children_refusal(self) -> str:
        """Why a search may not score its children with the fused kernel now ("" when it
        may): the fused scoring drives Taichi as the fast launch does, so it needs the
        CPU backend and the serial primitive kernel's fast launch (self-checked here if
        it was not yet); and it waits for ``FUSE_AFTER_LAUNCHES``."""
        if not self._on_cpu:
            return "not on the CPU backend"
        if not self.fast_launch:
            return "the evaluator's fast launch is off"
        if not _MATERIALISED and self.launches < self.FUSE_AFTER_LAUNCHES:
            return f"fused after {self.FUSE_AFTER_LAUNCHES} launches of this evaluator"
        # the parallel kernel is not asked for: a search does not use it, and its check
        # would materialise it inside the query that starts the fusing
        if True not in self._checked:
            self._enable_fast_launch((True,))
        if True not in self._fast:
            return "the serial primitive kernel's fast launch failed its self-check"
        return ""

    @property
    def param_table(self):
        """The kernels' parameter table (a Taichi ndarray: the vehicle, the costs, the
        primitives, the hazards and, when paged, the page table)."""
        return self._tab

    def kernel_launch(self, name: str, arrays: dict) -> "KernelLaunch":
        """A kept launch context of the child-scoring kernel ``name``
        (``kernels/children.py``) whose first argument is this evaluator's parameter
        table and whose others are the NumPy arrays ``arrays`` (in the kernel's order)."""
        return KernelLaunch(self, name, arrays)

    def _launch(self, key, kernel, pin, out) -> None:
        """One launch: through the self-checked fast path when ``key`` has one (the
        self-check runs on the kernel's first use)."""
        if key not in self._checked and self.fast_launch and self._on_cpu:
            self._enable_fast_launch((key,))
        fast = self._fast.get(key)
        if fast is not None:
            fast(pin, out)
        else:
            kernel(*self._fields, pin, out)
        self.launches += 1

    def evaluate(self, poses, gear=None, steer=None, pitch=None, roll=None, reverse=None) -> PrimitiveBatch:
        """Score B parents against all P primitives.

        Args:
            poses: (B, 3) world (x, y, yaw) of the parents' rear-axle centres.
            gear: (B,) the parents' gear (+1, -1; 0 = none, no shift cost).
            steer: (B,) the parents' steering angle (rad).
            pitch, roll: (B,) the parents' end pitch and roll (rad), for the bump cost.
            reverse: (B,) bool (or one bool), reverse time: each child is the pose from
                which the primitive with the opposite gear ends exactly at the parent,
                and the swept poses are that primitive's (the goal-side search).
        """
        p, g, s, pp, pr = self._parents(poses, gear, steer, pitch, roll)
        packed = np.empty((p.shape[0], lay.PARENT_IN), dtype=np.float32)
        packed[:, 0:3] = self.to_local(p)
        packed[:, lay.PI_GEAR] = g
        packed[:, lay.PI_STEER] = s
        packed[:, lay.PI_PITCH] = pp
        packed[:, lay.PI_ROLL] = pr
        packed[:, lay.PI_DIR] = 0.0 if reverse is None else np.broadcast_to(
            np.asarray(reverse, dtype=bool), (p.shape[0],))
        packed[:, lay.PI_SKIP] = 0.0
        out = self.evaluate_packed(packed).astype(np.float64)
        return decode_primitives(out, self.origin)

    def evaluate_path(self, poses, gear=None, steer=None) -> Path:
        """Score a pose sequence (M, 3) point by point (a :class:`~adp_ti.model.path.Path`)."""
        p, g, s, ds = self._path(poses, gear, steer)
        pin = np.empty((p.shape[0], lay.PATH_IN), dtype=np.float32)
        pin[:, 0:3] = self.to_local(p)
        pin[:, 3], pin[:, 4], pin[:, 5] = g, s, ds
        out = np.zeros((p.shape[0], lay.PATH_OUT), dtype=np.float32)
        parts = [(0, p.shape[0])]
        if self.paged:  # a point's step terms need the previous point: chunks overlap by one
            parts = self._atlas.ranges(pin[:, 0], pin[:, 1], self.body_reach_m, room=9)
        for a, b in parts:
            a0 = max(a - 1, 0) if len(parts) > 1 else a
            if len(parts) > 1:
                self._atlas.ensure(pin[a0:b, 0], pin[a0:b, 1], self.body_reach_m)
            o = out[a0:b] if a0 == a else np.zeros((b - a0, lay.PATH_OUT), dtype=np.float32)
            serial = self._on_cpu and (b - a0) < SERIAL_PATH_BELOW
            self._launch(("path", serial), self._kern.kernel_evaluate_path_serial if serial
                         else self._kern.kernel_evaluate_path, pin[a0:b], o)
            if a0 != a:
                out[a:b] = o[1:]
        o = out.astype(np.float64)
        return Path(
            poses=p,
            gear=g,
            steer_rad=s,
            ds_m=ds,
            reason=o[:, lay.QO_REASON].round().astype(np.int8),
            z_m=o[:, lay.QO_Z] + self.z_ref,
            pitch_rad=o[:, lay.QO_PITCH],
            roll_rad=o[:, lay.QO_ROLL],
            forces_n=o[:, lay.QO_F0:lay.QO_F0 + 4],
            clearance_m=o[:, lay.QO_CLEAR],
            obstacle_dist_m=o[:, lay.QO_DIST],
            terms=o[:, lay.QO_TERMS:lay.QO_TERMS + N_COSTS],
        )

    # ---- soft walls (kernels/softwalls.py) -----------------------------------------------
    def _soft_wall_heads(self, n_headings) -> np.ndarray:
        """(n, 3) float32 heading table of the soft-wall kernels (cached per n)."""
        from .softwalls import heading_table

        cache = self.__dict__.setdefault("_sw_heads", {})
        heads = cache.get(n_headings)
        if heads is None:
            heads = cache[n_headings] = np.ascontiguousarray(
                heading_table(n_headings, self.vehicle.wheelbase_m), dtype=np.float32)
        return heads

    def soft_walls(self, rows, cols, n_headings: int = 24) -> np.ndarray:
        """Soft walls of a list of cells: bool of the shape of ``rows`` (and ``cols``,
        integer cell indices on the map), True where no one of ``n_headings`` headings
        -pi + 2 pi k / n is valid for a vehicle whose centre is at the cell centre.  One
        kernel launch (validity only, one thread per cell, first valid heading wins)."""
        from .softwalls import check_cells, check_headings

        n = check_headings(n_headings)
        r, c = check_cells(self.terrain.shape, rows, cols)
        cells = np.empty((r.size, 2), dtype=np.int32)
        cells[:, 0], cells[:, 1] = r.ravel(), c.ravel()
        out = np.zeros(r.size, dtype=np.uint8)
        if r.size:
            from ..kernels import softwalls as swk

            for a, b in self._cell_parts(cells):
                swk.kernel_soft_walls_cells(*self._fields, self._soft_wall_heads(n), cells[a:b], out[a:b])
            self.launches += 1
        return out.reshape(r.shape).astype(bool)

    def soft_walls_tile(self, i0: int, i1: int, j0: int, j1: int,
                        n_headings: int = 24) -> np.ndarray:
        """Soft walls of the tile rows [i0, i1) x cols [j0, j1): (i1 - i0, j1 - j0) bool
        (see :meth:`soft_walls`), one kernel launch; ``soft_walls_tile(0, H, 0, W)`` is
        the whole map."""
        from ..kernels import softwalls as swk
        from .softwalls import check_headings, check_tile

        n = check_headings(n_headings)
        i0, i1, j0, j1 = check_tile(self.terrain.shape, i0, i1, j0, j1)
        out = np.zeros((i1 - i0, j1 - j0), dtype=np.uint8)
        if self.paged and out.size:  # block by block, each paged in
            T = self._atlas.T
            for r0 in range(i0, i1, T):
                for c0 in range(j0, j1, T):
                    r1, c1 = min(i1, r0 + T), min(j1, c0 + T)
                    rr, cc = np.meshgrid([r0, r1 - 1], [c0, c1 - 1], indexing="ij")
                    self._cover_cells(rr, cc)
                    sub = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
                    swk.kernel_soft_walls_tile(*self._fields, self._soft_wall_heads(n), r0, c0, sub)
                    out[r0 - i0:r1 - i0, c0 - j0:c1 - j0] = sub
        else:
            swk.kernel_soft_walls_tile(*self._fields, self._soft_wall_heads(n), i0, j0, out)
        self.launches += 1
        return out.astype(bool)


    # ---- the paged form (adp_ti.evaluation.atlas) ---------------------------------------------
    def _cell_parts(self, cells: np.ndarray):
        """Ranges of ``cells`` (n, 2: row, col) to launch the soft-wall kernels on, each
        paged in as it is handed out (one range, all of them, on a dense terrain)."""
        n = cells.shape[0]
        if not self.paged:
            yield 0, n
            return
        res, reach = self.terrain.resolution_m, self.body_reach_m + self.vehicle.wheelbase_m
        x, y = (cells[:, 1] + 0.5) * res, (cells[:, 0] + 0.5) * res
        parts = self._atlas.ranges(x, y, reach)
        for a, b in parts:
            if len(parts) > 1:
                self._atlas.ensure(x[a:b], y[a:b], reach)
            yield a, b

    def _cover_cells(self, rows, cols) -> None:
        """Page in what the soft-wall kernels read around cells (rows, cols) (they must
        fit in the atlas at once)."""
        if self.paged and np.size(rows):
            res = self.terrain.resolution_m
            self._atlas.ensure((np.ravel(cols) + 0.5) * res, (np.ravel(rows) + 0.5) * res,
                               self.body_reach_m + self.vehicle.wheelbase_m)

    def _upload_pages(self) -> None:
        """Write the atlas's page table into the parameter table (in place: the fast
        launches and the child kernels hold the same ndarray)."""
        off = int(self._tab_host[lay.K_OFF_PAGE])
        self._tab_host[off:] = self._atlas.page_table()
        self._tab.from_numpy(self._tab_host)

    def _rebind_terrain(self, arr) -> None:
        """The atlas grew into a new ndarray: launch with it from now on."""
        self._terr = arr
        self._fields = (arr, self._tab)
        for fast in self._fast.values():
            fast.fixed[0] = arr.arr

    def paging_stats(self) -> dict:
        """The atlas's figures (tiles paged in and evicted, slots, seconds), or {} when dense."""
        if not self.paged:
            return {}
        a = self._atlas
        return {**a.stats, "slots": int(a.arr.shape[0]), "slot_mb": a.slot_bytes / 1024**2}


_MATERIALISED = False  # this process has made a child-scoring kernel
_COMPILED: dict = {}  # (id(evaluator), kernel name) -> (evaluator, t_kernel, compiled kernel data, program)


def child_kernels_materialised() -> bool:
    """Whether this process has made a child-scoring kernel (a further evaluator's
    compile is then a cache lookup)."""
    return _MATERIALISED


class KernelLaunch:
    """The launch context of one child-scoring kernel kept across launches: Taichi's own
    call would set every argument at every launch; here an external array is re-bound
    only when it was replaced (:meth:`bind`), and the parameter table and the output
    buffer (arguments 0 and 1) are set at each :meth:`launch`."""

    def __init__(self, evaluator, name: str, arrays: dict):
        from taichi.lang import impl

        from ..kernels import children as kern

        global _MATERIALISED
        self.names = ("tab",) + tuple(arrays)
        hit = _COMPILED.get((id(evaluator), name))
        if hit is not None and hit[0] is evaluator:
            self.t_kernel, self.ckd, self.prog = hit[1:]
        else:
            primal = getattr(kern, name)._primal
            key = primal.ensure_compiled(evaluator.param_table, *arrays.values())
            self.t_kernel = primal.compiled_kernels[key]
            self.prog = impl.get_runtime().prog
            self.ckd = self.prog.compile_kernel(self.prog.config(), self.prog.get_device_caps(), self.t_kernel)
            _MATERIALISED = True
            if len(_COMPILED) > 16:
                _COMPILED.clear()
            _COMPILED[(id(evaluator), name)] = (evaluator, self.t_kernel, self.ckd, self.prog)
        self.ctx = self.t_kernel.make_launch_context()
        self._tab_arr = evaluator.param_table.arr
        self._bound: dict = {}
        for k, a in arrays.items():
            if k != "out":
                self.bind(k, a)

    def bound(self, name: str):
        """The array bound to argument ``name``."""
        return self._bound.get(name)

    def bind(self, name: str, arr: np.ndarray) -> None:
        """Bind ``arr`` (C contiguous) to argument ``name`` unless it is bound already."""
        if self._bound.get(name) is arr:
            return
        i = self.names.index(name)
        self.ctx.set_arg_external_array_with_shape((i,), int(arr.ctypes.data), arr.nbytes, arr.shape, 0)
        self._bound[name] = arr

    def launch(self, out: np.ndarray) -> None:
        """One launch on the output buffer ``out`` (C contiguous float32)."""
        ctx = self.ctx
        # the ndarray argument is consumed by a launch (Taichi 1.7): set it every time
        ctx.set_arg_ndarray((0,), self._tab_arr)
        ctx.set_arg_external_array_with_shape((1,), int(out.ctypes.data), out.nbytes, out.shape, 0)
        self.prog.launch_kernel(self.ckd, ctx)


def body_reach_m(vehicle, res: float) -> float:
    """How far from the rear-axle point a pose check reads terrain: every wheel, underbody
    sample and collision-rectangle corner, plus the cells a lookup there touches."""
    v = vehicle
    half = 0.5 * v.wheelbase_m
    along = max(half + v.front_overhang_m, half + v.rear_overhang_m, v.collision_half_length_m)
    across = max(0.5 * v.width_m, v.collision_half_width_m, 0.5 * v.track_m, v.underbody_half_width_m)
    return half + math.hypot(along, across) + 2.0 * math.sqrt(2.0) * res


_fast_launch_warned = False


def _warn_fast_launch_once(failures) -> None:
    """One warning per process when a fast-launch self-check fails."""
    global _fast_launch_warned
    if _fast_launch_warned:
        return
    _fast_launch_warned = True
    import warnings

    warnings.warn(f"adp_ti: the fast kernel launch failed its self-check for {len(failures)} "
                  f"kernel(s) ({failures[0]}); those use Taichi's normal call (same answers, "
                  "slower per launch)", RuntimeWarning, stacklevel=3)


class _FastLaunch:
    """Launch one compiled kernel whose first two arguments are fixed ``ti.ndarray``s and
    whose last two are C-contiguous NumPy arrays, without Taichi's per-call Python
    argument handling (most of its launch cost).

    It drives the same compiled kernel through the launch-context calls Taichi's own
    ``Kernel.launch_kernel`` makes (Taichi 1.7, which the package pins).  It is used only
    on the CPU backend and only after a self-check: on construction both paths run on
    the same inputs and must write identical outputs, else the normal call is used."""

    def __init__(self, kernel, fixed, sample_in, sample_out):
        from taichi.lang import impl

        primal = kernel._primal
        key = primal.ensure_compiled(*fixed, sample_in, sample_out)
        self.t_kernel = primal.compiled_kernels[key]
        prog = impl.get_runtime().prog
        self.prog = prog
        self.ckd = prog.compile_kernel(prog.config(), prog.get_device_caps(), self.t_kernel)
        self.fixed = [a.arr for a in fixed]

    def __call__(self, a: np.ndarray, b: np.ndarray) -> None:
        ctx = self.t_kernel.make_launch_context()
        ctx.set_arg_ndarray((0,), self.fixed[0])
        ctx.set_arg_ndarray((1,), self.fixed[1])
        ctx.set_arg_external_array_with_shape((2,), int(a.ctypes.data), a.nbytes, a.shape, 0)
        ctx.set_arg_external_array_with_shape((3,), int(b.ctypes.data), b.nbytes, b.shape, 0)
        self.prog.launch_kernel(self.ckd, ctx)


#: Beyond this many offsets in the clearance bound's disc (radius / resolution > ~22) the
#: looser square-filter bound is used (see clearance_bound_layers).
MAX_DISC_OFFSETS = 2000


#: Maps up to this many cells compute the rise bound with the NumPy loop.
SMALL_MAP_CELLS = 250_000

#: Added to the Taichi rise bound: covers its float32 rounding (heights relative to the
#: map's median, so a few ulps of metres), keeping the bound a bound.
RISE_MARGIN_M = 1e-4


def bound_method(shape, res: float, radius_m: float) -> str:
    """Which clearance-bound computation a whole map of ``shape`` uses (what
    :func:`clearance_bound_layers_fast` chooses; a tiled map's atlas computes each tile
    with it, so that a tile holds what the map held whole would)."""
    n = int(np.ceil(radius_m / res))
    H, W = shape
    if (2 * n + 1) ** 2 > MAX_DISC_OFFSETS or H * W <= SMALL_MAP_CELLS:
        return "numpy"
    return "kernel"


def clearance_bound_layers_fast(elev_rel: np.ndarray, res: float, radius_m: float,
                                method: str | None = None):
    """:func:`clearance_bound_layers` with the disc loop in one Taichi kernel
    (``kernels/prep.py``; one thread per cell) and the smoothing in float32: O(cells x
    disc) work in parallel instead of a NumPy pass per disc offset.  ``elev_rel``: heights relative to a reference level.
    Returns float32 (g_x, g_y, R); R is at least the float64 loop's value (plus up to
    ``RISE_MARGIN_M``).  ``method``: ``"numpy"`` or ``"kernel"`` forces one (a tile of a
    tiled map computes what the whole map would); None chooses by the grid's size."""
    from scipy import ndimage

    from ..kernels import prep

    z = np.ascontiguousarray(elev_rel, dtype=np.float32)
    zs = ndimage.gaussian_filter(z, sigma=max(1.0, 0.5 * radius_m / res), mode="nearest")
    gy, gx = np.gradient(zs, res)
    gx = np.ascontiguousarray(gx, dtype=np.float32)
    gy = np.ascontiguousarray(gy, dtype=np.float32)
    n = int(np.ceil(radius_m / res))
    if method is None:
        method = "numpy" if (2 * n + 1) ** 2 > MAX_DISC_OFFSETS or z.size <= SMALL_MAP_CELLS else "kernel"
    if method == "numpy":
        # very fine maps: the loose bound; small maps: the NumPy loop is as quick as
        # loading the kernel once per process
        return clearance_bound_layers(z, res, radius_m)
    di, dj = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    inside = (di * di + dj * dj) * res * res <= radius_m * radius_m
    offs = np.ascontiguousarray(np.stack([di[inside], dj[inside]], 1), dtype=np.int32)
    out = np.empty_like(z)
    prep.kernel_rise_bound(z, gx, gy, offs, float(res), RISE_MARGIN_M, out)
    return gx, gy, out


def clearance_bound_layers(elev: np.ndarray, res: float, radius_m: float):
    """Per-cell plane slopes (g_x, g_y) and rise bound R for the clearance fast path.

    For cell k with centre (x_k, y_k) and height z_k the plane is
    F_k(p) = z_k + g_x (p_x - x_k) + g_y (p_y - y_k), with the slopes of a smoothed
    terrain (any plane is valid; a good one makes the bound tight).  R_k is the largest
    (z - F_k) over every cell centre within ``radius_m`` (rows and columns beyond the
    map edge repeat the edge, as the clamped bilinear lookup does), plus the slope times
    one cell for the clamp's horizontal offset.  Returns float32 (H, W) arrays.
    """
    from scipy import ndimage

    z = np.asarray(elev, dtype=np.float64)
    zs = ndimage.gaussian_filter(z, sigma=max(1.0, 0.5 * radius_m / res), mode="nearest")
    gy, gx = np.gradient(zs, res)
    n = int(np.ceil(radius_m / res))
    H, W = z.shape
    if (2 * n + 1) ** 2 > MAX_DISC_OFFSETS:
        # very fine maps: a looser bound from a square maximum filter, O(cells) work -
        # max over the disc of z_n - g.d_n <= max over the square of z_n + |g| r
        zmax = ndimage.maximum_filter(z, size=2 * n + 1, mode="nearest")
        rdev = zmax - z + (np.abs(gx) + np.abs(gy)) * (radius_m + res)
        return gx.astype(np.float32), gy.astype(np.float32), rdev.astype(np.float32)
    zp = np.pad(z, n, mode="edge")
    rdev = np.full(z.shape, -np.inf)
    for di in range(-n, n + 1):
        for dj in range(-n, n + 1):
            if (di * di + dj * dj) * res * res > radius_m * radius_m:
                continue
            zn = zp[n + di:n + di + H, n + dj:n + dj + W]
            np.maximum(rdev, zn - z - gx * (dj * res) - gy * (di * res), out=rdev)
    rdev += (np.abs(gx) + np.abs(gy)) * res
    return gx.astype(np.float32), gy.astype(np.float32), rdev.astype(np.float32)


def decode_primitives(out: np.ndarray, origin) -> PrimitiveBatch:
    """Unpack a (B, P, PRIM_OUT) kernel output into a :class:`PrimitiveBatch`."""
    poses = to_world(out[..., 0:3], origin)
    reason = out[..., lay.PO_REASON].round().astype(np.int8)
    return PrimitiveBatch(
        end_poses=poses,
        valid=reason == lay.R_OK,
        reason=reason,
        fail_step=out[..., lay.PO_FAIL_STEP].round().astype(np.int16),
        end_pitch=out[..., lay.PO_PITCH].copy(),
        end_roll=out[..., lay.PO_ROLL].copy(),
        min_clearance=out[..., lay.PO_CLEAR].copy(),
        terms=out[..., lay.PO_TERMS:lay.PO_TERMS + N_COSTS].copy(),
    )
