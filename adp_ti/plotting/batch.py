"""The figure of ``adp-ti bench batch``: plans per second against the number of
queries the ``local`` engine interleaves."""

from __future__ import annotations

from pathlib import Path


def plot_interleave_sweep(series: dict, path, title: str = "local engine: interleaved queries",
                          sequential: dict | None = None) -> Path:
    """``series``: {label: [(k, plans_per_s), ...]}; ``sequential``: {label: plans_per_s}
    of the sequential ``Planner.plan`` loop, drawn as dashed lines of the same colour."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, pts in series.items():
        pts = sorted(pts)
        ks = [k for k, _ in pts]
        (line,) = ax.plot(ks, [v for _, v in pts], marker="o", label=f"{label}: local")
        if sequential and label in sequential:
            ax.axhline(sequential[label], ls="--", color=line.get_color(), lw=1,
                       label=f"{label}: sequential loop")
    ax.set_xscale("log", base=2)
    all_k = sorted({k for pts in series.values() for k, _ in pts})
    ax.set_xticks(all_k)
    ax.set_xticklabels([str(k) for k in all_k])
    ax.set_xlabel("queries interleaved, k (k = 1: one query at a time)")
    ax.set_ylabel("plans per second")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


#: Colour of each status on the batch figure (others: the colours of ``OTHER_STATUSES``).
STATUS_COLOURS = {"SUCCESS": "#2ca02c", "NO_VALID_PATH": "#d62728", "TIMED_OUT": "#ff7f0e",
                  "START_OCCUPIED": "#8c564b", "GOAL_OCCUPIED": "#e377c2",
                  "START_OUTSIDE_MAP": "#17becf", "GOAL_OUTSIDE_MAP": "#bcbd22",
                  "CANCELLED": "#9467bd"}
OTHER_STATUSES = ("#7f7f7f", "#1f77b4", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896")


def _status_colours(statuses) -> dict:
    out, spare = {}, iter(OTHER_STATUSES * 4)
    for s in statuses:
        out[s] = STATUS_COLOURS.get(s) or next(spare)
    return out


def batch_figure(terrain, records: list, title: str = ""):
    """The figure of a batch's results (a Figure, not yet written): left, the map with
    every query's start (circle) and goal (triangle) joined by a thin line, coloured by
    status (the paths of records that hold poses drawn too); right, the histogram of the
    planning times stacked by status.  ``records``: the dicts of a result file
    (:func:`adp_ti.batch.read_records`), so a resumed batch shows all its queries."""
    import numpy as np
    from matplotlib.lines import Line2D

    from .path import _plt, draw_map, map_handles

    plt = _plt()
    x0, x1, y0, y1 = terrain.extent_m
    wide = (x1 - x0) > 1.4 * (y1 - y0)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(15, 7.5) if wide else (14, 9),
                                 gridspec_kw={"width_ratios": [1.35 if wide else 1.1, 1]})
    fig.subplots_adjust(left=0.06, right=0.97, top=0.88, bottom=0.19, wspace=0.22)
    draw_map(ax, terrain)
    counts = {}
    for d in records:
        counts[d["status"]] = counts.get(d["status"], 0) + 1
    order = sorted(counts, key=lambda s: (s != "SUCCESS", -counts[s], s))
    colour = _status_colours(order)
    for d in records:
        c = colour[d["status"]]
        st, go = d.get("start") or (), d.get("goal") or ()
        P = np.asarray(d.get("poses") or [], dtype=float).reshape(-1, 3)
        if len(P) >= 2:
            ax.plot(P[:, 0], P[:, 1], "-", color=c, lw=0.8, alpha=0.6, zorder=4)
        if len(st) >= 2 and len(go) >= 2:
            bad = d["status"] != "SUCCESS"  # failures drawn larger, on top
            if len(P) < 2:
                ax.plot([st[0], go[0]], [st[1], go[1]], "--" if bad else "-", color=c,
                        lw=1.1 if bad else 0.6, alpha=0.8 if bad else 0.35, zorder=5 if bad else 4)
            ax.plot(st[0], st[1], "o", color=c, mec="k", mew=0.5, ms=8 if bad else 6, zorder=7 if bad else 6)
            ax.plot(go[0], go[1], "^", color=c, mec="k", mew=0.5, ms=8 if bad else 6, zorder=7 if bad else 6)
    ends = np.asarray([p[:2] for d in records for p in (d.get("start"), d.get("goal"))
                       if p and len(p) >= 2], dtype=float).reshape(-1, 2)
    if ends.size and (ends[:, 0].min() < x0 or ends[:, 0].max() > x1 or ends[:, 1].min() < y0
                      or ends[:, 1].max() > y1):  # a query outside the map: widen to show it
        pad = 0.03 * max(x1 - x0, y1 - y0)
        ax.set_xlim(min(x0, ends[:, 0].min()) - pad, max(x1, ends[:, 0].max()) + pad)
        ax.set_ylim(min(y0, ends[:, 1].min()) - pad, max(y1, ends[:, 1].max()) + pad)
    ax.set_title("starts (circles) and goals (triangles) by status", fontsize=11)
    status_handles = [Line2D([], [], ls="", marker="s", ms=9, color=colour[s],
                             label=f"{s} ({counts[s]})") for s in order]
    marks = [Line2D([], [], ls="", marker="o", color="w", mec="k", ms=7, label="start"),
             Line2D([], [], ls="", marker="^", color="w", mec="k", ms=7, label="goal"),
             Line2D([], [], color="0.3", lw=0.8, label="path (record with poses) or start-goal line")]
    t = {s: np.asarray([float(d.get("time_s") or 0.0) for d in records if d["status"] == s])
         for s in order}
    allt = np.concatenate(list(t.values())) if t else np.zeros(0)
    if allt.size:
        lo, hi = max(float(allt.min()), 1e-4), max(float(allt.max()), 1e-3)
        logx = hi / lo > 30
        bins = np.geomspace(lo, hi * 1.001, 30) if logx else np.linspace(0, hi * 1.001, 30)
        bx.hist([np.maximum(t[s], lo) if logx else t[s] for s in order], bins=bins, stacked=True,
                color=[colour[s] for s in order], label=order, edgecolor="white", lw=0.4)
        if logx:
            bx.set_xscale("log")
        med = float(np.median(allt))
        bx.axvline(med, color="k", ls="--", lw=1.0)
        marks.append(Line2D([], [], color="k", ls="--", lw=1.0, label=f"median time {med:.3f} s"))
    bx.set_xlabel("planning time per query [s]", fontsize=11)
    bx.set_ylabel("queries", fontsize=11)
    bx.grid(alpha=0.3)
    bx.set_title("planning time, stacked by status", fontsize=11)
    for a in (ax, bx):
        a.tick_params(labelsize=10)
    handles = status_handles + marks + map_handles(ax)
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 4), fontsize=10,
               frameon=False, bbox_to_anchor=(0.5, 0.005))
    ok = counts.get("SUCCESS", 0)
    fig.suptitle(title or f"{terrain.name or 'batch'}: {len(records)} queries, {ok} succeeded, "
                 f"{len(records) - ok} failed", fontsize=13, fontweight="bold")
    return fig


def plot_batch_results(terrain, records: list, path, title: str = "") -> Path:
    """Write :func:`batch_figure` to ``path`` (PNG/PDF/SVG by extension); returns it."""
    from .path import save_figure

    return save_figure(batch_figure(terrain, records, title), path, dpi=130)
