"""One parser for the numbers and poses a person types: ``adp-ti plan --start/--goal``
and the cells of a batch query file read through the same rules.

* a number is decimal notation only (``12.5``, ``-3e2``, ``+2.``, ``.5``): Python's
  ``float`` also takes ``1_0`` (ten), ``0x10``-like spellings via other routes,
  ``nan``, ``inf`` and non-ASCII digits, each refused here;
* it must be finite (``1e999`` overflows to inf: refused);
* a yaw (degrees) lies within +-:data:`MAX_YAW_DEG` (four turns: anything larger is a
  unit mistake); x and y within +-:data:`MAX_COORD_M` (map coordinates, a UTM easting
  included).

Each check raises the error class the caller gives (a :class:`~adp_ti.errors.ConfigError`
by default), one line naming what was typed and the fix.
"""

from __future__ import annotations

import math
import re

from ..errors import ConfigError

#: the largest |yaw| a pose may give, in degrees (four turns)
MAX_YAW_DEG = 1440.0
#: the largest |x|, |y| of a pose (m)
MAX_COORD_M = 1e9
# a decimal number as a person or a CSV writer types it (no "1_0", "0x1", "nan", "inf")
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)


def number_problem(text: str):
    """(value, None) for a finite decimal number ``text`` (surrounding blanks allowed), or
    (None, why) with why ``"must be a number"`` or ``"must be finite"``."""
    v = text.strip()
    if not NUMBER.fullmatch(v):
        try:
            bad = not math.isfinite(float(v))  # nan, inf: a number, but not a finite one
        except ValueError:
            bad = False
        return None, ("must be finite" if bad else "must be a number")
    x = float(v)
    if not math.isfinite(x):
        return None, "must be finite"
    return x, None


def parse_number(text: str, what: str, error=ConfigError) -> float:
    """The finite decimal number ``text``, or ``error`` naming ``what``."""
    x, why = number_problem(text)
    if why is not None:
        hint = " (decimal notation, like 12.5 or -3e2)" if why == "must be a number" else ""
        raise error(f"{what} {why}, got {text.strip()[:80]!r}{hint}")
    return x


def check_yaw_deg(x: float, what: str, text=None, error=ConfigError) -> float:
    """``x`` when it lies within +-MAX_YAW_DEG degrees, else ``error``."""
    if abs(x) > MAX_YAW_DEG:
        raise error(f"{what} must be within +-{MAX_YAW_DEG:g} degrees (four turns), got "
                    f"{(text if text is not None else repr(x))!r}; yaw is in degrees")
    return x


def parse_pose(text: str, what: str, error=ConfigError) -> tuple:
    """``"x,y,yaw_deg"`` as (x_m, y_m, yaw_rad) under the rules of this module (blanks
    around the numbers allowed), or ``error`` naming ``what`` (e.g. ``--start``)."""
    parts = str(text).split(",")
    if len(parts) != 3:
        raise error(f"{what} must be x,y,yaw_deg (three numbers), got {str(text)[:80]!r}")
    vals = []
    for name, p in zip(("x", "y", "yaw_deg"), parts):
        x, why = number_problem(p)
        if why is not None:
            raise error(f"{what} must be x,y,yaw_deg (three finite decimal numbers): {name} {why}, got "
                        f"{p.strip()[:40]!r} in {str(text)[:80]!r}")
        vals.append(x)
    if max(abs(vals[0]), abs(vals[1])) > MAX_COORD_M:
        raise error(f"{what} x, y must lie within +-{MAX_COORD_M:g} m (map coordinates), got "
                    f"{vals[0]:.6g}, {vals[1]:.6g}")
    check_yaw_deg(vals[2], f"{what} yaw_deg", parts[2].strip(), error)
    return vals[0], vals[1], math.radians(vals[2])
