"""The experiments' output reads well: a CI only where it says something, tables no wider
than TABLE_COLUMNS metrics, and progress lines when the output is a log."""

from __future__ import annotations

import math

import numpy as np

from adp_ti import experiments as ex


def _stat(n, mean=399.6, std=545.3, ci=4899.0):
    return {"n": n, "mean": mean, "std": std, "ci95": ci}


def test_the_ci_shows_from_enough_values_on():
    assert "CI" not in ex._fmt_cell(_stat(2), "{:.1f}")
    assert ex._fmt_cell(_stat(2), "{:.1f}") == "399.6 ± 545.3"
    assert ex._fmt_cell(_stat(1), "{:.1f}") == "399.6"
    assert "(CI ± 4899.0)" in ex._fmt_cell(_stat(ex.CI_MIN_N), "{:.1f}")
    assert ex._fmt_cell(_stat(0), "{:.1f}") == "–"


def test_wide_tables_are_split(tmp_path):
    cols = [(f"m{k}", f"metric {k}", "{:.2f}") for k in range(16)]
    rows = [{"planner": p, "solved": 2, "pairs": 2, "common": 2,
             **{f"m{k}": _stat(2, k, 0.1, math.nan) for k in range(16)}} for p in ("A", "B")]
    md, _csv = ex.write_table(rows, cols, tmp_path / "t", "wide")
    heads = [ln for ln in md.read_text().splitlines() if ln.startswith("| planner")]
    assert len(heads) == 2
    assert all(ln.count("|") - 3 <= ex.TABLE_COLUMNS for ln in heads)
    assert "metric 0" in heads[0] and "metric 15" in heads[1]


def test_progress_lines_when_the_output_is_a_log(tmp_path, monkeypatch):
    monkeypatch.setattr(ex, "PROGRESS_EVERY_S", 0.0)
    said = []
    cfg = ex.ExperimentConfig(runs=1, quick=True, scene_size="small", real_terrain=None,
                              modes=False, ablations=False)
    ex.run_experiments(tmp_path, cfg, progress=True, echo=said.append)
    plans = [s for s in said if s.startswith("experiments:") and " of " in s]
    assert plans, said
    assert any("all" in s and "writing the tables and figures" in s for s in said)
    assert np.all(np.diff([int(s.split()[1]) for s in plans]) > 0)
