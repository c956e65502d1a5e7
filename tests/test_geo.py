"""The geo round trip: a Terrain keeps its source CRS and unit factor,
ingestion records them, planned paths go out as GeoPackage (source CRS, source units)
and GeoJSON (WGS 84) line layers, batch results are exported, query files may be point
layers or CSVs in the source's units, and bad input gets one typed line."""

from __future__ import annotations

import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from adp_ti.errors import ConfigError, DependencyError, QueryFileError, TerrainError
from adp_ti.model.terrain import Terrain

pyproj = pytest.importorskip("pyproj")
runner = CliRunner()
FT = 0.3048


def _cli():
    from adp_ti.cli import app

    return app


# ---- the Terrain fields ------------------------------------------------------------------

def _flat(**kw):
    return Terrain(elevation=np.zeros((8, 10)), resolution_m=1.0, origin_m=(1000.0, 2000.0), **kw)


def test_terrain_keeps_crs_and_unit_through_replace_save_load_summary(tmp_path):
    wkt = pyproj.CRS.from_epsg(2992).to_wkt()
    t = _flat(crs_wkt=wkt, unit_m=FT)
    assert t.crs_wkt == wkt and t.unit_m == FT
    r = t.replace(name="other")
    assert (r.crs_wkt, r.unit_m) == (wkt, FT)
    back = Terrain.load(t.save(tmp_path / "t.npz"))
    assert back.crs_wkt == wkt and back.unit_m == FT
    s = back.summary()
    assert s["crs"] == "NAD83 / Oregon GIC Lambert (ft)" and s["unit_m"] == FT and s["crs_wkt"] == wkt
    json.dumps(s)  # the summary stays JSON (adp-ti ingest --json prints it)
    plain = _flat()
    assert plain.crs_wkt is None and plain.unit_m == 1.0 and plain.summary()["crs"] is None


def test_terrain_file_without_the_fields_still_loads(tmp_path):
    f = _flat(crs_wkt="PROJCRS[\"x\"]", unit_m=FT).save(tmp_path / "t.npz")
    with np.load(f, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    del meta["crs_wkt"], meta["unit_m"]  # as files written before the CRS was kept
    data["meta"] = np.array(json.dumps(meta))
    old = tmp_path / "old.npz"
    np.savez_compressed(old, **data)
    t = Terrain.load(old)
    assert t.crs_wkt is None and t.unit_m == 1.0


@pytest.mark.parametrize("kw, match", [
    (dict(unit_m=0.0), "Terrain.unit_m must lie in"),
    (dict(unit_m=-0.3048), "Terrain.unit_m must lie in"),
    (dict(unit_m=float("nan")), "Terrain.unit_m must be a finite number"),
    (dict(unit_m="ft"), "Terrain.unit_m must be a finite number"),
    (dict(unit_m=True), "Terrain.unit_m must be a finite number"),
    (dict(crs_wkt=2992), "Terrain.crs_wkt must be the CRS as WKT text or None"),
    (dict(crs_wkt="   "), "Terrain.crs_wkt must be the CRS as WKT text or None"),
])
def test_bad_georeference_is_one_typed_line(kw, match):
    with pytest.raises(TerrainError, match=match) as e:
        _flat(**kw)
    assert "\n" not in str(e.value)


# ---- ingestion ---------------------------------------------------------------------------

def _geotiff(path, epsg, pixel=3.0, x0=1_000_000.0, y0=500_000.0, n=20):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import Affine

    z = np.add.outer(np.arange(n), np.arange(n)).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs=None if epsg is None else f"EPSG:{epsg}",
                       transform=Affine(pixel, 0.0, x0, 0.0, -pixel, y0)) as ds:
        ds.write(z, 1)
    return path


def test_dem_ingest_records_the_rasters_crs_and_feet(tmp_path):
    from adp_ti.io import ingest

    t, _ = ingest(_geotiff(tmp_path / "ft.tif", 2992), None)
    assert pyproj.CRS.from_wkt(t.crs_wkt).equals(pyproj.CRS.from_epsg(2992))
    assert t.unit_m == pytest.approx(FT)
    # the Terrain is metres; the CRS coordinate is metres / unit_m (the raster's left edge)
    assert t.origin_m[0] / t.unit_m == pytest.approx(1_000_000.0)
    t, _ = ingest(_geotiff(tmp_path / "utm.tif", 32610), None)
    assert pyproj.CRS.from_wkt(t.crs_wkt).to_epsg() == 32610 and t.unit_m == 1.0
    t, _ = ingest(_geotiff(tmp_path / "none.tif", None), None)
    assert t.crs_wkt is None and t.unit_m == 1.0


@pytest.fixture(scope="module")
def autzen():
    """The shipped Autzen tile (Oregon Lambert, international feet) at 1 m, its header's
    CRS and bounds, and one planned query."""
    laspy = pytest.importorskip("laspy")
    from adp_ti import Planner
    from adp_ti import experiments as exp
    from adp_ti.io import ingest

    src = exp.default_real_terrain()
    t, _ = ingest(src, resolution_m=1.0)
    with laspy.open(src) as r:
        h = r.header
        crs = h.parse_crs()
        lo, hi = np.asarray(h.mins, dtype=float), np.asarray(h.maxs, dtype=float)
    (start, goal), = exp.make_pairs(t, 1, seed=2, min_dist_m=40.0)
    res = Planner(t, max_time_s=30.0).plan(start, goal)
    assert res.ok, res.message
    return dict(src=src, terrain=t, crs=crs, lo=lo, hi=hi, result=res, start=start, goal=goal)


def test_las_ingest_records_the_crs_in_memory_and_streamed(autzen):
    from adp_ti.io import ingest

    t = autzen["terrain"]
    assert pyproj.CRS.from_wkt(t.crs_wkt).equals(autzen["crs"])
    assert t.unit_m == pytest.approx(FT)
    # the grid's left edge in feet is the cloud's west bound (within a cell)
    assert abs(t.origin_m[0] / t.unit_m - autzen["lo"][0]) < 1.0 / FT
    s, _ = ingest(autzen["src"], resolution_m=1.0, stream=True)
    assert s.crs_wkt == t.crs_wkt and s.unit_m == t.unit_m
    assert "crs_wkt" not in t.metadata["ingest"]["load"]  # kept once, on the Terrain


# ---- writing -----------------------------------------------------------------------------

def _read_layer(path):
    pyogrio = pytest.importorskip("pyogrio")
    from pyogrio import raw

    info = pyogrio.read_info(str(path))
    meta, _, geom, data = raw.read(str(path))
    rows = [dict(zip(meta["fields"], vals)) for vals in zip(*data)]
    return info, [None if g is None else _wkb_coords(g) for g in geom], rows


def _wkb_coords(b):
    order = "<" if b[0] == 1 else ">"
    gtype, n = struct.unpack(order + "II", b[1:9])
    assert gtype == 2  # LineString
    return np.frombuffer(b[9:9 + 16 * n], dtype=order + "f8").reshape(n, 2)


def test_geopackage_is_in_the_source_crs_and_feet(autzen, tmp_path):
    pytest.importorskip("pyogrio")
    from adp_ti.io.geo import plan_feature, write_path_layer

    t, res = autzen["terrain"], autzen["result"]
    out = write_path_layer(tmp_path / "p.gpkg", [plan_feature(res, "q0", 0.5)], t)
    info, geoms, rows = _read_layer(out)
    assert pyproj.CRS.from_user_input(info["crs"]).equals(autzen["crs"])
    xy = geoms[0]
    lo, hi = autzen["lo"], autzen["hi"]
    assert np.all((xy >= lo[:2]) & (xy <= hi[:2]))  # on the cloud, in its own units (feet)
    assert np.allclose(xy, res.path.poses[:, :2] / FT, atol=1e-6)
    r = rows[0]
    assert r["id"] == "q0" and r["status"] == "SUCCESS"
    assert r["length_m"] == pytest.approx(res.path.length_m)
    assert r["reverse_length_m"] == pytest.approx(res.path.reverse_length_m)
    assert r["cost"] == pytest.approx(res.path.cost(res.weights))
    assert r["expansions"] == res.stats["expansions"] and r["time_s"] == pytest.approx(0.5)
    # the line's own length, in feet, is the path's length
    seg = np.hypot(*np.diff(xy, axis=0).T).sum() * FT
    assert seg == pytest.approx(res.path.length_m, rel=1e-6)


def test_geojson_is_wgs84_lonlat_near_eugene(autzen, tmp_path):
    from adp_ti.io.geo import plan_feature, write_path_layer

    t, res = autzen["terrain"], autzen["result"]
    out = write_path_layer(tmp_path / "p.geojson", [plan_feature(res, "q0")], t)
    doc = json.loads(out.read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc  # RFC 7946: no crs member
    f, = doc["features"]
    ll = np.array(f["geometry"]["coordinates"])
    assert f["geometry"]["type"] == "LineString" and ll.shape == (len(res.path), 2)
    assert np.all(np.abs(ll[:, 0] - (-123.07)) < 0.05) and np.all(np.abs(ll[:, 1] - 44.05) < 0.05)
    lo, hi = doc["bbox"][:2], doc["bbox"][2:]
    assert np.allclose(lo, ll.min(0)) and np.allclose(hi, ll.max(0))
    # back to the source CRS: the path's feet, within the 1e-7 degree rounding (~1 cm)
    tr = pyproj.Transformer.from_crs("EPSG:4326", autzen["crs"], always_xy=True)
    x, y = tr.transform(ll[:, 0], ll[:, 1])
    assert np.max(np.hypot(x - res.path.poses[:, 0] / FT, y - res.path.poses[:, 1] / FT)) < 0.1
    assert f["properties"]["id"] == "q0" and f["properties"]["status"] == "SUCCESS"
    assert f["properties"]["length_m"] == pytest.approx(res.path.length_m)


def test_failed_queries_are_null_geometry_features(tmp_path):
    pytest.importorskip("pyogrio")
    from adp_ti.io.geo import record_features, write_path_layer

    t = _flat(crs_wkt=pyproj.CRS.from_epsg(32610).to_wkt())
    recs = [{"id": "ok", "status": "SUCCESS", "cost": 3.5, "length_m": 5.0, "reverse_m": 1.0,
             "expansions": 7, "time_s": 0.1, "epsilon": 3.0,
             "poses": [[1001.0, 2001.0, 0.0], [1006.0, 2001.0, 0.0]]},
            {"id": "bad", "status": "NO_VALID_PATH", "error_code": "NO_VALID_PATH",
             "message": "no path", "cost": None, "length_m": None, "reverse_m": None,
             "expansions": 99, "time_s": 0.2, "epsilon": 3.0, "poses": [[1001.0, 2001.0, 0.0]] * 3}]
    info, geoms, rows = _read_layer(write_path_layer(tmp_path / "r.gpkg", record_features(recs), t))
    assert info["features"] == 2 and geoms[1] is None
    assert np.allclose(geoms[0], [[1001.0, 2001.0], [1006.0, 2001.0]])
    assert rows[1]["status"] == "NO_VALID_PATH" and rows[1]["message"] == "no path"
    assert rows[0]["reverse_length_m"] == 1.0 and math.isnan(rows[1]["cost"])
    doc = json.loads(write_path_layer(tmp_path / "r.geojson", record_features(recs), t).read_text())
    assert doc["features"][1]["geometry"] is None
    assert doc["features"][1]["properties"]["cost"] is None


def test_no_crs_geopackage_warns_and_geojson_is_refused(tmp_path):
    pytest.importorskip("pyogrio")
    from adp_ti.io.geo import GeoWarning, PathFeature, write_path_layer

    t = _flat(unit_m=FT)  # units known (an override), no CRS
    f = [PathFeature(np.array([[1001.0, 2001.0], [1004.048, 2001.0]]), {"id": "a", "status": "SUCCESS"})]
    with pytest.warns(GeoWarning, match="no CRS is known"):
        out = write_path_layer(tmp_path / "a.gpkg", f, t)
    info, geoms, _ = _read_layer(out)
    assert info["crs"] is None
    assert np.allclose(geoms[0], np.array([[1001.0, 2001.0], [1004.048, 2001.0]]) / FT)
    with pytest.raises(ConfigError, match="GeoJSON is WGS 84 longitude/latitude") as e:
        write_path_layer(tmp_path / "a.geojson", f, t)
    assert "\n" not in str(e.value) and not (tmp_path / "a.geojson").exists()
    with pytest.raises(ConfigError, match=r"must end in \.gpkg, \.geojson"):
        write_path_layer(tmp_path / "a.shp", f, t)


def test_missing_pyogrio_names_the_install(tmp_path, monkeypatch):
    from adp_ti.io.geo import PathFeature, write_path_layer

    monkeypatch.setitem(sys.modules, "pyogrio", None)  # import pyogrio -> ImportError
    with pytest.raises(DependencyError, match="pip install pyogrio") as e:
        write_path_layer(tmp_path / "a.gpkg", [PathFeature(None, {"id": "a", "status": "X"})], _flat())
    assert "\n" not in str(e.value)
    r = runner.invoke(_cli(), ["plan", "--terrain", "scene:paper-low", "--start", "6,6,45", "--goal",
                               "92,142,90", "--out", str(tmp_path / "p.gpkg")])
    assert r.exit_code == 2 and "pip install pyogrio" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


# ---- the command line --------------------------------------------------------------------

@pytest.fixture(scope="module")
def autzen_npz(autzen, tmp_path_factory):
    return autzen["terrain"].save(tmp_path_factory.mktemp("autzen") / "autzen.npz")


def _pose(p):
    return f"{p[0]:.6f},{p[1]:.6f},{math.degrees(p[2]):.6f}"


def test_plan_out_gpkg_and_bad_extensions(autzen, autzen_npz, tmp_path):
    pytest.importorskip("pyogrio")
    out = tmp_path / "p.gpkg"
    r = runner.invoke(_cli(), ["plan", "--terrain", str(autzen_npz), "--start", _pose(autzen["start"]),
                               "--goal", _pose(autzen["goal"]), "--out", str(out)])
    assert r.exit_code == 0, r.output
    info, geoms, rows = _read_layer(out)
    assert pyproj.CRS.from_user_input(info["crs"]).equals(autzen["crs"])
    assert np.all((geoms[0] >= autzen["lo"][:2]) & (geoms[0] <= autzen["hi"][:2]))
    assert rows[0]["status"] == "SUCCESS" and rows[0]["length_m"] > 40.0
    for name, match in (("p.shp", "--out must end in .json, .gpkg, .geojson"),
                        ("p.gpkg.txt", "--out must end in")):
        r = runner.invoke(_cli(), ["plan", "--terrain", "scene:paper-low", "--start", "6,6,45",
                                   "--goal", "92,142,90", "--out", str(tmp_path / name)])
        assert r.exit_code == 2 and match in r.output and len(r.output.strip().splitlines()) == 1
    # GeoJSON needs the terrain's CRS: refused (before planning) on a scene without one
    r = runner.invoke(_cli(), ["plan", "--terrain", "scene:paper-low", "--start", "6,6,45",
                               "--goal", "92,142,90", "--out", str(tmp_path / "p.geojson")])
    assert r.exit_code == 2 and "has no CRS" in r.output and "planning time" not in r.output
    assert not (tmp_path / "p.geojson").exists()


def _points_gpkg(path, rows, crs_wkt, layer="queries"):
    """A query point layer: rows of (id, role, x, y, yaw_deg) in ``crs_wkt``'s units."""
    pytest.importorskip("pyogrio")
    from pyogrio import raw

    geom = np.array([struct.pack("<BIdd", 1, 1, x, y) for _, _, x, y, _ in rows], dtype=object)
    fields = [np.array([r[0] for r in rows], dtype=object), np.array([r[1] for r in rows], dtype=object),
              np.array([float(r[4]) for r in rows])]
    raw.write(str(path), geom, fields, ["id", "role", "yaw_deg"], layer=layer, driver="GPKG",
              geometry_type="Point", crs=crs_wkt)
    return path


def test_batch_on_a_point_layer_then_export(autzen, autzen_npz, tmp_path):
    """Query points in feet (GeoPackage) -> batch -> export -> the paths in feet again;
    a query whose start lies off the map is a null geometry."""
    t, s, g = autzen["terrain"], autzen["start"], autzen["goal"]
    x0 = t.extent_m[0]
    rows = [("a", "start", s[0] / FT, s[1] / FT, math.degrees(s[2])),
            ("a", "goal", g[0] / FT, g[1] / FT, math.degrees(g[2])),
            ("off", "goal", g[0] / FT, g[1] / FT, 0.0),
            ("off", "start", (x0 - 50.0) / FT, s[1] / FT, 0.0)]
    q = _points_gpkg(tmp_path / "q.gpkg", rows, t.crs_wkt)
    res = tmp_path / "r.jsonl"
    r = runner.invoke(_cli(), ["batch", str(q), "--terrain", str(autzen_npz), "--out", str(res)])
    assert r.exit_code in (0, 1), r.output
    recs = [json.loads(line) for line in res.read_text().splitlines()[1:]]
    by = {d["id"]: d for d in recs}
    assert by["a"]["status"] == "SUCCESS" and by["off"]["status"] == "START_OUTSIDE_MAP"
    assert np.allclose(by["a"]["start"][:2], s[:2], atol=1e-6)  # feet in, metres planned
    out = tmp_path / "paths.gpkg"
    r = runner.invoke(_cli(), ["export", str(res), "--out", str(out), "--terrain", str(autzen_npz)])
    assert r.exit_code == 0, r.output
    assert "1 paths drawn, 1 without a path" in r.output
    info, geoms, attrs = _read_layer(out)
    assert pyproj.CRS.from_user_input(info["crs"]).equals(autzen["crs"])
    k = [a["id"] for a in attrs].index("a")
    assert np.allclose(geoms[k], np.array(by["a"]["poses"])[:, :2] / FT, atol=1e-5)
    assert attrs[k]["length_m"] == pytest.approx(by["a"]["length_m"])
    assert geoms[1 - k] is None and attrs[1 - k]["status"] == "START_OUTSIDE_MAP"
    gj = tmp_path / "paths.geojson"
    r = runner.invoke(_cli(), ["export", str(res), "--out", str(gj), "--terrain", str(autzen_npz)])
    assert r.exit_code == 0, r.output
    ll = np.array(json.loads(gj.read_text())["features"][k]["geometry"]["coordinates"])
    assert np.all(np.abs(ll - [-123.07, 44.05]) < 0.05)
    # without --terrain: a GeoPackage without CRS (in metres) and a note; GeoJSON refused
    r = runner.invoke(_cli(), ["export", str(res), "--out", str(tmp_path / "m.gpkg")])
    assert r.exit_code == 0 and "no CRS is known" in r.output
    info, geoms, _ = _read_layer(tmp_path / "m.gpkg")
    assert info["crs"] is None and np.allclose(geoms[k], np.array(by["a"]["poses"])[:, :2])
    r = runner.invoke(_cli(), ["export", str(res), "--out", str(tmp_path / "m.geojson")])
    assert r.exit_code == 2 and "give the --terrain" in r.output
    # another terrain than the batch's: refused by the manifest's fingerprint
    r = runner.invoke(_cli(), ["export", str(res), "--out", str(tmp_path / "x.gpkg"), "--terrain",
                               "scene:paper-low"])
    assert r.exit_code == 2 and "planned on another terrain" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = runner.invoke(_cli(), ["export", str(tmp_path / "none.jsonl"), "--out", str(tmp_path / "y.gpkg")])
    assert r.exit_code == 2 and "result file not found" in r.output


# ---- query files -------------------------------------------------------------------------

def test_query_points_from_geopackage_geojson_and_crs_unit_csv(autzen, tmp_path):
    from adp_ti.batch import read_queries

    t, s, g = autzen["terrain"], autzen["start"], autzen["goal"]
    rows = [("a", "start", s[0] / FT, s[1] / FT, 30.0), ("a", "goal", g[0] / FT, g[1] / FT, -45.0)]
    q, = read_queries(_points_gpkg(tmp_path / "q.gpkg", rows, t.crs_wkt), terrain=t)
    assert q.id == "a" and np.allclose(q.start, (s[0], s[1], math.radians(30.0)))
    assert np.allclose(q.goal, (g[0], g[1], math.radians(-45.0)))
    # points in another CRS (UTM 10N, metres) are reprojected to the terrain's
    to_utm = pyproj.Transformer.from_crs(autzen["crs"], "EPSG:32610", always_xy=True)
    (ux, uy) = to_utm.transform([s[0] / FT, g[0] / FT], [s[1] / FT, g[1] / FT])
    utm = [("a", "start", ux[0], uy[0], 30.0), ("a", "goal", ux[1], uy[1], -45.0)]
    qu, = read_queries(_points_gpkg(tmp_path / "u.gpkg", utm, pyproj.CRS.from_epsg(32610).to_wkt()),
                       terrain=t)
    assert np.allclose(qu.start[:2], s[:2], atol=1e-3) and np.allclose(qu.goal[:2], g[:2], atol=1e-3)
    # GeoJSON: WGS 84 lon/lat
    to_ll = pyproj.Transformer.from_crs(autzen["crs"], "EPSG:4326", always_xy=True)
    lon, lat = to_ll.transform([s[0] / FT, g[0] / FT], [s[1] / FT, g[1] / FT])
    feats = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon[k], lat[k]]},
              "properties": {"id": 7, "role": role, "yaw_deg": 90.0, "max_time_s": 5}}
             for k, role in enumerate(("start", "goal"))]
    gj = tmp_path / "q.geojson"
    gj.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    qg, = read_queries(gj, terrain=t)
    assert qg.id == "7" and qg.max_time_s == 5.0
    assert np.allclose(qg.start[:2], s[:2], atol=1e-3) and np.allclose(qg.goal[:2], g[:2], atol=1e-3)
    # a CSV in the source CRS's own units (feet): x, y times unit_m
    csv = tmp_path / "q.csv"
    csv.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                   f"c,{s[0] / FT:.6f},{s[1] / FT:.6f},10,{g[0] / FT:.6f},{g[1] / FT:.6f},20\n")
    qc, = read_queries(csv, terrain=t, units="crs")
    assert np.allclose(qc.start[:2], s[:2], atol=1e-5) and qc.start[2] == pytest.approx(math.radians(10))
    qf, = read_queries(csv, units="ft")
    assert np.allclose(qf.goal[:2], g[:2], atol=1e-5)
    plain, = read_queries(csv)
    assert plain.start[0] == pytest.approx(s[0] / FT, abs=1e-5)


def test_bad_query_layers_are_one_typed_line(autzen, tmp_path):
    pytest.importorskip("pyogrio")
    from adp_ti.batch import read_queries

    t = autzen["terrain"]
    corrupt = tmp_path / "c.gpkg"
    corrupt.write_bytes(b"SQLite format 3\0" + b"\x07" * 4000)
    lonely = _points_gpkg(tmp_path / "l.gpkg", [("a", "start", 0.0, 0.0, 0.0)], t.crs_wkt)
    twice = _points_gpkg(tmp_path / "t.gpkg", [("a", "start", 0.0, 0.0, 0.0),
                                               ("a", "start", 1.0, 1.0, 0.0)], t.crs_wkt)
    role = _points_gpkg(tmp_path / "r.gpkg", [("a", "begin", 0.0, 0.0, 0.0)], t.crs_wkt)
    yaw = _points_gpkg(tmp_path / "y.gpkg", [("a", "start", 0.0, 0.0, 5000.0)], t.crs_wkt)
    gj = tmp_path / "q.geojson"
    gj.write_text(json.dumps({"type": "FeatureCollection", "features": []}))
    notfc = tmp_path / "n.geojson"
    notfc.write_text("[1, 2]")
    csv = tmp_path / "q.csv"
    csv.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\nq,1,1,0,2,2,0\n")
    cases = [
        (lambda: read_queries(corrupt, terrain=t), QueryFileError, "not a readable GeoPackage"),
        (lambda: read_queries(lonely, terrain=t), QueryFileError, "has no goal point"),
        (lambda: read_queries(twice, terrain=t), QueryFileError, "has a second start point"),
        (lambda: read_queries(role, terrain=t), QueryFileError, "role must be 'start' or 'goal'"),
        (lambda: read_queries(yaw, terrain=t), QueryFileError, "yaw_deg must be a number"),
        (lambda: read_queries(gj, terrain=_flat()), QueryFileError, "the terrain has no CRS"),
        (lambda: read_queries(gj), QueryFileError, "no terrain was given"),
        (lambda: read_queries(gj, terrain=t), QueryFileError, "has no features"),
        (lambda: read_queries(notfc, terrain=t), QueryFileError, "not a GeoJSON FeatureCollection"),
        (lambda: read_queries(csv, units="crs"), ConfigError, "need the terrain"),
        (lambda: read_queries(csv, units="furlongs"), ConfigError, "unknown units"),
    ]
    for fn, err, match in cases:
        with pytest.raises(err, match=match) as e:
            fn()
        assert "\n" not in str(e.value), str(e.value)
    # the command line: a corrupt query GeoPackage is one line, exit 2
    r = runner.invoke(_cli(), ["batch", str(corrupt), "--terrain", "scene:paper-low", "--out",
                               str(tmp_path / "r.jsonl")])
    assert r.exit_code == 2 and "not a readable GeoPackage" in r.output
    assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output


def test_batch_csv_in_the_source_units(autzen, autzen_npz, tmp_path):
    """``--query-units crs``: a CSV in feet is planned in metres (x, y times unit_m); the
    queries start off the map, so nothing is searched and the records hold the poses."""
    t = autzen["terrain"]
    x0, _, y0, _ = t.extent_m
    csv = tmp_path / "q.csv"
    xs = [(x0 - 30.0) / FT, (x0 - 60.0) / FT]
    csv.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                   + "".join(f"q{k},{x:.4f},{(y0 + 20.0) / FT:.4f},0,{(x0 + 40.0) / FT:.4f},"
                             f"{(y0 + 20.0) / FT:.4f},0\n" for k, x in enumerate(xs)))
    res = tmp_path / "r.jsonl"
    r = runner.invoke(_cli(), ["batch", str(csv), "--terrain", str(autzen_npz), "--out", str(res),
                               "--query-units", "crs"])
    assert r.exit_code in (0, 1), r.output  # planning failures are records (docs/batch.md)
    recs = [json.loads(line) for line in res.read_text().splitlines()[1:]]
    assert [d["status"] for d in recs] == ["START_OUTSIDE_MAP"] * 2
    assert np.allclose([d["start"][0] for d in recs], np.array(xs) * FT, atol=1e-4)
    assert np.allclose([d["goal"][1] for d in recs], y0 + 20.0, atol=1e-4)
    r = runner.invoke(_cli(), ["batch", str(csv), "--terrain", str(autzen_npz), "--out",
                               str(tmp_path / "x.jsonl"), "--query-units", "furlongs"])
    assert r.exit_code == 2 and "unknown units" in r.output
