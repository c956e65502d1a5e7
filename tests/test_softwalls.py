"""The soft-wall kernel (kernels/softwalls.py) against the original definition (every
heading of every cell through ``evaluate_path``) and the NumPy float64 twin, on the
paper scenes and on seeded random terrains; tiles against the whole map; the float32
bounds test never accepting what float64 rejects (issue 11, item 9).

Agreement: at least 99.9 % of cells, and every disagreement a **threshold case**: the
float64 reference puts the deciding check of some heading within a named tolerance of
its limit (TOL_M for lengths, TOL_RAD for angles, TOL_FORCE for spring forces as a share
of the vehicle weight), so float32 rounding may legitimately flip it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import Hazard, Terrain, Vehicle
from adp_ti.errors import ConfigError
from adp_ti.evaluation.taichi_evaluator import Evaluator
from adp_ti.kernels.layout import R_BOUNDS, R_OK
from adp_ti.reference import physics as ph
from adp_ti.reference.evaluator import NumpyEvaluator
from adp_ti.scenes import paper_scene, small_scene
from adp_ti.evaluation.softwalls import cell_poses, heading_table, soft_walls_by_path
from adp_ti.model.terrain import UNKNOWN, MEASURED

#: A check within this many metres of its limit is a threshold case (bounds, collision
#: rectangle, distance field, clearance, hazard radius).
TOL_M = 1e-4
#: ... this many radians (pitch, roll, hazard sector edge).
TOL_RAD = 1e-4
#: ... this share of the vehicle weight (lift-off: a spring force near zero).
TOL_FORCE = 1e-4
#: Least share of cells on which two soft-wall computations must agree.
MIN_AGREEMENT = 0.999

N_HEAD = 24


# ---- helpers -------------------------------------------------------------------------------
def all_cells(t):
    return np.meshgrid(np.arange(t.height), np.arange(t.width), indexing="ij")


def normalised_margins(ev, poses):
    """(M,) float64: per pose the smallest signed check margin divided by its tolerance
    (>= 0: every check passes in float64; in (-1, 1): within tolerance of a limit), and
    the float64 verdict (M,) bool.  Computed independently of the reason codes."""
    t, veh, cp = ev.terrain, ev.vehicle, ev.cost_params
    x, y, yaw = poses[:, 0], poses[:, 1], poses[:, 2]
    chk = ph.check_poses(t, veh, cp, ev.underbody, x, y, yaw)
    x0, x1, y0, y1 = t.extent_m
    m = []
    for u, v in veh.footprint_corners():
        px, py = ph.body_to_world(x, y, yaw, u, v)
        m.append(np.minimum.reduce([px - x0, x1 - px, py - y0, y1 - py]) / TOL_M)
    # collision rectangle: depth of the deepest blocked centre inside it
    ii, jj = np.nonzero(t.blocked)
    xs, ys = t.cell_centres()
    cx, cy = ph.vehicle_centre(x, y, yaw, veh)
    r, hw = veh.collision_half_length_m, veh.collision_half_width_m
    rect = np.full(x.shape, np.inf)
    if ii.size:
        for k in range(x.size):
            c, s = math.cos(yaw[k]), math.sin(yaw[k])
            ox, oy = xs[jj] - cx[k], ys[ii] - cy[k]
            pen = np.minimum(r - np.abs(c * ox + s * oy), hw - np.abs(-s * ox + c * oy))
            rect[k] = -pen.max()
    m.append(rect / TOL_M)
    m.append((chk.obstacle_dist_m - cp.obstacle_collision_m) / TOL_M)
    m.append(chk.forces_n.min(axis=-1) / veh.weight_n / TOL_FORCE)
    m.append((veh.max_pitch_rad - np.abs(chk.pitch_rad)) / TOL_RAD)
    m.append((veh.max_roll_rad - np.abs(chk.roll_rad)) / TOL_RAD)
    m.append((chk.clearance_m - cp.clearance_margin_m) / TOL_M)
    for h in t.hazards:
        d = np.hypot(cx - h.x_m, cy - h.y_m)
        inside = (h.lethal_radius_m - d) / TOL_M
        if h.sector_half_width_rad < math.pi:
            diff = np.abs(ph.wrap_angle(np.arctan2(cy - h.y_m, cx - h.x_m) - h.sector_heading_rad))
            inside = np.minimum(inside, (h.sector_half_width_rad - diff) / TOL_RAD)
        m.append(-inside)
    margin = np.minimum.reduce(m)
    valid = chk.reason == R_OK
    # the margins must tell the verdict the reference gives (else this helper is wrong)
    clear_cut = np.abs(margin) > 1e-6
    assert np.array_equal(valid[clear_cut], margin[clear_cut] >= 0)
    return margin, valid


def threshold_case(ev, row, col, kernel_wall, n=N_HEAD):
    """True when the float64 reference shows that cell (row, col) may flip: if the
    kernel calls it a wall, every heading float64 finds valid is within tolerance of a
    limit; if the kernel finds a valid heading, some heading float64 rejects fails its
    checks by less than the tolerance."""
    margin, valid = normalised_margins(ev, cell_poses(ev.terrain, ev.vehicle.wheelbase_m,
                                                      [row], [col], n))
    if kernel_wall:
        return bool(valid.any() and np.all(margin[valid] < 1.0))
    return bool(np.any(~valid & (margin > -1.0)))


def assert_agree(a, b, ref_ev, kernel_is_a=True, what=""):
    """a, b: (H, W) or (N,) bool soft walls on the same cells (given as ``cells``)."""
    a, b = np.asarray(a), np.asarray(b)
    bad = np.argwhere(a != b)
    share = 1.0 - bad.shape[0] / a.size
    assert share >= MIN_AGREEMENT, f"{what}: {bad.shape[0]} of {a.size} cells disagree"
    for idx in bad:
        i, j = idx
        kw = a[i, j] if kernel_is_a else b[i, j]
        assert threshold_case(ref_ev, i, j, kw), f"{what}: cell ({i}, {j}) disagrees clearly"
    return bad.shape[0]


def random_terrain(seed, H=56, W=64, res=0.5, origin=(0.0, 0.0)):
    """Smooth hills (pitch, roll), rocks and ridges (clearance, lift-off), rectangular
    obstacles, an unknown patch, hazards (one in a sector) and the map edge."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid((np.arange(W) + 0.5) * res, (np.arange(H) + 0.5) * res)
    z = np.zeros((H, W))
    for _ in range(4):
        x0, y0, s = rng.uniform(0, W * res), rng.uniform(0, H * res), rng.uniform(3, 8)
        z += rng.uniform(-3, 3) * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * s * s))
    for _ in range(25):  # rocks
        x0, y0, s = rng.uniform(0, W * res), rng.uniform(0, H * res), rng.uniform(0.2, 0.5)
        z += rng.uniform(0.2, 0.7) * np.exp(-((X - x0) ** 2 + (Y - y0) ** 2) / (2 * s * s))
    for _ in range(3):  # ridges
        x0, y0, th = rng.uniform(0, W * res), rng.uniform(0, H * res), rng.uniform(0, math.pi)
        u = math.cos(th) * (X - x0) + math.sin(th) * (Y - y0)
        v = -math.sin(th) * (X - x0) + math.cos(th) * (Y - y0)
        z += rng.uniform(0.3, 0.6) * np.exp(-v ** 2 / 0.18) * (np.abs(u) < rng.uniform(2, 6))
    obst = np.zeros((H, W), dtype=bool)
    for _ in range(rng.integers(2, 6)):
        i, j = rng.integers(0, H), rng.integers(0, W)
        obst[i:i + rng.integers(1, 8), j:j + rng.integers(1, 8)] = True
    valid = np.full((H, W), MEASURED, dtype=np.uint8)
    i, j = rng.integers(0, H - 6), rng.integers(0, W - 6)
    valid[i:i + rng.integers(2, 6), j:j + rng.integers(2, 6)] = UNKNOWN
    elev = np.where(valid == UNKNOWN, np.nan, z).astype(np.float32)
    ox, oy = origin
    hz = [Hazard(ox + rng.uniform(0, W * res), oy + rng.uniform(0, H * res), rng.uniform(1, 3), 8.0),
          Hazard(ox + rng.uniform(0, W * res), oy + rng.uniform(0, H * res), rng.uniform(2, 4), 9.0,
                 rng.uniform(-math.pi, math.pi), rng.uniform(0.3, 1.2))]
    return Terrain(elevation=elev, resolution_m=res, origin_m=origin, obstacles=obst, valid=valid,
                   uncertainty=rng.uniform(0, 1, (H, W)), hazards=hz)


@pytest.fixture(scope="module", params=["low", "high"])
def paper(request):
    t = paper_scene(request.param)
    return t, Evaluator(t)


# ---- the kernel against the original definition ---------------------------------------------
def test_kernel_equals_path_definition_on_the_paper_scenes(paper):
    t, ev = paper
    rows, cols = all_cells(t)
    old = soft_walls_by_path(ev, rows, cols, N_HEAD)
    new = ev.soft_walls_tile(0, t.height, 0, t.width, N_HEAD)
    assert new.shape == t.shape and new.dtype == bool
    assert 0.02 < new.mean() < 0.6  # the scene has walls and open ground
    n_bad = assert_agree(new, old, NumpyEvaluator(t), what="paper scene")
    assert n_bad <= 0.001 * t.height * t.width


@pytest.mark.parametrize("seed", range(5))
def test_kernel_equals_path_definition_and_float64_twin_on_random_terrains(seed):
    origin = (0.0, 0.0) if seed % 2 == 0 else (512_345.5, 5_123_456.25)  # UTM-sized
    t = random_terrain(seed, origin=origin)
    ev, ref = Evaluator(t), NumpyEvaluator(t)
    rows, cols = all_cells(t)
    new = ev.soft_walls_tile(0, t.height, 0, t.width, N_HEAD)
    old = soft_walls_by_path(ev, rows, cols, N_HEAD)
    f64 = ref.soft_walls(rows, cols, N_HEAD)
    assert 0.02 < f64.mean() < 0.9
    assert_agree(new, old, ref, what=f"seed {seed}: kernel vs evaluate_path")
    assert_agree(new, f64, ref, what=f"seed {seed}: kernel vs float64 twin")


def test_every_check_makes_walls_on_random_terrains():
    """The random terrains exercise every reason a heading can fail (else the agreement
    above would test less than it claims)."""
    seen = set()
    for seed in range(5):
        t = random_terrain(seed)
        ev = Evaluator(t)
        rows, cols = all_cells(t)
        pe = ev.evaluate_path(cell_poses(t, ev.vehicle.wheelbase_m, rows.ravel(), cols.ravel(), 8))
        seen |= set(np.unique(pe.reason).tolist())
    assert seen == set(range(9)), sorted(seen)


def test_float64_twin_equals_the_float64_path_definition():
    t = random_terrain(7, H=24, W=28)
    ref = NumpyEvaluator(t)
    rows, cols = all_cells(t)
    for n in (1, 5, N_HEAD):
        np.testing.assert_array_equal(ref.soft_walls(rows, cols, n),
                                      soft_walls_by_path(ref, rows, cols, n))


def test_a_wall_is_a_cell_with_no_valid_heading():
    """Hand-built: a flat map with one obstacle block; the cells at its centre and those
    whose every heading leaves the map are walls, open ground far from both is not."""
    obst = np.zeros((40, 40), dtype=bool)
    obst[18:22, 18:22] = True
    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=0.5, obstacles=obst)
    ev = Evaluator(t)
    w = ev.soft_walls_tile(0, 40, 0, 40)
    assert w[20, 20] and w[0, 0] and w[0, 20] and w[39, 39]
    assert not w[10, 10] and not w[30, 5]
    # a cell is open exactly when some heading's pose is valid
    rows, cols = all_cells(t)
    pe = ev.evaluate_path(cell_poses(t, ev.vehicle.wheelbase_m, rows.ravel(), cols.ravel(), N_HEAD))
    np.testing.assert_array_equal(w.ravel(), ~pe.valid.reshape(-1, N_HEAD).any(axis=1))


def test_fewer_headings_never_open_a_wall():
    """Headings of n = 8 are a subset of those of n = 24: every 24-heading wall is an
    8-heading wall."""
    t = small_scene("high", seed=3)
    ev = Evaluator(t)
    w24 = ev.soft_walls_tile(0, t.height, 0, t.width, 24)
    w8 = ev.soft_walls_tile(0, t.height, 0, t.width, 8)
    assert np.all(w8[w24]) and w8.sum() >= w24.sum()
    np.testing.assert_allclose(heading_table(8, 2.0)[:, 2], heading_table(24, 2.0)[::3, 2])


# ---- tiles, cell lists, the whole map --------------------------------------------------------
def test_tiles_and_cell_lists_give_the_whole_map_answer(rng):
    t = random_terrain(3)
    ev, ref = Evaluator(t), NumpyEvaluator(t)
    H, W = t.shape
    whole = ev.soft_walls_tile(0, H, 0, W)
    for size in ((1, 1), (7, 13), (16, 16), (H, 5)):
        stitched = np.empty((H, W), dtype=bool)
        for i in range(0, H, size[0]):
            for j in range(0, W, size[1]):
                i1, j1 = min(i + size[0], H), min(j + size[1], W)
                tile = ev.soft_walls_tile(i, i1, j, j1)
                assert tile.shape == (i1 - i, j1 - j)
                stitched[i:i1, j:j1] = tile
        np.testing.assert_array_equal(stitched, whole)
    np.testing.assert_array_equal(ev.soft_walls_map(tile=20, progress=False), whole)
    r, c = rng.integers(0, H, (5, 7)), rng.integers(0, W, (5, 7))
    got = ev.soft_walls(r, c)
    assert got.shape == (5, 7)
    np.testing.assert_array_equal(got, whole[r, c])
    assert ev.soft_walls(np.zeros(0, int), np.zeros(0, int)).shape == (0,)
    # the NumPy twin's tiles and map agree with its own cell list
    sub = ref.soft_walls_tile(10, 22, 30, 41)
    np.testing.assert_array_equal(sub, ref.soft_walls(*np.meshgrid(np.arange(10, 22), np.arange(30, 41),
                                                                   indexing="ij")))


def test_bad_arguments_are_typed_errors():
    t = small_scene("low")
    ev, ref = Evaluator(t), NumpyEvaluator(t)
    H, W = t.shape
    for e in (ev, ref):
        with pytest.raises(ConfigError, match="n_headings"):
            e.soft_walls([0], [0], 0)
        with pytest.raises(ConfigError, match="n_headings"):
            e.soft_walls([0], [0], 2.5)
        with pytest.raises(ConfigError, match="n_headings"):
            e.soft_walls([0], [0], True)
        with pytest.raises(ConfigError, match="off the map"):
            e.soft_walls([H], [0])
        with pytest.raises(ConfigError, match="off the map"):
            e.soft_walls([0], [-1])
        with pytest.raises(ConfigError, match="integer cell indices"):
            e.soft_walls([0.5], [1])
        with pytest.raises(ConfigError, match="same shape"):
            e.soft_walls([0, 1], [0, 1, 2])
        with pytest.raises(ConfigError, match="empty or leaves the map"):
            e.soft_walls_tile(0, H + 1, 0, W)
        with pytest.raises(ConfigError, match="empty or leaves the map"):
            e.soft_walls_tile(5, 5, 0, W)
        with pytest.raises(ConfigError, match="integer"):
            e.soft_walls_tile(0.0, 2, 0, 2)
        with pytest.raises(ConfigError, match="tile must be"):
            e.soft_walls_map(tile=0)


# ---- the float32 bounds test (issue 11, item 9) ---------------------------------------------
@pytest.mark.parametrize("origin", [(0.0, 0.0), (512_345.5, 5_123_456.25)])
def test_float32_never_accepts_a_pose_that_float64_puts_off_the_map(origin, rng):
    """Poses whose body corners lie within a millimetre of an edge, on a small map and
    on a 2 km x 1 km one, at map-local and UTM origins: wherever the kernel's bounds
    test passes, the float64 reference's passes too; the kernel rejects float64-valid
    poses only within its margin (BOUNDS_REL_TOL x map size) of an edge."""
    veh = Vehicle()
    for H, W, res in ((40, 40, 1.0), (1000, 2000, 1.0)):
        t = Terrain(elevation=np.zeros((H, W), dtype=np.float32), resolution_m=res, origin_m=origin)
        ev = Evaluator(t)
        x0, x1, y0, y1 = t.extent_m
        n = 4000
        yaw = rng.choice([0.0, math.pi / 2, -math.pi / 2, math.pi, 0.3, -2.0], n) + rng.uniform(-1e-7, 1e-7, n)
        corners = veh.footprint_corners()
        side = rng.integers(0, 4, n)
        off = rng.choice([0.0, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2], n) * rng.choice([-1, 1], n)
        # put the body's outermost corner towards the chosen edge on that edge (+ off
        # outwards), then derive the rear axle
        c, s = np.cos(yaw), np.sin(yaw)
        ox = c[:, None] * corners[None, :, 0] - s[:, None] * corners[None, :, 1]  # (n, 4)
        oy = s[:, None] * corners[None, :, 0] + c[:, None] * corners[None, :, 1]
        sel = np.where(side == 0, ox.argmin(1), np.where(side == 1, ox.argmax(1),
                       np.where(side == 2, oy.argmin(1), oy.argmax(1))))
        cu, cv = corners[sel, 0], corners[sel, 1]
        px = np.where(side == 0, x0 - off, np.where(side == 1, x1 + off, rng.uniform(x0 + 5, x1 - 5, n)))
        py = np.where(side == 2, y0 - off, np.where(side == 3, y1 + off, rng.uniform(y0 + 5, y1 - 5, n)))
        poses = np.stack([px - (c * cu - s * cv), py - (s * cu + c * cv), yaw], 1)
        f32_in = ev.evaluate_path(poses).reason != R_BOUNDS
        f64_in = ph.footprint_in_bounds(t, poses[:, 0], poses[:, 1], poses[:, 2], veh)
        assert not np.any(f32_in & ~f64_in), poses[f32_in & ~f64_in][:3]
        # and it is not wildly conservative: poses twice its margin inside are accepted
        margin = np.min([np.minimum.reduce([bx - x0, x1 - bx, by - y0, y1 - by])
                         for bx, by in (ph.body_to_world(poses[:, 0], poses[:, 1], poses[:, 2], u, v)
                                        for u, v in corners)], axis=0)
        tol = 1e-6 * (x1 - x0 + y1 - y0 + 10.0)
        assert np.all(f32_in[margin > 2 * tol])
        assert f32_in.any() and (~f32_in).any()


def test_goal_bumper_just_past_the_edge_is_rejected_like_float64():
    """Issue 11, item 9: a goal whose front bumper lies 1e-6 m past the map edge."""
    from adp_ti.planner import Planner, Status

    veh = Vehicle()
    front = veh.wheelbase_m + veh.front_overhang_m
    for origin in ((0.0, 0.0), (500_000.0, 5_000_000.0)):
        t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0, origin_m=origin)
        goal = np.array([[origin[0] + 40.0 - front + 1e-6, origin[1] + 20.0, 0.0]])
        assert NumpyEvaluator(t).evaluate_path(goal).reason[0] == R_BOUNDS
        assert Evaluator(t).evaluate_path(goal).reason[0] == R_BOUNDS
        inside = goal - [[1e-3, 0.0, 0.0]]
        assert Evaluator(t).evaluate_path(inside).reason[0] == R_OK
    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0)
    r = Planner(t).plan((10.0, 20.0, 0.0), (40.0 - front + 1e-6, 20.0, 0.0))
    assert r.status == Status.GOAL_OCCUPIED and "leaves the map" in r.message


@pytest.mark.parametrize("delta, kernel_wall, expected", [
    (+1e-6, True, True),     # float64 valid by 1e-6 m: a kernel calling it a wall is a threshold flip
    (+1e-2, True, False),    # valid by 1 cm: a kernel wall there would be a real disagreement
    (-1e-6, False, True),    # off the map by 1e-6 m: a kernel opening it is a threshold flip
    (-1e-2, False, False),   # off by 1 cm: not a threshold case
])
def test_threshold_case_tells_flips_from_disagreements(delta, kernel_wall, expected):
    """The classifier behind every agreement test: one heading (yaw -pi, facing the left
    edge), the cell whose centre puts the front bumper ``delta`` inside the edge."""
    veh = Vehicle()
    reach = 0.5 * veh.wheelbase_m + veh.front_overhang_m
    t = Terrain(elevation=np.zeros((12, 12)), resolution_m=(reach + delta) / 1.5)
    ref = NumpyEvaluator(t)
    margin, valid = normalised_margins(ref, cell_poses(t, veh.wheelbase_m, [6], [1], 1))
    assert valid[0] == (delta > 0) and abs(margin[0] - delta / TOL_M) < 1e-3 * abs(delta / TOL_M)
    assert threshold_case(ref, 6, 1, kernel_wall, n=1) == expected


# ---- the benchmark command and the GPU -------------------------------------------------------
def test_bench_softwalls_prints_its_table():
    """End to end with tiny settings (no timing is asserted)."""
    from typer.testing import CliRunner

    from adp_ti.cli import app

    r = CliRunner().invoke(app, ["bench", "softwalls", "-t", "1", "-m", "paper", "--old-cells", "400",
                                 "--tile", "128"])
    assert r.exit_code == 0, r.output
    assert "cells/s" in r.output and "paper (300x200)" in r.output
    row = [l for l in r.output.splitlines() if "paper (300x200)" in l][0]
    assert row.split()[-1] == "0"  # the old loop and the kernel agree on its cells
    bad = CliRunner().invoke(app, ["bench", "softwalls", "-m", "moon"])
    assert bad.exit_code == 2 and "--map" in bad.output


def test_mirrored_bench_map_has_the_paper_features():
    from adp_ti.bench.softwalls import mirrored_scene

    t = mirrored_scene(640_000)
    base = paper_scene("high")
    assert t.shape == (800, 800)
    np.testing.assert_array_equal(t.elevation[:300, :200], base.elevation)
    np.testing.assert_array_equal(t.elevation[300:600, :200], base.elevation[::-1])  # mirrored
    assert abs(t.obstacles.mean() - base.obstacles.mean()) < 0.3 * base.obstacles.mean()
    # every hazard sits on a copy of a paper hazard
    assert len(t.hazards) > 8 * len(base.hazards)
    for h in t.hazards:
        x, y = h.x_m % 200.0, h.y_m % 300.0
        assert any(min(abs(x - b.x_m), abs(x - (200.0 - b.x_m))) < 1e-9
                   and min(abs(y - b.y_m), abs(y - (300.0 - b.y_m))) < 1e-9 for b in base.hazards)


GPU_SOFT_WALLS = r"""
import json, sys
import numpy as np
from adp_ti.evaluation import runtime
from adp_ti.scenes import paper_scene
from adp_ti.evaluation.taichi_evaluator import Evaluator
ti = runtime.ensure_initialised()
arch = runtime.info()["arch"]
if arch in ("x64", "arm64"):
    print("RESULT" + json.dumps({"arch": arch}))
    sys.exit(0)
t = paper_scene("high")
ev = Evaluator(t)
w = ev.soft_walls_tile(0, t.height, 0, t.width)
c = ev.soft_walls(np.array([5, 100, 250]), np.array([7, 50, 190]))
print("RESULT" + json.dumps({"arch": arch, "walls": np.packbits(w).tolist(), "cells": c.tolist()}))
"""


@pytest.mark.gpu
def test_gpu_soft_walls_match_cpu():
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, ADP_TI_ARCH="gpu")
    p = subprocess.run([sys.executable, "-c", GPU_SOFT_WALLS], capture_output=True, text=True,
                       env=env, timeout=600)
    line = [l for l in p.stdout.splitlines() if l.startswith("RESULT")]
    if p.returncode != 0 or not line:
        pytest.skip(f"no usable GPU backend: {p.stderr.strip().splitlines()[-1:]}")
    res = json.loads(line[0][6:])
    if res["arch"] in ("x64", "arm64"):
        pytest.skip("Taichi found no GPU (it fell back to the CPU)")
    t = paper_scene("high")
    ev = Evaluator(t)
    cpu = ev.soft_walls_tile(0, t.height, 0, t.width)
    gpu = np.unpackbits(np.array(res["walls"], dtype=np.uint8))[:cpu.size].reshape(cpu.shape).astype(bool)
    assert_agree(gpu, cpu, NumpyEvaluator(t), what="GPU vs CPU")
    assert res["cells"] == gpu[[5, 100, 250], [7, 50, 190]].tolist()  # GPU cell list = GPU tile


def test_lazy_tiles_compute_only_what_is_touched_and_match_the_map(monkeypatch):
    """The heuristic's soft walls (HeuristicBuilder: tiles on first touch, batched into
    few launches, sampled at a stride for large windows) equal the whole-map kernel."""
    from adp_ti import CostParams, Vehicle
    from adp_ti.heuristics import HeuristicBuilder
    from adp_ti.search import SearchOptions

    monkeypatch.setattr(HeuristicBuilder, "TILE", 16)
    t = random_terrain(4)
    ev = Evaluator(t)
    H, W = t.shape
    whole = ev.soft_walls_tile(0, H, 0, W)
    hb = HeuristicBuilder(ev, Vehicle(), CostParams(), SearchOptions())
    assert hb.soft_cells_evaluated == 0
    np.testing.assert_array_equal(hb.soft_walls((3, 4, 40, 41)), whole[3:4, 40:41])
    assert hb.soft_cells_evaluated == 256  # one 16 x 16 tile
    np.testing.assert_array_equal(hb.soft_walls((10, 20, 30, 50)), whole[10:20, 30:50])
    assert hb.soft_cells_evaluated == 6 * 256  # tile rows 0-1 x tile cols 1-3, one known
    hb.soft_walls((3, 4, 40, 42))
    assert hb.soft_cells_evaluated == 6 * 256
    # a stride evaluates only the sampled cells of new tiles; full resolution replaces it
    sampled = hb.soft_walls((32, 48, 0, 16), stride=4)
    assert hb.soft_cells_evaluated == 6 * 256 + 16
    np.testing.assert_array_equal(sampled[2::4, 2::4], whole[34:48:4, 2:16:4])
    assert not sampled[np.arange(16) % 4 != 2].any()
    np.testing.assert_array_equal(hb.soft_walls(), whole)
    assert hb.soft_cells_evaluated == 6 * 256 + 16 + (H * W - 6 * 256)
    off = HeuristicBuilder(ev, Vehicle(), CostParams(), SearchOptions(), terrain_walls=False)
    assert off.soft_walls() is None


@pytest.mark.slow
@pytest.mark.parametrize("density", ["low", "high"])
def test_kernel_equals_float64_twin_on_the_whole_paper_scene(density):
    """The float64 twin on all 60,000 cells of a paper scene (a minute or more)."""
    t = paper_scene(density)
    ev, ref = Evaluator(t), NumpyEvaluator(t)
    rows, cols = all_cells(t)
    assert_agree(ev.soft_walls_tile(0, t.height, 0, t.width), ref.soft_walls(rows, cols), ref,
                 what=f"paper {density}: kernel vs float64 twin")
