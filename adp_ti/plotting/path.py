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


def draw_map(ax, terrain, show_uncertainty: bool = True, offset=(0.0, 0.0)):
    """Hillshaded elevation, obstacles, unknown cells, uncertainty and hazard zones, in
    world coordinates minus ``offset`` (so that UTM-sized maps get readable ticks)."""
    ox, oy = offset
    x0, x1, y0, y1 = terrain.extent_m
    x0, x1, y0, y1 = x0 - ox, x1 - ox, y0 - oy, y1 - oy
    ext = (x0, x1, y0, y1)
    elev = terrain.elevation_filled
    ax.imshow(hillshade(elev, terrain.resolution_m), origin="lower", extent=ext, cmap="gray",
              vmin=0, vmax=1)
    im = ax.imshow(elev, origin="lower", extent=ext, cmap="terrain", alpha=0.45)
    if show_uncertainty and np.any(terrain.uncertainty > 0.05):
        ax.contour(terrain.uncertainty, levels=[0.3, 0.6], origin="lower", extent=ext,
                   colors=["#8a2be2"], linewidths=0.6, linestyles=["dotted", "dashed"])
    blocked = np.ma.masked_where(~terrain.obstacles, terrain.obstacles)
    ax.imshow(blocked, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1, alpha=0.9)
    if np.any(terrain.unknown):
        unk = np.ma.masked_where(~terrain.unknown, terrain.unknown)
        ax.imshow(unk, origin="lower", extent=ext, cmap="Blues", vmin=0, vmax=2, alpha=0.6)
    for h in terrain.hazards:
        for r, ls, a in ((h.general_radius_m, "--", 0.08), (h.lethal_radius_m, "-", 0.25)):
            if h.sector_half_width_rad >= math.pi:
                patch = __import__("matplotlib.patches", fromlist=["Circle"]).Circle(
                    (h.x_m - ox, h.y_m - oy), r, color="red", alpha=a, ls=ls)
            else:
                patch = __import__("matplotlib.patches", fromlist=["Wedge"]).Wedge(
                    (h.x_m - ox, h.y_m - oy), r, math.degrees(h.sector_heading_rad - h.sector_half_width_rad),
                    math.degrees(h.sector_heading_rad + h.sector_half_width_rad), color="red", alpha=a)
            ax.add_patch(patch)
        ax.plot(h.x_m - ox, h.y_m - oy, "r^", ms=5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x - {ox:.0f} [m]" if ox else "x [m]")
    ax.set_ylabel(f"y - {oy:.0f} [m]" if oy else "y [m]")
    return im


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
    for i in marks[marks < P.shape[0]]:
        x, y, yaw = P[i]
        c, s = math.cos(yaw), math.sin(yaw)
        xy = np.array([[x + c * u - s * v, y + s * u + c * v] for u, v in corners])
        ax.fill(xy[:, 0], xy[:, 1], facecolor="none", edgecolor=color, lw=0.7, alpha=0.8)
    ax.plot(*P[0, :2], "o", color="#2ca02c", ms=7, label="start")
    ax.plot(*P[-1, :2], "*", color="#ffbf00", mec="k", ms=12, label="goal")


def plot_plan(terrain, path, vehicle, out, title: str = "", summary: Sequence[str] = ()) -> FsPath:
    """Write the plan figure: the map with the path, and the profiles of height, pitch,
    roll and clearance along it (beside a tall map, below a wide one); UTM-sized maps
    are drawn relative to their lower-left corner.  Returns the file written."""
    plt = _plt()
    out = FsPath(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    x0, x1, y0, y1 = terrain.extent_m
    big = max(abs(x0), abs(y0)) > 1e4
    offset = (math.floor(x0), math.floor(y0)) if big else (0.0, 0.0)
    wide = (x1 - x0) > 1.4 * (y1 - y0)
    if wide:  # map across the top, the four profiles in a 2 x 2 block below
        fig = plt.figure(figsize=(13, 10.5))
        gs = fig.add_gridspec(3, 2, height_ratios=[1.5, 1, 1], hspace=0.4, wspace=0.2)
        ax = fig.add_subplot(gs[0, :])
        slots = [gs[1, 0], gs[1, 1], gs[2, 0], gs[2, 1]]
    else:  # map on the left, the profiles stacked on the right
        fig = plt.figure(figsize=(13, 8.2))
        gs = fig.add_gridspec(4, 2, width_ratios=[1.05, 1.0], hspace=0.45, wspace=0.18)
        ax = fig.add_subplot(gs[:, 0])
        slots = [gs[k, 1] for k in range(4)]
    im = draw_map(ax, terrain, offset=offset)
    fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02, label="elevation [m]")
    draw_path(ax, path, vehicle, label="path", offset=offset)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    ax.set_title(title or terrain.name or "plan", fontsize=10)
    if summary:
        fig.text(0.02, 0.0, "\n".join(summary), fontsize=7.5, va="top", ha="left",
                 family="monospace")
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
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
