"""The experiment runner: the ablation switches, the pairs, the tables, and a quick run of
``adp-ti experiments`` that writes every table and figure file."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from adp_ti import ConfigError, Vehicle
from adp_ti.experiments import (ABLATIONS, COMPARISON, COLUMNS, ExperimentConfig, adp_planner,
                                make_pairs, no_uf_weights, plane_fit_vehicle, write_table)
from adp_ti.reference.physics import suspension_equilibrium


def test_plane_fit_vehicle_is_a_rigid_four_point_plane():
    v = plane_fit_vehicle()
    assert v.com_height_m == 0.0
    assert v.underbody_offset_m == pytest.approx(Vehicle().underbody_offset_m)
    assert v.ground_clearance_m == Vehicle().ground_clearance_m
    rng = np.random.default_rng(0)
    z = rng.normal(0.0, 0.15, size=(200, 4))  # fl, fr, rl, rr
    z[:10] += np.array([0.5, -0.5, -0.5, 0.5])  # strong twist: the real vehicle lifts a wheel
    st = suspension_equilibrium(z, v)
    L, T = v.wheelbase_m, v.track_m
    dp = (z[:, 0] - z[:, 2]) + (z[:, 1] - z[:, 3])
    dr = (z[:, 1] - z[:, 0]) + (z[:, 3] - z[:, 2])
    assert np.allclose(st.pitch_rad, dp / (2 * L), atol=1e-9)
    assert np.allclose(st.roll_rad, dr / (2 * T), atol=1e-9)
    assert not np.any(st.lift_off)
    assert np.any(suspension_equilibrium(z[:10], Vehicle()).lift_off)


def test_ablation_switches():
    w = no_uf_weights()
    assert w[0] == 0 and w[6] == 0 and w[2] == 1.0
    from adp_ti import scenes

    t = scenes.small_scene("low", seed=1)
    p = adp_planner(t, "ADP no clearance", 5.0)
    assert p.cost_params.clearance_margin_m < -100
    assert adp_planner(t, "ADP plane fit", 5.0).vehicle.com_height_m == 0.0
    assert np.array_equal(adp_planner(t, "ADP no u/f terms", 5.0).explicit_weights, w)
    with pytest.raises(ConfigError):
        adp_planner(t, "ADP turbo", 5.0)


def test_pairs_are_seeded_and_valid():
    from adp_ti import scenes
    from adp_ti.baselines import point_mass_grid
    from adp_ti.reference.evaluator import NumpyEvaluator

    t = scenes.small_scene("high", seed=3)
    a = make_pairs(t, 3, 5, 15.0)
    b = make_pairs(t, 3, 5, 15.0)
    assert all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a, b))
    ev = NumpyEvaluator(t)
    free = point_mass_grid(t)
    for s, g in a:
        assert ev.evaluate_path(np.stack([s, g])).all_valid
        assert math.hypot(*(s[:2] - g[:2])) >= 15.0
        for p in (s, g):
            assert free[t.world_to_cell(p[0], p[1])]


def test_config_is_checked():
    with pytest.raises(ConfigError):
        ExperimentConfig(runs=0)
    with pytest.raises(ConfigError):
        ExperimentConfig(scene_size="huge")
    q = ExperimentConfig(runs=20, quick=True)
    assert q.runs == 2 and q.real_runs == 1


def test_write_table_mean_std_ci(tmp_path):
    from adp_ti.model.metrics import summarise

    rows = [{"planner": "X", "solved": 3, "pairs": 3, "common": 3,
             **{k: summarise([1.0, 2.0, 3.0]) for k, _, _ in COLUMNS}}]
    md, cs = write_table(rows, COLUMNS, tmp_path / "t", "T")
    text = md.read_text()
    # three values: mean and std (the CI is shown from CI_MIN_N values on; the CSV has it)
    assert "| X | 3/3 |" in text and "2.000 ± 1.000 |" in text and "CI ±" not in text
    with open(cs) as fh:
        r = list(csv.DictReader(fh))
    assert float(r[0]["time_s_mean"]) == 2.0 and float(r[0]["time_s_ci95"]) == pytest.approx(2.4841, abs=1e-4)


def test_quick_run_writes_every_table_and_figure(tmp_path):
    pytest.importorskip("ompl")
    pytest.importorskip("torch")
    from adp_ti.cli import app

    out = tmp_path / "exp"
    res = CliRunner().invoke(app, ["experiments", "--quick", "--no-real", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "table: " in res.output and "report: " in res.output
    for stem in ("table2_low_density", "table3_high_density", "table_ablation_low",
                 "table_ablation_high", "table_modes"):
        assert (out / f"{stem}.md").stat().st_size > 100
        with open(out / f"{stem}.csv") as fh:
            rows = list(csv.DictReader(fh))
        names = ABLATIONS if "ablation" in stem else (COMPARISON if "table_modes" not in stem else None)
        if names:
            assert [row["planner"] for row in rows] == list(names)
    for scene in ("low", "high"):
        for kind in ("paths", "cost", "interference", "obstacle_hist", "steering"):
            assert (out / f"fig_{kind}_{scene}.png").stat().st_size > 5000
    for f in ("fig_3d_low.png", "fig_modes_paths.png", "fig_modes_hist.png", "runs.csv",
              "report.md", "summary.json"):
        assert (out / f).stat().st_size > 500, f
    with open(out / "runs.csv") as fh:
        runs = list(csv.DictReader(fh))
    # 2 pairs x (6 planners x 2 scenes + 3 ablations x 2 scenes + ADP copied) + 2 x 4 modes
    assert len(runs) == 2 * (6 * 2 + 4 * 2) + 2 * 4
    ok = [r for r in runs if r["ok"] == "1"]
    assert len(ok) >= 0.8 * len(runs)
    assert all(0.0 <= float(r["pass_rate"]) <= 1.0 for r in ok)
    # every ADP variant's path is valid under the full vehicle model (0 interference),
    # except the ablations, which are planned with a reduced one
    for row in ok:
        if row["planner"] in ("ADP", "ADP (fuzzy)", "ADP (smoothed)") or row["block"] == "modes":
            assert float(row["interference_share"]) == 0.0, row
