"""Vehicle parameters (docs/model.md: frames, feasibility, suspension equilibrium).

The pose of a vehicle is (x, y, yaw) of its **rear-axle centre**.  Body frame:
origin at the rear-axle centre, u forward, v to the left.  Wheel contacts:
fl = (L, +T/2), fr = (L, -T/2), rl = (0, +T/2), rr = (0, -T/2).

Default numbers describe a mid-size four-wheeled UGV with independent suspension
and Ackermann steering, in the class of 500-800 kg military / agricultural
platforms (e.g. the ~1.8 m wheelbase, ~1.4 m track, ~0.3 m ground clearance of
light tactical UGVs).  Where no public figure fixes a value it is derived:

* spring stiffness 20 kN/m per corner: a ride frequency of
  sqrt(k / (m/4)) / 2pi = 1.84 Hz for 600 kg sprung mass, in the 1.5-2.5 Hz band
  usual for off-road vehicles;
* spring free length 0.45 m: static deflection S/(4k) = 0.074 m, leaving an
  underbody offset e = l0 - S/(4k) - c0 = 0.076 m (must be >= 0);
* pitch / roll limits 25 / 20 degrees: below the static tip-over angles of such a
  vehicle (atan(T/2 / h_cg) ~ 40 degrees) with a margin for dynamics;
* maximum steering 30 degrees: the paper's steering range (section 3.3).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import VehicleError
from ..validation import fmt, is_real, need_fields, real_fields

GRAVITY = 9.80665

#: Largest accepted length of any one body dimension (wheelbase, track, width,
#: overhangs): the largest wheeled ground vehicles are ~20 m long.  Bigger numbers are
#: unit mistakes and would make per-pose sampling explode.
MAX_SIZE_M = 100.0

#: Physical lower bounds (and the mass's upper one): below them a number is a unit mistake
#: or a hostile file (a 1e-300 m wheelbase divided by zero in the turning radius; a
#: 1e-300 kg mass made a weightless vehicle).  The smallest wheeled robots are ~5 cm
#: across and ~0.1 kg; the heaviest haul trucks ~600 t.
MIN_BODY_M = 0.05
#: Fields bounded below by :data:`MIN_BODY_M`.
BODY_FIELDS = ("wheelbase_m", "track_m", "width_m")
MIN_SPRING_LENGTH_M = 1e-3
MASS_RANGE_KG = (0.1, 1e6)
STIFFNESS_RANGE_N_PER_M = (1.0, 1e9)
#: The smallest steering and pitch / roll limits (0.5 degrees).
MIN_ANGLE_RAD = math.radians(0.5)

#: Dimensions bounded by :data:`MAX_SIZE_M`.
SIZE_FIELDS = ("wheelbase_m", "track_m", "width_m", "front_overhang_m", "rear_overhang_m",
               "wheel_width_m", "spring_free_length_m", "com_height_m", "ground_clearance_m",
               "safety_margin_m")


@dataclass(frozen=True)
class Vehicle:
    """A wheeled UGV with four independent spring suspensions.

    Attributes (SI units, names carry them):
        wheelbase_m: L, front-rear axle distance (the paper's l_wfr).
        track_m: T, left-right wheel distance (the paper's l_wlr).
        width_m: W, overall body width (the paper's C_d).
        front_overhang_m: C_f, front axle to front bumper.
        rear_overhang_m: C_r, rear axle to rear bumper.
        wheel_width_m: tyre width; the underbody lies inside the wheels.
        sprung_mass_kg: m; S = m g.
        spring_stiffness_n_per_m: k, one spring per corner.
        spring_free_length_m: l0.
        com_height_m: z_m, height of the centre of mass above the roll/pitch centre.
        ground_clearance_m: c0, underbody height above flat ground at rest.
        max_steer_rad: largest steering angle.
        max_pitch_rad, max_roll_rad: limits on |pitch| and |roll|.
        safety_margin_m: d_safe, added around the body for the collision rectangle.
        max_steer_rate_rad_per_m: largest |d steer / ds|, steering change per metre driven
            (the smoother's limit; 0.35 rad/m = 20 deg/m: lock to lock in 3 m).
        clearance_margin_m, pitch_margin_rad, roll_margin_rad, obstacle_inflation_m: the
            user's safety margins (all 0 by default): the planner checks every pose against
            an underbody clearance of at least ``clearance_margin_m``, the pitch and roll
            limits lowered by their margins, and the collision rectangle widened by
            ``obstacle_inflation_m`` on every side (:meth:`with_margins_applied`).
    """

    wheelbase_m: float = 1.8
    track_m: float = 1.4
    width_m: float = 1.7
    front_overhang_m: float = 0.5
    rear_overhang_m: float = 0.4
    wheel_width_m: float = 0.25
    sprung_mass_kg: float = 600.0
    spring_stiffness_n_per_m: float = 20000.0
    spring_free_length_m: float = 0.45
    com_height_m: float = 0.35
    ground_clearance_m: float = 0.30
    max_steer_rad: float = math.radians(30.0)
    max_pitch_rad: float = math.radians(25.0)
    max_roll_rad: float = math.radians(20.0)
    safety_margin_m: float = 0.2
    max_steer_rate_rad_per_m: float = 0.35
    clearance_margin_m: float = 0.0
    pitch_margin_rad: float = 0.0
    roll_margin_rad: float = 0.0
    obstacle_inflation_m: float = 0.0

    def __post_init__(self):
        real_fields(self, "Vehicle", VehicleError)  # NumPy scalars count; bool and str do not
        positive = (
            "wheelbase_m",
            "track_m",
            "width_m",
            "sprung_mass_kg",
            "spring_stiffness_n_per_m",
            "spring_free_length_m",
            "max_steer_rad",
            "max_pitch_rad",
            "max_roll_rad",
        )
        need_fields(self, positive, lambda v: v > 0, "> 0", "Vehicle", VehicleError)
        need_fields(self, ("front_overhang_m", "rear_overhang_m", "wheel_width_m", "com_height_m",
                           "ground_clearance_m", "safety_margin_m"),
                    lambda v: v >= 0, ">= 0", "Vehicle", VehicleError)
        for name in SIZE_FIELDS:
            if getattr(self, name) > MAX_SIZE_M:
                raise VehicleError(f"Vehicle.{name} must be <= {fmt(MAX_SIZE_M)} m, got "
                                   f"{fmt(getattr(self, name))} (metres expected)")
        for name in BODY_FIELDS:
            if getattr(self, name) < MIN_BODY_M:
                raise VehicleError(f"Vehicle.{name} must be >= {fmt(MIN_BODY_M)} m, got "
                                   f"{fmt(getattr(self, name))} (metres expected)")
        if self.spring_free_length_m < MIN_SPRING_LENGTH_M:
            raise VehicleError(f"Vehicle.spring_free_length_m must be >= {fmt(MIN_SPRING_LENGTH_M)} m, "
                               f"got {fmt(self.spring_free_length_m)} (metres expected)")
        for name, (lo, hi), unit in (("sprung_mass_kg", MASS_RANGE_KG, "kg"),
                                     ("spring_stiffness_n_per_m", STIFFNESS_RANGE_N_PER_M, "N/m")):
            if not lo <= getattr(self, name) <= hi:
                raise VehicleError(f"Vehicle.{name} must be in {fmt(lo)}..{fmt(hi)} {unit}, got "
                                   f"{fmt(getattr(self, name))}")
        for name in ("max_steer_rad", "max_pitch_rad", "max_roll_rad"):
            if getattr(self, name) < MIN_ANGLE_RAD:
                raise VehicleError(f"Vehicle.{name} must be at least 0.5 degrees ({MIN_ANGLE_RAD:.5f} rad), "
                                   f"got {fmt(getattr(self, name))} rad (radians expected)")
            if getattr(self, name) >= math.radians(89.0):
                raise VehicleError(f"Vehicle.{name} must be below 89 degrees (1.553 rad), got "
                                   f"{fmt(getattr(self, name))} rad (radians expected)")
        self._check_margins()
        if self.wheel_width_m >= self.track_m:
            raise VehicleError(
                f"Vehicle.wheel_width_m ({fmt(self.wheel_width_m)}) must be smaller than "
                f"track_m ({fmt(self.track_m)}): the underbody lies between the wheels"
            )
        if self.width_m < self.track_m - 1e-9:
            raise VehicleError(
                f"Vehicle.width_m ({fmt(self.width_m)}) must be >= track_m ({fmt(self.track_m)})"
            )
        if self.underbody_offset_m < 0:
            raise VehicleError(
                "underbody offset e = l0 - S/(4k) - c0 = "
                f"{self.underbody_offset_m:.4f} m < 0: the springs are too short or too soft "
                "for this ground clearance; raise spring_free_length_m or "
                "spring_stiffness_n_per_m, or lower ground_clearance_m"
            )
        roll_s, pitch_s = self.stability_ratios
        if not (roll_s < 1.0 and pitch_s < 1.0):
            raise VehicleError(
                "stability condition (5) violated: S z_m/(k T^2) = "
                f"{roll_s:.3f}, S z_m/(k L^2) = {pitch_s:.3f} (both must be < 1); "
                "stiffen the springs, lower com_height_m or widen the track"
            )

    def _check_margins(self) -> None:
        """The steering rate and the user's margins (docs/model.md, margins)."""
        if not 1e-3 <= self.max_steer_rate_rad_per_m <= 100.0:
            raise VehicleError(f"Vehicle.max_steer_rate_rad_per_m must be in 0.001..100 rad/m, got "
                               f"{fmt(self.max_steer_rate_rad_per_m)} (radians of steering per metre driven)")
        for name in ("clearance_margin_m", "pitch_margin_rad", "roll_margin_rad", "obstacle_inflation_m"):
            if not getattr(self, name) >= 0:
                raise VehicleError(f"Vehicle.{name} must be >= 0, got {fmt(getattr(self, name))} "
                                   "(a margin tightens a limit; 0 = none)")
        if self.obstacle_inflation_m > MAX_SIZE_M:
            raise VehicleError(f"Vehicle.obstacle_inflation_m must be <= {fmt(MAX_SIZE_M)} m, got "
                               f"{fmt(self.obstacle_inflation_m)} (metres expected)")
        if self.clearance_margin_m >= self.ground_clearance_m:
            raise VehicleError(f"Vehicle.clearance_margin_m ({fmt(self.clearance_margin_m)} m) must be below "
                               f"ground_clearance_m ({fmt(self.ground_clearance_m)} m): flat ground would "
                               "fail it; lower the margin")
        for margin, limit in (("pitch_margin_rad", "max_pitch_rad"), ("roll_margin_rad", "max_roll_rad")):
            left = getattr(self, limit) - getattr(self, margin)
            if left < MIN_ANGLE_RAD:
                raise VehicleError(
                    f"Vehicle.{margin} ({math.degrees(getattr(self, margin)):.2f} deg) leaves "
                    f"{limit[:-4]} {math.degrees(left):.2f} deg; keep at least 0.5 deg under the limit "
                    f"({math.degrees(getattr(self, limit)):.2f} deg): lower the margin")

    @property
    def has_margins(self) -> bool:
        return bool(self.clearance_margin_m or self.pitch_margin_rad or self.roll_margin_rad
                    or self.obstacle_inflation_m)

    def with_margins_applied(self) -> "Vehicle":
        """The vehicle the model checks poses against: the pitch and roll limits lowered by
        their margins and the safety margin widened by the obstacle inflation, the margin
        fields then 0 (the clearance margin goes into the cost parameters' clearance margin,
        see :meth:`adp_ti.Planner`).  ``self`` when it has no margins (bit for bit)."""
        if not self.has_margins:
            return self
        return self.replace(max_pitch_rad=self.max_pitch_rad - self.pitch_margin_rad,
                            max_roll_rad=self.max_roll_rad - self.roll_margin_rad,
                            safety_margin_m=self.safety_margin_m + self.obstacle_inflation_m,
                            clearance_margin_m=0.0, pitch_margin_rad=0.0, roll_margin_rad=0.0,
                            obstacle_inflation_m=0.0)

    # ---- derived quantities -------------------------------------------------------------
    @property
    def weight_n(self) -> float:
        """S = m g, the sprung weight in newtons."""
        return self.sprung_mass_kg * GRAVITY

    @property
    def static_deflection_m(self) -> float:
        return self.weight_n / (4.0 * self.spring_stiffness_n_per_m)

    @property
    def underbody_offset_m(self) -> float:
        """e = l0 - S/(4k) - c0: the underbody plane lies e below the spring-top plane."""
        return self.spring_free_length_m - self.static_deflection_m - self.ground_clearance_m

    @property
    def stability_ratios(self) -> tuple[float, float]:
        """(S z_m/(k T^2), S z_m/(k L^2)); both must be < 1 (condition 5)."""
        s = self.weight_n * self.com_height_m / self.spring_stiffness_n_per_m
        return s / self.track_m**2, s / self.wheelbase_m**2

    @property
    def min_turning_radius_m(self) -> float:
        """Rear-axle turning radius at full lock, L / tan(delta_max)."""
        return self.wheelbase_m / math.tan(self.max_steer_rad)

    @property
    def length_m(self) -> float:
        return self.rear_overhang_m + self.wheelbase_m + self.front_overhang_m

    @property
    def collision_half_length_m(self) -> float:
        """r = L/2 + max(C_f, C_r) + d_safe (paper section 3.2)."""
        return (
            0.5 * self.wheelbase_m
            + max(self.front_overhang_m, self.rear_overhang_m)
            + self.safety_margin_m
        )

    @property
    def collision_half_width_m(self) -> float:
        """W/2 + d_safe."""
        return 0.5 * self.width_m + self.safety_margin_m

    @property
    def underbody_half_width_m(self) -> float:
        """Half-width of the underbody rectangle (inside the wheels)."""
        return 0.5 * (self.track_m - self.wheel_width_m)

    def wheel_offsets(self) -> np.ndarray:
        """(4, 2) body-frame (u, v) of the wheel contacts in the order fl, fr, rl, rr."""
        L, h = self.wheelbase_m, 0.5 * self.track_m
        return np.array([[L, h], [L, -h], [0.0, h], [0.0, -h]], dtype=np.float64)

    def footprint_corners(self) -> np.ndarray:
        """(4, 2) body-frame corners of the body outline (no safety margin)."""
        u0, u1 = -self.rear_overhang_m, self.wheelbase_m + self.front_overhang_m
        h = 0.5 * self.width_m
        return np.array([[u1, h], [u1, -h], [u0, -h], [u0, h]], dtype=np.float64)

    def underbody_grid(self, spacing_m: float) -> dict:
        """The underbody sample grid: u = u0 + i du (i < nu), v = v0 + j dv (j < nv),
        bumper to bumper and inside the wheels, spacing no coarser than ``spacing_m``."""
        if not spacing_m > 0:
            raise VehicleError(f"underbody sample spacing must be > 0, got {fmt(spacing_m)}")
        u0, u1 = -self.rear_overhang_m, self.wheelbase_m + self.front_overhang_m
        hw = self.underbody_half_width_m
        nu = max(2, int(math.ceil((u1 - u0) / spacing_m - 1e-9)) + 1)
        nv = max(2, int(math.ceil(2 * hw / spacing_m - 1e-9)) + 1)
        return {"nu": nu, "nv": nv, "u0": u0, "du": (u1 - u0) / (nu - 1), "v0": -hw,
                "dv": 2 * hw / (nv - 1)}

    def underbody_samples(self, spacing_m: float) -> np.ndarray:
        """(N, 2) body-frame points of :meth:`underbody_grid` (u-major order)."""
        g = self.underbody_grid(spacing_m)
        uu, vv = np.meshgrid(g["u0"] + g["du"] * np.arange(g["nu"]),
                             g["v0"] + g["dv"] * np.arange(g["nv"]), indexing="ij")
        return np.stack([uu.ravel(), vv.ravel()], axis=1)

    def replace(self, **changes) -> "Vehicle":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_file(cls, path) -> "Vehicle":
        """A vehicle from a TOML (``.toml``) or JSON (``.json``) file of :class:`Vehicle`
        fields; fields left out keep their defaults.  The angle fields may be given in
        degrees instead: ``max_steer_deg`` for ``max_steer_rad`` and so on.  A
        ``[vehicle]`` table (TOML) or ``"vehicle"`` object (JSON) holding the fields is
        accepted too.  Errors (:class:`VehicleError`, one line): a missing or unreadable
        file, a syntax error, an unknown field (with the nearest valid name), a value
        that is not a number, a field given in both radians and degrees, and every
        physical check of the class."""
        return cls.from_dict(_read_vehicle_file(path), source=str(path))

    @classmethod
    def from_dict(cls, data, source: str = "vehicle") -> "Vehicle":
        """A vehicle from a mapping of field names to numbers (see :meth:`from_file`)."""
        import difflib

        if not isinstance(data, dict):
            raise VehicleError(f"{source}: expected a table of Vehicle fields, got "
                               f"{type(data).__name__}")
        if set(data) == {"vehicle"} and isinstance(data["vehicle"], dict):
            data = data["vehicle"]
        names = [f.name for f in dataclasses.fields(cls)]
        degree_names = {n[:-4] + "_deg": n for n in names if n.endswith("_rad")}
        kwargs = {}
        for key, value in data.items():
            if key in degree_names:
                name = degree_names[key]
                if name in data:
                    raise VehicleError(f"{source}: give {name} or {key}, not both")
                if not is_real(value):
                    raise VehicleError(f"{source}: {key} must be a number (degrees), got "
                                       f"{value!r} ({type(value).__name__})")
                kwargs[name] = math.radians(_as_float(value, key, source))
            elif key in names:
                if not is_real(value):
                    raise VehicleError(f"{source}: {key} must be a number, got {value!r} "
                                       f"({type(value).__name__})")
                kwargs[key] = _as_float(value, key, source)
            else:
                near = difflib.get_close_matches(str(key), names + sorted(degree_names), n=1)
                hint = f"did you mean {near[0]!r}? " if near else ""
                raise VehicleError(f"{source}: unknown Vehicle field {key!r}; {hint}valid "
                                   f"fields: {', '.join(names)} (or *_deg for the *_rad ones)")
        try:
            return cls(**kwargs)
        except VehicleError as exc:
            raise VehicleError(f"{source}: {exc}") from None


def _as_float(value, key: str, source: str) -> float:
    """A file's number as a float; an integer too large for one (``10**400``) is a
    one-line :class:`VehicleError`."""
    try:
        return float(value)
    except OverflowError:
        raise VehicleError(f"{source}: {key} is an integer of {len(str(abs(int(value)))):,} digits, "
                           "too large for any vehicle; give it in SI units") from None


#: Largest vehicle file read (a vehicle is a dozen numbers).
MAX_FILE_BYTES = 1 << 20


def _read_vehicle_file(path) -> dict:
    import json
    from pathlib import Path

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise VehicleError(f"vehicle file {p.name!r} must end in .toml or .json")
    try:
        if p.is_file() and p.stat().st_size > MAX_FILE_BYTES:
            raise VehicleError(f"vehicle file {p} is {p.stat().st_size:,} bytes; a vehicle file is a "
                               f"few lines (at most {MAX_FILE_BYTES:,} bytes read)")
        raw = p.read_bytes()
    except FileNotFoundError:
        raise VehicleError(f"vehicle file {p} not found") from None
    except OSError as exc:
        raise VehicleError(f"vehicle file {p} cannot be read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise VehicleError(f"vehicle file {p} is not UTF-8 text") from None
    if suffix == ".toml":
        import tomllib

        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise VehicleError(f"vehicle file {p} is not valid TOML: {_one_line(exc)}") from None
        except (ValueError, RecursionError) as exc:  # a huge integer, deep nesting
            raise VehicleError(f"vehicle file {p} cannot be read as a vehicle: {_too_much(exc)}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise VehicleError(f"vehicle file {p} is not valid JSON: {exc.msg} (line {exc.lineno}, "
                           f"column {exc.colno})") from None
    except (ValueError, RecursionError) as exc:  # a huge integer, deep nesting
        raise VehicleError(f"vehicle file {p} cannot be read as a vehicle: {_too_much(exc)}") from None


def _one_line(exc) -> str:
    return " ".join(str(exc).split())


def _too_much(exc) -> str:
    if isinstance(exc, RecursionError):
        return "it nests too deeply (a vehicle file is one flat table of numbers)"
    if "integer string conversion" in str(exc):
        return "it holds an integer of more than 4,300 digits; give the fields as plain numbers in SI units"
    return f"{_one_line(exc)} (a vehicle file holds a dozen plain numbers in SI units)"
