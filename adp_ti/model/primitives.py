"""Motion-primitive tables (docs/model.md; Algorithm 1 lines 16-21).

A primitive is a constant steering angle ``delta`` and a gear ``d`` (+1 forward,
-1 reverse) integrated in ``n_sub`` sub-steps of ``step_m`` along the kinematic
bicycle::

    x += d ds cos(yaw);  y += d ds sin(yaw);  yaw += d ds tan(delta) / L

Presets:

* ``paper``: delta in {+-10, +-20, +-30} degrees x {fwd, rev} = 12 primitives (the
  paper's count; it cannot drive straight).
* ``default``: the paper's angles plus 0 degrees = 14 primitives.  [choice] Straight
  driving is included because without it paths weave: twice the heading change per
  metre on the paper scene (``adp-ti bench primitives``, docs/benchmarks.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .geometry import wrap_angle
from ..validation import fmt, is_integer, need, real_array, real_number

PRESETS = {
    "paper": (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0),
    "default": (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0),
}


@dataclass(frozen=True, eq=False)
class PrimitiveTable:
    """P primitives: ``steer_rad`` (P,), ``gear`` (P,) in {+1, -1}, ``n_sub`` sub-steps of
    ``step_m`` each (``None`` = the terrain resolution, as in Algorithm 1)."""

    steer_rad: np.ndarray
    gear: np.ndarray
    n_sub: int = 8
    step_m: float | None = None
    name: str = "custom"

    def __post_init__(self):
        s = real_array(self.steer_rad, "PrimitiveTable.steer_rad").astype(np.float64).ravel()
        g = real_array(self.gear, "PrimitiveTable.gear").ravel()
        need(np.all(np.isin(g, (-1, 1))), "PrimitiveTable.gear values must be +1 (forward) or -1 (reverse)")
        g = g.astype(np.int64)
        need(s.shape == g.shape and s.size > 0, "PrimitiveTable needs equally long, non-empty steer_rad and gear")
        need(np.all(np.isfinite(s)), "PrimitiveTable.steer_rad must be finite")
        need(is_integer(self.n_sub) and 1 <= self.n_sub <= 256,
             f"PrimitiveTable.n_sub must be an integer in 1..256, got {fmt(self.n_sub)}")
        if self.step_m is not None:
            step = real_number(self.step_m, "PrimitiveTable.step_m")
            need(step > 0, f"PrimitiveTable.step_m must be > 0, got {fmt(step)}")
            object.__setattr__(self, "step_m", step)
        object.__setattr__(self, "steer_rad", s)
        object.__setattr__(self, "gear", g)
        object.__setattr__(self, "n_sub", int(self.n_sub))

    @classmethod
    def preset(cls, name: str = "default", n_sub: int = 8, step_m: float | None = None,
               reverse: bool = True) -> "PrimitiveTable":
        if not isinstance(name, str) or name not in PRESETS:
            raise ConfigError(f"unknown primitive preset {fmt(name)}; choose one of {sorted(PRESETS)}")
        return cls.from_degrees(PRESETS[name], n_sub=n_sub, step_m=step_m, reverse=reverse, name=name)

    @classmethod
    def from_degrees(cls, steer_deg, n_sub: int = 8, step_m: float | None = None,
                     reverse: bool = True, name: str = "custom") -> "PrimitiveTable":
        ang = np.radians(np.asarray(steer_deg, dtype=np.float64))
        gears = (1, -1) if reverse else (1,)
        steer = np.concatenate([ang for _ in gears])
        gear = np.concatenate([np.full(ang.size, g) for g in gears])
        return cls(steer, gear, n_sub=n_sub, step_m=step_m, name=name)

    def __len__(self) -> int:
        return self.steer_rad.size

    def check_vehicle(self, max_steer_rad: float) -> None:
        worst = float(np.max(np.abs(self.steer_rad)))
        if worst > max_steer_rad + 1e-9:
            raise ConfigError(
                f"primitive steering {math.degrees(worst):.1f} deg exceeds the vehicle's "
                f"max_steer_rad ({math.degrees(max_steer_rad):.1f} deg)"
            )

    def resolved_step(self, resolution_m: float) -> float:
        return float(self.step_m) if self.step_m is not None else float(resolution_m)

    def length_m(self, resolution_m: float) -> float:
        return self.n_sub * self.resolved_step(resolution_m)


def rollout_many(x, y, yaw, gear, steer_rad, step_m: float, n_sub: int, wheelbase_m: float) -> np.ndarray:
    """:func:`rollout` of many primitives at once: (m,) starts, gears and steering angles
    -> (m, n_sub, 3) poses, the sub-steps taken together for every primitive (a chain's
    path is assembled so, one array step per sub-step instead of one Python step per
    sub-step and primitive)."""
    x = np.array(x, dtype=np.float64)
    y = np.array(y, dtype=np.float64)
    yaw = np.array(yaw, dtype=np.float64)
    move = np.asarray(gear, dtype=np.float64) * step_m
    turn = move * np.tan(np.asarray(steer_rad, dtype=np.float64)) / wheelbase_m
    out = np.empty((x.shape[0], n_sub, 3))
    for s in range(n_sub):
        x += move * np.cos(yaw)
        y += move * np.sin(yaw)
        yaw = wrap_angle(yaw + turn)
        out[:, s, 0], out[:, s, 1], out[:, s, 2] = x, y, yaw
    return out


def rollout(x: float, y: float, yaw: float, gear: float, steer_rad: float, step_m: float,
            n_sub: int, wheelbase_m: float) -> np.ndarray:
    """(n_sub, 3) poses of a primitive driven from (x, y, yaw): the kinematic bicycle
    (docs/model.md) integrated in sub-steps of ``step_m`` (yaw wrapped to [-pi, pi));
    the plain form of :func:`rollout_many` (tests)."""
    out = np.empty((n_sub, 3))
    t = math.tan(steer_rad)
    for s in range(n_sub):
        x += gear * step_m * math.cos(yaw)
        y += gear * step_m * math.sin(yaw)
        yaw = wrap_angle(yaw + gear * step_m * t / wheelbase_m)
        out[s] = x, y, yaw
    return out
