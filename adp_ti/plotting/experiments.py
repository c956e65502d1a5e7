"""Figures of the experiments (the paper's Figs. 11-28 that apply).

Written by :func:`all_figures` from the collector of :func:`adp_ti.experiments.run_experiments`:

* ``fig_paths_<scene>``: every planner's path for the first pair over the hillshaded
  terrain with obstacles and hazard zones (Figs. 11, 16, 20);
* ``fig_cost_<scene>``: the unit cost along the normalised path position (Fig. 13);
* ``fig_interference_<scene>``: where each planner's path puts the vehicle where the model
  says it cannot be, and the pass rates (Fig. 14);
* ``fig_obstacle_hist_<scene>``: distribution of the obstacle distance of the path points
  over all pairs (Figs. 18, 22);
* ``fig_steering_<scene>``: steering angle along the first pair's paths (Figs. 19, 23);
* ``fig_3d_low``: a 3-D view of the terrain with the ADP and A* paths and the path height
  profiles (Fig. 12);
* ``fig_modes_paths`` and ``fig_modes_hist``: the four task modes' paths (Fig. 24), one
  small map per mode, and their obstacle-distance histograms (Figs. 25-28).

Figures are written at :data:`DPI` (200) and at least 8 in wide where they hold a map
(1600 px); each path has its own colour, line style and markers, and a path that equals
an earlier one says so in the legend (they would hide each other otherwise).
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np

from .path import draw_map

COLOURS = {"A*": "#1f77b4", "FMT*": "#ff7f0e", "Informed RRT*": "#9467bd", "ADP": "#d62728",
           "ADP (fuzzy)": "#2ca02c", "conveying": "#d62728", "reconnaissance": "#1f77b4",
           "sweeping": "#ff7f0e", "takeoff_landing": "#2ca02c"}
#: Line style and marker of each series, so that paths that coincide stay apart: the
#: first drawn is the widest, the later ones narrower and dashed on top of it.
STYLES = {"A*": ("-", "s", 2.2), "FMT*": ("--", "^", 2.2), "Informed RRT*": ("-.", "D", 2.2),
          "ADP": ("-", None, 4.0), "ADP (fuzzy)": ("--", "o", 1.8), "conveying": ("-", None, 4.0),
          "reconnaissance": ("--", "s", 2.8), "sweeping": ("-.", "^", 2.0),
          "takeoff_landing": (":", "o", 1.5)}


def _style(name):
    return STYLES.get(name, ("-", None, 2.0))
MODES = ("conveying", "reconnaissance", "sweeping", "takeoff_landing")
#: Print quality: 200 dpi, maps at least 8 in (1600 px) wide, no text under MIN_FONT pt.
DPI = 200
MIN_FONT = 9.0
MIN_WIDTH_IN = 8.1


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def readable(fig, min_pt: float = MIN_FONT):
    """Raise every text of ``fig`` (titles, labels, ticks, legends) to at least ``min_pt``."""
    from matplotlib.text import Text

    for t in fig.findobj(Text):
        if t.get_fontsize() < min_pt:
            t.set_fontsize(min_pt)
    for a in fig.axes:
        a.tick_params(labelsize=max(min_pt, 9.0))
    return fig


def _save(fig, path) -> FsPath:
    """Write ``fig`` cropped to its contents (0.1 in around them) but at least
    :data:`MIN_WIDTH_IN` wide (the crop widened evenly), at :data:`DPI`."""
    from matplotlib.transforms import Bbox

    plt = _plt()
    path = FsPath(path)
    readable(fig)
    place_legends_below(fig)
    bb = fig.get_tightbbox(fig.canvas.get_renderer()).padded(0.1)
    if bb.width < MIN_WIDTH_IN:
        grow = 0.5 * (MIN_WIDTH_IN - bb.width)
        bb = Bbox.from_extents(bb.x0 - grow, bb.y0, bb.x1 + grow, bb.y1)
    fig.savefig(path, dpi=DPI, bbox_inches=bb)
    plt.close(fig)
    return path


def _offset(terrain):
    """(0, 0): the experiments' maps use the map's own coordinates, absolute eastings and
    northings included, as the plan figure does (:func:`adp_ti.plotting.path.draw_map`
    tilts and thins the labels of large coordinates), so a point reads the same in both."""
    return (0.0, 0.0)


def _s(path):
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(path.poses[:, :2], axis=0).T))]


def same_as(paths: dict) -> dict:
    """{name: earlier name} for each path whose poses equal an earlier one's (to 1 mm)."""
    out, seen = {}, []
    for name, p in paths.items():
        P = np.asarray(p.poses, dtype=np.float64)
        for other, Q in seen:
            if P.shape == Q.shape and np.allclose(P[:, :2], Q[:, :2], atol=1e-3):
                out[name] = out.get(other, other)
                break
        seen.append((name, P))
    return out


def draw_series(ax, paths: dict, off, scale: float = 1.0, labels=True):
    """Each path in its own colour, line style, width and markers (:data:`STYLES`: the
    wide ones under the narrow ones, so that coinciding paths both show); a path equal to
    an earlier one says so in its label."""
    dup = same_as(paths)
    for k, (name, p) in enumerate(paths.items()):
        P = p.poses
        ls, mk, lw = _style(name)
        label = name + (f" (same path as {dup[name]})" if name in dup else "")
        ax.plot(P[:, 0] - off[0], P[:, 1] - off[1], ls=ls, lw=lw * scale,
                color=COLOURS.get(name, "k"), marker=mk, ms=5, mec="k", mew=0.5,
                markevery=(0.03 + 0.013 * k, 0.1), label=label if labels else None,
                zorder=10 - lw, solid_capstyle="butt")


def _ends(ax, P, off):
    ax.plot(P[0, 0] - off[0], P[0, 1] - off[1], "o", color="#00bfff", mec="k", ms=9, label="start",
            zorder=20)
    ax.plot(P[-1, 0] - off[0], P[-1, 1] - off[1], "*", color="#ffbf00", mec="k", ms=14,
            label="goal", zorder=20)


def _map_figure(terrain, width_in: float = 10.0):
    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    return plt.subplots(figsize=(width_in, min(width_in * aspect * 0.95 + 1.6, 14)))


def _legend_below(ax, handles, ncol=3):
    """A legend under the map; :func:`_save` moves it below the x axis' tick labels and
    label once their sizes are final, so that they never overlap."""
    leg = ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=ncol,
                    fontsize=10, frameon=False)
    leg._adp_below = True
    return leg


def place_legends_below(fig, gap_in: float = 0.12) -> None:
    """Anchor every legend made by :func:`_legend_below` ``gap_in`` inches under its axes'
    x tick labels and x label (as drawn now: tilted large-coordinate labels included)."""
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is None or not getattr(leg, "_adp_below", False):
            continue
        box = ax.xaxis.get_tightbbox(renderer)
        if box is None:
            continue
        y = ax.transAxes.inverted().transform((0.0, box.y0 - gap_in * fig.dpi))[1]
        leg.set_bbox_to_anchor((0.5, min(y, -0.02)), transform=ax.transAxes)


def paths_figure(terrain, paths: dict, title: str = ""):
    """Every planner's path (dict name -> Path) over the map; the legend lists the paths
    (and which coincide), start, goal and the map's layers (obstacles, hazards,
    uncertainty).  Returns the Figure."""
    from .path import map_handles

    fig, ax = _map_figure(terrain)
    off = _offset(terrain)
    draw_map(ax, terrain, offset=off)
    draw_series(ax, paths, off)
    if paths:
        _ends(ax, next(iter(paths.values())).poses, off)
    _legend_below(ax, map_handles(ax))
    ax.set_title(title, fontsize=12)
    return fig


def plot_paths(terrain, paths: dict, out, title: str = "") -> FsPath:
    """Write :func:`paths_figure`."""
    return _save(paths_figure(terrain, paths, title), out)


def modes_figure(terrain, paths: dict, title: str = ""):
    """Small multiples of the task modes' paths (dict mode -> Path): one map per mode
    with its path drawn bold and the other modes' paths thin grey, a shared legend
    below.  Returns the Figure."""
    from matplotlib.lines import Line2D

    from .path import map_handles

    plt = _plt()
    n = max(len(paths), 1)
    x0, x1, y0, y1 = terrain.extent_m
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    # tall maps side by side in one row, others in a 2 x 2 block; fixed margins (inches)
    cols = n if aspect > 1.2 else min(n, 2)
    rows = int(math.ceil(n / cols))
    pw = 3.4 if cols > 2 else 4.8
    ph = pw * aspect
    left, right, top, bottom, gw, gh = 0.75, 0.25, 0.85, 1.3, 0.8, 0.85
    fw = left + cols * pw + (cols - 1) * gw + right
    fh = top + rows * ph + (rows - 1) * gh + bottom
    fig = plt.figure(figsize=(fw, fh))
    axes = np.array([fig.add_axes(((left + c * (pw + gw)) / fw,
                                   (fh - top - (r + 1) * ph - r * gh) / fh, pw / fw, ph / fh))
                     for r in range(rows) for c in range(cols)])
    off = _offset(terrain)
    lengths = {m: float(_s(p)[-1]) for m, p in paths.items()}
    for ax, (mode, p) in zip(axes.ravel(), paths.items()):
        draw_map(ax, terrain, offset=off)
        for other, q in paths.items():
            if other != mode:
                ax.plot(q.poses[:, 0] - off[0], q.poses[:, 1] - off[1], "-", color="0.15", lw=0.9,
                        alpha=0.7, zorder=3)
        draw_series(ax, {mode: p}, off, labels=False)
        _ends(ax, p.poses, off)
        ax.set_title(f"{mode}: {lengths[mode]:.1f} m", fontsize=12, color=COLOURS.get(mode, "k"))
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    first = axes.ravel()[0]
    handles = [Line2D([], [], ls=_style(m)[0], lw=_style(m)[2], color=COLOURS.get(m, "k"),
                      marker=_style(m)[1], mec="k", mew=0.5, label=f"{m} path")
               for m in paths]
    handles.append(Line2D([], [], color="0.15", lw=0.9, alpha=0.7, label="the other modes' paths"))
    handles += map_handles(first)
    fig.legend(handles=handles, loc="lower center", ncol=6 if cols > 2 else 4, fontsize=10,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(title, fontsize=13, y=1 - 0.15 / fh, va="top")
    return fig


def plot_mode_paths(terrain, paths: dict, out, title: str = "") -> FsPath:
    """Write :func:`modes_figure`."""
    return _save(modes_figure(terrain, paths, title), out)


def plot_cost_profile(paths: dict, out, title: str = "") -> FsPath:
    """Unit cost (scoring weights) along the normalised path position (Fig. 13)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 4.6))
    dup = same_as(paths)
    for k, (name, p) in enumerate(paths.items()):
        s = _s(p)
        ax.plot(s / max(s[-1], 1e-9), np.minimum(p.unit_cost, 20.0), lw=0.6 * _style(name)[2],
                ls=_style(name)[0], color=COLOURS.get(name, "k"),
                label=name + (f" (same as {dup[name]})" if name in dup else ""))
    ax.axhline(1.6, color="k", ls="--", lw=0.8, label="pass threshold 1.6")
    ax.set_xlabel("normalised position along the path")
    ax.set_ylabel("unit cost (clipped at 20)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=10, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    ax.set_title(title, fontsize=12)
    return _save(fig, out)


def interference_figure(terrain, paths: dict, pass_rates: dict, title: str = ""):
    """Left: the paths with their interference points (the vehicle model's verdict);
    right: mean pass rate and interference share per planner over all pairs (Fig. 14).
    Returns the Figure."""
    from matplotlib.lines import Line2D

    from .path import map_handles

    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 8), gridspec_kw={"width_ratios": [1.1, 1]})
    off = _offset(terrain)
    draw_map(ax, terrain, show_uncertainty=False, offset=off)
    draw_series(ax, paths, off, scale=0.8)
    for name, p in paths.items():
        P = p.poses
        bad = ~np.asarray(p.valid, dtype=bool)
        if bad.any():
            ax.plot(P[bad, 0] - off[0], P[bad, 1] - off[1], "x", color=COLOURS.get(name, "k"),
                    ms=7, mew=1.6, zorder=15)
    handles = map_handles(ax)
    handles.append(Line2D([], [], ls="", marker="x", color="k", ms=7, mew=1.6,
                          label="interference point (colour of its path)"))
    _legend_below(ax, handles, ncol=2)
    ax.set_title("paths and their interference points", fontsize=12)
    names = list(pass_rates)
    pr = [pass_rates[n][0] for n in names]
    inter = [pass_rates[n][1] for n in names]
    xs = np.arange(len(names))
    bx.bar(xs - 0.2, pr, 0.4, color=[COLOURS.get(n, "k") for n in names], label="pass rate")
    bx.bar(xs + 0.2, inter, 0.4, color="gray", label="interference share")
    for x, v in zip(xs, pr):
        bx.text(x - 0.2, v + 0.01, f"{100 * v:.1f}%", ha="center", fontsize=9)
    bx.set_xticks(xs)
    bx.set_xticklabels(names, rotation=20, fontsize=10)
    bx.set_ylim(0, 1.1)
    bx.legend(fontsize=10)
    bx.set_title("mean over all solved pairs", fontsize=12)
    fig.suptitle(title, fontsize=13)
    return fig


def plot_interference(terrain, paths: dict, pass_rates: dict, out, title: str = "") -> FsPath:
    """Write :func:`interference_figure`."""
    return _save(interference_figure(terrain, paths, pass_rates, title), out)


def plot_obstacle_hist(dists: dict, out, title: str = "", max_m: float = 40.0) -> FsPath:
    """Histogram of the obstacle distance of every path point (Figs. 18, 22, 25-28)."""
    plt = _plt()
    n = len(dists)
    cols = min(n, 3) if n != 4 else 2
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.6 * cols, 9.5), 3.4 * rows), squeeze=False)
    bins = np.linspace(0, max_m, 41)
    for ax, (name, d) in zip(axes.ravel(), dists.items()):
        d = np.concatenate(d) if isinstance(d, list) and d else np.asarray(d, dtype=float)
        ax.hist(np.minimum(d, max_m), bins=bins, color=COLOURS.get(name, "gray"), alpha=0.85)
        if d.size:
            ax.axvline(float(np.mean(d)), color="k", ls="--", lw=0.8)
        ax.set_title(f"{name} (mean {np.mean(d):.1f} m)" if d.size else name, fontsize=11)
        ax.set_xlabel("obstacle distance [m]", fontsize=10)
        ax.set_ylabel("points", fontsize=10)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    return _save(fig, out)


def plot_steering(steer: dict, paths: dict, out, max_steer_deg: float, title: str = "") -> FsPath:
    """Steering angle along the path (the planner's own for ADP, the curvature-implied one,
    atan(L kappa), for the point-mass baselines) (Figs. 19, 23)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 4.6))
    dup = same_as({n: paths[n] for n in steer if n in paths})
    for name, st in steer.items():
        s = _s(paths[name]) if name in paths else np.arange(len(st))
        ax.plot(s[: len(st)], np.degrees(st), lw=0.6 * _style(name)[2], ls=_style(name)[0],
                color=COLOURS.get(name, "k"), zorder=10 - _style(name)[2],
                label=name + (f" (same as {dup[name]})" if name in dup else ""))
    ax.axhline(max_steer_deg, color="k", ls="--", lw=0.7)
    ax.axhline(-max_steer_deg, color="k", ls="--", lw=0.7, label="vehicle limit")
    ax.set_xlabel("distance along the path [m]")
    ax.set_ylabel("steering angle [°]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=10, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.18), frameon=False)
    ax.set_title(title, fontsize=12)
    return _save(fig, out)


def plot_3d(terrain, paths: dict, out, title: str = "", stride: int = 4) -> FsPath:
    """(a) the terrain surface with the paths draped on it; (b) the height along each path."""
    plt = _plt()
    fig = plt.figure(figsize=(14, 6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    xs, ys = terrain.cell_centres()
    off = _offset(terrain)
    Z = terrain.elevation_filled
    X, Y = np.meshgrid(xs - off[0], ys - off[1])
    ax.plot_surface(X[::stride, ::stride], Y[::stride, ::stride], Z[::stride, ::stride], cmap="terrain",
                    linewidth=0, antialiased=False, alpha=0.55, rcount=80, ccount=80, zorder=1)
    for name, p in paths.items():
        ax.plot(p.poses[:, 0] - off[0], p.poses[:, 1] - off[1], np.asarray(p.z_m) + 1.0, lw=2.4,
                ls=_style(name)[0], color=COLOURS.get(name, "k"), label=name, zorder=5)
    ax.set_xlabel("x [m]", fontsize=10)
    ax.set_ylabel("y [m]", fontsize=10)
    ax.set_zlabel("z [m]", fontsize=10)
    ax.view_init(elev=40, azim=-60)
    ax.legend(fontsize=10)
    ax.set_title("(a) terrain and paths", fontsize=12)
    bx = fig.add_subplot(1, 2, 2)
    for name, p in paths.items():
        bx.plot(_s(p), p.z_m, lw=0.6 * _style(name)[2], ls=_style(name)[0],
                color=COLOURS.get(name, "k"), label=name)
    bx.set_xlabel("distance along the path [m]")
    bx.set_ylabel("terrain height [m]")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=10)
    bx.set_title("(b) height along the paths", fontsize=12)
    fig.suptitle(title, fontsize=13)
    return _save(fig, out)


def all_figures(out, col, terrains: dict, evaluators: dict, cfg, planners) -> list[FsPath]:
    """Write every figure that the collected runs allow; returns the files written.
    ``planners`` names the compared planners in order (the experiments' one list)."""
    out = FsPath(out)
    files = []
    for scene, t in terrains.items():
        paths = {p: col.paths[("comparison", scene, p, 0)] for p in planners
                 if ("comparison", scene, p, 0) in col.paths}
        if not paths:
            continue
        label = {"low": "low-density scene", "high": "high-density scene"}.get(scene, t.name)
        files.append(plot_paths(t, paths, out / f"fig_paths_{scene}.png", f"{label}: pair 0"))
        files.append(plot_cost_profile(paths, out / f"fig_cost_{scene}.png", f"{label}: unit cost, pair 0"))
        rates = {}
        for p in planners:
            rs = [r for r in col.runs if r.block == "comparison" and r.scene == scene and r.planner == p and r.ok]
            if rs:
                rates[p] = (float(np.mean([r.metrics["pass_rate"] for r in rs])),
                            float(np.mean([r.metrics["interference_share"] for r in rs])))
        files.append(plot_interference(t, paths, rates, out / f"fig_interference_{scene}.png",
                                       f"{label}: interference and pass rate"))
        dists = {p: col.obst[("comparison", scene, p)] for p in planners if ("comparison", scene, p) in col.obst}
        files.append(plot_obstacle_hist(dists, out / f"fig_obstacle_hist_{scene}.png",
                                        f"{label}: obstacle distance of the path points, all pairs"))
        steer = {p: col.steer[("comparison", scene, p)] for p in planners if ("comparison", scene, p) in col.steer}
        veh = evaluators[scene].vehicle
        files.append(plot_steering(steer, paths, out / f"fig_steering_{scene}.png",
                                   math.degrees(veh.max_steer_rad), f"{label}: steering, pair 0"))
        if scene == "low":
            sub = {p: paths[p] for p in ("A*", "ADP") if p in paths}
            files.append(plot_3d(t, sub, out / "fig_3d_low.png", "low-density scene in 3-D (pair 0)"))
    mode_paths = {m: col.paths[("modes", "high", m, 0)] for m in MODES if ("modes", "high", m, 0) in col.paths}
    if mode_paths:
        files.append(plot_mode_paths(terrains["high"], mode_paths, out / "fig_modes_paths.png",
                                     "task modes, high-density scene: pair 0"))
        dists = {m: col.obst[("modes", "high", m)] for m in MODES if ("modes", "high", m) in col.obst}
        files.append(plot_obstacle_hist(dists, out / "fig_modes_hist.png",
                                        "task modes: obstacle distance of the path points"))
    return files


def plot_reason_map(terrain, reasons: np.ndarray, out, stride: int = 1, title: str = "") -> FsPath:
    """Map of the first rejection reason of :func:`adp_ti.model.metrics.reason_map`."""
    from matplotlib.colors import ListedColormap

    from ..kernels.layout import REASON_NAMES

    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    fig, ax = plt.subplots(figsize=(9, 7.5))
    draw_map(ax, terrain, show_uncertainty=False)
    colours = ["#00000000", "#7f7f7f", "#000000", "#1f77b4", "#e377c2", "#ff7f0e", "#bcbd22",
               "#d62728", "#8c564b", "#17becf"][: len(REASON_NAMES)]
    masked = np.ma.masked_where(reasons == 0, reasons)
    ax.imshow(masked, origin="lower", extent=(x0, x1, y0, y1), cmap=ListedColormap(colours),
              vmin=-0.5, vmax=len(colours) - 0.5, interpolation="nearest", alpha=0.85)
    present = sorted(set(np.unique(reasons).tolist()) - {0})
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=colours[k], label=REASON_NAMES[k]) for k in present],
              fontsize=10, loc="upper right")
    ax.set_title(title or "where the vehicle model rejects the vehicle", fontsize=12)
    return _save(fig, out)
