"""One options dataclass for every ingestion step.

:class:`IngestOptions` replaces the keyword allow-lists that used to route ``**kw``
between the loader, the gridding and the DEM reader: every option is a field, checked
once in ``__post_init__``, and each step reads the fields it uses.  Unknown names fail
with :class:`~adp_ti.errors.ConfigError` listing the valid ones, and options that only
apply to point clouds are refused for a DEM (:meth:`IngestOptions.cloud_only_set`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from ..errors import ConfigError
from ..validation import is_finite, is_integer, need
from ..model.vehicle import Vehicle
from .common import LAS_CHUNK_POINTS, MIN_POINTS

#: Fields that only mean something for a point cloud (refused for a DEM when changed).
CLOUD_ONLY = ("ground_only", "classes", "drop_noise", "remove_outliers", "outlier_neighbors",
              "outlier_std_ratio", "voxel_m", "statistic", "bounds", "obstacle_min_points",
              "sigma_ref_m", "density_ref", "stream")
#: Fields that only mean something for a DEM.
DEM_ONLY = ("band",)


def _num(label: str, val, *, minimum: float = 0.0, strict: bool = False, allow_none: bool = False):
    if val is None and allow_none:
        return None
    if not is_finite(val):
        raise ConfigError(f"{label} must be a finite number, got {val!r}")
    v = float(val)
    if v < minimum or (strict and v == minimum):
        raise ConfigError(f"{label} must be {'>' if strict else '>='} {minimum:g}, got {val!r}")
    return v


def _int(label: str, val, minimum: int) -> int:
    if not is_integer(val) or int(val) < minimum:
        raise ConfigError(f"{label} must be an integer >= {minimum}, got {val!r}")
    return int(val)


@dataclass
class IngestOptions:
    """Everything that steers ingestion, in one place.

    Loading (point clouds):
        units, z_units: file units ('m', 'ft', 'us-ft' ... or metres per unit),
            overriding the CRS; ``z_units`` if the vertical unit differs.
        ground_only: LAS/LAZ class 2 only.  classes: keep only these LAS classes.
        drop_noise: drop LAS classes 7 and 18.
        remove_outliers, outlier_neighbors, outlier_std_ratio: open3d statistical
            outlier removal.  voxel_m: open3d voxel downsampling.
        chunk_points: LAS/LAZ points read per chunk.
        stream: LAS/LAZ only -- ``True`` streams the file in two passes without holding
            the points (:func:`adp_ti.io.stream.terrain_from_las_streamed`), ``False``
            loads them, ``None`` (default) streams when the points would not fit in the
            memory budget.  Both give the same layers.

    Gridding and layers:
        statistic, bounds, fill_holes, max_fill_m, vehicle, obstacle_m,
        obstacle_min_points, ground_slope, dh_max_m, max_object_m, sigma_ref_m,
        density_ref: see :func:`adp_ti.io.points.terrain_from_points`.

    DEMs: band (1-based).

    Both: memory_budget (bytes; default ``$ADP_TI_MEMORY_BUDGET_MB`` or 4 GiB),
    min_points, name.
    """

    # loading
    units: Any = None
    z_units: Any = None
    ground_only: bool = False
    classes: Iterable[int] | None = None
    drop_noise: bool = True
    remove_outliers: bool = False
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    voxel_m: float | None = None
    chunk_points: int = LAS_CHUNK_POINTS
    stream: bool | None = None
    # gridding and layers
    statistic: Any = "p10"
    bounds: Sequence[float] | None = None
    fill_holes: bool = True
    max_fill_m: float | None = None
    vehicle: Vehicle | None = None
    obstacle_m: float | None = None
    obstacle_min_points: int = 1
    ground_slope: float = 0.3
    dh_max_m: float = 2.5
    max_object_m: float = 40.0
    sigma_ref_m: float | None = None
    density_ref: float = 0.5
    # DEM
    band: int = 1
    # both
    memory_budget: float | None = None
    min_points: int = MIN_POINTS
    name: str = ""

    def __post_init__(self):
        import numpy as np

        for label in ("ground_only", "drop_noise", "remove_outliers", "fill_holes"):
            need(isinstance(getattr(self, label), (bool, np.bool_)),
                 f"{label} must be True or False, got {getattr(self, label)!r}")
        need(self.stream in (None, True, False),
             f"stream must be True, False or None (automatic), got {self.stream!r}")
        self.outlier_neighbors = _int("outlier_neighbors", self.outlier_neighbors, 2)
        _num("outlier_std_ratio", self.outlier_std_ratio, strict=True)
        _num("voxel_m", self.voxel_m, strict=True, allow_none=True)
        self.chunk_points = _int("chunk_points", self.chunk_points, 1)
        _num("max_fill_m", self.max_fill_m, allow_none=True)
        _num("obstacle_m", self.obstacle_m, allow_none=True)
        self.obstacle_min_points = _int("obstacle_min_points", self.obstacle_min_points, 1)
        for label in ("ground_slope", "dh_max_m", "max_object_m", "density_ref"):
            _num(label, getattr(self, label))
        _num("sigma_ref_m", self.sigma_ref_m, strict=True, allow_none=True)
        self.band = _int("band", self.band, 1)
        self.min_points = _int("min_points", self.min_points, 1)
        if self.memory_budget is not None:
            _num("memory_budget", self.memory_budget, strict=True)
        need(self.vehicle is None or isinstance(self.vehicle, Vehicle),
             f"vehicle must be an adp_ti.Vehicle, got {type(self.vehicle).__name__}")
        need(isinstance(self.name, str), f"name must be a string, got {self.name!r}")
        if self.classes is not None:
            try:
                cl = tuple(int(c) for c in self.classes)
            except (TypeError, ValueError):
                raise ConfigError(f"classes must be LAS class codes (integers 0..255), got "
                                  f"{self.classes!r}") from None
            need(all(0 <= c <= 255 for c in cl), f"LAS class codes are 0..255, got {cl}")
            self.classes = cl

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if not f.name.startswith("_"))

    @classmethod
    def from_kwargs(cls, options: "IngestOptions | None" = None, **kw) -> "IngestOptions":
        """``options`` (or the defaults) with ``kw`` replacing fields; unknown names raise
        ConfigError listing the valid ones."""
        names = cls.field_names()
        bad = sorted(k for k in kw if k not in names)
        if bad:
            raise ConfigError(f"unknown ingestion option(s) {', '.join(bad)}; valid options are "
                              f"{', '.join(names)}")
        if options is None:
            return cls(**kw)
        if not isinstance(options, IngestOptions):
            raise ConfigError(f"options must be an IngestOptions, got {type(options).__name__}")
        return dataclasses.replace(options, **kw) if kw else options

    def cloud_only_set(self) -> list[str]:
        """Names of point-cloud-only fields that differ from their defaults."""
        d = IngestOptions()
        return [k for k in CLOUD_ONLY if not _same(getattr(self, k), getattr(d, k))]

    def dem_only_set(self) -> list[str]:
        d = IngestOptions()
        return [k for k in DEM_ONLY if not _same(getattr(self, k), getattr(d, k))]


def _same(a, b) -> bool:
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return a is b
