"""Shared pieces of ingestion: file types, memory budget, source checks, lazy imports."""

from __future__ import annotations

import math
import os
from pathlib import Path

from ..errors import ConfigError, DependencyError, InputTooLarge, PointCloudReadError
from ..model.vehicle import Vehicle
from ..registry import Registry

#: Source kind -> the TileSource class that opens it ("store": the tile store, "copc": a
#: COPC file), registered by their modules (imported by :mod:`adp_ti.io`), which
#: :func:`adp_ti.io.dem_source.open_source` opens by kind: the DEM reader imports neither.
SOURCE_KINDS: Registry = Registry("source kind")


class IngestWarning(UserWarning):
    """Ingestion worked but the result is probably not what was meant (for example a
    resolution far finer than the point spacing).  The message names the fix."""


#: Point-cloud extensions by reader family: PLY, PCD, XYZ, PTS (headers and ASCII rows parsed
#: here, binary PLY / PCD through open3d) and LAS / LAZ (laspy).
OPEN3D_EXTS = {".ply": "ply", ".pcd": "pcd", ".xyz": "xyz", ".pts": "pts"}
LAS_EXTS = {".las": "las", ".laz": "laz"}
DEM_EXTS = {".tif": "tif", ".tiff": "tif", ".asc": "asc", ".vrt": "vrt", ".img": "img"}
POINT_EXTS = {**OPEN3D_EXTS, **LAS_EXTS}

#: Default memory budget for one ingestion (points plus grid working set).  Overridable
#: per call and by the environment variable ``ADP_TI_MEMORY_BUDGET_MB``.
DEFAULT_MEMORY_BUDGET_BYTES = 4 * 1024**3

#: Bytes per grid cell the gridding and layer computation may hold at once (output layers
#: ~18 B, float64/float32 working rasters of the fill and ground passes ~70 B).
GRID_BYTES_PER_CELL = 96

#: Bytes per input point while gridding: the (N, 3) float64 points themselves are the
#: caller's; the sort key is 8 B per point and the per-chunk buffers are bounded.
GRID_BYTES_PER_POINT = 8

#: Fewest finite points that can make a terrain (a plane needs three).
MIN_POINTS = 3

#: ASPRS LAS classification codes (LAS 1.4 R15, table 17): 2 ground, 7 low point (noise),
#: 18 high noise.  Noise classes are dropped by default.
GROUND_CLASS = 2
NOISE_CLASSES = (7, 18)

#: Points read per chunk from LAS/LAZ.
LAS_CHUNK_POINTS = 1 << 20
#: Points processed per chunk while gridding: 64 Ki float64 (512 KiB) per working array
#: stays in the L2 cache, where much larger chunks spill out of it.
CHUNK_POINTS = 1 << 16


def memory_budget_bytes(value: float | None = None) -> int:
    """The memory budget in bytes: ``value`` if given, else ``$ADP_TI_MEMORY_BUDGET_MB``,
    else :data:`DEFAULT_MEMORY_BUDGET_BYTES`."""
    if value is not None:
        v = float(value)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"memory budget must be > 0 bytes, got {value!r}")
        return int(v)
    env = os.environ.get("ADP_TI_MEMORY_BUDGET_MB")
    if env:
        try:
            mb = float(env)
        except ValueError:
            raise ConfigError(f"ADP_TI_MEMORY_BUDGET_MB must be a number, got {env!r}") from None
        if not (math.isfinite(mb) and mb > 0):
            raise ConfigError(f"ADP_TI_MEMORY_BUDGET_MB must be > 0, got {env!r}")
        return int(mb * 1024**2)
    return DEFAULT_MEMORY_BUDGET_BYTES


def obstacle_height_m(vehicle: Vehicle | None = None) -> float:
    """Height above the local ground at which a point makes its cell an obstacle.

    It is the vehicle's ground clearance c0 (``Vehicle.ground_clearance_m``, 0.30 m by
    default): anything lower passes under the underbody between the wheels and is left to
    the suspension model as terrain roughness; anything taller cannot be straddled.
    """
    return float((vehicle or Vehicle()).ground_clearance_m)


def check_source(path) -> tuple[Path, str]:
    """Existence, type, size and extension checks shared by every reader."""
    try:
        p = Path(path)
    except TypeError:
        raise ConfigError(f"expected a file path, got {path!r}") from None
    if not p.exists():
        raise PointCloudReadError(f"file not found: {p}")
    if p.is_dir():
        raise PointCloudReadError(f"{p} is a directory, not a point-cloud or DEM file")
    if not p.is_file():
        raise PointCloudReadError(f"{p} is not a regular file")
    ext = p.suffix.lower()
    if ext not in POINT_EXTS and ext not in DEM_EXTS and ext != ".npz":
        known = ", ".join(sorted({*POINT_EXTS, *DEM_EXTS, ".npz"}))
        raise PointCloudReadError(f"unknown file type {ext or '(no extension)'!r} for {p}; "
                                  f"expected one of {known}")
    if p.stat().st_size == 0:
        raise PointCloudReadError(f"{p} is empty (0 bytes)")
    return p, ext


def check_point_budget(n: int, budget: int, what: str):
    need = int(n) * (24 + GRID_BYTES_PER_POINT)
    if need > budget:
        raise InputTooLarge(
            f"{what} declares {n:,} points, about {need / 1024**2:,.0f} MiB to load and grid, over "
            f"the memory budget of {budget / 1024**2:,.0f} MiB; crop or thin the cloud first, or "
            "raise the budget (memory_budget_bytes= / ADP_TI_MEMORY_BUDGET_MB)"
        )
def import_open3d():
    try:
        import open3d as o3d
    except ImportError as exc:
        msg = str(exc)
        if "libusb" in msg:
            raise DependencyError(
                "open3d fails to import: the system library libusb-1.0 is missing; install it "
                "(`apt-get install -y libusb-1.0-0`)") from None
        raise DependencyError(f"open3d is needed for this ({msg}); `pip install open3d`") from None
    return o3d


def import_laspy():
    try:
        import laspy
    except ImportError as exc:
        raise DependencyError(f"laspy is needed to read LAS/LAZ ({exc}); "
                              "`pip install 'laspy[lazrs]'`") from None
    return laspy
