"""A batch output you can trust: the manifest checked on resume, foreign files left
untouched, one writer per output, infrastructure failures re-planned, special files
and full disks refused with one typed line, exact query ids, bounded reads."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import stat
import subprocess
import sys
import textwrap
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from adp_ti import scenes
from adp_ti.batch import (OutputLock, Query, RecordWriter, make_manifest, read_manifest, read_queries,
                          read_records, write_queries)
from adp_ti.batch import records as rec_mod
from adp_ti.batch.records import BatchResult, manifest_changes, terrain_fingerprint
from adp_ti.cli import app
from adp_ti.errors import ConfigError, QueryFileError, ResultFileError

runner = CliRunner()
HEADER = "id,start_x,start_y,start_yaw_deg,goal_x,goal_y,goal_yaw_deg\n"


@pytest.fixture(scope="module")
def terrain():
    return scenes.small_scene("low", 1)


@pytest.fixture(scope="module")
def files(tmp_path_factory, terrain):
    """A terrain file and three cheap queries: two short ones that succeed and one
    whose start lies outside the map (START_OUTSIDE_MAP, a planning outcome)."""
    from adp_ti.batch import make_queries
    from adp_ti.planner import Planner

    d = tmp_path_factory.mktemp("trust")
    terrain.save(d / "t.npz")
    good = make_queries(terrain, 2, seed=5, planner=Planner(terrain), min_dist_m=5.0)
    qs = good + [Query("outside", (-5.0, 3.0, 0.0), (3.0, 3.0, 0.0))]
    write_queries(d / "q.csv", qs)
    return d


def batch(files, out, *extra, queries=None):
    return runner.invoke(app, ["batch", str(queries or files / "q.csv"), "--terrain", str(files / "t.npz"),
                               "--out", str(out), "--max-time", "20", *extra])


def one_line(r):
    lines = [l for l in r.output.strip().splitlines() if l.strip()]
    assert len(lines) == 1, r.output
    return lines[0]


@pytest.fixture(scope="module")
def done(files, tmp_path_factory):
    """A finished result file (its bytes) to copy into each test."""
    out = tmp_path_factory.mktemp("done") / "r.jsonl"
    r = batch(files, out)
    assert r.exit_code == 0, r.output
    return out.read_bytes()


# ---- the manifest ---------------------------------------------------------------------------


def test_the_manifest_is_the_first_line_and_read_records_skips_it(done, tmp_path, terrain):
    out = tmp_path / "r.jsonl"
    out.write_bytes(done)
    first = json.loads(done.splitlines()[0])
    m = read_manifest(out)
    assert m == first and m["adp_ti_batch"] == 1
    assert m["terrain"] == terrain_fingerprint(terrain)
    assert m["planner"] == {"max_time_s": 20.0, "mode": None, "weights": None} and m["poses"] is True
    recs = read_records(out)
    assert len(recs) == 3 and all("adp_ti_batch" not in d for d in recs)


def test_resume_refuses_other_settings_naming_what_changed(done, files, tmp_path, terrain):
    out = tmp_path / "r.jsonl"
    out.write_bytes(done)
    r = batch(files, out, "--mode", "sweeping")
    assert r.exit_code == 2 and "mode (null -> \"sweeping\")" in one_line(r)
    r = batch(files, out, "--max-time", "5")
    assert r.exit_code == 2 and "max_time_s (20.0 -> 5.0)" in one_line(r)
    r = batch(files, out, "--no-poses")
    assert r.exit_code == 2 and "--poses/--no-poses" in one_line(r)
    # the same ids, one goal moved by a millimetre
    qs = read_queries(files / "q.csv")
    moved = [Query(q.id, q.start, (q.goal[0] + 1e-3, q.goal[1], q.goal[2])) if k == 0 else q
             for k, q in enumerate(qs)]
    q2 = write_queries(tmp_path / "moved.csv", moved)
    r = batch(files, out, queries=q2)
    assert r.exit_code == 2 and "the queries" in one_line(r)
    # another terrain under the same file name: one more obstacle cell
    t2 = terrain.replace(elevation=terrain.elevation + 0.01)
    d2 = tmp_path / "t2"
    d2.mkdir()
    t2.save(d2 / "t.npz")
    r = runner.invoke(app, ["batch", str(files / "q.csv"), "--terrain", str(d2 / "t.npz"), "--out", str(out),
                            "--max-time", "20"])
    assert r.exit_code == 2 and "the terrain (fingerprint" in one_line(r)
    assert out.read_bytes() == done  # refused untouched
    r = batch(files, out)  # the same settings: nothing to do
    assert r.exit_code == 0 and "nothing to do" in r.output


def test_manifest_changes_name_each_difference(terrain):
    a = make_manifest(terrain=terrain, queries=[Query("a", (1, 2, 0), (3, 4, 0))],
                      planner={"mode": None, "max_expansions": 100})
    assert manifest_changes(a, json.loads(json.dumps(a))) == []
    b = dict(a, version="9.9.9", planner={"mode": "sweeping", "max_expansions": 100})
    ch = manifest_changes(a, b)
    assert any("version" in c for c in ch) and any(c.startswith("mode") for c in ch) and len(ch) == 2
    assert terrain_fingerprint(terrain.replace(name="other name")) == a["terrain"]
    assert terrain_fingerprint(terrain.replace(elevation=terrain.elevation + 0.001)) != a["terrain"]


def test_planner_objects_in_the_manifest_compare_by_value():
    """A vehicle and a primitive table (``--vehicle``) enter the manifest field by field:
    equal when rebuilt, and a change names the option."""
    import dataclasses

    from adp_ti.model.primitives import PrimitiveTable
    from adp_ti.model.vehicle import Vehicle

    def opts(steer):
        v = dataclasses.replace(Vehicle(), max_steer_rad=steer)
        return {"vehicle": v, "primitives": PrimitiveTable.from_degrees([-10.0, 0.0, steer], name="t")}

    a, b = make_manifest(planner=opts(0.3)), make_manifest(planner=opts(0.3))
    assert a == b and json.loads(json.dumps(a)) == a and "0x" not in json.dumps(a)
    ch = manifest_changes(a, make_manifest(planner=opts(0.31)))
    assert sorted(c.split(" ")[0] for c in ch) == ["primitives", "vehicle"]


# ---- files that are not ours -----------------------------------------------------------------


@pytest.mark.parametrize("content", [b"my notes\nthe last line has no newline", b"x",
                                     b'{"id":"q00000","status":"SUCCESS"}\n{"id":"q00001","sta'])
def test_a_file_that_is_not_ours_is_refused_untouched(files, tmp_path, content):
    out = tmp_path / "notes.txt"
    out.write_bytes(content)
    r = batch(files, out)
    assert r.exit_code == 2 and "is not a result file of adp-ti batch" in one_line(r)
    assert out.read_bytes() == content
    with pytest.raises(ResultFileError, match="not a result file"):
        RecordWriter(out)
    assert out.read_bytes() == content
    assert not (tmp_path / "notes.txt.lock").exists()


def test_an_empty_file_is_a_new_result_file(files, tmp_path):
    out = tmp_path / "r.jsonl"
    out.write_bytes(b"")
    r = batch(files, out)
    assert r.exit_code == 0, r.output
    assert read_manifest(out)["adp_ti_batch"] == 1 and len(read_records(out)) == 3


def test_the_writer_repairs_only_its_own_torn_line(tmp_path):
    out = tmp_path / "r.jsonl"
    res = BatchResult("a", "SUCCESS", None, 0.1, 3, 1.0, 2.0, (0, 0, 0), (1, 1, 0), np.zeros((2, 3)))
    with RecordWriter(out) as w:
        w.write(res)
    with open(out, "ab") as fh:
        fh.write(b'{"id":"b","sta')
    with RecordWriter(out) as w:
        assert not out.read_bytes().endswith(b'"sta')
        w.write(BatchResult("c", "NO_VALID_PATH", "why", 0.1, 3, None, None, (0, 0, 0), (1, 1, 0)))
    assert [d["id"] for d in read_records(out)] == ["a", "c"]


# ---- one writer per output ------------------------------------------------------------------

HOLD = textwrap.dedent("""
    import sys, time
    from adp_ti.batch import OutputLock
    lock = OutputLock(sys.argv[1]).acquire()
    print("locked", flush=True)
    time.sleep(600)
""")


def test_a_second_batch_on_the_same_out_is_refused_and_a_dead_owners_lock_is_taken_over(done, files, tmp_path):
    out = tmp_path / "r.jsonl"
    out.write_bytes(done[:done.index(b"\n") + 1])  # the manifest only: everything to plan
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        r = batch(files, out)
        line = one_line(r)
        assert r.exit_code == 2 and "being written by another batch" in line and f"pid {holder.pid}" in line
        assert read_records(out) == []  # the second batch wrote nothing
        with pytest.raises(ResultFileError, match="another batch"):
            RecordWriter(out)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert (tmp_path / "r.jsonl.lock").exists()  # left by the killed owner: stale
    r = batch(files, out)
    assert r.exit_code == 0, r.output
    assert Counter(d["id"] for d in read_records(out)) == Counter({k: 1 for k in
                                                                 (q.id for q in read_queries(files / "q.csv"))})
    assert not (tmp_path / "r.jsonl.lock").exists()  # released at the end


def test_the_lock_refuses_a_second_holder_in_the_same_process(tmp_path):
    out = tmp_path / "r.jsonl"
    with OutputLock(out):
        with pytest.raises(ResultFileError, match=f"pid {os.getpid()}"):
            OutputLock(out).acquire()
    with OutputLock(out):  # released: free again
        pass


# ---- what a resume plans again ----------------------------------------------------------------


def _set_status(out: Path, qid: str, status: str) -> None:
    lines = out.read_bytes().split(b"\n")
    for k, raw in enumerate(lines[1:], 1):
        if raw.strip() and json.loads(raw)["id"] == qid:
            d = json.loads(raw)
            d.update(status=status, error_code=status, error_msg="the worker died", poses=[])
            lines[k] = json.dumps(d).encode()
    out.write_bytes(b"\n".join(lines))


def test_resume_replans_infrastructure_failures_and_retry_failed_replans_planning_failures(done, files, tmp_path):
    out = tmp_path / "r.jsonl"
    out.write_bytes(done)
    first = read_queries(files / "q.csv")[0].id
    _set_status(out, first, "WORKER_DIED")
    r = batch(files, out)
    assert r.exit_code == 0, r.output
    assert "1 planned again: WORKER_DIED 1" in r.output
    recs = read_records(out)
    by = Counter(d["id"] for d in recs)
    assert max(by.values()) == 1 and len(by) == 3
    assert {d["id"]: d["status"] for d in recs}[first] == "SUCCESS"
    r = batch(files, out)  # a planning failure (START_OUTSIDE_MAP) is an outcome: kept
    assert r.exit_code == 0 and "nothing to do" in r.output
    r = batch(files, out, "--retry-failed")
    assert r.exit_code == 0 and "START_OUTSIDE_MAP 1" in r.output and "planned 1 queries" in r.output
    by = Counter(d["id"] for d in read_records(out))
    assert max(by.values()) == 1 and len(by) == 3
    assert read_manifest(out) == json.loads(done.splitlines()[0])


# ---- special files and links ------------------------------------------------------------------


def _device(tmp_path, name, minor):
    """A character device like /dev/null (minor 3) or /dev/full (minor 7), made in tmp_path."""
    p = tmp_path / name
    try:
        os.mknod(p, stat.S_IFCHR | 0o666, os.makedev(1, minor))
    except (PermissionError, OSError) as exc:
        pytest.skip(f"cannot make a device node here ({exc})")
    return p


@pytest.mark.parametrize("minor", [3, 7], ids=["null", "full"])
def test_devices_are_refused_as_outputs_and_stay_devices(files, tmp_path, minor):
    dev = _device(tmp_path, "dev", minor)
    r = batch(files, dev)
    assert r.exit_code == 2 and "character device" in one_line(r)
    r = runner.invoke(app, ["batch", "make-queries", "--terrain", str(files / "t.npz"), "-n", "2", "--out", str(dev)])
    assert r.exit_code == 2 and "character device" in one_line(r)
    with pytest.raises(ConfigError, match="character device"):
        write_queries(dev, read_queries(files / "q.csv"))
    from adp_ti.io.writers import write_points

    link = tmp_path / "link.ply"
    link.symlink_to(dev)
    with pytest.raises(ConfigError, match="character device"):
        write_points(link, np.zeros((3, 3)))
    with pytest.raises(ResultFileError, match="character device"):
        RecordWriter(dev)
    assert stat.S_ISCHR(os.lstat(dev).st_mode) and link.is_symlink()


def test_plan_refuses_device_csv_and_plot(files, tmp_path):
    dev = _device(tmp_path, "full.csv", 7)
    png = _device(tmp_path, "full.png", 7)
    for opt, p in (("--csv", dev), ("--plot", png)):
        r = runner.invoke(app, ["plan", "--terrain", str(files / "t.npz"), "--start", "3,3,0", "--goal", "8,3,0",
                                "--out", str(tmp_path / "r.json"), opt, str(p)])
        assert r.exit_code == 2 and "character device" in one_line(r), r.output
        assert stat.S_ISCHR(os.lstat(p).st_mode)
    assert not (tmp_path / "r.json").exists()


def _in_thread(fn, timeout=20.0):
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - reported below
            box["error"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(timeout)
    return th.is_alive(), box


def test_a_fifo_out_never_blocks(files, tmp_path):
    fifo = tmp_path / "pipe.jsonl"
    os.mkfifo(fifo)
    try:
        from adp_ti.cli.batch import check_out_path

        for fn in (lambda: check_out_path(fifo), lambda: read_records(fifo), lambda: RecordWriter(fifo),
                   lambda: read_manifest(fifo), lambda: write_queries(fifo, read_queries(files / "q.csv"))):
            stuck, box = _in_thread(fn)
            assert not stuck, "blocked on the FIFO"
            assert isinstance(box.get("error"), ConfigError) and "FIFO" in str(box["error"]), box
        r = batch(files, fifo)
        assert r.exit_code == 2 and "FIFO" in one_line(r)
        assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    finally:  # unblock a writer stuck on the FIFO (old code), so the test run ends
        fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
        os.close(fd)


def test_a_symlink_is_written_through(files, tmp_path):
    real = tmp_path / "store" / "real.jsonl"
    real.parent.mkdir()
    link = tmp_path / "r.jsonl"
    link.symlink_to(real)
    r = batch(files, link)
    assert r.exit_code == 0, r.output
    assert link.is_symlink() and real.is_file() and len(read_records(link)) == 3
    qlink = tmp_path / "q.csv"
    qreal = tmp_path / "store" / "q.csv"
    qlink.symlink_to(qreal)
    write_queries(qlink, read_queries(files / "q.csv"))
    assert qlink.is_symlink() and len(read_queries(qreal)) == 3
    qreal.chmod(0o600)
    write_queries(qlink, read_queries(files / "q.csv")[:1])  # replaced: the permissions stay
    assert len(read_queries(qreal)) == 1 and stat.S_IMODE(qreal.stat().st_mode) == 0o600


# ---- a full disk ------------------------------------------------------------------------------

FULL_DISK = textwrap.dedent("""
    import json, os, resource, signal, sys
    from pathlib import Path
    import numpy as np
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # writes past the limit fail with EFBIG
    d = Path(sys.argv[1])
    from adp_ti.batch import Query, RecordWriter, write_queries
    from adp_ti.batch.records import BatchResult
    import adp_ti.io.writers
    resource.setrlimit(resource.RLIMIT_FSIZE, (4000, 4000))
    out = {}
    try:
        write_queries(d / "q.csv", [Query(f"q{k:05d}", (1, 2, 0), (3, 4, 0)) for k in range(200)])
    except Exception as exc:
        out["queries"] = [type(exc).__name__, str(exc)]
    try:
        with RecordWriter(d / "r.jsonl") as w:
            for k in range(100):
                w.write(BatchResult(f"q{k}", "SUCCESS", None, 0.1, 3, 1.0, 2.0, (0, 0, 0), (1, 1, 0),
                                    np.zeros((3, 3))))
    except Exception as exc:
        out["records"] = [type(exc).__name__, str(exc)]
    print(json.dumps(out))
""")


def test_a_full_disk_is_a_typed_error_and_leaves_no_partial_file(tmp_path):
    r = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["queries"][0] == "ConfigError" and "cannot write" in got["queries"][1]
    assert "\n" not in got["queries"][1]
    assert not (tmp_path / "q.csv").exists() and not list(tmp_path.glob("*part*"))
    assert got["records"][0] == "ResultFileError" and "re-run the same command" in got["records"][1]
    data = (tmp_path / "r.jsonl").read_bytes()
    assert data.endswith(b"\n")  # cut back to the last whole record
    recs = read_records(tmp_path / "r.jsonl", tolerate_torn=False)
    assert 0 < len(recs) < 100


def test_plan_csv_and_plot_on_a_full_disk_leave_nothing(files, tmp_path, monkeypatch):
    from adp_ti.model import path as path_mod
    from adp_ti.plotting import path as plot_mod

    def full(p, *a, **k):
        Path(p).write_bytes(b"half a fi")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(path_mod.Path, "write_csv", lambda self, p: full(p))
    monkeypatch.setattr(plot_mod, "plot_plan", lambda t, path, v, out, **k: full(out))
    for opt, name in (("--csv", "p.csv"), ("--plot", "p.png")):
        r = runner.invoke(app, ["plan", "--terrain", str(files / "t.npz"), "--start", "3,3,0", "--goal",
                                "8,3,0", "--out", str(tmp_path / "r.json"), opt, str(tmp_path / name)])
        assert r.exit_code == 2, r.output
        assert "No space left on device" in r.output.strip().splitlines()[-1] and "Traceback" not in r.output
        assert not (tmp_path / name).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_a_record_write_cut_by_a_full_disk_is_truncated(tmp_path, monkeypatch):
    out = tmp_path / "r.jsonl"
    res = BatchResult("a", "SUCCESS", None, 0.1, 3, 1.0, 2.0, (0, 0, 0), (1, 1, 0), np.zeros((2, 3)))
    with RecordWriter(out) as w:
        w.write(res)
        real = os.write
        calls = {"n": 0}

        def half(fd, data):
            calls["n"] += 1
            if calls["n"] == 1:
                return real(fd, bytes(data[:10]))
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(rec_mod.os, "write", half)
        with pytest.raises(ResultFileError, match="No space left on device"):
            w.write(res)
        monkeypatch.undo()
    assert [d["id"] for d in read_records(out, tolerate_torn=False)] == ["a"]


# ---- query ids and numbers ---------------------------------------------------------------------

IDS = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), min_size=1,
              max_size=12).filter(lambda s: s.strip())


@settings(max_examples=150, deadline=None)
@given(st.lists(IDS, min_size=1, max_size=6, unique=True))
def test_query_ids_round_trip_exactly(tmp_path_factory, ids):
    p = tmp_path_factory.mktemp("ids") / "q.csv"
    qs = [Query(i, (1.5, 2.0, 0.25), (3.0, 4.0, -1.0)) for i in ids]
    write_queries(p, qs)
    assert [q.id for q in read_queries(p)] == ids


def test_awkward_ids_round_trip(tmp_path):
    ids = [" lead", "trail ", "two\nlines", "cr\ronly", "crlf\r\nx", "sep\u2028arator", "para\u2029",
           'quo"te', "com,ma", "\ttab", "vt\x0bff\x0cfs\x1cnel\x85"]
    p = write_queries(tmp_path / "q.csv", [Query(i, (1, 2, 0), (3, 4, 0)) for i in ids])
    assert [q.id for q in read_queries(p)] == ids


@pytest.mark.parametrize("cell, match", [
    ("1_0", "must be a number, got '1_0'"), ("0x10", "must be a number"), ("1,5", None),
    ("١٢", "must be a number"), ("nan", "must be finite"), ("-inf", "must be finite"),
    ("1e999", "must be finite")])
def test_numbers_are_parsed_strictly(tmp_path, cell, match):
    p = tmp_path / "q.csv"
    p.write_text(HEADER + f'a,"{cell}",2,3,4,5,6\n', encoding="utf-8")
    with pytest.raises(QueryFileError, match=match or "must be a number"):
        read_queries(p)


def test_yaw_must_lie_within_four_turns(tmp_path):
    p = tmp_path / "q.csv"
    p.write_text(HEADER + "a,1,2,1e300,4,5,6\n")
    with pytest.raises(QueryFileError, match=r"start_yaw_deg' must be within \+-1440 degrees"):
        read_queries(p)
    p.write_text(HEADER + "a,1,2,-1440,4,5,720.5\n")
    q = read_queries(p)[0]
    assert math.isclose(q.start[2], math.radians(-1440)) and math.isclose(q.goal[2], math.radians(720.5))
    with pytest.raises(ConfigError, match="yaw must be within"):
        Query("a", (1, 2, 1e300), (3, 4, 0))
    with pytest.raises(ConfigError, match="NUL"):
        Query("a\x00b", (1, 2, 0), (3, 4, 0))


def test_decimal_numbers_still_read(tmp_path):
    p = tmp_path / "q.csv"
    p.write_text(HEADER + "a, 1 ,+2.,.5,-4e1,5E+0,6.25e-1\n")
    q = read_queries(p)[0]
    assert q.start[:2] == (1.0, 2.0) and q.goal[:2] == (-40.0, 5.0)
    assert math.isclose(q.start[2], math.radians(0.5)) and math.isclose(q.goal[2], math.radians(0.625))


# ---- bounded reads ------------------------------------------------------------------------------

READ_DEVICE = textwrap.dedent("""
    import resource, sys
    from adp_ti.batch import read_records
    import adp_ti.io.writers
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    try:
        read_records(sys.argv[1])
    except Exception as exc:
        print(type(exc).__name__, str(exc))
""")


def test_read_records_refuses_a_device_without_reading_it(tmp_path):
    dev = _device(tmp_path, "full", 7)  # reads as endless zeros
    r = subprocess.run([sys.executable, "-c", READ_DEVICE, str(dev)], capture_output=True, text=True,
                       timeout=120)
    assert r.stdout.startswith("ResultFileError") and "character device" in r.stdout, (r.stdout, r.stderr[-2000:])


def test_read_records_bounds_each_line(tmp_path, monkeypatch):
    monkeypatch.setattr(rec_mod, "MAX_LINE_BYTES", 1000)
    out = tmp_path / "r.jsonl"
    with RecordWriter(out):
        pass
    with open(out, "ab") as fh:
        fh.write(b"x" * 5000)
    with pytest.raises(ResultFileError, match="line 2 is longer than"):
        read_records(out)
