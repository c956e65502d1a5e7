"""The open seams: registries for batch engines, point-cloud readers and baseline
planners (a new one is found by name and used; an unknown name lists the registered ones),
the planner protocol shared by ADP and the baselines, and one status type."""

from __future__ import annotations

import numpy as np
import pytest

import adp_ti
from adp_ti.baselines import BASELINES, BaselineResult, GridAStar, OmplPlanner, make_baseline
from adp_ti.batch import ENGINES, BatchResult, PlanFailure, Query, plan_many
from adp_ti.errors import ConfigError, GoalOutsideMap, PointCloudReadError
from adp_ti.experiments import COMPARISON, comparison
from adp_ti.io.common import POINT_EXTS
from adp_ti.io.readers import READERS, load_points, register_reader, unregister_reader
from adp_ti.planner import Planner, PlanResult, Status
from adp_ti.planning import PlanOutcome, PlannerProtocol
from adp_ti.registry import Registry

START, GOAL = (3.0, 3.0, 0.0), (12.0, 4.0, 0.0)
OUTSIDE = (50.0, 4.0, 0.0)


@pytest.fixture(scope="module")
def flat():
    return adp_ti.Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5)


@pytest.fixture(scope="module")
def adp(flat):
    return Planner(flat, weights=[1] * 8)


# ---- the registry itself ------------------------------------------------------------------


def test_registry_registers_by_decorator_or_call_and_refuses_a_taken_name():
    reg = Registry("widget")

    @reg.register("a")
    def a():
        return 1

    reg.register("b", len)
    assert reg.names() == ("a", "b") and list(reg) == ["a", "b"] and "a" in reg and len(reg) == 2
    assert reg.get("a") is a and reg.get("b") is len
    with pytest.raises(ConfigError, match="registered already"):
        reg.register("a", len)
    reg.register("a", len, replace=True)
    assert reg.get("a") is len
    with pytest.raises(ConfigError, match=r"widget must be one of a, b, got 'c'"):
        reg.get("c")
    assert reg.unregister("b") is len and reg.names() == ("a",)
    assert [] not in reg  # an unhashable name is not registered (no TypeError)


# ---- engines ------------------------------------------------------------------------------


@pytest.fixture
def fake_engine():
    calls = []

    @ENGINES.register("fake")
    def run(terrain, queries, on_result, *, planner=None, planner_kwargs=None, cancel=None,
            on_started=None, **_):
        calls.append((terrain, len(queries), dict(planner_kwargs or {})))
        for i in reversed(range(len(queries))):  # any order: plan_many puts them back in order
            on_result(i, PlanFailure("NO_VALID_PATH", f"fake engine, query {queries[i].id}"))

    yield calls
    ENGINES.unregister("fake")


def test_a_registered_engine_is_found_by_name_and_used(flat, fake_engine):
    qs = [Query(str(k), START, GOAL) for k in range(3)]
    res = plan_many(flat, qs, engine="fake", progress=False, max_time_s=5.0)
    assert fake_engine == [(flat, 3, {"max_time_s": 5.0})]
    assert [r.id for r in res] == ["0", "1", "2"]
    assert [r.status for r in res] == ["NO_VALID_PATH"] * 3
    assert res[1].error_msg == "fake engine, query 1"


def test_an_unknown_engine_lists_the_registered_ones(flat, fake_engine):
    with pytest.raises(ConfigError, match=r"engine must be one of local, processes, ray, fake, got 'nope'"):
        plan_many(flat, [(START, GOAL)], engine="nope", progress=False)
    assert ENGINES.names() == ("local", "processes", "ray", "fake")


# ---- point-cloud readers -------------------------------------------------------------------


@pytest.fixture
def fake_reader():
    seen = []

    @register_reader(".fakexyz", "fakexyz")
    def read(p, fmt, opts, budget, report):
        seen.append((p.name, fmt, budget > 0))
        pts = np.loadtxt(p, delimiter=";", ndmin=2)
        report.points_in_file = pts.shape[0]
        return pts

    yield seen
    if ".fakexyz" in READERS:
        unregister_reader(".fakexyz")


def _cloud(path, n=40):
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 10, (n, 2)), rng.uniform(0, 1, n)]
    np.savetxt(path, pts, delimiter=";")
    return pts


def test_a_registered_reader_is_found_by_its_extension_and_used(tmp_path, fake_reader):
    f = tmp_path / "cloud.FAKEXYZ"  # the extension is matched in lower case
    pts = _cloud(f)
    got, report = load_points(f, return_report=True)
    assert fake_reader == [("cloud.FAKEXYZ", "fakexyz", True)]
    np.testing.assert_allclose(got, pts)
    assert report.format == "fakexyz" and report.points_kept == len(pts)
    assert POINT_EXTS[".fakexyz"] == "fakexyz"  # a point cloud everywhere (check_source, pipeline)
    with pytest.raises(ConfigError, match="classification filters need LAS/LAZ"):
        load_points(f, ground_only=True)  # not a classified reader
    unregister_reader(".fakexyz")
    assert ".fakexyz" not in POINT_EXTS
    with pytest.raises(PointCloudReadError, match="unknown file type"):
        load_points(f)


def test_the_readers_cover_every_point_extension_and_an_unknown_one_lists_them():
    assert set(READERS) == set(POINT_EXTS) >= {".ply", ".pcd", ".xyz", ".pts", ".las", ".laz"}
    assert READERS.get(".las").classified and not READERS.get(".ply").classified
    with pytest.raises(ConfigError, match=r"one of \.ply, \.pcd, \.xyz, \.pts, \.las, \.laz"):
        READERS.get(".nope")
    with pytest.raises(ConfigError, match="lower case with its dot"):
        register_reader("ply", "ply")


# ---- baselines ----------------------------------------------------------------------------


class _Straight:
    """A fake baseline: the straight segment from the start to the goal."""

    name = "Straight"

    def __init__(self, terrain, **options):
        self.terrain, self.options = terrain, options

    def plan(self, start, goal):
        xy = np.array([start[:2], goal[:2]], dtype=np.float64)
        return BaselineResult(self.name, True, xy, 0.0)


@pytest.fixture
def fake_baseline():
    BASELINES.register("Straight", _Straight)
    yield
    BASELINES.unregister("Straight")


def test_a_registered_baseline_is_found_by_name_used_and_compared(flat, fake_baseline):
    pl = make_baseline("Straight", flat, seed=3)
    assert isinstance(pl, _Straight) and pl.options == {"seed": 3}
    r = pl.plan(START, GOAL)
    assert r.status == "SUCCESS" and r.metrics == {"length_m": pytest.approx(np.hypot(9.0, 1.0))}
    assert comparison() == ("A*", "FMT*", "Informed RRT*", "Straight", "ADP", "ADP (fuzzy)", "ADP (smoothed)")
    assert COMPARISON == ("A*", "FMT*", "Informed RRT*", "ADP", "ADP (fuzzy)", "ADP (smoothed)")  # the built-ins


def test_an_unknown_baseline_lists_the_registered_ones(flat):
    with pytest.raises(ConfigError, match=r"baseline must be one of A\*, FMT\*, Informed RRT\*, got 'D\*'"):
        make_baseline("D*", flat)
    a = make_baseline("A*", flat, seed=1, fmt_samples=10, time_limit_s=1.0)  # others' options ignored
    assert isinstance(a, GridAStar)


def test_the_plotting_uses_the_experiments_list_of_planners():
    import adp_ti.plotting.experiments as figs

    assert not hasattr(figs, "PLANNERS")  # one list: adp_ti.experiments.comparison()


# ---- the planner protocol -------------------------------------------------------------------


def _plan_through_protocol(p: PlannerProtocol, start, goal) -> PlanOutcome:
    assert isinstance(p, PlannerProtocol)
    r = p.plan(start, goal)
    assert isinstance(r, PlanOutcome)
    return r


def test_adp_and_the_baselines_satisfy_the_planner_protocol(flat, adp):
    assert issubclass(Planner, PlannerProtocol) and issubclass(OmplPlanner, PlannerProtocol)
    for p in (adp, GridAStar(flat)):
        r = _plan_through_protocol(p, START, GOAL)
        assert r.ok and r.status == "SUCCESS" and str(r.status) == "SUCCESS" and r.message == ""
        assert r.path is not None and r.metrics["length_m"] >= 9.0
        assert r.raise_for_status() is r
        bad = _plan_through_protocol(p, START, OUTSIDE)
        assert not bad.ok and bad.status == Status.GOAL_OUTSIDE_MAP == "GOAL_OUTSIDE_MAP"
        assert f"{bad.status}" == "GOAL_OUTSIDE_MAP" and bad.path is None and bad.metrics == {}
        with pytest.raises(GoalOutsideMap):
            bad.raise_for_status()
    assert not isinstance(object(), PlannerProtocol)


def test_ompl_baselines_plan_through_the_protocol(flat):
    pytest.importorskip("ompl")
    for name in ("FMT*", "Informed RRT*"):
        r = _plan_through_protocol(make_baseline(name, flat, seed=1, time_limit_s=5.0), START, GOAL)
        assert r.status == "SUCCESS" and r.metrics["length_m"] >= 9.0


# ---- one status type ------------------------------------------------------------------------


def test_status_is_a_string_enum_that_prints_its_code():
    assert str(Status.SUCCESS) == f"{Status.SUCCESS}" == "%s" % Status.SUCCESS == "SUCCESS"
    assert Status.SUCCESS == "SUCCESS" and Status("TIMED_OUT") is Status.TIMED_OUT
    assert f"{Status.NO_VALID_PATH:>15}" == "  NO_VALID_PATH"
    assert {s.value for s in Status} == {str(s) for s in Status}


def test_plan_batch_and_baseline_statuses_compare_and_print_alike(flat, adp):
    for goal in (GOAL, OUTSIDE):
        r = adp.plan(START, goal)
        assert isinstance(r, PlanResult) and isinstance(r.status, Status)
        br = BatchResult.from_plan(Query("q", START, goal), r)
        assert type(br.status) is str  # a record's status stays a plain string
        assert br.status == r.status and str(br.status) == str(r.status) == r.status.value
        assert f"{br.status}" == f"{r.status}" and br.ok == r.ok and br.error_code == r.error_code
        b = GridAStar(flat).plan(START, goal)
        assert b.status == r.status and str(b.status) == str(r.status) and b.ok == r.ok
    failure = BatchResult.from_plan(Query("w", START, GOAL), PlanFailure("WORKER_DIED", "gone"))
    assert failure.status == "WORKER_DIED" and str(failure.status) == "WORKER_DIED"


# ---- the experiments: one loop over planners ------------------------------------------------


def test_the_experiments_run_every_planner_through_one_loop(tmp_path, monkeypatch, flat):
    """Baselines, ADP, its ablations and its task modes are all made by name by
    ``make_planner`` and planned through the protocol in one loop: a fake planner standing
    in for every one of them is run in every block, ADP's runs doubling as the ablation
    tables' full-model row."""
    from adp_ti import experiments as ex

    assert isinstance(ex.make_planner("A*", flat, ex.ExperimentConfig()), GridAStar)
    made = []

    def fake(name, terrain, cfg):
        made.append(name)
        return _Straight(terrain)

    monkeypatch.setattr(ex, "make_planner", fake)
    monkeypatch.setattr("adp_ti.plotting.experiments.all_figures", lambda *a, **k: [])  # not tested here
    cfg = ex.ExperimentConfig(runs=1, scene_size="small", real_terrain=None, min_pair_dist_m=8.0)
    res = ex.run_experiments(tmp_path, cfg, progress=False, echo=lambda *a: None)
    per_scene = [*COMPARISON, *ex.ABLATIONS[1:]]
    assert made == per_scene + per_scene + [f"mode:{m}" for m in ex.MODES]
    runs = [(r.block, r.scene, r.planner, r.status) for r in res["runs"]]
    for scene in ("low", "high"):
        assert [p for b, s, p, _ in runs if (b, s) == ("comparison", scene)] == list(COMPARISON)
        assert [p for b, s, p, _ in runs if (b, s) == ("ablation", scene)] == list(ex.ABLATIONS)
    assert [p for b, _, p, _ in runs if b == "modes"] == list(ex.MODES)
    assert {st for *_, st in runs} == {"SUCCESS"}
    rows = res["tables"]["table_ablation_low"]
    assert [r["planner"] for r in rows] == list(ex.ABLATIONS) and rows[0]["solved"] == 1
