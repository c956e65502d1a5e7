"""One helper of each kind (issue 17): the shared checks of ``adp_ti.validation`` (one
rule for numbers: bools refused, NumPy scalars accepted, the same messages), the one
style of validated dataclass, local -> world through ``geometry.to_world``, the bump
term read by name, the planner's and the batch engines' argument checks made once."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from adp_ti import ConfigError, CostParams, Terrain, Vehicle
from adp_ti.model.costs import COST_NAMES, I_B, N_COSTS
from adp_ti.errors import TerrainError, VehicleError
from adp_ti.model.primitives import PrimitiveTable
from adp_ti.validation import need, need_fields, real_fields


# ---- the validated dataclasses' helpers ------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Box:
    size_m: float = 1.0
    mass_kg: float = 2.0


def test_need_raises_the_typed_error_with_its_message_only_when_the_rule_fails():
    need(True, "never raised")
    with pytest.raises(ConfigError, match="^the rule failed$"):
        need(False, "the rule failed")
    with pytest.raises(TerrainError, match="^bad tile$"):
        need(0, "bad tile", TerrainError)


def test_real_fields_refuses_a_bool_and_takes_numpy_scalars_as_floats():
    box = _Box(size_m=np.float32(0.5), mass_kg=np.int64(3))
    real_fields(box, "Box")  # frozen: stored through object.__setattr__
    assert box.size_m == 0.5 and type(box.size_m) is float and type(box.mass_kg) is float
    with pytest.raises(ConfigError, match=r"^Box\.mass_kg must be a finite number, got True \(bool\)$"):
        real_fields(_Box(mass_kg=True), "Box")
    with pytest.raises(VehicleError, match=r"Box\.size_m must be a finite number, got 'x' \(str\)"):
        real_fields(_Box(size_m="x"), "Box", VehicleError)
    with pytest.raises(ConfigError, match=r"Box\.size_m must be a finite number, got inf"):
        real_fields(_Box(size_m=math.inf), "Box")


def test_need_fields_names_the_first_field_out_of_bounds():
    need_fields(_Box(), ("size_m", "mass_kg"), lambda v: v > 0, "> 0", "Box")
    with pytest.raises(ConfigError, match=r"^Box\.mass_kg must be > 0, got -1$"):
        need_fields(_Box(mass_kg=-1.0), ("size_m", "mass_kg"), lambda v: v > 0, "> 0", "Box")


def test_the_model_dataclasses_keep_their_messages():
    with pytest.raises(ConfigError, match=r"^CostParams\.bump_gain must be a finite number, got True"):
        CostParams(bump_gain=True)
    with pytest.raises(ConfigError, match=r"^CostParams\.hazard_risk_F must be > 0, got 0$"):
        CostParams(hazard_risk_F=0)
    with pytest.raises(ConfigError, match=r"^CostParams\.obstacle_gain must be >= 0, got -0\.5$"):
        CostParams(obstacle_gain=-0.5)
    assert CostParams(bump_gain=np.float32(2.0)).bump_gain == 2.0
    with pytest.raises(VehicleError, match=r"^Vehicle\.track_m must be > 0, got 0$"):
        Vehicle(track_m=0.0)
    with pytest.raises(VehicleError, match=r"^Vehicle\.com_height_m must be >= 0, got -1$"):
        Vehicle(com_height_m=-1)
    with pytest.raises(VehicleError, match=r"^Vehicle\.width_m must be a finite number, got False"):
        Vehicle(width_m=False)
    from adp_ti.model.terrain import Hazard

    with pytest.raises(TerrainError, match=r"^Hazard\.lethal_radius_m must be >= 0, got -1$"):
        Hazard(0.0, 0.0, -1.0, 2.0)
    with pytest.raises(TerrainError, match=r"^Hazard\.general_radius_m \(1\) must be >= lethal_radius_m \(2\)$"):
        Hazard(0.0, 0.0, 2.0, 1.0)
    with pytest.raises(TerrainError, match=r"^Hazard\.x_m must be a finite number, got True"):
        Hazard(True, 0.0, 1.0, 2.0)


def test_need_writes_a_lazy_message_only_when_the_rule_fails():
    need(True, lambda: 1 / 0)  # never called: a message may need the failure to exist
    with pytest.raises(TerrainError, match="^min is -1$"):
        need(False, lambda: f"min is {-1}", TerrainError)


@pytest.mark.parametrize("module", ["adp_ti.batch.query", "adp_ti.model.terrain"])
def test_query_and_terrain_state_their_rules_with_need(monkeypatch, module):
    """Query and Terrain in the shared style: every rule of theirs fails through ``need``
    (one place), with the messages they always had."""
    import importlib

    from adp_ti.batch.query import Query

    mod = importlib.import_module(module)
    failed = []
    real = mod.need

    def spy(cond, message, error=ConfigError):
        if not cond:
            failed.append(message() if callable(message) else message)
        real(cond, message, error)

    monkeypatch.setattr(mod, "need", spy)
    if module.endswith("query"):
        bad = {r"^Query\.id must be a non-empty string, got ''$": lambda: Query("", (0, 0, 0), (1, 1, 0)),
               r"^Query 'q': start must be \(x_m, y_m, yaw_rad\), got \(True, 5, 0\)$":
                   lambda: Query("q", (True, 5, 0), (1, 1, 0)),
               r"^Query 'q': goal must be three finite numbers \(x_m, y_m, yaw_rad\), got \(0, 0\)$":
                   lambda: Query("q", (0, 0, 0), (0, 0)),
               r"^Query 'q': the start yaw must be within \+-25\.1327 rad \(four turns\), got 30\.0; ":
                   lambda: Query("q", (0, 0, 30), (1, 1, 0)),
               r"^Query 'q': max_time_s must be a number > 0, got True$":
                   lambda: Query("q", (0, 0, 0), (1, 1, 0), True)}
        error = ConfigError
    else:
        z = np.zeros((4, 5))
        bad = {r"^Terrain\.resolution_m must lie in 0\.0001\.\.10000 m, got 0$":
                   lambda: Terrain(elevation=z, resolution_m=0),
               r"^Terrain\.origin_m must be \(x, y\), got 5$": lambda: Terrain(z, 1.0, origin_m=5),
               r"^Terrain\.uncertainty must be >= 0, min is -1$":
                   lambda: Terrain(z, 1.0, uncertainty=-np.ones((4, 5))),
               r"^Terrain\.count values must lie in 0\.\.2147483647, got -1$":
                   lambda: Terrain(z, 1.0, count=-np.ones((4, 5))),
               r"^Terrain\.valid must hold whole numbers, got e\.g\. 1\.5$":
                   lambda: Terrain(z, 1.0, valid=np.full((4, 5), 1.5)),
               r"^Terrain\.hazards must be a list of Hazard": lambda: Terrain(z, 1.0, hazards=5),
               r"^Terrain\.metadata must be a dict, got None$": lambda: Terrain(z, 1.0, metadata=None)}
        error = TerrainError
    for pattern, make in bad.items():
        failed.clear()
        with pytest.raises(error, match=pattern) as err:
            make()
        assert failed == [str(err.value)], pattern  # raised by need, nowhere else


# ---- one rule for integers and reals ---------------------------------------------------


def test_primitive_table_n_sub_refuses_a_bool_takes_a_numpy_int_and_checks_gear_once():
    table = PrimitiveTable.preset(n_sub=np.int64(4))
    assert table.n_sub == 4 and type(table.n_sub) is int
    with pytest.raises(ConfigError, match=r"^PrimitiveTable\.n_sub must be an integer in 1\.\.256, got True$"):
        PrimitiveTable.preset(n_sub=True)
    with pytest.raises(ConfigError, match=r"^PrimitiveTable\.gear values must be \+1 \(forward\) or -1"):
        PrimitiveTable(steer_rad=[0.0, 0.1], gear=[1, 0])


def test_vehicle_from_dict_takes_numpy_numbers_and_refuses_bools():
    v = Vehicle.from_dict({"wheelbase_m": np.float64(2.4), "max_steer_deg": np.int64(28)})
    assert v.wheelbase_m == 2.4 and v.max_steer_rad == pytest.approx(math.radians(28))
    with pytest.raises(VehicleError, match=r"^vehicle: wheelbase_m must be a number, got True \(bool\)$"):
        Vehicle.from_dict({"wheelbase_m": True})
    with pytest.raises(VehicleError, match=r"max_steer_deg must be a number \(degrees\), got '30'"):
        Vehicle.from_dict({"max_steer_deg": "30"})


def test_runtime_threads_take_a_numpy_int_and_refuse_a_bool(monkeypatch):
    from adp_ti.evaluation import runtime

    monkeypatch.setattr(runtime, "_state", {"initialised": False, "arch": None, "threads": None,
                                            "requested": None})
    runtime.configure("cpu", threads=np.int64(3))
    assert runtime._state["requested"] == ("cpu", 3) and type(runtime._state["requested"][1]) is int
    with pytest.raises(ConfigError, match=r"^threads must be a positive integer, got True$"):
        runtime.configure("cpu", threads=True)
    with pytest.raises(ConfigError, match=r"^threads must be a positive integer, got 0$"):
        runtime.configure("cpu", threads=0)


def test_weights_mode_and_training_arguments_use_the_integer_rule():
    from adp_ti.weights.fuzzy import resolve_mode, train

    assert resolve_mode(np.int64(2)) == 1
    with pytest.raises(ConfigError, match="task mode must be a name or a number 1-4, got True"):
        resolve_mode(True)
    with pytest.raises(ConfigError, match=r"^epochs must be an integer >= 0, got True$"):
        train(epochs=True)
    with pytest.raises(ConfigError, match=r"^batch_size must be an integer >= 1, got False$"):
        train(epochs=1, batch_size=False)


def test_ingest_options_keep_their_messages():
    from adp_ti.io.options import IngestOptions

    assert IngestOptions(outlier_neighbors=np.int64(8)).outlier_neighbors == 8
    with pytest.raises(ConfigError, match=r"^outlier_neighbors must be an integer >= 2, got True$"):
        IngestOptions(outlier_neighbors=True)
    with pytest.raises(ConfigError, match=r"^voxel_m must be a finite number, got nan$"):
        IngestOptions(voxel_m=float("nan"))
    with pytest.raises(ConfigError, match=r"^ground_only must be True or False, got 1$"):
        IngestOptions(ground_only=1)
    with pytest.raises(ConfigError, match=r"^LAS class codes are 0\.\.255, got \(2, 300\)$"):
        IngestOptions(classes=(2, 300))


def test_experiment_config_runs_and_seed_refuse_bools():
    from adp_ti.experiments import ExperimentConfig

    assert ExperimentConfig(runs=np.int64(3)).runs == 3
    with pytest.raises(ConfigError, match=r"^runs must be an integer >= 1, got True$"):
        ExperimentConfig(runs=True)
    with pytest.raises(ConfigError, match=r"^seed must be an integer >= 1, got 0$"):
        ExperimentConfig(seed=0)


# ---- local -> world, the bump term -----------------------------------------------------


def test_local_to_world_goes_through_geometry_to_world(monkeypatch):
    """The analytic shot and the search's node chain add the map origin with the one
    helper (geometry.to_world), not by hand."""
    from adp_ti.search import expansion
    from adp_ti.model import geometry
    from adp_ti.search import astar, nodes

    calls = []

    def spy(poses, origin, out_dtype=np.float64):
        calls.append(tuple(float(o) for o in origin[:2]))
        return geometry.to_world(poses, origin, out_dtype)

    monkeypatch.setattr(nodes, "to_world", spy)
    chain = astar.NodeChain(ids=np.arange(2), local=np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -0.5]]),
                            origin_m=(100.0, 200.0), primitive=np.array([-1, 0]),
                            gear=np.zeros(2), steer=np.zeros(2), g=np.zeros(2))
    np.testing.assert_array_equal(chain.world, [[101.0, 202.0, 0.5], [103.0, 204.0, -0.5]])
    assert calls == [(100.0, 200.0)]

    monkeypatch.setattr(expansion, "to_world", spy)
    from types import SimpleNamespace

    from adp_ti.search import SearchOptions

    class NoShot:  # every candidate invalid: only the start pose matters here
        terrain = SimpleNamespace(origin_m=(500.0, -40.0))
        step_m = 0.5

        def evaluate_path(self, poses, gear=None, steer=None):
            poses = np.asarray(poses)
            return SimpleNamespace(poses=poses, valid=np.zeros(len(poses), bool),
                                   terms=np.zeros((len(poses), N_COSTS)), ds_m=np.zeros(len(poses)),
                                   reason=np.ones(len(poses), np.int8), gear=gear, steer_rad=steer)

    w = np.ones(N_COSTS)
    veh = SimpleNamespace(min_turning_radius_m=3.0, max_steer_rad=0.5)
    shot = expansion.AnalyticExpansion(NoShot(), veh, (510.0, -40.0, 0.0), w, SearchOptions())
    calls.clear()
    assert shot((0.0, 0.0, 0.0, 1.0, 0.0)) is None
    assert calls == [(500.0, -40.0)]


def test_path_metrics_bump_is_the_bump_column():
    from adp_ti.model.path import Path, path_metrics

    M = 5
    terms = np.arange(M * N_COSTS, dtype=np.float64).reshape(M, N_COSTS)  # every column differs
    poses = np.c_[np.arange(M, dtype=np.float64), np.zeros(M), np.zeros(M)]
    z = np.zeros(M)
    p = Path(poses=poses, gear=np.ones(M), steer_rad=z, z_m=z, pitch_rad=z, roll_rad=z,
             clearance_m=np.ones(M), forces_n=np.zeros((M, 4)), obstacle_dist_m=np.full(M, 5.0),
             cost_terms=terms, unit_cost=np.ones(M))
    assert COST_NAMES[I_B] == "b"  # the bump term, the column path_metrics reports
    assert path_metrics(p)["bump"] == pytest.approx(terms[:, I_B].sum())


# ---- argument checks made once ---------------------------------------------------------


def _flat(n=24, res=1.0):
    return Terrain(elevation=np.zeros((n, n)), resolution_m=res)


def test_the_planner_checks_its_arguments_with_one_call(monkeypatch):
    """Planner -> evaluator -> heuristics: the arguments (the terrain's type first) are
    checked once, by the facade; a wrong terrain gives one typed error naming the fix."""
    from adp_ti import planner as planner_mod
    from adp_ti.evaluation import base as base_mod
    from adp_ti.reference.evaluator import NumpyEvaluator

    fix = r"; load one with adp_ti\.io\.load_terrain_any\(path\) or adp_ti\.io\.load_terrain_spec"
    with pytest.raises(ConfigError, match=r"^terrain must be an adp_ti\.Terrain or TiledTerrain, got str" + fix):
        planner_mod.Planner("scene:paper-low")
    # the terrain's type first, even beside an unknown option
    with pytest.raises(ConfigError, match="terrain must be an adp_ti.Terrain"):
        planner_mod.Planner(None, no_such_option=1)
    calls = []
    real = base_mod.check_planner_args
    counting = lambda *a: (calls.append(a), real(*a))[1]  # noqa: E731
    monkeypatch.setattr(planner_mod, "check_planner_args", counting)
    monkeypatch.setattr(base_mod, "check_planner_args", counting)
    with pytest.raises(ConfigError, match="terrain must be an adp_ti.Terrain") as err:
        planner_mod.Planner(3)
    assert len(calls) == 1 and err.value.__cause__ is None and err.value.__context__ is None
    calls.clear()
    planner_mod.Planner(_flat(), evaluator="numpy")
    assert len(calls) == 1  # the facade's check; its evaluator does not repeat it
    calls.clear()
    planner_mod.Planner(_flat())
    assert len(calls) == 1  # nor does the Taichi one
    # an evaluator built directly is a public constructor: it checks for itself
    calls.clear()
    with pytest.raises(ConfigError, match=r"^terrain must be an adp_ti\.Terrain or TiledTerrain, got list" + fix):
        NumpyEvaluator([[0.0]])
    assert len(calls) == 1


def test_the_batch_command_uses_the_librarys_engine_check():
    from adp_ti.batch import check_engine_args
    from adp_ti.batch.engines import ENGINES

    assert check_engine_args("local") is ENGINES.get("local")
    with pytest.raises(ConfigError, match=r"^engine must be one of local, processes, ray"):
        check_engine_args("threads")
    with pytest.raises(ConfigError, match=r"^--engine must be one of local, processes, ray.*got 'x'$"):
        check_engine_args("x", cli=True)
    with pytest.raises(ConfigError, match="^workers and address apply to the processes and ray engines"):
        check_engine_args("local", workers=2)
    with pytest.raises(ConfigError, match=r"^--workers, --address and --worker-threads apply to --engine "
                       "processes or ray$"):
        check_engine_args("local", threads=2, cli=True)
    check_engine_args("local", threads=2)  # plan_many's local engine does not refuse it
    with pytest.raises(ConfigError, match=r"^--address applies to --engine ray only$"):
        check_engine_args("processes", address="auto", cli=True)
    with pytest.raises(ConfigError, match=r"^address applies to the ray engine only$"):
        check_engine_args("processes", address="auto")
    with pytest.raises(ConfigError, match=r"^chunk_size must be an integer >= 1, got 0$"):
        check_engine_args("processes", chunk_size=0, cli=True)
    with pytest.raises(ConfigError, match=r"^workers must be an integer >= 1, got True$"):
        check_engine_args("ray", workers=True)


def test_batch_run_refuses_bad_engine_arguments_before_reading_the_queries(tmp_path):
    """The command checks --workers before any work: a queries file that does not exist
    is not reached (plan_many's own check came only after the queries and the terrain)."""
    from typer.testing import CliRunner

    from adp_ti.cli import app

    res = CliRunner().invoke(app, ["batch", "run", str(tmp_path / "missing.csv"), "--terrain",
                                   "scene:paper-low", "--out", str(tmp_path / "r.jsonl"),
                                   "--engine", "processes", "--workers", "0"])
    assert res.exit_code != 0
    assert "workers must be an integer >= 1, got 0" in res.output
    res = CliRunner().invoke(app, ["batch", "run", str(tmp_path / "missing.csv"), "--terrain",
                                   "scene:paper-low", "--out", str(tmp_path / "r.jsonl"),
                                   "--engine", "bogus"])
    assert res.exit_code != 0 and "--engine must be one of local, processes, ray" in res.output


# ---- docs/design.md's layout section matches the tree ------------------------------------


def test_design_layout_section_lists_every_module_once_and_nothing_else():
    """Every module of ``adp_ti/`` and ``kernels/`` has its one line in docs/design.md's
    Layout section, and every line names a module that exists."""
    import re
    from pathlib import Path as FsPath

    repo = FsPath(__file__).resolve().parents[1]
    text = (repo / "docs" / "design.md").read_text(encoding="utf-8")
    m = re.search(r"^## Layout\n(.*?)^## ", text, flags=re.S | re.M)
    assert m, "docs/design.md has no '## Layout' section"
    listed = re.findall(r"^- `([\w/]+\.py)` — \S", m.group(1), flags=re.M)
    assert len(listed) == len(set(listed)), "a module listed twice"
    tree = sorted(str(p.relative_to(repo)).replace("\\", "/") for top in ("adp_ti", "kernels")
                  for p in (repo / top).rglob("*.py") if "__pycache__" not in p.parts)
    assert sorted(listed) == tree, (f"missing: {sorted(set(tree) - set(listed))}; "
                                    f"not in the tree: {sorted(set(listed) - set(tree))}")


def test_the_package_root_holds_only_the_shared_helpers_and_the_facade():
    """The layout shows the architecture: the model, evaluation, weights, heuristics,
    search, batch, ingestion, CLI ... live in their packages; the root keeps the public
    API, the shared helpers, the facade and the compatibility shim, and nothing else."""
    from pathlib import Path as FsPath

    root = FsPath(__file__).resolve().parents[1] / "adp_ti"
    flat = sorted(p.name for p in root.glob("*.py"))
    assert flat == sorted([
        "__init__.py", "_version.py", "errors.py", "validation.py", "registry.py", "scenes.py",
        "planning.py", "planner.py", "experiments.py", "terrain_io.py",
    ]), flat
    packages = sorted(p.name for p in root.iterdir() if (p / "__init__.py").exists())
    assert packages == ["baselines", "batch", "bench", "cli", "evaluation", "heuristics", "io",
                        "model", "plotting", "reference", "search", "weights"], packages


# ---- the cost parameters: one table, the kernel's layout and upload generated --------------


def test_the_kernels_cost_slots_are_generated_from_the_cost_params_table():
    from adp_ti.kernels import layout as lay
    from adp_ti.model.costs import COST_PARAM_SLOTS, cost_param_values

    names = [f.name for f in dataclasses.fields(CostParams)]
    assert [n for n, _ in COST_PARAM_SLOTS] == names  # every field, in order, has a slot
    block = range(lay.K_COST_PARAMS.start, lay.K_COST_PARAMS.stop)
    assert [getattr(lay, slot) for _, slot in COST_PARAM_SLOTS] == list(block)
    # one name per slot, every slot of the scalar table named once, the offsets after them
    assert [getattr(lay, k) for k in lay.PARAM_NAMES] == list(range(lay.N_PARAMS))
    assert lay.PARAM_NAMES[lay.K_COST_PARAMS] == tuple(s for _, s in COST_PARAM_SLOTS)
    assert lay.K_OFF_PAGE == lay.N_PARAMS - 1  # the tail: hazards, primitives, the page table
    cp = CostParams(*(1.5 + k for k in range(len(names))))
    assert cost_param_values(cp) == tuple(1.5 + k for k in range(len(names)))
    # a field's rule is checked from the table: > 0, >= 0, or any finite number
    with pytest.raises(ConfigError, match=r"^CostParams\.hazard_risk_F must be > 0, got 0$"):
        CostParams(hazard_risk_F=0.0, obstacle_gain=-1.0)  # the > 0 rule is checked first
    with pytest.raises(ConfigError, match=r"^CostParams\.obstacle_gain must be >= 0, got -1$"):
        CostParams(obstacle_gain=-1.0)
    assert CostParams(clearance_margin_m=-1000.0).clearance_margin_m == -1000.0


def test_the_evaluator_uploads_each_cost_parameter_into_its_slot():
    from adp_ti.evaluation.taichi_evaluator import Evaluator
    from adp_ti.kernels import layout as lay
    from adp_ti.model.costs import COST_PARAM_SLOTS

    cp = CostParams(*(0.25 + k for k in range(len(COST_PARAM_SLOTS))))  # every value differs
    tab = Evaluator(_flat(), cost_params=cp)._tab.to_numpy()
    for name, slot in COST_PARAM_SLOTS:
        assert tab[getattr(lay, slot)] == np.float32(getattr(cp, name)), (name, slot)


# each parameter moved so that the scene's primitives see it (a term or a rejection)
_PERTURBED = {"obstacle_risk_A": 4.0, "obstacle_collision_m": 2.0, "obstacle_near_m": 2.5,
              "obstacle_gain": 3.0, "hazard_risk_F": 3.0, "hazard_gain": 4.0, "bump_gain": 30.0,
              "clearance_margin_m": 0.2}


@pytest.fixture(scope="module")
def _cost_scene():
    from adp_ti.scenes import small_scene

    t = small_scene("high", seed=2)
    rng = np.random.default_rng(11)
    x0, x1, y0, y1 = t.extent_m
    n = 40
    parents = np.stack([rng.uniform(x0 + 3, x1 - 3, n), rng.uniform(y0 + 3, y1 - 3, n),
                        rng.uniform(-math.pi, math.pi, n)], 1)
    h = t.hazards[0]  # and some around the hazard, inside its general radius
    a = rng.uniform(-math.pi, math.pi, 12)
    r = rng.uniform(h.lethal_radius_m + 1.0, h.general_radius_m, 12)
    near = np.stack([h.x_m + r * np.cos(a), h.y_m + r * np.sin(a), rng.uniform(-3, 3, 12)], 1)
    parents = np.concatenate([parents, near])
    parents[:, 0] = np.clip(parents[:, 0], x0 + 3, x1 - 3)
    parents[:, 1] = np.clip(parents[:, 1], y0 + 3, y1 - 3)
    return t, parents


def _outputs(ev, parents):
    b = ev.evaluate(parents, np.ones(len(parents)), np.zeros(len(parents)),
                    np.full(len(parents), 0.05), np.full(len(parents), -0.05))
    return b.terms, b.reason


@pytest.mark.parametrize("name", sorted(_PERTURBED))
def test_a_cost_parameter_changes_the_kernel_as_it_changes_the_reference(_cost_scene, name):
    """A parameter's upload lands where the kernel reads it: moving it moves the kernel's
    terms and rejections as it moves the float64 reference's (a slot read for another
    parameter would give other terms, or none)."""
    from adp_ti.evaluation.taichi_evaluator import Evaluator
    from adp_ti.model.costs import COST_PARAM_SLOTS
    from adp_ti.reference.evaluator import NumpyEvaluator

    assert set(_PERTURBED) == {n for n, _ in COST_PARAM_SLOTS}  # a new parameter is listed here
    t, parents = _cost_scene
    cp = dataclasses.replace(CostParams(), **{name: _PERTURBED[name]})
    base_terms, base_reason = _outputs(NumpyEvaluator(t), parents)
    ref_terms, ref_reason = _outputs(NumpyEvaluator(t, cost_params=cp), parents)
    got_terms, got_reason = _outputs(Evaluator(t, cost_params=cp), parents)
    kbase_terms, kbase_reason = _outputs(Evaluator(t), parents)
    v = (ref_reason == 0) & (base_reason == 0)
    ref_moved = (np.abs(ref_terms - base_terms)[v] > 1e-2).any(0)  # the term columns it moves
    assert ref_moved.any() or (ref_reason != base_reason).sum() >= 5, "the scene does not see it"
    # the kernel with the parameter agrees with the reference with it ...
    assert (got_reason == ref_reason).mean() >= 0.99
    both = (got_reason == 0) & (ref_reason == 0)
    np.testing.assert_allclose(got_terms[both], ref_terms[both], rtol=1e-3, atol=2e-3)
    # ... and moved the same term columns and rejections as the reference
    kv = (got_reason == 0) & (kbase_reason == 0)
    np.testing.assert_array_equal((np.abs(got_terms - kbase_terms)[kv] > 1e-2).any(0), ref_moved)
    assert abs(int((got_reason != kbase_reason).sum()) - int((ref_reason != base_reason).sum())) <= 2
