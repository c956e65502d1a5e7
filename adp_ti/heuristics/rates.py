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
_PAIRWISE = {np.min: np.minimum, np.amin: np.minimum, np.any: np.logical_or, np.all: np.logical_and}


def _block_reduce(a: np.ndarray, c: int, fn, pad_value) -> np.ndarray:
    """Reduce (H, W) over c x c blocks (the last partial blocks padded): the c * c
    strided views combined elementwise (a reduction over a short inner axis is several
    times slower); :func:`adp_ti.reference.heuristics.block_reduce_reference` is the
    plain form."""
    if c == 1:
        return a
    pair = _PAIRWISE.get(fn)
    if pair is None:
        raise ValueError(f"no elementwise twin for {fn!r} (a block reduction takes min, any or all)")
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


def measured_heights(terrain, i0: int, i1: int, j0: int, j1: int) -> np.ndarray:
    """(h, w) float32 heights of the measured cells of rows [i0, i1) x columns [j0, j1),
    NaN elsewhere (filled and unknown cells), read as cheaply as the terrain allows: a
    tiled terrain's source's raw pixels when it has them (a DEM: no layers are made), its
    base layers otherwise; a whole map's arrays.  Every route gives the same numbers for
    the same map (the float32 heights the map's Terrain holds)."""
    from ..model.terrain import MEASURED

    src = getattr(terrain, "source", None)
    if src is not None and hasattr(src, "read_elevation"):
        return src.read_elevation(i0, i1, j0, j1, dtype=np.float32)
    if src is not None:
        win = src.read(i0, i1, j0, j1)
        e, valid = np.array(win.elevation, dtype=np.float32), win.valid
    else:
        e = np.array(terrain.elevation[i0:i1, j0:j1], dtype=np.float32)
        valid = None if terrain.valid is None else terrain.valid[i0:i1, j0:j1]
    if valid is not None:
        e[np.asarray(valid) != MEASURED] = np.nan
    return e


def far_walls(terrain, window, c: int, k: int, slope_limit: float, step_m: float, climb: float,
              band_cells: int = 4_000_000) -> np.ndarray:
    """(Hc, Wc) soft walls of the regional heuristic's far field over ``window`` at its c x c
    coarse cells, from the measured heights alone (:func:`measured_heights`, each cell
    read once, in bands of about ``band_cells`` cells):

    * **slope walls**: at the sampled centre of each coarse cell (row and column = c // 2
      modulo c, as the soft walls sample a graph cell) the ground is steeper than the
      steepest plane some heading holds (``slope_limit``, rise over run): along each axis
      the steeper of the two one-sided differences ``k`` cells either side (a crest or a
      gully between them counts, as it does for the vehicle straddling it);
    * **step walls**: a cell of the coarse cell stands above a neighbour by more than
      ``step_m`` + ``climb`` x the run (the DEM object filter's step test: an obstacle
      edge), so the cells holding an obstacle's edge are walls.

    Unknown heights give no wall.  Soft walls, not certainties: the cost map routes around
    them and the search may still enter them."""
    from ..io.layers import _neighbour_step

    H, W = terrain.shape
    i0, i1, j0, j1 = (int(v) for v in window)
    Hc, Wc = -(-(i1 - i0) // c), -(-(j1 - j0) // c)
    out = np.zeros((Hc, Wc), dtype=bool)
    res = terrain.resolution_m
    cols = np.arange(j0, j1)
    cols = cols[cols % c == c // 2]
    cj = (cols - j0) // c
    b0, b1 = max(0, j0 - k), min(W, j1 + k)
    cm, cp = np.maximum(cols - k, 0), np.minimum(cols + k, W - 1)
    per = max(1, band_cells // max(1, (b1 - b0) * c))  # coarse rows a band
    lim2 = slope_limit * slope_limit

    def steeper(z0, zm, zp, nm, np_):
        zm, zp = zm.astype(np.float64), zp.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            back = np.where(nm > 0, (z0 - zm) / (np.maximum(nm, 1) * res), 0.0)
            fwd = np.where(np_ > 0, (zp - z0) / (np.maximum(np_, 1) * res), 0.0)
        return np.maximum(np.abs(back), np.abs(fwd))

    bands = []
    for m0 in range(0, Hc, per):
        m1 = min(Hc, m0 + per)
        r0, r1 = i0 + m0 * c, min(i1, i0 + m1 * c)  # the band's own rows
        bands.append((m0, m1, r0, r1, max(0, r0 - k), min(H, r1 + k)))
    from concurrent.futures import ThreadPoolExecutor

    # the next band's heights are read (decoded, for a compressed raster) while this
    # one's walls are computed
    pool = ThreadPoolExecutor(max_workers=1) if len(bands) > 1 else None
    nxt = None
    for n, (m0, m1, r0, r1, a0, a1) in enumerate(bands):
        e32 = nxt.result() if nxt is not None else measured_heights(terrain, a0, a1, b0, b1)
        if pool is not None and n + 1 < len(bands):
            nxt = pool.submit(measured_heights, terrain, bands[n + 1][4], bands[n + 1][5], b0, b1)
        e32 = np.asarray(e32, dtype=np.float32)
        known = np.isfinite(e32)
        # step walls of the band's own cells (their neighbours are in the halo read)
        step = _neighbour_step(e32, known, res, step_m, climb)
        core = step[r0 - a0:r1 - a0, j0 - b0:j1 - b0]
        out[m0:m1] |= _block_reduce(core, c, np.any, False)
        # slope walls at the sampled centres of the band's coarse cells
        r = np.arange(r0, r1)
        r = r[r % c == c // 2]
        if r.size and cols.size:
            rm, rp = np.maximum(r - k, 0), np.minimum(r + k, H - 1)
            R, C = (r - a0)[:, None], (cols - b0)[None, :]
            e = e32  # the sampled points' differences in float64 (steeper)
            z0 = e[R, C].astype(np.float64)
            gx = steeper(z0, e[R, (cm - b0)[None, :]], e[R, (cp - b0)[None, :]],
                         (cols - cm)[None, :], (cp - cols)[None, :])
            gy = steeper(z0, e[(rm - a0)[:, None], C], e[(rp - a0)[:, None], C],
                         (r - rm)[:, None], (rp - r)[:, None])
            s2 = gx * gx + gy * gy
            with np.errstate(invalid="ignore"):
                out[np.ix_((r - i0) // c, cj)] |= np.isfinite(s2) & (s2 > lim2)
    if pool is not None:
        pool.shutdown()
    return out

