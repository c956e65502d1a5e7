"""Terrain: gridded elevation with obstacle, uncertainty and hazard layers.

Frames (docs/model.md): x east, y north, z up, metres.  Rows run along +y,
columns along +x; cell (i, j) has its centre at
``origin_m + ((j + 0.5) * res, (i + 0.5) * res)``.  Heights between cell centres
are bilinear; beyond the outermost centres they are held constant.

Layers, all (H, W):

* ``elevation`` float32 metres; NaN allowed only where ``valid == UNKNOWN``.
* ``obstacles`` bool: cells the vehicle body must not overlap.
* ``uncertainty`` float32 >= 0: the raster U of the cost f_u.
* ``valid`` uint8 (optional): ``MEASURED`` (1), ``FILLED`` (2) or ``UNKNOWN`` (0).
  Unknown cells are treated like obstacles by the planner (reason ``unknown``).
* ``variance``, ``count`` (optional): per-cell statistics from ingestion.

Georeference (optional): ``crs_wkt`` is the source's CRS as WKT (None: unknown) and
``unit_m`` the metres per horizontal unit of that CRS (0.3048 for international feet).
Coordinates inside a Terrain are metres whatever the source; a coordinate in the
source CRS is ``metres / unit_m`` (see docs/ingestion.md, "CRS and GIS output").

Derived once and cached: the obstacle distance field (distance from each cell
centre to the nearest blocked cell centre, ``FAR_M`` beyond ``OBSTACLE_HORIZON_M``) and
the hazard distance field.

Point clouds and DEMs become Terrains in the ingestion, a layer above this module:
:func:`adp_ti.io.terrain_from_points`, :func:`adp_ti.io.terrain_from_dem`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import PointCloudReadError, TerrainError
from .geometry import wrap_angle
from ..validation import fmt, need, need_fields, real_array, real_fields, real_number

UNKNOWN, MEASURED, FILLED = 0, 1, 2

#: Bounds on ``resolution_m`` (0.1 mm .. 10 km) and on ``|origin_m|`` (1e9 m, far
#: beyond any map CRS): outside them grids and float32 coordinates stop making sense.
MIN_RESOLUTION_M, MAX_RESOLUTION_M = 1e-4, 1e4
MAX_ABS_ORIGIN_M = 1e9

#: Distance reported where no obstacle lies within the horizon (finite for float32 kernels).
FAR_M = 1.0e6

#: [choice] The obstacle distance field is measured out to this distance; beyond it a cell
#: reads ``FAR_M``, as on a map without obstacles.  The obstacle cost there is below
#: 1 / (74^3) per metre (l_b = 1 m), and a horizon makes the field local: a tile of the
#: map computes it exactly from its own cells and a halo of the horizon
#: (:class:`adp_ti.model.tiled.TiledTerrain`), so a map too large to hold plans the same
#: as one held whole.  75 m exceeds every distance on the paper scenes (68.5 m at most),
#: which are unchanged.
OBSTACLE_HORIZON_M = 75.0


@dataclass(frozen=True)
class Hazard:
    """A hazard ("firing") point of the paper (Fig. 11, eq. 16).

    Inside ``lethal_radius_m`` a pose is invalid; between the lethal and the general
    radius it costs g_f = 1/(dis - l_kill + 1/F); beyond ``general_radius_m`` nothing.
    A hazard may be limited to an angular sector ([choice], docs/model.md): it then acts
    only on points whose bearing from the hazard lies within ``sector_half_width_rad``
    of ``sector_heading_rad`` (pi, the default, is the full circle).
    """

    x_m: float
    y_m: float
    lethal_radius_m: float
    general_radius_m: float
    sector_heading_rad: float = 0.0
    sector_half_width_rad: float = math.pi

    def __post_init__(self):
        real_fields(self, "Hazard", TerrainError)  # NumPy scalars count; bool and str do not
        need_fields(self, ("lethal_radius_m",), lambda v: v >= 0, ">= 0", "Hazard", TerrainError)
        need(self.general_radius_m >= self.lethal_radius_m,
             f"Hazard.general_radius_m ({fmt(self.general_radius_m)}) must be >= "
             f"lethal_radius_m ({fmt(self.lethal_radius_m)})", TerrainError)
        need(0 < self.sector_half_width_rad <= math.pi,
             "Hazard.sector_half_width_rad must be in (0, pi]", TerrainError)

    def as_row(self) -> list[float]:
        return [getattr(self, f.name) for f in dataclasses.fields(self)]


def _owned(arr: np.ndarray, source) -> np.ndarray:
    """``arr`` made read-only, copied first when it may share memory with the caller's
    ``source`` (a Terrain never changes behind its cached layers).  Arrays a Terrain
    made (read-only, owning their data) are kept as they are, and so are read-only
    memory maps (``np.load(..., mmap_mode="r")``: nobody can write them in this process;
    the batch engines share one terrain so)."""
    if isinstance(source, np.memmap) and getattr(source, "mode", None) == "r" and not arr.flags.writeable:
        return arr
    if isinstance(source, np.ndarray) and np.may_share_memory(arr, source):
        if arr.flags.writeable or arr.base is not None:
            arr = arr.copy()
    arr.setflags(write=False)
    return arr


def _as_layer(name: str, value, shape, dtype, allow_bool: bool = False) -> np.ndarray:
    arr = real_array(value, f"Terrain.{name}", TerrainError, allow_bool=allow_bool)
    need(arr.ndim == 2, f"Terrain.{name} must be a 2-D (H, W) array, got {arr.ndim}-D", TerrainError)
    need(shape is None or arr.shape == shape,
         f"Terrain.{name} has shape {arr.shape} but elevation has {shape}; "
         "every layer must have the elevation's (H, W)", TerrainError)
    return arr if dtype is None else np.ascontiguousarray(arr, dtype=dtype)


def _integer_layer(name: str, value, shape, lo: int, hi: int, dtype) -> np.ndarray:
    """An integer-coded layer: every value a whole number in [lo, hi] (not truncated)."""
    arr = _as_layer(name, value, shape, None, allow_bool=True)
    if arr.dtype.kind == "f":
        need(np.all(np.isfinite(arr)) and not np.any(arr != np.round(arr)),
             lambda: f"Terrain.{name} must hold whole numbers, got e.g. "
                     f"{fmt(arr[~np.isfinite(arr) | (arr != np.round(arr))].flat[0])}", TerrainError)
    need(not (arr.size and (arr.min() < lo or arr.max() > hi)),
         lambda: f"Terrain.{name} values must lie in {lo}..{hi}, got "
                 f"{fmt(arr.min() if arr.min() < lo else arr.max())}", TerrainError)
    return np.ascontiguousarray(arr, dtype=dtype)


def _hazard(k: int, h) -> Hazard:
    """Terrain.hazards[k] as a Hazard: one already, a dict of its fields or a row."""
    try:
        if isinstance(h, Hazard):
            return h
        return Hazard(**h) if isinstance(h, dict) else Hazard(*h)
    except TypeError as exc:
        raise TerrainError(
            f"Terrain.hazards[{k}] must be a Hazard, a dict of its fields or a row "
            "(x_m, y_m, lethal_radius_m, general_radius_m[, sector_heading_rad, "
            f"sector_half_width_rad]), got {fmt(h)} ({exc})") from None


@dataclass(frozen=True, eq=False)
class Terrain:
    """Gridded terrain.  See the module docstring for frames and layers."""

    elevation: np.ndarray
    resolution_m: float
    origin_m: tuple[float, float] = (0.0, 0.0)
    obstacles: np.ndarray | None = None
    uncertainty: np.ndarray | None = None
    hazards: tuple[Hazard, ...] = ()
    valid: np.ndarray | None = None
    variance: np.ndarray | None = None
    count: np.ndarray | None = None
    name: str = ""
    metadata: dict = field(default_factory=dict)
    crs_wkt: str | None = None
    unit_m: float = 1.0

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        res = real_number(self.resolution_m, "Terrain.resolution_m", TerrainError)
        need(MIN_RESOLUTION_M <= res <= MAX_RESOLUTION_M,
             f"Terrain.resolution_m must lie in {fmt(MIN_RESOLUTION_M)}..{fmt(MAX_RESOLUTION_M)} m, "
             f"got {fmt(res)}", TerrainError)
        set_("resolution_m", res)
        try:
            ox, oy = self.origin_m
            pair = True
        except (TypeError, ValueError):
            pair = False
        need(pair, lambda: f"Terrain.origin_m must be (x, y), got {fmt(self.origin_m)}", TerrainError)
        ox = real_number(ox, "Terrain.origin_m[0]", TerrainError)
        oy = real_number(oy, "Terrain.origin_m[1]", TerrainError)
        need(max(abs(ox), abs(oy)) <= MAX_ABS_ORIGIN_M,
             f"Terrain.origin_m must lie within +-{fmt(MAX_ABS_ORIGIN_M)} m, got ({fmt(ox)}, {fmt(oy)})",
             TerrainError)
        set_("origin_m", (ox, oy))

        source = self.elevation
        elev = real_array(source, "Terrain.elevation", TerrainError)
        need(elev.ndim == 2 and elev.shape[0] >= 2 and elev.shape[1] >= 2,
             f"Terrain.elevation must be a 2-D (H, W) array with H, W >= 2, got shape {elev.shape}",
             TerrainError)
        shape = elev.shape
        with np.errstate(over="ignore", invalid="ignore"):
            elev = np.ascontiguousarray(elev, dtype=np.float32)
        need(not (np.isinf(elev).any() and np.any(np.isinf(elev) & np.isfinite(
                  np.asarray(source, dtype=np.float64)))),
             "Terrain.elevation has values beyond float32's range (3.4e38 m)", TerrainError)
        elev = _owned(elev, source)

        if self.valid is not None:
            valid = _owned(_integer_layer("valid", self.valid, shape, UNKNOWN, FILLED, np.uint8),
                           self.valid)
        else:
            valid = None
        bad = ~np.isfinite(elev)
        if np.any(bad):
            stray = bad if valid is None else bad & (valid != UNKNOWN)
            need(not np.any(stray),
                 lambda: f"Terrain.elevation has {int(np.count_nonzero(stray))} NaN/inf cells not "
                         "marked unknown; mark them with valid=0 (adp_ti.model.terrain.UNKNOWN) or "
                         "fill them", TerrainError)
        need(valid is None or not np.all(valid == UNKNOWN),
             "Terrain.valid marks every cell unknown: there is no terrain", TerrainError)
        set_("elevation", elev)
        set_("valid", valid)

        if self.obstacles is None:
            obst = np.zeros(shape, dtype=bool)
        else:
            obst = _as_layer("obstacles", self.obstacles, shape, None, allow_bool=True)
            if obst.dtype != bool:
                need(np.all(np.isin(obst, (0, 1))), "Terrain.obstacles must be boolean (or 0/1)",
                     TerrainError)
                obst = obst.astype(bool)
        set_("obstacles", _owned(np.ascontiguousarray(obst), self.obstacles))

        if self.uncertainty is None:
            unc = np.zeros(shape, dtype=np.float32)
        else:
            unc = _as_layer("uncertainty", self.uncertainty, shape, np.float32)
            need(np.all(np.isfinite(unc)),
                 "Terrain.uncertainty must be finite (and within float32's range)", TerrainError)
            need(not np.any(unc < 0), lambda: f"Terrain.uncertainty must be >= 0, min is {fmt(unc.min())}",
                 TerrainError)
            need(not np.any(unc > 1), lambda: f"Terrain.uncertainty must lie in [0, 1] (1 = unknown), "
                 f"max is {fmt(unc.max())}; rescale it (U / U.max())", TerrainError)
        set_("uncertainty", _owned(unc, self.uncertainty))
        if self.variance is not None:
            var = _as_layer("variance", self.variance, shape, np.float32)
            need(not np.any(var < 0),  # NaN (no samples) is allowed
                 lambda: f"Terrain.variance must be >= 0, min is {fmt(np.nanmin(var))}", TerrainError)
            need(not np.isinf(var).any(),
                 "Terrain.variance must be finite where set (NaN marks a cell without samples; "
                 "inf, or beyond float32's range, is not a variance)", TerrainError)
            set_("variance", _owned(var, self.variance))
        if self.count is not None:
            cnt = _integer_layer("count", self.count, shape, 0, np.iinfo(np.int32).max, np.int32)
            set_("count", _owned(cnt, self.count))

        hazards = self.hazards
        if isinstance(hazards, np.ndarray) and hazards.ndim == 2:
            hazards = [tuple(row) for row in hazards]
        need(isinstance(hazards, (list, tuple)) and not isinstance(hazards, (Hazard, dict)),
             lambda: f"Terrain.hazards must be a list of Hazard (or of their fields as a dict or a "
                     f"4-6 number row), got {fmt(hazards)}", TerrainError)
        set_("hazards", tuple(_hazard(k, h) for k, h in enumerate(hazards)))
        need(isinstance(self.metadata, dict),
             lambda: f"Terrain.metadata must be a dict, got {fmt(self.metadata)}", TerrainError)
        set_("metadata", dict(self.metadata))
        set_("name", str(self.name))
        _check_georef(self, set_)

    # ---- geometry -----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.elevation.shape

    @property
    def height(self) -> int:
        return self.elevation.shape[0]

    @property
    def width(self) -> int:
        return self.elevation.shape[1]

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map's outer cell edges."""
        ox, oy = self.origin_m
        return (ox, ox + self.width * self.resolution_m, oy, oy + self.height * self.resolution_m)

    def contains(self, x, y) -> np.ndarray:
        x0, x1, y0, y1 = self.extent_m
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row i, column j) of the cells containing world points (may be outside)."""
        ox, oy = self.origin_m
        j = np.floor((np.asarray(x, dtype=np.float64) - ox) / self.resolution_m).astype(np.int64)
        i = np.floor((np.asarray(y, dtype=np.float64) - oy) / self.resolution_m).astype(np.int64)
        return i, j

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) x and (H,) y of the cell centres."""
        ox, oy = self.origin_m
        r = self.resolution_m
        return ox + (np.arange(self.width) + 0.5) * r, oy + (np.arange(self.height) + 0.5) * r

    @cached_property
    def elevation_filled(self) -> np.ndarray:
        """Elevation with unknown cells set to their nearest known cell (for lookups)."""
        if self.valid is None or not np.any(self.valid == UNKNOWN):
            return self.elevation
        return fill_unknown(self.elevation, self.valid == UNKNOWN)

    @cached_property
    def unknown(self) -> np.ndarray:
        if self.valid is None:
            return np.zeros(self.shape, dtype=bool)
        return self.valid == UNKNOWN

    @cached_property
    def blocked(self) -> np.ndarray:
        """(H, W) int8 codes: 0 free, 1 obstacle, 2 unknown terrain."""
        return blocked_codes(self.obstacles, self.unknown)

    def height_at(self, x, y) -> np.ndarray:
        """Bilinear terrain height (float64) at world points; held constant past the
        outermost cell centres.  Unknown cells use their nearest known height."""
        return bilinear(self.elevation_filled, self.resolution_m, self.origin_m, x, y)

    def uncertainty_at(self, x, y) -> np.ndarray:
        return bilinear(self.uncertainty, self.resolution_m, self.origin_m, x, y)

    def obstacle_distance_at(self, x, y) -> np.ndarray:
        """Bilinear interpolation of the obstacle distance field (metres)."""
        return bilinear(self.obstacle_distance_m, self.resolution_m, self.origin_m, x, y)

    @cached_property
    def obstacle_distance_m(self) -> np.ndarray:
        """(H, W) float32: distance from each cell centre to the nearest blocked cell
        centre (0 on blocked cells), ``FAR_M`` where none lies within
        ``OBSTACLE_HORIZON_M``."""
        return obstacle_distance(self.blocked, self.resolution_m)

    @cached_property
    def hazard_distance_m(self) -> np.ndarray:
        """(H, W) float32: distance from each cell centre to the nearest hazard point that
        covers it (sector respected); ``FAR_M`` where none does."""
        xs, ys = self.cell_centres()
        X, Y = np.meshgrid(xs, ys)
        out = np.full(self.shape, FAR_M, dtype=np.float64)
        for h in self.hazards:
            d = np.hypot(X - h.x_m, Y - h.y_m)
            d = np.where(hazard_in_sector(h, X, Y), d, FAR_M)
            out = np.minimum(out, d)
        return out.astype(np.float32)

    # ---- conversion ---------------------------------------------------------------------
    def hazard_array(self) -> np.ndarray:
        """(N, 6) float64: x, y, lethal, general, sector heading, sector half width."""
        if not self.hazards:
            return np.zeros((0, 6), dtype=np.float64)
        return np.array([h.as_row() for h in self.hazards], dtype=np.float64)

    def replace(self, **changes) -> "Terrain":
        kw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        kw.update(changes)
        return Terrain(**kw)

    def with_obstacles(self, mask) -> "Terrain":
        """A copy with ``mask`` cells added to the obstacles."""
        return self.replace(obstacles=self.obstacles | np.asarray(mask, dtype=bool))

    def save(self, path) -> Path:
        """Write a ``.npz`` (no pickle).  Returns the path written."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        meta = {
            "format": "adp_ti.model.terrain/1",
            "resolution_m": self.resolution_m,
            "origin_m": list(self.origin_m),
            "name": self.name,
            "metadata": self.metadata,
            "crs_wkt": self.crs_wkt,
            "unit_m": self.unit_m,
        }
        arrays = {
            "elevation": self.elevation,
            "obstacles": self.obstacles,
            "uncertainty": self.uncertainty,
            "hazards": self.hazard_array(),
            "meta": np.array(_meta_json(meta)),
        }
        for name in ("valid", "variance", "count"):
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name)
        if path.is_dir():
            raise TerrainError(f"cannot save the terrain to {path}: it is a directory; give a "
                               "file name ending in .npz")
        tmp = path.with_name(path.name + ".part")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            os.replace(tmp, path)
        except OSError as exc:
            if tmp.is_file():
                tmp.unlink()
            raise TerrainError(f"cannot save the terrain to {path}: {exc.strerror or exc}") from None
        return path

    @classmethod
    def load(cls, path) -> "Terrain":
        """Read a ``.npz`` written by :meth:`save` (no pickle).  Anything else (not a
        zip, a zip without the arrays, a corrupt meta record, bad layers) raises
        :class:`~adp_ti.errors.PointCloudReadError` saying it is not a valid terrain file."""
        path = Path(path)
        if not path.is_file():
            raise PointCloudReadError(f"terrain file not found: {path}")

        def invalid(why):
            return PointCloudReadError(f"{path} is not a valid terrain file ({why}); write one "
                                       "with Terrain.save() or `adp-ti ingest`")

        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
            # numpy's own text suggests allow_pickle=True: never for a terrain file
            msg = str(exc)
            why = ("not a NumPy .npz archive" if "pickle" in msg.lower() else
                   f"not a readable .npz archive: {msg[:120]}")
            raise invalid(why) from None
        except Exception as exc:  # zlib/format errors inside numpy
            raise invalid(f"{type(exc).__name__}: {str(exc)[:120]}") from None
        if "meta" not in data or "elevation" not in data:
            raise invalid("an .npz without 'meta' and 'elevation'")
        try:
            meta = json.loads(str(data["meta"]))
            if not isinstance(meta, dict):
                raise TypeError("the meta record is not a JSON object")
            hz = np.asarray(data.get("hazards", np.zeros((0, 6))), dtype=float).reshape(-1, 6)
            origin = meta.get("origin_m", (0.0, 0.0))
            if not isinstance(origin, (list, tuple)) or len(origin) != 2:
                raise TypeError(f"origin_m is {fmt(origin)}")
            kw = dict(
                elevation=data["elevation"],
                resolution_m=meta["resolution_m"],
                origin_m=tuple(origin),
                obstacles=data.get("obstacles"),
                uncertainty=data.get("uncertainty"),
                hazards=tuple(Hazard(*row) for row in hz),
                valid=data.get("valid"),
                variance=data.get("variance"),
                count=data.get("count"),
                name=meta.get("name", ""),
                metadata=meta.get("metadata", {}),
                crs_wkt=meta.get("crs_wkt"),  # files written before the CRS was kept: None, 1.0
                unit_m=meta.get("unit_m", 1.0),
            )
        except (ValueError, TypeError, KeyError, TerrainError) as exc:
            what = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)[:160]
            raise invalid(f"bad meta record: {what}") from None
        try:
            return cls(**kw)
        except TerrainError as exc:
            raise invalid(str(exc)) from None

    def summary(self) -> dict:
        e = self.elevation[np.isfinite(self.elevation)]
        return {
            "name": self.name,
            "shape": list(self.shape),
            "resolution_m": self.resolution_m,
            "extent_m": list(self.extent_m),
            "elevation_range_m": [float(e.min()), float(e.max())],
            "obstacle_share": float(self.obstacles.mean()),
            "unknown_share": float(self.unknown.mean()),
            "hazards": len(self.hazards),
            "crs": crs_name(self.crs_wkt),
            "crs_wkt": self.crs_wkt,
            "unit_m": self.unit_m,
        }

    def __repr__(self) -> str:
        return (
            f"Terrain(name={self.name!r}, shape={self.shape}, resolution_m={self.resolution_m}, "
            f"origin_m={self.origin_m}, obstacles={int(self.obstacles.sum())}, "
            f"hazards={len(self.hazards)})"
        )


#: Bounds on ``unit_m``: a micrometre to 1,000 km per CRS unit (anything else is a mistake).
MIN_UNIT_M, MAX_UNIT_M = 1e-6, 1e6


def _check_georef(t: "Terrain", set_) -> None:
    """``crs_wkt`` (None or WKT text) and ``unit_m`` (metres per CRS unit), or a
    TerrainError naming the field and the fix.  The WKT is not parsed here (pyproj
    belongs to adp_ti.io); its writers parse it."""
    wkt = t.crs_wkt
    if wkt is not None:
        need(isinstance(wkt, str) and wkt.strip() and "\0" not in wkt,
             lambda: f"Terrain.crs_wkt must be the CRS as WKT text or None, got {fmt(wkt)}; "
                     "pass pyproj.CRS(...).to_wkt() or leave it None", TerrainError)
        need(len(wkt) <= 1 << 20, f"Terrain.crs_wkt is {len(wkt):,} characters, more than a CRS "
             "takes (1 MiB); pass the CRS's WKT or None", TerrainError)
        set_("crs_wkt", wkt.strip())
    u = real_number(t.unit_m, "Terrain.unit_m", TerrainError)
    need(MIN_UNIT_M <= u <= MAX_UNIT_M,
         f"Terrain.unit_m must lie in {fmt(MIN_UNIT_M)}..{fmt(MAX_UNIT_M)} (metres per CRS unit: "
         f"1 for metres, 0.3048 for feet), got {fmt(u)}", TerrainError)
    set_("unit_m", u)


def crs_name(wkt: str | None) -> str | None:
    """The name a WKT gives its CRS (its first quoted string), or None."""
    if not wkt:
        return None
    a = wkt.find('"')
    b = wkt.find('"', a + 1) if a >= 0 else -1
    return wkt[a + 1:b] if b > a else None


def _meta_json(meta: dict) -> str:
    try:
        return json.dumps(meta)
    except (TypeError, ValueError) as exc:
        raise TerrainError(f"Terrain.metadata must be JSON-serialisable to save: {exc}") from None


def fill_unknown(elevation: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    """float32 ``elevation`` with each ``unknown`` cell set to its nearest known cell's
    height (ties as scipy's Euclidean distance transform breaks them)."""
    if not np.any(unknown):
        return elevation
    if np.all(unknown):
        return np.zeros(elevation.shape, np.float32)
    from scipy import ndimage

    _, (ii, jj) = ndimage.distance_transform_edt(unknown, return_indices=True)
    return np.ascontiguousarray(elevation[ii, jj], dtype=np.float32)


def blocked_codes(obstacles: np.ndarray, unknown: np.ndarray) -> np.ndarray:
    """int8 codes: 0 free, 1 obstacle, 2 unknown terrain (an obstacle wins)."""
    b = np.zeros(obstacles.shape, dtype=np.int8)
    b[unknown] = 2
    b[obstacles] = 1
    return b


def obstacle_distance(blocked: np.ndarray, res: float, horizon_m: float = OBSTACLE_HORIZON_M) -> np.ndarray:
    """float32 distance from each cell centre to the nearest blocked (non-zero) cell
    centre, ``FAR_M`` beyond ``horizon_m``.  On a window of a map that extends at least
    ``horizon_m`` beyond the cells wanted (or reaches the map's edge), those cells read
    exactly what the whole map gives them."""
    mask = blocked != 0
    if not np.any(mask):
        return np.full(blocked.shape, FAR_M, dtype=np.float32)
    from scipy import ndimage

    d = ndimage.distance_transform_edt(~mask) * res
    d[d > horizon_m] = FAR_M
    return np.ascontiguousarray(d, dtype=np.float32)


def hazard_in_sector(h: Hazard, x, y) -> np.ndarray:
    """True where world points lie in the hazard's angular sector."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if h.sector_half_width_rad >= math.pi:
        return np.ones(np.broadcast(x, y).shape, dtype=bool)
    bearing = np.arctan2(y - h.y_m, x - h.x_m)
    diff = np.abs(wrap_angle(bearing - h.sector_heading_rad))
    return diff <= h.sector_half_width_rad


def bilinear(grid: np.ndarray, res: float, origin: Sequence[float], x, y) -> np.ndarray:
    """Bilinear interpolation of a cell-centred (H, W) grid at world points (float64).

    Coordinates are clamped to the span of the cell centres, so values are held constant
    over the outer half cell and beyond."""
    g = np.asarray(grid, dtype=np.float64)
    H, W = g.shape
    fx = (np.asarray(x, dtype=np.float64) - origin[0]) / res - 0.5
    fy = (np.asarray(y, dtype=np.float64) - origin[1]) / res - 0.5
    fx = np.clip(fx, 0.0, W - 1.0)
    fy = np.clip(fy, 0.0, H - 1.0)
    j0 = np.minimum(np.floor(fx).astype(np.int64), W - 2)
    i0 = np.minimum(np.floor(fy).astype(np.int64), H - 2)
    tx, ty = fx - j0, fy - i0
    v00, v01 = g[i0, j0], g[i0, j0 + 1]
    v10, v11 = g[i0 + 1, j0], g[i0 + 1, j0 + 1]
    return (1 - ty) * ((1 - tx) * v00 + tx * v01) + ty * ((1 - tx) * v10 + tx * v11)
