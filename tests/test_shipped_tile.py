"""The real LiDAR tile shipped with the package (adp_ti/data/autzen_trim.las, PDAL's Autzen
test tile, international feet): found through importlib.resources, installed as package
data with its licence, ingested in metres, planned on, and used by the experiments by
default (saying so in one line whenever the real-terrain block is skipped)."""

from __future__ import annotations

import fnmatch
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from adp_ti import experiments as exp

ROOT = Path(__file__).resolve().parents[1]


def _data(name):
    return resources.files("adp_ti").joinpath("data", name)


def test_tile_and_licence_are_package_data():
    tile, lic = _data("autzen_trim.las"), _data("LICENSE-autzen.txt")
    assert tile.is_file() and lic.is_file()
    assert 3_500_000 < len(tile.read_bytes()) < 4_000_000
    assert tile.read_bytes()[:4] == b"LASF"
    text = lic.read_text()
    assert "PDAL" in text and "BSD" in text and "Howard Butler" in text
    assert "Redistributions in binary form must reproduce" in text
    assert exp.default_real_terrain() == str(tile)
    # an installed (non-editable) package gets them too: pyproject's package-data covers both
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = conf["tool"]["setuptools"]["package-data"]["adp_ti.data"]
    for name in ("autzen_trim.las", "LICENSE-autzen.txt"):
        assert any(fnmatch.fnmatch(name, g) for g in globs), name


@pytest.fixture(scope="module")
def tile_terrain():
    pytest.importorskip("laspy")
    from adp_ti.io import ingest

    return ingest(exp.default_real_terrain(), resolution_m=1.0)


def test_shipped_tile_ingests_feet_as_metres(tile_terrain):
    t, rep = tile_terrain
    assert rep.units_xy == "foot" and rep.scale_z_m == pytest.approx(0.3048)
    assert rep.points_in_file == 110_000
    # about 359 m x 172 m (1,178 ft x 564 ft if the feet were taken for metres)
    w, h = t.width * t.resolution_m, t.height * t.resolution_m
    assert 350 < w < 370 and 165 < h < 180
    e = t.elevation[np.isfinite(t.elevation)]
    assert 123.0 < e.min() < 126.0 and 145.0 < e.max() < 160.0  # 406-520 ft
    assert 0.05 < t.obstacles.mean() < 0.4  # buildings and trees


def test_a_query_on_the_shipped_tile_plans(tile_terrain):
    from adp_ti import Planner
    from adp_ti.evaluation.taichi_evaluator import Evaluator
    from adp_ti.model.metrics import score_path

    t, _ = tile_terrain
    (start, goal), = exp.make_pairs(t, 1, seed=2, min_dist_m=40.0)
    r = Planner(t, max_time_s=30.0).plan(start, goal)
    assert r.ok, r.message
    assert np.hypot(*(r.path.poses[-1, :2] - goal[:2])) < 0.6
    m = score_path(Evaluator(t), r.path)[0]
    assert m["length_m"] >= 40.0 and m["interference_share"] == 0.0


def test_experiments_use_the_shipped_tile_by_default():
    lines = []
    cfg = exp.ExperimentConfig(quick=True)
    assert cfg.real_terrain == exp.DEFAULT_REAL
    assert exp._resolve_real_terrain(cfg, lines.append) == exp.default_real_terrain()
    assert lines == []
    # a given file is taken as it is
    assert exp._resolve_real_terrain(exp.ExperimentConfig(real_terrain="x.las"), lines.append) == "x.las"
    assert lines == []


@pytest.mark.parametrize("cfg, says", [
    (dict(real_terrain=None), "none asked for"),
    (dict(scene_size="small"), "scene_size='small'"),
])
def test_a_skipped_real_block_is_said_in_one_line(cfg, says):
    lines = []
    assert exp._resolve_real_terrain(exp.ExperimentConfig(**cfg), lines.append) is None
    assert len(lines) == 1 and lines[0].startswith("real-terrain block skipped") and says in lines[0]


def test_a_missing_tile_is_said(monkeypatch):
    monkeypatch.setattr(exp, "default_real_terrain", lambda: None)
    lines = []
    assert exp._resolve_real_terrain(exp.ExperimentConfig(), lines.append) is None
    assert len(lines) == 1 and "autzen_trim.las is missing" in lines[0]


@pytest.mark.parametrize("args, real", [([], exp.DEFAULT_REAL), (["--no-real"], None)])
def test_cli_experiments_default_to_the_shipped_tile(monkeypatch, tmp_path, args, real):
    from typer.testing import CliRunner

    from adp_ti.cli import app

    seen = {}

    def fake_run(out, cfg, progress=True, echo=print):
        seen["cfg"] = cfg
        return {"files": []}

    monkeypatch.setattr(exp, "run_experiments", fake_run)
    res = CliRunner().invoke(app, ["experiments", "--quick", "--out", str(tmp_path)] + args)
    assert res.exit_code == 0, res.output
    assert seen["cfg"].real_terrain == real
