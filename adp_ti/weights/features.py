"""Environment features of a planning query, read from the map (no torch).

The fuzzy weight network (:mod:`adp_ti.weights.fuzzy`, paper Section 2.1) takes the obstacle
density x2 and the ground unevenness x3 on a 0-100 scale.  When a caller does not give
them, they are measured here over the region the query spans:

* **Region.**  The axis-aligned bounding box of the start and goal positions, padded on
  every side by ``margin_m`` (default ``max(5 m, 0.25 * |goal - start|)``: a detour
  around an obstacle between them stays inside it), clipped to the map.  With only one
  of start / goal the box is that point padded by the margin (5 m); with neither, the
  whole map.  Poses may be (x, y) or (x, y, heading); only x, y are used.

* **Obstacle density** (0-100).  A raw cell share of obstacles misjudges clutter: the
  paper's high-density scene has *many small* blocks and a smaller occupied share than
  the low-density scene's few large blocks, yet it is the harder one to drive through.
  So the density counts the *constrained* area instead: the share ``a`` of region cells
  that lie within ``d0`` of a blocked cell (an obstacle or unknown terrain, the cell
  itself included), where ``d0 = vehicle length + minimum turning radius`` (5.8 m for
  the default vehicle) is the distance at which an obstacle ahead already forces the
  vehicle to steer.  ``density = 100 * min(1, a / A_SAT)`` with ``A_SAT = 0.5``: when
  half the area is constrained, every route is hemmed in and the density saturates.
  The paper scene gives 40-50 (low) and 70-85 (high) on the whole map (seeds 0, 1).

* **Ground unevenness** (0-100).  Heights of blocked cells are replaced by those of the
  nearest free cell (an obstacle is not rough ground), a least-squares plane is
  removed (a uniform incline is a slope, not unevenness), and the residual ``r`` is
  split at the vehicle's scale with a square moving average over the wheelbase
  (``k = odd(wheelbase / resolution)`` cells):

  - ``s_rms``: RMS slope angle of the smoothed residual (the body, resting on four
    wheels a wheelbase apart, follows that surface): pitch/roll excitation;
  - ``h_rms``: RMS of ``r - smoothed r``, bumps shorter than the wheelbase: the jolts
    and the threat to ground clearance.

  ``unevenness = 100 * min(1, hypot(s_rms / S_REF, h_rms / H_REF))`` with
  ``S_REF = min(max pitch, max roll)`` (20 deg for the default vehicle) and
  ``H_REF = ground clearance`` (0.30 m): the scale saturates when a typical point is
  at the vehicle's limit, and 50 means RMS values of half the limits, i.e. peaks
  (about twice the RMS) at the limits.  Both statistics are taken over the free cells
  of the region; fewer than 3 free cells give 0.  The paper scene gives about 50 on
  the whole map (hills of 2-5 m over tens of metres, steep mounds, rocks).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..model.terrain import Terrain
from ..model.vehicle import Vehicle

#: Share of constrained area at which the obstacle density saturates at 100.
A_SAT = 0.5
#: Smallest padding of a query region (metres).
MIN_MARGIN_M = 5.0
#: Padding as a fraction of the start-goal distance.
MARGIN_FRACTION = 0.25


def _xy(point, name: str) -> tuple[float, float]:
    try:
        p = np.asarray(point, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be (x, y) or (x, y, heading), got {point!r}") from None
    if p.size not in (2, 3) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name} must be finite (x, y) or (x, y, heading), got {point!r}")
    return float(p[0]), float(p[1])


def query_region(terrain: Terrain, start=None, goal=None, margin_m: float | None = None
                 ) -> tuple[slice, slice]:
    """(row slice, column slice) of the cells a query from ``start`` to ``goal`` spans.

    See the module docstring.  The region has at least 3 x 3 cells (or the map, if
    smaller)."""
    points = [_xy(p, n) for p, n in ((start, "start"), (goal, "goal")) if p is not None]
    if not points:
        return slice(0, terrain.height), slice(0, terrain.width)
    pts = np.array(points)
    if margin_m is None:
        span = float(np.hypot(*(pts.max(0) - pts.min(0))))
        margin_m = max(MIN_MARGIN_M, MARGIN_FRACTION * span)
    elif not (math.isfinite(margin_m) and margin_m >= 0):
        raise ConfigError(f"margin_m must be finite and >= 0, got {margin_m!r}")
    (x0, y0), (x1, y1) = pts.min(0) - margin_m, pts.max(0) + margin_m
    ox, oy = terrain.origin_m
    res = terrain.resolution_m

    def span_cells(lo, hi, origin, n):
        a = int(math.floor((lo - origin) / res))
        b = int(math.floor((hi - origin) / res)) + 1
        a, b = max(0, a), min(n, b)
        if b - a < 3:  # also covers a box entirely off the map
            mid = min(max((a + b) // 2, 0), n)
            a = max(0, min(mid - 1, n - 3))
            b = min(n, a + 3)
        return slice(a, b)

    return span_cells(y0, y1, oy, terrain.height), span_cells(x0, x1, ox, terrain.width)


def constraint_distance_m(vehicle: Vehicle) -> float:
    """d0 of the obstacle density: vehicle length + minimum turning radius."""
    return vehicle.length_m + vehicle.min_turning_radius_m


def obstacle_density(terrain: Terrain, start=None, goal=None, *, vehicle: Vehicle | None = None,
                     margin_m: float | None = None) -> float:
    """Obstacle density x2 on 0-100 over the query region (formula in the module doc)."""
    vehicle = vehicle or Vehicle()
    rows, cols = query_region(terrain, start, goal, margin_m)
    dist = terrain.obstacle_distance_m[rows, cols]
    share = float(np.mean(dist < constraint_distance_m(vehicle)))
    return float(100.0 * min(1.0, share / A_SAT))


def unevenness_components(terrain: Terrain, start=None, goal=None, *,
                          vehicle: Vehicle | None = None, margin_m: float | None = None
                          ) -> tuple[float, float]:
    """(s_rms in radians, h_rms in metres) of the query region (see the module doc)."""
    from scipy import ndimage

    vehicle = vehicle or Vehicle()
    rows, cols = query_region(terrain, start, goal, margin_m)
    z = np.asarray(terrain.elevation_filled[rows, cols], dtype=np.float64)
    free = terrain.blocked[rows, cols] == 0
    if np.count_nonzero(free) < 3:
        return 0.0, 0.0
    if not np.all(free):  # blocked cells take the height of the nearest free cell
        _, (ii, jj) = ndimage.distance_transform_edt(~free, return_indices=True)
        z = z[ii, jj]
    res = terrain.resolution_m
    yy, xx = np.mgrid[0:z.shape[0], 0:z.shape[1]] * res
    A = np.stack([xx[free], yy[free], np.ones(np.count_nonzero(free))], axis=1)
    coef, *_ = np.linalg.lstsq(A, z[free], rcond=None)
    r = z - (coef[0] * xx + coef[1] * yy + coef[2])
    k = max(1, int(round(vehicle.wheelbase_m / res)))
    k += 1 - k % 2  # odd, so the window is centred
    smooth = ndimage.uniform_filter(r, size=k, mode="nearest")
    gy, gx = np.gradient(smooth, res)
    tilt = np.arctan(np.hypot(gx, gy))
    s_rms = float(np.sqrt(np.mean(tilt[free] ** 2)))
    h_rms = float(np.sqrt(np.mean((r - smooth)[free] ** 2)))
    return s_rms, h_rms


def ground_unevenness(terrain: Terrain, start=None, goal=None, *, vehicle: Vehicle | None = None,
                      margin_m: float | None = None) -> float:
    """Ground unevenness x3 on 0-100 over the query region (formula in the module doc)."""
    vehicle = vehicle or Vehicle()
    s_rms, h_rms = unevenness_components(terrain, start, goal, vehicle=vehicle,
                                         margin_m=margin_m)
    s_ref = min(vehicle.max_pitch_rad, vehicle.max_roll_rad)
    h_ref = vehicle.ground_clearance_m
    return float(100.0 * min(1.0, math.hypot(s_rms / s_ref, h_rms / h_ref)))
