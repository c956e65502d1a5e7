"""The eight cost terms of the ADP model (paper eq. 13, docs/model.md).

This module is the one place that fixes the order of the terms.  Every array
with a trailing axis of length ``N_COSTS`` (kernels, reference, paths, weights)
uses this order::

    index  name  meaning                      unit of the raw term
    0      u     terrain uncertainty          (uncertainty) * m
    1      o     obstacle distance (eq. 15)   risk * m
    2      l     length                       m
    3      g     gear shift                   count (once per primitive)
    4      s     cornering                    rad * m
    5      theta steering change              rad (once per primitive)
    6      f     hazard distance (eq. 16)     risk * m
    7      b     bump (eq. 17)                sigma * rad

The weighted cost is ``terms @ weights``; the kernels never combine terms.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ..errors import ConfigError
from ..validation import fmt, is_finite, need_fields, real_array, real_fields

COST_NAMES: tuple[str, ...] = ("u", "o", "l", "g", "s", "theta", "f", "b")
COST_LABELS: tuple[str, ...] = (
    "terrain uncertainty",
    "obstacle distance",
    "length",
    "gear shift",
    "cornering",
    "steering change",
    "hazard distance",
    "bump",
)
N_COSTS = len(COST_NAMES)
COST_INDEX = {name: i for i, name in enumerate(COST_NAMES)}
I_U, I_O, I_L, I_G, I_S, I_THETA, I_F, I_B = range(N_COSTS)

#: Default weights (u, o, l, g, s, theta, f, b) used when neither explicit weights nor
#: a task mode is given, and (docs/model.md, unit cost) as the common scoring weights of
#: every planner in a comparison.  Rationale, per term, for the default vehicle:
#:   u=1   one unit of uncertainty per metre costs as much as one extra metre;
#:   o=1   a metre driven inside l_b of an obstacle costs A=10 extra metres;
#:   l=1   length is the unit;
#:   g=4   a gear shift costs as much as 4 m (one primitive) of driving;
#:   s=1   a metre at full lock (0.52 rad) costs half a metre extra;
#:   theta=1  a full-lock steering swing (1.05 rad) costs about 1 m;
#:   f=1   hazard risk per metre like obstacle risk;
#:   b=1   sigma=10: a 0.05 rad change of pitch+roll costs half a metre.
DEFAULT_WEIGHTS = np.array([1.0, 1.0, 1.0, 4.0, 1.0, 1.0, 1.0, 1.0], dtype=np.float64)

#: Pass-rate threshold on the unit cost (docs/model.md, unit cost and pass rate).
PASS_UNIT_COST = 1.6

#: Default multiplier on the cost of reverse motion (``SearchOptions.reverse_penalty``).
#: [choice] The paper's eight costs have no reverse term, so with them a route may be
#: driven in reverse end to end at no extra cost (a multiplier as Nav2 Smac's
#: ``reverse_penalty``, default 2.0 there, and PythonRobotics' hybrid A* back cost).  3.0
#: from the measurements in docs/benchmarks.md (driving): on the paper scenes' seeded
#: queries it cuts the length driven in reverse from 36-42 % to about 1 %, where 2.0
#: leaves 16-18 %: below the default epsilon = 3 the inflated heuristic still pulls the
#: search backwards towards the goal.  1.0 keeps the paper's costs exactly
#: (``Planner(driving="paper")``).
DEFAULT_REVERSE_PENALTY = 3.0


def step_costs(terms, weights, gear=None, reverse_penalty: float = 1.0) -> np.ndarray:
    """(...,) weighted cost of each step: ``terms @ weights``, and for a reverse step
    (``gear < 0``) that cost times ``reverse_penalty``, its gear-shift term excepted (a
    shift costs w_g whichever way it goes).  ``reverse_penalty = 1`` (or no gear) is
    exactly ``terms @ weights``, the paper's cost.

    The one definition of a step's cost: the search's primitives, the analytic shot and
    :meth:`adp_ti.model.path.Path.cost` all use it."""
    w = np.asarray(weights, dtype=np.float64)
    c = np.asarray(terms) @ w
    if gear is None or reverse_penalty == 1.0:
        return c
    rev = np.asarray(gear) < 0
    if not rev.any():
        return c
    shift = np.asarray(terms)[..., I_G] * w[I_G]
    return np.where(rev, shift + (c - shift) * reverse_penalty, c)


def check_reverse_penalty(value, name: str = "reverse_penalty") -> float:
    """``value`` as a float >= 1 (a finite real number, not a bool) or ConfigError."""
    if not is_finite(value) or value < 1.0:
        raise ConfigError(f"{name} must be a finite number >= 1 (a multiplier on the cost of reverse "
                          f"motion; 1 = the paper's costs), got {value!r}")
    return float(value)


def cost_param(default: float, slot: str, rule: str | None = None):
    """One cost parameter, one line of :class:`CostParams`: its ``default``, the name of
    its slot in the kernels' scalar parameter table (``K_...``, generated in
    ``kernels/layout.py``, uploaded by the Taichi evaluator, read by the kernels as
    ``prm[K_...]``) and its ``rule`` (``"> 0"``, ``">= 0"`` or None: any finite number)."""
    if rule not in _RULES:
        raise ValueError(f"a cost parameter's rule must be one of {tuple(_RULES)}, got {rule!r}")
    return field(default=default, metadata={"slot": slot, "rule": rule})


#: The rules a cost parameter may state, checked in this order (the first failing field
#: of the first failing rule is the one reported).
_RULES = {"> 0": lambda v: v > 0, ">= 0": lambda v: v >= 0, None: None}


@dataclass(frozen=True)
class CostParams:
    """Parameters of the cost terms (docs/model.md, the eight costs).

    Each field is one :func:`cost_param` line, the one table of the cost parameters: the
    kernels' parameter layout and the Taichi evaluator's upload are generated from it
    (:data:`COST_PARAM_SLOTS`), the NumPy reference reads the fields by name.

    Attributes:
        obstacle_risk_A: A, the risk level next to an obstacle (eq. 15); g_o <= A.
        obstacle_collision_m: l_a; a vehicle centre closer than this to an obstacle cell
            centre is a collision in addition to the rectangle test (0 = rectangle only).
        obstacle_near_m: l_b; inside it the obstacle risk is A, beyond it it decays as
            1 / ((dis - l_b)^3 + 1/A).
        obstacle_gain: k_o.
        hazard_risk_F: F; the hazard risk just outside the lethal radius is F (eq. 16).
        hazard_gain: k_f.
        bump_gain: sigma of eq. 17 (per radian of pitch + roll change).
        clearance_margin_m: a pose is rejected when its minimum underbody clearance is
            below this margin (0 = touching is allowed, below is scraping).
    """

    #                                 default  kernel slot  rule
    obstacle_risk_A: float = cost_param(10.0, "K_A", "> 0")
    obstacle_collision_m: float = cost_param(0.0, "K_LA", ">= 0")
    obstacle_near_m: float = cost_param(1.0, "K_LB", ">= 0")
    obstacle_gain: float = cost_param(1.0, "K_KO", ">= 0")
    hazard_risk_F: float = cost_param(10.0, "K_F", "> 0")
    hazard_gain: float = cost_param(1.0, "K_KF", ">= 0")
    bump_gain: float = cost_param(10.0, "K_SIGMA", ">= 0")
    clearance_margin_m: float = cost_param(0.0, "K_CMARGIN")

    def __post_init__(self):
        real_fields(self, "CostParams")  # NumPy scalars count; bool and str do not
        for rule, ok in _RULES.items():
            if ok is not None:
                need_fields(self, [f.name for f in fields(self) if f.metadata["rule"] == rule],
                            ok, rule, "CostParams")


#: (field name, kernel slot name) of every cost parameter, in the order of the fields: the
#: order of the cost block of the kernels' parameter table (``kernels/layout.py``).
COST_PARAM_SLOTS: tuple[tuple[str, str], ...] = tuple(
    (f.name, f.metadata["slot"]) for f in fields(CostParams))


def cost_param_values(params: CostParams) -> tuple[float, ...]:
    """The parameters' values in :data:`COST_PARAM_SLOTS` order: what the Taichi evaluator
    uploads into the cost block (``layout.K_COST_PARAMS``) of the parameter table."""
    return tuple(getattr(params, name) for name, _ in COST_PARAM_SLOTS)


#: Bounds that keep path costs (sums of weighted terms over thousands of steps) finite and
#: precise in float64; the search depends only on the weights' ratios.
MAX_WEIGHT = 1e9
MAX_WEIGHT_RATIO = 1e9


def validate_weights(weights) -> np.ndarray:
    """Return ``weights`` as a float64 (N_COSTS,) array or raise :class:`ConfigError`.

    Weights must be finite and >= 0 and the length weight w_l must be > 0 (the unit
    cost divides by it)."""
    w = real_array(weights, f"weights ({N_COSTS} numbers in the order {COST_NAMES})").astype(np.float64)
    if w.shape != (N_COSTS,):
        raise ConfigError(
            f"weights must have shape ({N_COSTS},) in the order {COST_NAMES}, got shape {w.shape}"
        )
    if not np.all(np.isfinite(w)):
        raise ConfigError(f"weights must be finite, got [{', '.join(fmt(v) for v in w)}]")
    if np.any(w < 0):
        bad = [COST_NAMES[i] for i in np.flatnonzero(w < 0)]
        raise ConfigError(f"weights must be >= 0; negative: {bad}")
    if w[I_L] <= 0:
        raise ConfigError("the length weight w_l must be > 0 (the unit cost divides by it)")
    if w.max() / w[I_L] > MAX_WEIGHT_RATIO or w.max() > MAX_WEIGHT:
        raise ConfigError(
            f"weights [{', '.join(fmt(v) for v in w)}] span too far: path costs would lose "
            f"precision or overflow; keep every weight <= {MAX_WEIGHT:g} and <= "
            f"{MAX_WEIGHT_RATIO:g} x w_l (only their ratios matter: scale them down together)")
    return w
