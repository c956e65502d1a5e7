"""Raster layers from per-cell elevations: hole filling, the ground filter, obstacles,
uncertainty, and the resolution check (is the grid far finer than the point spacing?)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError, DegenerateInput
from ..model.terrain import FILLED, MEASURED, UNKNOWN
from ..model.vehicle import Vehicle
from .common import obstacle_height_m


def _box_sums(Ep: np.ndarray, Mp: np.ndarray, pad: int, h: int, idx):
    """Sums of ``Ep`` (float64) and ``Mp`` (counts) over the (2h+1)^2 box around each cell
    (``idx`` = (rows, cols) of the cells in the unpadded frame, or None for every cell);
    ``Ep``/``Mp`` are zero-padded by ``pad >= h``.

    Row sums first (offsets -h..h in order), then the column sum of those (the same order),
    so a cell's sums are the same floating-point operations whatever array or window holds
    it: the gathered form (few cells) and the sliced form (every cell) agree bit for bit."""
    H, W = Ep.shape[0] - 2 * pad, Ep.shape[1] - 2 * pad
    if idx is not None:
        ii, jj = idx
        s = np.zeros(ii.shape[0])
        c = np.zeros(ii.shape[0], dtype=np.int32)
        for di in range(-h, h + 1):
            r = ii + (pad + di)
            rs = np.zeros(ii.shape[0])
            rc = np.zeros(ii.shape[0], dtype=np.int32)
            for dj in range(-h, h + 1):
                q = jj + (pad + dj)
                rs += Ep[r, q]
                rc += Mp[r, q]
            s += rs
            c += rc
        return s, c
    rows = slice(pad - h, pad + H + h)
    R = np.zeros((H + 2 * h, W))
    Rc = np.zeros((H + 2 * h, W), dtype=np.int32)
    for dj in range(-h, h + 1):
        cols = slice(pad + dj, pad + dj + W)
        R += Ep[rows, cols]
        Rc += Mp[rows, cols]
    s = np.zeros((H, W))
    c = np.zeros((H, W), dtype=np.int32)
    for di in range(-h, h + 1):
        s += R[h + di:h + di + H]
        c += Rc[h + di:h + di + H]
    return s, c


def _fill_levels(E: np.ndarray, measured: np.ndarray, max_half: int):
    """Hole filling by progressive normalised box filtering.

    An empty cell takes the mean of the measured cells in the smallest square window of
    half-width h = 1, 2, 4, ... cells (``max_half`` always among them) that holds any.
    Cells still empty after ``max_half`` get their nearest measured cell's value (a
    working value for the ground filter and gradients only; they stay UNKNOWN).

    The box sums are taken in a fixed order of offsets (:func:`_box_sums`), only around
    the empty cells when they are few: a cell's value depends on its (2 max_half + 1)^2
    neighbourhood alone, bit for bit, so windows of a map (plus a halo) fill as the whole
    map does.

    Returns (values filled everywhere, level), level = the half-width that filled each
    cell: 0 for measured cells, ``max_half + 1`` for nearest-neighbour values."""
    from scipy import ndimage

    out = np.where(measured, E, np.nan)
    level = np.where(measured, 0, -1).astype(np.int32)
    todo = ~measured
    if not todo.any():
        return out, level
    if max_half >= 1:
        H, W = E.shape
        # a box of half-width max(H, W) - 1 already holds every cell of the grid from any
        # cell: larger ones sum the same cells (plus zeros, in the same order), so the
        # boxes are clamped there (a fill radius of 1e9 cells costs no more than the grid)
        cap = max(1, max(H, W) - 1)
        pad = min(max_half, cap)
        Ep = np.zeros((H + 2 * pad, W + 2 * pad))
        Ep[pad:pad + H, pad:pad + W] = np.where(measured, E, 0.0)
        Mp = np.zeros((H + 2 * pad, W + 2 * pad), dtype=np.int32)
        Mp[pad:pad + H, pad:pad + W] = measured
        halves = sorted({*(2**k for k in range(0, max(1, max_half).bit_length()) if 2**k < max_half),
                         max_half})
        ii, jj = np.nonzero(todo)
        for h in halves:
            he = min(h, cap)
            size = 2 * he + 1
            if ii.shape[0] * size <= H * W:  # few cells: gather around them
                s, c = _box_sums(Ep, Mp, pad, he, (ii, jj))
            else:
                S, C = _box_sums(Ep, Mp, pad, he, None)
                s, c = S[ii, jj], C[ii, jj]
                del S, C
            hit = c > 0
            if hit.any():
                hi, hj = ii[hit], jj[hit]
                out[hi, hj] = s[hit] / c[hit]
                level[hi, hj] = h
                ii, jj = ii[~hit], jj[~hit]
            if ii.shape[0] == 0:
                return out, level
        del Ep, Mp
    rest = level < 0
    _nearest_fill(out, level, rest, max_half + 1)
    return out, level


#: Above this many separate regions of far holes, :func:`_nearest_fill` runs one feature
#: transform over their common box instead of one per region.
NEAREST_FILL_REGIONS = 4096


def _nearest_fill(out: np.ndarray, level: np.ndarray, rest: np.ndarray, code: int) -> None:
    """``out[rest]`` = the value of the nearest cell outside ``rest`` (Euclidean, scipy's
    feature transform).  Each 8-connected region of ``rest`` is solved on its bounding box
    plus a margin of half its size and two cells, which holds its nearest outside cells
    (the region's rim is outside ``rest``, no farther than the box's half size); many
    regions share one transform over their common box."""
    from scipy import ndimage

    H, W = rest.shape
    lab, n = ndimage.label(rest, structure=np.ones((3, 3), bool))
    boxes = ndimage.find_objects(lab)
    if n > NEAREST_FILL_REGIONS:
        r0 = min(b[0].start for b in boxes)
        r1 = max(b[0].stop for b in boxes)
        c0 = min(b[1].start for b in boxes)
        c1 = max(b[1].stop for b in boxes)
        m = max(r1 - r0, c1 - c0) // 2 + 2
        todo = [(None, max(0, r0 - m), min(H, r1 + m), max(0, c0 - m), min(W, c1 + m))]
    else:
        todo = []
        for k, b in enumerate(boxes, start=1):
            m = max(b[0].stop - b[0].start, b[1].stop - b[1].start) // 2 + 2
            todo.append((k, max(0, b[0].start - m), min(H, b[0].stop + m),
                         max(0, b[1].start - m), min(W, b[1].stop + m)))
    for k, r0, r1, c0, c1 in todo:
        sub = rest[r0:r1, c0:c1]
        _, (ii, jj) = ndimage.distance_transform_edt(sub, return_indices=True)
        mine = sub if k is None else (lab[r0:r1, c0:c1] == k)
        o = out[r0:r1, c0:c1]
        o[mine] = o[ii[mine], jj[mine]]
        level[r0:r1, c0:c1][mine] = code


#: The ground filter runs on cells of at least this size (min-pooled from finer grids):
#: it looks for objects metres across, and a 4x smaller raster makes it 4x cheaper.
PMF_CELL_M = 1.0


def _run_extreme(a: np.ndarray, w: int, axis: int, op) -> np.ndarray:
    """``op`` (np.minimum / np.maximum) over the centred run of ``w`` (odd) cells along
    ``axis``, edges extended (scipy's mode="nearest"): log2(w) + 1 whole-array passes
    (runs of 1, 2, 4, ... cells, then two overlapping runs), exact like any min / max."""
    r = w // 2
    n = a.shape[axis]
    widths = [(0, 0), (0, 0)]
    widths[axis] = (r, r)
    m = np.pad(a, widths, mode="edge")
    span = 1
    while span * 2 <= w:
        lo = [slice(None), slice(None)]
        hi = [slice(None), slice(None)]
        lo[axis] = slice(0, m.shape[axis] - span)
        hi[axis] = slice(span, None)
        m = op(m[tuple(lo)], m[tuple(hi)])
        span *= 2
    if span == w:
        lo = [slice(None), slice(None)]
        lo[axis] = slice(0, n)
        return np.ascontiguousarray(m[tuple(lo)])
    lo = [slice(None), slice(None)]
    hi = [slice(None), slice(None)]
    lo[axis] = slice(0, n)
    hi[axis] = slice(w - span, w - span + n)
    return op(m[tuple(lo)], m[tuple(hi)])


#: Rows per strip of :func:`_run_strips` (a strip's passes stay in the CPU caches).
STRIP_ROWS = 128


def _run_strips(a: np.ndarray, w: int, axis: int, op) -> np.ndarray:
    """:func:`_run_extreme` on strips of :data:`STRIP_ROWS` rows (plus, along axis 0, the
    w // 2 rows either side each output row needs): the same values, with the doubling
    passes working in cache instead of streaming the whole array each time."""
    H = a.shape[0]
    if H <= 2 * STRIP_ROWS:
        return _run_extreme(a, w, axis, op)
    out = np.empty_like(a)
    r = w // 2
    S = STRIP_ROWS
    for r0 in range(0, H, S):
        r1 = min(H, r0 + S)
        if axis == 1:
            out[r0:r1] = _run_extreme(a[r0:r1], w, 1, op)
        else:
            # rows [r0 - r, r1 + r) hold every row these outputs reach; edge extension
            # inside the strip only touches outputs the strip does not keep, except at
            # the array's own edges, where it is the true one
            lo, hi = max(0, r0 - r), min(H, r1 + r)
            out[r0:r1] = _run_extreme(a[lo:hi], w, 0, op)[r0 - lo:r1 - lo]
    return out


def _opening(a: np.ndarray, w: int) -> np.ndarray:
    """Grey opening with a w x w square, edges extended: equal to
    ``scipy.ndimage.grey_opening(a, size=(w, w), mode="nearest")`` (w odd), a few times
    quicker (separable runs of doubling length instead of scipy's sliding-window lists,
    strip by strip)."""
    e = _run_strips(_run_strips(a, w, 1, np.minimum), w, 0, np.minimum)
    return _run_strips(_run_strips(e, w, 1, np.maximum), w, 0, np.maximum)


def pmf_windows(res: float, max_object_m: float, cell_m: float = None) -> tuple[int, list[int]]:
    """(pooling factor f, the opening windows in pooled cells) of :func:`_pmf_nonground`."""
    cell_m = PMF_CELL_M if cell_m is None else cell_m
    f = max(1, int(math.floor(cell_m / res + 1e-9)))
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
    return f, windows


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
    # pooling by more than the grid's larger side makes one pooled cell whatever the
    # factor: pool (and repeat back) by at most that, not by a factor of 1 / res (a
    # 60 x 80 grid at 0.1 mm was padded to 10,000 x 10,000 cells); c keeps the true factor
    fp = min(f, max(H, W))
    if fp > 1:
        Hc, Wc = -(-H // fp), -(-W // fp)
        pad = np.pad(A.astype(np.float32), ((0, Hc * fp - H), (0, Wc * fp - W)), mode="edge")
        work = pad.reshape(Hc, fp, Wc, fp).min(axis=(1, 3))
    else:
        work = A.astype(np.float32)
    c = res * f
    _, windows = pmf_windows(res, max_object_m, cell_m)
    # a window of 2 n - 1 cells or more reaches every cell of the (pooled) grid from any
    # cell (edges extended): its opening is the grid's minimum everywhere, as for any
    # larger window, and the windows after it lower nothing more.  So an opening's window
    # is clamped there and the loop ends at it (the same result; the thresholds keep the
    # true windows): max_object_m = 1e9 costs no more than the grid
    cap = 2 * max(work.shape) - 1
    prev = work
    nonground = np.zeros(work.shape, dtype=bool)
    w_prev = None
    for w in windows:
        opened = _opening(prev, min(w, cap))
        dh = dh0 if w_prev is None else min(dh_max, dh0 + slope * (w - w_prev) * c)
        nonground |= (prev - opened) > dh
        prev = opened
        w_prev = w
        if w >= cap:
            break

    def up(a):
        return np.repeat(np.repeat(a, fp, axis=0), fp, axis=1)[:H, :W] if fp > 1 else a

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


def _obstacles(E_all, known, res, thr, climb, pmf=None, within=None, region_cells=None):
    """Combine the three obstacle tests (see :func:`terrain_from_points`).

    ``climb`` is tan(max pitch), the slope allowance of the step test.  ``pmf`` is
    (nonground, ground surface) from :func:`_pmf_nonground`: cells standing more than ``thr``
    above the filter's ground are obstacles if their connected non-ground region touches a
    step or within-cell obstacle (openings also cut smooth hill tops, which have no such
    edge).

    ``region_cells`` = L (cells) keeps that test local: a region whose bounding box spans
    at most L cells on both axes counts whole, as above; a larger one (a ridge, a wide
    raised area: no object the filter looks for) only within L / 2 steps (8-connected,
    inside the region) of a seed.  A cell's result then depends on its neighbourhood of
    about 1.5 L cells alone, so windows of a map with that halo agree with the whole map.
    None: regions of any size count whole (the test is global)."""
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
            eight = np.ones((3, 3), bool)
            lab, nlab = ndimage.label(nonground, structure=eight)
            hit = np.bincount(lab[seed], minlength=nlab + 1) > 0
            hit[0] = False
            if region_cells is not None:
                boxes = ndimage.find_objects(lab)
                ext = np.zeros(nlab + 1, dtype=np.int64)
                for k in np.flatnonzero(hit[1:]) + 1:
                    b = boxes[k - 1]
                    ext[k] = max(b[0].stop - b[0].start, b[1].stop - b[1].start)
                big = hit & (ext > int(region_cells))
                hit &= ~big
                for k in np.flatnonzero(big):
                    b = boxes[k - 1]
                    reg = lab[b] == k
                    grown = ndimage.binary_dilation(seed[b] & reg, structure=eight,
                                                    iterations=max(1, int(region_cells) // 2),
                                                    mask=reg)
                    obst[b] |= grown & above[b]
            obst |= hit[lab] & above
    return obst & known


def layers_halo(res: float, *, fill_holes: bool = True, max_fill_m: float | None = None,
                max_object_m: float = 40.0, points: bool = False) -> int:
    """Cells of halo a window needs for :func:`build_layers` to give its cells exactly the
    values the whole map gives them (``region_cells`` as build_layers sets it).

    The reach adds up as: the hole fill's box (``max_half`` cells); the ground filter's
    openings, Rc = f * sum(w_k - 1) + f pooled cells (f the pooling factor); the
    nearest-cell values holes beyond ``max_half`` get, whose source lies up to
    sqrt(2) (Rc + max_half) cells away; the region test's L + L / 2 cells (a region
    must be seen whole to be sized); a few cells for the step and within-cell tests."""
    if max_fill_m is None:
        max_fill_m = max(2.0, 3.0 * res)
    max_half = int(math.floor(max_fill_m / res + 1e-9)) if fill_holes else 0
    reach = 3 + (3 if points else 0)
    if max_object_m and max_object_m > 0:
        f, windows = pmf_windows(res, max_object_m)
        rc = f * sum(w - 1 for w in windows) + f
        L = region_cells(res, max_object_m)
        reach += L + L // 2 + rc + int(math.ceil(math.sqrt(2.0) * (rc + max_half + 2)))
    return int(reach + 2 * max_half + 2)


def halo_parts(res: float, *, fill_holes: bool = True, max_fill_m: float | None = None,
               max_object_m: float = 40.0, points: bool = False) -> tuple[int, int, int]:
    """(dep, small, full) halos of :func:`build_layers` (cells).

    ``full`` is :func:`layers_halo`, enough in every case.  ``dep`` is how far a cell's
    layers reach into the working heights when no cell near it lies farther than
    ``max_half`` from data (no nearest-cell values involved); then the layers of a block
    need only ``small`` = dep + max_half + 2 cells of halo.  :func:`far_holes_near` tells
    whether that holds for a block."""
    if max_fill_m is None:
        max_fill_m = max(2.0, 3.0 * res)
    max_half = int(math.floor(max_fill_m / res + 1e-9)) if fill_holes else 0
    dep = 3 + (3 if points else 0)
    if max_object_m and max_object_m > 0:
        f, windows = pmf_windows(res, max_object_m)
        rc = f * sum(w - 1 for w in windows) + f
        L = region_cells(res, max_object_m)
        dep += L + L // 2 + rc
    return dep, dep + max_half + 2, layers_halo(res, fill_holes=fill_holes, max_fill_m=max_fill_m,
                                                 max_object_m=max_object_m, points=points)


def far_holes_near(measured: np.ndarray, box, max_half: int) -> bool:
    """Whether any cell of ``measured[box]`` (a (rows, cols) slice pair) has no measured
    cell within Chebyshev distance ``max_half`` -- a cell that would take a nearest-cell
    value.  ``measured`` must hold ``max_half`` cells around the box (or the map's edge)."""
    r, c = box
    H, W = measured.shape
    a0, a1 = max(0, r.start - max_half), min(H, r.stop + max_half)
    b0, b1 = max(0, c.start - max_half), min(W, c.stop + max_half)
    m = measured[a0:a1, b0:b1]
    if max_half > 0:
        m = m.view(np.uint8)
        w = 2 * max_half + 1
        m = _run_extreme(_run_extreme(m, w, 1, np.maximum), w, 0, np.maximum)
    sub = m[r.start - a0:r.stop - a0, c.start - b0:c.stop - b0]
    return not bool(sub.all())


def region_cells(res: float, max_object_m: float) -> int:
    """L of :func:`_obstacles`: 1.5 times the largest object, in cells."""
    return max(4, int(math.ceil(1.5 * max_object_m / res)))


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
        # (a 3 x 3 minimum, edges extended: scipy's minimum_filter, by exact runs)
        slope = _run_extreme(_run_extreme(_robust_gradient(E_all, res), 3, 1, np.minimum), 3, 0,
                             np.minimum)
        np.minimum(slope, np.float32(climb), out=slope)
        within = within_fn(E_all, thr + slope * (res * math.sqrt(2.0)))
    obst = _obstacles(E_all, known, res, thr, climb, pmf, within,
                      region_cells(res, max_object_m) if pmf is not None else None)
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
