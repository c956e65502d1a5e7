"""The fourth hostile round, batch and result-file side: nothing hangs, nothing is
silently wrong, nothing is lost.  make-queries never clobbers, the lock is tied to the
file and never follows a link at its name, resume trusts only records adp-ti writes,
tampered files end in one typed line, names too long are refused before the work, a
run that fails before its first result leaves nothing behind; a newcomer's first day
(the failure figure's goal, the plan JSON's query, connected query pairs, one word for
the failure reason, the help, exit codes, interrupts, progress in a log) and one parser
for poses."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from adp_ti import Terrain, scenes
from adp_ti.batch import ENGINES, PlanFailure, Query, make_queries, read_queries, read_records, write_queries
from adp_ti.cli import app
from adp_ti.errors import ConfigError, QueryFileError, ResultFileError

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]
HEADER = "id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"


@contextlib.contextmanager
def within(seconds: int):
    """Fail instead of hanging when the body runs longer than ``seconds``."""
    def _late(*_):
        raise TimeoutError(f"still running after {seconds} s (a hang on hostile input)")

    old = signal.signal(signal.SIGALRM, _late)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def one_line(r, code=2):
    """The one line a refused command prints (and its exit code), never a traceback."""
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), \
        f"a traceback: {r.exception!r}\n{r.output}"
    lines = [l for l in r.output.strip().splitlines() if l.strip()]
    assert r.exit_code == code, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.fixture(scope="module")
def terrain():
    return scenes.small_scene("low", 1)


@pytest.fixture(scope="module")
def files(tmp_path_factory, terrain):
    """A terrain file and three cheap queries (two that succeed, one outside the map)."""
    from adp_ti.planner import Planner

    d = tmp_path_factory.mktemp("round4")
    terrain.save(d / "t.npz")
    good = make_queries(terrain, 2, seed=5, planner=Planner(terrain), min_dist_m=5.0)
    write_queries(d / "q.csv", good + [Query("outside", (-5.0, 3.0, 0.0), (3.0, 3.0, 0.0))])
    return d


def batch(files, out, *extra):
    return runner.invoke(app, ["batch", str(files / "q.csv"), "--terrain", str(files / "t.npz"),
                               "--out", str(out), "--max-time", "20", *extra])


@pytest.fixture(scope="module")
def done(files, tmp_path_factory):
    """The bytes of a finished result file of the three queries."""
    out = tmp_path_factory.mktemp("done") / "r.jsonl"
    r = batch(files, out)
    assert r.exit_code == 0, r.output
    return out.read_bytes()


def _lines(done: bytes) -> list[dict]:
    return [json.loads(l) for l in done.splitlines() if l.strip()]


def _write(out: Path, rows: list) -> bytes:
    raw = b"".join((r if isinstance(r, bytes) else json.dumps(r).encode()) + b"\n" for r in rows)
    out.write_bytes(raw)
    return raw


# ---- make-queries --out overwrites nothing it did not write ---------------------------------


def test_make_queries_never_overwrites_its_input_or_a_file_it_did_not_write(files, done, tmp_path):
    t = tmp_path / "t.npz"
    t.write_bytes((files / "t.npz").read_bytes())
    before = t.read_bytes()
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(t), "-n", "2", "--out", str(t)])
    assert "terrain" in one_line(r) and t.read_bytes() == before
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(t), "-n", "2", "--out", str(t), "--force"])
    assert "terrain" in one_line(r) and t.read_bytes() == before  # the input: never, even forced
    res = tmp_path / "res.jsonl"
    res.write_bytes(done)
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(t), "-n", "2", "--out", str(res)])
    assert "--force" in one_line(r) and res.read_bytes() == done
    q = tmp_path / "q.csv"  # a query file (what make-queries writes) is replaced: a re-run
    for _ in range(2):
        r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(t), "-n", "2", "--out", str(q),
                                "--min-dist", "5"])
        assert r.exit_code == 0, r.output
        assert len(read_queries(q)) == 2
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(t), "-n", "2", "--out", str(res),
                            "--min-dist", "5", "--force"])
    assert r.exit_code == 0, r.output
    assert len(read_queries(res)) == 2


# ---- the lock: tied to the file, never following what sits at its name ------------------------

HOLD = textwrap.dedent("""
    import sys, time
    from adp_ti.batch import RecordWriter
    w = RecordWriter(sys.argv[1])  # holds the lock of the file it writes
    print("locked", flush=True)
    time.sleep(600)
""")


def test_a_hard_link_of_a_file_being_written_is_refused(done, files, tmp_path):
    out = tmp_path / "d.jsonl"
    out.write_bytes(done[:done.index(b"\n") + 1])  # the manifest only: all three to plan
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        link = tmp_path / "hd.jsonl"
        os.link(out, link)
        r = batch(files, link)
        assert "being written by another batch" in one_line(r)
        assert read_records(out) == []  # nothing written through the other name
    finally:
        holder.kill()
        holder.wait()
    r = batch(files, link)  # the writer is gone: the link is an ordinary result file
    assert r.exit_code == 0, r.output
    assert Counter(d["id"] for d in read_records(out)) == Counter({"outside": 1, **{
        q.id: 1 for q in read_queries(files / "q.csv")}})


def _at_lock_name(kind: str, lock: Path, precious: Path):
    if kind == "symlink":
        lock.symlink_to(precious)
    elif kind == "hard link":
        os.link(precious, lock)
    elif kind == "foreign file":
        lock.write_bytes(precious.read_bytes())
    elif kind == "fifo":
        os.mkfifo(lock)
    elif kind == "symlink to /dev/full":
        lock.symlink_to("/dev/full")


@pytest.mark.parametrize("kind", ["symlink", "hard link", "foreign file", "fifo", "symlink to /dev/full"])
def test_what_sits_at_the_lock_name_is_never_written_or_removed(done, files, tmp_path, kind):
    if kind == "symlink to /dev/full" and not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    precious = tmp_path / "precious.txt"
    precious.write_bytes(b"my thesis, chapter 3\n")
    out = tmp_path / "l.jsonl"
    lock = tmp_path / "l.jsonl.lock"
    _at_lock_name(kind, lock, precious)
    with within(60):
        r = batch(files, out)
    line = one_line(r)
    assert "l.jsonl.lock" in line and "not a lock" in line
    assert precious.read_bytes() == b"my thesis, chapter 3\n"
    assert os.path.lexists(lock)  # left where it was
    assert not out.exists()  # nothing planned, nothing written


# ---- resume trusts only what adp-ti writes ----------------------------------------------------------


@pytest.mark.parametrize("status", ["FOO", 5, None, True])
def test_a_record_with_a_status_adp_ti_never_writes_is_refused(done, files, tmp_path, status):
    rows = _lines(done)
    rows[1]["status"] = status
    out = tmp_path / "r.jsonl"
    raw = _write(out, rows)
    line = one_line(batch(files, out))
    assert "line 2" in line and "status" in line
    assert out.read_bytes() == raw


def test_duplicate_records_are_planned_again_and_never_counted_twice(done, files, tmp_path):
    rows = _lines(done)
    out = tmp_path / "r.jsonl"
    _write(out, rows + [rows[1]])  # one query twice
    r = batch(files, out)
    assert r.exit_code == 0, r.output
    assert "duplicate" in r.output and "now holds 3 of 3 queries" in r.output
    assert Counter(d["id"] for d in read_records(out)) == Counter({d["id"]: 1 for d in rows[1:]})


@pytest.mark.parametrize("fmt", [99, "zzz", 0, True, None])
def test_a_manifest_of_an_unknown_format_is_not_resumed(done, files, tmp_path, fmt):
    rows = _lines(done)
    rows[0]["adp_ti_batch"] = fmt
    out = tmp_path / "r.jsonl"
    raw = _write(out, rows)
    assert "format" in one_line(batch(files, out))
    assert out.read_bytes() == raw


# ---- tampered result files: one line each, never a traceback --------------------------------------


def _tamper(rows, case):
    rows = [dict(r) for r in rows]
    if case.startswith("planner "):
        rows[0]["planner"] = json.loads(case[len("planner "):])
    elif case.startswith("manifest poses "):
        rows[0]["poses"] = json.loads(case[len("manifest poses "):])
    elif case.startswith("id "):
        rows[1]["id"] = json.loads(case[3:])
    elif case.startswith("status "):
        rows[1]["status"] = json.loads(case[7:])
    elif case == "100000 nested [":
        return rows + [b"[" * 100_000]
    elif case == "poses abc":
        rows[1]["poses"] = "abc"
    elif case == "ragged poses":
        rows[1]["poses"] = [[1.0, 2.0, 0.0], [1.0, 2.0]]
    elif case == "time_s fast":
        rows[1]["time_s"] = "fast"
    elif case == "time_s NaN":
        rows[1]["time_s"] = float("nan")  # json writes NaN, which json reads back
    elif case == "a 400-digit start":
        rows[1]["start"] = [10 ** 400, 0.0, 0.0]
    return rows


@pytest.mark.parametrize("case, plot", [
    ("planner 5", False), ("planner [[1]]", False), ('planner "abc"', False), ('manifest poses "abc"', False),
    ('id ["a"]', False), ('id {"a": 1}', False), ('status ["SUCCESS"]', False), ('status {"s": 1}', False),
    ("100000 nested [", False),
    ("poses abc", True), ("ragged poses", True), ("time_s fast", True), ("time_s NaN", True),
    ("a 400-digit start", True)])
def test_a_tampered_result_file_is_one_typed_line(done, files, tmp_path, case, plot):
    out = tmp_path / "r.jsonl"
    raw = _write(out, _tamper(_lines(done), case))
    extra = ["--plot", str(tmp_path / "f.png")] if plot else []
    with within(120):
        r = batch(files, out, *extra)
    one_line(r)
    assert out.read_bytes() == raw
    assert not (tmp_path / "f.png").exists()


def test_read_records_and_read_manifest_raise_result_file_errors(done, tmp_path):
    out = tmp_path / "r.jsonl"
    for case in ("planner 5", 'id ["a"]', "100000 nested [", "ragged poses"):
        _write(out, _tamper(_lines(done), case))
        with pytest.raises(ResultFileError):
            read_records(out)


# ---- names and seeds refused before the work -----------------------------------------------------


def test_make_queries_refuses_a_negative_seed_and_names_too_long_before_the_work(files, tmp_path):
    base = ["batch", "make-queries", "--terrain", str(files / "t.npz"), "-n", "2", "--min-dist", "5"]
    assert "--seed" in one_line(runner.invoke(app, base + ["--out", str(tmp_path / "q.csv"), "--seed", "-1"]))
    with pytest.raises(ConfigError, match="seed"):
        make_queries(scenes.small_scene("low", 1), 2, seed=-1)
    long = tmp_path / ("q" * 300 + ".csv")  # longer than a name may be (ENAMETOOLONG)
    assert "name" in one_line(runner.invoke(app, base + ["--out", str(long)]))
    fits = tmp_path / ("q" * 246 + ".csv")  # 250 bytes: fits, its .<pid>.part name does not
    line = one_line(runner.invoke(app, base + ["--out", str(fits)]))
    assert "shorter name" in line and "free some space" not in line
    assert not any(tmp_path.iterdir())
    r = runner.invoke(app, ["batch", str(files / "q.csv"), "--terrain", str(files / "t.npz"), "--out",
                            str(tmp_path / ("r" * 246 + ".jsonl"))])  # its .lock is 257 bytes
    line = one_line(r)
    assert "shorter name" in line
    assert not any(tmp_path.iterdir())


# ---- an engine that fails before its first result leaves nothing behind ---------------------------


@pytest.fixture
def engine_that():
    """Register an engine named "hostile" doing ``what`` ("refuse": raise before any
    result; "interrupt": report one result, then Ctrl-C)."""
    what = {}

    @ENGINES.register("hostile")
    def run(terrain, queries, on_result, **_):
        if what["do"] == "refuse":
            raise ConfigError("cannot reach the Ray cluster at 127.0.0.1:1 (connection refused)")
        on_result(0, PlanFailure("NO_VALID_PATH", "why"))
        raise KeyboardInterrupt

    yield what
    ENGINES.unregister("hostile")


def test_a_refused_engine_leaves_no_result_file(files, done, tmp_path, engine_that):
    engine_that["do"] = "refuse"
    out = tmp_path / "r.jsonl"
    r = batch(files, out, "--engine", "hostile")
    assert r.exit_code == 2 and "cannot reach" in r.output
    assert not out.exists() and not (tmp_path / "r.jsonl.lock").exists()
    resumed = tmp_path / "old.jsonl"  # a file this run did not create is kept as it was
    resumed.write_bytes(done[:done.index(b"\n") + 1])
    r = batch(files, resumed, "--engine", "hostile")
    assert r.exit_code == 2 and resumed.read_bytes() == done[:done.index(b"\n") + 1]


def test_a_refused_ray_address_leaves_no_result_file(files, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "r.jsonl"
    with within(120):
        r = batch(files, out, "--engine", "ray", "--address", "127.0.0.1:1", "--workers", "1")
    assert r.exit_code == 2 and "127.0.0.1:1" in r.output, r.output
    assert not out.exists() and not (tmp_path / "r.jsonl.lock").exists()


def test_an_interrupt_says_what_was_kept_and_that_a_re_run_resumes(files, tmp_path, engine_that):
    engine_that["do"] = "interrupt"
    out = tmp_path / "r.jsonl"
    r = batch(files, out, "--engine", "hostile")
    assert r.exit_code == 130
    line = [l for l in r.output.splitlines() if l.startswith("error: interrupted")][0]
    assert "1 of 3" in line and "re-run" in line and "resume" in line
    assert len(read_records(out)) == 1
    r = batch(files, out)  # the same command with the local engine: resumes
    assert r.exit_code == 0 and "resuming: 1 of 3" in r.output, r.output


def test_progress_lines_when_the_output_is_not_a_terminal(files, tmp_path, monkeypatch):
    import adp_ti.cli.batch as cli_batch

    monkeypatch.setattr(cli_batch, "PROGRESS_EVERY_S", 0.0, raising=False)
    r = batch(files, tmp_path / "r.jsonl")
    assert r.exit_code == 0, r.output
    assert "progress: 1 of 3 queries planned" in r.output and "progress: 2 of 3" in r.output


# ---- a newcomer's first day ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def timed_out_plan(tmp_path_factory):
    """``adp-ti plan`` of the README's query on paper-high with 50 expansions (TIMED_OUT,
    a partial path) with --plot: the JSON and the drawn figure's goal marks."""
    import adp_ti.plotting.path as pp

    d = tmp_path_factory.mktemp("first_day")
    drawn = {}
    real = pp.save_figure

    def keep(fig, out, *a, **k):
        drawn["goal"] = [(list(l.get_xdata()), list(l.get_ydata())) for ax in fig.axes for l in ax.lines
                         if l.get_label() == "goal"]
        return real(fig, out, *a, **k)

    pp.save_figure = keep
    try:
        r = runner.invoke(app, ["plan", "--terrain", "scene:paper-high", "--start", "6,6,45", "--goal", "92,142,90",
                                "--out", str(d / "me.json"), "--max-expansions", "50", "--plot",
                                str(d / "me.png")])
    finally:
        pp.save_figure = real
    assert r.exit_code == 1, r.output
    return json.loads((d / "me.json").read_text()), drawn, d


def test_the_failure_figure_draws_the_query_goal_not_the_partial_path_end(timed_out_plan):
    res, drawn, d = timed_out_plan
    assert res["status"] == "TIMED_OUT" and len(res["poses"]) >= 2  # a partial path was drawn
    assert (d / "me.png").stat().st_size > 0
    (xs, ys), = drawn["goal"]
    assert math.isclose(xs[0], 92.0) and math.isclose(ys[0], 142.0)
    end = res["poses"][-1]
    assert math.hypot(end[0] - 92.0, end[1] - 142.0) > 10.0  # the partial path ends far from it


def test_the_plan_json_records_its_query(timed_out_plan):
    res, _, _ = timed_out_plan
    assert res["terrain"] == "scene:paper-high"
    assert np.allclose(res["start"], [6.0, 6.0, math.radians(45)])
    assert np.allclose(res["goal"], [92.0, 142.0, math.radians(90)])


def test_one_word_for_the_failure_reason_everywhere(timed_out_plan, done, tmp_path):
    res, _, _ = timed_out_plan
    assert "message" in res and "error_msg" not in res and res["message"]
    recs = read_records_of(done, tmp_path)
    assert all("message" in d and "error_msg" not in d for d in recs)
    assert [d for d in recs if d["status"] != "SUCCESS"][0]["message"]
    from adp_ti.batch.records import BatchResult

    assert "message" in BatchResult.__dataclass_fields__
    old = _lines(done)  # a file written before the word changed: its error_msg is read
    for d in old[1:]:
        d["error_msg"] = d.pop("message")
    out = tmp_path / "old.jsonl"
    _write(out, old)
    assert [d["message"] for d in read_records(out)] == [d["message"] for d in recs]


def read_records_of(raw: bytes, tmp_path: Path) -> list[dict]:
    p = tmp_path / "copy.jsonl"
    p.write_bytes(raw)
    return read_records(p)


def _walled(res=0.5, n=100):
    """A flat map cut in two by a wall of obstacles along x = 25 m."""
    obst = np.zeros((n, n), bool)
    obst[:, int(25 / res) - 2:int(25 / res) + 2] = True
    return Terrain(elevation=np.zeros((n, n)), resolution_m=res, obstacles=obst)


def test_make_queries_pairs_connected_poses_by_default(tmp_path):
    from adp_ti.batch import plan_many

    t = _walled()
    side = lambda p: p[0] < 25.0  # noqa: E731
    qs = make_queries(t, 12, seed=0, min_dist_m=5.0)
    assert all(side(q.start) == side(q.goal) for q in qs)
    res = plan_many(t, qs, progress=False, max_expansions=1)
    assert not any("separate" in (r.message or "") for r in res)
    anyq = make_queries(t, 12, seed=0, min_dist_m=5.0, connected=False)
    assert any(side(q.start) != side(q.goal) for q in anyq)  # today's behaviour, asked for
    f = t.save(tmp_path / "w.npz")
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(f), "-n", "12", "--min-dist", "5",
                            "--out", str(tmp_path / "a.csv"), "--any-pairs"])
    assert r.exit_code == 0, r.output
    assert [q.start for q in read_queries(tmp_path / "a.csv")] == [q.start for q in anyq]


def test_the_readme_form_of_batch_works_and_help_and_docs_name_exit_codes(files, tmp_path):
    r = runner.invoke(app, ["batch", "--help"])
    assert r.exit_code == 0
    usage = r.output.split("\n\n")[0]
    assert "QUERIES.csv" in usage and "make-queries" in usage, usage
    assert "Exit codes" in r.output
    readme = (REPO / "README.md").read_text()
    assert "adp-ti batch QUERIES.csv" in readme
    r = runner.invoke(app, ["batch", str(files / "q.csv"), "--terrain", str(files / "t.npz"), "--out",
                            str(tmp_path / "r.jsonl"), "--max-time", "20"])  # the README's form
    assert r.exit_code == 0 and len(read_records(tmp_path / "r.jsonl")) == 3, r.output
    r = runner.invoke(app, ["plan", "--help"])
    assert "Exit code" in r.output and "1 a planning failure" in " ".join(r.output.split())
    doc = (REPO / "docs" / "batch.md").read_text()
    assert "## Exit codes" in doc and "130" in doc


# ---- one parser for numbers and poses ------------------------------------------------------------------


@pytest.mark.parametrize("typed, why", [("6,6,1e300", "four turns"), ("1_0,6,45", "must be a number"),
                                        ("6,6,nan", "must be finite"), ("0x10,6,45", "must be a number"),
                                        ("6,6,1441", "four turns")])
def test_one_parser_for_poses_on_the_command_line_and_in_query_files(files, tmp_path, typed, why):
    out = tmp_path / "p.json"
    r = runner.invoke(app, ["plan", "--terrain", str(files / "t.npz"), "--start", typed, "--goal", "8,3,0",
                            "--out", str(out)])
    assert why in one_line(r) and not out.exists()
    x, y, yaw = typed.split(",")
    q = tmp_path / "q.csv"
    q.write_text(HEADER + f"a,{x},{y},{yaw},8,3,0\n")
    with pytest.raises(QueryFileError, match=why):
        read_queries(q)
    from adp_ti.batch.poses import parse_pose

    with pytest.raises(ConfigError, match=why):
        parse_pose(typed, "--start")


def test_the_one_parser_reads_what_both_read(files, tmp_path):
    from adp_ti.batch.poses import parse_pose
    from adp_ti.cli.plan import _pose_arg

    for typed in ("6,6,45", " 6 , 6 , 45 ", "+6.,.6e1,-1440", "512005,3999990,720.5"):
        x, y, yaw = typed.split(",")
        q = tmp_path / "q.csv"
        q.write_text(HEADER + f"a,{x},{y},{yaw},8,3,0\n")
        assert read_queries(q)[0].start == parse_pose(typed, "--start") == _pose_arg(typed, "start")


def test_the_experiment_paths_figure_reads_like_the_plan_figure_and_its_legend_clears_the_x_label(tmp_path):
    """fig_paths_real: absolute eastings as the plan figure (not "x - 512000"), and the
    legend under the tilted tick labels and the x label, not over them."""
    from types import SimpleNamespace

    from adp_ti.plotting.experiments import _save, paths_figure
    from adp_ti.plotting.path import draw_map

    t = Terrain(elevation=np.zeros((160, 220)), resolution_m=0.5, origin_m=(512000.0, 4000000.0))
    P = np.c_[np.linspace(512010, 512100, 50), np.linspace(4000010, 4000070, 50), np.zeros(50)]
    fig = paths_figure(t, {"ADP": SimpleNamespace(poses=P), "A*": SimpleNamespace(poses=P + [0.0, 3.0, 0.0]),
                           "FMT*": SimpleNamespace(poses=P + [0.0, 6.0, 0.0])})
    _save(fig, tmp_path / "fig_paths_real.png")
    ax = fig.axes[0]
    plt = __import__("matplotlib.pyplot").pyplot
    _, ref = plt.subplots()
    draw_map(ref, t)  # the plan figure's map
    assert ax.get_xlabel() == ref.get_xlabel() and ax.get_ylabel() == ref.get_ylabel()
    assert np.allclose(ax.get_xlim(), t.extent_m[:2]) and np.allclose(ax.get_ylim(), t.extent_m[2:])
    plt.close("all")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)  # the saved figure's layout, drawn again
    canvas.draw()
    r = canvas.get_renderer()
    legend = ax.get_legend().get_window_extent(r)
    axis = ax.xaxis.get_tightbbox(r)  # the tick labels and the x label
    assert legend.y1 <= axis.y0, (legend, axis)


def test_make_queries_on_the_autzen_tile_spends_no_query_on_separated_pairs(lidar_dir):
    """On the Autzen tile, 21 of 40 queries of today's make-queries ended "obstacles
    separate the start from the goal"; connected pairs end so none."""
    from adp_ti.batch import plan_many
    from adp_ti.io.specs import load_terrain_spec

    t = load_terrain_spec(str(lidar_dir / "autzen_trim.las"), 0.5)
    qs = make_queries(t, 40, seed=0)
    res = plan_many(t, qs, progress=False, max_expansions=1)  # the verdict comes before the search
    assert not [r.id for r in res if "obstacles separate" in (r.message or "")]
