"""Planned paths out to a GIS, query points in from one.

Writers (:func:`write_path_layer`): one line feature per query, in the file type its
extension names:

* ``.gpkg``: a GeoPackage line layer ``paths`` in the terrain's source CRS
  (``Terrain.crs_wkt``), coordinates in that CRS's own units (``metres / unit_m``: a
  path on the Autzen tile comes out in international feet and overlays the cloud),
  written through pyogrio.  A terrain without a CRS gives a layer without one (the
  coordinates still in the source's units) and a :class:`GeoWarning` saying so.
* ``.geojson``: RFC 7946 GeoJSON, WGS 84 longitude/latitude (reprojected with pyproj),
  written here with :mod:`json`.  GeoJSON has no other CRS, so a terrain without one
  is refused (:class:`~adp_ti.errors.ConfigError` naming the fix).

Every feature carries the query ``id``, ``status``, ``error_code``, ``message``,
``cost``, ``length_m``, ``reverse_length_m``, ``expansions``, ``time_s`` and
``epsilon`` (null where unknown); ``adp-ti plan``'s feature adds the scalar path
metrics of its JSON.  A query without a path (any status but SUCCESS, or a path of
fewer than two poses) is a feature with a null geometry, so the layer has one row per
query and its failures show in the attribute table; a time-out's partial path is not
drawn.

Readers (:func:`read_query_points`): start/goal points of queries from a GeoPackage
point layer (any CRS pyproj knows) or a GeoJSON FeatureCollection of points (WGS 84
lon/lat); see ``docs/batch.md`` for the schema.  Points are converted to the terrain's
frame: reprojected to its CRS when theirs differs, then multiplied by ``unit_m``.

pyogrio and pyproj are imported inside the functions that need them (a missing one is a
:class:`~adp_ti.errors.DependencyError` naming the ``pip install``).
"""

from __future__ import annotations

import json
import math
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np

from ..errors import ConfigError, DependencyError, QueryFileError

#: The layer types by extension, and the layer's name in a GeoPackage.
GEO_EXTS = (".gpkg", ".geojson")
LAYER = "paths"
#: Decimal places of a GeoJSON longitude/latitude (1e-7 degree: about 1 cm).
LONLAT_DECIMALS = 7
#: The attributes every feature has, in this order (then any extra ones).
FIELDS = ("id", "status", "error_code", "message", "cost", "length_m", "reverse_length_m",
          "expansions", "time_s", "epsilon")
_INT_FIELDS = {"expansions", "gear_shifts", "points"}
_STR_FIELDS = {"id", "status", "error_code", "message"}
#: The scalar metrics of ``adp-ti plan``'s JSON that its feature also carries.
PLAN_METRICS = ("points", "gear_shifts", "smoothness", "pass_rate", "max_abs_pitch_deg",
                "max_abs_roll_deg", "min_clearance_m", "mean_obstacle_dist_m",
                "min_obstacle_dist_m", "total_heading_change_rad")


class GeoWarning(UserWarning):
    """Something about a GIS output the user should know (a layer written without a CRS)."""


@dataclass
class PathFeature:
    """One query's line: ``poses`` (N, >= 2) in metres of the terrain's frame, or None
    for a null geometry; ``props`` the attributes (see :data:`FIELDS`)."""

    poses: Optional[np.ndarray]
    props: dict = field(default_factory=dict)


def geo_kind(path) -> Optional[str]:
    """``"gpkg"`` or ``"geojson"`` for a path with that extension, else None."""
    ext = Path(path).suffix.lower()
    return ext[1:] if ext in GEO_EXTS else None


def _num(v):
    """A finite float or None (JSON null, a GeoPackage null)."""
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _text(v) -> Optional[str]:
    return v if isinstance(v, str) and v else None


def _line(poses) -> Optional[np.ndarray]:
    if poses is None:
        return None
    a = np.asarray(poses, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 2 or a.shape[1] < 2:
        return None
    a = a[:, :2]
    return a if np.all(np.isfinite(a)) else None


def plan_feature(result, query_id: str = "plan", time_s: Optional[float] = None) -> PathFeature:
    """The feature of one :class:`~adp_ti.planner.PlanResult` (``adp-ti plan``)."""
    status = str(getattr(result.status, "value", result.status))
    ok = status == "SUCCESS" and result.path is not None and len(result.path) >= 2
    st = result.stats or {}
    m = result.metrics or {}
    props = {
        "id": str(query_id), "status": status,
        "error_code": None if status == "SUCCESS" else (result.error_code or status),
        "message": result.message or None,
        "cost": _num(result.path.cost(result.weights)) if ok else None,
        "length_m": _num(result.path.length_m) if ok else None,
        "reverse_length_m": _num(result.path.reverse_length_m) if ok else None,
        "expansions": int(st.get("expansions", 0)),
        "time_s": _num(time_s),
        "epsilon": _num(st.get("epsilon_final")) or None,  # 0: no search ran (as records)
    }
    for k in PLAN_METRICS:
        props[k] = (m.get(k) if k in _INT_FIELDS else _num(m.get(k))) if ok else None
    return PathFeature(_line(result.path.poses) if ok else None, props)


def record_features(records: Iterable[dict]) -> list[PathFeature]:
    """Features from batch result records (:func:`adp_ti.batch.records.read_records`):
    a null geometry unless the record is a SUCCESS with at least two poses (a file
    written with ``--no-poses`` gives null geometries and says so: :class:`GeoWarning`)."""
    out, no_poses = [], 0
    for r in records:
        status = str(r.get("status"))
        ok = status == "SUCCESS"
        line = _line(r.get("poses")) if ok else None
        if ok and r.get("poses") is None:
            no_poses += 1
        exp = r.get("expansions")
        props = {
            "id": str(r.get("id")), "status": status,
            "error_code": None if ok else (r.get("error_code") or status),
            "message": _text(r.get("message", r.get("error_msg"))),  # error_msg: older files
            "cost": _num(r.get("cost")), "length_m": _num(r.get("length_m")),
            "reverse_length_m": _num(r.get("reverse_m")),
            "expansions": int(exp) if isinstance(exp, (int, float)) and not isinstance(exp, bool)
            and math.isfinite(exp) else None,
            "time_s": _num(r.get("time_s")), "epsilon": _num(r.get("epsilon")),
        }
        out.append(PathFeature(line, props))
    if no_poses:
        warnings.warn(f"{no_poses} successful record(s) have no poses (the batch ran with "
                      "--no-poses): their features have no geometry; re-run the batch with "
                      "--poses to draw them", GeoWarning, stacklevel=2)
    return out


# ---- writing ------------------------------------------------------------------------------


def _geojson_needs_crs(path, option: str) -> ConfigError:
    return ConfigError(f"{option} {Path(path).name}: GeoJSON is WGS 84 longitude/latitude and the "
                       "terrain has no CRS to convert from; write .gpkg instead, or ingest the "
                       "terrain from a file that records its CRS")


def check_layer_target(path, terrain=None, option: str = "--out") -> str:
    """Before any work: ``path`` names a layer type (``"gpkg"`` or ``"geojson"``,
    returned), its libraries are installed and, given the terrain, GeoJSON has a CRS to
    convert from; else a one-line ConfigError / DependencyError naming the fix."""
    kind = geo_kind(path)
    if kind is None:
        raise ConfigError(f"{option} must end in {', '.join(GEO_EXTS)} for a path layer, got "
                          f"{Path(path).name!r}")
    if kind == "gpkg":
        import_pyogrio()
    import_pyproj()
    if kind == "geojson" and terrain is not None and terrain.crs_wkt is None:
        raise _geojson_needs_crs(path, option)
    return kind


def write_path_layer(path, features: Sequence[PathFeature], terrain=None, *, crs_wkt=None,
                     unit_m: Optional[float] = None, option: str = "--out", note=None) -> Path:
    """Write ``features`` as a line layer, the type chosen by the extension of ``path``
    (``.gpkg`` or ``.geojson``); the CRS and unit factor come from ``terrain``
    (``crs_wkt``/``unit_m`` override it).  Atomic: a failed write leaves no partial file.
    A :class:`GeoWarning` (a GeoPackage without a CRS) goes to ``note(text)`` when given,
    else to :func:`warnings.warn`.  Returns the path written."""
    if note is not None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", GeoWarning)
            out = write_path_layer(path, features, terrain, crs_wkt=crs_wkt, unit_m=unit_m,
                                   option=option)
        for w in caught:
            if issubclass(w.category, GeoWarning):
                note(str(w.message))
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return out
    kind = geo_kind(path)
    if kind is None:
        raise ConfigError(f"{option} must end in {', '.join(GEO_EXTS)} for a path layer, got "
                          f"{Path(path).name!r}")
    if crs_wkt is None and terrain is not None:
        crs_wkt = terrain.crs_wkt
    if unit_m is None:
        unit_m = 1.0 if terrain is None else float(terrain.unit_m)
    if not (isinstance(unit_m, (int, float)) and math.isfinite(unit_m) and unit_m > 0):
        raise ConfigError(f"unit_m must be a number > 0 (metres per CRS unit), got {unit_m!r}")
    features = list(features)
    if kind == "gpkg":
        return write_gpkg(path, features, crs_wkt, unit_m, option)
    return write_geojson(path, features, crs_wkt, unit_m, option)


def _columns(features: Sequence[PathFeature]) -> list[str]:
    cols = list(FIELDS)
    for f in features:
        for k in f.props:
            if k not in cols:
                cols.append(k)
    return cols


def import_pyogrio():
    try:
        import pyogrio  # noqa: F401
        from pyogrio import raw  # noqa: F401
    except ImportError as exc:
        raise DependencyError(f"pyogrio is needed to read and write GeoPackages ({exc}); "
                              "`pip install pyogrio` (or `pip install adp-ti[io]`)") from None
    return pyogrio


def import_pyproj():
    try:
        import pyproj
    except ImportError as exc:
        raise DependencyError(f"pyproj is needed for CRS conversions ({exc}); `pip install pyproj` "
                              "(or `pip install adp-ti[io]`)") from None
    return pyproj


def _crs(pyproj, wkt: str, what: str):
    try:
        return pyproj.CRS.from_user_input(wkt)
    except Exception as exc:
        raise ConfigError(f"{what} is not a CRS pyproj can read ({str(exc)[:120]}); re-ingest the "
                          "terrain from its source file") from None


def _wkb_line(xy: np.ndarray) -> bytes:
    """A 2-D WKB LineString (little-endian)."""
    return struct.pack("<BII", 1, 2, xy.shape[0]) + np.ascontiguousarray(xy, dtype="<f8").tobytes()


def write_gpkg(path, features: Sequence[PathFeature], crs_wkt: Optional[str], unit_m: float,
               option: str = "--out") -> Path:
    """A GeoPackage line layer ``paths`` in ``crs_wkt`` (coordinates ``metres / unit_m``);
    without a CRS, a layer without one and a :class:`GeoWarning`."""
    from .writers import atomic_output

    pyogrio = import_pyogrio()
    from pyogrio import raw

    if crs_wkt is not None:
        _crs(import_pyproj(), crs_wkt, "the terrain's CRS")  # one line now, not GDAL's words later
    else:
        units = "metres" if unit_m == 1.0 else f"the source's units ({unit_m:g} m each)"
        warnings.warn(f"{Path(path).name}: no CRS is known (the terrain has none, or none was given), "
                      f"so the GeoPackage has none; its coordinates are {units}. Ingest the terrain "
                      "from a file that records its CRS to place the paths", GeoWarning, stacklevel=3)
    geom = np.empty(len(features), dtype=object)
    for k, f in enumerate(features):
        geom[k] = None if f.poses is None else _wkb_line(np.asarray(f.poses)[:, :2] / unit_m)
    cols = _columns(features)
    data, masks = [], []
    for c in cols:
        vals = [f.props.get(c) for f in features]
        if c in _STR_FIELDS:
            data.append(np.array([None if v is None else str(v) for v in vals], dtype=object))
            masks.append(None)
        elif c in _INT_FIELDS:
            data.append(np.array([0 if v is None else int(v) for v in vals], dtype=np.int64))
            masks.append(np.array([v is None for v in vals], dtype=bool))
        else:
            data.append(np.array([np.nan if _num(v) is None else _num(v) for v in vals],
                                 dtype=np.float64))
            masks.append(None)  # NaN is written as null
    with atomic_output(path, option) as tmp:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # GDAL's notes on null geometries
                warnings.simplefilter("ignore", UserWarning)  # "'crs' was not provided": said above
                raw.write(str(tmp), geom, data, cols, field_mask=masks, layer=LAYER, driver="GPKG",
                          geometry_type="LineString", crs=crs_wkt, promote_to_multi=False)
        except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError,
                pyogrio.errors.GeometryError, pyogrio.errors.FieldError) as exc:
            raise ConfigError(f"cannot write {option} {path} as a GeoPackage: "
                              f"{str(exc).splitlines()[0][:160]}") from None
    return Path(path)


def to_lonlat(xy_crs: np.ndarray, crs_wkt: str) -> np.ndarray:
    """(N, 2) coordinates in ``crs_wkt`` to WGS 84 (longitude, latitude) in degrees."""
    pyproj = import_pyproj()
    src = _crs(pyproj, crs_wkt, "the terrain's CRS")
    tr = pyproj.Transformer.from_crs(src, pyproj.CRS.from_epsg(4326), always_xy=True)
    lon, lat = tr.transform(xy_crs[:, 0], xy_crs[:, 1])
    out = np.column_stack([np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64)])
    if not np.all(np.isfinite(out)):
        raise ConfigError("the path lies outside the area where its CRS can be converted to WGS 84 "
                          "longitude/latitude; check the terrain's CRS (Terrain.crs_wkt)")
    return out


def write_geojson(path, features: Sequence[PathFeature], crs_wkt: Optional[str], unit_m: float,
                  option: str = "--out") -> Path:
    """RFC 7946 GeoJSON: a FeatureCollection of LineStrings in WGS 84 lon/lat."""
    from .writers import write_text_atomic

    if crs_wkt is None:
        raise _geojson_needs_crs(path, option)
    cols = _columns(features)
    feats, lo, hi = [], np.full(2, np.inf), np.full(2, -np.inf)
    for f in features:
        geom = None
        if f.poses is not None:
            ll = np.round(to_lonlat(np.asarray(f.poses)[:, :2] / unit_m, crs_wkt), LONLAT_DECIMALS)
            lo, hi = np.minimum(lo, ll.min(0)), np.maximum(hi, ll.max(0))
            geom = {"type": "LineString", "coordinates": ll.tolist()}
        props = {}
        for c in cols:
            v = f.props.get(c)
            props[c] = (v if v is None or c in _STR_FIELDS or c in _INT_FIELDS else _num(v))
        feats.append({"type": "Feature", "geometry": geom, "properties": props})
    doc = {"type": "FeatureCollection", "name": LAYER}
    if np.all(np.isfinite(lo)):
        doc["bbox"] = [float(v) for v in np.round(np.r_[lo, hi], LONLAT_DECIMALS)]
    doc["features"] = feats
    return write_text_atomic(Path(path), json.dumps(doc, allow_nan=False, ensure_ascii=False) + "\n",
                             option)


# ---- reading query points -----------------------------------------------------------------

#: The attributes of a query point (docs/batch.md, "Query point layers").
POINT_FIELDS = ("id", "role", "yaw_deg")


@dataclass
class QueryPoint:
    """One start or goal point, in metres of the terrain's frame."""

    n: int  # the feature's number in the file (1 = the first)
    id: str
    role: str  # "start" or "goal"
    x_m: float
    y_m: float
    yaw_deg: float
    max_time_s: Optional[float] = None


def _bad(fname, msg) -> QueryFileError:
    return QueryFileError(f"{fname}: {msg}")


def _parse_wkb_point(b, fname, n) -> tuple[float, float]:
    """x, y of a WKB (or ISO/EWKB Z/M) Point."""
    try:
        b = bytes(b)
        order = "<" if b[0] == 1 else ">"
        (gtype,) = struct.unpack(order + "I", b[1:5])
        base = (gtype & 0xFFFF) % 1000
        off = 5 + (4 if gtype & 0x20000000 else 0)  # EWKB SRID
        if base != 1:
            raise ValueError(f"geometry type {base}")
        x, y = struct.unpack(order + "dd", b[off:off + 16])
    except (struct.error, IndexError, ValueError, TypeError):
        raise _bad(fname, f"feature {n} is not a point; a query layer holds points (start and goal "
                          "of each query)") from None
    return x, y


def _props_value(props: dict, key: str, fname: str, n: int, required: bool = True):
    v = props.get(key)
    if isinstance(v, float) and not math.isfinite(v):
        v = None
    if v is None or (isinstance(v, str) and not v.strip()):
        if required:
            raise _bad(fname, f"feature {n} has no {key!r}; every point needs "
                              f"{', '.join(POINT_FIELDS)} (docs/batch.md)")
        return None
    return v


def _point_row(props: dict, xy, fname: str, n: int) -> tuple:
    qid = _props_value(props, "id", fname, n)
    if isinstance(qid, float) and qid == int(qid):
        qid = int(qid)
    qid = str(qid)
    role = str(_props_value(props, "role", fname, n)).strip().lower()
    if role not in ("start", "goal"):
        raise _bad(fname, f"feature {n} (query {qid!r}): role must be 'start' or 'goal', got {role!r}")
    yaw = _props_value(props, "yaw_deg", fname, n)
    try:
        yaw = float(yaw) if not isinstance(yaw, bool) else math.nan
    except (TypeError, ValueError):
        yaw = math.nan
    if not math.isfinite(yaw) or abs(yaw) > 1440.0:
        raise _bad(fname, f"feature {n} (query {qid!r}): yaw_deg must be a number of degrees within "
                          f"+-1440, got {props.get('yaw_deg')!r}")
    mt = _props_value(props, "max_time_s", fname, n, required=False)
    if mt is not None:
        try:
            mt = float(mt) if not isinstance(mt, bool) else math.nan
        except (TypeError, ValueError):
            mt = math.nan
        if not (math.isfinite(mt) and mt > 0):
            raise _bad(fname, f"feature {n} (query {qid!r}): max_time_s must be a number > 0, got "
                              f"{props.get('max_time_s')!r}")
    x, y = xy
    if not (math.isfinite(x) and math.isfinite(y)):
        raise _bad(fname, f"feature {n} (query {qid!r}): the point's coordinates are not finite")
    return qid, role, x, y, yaw, mt


def _unit_of(crs) -> float:
    """Metres per unit of a projected CRS's first horizontal axis."""
    horiz = (list(crs.sub_crs_list) or [crs])[0]
    ax = [a for a in horiz.axis_info if a.direction.lower() in ("east", "north")] or horiz.axis_info
    f = float(ax[0].unit_conversion_factor) if ax and ax[0].unit_conversion_factor else 1.0
    return f


def _to_terrain_metres(xy: np.ndarray, src, terrain, fname: str) -> np.ndarray:
    """(N, 2) coordinates in ``src`` (a pyproj CRS or None) to the terrain's metres."""
    pyproj = import_pyproj() if src is not None or (terrain is not None and terrain.crs_wkt) else None
    t_wkt = None if terrain is None else terrain.crs_wkt
    unit = 1.0 if terrain is None else float(terrain.unit_m)
    if src is None:  # no CRS on the points: the terrain's own units
        return xy * unit
    if t_wkt is None:
        if src.is_geographic:
            raise _bad(fname, "the points are longitude/latitude but the terrain has no CRS to "
                              "convert them to; give the points in a projected CRS, or ingest the "
                              "terrain from a file that records its CRS")
        return xy * _unit_of(src)  # the layer's own units to metres (the terrain cannot check)
    dst = _crs(pyproj, t_wkt, "the terrain's CRS")
    if not src.equals(dst, ignore_axis_order=True):
        tr = pyproj.Transformer.from_crs(src, dst, always_xy=True)
        x, y = tr.transform(xy[:, 0], xy[:, 1])
        xy = np.column_stack([np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)])
        if not np.all(np.isfinite(xy)):
            raise _bad(fname, "some points cannot be converted to the terrain's CRS (outside its "
                              "area of use); check the points' CRS")
    return xy * unit


def _read_gpkg_points(p: Path, fname: str):
    pyogrio = import_pyogrio()
    from pyogrio import raw

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # GDAL's own words on a bad file
            layers = pyogrio.list_layers(str(p))
    except Exception as exc:  # pyogrio's DataSourceError and GDAL's others
        raise _bad(fname, f"is not a readable GeoPackage ({str(exc).splitlines()[0][:120]}); write "
                          "the query points with a GIS (QGIS, ogr2ogr) or as CSV") from None
    names = [str(row[0]) for row in layers]
    if not names:
        raise _bad(fname, "has no layers; it needs a point layer of query starts and goals")
    layer = "queries" if "queries" in names else (names[0] if len(names) == 1 else None)
    if layer is None:
        raise _bad(fname, f"has {len(names)} layers ({', '.join(names[:5])}) and none is named "
                          "'queries'; name the query point layer 'queries'")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            info = pyogrio.read_info(str(p), layer=layer)
            meta, _, geom, data = raw.read(str(p), layer=layer)
    except Exception as exc:
        raise _bad(fname, f"layer {layer!r} cannot be read ({str(exc).splitlines()[0][:120]}); the "
                          "file is corrupted or not a GeoPackage") from None
    gtype = str(info.get("geometry_type") or "")
    if gtype.replace(" Z", "").replace(" M", "").replace("Z", "") not in ("Point", "Unknown"):
        raise _bad(fname, f"layer {layer!r} holds {gtype or 'no'} geometries; a query layer holds "
                          "points (start and goal of each query)")
    fields = [str(f) for f in meta["fields"]]
    rows = []
    n_feat = 0 if geom is None else len(geom)
    for k in range(n_feat):
        props = {name: (None if data[j][k] is None else
                        (data[j][k].item() if hasattr(data[j][k], "item") else data[j][k]))
                 for j, name in enumerate(fields)}
        if geom[k] is None:
            raise _bad(fname, f"feature {k + 1} has no geometry; every query point needs one")
        rows.append((_point_row(props, _parse_wkb_point(geom[k], fname, k + 1), fname, k + 1)))
    crs = meta.get("crs") or info.get("crs")
    return rows, crs


def _read_geojson_points(p: Path, fname: str, max_bytes: int):
    if p.stat().st_size > max_bytes:
        raise _bad(fname, f"is larger than {max_bytes >> 20} MiB; split it into several batches")
    try:
        doc = json.loads(p.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise _bad(fname, f"is not valid GeoJSON ({str(exc)[:120]})") from None
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" \
            or not isinstance(doc.get("features"), list):
        raise _bad(fname, "is not a GeoJSON FeatureCollection; a query file holds a FeatureCollection "
                          "of Point features (docs/batch.md)")
    if "crs" in doc:
        raise _bad(fname, "has a 'crs' member: RFC 7946 GeoJSON is WGS 84 longitude/latitude only; "
                          "write the points in lon/lat, or as a GeoPackage in your CRS")
    rows = []
    for k, f in enumerate(doc["features"], 1):
        g = f.get("geometry") if isinstance(f, dict) else None
        c = g.get("coordinates") if isinstance(g, dict) and g.get("type") == "Point" else None
        if not (isinstance(c, list) and len(c) in (2, 3)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in c)):
            raise _bad(fname, f"feature {k} is not a Point with [longitude, latitude]; a query file "
                              "holds points (start and goal of each query)")
        lon, lat = float(c[0]), float(c[1])
        if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
            raise _bad(fname, f"feature {k}: [{c[0]!r}, {c[1]!r}] is not a longitude/latitude (GeoJSON "
                              "is WGS 84 degrees, longitude first)")
        props = f.get("properties") if isinstance(f.get("properties"), dict) else {}
        rows.append(_point_row(props, (lon, lat), fname, k))
    return rows, "EPSG:4326"


def read_query_points(path, terrain=None, *, max_bytes: int = 1 << 30) -> list[QueryPoint]:
    """The start/goal points of a GeoPackage (``.gpkg``) or GeoJSON (``.geojson``,
    ``.json``) query layer, in metres of ``terrain``'s frame (see the module
    docstring and docs/batch.md).  GeoJSON points (WGS 84) need a terrain with a CRS."""
    p = Path(path)
    fname = str(p)
    if not p.exists():
        raise QueryFileError(f"query file not found: {fname}")
    if not p.is_file():
        raise QueryFileError(f"the query file {fname} is not a regular file")
    ext = p.suffix.lower()
    if ext == ".gpkg":
        rows, crs_text = _read_gpkg_points(p, fname)
    elif ext in (".geojson", ".json"):
        if terrain is None or terrain.crs_wkt is None:
            raise _bad(fname, "GeoJSON query points are WGS 84 longitude/latitude and "
                              + ("no terrain was given to place them on; pass the terrain" if terrain
                                 is None else "the terrain has no CRS to convert them to; ingest it "
                                 "from a file that records its CRS, or give the points as CSV or a "
                                 "GeoPackage in the terrain's units"))
        rows, crs_text = _read_geojson_points(p, fname, max_bytes)
    else:
        raise _bad(fname, f"is not a query point layer ({ext or 'no extension'}); use .gpkg or .geojson")
    if not rows:
        raise _bad(fname, "has no features; it needs a start and a goal point per query")
    src = None
    if crs_text:
        src = _crs(import_pyproj(), crs_text, f"{fname}: the layer's CRS")
    xy = np.array([[r[2], r[3]] for r in rows], dtype=np.float64)
    xy = _to_terrain_metres(xy, src, terrain, fname)
    return [QueryPoint(k + 1, r[0], r[1], float(xy[k, 0]), float(xy[k, 1]), r[4], r[5])
            for k, r in enumerate(rows)]
