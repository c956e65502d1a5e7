"""Units of point clouds and DEMs: unit names, LAS CRS records, the reprojection hint."""

from __future__ import annotations

import math

from ..errors import ConfigError, DegenerateInput

UNIT_ALIASES = {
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
EPSG_UNITS = {9001: ("metre", 1.0), 9002: ("foot", 0.3048), 9003: ("US survey foot", 1200.0 / 3937.0)}
DEGREE_WORDS = ("deg", "degree", "degrees", "radian", "radians", "grad", "arc-second")

REPROJECT_HINT = (
    "reproject it to a projected CRS in metres first, e.g. `pdal translate in.las out.las "
    "reprojection --filters.reprojection.out_srs=EPSG:32610` for a cloud or `gdalwarp -t_srs "
    "EPSG:32610 in.tif out.tif` for a DEM (pick the UTM zone of the data)"
)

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
    if key in UNIT_ALIASES:
        return UNIT_ALIASES[key]
    if key in DEGREE_WORDS:
        raise DegenerateInput(f"units {units!r} are angles, not lengths: {REPROJECT_HINT}")
    raise ConfigError(
        f"unknown units {units!r}; use one of m, ft (international foot), us-ft (US survey foot), "
        "cm, mm, km, or a number of metres per unit"
    )


def las_units(header, report) -> tuple[float, float]:
    """Horizontal and vertical metres-per-unit from the LAS CRS records; refuses degrees.
    Fills ``report`` (the reader's :class:`~adp_ti.io.readers.LoadReport`, which this
    module does not import: readers imports it) with the CRS, its WKT, the units' source
    and notes.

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
        report.crs_wkt = horizontal_wkt(crs)
        if horiz.is_geographic or (horiz.is_geocentric if hasattr(horiz, "is_geocentric") else False):
            raise DegenerateInput(
                f"{report.path} uses the geographic CRS {crs.name!r} (coordinates in degrees); "
                f"{REPROJECT_HINT}")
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
                                  f"{REPROJECT_HINT}")
        report.crs_wkt = _epsg_wkt(geokeys.get(3072))  # ProjectedCSTypeGeoKey, when pyproj knows it
        if geokeys.get(3076) in EPSG_UNITS:
            xy = EPSG_UNITS[geokeys[3076]]
            report.units_source = "GeoTIFF keys"
    if z is None and geokeys.get(4099) in EPSG_UNITS:
        z = EPSG_UNITS[geokeys[4099]]
    if xy is None:
        xy = ("metre", 1.0)
        report.units_source = "assumed"
        report.notes.append("no CRS units on record: metres assumed (pass units= to override)")
    if z is None:
        z = xy
        if xy[1] != 1.0:
            report.notes.append(f"no vertical unit on record: z taken in the horizontal unit ({xy[0]})")
    report.units_xy, report.scale_xy_m = unit_name(xy[0]), xy[1]
    report.units_z, report.scale_z_m = unit_name(z[0]), z[1]
    return xy[1], z[1]


def horizontal_wkt(crs) -> str | None:
    """The WKT of a pyproj CRS's horizontal part (a compound CRS's first member), or None
    for a geographic or geocentric one (a Terrain is metres: its coordinates are not
    in that CRS) or one pyproj cannot write."""
    try:
        horiz = (list(crs.sub_crs_list) or [crs])[0]
        if horiz.is_geographic or getattr(horiz, "is_geocentric", False):
            return None
        return horiz.to_wkt()
    except Exception:  # an unparsable record: no CRS rather than a failed ingest
        return None


def _epsg_wkt(code) -> str | None:
    """WKT of a projected EPSG code from raw GeoTIFF keys (None when unknown)."""
    if not code or code == 32767:  # 32767: user-defined
        return None
    try:
        import pyproj

        return horizontal_wkt(pyproj.CRS.from_epsg(int(code)))
    except Exception:
        return None


def unit_name(name: str) -> str:
    n = (name or "").lower()
    if "us survey" in n or "us_survey" in n:
        return "US survey foot"
    if "foot" in n or "feet" in n:
        return "foot"
    if n in ("metre", "meter", "m"):
        return "metre"
    return name
