"""Fuzzy cost-weight commands: ``train-weights`` and ``weights``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import app, friendly

#: Obstacle density and roughness levels of the paper's Fig. 3.
FIG3_LEVELS = (20.0, 50.0, 80.0)


@app.command("train-weights")
@friendly
def train_weights(
    out: Path = typer.Option(Path("fuzzy-weights"), "--out",
                             help="Folder for fuzzy_weights.npz (use adp_ti/data to replace "
                                  "the shipped parameters)."),
    plots: Optional[Path] = typer.Option(None, "--plots",
                                         help="Folder for Figs. 2-4 (default: --out)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", min=0,
                                         help="Training epochs (default: the shipped setting)."),
    seed: Optional[int] = typer.Option(None, "--seed",
                                       help="Seed of samples, initial weights and batch order "
                                            "(default: the rule base's)."),
    no_plots: bool = typer.Option(False, "--no-plots", help="Skip the figures."),
):
    """Train the fuzzy weight network on the expert rule base, save it, draw Figs. 2-4."""
    import numpy as np
    from tqdm import tqdm

    from ..weights import fuzzy as W
    from ..model.costs import COST_NAMES

    n_epochs = W.DEFAULT_EPOCHS if epochs is None else epochs
    bar = tqdm(total=n_epochs, desc="train-weights", unit="epoch", leave=False,
               disable=None)  # no bar (no \r updates) where stderr is not a terminal

    def on_epoch(epoch, tr, va):
        bar.set_postfix(train=f"{tr:.2e}", val=f"{va:.2e}", refresh=False)
        bar.update(1)

    try:
        res = W.train(epochs=n_epochs, seed=seed, on_epoch=on_epoch)
    finally:
        bar.close()
    path = res.save(Path(out) / W.PARAMS_FILE)
    modes, X, Y = res.validation
    P = res.net.predict(modes, X)
    typer.echo(f"trained {n_epochs} epochs (seed {res.settings['seed']}) in {res.seconds:.1f} s")
    typer.echo(f"loss E per sample: train {res.train_loss[-1]:.3e}  "
               f"validation {res.val_loss[-1]:.3e}  (start {res.train_loss[0]:.3e})")
    typer.echo(f"validation |y - y_d|: max {np.abs(P - Y).max():.4f}  "
               f"RMS {np.sqrt(np.mean((P - Y) ** 2)):.4f}")
    typer.echo(f"parameters: {path}")
    if no_plots:
        return
    from ..plotting import weights as figs

    folder = Path(plots) if plots is not None else Path(out)
    grid = np.array([[d, r, 100.0, 100.0] for d in FIG3_LEVELS for r in FIG3_LEVELS])
    n = len(FIG3_LEVELS)
    fig3 = np.stack([res.net.predict(np.full(len(grid), m), grid) for m in range(W.N_MODES)],
                    axis=1).reshape(n, n, W.N_MODES, len(COST_NAMES))
    written = [
        figs.predicted_vs_desired(Y, P, COST_NAMES, folder / "fig2_predicted_vs_desired.png"),
        figs.weight_grid(FIG3_LEVELS, fig3, W.MODES, COST_NAMES, folder / "fig3_weight_grid.png"),
        figs.loss_curves(res.train_loss, res.val_loss, folder / "fig4_loss.png"),
    ]
    for p in written:
        typer.echo(f"figure: {p}")


@app.command("weights")
@friendly
def weights_cmd(
    mode: str = typer.Argument(..., help="conveying, reconnaissance, sweeping, takeoff_landing "
                                         "or 1-4."),
    density: Optional[float] = typer.Option(None, "--density", help="Obstacle density 0-100 "
                                                                    "(default 50, or --map)."),
    unevenness: Optional[float] = typer.Option(None, "--unevenness",
                                               help="Ground unevenness 0-100 (default 50, or "
                                                    "--map)."),
    energy: float = typer.Option(100.0, "--energy", help="Energy margin 0-100."),
    health: float = typer.Option(100.0, "--health", help="Vehicle health 0-100."),
    terrain: Optional[Path] = typer.Option(None, "--map",
                                           help="Terrain .npz to measure density/unevenness."),
    params: Optional[Path] = typer.Option(None, "--params",
                                          help="Parameters file (default: shipped)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
):
    """Print the cost weights of a task mode with the network's explanation."""
    import json

    from ..weights import fuzzy as W

    terr = None
    if terrain is not None:
        from ..model.terrain import Terrain

        terr = Terrain.load(terrain)
    net = W.load_net(params) if params is not None else None
    cw = W.cost_weights(mode, density, unevenness, energy, health, terrain=terr, net=net)
    typer.echo(json.dumps(cw.as_dict(), indent=2) if as_json else cw.explain())

