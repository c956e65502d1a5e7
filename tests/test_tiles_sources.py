"""Windowed terrain sources (adp_ti.io.dem_source, adp_ti.io.copc) against the whole-map
ingestion: every cell of every window equals terrain_from_dem / the streamed LAS path."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest

rasterio = pytest.importorskip("rasterio")

from adp_ti.bench import terrain_data as td  # noqa: E402
from adp_ti.errors import ConfigError, DegenerateInput, PointCloudReadError  # noqa: E402
from adp_ti.io import terrain_from_dem, terrain_from_las_streamed, write_las_chunks  # noqa: E402
from adp_ti.io.dem_source import DemSource, open_source  # noqa: E402
from adp_ti.model.terrain import FILLED, MEASURED, UNKNOWN  # noqa: E402
from adp_ti.model.tiles import TileSource  # noqa: E402

LAYERS = ("elevation", "valid", "obstacles", "uncertainty")
#: small filters, so the halo (~70 cells at 1 m) is well inside the test maps
SMALL = dict(max_object_m=8.0)


def _same(win, terrain, s=(slice(None), slice(None))):
    """Names of the layers where ``win`` differs from ``terrain[s]`` (NaN == NaN)."""
    return [k for k in LAYERS
            if not np.array_equal(getattr(win, k), getattr(terrain, k)[s], equal_nan=True)]


def _windows(H, W, B, rng, n=12):
    """Windows across compute-block seams, on the map's edges, and random ones."""
    out = [(0, H, 0, W), (B - 3, B + 5, B - 7, B + 2), (0, 1, 0, 1), (H - 1, H, W - 1, W),
           (B - 1, 2 * B + 1, 0, W)]
    for _ in range(n):
        i0, j0 = int(rng.integers(0, H - 1)), int(rng.integers(0, W - 1))
        out.append((i0, int(rng.integers(i0 + 1, H + 1)), j0, int(rng.integers(j0 + 1, W + 1))))
    return [w for w in out if 0 <= w[0] < w[1] <= H and 0 <= w[2] < w[3] <= W]


def _write(path, arr, transform, crs="EPSG:32610", nodata=-9999.0):
    arr = np.asarray(arr, dtype=np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=arr.shape[0], width=arr.shape[1],
                       count=1, dtype="float32", transform=transform, crs=crs,
                       nodata=nodata) as ds:
        ds.write(arr, 1)
    return path


def _hilly(H=260, W=230, res=1.0, holes=True):
    """North-up pixels of the synthetic surface with nodata holes (row 0 north)."""
    x0, y0 = td.ORIGIN_M
    a = td.dem_window(x0, y0 + H * res, res, H, W)
    if holes:
        a = td._punch(a, 0, 0, -9999.0)
        a[100:112, 40:75] = -9999.0  # a hole wider than the fill reach (nearest-cell values)
    return a


@pytest.fixture(scope="module")
def hilly_tif(tmp_path_factory):
    d = tmp_path_factory.mktemp("dem")
    return td.write_dem(d / "hilly.tif", (260, 230), 1.0, block=64, holes=True)


def test_dem_source_is_a_tile_source_and_reads_no_pixels_when_opened(hilly_tif):
    src = DemSource(hilly_tif, **SMALL)
    assert isinstance(src, TileSource)
    assert src.info.shape == (260, 230) and src.info.resolution_m == 1.0
    assert src.info.origin_m == td.ORIGIN_M and "UTM zone 10N" in src.info.crs_wkt
    assert src.info.block == 64 and src.info.unit_m == 1.0
    assert src._ds is None and not src._cache  # geometry only


@pytest.mark.parametrize("block", [64, 100])
def test_dem_windows_equal_the_whole_map(hilly_tif, block):
    T = terrain_from_dem(hilly_tif, **SMALL)
    assert (T.valid == FILLED).any() and (T.valid == UNKNOWN).any() and T.obstacles.any()
    src = DemSource(hilly_tif, compute_block=block, cache_blocks=2, **SMALL)
    assert src.halo < block * 2  # the seams are real: blocks see only part of the map
    rng = np.random.default_rng(block)
    for i0, i1, j0, j1 in _windows(*T.shape, src.compute_block, rng):
        win = src.read(i0, i1, j0, j1)
        assert win.elevation.dtype == np.float32 and win.valid.dtype == np.uint8
        assert not _same(win, T, (slice(i0, i1), slice(j0, j1))), (i0, i1, j0, j1)
    # blocks near far holes took the full halo, the others the small one: both were used
    assert src.blocks_small > 0 and src.blocks_full > 0 and src.halo_small < src.halo


def test_a_cell_reads_the_same_whatever_window_holds_it(hilly_tif):
    src = DemSource(hilly_tif, compute_block=64, cache_blocks=1, **SMALL)
    whole = src.read(0, 260, 0, 230)
    rng = np.random.default_rng(7)
    for i0, i1, j0, j1 in _windows(260, 230, 64, rng, n=20):
        src.close()  # nothing cached: every window is computed afresh
        win = src.read(i0, i1, j0, j1)
        for k in LAYERS:
            assert np.array_equal(getattr(win, k), getattr(whole, k)[i0:i1, j0:j1], equal_nan=True), k


@pytest.mark.parametrize("layout", ["south_up", "east_to_west", "transposed", "transposed_flipped"])
def test_axis_aligned_transforms_read_like_terrain_from_dem(tmp_path, layout):
    from rasterio.transform import Affine

    north = _hilly(150, 170)  # row 0 north, column 0 west
    x0, y0 = td.ORIGIN_M
    H, W = north.shape
    if layout == "south_up":  # positive y pixel size: row 0 south
        arr, T = north[::-1], Affine(1.0, 0, x0, 0, 1.0, y0)
    elif layout == "east_to_west":  # negative x pixel size: column 0 east
        arr, T = north[:, ::-1], Affine(-1.0, 0, x0 + W, 0, -1.0, y0 + H)
    elif layout == "transposed":  # x along the rows, y along the columns (north first)
        arr, T = north.T, Affine(0, 1.0, x0, -1.0, 0, y0 + H)
    else:  # transposed, x running east to west along the rows, y south to north
        arr, T = north[::-1, ::-1].T, Affine(0, -1.0, x0 + W, 1.0, 0, y0)
    p = _write(tmp_path / f"{layout}.tif", arr, T)
    ref = terrain_from_dem(_write(tmp_path / "ref.tif", north, Affine(1.0, 0, x0, 0, -1.0, y0 + H)),
                           **SMALL)
    Tl = terrain_from_dem(p, **SMALL)
    # the whole-map reader puts every layout in the same frame ...
    assert Tl.origin_m == ref.origin_m and Tl.shape == ref.shape
    assert not _same(Tl, ref)
    # ... and so does the windowed one
    src = DemSource(p, compute_block=64, **SMALL)
    assert src.info.origin_m == ref.origin_m and src.info.shape == ref.shape
    rng = np.random.default_rng(3)
    for i0, i1, j0, j1 in _windows(H, W, 64, rng, n=6):
        assert not _same(src.read(i0, i1, j0, j1), Tl, (slice(i0, i1), slice(j0, j1)))
    # heights are the surface's at the cell centres (measured cells)
    w = src.read(0, H, 0, W)
    ii, jj = np.nonzero(w.valid == MEASURED)
    z = td.surface_z(x0 + jj + 0.5, y0 + ii + 0.5).astype(np.float32)
    assert np.array_equal(w.elevation[ii, jj], z)


def test_feet_crs_scales_heights_and_origin(tmp_path):
    from rasterio.transform import Affine

    a = _hilly(80, 90, holes=False)
    p = _write(tmp_path / "ft.tif", a, Affine(3.0, 0, 1000.0, 0, -3.0, 2000.0), crs="EPSG:2992")
    T = terrain_from_dem(p, **SMALL)
    src = DemSource(p, compute_block=32, **SMALL)
    assert src.info.unit_m == pytest.approx(0.3048) and src.info.resolution_m == pytest.approx(3 * 0.3048)
    assert src.info.origin_m == T.origin_m
    assert not _same(src.read(0, 80, 0, 90), T)


def test_default_options_halo(tmp_path):
    """The default filters (40 m objects) need a halo of about 2.4 x 103 + 90 cells at 1 m."""
    from adp_ti.io.layers import layers_halo, pmf_windows

    f, w = pmf_windows(1.0, 40.0)
    assert f == 1 and w == [3, 5, 9, 17, 33, 41]
    h = layers_halo(1.0)
    assert 300 < h < 400
    assert layers_halo(1.0, max_object_m=0.0) < 20  # no ground filter: the fill and step only
    assert layers_halo(0.5) > layers_halo(1.0)


@pytest.mark.slow
def test_dem_windows_equal_the_whole_map_default_options(tmp_path):
    p = td.write_dem(tmp_path / "big.tif", (900, 800), 1.0, block=128, holes=True)
    T = terrain_from_dem(p)
    src = DemSource(p, compute_block=256)
    assert src.halo < 900
    rng = np.random.default_rng(11)
    for i0, i1, j0, j1 in _windows(900, 800, 256, rng, n=4):
        assert not _same(src.read(i0, i1, j0, j1), T, (slice(i0, i1), slice(j0, j1)))


def test_big_nonground_regions_stay_local_and_windows_agree(tmp_path):
    """A long gentle ridge (no step along it, 200 m, far longer than the largest object)
    with a block at one end: its non-ground region is larger than the region test's
    limit, so only its cells near the block's steps count (and windows still agree with
    the whole map)."""
    from rasterio.transform import Affine

    from adp_ti.io import layers

    H, W = 200, 260
    a = _hilly(H, W, holes=False)
    profile = np.array([0.6, 1.2, 1.8, 1.2, 0.6], dtype=np.float32)
    a[98:103, 30:230] += profile[:, None]  # a ridge 5 m wide, sides rising 0.6 m a cell
    a[94:107, 24:34] += 2.0  # a block at its west end: steps
    x0, y0 = td.ORIGIN_M
    p = _write(tmp_path / "plateau.tif", a, Affine(1.0, 0, x0, 0, -1.0, y0 + H))
    T = terrain_from_dem(p, **SMALL)
    src = DemSource(p, compute_block=64, **SMALL)
    assert not _same(src.read(0, H, 0, W), T)
    for win in ((50, 150, 100, 180), (0, 70, 0, 260), (130, 200, 20, 90)):
        i0, i1, j0, j1 = win
        assert not _same(src.read(*win), T, (slice(i0, i1), slice(j0, j1)))
    # the branch is exercised: the unbounded (global) test marks more of the plateau
    E = src.read_elevation(0, H, 0, W)
    kw = dict(fill_holes=True, max_fill_m=None, vehicle=None, obstacle_m=None, ground_slope=0.3,
              dh_max_m=2.5, max_object_m=8.0, sigma_ref_m=1.0, density_ref=0.0)
    _, valid, obst, _, _ = layers.build_layers(E, None, None, 1.0, **kw)
    known = valid != UNKNOWN
    E_all, _ = layers._fill_levels(E, np.isfinite(E), 3)
    pmf = layers._pmf_nonground(E_all, 1.0, 0.3, 0.3, 2.5, 8.0)
    glob = layers._obstacles(E_all, known, 1.0, 0.3, np.tan(layers.Vehicle().max_pitch_rad), pmf)
    assert np.array_equal(obst, T.obstacles)
    assert glob.sum() > obst.sum() and (obst & ~glob).sum() == 0


def test_mosaic_seams_keep_the_surface_and_equal_one_raster(tmp_path):
    vrt = td.write_mosaic(tmp_path / "mos", n=2, tile_shape=(90, 110), res=1.0, block=32)
    one = td.write_dem(tmp_path / "one.tif", (180, 220), 1.0, block=32)
    src = DemSource(vrt, compute_block=64, **SMALL)
    ref = DemSource(one, compute_block=64, **SMALL)
    assert src.info.shape == (180, 220) and src.info.origin_m == td.ORIGIN_M
    T = terrain_from_dem(vrt, **SMALL)
    x0, y0 = td.ORIGIN_M
    for win in ((0, 180, 0, 220), (80, 100, 100, 120), (85, 95, 0, 220), (0, 180, 105, 115)):
        i0, i1, j0, j1 = win
        w, r = src.read(*win), ref.read(*win)
        for k in LAYERS:
            assert np.array_equal(getattr(w, k), getattr(r, k), equal_nan=True), (k, win)
        assert not _same(w, T, (slice(i0, i1), slice(j0, j1)))
        ii, jj = np.mgrid[i0:i1, j0:j1]
        z = td.surface_z(x0 + jj + 0.5, y0 + ii + 0.5).astype(np.float32)
        assert np.array_equal(w.elevation, z)  # no nodata: every cell measured, the formula


def test_vrt_with_a_missing_tile_is_a_one_line_error(tmp_path):
    vrt = td.write_mosaic(tmp_path / "mos", n=2, tile_shape=(40, 50), res=1.0, block=16)
    (tmp_path / "mos" / "tile_1_0.tif").unlink()
    with pytest.raises(PointCloudReadError) as e:
        DemSource(vrt)
    msg = str(e.value)
    assert "tile_1_0.tif is missing" in msg and "\n" not in msg and "gdalbuildvrt" in msg
    with pytest.raises(PointCloudReadError):
        open_source(str(vrt))


@pytest.mark.parametrize("bad", ["crs", "resolution"])
def test_vrt_tiles_of_another_crs_or_resolution_are_refused(tmp_path, bad):
    d = tmp_path / "mos"
    d.mkdir()
    x0, y0 = td.ORIGIN_M
    a = td.write_dem(d / "a.tif", (40, 50), 1.0, (x0, y0), block=16)
    if bad == "crs":
        b = td.write_dem(d / "b.tif", (40, 50), 1.0, (x0 + 50, y0), block=16, epsg=32611)
    else:
        b = td.write_dem(d / "b.tif", (20, 25), 2.0, (x0 + 50, y0), block=16)
    vrt = td.write_vrt(d / "m.vrt", [(a, 0, 0), (b, 0, 50)], (40, 100), 1.0, (x0, y0 + 40),
                       tile_shape=(40, 50), block=16)
    with pytest.raises(PointCloudReadError) as e:
        DemSource(vrt)
    msg = str(e.value)
    assert "b.tif" in msg and "\n" not in msg
    assert ("gdalwarp -t_srs" in msg) if bad == "crs" else ("gdalwarp -tr" in msg)


def test_windows_outside_the_map_and_bad_options_are_typed_errors(hilly_tif, tmp_path):
    from rasterio.transform import Affine

    src = DemSource(hilly_tif, **SMALL)
    for win in ((-1, 5, 0, 5), (0, 261, 0, 5), (5, 5, 0, 5), (0, 5, 200, 231), (0, 5, 3, 2)):
        with pytest.raises(ConfigError) as e:
            src.read(*win)
        assert "not inside the map" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError):
        src.read(0, "x", 0, 5)
    with pytest.raises(ConfigError, match="point clouds"):
        DemSource(hilly_tif, statistic="mean")
    with pytest.raises(ConfigError, match="compute_block"):
        DemSource(hilly_tif, compute_block=3)
    with pytest.raises(ConfigError, match="resample"):
        DemSource(hilly_tif, resolution_m=2.0)
    p = _write(tmp_path / "rect.tif", _hilly(30, 30, holes=False),
               Affine(1.0, 0, 0.0, 0, -2.0, 60.0))
    with pytest.raises(ConfigError, match="non-square"):
        DemSource(p)
    with pytest.raises(PointCloudReadError):
        DemSource(tmp_path / "missing.tif")


def test_an_all_nodata_block_reads_unknown(tmp_path):
    from rasterio.transform import Affine

    a = _hilly(120, 300, holes=False)
    a[:, 150:] = -9999.0
    x0, y0 = td.ORIGIN_M
    p = _write(tmp_path / "half.tif", a, Affine(1.0, 0, x0, 0, -1.0, y0 + 120))
    src = DemSource(p, compute_block=32, max_object_m=4.0)
    w = src.read(0, 120, 250, 300)  # blocks whose halo holds no pixel
    assert (w.valid == UNKNOWN).all() and np.isnan(w.elevation).all()
    assert (w.uncertainty == 1.0).all() and not w.obstacles.any()
    T = terrain_from_dem(p, max_object_m=4.0)
    assert not _same(src.read(0, 120, 0, 300), T)


def test_spec_and_pickle_reopen_the_same_source(hilly_tif):
    src = DemSource(hilly_tif, compute_block=64, max_fill_m=4.0, **SMALL)
    a = src.read(10, 90, 20, 160)
    for again in (open_source(src.spec()), pickle.loads(pickle.dumps(src))):
        assert isinstance(again, DemSource)
        assert again.options.max_fill_m == 4.0 and again.options.max_object_m == 8.0
        b = again.read(10, 90, 20, 160)
        for k in LAYERS:
            assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True)
    assert not np.array_equal(a.valid, DemSource(hilly_tif, max_fill_m=1.0, **SMALL).read(10, 90, 20, 160).valid)


def test_open_source_dispatch_and_refusals(hilly_tif, tmp_path):
    assert isinstance(open_source(hilly_tif), DemSource)
    assert isinstance(open_source(str(hilly_tif), max_object_m=8.0), DemSource)
    (tmp_path / "x.ply").write_text("ply\n")
    with pytest.raises(ConfigError, match="cannot be opened by window"):
        open_source(tmp_path / "x.ply")
    with pytest.raises(PointCloudReadError, match="does not exist"):
        open_source(tmp_path / "nope.xyz")
    with pytest.raises(ConfigError, match="not a source spec"):
        open_source("adp-ti-source:{not json")
    with pytest.raises(ConfigError, match="unknown source kind"):
        open_source('adp-ti-source:{"kind": "zip", "path": "a"}')


# -- COPC --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cloud(tmp_path_factory):
    """The same points as a plain LAS and as a COPC (a 20 m x 40 m gap without points)."""
    pytest.importorskip("copclib")
    from adp_ti.io.copc import write_copc

    d = tmp_path_factory.mktemp("copc")
    x0, y0 = td.ORIGIN_M[0] + 200.0, td.ORIGIN_M[1]  # a lattice cell with an obstacle block
    pts = np.concatenate(list(td.las_chunks(70_000, (130, 95), (x0, y0), seed=5)))
    gap = (pts[:, 0] > x0 + 60) & (pts[:, 0] < x0 + 80) & (pts[:, 1] > y0 + 30) & (pts[:, 1] < y0 + 70)
    pts = pts[~gap]
    off = np.floor(pts.min(axis=0))
    copc = write_copc(d / "c.copc.laz", pts, epsg=32610)
    las = write_las_chunks(d / "c.las", [pts], offset=off, scale_m=0.001, epsg=32610)
    return copc, las


def test_copc_windows_equal_the_las_read_of_the_same_points(cloud):
    from adp_ti.io.copc import CopcSource

    copc, las = cloud
    kw = dict(max_object_m=4.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        T, _ = terrain_from_las_streamed(las, 0.5, progress=False, **kw)
    src = CopcSource(copc, resolution_m=0.5, compute_block=64, **kw)
    assert isinstance(src, TileSource)
    assert src.info.shape == T.shape and src.info.origin_m == T.origin_m
    assert src.info.crs_wkt and "UTM zone 10N" in src.info.crs_wkt
    assert (T.valid == UNKNOWN).any() and T.obstacles.any()
    rng = np.random.default_rng(2)
    for i0, i1, j0, j1 in _windows(*T.shape, 64, rng, n=8):
        assert not _same(src.read(i0, i1, j0, j1), T, (slice(i0, i1), slice(j0, j1))), (i0, i1, j0, j1)
    again = open_source(src.spec())
    assert isinstance(again, CopcSource)
    assert not _same(again.read(0, 40, 0, 60), T, (slice(0, 40), slice(0, 60)))
    assert isinstance(open_source(copc, resolution_m=0.5), CopcSource)
    src.read(0, 10, 0, 10)  # an open reader and a cached block do not travel
    back = pickle.loads(pickle.dumps(src))
    assert back._reader is None and not back._cache
    assert not _same(back.read(20, 70, 30, 90), T, (slice(20, 70), slice(30, 90)))


def test_copc_query_reads_only_the_block_and_its_halo(cloud, monkeypatch):
    from adp_ti.io.copc import CopcSource

    copc, _ = cloud
    src = CopcSource(copc, resolution_m=0.5, compute_block=32, max_object_m=2.0)
    asked = []
    orig = CopcSource.points

    def spy(self, *box):
        out = orig(self, *box)
        asked.append(out.shape[0])
        return out

    monkeypatch.setattr(CopcSource, "points", spy)
    src.read(0, 10, 0, 10)
    assert len(asked) == 1 and 0 < asked[0] < 70_000 / 4


def test_copc_window_without_points_unknown_or_error(cloud):
    from adp_ti.io.copc import CopcSource

    copc, _ = cloud
    # rows 100..120 (y 50..60 m) x columns 130..150 (x 65..75 m): inside the gap
    win = (100, 120, 130, 150)
    w = CopcSource(copc, resolution_m=0.5, max_object_m=4.0).read(*win)
    assert (w.valid == UNKNOWN).all() and np.isnan(w.elevation).all()
    src = CopcSource(copc, resolution_m=0.5, max_object_m=4.0, on_empty="error")
    with pytest.raises(DegenerateInput) as e:
        src.read(*win)
    assert "no point falls in the window" in str(e.value) and "\n" not in str(e.value)
    assert (src.read(0, 20, 0, 20).valid == MEASURED).any()
    with pytest.raises(ConfigError, match="on_empty"):
        CopcSource(copc, on_empty="skip")
    with pytest.raises(PointCloudReadError, match="not a COPC"):
        CopcSource(cloud[1])


def test_threads_reading_one_source_get_the_same_cells(hilly_tif):
    import concurrent.futures as cf

    T = terrain_from_dem(hilly_tif, **SMALL)
    src = DemSource(hilly_tif, compute_block=64, cache_blocks=2, **SMALL)
    wins = [(i, i + 70, j, j + 80) for i in (0, 60, 120, 180) for j in (0, 75, 150)]
    with cf.ThreadPoolExecutor(4) as ex:
        outs = list(ex.map(lambda w: src.read(*w), wins * 2))
    for (i0, i1, j0, j1), w in zip(wins * 2, outs):
        i1, j1 = min(i1, 260), min(j1, 230)
        assert not _same(w, T, (slice(i0, i1), slice(j0, j1)))


def test_non_finite_pixels_read_unknown_like_the_whole_map(tmp_path):
    from rasterio.transform import Affine

    a = _hilly(90, 100, holes=False)
    a[10:14, 20:30] = np.inf
    a[50:53, 60:62] = np.nan
    x0, y0 = td.ORIGIN_M
    p = _write(tmp_path / "inf.tif", a, Affine(1.0, 0, x0, 0, -1.0, y0 + 90), nodata=None)
    T = terrain_from_dem(p, **SMALL)
    w = DemSource(p, compute_block=32, **SMALL).read(0, 90, 0, 100)
    assert not _same(w, T) and (w.valid != MEASURED).sum() == 4 * 10 + 3 * 2
    assert np.isfinite(w.elevation[w.valid != UNKNOWN]).all()
