"""Terrain ingestion: point clouds and DEMs -> :class:`adp_ti.terrain.Terrain`.

This is the only module that imports open3d, laspy, rasterio and pyproj, and it imports
them inside the functions that need them, so ``import adp_ti`` stays light.

Public API
----------
* :func:`load_points` -- PLY, PCD, XYZ, PTS (open3d) and LAS/LAZ (laspy) to an (N, 3)
  float64 array in metres, with a :class:`LoadReport` of what was read and dropped.
* :func:`terrain_from_points` -- grid points into elevation, variance, count, valid,
  obstacle and uncertainty layers (vectorised NumPy, one sort of 64-bit keys).
* :func:`terrain_from_dem` -- a GeoTIFF (or any raster rasterio reads) to a Terrain.
* :func:`load_terrain_any` -- ``.npz`` terrain, point cloud or DEM, whichever the path is.
* :func:`ingest` -- file to Terrain plus the report (what ``adp-ti ingest`` runs).
* :func:`write_points` -- an (N, 3) array to LAS/LAZ/PLY/PCD/XYZ/PTS (fixtures, benchmarks).

The formulas, thresholds and their rationale are in ``docs/ingestion.md``; the short
version is in the docstrings of :func:`terrain_from_points` and :func:`obstacle_height_m`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .errors import (
    ConfigError,
    DegenerateInput,
    DependencyError,
    InputTooLarge,
    PointCloudReadError,
)
from .terrain import FILLED, MEASURED, UNKNOWN, Terrain
from .vehicle import Vehicle

# ---------------------------------------------------------------------------------------
# constants
# ---------------------------------------------------------------------------------------

#: Point-cloud extensions and the reader that handles them.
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
#: stays in the L2 cache; 1 Mi chunks measured 1.5-2x slower on the 2-core CI VM.
CHUNK_POINTS = 1 << 16

_UNIT_ALIASES = {
    "m": ("metre", 1.0),
    "metre": ("metre", 1.0),
    "metres": ("metre", 1.0),
    "meter": ("metre", 1.0),
    "meters": ("metre", 1.0),
    "ft": ("foot", 0.3048),
    "foot": ("foot", 0.3048),
    "feet": ("foot", 0.3048),
    "international foot": ("foot", 0.3048),
    "international_foot": ("foot", 0.3048),
    "us-ft": ("US survey foot", 1200.0 / 3937.0),
    "us_ft": ("US survey foot", 1200.0 / 3937.0),
    "ftus": ("US survey foot", 1200.0 / 3937.0),
    "us survey foot": ("US survey foot", 1200.0 / 3937.0),
    "us_survey_foot": ("US survey foot", 1200.0 / 3937.0),
    "us-survey-foot": ("US survey foot", 1200.0 / 3937.0),
    "survey foot": ("US survey foot", 1200.0 / 3937.0),
    "cm": ("centimetre", 0.01),
    "mm": ("millimetre", 0.001),
    "km": ("kilometre", 1000.0),
}
#: EPSG unit-of-measure codes used by GeoTIFF keys (ProjLinearUnits 3076, VerticalUnits 4099).
_EPSG_UNITS = {9001: ("metre", 1.0), 9002: ("foot", 0.3048), 9003: ("US survey foot", 1200.0 / 3937.0)}
_DEGREE_WORDS = ("deg", "degree", "degrees", "radian", "radians", "grad", "arc-second")

_REPROJECT_HINT = (
    "reproject it to a projected CRS in metres first, e.g. `pdal translate in.las out.las "
    "reprojection --filters.reprojection.out_srs=EPSG:32610` for a cloud or `gdalwarp -t_srs "
    "EPSG:32610 in.tif out.tif` for a DEM (pick the UTM zone of the data)"
)


# ---------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------


@dataclass
class LoadReport:
    """What :func:`load_points` read, converted and dropped.

    Counts are in points.  ``points_kept`` rows came back; ``points_in_file`` is the
    count the file declares (or holds, for headerless text).  Scales convert file units
    to metres (``x_m = x_file * scale_xy_m``).
    """

    path: str = ""
    format: str = ""
    points_in_file: int = 0
    points_kept: int = 0
    dropped_nonfinite: int = 0
    dropped_noise_class: int = 0
    dropped_by_class: int = 0
    dropped_outliers: int = 0
    removed_by_voxel: int = 0
    units_xy: str = "metre"
    units_z: str = "metre"
    scale_xy_m: float = 1.0
    scale_z_m: float = 1.0
    units_source: str = "assumed"
    crs: str | None = None
    class_counts: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    read_s: float = 0.0

    @property
    def dropped_total(self) -> int:
        return (self.dropped_nonfinite + self.dropped_noise_class + self.dropped_by_class
                + self.dropped_outliers + self.removed_by_voxel)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["class_counts"] = {str(k): int(v) for k, v in self.class_counts.items()}
        d["dropped_total"] = self.dropped_total
        return d

    def summary_lines(self) -> list[str]:
        lines = [f"read      {self.path} ({self.format}, {self.points_in_file:,} points in file, "
                 f"{self.read_s:.2f} s)"]
        crs = f", CRS {self.crs!r}" if self.crs else ""
        lines.append(f"units     x/y {self.units_xy} (x{self.scale_xy_m:g} to m), z {self.units_z} "
                     f"(x{self.scale_z_m:g}); from {self.units_source}{crs}")
        why = [(self.dropped_nonfinite, "non-finite"), (self.dropped_noise_class, "noise class 7/18"),
               (self.dropped_by_class, "class filter"), (self.dropped_outliers, "statistical outliers"),
               (self.removed_by_voxel, "merged by voxel downsampling")]
        lines.append("dropped   " + ", ".join(f"{n:,} {w}" for n, w in why))
        lines.append(f"kept      {self.points_kept:,} points")
        for note in self.notes:
            lines.append(f"note      {note}")
        return lines


# ---------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------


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


def parse_units(units) -> tuple[str, float]:
    """(name, metres per unit) for a unit name ('m', 'ft', 'us-ft', ...) or a factor."""
    if isinstance(units, (int, float)) and not isinstance(units, bool):
        f = float(units)
        if not (math.isfinite(f) and f > 0):
            raise ConfigError(f"a units factor must be a finite number > 0, got {units!r}")
        return (f"x{f:g} m", f)
    if not isinstance(units, str):
        raise ConfigError(f"units must be a name such as 'm', 'ft', 'us-ft' or a factor, got {units!r}")
    key = units.strip().lower()
    if key in _UNIT_ALIASES:
        return _UNIT_ALIASES[key]
    if key in _DEGREE_WORDS:
        raise DegenerateInput(f"units {units!r} are angles, not lengths: {_REPROJECT_HINT}")
    raise ConfigError(
        f"unknown units {units!r}; use one of m, ft (international foot), us-ft (US survey foot), "
        "cm, mm, km, or a number of metres per unit"
    )


def obstacle_height_m(vehicle: Vehicle | None = None) -> float:
    """Height above the local ground at which a point makes its cell an obstacle.

    It is the vehicle's ground clearance c0 (``Vehicle.ground_clearance_m``, 0.30 m by
    default): anything lower passes under the underbody between the wheels and is left to
    the suspension model as terrain roughness; anything taller cannot be straddled.
    """
    return float((vehicle or Vehicle()).ground_clearance_m)


def _check_file(path) -> tuple[Path, str]:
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


def _check_point_budget(n: int, budget: int, what: str):
    need = int(n) * (24 + GRID_BYTES_PER_POINT)
    if need > budget:
        raise InputTooLarge(
            f"{what} declares {n:,} points, about {need / 1024**2:,.0f} MiB to load and grid, over "
            f"the memory budget of {budget / 1024**2:,.0f} MiB; crop or thin the cloud first, or "
            "raise the budget (memory_budget_bytes= / ADP_TI_MEMORY_BUDGET_MB)"
        )


# ---------------------------------------------------------------------------------------
# header checks for open3d formats (before open3d allocates anything)
# ---------------------------------------------------------------------------------------

_PLY_SIZES = {"char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2,
              "ushort": 2, "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply(p: Path) -> int:
    """Parse a PLY header; check the declared vertex count against the file size.
    Returns the declared vertex count."""
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(min(size, 1 << 16))
    if not head.startswith(b"ply"):
        raise PointCloudReadError(f"{p} is not a PLY file (no 'ply' magic at the start)")
    end = head.find(b"end_header")
    if end < 0:
        raise PointCloudReadError(f"{p}: PLY header has no 'end_header' (truncated or corrupted)")
    nl = head.find(b"\n", end)
    if nl < 0:
        raise PointCloudReadError(f"{p}: PLY header is truncated after 'end_header'")
    header_len = nl + 1
    fmt = None
    elements: list[list] = []  # [name, count, row_bytes or None (list property)]
    for raw in head[:end].decode("ascii", "replace").splitlines():
        tok = raw.split()
        if not tok:
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) >= 3:
            try:
                elements.append([tok[1], int(tok[2]), 0, 0])
            except ValueError:
                raise PointCloudReadError(f"{p}: bad PLY element line {raw!r}") from None
        elif tok[0] == "property" and elements:
            if len(tok) >= 2 and tok[1] == "list":
                elements[-1][2] = None
            elif len(tok) >= 3 and elements[-1][2] is not None:
                if tok[1] not in _PLY_SIZES:
                    raise PointCloudReadError(f"{p}: unknown PLY property type {tok[1]!r}")
                elements[-1][2] += _PLY_SIZES[tok[1]]
            elements[-1][3] += 1
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise PointCloudReadError(f"{p}: PLY header has no valid 'format' line")
    vert = [e for e in elements if e[0] == "vertex"]
    if not vert:
        raise PointCloudReadError(f"{p}: PLY file has no 'vertex' element")
    n = vert[0][1]
    if n < 0:
        raise PointCloudReadError(f"{p}: PLY declares a negative vertex count")
    data = size - header_len
    if fmt == "ascii":
        # every row holds at least one character and one separator per property
        need = n * 2 * max(1, vert[0][3])
    else:
        need = 0
        for name, count, row, _ in elements:
            if row is None:  # list properties: variable size; count what precedes them
                break
            need += count * row
    if need > data:
        raise PointCloudReadError(
            f"{p}: PLY header declares {n:,} vertices ({need:,} bytes of data) but the file holds "
            f"only {data:,} bytes after the header: the file is truncated or corrupted"
        )
    return n


def _check_pcd(p: Path) -> int:
    """Parse a PCD header; check POINTS x row size against the file size."""
    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(min(size, 1 << 16))
    fields: dict[str, list[str]] = {}
    pos = 0
    header_len = None
    while pos < len(head):
        nl = head.find(b"\n", pos)
        if nl < 0:
            break
        line = head[pos:nl].decode("ascii", "replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        fields[tok[0].upper()] = tok[1:]
        if tok[0].upper() == "DATA":
            header_len = pos
            break
    if header_len is None or "DATA" not in fields:
        raise PointCloudReadError(f"{p}: no PCD header with a DATA line (truncated, corrupted or not PCD)")
    try:
        sizes = [int(s) for s in fields.get("SIZE", [])]
        counts = [int(c) for c in fields.get("COUNT", ["1"] * len(sizes))]
        if "POINTS" in fields:
            n = int(fields["POINTS"][0])
        else:
            n = int(fields["WIDTH"][0]) * int(fields.get("HEIGHT", ["1"])[0])
    except (ValueError, IndexError, KeyError):
        raise PointCloudReadError(f"{p}: malformed PCD header (SIZE/COUNT/POINTS)") from None
    if n < 0 or not sizes or len(sizes) != len(counts):
        raise PointCloudReadError(f"{p}: malformed PCD header (SIZE/COUNT/POINTS)")
    row = sum(s * c for s, c in zip(sizes, counts))
    mode = (fields["DATA"] or ["?"])[0].lower()
    data = size - header_len
    if mode == "binary":
        need = n * row
    elif mode == "binary_compressed":
        if data < 8:
            raise PointCloudReadError(f"{p}: compressed PCD without its size fields (truncated)")
        with open(p, "rb") as fh:
            fh.seek(header_len)
            comp, uncomp = struct.unpack("<II", fh.read(8))
        if uncomp != n * row:
            raise PointCloudReadError(f"{p}: compressed PCD declares {uncomp:,} bytes but "
                                      f"{n:,} points x {row} bytes = {n * row:,} (corrupted)")
        need = 8 + comp
    elif mode == "ascii":
        need = n * 2 * max(1, sum(counts))
    else:
        raise PointCloudReadError(f"{p}: unknown PCD DATA mode {mode!r}")
    if need > data:
        raise PointCloudReadError(
            f"{p}: PCD header declares {n:,} points ({need:,} bytes of data) but the file holds "
            f"only {data:,} bytes after the header: the file is truncated or corrupted"
        )
    return n


def _text_point_bound(p: Path, fmt: str) -> int:
    """Upper bound on the points of an XYZ/PTS text file (each row >= 6 bytes: 'x y z\\n').
    For PTS, check the leading count line against the size."""
    size = p.stat().st_size
    if fmt == "pts":
        with open(p, "rb") as fh:
            first = fh.readline(256).strip()
        if re.fullmatch(rb"\d+", first):
            n = int(first)
            if n * 6 > size:
                raise PointCloudReadError(
                    f"{p}: PTS declares {n:,} points but the file has only {size:,} bytes "
                    "(truncated or corrupted)")
            return n
    return size // 6 + 1


# ---------------------------------------------------------------------------------------
# readers
# ---------------------------------------------------------------------------------------


def _import_open3d():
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


def _import_laspy():
    try:
        import laspy
    except ImportError as exc:
        raise DependencyError(f"laspy is needed to read LAS/LAZ ({exc}); "
                              "`pip install 'laspy[lazrs]'`") from None
    return laspy


def _read_open3d(p: Path, fmt: str, budget: int, report: LoadReport) -> np.ndarray:
    if fmt == "ply":
        declared = _check_ply(p)
    elif fmt == "pcd":
        declared = _check_pcd(p)
    else:
        declared = None
    bound = declared if declared is not None else _text_point_bound(p, fmt)
    _check_point_budget(bound, budget, str(p))
    o3d = _import_open3d()
    try:
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            pcd = o3d.io.read_point_cloud(str(p), format=fmt, remove_nan_points=False,
                                          remove_infinite_points=False, print_progress=False)
    except Exception as exc:  # open3d raises RuntimeError on some malformed files
        raise PointCloudReadError(f"open3d cannot read {p}: {exc}") from None
    pts = np.asarray(pcd.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] == 0:
        # open3d reports unreadable files by returning an empty cloud (and a log line)
        raise PointCloudReadError(
            f"open3d read no points from {p}: the file is empty, truncated, corrupted or not a "
            f"valid {fmt.upper()} file")
    pts = np.array(pts, dtype=np.float64, order="C", copy=True)
    if declared is not None and pts.shape[0] < declared:
        raise PointCloudReadError(
            f"{p}: the header declares {declared:,} points but only {pts.shape[0]:,} could be "
            "read: the file is truncated or corrupted")
    report.points_in_file = int(declared if declared is not None else pts.shape[0])
    return pts


def _las_units(header, report: LoadReport) -> tuple[float, float]:
    """Horizontal and vertical metres-per-unit from the LAS CRS records; refuses degrees.

    Order: the CRS that laspy parses (WKT VLR or GeoTIFF keys, via pyproj); then the raw
    GeoTIFF keys (GTModelType 1024, ProjLinearUnits 3076, VerticalUnits 4099); else
    metres assumed.  Without a vertical unit on record, z is taken in the horizontal unit
    (how LAS producers in state-plane feet write heights)."""
    geokeys = {}
    for v in header.vlrs:
        if type(v).__name__ == "GeoKeyDirectoryVlr":
            geokeys = {int(k.id): int(k.value_offset) for k in v.geo_keys if k.tiff_tag_location == 0}
    xy = z = None
    crs = None
    try:
        crs = header.parse_crs()
    except Exception as exc:  # pyproj missing or an unparsable record
        report.notes.append(f"CRS record not parsed ({type(exc).__name__}); using the raw GeoTIFF keys")
        crs = None
    if crs is not None:
        report.crs = crs.name
        parts = list(crs.sub_crs_list) or [crs]
        horiz = parts[0]
        if horiz.is_geographic or (horiz.is_geocentric if hasattr(horiz, "is_geocentric") else False):
            raise DegenerateInput(
                f"{report.path} uses the geographic CRS {crs.name!r} (coordinates in degrees); "
                f"{_REPROJECT_HINT}")
        ax = [a for a in horiz.axis_info if a.direction.lower() in ("east", "north")] or horiz.axis_info
        if ax and ax[0].unit_conversion_factor:
            xy = (ax[0].unit_name, float(ax[0].unit_conversion_factor))
        if len(parts) > 1 and parts[1].axis_info:
            a = parts[1].axis_info[0]
            z = (a.unit_name, float(a.unit_conversion_factor))
        report.units_source = "CRS record"
    if crs is None and geokeys:
        if geokeys.get(1024) == 2:
            raise DegenerateInput(f"{report.path} declares a geographic CRS (coordinates in degrees); "
                                  f"{_REPROJECT_HINT}")
        if geokeys.get(3076) in _EPSG_UNITS:
            xy = _EPSG_UNITS[geokeys[3076]]
            report.units_source = "GeoTIFF keys"
    if z is None and geokeys.get(4099) in _EPSG_UNITS:
        z = _EPSG_UNITS[geokeys[4099]]
    if xy is None:
        xy = ("metre", 1.0)
        report.units_source = "assumed"
        report.notes.append("no CRS units on record: metres assumed (pass units= to override)")
    if z is None:
        z = xy
        if xy[1] != 1.0:
            report.notes.append(f"no vertical unit on record: z taken in the horizontal unit ({xy[0]})")
    report.units_xy, report.scale_xy_m = _unit_name(xy[0]), xy[1]
    report.units_z, report.scale_z_m = _unit_name(z[0]), z[1]
    return xy[1], z[1]


def _unit_name(name: str) -> str:
    n = (name or "").lower()
    if "us survey" in n or "us_survey" in n:
        return "US survey foot"
    if "foot" in n or "feet" in n:
        return "foot"
    if n in ("metre", "meter", "m"):
        return "metre"
    return name


def _read_las(p: Path, fmt: str, *, units, z_units, classes, drop_noise, chunk_points,
              budget, report: LoadReport) -> np.ndarray:
    laspy = _import_laspy()
    size = p.stat().st_size
    try:
        reader = laspy.open(str(p))
    except Exception as exc:
        raise PointCloudReadError(f"cannot read {p} as {fmt.upper()}: {exc}") from None
    with reader:
        h = reader.header
        n = int(h.point_count)
        report.points_in_file = n
        report.format = f"{fmt} {h.version}, point format {h.point_format.id}"
        if n <= 0:
            raise DegenerateInput(f"{p} declares no points")
        if not h.are_points_compressed:
            need = int(h.offset_to_point_data) + n * int(h.point_format.size)
            if need > size:
                raise PointCloudReadError(
                    f"{p}: the LAS header declares {n:,} points of {h.point_format.size} bytes "
                    f"({need:,} bytes with the header) but the file has {size:,} bytes: "
                    "truncated or corrupted")
        _check_point_budget(n, budget, str(p))
        if units is not None:
            name, f_xy = parse_units(units)
            report.units_xy, report.scale_xy_m, report.units_source = name, f_xy, "override (units=)"
            name_z, f_z = parse_units(z_units) if z_units is not None else (name, f_xy)
            report.units_z, report.scale_z_m = name_z, f_z
            try:
                c = h.parse_crs()
                report.crs = c.name if c is not None else None
            except Exception:
                pass
        else:
            f_xy, f_z = _las_units(h, report)
            if z_units is not None:
                report.units_z, f_z = parse_units(z_units)
                report.scale_z_m = f_z
        sx, sy, sz = (float(v) for v in h.scales)
        ox, oy, oz = (float(v) for v in h.offsets)
        keep_set = None if classes is None else np.unique(np.asarray(list(classes), dtype=np.int64))
        out = np.empty((n, 3), dtype=np.float64)
        pos = 0
        seen = 0
        class_hist = np.zeros(256, dtype=np.int64)
        try:
            for chunk in reader.chunk_iterator(int(chunk_points)):
                m = len(chunk)
                if seen + m > n:
                    raise PointCloudReadError(f"{p} holds more points than its header declares")
                seen += m
                cls = np.asarray(chunk.classification, dtype=np.int64)
                class_hist += np.bincount(cls, minlength=256)[:256]
                mask = None
                if drop_noise:
                    noise = np.isin(cls, NOISE_CLASSES)
                    k = int(noise.sum())
                    if k:
                        report.dropped_noise_class += k
                        mask = ~noise
                if keep_set is not None:
                    sel = np.isin(cls, keep_set)
                    if mask is not None:
                        report.dropped_by_class += int((mask & ~sel).sum())
                        mask &= sel
                    else:
                        report.dropped_by_class += int((~sel).sum())
                        mask = sel
                X, Y, Z = chunk.X, chunk.Y, chunk.Z
                if mask is not None and not mask.all():
                    X, Y, Z = X[mask], Y[mask], Z[mask]
                k = len(X)
                dst = out[pos:pos + k]
                np.multiply(X, sx * f_xy, out=dst[:, 0])
                dst[:, 0] += ox * f_xy
                np.multiply(Y, sy * f_xy, out=dst[:, 1])
                dst[:, 1] += oy * f_xy
                np.multiply(Z, sz * f_z, out=dst[:, 2])
                dst[:, 2] += oz * f_z
                pos += k
        except (PointCloudReadError, DegenerateInput):
            raise
        except Exception as exc:
            name = type(exc).__name__
            if "Laz" in name or "lazrs" in str(exc).lower() or "laszip" in str(exc).lower():
                if "backend" in str(exc).lower():
                    raise DependencyError(f"no LAZ backend to decompress {p}: "
                                          "`pip install 'laspy[lazrs]'`") from None
            raise PointCloudReadError(f"cannot read the points of {p} ({name}: {exc}): "
                                      "truncated or corrupted") from None
        if seen < n:
            raise PointCloudReadError(f"{p}: the header declares {n:,} points but only {seen:,} "
                                      "could be read: truncated or corrupted")
    report.class_counts = {int(c): int(v) for c, v in enumerate(class_hist) if v}
    if pos < n:
        out.resize((pos, 3), refcheck=False)
    return out


def load_points(
    path,
    *,
    units=None,
    z_units=None,
    ground_only: bool = False,
    classes: Iterable[int] | None = None,
    drop_noise: bool = True,
    remove_outliers: bool = False,
    outlier_neighbors: int = 20,
    outlier_std_ratio: float = 2.0,
    voxel_m: float | None = None,
    chunk_points: int = LAS_CHUNK_POINTS,
    memory_budget: float | None = None,
    min_points: int = MIN_POINTS,
    return_report: bool = False,
):
    """Read a point cloud into an (N, 3) float64 array of x, y, z in metres.

    Formats by extension: ``.ply .pcd .xyz .pts`` through open3d, ``.las .laz`` through
    laspy (read in chunks of ``chunk_points``; LAZ needs the lazrs backend).

    Args:
        units: file units for x, y and z ('m', 'ft', 'us-ft', ... or metres per unit);
            overrides what the file says.  Without it, LAS units come from the CRS records
            (feet become metres, a geographic CRS is refused); other formats are metres.
        z_units: vertical units if they differ from the horizontal ones.
        ground_only: keep LAS class 2 (ground) only; same as ``classes=(2,)``.
        classes: keep only these LAS classification codes.
        drop_noise: drop LAS classes 7 (low noise) and 18 (high noise).
        remove_outliers: open3d statistical outlier removal (``outlier_neighbors`` nearest
            neighbours, points farther than mean + ``outlier_std_ratio`` std dropped).
        voxel_m: open3d voxel downsampling to one point (the centroid) per voxel.
        memory_budget: bytes; declared counts are checked against it before allocating.
        min_points: fewest finite points accepted.
        return_report: also return the :class:`LoadReport`.

    Returns:
        points, or ``(points, report)`` with ``return_report=True``.  Rows with a NaN or
        infinite coordinate are dropped and counted in ``report.dropped_nonfinite``.

    Raises:
        PointCloudReadError: missing, directory, unknown extension, empty, truncated or
            corrupted file.
        DegenerateInput: all points non-finite, fewer than ``min_points``, degree CRS.
        InputTooLarge: the declared point count exceeds the memory budget.
        DependencyError: the reader library is missing.
    """
    t0 = time.perf_counter()
    p, ext = _check_file(path)
    if ext not in POINT_EXTS:
        raise PointCloudReadError(f"{p} is not a point cloud ({ext}); point clouds are "
                                  f"{', '.join(sorted(POINT_EXTS))}")
    fmt = POINT_EXTS[ext]
    budget = memory_budget_bytes(memory_budget)
    report = LoadReport(path=p.name, format=fmt)
    if ground_only:
        classes = (GROUND_CLASS,) if classes is None else tuple(set(classes) & {GROUND_CLASS})
    if fmt in LAS_EXTS.values():
        pts = _read_las(p, fmt, units=units, z_units=z_units, classes=classes,
                        drop_noise=drop_noise, chunk_points=chunk_points, budget=budget,
                        report=report)
        if ground_only and pts.shape[0] == 0:
            raise DegenerateInput(f"{p} has no ground-class (2) points; drop ground_only")
    else:
        if classes is not None:
            raise ConfigError(f"classification filters need LAS/LAZ; {p.name} is {fmt.upper()}")
        pts = _read_open3d(p, fmt, budget, report)
        if units is not None or z_units is not None:
            name, f = parse_units(units) if units is not None else ("metre", 1.0)
            name_z, fz = parse_units(z_units) if z_units is not None else (name, f)
            report.units_xy, report.scale_xy_m = name, f
            report.units_z, report.scale_z_m = name_z, fz
            report.units_source = "override (units=)"
            if f != 1.0:
                pts[:, :2] *= f
            if fz != 1.0:
                pts[:, 2] *= fz
        else:
            report.notes.append(f"{fmt.upper()} carries no CRS: metres assumed (pass units= to override)")
    pts, report.dropped_nonfinite = _drop_nonfinite(pts)
    if pts.shape[0] == 0:
        raise DegenerateInput(f"all {report.points_in_file:,} points of {p.name} are NaN, infinite "
                              "or filtered out: nothing to build a terrain from")
    if remove_outliers or voxel_m is not None:
        pts = _open3d_filters(pts, remove_outliers, outlier_neighbors, outlier_std_ratio, voxel_m, report)
    if pts.shape[0] < min_points:
        raise DegenerateInput(f"{p.name} gives {pts.shape[0]} usable points; at least {min_points} "
                              "are needed")
    report.points_kept = int(pts.shape[0])
    report.read_s = time.perf_counter() - t0
    return (pts, report) if return_report else pts


def _drop_nonfinite(pts: np.ndarray) -> tuple[np.ndarray, int]:
    """Drop rows with a non-finite coordinate, chunk by chunk (no (N, 3) temporaries)."""
    n = pts.shape[0]
    if n == 0 or (np.isfinite(pts.min()) and np.isfinite(pts.max())):  # NaN propagates
        return pts, 0
    bad_total = 0
    masks = []
    for s in range(0, n, CHUNK_POINTS):
        blk = pts[s:s + CHUNK_POINTS]
        ok = np.isfinite(blk).all(axis=1)
        nb = blk.shape[0] - int(np.count_nonzero(ok))
        bad_total += nb
        masks.append(ok if nb else None)
    if bad_total == 0:
        return pts, 0
    keep = np.concatenate([m if m is not None else np.ones(min(CHUNK_POINTS, n - i * CHUNK_POINTS), bool)
                           for i, m in enumerate(masks)])
    return np.ascontiguousarray(pts[keep]), bad_total


def _open3d_filters(pts, remove_outliers, nb, ratio, voxel_m, report) -> np.ndarray:
    o3d = _import_open3d()
    if remove_outliers:
        if not (isinstance(nb, int) and nb >= 2):
            raise ConfigError(f"outlier_neighbors must be an integer >= 2, got {nb!r}")
        if not (math.isfinite(ratio) and ratio > 0):
            raise ConfigError(f"outlier_std_ratio must be > 0, got {ratio!r}")
    if voxel_m is not None and not (math.isfinite(float(voxel_m)) and float(voxel_m) > 0):
        raise ConfigError(f"voxel_m must be > 0, got {voxel_m!r}")
    # open3d works in float64 but its KD-tree and voxel grid lose precision on UTM-sized
    # coordinates; filter around the cloud's minimum corner and shift back.
    ref = pts.min(axis=0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts - ref))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        if remove_outliers:
            n0 = len(pcd.points)
            pcd, _ = pcd.remove_statistical_outlier(nb_neighbors=nb, std_ratio=float(ratio))
            report.dropped_outliers = n0 - len(pcd.points)
        if voxel_m is not None:
            n0 = len(pcd.points)
            pcd = pcd.voxel_down_sample(float(voxel_m))
            report.removed_by_voxel = n0 - len(pcd.points)
    out = np.asarray(pcd.points, dtype=np.float64) + ref
    return np.ascontiguousarray(out)


def write_points(path, points, *, scale_m: float = 0.001, epsg: int | None = None,
                 wkt: str | None = None, classification=None,
                 chunk_points: int = LAS_CHUNK_POINTS) -> Path:
    """Write an (N, 3) array as LAS/LAZ (laspy; point format 0, ``scale_m`` quantum, CRS
    from ``epsg`` or ``wkt`` if given, optional per-point ``classification``) or as PLY,
    PCD, XYZ, PTS (open3d), by extension.  Coordinates are written as given (file units).
    Written to ``<stem>.part<ext>`` and renamed, so a failed write leaves nothing behind."""
    p = Path(path)
    ext = p.suffix.lower()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points must be (N, 3), got shape {pts.shape}")
    # open3d picks the writer by extension, so the temporary name keeps it
    tmp = p.with_name(p.stem + ".part" + p.suffix)
    try:
        if ext in LAS_EXTS:
            laspy = _import_laspy()
            fin = np.isfinite(pts).all(axis=1)
            if not fin.all():
                raise ConfigError("LAS cannot store NaN or infinite coordinates")
            header = laspy.LasHeader(point_format=0, version="1.2")
            header.scales = np.array([scale_m] * 3)
            lo = np.floor(pts.min(axis=0)) if pts.shape[0] else np.zeros(3)
            header.offsets = lo
            if epsg is not None or wkt is not None:
                try:
                    import pyproj
                except ImportError as exc:
                    raise DependencyError(f"pyproj is needed to write a CRS ({exc})") from None
                header.add_crs(pyproj.CRS.from_epsg(epsg) if epsg is not None else pyproj.CRS.from_wkt(wkt))
            cls = None if classification is None else np.broadcast_to(
                np.asarray(classification, dtype=np.uint8), (pts.shape[0],))
            with laspy.open(str(tmp), mode="w", header=header, do_compress=(ext == ".laz")) as w:
                for s in range(0, pts.shape[0], chunk_points):
                    blk = pts[s:s + chunk_points]
                    rec = laspy.ScaleAwarePointRecord.zeros(blk.shape[0], header=header)
                    rec.X = np.rint((blk[:, 0] - lo[0]) / scale_m).astype(np.int32)
                    rec.Y = np.rint((blk[:, 1] - lo[1]) / scale_m).astype(np.int32)
                    rec.Z = np.rint((blk[:, 2] - lo[2]) / scale_m).astype(np.int32)
                    if cls is not None:
                        rec.classification = cls[s:s + chunk_points]
                    w.write_points(rec)
        elif ext in OPEN3D_EXTS:
            o3d = _import_open3d()
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
                ok = o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=ext in (".xyz", ".pts"))
            if not ok:
                raise PointCloudReadError(f"open3d could not write {p}")
        else:
            raise ConfigError(f"cannot write points as {ext!r}; use .las, .laz, .ply, .pcd, .xyz or .pts")
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return p


# ---------------------------------------------------------------------------------------
# gridding: one sort of (cell, quantised z) keys
# ---------------------------------------------------------------------------------------


@dataclass
class _Binned:
    """Points sorted by (cell, z), encoded as int64 keys ``cell << zbits | zq``.

    ``z = z0 + zq * q``; ``q`` is the range of z over ``2**zbits - 2`` (at most 2**52, so
    quantisation error is below 1e-9 of the range for grids under 2**30 cells).
    """

    key: np.ndarray          # (n,) int64, sorted
    zbits: int
    z0: float
    q: float
    starts: np.ndarray       # (M,) int64 first key index of each occupied cell
    counts: np.ndarray       # (M,) int64
    cells: np.ndarray        # (M,) int64 flat cell index (row-major, H x W)

    @property
    def mask(self) -> int:
        return (1 << self.zbits) - 1

    def zq_at(self, idx) -> np.ndarray:
        return self.key[idx] & self.mask

    def z_at(self, idx) -> np.ndarray:
        return self.z0 + self.zq_at(idx).astype(np.float64) * self.q

    def percentile(self, pct: float) -> np.ndarray:
        """NumPy's 'linear' percentile of each cell's z."""
        pos = self.starts + (pct / 100.0) * (self.counts - 1)
        lo = np.floor(pos).astype(np.int64)
        frac = pos - lo
        hi = np.minimum(lo + 1, self.starts + self.counts - 1)
        zl, zh = self.z_at(lo), self.z_at(hi)
        return zl + (zh - zl) * frac

    def mean_var(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-cell mean and sample variance (ddof=1; 0 for single-point cells), from sums
        of (z - the cell's minimum) in float64, chunk by chunk with reused buffers."""
        M = self.starts.shape[0]
        n = self.key.shape[0]
        s1 = np.empty(M)
        s2 = np.empty(M)
        first = np.searchsorted(self.starts, np.arange(0, n, CHUNK_POINTS), side="right") - 1
        bounds = np.append(np.unique(first), M)
        zq_min = self.zq_at(self.starts)
        ibuf = np.empty(0, dtype=np.int64)
        fbuf = np.empty(0, dtype=np.float64)
        mask = self.mask
        for r0, r1 in zip(bounds[:-1], bounds[1:]):
            a = int(self.starts[r0])
            b = int(self.starts[r1]) if r1 < M else n
            m = b - a
            if ibuf.shape[0] < m:
                ibuf = np.empty(m, dtype=np.int64)
                fbuf = np.empty(m, dtype=np.float64)
            d, dz = ibuf[:m], fbuf[:m]
            np.bitwise_and(self.key[a:b], mask, out=d)
            d -= np.repeat(zq_min[r0:r1], self.counts[r0:r1])
            dz[:] = d
            loc = self.starts[r0:r1] - a
            s1[r0:r1] = np.add.reduceat(dz, loc)
            np.multiply(dz, dz, out=dz)
            s2[r0:r1] = np.add.reduceat(dz, loc)
        # in place, few temporaries: s1 -> mean offset, s2 -> variance (both in q units)
        cnt = self.counts.astype(np.float64)
        np.divide(s1, cnt, out=s1)
        tmp = s1 * s1
        tmp *= cnt
        s2 -= tmp
        del tmp
        cnt -= 1.0
        np.maximum(cnt, 1.0, out=cnt)  # single-point cells: s2 is exactly 0 already
        s2 /= cnt
        s2 *= self.q**2
        np.maximum(s2, 0.0, out=s2)
        mean = zq_min.astype(np.float64)
        mean += s1
        mean *= self.q
        mean += self.z0
        return mean, s2

    def count_above(self, runs: np.ndarray, z_thr: np.ndarray) -> np.ndarray:
        """Number of points with z > z_thr in each of the given runs (cells)."""
        runs = np.asarray(runs, dtype=np.int64)
        t = np.floor((np.asarray(z_thr, dtype=np.float64) - self.z0) / self.q)
        out = self.counts[runs].copy()
        ok = t >= 0
        tq = np.minimum(t[ok], float(self.mask)).astype(np.int64)
        probe = (self.cells[runs[ok]] << self.zbits) | tq
        idx = np.searchsorted(self.key, probe, side="right")
        out[ok] = self.starts[runs[ok]] + self.counts[runs[ok]] - idx
        return out


def _grid_frame(pts, res, bounds, budget) -> tuple[float, float, int, int, dict]:
    """Grid origin and shape, and the finite/in-bounds counts.  Origin is snapped to a
    multiple of the resolution so that shifting the points by whole cells shifts only
    the origin."""
    n = pts.shape[0]
    nonfinite = 0
    if bounds is None:
        # fast path: column reductions over the (strided) columns, no temporaries; a NaN
        # or inf shows up in min/max, and only then is the finite mask built
        lo = np.array([pts[:, c].min() for c in range(3)]) if n else np.full(3, np.nan)
        hi = np.array([pts[:, c].max() for c in range(3)]) if n else np.full(3, np.nan)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            lo = np.full(3, np.inf)
            hi = np.full(3, -np.inf)
            for s in range(0, n, CHUNK_POINTS):
                blk = pts[s:s + CHUNK_POINTS]
                ok = np.isfinite(blk).all(axis=1)
                k = int(np.count_nonzero(ok))
                nonfinite += blk.shape[0] - k
                if k == 0:
                    continue
                if k < blk.shape[0]:
                    blk = blk[ok]
                lo = np.minimum(lo, blk.min(axis=0))
                hi = np.maximum(hi, blk.max(axis=0))
        if not np.all(np.isfinite(lo)):
            raise DegenerateInput(f"all {n:,} points are NaN or infinite")
        inv = 1.0 / res
        ox = math.floor(lo[0] / res) * res
        oy = math.floor(lo[1] / res) * res
        if math.floor((lo[0] - ox) * inv) < 0:  # rounding put the snapped origin above lo
            ox -= res
        if math.floor((lo[1] - oy) * inv) < 0:
            oy -= res
        # the same arithmetic as _bin_points, so the extreme points land inside
        W = int(math.floor((hi[0] - ox) * inv)) + 1
        H = int(math.floor((hi[1] - oy) * inv)) + 1
    else:
        try:
            x0, y0, x1, y1 = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise ConfigError(f"bounds must be (x_min, y_min, x_max, y_max), got {bounds!r}") from None
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
            raise ConfigError(f"bounds must be finite with x_max > x_min and y_max > y_min, got {bounds!r}")
        ox, oy = x0, y0
        W = int(math.ceil((x1 - x0) / res - 1e-9))
        H = int(math.ceil((y1 - y0) / res - 1e-9))
        lo = hi = None
    cells = float(H) * float(W)
    need = cells * GRID_BYTES_PER_CELL + n * GRID_BYTES_PER_POINT
    if need > budget:
        raise InputTooLarge(
            f"a {res:g} m grid over these points is {H:,} x {W:,} = {cells:,.0f} cells, about "
            f"{need / 1024**2:,.0f} MiB with the sort keys, over the memory budget of "
            f"{budget / 1024**2:,.0f} MiB; use a coarser resolution, crop the cloud, or raise the "
            "budget")
    if H < 2 or W < 2:
        if H * W <= 1:
            raise DegenerateInput(f"all points fall in one {res:g} m cell: use a finer resolution")
        raise DegenerateInput(
            f"the points span only {H} x {W} cells of {res:g} m; a terrain needs at least 2 x 2: "
            "use a finer resolution")
    return ox, oy, H, W, {"nonfinite": nonfinite, "z_lo": None if lo is None else float(lo[2]),
                          "z_hi": None if hi is None else float(hi[2])}


def _bin_points(pts, ox, oy, res, H, W, z_lo=None, z_hi=None) -> tuple[_Binned, dict]:
    """Sort keys for all finite in-bounds points (chunked, no (N, 3) temporaries)."""
    n = pts.shape[0]
    if z_lo is None or z_hi is None:
        z_lo, z_hi = np.inf, -np.inf
        for s in range(0, n, CHUNK_POINTS):
            z = pts[s:s + CHUNK_POINTS, 2]
            z = z[np.isfinite(z)]
            if z.size:
                z_lo, z_hi = min(z_lo, float(z.min())), max(z_hi, float(z.max()))
        if not math.isfinite(z_lo):
            raise DegenerateInput(f"all {n:,} points are NaN or infinite")
    cellbits = max(1, int(math.ceil(math.log2(max(2, H * W)))))
    zbits = min(52, 62 - cellbits)
    zr = z_hi - z_lo
    q = zr / float((1 << zbits) - 2) if zr > 0 else 1.0
    inv_q = 1.0 / q
    inv_res = 1.0 / res
    key = np.empty(n, dtype=np.int64)
    C = min(CHUNK_POINTS, max(n, 1))
    fx, fy, fz = np.empty(C), np.empty(C), np.empty(C)
    ok = np.empty(C, dtype=bool)
    tmp = np.empty(C, dtype=bool)
    ik = np.empty(C, dtype=np.int64)
    iz = np.empty(C, dtype=np.int64)
    pos = 0
    dropped_nonfinite = dropped_outside = 0
    zmask = (1 << zbits) - 1
    with np.errstate(invalid="ignore"):
        for s in range(0, n, C):
            blk = pts[s:s + C]
            m = blk.shape[0]
            x, y, z = fx[:m], fy[:m], fz[:m]
            np.subtract(blk[:, 0], ox, out=x)
            np.multiply(x, inv_res, out=x)
            np.floor(x, out=x)
            np.subtract(blk[:, 1], oy, out=y)
            np.multiply(y, inv_res, out=y)
            np.floor(y, out=y)
            np.subtract(blk[:, 2], z_lo, out=z)
            np.multiply(z, inv_q, out=z)
            np.rint(z, out=z)
            # valid: z finite (hence in 0..zmask), 0 <= col < W, 0 <= row < H; NaN fails all
            o, t = ok[:m], tmp[:m]
            np.greater_equal(z, 0.0, out=o)
            np.less_equal(z, float(zmask), out=t)
            o &= t
            np.greater_equal(x, 0.0, out=t)
            o &= t
            np.less(x, float(W), out=t)
            o &= t
            np.greater_equal(y, 0.0, out=t)
            o &= t
            np.less(y, float(H), out=t)
            o &= t
            good = int(np.count_nonzero(o))
            if good < m:
                fin = int(np.count_nonzero(np.isfinite(blk).all(axis=1)))
                dropped_nonfinite += m - fin
                dropped_outside += fin - good
            np.multiply(y, float(W), out=y)
            y += x  # flat cell index, exact in float64 below 2**53
            kk, zz = ik[:m], iz[:m]
            if good == m:
                kk[:] = y
                zz[:] = z
                np.left_shift(kk, zbits, out=kk)
                np.bitwise_or(kk, zz, out=key[pos:pos + m])
            else:
                sel_y, sel_z = y[o], z[o]
                kk = sel_y.astype(np.int64)
                np.left_shift(kk, zbits, out=kk)
                kk |= sel_z.astype(np.int64)
                key[pos:pos + good] = kk
            pos += good
    if pos < n:
        key.resize(pos, refcheck=False)  # in place: no second N-sized buffer
    if pos == 0:
        raise DegenerateInput("no finite point lies inside the grid bounds")
    key.sort()
    breaks = []
    for s in range(0, pos - 1, CHUNK_POINTS):
        c = key[s:min(pos, s + CHUNK_POINTS + 1)] >> zbits
        b = np.flatnonzero(c[1:] != c[:-1])
        if b.size:
            breaks.append(b + (s + 1))
    starts = np.concatenate([np.zeros(1, np.int64), *breaks]) if breaks else np.zeros(1, np.int64)
    counts = np.diff(np.append(starts, pos))
    cells = key[starts] >> zbits
    binned = _Binned(key=key, zbits=zbits, z0=float(z_lo), q=float(q), starts=starts,
                     counts=counts, cells=cells)
    return binned, {"nonfinite": dropped_nonfinite, "outside": dropped_outside, "in_grid": pos}


def _parse_statistic(statistic) -> tuple[str, float | None]:
    if isinstance(statistic, (int, float)) and not isinstance(statistic, bool):
        pct = float(statistic)
    elif isinstance(statistic, str):
        s = statistic.strip().lower()
        if s in ("min", "max", "mean"):
            return s, None
        if s == "median":
            return "median", 50.0
        m = re.fullmatch(r"p(?:ercentile)?[_ ]?(\d+(?:\.\d*)?)", s)
        if not m:
            raise ConfigError(f"unknown statistic {statistic!r}; use min, max, mean, median, "
                              "pNN (a percentile such as p10) or a number 0..100")
        pct = float(m.group(1))
    else:
        raise ConfigError(f"statistic must be a name or a percentile, got {statistic!r}")
    if not (0.0 <= pct <= 100.0):
        raise ConfigError(f"percentile must be in 0..100, got {pct:g}")
    return f"p{pct:g}", pct


def _check_resolution(resolution_m) -> float:
    try:
        res = float(resolution_m)
    except (TypeError, ValueError):
        raise ConfigError(f"resolution_m must be a number of metres, got {resolution_m!r}") from None
    if not (math.isfinite(res) and res > 0):
        raise ConfigError(f"resolution_m must be finite and > 0, got {resolution_m!r}")
    return res


# ---------------------------------------------------------------------------------------
# raster layers: hole filling, ground, obstacles, uncertainty
# ---------------------------------------------------------------------------------------


def _fill_levels(E: np.ndarray, measured: np.ndarray, max_half: int):
    """Hole filling by progressive normalised box filtering.

    An empty cell takes the mean of the measured cells in the smallest square window of
    half-width h = 1, 2, 4, ... cells (``max_half`` always among them) that holds any.
    Cells still empty after ``max_half`` get their nearest measured cell's value (a
    working value for the ground filter and gradients only; they stay UNKNOWN).

    Returns (values filled everywhere, level), level = the half-width that filled each
    cell: 0 for measured cells, ``max_half + 1`` for nearest-neighbour values."""
    from scipy import ndimage

    out = np.where(measured, E, np.nan)
    level = np.where(measured, 0, -1).astype(np.int32)
    todo = ~measured
    if not todo.any():
        return out, level
    if max_half >= 1:
        ref = float(np.mean(E[measured]))
        num0 = np.where(measured, E - ref, 0.0)
        den0 = measured.astype(np.float64)
        halves = sorted({*(2**k for k in range(0, max(1, max_half).bit_length()) if 2**k < max_half),
                         max_half})
        for h in halves:
            size = 2 * h + 1
            den = ndimage.uniform_filter(den0, size=size, mode="constant")
            hit = todo & (den > 0.5 / size**2)
            if hit.any():
                num = ndimage.uniform_filter(num0, size=size, mode="constant")
                out[hit] = num[hit] / den[hit] + ref
                level[hit] = h
                todo &= ~hit
            if not todo.any():
                return out, level
    _, (ii, jj) = ndimage.distance_transform_edt(np.where(level >= 0, False, True),
                                                 return_indices=True)
    rest = level < 0
    out[rest] = out[ii[rest], jj[rest]]
    level[rest] = max_half + 1
    return out, level


#: The ground filter runs on cells of at least this size (min-pooled from finer grids):
#: it looks for objects metres across, and a 4x smaller raster makes it 4x cheaper.
PMF_CELL_M = 1.0


def _pmf_nonground(A: np.ndarray, res: float, dh0: float, slope: float, dh_max: float,
                   max_object_m: float, cell_m: float = PMF_CELL_M) -> tuple[np.ndarray, np.ndarray]:
    """Progressive morphological filter on a raster (Zhang et al. 2003, IEEE TGRS 41(4)).

    Openings with square windows of w_k = 2 * 2**k + 1 cells (3, 5, 9, 17, ...) up to the
    largest object; at step k a cell is non-ground if the opening lowered it by more than
    dh_k = min(dh_max, dh0 + slope * (w_k - w_{k-1}) * c) (dh_0 = dh0 for the first), c
    the filter's cell size.  Grids finer than ``cell_m`` are min-pooled by an integer
    factor first (the minimum keeps the ground) and the results repeated back.
    Returns (nonground mask, ground surface = the last opening), both (H, W)."""
    from scipy import ndimage

    H, W = A.shape
    f = max(1, int(math.floor(cell_m / res + 1e-9)))
    if f > 1:
        Hc, Wc = -(-H // f), -(-W // f)
        pad = np.pad(A.astype(np.float32), ((0, Hc * f - H), (0, Wc * f - W)), mode="edge")
        work = pad.reshape(Hc, f, Wc, f).min(axis=(1, 3))
    else:
        work = A.astype(np.float32)
    c = res * f
    w_max = max(3, 2 * int(max_object_m / c / 2) + 1)
    windows = []
    k = 0
    while True:
        w = 2 * 2**k + 1
        if w >= w_max:
            windows.append(w_max)
            break
        windows.append(w)
        k += 1
    prev = work
    nonground = np.zeros(work.shape, dtype=bool)
    w_prev = None
    for w in windows:
        opened = ndimage.grey_opening(prev, size=(w, w), mode="nearest")
        dh = dh0 if w_prev is None else min(dh_max, dh0 + slope * (w - w_prev) * c)
        nonground |= (prev - opened) > dh
        prev = opened
        w_prev = w

    def up(a):
        return np.repeat(np.repeat(a, f, axis=0), f, axis=1)[:H, :W] if f > 1 else a

    return up(nonground), up(prev)


def _neighbour_step(E: np.ndarray, known: np.ndarray, res: float, thr: float, slope):
    """Cells standing above a 4-neighbour by more than thr + slope*res, or above a diagonal
    neighbour by more than thr + slope*res*sqrt(2) (walls between cells); ``slope`` is a
    scalar or an (H, W) array."""
    H, W = E.shape
    P = np.full((H + 2, W + 2), np.inf, dtype=np.float32)
    P[1:-1, 1:-1] = np.where(known, E, np.inf)
    m4 = np.minimum(P[0:H, 1:W + 1], P[2:H + 2, 1:W + 1])
    np.minimum(m4, P[1:H + 1, 0:W], out=m4)
    np.minimum(m4, P[1:H + 1, 2:W + 2], out=m4)
    md = np.minimum(P[0:H, 0:W], P[0:H, 2:W + 2])
    np.minimum(md, P[2:H + 2, 0:W], out=md)
    np.minimum(md, P[2:H + 2, 2:W + 2], out=md)
    Ec = P[1:-1, 1:-1]
    with np.errstate(invalid="ignore"):
        np.subtract(Ec, m4, out=m4)
        np.subtract(Ec, md, out=md)
        step = m4 > thr + slope * res
        step |= md > thr + slope * (res * math.sqrt(2.0))
    return step & known


def _robust_gradient(E: np.ndarray, res: float) -> np.ndarray:
    """|grad E| (float32) from the smaller one-sided difference on each axis: a plane's
    slope, but not inflated next to a step (cells beside a wall keep their own slope)."""
    E = np.asarray(E, dtype=np.float32)
    H, W = E.shape
    g2 = np.zeros((H, W), dtype=np.float32)
    for axis, n in ((1, W), (0, H)):
        d = np.abs(np.diff(E, axis=axis))
        g = np.empty((H, W), dtype=np.float32)
        if axis == 1:
            np.minimum(d[:, 1:], d[:, :-1], out=g[:, 1:-1])
            g[:, 0], g[:, -1] = d[:, 0], d[:, -1]
        else:
            np.minimum(d[1:], d[:-1], out=g[1:-1])
            g[0], g[-1] = d[0], d[-1]
        g *= g
        g2 += g
    np.sqrt(g2, out=g2)
    g2 /= np.float32(res)
    return g2


def _obstacles(E_all, known, res, thr, climb, pmf=None, within=None):
    """Combine the three obstacle tests (see :func:`terrain_from_points`).

    ``climb`` is tan(max pitch), the slope allowance of the step test.  ``pmf`` is
    (nonground, ground surface) from :func:`_pmf_nonground`: cells standing more than ``thr`` above the filter's ground
    are obstacles if their connected non-ground region touches a step or within-cell
    obstacle (openings also cut smooth hill tops, which have no such edge)."""
    from scipy import ndimage

    step = _neighbour_step(E_all, known, res, thr, climb)
    seed = step if within is None else (step | within)
    obst = seed.copy()
    if pmf is not None:
        nonground, ground = pmf
        with np.errstate(invalid="ignore"):
            above = (E_all - ground) > thr
        nonground = nonground & known
        if nonground.any() and seed.any():
            lab, nlab = ndimage.label(nonground, structure=np.ones((3, 3), bool))
            hit = np.bincount(lab[seed], minlength=nlab + 1) > 0
            hit[0] = False
            obst |= hit[lab] & above
    return obst & known


def _uncertainty(valid, count, var, fill_level, max_fill_half, sigma_ref, n_ref):
    """U in [0, 1] (see :func:`terrain_from_points`), float32."""
    meas = valid == MEASURED
    if count is not None:
        n = count.astype(np.float32)
        v = var.astype(np.float32)
        keep_sigma = np.float32(sigma_ref**2) / (v + np.float32(sigma_ref**2))
        keep_n = n / (n + np.float32(n_ref)) if n_ref > 0 else np.ones_like(n)
        U_meas = 1.0 - keep_sigma * keep_n
    else:
        U_meas = np.zeros(valid.shape, dtype=np.float32)
    frac = np.clip(fill_level.astype(np.float32) / np.float32(max(max_fill_half, 1)), 0.0, 1.0)
    U = np.where(meas, U_meas, np.where(valid == FILLED, 0.5 + 0.5 * frac, 1.0))
    return np.clip(U, 0.0, 1.0).astype(np.float32)


def _build_layers(E, count, var, res, *, fill_holes, max_fill_m, vehicle, obstacle_m,
                  ground_slope, dh_max_m, max_object_m, sigma_ref_m, density_ref,
                  within_fn=None):
    """From per-cell elevation (NaN where empty) to the full set of layers."""
    measured = np.isfinite(E)
    if not measured.any():
        raise DegenerateInput("no cell holds a finite elevation")
    max_half = 0
    if max_fill_m is None:
        max_fill_m = max(2.0, 3.0 * res)
    if fill_holes:
        if not (math.isfinite(max_fill_m) and max_fill_m >= 0):
            raise ConfigError(f"max_fill_m must be >= 0, got {max_fill_m!r}")
        max_half = int(math.floor(max_fill_m / res + 1e-9))
    # working copy filled everywhere (ground filter, gradients); terrain copy within limit
    E_all, level_all = _fill_levels(E, measured, max_half)
    valid = np.full(E.shape, UNKNOWN, dtype=np.uint8)
    valid[measured] = MEASURED
    filled = (level_all > 0) & (level_all <= max_half)
    valid[filled] = FILLED
    known = valid != UNKNOWN
    elevation = np.where(known, E_all, np.nan).astype(np.float32)

    v = vehicle or Vehicle()
    thr = obstacle_height_m(v) if obstacle_m is None else float(obstacle_m)
    climb = math.tan(v.max_pitch_rad)
    pmf = None
    if max_object_m and max_object_m > 0:
        pmf = _pmf_nonground(E_all, res, thr, ground_slope, dh_max_m, max_object_m)
    within = None
    if within_fn is not None:
        from scipy import ndimage

        # within-cell slope allowance: the smallest robust slope in the 3 x 3
        # neighbourhood (a cell half on an object borrows the flat ground beside it), at
        # most the pitch limit, over a whole cell diagonal
        slope = ndimage.minimum_filter(_robust_gradient(E_all, res), size=3, mode="nearest")
        np.minimum(slope, np.float32(climb), out=slope)
        within = within_fn(E_all, thr + slope * (res * math.sqrt(2.0)))
    obst = _obstacles(E_all, known, res, thr, climb, pmf, within)
    U = _uncertainty(valid, count, var, level_all, max(max_half, 1), sigma_ref_m, density_ref)
    info = {
        "obstacle_height_m": thr,
        "climb_slope": climb,
        "max_fill_m": float(max_fill_m) if fill_holes else 0.0,
        "fill_holes": bool(fill_holes),
        "ground_slope": float(ground_slope),
        "dh_max_m": float(dh_max_m),
        "max_object_m": float(max_object_m or 0.0),
        "sigma_ref_m": float(sigma_ref_m),
        "density_ref_points": float(density_ref),
    }
    return elevation, valid, obst, U, info


def terrain_from_points(
    points,
    resolution_m: float = 0.5,
    *,
    statistic="p10",
    bounds: Sequence[float] | None = None,
    fill_holes: bool = True,
    max_fill_m: float | None = None,
    vehicle: Vehicle | None = None,
    obstacle_m: float | None = None,
    obstacle_min_points: int = 1,
    ground_slope: float = 0.3,
    dh_max_m: float = 2.5,
    max_object_m: float = 40.0,
    sigma_ref_m: float | None = None,
    density_ref: float = 0.5,
    min_points: int = MIN_POINTS,
    memory_budget: float | None = None,
    name: str = "",
    report: LoadReport | None = None,
) -> Terrain:
    """Grid an (N, 3) point array (metres) into a :class:`Terrain`.

    Cells: origin snapped to a multiple of ``resolution_m`` below the smallest x, y (or
    ``bounds = (x_min, y_min, x_max, y_max)``, points outside dropped and counted); rows
    along +y (row 0 south), columns along +x.

    Layers:

    * ``count``: finite points per cell.  ``variance``: sample variance of their z
      (ddof 1, 0 for one point).
    * ``elevation``: per-cell ``statistic``: 'min', 'max', 'mean', 'median', 'pNN' (a
      percentile, NumPy's linear rule) or a number.  The default 'p10' follows ground
      under vegetation (the lowest returns) but is less sensitive than 'min' to single
      low outliers (multipath, below-ground noise).
    * ``valid``: MEASURED where count > 0; FILLED where an empty cell lies within
      ``max_fill_m`` (default max(2 m, 3 cells), Chebyshev distance) of measured cells and
      ``fill_holes`` is on -- its height is the mean of the measured cells in the smallest
      square window holding any; UNKNOWN (NaN elevation) elsewhere.
    * ``obstacles``, with h = ``obstacle_m`` (default the vehicle's ground clearance,
      :func:`obstacle_height_m`), the union of (1) *within-cell*: at least
      ``obstacle_min_points`` points stand more than h + s * res * sqrt 2 above the
      cell's elevation, s the smallest robust local slope in the 3 x 3 neighbourhood
      (capped at tan(max_pitch)); (2) *step*: the cell's elevation exceeds a
      4-neighbour's by more than h + tan(max_pitch) * res (a diagonal's: ... * res *
      sqrt 2), i.e. by more than the clearance beyond the steepest slope the vehicle may
      climb; (3) *objects*: connected regions that a progressive morphological filter
      (Zhang et al. 2003; ``ground_slope``, ``dh_max_m``, windows up to
      ``max_object_m``) finds standing off the ground, kept where they touch a cell of
      (1) or (2) and stand more than h above the filter's ground -- whole buildings and
      tree crowns become obstacles, smooth mounds do not.
    * ``uncertainty`` U in [0, 1], the raster of the cost f_u (U per metre; weight 1 makes
      U = 1 cost one extra metre per metre): measured cells
      ``1 - (1 - s2/(s2 + sigma_ref^2)) (1 - n_ref/(n_ref + n))`` with s2 the variance, n
      the count, ``sigma_ref`` = clearance / 3 (a 3-sigma spread equal to the clearance
      gives 0.5), ``n_ref`` = ``density_ref``; filled cells 0.5 rising to 1 at the fill
      limit; unknown cells 1.

    Raises ConfigError (bad parameters), DegenerateInput (too few points, one cell, no
    point in bounds), InputTooLarge (grid over the memory budget, checked first).
    """
    t0 = time.perf_counter()
    res = _check_resolution(resolution_m)
    kind, pct = _parse_statistic(statistic)
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConfigError(f"points must be an (N, 3) array of x, y, z, got shape {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number) or np.issubdtype(pts.dtype, np.complexfloating):
        raise ConfigError(f"points must be real numbers, got dtype {pts.dtype}")
    if pts.dtype != np.float64:
        pts = pts.astype(np.float64)
    if not (isinstance(obstacle_min_points, (int, np.integer)) and obstacle_min_points >= 1):
        raise ConfigError(f"obstacle_min_points must be an integer >= 1, got {obstacle_min_points!r}")
    for label, val in (("ground_slope", ground_slope), ("dh_max_m", dh_max_m),
                       ("max_object_m", max_object_m), ("density_ref", density_ref)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
            raise ConfigError(f"{label} must be a finite number >= 0, got {val!r}")
    if obstacle_m is not None and not (math.isfinite(float(obstacle_m)) and float(obstacle_m) >= 0):
        raise ConfigError(f"obstacle_m must be >= 0, got {obstacle_m!r}")
    budget = memory_budget_bytes(memory_budget)
    n_in = int(pts.shape[0])
    if n_in < min_points:
        raise DegenerateInput(f"{n_in} points given; at least {min_points} are needed")
    t_grid0 = time.perf_counter()
    ox, oy, H, W, frame = _grid_frame(pts, res, bounds, budget)
    binned, stats = _bin_points(pts, ox, oy, res, H, W, frame["z_lo"], frame["z_hi"])
    finite_in = stats["in_grid"]
    if finite_in < min_points:
        raise DegenerateInput(f"only {finite_in} finite points lie in the grid; at least "
                              f"{min_points} are needed")
    if binned.cells.shape[0] == 1 and bounds is None:
        raise DegenerateInput(f"all points fall in one {res:g} m cell: use a finer resolution")
    mean, var_c = binned.mean_var()
    if kind == "min":
        zc = binned.z_at(binned.starts)
    elif kind == "max":
        zc = binned.z_at(binned.starts + binned.counts - 1)
    elif kind == "mean":
        zc = mean
    else:
        zc = binned.percentile(pct)
    ncell = H * W
    E = np.full(ncell, np.nan)
    E[binned.cells] = zc
    E = E.reshape(H, W)
    count = np.zeros(ncell, dtype=np.int32)
    count[binned.cells] = binned.counts
    count = count.reshape(H, W)
    var = np.zeros(ncell, dtype=np.float32)
    var[binned.cells] = var_c
    var = var.reshape(H, W)
    zmax = np.full(ncell, -np.inf)
    zmax[binned.cells] = binned.z_at(binned.starts + binned.counts - 1)
    zmax = zmax.reshape(H, W)
    t_grid = time.perf_counter() - t_grid0
    if obstacle_min_points == 1:
        binned = None  # the sort keys are not needed any more: free them before the rasters

    v = vehicle or Vehicle()
    sig = (obstacle_height_m(v) / 3.0) if sigma_ref_m is None else float(sigma_ref_m)
    if not (math.isfinite(sig) and sig > 0):
        raise ConfigError(f"sigma_ref_m must be > 0, got {sigma_ref_m!r}")

    def within_fn(E_all, h_cell):
        # cells whose highest point stands more than h above the cell's elevation
        thr_z = E_all + h_cell
        with np.errstate(invalid="ignore"):
            hit = zmax > thr_z
        if obstacle_min_points > 1 and hit.any():
            runs = np.flatnonzero(hit.ravel()[binned.cells])
            n_above = binned.count_above(runs, thr_z.ravel()[binned.cells[runs]])
            hit = np.zeros(ncell, dtype=bool)
            hit[binned.cells[runs[n_above >= obstacle_min_points]]] = True
            hit = hit.reshape(H, W)
        return hit

    elevation, valid, obst, U, info = _build_layers(
        E, count, var, res, fill_holes=fill_holes, max_fill_m=max_fill_m, vehicle=v,
        obstacle_m=obstacle_m, ground_slope=ground_slope, dh_max_m=dh_max_m,
        max_object_m=max_object_m, sigma_ref_m=sig, density_ref=density_ref, within_fn=within_fn)
    del binned
    t_total = time.perf_counter() - t0
    meta = {
        "source": "points",
        "statistic": kind,
        "points_given": n_in,
        "points_gridded": int(finite_in),
        "dropped_nonfinite": int(stats["nonfinite"]),
        "dropped_outside": int(stats["outside"]),
        "obstacle_min_points": int(obstacle_min_points),
        "grid_s": round(t_grid, 6),
        "total_s": round(t_total, 6),
        **info,
    }
    if report is not None:
        meta["load"] = report.as_dict()
    return Terrain(elevation=elevation, resolution_m=res, origin_m=(ox, oy), obstacles=obst,
                   uncertainty=U, valid=valid, variance=var, count=count, name=name,
                   metadata={"ingest": meta})


# ---------------------------------------------------------------------------------------
# DEMs
# ---------------------------------------------------------------------------------------


def terrain_from_dem(
    path,
    *,
    band: int = 1,
    resolution_m: float | None = None,
    units=None,
    z_units=None,
    fill_holes: bool = True,
    max_fill_m: float | None = None,
    vehicle: Vehicle | None = None,
    obstacle_m: float | None = None,
    ground_slope: float = 0.3,
    dh_max_m: float = 2.5,
    max_object_m: float = 40.0,
    memory_budget: float | None = None,
    name: str = "",
) -> Terrain:
    """Read a DEM raster (GeoTIFF or any format rasterio reads) into a :class:`Terrain`.

    Nodata (and masked) pixels become UNKNOWN, or FILLED within ``max_fill_m`` when
    ``fill_holes``.  GeoTIFF row 0 is north; Terrain row 0 is south, so rows are flipped
    for north-up rasters.  Units: from the CRS (feet become metres; a geographic CRS is
    refused), ``units=`` / ``z_units=`` override; z is taken in the horizontal unit when
    the file records none.  Non-square pixels, or ``resolution_m`` set, resample
    bilinearly.  Obstacles come from the step and object tests of
    :func:`terrain_from_points` (no points, so no within-cell test); uncertainty is 0 on
    measured cells, 0.5..1 on filled ones.
    """
    t0 = time.perf_counter()
    p, ext = _check_file(path)
    if ext not in DEM_EXTS:
        raise PointCloudReadError(f"{p} is not a DEM raster ({ext}); DEMs are "
                                  f"{', '.join(sorted(DEM_EXTS))}")
    budget = memory_budget_bytes(memory_budget)
    try:
        import rasterio
        from rasterio.enums import Resampling
    except ImportError as exc:
        raise DependencyError(f"rasterio is needed to read DEMs ({exc}); `pip install rasterio`") from None
    try:
        ds = rasterio.open(str(p))
    except Exception as exc:
        raise PointCloudReadError(f"cannot read {p} as a raster: {exc}") from None
    notes = []
    with ds:
        if not (1 <= band <= ds.count):
            raise ConfigError(f"{p.name} has {ds.count} band(s); band {band} does not exist")
        T = ds.transform
        if abs(T.b) > 1e-12 or abs(T.d) > 1e-12:
            raise DegenerateInput(f"{p.name} is rotated or sheared (transform {tuple(T)[:6]}); "
                                  "warp it north-up first (`gdalwarp`)")
        crs = ds.crs
        crs_name = None
        if units is not None:
            uxy, fxy = parse_units(units)
            src = "override (units=)"
        elif crs is not None:
            crs_name = crs.to_string()
            if crs.is_geographic:
                raise DegenerateInput(f"{p.name} uses the geographic CRS {crs_name} (degrees); "
                                      f"{_REPROJECT_HINT}")
            uname, f = crs.linear_units_factor
            uxy, fxy, src = _unit_name(uname), float(f), "CRS"
        else:
            uxy, fxy, src = "metre", 1.0, "assumed"
            notes.append("no CRS: metres assumed (pass units= to override)")
        if z_units is not None:
            uz, fz = parse_units(z_units)
        else:
            uz, fz = uxy, fxy
            if fxy != 1.0:
                notes.append(f"no vertical unit on record: z taken in the horizontal unit ({uxy})")
        px, py = abs(T.a) * fxy, abs(T.e) * fxy
        if resolution_m is not None:
            res = _check_resolution(resolution_m)
        else:
            res = min(px, py)
        Wn = int(round(ds.width * px / res))
        Hn = int(round(ds.height * py / res))
        cells = float(Hn) * float(Wn)
        need = cells * GRID_BYTES_PER_CELL
        if need > budget:
            raise InputTooLarge(
                f"{p.name} at {res:g} m is {Hn:,} x {Wn:,} cells (about {need / 1024**2:,.0f} MiB), "
                f"over the memory budget of {budget / 1024**2:,.0f} MiB; use a coarser resolution")
        if Hn < 2 or Wn < 2:
            raise DegenerateInput(f"{p.name} at {res:g} m is only {Hn} x {Wn} cells; a terrain needs 2 x 2")
        resample = (Hn, Wn) != (ds.height, ds.width) or abs(px - py) > 1e-9 * max(px, py)
        try:
            if resample:
                arr = ds.read(band, out_shape=(Hn, Wn), resampling=Resampling.bilinear, masked=True)
                notes.append(f"resampled {ds.height} x {ds.width} -> {Hn} x {Wn} (bilinear)")
            else:
                arr = ds.read(band, masked=True)
        except Exception as exc:
            raise PointCloudReadError(f"cannot read the pixels of {p.name} ({type(exc).__name__}: "
                                      f"{exc}): truncated or corrupted") from None
        x_left = min(T.c, T.c + T.a * ds.width) * fxy
        y_bottom = min(T.f, T.f + T.e * ds.height) * fxy
        north_up = T.e < 0
    data = np.ma.getdata(arr).astype(np.float64)
    mask = np.ma.getmaskarray(arr) | ~np.isfinite(data)
    if mask.all():
        raise DegenerateInput(f"{p.name}: every pixel is nodata")
    E = np.where(mask, np.nan, data * fz)
    if north_up:
        E = E[::-1]
    elevation, valid, obst, U, info = _build_layers(
        np.ascontiguousarray(E), None, None, res, fill_holes=fill_holes, max_fill_m=max_fill_m,
        vehicle=vehicle, obstacle_m=obstacle_m, ground_slope=ground_slope, dh_max_m=dh_max_m,
        max_object_m=max_object_m, sigma_ref_m=1.0, density_ref=0.0)
    meta = {"source": "dem", "file": p.name, "band": band, "crs": crs_name, "units_xy": uxy,
            "units_z": uz, "scale_xy_m": fxy, "scale_z_m": fz, "units_source": src,
            "nodata_cells": int(mask.sum()), "notes": notes,
            "total_s": round(time.perf_counter() - t0, 6), **info}
    return Terrain(elevation=elevation, resolution_m=res, origin_m=(x_left, y_bottom),
                   obstacles=obst, uncertainty=U, valid=valid, name=name or p.stem,
                   metadata={"ingest": meta})


# ---------------------------------------------------------------------------------------
# one entry point for files
# ---------------------------------------------------------------------------------------

_LOAD_KEYS = {"units", "z_units", "ground_only", "classes", "drop_noise", "remove_outliers",
              "outlier_neighbors", "outlier_std_ratio", "voxel_m", "chunk_points"}


def ingest(path, resolution_m: float | None = 0.5, **kw) -> tuple[Terrain, LoadReport | None]:
    """A point cloud or DEM file to ``(Terrain, LoadReport or None)``.

    Keyword arguments go to :func:`load_points` (``units``, ``ground_only``, ``voxel_m``
    ...) and :func:`terrain_from_points` / :func:`terrain_from_dem` (the rest).  For a
    DEM, ``resolution_m=None`` keeps the raster's own pixel size."""
    p, ext = _check_file(path)
    if ext in DEM_EXTS:
        dem_kw = {k: v for k, v in kw.items() if k in ("band", "units", "z_units", "fill_holes",
                                                       "max_fill_m", "vehicle", "obstacle_m",
                                                       "ground_slope", "dh_max_m", "max_object_m",
                                                       "memory_budget", "name")}
        return terrain_from_dem(p, resolution_m=resolution_m, **dem_kw), None
    if ext not in POINT_EXTS:
        raise PointCloudReadError(f"{p} is neither a point cloud nor a DEM")
    if resolution_m is None:
        raise ConfigError("a point cloud needs a grid resolution (resolution_m)")
    load_kw = {k: v for k, v in kw.items() if k in _LOAD_KEYS}
    grid_kw = {k: v for k, v in kw.items() if k not in _LOAD_KEYS}
    pts, report = load_points(p, return_report=True, memory_budget=kw.get("memory_budget"),
                              **load_kw)
    grid_kw.setdefault("name", p.stem)
    terrain = terrain_from_points(pts, resolution_m, report=report, **grid_kw)
    return terrain, report


def load_terrain_any(path_or_spec, resolution_m: float = 0.5, **kw) -> Terrain:
    """A Terrain from whatever ``path_or_spec`` is: a :class:`Terrain` (returned as is), a
    ``.npz`` written by :meth:`Terrain.save`, a point cloud (gridded at ``resolution_m``)
    or a DEM (at its own pixel size unless ``dem_resolution_m`` is given).  Other keyword
    arguments as for :func:`ingest`."""
    if isinstance(path_or_spec, Terrain):
        return path_or_spec
    p, ext = _check_file(path_or_spec)
    if ext == ".npz":
        return Terrain.load(p)
    if ext in DEM_EXTS:
        return ingest(p, kw.pop("dem_resolution_m", None), **kw)[0]
    kw.pop("dem_resolution_m", None)
    return ingest(p, resolution_m, **kw)[0]


def summary_lines(terrain: Terrain, report: LoadReport | None = None) -> list[str]:
    """The lines ``adp-ti ingest`` prints: points read and dropped, grid, cell shares,
    elevation range."""
    lines = list(report.summary_lines()) if report is not None else []
    meta = terrain.metadata.get("ingest", {})
    if meta.get("source") == "dem":
        lines.append(f"read      {meta.get('file')} (DEM band {meta.get('band')}, "
                     f"{meta.get('nodata_cells', 0):,} nodata cells)")
        lines.append(f"units     x/y {meta.get('units_xy')}, z {meta.get('units_z')}; "
                     f"from {meta.get('units_source')}" + (f", CRS {meta['crs']}" if meta.get("crs") else ""))
        for note in meta.get("notes", []):
            lines.append(f"note      {note}")
    elif meta:
        extra = []
        if meta.get("dropped_nonfinite"):
            extra.append(f"{meta['dropped_nonfinite']:,} non-finite")
        if meta.get("dropped_outside"):
            extra.append(f"{meta['dropped_outside']:,} outside the bounds")
        if extra:
            lines.append("dropped   " + ", ".join(extra) + " (while gridding)")
        lines.append(f"gridded   {meta.get('points_gridded', 0):,} points, statistic "
                     f"{meta.get('statistic')}, {meta.get('total_s', 0.0):.2f} s")
    H, W = terrain.shape
    x0, x1, y0, y1 = terrain.extent_m
    lines.append(f"grid      {H:,} rows x {W:,} cols at {terrain.resolution_m:g} m "
                 f"({x1 - x0:,.1f} m x {y1 - y0:,.1f} m, origin {x0:.2f}, {y0:.2f})")
    n = H * W
    v = terrain.valid if terrain.valid is not None else np.full(terrain.shape, MEASURED, np.uint8)
    meas, fill = int((v == MEASURED).sum()), int((v == FILLED).sum())
    unk = n - meas - fill
    obst = int(terrain.obstacles.sum())
    lines.append(f"cells     valid {100 * (meas + fill) / n:.1f}% (measured {100 * meas / n:.1f}%, "
                 f"filled {100 * fill / n:.1f}%), unknown {100 * unk / n:.1f}%, "
                 f"obstacle {100 * obst / n:.1f}%")
    e = terrain.elevation[np.isfinite(terrain.elevation)]
    lines.append(f"elevation {float(e.min()):.2f} .. {float(e.max()):.2f} m")
    u = terrain.uncertainty[v != UNKNOWN]
    if u.size:
        lines.append(f"uncert.   mean {float(u.mean()):.3f}, max {float(u.max()):.3f} (valid cells)")
    if meta.get("obstacle_height_m") is not None:
        lines.append(f"obstacles above {meta['obstacle_height_m']:.2f} m (vehicle ground clearance)")
    return lines
