"""Small geometry helpers, one of each (NumPy float64; no Taichi here).

* :func:`wrap_angle` — an angle (or array) wrapped to [-pi, pi);
* :func:`vehicle_centre` — the rear-axle pose's vehicle centre, half a wheelbase ahead;
  :func:`rear_axle` — the inverse (a centre pose's rear axle, half a wheelbase behind);
* :func:`to_local` / :func:`to_world` — world poses <-> map-local poses (the map
  origin subtracted / added back; yaw unchanged), as the evaluators use them.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_scalar(a: float) -> float:
    """:func:`wrap_angle` of a Python float, without its type dispatch (for loops of
    scalar math, such as the Reeds-Shepp word solvers)."""
    r = (a + math.pi) % TWO_PI - math.pi
    return r - TWO_PI if r >= math.pi else r


def wrap_angle(a):
    """``a`` wrapped to [-pi, pi): a float for a Python/NumPy scalar, else an array.
    (Rounding can make the modulo land on +pi itself; that is mapped to -pi.)"""
    if isinstance(a, (int, float, np.floating, np.integer)) and not isinstance(a, bool):
        return wrap_scalar(float(a))
    r = (np.asarray(a, dtype=np.float64) + np.pi) % TWO_PI - np.pi
    return np.where(r >= np.pi, r - TWO_PI, r)


def vehicle_centre(x, y, yaw, vehicle_or_wheelbase):
    """(cx, cy): the point half a wheelbase ahead of the rear-axle centre (x, y, yaw).
    The last argument is a :class:`~adp_ti.Vehicle` or a wheelbase in metres."""
    L = getattr(vehicle_or_wheelbase, "wheelbase_m", vehicle_or_wheelbase)
    h = 0.5 * float(L)
    return x + h * np.cos(yaw), y + h * np.sin(yaw)


def rear_axle(cx, cy, yaw, vehicle_or_wheelbase):
    """(x, y): the rear-axle centre of a vehicle centred on (cx, cy) heading ``yaw``,
    half a wheelbase behind (the inverse of :func:`vehicle_centre`)."""
    L = getattr(vehicle_or_wheelbase, "wheelbase_m", vehicle_or_wheelbase)
    h = 0.5 * float(L)
    return cx - h * np.cos(yaw), cy - h * np.sin(yaw)


def to_local(poses, origin) -> np.ndarray:
    """World poses (..., >= 2) -> float64 copies with ``origin`` (x0, y0) subtracted."""
    loc = np.array(poses, dtype=np.float64, copy=True)
    loc[..., 0] -= origin[0]
    loc[..., 1] -= origin[1]
    return loc


def to_world(poses, origin, out_dtype=np.float64) -> np.ndarray:
    """The inverse of :func:`to_local`: copies with ``origin`` added back."""
    w = np.array(poses, dtype=out_dtype, copy=True)
    w[..., 0] += origin[0]
    w[..., 1] += origin[1]
    return w
