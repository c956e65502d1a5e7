"""The figure of ``adp-ti bench scale``: time and memory against map size and path length
(log-log)."""

from __future__ import annotations


def plot_scale(rows, query_m, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_size = sorted((r for r in rows if r["length_m"] == query_m), key=lambda r: r["cells"])
    big = max(r["size_m"] for r in rows)
    by_len = sorted((r for r in rows if r["size_m"] == big), key=lambda r: r["length_m"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, data, xkey, xlabel, title in (
            (axes[0], by_size, "size_m", "map side [m] (0.5 m cells)", f"a {query_m:g} m query on maps of growing size"),
            (axes[1], by_len, "length_m", "query length [m]", f"queries of growing length on the {big:g} m map")):
        x = [r[xkey] for r in data]
        ys = []
        for key, label, style in (("terrain_s", "Terrain(...)", "s-"), ("planner_s", "Planner(...)", "^-"),
                                  ("first_plan_s", "first plan", "o-"), ("warm_plan_s", "second plan", "o--")):
            y = [max(r[key], 1e-3) for r in data]
            ys += y
            ax.loglog(x, y, style, label=label)
        # head room above the curves for the legend (upper left)
        ax.set_ylim(0.7 * min(ys), 12.0 * max(ys))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("time [s]")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax2 = ax.twinx()
        ax2.semilogx(x, [r["peak_rss_gib"] for r in data], "k:", label="peak memory")
        ax2.set_ylabel("peak memory [GiB]")
        ax2.set_ylim(0, 1.6 * max(r["peak_rss_gib"] for r in data))  # the line below the legend
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    fig.savefig(path, dpi=110)
    plt.close(fig)
