"""Input checks shared by the parameter classes and the planner (no Taichi here).

One style for every validated dataclass (Vehicle, CostParams, Hazard, Terrain,
SearchOptions, Query, ...): ``__post_init__`` states each rule with :func:`need` (a
condition and the message of its typed error), turns its number fields into floats with
:func:`real_fields` and checks groups of fields against one bound with
:func:`need_fields`; a field that needs converting first (an array, a pose) goes through
a helper that returns the converted value or fails the same way.

One rule for every scalar parameter: a real number (Python or NumPy int/float, never
``bool``, never a string), finite; one rule for every array: real numbers (no strings,
no complex, no ragged lists).  Messages print numbers with :func:`fmt` (6 significant
digits), so a coordinate of 1e300 is 1e+300, not 300 digits.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

from .errors import ConfigError

#: Most underbody clearance samples one pose may need (vehicle area / resolution^2):
#: beyond this every primitive evaluation grows slow and large.
MAX_UNDERBODY_SAMPLES = 65_536


def fmt(x) -> str:
    """A number for an error message: 6 significant digits (``repr`` for non-numbers)."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        text = repr(x)
        return text if len(text) <= 60 else text[:57] + "..."
    return f"{float(x):.6g}"


def is_real(value) -> bool:
    """True for a real number: Python or NumPy int/float; never ``bool`` (or ``np.bool_``),
    strings or complex.  Finite or not: see :func:`is_finite`.  The one rule every
    parameter check of the package uses."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_finite(value) -> bool:
    """True for a finite real number (:func:`is_real`)."""
    return is_real(value) and math.isfinite(float(value))


def is_integer(value) -> bool:
    """True for an integer: Python or NumPy int; never ``bool``, never a float (``2.0``)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def real_number(value, name: str, error=ConfigError) -> float:
    """``value`` as a finite float, or ``error`` naming ``name``.  NumPy scalars are
    numbers; ``bool`` and strings are not."""
    if not is_real(value):
        raise error(f"{name} must be a finite number, got {fmt(value)} "
                    f"({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v):
        raise error(f"{name} must be a finite number, got {fmt(v)}")
    return v


def positive_int(value, name: str, error=ConfigError) -> int:
    """``value`` as an int >= 1, or ``error`` naming ``name`` (``bool`` is refused)."""
    if not is_integer(value) or value < 1:
        raise error(f"{name} must be an integer >= 1, got {fmt(value)}")
    return int(value)


def real_array(value, name: str, error=ConfigError, allow_bool: bool = False) -> np.ndarray:
    """``value`` as a NumPy array of real numbers (not converted), or ``error``: ragged
    lists, strings, objects and complex numbers are refused, not coerced."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise error(f"{name} must be a rectangular array of numbers ({exc})") from None
    kinds = "biuf" if allow_bool else "iuf"
    if (not allow_bool and arr.dtype.kind in "iuf" and not isinstance(value, np.ndarray)
            and _holds_bool(value)):
        raise error(f"{name} must be real numbers, got a boolean among them ({fmt(value)})")
    if arr.dtype.kind not in kinds:
        what = {"c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects (a ragged "
                "or mixed list?)", "b": "booleans"}.get(arr.dtype.kind, f"dtype {arr.dtype}")
        raise error(f"{name} must be real numbers, got {what}")
    return arr


def _holds_bool(value) -> bool:
    """True when a (nested) list or tuple holds a ``bool``: NumPy turns ``(True, 5, 0)``
    into integers, so the array's dtype cannot tell."""
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(v) for v in value)
    return isinstance(value, np.ndarray) and value.dtype.kind == "b"


# ---- the validated dataclasses' style --------------------------------------------------


def need(cond, message, error=ConfigError) -> None:
    """Raise ``error(message)`` unless ``cond``: one rule of a ``__post_init__``.
    ``message`` is a string, or a function of no arguments that returns it, for a message
    that costs a pass over an array (or can only be written when the rule fails)."""
    if not cond:
        raise error(message() if callable(message) else message)


def real_fields(obj, prefix: str, error=ConfigError) -> None:
    """Every field of the dataclass ``obj`` through :func:`real_number` (named
    ``prefix.field``) and stored back as a float, frozen dataclasses included."""
    for f in dataclasses.fields(obj):
        object.__setattr__(obj, f.name, real_number(getattr(obj, f.name), f"{prefix}.{f.name}", error))


def need_fields(obj, names, ok, rule: str, prefix: str, error=ConfigError) -> None:
    """For each of ``names``: ``ok(value)`` or ``error("prefix.name must be RULE, got V")``."""
    for name in names:
        value = getattr(obj, name)
        need(ok(value), f"{prefix}.{name} must be {rule}, got {fmt(value)}", error)
