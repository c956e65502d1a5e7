"""Per-cell layers of the cost-map graph: lower bounds of the weighted cost per metre
for vehicle-centre positions, the hard walls (certain collision), and their coarse
aggregates (:class:`GraphRates`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.costs import CostParams, I_F, I_L, I_O, I_S, I_U
from ..model.terrain import Terrain
from ..model.vehicle import Vehicle

#: Longest grid path over the straight line: a straight segment splits into the two
#: moves that bracket its direction, at most half the widest angle between moves
#: (atan(1/2) = 26.6 degrees) from either, so the path is at most 1/cos(13.3 deg)
#: longer (the 8-connected grid: 1/cos(22.5 deg) = 1.082).  Here, below the graph
#: (:data:`adp_ti.heuristics.graph.MOVES`) and its cost maps, which both use it.
GRID_DETOUR = 1.0 / math.cos(0.5 * math.atan(0.5))

def cell_rates(terrain: Terrain, vehicle: Vehicle, params: CostParams, weights,
               window=None) -> tuple[np.ndarray, np.ndarray]:
    """(rate, wall bool) for **vehicle-centre** positions, (H, W) or over ``window`` =
    (i0, i1, j0, j1) (rows i0:i1, columns j0:j1 of the terrain).

    ``rate`` is a lower bound of the weighted cost per metre for a vehicle whose centre
    lies anywhere in the cell: w_l + w_u U_min + w_o k_o g_o(d_max) + w_f k_f g_f(d_max),
    the minimum of U over the cell's 3 x 3 neighbourhood (bilinear values lie between
    centres) and the distances at their largest inside the cell.  ``wall`` marks cells
    where every pose collides for certain (:func:`hard_walls`)."""
    from scipy import ndimage

    H, W = terrain.shape
    i0, i1, j0, j1 = window if window is not None else (0, H, 0, W)
    w = np.asarray(weights, dtype=np.float64)
    res = terrain.resolution_m
    half_diag = 0.5 * math.sqrt(2) * res
    rate = np.full((i1 - i0, j1 - j0), w[I_L])
    if w[I_U] > 0:
        # one cell of margin so that the 3 x 3 minimum sees the window's neighbours
        a0, a1, b0, b1 = max(i0 - 1, 0), min(i1 + 1, H), max(j0 - 1, 0), min(j1 + 1, W)
        u = terrain.uncertainty[a0:a1, b0:b1]
        if np.any(u > 0):
            umin = ndimage.grey_erosion(u, size=(3, 3), mode="nearest")
            rate += w[I_U] * umin[i0 - a0:i0 - a0 + i1 - i0, j0 - b0:j0 - b0 + j1 - j0]
    dist = terrain.obstacle_distance_m[i0:i1, j0:j1]
    if w[I_O] > 0 and params.obstacle_gain > 0:
        dmax = dist + half_diag
        lb, A = params.obstacle_near_m, params.obstacle_risk_A
        go = np.where(dmax < lb, A, 1.0 / (np.maximum(dmax - lb, 0.0) ** 3 + 1.0 / A))
        rate += w[I_O] * params.obstacle_gain * go
    wall = hard_walls(terrain, vehicle, (i0, i1, j0, j1))
    if terrain.hazards and w[I_F] > 0 and params.hazard_gain > 0:
        X, Y = _centres(terrain, (i0, i1, j0, j1))
        for h in terrain.hazards:
            if h.sector_half_width_rad < math.pi:
                continue  # a sector hazard gives no bound valid for every heading
            dmax = np.hypot(X - h.x_m, Y - h.y_m) + half_diag
            g = 1.0 / (np.maximum(dmax - h.lethal_radius_m, 0) + 1.0 / params.hazard_risk_F)
            rate += w[I_F] * params.hazard_gain * np.where(dmax < h.general_radius_m, g, 0.0)
    return rate, wall


def _centres(terrain: Terrain, window):
    i0, i1, j0, j1 = window
    ox, oy = terrain.origin_m
    res = terrain.resolution_m
    return np.meshgrid(ox + (np.arange(j0, j1) + 0.5) * res, oy + (np.arange(i0, i1) + 0.5) * res)


def hard_walls(terrain: Terrain, vehicle: Vehicle, window=None) -> np.ndarray:
    """(h, w) bool over ``window`` (default the map): cells where a vehicle whose centre
    lies anywhere in the cell collides for certain, whatever the weights - an obstacle or
    unknown cell, an obstacle cell centre within the collision rectangle's inscribed disc
    (radius W/2 + d_safe around the centre), or a full-circle hazard's lethal radius."""
    H, W = terrain.shape
    i0, i1, j0, j1 = window if window is not None else (0, H, 0, W)
    half_diag = 0.5 * math.sqrt(2) * terrain.resolution_m
    wall = terrain.blocked[i0:i1, j0:j1] != 0
    wall |= terrain.obstacle_distance_m[i0:i1, j0:j1] + half_diag < vehicle.collision_half_width_m
    if terrain.hazards:
        X, Y = _centres(terrain, (i0, i1, j0, j1))
        for h in terrain.hazards:
            if h.sector_half_width_rad >= math.pi:
                wall |= np.hypot(X - h.x_m, Y - h.y_m) + half_diag < h.lethal_radius_m
    return wall


def turn_factor(vehicle: Vehicle) -> float:
    """Lower bound of (rear-axle distance / vehicle-centre distance) along any motion:
    the centre sits L/2 ahead of the rear axle, so it travels sqrt(1 + (L kappa / 2)^2)
    times as far, kappa <= 1 / R_min."""
    return 1.0 / math.sqrt(1.0 + (0.5 * vehicle.wheelbase_m / vehicle.min_turning_radius_m) ** 2)


def length_factor(vehicle: Vehicle, weights) -> float:
    """Lower bound of (length and steering cost) / (w_l x vehicle-centre distance).

    Steering at angle delta, the rear axle pays w_l + w_s |delta| per metre, and the
    centre travels k(delta) = sqrt(1 + tan^2(delta) / 4) metres per rear-axle metre, so
    the cost per centre metre is at least w_l min over delta <= delta_max of
    (w_l + w_s delta) / (w_l k(delta)), capped at 1: with the default weights the
    steering term more than pays for the centre's extra travel and the factor is 1
    (:func:`turn_factor` when w_s = 0)."""
    w = np.asarray(weights, dtype=np.float64)
    wl, ws = float(w[I_L]), float(w[I_S])
    if wl <= 0:
        return turn_factor(vehicle)
    d = np.linspace(0.0, vehicle.max_steer_rad, 2001)
    k = np.sqrt(1.0 + 0.25 * np.tan(d) ** 2)
    return float(min(1.0, np.min((wl + ws * d) / (wl * k))))


#: The elementwise twin of each block reduction :func:`_block_reduce` takes (all of
#: them exact, order-free: minimum, or, and).
_PAIRWISE = {np.min: np.minimum, np.amin: np.minimum, np.any: np.logical_or, np.all: np.logical_and,
             np.bitwise_or.reduce: np.bitwise_or}


def _block_reduce(a: np.ndarray, c: int, fn, pad_value) -> np.ndarray:
    """Reduce (H, W) over c x c blocks (the last partial blocks padded): the c * c
    strided views combined elementwise (a reduction over a short inner axis is several
    times slower); :func:`_block_reduce_reference` is the plain form, for reductions
    without an elementwise twin."""
    if c == 1:
        return a
    pair = _PAIRWISE.get(fn)
    if pair is None:
        return _block_reduce_reference(a, c, fn, pad_value)
    H, W = a.shape
    Hc, Wc = -(-H // c), -(-W // c)
    if (Hc * c, Wc * c) == (H, W):
        p = a
    else:
        p = np.full((Hc * c, Wc * c), pad_value, dtype=a.dtype)
        p[:H, :W] = a
    out = p[0::c, 0::c].copy()
    for di in range(c):
        for dj in range(c):
            if di or dj:
                pair(out, p[di::c, dj::c], out=out)
    return out


def _block_reduce_reference(a: np.ndarray, c: int, fn, pad_value) -> np.ndarray:
    """The plain form of :func:`_block_reduce`: ``fn`` over a (Hc, c, Wc, c) reshape."""
    if c == 1:
        return a
    H, W = a.shape
    Hc, Wc = -(-H // c), -(-W // c)
    p = np.full((Hc * c, Wc * c), pad_value, dtype=a.dtype)
    p[:H, :W] = a
    return fn(fn(p.reshape(Hc, c, Wc, c), axis=3), axis=1)


@dataclass(frozen=True)
class GraphRates:
    """The weight-dependent layers of a :class:`HolonomicGraph` over one window, before
    soft walls: fine ``rate`` per metre of the vehicle centre (:func:`cell_rates` with
    :func:`length_factor` and :func:`turn_factor` applied) and hard walls, and their
    coarse cells (minimum rate; a hard wall when all of its cells are).  Queries whose graphs
    differ only in soft walls (those cleared around their start and goal) share them."""

    window: tuple
    c: int
    fine_wall: np.ndarray
    rate: np.ndarray
    hard: np.ndarray

    #: Fine cells per band of rows when the rates are made (bounded working memory: the
    #: float64 temporaries of a 73 M-cell window were several GiB made whole).
    BAND_CELLS = 4_000_000

    @classmethod
    def make(cls, terrain, vehicle, params, weights, window, c) -> "GraphRates":
        """The rates of ``window`` at cell factor ``c``, made in bands of rows (a multiple
        of ``c`` rows each): the same numbers as the window made at once."""
        i0, i1, j0, j1 = (int(v) for v in window)
        wl = float(np.asarray(weights, dtype=np.float64)[I_L])
        lf, tf = length_factor(vehicle, weights), turn_factor(vehicle)
        rows = max(c, (cls.BAND_CELLS // max(1, j1 - j0)) // c * c)
        fine_wall = np.empty((i1 - i0, j1 - j0), dtype=bool)
        rates, hards, top = [], [], -np.inf
        for a in range(i0, i1, rows):
            b = min(i1, a + rows)
            fine_rate, fine_wall[a - i0:b - i0] = cell_rates(terrain, vehicle, params, weights, (a, b, j0, j1))
            # per metre of the vehicle centre: the length part at the length factor, the
            # rest (evaluated at the centre, per rear-axle metre) at the turn factor
            fine_rate = wl * lf + (fine_rate - wl) * tf
            top = max(top, float(fine_rate.max()))
            rates.append(_block_reduce(fine_rate, c, np.min, np.inf))
            hards.append(_block_reduce(fine_wall[a - i0:b - i0], c, np.all, True))
            del fine_rate
        rate = np.concatenate(rates) if len(rates) > 1 else rates[0]
        rate = np.where(np.isfinite(rate), rate, top)
        # c = 1: the coarse cells are the fine ones (one array, as made at once)
        hard = fine_wall if c == 1 else np.concatenate(hards) if len(hards) > 1 else hards[0]
        for arr in (fine_wall, rate, hard):
            arr.setflags(write=False)
        return cls((i0, i1, j0, j1), int(c), fine_wall, rate, hard)
