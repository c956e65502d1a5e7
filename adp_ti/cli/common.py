"""What every command module of the ``adp-ti`` command line shares: the Typer apps the
commands register on, the error handling (:func:`fail`, :func:`friendly`), list options
(:func:`list_option`, :func:`number_list`), the options that ``plan`` and ``batch``
share, each declared once (option groups: :func:`option_groups`, :data:`PLANNER_ARGS`,
:data:`WEIGHT_ARGS`), and the output check run before any work.

Every command turns an :class:`adp_ti.errors.AdpError` into one clear line on stderr
and a non-zero exit code (2 for bad input, 1 for a planning failure); tracebacks are
shown only with ``ADP_TI_DEBUG=1``.  The command modules import this module and never
the package that assembles them (:mod:`adp_ti.cli`).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import os
import typing
from pathlib import Path as FsPath
from typing import Optional

import typer

from ..errors import AdpError, ConfigError, PlannerError

# Click's plain help: typer's rich panels show ``<bool>`` on plain flags (with Click >= 8.2)
# and keep the docstrings' line breaks in the command list.
app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    help="adp_ti: terrain-aware hybrid A* path planning for UGVs (ADP, Zhang et al. 2025). "
         "--arch and --threads are global options: write them before or after the command.",
)
bench_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None,
                        help="Benchmarks that print figures.")
app.add_typer(bench_app, name="bench")


def fail(message: str, code: int = 2):
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


LIST_HELP = " Repeat the option or give a comma list."


def list_option(default: list, *names: str, help: str):
    """A list option that takes ``-t 1 -t 2`` or ``-t 1,2`` (parse it with
    :func:`number_list`); its default shows as the comma list it accepts."""
    shown = ",".join(map(str, default))
    return typer.Option(default, *names, help=f"{help}{LIST_HELP}  [default: {shown}]",
                        metavar="V[,V...]", show_default=False)


def number_list(values, option: str, kind=int) -> list:
    """The values of a list option written repeated (``-t 1 -t 2``) or as a comma list
    (``-t 1,2``, as the help shows defaults), converted by ``kind`` (int, float or
    str); one line naming the option otherwise."""
    out = []
    for v in values:
        for part in str(v).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                out.append(kind(part))
            except ValueError:
                what = {int: "whole numbers", float: "numbers"}.get(kind, "values")
                raise ConfigError(f"{option} takes {what}, repeated or comma-separated (e.g. "
                                  f"{option} 1,2), got {str(v)[:40]!r}") from None
    if not out:
        raise ConfigError(f"{option} needs at least one value")
    return out


def friendly(fn):
    """Decorator: AdpError -> one line and exit code; KeyboardInterrupt -> exit 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except AdpError as exc:
            if os.environ.get("ADP_TI_DEBUG"):
                raise
            fail(f"[{exc.code}] {exc}", 1 if isinstance(exc, PlannerError) else 2)
        except KeyboardInterrupt:
            fail("interrupted", 130)

    return wrapper


# --- the planner options shared by ``plan`` and ``batch`` ----------------------------------

MAX_EXPANSIONS_OPT = typer.Option(None, "--max-expansions", help="Expansion budget per query "
                                  "(default 200000); beyond it the query ends TIMED_OUT.")
GOAL_TOLERANCE_OPT = typer.Option(None, "--goal-tolerance", help="Distance (m) within which the "
                                  "goal counts as reached (default 0.5).")
EPSILON_OPT = typer.Option(None, "--epsilon", help="Heuristic inflation >= 1 (default 3; 1 = "
                           "optimal up to the discretisation, slower).")
ESCALATE_OPT = typer.Option(None, "--escalate-after", help="Expansions after which a query doubles "
                            "its inflation, and again at twice that, up to 4 x epsilon (default "
                            "1024; 0 = never, which keeps the epsilon bound).")
ESCALATE_STALLED_OPT = typer.Option(None, "--escalate-stalled", help="Expansions after which a query "
                                    "holding an analytic shot it has not bettered escalates too "
                                    "(default 768; 0 = never).")
REVERSE_PENALTY_OPT = typer.Option(None, "--reverse-penalty", help="Multiplier >= 1 on the cost "
                                   "of reverse motion (default: the planner's).")
FORWARD_ONLY_OPT = typer.Option(None, "--forward-only/--allow-reverse", help="Plan without reverse "
                                "motion, or allow it (default: the planner's, per task mode).",
                                show_default=False)
LAZY_OPT = typer.Option(False, "--lazy", help="Evaluate a child only when the search pops it "
                        "(faster; see docs/design.md, the search).")
VEHICLE_OPT = typer.Option(None, "--vehicle", help="TOML or JSON file of Vehicle fields (see "
                           "docs/vehicle.example.toml); default: the built-in UGV.")
SMOOTH_OPT = typer.Option(None, "--smooth/--no-smooth", help="Smooth the found path (a continuous "
                          "steering profile re-checked by the full vehicle model; docs/design.md, "
                          "smoothing). Default: on, off with the paper's driving preset.",
                          show_default=False)
CLEARANCE_MARGIN_OPT = typer.Option(None, "--clearance-margin", help="Underbody clearance (m) every "
                                    "pose must keep (default: the vehicle's, 0).")
PITCH_MARGIN_OPT = typer.Option(None, "--pitch-margin", help="Degrees below the vehicle's pitch "
                                "limit that every pose must keep (default: the vehicle's, 0).")
ROLL_MARGIN_OPT = typer.Option(None, "--roll-margin", help="Degrees below the vehicle's roll limit "
                               "that every pose must keep (default: the vehicle's, 0).")
INFLATION_OPT = typer.Option(None, "--obstacle-inflation", help="Metres added on every side of the "
                             "vehicle's collision rectangle (default: the vehicle's, 0).")
MODE_OPT = typer.Option(None, help="Task mode: conveying, reconnaissance, sweeping, takeoff_landing.")
WEIGHTS_OPT = typer.Option(None, help="Eight comma-separated weights (u,o,l,g,s,theta,f,b); override --mode.")
RESOLUTION_OPT = typer.Option(0.5, help="Grid resolution for point clouds / DEMs (m).")
TERRAIN_OPT = typer.Option(..., "--terrain", help="FILE (.npz, point cloud, DEM) or "
                           "scene:paper-low|scene:paper-high")


# --- option groups: options declared once, taken by several commands ------------------------


@dataclasses.dataclass(frozen=True)
class OptionGroup:
    """Options declared once for every command that takes them.  A command's parameter
    whose default is a group (``planner: PlannerArgs = PLANNER_ARGS``) stands for the
    group's options, in its place (the same flags, help and order in every command);
    :func:`option_groups` hands the command one ``cls`` object of their values."""

    cls: type
    options: tuple  # (parameter name, annotation, typer.Option), in the order shown

    def __post_init__(self):
        names = [name for name, _, _ in self.options]
        if names != [f.name for f in dataclasses.fields(self.cls)]:
            raise TypeError(f"the options {names} are not the fields of {self.cls.__name__}")


def option_groups(fn):
    """Decorator of a command: each parameter whose default is an :class:`OptionGroup`
    becomes the group's options in the signature Typer reads, and the command is called
    with the group's dataclass in that parameter."""
    sig = inspect.signature(fn)
    hints = typing.get_type_hints(fn)
    params, annotations, groups = [], {}, {}
    for p in sig.parameters.values():
        if isinstance(p.default, OptionGroup):
            groups[p.name] = p.default
            expanded = [inspect.Parameter(name, p.kind, default=opt, annotation=ann)
                        for name, ann, opt in p.default.options]
        else:
            expanded = [p.replace(annotation=hints.get(p.name, p.annotation))]
        for q in expanded:
            if q.name in annotations:
                raise TypeError(f"{fn.__name__}: the option {q.name!r} is declared twice")
            params.append(q)
            annotations[q.name] = q.annotation

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        for name, group in groups.items():
            kwargs[name] = group.cls(**{n: kwargs.pop(n) for n, _, _ in group.options})
        return fn(*args, **kwargs)

    wrapper.__signature__ = sig.replace(parameters=params)
    wrapper.__annotations__ = annotations
    return wrapper


@dataclasses.dataclass(frozen=True)
class WeightArgs:
    """``--mode`` and ``--weights`` as given (:data:`WEIGHT_ARGS`)."""

    mode: Optional[str] = None
    weights: Optional[str] = None

    def values(self) -> Optional[list]:
        """``--weights`` as a list of numbers (None when not given), or one line naming it."""
        return weights_arg(self.weights)


def weights_arg(weights: Optional[str]) -> Optional[list]:
    """``--weights`` as a list of numbers (None when not given); a one-line ConfigError
    when a value is not a number (the planner checks the count)."""
    if weights is None:
        return None
    try:
        return [float(v) for v in weights.split(",")]
    except ValueError:
        raise ConfigError(f"--weights must be 8 comma-separated numbers, got {weights!r}") from None


@dataclasses.dataclass(frozen=True)
class PlannerArgs:
    """The search and vehicle options of ``plan`` and ``batch`` as given
    (:data:`PLANNER_ARGS`); None: the planner's default."""

    max_expansions: Optional[int] = None
    goal_tolerance: Optional[float] = None
    epsilon: Optional[float] = None
    escalate_after: Optional[int] = None
    escalate_stalled: Optional[int] = None
    reverse_penalty: Optional[float] = None
    forward_only: Optional[bool] = None
    lazy: bool = False
    vehicle: Optional[FsPath] = None
    smooth: Optional[bool] = None
    clearance_margin: Optional[float] = None
    pitch_margin: Optional[float] = None
    roll_margin: Optional[float] = None
    obstacle_inflation: Optional[float] = None

    def planner_kwargs(self, max_time: Optional[float] = None) -> dict:
        """The planner's keyword arguments, checked now (:func:`planner_options`)."""
        return planner_options(max_time=max_time,
                               **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})


#: ``--mode`` and ``--weights``.
WEIGHT_ARGS = OptionGroup(WeightArgs, (
    ("mode", Optional[str], MODE_OPT),
    ("weights", Optional[str], WEIGHTS_OPT),
))
#: The search and vehicle options, in the order ``--help`` lists them.
PLANNER_ARGS = OptionGroup(PlannerArgs, (
    ("max_expansions", Optional[int], MAX_EXPANSIONS_OPT),
    ("goal_tolerance", Optional[float], GOAL_TOLERANCE_OPT),
    ("epsilon", Optional[float], EPSILON_OPT),
    ("escalate_after", Optional[int], ESCALATE_OPT),
    ("escalate_stalled", Optional[int], ESCALATE_STALLED_OPT),
    ("reverse_penalty", Optional[float], REVERSE_PENALTY_OPT),
    ("forward_only", Optional[bool], FORWARD_ONLY_OPT),
    ("lazy", bool, LAZY_OPT),
    ("vehicle", Optional[FsPath], VEHICLE_OPT),
    ("smooth", Optional[bool], SMOOTH_OPT),
    ("clearance_margin", Optional[float], CLEARANCE_MARGIN_OPT),
    ("pitch_margin", Optional[float], PITCH_MARGIN_OPT),
    ("roll_margin", Optional[float], ROLL_MARGIN_OPT),
    ("obstacle_inflation", Optional[float], INFLATION_OPT),
))


def planner_options(max_expansions=None, max_time=None, goal_tolerance=None, epsilon=None,
                    reverse_penalty=None, forward_only=None, vehicle=None, escalate_after=None,
                    lazy=False, escalate_stalled=None, smooth=None, clearance_margin=None,
                    pitch_margin=None, roll_margin=None, obstacle_inflation=None) -> dict:
    """Planner keyword arguments from the command-line options, checked now (before the
    terrain is loaded): only those given, so the planner's defaults hold for the rest."""
    from ..search import SearchOptions
    from ..model.vehicle import Vehicle

    kw = {}
    for key, value in (("max_expansions", max_expansions), ("max_time_s", max_time),
                       ("goal_tolerance_m", goal_tolerance), ("epsilon", epsilon)):
        if value is not None:
            kw[key] = value
    if escalate_after is not None:
        if escalate_after < 0:
            raise ConfigError(f"--escalate-after must be an integer >= 0 (0 = never), got {escalate_after}")
        kw["escalate_after"] = escalate_after or None
    if escalate_stalled is not None:
        if escalate_stalled < 0:
            raise ConfigError(f"--escalate-stalled must be an integer >= 0 (0 = never), got {escalate_stalled}")
        kw["escalate_stalled"] = escalate_stalled or None
    SearchOptions(**kw)  # ConfigError naming the option now
    if reverse_penalty is not None:
        if not (math.isfinite(reverse_penalty) and reverse_penalty >= 1.0):
            raise ConfigError(f"--reverse-penalty must be a number >= 1, got {reverse_penalty:g}")
        kw["reverse_penalty"] = float(reverse_penalty)
    if forward_only is not None:
        kw["forward_only"] = bool(forward_only)
    if lazy:
        kw["lazy"] = True
    if smooth is not None:
        kw["smooth"] = bool(smooth)
    if vehicle is not None:
        kw["vehicle"] = v = Vehicle.from_file(vehicle)
        kw.update(primitives_for(v))
    margins = margin_fields(clearance_margin, pitch_margin, roll_margin, obstacle_inflation)
    if margins:
        from ..errors import VehicleError

        try:
            kw["vehicle"] = kw.get("vehicle", Vehicle()).replace(**margins)
        except VehicleError as exc:
            names = {"clearance_margin_m": "--clearance-margin", "pitch_margin_rad": "--pitch-margin",
                     "roll_margin_rad": "--roll-margin", "obstacle_inflation_m": "--obstacle-inflation"}
            given = ", ".join(names[k] for k in margins)
            raise VehicleError(f"{given}: {exc}") from None
    return kw


def margin_fields(clearance_margin=None, pitch_margin=None, roll_margin=None,
                  obstacle_inflation=None) -> dict:
    """The Vehicle margin fields of the margin options given (degrees to radians); each
    a finite number >= 0 or a one-line ConfigError naming the option."""
    out = {}
    for opt, field, value, deg in (("--clearance-margin", "clearance_margin_m", clearance_margin, False),
                                   ("--pitch-margin", "pitch_margin_rad", pitch_margin, True),
                                   ("--roll-margin", "roll_margin_rad", roll_margin, True),
                                   ("--obstacle-inflation", "obstacle_inflation_m", obstacle_inflation, False)):
        if value is None:
            continue
        if not (math.isfinite(value) and value >= 0):
            unit = "degrees" if deg else "metres"
            raise ConfigError(f"{opt} must be a number >= 0 ({unit}), got {value:g}")
        out[field] = math.radians(value) if deg else float(value)
    return out


def primitives_for(vehicle) -> dict:
    """``{"primitives": table}`` for a vehicle that cannot steer the default preset's 30
    degrees: the preset's angles (0, +-1/3, +-2/3, +-1 of full lock) scaled to its
    ``max_steer_rad``; ``{}`` when the default preset fits."""
    from ..model.primitives import PRESETS, PrimitiveTable

    top = max(abs(a) for a in PRESETS["default"])
    if math.degrees(vehicle.max_steer_rad) >= top - 1e-9:
        return {}
    scale = math.degrees(vehicle.max_steer_rad) / top
    return {"primitives": PrimitiveTable.from_degrees([a * scale for a in PRESETS["default"]],
                                                      name="default-scaled")}


FIGURE_EXTS = (".png", ".pdf", ".svg")


def check_output(path: Optional[FsPath], option: str, exts: tuple) -> Optional[FsPath]:
    """Fail with one line (exit 2) unless ``path`` can be written as one of ``exts`` into
    a folder that exists (a missing folder is refused, never created); done before any
    work, writes nothing (a probe file is created and removed)."""
    import os
    import tempfile

    if path is None:
        return None
    path = FsPath(path)
    if path.suffix.lower() not in exts:
        raise ConfigError(f"{option} must end in {', '.join(exts)}, got {path.name!r}")
    if path.is_dir():
        raise ConfigError(f"{option} {path} is a directory; give a file name ending in "
                          f"{exts[0]}")
    from ..io.writers import output_target

    output_target(path, option)  # a device, FIFO or socket: refused without opening it
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{option} {path}: {parent} is not a directory")
    if not parent.exists():
        raise ConfigError(f"{option} {path}: the folder {parent} does not exist; create it "
                          f"first (mkdir -p {parent}) or choose another path")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".adp_ti-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"{option} {path} cannot be written ({exc.strerror or exc}); choose "
                          "a writable folder") from None
    return path
