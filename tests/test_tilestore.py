"""The tiled terrain store (adp_ti.io.tilestore), ingest into it (adp_ti.io.store_ingest,
``adp-ti ingest --store``) and the layer code it relies on (adp_ti.io.layers: the
quicker exact filters, against the implementation they replaced)."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from adp_ti.errors import ConfigError, DegenerateInput, PointCloudReadError
from adp_ti.io import layers
from adp_ti.io.tilestore import (MANIFEST, TILE_DTYPE, TileStoreSource, TileStoreWriter,
                                 read_manifest, store_from_source)
from adp_ti.model.terrain import FILLED, MEASURED, UNKNOWN, Terrain
from adp_ti.model.tiles import ArraySource, TileSource, Window

LAYERS = ("elevation", "valid", "obstacles", "uncertainty")


def _terrain(H=150, W=170, seed=0):
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.arange(W) * 0.5, np.arange(H) * 0.5)
    E = (np.sin(X / 7.0) * np.cos(Y / 5.0) + 0.01 * X).astype(np.float32)
    valid = np.full((H, W), MEASURED, dtype=np.uint8)
    valid[rng.random((H, W)) < 0.1] = FILLED
    unk = rng.random((H, W)) < 0.05
    valid[unk] = UNKNOWN
    E[unk] = np.nan
    return Terrain(elevation=E, resolution_m=0.5, origin_m=(1000.0, 2000.0),
                   obstacles=(rng.random((H, W)) < 0.03) & ~unk,
                   uncertainty=np.where(unk, 1.0, rng.random((H, W)) * 0.5).astype(np.float32),
                   valid=valid, name="t")


def _same(win, ref, s=(slice(None), slice(None))):
    return [k for k in LAYERS
            if not np.array_equal(getattr(win, k), getattr(ref, k)[s], equal_nan=True)]


def test_windows_in_any_order_make_the_same_store(tmp_path):
    T = _terrain()
    src = ArraySource(T)
    H, W = T.shape
    rng = np.random.default_rng(1)
    # unaligned, overlapping windows in random order that cover the map
    cuts_i = sorted({0, H, *rng.integers(1, H, 4).tolist()})
    cuts_j = sorted({0, W, *rng.integers(1, W, 4).tolist()})
    wins = [(a, b, c, d) for a, b in zip(cuts_i, cuts_i[1:]) for c, d in zip(cuts_j, cuts_j[1:])]
    rng.shuffle(wins)
    with TileStoreWriter(tmp_path / "s", src.info, tile=32) as wr:
        for a, b, c, d in wins:
            wr.write(a, c, src.read(a, b, c, d))
        wr.write(10, 20, src.read(10, 50, 20, 90))  # rewriting a part changes nothing
    st = TileStoreSource(tmp_path / "s")
    assert isinstance(st, TileSource)
    assert st.info.shape == T.shape and st.info.origin_m == T.origin_m
    assert st.info.resolution_m == 0.5 and st.info.name == "t" and st.tile == 32
    assert st.tiles_present() == math.ceil(H / 32) * math.ceil(W / 32)
    assert not _same(st.read(0, H, 0, W), T)
    for _ in range(10):
        i0, j0 = int(rng.integers(0, H - 1)), int(rng.integers(0, W - 1))
        i1, j1 = int(rng.integers(i0 + 1, H + 1)), int(rng.integers(j0 + 1, W + 1))
        assert not _same(st.read(i0, i1, j0, j1), T, (slice(i0, i1), slice(j0, j1)))


def test_manifest_fields_and_tiles_on_disk(tmp_path):
    T = _terrain(40, 70)
    src = ArraySource(T)
    with TileStoreWriter(tmp_path / "s", src.info, tile=32) as wr:
        wr.write(0, 0, src.read(0, 40, 0, 70))
    man = json.loads((tmp_path / "s" / MANIFEST).read_text())
    assert man["format"] == "adp-ti-tilestore" and man["version"] == 1 and man["complete"]
    assert man["shape"] == [40, 70] and man["tile"] == 32 and man["tiles"] == [2, 3]
    assert man["layers"] == {"elevation": "<f4", "valid": "|u1", "obstacles": "|b1",
                             "uncertainty": "<f4"}
    t = np.load(tmp_path / "s" / "tiles" / "r1_c2.npy", mmap_mode="r")
    assert t.dtype == TILE_DTYPE and t.shape == (40 - 32, 70 - 64)  # edge tiles are cropped
    assert np.array_equal(t["elevation"], T.elevation[32:, 64:], equal_nan=True)
    assert not list((tmp_path / "s" / "tiles").glob("*.tmp"))


def test_tiles_never_written_read_unknown_and_an_unfinished_store_is_refused(tmp_path):
    T = _terrain(100, 100)
    src = ArraySource(T)
    wr = TileStoreWriter(tmp_path / "s", src.info, tile=32)
    wr.write(0, 0, src.read(0, 40, 0, 40))  # tile (0, 0) whole, three tiles in part
    # the writer "crashed": the manifest still says incomplete
    with pytest.raises(PointCloudReadError) as e:
        TileStoreSource(tmp_path / "s")
    assert "incomplete" in str(e.value) and "\n" not in str(e.value)
    st = TileStoreSource(tmp_path / "s", allow_incomplete=True)
    w = st.read(0, 100, 0, 100)
    assert not _same(Window(w.elevation[:40, :40], w.valid[:40, :40], w.obstacles[:40, :40],
                            w.uncertainty[:40, :40]), T, (slice(0, 40), slice(0, 40)))
    # the rest of the partly written tiles, and tiles never written, are UNKNOWN
    assert (w.valid[40:, :] == UNKNOWN).all() and (w.valid[:, 40:] == UNKNOWN).all()
    assert np.isnan(w.elevation[64:, 64:]).all() and (w.uncertainty[64:, 64:] == 1).all()
    assert not w.obstacles[40:, 40:].any()
    assert st.tiles_present() == 4
    wr.close()
    assert TileStoreSource(tmp_path / "s").complete


def test_store_errors_are_typed_one_liners(tmp_path):
    T = _terrain(40, 40)
    src = ArraySource(T)
    for bad in (tmp_path / "nothing", tmp_path):
        with pytest.raises(PointCloudReadError) as e:
            TileStoreSource(bad)
        assert "\n" not in str(e.value) and "adp-ti ingest" in str(e.value)
    with TileStoreWriter(tmp_path / "s", src.info, tile=16) as wr:
        wr.write(0, 0, src.read(0, 40, 0, 40))
        with pytest.raises(ConfigError, match="not inside"):
            wr.write(30, 30, src.read(0, 20, 0, 20))
    with pytest.raises(ConfigError, match="already holds a tile store"):
        TileStoreWriter(tmp_path / "s", src.info, tile=16)
    TileStoreWriter(tmp_path / "s", src.info, tile=16, overwrite=True).close()
    assert TileStoreSource(tmp_path / "s").tiles_present() == 0
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.txt").write_text("x")
    with pytest.raises(ConfigError, match="not empty"):
        TileStoreWriter(tmp_path / "junk", src.info)
    with pytest.raises(ConfigError, match="tile must be"):
        TileStoreWriter(tmp_path / "t", src.info, tile=3)
    m = tmp_path / "s" / MANIFEST
    man = json.loads(m.read_text())
    m.write_text(json.dumps({**man, "version": 99}))
    with pytest.raises(PointCloudReadError, match="version 99"):
        read_manifest(tmp_path / "s")
    m.write_text("{")
    with pytest.raises(PointCloudReadError, match="JSON"):
        TileStoreSource(tmp_path / "s")
    st = tmp_path / "s2"
    with TileStoreWriter(st, src.info, tile=16) as wr:
        wr.write(0, 0, src.read(0, 40, 0, 40))
    np.save(st / "tiles" / "r0_c0.npy", np.zeros((16, 16)))
    with pytest.raises(PointCloudReadError, match="dtype"):
        TileStoreSource(st).read(0, 5, 0, 5)
    with pytest.raises(ConfigError, match="not inside the map"):
        TileStoreSource(st).read(0, 41, 0, 5)


def test_store_spec_and_open_source(tmp_path):
    from adp_ti.io.dem_source import open_source

    T = _terrain(50, 60)
    st = store_from_source(ArraySource(T), tmp_path / "s", tile=16, progress=False)
    again = open_source(st.spec())
    assert isinstance(again, TileStoreSource) and not _same(again.read(0, 50, 0, 60), T)
    assert isinstance(open_source(tmp_path / "s"), TileStoreSource)
    import pickle

    assert not _same(pickle.loads(pickle.dumps(st)).read(3, 40, 5, 60), T, (slice(3, 40), slice(5, 60)))


# -- ingest into a store ----------------------------------------------------------------


@pytest.fixture(scope="module")
def las_file(tmp_path_factory):
    pytest.importorskip("laspy")
    from adp_ti.bench import terrain_data as td

    from adp_ti.io import write_las_chunks

    d = tmp_path_factory.mktemp("las")
    x0, y0 = td.ORIGIN_M[0] + 200.0, td.ORIGIN_M[1]  # a lattice cell with an obstacle block
    pts = np.concatenate(list(td.las_chunks(124_000, (110, 80), (x0, y0), seed=3)))
    # a 15 m x 12 m gap: cells farther than the fill reach from data (nearest-cell values)
    gap = (pts[:, 0] > x0 + 10) & (pts[:, 0] < x0 + 25) & (pts[:, 1] > y0 + 5) & (pts[:, 1] < y0 + 17)
    pts = pts[~gap][:120_000]
    return write_las_chunks(d / "p.las", [pts], offset=(x0, y0, 0.0), epsg=32610)


@pytest.mark.parametrize("kw", [dict(band_rows=33), dict(band_rows=48, obstacle_min_points=2),
                                dict(band_rows=1000, statistic="mean"), dict(band_mb=2)])
def test_las_streamed_into_a_store_equals_the_whole_map(las_file, tmp_path, kw):
    from adp_ti.io import terrain_from_las_streamed
    from adp_ti.io.store_ingest import las_to_store

    kw = dict(kw)
    band = {k: kw.pop(k) for k in ("band_rows", "band_mb") if k in kw}
    opts = dict(max_object_m=4.0, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        T, _ = terrain_from_las_streamed(las_file, 0.5, progress=False, **opts)
    assert T.obstacles.any() and (T.valid == FILLED).any()
    st, rep = las_to_store(las_file, tmp_path / "s", 0.5, tile=32, progress=False, **band, **opts)
    meta = st.info.metadata["ingest"]
    rows, cols = meta["band_rows"], meta["band_cols"]
    H, W = T.shape
    if "band_rows" in band:  # rounded up to pooled cells (2 at 0.5 m), or to whole tiles
        assert band["band_rows"] <= rows < band["band_rows"] + 32 and cols == W
    else:  # a tiny budget: square blocks, the map cut both ways
        assert rows == cols == 128 and cols < W
    assert meta["bands"] == math.ceil(H / rows) * math.ceil(W / cols) and meta["halo_cells"] > 0
    if kw.get("obstacle_min_points", 1) == 1 and meta["bands"] > 2:
        # blocks near the gap took the full halo, the others the small one
        assert meta["blocks_small_halo"] > 0 and meta["blocks_full_halo"] > 0
    assert meta["points_gridded"] == rep.points_kept == 120_000
    assert st.info.shape == T.shape and st.info.origin_m == T.origin_m
    assert st.info.crs_wkt is not None and "UTM zone 10N" in st.info.crs_wkt
    assert not _same(st.read(0, T.shape[0], 0, T.shape[1]), T)
    assert not list(st.path.glob(".keys_*"))  # the temporary key files are gone


def test_las_into_a_store_refuses_what_cannot_be_streamed(las_file, tmp_path):
    from adp_ti.io.store_ingest import las_to_store

    with pytest.raises(ConfigError, match="in memory"):
        las_to_store(las_file, tmp_path / "s", 0.5, voxel_m=1.0)
    with pytest.raises(DegenerateInput, match="filtered out"):
        las_to_store(las_file, tmp_path / "s2", 0.5, classes=[9], progress=False)
    with pytest.raises(ConfigError, match="band_mb"):
        las_to_store(las_file, tmp_path / "s3", 0.5, band_mb=0)


@pytest.fixture(scope="module")
def dem_file(tmp_path_factory):
    pytest.importorskip("rasterio")
    from adp_ti.bench import terrain_data as td

    d = tmp_path_factory.mktemp("dem")
    return td.write_dem(d / "d.tif", (300, 260), 1.0, block=64, holes=True)


@pytest.mark.parametrize("workers", [1, 2])
def test_dem_into_a_store_equals_terrain_from_dem(dem_file, tmp_path, workers):
    from adp_ti.io import terrain_from_dem
    from adp_ti.io.store_ingest import dem_to_store

    T = terrain_from_dem(dem_file, max_object_m=6.0)
    st = dem_to_store(dem_file, tmp_path / "s", tile=64, compute_block=128, workers=workers,
                      progress=False, max_object_m=6.0)
    assert st.tiles_present() == 5 * 5
    assert st.info.crs_wkt and st.info.metadata["ingest"]["workers"] == workers
    assert not _same(st.read(0, 300, 0, 260), T)


def test_cli_ingest_into_a_store(dem_file, las_file, tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app
    from adp_ti.io import terrain_from_dem

    runner = CliRunner()
    r = runner.invoke(app, ["ingest", str(dem_file), "--out", str(tmp_path / "ds"), "--tile", "128",
                            "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert "store" in r.output and "M cells/s" in r.output
    st = TileStoreSource(tmp_path / "ds")
    assert st.tile == 128 and not _same(st.read(0, 300, 0, 260), terrain_from_dem(dem_file))
    r = runner.invoke(app, ["ingest", str(las_file), "--store", str(tmp_path / "ls"), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["ingest"]["points_gridded"] == 120_000 and d["tile"] == 512
    r = runner.invoke(app, ["ingest", str(dem_file), "--store", str(tmp_path / "ds")])
    assert r.exit_code != 0 and "already holds a tile store" in r.output
    r = runner.invoke(app, ["ingest", str(dem_file), "--store", str(tmp_path / "x"), "--out",
                            str(tmp_path / "y.npz")])
    assert r.exit_code != 0 and "not both" in r.output


# -- the layer code: quicker, local, the same results -------------------------------------


def _old_fill_levels(E, measured, max_half):
    """The hole fill as it was (uniform_filter around a global reference, one feature
    transform over the whole map): the reference for the new one."""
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
    _, (ii, jj) = ndimage.distance_transform_edt(level < 0, return_indices=True)
    rest = level < 0
    out[rest] = out[ii[rest], jj[rest]]
    level[rest] = max_half + 1
    return out, level


@pytest.mark.parametrize("w", [3, 5, 9, 17, 33, 41, 7, 1])
def test_opening_equals_scipy_grey_opening(w):
    from scipy import ndimage

    rng = np.random.default_rng(w)
    # (300, 41) and (530, 17): taller than two strips, so the strip-wise runs are used
    for shape in ((37, 53), (5, 90), (64, 3), (300, 41), (530, 17)):
        a = rng.normal(size=shape).astype(np.float32)
        a[rng.random(shape) < 0.05] = np.inf
        assert np.array_equal(layers._opening(a, w),
                              ndimage.grey_opening(a, size=(w, w), mode="nearest"))


def test_box_sums_gathered_and_sliced_agree_bit_for_bit():
    rng = np.random.default_rng(0)
    H, W, pad = 40, 50, 4
    E = rng.normal(100.0, 5.0, (H, W))
    M = rng.random((H, W)) < 0.7
    Ep = np.zeros((H + 2 * pad, W + 2 * pad))
    Ep[pad:-pad, pad:-pad] = np.where(M, E, 0.0)
    Mp = np.zeros(Ep.shape, dtype=np.int32)
    Mp[pad:-pad, pad:-pad] = M
    ii, jj = np.nonzero(~M)
    for h in (1, 2, 4):
        s, c = layers._box_sums(Ep, Mp, pad, h, (ii, jj))
        S, C = layers._box_sums(Ep, Mp, pad, h, None)
        assert np.array_equal(s, S[ii, jj]) and np.array_equal(c, C[ii, jj])
        ref_c = np.array([M[max(0, i - h):i + h + 1, max(0, j - h):j + h + 1].sum() for i, j in zip(ii, jj)])
        assert np.array_equal(c, ref_c)


def test_new_fill_equals_the_old_within_one_float32_step():
    from adp_ti.bench import terrain_data as td

    x0, y0 = td.ORIGIN_M
    a = td._punch(td.dem_window(x0, y0 + 300, 1.0, 300, 280), 0, 0, np.nan).astype(np.float64)
    a[50:80, 100:160] = np.nan  # a hole beyond the fill: nearest-cell values
    meas = np.isfinite(a)
    new, lv_new = layers._fill_levels(a, meas, 3)
    old, lv_old = _old_fill_levels(a, meas, 3)
    assert np.array_equal(lv_new, lv_old)
    assert (lv_new == 4).any() and (lv_new == 2).any()
    assert np.array_equal(new[meas], old[meas])
    f = lv_new >= 1  # box-filled, and nearest-cell values copied from them
    n32, o32 = new[f].astype(np.float32), old[f].astype(np.float32)
    assert np.all(np.abs(n32 - o32) <= np.spacing(np.abs(o32)))  # one float32 step at most
    assert np.allclose(new[f], old[f], rtol=0, atol=1e-9)


def test_nearest_fill_by_region_picks_what_one_whole_map_transform_picks():
    from scipy import ndimage

    rng = np.random.default_rng(4)
    H, W = 220, 260
    rest = np.zeros((H, W), bool)
    for _ in range(40):  # holes of all sizes, some merging, some on the edges
        i, j, r = int(rng.integers(0, H)), int(rng.integers(0, W)), int(rng.integers(1, 15))
        rest[max(0, i - r):i + r, max(0, j - 2 * r):j + r] = True
    vals = rng.normal(size=(H, W))
    out = np.where(rest, np.nan, vals)
    level = np.where(rest, -1, 0).astype(np.int32)
    layers._nearest_fill(out, level, rest, 7)
    _, (ii, jj) = ndimage.distance_transform_edt(rest, return_indices=True)
    assert np.array_equal(out[rest], vals[ii[rest], jj[rest]])
    assert (level[rest] == 7).all() and (level[~rest] == 0).all()
    out2 = np.where(rest, np.nan, vals)
    old_n = layers.NEAREST_FILL_REGIONS
    try:  # the common-box form (many regions) picks the same
        layers.NEAREST_FILL_REGIONS = 1
        layers._nearest_fill(out2, level.copy(), rest, 7)
    finally:
        layers.NEAREST_FILL_REGIONS = old_n
    assert np.array_equal(out2, out, equal_nan=True)


def test_build_layers_keeps_the_obstacles_and_codes_of_the_old_code():
    """valid, uncertainty and obstacles equal those of the replaced implementation (old
    fill, scipy openings, unbounded region test) on a map whose non-ground regions are all
    smaller than the region limit."""
    from scipy import ndimage

    from adp_ti.bench import terrain_data as td

    x0, y0 = td.ORIGIN_M
    a = td._punch(td.dem_window(x0 + 200, y0 + 300, 0.5, 400, 380), 0, 0, np.nan)
    E = a[::-1].astype(np.float64)
    kw = dict(fill_holes=True, max_fill_m=None, vehicle=None, obstacle_m=None, ground_slope=0.3,
              dh_max_m=2.5, max_object_m=20.0, sigma_ref_m=1.0, density_ref=0.0)
    elev, valid, obst, U, _ = layers.build_layers(E, None, None, 0.5, **kw)
    meas = np.isfinite(E)
    E_all, lv = _old_fill_levels(E, meas, 4)
    known = (lv >= 0) & (lv <= 4)
    thr, climb = 0.3, math.tan(layers.Vehicle().max_pitch_rad)
    f, windows = layers.pmf_windows(0.5, 20.0)
    H, W = E.shape
    pad = np.pad(E_all.astype(np.float32), ((0, -H % f), (0, -W % f)), mode="edge")
    prev = pad.reshape(pad.shape[0] // f, f, pad.shape[1] // f, f).min(axis=(1, 3))
    ng = np.zeros(prev.shape, bool)
    w_prev = None
    for w in windows:
        op = ndimage.grey_opening(prev, size=(w, w), mode="nearest")
        dh = thr if w_prev is None else min(2.5, thr + 0.3 * (w - w_prev) * 0.5 * f)
        ng |= (prev - op) > dh
        prev, w_prev = op, w
    up = lambda x: np.repeat(np.repeat(x, f, 0), f, 1)[:H, :W]  # noqa: E731
    old_obst = layers._obstacles(E_all, known, 0.5, thr, climb, (up(ng), up(prev)), None, None)
    assert obst.sum() > 50 and np.array_equal(obst, old_obst)
    assert np.array_equal(valid == UNKNOWN, ~known)
    assert np.array_equal(valid == MEASURED, meas)
    ref_U = layers._uncertainty(valid, None, None, lv, 4, 1.0, 0.0)
    assert np.array_equal(U, ref_U)


@pytest.mark.slow
def test_dem_ingest_throughput_is_reported(dem_file, tmp_path):
    from adp_ti.io.store_ingest import dem_to_store

    st = dem_to_store(dem_file, tmp_path / "s", tile=64, workers=1, progress=False)
    assert st.cells_per_s > 0 and st.ingest_s > 0


@pytest.mark.slow
def test_bench_store_prints_its_figures(tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app

    r = CliRunner().invoke(app, ["bench", "store", "--points", "30000", "--dem-side", "300", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output[r.output.index("{"):])
    assert d["las_points"] == 30000 and d["las_store_s"] > 0 and d["las_store_peak_rss_bytes"] > 0
    assert d["dem_cells"] == 90000 and d["dem_store_mcells_per_s"] > 0


def test_a_tile_write_that_dies_leaves_the_old_tile(tmp_path, monkeypatch):
    T = _terrain(64, 64)
    src = ArraySource(T)
    with TileStoreWriter(tmp_path / "s", src.info, tile=32) as wr:
        wr.write(0, 0, src.read(0, 64, 0, 64))
    before = np.load(tmp_path / "s" / "tiles" / "r0_c0.npy")

    def dying_save(fh, arr, allow_pickle=False):
        fh.write(b"\x93NUMPY half a tile")
        raise OSError("disk full")

    monkeypatch.setattr(np, "save", dying_save)
    other = Window(np.zeros((32, 32), np.float32), np.full((32, 32), MEASURED, np.uint8),
                   np.ones((32, 32), bool), np.zeros((32, 32), np.float32))
    with pytest.raises(OSError, match="disk full"):
        TileStoreWriter.attach(tmp_path / "s").write(0, 0, other)
    monkeypatch.undo()
    after = np.load(tmp_path / "s" / "tiles" / "r0_c0.npy")
    assert before.tobytes() == after.tobytes()
    assert not [f for f in (tmp_path / "s" / "tiles").iterdir() if f.suffix != ".npy"]
    assert not _same(TileStoreSource(tmp_path / "s").read(0, 64, 0, 64), T)
