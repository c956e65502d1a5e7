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


#: Uncertainty level outlined on plan maps (after smoothing, see :func:`draw_map`).
UNCERTAINTY_LEVEL = 0.6


def _smoothed_uncertainty(terrain) -> np.ndarray:
    """The uncertainty layer smoothed over ~1 % of the map's size (at least 1.5 cells),
    so that its outline follows regions rather than single noisy cells."""
    from scipy import ndimage

    sigma = max(1.5, 0.01 * max(terrain.shape))
    return ndimage.gaussian_filter(np.asarray(terrain.uncertainty, dtype=np.float64), sigma,
                                   mode="nearest")


def draw_map(ax, terrain, show_uncertainty: bool = True, offset=(0.0, 0.0)):
    """Hillshaded elevation, obstacles, unknown cells, the outline of high uncertainty
    and hazard zones, in world coordinates minus ``offset`` (default: none, so axes read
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
        for r, ls, a in ((h.general_radius_m, "--", 0.08), (h.lethal_radius_m, "-", 0.25)):
            if h.sector_half_width_rad >= math.pi:
                patch = mpatches.Circle((h.x_m - ox, h.y_m - oy), r, color="red", alpha=a, ls=ls)
            else:
                patch = mpatches.Wedge(
                    (h.x_m - ox, h.y_m - oy), r, math.degrees(h.sector_heading_rad - h.sector_half_width_rad),
                    math.degrees(h.sector_heading_rad + h.sector_half_width_rad), color="red", alpha=a)
            ax.add_patch(patch)
        ax.plot(h.x_m - ox, h.y_m - oy, "r^", ms=5)
    if terrain.hazards:
        handles += [Line2D([], [], color="red", marker="^", ls="", ms=5, label="hazard point"),
                    mpatches.Patch(color="red", alpha=0.35, label="hazard: lethal radius"),
                    mpatches.Patch(color="red", alpha=0.1, label="hazard: cost zone")]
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
              offset=(0.0, 0.0)):
    """The path (forward solid, reverse dashed) with vehicle footprints along it."""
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
    ax.plot(*P[-1, :2], "*", color="#ffbf00", mec="k", ms=12, label="goal")


def plot_plan(terrain, path, vehicle, out, title: str = "", summary: Sequence[str] = ()) -> FsPath:
    """Write the plan figure: the map with the path (axes in the map's own coordinates,
    legend below it) and the profiles of height, pitch, roll and clearance along the path
    (beside a tall map, below a wide one).  ``summary`` lines (status, time, expansions,
    mode, metrics) are printed above the map.  Returns the file written."""
    plt = _plt()
    out = FsPath(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    x0, x1, y0, y1 = terrain.extent_m
    wide = (x1 - x0) > 1.4 * (y1 - y0)
    # a fixed layout: matplotlib's constrained layout measured every tick label twice and
    # cost ~0.3 s of the demo's ~1 s figure; these margins hold the labels, the summary
    # above the map and the legend below everything
    fig = plt.figure(figsize=(13, 10.5) if wide else (14, 9))
    if wide:  # map across the top, the four profiles in a 2 x 2 block below
        gs = fig.add_gridspec(3, 2, height_ratios=[1.6, 1, 1], left=0.07, right=0.93, top=0.9,
                              bottom=0.09, wspace=0.22, hspace=0.32)
        ax = fig.add_subplot(gs[0, :])
        slots = [gs[1, 0], gs[1, 1], gs[2, 0], gs[2, 1]]
    else:  # map on the left, the profiles stacked on the right
        gs = fig.add_gridspec(4, 2, width_ratios=[1.15, 1.0], left=0.05, right=0.985, top=0.885,
                              bottom=0.1, wspace=0.2, hspace=0.3)
        ax = fig.add_subplot(gs[:, 0])
        slots = [gs[k, 1] for k in range(4)]
    im = draw_map(ax, terrain)
    elevation_colorbar(fig, ax, im)
    draw_path(ax, path, vehicle, label="path")
    if np.any(np.asarray(path.gear) < 0):
        from matplotlib.lines import Line2D

        ax.add_line(Line2D([], [], color="#d62728", ls="--", lw=1.6, label="path (reverse)"))
    fig.suptitle(title or terrain.name or "plan", fontsize=12, fontweight="bold")
    handles = map_handles(ax)
    # under the map and the profiles, in the bottom margin
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               ncol=min(len(handles), 5), fontsize=8, frameon=False)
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
            if lab.startswith("clearance"):
                a.axhline(lim, color="r", lw=0.8, ls="--")
                a.axhline(vehicle.ground_clearance_m, color="gray", lw=0.6, ls=":")
            else:
                a.axhline(lim, color="r", lw=0.8, ls="--")
                a.axhline(-lim, color="r", lw=0.8, ls="--")
        rev = np.asarray(path.gear) < 0
        if rev.any():
            a.fill_between(s, np.nanmin(y), np.nanmax(y), where=rev, color="orange", alpha=0.15,
                           step="mid", label="reverse")
        a.set_ylabel(lab, fontsize=8)
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
        if k == 3 or (wide and k == 2):
            a.set_xlabel("distance along path [m]", fontsize=8)
    # fast PNG compression: the default level spent ~0.3 s of the demo's figure
    fast = {"pil_kwargs": {"compress_level": 1}} if out.suffix.lower() == ".png" else {}
    fig.savefig(out, dpi=110, **fast)
    plt.close(fig)
    return out
