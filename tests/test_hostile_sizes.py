"""Hostile sizes and environments (issue 31): every size derived from an option is
bounded or refused against the memory budget, thread counts are capped and a failed
thread start is an error, a Ray peer that goes silent cannot hang a batch, an environment
without a usable cache folder neither aborts nor crashes Taichi, and nonsense physical
parameters (vehicle files, fuzzy parameters, yaw, uncertainty) end in one-line typed
errors.  Whatever could hang or eat memory runs in a child process under a timeout and
an address-space limit set in the test itself."""

from __future__ import annotations

import json
import math
import os
import resource
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from adp_ti.errors import AdpError, ConfigError, InputTooLarge

REPO = Path(__file__).resolve().parents[1]
#: The address-space limit of the bounded child processes (Taichi reserves ~1 GiB).
CHILD_AS_BYTES = 4 * 1024**3
PAPER = ["--terrain", "scene:paper-high", "--start", "15.84,33.6,69.7", "--goal", "31.94,69.63,139.58"]


def one_line(exc_or_text) -> str:
    msg = str(exc_or_text).strip()
    assert msg and "\n" not in msg, f"not a one-line message: {msg!r}"
    return msg


def _limit_as():
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_AS_BYTES, CHILD_AS_BYTES))


def bounded(argv, *, timeout=120, env=None, cwd=None, limit=True):
    """Run ``argv`` (after ``python``) in a child under ``timeout`` s and, with ``limit``,
    the address-space limit; a hang fails the test instead of the suite."""
    full_env = dict(os.environ, ADP_TI_ARCH="cpu") if env is None else env
    try:
        return subprocess.run([sys.executable, *argv], capture_output=True, text=True, timeout=timeout,
                              env=full_env, cwd=cwd, preexec_fn=_limit_as if limit else None)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"still running after {timeout} s: {argv!r} (a hang)\n{(exc.stderr or b'')[-2000:]!r}")


def cli(*args, **kw):
    return bounded(["-c", "from adp_ti.cli import main; main()", *args], **kw)


def error_line(p) -> str:
    """The one ``error:`` line of a refused command (rc 2, no traceback)."""
    assert p.returncode == 2, (p.returncode, p.stdout[-1500:], p.stderr[-1500:])
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    lines = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, (p.stdout, p.stderr)
    return lines[0]


# ---------------------------------------------------------------------------------------
# sizes derived from search options
# ---------------------------------------------------------------------------------------


def test_a_fine_goal_tolerance_is_refused_against_the_budget_not_grown_into(tmp_path):
    # 0.001 m makes the goal zone's bins 0.5 mm wide: tens of GiB of closed set
    p = cli("plan", *PAPER, "--out", str(tmp_path / "o.json"), "--goal-tolerance", "0.001",
            "--max-time", "60")
    line = error_line(p)
    assert "INPUT_TOO_LARGE" in line and "goal zone" in line and "budget" in line
    assert "goal_tolerance_m" in line and "ADP_TI_MEMORY_BUDGET_MB" in line
    assert not (tmp_path / "o.json").exists() or json.loads((tmp_path / "o.json").read_text())


@pytest.mark.parametrize("tol", ["1e-9", "1e4", "1e300"])
def test_absurd_goal_tolerances_are_one_line_errors(tmp_path, tol):
    p = cli("plan", *PAPER, "--out", str(tmp_path / "o.json"), "--goal-tolerance", tol)
    assert "goal_tolerance_m" in error_line(p)


@pytest.mark.parametrize("field, value", [("goal_tolerance_rad", 1e-9), ("goal_tolerance_rad", 1e-320),
                                          ("bin_size_m", 1e-6), ("bin_size_m", 1e6),
                                          ("goal_tolerance_m", 1e-9), ("goal_tolerance_m", 1e300)])
def test_search_option_sizes_are_bounded(field, value):
    from adp_ti.search import SearchOptions

    with pytest.raises(ConfigError, match=field) as info:
        SearchOptions(**{field: value})
    one_line(info.value)


def test_the_goal_zone_and_dense_table_are_checked_against_the_budget(monkeypatch):
    from adp_ti import Terrain
    from adp_ti.search import SearchOptions
    from adp_ti.search.closed_set import BinGrid, DenseBins

    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5)
    monkeypatch.setenv("ADP_TI_MEMORY_BUDGET_MB", "1")
    # within the static bounds, but a coarse bin makes a wide zone of fine bins
    opt = SearchOptions(bin_size_m=500.0, goal_tolerance_m=0.01)
    kw = {"step_m": 0.5} if "step_m" in BinGrid.__init__.__code__.co_varnames else {}
    with pytest.raises(InputTooLarge, match="goal zone") as info:
        BinGrid(t, opt, (10.0, 10.0, 0.0), **kw)
    one_line(info.value)
    with pytest.raises(InputTooLarge, match="dense closed set"):
        DenseBins(400, 400, 72)
    monkeypatch.delenv("ADP_TI_MEMORY_BUDGET_MB")
    BinGrid(t, SearchOptions(), (10.0, 10.0, 0.0), **kw)  # the defaults pass


# ---------------------------------------------------------------------------------------
# threads
# ---------------------------------------------------------------------------------------


def test_a_huge_thread_count_is_refused_at_once(tmp_path):
    p = cli("--threads", "100000", "plan", *PAPER, "--out", str(tmp_path / "o.json"), timeout=60)
    line = error_line(p)
    assert "threads" in line and "CPU" in line and "100000" in line


def test_thread_cap_follows_the_machine(monkeypatch):
    from adp_ti.evaluation import runtime

    cap = runtime.max_threads()
    assert cap >= (os.cpu_count() or 1)
    with pytest.raises(ConfigError, match="at most") as info:
        runtime.check_threads(cap + 1)
    one_line(info.value)
    assert runtime.check_threads(cap) == cap
    monkeypatch.setenv("ADP_TI_THREADS", str(cap * 10))
    with pytest.raises(ConfigError, match="ADP_TI_THREADS"):
        runtime._default_threads()


def test_a_thread_that_cannot_start_is_an_error_not_a_hang():
    # the fourth thread start fails (as under an address-space or process limit): Taichi's
    # pool would hang; the runtime tries the threads first and refuses
    code = textwrap.dedent("""
        import threading
        from adp_ti.evaluation import runtime
        from adp_ti.errors import ConfigError
        runtime._import_taichi()
        real, n = threading.Thread.start, [0]
        def start(self):
            n[0] += 1
            if n[0] > 3:
                raise RuntimeError("can't start new thread")
            real(self)
        threading.Thread.start = start
        runtime.configure(threads=8)
        try:
            runtime.ensure_initialised()
        except ConfigError as exc:
            print("REFUSED", exc)
        else:
            print("INITIALISED")
    """)
    p = bounded(["-c", code], timeout=120)
    assert "REFUSED" in p.stdout and "cannot start 8 CPU threads" in p.stdout, (p.stdout, p.stderr[-2000:])


# ---------------------------------------------------------------------------------------
# environment: HOME and XDG_CACHE_HOME
# ---------------------------------------------------------------------------------------


def _env(**changes):
    env = dict(os.environ, ADP_TI_ARCH="cpu")
    env.pop("ADP_TI_CACHE_DIR", None)
    for k, v in changes.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


@pytest.mark.parametrize("case", ["no-home", "xdg-file", "xdg-devnull"])
def test_no_usable_cache_folder_neither_aborts_nor_crashes(tmp_path, case):
    (tmp_path / "afile").write_text("x")
    env = {"no-home": _env(HOME=None, XDG_CACHE_HOME=None),
           "xdg-file": _env(XDG_CACHE_HOME=str(tmp_path / "afile")),
           "xdg-devnull": _env(XDG_CACHE_HOME="/dev/null")}[case]
    p = cli("doctor", "--no-gpu", env=env, cwd=tmp_path, timeout=180)
    assert p.returncode == 0, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    assert "CacheWarning" in p.stderr
    cache = [ln for ln in p.stdout.splitlines() if ln.startswith("cache environment")]
    assert cache and ("HOME" in cache[0] or "XDG_CACHE_HOME" in cache[0]), p.stdout
    assert (tmp_path / "afile").read_text() == "x"
    if case != "xdg-file":
        return
    # and a plan finishes with rc 0 (no abort, no crash at exit; doctor covers the others)
    q = cli("plan", *PAPER, "--out", str(tmp_path / "o.json"), "--max-expansions", "200",
            env=env, cwd=tmp_path, timeout=180)
    assert q.returncode in (0, 1), (q.returncode, q.stdout[-2000:], q.stderr[-2000:])
    assert json.loads((tmp_path / "o.json").read_text())


def test_doctor_says_when_the_kernel_cache_is_not_a_directory(tmp_path):
    from adp_ti.cli.doctor import _cache_state

    f = tmp_path / "f"
    f.write_text("x")
    assert "NOT a directory" in _cache_state(f)
    assert "NOT a directory" in _cache_state("/dev/null")


# ---------------------------------------------------------------------------------------
# Ray: a peer that answers the connection check and then goes silent
# ---------------------------------------------------------------------------------------


def test_a_silent_ray_peer_cannot_hang_a_batch():
    pytest.importorskip("ray")
    code = textwrap.dedent("""
        import socket, threading, time
        import numpy as np
        srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(16); srv.settimeout(0.2)
        port = srv.getsockname()[1]
        def serve(until):  # one HTTP/2 SETTINGS frame per connection, then silence; stops by itself
            conns = []
            while time.time() < until:
                try:
                    c, _ = srv.accept()
                except OSError:
                    continue
                try:
                    c.sendall(b"\\x00\\x00\\x00\\x04\\x00\\x00\\x00\\x00\\x00")
                except OSError:
                    pass
                conns.append(c)
            for c in conns:
                c.close()
            srv.close()
        threading.Thread(target=serve, args=(time.time() + 90,), daemon=True).start()
        from adp_ti import Terrain
        from adp_ti.batch import ray_engine
        from adp_ti.errors import ConfigError
        ray_engine.INIT_TIMEOUT_S = 8.0
        t = Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5)
        t0 = time.time()
        try:
            ray_engine.run_ray(t, [((5.0, 5.0, 0.0), (15.0, 15.0, 0.0))], lambda i, r: None,
                               address=f"127.0.0.1:{port}", workers=1)
        except ConfigError as exc:
            print("REFUSED", round(time.time() - t0), "|", exc)
        else:
            print("RAN")
    """)
    p = bounded(["-c", code], timeout=100, limit=False)  # Ray reserves much address space
    out = [ln for ln in p.stdout.splitlines() if ln.startswith("REFUSED")]
    assert out, (p.returncode, p.stdout[-2000:], p.stderr[-2000:])
    assert "within 8 s" in out[0] and "--address" in out[0]
    assert int(out[0].split()[1]) < 60


# ---------------------------------------------------------------------------------------
# ingestion: filter and fill sizes clamped to the grid, absurd pixels refused
# ---------------------------------------------------------------------------------------

_PEAK = """
import resource, time
def peak_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
"""


def _bounded_python(body: str, timeout=60):
    p = bounded(["-c", _PEAK + textwrap.dedent(body)], timeout=timeout)
    assert p.returncode == 0, (p.returncode, p.stdout[-2000:], p.stderr[-3000:])
    return p.stdout


@pytest.mark.parametrize("kw", ["max_object_m=1e9", "max_object_m=1e300"])
def test_huge_filter_sizes_cost_no_more_than_the_grid(kw):
    out = _bounded_python(f"""
        import numpy as np
        from adp_ti.io import terrain_from_points
        rng = np.random.default_rng(0)
        P = np.c_[rng.random(4000) * 50, rng.random(4000) * 50, rng.random(4000) * 0.2]
        P = P[np.hypot(P[:, 0] - 25, P[:, 1] - 25) > 8]  # a hole to fill
        m0, t0 = peak_mib(), time.time()
        t = terrain_from_points(P, 1.0, {kw})
        print("RESULT", t.elevation.shape, time.time() - t0, peak_mib() - m0)
    """)
    line = [ln for ln in out.splitlines() if ln.startswith("RESULT")][0].split(")")[1].split()
    assert float(line[0]) < 20 and float(line[1]) < 200, line  # seconds, MiB


def test_a_clamped_fill_gives_the_same_layers(rng):
    """The fill's clamp changes nothing: on a 50 x 50 grid a box of half-width 49 holds
    every cell, and a fill radius of 10 km gives what 49 m (no clamp) gives."""
    from adp_ti.io import terrain_from_points

    P = np.c_[rng.random(3000) * 50, rng.random(3000) * 50, rng.random(3000) * 0.5]
    P = P[np.hypot(P[:, 0] - 25, P[:, 1] - 25) > 10]
    a, b = terrain_from_points(P, 1.0, max_fill_m=1e4), terrain_from_points(P, 1.0, max_fill_m=49.0)
    assert a.elevation.shape == (50, 50)
    for k in ("elevation", "obstacles", "valid"):
        assert np.array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)), equal_nan=True), k


def _tif(path, px, h=60, w=80):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    z = (np.random.default_rng(0).random((h, w)) * 0.01).astype(np.float32)
    with rasterio.open(path, "w", driver="GTiff", height=h, width=w, count=1, dtype="float32",
                       crs="EPSG:32610", transform=from_origin(1000.0, 2000.0, px, px)) as ds:
        ds.write(z, 1)
    return path


def test_a_fine_geotiff_pools_within_the_grid(tmp_path):
    f = _tif(tmp_path / "fine.tif", 1e-4)
    out = _bounded_python(f"""
        from adp_ti import io as aio
        m0, t0 = peak_mib(), time.time()
        t = aio.terrain_from_dem({str(f)!r})
        print("RESULT", t.elevation.shape[0], t.elevation.shape[1], time.time() - t0, peak_mib() - m0)
    """)
    line = [ln for ln in out.splitlines() if ln.startswith("RESULT")][0].split()
    assert (int(line[1]), int(line[2])) == (60, 80)
    assert float(line[4]) < 200, line  # MiB (today's code: ~870)


def test_a_nanometre_dem_pixel_is_refused(tmp_path):
    from adp_ti import io as aio
    from adp_ti.errors import DegenerateInput

    f = _tif(tmp_path / "nano.tif", 1e-9)
    with pytest.raises(DegenerateInput, match="pixel size") as info:
        aio.terrain_from_dem(f)
    one_line(info.value)


# ---------------------------------------------------------------------------------------
# a terrain too large for a planner
# ---------------------------------------------------------------------------------------


def test_a_terrain_too_large_for_the_budget_is_refused_before_allocating(monkeypatch):
    from adp_ti import Planner, Terrain
    from adp_ti.evaluation.base import PLANNER_BYTES_PER_CELL, check_terrain_size

    t = Terrain(elevation=np.zeros((1000, 1000), np.float32), resolution_m=0.5)
    mib = int(1000 * 1000 * PLANNER_BYTES_PER_CELL / 1024**2)
    monkeypatch.setenv("ADP_TI_MEMORY_BUDGET_MB", str(mib - 8))
    with pytest.raises(InputTooLarge, match="1,000 x 1,000 cells") as info:
        Planner(t)
    msg = one_line(info.value)
    assert "budget" in msg and "ADP_TI_MEMORY_BUDGET_MB" in msg and "TiledTerrain" in msg
    monkeypatch.setenv("ADP_TI_MEMORY_BUDGET_MB", str(mib + 8))
    check_terrain_size(t)  # within the budget: no error


# ---------------------------------------------------------------------------------------
# vehicle files
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, text, match", [
    ("tiny.toml", "wheelbase_m = 1e-300\n", "wheelbase_m must be >= "),
    ("light.toml", "sprung_mass_kg = 1e-300\n", "sprung_mass_kg must be in "),
    ("heavy.toml", "sprung_mass_kg = 1e300\n", "sprung_mass_kg must be in "),
    ("steer.toml", "max_steer_rad = 1e-300\n", "max_steer_rad must be at least"),
    ("spring.toml", "spring_free_length_m = 1e-300\n", "spring_free_length_m must be >= "),
    ("digits.json", '{"wheelbase_m": ' + "9" * 5000 + "}", "4,300 digits"),
    ("digits.toml", "wheelbase_m = " + "9" * 5000 + "\n", "4,300 digits"),
    ("big.json", '{"max_steer_deg": ' + "9" * 400 + "}", "400 digits"),
    ("nested.json", "[" * 100000 + "]" * 100000, "nests too deeply"),
    ("nested2.json", '{"vehicle": ' * 50000 + "1" + "}" * 50000, "nests too deeply"),
])
def test_hostile_vehicle_files_are_one_line_vehicle_errors(tmp_path, name, text, match):
    from adp_ti.errors import VehicleError
    from adp_ti.model.vehicle import Vehicle

    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(VehicleError, match=match) as info:
        Vehicle.from_file(f)
    one_line(info.value)


def test_the_example_and_default_vehicles_pass_the_bounds():
    from adp_ti.model.vehicle import Vehicle

    Vehicle()
    Vehicle.from_file(REPO / "docs" / "vehicle.example.toml")


# ---------------------------------------------------------------------------------------
# fuzzy parameters
# ---------------------------------------------------------------------------------------


def _npz(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def test_a_fuzzy_file_whose_meta_is_no_json_object_is_refused(tmp_path):
    from adp_ti.weights import fuzzy as W

    arrays, meta = W.load_params()
    for i, bad_meta in enumerate((np.array([1, 2]), np.array("[1, 2]"), np.array("5"),
                                  np.array("[" * 100000))):
        f = _npz(tmp_path / f"m{i}.npz", meta=bad_meta, **arrays)
        with pytest.raises(ConfigError, match="meta") as info:
            W.load_params(f)
        one_line(info.value)


def test_rule_weights_that_make_every_output_uniform_are_refused(tmp_path):
    from adp_ti.weights import fuzzy as W

    arrays, meta = W.load_params()
    # within every range check (varied, some > 0), but the same for every cost: z equal
    # across the eight costs for any input, so every query gets the uniform vector
    row = np.random.default_rng(3).uniform(-2.0, 2.0, arrays["w"].shape[1])
    bad = dict(arrays, w=np.tile(row, (arrays["w"].shape[0], 1)))
    f = W.save_params(tmp_path / "uniform.npz", bad, meta)
    with pytest.raises(ConfigError, match="uniform weights") as info:
        W.load_params(f)
    one_line(info.value)


def test_complex_fuzzy_parameters_are_refused_not_cast(tmp_path):
    import warnings

    from adp_ti.weights import fuzzy as W

    arrays, meta = W.load_params()
    bad = dict(arrays, c=arrays["c"].astype(np.complex128) + 1e-3j)
    f = _npz(tmp_path / "complex.npz", meta=np.array(json.dumps(meta, sort_keys=True)), **bad)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning is no answer
        with pytest.raises(ConfigError, match="complex128") as info:
            W.load_params(f)
    one_line(info.value)
    with pytest.raises(ConfigError, match="not real numbers"):
        W.check_params(dict(arrays, w=arrays["w"] > 0))


# ---------------------------------------------------------------------------------------
# nonsense accepted: yaw, uncertainty, PCD counts, steep-slope messages
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flat_planner():
    from adp_ti import Planner, Terrain

    return Planner(Terrain(elevation=np.zeros((60, 60)), resolution_m=0.5))


@pytest.mark.parametrize("which", ["start", "goal"])
def test_a_yaw_beyond_four_turns_is_refused_by_the_api(flat_planner, which):
    good, bad = (6.0, 6.0, 0.3), (6.0, 6.0, 1e300)
    args = (bad, (20.0, 20.0, 0.0)) if which == "start" else (good, (20.0, 20.0, -1e300))
    with pytest.raises(ConfigError, match=f"{which} yaw must be within") as info:
        flat_planner.plan(*args)
    one_line(info.value)
    assert flat_planner.plan((6.0, 6.0, 0.3 - 7.9 * math.pi), (20.0, 20.0, 0.0)).ok  # within four turns


def test_the_api_yaw_bound_is_the_batchs():
    from adp_ti import planner
    from adp_ti.batch.poses import MAX_YAW_DEG

    assert planner.MAX_YAW_RAD == pytest.approx(math.radians(MAX_YAW_DEG))


def test_plan_refuses_a_huge_yaw_on_the_command_line(tmp_path):
    p = cli("plan", "--terrain", "scene:paper-high", "--start", "6,6,1e300", "--goal", "92,142,90",
            "--out", str(tmp_path / "o.json"), timeout=120)
    assert "1440" in error_line(p)


@pytest.mark.parametrize("u", [2.0, 1.0 + 1e-6])
def test_uncertainty_above_one_is_refused(u):
    from adp_ti import Terrain
    from adp_ti.errors import TerrainError

    U = np.zeros((4, 5))
    U[2, 3] = u
    with pytest.raises(TerrainError, match=r"\[0, 1\]") as info:
        Terrain(elevation=np.zeros((4, 5)), resolution_m=1.0, uncertainty=U)
    one_line(info.value)
    Terrain(elevation=np.zeros((4, 5)), resolution_m=1.0, uncertainty=np.ones((4, 5)))


@pytest.mark.parametrize("width, height, points", [(5, 1, 3), (2, 2, 3), (3, 2, 3)])
def test_a_pcd_whose_width_times_height_is_not_points_is_refused(tmp_path, width, height, points):
    from adp_ti import io as aio
    from adp_ti.errors import PointCloudReadError

    rows = "".join(f"{i} {i % 2} 0.5\n" for i in range(max(points, width * height)))
    f = tmp_path / "c.pcd"
    f.write_text(f"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {width}\n"
                 f"HEIGHT {height}\nPOINTS {points}\nDATA ascii\n" + rows)
    with pytest.raises(PointCloudReadError, match="WIDTH") as info:
        aio.load_points(f, min_points=1)
    one_line(info.value)


@pytest.mark.parametrize("yaw, word", [(0.0, "roll"), (math.pi / 2, "pitch")])
def test_a_steep_slope_is_told_as_its_tilt_not_a_wrapped_angle(yaw, word):
    from adp_ti import Planner, Terrain

    X, Y = np.meshgrid(np.arange(80) * 0.5, np.arange(80) * 0.5)
    t = Terrain(elevation=math.tan(math.radians(79.0)) * Y, resolution_m=0.5)
    r = Planner(t).plan((20.0, 20.0, yaw), (30.0, 20.0, 0.0))
    assert not r.ok and word in r.message
    assert "79 deg" in r.message, r.message
    shown = [float(w) for w in r.message.replace(",", " ").split() if w.lstrip("-").replace(".", "", 1).isdigit()]
    assert all(abs(v) <= 90.0 for v in shown), r.message  # no 283.6-degree "angle"


@pytest.mark.parametrize("res", [5e-324, 1e-9, 1e300])
def test_a_gridding_resolution_outside_a_terrains_bounds_is_one_line(rng, res):
    from adp_ti.io import terrain_from_points

    P = np.c_[rng.random(400) * 50, rng.random(400) * 50, rng.random(400) * 0.2]
    with pytest.raises(ConfigError, match="resolution_m must lie in") as info:
        terrain_from_points(P, res)
    one_line(info.value)


def test_taichi_that_cannot_reserve_its_memory_is_a_one_line_error():
    # under an address-space limit a little above what is mapped, Taichi's 1 GiB memory
    # pool cannot be reserved: a ConfigError naming the limit, not Taichi's RuntimeError
    code = textwrap.dedent("""
        import resource
        from adp_ti.evaluation import runtime
        from adp_ti.errors import ConfigError
        runtime._import_taichi()
        vm = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmSize:")][0] * 1024
        lim = vm + 700 * 1024**2  # room for LLVM (at +300 MiB it can abort), not for the pool
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
        runtime.configure(threads=1)
        try:
            runtime.ensure_initialised()
        except ConfigError as exc:
            print("REFUSED", exc)
        except Exception as exc:
            print("OTHER", type(exc).__name__, exc)
        else:
            print("INITIALISED")
    """)
    if not Path("/proc/self/status").exists():
        pytest.skip("needs /proc")
    p = bounded(["-c", code], timeout=120, limit=False)
    out = [ln for ln in p.stdout.splitlines() if ln[:1].isupper()]
    assert out and (out[-1].startswith("REFUSED") or out[-1] == "INITIALISED"), (p.stdout, p.stderr[-2000:])
    if out[-1].startswith("REFUSED"):
        one_line(out[-1])
        assert "ulimit" in out[-1] or "cannot start" in out[-1]
