"""Raster layers from per-cell elevations: hole filling, the ground filter, obstacles,
uncertainty, and the resolution check (is the grid far finer than the point spacing?)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError, DegenerateInput
from ..model.terrain import FILLED, MEASURED, UNKNOWN
from ..model.vehicle import Vehicle
from .common import obstacle_height_m


def _fill_levels(E: np.ndarray, measured: np.ndarray, max_half: int):
    """Hole filling by progressive normalised box filtering.

    An empty cell takes the mean of the measured cells in the smallest square window of
    half-width h = 1, 2, 4, ... cells (``max_half`` always among them) that holds any.
    Cells still empty after ``max_half`` get their nearest measured cell's value (a
    working value for the ground filter and gradients only; they stay UNKNOWN).

    Returns (values filled everywhere, level), level = the half-width that filled each
    cell: 0 for measured cells, ``max_half + 1`` for nearest-neighbour values."""
    from scipy import ndimage

    out = np.where(measured, E, np.nan)
    level = np.where(measured, 0, -1).astype(np.int32)
    todo = ~measured
    if not todo.any():
        return out, level
    if max_half >= 1:
        ref = float(np.mean(E[measured]))
        num0 = np.where(measured, E - ref, 0.0)
        den0 = measured.astype(np.float64)
        halves = sorted({*(2**k for k in range(0, max(1, max_half).bit_length()) if 2**k < max_half),
                         max_half})
        for h in halves:
            size = 2 * h + 1
            den = ndimage.uniform_filter(den0, size=size, mode="constant")
            hit = todo & (den > 0.5 / size**2)
            if hit.any():
                num = ndimage.uniform_filter(num0, size=size, mode="constant")
                out[hit] = num[hit] / den[hit] + ref
                level[hit] = h
                todo &= ~hit
            if not todo.any():
                return out, level
    _, (ii, jj) = ndimage.distance_transform_edt(np.where(level >= 0, False, True),
                                                 return_indices=True)
    rest = level < 0
    out[rest] = out[ii[rest], jj[rest]]
    level[rest] = max_half + 1
    return out, level


#: The ground filter runs on cells of at least this size (min-pooled from finer grids):
#: it looks for objects metres across, and a 4x smaller raster makes it 4x cheaper.
PMF_CELL_M = 1.0


def _pmf_nonground(A: np.ndarray, res: float, dh0: float, slope: float, dh_max: float,
                   max_object_m: float, cell_m: float = PMF_CELL_M) -> tuple[np.ndarray, np.ndarray]:
    """Progressive morphological filter on a raster (Zhang et al. 2003, IEEE TGRS 41(4)).

    Openings with square windows of w_k = 2 * 2**k + 1 cells (3, 5, 9, 17, ...) up to the
    largest object; at step k a cell is non-ground if the opening lowered it by more than
    dh_k = min(dh_max, dh0 + slope * (w_k - w_{k-1}) * c) (dh_0 = dh0 for the first), c
    the filter's cell size.  Grids finer than ``cell_m`` are min-pooled by an integer
    factor first (the minimum keeps the ground) and the results repeated back.
    Returns (nonground mask, ground surface = the last opening), both (H, W)."""
    from scipy import ndimage

    H, W = A.shape
    f = max(1, int(math.floor(cell_m / res + 1e-9)))
    if f > 1:
        Hc, Wc = -(-H // f), -(-W // f)
        pad = np.pad(A.astype(np.float32), ((0, Hc * f - H), (0, Wc * f - W)), mode="edge")
        work = pad.reshape(Hc, f, Wc, f).min(axis=(1, 3))
    else:
        work = A.astype(np.float32)
    c = res * f
    w_max = max(3, 2 * int(max_object_m / c / 2) + 1)
    windows = []
    k = 0
    while True:
        w = 2 * 2**k + 1
        if w >= w_max:
            windows.append(w_max)
            break
        windows.append(w)
        k += 1
    prev = work
    nonground = np.zeros(work.shape, dtype=bool)
    w_prev = None
    for w in windows:
        opened = ndimage.grey_opening(prev, size=(w, w), mode="nearest")
        dh = dh0 if w_prev is None else min(dh_max, dh0 + slope * (w - w_prev) * c)
        nonground |= (prev - opened) > dh
        prev = opened
        w_prev = w

    def up(a):
        return np.repeat(np.repeat(a, f, axis=0), f, axis=1)[:H, :W] if f > 1 else a

    return up(nonground), up(prev)


def _neighbour_step(E: np.ndarray, known: np.ndarray, res: float, thr: float, slope):
    """Cells standing above a 4-neighbour by more than thr + slope*res, or above a diagonal
    neighbour by more than thr + slope*res*sqrt(2) (walls between cells); ``slope`` is a
    scalar or an (H, W) array."""
    H, W = E.shape
    P = np.full((H + 2, W + 2), np.inf, dtype=np.float32)
    P[1:-1, 1:-1] = np.where(known, E, np.inf)
    m4 = np.minimum(P[0:H, 1:W + 1], P[2:H + 2, 1:W + 1])
    np.minimum(m4, P[1:H + 1, 0:W], out=m4)
    np.minimum(m4, P[1:H + 1, 2:W + 2], out=m4)
    md = np.minimum(P[0:H, 0:W], P[0:H, 2:W + 2])
    np.minimum(md, P[2:H + 2, 0:W], out=md)
    np.minimum(md, P[2:H + 2, 2:W + 2], out=md)
    Ec = P[1:-1, 1:-1]
    with np.errstate(invalid="ignore"):
        np.subtract(Ec, m4, out=m4)
        np.subtract(Ec, md, out=md)
        step = m4 > thr + slope * res
        step |= md > thr + slope * (res * math.sqrt(2.0))
    return step & known


def _robust_gradient(E: np.ndarray, res: float) -> np.ndarray:
    """|grad E| (float32) from the smaller one-sided difference on each axis: a plane's
    slope, but not inflated next to a step (cells beside a wall keep their own slope)."""
    E = np.asarray(E, dtype=np.float32)
    H, W = E.shape
    g2 = np.zeros((H, W), dtype=np.float32)
    for axis, n in ((1, W), (0, H)):
        d = np.abs(np.diff(E, axis=axis))
        g = np.empty((H, W), dtype=np.float32)
        if axis == 1:
            np.minimum(d[:, 1:], d[:, :-1], out=g[:, 1:-1])
            g[:, 0], g[:, -1] = d[:, 0], d[:, -1]
        else:
            np.minimum(d[1:], d[:-1], out=g[1:-1])
            g[0], g[-1] = d[0], d[-1]
        g *= g
        g2 += g
    np.sqrt(g2, out=g2)
    g2 /= np.float32(res)
    return g2


def _obstacles(E_all, known, res, thr, climb, pmf=None, within=None):
    """Combine the three obstacle tests (see :func:`terrain_from_points`).

    ``climb`` is tan(max pitch), the slope allowance of the step test.  ``pmf`` is
    (nonground, ground surface) from :func:`_pmf_nonground`: cells standing more than ``thr`` above the filter's ground
    are obstacles if their connected non-ground region touches a step or within-cell
    obstacle (openings also cut smooth hill tops, which have no such edge)."""
    from scipy import ndimage

    step = _neighbour_step(E_all, known, res, thr, climb)
    seed = step if within is None else (step | within)
    obst = seed.copy()
    if pmf is not None:
        nonground, ground = pmf
        with np.errstate(invalid="ignore"):
            above = (E_all - ground) > thr
        nonground = nonground & known
        if nonground.any() and seed.any():
            lab, nlab = ndimage.label(nonground, structure=np.ones((3, 3), bool))
            hit = np.bincount(lab[seed], minlength=nlab + 1) > 0
            hit[0] = False
            obst |= hit[lab] & above
    return obst & known


def _uncertainty(valid, count, var, fill_level, max_fill_half, sigma_ref, n_ref):
    """U in [0, 1] (see :func:`terrain_from_points`), float32."""
    meas = valid == MEASURED
    if count is not None:
        n = count.astype(np.float32)
        v = var.astype(np.float32)
        keep_sigma = np.float32(sigma_ref**2) / (v + np.float32(sigma_ref**2))
        keep_n = n / (n + np.float32(n_ref)) if n_ref > 0 else np.ones_like(n)
        U_meas = 1.0 - keep_sigma * keep_n
    else:
        U_meas = np.zeros(valid.shape, dtype=np.float32)
    frac = np.clip(fill_level.astype(np.float32) / np.float32(max(max_fill_half, 1)), 0.0, 1.0)
    U = np.where(meas, U_meas, np.where(valid == FILLED, 0.5 + 0.5 * frac, 1.0))
    return np.clip(U, 0.0, 1.0).astype(np.float32)


def build_layers(E, count, var, res, *, fill_holes, max_fill_m, vehicle, obstacle_m,
                  ground_slope, dh_max_m, max_object_m, sigma_ref_m, density_ref,
                  within_fn=None):
    """From per-cell elevation (NaN where empty) to the full set of layers."""
    measured = np.isfinite(E)
    if not measured.any():
        raise DegenerateInput("no cell holds a finite elevation")
    max_half = 0
    if max_fill_m is None:
        max_fill_m = max(2.0, 3.0 * res)
    if fill_holes:
        if not (math.isfinite(max_fill_m) and max_fill_m >= 0):
            raise ConfigError(f"max_fill_m must be >= 0, got {max_fill_m!r}")
        max_half = int(math.floor(max_fill_m / res + 1e-9))
    # working copy filled everywhere (ground filter, gradients); terrain copy within limit
    E_all, level_all = _fill_levels(E, measured, max_half)
    valid = np.full(E.shape, UNKNOWN, dtype=np.uint8)
    valid[measured] = MEASURED
    filled = (level_all > 0) & (level_all <= max_half)
    valid[filled] = FILLED
    known = valid != UNKNOWN
    elevation = np.where(known, E_all, np.nan).astype(np.float32)

    v = vehicle or Vehicle()
    thr = obstacle_height_m(v) if obstacle_m is None else float(obstacle_m)
    climb = math.tan(v.max_pitch_rad)
    pmf = None
    if max_object_m and max_object_m > 0:
        pmf = _pmf_nonground(E_all, res, thr, ground_slope, dh_max_m, max_object_m)
    within = None
    if within_fn is not None:
        from scipy import ndimage

        # within-cell slope allowance: the smallest robust slope in the 3 x 3
        # neighbourhood (a cell half on an object borrows the flat ground beside it), at
        # most the pitch limit, over a whole cell diagonal
        slope = ndimage.minimum_filter(_robust_gradient(E_all, res), size=3, mode="nearest")
        np.minimum(slope, np.float32(climb), out=slope)
        within = within_fn(E_all, thr + slope * (res * math.sqrt(2.0)))
    obst = _obstacles(E_all, known, res, thr, climb, pmf, within)
    U = _uncertainty(valid, count, var, level_all, max(max_half, 1), sigma_ref_m, density_ref)
    info = {
        "obstacle_height_m": thr,
        "climb_slope": climb,
        "max_fill_m": float(max_fill_m) if fill_holes else 0.0,
        "fill_holes": bool(fill_holes),
        "ground_slope": float(ground_slope),
        "dh_max_m": float(dh_max_m),
        "max_object_m": float(max_object_m or 0.0),
        "sigma_ref_m": float(sigma_ref_m),
        "density_ref_points": float(density_ref),
    }
    return elevation, valid, obst, U, info


#: Warn when a grid cell holds on average fewer than this many points of the data's
#: footprint (the resolution is then well below the point spacing).
SPARSE_POINTS_PER_CELL = 0.25
_NICE = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 7.5, 10.0)


def nice_resolution(x: float) -> float:
    """The value of 1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 7.5 x 10**k nearest to x (in ratio)."""
    if not (math.isfinite(x) and x > 0):
        return 1.0
    k = math.floor(math.log10(x))
    cands = [m * 10.0**kk for kk in (k - 1, k, k + 1) for m in _NICE]
    best = min(cands, key=lambda v: abs(math.log(v / x)))
    return float(f"{best:.6g}")


def point_spacing(count: np.ndarray, res: float) -> tuple[float, float]:
    """(mean point spacing in m, footprint area in m^2) from a count raster.

    The footprint is the area of the coarse cells (``f`` x ``f`` fine cells, ``f``
    chosen so a coarse cell holds about 16 points at the bounding box density) that hold
    any point; the spacing is sqrt(footprint / points), the side of the square each point
    covers.  Holes and an irregular outline make the footprint smaller than the bounding
    box, so this does not overstate the spacing."""
    n = float(count.sum())
    H, W = count.shape
    if n <= 0:
        return math.inf, 0.0
    s0 = math.sqrt(H * W * res * res / n)
    f = max(1, int(math.ceil(4.0 * s0 / res)))
    Hc, Wc = -(-H // f), -(-W // f)
    pad = np.zeros((Hc * f, Wc * f), dtype=np.int64)
    pad[:H, :W] = count
    coarse = pad.reshape(Hc, f, Wc, f).sum(axis=(1, 3))
    # cells of the grid in each coarse cell (the last row and column may be partial)
    rows = np.minimum(f, H - np.arange(Hc) * f)
    cols = np.minimum(f, W - np.arange(Wc) * f)
    inside = rows[:, None] * cols[None, :]
    area = float(inside[coarse > 0].sum()) * res * res
    return math.sqrt(area / n), area


def resolution_advice(count: np.ndarray, res: float) -> str | None:
    """A warning (text) when ``res`` is far finer than the point spacing: on the data's
    footprint a cell holds on average fewer than :data:`SPARSE_POINTS_PER_CELL` points,
    so most cells stay empty or filled.  Suggests a resolution near the spacing."""
    spacing, area = point_spacing(count, res)
    if not math.isfinite(spacing) or area <= 0:
        return None
    per_cell = (res / spacing) ** 2
    if per_cell >= SPARSE_POINTS_PER_CELL:
        return None
    measured = 100.0 * float(np.count_nonzero(count)) / count.size
    suggest = nice_resolution(spacing)
    return (f"resolution {res:g} m is far finer than the point spacing (about {spacing:.2g} m, "
            f"{1.0 / spacing**2:.3g} points/m^2 over the data): {per_cell:.2f} points per cell "
            f"and only {measured:.2g} % of the cells hold a point; try a resolution of "
            f"{suggest:g} m (--resolution {suggest:g} / resolution_m={suggest:g})")
