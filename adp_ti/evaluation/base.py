"""Evaluator interface and result types (no Taichi here).

Two evaluators share this interface: :class:`adp_ti.evaluation.taichi_evaluator.Evaluator` (Taichi,
fast) and :class:`adp_ti.reference.evaluator.NumpyEvaluator` (float64 oracle).

* ``evaluate(poses, gear, steer, pitch, roll)`` scores a **batch** of B parent
  states against all P primitives: shapes (B, 3) and (B,) in, :class:`PrimitiveBatch`
  with (B, P, ...) arrays out.
* ``evaluate_path(poses, gear, steer)`` scores any pose sequence (M, 3) — a
  Reeds-Shepp shot, a baseline's path — point by point: a :class:`~adp_ti.model.path.Path`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.costs import CostParams
from ..errors import ConfigError, InputTooLarge
from ..model.geometry import to_local
from ..validation import MAX_UNDERBODY_SAMPLES, fmt, is_integer, real_number
from ..model.path import Path, pass_rate, unit_cost  # noqa: F401  (re-exported)
from ..model.primitives import PrimitiveTable
from ..model.terrain import Terrain
from ..model.vehicle import Vehicle


#: How to get a Terrain, said when something else is given as one.
TERRAIN_FIX = ("load one with adp_ti.io.load_terrain_any(path) or "
               "adp_ti.io.load_terrain_spec('scene:paper-low'), or build adp_ti.Terrain(elevation, "
               "resolution_m)")


#: Bytes a planner holds per cell of a dense :class:`Terrain` (its evaluator's fields, the
#: heuristic's and the obstacle distance's rasters): about 73 B measured on a 3000 x 3000
#: map; a 20000 x 20000 one failed with a 10.4 GiB MemoryError part way.
PLANNER_BYTES_PER_CELL = 72


def check_terrain_size(terrain) -> None:
    """Refuse, before anything is allocated, a dense :class:`Terrain` whose planner would
    need more than the memory budget (:func:`adp_ti.io.common.memory_budget_bytes`,
    ``ADP_TI_MEMORY_BUDGET_MB``): a one-line :class:`InputTooLarge` naming the size, the
    budget and the fixes.  A TiledTerrain pages its cells and is not checked here."""
    from ..io.common import memory_budget_bytes

    if not isinstance(terrain, Terrain):
        return
    H, W = terrain.elevation.shape[:2]
    need = H * W * PLANNER_BYTES_PER_CELL
    budget = memory_budget_bytes()
    if need > budget:
        raise InputTooLarge(
            f"the terrain is {H:,} x {W:,} cells: a planner on it needs about {need / 1024**3:,.1f} GiB, "
            f"over the memory budget of {budget / 1024**2:,.0f} MiB; crop it or resample it coarser, "
            "plan on a TiledTerrain (adp_ti.model.tiled), or raise the budget (ADP_TI_MEMORY_BUDGET_MB)")


def check_planner_args(terrain, vehicle, cost_params, primitives) -> None:
    """The one check of a planner's or an evaluator's arguments before anything is built:
    the types of ``terrain``, ``vehicle`` (``None`` allowed), ``cost_params`` and
    ``primitives``, and that the vehicle fits the map and its underbody sampling fits in
    memory.  ``Planner.__init__`` makes it first (before its options) and builds its
    evaluator without repeating it; an evaluator built directly makes it itself.  It
    lives here, above the model classes it checks (``adp_ti.validation`` stays a leaf
    that imports only the errors)."""
    from ..model.tiled import TiledTerrain

    if not isinstance(terrain, (Terrain, TiledTerrain)):
        raise ConfigError(f"terrain must be an adp_ti.Terrain or TiledTerrain, got "
                          f"{type(terrain).__name__}; {TERRAIN_FIX}")
    check_terrain_size(terrain)
    for name, value, cls in (("vehicle", vehicle, Vehicle), ("cost_params", cost_params,
                                                              CostParams),
                             ("primitives", primitives, PrimitiveTable)):
        if value is not None and not isinstance(value, cls):
            raise ConfigError(f"{name} must be an adp_ti.{cls.__name__} (or None for the "
                              f"default), got {fmt(value)} ({type(value).__name__})")
    v = vehicle if vehicle is not None else Vehicle()
    x0, x1, y0, y1 = terrain.extent_m
    span = max(x1 - x0, y1 - y0)
    if v.length_m >= span:
        raise ConfigError(f"the vehicle ({fmt(v.length_m)} m long) does not fit the map "
                          f"({fmt(x1 - x0)} m x {fmt(y1 - y0)} m)")
    res = terrain.resolution_m
    samples = (v.length_m / res + 2.0) * (2 * v.underbody_half_width_m / res + 2.0)
    if samples > MAX_UNDERBODY_SAMPLES:
        raise ConfigError(
            f"the vehicle's underbody at {fmt(res)} m resolution needs {fmt(samples)} clearance "
            f"samples per pose (at most {MAX_UNDERBODY_SAMPLES}); resample the terrain coarser "
            f"(>= {fmt(res * math.sqrt(samples / MAX_UNDERBODY_SAMPLES))} m) or use a smaller "
            "vehicle")


@dataclass
class PrimitiveBatch:
    """Results for B parents x P primitives.

    Attributes:
        end_poses: (B, P, 3) float64 world (x, y, yaw) after the last sub-step.
        valid: (B, P) bool.
        reason: (B, P) int8, first rejection reason (``REASON_NAMES``), 0 when valid.
        fail_step: (B, P) int16, 1-based sub-step of the rejection, 0 when valid.
        end_pitch, end_roll: (B, P) float64 radians at the last sub-step (valid only).
        min_clearance: (B, P) float64 metres over all sub-steps (valid only); the Taichi
            kernel reports a guaranteed lower bound where its clearance fast path decided
            (the NumPy evaluator and ``evaluate_path`` always give the sampled minimum).
        terms: (B, P, 8) float64 cost terms in ``COST_NAMES`` order (0 where invalid).
    """

    end_poses: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    fail_step: np.ndarray
    end_pitch: np.ndarray
    end_roll: np.ndarray
    min_clearance: np.ndarray
    terms: np.ndarray


def rejection_summary(counts: dict[str, int], top: int = 3) -> str:
    items = sorted(counts.items(), key=lambda kv: -kv[1])[:top]
    return ", ".join(f"{k} ({v})" for k, v in items) if items else "none"


class EvaluatorBase:
    """Shared validation and set-up of both evaluators."""

    def __init__(
        self,
        terrain: Terrain,
        vehicle: Vehicle | None = None,
        primitives: PrimitiveTable | None = None,
        cost_params: CostParams | None = None,
        clearance_spacing_m: float | None = None,
        *,
        _checked: bool = False,
    ):
        # types of every argument, the vehicle against the map and memory (typed errors,
        # before anything is allocated); _checked: the Planner made this check already
        if not _checked:
            check_planner_args(terrain, vehicle, cost_params, primitives)
        self.terrain = terrain
        self.vehicle = vehicle if vehicle is not None else Vehicle()
        self.primitives = primitives if primitives is not None else PrimitiveTable.preset("default")
        self.primitives.check_vehicle(self.vehicle.max_steer_rad)
        self.cost_params = cost_params if cost_params is not None else CostParams()
        spacing = terrain.resolution_m
        if clearance_spacing_m is not None:
            spacing = real_number(clearance_spacing_m, "clearance_spacing_m")
            if not spacing > 0:
                raise ConfigError(f"clearance_spacing_m must be > 0, got {fmt(spacing)}")
        spacing = min(spacing, terrain.resolution_m)
        self.underbody_grid = self.vehicle.underbody_grid(spacing)
        n = self.underbody_grid["nu"] * self.underbody_grid["nv"]
        if n > MAX_UNDERBODY_SAMPLES:
            v = self.vehicle
            fine = max(v.wheelbase_m + v.front_overhang_m + v.rear_overhang_m, 2 * v.underbody_half_width_m) / 128
            raise ConfigError(
                f"{n:,} underbody clearance samples per pose at a spacing of {fmt(spacing)} m "
                f"(at most {MAX_UNDERBODY_SAMPLES:,}): the terrain (resolution {fmt(terrain.resolution_m)} m) "
                f"or clearance_spacing_m is too fine for this vehicle; resample the terrain to "
                f"{fmt(fine)} m or coarser, or pass a coarser clearance_spacing_m")
        #: (N, 2) body-frame underbody sample points (a regular grid, see underbody_grid).
        self.underbody = self.vehicle.underbody_samples(spacing)
        self.step_m = self.primitives.step_m
        self.n_sub = self.primitives.n_sub

    @property
    def n_primitives(self) -> int:
        return len(self.primitives)

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.terrain.origin_m, dtype=np.float64)

    def to_local(self, poses) -> np.ndarray:
        """World poses -> map-local (origin subtracted) float64 copies."""
        return to_local(poses, self.terrain.origin_m)

    # ---- input normalisation ------------------------------------------------------------
    @staticmethod
    def _parents(poses, gear, steer, pitch, roll):
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim == 1:
            p = p[None, :]
        if p.ndim != 2 or p.shape[1] != 3:
            raise ConfigError(f"parent poses must have shape (B, 3), got {np.shape(poses)}")
        if not np.all(np.isfinite(p)):
            raise ConfigError("parent poses must be finite")
        B = p.shape[0]

        def col(v, name, default):
            if v is None:
                return np.full(B, default, dtype=np.float64)
            a = np.broadcast_to(np.asarray(v, dtype=np.float64), (B,))
            if not np.all(np.isfinite(a)):
                raise ConfigError(f"parent {name} must be finite")
            return a

        return p, col(gear, "gear", 0.0), col(steer, "steer", 0.0), col(pitch, "pitch", 0.0), col(
            roll, "roll", 0.0
        )

    @staticmethod
    def _path(poses, gear, steer):
        p = np.asarray(poses, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
            raise ConfigError(f"path poses must have shape (M, 3) with M >= 1, got {np.shape(poses)}")
        if not np.all(np.isfinite(p)):
            raise ConfigError("path poses must be finite")
        M = p.shape[0]
        g = np.ones(M) if gear is None else np.broadcast_to(np.asarray(gear, dtype=np.float64), (M,))
        s = np.zeros(M) if steer is None else np.broadcast_to(np.asarray(steer, dtype=np.float64), (M,))
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(s))):
            raise ConfigError("path gear and steer must be finite")
        ds = np.zeros(M)
        ds[1:] = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
        return p, np.asarray(g, dtype=np.float64), np.asarray(s, dtype=np.float64), ds

    # ---- what an evaluator offers beyond scoring (the planner asks, never sniffs) ---------
    def fused_children_refusal(self) -> str:
        """Why a search may not score its children with a fused kernel ("" when it may,
        then :meth:`kernel_launch` makes the launch)."""
        return f"{type(self).__name__} has no fused child kernel"

    def warm_up(self) -> None:
        """Get ready for the first query (compile or load kernels); the planner calls it
        once on construction.  Nothing to do here."""

    def fast_launch_stats(self) -> dict:
        """``eligible`` (this evaluator can launch kernels the fast way), ``active``
        kernels launched the fast way, ``failed`` fast-launch self-checks: none here."""
        return {"eligible": False, "active": 0, "failed": 0}

    # ---- soft walls (adp_ti.evaluation.softwalls) ---------------------------------------------------
    def soft_walls(self, rows, cols, n_headings: int = 24) -> np.ndarray:  # pragma: no cover
        """bool of the shape of ``rows``: True where cell (row, col) is a soft wall (no
        one of ``n_headings`` headings is valid for a vehicle centred on its centre)."""
        raise NotImplementedError

    def soft_walls_tile(self, i0: int, i1: int, j0: int, j1: int,
                        n_headings: int = 24) -> np.ndarray:
        """(i1 - i0, j1 - j0) bool soft walls of the tile rows [i0, i1) x cols [j0, j1)."""
        from .softwalls import check_tile

        i0, i1, j0, j1 = check_tile(self.terrain.shape, i0, i1, j0, j1)
        rows, cols = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
        return self.soft_walls(rows, cols, n_headings)

    def soft_walls_map(self, n_headings: int = 24, tile: int = 256,
                       progress: bool | None = None) -> np.ndarray:
        """(H, W) bool soft walls of the whole map, tile by tile (a progress bar on a
        terminal when there are several tiles; ``progress`` False hides it)."""
        from .softwalls import check_headings

        n = check_headings(n_headings)
        if not is_integer(tile) or tile < 1:
            raise ConfigError(f"tile must be a positive integer number of cells, got {tile!r}")
        H, W = self.terrain.shape
        out = np.empty((H, W), dtype=bool)
        spans = [(i, j) for i in range(0, H, tile) for j in range(0, W, tile)]
        it = spans
        if progress is not False and len(spans) > 1:
            from tqdm import tqdm

            it = tqdm(spans, desc="soft walls", unit="tile", leave=False,
                      disable=None if progress is None else False)
        for i, j in it:
            i1, j1 = min(i + tile, H), min(j + tile, W)
            out[i:i1, j:j1] = self.soft_walls_tile(i, i1, j, j1, n)
        return out
