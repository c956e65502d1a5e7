"""Terrain: gridded elevation with obstacle, uncertainty and hazard layers.

Frames (MODEL.md section 1): x east, y north, z up, metres.  Rows run along +y,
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

Derived once and cached: the obstacle distance field (distance from each cell
centre to the nearest blocked cell centre) and the hazard distance field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import TerrainError

UNKNOWN, MEASURED, FILLED = 0, 1, 2

#: Distance reported where no obstacle exists on the map (finite for float32 kernels).
FAR_M = 1.0e6


@dataclass(frozen=True)
class Hazard:
    """A hazard ("firing") point of the paper (Fig. 11, eq. 16).

    Inside ``lethal_radius_m`` a pose is invalid; between the lethal and the general
    radius it costs g_f = 1/(dis - l_kill + 1/F); beyond ``general_radius_m`` nothing.
    A hazard may be limited to an angular sector ([choice] of MODEL.md): it then acts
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
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TerrainError(f"Hazard.{f.name} must be a finite number, got {v!r}")
        if self.lethal_radius_m < 0:
            raise TerrainError(f"Hazard.lethal_radius_m must be >= 0, got {self.lethal_radius_m}")
        if self.general_radius_m < self.lethal_radius_m:
            raise TerrainError(
                f"Hazard.general_radius_m ({self.general_radius_m}) must be >= "
                f"lethal_radius_m ({self.lethal_radius_m})"
            )
        if not (0 < self.sector_half_width_rad <= math.pi):
            raise TerrainError("Hazard.sector_half_width_rad must be in (0, pi]")

    def as_row(self) -> list[float]:
        return [getattr(self, f.name) for f in dataclasses.fields(self)]


def _as_layer(name: str, value, shape, dtype) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 2:
        raise TerrainError(f"Terrain.{name} must be a 2-D (H, W) array, got {arr.ndim}-D")
    if shape is not None and arr.shape != shape:
        raise TerrainError(
            f"Terrain.{name} has shape {arr.shape} but elevation has {shape}; "
            "every layer must have the elevation's (H, W)"
        )
    return np.ascontiguousarray(arr, dtype=dtype)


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

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        try:
            res = float(self.resolution_m)
        except (TypeError, ValueError):
            raise TerrainError(f"Terrain.resolution_m must be a number, got {self.resolution_m!r}")
        if not (math.isfinite(res) and res > 0):
            raise TerrainError(f"Terrain.resolution_m must be finite and > 0, got {res}")
        set_("resolution_m", res)
        try:
            ox, oy = (float(v) for v in self.origin_m)
        except (TypeError, ValueError):
            raise TerrainError(f"Terrain.origin_m must be (x, y), got {self.origin_m!r}")
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise TerrainError(f"Terrain.origin_m must be finite, got {self.origin_m!r}")
        set_("origin_m", (ox, oy))

        elev = np.asarray(self.elevation)
        if elev.ndim != 2 or elev.shape[0] < 2 or elev.shape[1] < 2:
            raise TerrainError(
                f"Terrain.elevation must be a 2-D (H, W) array with H, W >= 2, got shape {elev.shape}"
            )
        if not np.issubdtype(elev.dtype, np.number) or np.issubdtype(elev.dtype, np.complexfloating):
            raise TerrainError(f"Terrain.elevation must be real numbers, got dtype {elev.dtype}")
        shape = elev.shape
        elev = np.ascontiguousarray(elev, dtype=np.float32)

        if self.valid is not None:
            valid = _as_layer("valid", self.valid, shape, np.uint8)
            if np.any(valid > FILLED):
                raise TerrainError("Terrain.valid codes must be 0 (unknown), 1 (measured) or 2 (filled)")
        else:
            valid = None
        bad = ~np.isfinite(elev)
        if np.any(bad):
            if valid is None or np.any(bad & (valid != UNKNOWN)):
                n = int(np.count_nonzero(bad if valid is None else bad & (valid != UNKNOWN)))
                raise TerrainError(
                    f"Terrain.elevation has {n} NaN/inf cells not marked unknown; mark them "
                    "with valid=0 (adp_ti.terrain.UNKNOWN) or fill them"
                )
        if valid is not None and np.all(valid == UNKNOWN):
            raise TerrainError("Terrain.valid marks every cell unknown: there is no terrain")
        set_("elevation", elev)
        set_("valid", valid)

        if self.obstacles is None:
            obst = np.zeros(shape, dtype=bool)
        else:
            obst = _as_layer("obstacles", self.obstacles, shape, None)
            if obst.dtype != bool:
                if not np.all(np.isin(obst, (0, 1))):
                    raise TerrainError("Terrain.obstacles must be boolean (or 0/1)")
                obst = obst.astype(bool)
        set_("obstacles", np.ascontiguousarray(obst))

        if self.uncertainty is None:
            unc = np.zeros(shape, dtype=np.float32)
        else:
            unc = _as_layer("uncertainty", self.uncertainty, shape, np.float32)
            if not np.all(np.isfinite(unc)):
                raise TerrainError("Terrain.uncertainty must be finite")
            if np.any(unc < 0):
                raise TerrainError(
                    f"Terrain.uncertainty must be >= 0, min is {float(unc.min()):.4g}"
                )
        set_("uncertainty", unc)
        for name in ("variance", "count"):
            v = getattr(self, name)
            if v is not None:
                set_(name, _as_layer(name, v, shape, np.float32 if name == "variance" else np.int32))

        hz = []
        for h in self.hazards:
            if isinstance(h, Hazard):
                hz.append(h)
            elif isinstance(h, dict):
                hz.append(Hazard(**h))
            else:
                hz.append(Hazard(*h))
        set_("hazards", tuple(hz))
        set_("metadata", dict(self.metadata))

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
        elev = self.elevation
        if self.valid is None or not np.any(self.valid == UNKNOWN):
            return elev
        from scipy import ndimage

        unknown = self.valid == UNKNOWN
        _, (ii, jj) = ndimage.distance_transform_edt(unknown, return_indices=True)
        return np.ascontiguousarray(elev[ii, jj], dtype=np.float32)

    @cached_property
    def unknown(self) -> np.ndarray:
        if self.valid is None:
            return np.zeros(self.shape, dtype=bool)
        return self.valid == UNKNOWN

    @cached_property
    def blocked(self) -> np.ndarray:
        """(H, W) int8 codes: 0 free, 1 obstacle, 2 unknown terrain."""
        b = np.zeros(self.shape, dtype=np.int8)
        b[self.unknown] = 2
        b[self.obstacles] = 1
        return b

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
        centre (0 on blocked cells, ``FAR_M`` when the map has none)."""
        blocked = self.blocked != 0
        if not np.any(blocked):
            return np.full(self.shape, FAR_M, dtype=np.float32)
        from scipy import ndimage

        d = ndimage.distance_transform_edt(~blocked) * self.resolution_m
        return np.ascontiguousarray(d, dtype=np.float32)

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
            "format": "adp_ti.terrain/1",
            "resolution_m": self.resolution_m,
            "origin_m": list(self.origin_m),
            "name": self.name,
            "metadata": self.metadata,
        }
        arrays = {
            "elevation": self.elevation,
            "obstacles": self.obstacles,
            "uncertainty": self.uncertainty,
            "hazards": self.hazard_array(),
            "meta": np.array(json.dumps(meta)),
        }
        for name in ("valid", "variance", "count"):
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path) -> "Terrain":
        """Read a ``.npz`` written by :meth:`save` (no pickle)."""
        from .errors import PointCloudReadError

        path = Path(path)
        if not path.is_file():
            raise PointCloudReadError(f"terrain file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile / format errors
            raise PointCloudReadError(f"cannot read terrain file {path}: {exc}") from None
        if "meta" not in data or "elevation" not in data:
            raise PointCloudReadError(f"{path} is not an adp_ti terrain (.npz without 'meta')")
        meta = json.loads(str(data["meta"]))
        hz = data.get("hazards", np.zeros((0, 6)))
        return cls(
            elevation=data["elevation"],
            resolution_m=meta["resolution_m"],
            origin_m=tuple(meta["origin_m"]),
            obstacles=data.get("obstacles"),
            uncertainty=data.get("uncertainty"),
            hazards=tuple(Hazard(*row) for row in np.asarray(hz, dtype=float).reshape(-1, 6)),
            valid=data.get("valid"),
            variance=data.get("variance"),
            count=data.get("count"),
            name=meta.get("name", ""),
            metadata=meta.get("metadata", {}),
        )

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
        }

    def __repr__(self) -> str:
        return (
            f"Terrain(name={self.name!r}, shape={self.shape}, resolution_m={self.resolution_m}, "
            f"origin_m={self.origin_m}, obstacles={int(self.obstacles.sum())}, "
            f"hazards={len(self.hazards)})"
        )

    # ---- ingestion (adp_ti.io; imported lazily) -----------------------------------------
    @classmethod
    def from_points(cls, points, resolution_m: float = 0.5, options=None, **kw) -> "Terrain":
        """Grid an (N, 3) point array in metres; options as an
        :class:`adp_ti.io.IngestOptions` and/or its field names; see
        :func:`adp_ti.io.points.terrain_from_points`."""
        from .io.points import terrain_from_points

        return terrain_from_points(points, resolution_m, options, **kw)

    @classmethod
    def from_dem(cls, path, options=None, **kw) -> "Terrain":
        """Read a DEM raster; see :func:`adp_ti.io.dem.terrain_from_dem`."""
        from .io.dem import terrain_from_dem

        return terrain_from_dem(path, options, **kw)


def hazard_in_sector(h: Hazard, x, y) -> np.ndarray:
    """True where world points lie in the hazard's angular sector."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if h.sector_half_width_rad >= math.pi:
        return np.ones(np.broadcast(x, y).shape, dtype=bool)
    bearing = np.arctan2(y - h.y_m, x - h.x_m)
    diff = np.abs((bearing - h.sector_heading_rad + np.pi) % (2 * np.pi) - np.pi)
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
