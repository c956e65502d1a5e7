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
    assert d["status"] == "START_OUTSIDE_MAP" and "outside the map" in d["message"]


@pytest.mark.parametrize("args, match", [
    (["--terrain", "scene:nope", "--start", "1,1,0", "--goal", "2,2,0"], "unknown scene"),
    (["--terrain", "scene:paper-low", "--start", "1,1", "--goal", "2,2,0"], "x,y,yaw_deg"),
    (["--terrain", "missing-file.npz", "--start", "1,1,0", "--goal", "2,2,0"], "not found"),
    (["--terrain", "scene:paper-low", "--start", "5,5,0", "--goal", "9,9,0", "--weights", "1,2"], "weights"),
    (["--terrain", "scene:paper-low", "--start", "1e300,5,0", "--goal", "9,9,0"], "got 1e+300, 5"),
    (["--terrain", "scene:paper-low", "--start", "5,5,0", "--goal", "9,9,0", "--weights",
      "1,1,1,1,1,1,1,x"], "weights"),
])
def test_bad_input_gives_one_clear_line(tmp_path, args, match):
    r = runner.invoke(app, ["plan", *args, "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2
    assert match in r.output and "Traceback" not in r.output and len(r.output) < 400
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
        "heavy = [m for m in ('taichi', 'torch', 'open3d', 'matplotlib', 'scipy') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "import numpy as np\n"
        "from adp_ti.planner import Planner\n"
        "flat = adp_ti.Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5)\n"
        "r = Planner(flat, weights=[1] * 8).plan((3, 3, 0.0), (12, 4, 0.0))  # an easy query\n"
        "assert r.ok, r.message\n"
        "assert 'torch' not in sys.modules\n"
        "assert 'open3d' not in sys.modules\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]


def test_kernels_package_maps_to_the_top_level_folder():
    import adp_ti.kernels

    assert Path(adp_ti.kernels.__file__).resolve().parent == (REPO / "kernels").resolve()


#: Who may import each heavy dependency (anywhere in the file): a path or a folder/.
ALLOWED = {
    "taichi": {"adp_ti/evaluation/taichi_evaluator.py",
               "adp_ti/evaluation/runtime.py", "kernels/"},
    "torch": {"adp_ti/weights/fuzzy.py", "adp_ti/cli/doctor.py"},  # the doctor probe
    "matplotlib": {"adp_ti/plotting/"},
    "open3d": {"adp_ti/io/", "adp_ti/cli/doctor.py"},
    "laspy": {"adp_ti/io/"},
    "rasterio": {"adp_ti/io/"},
    "copclib": {"adp_ti/io/"},  # writes COPC files (tests, benchmarks)
    "pyproj": {"adp_ti/io/"},
    "pyogrio": {"adp_ti/io/"},
}
#: Who may import them at import time (module level): only the kernels, which the
#: evaluator imports lazily; everything else imports them inside functions, so that
#: ``import adp_ti`` stays light.
AT_IMPORT = {"taichi": {"kernels/"}}
HEAVY_AT_IMPORT = set(ALLOWED) | {"scipy"}


def _imports(path: Path):
    """(top-level module, at import time?) for every absolute import in ``path``."""
    stack = [(ast.parse(path.read_text()), True)]
    while stack:
        node, top = stack.pop()
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0], top
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], top
        inner = top and not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        stack.extend((c, inner) for c in ast.iter_child_nodes(node))


def _matches(rel: str, allowed) -> bool:
    return any(rel == a or (a.endswith("/") and rel.startswith(a)) for a in allowed)


#: The package's layers, lowest first: a module imports only from its own package and
#: from packages of lower layers (the package root ``adp_ti/__init__.py``, the public
#: facade, is on top).  Imports inside functions count.
LAYERS = (
    {"_version", "errors"},
    {"validation", "registry", "planning"},
    {"model"},
    {"kernels", "scenes", "weights"},
    {"io", "plotting"},
    {"evaluation"},
    {"heuristics"},
    {"reference"},
    {"search"},
    {"planner", "baselines"},
    {"batch", "terrain_io"},
    {"bench"},
    {"experiments"},
    {"cli"},
    {""},  # adp_ti/__init__.py
)
def _layer_of(module: str) -> int:
    parts = module.split(".")
    name = parts[1] if len(parts) > 1 else ""
    found = [i for i, layer in enumerate(LAYERS) if name in layer]
    assert found, f"{module}: its package {name!r} is in no layer of LAYERS"
    return found[0]


def _upward_imports(graph: dict[str, set[str]]) -> set[tuple[str, str]]:
    """(importer, imported) for every import of ``graph`` from a package to another one
    of the same or a higher layer."""
    return {(a, b) for a, targets in graph.items() for b in targets
            if a.split(".")[:2] != b.split(".")[:2] and _layer_of(b) >= _layer_of(a)}


def test_import_boundaries(tmp_path):
    """One table of import rules (replaces three AST tests): taichi only in the
    evaluator, runtime and kernels (so never in the search driver); torch only in
    weights (and doctor); matplotlib only in plotting; open3d / laspy / rasterio / pyproj
    only in the ingestion module; and none of them, nor scipy, at import time outside
    the kernels.  And imports point down :data:`LAYERS`, lazy ones inside functions
    included: none points up."""
    files = list((REPO / "adp_ti").rglob("*.py")) + list((REPO / "kernels").rglob("*.py"))
    bad = []
    for f in files:
        rel = f.relative_to(REPO).as_posix()
        for mod, at_import in set(_imports(f)):
            if mod in ALLOWED and not _matches(rel, ALLOWED[mod]):
                bad.append((rel, mod, "not allowed here"))
            if at_import and mod in HEAVY_AT_IMPORT and not _matches(rel, AT_IMPORT.get(mod, ())):
                bad.append((rel, mod, "at import time"))
    assert not bad, bad
    up = _upward_imports(_module_import_graph({"adp_ti": REPO / "adp_ti", "adp_ti.kernels": REPO / "kernels"}))
    assert not up, f"imports up a layer: {sorted(up)}"
    # the layer rule can fail: a lazy import of the search from the model
    pkg = tmp_path / "adp_ti"
    (pkg / "model").mkdir(parents=True)
    (pkg / "search").mkdir()
    (pkg / "model" / "path.py").write_text("def f():\n    from ..search import astar\n")
    (pkg / "search" / "astar.py").write_text("from ..model import path\n")
    for init in (pkg, pkg / "model", pkg / "search"):
        (init / "__init__.py").write_text("")
    assert _upward_imports(_module_import_graph({"adp_ti": pkg})) == {("adp_ti.model.path", "adp_ti.search.astar")}


def test_import_boundaries_test_sees_violations(tmp_path):
    """The rule table catches what it should (the test above can fail)."""
    f = tmp_path / "m.py"
    f.write_text("import torch\nfrom scipy import ndimage\ndef g():\n    import taichi\n")
    assert set(_imports(f)) == {("torch", True), ("scipy", True), ("taichi", False)}
    assert not _matches("adp_ti/search/astar.py", ALLOWED["taichi"])
    assert _matches("adp_ti/io/readers.py", ALLOWED["laspy"])


def test_benchmark_worker_runs_in_a_fresh_process_with_its_threads():
    from adp_ti.bench import BenchmarkError, run_with_threads

    got = run_with_threads(1, ("import os", "{'threads': os.environ['ADP_TI_THREADS']}"))
    assert got == {"threads": "1"}
    with pytest.raises(BenchmarkError, match="ZeroDivisionError"):
        run_with_threads(1, ("x = 1 / 0", "{}"))


def test_doctor_names_the_libusb_fix_when_open3d_cannot_load(monkeypatch):
    import builtins

    from adp_ti.cli import doctor

    real_import = builtins.__import__

    def fake_import(name, *a, **kw):
        if name == "open3d":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    line = doctor._open3d_status()
    assert "libusb" in line and "apt-get install -y libusb-1.0-0" in line


def test_benchmark_commands_print_their_tables():
    """The benchmarks run end to end (tiny settings; no timing is asserted)."""
    r = runner.invoke(app, ["bench", "kernels", "-t", "1", "-b", "1", "-b", "64", "--min-time", "0.05"])
    assert r.exit_code == 0, r.output
    assert "evals/s" in r.output and len([l for l in r.output.splitlines() if l.strip().startswith("1 ")]) == 2
    r = runner.invoke(app, ["bench", "plan", "-t", "1", "--queries", "2", "--k", "16", "--repeats", "1",
                            "--driving", "paper"])
    assert r.exit_code == 0, r.output
    assert "median ms" in r.output and "2/2" in r.output and "driving paper" in r.output


# ---- a new user's first hour: GPU guard, outputs checked first, CLI habits ------------


def _adp_ti(*args, env=None, cwd=None):
    import os

    e = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-c", "from adp_ti.cli import main; main()", *args],
                          capture_output=True, text=True, env=e, cwd=cwd, timeout=600)


def test_gpu_request_without_a_gpu_is_one_line_not_a_crash():
    """With a failed probe, initialising never touches Taichi's GPU backend."""
    code = ("from adp_ti.evaluation import runtime\n"
            "from adp_ti.errors import GpuUnavailable\n"
            "runtime._gpu_verdicts['gpu'] = (False, 'no CUDA driver (test)')\n"
            "runtime.configure(arch='gpu')\n"
            "try:\n"
            "    runtime.ensure_initialised()\n"
            "except GpuUnavailable as exc:\n"
            "    print('E', exc)\n"
            "import sys\n"
            "print('taichi initialised' if runtime.info()['initialised'] else 'not initialised')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "E no GPU is usable for arch=gpu: no CUDA driver (test); run on the CPU" in p.stdout
    assert "--arch cpu" in p.stdout and "not initialised" in p.stdout


def test_gpu_cli_on_this_machine_reports_or_runs():
    """`--arch gpu doctor`, `ADP_TI_ARCH=gpu demo` and `plan --arch gpu`: exit 2 and one
    line where no GPU is usable (they segfaulted before); skipped where a GPU works."""
    from adp_ti.evaluation import runtime

    ok, what = runtime.probe_gpu("gpu")
    if ok:
        pytest.skip(f"a GPU is usable here ({what})")
    r = _adp_ti("--arch", "gpu", "doctor")
    assert r.returncode == 2, (r.returncode, r.stderr[-1000:])
    assert "no GPU is usable" in r.stdout and "open3d" in r.stdout  # doctor goes on
    r = _adp_ti("demo", "--out", "x.png", env={"ADP_TI_ARCH": "gpu"})
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "GPU_UNAVAILABLE" in r.stderr
    r = _adp_ti("plan", "--terrain", "scene:paper-low", "--start", "5,5,0", "--goal", "9,9,0",
                "--out", "x.json", "--arch", "gpu")  # a global option after the command
    assert r.returncode == 2 and "run on the CPU" in r.stderr


def test_probe_verdict_is_cached_per_process(monkeypatch):
    from adp_ti.evaluation import runtime

    calls = []
    monkeypatch.setattr(runtime, "_gpu_verdicts", {})
    monkeypatch.setattr(runtime.subprocess, "run",
                        lambda *a, **k: calls.append(a) or subprocess.CompletedProcess(
                            a, -11, "", "[W] libcuda.so lib not found\n"))
    assert runtime.probe_gpu("gpu") == (False, "initialising Taichi's gpu backend crashed "
                                        "(signal 11): [W] libcuda.so lib not found")
    assert runtime.probe_gpu("gpu")[0] is False and len(calls) == 1
    monkeypatch.setattr(runtime.subprocess, "run",
                        lambda *a, **k: subprocess.CompletedProcess(a, 0, "x64 ok\n", ""))
    assert runtime.probe_gpu("cuda") == (False, "Taichi found no GPU for arch=cuda (it fell "
                                         "back to the CPU)")


def test_kernel_cache_lives_in_a_per_user_directory(monkeypatch, tmp_path):
    from adp_ti.evaluation import runtime

    monkeypatch.delenv("ADP_TI_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert runtime.cache_dir() == tmp_path / "xdg" / "adp_ti" / "taichi"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert runtime.cache_dir() == Path.home() / ".cache" / "adp_ti" / "taichi"
    monkeypatch.setenv("ADP_TI_CACHE_DIR", str(tmp_path / "mine"))
    assert runtime.cache_dir() == tmp_path / "mine"


def test_second_demo_compiles_nothing(tmp_path):
    """The first process fills the cache directory; a second one adds no kernel."""
    env = {"ADP_TI_CACHE_DIR": str(tmp_path / "cache"), "ADP_TI_THREADS": "1"}
    code = ("import numpy as np, adp_ti\n"
            "from adp_ti.evaluation.taichi_evaluator import Evaluator\n"
            "Evaluator(adp_ti.Terrain(elevation=np.zeros((20, 20)), resolution_m=0.5)).warm_up()\n")
    import os

    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=dict(os.environ, **env), timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        files = sorted(f.name for f in (tmp_path / "cache").rglob("*.tic"))
        if _ == 0:
            first = files
    assert first and files == first


def test_outputs_are_checked_before_any_work(tmp_path):
    (tmp_path / "adir.json").mkdir()
    base = ["plan", "--terrain", "scene:paper-low", "--start", "5,5,0", "--goal", "9,9,0"]
    cases = [
        (["--out", str(tmp_path / "r.json"), "--plot", str(tmp_path / "e.bmp")], "--plot must end in"),
        (["--out", str(tmp_path / "adir.json")], "is a directory"),
        (["--out", "/proc/x.json"], "cannot be written"),
        (["--out", str(tmp_path / "r.json"), "--csv", "/proc/x.csv"], "--csv /proc/x.csv cannot"),
        (["--out", str(tmp_path / "r.json"), "--csv", str(tmp_path / "r.txt")], "--csv must end"),
        (["--out", str(tmp_path / "r.json"), "--plot", "/proc/p.png"], "cannot be written"),
    ]
    for extra, match in cases:
        r = runner.invoke(app, base + extra)
        assert r.exit_code == 2 and match in r.output, (extra, r.output)
        assert "status" not in r.output and "Traceback" not in r.output  # before planning
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.json"]  # nothing written
    for args, match in ((["--out", str(tmp_path / "d.txt")], "--out must end in .png"),
                        (["--seed", "-1"], "--seed must be >= 0"),
                        (["--density", "mid"], "--density must be low or high")):
        r = runner.invoke(app, ["demo", *args])
        assert r.exit_code == 2 and match in r.output and "scene" not in r.output, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.json"]


def test_plan_with_a_corrupt_terrain_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, elevation=np.zeros((4, 4)), meta=np.array("{not json"))
    r = runner.invoke(app, ["plan", "--terrain", str(bad), "--start", "1,1,0", "--goal",
                            "2,2,0", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 2 and "not a valid terrain file" in r.output
    assert not (tmp_path / "r.json").exists()


def test_failed_plan_says_csv_was_not_written_and_draws_the_failure(tmp_path):
    out, csv, png = tmp_path / "r.json", tmp_path / "r.csv", tmp_path / "r.png"
    r = runner.invoke(app, ["plan", "--terrain", "scene:paper-low", "--start", "-10,5,0",
                            "--goal", "50,50,0", "--out", str(out), "--csv", str(csv),
                            "--plot", str(png)])
    assert r.exit_code == 1 and out.exists() and not csv.exists() and png.exists()
    assert "not written: --csv (no path: START_OUTSIDE_MAP)" in r.output  # the map, start, goal


def test_summary_has_no_metrics_for_a_one_point_path():
    from adp_ti.cli.plan import summary_lines
    from adp_ti.planner import PlanResult, Status

    class OnePoint:
        def __len__(self):
            return 1

    stats = {"time_heuristic_s": 0.1, "time_search_s": 0.2, "time_shot_s": 0.0,
             "expansions": 0, "kernel_launches": 0, "primitive_evaluations": 0}
    res = PlanResult(Status.TIMED_OUT, OnePoint(), stats, np.ones(8), "time budget spent",
                     metrics={"length_m": 0.0, "pass_rate": 1.0})
    text = "\n".join(summary_lines(res, 0.3))
    assert "length" not in text and "pass rate" not in text and "none" in text
    from adp_ti.cli.plan import result_json

    res.path = None
    assert result_json(res, 0.3)["metrics"] == {}


def test_global_options_after_the_command():
    from adp_ti.cli import hoist_global_options as h

    assert h(["plan", "--out", "a", "--threads", "2"]) == ["--threads", "2", "plan", "--out", "a"]
    assert h(["--arch", "cpu", "doctor", "--threads=1"]) == ["--arch", "cpu", "--threads=1", "doctor"]
    assert h(["bench", "kernels", "--threads", "1", "--arch", "cpu"]) == \
        ["--arch", "cpu", "bench", "kernels", "--threads", "1"]  # bench keeps its --threads
    assert h(["plan", "--", "--threads", "2"]) == ["plan", "--", "--threads", "2"]
    r = _adp_ti("doctor", "--threads", "1")
    assert r.returncode == 0, r.stderr[-1000:]
    assert "cpu threads=1" in r.stdout and "fast launch" in r.stdout
    assert "kernel cache" in r.stdout


def test_help_is_plain_text():
    for args in ([], ["plan"], ["demo"], ["bench"]):
        r = runner.invoke(app, [*args, "--help"])
        assert r.exit_code == 0 and "<bool>" not in r.output, r.output
    r = runner.invoke(app, ["--help"])
    commands = r.output.split("Commands:")[1].splitlines()[1:]
    assert all(line.startswith("  ") and line[2] != " " for line in commands if line.strip())


def test_weights_command_prints_tidy_sources():
    r = runner.invoke(app, ["weights", "conveying", "--density", "30"])
    assert r.exit_code == 0, r.output
    assert "(given)" in r.output and "(default)" in r.output and "(given  )" not in r.output


def test_dir_lists_the_lazy_names():
    names = dir(adp_ti)
    for n in ("Planner", "scenes", "PlanResult", "Terrain", "GpuUnavailable"):
        assert n in names
    assert set(adp_ti.__all__) <= set(names)


def test_map_figure_legend_axes_and_uncertainty_outline():
    """The map reads absolute CRS coordinates, lists every layer it drew in the legend,
    and outlines regions of high uncertainty, not single noisy cells."""
    from adp_ti.plotting.path import _plt, draw_map, map_handles

    plt = _plt()
    rng = np.random.default_rng(0)
    H = W = 60
    unc = rng.uniform(0, 0.8, (H, W))  # speckle (a fifth of the cells > 0.6): no outline
    t = adp_ti.Terrain(elevation=np.zeros((H, W)), resolution_m=1.0, origin_m=(493994.0, 4877428.0),
                       obstacles=np.pad(np.ones((4, 4), bool), ((10, 46), (10, 46))),
                       uncertainty=unc, valid=np.pad(np.ones((H, W - 5), np.uint8), ((0, 0), (5, 0))),
                       hazards=[adp_ti.Hazard(494020.0, 4877450.0, 2.0, 6.0)])
    fig, ax = plt.subplots()
    draw_map(ax, t)
    assert ax.get_xlim() == pytest.approx(t.extent_m[:2]) and ax.get_ylim() == pytest.approx(t.extent_m[2:])
    fig.canvas.draw()
    ticks = [float(tl.get_text().replace("\u2212", "-")) for tl in ax.get_xticklabels() if tl.get_text()]
    assert ticks and min(ticks) > 4.9e5  # absolute, what the user typed (no offset)
    labels = [h.get_label() for h in map_handles(ax)]
    assert {"obstacle", "unknown terrain", "hazard point", "hazard: lethal radius"} <= set(labels)
    assert not any(lab.startswith("uncertainty") for lab in labels)  # speckle stays unlined
    plt.close(fig)
    block = np.zeros((H, W))
    block[20:40, 20:40] = 1.0
    fig, ax = plt.subplots()
    draw_map(ax, t.replace(uncertainty=np.minimum(block + 0.3 * unc, 1.0)))  # U lies in [0, 1]
    assert any(h.get_label().startswith("uncertainty") for h in map_handles(ax))
    plt.close(fig)


def _module_import_graph(roots: dict[str, Path]) -> dict[str, set[str]]:
    """{module: the package modules it imports}, from the source with ``ast``: every
    import statement counts, wherever it is (module level, inside a function or a class,
    under ``if TYPE_CHECKING:``), so a lazy import is an edge like any other.  ``roots``
    maps a dotted prefix to its folder (``adp_ti.kernels`` lives in the top-level
    ``kernels/``).  ``from P import x`` counts ``P.x`` when ``x`` is a submodule and
    ``P`` itself when some name is not one (a name of ``P``'s ``__init__``):
    ``from . import features`` in ``adp_ti.weights.fuzzy`` needs the submodule, not the
    package's ``__init__`` to have run."""
    files = {}
    for prefix, folder in roots.items():
        for f in folder.rglob("*.py"):
            parts = prefix.split(".") + list(f.relative_to(folder).with_suffix("").parts)
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f

    graph = {}
    for mod, f in files.items():
        package = mod if f.name == "__init__.py" else mod.rpartition(".")[0]
        out = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module
                subs = [f"{target}.{a.name}" for a in node.names]
                targets = [t for t in subs if t in files]
                if len(targets) < len(subs):  # a name of the package itself
                    targets.append(target)
            else:
                continue
            out |= {t for t in targets if t in files and t != mod}
        graph[mod] = out
    return graph


def _import_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as ``[a, b, ..., a]``, or None when it is acyclic."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == "open":
                return stack[stack.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        state[m] = "done"
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def _import_cycles(graph: dict[str, set[str]]) -> set[frozenset]:
    """Every import cycle of ``graph``: the modules of each strongly connected component
    of more than one module (each module with those it reaches and that reach it)."""
    reach = {m: _reachable(graph, m) for m in graph}
    return {frozenset({m} | {n for n in reach[m] if m in reach.get(n, ())}) for m in graph
            if any(m in reach.get(n, ()) for n in reach[m] if n != m)}


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for n in graph.get(todo.pop(), ()):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def test_no_import_cycle_among_the_package_modules(tmp_path):
    """The package's modules import in one direction: the import graph (built from the
    source with ``ast``, every import counted, lazy ones inside functions included) has
    no cycle, the ``adp_ti/cli/`` and ``adp_ti/batch/`` packages included."""
    graph = _module_import_graph({"adp_ti": REPO / "adp_ti", "adp_ti.kernels": REPO / "kernels"})
    assert {"adp_ti.planner", "adp_ti.search.astar", "adp_ti.kernels.layout"} <= set(graph)
    assert "adp_ti.model.terrain" in graph["adp_ti.evaluation.base"]  # edges are found
    assert "adp_ti.batch.local" in graph["adp_ti.batch.ray_engine"]  # lazy ones too
    assert "adp_ti.cli.plan" in graph
    cycles = _import_cycles(graph)
    assert not cycles, f"import cycles: {sorted(sorted(c) for c in cycles)}"

    # the check can fail: a package whose __init__ re-exports a submodule that imports the
    # package back is a cycle, and so is the same import inside a function or for typing
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .a import f\n")
    (pkg / "a.py").write_text("try:\n    from .sub import b\nexcept ImportError:\n    pass\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("from .. import f\ndef g():\n    from ..a import f\n")
    g = _module_import_graph({"pkg": pkg})
    assert g["pkg.a"] == {"pkg.sub.b"} and g["pkg.sub.b"] == {"pkg", "pkg.a"}
    assert _import_cycle(g) == ["pkg", "pkg.a", "pkg.sub.b", "pkg"]
    assert _import_cycles(g) == {frozenset({"pkg", "pkg.a", "pkg.sub.b"})}
    (pkg / "sub" / "b.py").write_text("def g():\n    from .. import f\n")
    assert _import_cycle(_module_import_graph({"pkg": pkg})) == ["pkg", "pkg.a", "pkg.sub.b", "pkg"]
    (pkg / "sub" / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                      "    from ..a import f\n")
    assert _import_cycle(_module_import_graph({"pkg": pkg})) == ["pkg.a", "pkg.sub.b", "pkg.a"]
    # a submodule of the package, not its __init__: no edge to the package
    (pkg / "sub" / "b.py").write_text("def g():\n    from . import c\n")
    (pkg / "sub" / "c.py").write_text("")
    g = _module_import_graph({"pkg": pkg})
    assert g["pkg.sub.b"] == {"pkg.sub.c"} and _import_cycle(g) is None


# ---- the command line sits on top: the library never imports it ------------------------


def _package_imports(f: Path, mod: str, is_init: bool, known: set) -> set[str]:
    """Every package module ``f`` (the module ``mod``) imports, lazy imports inside
    functions included, as dotted names: ``from ..io import specs`` in ``adp_ti.cli.plan``
    gives ``adp_ti.io`` and ``adp_ti.io.specs`` (an imported name counts when it is one
    of the ``known`` modules)."""
    package = mod if is_init else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(f.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module
            out |= {base} | {f"{base}.{a.name}" for a in node.names} & known
    return {m for m in out if m == "adp_ti" or m.startswith("adp_ti.")}


def _modules(folder: Path, prefix: str):
    """(dotted name, file, is a package's __init__) for every ``.py`` under ``folder``."""
    for f in sorted(folder.rglob("*.py")):
        parts = prefix.split(".") + list(f.relative_to(folder).with_suffix("").parts)
        init = parts[-1] == "__init__"
        yield ".".join(parts[:-1] if init else parts), f, init


def _is_cli(name: str) -> bool:
    """The command line's modules: the ``adp_ti.cli`` package, and the flat
    ``adp_ti.cli_*.py`` modules it replaced."""
    return name == "adp_ti.cli" or name.startswith(("adp_ti.cli.", "adp_ti.cli_"))


def _library_imports_of_the_cli(roots: dict[str, Path]) -> list[tuple[str, str]]:
    mods = [m for prefix, folder in roots.items() for m in _modules(folder, prefix)]
    known = {m for m, _, _ in mods}
    return [(mod, m) for mod, f, init in mods if not _is_cli(mod)
            for m in sorted(_package_imports(f, mod, init, known)) if _is_cli(m)]


def test_the_library_never_imports_the_cli(tmp_path):
    """No module outside ``adp_ti/cli/`` imports the command line, not even inside a
    function (``plan_many("scene:paper-low", ...)`` loads the terrain spec from
    :mod:`adp_ti.io.specs`, not from a command module), and at run time the library
    loads neither typer nor a CLI module."""
    roots = {"adp_ti": REPO / "adp_ti", "adp_ti.kernels": REPO / "kernels"}
    assert not _library_imports_of_the_cli(roots)
    # the check can fail: a lazy relative import of a command module, or of the package
    pkg = tmp_path / "adp_ti"
    (pkg / "batch").mkdir(parents=True)
    (pkg / "cli").mkdir()
    (pkg / "cli" / "__init__.py").write_text("from . import plan\nfrom ..batch import pool\n")
    (pkg / "batch" / "__init__.py").write_text("def f():\n    from ..cli.plan import g\n")
    (pkg / "batch" / "pool.py").write_text("from .. import cli\n")
    (pkg / "io.py").write_text("import adp_ti.cli_plan\nimport adp_ti.client\n")
    assert _library_imports_of_the_cli({"adp_ti": pkg}) == [
        ("adp_ti.batch", "adp_ti.cli.plan"), ("adp_ti.batch.pool", "adp_ti.cli"),
        ("adp_ti.io", "adp_ti.cli_plan")]
    code = ("import sys\n"
            "import adp_ti.batch, adp_ti.io.specs\n"
            "t = adp_ti.io.specs.load_terrain_spec('scene:paper-low')\n"
            "assert t.name and t.width > 0\n"
            "loaded = [m for m in sys.modules if m == 'typer' or m.startswith('adp_ti.cli')]\n"
            "assert not loaded, loaded\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]


#: The command line's modules, each a group of commands (or the shared ``common``).
CLI_MODULES = {"common", "plan", "batch", "ingest", "weights", "experiments", "doctor", "bench",
               "export"}


def test_cli_command_modules_import_common_only_and_each_imports_alone():
    """The imports inside the command line point one way: ``adp_ti.cli`` (the assembly)
    imports the command modules, they import ``adp_ti.cli.common`` and nothing else of
    the CLI (never the package's names, never each other), and ``common`` no CLI module.
    Every one imports on its own in a fresh interpreter (``python -c "import
    adp_ti.cli.plan"`` failed with a circular import when the CLI was flat modules)."""
    folder = REPO / "adp_ti" / "cli"
    mods = list(_modules(folder, "adp_ti.cli"))
    known = {m for m, _, _ in mods}
    found = {m.rpartition(".")[2]: (m, f, init) for m, f, init in mods}
    assert CLI_MODULES <= set(found), sorted(found)
    bad = []
    for name, (mod, f, init) in found.items():
        cli = {m for m in _package_imports(f, mod, init, known) if _is_cli(m)}
        allowed = ({"adp_ti.cli"} | {f"adp_ti.cli.{n}" for n in found} if name == "cli"
                   else set() if name == "common" else {"adp_ti.cli.common"})
        if name == "__main__":
            allowed = {"adp_ti.cli"}  # ``from . import main``
        bad += [(name, m) for m in sorted(cli - allowed)]
    assert not bad, bad
    failed = {}
    for name in sorted(set(found) - {"cli", "__main__"}):
        p = subprocess.run([sys.executable, "-c", f"import adp_ti.cli.{name}"], capture_output=True,
                           text=True)
        if p.returncode:
            failed[name] = p.stderr.strip().splitlines()[-1:]
    assert not failed, failed
    p = subprocess.run([sys.executable, "-m", "adp_ti.cli", "--version"], capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.startswith("adp-ti "), p.stderr[-2000:]
