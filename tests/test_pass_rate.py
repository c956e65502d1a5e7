"""The pass rate that explains itself (path_metrics' pass_fail_by_term, the plan summary)
and "no obstacle within 75 m" wherever an obstacle distance has nothing to measure."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import adp_ti
from adp_ti.cli import app
from adp_ti.model.metrics import score_path
from adp_ti.model.path import NO_OBSTACLE_TEXT, explain_pass_rate, path_metrics
from adp_ti.planner import Planner
from adp_ti.scenes import paper_scene


def _uncertain_field(tmp_path=None):
    """A flat 50 m x 20 m field, no obstacles, uncertain (U = 0.8) east of x = 25 m."""
    H, W = 40, 100
    X = np.arange(W) * 0.5 + 0.25
    unc = np.where(X[None, :] > 25.0, 0.8, 0.0).repeat(H, 0).astype(np.float32)
    t = adp_ti.Terrain(elevation=np.zeros((H, W), np.float32), resolution_m=0.5, uncertainty=unc,
                       name="field")
    return t if tmp_path is None else t.save(tmp_path / "field.npz")


@pytest.fixture(scope="module")
def field():
    return _uncertain_field()


def test_the_explained_shares_sum_to_the_failing_share(field):
    pl = Planner(field)
    r = pl.plan((5.0, 10.0, 0.0), (45.0, 10.0, 0.0))
    assert r.ok
    m = r.metrics
    by = m["pass_fail_by_term"]
    assert sum(by.values()) == pytest.approx(1.0 - m["pass_rate"], abs=1e-12)
    # east of 25 m every point costs 1 + 0.8 per metre: uncertainty is what fails them
    x = r.path.poses[:, 0] + 0.5 * pl.vehicle.wheelbase_m  # the vehicle centre reads U
    assert max(by, key=by.get) == "u"
    assert by["u"] == pytest.approx(np.mean(x > 25.5), abs=0.05)
    assert m["unit_cost_by_term"]["u"] > 0.2 and m["unit_cost_by_term"]["l"] == pytest.approx(1.0, abs=0.02)
    assert "terrain uncertainty" in explain_pass_rate(m)


def test_interference_is_its_own_share():
    t = paper_scene("high")
    ev = Planner(t, smooth=False).evaluator
    # a straight line through the map: some points hit obstacles or scrape
    m, path = score_path(ev, np.array([[5.0, 5.0], [95.0, 145.0]]))
    bad = ~path.valid
    assert bad.any()
    by = m["pass_fail_by_term"]
    assert by["interference"] == pytest.approx(bad.mean(), abs=1e-12)
    assert sum(by.values()) == pytest.approx(1.0 - m["pass_rate"], abs=1e-12)


def test_paper_scene_plans_explain_their_pass_rate():
    t = paper_scene("low")
    pl = Planner(t)
    r = pl.plan((10.0, 10.0, 0.0), (80.0, 130.0, math.pi / 2))
    assert r.ok
    by = r.metrics["pass_fail_by_term"]
    assert sum(by.values()) == pytest.approx(1.0 - r.metrics["pass_rate"], abs=1e-12)
    assert all(v > 0 for v in by.values())
    # recomputed with explicit scoring weights, the same shares
    again = path_metrics(r.path, scoring_weights=adp_ti.DEFAULT_WEIGHTS)
    assert again["pass_fail_by_term"] == pytest.approx(by)


def test_no_obstacles_in_every_output(tmp_path):
    npz = _uncertain_field(tmp_path)
    runner = CliRunner()
    out, csv_out = tmp_path / "o.json", tmp_path / "o.csv"
    r = runner.invoke(app, ["plan", "--terrain", str(npz), "--start", "5,10,0", "--goal", "45,10,0",
                            "--out", str(out), "--csv", str(csv_out)])
    assert r.exit_code == 0, r.output
    assert f"obstacle distance {NO_OBSTACLE_TEXT}" in r.output
    assert "inf" not in r.output
    assert "fail: terrain uncertainty" in r.output  # the pass rate explains itself
    d = json.loads(out.read_text())
    assert d["metrics"]["min_obstacle_dist_m"] is None and d["metrics"]["mean_obstacle_dist_m"] is None
    assert d["metrics"]["obstacle_free_share"] == 1.0
    with open(csv_out) as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(row["obstacle_dist_m"] == "" for row in rows)
    # the batch record: null, the failing terms and the smoother's report, valid JSON
    from adp_ti.batch import plan_many

    recs = plan_many(_uncertain_field(), [((5.0, 10.0, 0.0), (45.0, 10.0, 0.0))], progress=False)
    rec = recs[0].to_record()
    assert rec["status"] == "SUCCESS" and rec["min_obstacle_dist_m"] is None
    assert sum(rec["pass_fail_by_term"].values()) == pytest.approx(1.0 - rec["pass_rate"], abs=1e-12)
    assert "u" in rec["pass_fail_by_term"] and "cost_after" in rec["smoother"]
    json.dumps(rec, allow_nan=False)
    # a map with obstacles: distances, and no empty cell
    t = paper_scene("high")
    r2 = Planner(t).plan((10.0, 10.0, 0.0), (60.0, 40.0, math.pi / 2))
    assert r2.ok and r2.metrics["min_obstacle_dist_m"] is not None
    r2.path.write_csv(tmp_path / "p.csv")
    with open(tmp_path / "p.csv") as fh:
        assert all(row["obstacle_dist_m"] != "" for row in csv.DictReader(fh))
