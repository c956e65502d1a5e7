"""The adp_ti.io package: options dataclass, malformed ASCII rows, LAS headers with bad
scales, the resolution warning, and streamed LAS ingestion against the in-memory path."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from adp_ti import Terrain
from adp_ti import io as aio
from adp_ti.errors import ConfigError, PointCloudReadError
from adp_ti.io.layers import nice_resolution, point_spacing

LAYERS = ("elevation", "variance", "count", "valid", "obstacles", "uncertainty")


def _cloud(rng, n=6000, side=40.0, x0=500000.0, y0=4000000.0):
    x = x0 + rng.random(n) * side
    y = y0 + rng.random(n) * side
    z = 100.0 + 0.05 * (x - x0) + rng.normal(0.0, 0.03, n)
    box = (np.abs(x - x0 - 20) < 3) & (np.abs(y - y0 - 20) < 3)
    z[box] += 2.0
    return np.column_stack([x, y, z])


# ---------------------------------------------------------------------------------------
# options
# ---------------------------------------------------------------------------------------


def test_unknown_option_names_the_valid_ones():
    with pytest.raises(ConfigError, match="unknown ingestion option.*statistc.*valid options are"):
        aio.IngestOptions.from_kwargs(statistc="min")
    with pytest.raises(ConfigError, match="obstacle_min_points"):
        aio.IngestOptions(obstacle_min_points=0)
    with pytest.raises(ConfigError, match="ground_only"):
        aio.IngestOptions(ground_only="yes")
    with pytest.raises(ConfigError, match="class codes"):
        aio.IngestOptions(classes=[300])


def test_options_dataclass_and_keywords_agree(rng):
    pts = _cloud(rng)
    a = aio.terrain_from_points(pts, 1.0, aio.IngestOptions(statistic="min", max_object_m=0))
    b = aio.terrain_from_points(pts, 1.0, statistic="min", max_object_m=0)
    for name in LAYERS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    # keywords override the dataclass
    c = aio.terrain_from_points(pts, 1.0, aio.IngestOptions(statistic="max"), statistic="min", max_object_m=0)
    np.testing.assert_array_equal(c.elevation, a.elevation)


def test_cloud_options_are_refused_for_a_dem(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import Affine

    d = tmp_path / "d.tif"
    with rasterio.open(d, "w", driver="GTiff", height=6, width=6, count=1, dtype="float32",
                       crs="EPSG:32610", transform=Affine(1.0, 0, 0, 0, -1.0, 6)) as ds:
        ds.write(np.zeros((6, 6), np.float32), 1)
    with pytest.raises(ConfigError, match="statistic apply to point clouds"):
        aio.ingest(d, None, statistic="min")
    assert aio.ingest(d, None)[0].shape == (6, 6)


# ---------------------------------------------------------------------------------------
# malformed ASCII rows (open3d logs an error and returns shifted or garbage rows)
# ---------------------------------------------------------------------------------------

PLY_HEAD = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n")


PCD_HEAD = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
            "WIDTH 4\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n")


@pytest.mark.parametrize("ext,head,rows,what", [
    ("ply", PLY_HEAD, "0 0 0\n1 2\n3 4 5\n6 7 8\n", "line 9: 2 values where the header declares 3"),
    ("ply", PLY_HEAD, "0 0 0\n1 2 3 4\n3 4 5\n6 7 8\n", "line 9: 4 values"),
    ("ply", PLY_HEAD, "0 0 0\n1 2 x\n3 4 5\n6 7 8\n", "line 9: 'x' is not a number"),
    ("ply", PLY_HEAD, "0 0 0\n1 2 3\n3 4 5\n", "declares 4 points but the file holds 3 rows"),
    ("xyz", "", "0 0 0\n1 2\n3 4 5\n6 7 8\n", "line 2: 2 values where the rows before hold 3"),
    ("xyz", "", "0 0\n1 2\n", "line 1: 2 values, at least 3"),
    ("pts", "4\n", "0 0 0\n1 2\n3 4 5\n6 7 8\n", "line 3: 2 values"),
    ("pts", "5\n", "0 0 0\n1 2 3\n3 4 5\n6 7 8\n", "declares 5 points but the file holds 4 rows"),
    ("pcd", PCD_HEAD, "0 0 0\n1 2\n3 4 5\n6 7 8\n", "line 13: 2 values where the header declares 3"),
])
def test_malformed_ascii_row_is_a_typed_error_naming_file_and_line(tmp_path, ext, head, rows, what):
    """open3d answers these with shifted rows, garbage (1e-312) or silently dropped rows."""
    f = tmp_path / f"bad.{ext}"
    # long numbers, so that the header's size check passes and the rows are what is wrong
    f.write_text(head + re.sub(r"\b(\d)\b", lambda m: m.group(1) + "000.25", rows))
    with pytest.raises(PointCloudReadError) as e:
        aio.load_points(f)
    msg = str(e.value)
    assert str(f) in msg and what in msg, msg


def test_good_ascii_files_parse_with_extra_columns_and_other_elements(tmp_path):
    ply = tmp_path / "ok.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float y\nproperty uchar red\n"
                   "property float x\nproperty float z\nelement face 1\nproperty list uchar int "
                   "vertex_indices\nend_header\n1 255 10 100\n2 0 20 200\n3 7 30 300\n3 0 1 2\n")
    np.testing.assert_array_equal(aio.load_points(ply), [[10, 1, 100], [20, 2, 200], [30, 3, 300]])
    xyz = tmp_path / "ok.xyz"
    xyz.write_text("0 0 0 1 2 3\n\n1 1 1 4 5 6\n2 2 nan 7 8 9\n3 3 3 0 0 0\n")
    pts, rep = aio.load_points(xyz, return_report=True)
    np.testing.assert_array_equal(pts, [[0, 0, 0], [1, 1, 1], [3, 3, 3]])
    assert rep.dropped_nonfinite == 1


def test_cli_ingest_of_a_malformed_ply_exits_2_and_writes_nothing(tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app

    f = tmp_path / "bad.ply"
    f.write_text(PLY_HEAD + "0.5 0.5 0.5\n1.5 2.5\n3.5 4.5 5.5\n6.5 7.5 8.5\n")
    out = tmp_path / "t.npz"
    r = CliRunner().invoke(app, ["ingest", str(f), "--out", str(out)])
    assert r.exit_code == 2, r.output
    assert "malformed PLY data at line 9" in r.output and "Traceback" not in r.output
    assert not out.exists()


# ---------------------------------------------------------------------------------------
# LAS headers
# ---------------------------------------------------------------------------------------


def _patch_las_scale(path, axis: int, value: float):
    """Overwrite one scale factor in a LAS 1.2 header (offset 131 + 8 * axis)."""
    import struct

    with open(path, "r+b") as fh:
        fh.seek(131 + 8 * axis)
        fh.write(struct.pack("<d", value))


@pytest.mark.parametrize("axis,value", [(0, 0.0), (1, 0.0), (2, 0.0), (0, float("nan")),
                                        (2, float("inf")), (1, -0.01)])
def test_las_scale_zero_or_not_finite_is_a_typed_error(tmp_path, rng, axis, value):
    pytest.importorskip("laspy")
    f = aio.write_points(tmp_path / "s.las", _cloud(rng, 200))
    _patch_las_scale(f, axis, value)
    with pytest.raises(PointCloudReadError, match=f"{'xyz'[axis]} scale factor is .*must be a finite number > 0"):
        aio.load_points(f)
    with pytest.raises(PointCloudReadError, match="scale factor"):
        aio.terrain_from_las_streamed(f, 1.0)


def test_las_offset_not_finite_is_a_typed_error(tmp_path, rng):
    import struct

    pytest.importorskip("laspy")
    f = aio.write_points(tmp_path / "o.las", _cloud(rng, 200))
    with open(f, "r+b") as fh:
        fh.seek(155)  # x offset
        fh.write(struct.pack("<d", float("nan")))
    with pytest.raises(PointCloudReadError, match="x offset is nan"):
        aio.load_points(f)


def test_dem_with_zero_pixel_size_is_a_typed_error(tmp_path):
    pytest.importorskip("rasterio")
    d = tmp_path / "z.asc"
    d.write_text("ncols 4\nnrows 4\nxllcorner 0\nyllcorner 0\ncellsize 0\n" + "0 0 0 0\n" * 4)
    with pytest.raises(PointCloudReadError, match="pixel size is 0.0 x 0.0"):
        aio.terrain_from_dem(d)


# ---------------------------------------------------------------------------------------
# resolution far finer than the point spacing
# ---------------------------------------------------------------------------------------


def test_nice_resolution_and_spacing(rng):
    assert [nice_resolution(v) for v in (0.3, 1.0, 1.1, 1.9, 2.6, 8.0, 11.0, 0.0)] == \
        [0.3, 1.0, 1.0, 2.0, 2.5, 7.5, 10.0, 1.0]
    # 1 point per 4 m^2 on a 100 m square -> spacing 2 m
    n = 2500
    pts = np.column_stack([rng.random(n) * 100, rng.random(n) * 100, np.zeros(n)])
    t = aio.terrain_from_points(pts, 4.0)
    s, area = point_spacing(t.count, 4.0)
    assert 1.9 < s < 2.1 and 9000 < area <= 10100


def test_too_fine_resolution_warns_and_suggests_one(rng):
    n = 2500  # spacing 2 m
    pts = np.column_stack([rng.random(n) * 100, rng.random(n) * 100, rng.random(n) * 0.01])
    with pytest.warns(aio.IngestWarning, match=r"far finer than the point spacing \(about 2 m.*"
                                               r"try a resolution of 2 m"):
        t = aio.terrain_from_points(pts, 0.5)
    assert "far finer" in t.metadata["ingest"]["warnings"][0]
    assert any("warning   resolution 0.5 m" in ln for ln in aio.summary_lines(t))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = aio.terrain_from_points(pts, 2.0)  # about one point per cell: no warning
    assert t.metadata["ingest"]["warnings"] == []


def test_metre_tile_at_half_a_metre_warns(lidar_dir):
    with pytest.warns(aio.IngestWarning, match="far finer than the point spacing"):
        t, _ = aio.ingest(lidar_dir / "autzen-utm.las", 0.5)
    assert "try a resolution of" in t.metadata["ingest"]["warnings"][0]


# ---------------------------------------------------------------------------------------
# streamed LAS ingestion = in-memory ingestion
# ---------------------------------------------------------------------------------------


def _assert_same_terrain(a: Terrain, b: Terrain):
    assert a.shape == b.shape and a.origin_m == b.origin_m
    for name in LAYERS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("ext", ["las", "laz"])
@pytest.mark.parametrize("kw", [{}, {"statistic": "mean"}, {"statistic": "max", "obstacle_min_points": 2},
                                {"ground_only": True, "statistic": "median"},
                                {"bounds": (500005.0, 4000005.0, 500030.0, 4000032.5)}])
def test_streamed_equals_in_memory(tmp_path, rng, ext, kw):
    pytest.importorskip("laspy")
    pts = _cloud(rng, 20000)
    cls = rng.choice([1, 2, 2, 2, 7], size=len(pts)).astype(np.uint8)
    f = aio.write_points(tmp_path / f"c.{ext}", pts, classification=cls, epsg=32610)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", aio.IngestWarning)
        mem, rep_m = aio.ingest(f, 0.5, stream=False, chunk_points=3000, **kw)
        st, rep_s = aio.ingest(f, 0.5, stream=True, chunk_points=3000, **kw)
    _assert_same_terrain(mem, st)
    assert st.metadata["ingest"]["streamed"] and "streamed" not in mem.metadata["ingest"]
    assert rep_s.class_counts == rep_m.class_counts
    assert rep_s.points_kept == rep_m.points_kept and rep_s.dropped_noise_class == rep_m.dropped_noise_class
    for k in ("points_gridded", "dropped_outside"):
        assert st.metadata["ingest"][k] == mem.metadata["ingest"][k]


def test_streamed_in_bands_equals_in_memory(tmp_path, rng):
    pytest.importorskip("laspy")
    pts = _cloud(rng, 30000)
    f = aio.write_points(tmp_path / "b.las", pts)
    mem, _ = aio.ingest(f, 0.5, stream=False)
    st, _ = aio.terrain_from_las_streamed(f, 0.5, max_band_points=4000, chunk_points=5000)
    assert st.metadata["ingest"]["bands"] >= 7
    _assert_same_terrain(mem, st)
    assert st.metadata["ingest"]["points_gridded"] == len(pts)
    # with bounds that cut the cloud, the drop counts are those of one pass
    b = (500004.0, 4000004.0, 500030.0, 4000031.0)
    mem, _ = aio.ingest(f, 0.5, stream=False, bounds=b)
    st, _ = aio.terrain_from_las_streamed(f, 0.5, max_band_points=3000, bounds=b)
    _assert_same_terrain(mem, st)
    for k in ("points_gridded", "dropped_outside"):
        assert st.metadata["ingest"][k] == mem.metadata["ingest"][k] > 0
    with pytest.raises(ConfigError, match="obstacle_min_points > 1 needs the sort keys"):
        aio.terrain_from_las_streamed(f, 0.5, max_band_points=4000, obstacle_min_points=2)


def test_cli_ingest_stream_flag(tmp_path, rng):
    pytest.importorskip("laspy")
    from typer.testing import CliRunner

    from adp_ti.cli import app

    f = aio.write_points(tmp_path / "c.las", _cloud(rng, 8000))
    out = tmp_path / "t.npz"
    r = CliRunner().invoke(app, ["ingest", str(f), "--resolution", "1", "--out", str(out), "--stream"])
    assert r.exit_code == 0, r.output
    assert "streamed in two passes" in r.output
    streamed = Terrain.load(out)
    r = CliRunner().invoke(app, ["ingest", str(f), "--resolution", "1", "--out", str(out), "--no-stream"])
    assert r.exit_code == 0 and "streamed" not in r.output
    _assert_same_terrain(streamed, Terrain.load(out))


def test_stream_chosen_when_the_points_exceed_the_budget(tmp_path, rng):
    pytest.importorskip("laspy")
    pts = _cloud(rng, 50000)
    f = aio.write_points(tmp_path / "big.las", pts)
    # 50 k points x 32 B = 1.6 MB > 1.5 MB budget: streamed; the grid itself fits
    t, _ = aio.ingest(f, 1.0, memory_budget=1.5e6)
    assert t.metadata["ingest"]["streamed"]
    with pytest.raises(ConfigError, match="cannot be streamed"):
        aio.ingest(f, 1.0, stream=True, voxel_m=0.5)
    with pytest.raises(ConfigError, match="LAS/LAZ only"):
        aio.ingest(aio.write_points(tmp_path / "x.ply", pts[:100]), 1.0, stream=True)


# ---------------------------------------------------------------------------------------
# the ingest figure
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("aspect,layout", [(1.0, (2, 3)), (10.0, (1, 6)), (0.48, (3, 2)), (0.1, (6, 1))])
def test_figure_layout_follows_the_map_shape(aspect, layout):
    from adp_ti.plotting.ingest import MAX_FIG_H, MAX_FIG_W, panel_layout

    nr, nc, pw, fw, fh = panel_layout(aspect)
    assert (nr, nc) == layout
    assert fh <= MAX_FIG_H + 1e-9 and pw >= 0.8
    assert fw <= MAX_FIG_W + 1e-9 or pw == 0.8  # the smallest map width wins over the limit


def test_colour_bars_are_as_tall_as_their_maps(tmp_path, rng):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from adp_ti.plotting import ingest as pi

    n = 20000
    pts = np.column_stack([rng.random(n) * 20, rng.random(n) * 200, rng.normal(0, 0.02, n)])
    t = aio.terrain_from_points(pts, 0.5)
    seen = {}
    real_close = plt.close

    def keep(fig):
        seen["fig"] = fig

    plt.close = keep
    try:
        pi.plot_layers(t, tmp_path / "tall.png")
    finally:
        plt.close = real_close
    fig = seen["fig"]
    fig.canvas.draw()
    maps = fig.axes
    bars = [(a, c) for a in maps for c in a.child_axes]
    assert len(maps) == 6 and len(bars) == 5
    for a, c in bars:
        ea, ec = a.get_window_extent(), c.get_window_extent()
        assert ec.height == pytest.approx(ea.height, rel=0.02)
        assert ec.x0 > ea.x1 - 1  # beside the map, not over it
    real_close(fig)


@pytest.mark.parametrize("stat", ["min", "max", "mean", "median", "p10", 37.5])
def test_fused_cell_statistics_equal_the_readable_definitions(rng, stat):
    """Binned.fill_grids (one chunked pass) against Binned.mean_var / percentile / z_at,
    and both against a float64 NumPy loop over cells."""
    from adp_ti.io.gridding import CellGrids, bin_points, parse_statistic

    n = 40000
    pts = np.column_stack([rng.random(n) * 30, rng.random(n) * 20, rng.normal(120.0, 3.0, n)])
    pts[: n // 10, 2] += 15.0  # some tall cells
    H, W = 40, 60
    binned, _ = bin_points(pts, 0.0, 0.0, 0.5, H, W)
    kind, pct = parse_statistic(stat)
    g = CellGrids.empty(H, W)
    g.add(binned, kind, pct)
    mean, var = binned.mean_var()
    ref = {"min": binned.z_at(binned.starts), "max": binned.z_at(binned.starts + binned.counts - 1),
           "mean": mean}.get(kind)
    if ref is None:
        ref = binned.percentile(pct)
    np.testing.assert_array_equal(g.E[binned.cells], ref)
    np.testing.assert_array_equal(g.var[binned.cells], var.astype(np.float32))
    np.testing.assert_array_equal(g.count[binned.cells], binned.counts)
    # float64 reference over cells
    i, j = (pts[:, 1] // 0.5).astype(int), (pts[:, 0] // 0.5).astype(int)
    flat = i * W + j
    fn = {"min": np.min, "max": np.max, "mean": np.mean}.get(kind, lambda z: np.percentile(z, pct))
    for c in rng.choice(binned.cells, 50, replace=False):
        z = pts[flat == c, 2]
        assert g.E[c] == pytest.approx(fn(z), abs=1e-9)
        assert g.count[c] == z.size
        assert g.var[c] == pytest.approx(np.var(z, ddof=1) if z.size > 1 else 0.0, rel=1e-5, abs=1e-9)


def test_bench_ingest_prints_its_figures():
    """End to end on tiny settings (no timing is asserted)."""
    pytest.importorskip("laspy")
    from typer.testing import CliRunner

    from adp_ti.cli import app

    r = CliRunner().invoke(app, ["bench", "ingest", "-n", "20000", "--repeat", "1", "--no-file",
                                 "--stream-points", "30000"])
    assert r.exit_code == 0, r.output
    for word in ("gridding", "CPU time", "streamed", "peak RSS", "M points/s"):
        assert word in r.output, word
