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
