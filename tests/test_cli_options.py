"""The command line's planner options (plan, batch, make-queries) and its messages:
GPU archs, fixed-decimal metres, missing output folders, the time breakdown, comma
lists, the ingest units line, progress bars off a terminal, doctor."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import adp_ti
from adp_ti import planner as planner_mod
from adp_ti.evaluation import runtime
from adp_ti.cli import app
from adp_ti.cli.common import number_list
from adp_ti.errors import ConfigError, VehicleError
from adp_ti.model.vehicle import Vehicle

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "vehicle.example.toml"
runner = CliRunner()


@pytest.fixture
def small_map(tmp_path):
    X, Y = np.meshgrid(np.arange(60) * 0.5 + 0.25, np.arange(60) * 0.5 + 0.25)
    t = adp_ti.Terrain(elevation=0.2 * np.sin(X / 4.0) * np.cos(Y / 5.0), resolution_m=0.5)
    return t.save(tmp_path / "t.npz")


@pytest.fixture
def recorded(monkeypatch):
    """The keyword arguments of every Planner built while the test runs."""
    calls = []
    init = planner_mod.Planner.__init__

    def spy(self, terrain, *args, **kwargs):
        calls.append(dict(kwargs))
        init(self, terrain, *args, **kwargs)

    monkeypatch.setattr(planner_mod.Planner, "__init__", spy)
    return calls


def _vehicle_file(tmp_path, text, name="v.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


OPTIONS = ["--max-expansions", "4321", "--max-time", "25", "--goal-tolerance", "0.8",
           "--epsilon", "2.5", "--escalate-after", "777", "--escalate-stalled", "99"]
EXPECTED = {"max_expansions": 4321, "max_time_s": 25.0, "goal_tolerance_m": 0.8, "epsilon": 2.5,
            "escalate_after": 777, "escalate_stalled": 99}


def test_plan_options_reach_the_planner(tmp_path, small_map, recorded):
    vf = _vehicle_file(tmp_path, "wheelbase_m = 1.6\nmax_steer_deg = 28\n")
    out = tmp_path / "p.json"
    r = runner.invoke(app, ["plan", "--terrain", str(small_map), "--start", "4,4,0", "--goal",
                            "22,20,90", "--out", str(out), *OPTIONS, "--vehicle", str(vf)])
    assert r.exit_code == 0, r.output
    (kw,) = recorded
    for key, value in EXPECTED.items():
        assert kw[key] == value
    assert kw["vehicle"] == Vehicle(wheelbase_m=1.6, max_steer_rad=math.radians(28))
    # the default primitives steer 30 degrees: scaled to the vehicle's 28
    assert np.degrees(np.abs(kw["primitives"].steer_rad)).max() == pytest.approx(28.0)
    saved = json.loads(out.read_text())["planner_options"]  # what the search used
    for key, value in EXPECTED.items():
        assert saved[key] == value
    assert saved["vehicle"]["wheelbase_m"] == 1.6


def test_plan_leaves_unset_options_to_the_planner(tmp_path, small_map, recorded):
    r = runner.invoke(app, ["plan", "--terrain", str(small_map), "--start", "4,4,0", "--goal",
                            "22,20,90", "--out", str(tmp_path / "p.json")])
    assert r.exit_code == 0, r.output
    (kw,) = recorded
    assert set(kw) <= {"weights", "mode", "max_time_s"}


def test_batch_options_reach_the_planner(tmp_path, small_map, recorded):
    q = tmp_path / "q.csv"
    q.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                 "a,4,4,0,22,20,90\n")
    vf = _vehicle_file(tmp_path, '{"track_m": 1.5}', "v.json")
    out = tmp_path / "r.jsonl"
    r = runner.invoke(app, ["batch", str(q), "--terrain", str(small_map), "--out", str(out),
                            *OPTIONS, "--vehicle", str(vf)])
    assert r.exit_code == 0, r.output
    assert recorded
    kw = recorded[-1]
    for key, value in EXPECTED.items():
        assert kw[key] == value
    assert kw["vehicle"] == Vehicle(track_m=1.5)


def _has_search_option(name):
    from adp_ti.search import SearchOptions

    return name in {f.name for f in __import__("dataclasses").fields(SearchOptions)}


@pytest.mark.skipif(not _has_search_option("reverse_penalty"),
                    reason="the planner has no reverse_penalty option yet")
@pytest.mark.parametrize("command", ["plan", "batch"])
def test_reverse_options_reach_the_planner(tmp_path, small_map, recorded, command):
    args = ["--reverse-penalty", "1.7", "--forward-only"]
    if command == "plan":
        out = tmp_path / "p.json"
        argv = ["plan", "--terrain", str(small_map), "--start", "4,4,0", "--goal", "22,20,90",
                "--out", str(out), *args]
    else:
        q = tmp_path / "q.csv"
        q.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                     "a,4,4,0,22,20,90\n")
        out = tmp_path / "r.jsonl"
        argv = ["batch", str(q), "--terrain", str(small_map), "--out", str(out), *args]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    kw = recorded[-1]
    assert kw["reverse_penalty"] == 1.7 and kw["forward_only"] is True
    if command == "plan":
        saved = json.loads(out.read_text())["planner_options"]
        assert saved["reverse_penalty"] == 1.7 and saved["forward_only"] is True
        assert all(g > 0 for g in json.loads(out.read_text())["gear"][1:])
    r = runner.invoke(app, argv[:argv.index("--reverse-penalty")] + ["--allow-reverse"]
                      + ["--out", str(tmp_path / ("p2.json" if command == "plan" else "r2.jsonl"))])
    assert r.exit_code == 0, r.output
    assert recorded[-1]["forward_only"] is False


@pytest.mark.parametrize("command", ["plan", "batch"])
@pytest.mark.parametrize("extra, match", [
    (["--max-expansions", "0"], "max_expansions must be a positive integer"),
    (["--epsilon", "0.5"], "epsilon must be >= 1"),
    (["--goal-tolerance", "-1"], "goal_tolerance_m must be > 0"),
    (["--max-time", "0"], "max_time_s must be > 0"),
    (["--reverse-penalty", "0.5"], "--reverse-penalty must be a number >= 1"),
    (["--escalate-after", "-3"], "--escalate-after must be an integer >= 0"),
    (["--escalate-stalled", "-1"], "--escalate-stalled must be an integer >= 0"),
    (["--vehicle", "VEH:trak_m = 1.4"], "unknown Vehicle field 'trak_m'; did you mean 'track_m'?"),
    (["--vehicle", "VEH:track_m = \"wide\""], "track_m must be a number, got 'wide' (str)"),
    (["--vehicle", "VEH:track_m = [1, 2]"], "track_m must be a number"),
    (["--vehicle", "VEH:track_m = 1.4 oops"], "is not valid TOML"),
    (["--vehicle", "VEH:ground_clearance_m = 0.5"], "underbody offset"),
    (["--vehicle", "missing.toml"], "not found"),
])
def test_bad_options_are_one_line_before_any_work(tmp_path, command, extra, match):
    if extra[0] == "--vehicle" and extra[1].startswith("VEH:"):
        extra = ["--vehicle", str(_vehicle_file(tmp_path, extra[1][4:] + "\n"))]
    elif extra[0] == "--vehicle":
        extra = ["--vehicle", str(tmp_path / extra[1])]
    out = tmp_path / ("x.json" if command == "plan" else "x.jsonl")
    if command == "plan":
        argv = ["plan", "--start", "4,4,0", "--goal", "9,9,0"]
    else:
        q = tmp_path / "q.csv"
        q.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\na,4,4,0,9,9,0\n")
        argv = ["batch", str(q)]
    # a terrain that does not exist: the options must be refused before it is loaded
    r = runner.invoke(app, argv + ["--terrain", str(tmp_path / "none.npz"), "--out", str(out),
                                   *extra])
    assert r.exit_code == 2, r.output
    assert match in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1 and not out.exists()


def test_vehicle_file_loader(tmp_path):
    assert Vehicle.from_file(EXAMPLE) == Vehicle()  # the documented example holds the defaults
    j = _vehicle_file(tmp_path, json.dumps({"vehicle": {"wheelbase_m": 2.0, "max_roll_deg": 15}}),
                      "v.json")
    assert Vehicle.from_file(j) == Vehicle(wheelbase_m=2.0, max_roll_rad=math.radians(15))
    t = _vehicle_file(tmp_path, "[vehicle]\nsprung_mass_kg = 650\n")
    assert Vehicle.from_file(t).sprung_mass_kg == 650
    for text, name, match in [
        ("max_steer_rad = 0.5\nmax_steer_deg = 30\n", "a.toml", "not both"),
        ("wheelbase_m = true\n", "b.toml", "wheelbase_m must be a number"),
        ('{"wheelbase_m": 1.8,}', "c.json", "is not valid JSON"),
        ("[1, 2]", "d.json", "expected a table"),
        ("wheelbase_m = 1.8\n", "e.yaml", "must end in .toml or .json"),
        ("wheelbase_m = 1000.0\n", "f.toml", "wheelbase_m must be <= 100"),
    ]:
        with pytest.raises(VehicleError, match=match):
            Vehicle.from_file(_vehicle_file(tmp_path, text, name))


def test_make_queries_min_dist(tmp_path):
    out = tmp_path / "q.csv"
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", "scene:paper-low", "-n", "4",
                            "--min-dist", "80", "--out", str(out)])
    assert r.exit_code == 0, r.output
    qs = adp_ti.batch.read_queries(out)
    assert len(qs) == 4
    assert all(math.hypot(q.start[0] - q.goal[0], q.start[1] - q.goal[1]) >= 80 for q in qs)
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", "scene:paper-low", "-n", "1",
                            "--min-dist", "1e4", "--out", str(out)])
    assert r.exit_code == 2 and "min_dist_m must be in" in r.output


# ---- messages ---------------------------------------------------------------------------


def test_gpu_arch_probe_is_not_a_garbled_oserror():
    """``--arch cuda`` (and vulkan, metal) go through the same probe as ``gpu``; the
    probe used to run from ``python -c``, where Taichi cannot read a kernel's source."""
    runtime._gpu_verdicts.pop("cuda", None)
    ok, what = runtime.probe_gpu("cuda")
    assert ok or ("Cannot find source code" not in what and "OSError" not in what), what
    if not ok:
        with pytest.raises(adp_ti.errors.GpuUnavailable, match="run on the CPU instead"):
            runtime.check_gpu("cuda")
    with pytest.raises(ConfigError, match="GPU arch"):
        runtime.probe_gpu("cpu")


def test_outside_map_message_prints_metres_with_fixed_decimals(tmp_path):
    t = adp_ti.Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5,
                       origin_m=(512000.0, 4000000.0))  # UTM-like coordinates
    f = t.save(tmp_path / "utm.npz")
    out = tmp_path / "p.json"
    r = runner.invoke(app, ["plan", "--terrain", str(f), "--start", "512005,3999990,0",
                            "--goal", "512010,4000010,0", "--out", str(out)])
    assert r.exit_code == 1
    msg = json.loads(out.read_text())["message"]
    assert "e+0" not in msg and "e+0" not in r.output
    assert "(512005.00, 3999990.00)" in msg and "y in [4000000.00, 4000020.00]" in msg


def test_missing_output_folder_is_refused_not_created(tmp_path, small_map):
    missing = tmp_path / "missing"
    base = ["plan", "--terrain", str(small_map), "--start", "4,4,0", "--goal", "9,9,0"]
    for extra, opt in ((["--out", str(missing / "p.json")], "--out"),
                       (["--out", str(tmp_path / "p.json"), "--csv", str(missing / "p.csv")], "--csv"),
                       (["--out", str(tmp_path / "p.json"), "--plot", str(missing / "p.png")], "--plot")):
        r = runner.invoke(app, base + extra)
        assert r.exit_code == 2, r.output
        assert f"{opt} " in r.output and "does not exist" in r.output and "mkdir -p" in r.output
        assert not missing.exists() and not (tmp_path / "p.json").exists()
    r = runner.invoke(app, ["demo", "--out", str(missing / "d.png")])
    assert r.exit_code == 2 and "does not exist" in r.output and not missing.exists()
    r = runner.invoke(app, ["ingest", str(small_map), "--out", str(missing / "t.npz")])
    assert r.exit_code == 2 and "does not exist" in r.output and not missing.exists()


def test_summary_accounts_for_the_checks_and_weights():
    stats = {"time_setup_s": 1.25, "time_heuristic_s": 0.5, "time_search_s": 0.25,
             "time_shot_s": 0.0, "time_total_s": 2.0, "expansions": 3, "kernel_launches": 1,
             "primitive_evaluations": 40}
    result = planner_mod.PlanResult(planner_mod.Status.NO_VALID_PATH, None, stats, np.ones(8))
    from adp_ti.cli.plan import summary_lines

    line = summary_lines(result, 2.5)[1]
    assert "checks and weights 1250.0 ms" in line and "path and metrics 500.0 ms" in line


def test_demo_time_line_names_the_fuzzy_weights_set_up(tmp_path):
    import subprocess
    import sys

    # a fresh process: in this one an earlier test may have loaded torch and the network
    p = subprocess.run([sys.executable, "-c", "from adp_ti.cli import main; main()", "demo",
                        "--density", "low", "--mode", "sweeping", "--out", str(tmp_path / "d.png")],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr[-2000:]
    output = p.stdout
    line = next(ln for ln in output.splitlines() if ln.startswith("time "))
    assert "fuzzy weights (torch import, network)" in line
    import re

    total = float(line.split()[1])
    parts = dict(p[:-2].rsplit(" ", 1) for p in re.split(r"(?<=\d s), ", line.split(": ", 1)[1]))
    assert float(parts["fuzzy weights (torch import, network)"]) > 0
    assert float(parts["other"]) < 0.25 * total  # the time is in the named parts
    planning = next(ln for ln in output.splitlines() if ln.startswith("planning time"))
    assert "checks and weights" in planning


def test_number_list_takes_comma_lists_and_repeats():
    assert number_list(["1,2", "4"], "--threads") == [1, 2, 4]
    assert number_list([1, 2], "--threads") == [1, 2]
    assert number_list(["low, high"], "--density", str) == ["low", "high"]
    assert number_list(["0.5,2"], "--size", float) == [0.5, 2.0]
    with pytest.raises(ConfigError, match="--sweep takes whole numbers"):
        number_list(["1,x"], "--sweep")
    with pytest.raises(ConfigError, match="needs at least one value"):
        number_list([","], "--sweep")


def test_bench_commands_accept_comma_lists(monkeypatch):
    import adp_ti.bench.batch as bb
    import adp_ti.bench.kernels as bk
    import adp_ti.bench.plan as bp

    seen = {}
    monkeypatch.setattr(bk, "run", lambda **kw: seen.update(kernels=kw))
    monkeypatch.setattr(bp, "run", lambda **kw: seen.update(plan=kw))
    monkeypatch.setattr(bb, "run", lambda **kw: seen.update(batch=kw))
    r = runner.invoke(app, ["bench", "kernels", "-t", "1,2", "-b", "1,64"])
    assert r.exit_code == 0, r.output
    assert tuple(seen["kernels"]["threads"]) == (1, 2) and tuple(seen["kernels"]["batches"]) == (1, 64)
    r = runner.invoke(app, ["bench", "plan", "-t", "1", "-t", "2", "--k", "1,16"])
    assert r.exit_code == 0, r.output
    assert tuple(seen["plan"]["threads"]) == (1, 2) and tuple(seen["plan"]["ks"]) == (1, 16)
    assert seen["plan"]["driving"] == "default"
    r = runner.invoke(app, ["bench", "plan", "--driving", "paper"])
    assert r.exit_code == 0 and seen["plan"]["driving"] == "paper", r.output
    r = runner.invoke(app, ["bench", "plan", "--driving", "backwards"])
    assert r.exit_code != 0 and "driving must be one of" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["bench", "batch", "--sweep", "1,4,16", "--workers", "1,2",
                            "--density", "low"])
    assert r.exit_code == 0, r.output
    kw = seen["batch"]
    assert kw["sweep"] == (1, 4, 16) and kw["workers"] == (1, 2) and kw["densities"] == ("low",)
    r = runner.invoke(app, ["bench", "batch", "--sweep", "1,four"])
    assert r.exit_code == 2 and "--sweep takes whole numbers" in r.output
    r = runner.invoke(app, ["bench", "kernels", "--help"])
    assert "[default: 1,2]" in r.output  # the help shows what the option accepts


def test_bench_density_lists_are_checked_alike(monkeypatch):
    import adp_ti.bench.batch as bb
    import adp_ti.bench.guidance as bg

    seen = {}
    monkeypatch.setattr(bb, "run", lambda **kw: seen.update(batch=kw))
    monkeypatch.setattr(bg, "run", lambda **kw: seen.update(guidance=kw))
    for cmd in ("batch", "guidance"):
        r = runner.invoke(app, ["bench", cmd, "--density", "low,mid"])
        assert r.exit_code == 2 and "--density must be low or high, got 'mid'" in r.output, r.output
        r = runner.invoke(app, ["bench", cmd, "--density", "high,low"])
        assert r.exit_code == 0, r.output
        assert seen[cmd]["densities"] == ("high", "low")


def test_ingest_units_line_reads_as_words(tmp_path):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 20, 4000), rng.uniform(0, 20, 4000),
                           rng.normal(0, 0.02, 4000)])
    src = tmp_path / "cloud.xyz"
    np.savetxt(src, pts, fmt="%.4f")
    r = runner.invoke(app, ["ingest", str(src), "--resolution", "1", "--out",
                            str(tmp_path / "t.npz")])
    assert r.exit_code == 0, r.output
    units = next(ln for ln in r.output.splitlines() if ln.startswith("units"))
    assert "from assumed" not in units and "assumed: no units on record" in units


def test_experiments_progress_bar_is_off_when_stderr_is_not_a_terminal(monkeypatch, tmp_path):
    import tqdm

    import adp_ti.experiments as ex

    made = []

    class Stop(Exception):
        pass

    def spy(*a, **kw):  # the experiments' bar: record how it is made, then stop the run
        made.append(kw.get("disable", False))
        raise Stop

    monkeypatch.setattr(tqdm, "tqdm", spy)
    cfg = ex.ExperimentConfig(runs=1, quick=True, real_terrain=None, modes=False,
                              ablations=False, scene_size="small")
    with pytest.raises(Stop):
        ex.run_experiments(tmp_path, cfg, progress=True, echo=lambda *a: None)
    # None: tqdm draws the bar only where stderr is a terminal (no \r updates in a log)
    assert made == [None]


def test_csv_first_row_is_explained_in_the_readme(tmp_path, small_map):
    out, csv = tmp_path / "p.json", tmp_path / "p.csv"
    r = runner.invoke(app, ["plan", "--terrain", str(small_map), "--start", "4,4,0", "--goal",
                            "22,20,90", "--out", str(out), "--csv", str(csv)])
    assert r.exit_code == 0, r.output
    rows = [ln.split(",") for ln in csv.read_text().splitlines()]
    head = rows[0]
    first, second = rows[1], rows[2]
    costs = [i for i, h in enumerate(head) if h.startswith("cost_")]
    uc = head.index("unit_cost")
    assert all(float(first[i]) == 0 for i in costs)  # the start: no step arrives there
    assert first[uc] == second[uc]  # ... so it repeats the first step's unit cost
    readme = (REPO / "README.md").read_text()
    assert "first row" in readme and "unit_cost" in readme and "repeats the second row" in readme


# ---- doctor -----------------------------------------------------------------------------


def test_doctor_reports_gpu_packages_and_cache_without_arch_gpu(monkeypatch):
    from adp_ti.cli import doctor

    monkeypatch.setattr(runtime, "probe_gpu", lambda arch: (False, f"no {arch} here"))
    r = runner.invoke(app, ["doctor"])
    assert r.exit_code == 0, r.output
    gpu = next(ln for ln in r.output.splitlines() if ln.startswith("gpu"))
    assert "none usable" in gpu and "cuda: no cuda here" in gpu and "vulkan" in gpu
    assert any(ln.startswith("ray") for ln in r.output.splitlines())
    cache = next(ln for ln in r.output.splitlines() if ln.startswith("kernel cache"))
    assert "compiled kernel file" in cache or "empty" in cache
    monkeypatch.setattr(runtime, "probe_gpu", lambda arch: (arch == "cuda", "cuda" if arch == "cuda" else "no"))
    r = runner.invoke(app, ["doctor"])
    assert "cuda usable (cuda); run the kernels on it with --arch cuda" in r.output
    r = runner.invoke(app, ["doctor", "--no-gpu"])
    assert r.exit_code == 0 and not any(ln.startswith("gpu") for ln in r.output.splitlines())
    assert doctor.gpu_archs()[:2] == ("cuda", "vulkan")


def test_doctor_names_the_fix_for_a_missing_ray(monkeypatch):
    import importlib.util

    from adp_ti.cli import doctor

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    line = doctor._ray_status()
    assert "not installed" in line and 'pip install "adp-ti[ray]"' in line


def test_doctor_cache_state(tmp_path, monkeypatch):
    from adp_ti.cli import doctor

    assert doctor._cache_state(tmp_path / "none").startswith("empty")
    (tmp_path / "c").mkdir()
    assert doctor._cache_state(tmp_path / "c").startswith("empty")
    (tmp_path / "c" / "k1.tic").write_bytes(b"x" * 2048)
    (tmp_path / "c" / "k2.tic").write_bytes(b"x" * 2048)
    assert doctor._cache_state(tmp_path / "c").startswith("2 compiled kernel file(s)")


def test_resume_summary_counts_the_whole_file(tmp_path, small_map):
    q = tmp_path / "q.csv"
    q.write_text("id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"
                 "a,4,4,0,-5,20,90\nb,4,4,0,22,20,90\n")  # a: goal outside the map
    out = tmp_path / "r.jsonl"
    argv = ["batch", str(q), "--terrain", str(small_map), "--out", str(out)]
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    lines = out.read_text().splitlines(keepends=True)
    kept = [ln for ln in lines if '"id": "b"' not in ln and '"id":"b"' not in ln]
    assert len(kept) == len(lines) - 1
    out.write_text("".join(kept))  # as if the batch had been stopped before b's record
    r = runner.invoke(app, argv)
    assert r.exit_code == 0, r.output
    assert "planned 1 queries" in r.output and "1 succeeded, 0 failed" in r.output
    assert f"{out} now holds 2 of 2 queries: 1 succeeded, 1 failed (GOAL_OUTSIDE_MAP 1)" in r.output


def test_escalate_after_zero_turns_escalation_off():
    from adp_ti.cli.common import planner_options

    assert planner_options(escalate_after=0) == {"escalate_after": None}
    assert planner_options(escalate_after=64) == {"escalate_after": 64}
    assert "escalate_after" not in planner_options()
    assert planner_options(escalate_stalled=0) == {"escalate_stalled": None}
    assert planner_options(escalate_stalled=300) == {"escalate_stalled": 300}
    assert "escalate_stalled" not in planner_options()


def test_plan_and_batch_take_one_declaration_of_their_shared_options():
    """The options plan and batch share are declared once (cli.common's option groups):
    the same flags, help, defaults and order in both commands, handed to each as one
    object; a group whose options are not its dataclass's fields is refused."""
    import inspect

    import typer.main

    from adp_ti.cli.batch import batch_run
    from adp_ti.cli.common import PLANNER_ARGS, WEIGHT_ARGS, OptionGroup, PlannerArgs
    from adp_ti.cli.plan import plan

    cmd = typer.main.get_command(app)
    plan_cmd, run_cmd = cmd.commands["plan"], cmd.commands["batch"].commands["run"]
    for group in (WEIGHT_ARGS, PLANNER_ARGS):
        names = [n for n, _, _ in group.options]
        for c in (plan_cmd, run_cmd):
            order = [p.name for p in c.params]
            assert order[order.index(names[0]):order.index(names[0]) + len(names)] == names, c.name
        a, b = ({p.name: p for p in c.params} for c in (plan_cmd, run_cmd))
        for n in names:
            assert (a[n].opts, a[n].secondary_opts, a[n].help, a[n].default) == \
                   (b[n].opts, b[n].secondary_opts, b[n].help, b[n].default), n
    assert [p.name for p in run_cmd.params if p.name == "terrain"] == ["terrain"]
    assert len(inspect.signature(inspect.unwrap(batch_run)).parameters) == 12
    assert len(inspect.signature(inspect.unwrap(plan)).parameters) == 10
    assert PlannerArgs(lazy=True, epsilon=2.0).planner_kwargs(5.0) == {"max_time_s": 5.0, "epsilon": 2.0,
                                                                         "lazy": True}
    with pytest.raises(TypeError, match="not the fields"):
        OptionGroup(PlannerArgs, PLANNER_ARGS.options[:-1])
