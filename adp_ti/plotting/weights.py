"""Figures of the fuzzy weight network (paper Figs. 2-4), from NumPy arrays.

Nothing here trains or evaluates the network: the caller (``adp-ti train-weights``)
passes the arrays, so this module needs matplotlib and NumPy only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    _plt().close(fig)
    return path


def predicted_vs_desired(desired: np.ndarray, predicted: np.ndarray, cost_names: Sequence[str],
                         path, title: str = "validation set") -> Path:
    """Paper Fig. 2: network output against the expert's desired output, one panel per
    weight (N, 8 arrays)."""
    plt = _plt()
    desired, predicted = np.asarray(desired), np.asarray(predicted)
    fig, axes = plt.subplots(2, 4, figsize=(13, 6.2))
    for i, ax in enumerate(axes.ravel()):
        d, p = desired[:, i], predicted[:, i]
        lo, hi = float(min(d.min(), p.min())), float(max(d.max(), p.max()))
        pad = 0.05 * (hi - lo) + 1e-3
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="0.6", lw=1)
        ax.scatter(d, p, s=5, alpha=0.5)
        rms = float(np.sqrt(np.mean((p - d) ** 2)))
        ax.set_title(f"w_{cost_names[i]}  (RMS error {rms:.3f})", fontsize=10)
        ax.set_xlabel("desired")
        ax.set_ylabel("predicted")
    fig.suptitle(f"Fuzzy network: predicted vs desired cost weights ({title})")
    fig.tight_layout()
    return _save(fig, path)


def weight_grid(levels: Sequence[float], weights: np.ndarray, mode_names: Sequence[str],
                cost_names: Sequence[str], path) -> Path:
    """Paper Fig. 3: the eight weights per mode for obstacle density (rows) and ground
    roughness (columns) in ``levels``; ``weights`` is (len(levels), len(levels), modes, 8)."""
    plt = _plt()
    weights = np.asarray(weights)
    n, n_modes = len(levels), len(mode_names)
    fig, axes = plt.subplots(n, n, figsize=(4.2 * n, 3.0 * n), sharey=True)
    axes = np.atleast_2d(axes)
    x = np.arange(len(cost_names))
    width = 0.8 / n_modes
    for a, dens in enumerate(levels):
        for b, rough in enumerate(levels):
            ax = axes[a, b]
            for m in range(n_modes):
                ax.bar(x + (m - (n_modes - 1) / 2) * width, weights[a, b, m], width,
                       label=mode_names[m])
            ax.set_xticks(x, [f"w_{c}" for c in cost_names], fontsize=8)
            ax.set_title(f"density {dens:g}, roughness {rough:g}", fontsize=10)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Cost weights by task mode and environment")
    fig.tight_layout()
    return _save(fig, path)


def loss_curves(train_loss: Sequence[float], val_loss: Sequence[float], path) -> Path:
    """Paper Fig. 4: training and validation loss per epoch (log scale)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ep = np.arange(len(train_loss))
    ax.semilogy(ep, train_loss, label="training")
    ax.semilogy(ep, val_loss, label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("E = 1/2 sum (y_d - y)^2 per sample")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("Fuzzy network training")
    fig.tight_layout()
    return _save(fig, path)
