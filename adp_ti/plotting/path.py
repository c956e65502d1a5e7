"""Plan figures: the map with the path, and the vehicle-state profiles along it."""

from __future__ import annotations

import math
from pathlib import Path as FsPath
from typing import Sequence

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def hillshade(elev: np.ndarray, res: float, azimuth_deg: float = 315.0, altitude_deg: float = 45.0):
    """Lambertian hillshade in [0, 1] of a (H, W) grid whose rows run along +y."""
    gy, gx = np.gradient(np.asarray(elev, dtype=np.float64), res)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    az, alt = math.radians(azimuth_deg), math.radians(altitude_deg)
    shade = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    return np.clip(shade, 0.0, 1.0)


#: How hazard zones are drawn (map and legend alike): the lethal disc filled, the wider
#: cost zone pale with a dotted outline so that it shows over any terrain colour.
HAZARD_LETHAL = dict(facecolor=(1.0, 0.0, 0.0, 0.3), edgecolor=(0.8, 0.0, 0.0, 0.9), lw=0.8)
HAZARD_COST_ZONE = dict(facecolor=(1.0, 0.0, 0.0, 0.13), edgecolor=(0.55, 0.0, 0.0, 0.85), lw=1.2,
                        ls=":")

#: Uncertainty level outlined on plan maps (after smoothing, see :func:`draw_map`).
UNCERTAINTY_LEVEL = 0.6


def _smoothed_uncertainty(terrain) -> np.ndarray:
    """The uncertainty layer smoothed over ~1 % of the map's size (at least 1.5 cells),
    so that its outline follows regions rather than single noisy cells."""
    from scipy import ndimage

    sigma = max(1.5, 0.01 * max(terrain.shape))
    return ndimage.gaussian_filter(np.asarray(terrain.uncertainty, dtype=np.float64), sigma,
                                   mode="nearest")


#: Fill and hatch of passable cells enclosed by obstacles (see :func:`enclosed_cells`).
ENCLOSED_STYLE = dict(facecolor=(1.0, 0.55, 0.0, 0.35), edgecolor=(0.75, 0.35, 0.0, 0.9),
                      hatch="////", lw=0.0)
ENCLOSED_LABEL = "enclosed by obstacles (unreachable)"


def enclosed_cells(terrain, min_area_m2: float = 4.0) -> np.ndarray:
    """(H, W) bool: passable cells (neither obstacle nor unknown) that the planner cannot
    reach from the map's main free area: connected regions (8-neighbour) that touch no
    map edge and are not the largest free region, of at least ``min_area_m2``.  The top
    of a box gridded from a point cloud is such a region: ingestion marks only its rim,
    where the height steps, as an obstacle, so its plateau looks like free terrain."""
    from scipy import ndimage

    free = ~(np.asarray(terrain.obstacles, bool) | np.asarray(terrain.unknown, bool))
    lab, n = ndimage.label(free, structure=np.ones((3, 3), bool))
    if n <= 1:
        return np.zeros(free.shape, bool)
    size = np.bincount(lab.ravel(), minlength=n + 1)
    size[0] = 0
    keep = np.zeros(n + 1, bool)  # True: reachable (or too small to draw)
    keep[0] = True
    edge = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    keep[np.unique(edge)] = True
    keep[int(np.argmax(size))] = True
    keep |= size < max(4, int(math.ceil(min_area_m2 / terrain.resolution_m**2)))
    return ~keep[lab]


def draw_enclosed(ax, terrain, ext, mask=None):
    """Hatch the cells of :func:`enclosed_cells` (outlined regions, one contour path
    each); returns the legend handle, or None when there are none."""
    import matplotlib.patches as mpatches

    mask = enclosed_cells(terrain) if mask is None else mask
    if not mask.any():
        return None
    ax.contourf(mask.astype(np.float32), levels=[0.5, 1.5], origin="lower", extent=ext,
                colors=[ENCLOSED_STYLE["facecolor"]], hatches=[ENCLOSED_STYLE["hatch"]])
    return mpatches.Patch(label=ENCLOSED_LABEL, **ENCLOSED_STYLE)


def draw_map(ax, terrain, show_uncertainty: bool = True, offset=(0.0, 0.0)):
    """Hillshaded elevation, obstacles, passable cells enclosed by obstacles (hatched, see
    :func:`enclosed_cells`), unknown cells, the outline of high uncertainty and hazard zones, in world coordinates minus ``offset`` (default: none, so axes read
    what the user typed).  Returns the elevation image (for a colour bar); the legend
    entries of what was drawn are in ``ax._adp_legend`` (see :func:`map_legend`)."""
    import matplotlib.patches as mpatches
    from matplotlib.lines import Line2D

    ox, oy = offset
    x0, x1, y0, y1 = terrain.extent_m
    x0, x1, y0, y1 = x0 - ox, x1 - ox, y0 - oy, y1 - oy
    ext = (x0, x1, y0, y1)
    elev = terrain.elevation_filled
    handles = []
    ax.imshow(hillshade(elev, terrain.resolution_m), origin="lower", extent=ext, cmap="gray",
              vmin=0, vmax=1)
    im = ax.imshow(elev, origin="lower", extent=ext, cmap="terrain", alpha=0.45)
    if terrain.obstacles.any():
        blocked = np.ma.masked_where(~terrain.obstacles, terrain.obstacles)
        ax.imshow(blocked, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1, alpha=0.9)
        handles.append(mpatches.Patch(color="black", alpha=0.9, label="obstacle"))
        h = draw_enclosed(ax, terrain, ext)
        if h is not None:
            handles.append(h)
    if np.any(terrain.unknown):
        unk = np.ma.masked_where(~terrain.unknown, terrain.unknown)
        ax.imshow(unk, origin="lower", extent=ext, cmap="Blues", vmin=0, vmax=2, alpha=0.6)
        handles.append(mpatches.Patch(color=(0.42, 0.68, 0.84), alpha=0.6, label="unknown terrain"))
    if show_uncertainty and np.any(terrain.uncertainty > UNCERTAINTY_LEVEL):
        u = _smoothed_uncertainty(terrain)
        if u.max() > UNCERTAINTY_LEVEL:
            ax.contour(u, levels=[UNCERTAINTY_LEVEL], origin="lower", extent=ext,
                       colors=["#8a2be2"], linewidths=0.9, linestyles=["dashed"])
            handles.append(Line2D([], [], color="#8a2be2", lw=0.9, ls="--",
                                  label=f"uncertainty > {UNCERTAINTY_LEVEL:g}"))
    for h in terrain.hazards:
        for r, style in ((h.general_radius_m, HAZARD_COST_ZONE), (h.lethal_radius_m, HAZARD_LETHAL)):
            if h.sector_half_width_rad >= math.pi:
                patch = mpatches.Circle((h.x_m - ox, h.y_m - oy), r, **style)
            else:
                patch = mpatches.Wedge(
                    (h.x_m - ox, h.y_m - oy), r, math.degrees(h.sector_heading_rad - h.sector_half_width_rad),
                    math.degrees(h.sector_heading_rad + h.sector_half_width_rad), **style)
            ax.add_patch(patch)
        ax.plot(h.x_m - ox, h.y_m - oy, "r^", ms=5)
    if terrain.hazards:
        handles += [Line2D([], [], color="red", marker="^", ls="", ms=5, label="hazard point"),
                    mpatches.Patch(label="hazard: lethal radius", **HAZARD_LETHAL),
                    mpatches.Patch(label="hazard: cost zone", **HAZARD_COST_ZONE)]
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    big = max(abs(x0), abs(x1), abs(y0), abs(y1)) >= 1e4
    ax.ticklabel_format(useOffset=False, style="plain")
    if big:  # CRS coordinates: absolute, fewer and tilted labels so that they stay apart
        from matplotlib.ticker import MaxNLocator

        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.yaxis.set_major_locator(MaxNLocator(6))
        ax.tick_params(axis="x", labelrotation=25)
    ax.set_xlabel(f"x - {ox:.0f} [m]" if ox else ("easting x [m]" if big else "x [m]"))
    ax.set_ylabel(f"y - {oy:.0f} [m]" if oy else ("northing y [m]" if big else "y [m]"))
    ax._adp_legend = handles
    return im


def map_handles(ax) -> list:
    """Legend entries of everything drawn on the map: path, start, goal, then the map's
    layers (obstacles, unknown cells, uncertainty outline, hazard zones)."""
    path_handles, _ = ax.get_legend_handles_labels()
    return path_handles + list(getattr(ax, "_adp_legend", []))


def elevation_colorbar(fig, ax, im):
    """A slim colour bar glued to the map's right edge (an inset, so the map keeps its
    place and the label never crowds a neighbouring panel)."""
    cax = ax.inset_axes([1.015, 0.1, 0.025, 0.8])
    cb = fig.colorbar(im, cax=cax)
    cb.set_label("elevation [m]", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    return cb


def draw_path(ax, path, vehicle, footprint_every_m: float = 6.0, color="#d62728", label=None,
              offset=(0.0, 0.0), goal=None, partial: bool = False):
    """The path (forward solid, reverse dashed) with vehicle footprints along it, its
    start and the goal: ``goal`` (x, y, ...) when given -- the query's goal, which a
    partial path (``partial``: a time-out's best path) does not reach; its end is then
    marked apart -- else the path's last pose."""
    P = np.array(path.poses, dtype=np.float64, copy=True)
    P[:, 0] -= offset[0]
    P[:, 1] -= offset[1]
    if P.shape[0] == 0:
        return
    gear = np.asarray(path.gear)
    for g, ls in ((1, "-"), (-1, "--")):
        seg = np.where(gear == g, 1.0, np.nan)
        ax.plot(P[:, 0] * seg, P[:, 1] * seg, ls, color=color, lw=1.6,
                label=(label if g == 1 else None))
    corners = vehicle.footprint_corners()
    ds = np.r_[0, np.hypot(*np.diff(P[:, :2], axis=0).T)].cumsum()
    marks = np.unique(np.searchsorted(ds, np.arange(0, ds[-1] + 1e-9, footprint_every_m)))
    marks = np.union1d(marks, [P.shape[0] - 1])
    from matplotlib.collections import PolyCollection

    polys = []
    for i in marks[marks < P.shape[0]]:
        x, y, yaw = P[i]
        c, s = math.cos(yaw), math.sin(yaw)
        polys.append([[x + c * u - s * v, y + s * u + c * v] for u, v in corners])
    # one collection, not a patch per footprint (cheaper to lay out and draw)
    ax.add_collection(PolyCollection(polys, facecolors="none", edgecolors=color, linewidths=0.7,
                                     alpha=0.8))
    ax.plot(*P[0, :2], "o", color="#2ca02c", ms=7, label="start")
    if partial:
        ax.plot(*P[-1, :2], "X", color=color, mec="k", ms=9, label="end of the partial path")
    gx, gy = (P[-1, 0], P[-1, 1]) if goal is None else (float(goal[0]) - offset[0],
                                                          float(goal[1]) - offset[1])
    ax.plot(gx, gy, "*", color="#ffbf00", mec="k", ms=12, label="goal")


#: Styles of the profile panels' reference lines (drawn and in the legend alike).
LIMIT_STYLE = dict(color="r", lw=0.9, ls="--")
CLEARANCE_STYLE = dict(color="0.35", lw=1.0, ls=":")
REVERSE_STYLE = dict(color="orange", alpha=0.18)


def save_figure(fig, out, dpi: int = 110) -> FsPath:
    """Write ``fig`` atomically (a ``.part`` file renamed into place) and close it."""
    import os

    plt = _plt()
    out = FsPath(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    # fast PNG compression: the default level is slow on a figure this size
    fast = {"pil_kwargs": {"compress_level": 1}} if out.suffix.lower() == ".png" else {}
    try:
        fig.savefig(tmp, dpi=dpi, format=out.suffix.lstrip(".").lower() or "png", **fast)
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return out


def plan_figure(terrain, path, vehicle, title: str = "", summary: Sequence[str] = (), goal=None):
    """The plan figure (a matplotlib Figure, not yet written): the map with the path (axes
    in the map's own coordinates, legend below it) and the profiles of height, pitch,
    roll and clearance along the path (beside a tall map, below a wide one).  The legend
    names every mark: path, start, goal, the map's layers, the vehicle limits (red
    dashed), the ground clearance on flat ground (grey dotted) and reverse gear (orange
    bands).  ``summary`` lines (status, time, expansions, mode, metrics) are printed
    above the map.  ``goal``: the query's goal pose; a path that ends more than a metre
    from it is drawn as a partial path (its end marked apart from the goal)."""
    import matplotlib.patches as mpatches
    from matplotlib.lines import Line2D

    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    wide = (x1 - x0) > 1.4 * (y1 - y0)
    # a fixed layout: matplotlib's constrained layout measures every tick label twice;
    # these margins hold the labels, the summary above the map and the legend below
    # everything
    fig = plt.figure(figsize=(13, 10.5) if wide else (14, 9))
    if wide:  # map across the top, the four profiles in a 2 x 2 block below
        gs = fig.add_gridspec(3, 2, height_ratios=[1.6, 1, 1], left=0.07, right=0.93, top=0.9,
                              bottom=0.13, wspace=0.22, hspace=0.32)
        ax = fig.add_subplot(gs[0, :])
        slots = [gs[1, 0], gs[1, 1], gs[2, 0], gs[2, 1]]
    else:  # map on the left, the profiles stacked on the right
        gs = fig.add_gridspec(4, 2, width_ratios=[1.15, 1.0], left=0.05, right=0.985, top=0.885,
                              bottom=0.14, wspace=0.2, hspace=0.3)
        ax = fig.add_subplot(gs[:, 0])
        slots = [gs[k, 1] for k in range(4)]
    im = draw_map(ax, terrain)
    elevation_colorbar(fig, ax, im)
    partial = goal is not None and len(path) > 0 and math.hypot(
        float(path.poses[-1][0]) - float(goal[0]), float(path.poses[-1][1]) - float(goal[1])) > 1.0
    draw_path(ax, path, vehicle, label="partial path" if partial else "path", goal=goal, partial=partial)
    rev = np.asarray(path.gear) < 0
    if rev.any():
        ax.add_line(Line2D([], [], color="#d62728", ls="--", lw=1.6, label="path (reverse)"))
    fig.suptitle(title or terrain.name or "plan", fontsize=12, fontweight="bold")
    if summary:
        ax.set_title("\n".join(summary), fontsize=9, loc="left")
    s = np.r_[0, np.hypot(*np.diff(path.poses[:, :2], axis=0).T)].cumsum()
    panels = [
        ("height [m]", path.z_m, None),
        ("pitch [deg]", np.degrees(path.pitch_rad), math.degrees(vehicle.max_pitch_rad)),
        ("roll [deg]", np.degrees(path.roll_rad), math.degrees(vehicle.max_roll_rad)),
        ("clearance [m]", path.clearance_m, 0.0),
    ]
    for k, (lab, y, lim) in enumerate(panels):
        a = fig.add_subplot(slots[k])
        a.plot(s, y, color="#1f77b4", lw=1.2)
        if lim is not None:
            a.axhline(lim, **LIMIT_STYLE)
            if lab.startswith("clearance"):
                a.axhline(vehicle.ground_clearance_m, **CLEARANCE_STYLE)
            else:
                a.axhline(-lim, **LIMIT_STYLE)
        if rev.any():  # the whole height of the panel where the vehicle backs up
            a.fill_between(s, 0, 1, where=rev, step="mid", transform=a.get_xaxis_transform(),
                           lw=0, **REVERSE_STYLE)
        a.set_ylabel(lab, fontsize=9)
        a.tick_params(labelsize=8)
        a.grid(alpha=0.3)
        if k == 3 or (wide and k == 2):
            a.set_xlabel("distance along path [m]", fontsize=9)
    handles = map_handles(ax)
    handles += [Line2D([], [], label="vehicle limit (max |pitch|, |roll|; zero clearance)",
                       **LIMIT_STYLE),
                Line2D([], [], label=f"ground clearance on flat ground "
                                     f"{vehicle.ground_clearance_m:.2f} m", **CLEARANCE_STYLE)]
    if rev.any():
        handles.append(mpatches.Patch(label="reverse gear", **REVERSE_STYLE))
    # under the map and the profiles, in the bottom margin
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               ncol=min(len(handles), 5), fontsize=9, frameon=False)
    return fig


def plot_plan(terrain, path, vehicle, out, title: str = "", summary: Sequence[str] = (),
              goal=None) -> FsPath:
    """Write :func:`plan_figure` to ``out`` (PNG/PDF/SVG by extension); returns the file."""
    return save_figure(plan_figure(terrain, path, vehicle, title, summary, goal=goal), out)


def _pose_marks(ax, pose, vehicle, color, marker, label, ms, length):
    """A pose: its point, the vehicle's footprint and an arrow of ``length`` along its
    heading."""
    from matplotlib.patches import FancyArrow, Polygon

    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    if vehicle is not None:
        corners = [[x + c * u - s * v, y + s * u + c * v] for u, v in vehicle.footprint_corners()]
        ax.add_patch(Polygon(corners, closed=True, fill=False, ec="k", lw=1.2, zorder=6))
    ax.add_patch(FancyArrow(x, y, c * length, s * length, width=0.08 * length,
                            head_width=0.3 * length, head_length=0.3 * length,
                            length_includes_head=True, fc=color, ec="k", lw=0.8, zorder=6))
    ax.plot(x, y, marker, color=color, mec="k", ms=ms, label=label, zorder=7)


def failed_plan_figure(terrain, start, goal, vehicle=None, status: str = "", reason: str = "",
                       title: str = ""):
    """The figure of a plan that found no path: the map, the start (green) and goal (gold)
    poses with the vehicle's footprint and heading, and the reason in the title.  A pose
    outside the map widens the axes so that it shows."""
    import textwrap

    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    wide = (x1 - x0) > 1.4 * (y1 - y0)
    fig, ax = plt.subplots(figsize=(12, 8) if wide else (9, 9.5))
    fig.subplots_adjust(left=0.1, right=0.88, top=0.9, bottom=0.15)
    im = draw_map(ax, terrain)
    elevation_colorbar(fig, ax, im)
    arrow = 0.07 * max(x1 - x0, y1 - y0)
    _pose_marks(ax, start, vehicle, "#2ca02c", "o", "start (arrow: heading)", 9, arrow)
    _pose_marks(ax, goal, vehicle, "#ffbf00", "*", "goal (arrow: heading)", 15, arrow)
    xs = [x0, x1, start[0], goal[0]]
    ys = [y0, y1, start[1], goal[1]]
    pad = 0.04 * max(x1 - x0, y1 - y0)
    if min(xs) < x0 or max(xs) > x1 or min(ys) < y0 or max(ys) > y1:
        ax.set_xlim(min(xs) - pad, max(xs) + pad)
        ax.set_ylim(min(ys) - pad, max(ys) + pad)
        from matplotlib.patches import Rectangle

        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="k", lw=1.0, ls="-.",
                               label="map boundary"))
    head = title or f"{terrain.name or 'plan'}: no path"
    fig.suptitle(head + (f" ({status})" if status and status not in head else ""),
                 fontsize=13, fontweight="bold", color="#b00000")
    if reason:
        ax.set_title("\n".join(textwrap.wrap(reason, 95)), fontsize=10, loc="left")
    handles = map_handles(ax)
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.01),
               ncol=min(len(handles), 4), fontsize=9, frameon=False)
    return fig


def plot_failed_plan(terrain, start, goal, out, vehicle=None, status: str = "", reason: str = "",
                     title: str = "") -> FsPath:
    """Write :func:`failed_plan_figure` to ``out``; returns the file."""
    return save_figure(failed_plan_figure(terrain, start, goal, vehicle, status, reason, title), out)
