"""The command line (demo, plan, doctor, errors) and the import boundaries."""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import adp_ti
from adp_ti.cli import app

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_version_and_doctor():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and adp_ti.__version__ in r.output
    r = runner.invoke(app, ["doctor"])
    assert r.exit_code == 0, r.output
    assert "taichi" in r.output and "cpu threads" in r.output and "open3d" in r.output


def test_plan_command_writes_json_csv_and_plot(tmp_path):
    X, Y = np.meshgrid(np.arange(60) * 0.5 + 0.25, np.arange(60) * 0.5 + 0.25)
    t = adp_ti.Terrain(elevation=0.3 * np.sin(X / 4.0) * np.cos(Y / 5.0), resolution_m=0.5,
                       obstacles=(np.abs(X - 15) < 2) & (np.abs(Y - 14) < 2))
    f = t.save(tmp_path / "t.npz")
    out, csv, png = tmp_path / "p.json", tmp_path / "p.csv", tmp_path / "p.png"
    r = runner.invoke(app, ["plan", "--terrain", str(f), "--start", "4,4,45", "--goal", "24,24,45",
                            "--out", str(out), "--csv", str(csv), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    d = json.loads(out.read_text())
    assert d["status"] == "SUCCESS" and d["error_code"] is None
    assert d["planning_time_s"] > 0 and d["expansions"] >= 1
    P = np.array(d["poses"])
    assert P.shape[1] == 3 and np.allclose(P[0], [4, 4, math.radians(45)], atol=1e-6)
    for key in ("gear", "steer_rad", "z_m", "pitch_rad", "roll_rad", "clearance_m", "unit_cost"):
        assert len(d[key]) == len(P)
    assert set(d["cost_terms"]) == set(adp_ti.COST_NAMES)
    assert len(csv.read_text().splitlines()) == len(P) + 1
    assert png.stat().st_size > 10_000


def test_plan_command_failure_is_one_line_and_nonzero(tmp_path):
    out = tmp_path / "p.json"
    r = runner.invoke(app, ["plan", "--terrain", "scene:paper-low", "--start", "-10,5,0",
                            "--goal", "50,50,0", "--out", str(out)])
    assert r.exit_code == 1
    d = json.loads(out.read_text())
    assert d["status"] == "START_OUTSIDE_MAP" and "outside the map" in d["error_msg"]


@pytest.mark.parametrize("args, match", [
    (["--terrain", "scene:nope", "--start", "1,1,0", "--goal", "2,2,0"], "unknown scene"),
    (["--terrain", "scene:paper-low", "--start", "1,1", "--goal", "2,2,0"], "x,y,yaw_deg"),
    (["--terrain", "missing-file.npz", "--start", "1,1,0", "--goal", "2,2,0"], "not found"),
    (["--terrain", "scene:paper-low", "--start", "5,5,0", "--goal", "9,9,0", "--weights", "1,2"], "weights"),
])
def test_bad_input_gives_one_clear_line(tmp_path, args, match):
    r = runner.invoke(app, ["plan", *args, "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2
    assert match in r.output and "Traceback" not in r.output
    assert not (tmp_path / "x.json").exists()  # nothing half-written


def test_demo_runs_and_writes_the_figure(tmp_path):
    out = tmp_path / "demo.png"
    r = runner.invoke(app, ["demo", "--density", "low", "--out", str(out)])
    assert r.exit_code == 0, r.output
    for word in ("planning time", "expansions", "length", "smoothness", "obstacle distance",
                 "pass rate", "max |pitch|", "min clearance", "gear shifts"):
        assert word in r.output
    assert out.stat().st_size > 20_000


def test_import_is_light_and_explicit_weights_never_import_torch():
    code = (
        "import sys, adp_ti\n"
        "heavy = [m for m in ('taichi', 'torch', 'open3d', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "from adp_ti import scenes\n"
        "from adp_ti.planner import Planner\n"
        "r = Planner(scenes.small_scene('low', 1), weights=[1] * 8).plan((3, 3, 0.0), (20, 20, 1.0))\n"
        "assert r.ok, r.message\n"
        "assert 'torch' not in sys.modules\n"
        "assert 'open3d' not in sys.modules\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]


def test_kernels_package_maps_to_the_top_level_folder():
    import adp_ti.kernels

    assert Path(adp_ti.kernels.__file__).resolve().parent == (REPO / "kernels").resolve()


ALLOWED = {
    "taichi": {"adp_ti/evaluator.py", "adp_ti/runtime.py", "kernels/"},
    "torch": {"adp_ti/weights.py", "adp_ti/cli.py"},
    "matplotlib": {"adp_ti/plotting/"},
    "open3d": {"adp_ti/io/", "adp_ti/cli.py"},
    "laspy": {"adp_ti/io/"},
    "rasterio": {"adp_ti/io/"},
}


def _imports(path: Path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


def test_import_boundaries():
    """taichi only in the evaluator, runtime and kernels; torch only in weights; matplotlib
    only in plotting; open3d / laspy / rasterio only in adp_ti/io (doctor probes them)."""
    files = list((REPO / "adp_ti").rglob("*.py")) + list((REPO / "kernels").rglob("*.py"))
    bad = []
    for f in files:
        rel = f.relative_to(REPO).as_posix()
        for mod in set(_imports(f)):
            if mod in ALLOWED and not any(rel == a or (a.endswith("/") and rel.startswith(a))
                                          for a in ALLOWED[mod]):
                bad.append((rel, mod))
    assert not bad, bad
    # the search driver never touches Taichi
    assert "taichi" not in set(_imports(REPO / "adp_ti" / "search.py"))


def test_benchmark_worker_runs_in_a_fresh_process_with_its_threads():
    from adp_ti.bench import BenchmarkError, run_with_threads

    got = run_with_threads(1, ("import os", "{'threads': os.environ['ADP_TI_THREADS']}"))
    assert got == {"threads": "1"}
    with pytest.raises(BenchmarkError, match="ZeroDivisionError"):
        run_with_threads(1, ("x = 1 / 0", "{}"))


def test_doctor_names_the_libusb_fix_when_open3d_cannot_load(monkeypatch):
    import builtins

    from adp_ti import cli

    real_import = builtins.__import__

    def fake_import(name, *a, **kw):
        if name == "open3d":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    line = cli._open3d_status()
    assert "libusb" in line and "apt-get install -y libusb-1.0-0" in line


def test_benchmark_commands_print_their_tables():
    """The benchmarks run end to end (tiny settings; no timing is asserted)."""
    r = runner.invoke(app, ["bench", "kernels", "-t", "1", "-b", "1", "-b", "64", "--min-time", "0.05"])
    assert r.exit_code == 0, r.output
    assert "evals/s" in r.output and len([l for l in r.output.splitlines() if l.strip().startswith("1 ")]) == 2
    r = runner.invoke(app, ["bench", "plan", "-t", "1", "--queries", "2", "--k", "16", "--repeats", "1"])
    assert r.exit_code == 0, r.output
    assert "median ms" in r.output and "2/2" in r.output
