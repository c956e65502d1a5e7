"""Figures of an ingested terrain: its layers side by side (matplotlib, Agg backend).

``plot_layers(terrain, path)`` draws elevation (with hillshade), point count, height
spread (sqrt of the variance; colours to its 99th percentile when a few cells spread
more than twice that, see :func:`robust_range`),
valid codes (measured / filled / unknown), obstacles (with the passable regions they
enclose hatched: unreachable, see :func:`adp_ti.plotting.path.enclosed_cells`) and
uncertainty, in world coordinates with row 0 at the bottom (south), and writes the figure
atomically (``.part`` file renamed into place).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..model.terrain import FILLED, MEASURED, UNKNOWN, Terrain
from .path import draw_enclosed


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _hillshade(elev: np.ndarray, res: float, azimuth_deg: float = 315.0,
               altitude_deg: float = 45.0) -> np.ndarray:
    """Lambertian hillshade in [0, 1] (light from the north-west, 45 degrees up)."""
    z = np.where(np.isfinite(elev), elev, np.nanmean(elev)).astype(np.float64)
    gy, gx = np.gradient(z, res)  # rows along +y, columns along +x
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, -gy)  # direction the surface faces (downhill), from north
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    shade = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    return np.clip(shade, 0.0, 1.0)


#: The height-spread panel's colours stop at this percentile of its cells (cells on
#: object edges mix ground and roof points and would otherwise take the whole scale).
ROBUST_PERCENTILE = 99.0
#: ... when the maximum exceeds that percentile this many times (else the full range).
ROBUST_CLIP_RATIO = 2.0


def robust_range(values, percentile: float = ROBUST_PERCENTILE) -> tuple[float, float, float]:
    """(low, high, max) of the finite ``values``: low the minimum, high the
    ``percentile``-th percentile (the maximum when that is no smaller), max the maximum;
    (0, 1, 1) for no values."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 0.0, 1.0, 1.0
    lo, top = float(v.min()), float(v.max())
    hi = float(np.percentile(v, percentile))
    if not hi > lo:
        hi = top if top > lo else lo + 1e-6
    return lo, hi, top


#: Figure limits (inches) and the fixed space around each map: colour bar and its labels
#: to the right, title above, tick labels and axis label below and to the left.
MAX_FIG_W, MAX_FIG_H = 15.0, 11.0
GAP_W, GAP_H = 1.9, 0.95
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B = 0.95, 1.4, 0.8, 0.6
LAYOUTS = ((2, 3), (1, 6), (3, 2), (6, 1))


def panel_layout(aspect: float) -> tuple[int, int, float, float, float]:
    """(rows, cols, map width, figure width, figure height) in inches for six maps of
    height/width ``aspect``: the layout of :data:`LAYOUTS` that gives the largest maps
    within MAX_FIG_W x MAX_FIG_H; each axes box then has the map's own aspect, so the
    colour bar beside it is as tall as the map."""
    best = None
    for nr, nc in LAYOUTS:
        pw = min((MAX_FIG_W - MARGIN_L - MARGIN_R - (nc - 1) * GAP_W) / nc,
                 (MAX_FIG_H - MARGIN_T - MARGIN_B - (nr - 1) * GAP_H) / (nr * aspect))
        if best is None or pw > best[2] * 1.05:
            best = (nr, nc, pw)
    nr, nc, pw = best
    pw = max(pw, 0.8)
    fw = MARGIN_L + nc * pw + (nc - 1) * GAP_W + MARGIN_R
    fh = MARGIN_T + nr * pw * aspect + (nr - 1) * GAP_H + MARGIN_B
    return nr, nc, pw, fw, fh


def plot_layers(terrain: Terrain, path, title: str | None = None, dpi: int = 110) -> Path:
    """Draw the six layers of ``terrain`` into ``path`` (PNG/PDF/SVG by extension)."""
    plt = _plt()
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.ticker import MaxNLocator

    t = terrain
    x0, x1, y0, y1 = t.extent_m
    ext = (x0, x1, y0, y1)
    H, W = t.shape
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    nr, nc, pw, fw, fh = panel_layout(aspect)
    ph = pw * aspect
    fig = plt.figure(figsize=(fw, fh))
    ax = []
    for k in range(6):
        r, c = divmod(k, nc)
        left = MARGIN_L + c * (pw + GAP_W)
        bottom = fh - MARGIN_T - (r + 1) * ph - r * GAP_H
        ax.append(fig.add_axes((left / fw, bottom / fh, pw / fw, ph / fh)))
    kw = dict(origin="lower", extent=ext, interpolation="nearest")

    def colorbar(im, a, **ckw):
        # as tall as the map: an inset in the map's own axes coordinates
        cax = a.inset_axes((1.0 + 0.08 / pw, 0.0, 0.15 / pw, 1.0))  # 0.15 in wide
        return fig.colorbar(im, cax=cax, **ckw)

    valid = t.valid if t.valid is not None else np.full(t.shape, MEASURED, np.uint8)
    unknown = valid == UNKNOWN
    elev = np.ma.masked_where(unknown | ~np.isfinite(t.elevation), t.elevation)
    ax[0].imshow(_hillshade(t.elevation, t.resolution_m), cmap="gray", vmin=0, vmax=1, **kw)
    im = ax[0].imshow(elev, cmap="terrain", alpha=0.65, **kw)
    colorbar(im, ax[0], label="m")
    ax[0].set_title("elevation")

    if t.count is not None:
        cnt = np.ma.masked_where(t.count <= 0, t.count)
        im = ax[1].imshow(cnt, cmap="viridis", **kw)
        colorbar(im, ax[1], label="points")
        ax[1].set_title("points per cell")
    else:
        ax[1].text(0.5, 0.5, "no point counts (DEM)", ha="center", va="center",
                   transform=ax[1].transAxes)
        ax[1].set_title("points per cell")

    if t.variance is not None:
        sd = np.ma.masked_where(unknown, np.sqrt(np.maximum(t.variance, 0.0)))
        lo, hi, top = robust_range(sd.compressed())
        if top <= ROBUST_CLIP_RATIO * hi:  # no outliers: the whole range
            hi = top if top > lo else hi
        im = ax[2].imshow(sd, cmap="magma", vmin=lo, vmax=hi, **kw)
        if top > ROBUST_CLIP_RATIO * hi:  # a few cells on object edges spread far more
            colorbar(im, ax[2],
                     label=f"m (colours to the {ROBUST_PERCENTILE:g}th percentile; max {top:.2f} m)")
        else:
            colorbar(im, ax[2], label="m")
        ax[2].set_title("height spread (std) in cell")
    else:
        ax[2].text(0.5, 0.5, "no variance (DEM)", ha="center", va="center", transform=ax[2].transAxes)
        ax[2].set_title("height spread (std) in cell")

    cmap = ListedColormap(["#3b3b3b", "#4caf50", "#ffc107"])
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5], cmap.N)
    im = ax[3].imshow(valid, cmap=cmap, norm=norm, **kw)
    cb = colorbar(im, ax[3], ticks=[UNKNOWN, MEASURED, FILLED])
    cb.ax.set_yticklabels(["unknown", "measured", "filled"])
    ax[3].set_title("valid")

    ax[4].imshow(_hillshade(t.elevation, t.resolution_m), cmap="gray", vmin=0, vmax=1, **kw)
    ob = np.ma.masked_where(~t.obstacles, np.ones(t.shape))
    ax[4].imshow(ob, cmap=ListedColormap(["#d32f2f"]), vmin=0, vmax=1, **kw)
    unk = np.ma.masked_where(~unknown, np.ones(t.shape))
    ax[4].imshow(unk, cmap=ListedColormap(["#202020"]), vmin=0, vmax=1, **kw)
    thr = t.metadata.get("ingest", {}).get("obstacle_height_m")
    sep = ",\n" if pw < 3.2 else ", "
    enclosed = draw_enclosed(ax[4], t, ext) is not None
    ax[4].set_title(f"obstacles{f' > {thr:.2f} m' if thr is not None else ''} (red)" + sep
                    + "unknown (black)" + (sep + "enclosed, unreachable (hatched)" if enclosed else ""))

    im = ax[5].imshow(t.uncertainty, cmap="cividis", vmin=0.0, vmax=1.0, **kw)
    colorbar(im, ax[5], label="U (cost per m)")
    ax[5].set_title("uncertainty")

    # about one x tick label per inch (six-digit UTM values stay apart), one y per half inch
    nx, ny = max(2, int(pw / 0.95)), max(2, int(ph / 0.45))
    for a in ax:
        a.set_xlabel("x [m]", fontsize=8)
        a.set_ylabel("y [m]", fontsize=8)
        a.ticklabel_format(useOffset=False, style="plain")
        a.xaxis.set_major_locator(MaxNLocator(nbins=nx, steps=[1, 2, 2.5, 5, 10]))
        a.yaxis.set_major_locator(MaxNLocator(nbins=ny, steps=[1, 2, 2.5, 5, 10]))
        a.tick_params(labelsize=7)
        a.title.set_fontsize(9)
    name = title or t.name or "terrain"
    fig.suptitle(f"{name}: {H} x {W} cells at {t.resolution_m:g} m", y=1 - 0.2 / fh, va="top",
                 fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    try:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".").lower() or "png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if tmp.exists():
            tmp.unlink()
    return path
