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
* ``fig_modes_paths`` and ``fig_modes_hist``: the four task modes' paths (Fig. 24) and their
  obstacle-distance histograms (Figs. 25-28).
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np

from .path import draw_map

COLOURS = {"A*": "#1f77b4", "FMT*": "#ff7f0e", "Informed RRT*": "#9467bd", "ADP": "#d62728",
           "ADP (fuzzy)": "#2ca02c", "conveying": "#d62728", "reconnaissance": "#1f77b4",
           "sweeping": "#ff7f0e", "takeoff_landing": "#2ca02c"}
PLANNERS = ("A*", "FMT*", "Informed RRT*", "ADP", "ADP (fuzzy)")
MODES = ("conveying", "reconnaissance", "sweeping", "takeoff_landing")
DPI = 80


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> FsPath:
    plt = _plt()
    path = FsPath(path)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _offset(terrain):
    x0, _, y0, _ = terrain.extent_m
    return (math.floor(x0), math.floor(y0)) if max(abs(x0), abs(y0)) > 1e4 else (0.0, 0.0)


def _s(path):
    return np.r_[0.0, np.cumsum(np.hypot(*np.diff(path.poses[:, :2], axis=0).T))]


def plot_paths(terrain, paths: dict, out, title: str = "") -> FsPath:
    """Every planner's path (dict name -> Path) over the map."""
    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    wide = (x1 - x0) > 1.4 * (y1 - y0)
    fig, ax = plt.subplots(figsize=(9, 5) if wide else (6, 8))
    off = _offset(terrain)
    draw_map(ax, terrain, offset=off)
    first = None
    for name, p in paths.items():
        P = p.poses
        ax.plot(P[:, 0] - off[0], P[:, 1] - off[1], "-", lw=1.5, color=COLOURS.get(name, "k"), label=name)
        first = P
    if first is not None:
        ax.plot(first[0, 0] - off[0], first[0, 1] - off[1], "o", color="#00bfff", ms=7, label="start")
        ax.plot(first[-1, 0] - off[0], first[-1, 1] - off[1], "o", color="orange", mec="k", ms=7, label="goal")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.85)
    ax.set_title(title, fontsize=9)
    return _save(fig, out)


def plot_cost_profile(paths: dict, out, title: str = "") -> FsPath:
    """Unit cost (scoring weights) along the normalised path position (Fig. 13)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for name, p in paths.items():
        s = _s(p)
        ax.plot(s / max(s[-1], 1e-9), np.minimum(p.unit_cost, 20.0), lw=1.0,
                color=COLOURS.get(name, "k"), label=name)
    ax.axhline(1.6, color="k", ls="--", lw=0.8, label="pass threshold 1.6")
    ax.set_xlabel("normalised position along the path")
    ax.set_ylabel("unit cost (clipped at 20)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    ax.set_title(title, fontsize=9)
    return _save(fig, out)


def plot_interference(terrain, paths: dict, pass_rates: dict, out, title: str = "") -> FsPath:
    """Left: the paths with their interference points (the vehicle model's verdict);
    right: mean pass rate and interference share per planner over all pairs (Fig. 14)."""
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5.5), gridspec_kw={"width_ratios": [1.2, 1]})
    off = _offset(terrain)
    draw_map(ax, terrain, show_uncertainty=False, offset=off)
    for name, p in paths.items():
        P = p.poses
        c = COLOURS.get(name, "k")
        ax.plot(P[:, 0] - off[0], P[:, 1] - off[1], "-", lw=1.0, color=c, label=name)
        bad = ~np.asarray(p.valid, dtype=bool)
        if bad.any():
            ax.plot(P[bad, 0] - off[0], P[bad, 1] - off[1], "x", color=c, ms=5, mew=1.3)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title("paths; x = interference point", fontsize=9)
    names = list(pass_rates)
    pr = [pass_rates[n][0] for n in names]
    inter = [pass_rates[n][1] for n in names]
    xs = np.arange(len(names))
    bx.bar(xs - 0.2, pr, 0.4, color=[COLOURS.get(n, "k") for n in names], label="pass rate")
    bx.bar(xs + 0.2, inter, 0.4, color="gray", label="interference share")
    for x, v in zip(xs, pr):
        bx.text(x - 0.2, v + 0.01, f"{100 * v:.1f}%", ha="center", fontsize=7)
    bx.set_xticks(xs)
    bx.set_xticklabels(names, rotation=20, fontsize=8)
    bx.set_ylim(0, 1.08)
    bx.legend(fontsize=7)
    bx.set_title("mean over all solved pairs", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def plot_obstacle_hist(dists: dict, out, title: str = "", max_m: float = 40.0) -> FsPath:
    """Histogram of the obstacle distance of every path point (Figs. 18, 22, 25-28)."""
    plt = _plt()
    n = len(dists)
    cols = min(n, 3) if n != 4 else 2
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.6 * rows), squeeze=False)
    bins = np.linspace(0, max_m, 41)
    for ax, (name, d) in zip(axes.ravel(), dists.items()):
        d = np.concatenate(d) if isinstance(d, list) and d else np.asarray(d, dtype=float)
        ax.hist(np.minimum(d, max_m), bins=bins, color=COLOURS.get(name, "gray"), alpha=0.85)
        if d.size:
            ax.axvline(float(np.mean(d)), color="k", ls="--", lw=0.8)
        ax.set_title(f"{name} (mean {np.mean(d):.1f} m)" if d.size else name, fontsize=8)
        ax.set_xlabel("obstacle distance [m]", fontsize=7)
        ax.set_ylabel("points", fontsize=7)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, out)


def plot_steering(steer: dict, paths: dict, out, max_steer_deg: float, title: str = "") -> FsPath:
    """Steering angle along the path (the planner's own for ADP, the curvature-implied one,
    atan(L kappa), for the point-mass baselines) (Figs. 19, 23)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for name, st in steer.items():
        s = _s(paths[name]) if name in paths else np.arange(len(st))
        ax.plot(s[: len(st)], np.degrees(st), lw=0.9, color=COLOURS.get(name, "k"), label=name)
    ax.axhline(max_steer_deg, color="k", ls="--", lw=0.7)
    ax.axhline(-max_steer_deg, color="k", ls="--", lw=0.7, label="vehicle limit")
    ax.set_xlabel("distance along the path [m]")
    ax.set_ylabel("steering angle [°]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(title, fontsize=9)
    return _save(fig, out)


def plot_3d(terrain, paths: dict, out, title: str = "", stride: int = 4) -> FsPath:
    """(a) the terrain surface with the paths draped on it; (b) the height along each path."""
    plt = _plt()
    fig = plt.figure(figsize=(11, 4.6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    xs, ys = terrain.cell_centres()
    off = _offset(terrain)
    Z = terrain.elevation_filled
    X, Y = np.meshgrid(xs - off[0], ys - off[1])
    ax.plot_surface(X[::stride, ::stride], Y[::stride, ::stride], Z[::stride, ::stride], cmap="terrain",
                    linewidth=0, antialiased=False, alpha=0.55, rcount=80, ccount=80, zorder=1)
    for name, p in paths.items():
        ax.plot(p.poses[:, 0] - off[0], p.poses[:, 1] - off[1], np.asarray(p.z_m) + 1.0, lw=2.0,
                color=COLOURS.get(name, "k"), label=name, zorder=5)
    ax.set_xlabel("x [m]", fontsize=7)
    ax.set_ylabel("y [m]", fontsize=7)
    ax.set_zlabel("z [m]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.view_init(elev=40, azim=-60)
    ax.legend(fontsize=7)
    ax.set_title("(a) terrain and paths", fontsize=9)
    bx = fig.add_subplot(1, 2, 2)
    for name, p in paths.items():
        bx.plot(_s(p), p.z_m, lw=1.2, color=COLOURS.get(name, "k"), label=name)
    bx.set_xlabel("distance along the path [m]")
    bx.set_ylabel("terrain height [m]")
    bx.grid(alpha=0.3)
    bx.legend(fontsize=7)
    bx.set_title("(b) height along the paths", fontsize=9)
    fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def all_figures(out, col, terrains: dict, evaluators: dict, cfg) -> list[FsPath]:
    """Write every figure that the collected runs allow; returns the files written."""
    out = FsPath(out)
    files = []
    for scene, t in terrains.items():
        paths = {p: col.paths[("comparison", scene, p, 0)] for p in PLANNERS
                 if ("comparison", scene, p, 0) in col.paths}
        if not paths:
            continue
        label = {"low": "low-density scene", "high": "high-density scene"}.get(scene, t.name)
        files.append(plot_paths(t, paths, out / f"fig_paths_{scene}.png", f"{label}: pair 0"))
        files.append(plot_cost_profile(paths, out / f"fig_cost_{scene}.png", f"{label}: unit cost, pair 0"))
        rates = {}
        for p in PLANNERS:
            rs = [r for r in col.runs if r.block == "comparison" and r.scene == scene and r.planner == p and r.ok]
            if rs:
                rates[p] = (float(np.mean([r.metrics["pass_rate"] for r in rs])),
                            float(np.mean([r.metrics["interference_share"] for r in rs])))
        files.append(plot_interference(t, paths, rates, out / f"fig_interference_{scene}.png",
                                       f"{label}: interference and pass rate"))
        dists = {p: col.obst[("comparison", scene, p)] for p in PLANNERS if ("comparison", scene, p) in col.obst}
        files.append(plot_obstacle_hist(dists, out / f"fig_obstacle_hist_{scene}.png",
                                        f"{label}: obstacle distance of the path points, all pairs"))
        steer = {p: col.steer[("comparison", scene, p)] for p in PLANNERS if ("comparison", scene, p) in col.steer}
        veh = evaluators[scene].vehicle
        files.append(plot_steering(steer, paths, out / f"fig_steering_{scene}.png",
                                   math.degrees(veh.max_steer_rad), f"{label}: steering, pair 0"))
        if scene == "low":
            sub = {p: paths[p] for p in ("A*", "ADP") if p in paths}
            files.append(plot_3d(t, sub, out / "fig_3d_low.png", "low-density scene in 3-D (pair 0)"))
    mode_paths = {m: col.paths[("modes", "high", m, 0)] for m in MODES if ("modes", "high", m, 0) in col.paths}
    if mode_paths:
        files.append(plot_paths(terrains["high"], mode_paths, out / "fig_modes_paths.png",
                                "task modes, high-density scene: pair 0"))
        dists = {m: col.obst[("modes", "high", m)] for m in MODES if ("modes", "high", m) in col.obst}
        files.append(plot_obstacle_hist(dists, out / "fig_modes_hist.png",
                                        "task modes: obstacle distance of the path points"))
    return files


def plot_reason_map(terrain, reasons: np.ndarray, out, stride: int = 1, title: str = "") -> FsPath:
    """Map of the first rejection reason of :func:`adp_ti.metrics.reason_map`."""
    from matplotlib.colors import ListedColormap

    from ..kernels.layout import REASON_NAMES

    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    fig, ax = plt.subplots(figsize=(6, 5))
    draw_map(ax, terrain, show_uncertainty=False)
    colours = ["#00000000", "#7f7f7f", "#000000", "#1f77b4", "#e377c2", "#ff7f0e", "#bcbd22",
               "#d62728", "#8c564b", "#17becf"][: len(REASON_NAMES)]
    masked = np.ma.masked_where(reasons == 0, reasons)
    ax.imshow(masked, origin="lower", extent=(x0, x1, y0, y1), cmap=ListedColormap(colours),
              vmin=-0.5, vmax=len(colours) - 0.5, interpolation="nearest", alpha=0.85)
    present = sorted(set(np.unique(reasons).tolist()) - {0})
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=colours[k], label=REASON_NAMES[k]) for k in present],
              fontsize=7, loc="upper right")
    ax.set_title(title or "where the vehicle model rejects the vehicle", fontsize=9)
    return _save(fig, out)
