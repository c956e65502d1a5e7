"""The figures say what they show: legend entries for every mark, a robust colour range,
enclosed plateaus drawn unreachable, coinciding paths told apart, print-quality sizes, and
figures for failed plans and for batch results."""

from __future__ import annotations

import math

import numpy as np
import pytest

import adp_ti
from adp_ti.model.path import Path
from adp_ti.model.vehicle import Vehicle

pytest.importorskip("matplotlib")


def _legend_texts(fig) -> list[str]:
    texts = []
    for leg in fig.legends + [a.get_legend() for a in fig.axes if a.get_legend() is not None]:
        texts += [t.get_text() for t in leg.get_texts()]
    return texts


def _png_size(path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:
        return im.size


def _terrain(hazard=True, uncertainty=True, H=60, W=40):
    unc = np.zeros((H, W), np.float32)
    if uncertainty:
        unc[30:45, 5:20] = 1.0  # a region, not speckle: outlined
    obst = np.zeros((H, W), bool)
    obst[10:14, 25:30] = True
    haz = [adp_ti.Hazard(10.0, 10.0, 2.0, 6.0)] if hazard else []
    return adp_ti.Terrain(elevation=np.zeros((H, W)), resolution_m=0.5, obstacles=obst,
                          uncertainty=unc, hazards=haz, name="synthetic")


def _path(n=40, reverse=True, x0=2.0, y0=2.0, dx=0.4, dy=0.5):
    P = np.column_stack([x0 + dx * np.arange(n), y0 + dy * np.arange(n),
                         np.full(n, math.atan2(dy, dx))])
    gear = np.ones(n, np.int8)
    if reverse:
        gear[n // 2:] = -1
    z = np.zeros(n)
    ds = np.r_[0.0, np.hypot(*np.diff(P[:, :2], axis=0).T)]
    terms = np.zeros((n, 8))
    terms[:, 2] = ds  # length only: unit cost 1
    return Path(poses=P, gear=gear, steer_rad=z.copy(), ds_m=ds, reason=np.zeros(n, np.int8),
                z_m=0.1 * np.arange(n), pitch_rad=np.radians(np.linspace(-5, 5, n)),
                roll_rad=np.radians(np.linspace(3, -3, n)), clearance_m=np.full(n, 0.28),
                forces_n=np.zeros((n, 4)), obstacle_dist_m=np.full(n, 5.0), terms=terms)


# ---------------------------------------------------------------------------------------
# plan figure
# ---------------------------------------------------------------------------------------


def test_plan_figure_legend_names_limits_clearance_reverse_and_hazards():
    from adp_ti.plotting.path import HAZARD_COST_ZONE, _plt, plan_figure

    v = Vehicle()
    fig = plan_figure(_terrain(), _path(), v, title="t")
    texts = _legend_texts(fig)
    assert any(t.startswith("vehicle limit") for t in texts)  # the red dashed lines
    assert f"ground clearance on flat ground {v.ground_clearance_m:.2f} m" in texts  # grey line
    assert "reverse gear" in texts and "path (reverse)" in texts
    assert {"hazard: cost zone", "hazard: lethal radius", "hazard point"} <= set(texts)
    assert any(t.startswith("uncertainty") for t in texts)
    # the cost-zone swatch is visible: a filled face and an opaque outline, not alpha 0.1 of both
    assert HAZARD_COST_ZONE["facecolor"][3] >= 0.12 and HAZARD_COST_ZONE["edgecolor"][3] >= 0.6
    _plt().close(fig)
    fig = plan_figure(_terrain(hazard=False), _path(reverse=False), v)
    texts = _legend_texts(fig)
    assert "reverse gear" not in texts and "hazard: cost zone" not in texts
    _plt().close(fig)


def test_plan_figure_reverse_bands_span_the_whole_panel():
    from matplotlib.collections import PolyCollection

    from adp_ti.plotting.path import _plt, plan_figure

    fig = plan_figure(_terrain(), _path(), Vehicle())
    profiles = fig.axes[2:]  # map, colour bar, then the four profiles
    for a in profiles:
        bands = [c for c in a.collections if isinstance(c, PolyCollection)]
        assert bands, a.get_ylabel()
        ys = np.concatenate([p.vertices[:, 1] for b in bands for p in b.get_paths()])
        assert ys.min() == pytest.approx(0.0) and ys.max() == pytest.approx(1.0)  # axes fraction
    _plt().close(fig)


def test_plan_figure_is_written_at_its_size(tmp_path):
    from adp_ti.plotting.path import plot_plan

    out = plot_plan(_terrain(), _path(), Vehicle(), tmp_path / "p.png")
    assert _png_size(out) == (1540, 990)  # 14 x 9 in at 110 dpi
    assert not list(tmp_path.glob("*.part"))


# ---------------------------------------------------------------------------------------
# failed plans
# ---------------------------------------------------------------------------------------


def test_failed_plan_figure_shows_start_goal_and_reason(tmp_path):
    from adp_ti.plotting.path import _plt, failed_plan_figure, plot_failed_plan

    t = _terrain()
    start, goal = (-5.0, 3.0, 0.0), (15.0, 25.0, math.pi / 2)
    fig = failed_plan_figure(t, start, goal, Vehicle(), status="START_OUTSIDE_MAP",
                             reason="the start lies outside the map")
    texts = _legend_texts(fig)
    assert {"start (arrow: heading)", "goal (arrow: heading)", "obstacle", "map boundary"} <= set(texts)
    assert "START_OUTSIDE_MAP" in fig._suptitle.get_text()
    assert "outside the map" in fig.axes[0].get_title(loc="left")
    assert fig.axes[0].get_xlim()[0] < -5.0  # widened so that the start shows
    _plt().close(fig)
    out = plot_failed_plan(t, start, goal, tmp_path / "f.png", Vehicle(), status="NO_VALID_PATH",
                           reason="no path")
    w, h = _png_size(out)
    assert w >= 900 and h >= 900


def test_plan_command_writes_a_figure_for_a_failed_plan(tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app

    out, csv, png = tmp_path / "r.json", tmp_path / "r.csv", tmp_path / "r.png"
    r = CliRunner().invoke(app, ["plan", "--terrain", "scene:paper-low", "--start", "-10,5,0",
                                 "--goal", "50,50,0", "--out", str(out), "--csv", str(csv),
                                 "--plot", str(png)])
    assert r.exit_code == 1 and out.exists() and not csv.exists()
    assert png.exists() and _png_size(png)[0] >= 900
    assert f"wrote {png}" in r.output and "not written: --csv (no path: START_OUTSIDE_MAP)" in r.output


# ---------------------------------------------------------------------------------------
# ingest figure
# ---------------------------------------------------------------------------------------


def test_robust_range_stays_below_the_outliers():
    from adp_ti.plotting.ingest import robust_range

    rng = np.random.default_rng(0)
    v = np.r_[rng.uniform(0.0, 0.05, 10_000), np.full(20, 3.0)]  # a few box-edge cells
    lo, hi, top = robust_range(v)
    assert top == pytest.approx(3.0) and hi < 0.06 and lo >= 0.0
    assert robust_range(np.full(5, 0.2))[1] > 0.2  # a flat layer still gets a range
    assert robust_range(np.array([np.nan]))[:2] == (0.0, 1.0)


def _box_terrain(half=4.0, L=60.0, seed=0):
    """A box of side 2 ``half`` standing 2 m on an L x L square of ground, gridded at
    0.5 m from about 33 points per square metre: its rim mixes ground and roof points."""
    from adp_ti.io import terrain_from_points

    rng = np.random.default_rng(seed)
    n, x0, y0 = int(33 * L * L), 500000.0, 4000000.0
    x, y = x0 + rng.random(n) * L, y0 + rng.random(n) * L
    z = 100.0 + rng.normal(0.0, 0.02, n)
    c = 0.5 * L + 0.2  # edges inside cells
    box = (np.abs(x - x0 - c) < half) & (np.abs(y - y0 - c) < half)
    z[box] += 2.0
    return terrain_from_points(np.column_stack([x, y, z]), 0.5)


def _captured_layers_figure(t, path):
    import matplotlib.pyplot as plt

    from adp_ti.plotting import ingest as pi

    seen = {}
    real_close = plt.close
    plt.close = lambda fig: seen.setdefault("fig", fig)
    try:
        pi.plot_layers(t, path)
    finally:
        plt.close = real_close
    return seen["fig"]


def test_ingest_figure_spread_colours_stop_at_the_99th_percentile(tmp_path):
    import matplotlib.pyplot as plt

    t = _box_terrain()  # an 8 m box on 60 m: its rim is 0.4 % of the cells
    sd = np.sqrt(np.maximum(t.variance[t.valid != 0], 0))
    assert sd.max() > 0.5 and np.percentile(sd, 99) < 0.1  # a few edge cells spread far more
    fig = _captured_layers_figure(t, tmp_path / "box.png")
    im = fig.axes[2].get_images()[0]
    assert im.norm.vmax == pytest.approx(np.percentile(sd, 99), rel=1e-3)
    assert im.norm.vmax < 0.2 * sd.max()  # robust: not the maximum
    lab = im.colorbar.ax.get_ylabel()
    assert "99th percentile" in lab and f"max {sd.max():.2f} m" in lab
    plt.close(fig)
    flat = t.replace(variance=np.full(t.shape, 0.01, np.float32))  # no outliers: full range
    fig = _captured_layers_figure(flat, tmp_path / "flat.png")
    assert "percentile" not in fig.axes[2].get_images()[0].colorbar.ax.get_ylabel()
    plt.close(fig)


def test_box_plateau_is_drawn_enclosed_and_unreachable(tmp_path):
    import matplotlib.pyplot as plt

    from adp_ti.plotting.path import ENCLOSED_LABEL, _plt, draw_map, enclosed_cells, map_handles

    t = _box_terrain(half=6.0, L=40.0)  # a 12 m box: ingestion marks only its rim
    enc = enclosed_cells(t)
    inner = np.s_[30:50, 30:50]  # well inside the box top (cells of 0.5 m)
    assert not t.obstacles[inner].any() and enc[inner].all()
    assert not (enc & t.obstacles).any() and not enc[:20].any() and not enc[:, :20].any()
    fig = _captured_layers_figure(t, tmp_path / "box.png")
    assert "enclosed, unreachable (hatched)" in fig.axes[4].get_title()
    plt.close(fig)
    fig, ax = _plt().subplots()
    draw_map(ax, t)
    assert ENCLOSED_LABEL in [h.get_label() for h in map_handles(ax)]
    plt.close(fig)


def test_enclosed_cells_leave_open_and_footprint_regions_alone():
    from adp_ti.plotting.path import enclosed_cells

    H = W = 40
    obst = np.zeros((H, W), bool)
    obst[10:30, 10] = obst[10:30, 29] = obst[10, 10:30] = True  # a U open at the top
    t = adp_ti.Terrain(elevation=np.zeros((H, W)), resolution_m=0.5, obstacles=obst)
    assert not enclosed_cells(t).any()
    obst[29, 10:30] = True  # closed: the inside is enclosed
    t = t.replace(obstacles=obst)
    assert enclosed_cells(t)[15:25, 15:25].all()
    # data surrounded by unknown cells (a tile's footprint): the main area is not enclosed
    valid = np.zeros((H, W), np.uint8)
    valid[3:37, 3:37] = 1
    t2 = adp_ti.Terrain(elevation=np.zeros((H, W)), resolution_m=0.5, valid=valid)
    assert not enclosed_cells(t2).any()


# ---------------------------------------------------------------------------------------
# experiment figures
# ---------------------------------------------------------------------------------------


def test_paths_figure_tells_coinciding_paths_apart_and_lists_hazards(tmp_path):
    from adp_ti.plotting import experiments as fx

    t = _terrain()
    same = _path(reverse=False)
    paths = {"A*": _path(reverse=False, dx=0.3), "ADP": same, "ADP (fuzzy)": _path(reverse=False)}
    fig = fx.paths_figure(t, paths, "pair 0")
    texts = _legend_texts(fig)
    assert "ADP (fuzzy) (same path as ADP)" in texts and "A*" in texts
    assert {"hazard: cost zone", "hazard: lethal radius", "start", "goal"} <= set(texts)
    assert any(x.startswith("uncertainty") for x in texts)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    a, b = lines["ADP"], lines["ADP (fuzzy) (same path as ADP)"]
    assert a.get_linestyle() != b.get_linestyle() and a.get_linewidth() > b.get_linewidth()
    assert b.get_zorder() > a.get_zorder()  # the narrow dashed one on top of the wide one
    fx._plt().close(fig)
    out = fx.plot_paths(t, paths, tmp_path / "paths.png")
    assert _png_size(out)[0] >= 1600  # print quality: >= 8 in at 200 dpi


def test_modes_figure_is_small_multiples_with_distinct_styles(tmp_path):
    from adp_ti.plotting import experiments as fx

    t = _terrain()
    paths = {m: _path(reverse=False, dx=0.3 + 0.02 * k) for k, m in enumerate(fx.MODES)}
    fig = fx.modes_figure(t, paths, "modes")
    maps = [a for a in fig.axes if a.get_title().split(":")[0] in fx.MODES]
    assert len(maps) == 4
    texts = _legend_texts(fig)
    assert {f"{m} path" for m in fx.MODES} <= set(texts)
    assert {"hazard: cost zone", "obstacle"} <= set(texts)
    styles = {(fx._style(m)[0], fx._style(m)[1]) for m in fx.MODES}
    assert len(styles) == 4
    fx._plt().close(fig)
    out = fx.plot_mode_paths(t, paths, tmp_path / "modes.png")
    assert _png_size(out)[0] >= 1600


def test_experiment_figures_have_readable_fonts(tmp_path):
    from matplotlib.text import Text

    from adp_ti.plotting import experiments as fx

    paths = {"A*": _path(reverse=False, dx=0.3), "ADP": _path(reverse=False)}
    fig = fx.interference_figure(_terrain(), paths, {"A*": (0.5, 0.2), "ADP": (0.9, 0.0)})
    fx.readable(fig)
    sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_text()]
    assert min(sizes) >= fx.MIN_FONT
    assert "interference point (colour of its path)" in _legend_texts(fig)
    fx._plt().close(fig)
    out = fx.plot_steering({"A*": np.zeros(40), "ADP": np.zeros(40)}, paths, tmp_path / "s.png",
                           30.0)
    assert _png_size(out)[0] >= 1600


# ---------------------------------------------------------------------------------------
# batch figure
# ---------------------------------------------------------------------------------------


def _records():
    recs = []
    for k in range(6):
        recs.append({"id": f"q{k}", "status": "SUCCESS", "time_s": 0.05 * (k + 1),
                     "start": [2.0 + k, 2.0, 0.0], "goal": [15.0, 25.0 - k, 1.0],
                     "poses": [[2.0 + k, 2.0, 0.0], [8.0, 12.0, 0.5], [15.0, 25.0 - k, 1.0]]})
    recs.append({"id": "bad", "status": "START_OUTSIDE_MAP", "time_s": 0.0001,
                 "start": [-4.0, 3.0, 0.0], "goal": [10.0, 10.0, 0.0], "poses": None})
    recs.append({"id": "slow", "status": "TIMED_OUT", "time_s": 3.0,
                 "start": [3.0, 20.0, 0.0], "goal": [18.0, 5.0, 0.0], "poses": []})
    return recs


def test_batch_figure_status_map_and_time_histogram(tmp_path):
    from adp_ti.plotting.batch import batch_figure, plot_batch_results
    from adp_ti.plotting.path import _plt

    fig = batch_figure(_terrain(), _records())
    texts = _legend_texts(fig)
    assert {"SUCCESS (6)", "START_OUTSIDE_MAP (1)", "TIMED_OUT (1)", "start", "goal"} <= set(texts)
    assert any(x.startswith("median time") for x in texts)
    ax, bx = fig.axes[0], fig.axes[-1]
    assert ax.get_xlim()[0] < -4.0  # the query outside the map shows
    assert bx.get_xlabel().startswith("planning time") and bx.get_xscale() == "log"
    assert sum(p.get_height() for p in bx.patches) == pytest.approx(8)  # every query counted
    assert "8 queries, 6 succeeded, 2 failed" in fig._suptitle.get_text()
    _plt().close(fig)
    out = plot_batch_results(_terrain(), _records(), tmp_path / "b.png")
    w, h = _png_size(out)
    assert w >= 1600 and h >= 1000


def test_batch_command_plot_option_writes_the_figure(tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app

    t = _terrain(hazard=False, uncertainty=False)
    f = t.save(tmp_path / "t.npz")
    q = tmp_path / "q.csv"
    q.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                 "a,3,3,45,12,24,60\nb,-3,3,0,12,24,0\n")
    out, png = tmp_path / "r.jsonl", tmp_path / "batch.png"
    r = CliRunner().invoke(app, ["batch", str(q), "--terrain", str(f), "--out", str(out),
                                 "--plot", str(png), "--max-time", "20"])
    assert r.exit_code == 0, r.output
    assert png.exists() and _png_size(png)[0] >= 1600 and f"wrote {png}" in r.output
    from adp_ti.batch.records import read_records

    assert sorted(d["status"] for d in read_records(out)) == ["START_OUTSIDE_MAP", "SUCCESS"]
    png.unlink()  # a re-run with nothing left to plan still draws the file's results
    r = CliRunner().invoke(app, ["batch", str(q), "--terrain", str(f), "--out", str(out),
                                 "--plot", str(png), "--max-time", "20"])
    assert r.exit_code == 0 and "nothing to do" in r.output and png.exists(), r.output
