"""Hostile and nonsense input (issue 16): LAS headers whose counts would make laspy loop
or allocate without bound, GeoTIFFs with mirrored or transposed axes, cut or
miscounted ASCII PLY, corrupt fuzzy parameters, and nonsense arguments (NaN
resolution, zero threads, a string resolution, an infinite variance, a huge shot
distance, a boolean in a pose).  Every one ends in a typed error with a one-line
message, fast; the hostile files are built here, in tmp_path."""

from __future__ import annotations

import contextlib
import math
import random
import signal
import struct
from fractions import Fraction

import numpy as np
import pytest

from adp_ti import Terrain
from adp_ti import io as aio
from adp_ti.errors import AdpError, ConfigError, InputTooLarge, PointCloudReadError, TerrainError
from adp_ti.io.readers import check_las_header
from adp_ti.validation import is_finite, is_integer, is_real, positive_int, real_array, real_number


@contextlib.contextmanager
def within(seconds: int):
    """Fail (instead of hanging the suite) when the body runs longer than ``seconds``."""
    if not hasattr(signal, "SIGALRM"):
        yield
        return

    def _late(*_):
        raise TimeoutError(f"still running after {seconds} s (a hang on hostile input)")

    old = signal.signal(signal.SIGALRM, _late)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def one_line(exc: BaseException) -> str:
    msg = str(exc)
    assert msg and "\n" not in msg, f"not a one-line message: {msg!r}"
    return msg


# ---------------------------------------------------------------------------------------
# LAS / LAZ headers
# ---------------------------------------------------------------------------------------


def _write_las(path, version="1.2", point_format=3, n=200, compress=False, seed=0):
    laspy = pytest.importorskip("laspy")
    h = laspy.LasHeader(point_format=point_format, version=version)
    h.scales = [0.01, 0.01, 0.01]
    h.offsets = [0.0, 0.0, 0.0]
    las = laspy.LasData(h)
    rng = np.random.default_rng(seed)
    las.x = rng.random(n) * 20.0
    las.y = rng.random(n) * 20.0
    las.z = rng.random(n)
    las.classification = np.full(n, 2, np.uint8)
    try:
        las.write(str(path), do_compress=compress)
    except Exception as exc:  # noqa: BLE001 - no LAZ backend
        pytest.skip(f"cannot write {path.suffix}: {exc}")
    return path


def _patch(src, dst, offset, fmt, value):
    b = bytearray(src.read_bytes())
    struct.pack_into(fmt, b, offset, value)
    dst.write_bytes(bytes(b))
    return dst


def test_two_to_the_31_vlrs_is_refused_at_once(tmp_path):
    """laspy loops over the declared VLR count (2^31) while memory grows: the header is
    checked against the file size first."""
    ok = _write_las(tmp_path / "ok.las")
    bad = _patch(ok, tmp_path / "vlrs.las", 100, "<I", 2**31)
    for call in (lambda: aio.load_points(bad), lambda: aio.ingest(bad, 1.0),
                 lambda: aio.ingest(bad, 1.0, stream=True)):
        with within(20), pytest.raises(PointCloudReadError, match="variable-length records") as ei:
            call()
        one_line(ei.value)


@pytest.mark.parametrize("case, offset, fmt, value, match", [
    ("version", 24, "<B", 9, "LAS version 9"),
    ("header size", 94, "<H", 100, "header size"),
    ("offset to points", 96, "<I", 2**32 - 1, "offset to the point data"),
    ("point format", 104, "<B", 42, "point data format 42"),
    ("record length", 105, "<H", 5, "point records of 5 bytes"),
    ("point count", 107, "<I", 2**32 - 1, "declares 4,294,967,295 points"),
])
def test_las_header_fields_checked_against_the_file(tmp_path, case, offset, fmt, value, match):
    ok = _write_las(tmp_path / "ok.las")
    bad = _patch(ok, tmp_path / "bad.las", offset, fmt, value)
    with within(20), pytest.raises(PointCloudReadError, match=match) as ei:
        aio.load_points(bad)
    one_line(ei.value)


def test_las14_evlr_count_checked(tmp_path):
    ok = _write_las(tmp_path / "ok.las", version="1.4", point_format=6)
    size = ok.stat().st_size
    b = bytearray(ok.read_bytes())
    struct.pack_into("<QI", b, 235, size - 10, 2**31)  # EVLRs "at" the end of the file
    bad = tmp_path / "evlr.las"
    bad.write_bytes(bytes(b))
    with within(20), pytest.raises(PointCloudReadError, match="extended variable-length"):
        aio.load_points(bad)


def test_laz_chunk_table_checked(tmp_path):
    pytest.importorskip("lazrs")
    ok = _write_las(tmp_path / "ok.laz", compress=True)
    facts = check_las_header(ok)
    assert facts.compressed and facts.point_count == 200
    bad = _patch(ok, tmp_path / "table.laz", facts.offset_to_points, "<q", 2**60)
    with within(20), pytest.raises(PointCloudReadError, match="chunk table"):
        aio.load_points(bad)
    table = struct.unpack_from("<q", ok.read_bytes(), facts.offset_to_points)[0]
    bad = _patch(ok, tmp_path / "chunks.laz", table + 4, "<I", 2**32 - 1)
    with within(20), pytest.raises(PointCloudReadError, match="chunks"):
        aio.load_points(bad)


@pytest.mark.parametrize("kind", ["las12", "las14", "laz"])
def test_fuzzed_las_headers_end_fast_in_typed_errors(tmp_path, kind):
    """LASF + random bytes, and valid files with random header bytes or fields: each
    read ends (within seconds) in points or an AdpError with a one-line message."""
    if kind == "laz":
        pytest.importorskip("lazrs")
        src = _write_las(tmp_path / "src.laz", compress=True)
    elif kind == "las14":
        src = _write_las(tmp_path / "src.las", version="1.4", point_format=6)
    else:
        src = _write_las(tmp_path / "src.las")
    base = src.read_bytes()
    rng = random.Random(16)
    target = tmp_path / f"fuzz{src.suffix}"
    for _ in range(60):
        r = rng.random()
        if r < 0.3:
            b = b"LASF" + bytes(rng.randrange(256) for _ in range(rng.randint(0, 1500)))
        elif r < 0.65:
            b = bytearray(base)
            for _ in range(rng.randint(1, 6)):
                b[rng.randrange(0, min(len(b), 700))] = rng.randrange(256)
        else:
            b = bytearray(base)
            k = rng.randrange(94, 260)
            b[k:k + 4] = rng.randrange(2**32).to_bytes(4, "little")
        target.write_bytes(bytes(b))
        with within(20):
            try:
                aio.load_points(target, min_points=1)
            except AdpError as exc:
                one_line(exc)


def test_shared_tiles_pass_the_header_check(lidar_dir, tmp_path):
    laspy = pytest.importorskip("laspy")
    tiles = sorted(lidar_dir.glob("*.las"))
    if not tiles:
        pytest.skip("no LAS tiles in ../shared/data/lidar")
    for tile in tiles:
        facts = check_las_header(tile)
        with laspy.open(str(tile)) as r:
            assert facts.point_count == r.header.point_count
            assert facts.n_vlrs == len(r.header.vlrs)
        # the same tile with a hostile VLR count is refused at once
        bad = _patch(tile, tmp_path / tile.name, 100, "<I", 2**31 + 5)
        with within(20), pytest.raises(PointCloudReadError, match="variable-length records"):
            aio.load_points(bad)


# ---------------------------------------------------------------------------------------
# GeoTIFF: every axis-aligned transform
# ---------------------------------------------------------------------------------------


def _dem(tmp_path, name, transform, h=7, w=9):
    rasterio = pytest.importorskip("rasterio")
    rows, cols = np.mgrid[0:h, 0:w]
    xs, ys = transform @ (cols + 0.5, rows + 0.5)
    z = (100.0 + 0.3 * (xs - 1000.0) + 0.02 * (ys - 1980.0) ** 2).astype(np.float32)
    p = tmp_path / f"{name}.tif"
    with rasterio.open(p, "w", driver="GTiff", height=h, width=w, count=1, dtype="float32",
                       crs="EPSG:32610", transform=transform) as ds:
        ds.write(z, 1)
    return p


def _field(t: Terrain):
    x0, _, y0, _ = t.extent_m
    H, W = t.shape
    cx = x0 + (np.arange(W) + 0.5) * t.resolution_m
    cy = y0 + (np.arange(H) + 0.5) * t.resolution_m
    return 100.0 + 0.3 * (cx[None, :] - 1000.0) + 0.02 * (cy[:, None] - 1980.0) ** 2


@pytest.mark.parametrize("name, t", [
    ("north-up", (2, 0, 1000, 0, -2, 2000)),
    ("south-up", (2, 0, 1000, 0, 2, 1986)),
    ("east-to-west", (-2, 0, 1018, 0, -2, 2000)),
    ("both-mirrored", (-2, 0, 1018, 0, 2, 1986)),
    ("transposed", (0, 2, 1000, -2, 0, 2000)),
    ("transposed-mirrored", (0, -2, 1014, 2, 0, 1982)),
])
def test_dem_axis_aligned_transforms_are_not_mirrored(tmp_path, name, t):
    """A negative x pixel size used to come out mirrored east-west (only rows were
    flipped); every axis-aligned transform gives the field where it lies."""
    from rasterio.transform import Affine

    p = _dem(tmp_path, name, Affine(*t))
    terrain = aio.ingest(p, None)[0]
    assert terrain.extent_m[0] == pytest.approx(1000.0)
    np.testing.assert_allclose(terrain.elevation, _field(terrain), atol=2e-3)
    coarse = aio.ingest(p, 4.0)[0]  # resampled (bilinear) through the same axes
    x0, x1, y0, y1 = terrain.extent_m  # the same area as a north-up raster
    north_up = Affine(2, 0, x0, 0, -2, y1)
    ref = aio.ingest(_dem(tmp_path, "ref", north_up, h=round((y1 - y0) / 2),
                          w=round((x1 - x0) / 2)), 4.0)[0]
    assert coarse.shape == ref.shape
    np.testing.assert_allclose(coarse.elevation, ref.elevation, atol=1e-3)


def test_dem_rotated_transform_still_refused(tmp_path):
    from rasterio.transform import Affine

    from adp_ti.errors import DegenerateInput

    p = _dem(tmp_path, "rot", Affine(1.9, 0.3, 1000, 0.3, -1.9, 2000))
    with pytest.raises(DegenerateInput, match="rotated or sheared"):
        aio.ingest(p, None)


# ---------------------------------------------------------------------------------------
# ASCII point files: cut rows and miscounted headers
# ---------------------------------------------------------------------------------------

ROWS = "".join(f"{i}.25 {2 * i}.5 {i}.125\n" for i in range(20))


def _ply(n, body, extra_header=""):
    return ("ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
            "property float z\n%send_header\n" % (n, extra_header)) + body


def _pcd(n, body):
    return (f"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n"
            f"HEIGHT 1\nPOINTS {n}\nDATA ascii\n") + body


FORMATS = {"ply": _ply, "pcd": _pcd, "pts": lambda n, body: f"{n}\n{body}",
           "xyz": lambda n, body: body}


@pytest.mark.parametrize("ext", sorted(FORMATS))
def test_ascii_file_cut_mid_number_is_refused(tmp_path, ext):
    """The last row '19.25 38.5 19.125' cut to '19.25 38.5 19.1' was read as 19.1."""
    p = tmp_path / f"cut.{ext}"
    p.write_text(FORMATS[ext](20, ROWS[:-3]))
    with pytest.raises(PointCloudReadError, match="no line end.*truncated") as ei:
        aio.load_points(p, min_points=1)
    one_line(ei.value)
    p.write_text(FORMATS[ext](20, ROWS))  # the whole file reads
    assert aio.load_points(p, min_points=1)[-1].tolist() == [19.25, 38.5, 19.125]


def test_ascii_ply_with_more_rows_than_declared_is_refused(tmp_path):
    p = tmp_path / "fewer.ply"
    p.write_text(_ply(15, ROWS))
    with pytest.raises(PointCloudReadError, match="declares 15 data rows.*holds 20.*extra rows"):
        aio.load_points(p, min_points=1)
    # with a face element after the vertices: its rows count, one too many is refused
    faces = "element face 2\nproperty list uchar int vertex_indices\n"
    body = ROWS + "3 0 1 2\n3 1 2 3\n"
    p.write_text(_ply(20, body, faces))
    assert aio.load_points(p, min_points=1).shape == (20, 3)
    p.write_text(_ply(20, body + "3 2 3 4\n", faces))
    with pytest.raises(PointCloudReadError, match="declares 22 data rows.*holds 23"):
        aio.load_points(p, min_points=1)
    p.write_text(_ply(20, body + "\n\n", faces))  # blank lines are no rows
    assert aio.load_points(p, min_points=1).shape == (20, 3)


def test_ascii_read_is_bounded_by_the_budget(tmp_path):
    """A PLY that declares 4 vertices followed by a megabyte of rows is not read whole
    when that is over the memory budget."""
    p = tmp_path / "big.ply"
    p.write_text(_ply(4, ROWS * 2500))
    with pytest.raises(InputTooLarge, match="MiB of text"):
        aio.load_points(p, memory_budget=1_000_000, min_points=1)


# ---------------------------------------------------------------------------------------
# fuzzy parameters
# ---------------------------------------------------------------------------------------


def _corrupt(arrays, key, value):
    out = {k: np.array(v, dtype=np.float64) for k, v in arrays.items()}
    if callable(value):
        out[key] = value(out[key])
    else:
        out[key][...] = value
    return out


@pytest.mark.parametrize("key, value, match", [
    ("sigma", 0.0, "widths sigma"),
    ("sigma", -0.3, "widths sigma"),
    ("sigma", lambda a: np.where(np.arange(a.size).reshape(a.shape) == 5, 0.0, a), "widths sigma"),
    ("c", lambda a: np.where(np.arange(a.size).reshape(a.shape) == 0, 1e6, a), "centres"),
    ("w", 0.0, "every rule weight is 0"),
    ("w", -2.0, "every rule weight is -2"),
    ("w", lambda a: -np.abs(a) - 0.1, "no rule weight is > 0"),
    ("w", lambda a: np.where(np.arange(a.size).reshape(a.shape) == 7, 1e300, a), "rule weights must lie"),
])
def test_corrupt_fuzzy_parameters_are_refused_on_load(tmp_path, key, value, match):
    pytest.importorskip("torch")
    from adp_ti.weights import fuzzy as W

    arrays, meta = W.load_params()
    bad = W.save_params(tmp_path / "bad.npz", _corrupt(arrays, key, value), meta)
    with pytest.raises(ConfigError, match=match) as ei:
        W.load_params(bad)
    one_line(ei.value)
    with pytest.raises(ConfigError, match=match):
        W.load_net(bad)
    with pytest.raises(ConfigError, match=match):  # arrays handed over in memory too
        W.FuzzyWeightNet(seed=0).load_arrays(_corrupt(arrays, key, value))


def test_shipped_fuzzy_parameters_pass_the_checks():
    from adp_ti.weights import fuzzy as W

    arrays, _ = W.load_params()
    checked = W.check_params(arrays)
    for k in ("c", "sigma", "w"):
        np.testing.assert_array_equal(checked[k], arrays[k])


# ---------------------------------------------------------------------------------------
# nonsense arguments
# ---------------------------------------------------------------------------------------


def _flat(n=24, res=0.5):
    return Terrain(elevation=np.zeros((n, n)), resolution_m=res)


@pytest.mark.parametrize("res", [float("nan"), float("inf"), -1.0, 0.0, "0.5", True, None])
def test_nan_resolution_refused_whatever_the_terrain(tmp_path, res):
    p = _flat().save(tmp_path / "t.npz")
    if res is not None:
        with pytest.raises(ConfigError, match="resolution_m"):
            aio.load_terrain_any(p, resolution_m=res)
        from adp_ti.io.specs import load_terrain_spec

        for spec in (str(p), "scene:paper-low"):
            with pytest.raises(ConfigError, match="resolution_m") as ei:
                load_terrain_spec(spec, res)
            one_line(ei.value)
    assert aio.load_terrain_any(p, resolution_m=np.float32(0.5)).shape == (24, 24)


@pytest.mark.parametrize("kw", [{"threads": 0}, {"chunk_size": 0}, {"threads": True},
                                {"chunk_size": 2.0}, {"threads": -3}])
def test_plan_many_refuses_zero_threads_and_chunks_for_every_engine(kw):
    from adp_ti.batch import plan_many

    name = next(iter(kw))
    with pytest.raises(ConfigError, match=f"{name} must be an integer >= 1"):
        plan_many(_flat(), [((2, 2, 0), (8, 8, 0))], engine="local", progress=False, **kw)


def test_run_local_checks_its_callables():
    from adp_ti.batch.local import run_local

    with pytest.raises(ConfigError, match="on_result must be a callable"):
        run_local(object(), [], None)
    with pytest.raises(ConfigError, match="cancel must be a callable"):
        run_local(object(), [], lambda i, r: None, cancel=True)


def test_from_points_refuses_a_string_resolution(rng):
    pts = np.column_stack([rng.random(400) * 10, rng.random(400) * 10, rng.random(400) * 0.1])
    for res in ("0.5", True, float("nan"), [0.5]):
        with pytest.raises(ConfigError, match="resolution_m") as ei:
            aio.terrain_from_points(pts, res)
        one_line(ei.value)
    assert aio.terrain_from_points(pts, np.float64(1.0)).resolution_m == 1.0


def test_infinite_variance_refused():
    var = np.full((8, 8), 0.01)
    var[3, 3] = np.inf
    with pytest.raises(TerrainError, match="variance must be finite"):
        Terrain(elevation=np.zeros((8, 8)), resolution_m=1.0, variance=var)
    var[3, 3] = 1e39  # beyond float32's range: inf once stored
    with np.errstate(over="ignore"), pytest.raises(TerrainError, match="variance must be finite"):
        Terrain(elevation=np.zeros((8, 8)), resolution_m=1.0, variance=var)
    var[3, 3] = np.nan  # a cell without samples
    assert np.isnan(Terrain(elevation=np.zeros((8, 8)), resolution_m=1.0, variance=var).variance[3, 3])


def test_search_options_bounds_and_one_number_rule():
    from adp_ti.search.astar import SearchOptions

    with pytest.raises(ConfigError, match="shot_distance_m"):  # OverflowError before
        SearchOptions(shot_distance_m=1e300)
    for bad in ({"heading_bins": True}, {"epsilon": np.bool_(True)}, {"max_expansions": 10.0},
                {"shot_distance_m": "20"}):
        with pytest.raises(ConfigError):
            SearchOptions(**bad)
    o = SearchOptions(heading_bins=np.int64(36), epsilon=np.float32(2.0), shot_distance_m=np.int32(30))
    assert o.heading_bins == 36


@pytest.mark.parametrize("pose", [(True, 5, 0), [1.0, np.True_, 0.0], np.array([1, 5, 0], dtype=bool)])
def test_a_boolean_is_no_coordinate(pose):
    from adp_ti.batch import Query, plan_many
    from adp_ti.planner import _pose

    with pytest.raises(ConfigError, match="boolean|real numbers"):
        _pose(pose, "start")
    with pytest.raises(ConfigError, match="start"):
        Query("q", pose, (8, 8, 0))
    with pytest.raises(ConfigError):
        plan_many(_flat(), [(pose, (8, 8, 0))], progress=False)
    with pytest.raises(ConfigError, match="max_time_s"):
        Query("q", (1, 5, 0), (8, 8, 0), max_time_s=True)
    assert Query("q", (np.float32(1), np.int64(5), 0), (8, 8, 0)).start == (1.0, 5.0, 0.0)


def test_one_rule_for_numbers():
    """The shared helpers: bool and np.bool_ are never numbers, NumPy scalars always are."""
    for v in (1, 2.5, np.float32(1.5), np.int64(3), np.uint8(2), Fraction(1, 2)):
        assert is_real(v) and is_finite(v)
    for v in (True, np.bool_(False), "1", None, 1j, [1]):
        assert not is_real(v) and not is_finite(v) and not is_integer(v)
    assert not is_finite(math.inf) and is_real(math.inf) and not is_finite(np.float64("nan"))
    assert is_integer(np.int16(4)) and is_integer(7) and not is_integer(7.0)
    assert real_number(np.float32(0.25), "x") == 0.25
    assert positive_int(np.int64(3), "n") == 3
    for bad in (True, 0, 2.0, "3"):
        with pytest.raises(ConfigError, match="n must be an integer >= 1"):
            positive_int(bad, "n")
    with pytest.raises(ConfigError, match="boolean"):
        real_array([[1, 2], [True, 3]], "a")
    assert real_array(np.array([1, 2]), "a").dtype.kind == "i"
