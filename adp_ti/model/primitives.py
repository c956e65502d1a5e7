"""Motion-primitive tables (docs/model.md; Algorithm 1 lines 16-21).

A primitive is a constant steering angle ``delta`` and a gear ``d`` (+1 forward,
-1 reverse) integrated in ``n_sub`` sub-steps of ``step_m`` (default
:data:`DEFAULT_STEP_M`, 0.5 m: 8 sub-steps make a 4 m primitive) along the kinematic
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

#: [choice] The sub-step, in metres of the vehicle's motion, whatever the terrain's grid.
#: Algorithm 1 takes it equal to the cell size, which on the paper's 0.5 m maps is 0.5 m;
#: tied to the grid, a 30 m DEM gave 240 m primitives (a straight 180 m query planned a
#: 983 m path, 480 m of it in reverse, poses 30 m apart) and a 0.1 m survey 0.8 m ones.
#: Heights, obstacles and uncertainty are read at any (x, y) (bilinear), so the motion
#: needs no grid; the closed set's xy bins default to the same length.
DEFAULT_STEP_M = 0.5

PRESETS = {
    "paper": (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0),
    "default": (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0),
}


@dataclass(frozen=True, eq=False)
class PrimitiveTable:
    """P primitives: ``steer_rad`` (P,), ``gear`` (P,) in {+1, -1}, ``n_sub`` sub-steps of
    ``step_m`` metres each (``None``: :data:`DEFAULT_STEP_M`, whatever the terrain's
    resolution)."""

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
        step = DEFAULT_STEP_M if self.step_m is None else real_number(self.step_m, "PrimitiveTable.step_m")
        need(step > 0, f"PrimitiveTable.step_m must be > 0, got {fmt(step)}")
        object.__setattr__(self, "step_m", float(step))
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

    @property
    def length_m(self) -> float:
        """The length of one primitive (m): ``n_sub`` sub-steps of ``step_m``."""
        return self.n_sub * self.step_m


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


class ClosedFormEnds:
    """Every primitive's end pose from many parents, in float64 closed form.

    The heading turns by the same dpsi = gear ds tan(delta) / L each sub-step and the
    position moves gear ds along the heading before the turn (forward time, as
    :func:`rollout`) or after it (``reverse`` time), so a primitive's displacement from a
    parent at heading t0 is gear ds sum_k (cos, sin)(t0 + k dpsi): the parent's heading
    rotates the sums of cos and sin (k dpsi) over the sub-steps, which depend on the
    primitive alone.  Two sines and cosines a parent instead of two a (parent, primitive,
    sub-step)."""

    def __init__(self, steer_rad, gear, step_m: float, n_sub: int, wheelbase_m: float, reverse: bool = False):
        gear = np.asarray(gear, dtype=np.float64)
        dpsi = gear * step_m * np.tan(np.asarray(steer_rad, dtype=np.float64)) / wheelbase_m
        k = np.arange(1, n_sub + 1) if reverse else np.arange(n_sub)
        #: (P,) the sums of cos / sin (k dpsi), the step gear ds and the turn n dpsi
        self.sum_cos = np.cos(np.outer(dpsi, k)).sum(axis=1)
        self.sum_sin = np.sin(np.outer(dpsi, k)).sum(axis=1)
        self.step = gear * step_m
        self.turn = dpsi * n_sub

    def __call__(self, parents: np.ndarray):
        """Flat (k P,) x, y, yaw (wrapped) of every primitive's end pose from the (k, 3)
        parent poses, parent by parent and primitive by primitive."""
        c0, s0 = np.cos(parents[:, 2:3]), np.sin(parents[:, 2:3])
        x = (parents[:, 0:1] + self.step * (c0 * self.sum_cos - s0 * self.sum_sin)).ravel()
        y = (parents[:, 1:2] + self.step * (s0 * self.sum_cos + c0 * self.sum_sin)).ravel()
        yaw = (parents[:, 2:3] + self.turn).ravel()
        return x, y, (yaw + np.pi) % (2 * np.pi) - np.pi  # wrap_angle inline: every launch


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
