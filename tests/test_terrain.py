from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import Hazard, Terrain
from adp_ti.errors import TerrainError
from adp_ti.scenes import paper_scene, small_scene
from adp_ti.terrain import FAR_M, UNKNOWN, bilinear


def test_bilinear_is_exact_on_a_plane_and_clamped_outside():
    res, ox, oy = 0.5, 10.0, -4.0
    H, W = 12, 9
    xs = ox + (np.arange(W) + 0.5) * res
    ys = oy + (np.arange(H) + 0.5) * res
    X, Y = np.meshgrid(xs, ys)
    z = 0.3 * X - 0.7 * Y + 2
    t = Terrain(elevation=z, resolution_m=res, origin_m=(ox, oy))
    rng = np.random.default_rng(0)
    px = rng.uniform(xs[0], xs[-1], 100)
    py = rng.uniform(ys[0], ys[-1], 100)
    np.testing.assert_allclose(t.height_at(px, py), 0.3 * px - 0.7 * py + 2, atol=1e-4)
    # beyond the outermost centres the value is held
    assert t.height_at(ox - 5, ys[3]) == pytest.approx(z[3, 0], abs=1e-5)


def test_cell_convention_rows_along_y():
    z = np.zeros((4, 6))
    z[3, 0] = 1.0  # top row (largest y), first column (smallest x)
    t = Terrain(elevation=z, resolution_m=1.0, origin_m=(0, 0))
    assert t.height_at(0.5, 3.5) == pytest.approx(1.0)
    assert t.extent_m == (0.0, 6.0, 0.0, 4.0)
    i, j = t.world_to_cell(0.5, 3.5)
    assert (i, j) == (3, 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(elevation=np.zeros(5), resolution_m=1), "2-D"),
        (dict(elevation=np.zeros((4, 4)), resolution_m=0), "resolution_m"),
        (dict(elevation=np.zeros((4, 4)), resolution_m=-1), "resolution_m"),
        (dict(elevation=np.zeros((4, 4)), resolution_m=float("nan")), "resolution_m"),
        (dict(elevation=np.full((4, 4), np.nan), resolution_m=1), "NaN"),
        (dict(elevation=np.zeros((4, 4)), resolution_m=1, obstacles=np.zeros((3, 4))), "obstacles"),
        (dict(elevation=np.zeros((4, 4)), resolution_m=1, uncertainty=-np.ones((4, 4))), "uncertainty"),
        (dict(elevation=np.zeros((4, 4)), resolution_m=1, origin_m=(np.inf, 0)), "origin_m"),
    ],
)
def test_validation_names_the_field(kwargs, match):
    with pytest.raises(TerrainError, match=match):
        Terrain(**kwargs)


def test_unknown_cells_may_hold_nan_and_are_filled_for_lookups():
    z = np.ones((5, 5))
    z[2, 2] = np.nan
    valid = np.ones((5, 5), np.uint8)
    valid[2, 2] = UNKNOWN
    t = Terrain(elevation=z, resolution_m=1.0, valid=valid)
    assert t.unknown[2, 2] and t.blocked[2, 2] == 2
    assert t.height_at(2.5, 2.5) == pytest.approx(1.0)
    assert t.obstacle_distance_m[2, 2] == 0


def test_distance_fields():
    obst = np.zeros((20, 30), bool)
    obst[10, 15] = True
    t = Terrain(elevation=np.zeros((20, 30)), resolution_m=0.5, obstacles=obst,
                hazards=[Hazard(2.0, 3.0, 1.0, 4.0)])
    xs, ys = t.cell_centres()
    X, Y = np.meshgrid(xs, ys)
    np.testing.assert_allclose(t.obstacle_distance_m, np.hypot(X - xs[15], Y - ys[10]), atol=1e-5)
    np.testing.assert_allclose(t.hazard_distance_m, np.hypot(X - 2, Y - 3), atol=1e-4)
    free = Terrain(elevation=np.zeros((4, 4)), resolution_m=1)
    assert np.all(free.obstacle_distance_m == FAR_M)


def test_hazard_sector_limits_the_field():
    h = Hazard(5, 5, 1, 4, sector_heading_rad=0.0, sector_half_width_rad=math.pi / 4)
    t = Terrain(elevation=np.zeros((20, 20)), resolution_m=0.5, hazards=[h])
    i, j = t.world_to_cell(7.0, 5.0)  # east: inside the sector
    assert t.hazard_distance_m[i, j] < 3
    i, j = t.world_to_cell(3.0, 5.0)  # west: outside
    assert t.hazard_distance_m[i, j] == FAR_M
    with pytest.raises(TerrainError, match="general_radius_m"):
        Hazard(0, 0, 3, 2)


def test_save_load_roundtrip_without_pickle(tmp_path):
    t = small_scene("low", seed=3)
    p = t.save(tmp_path / "t.npz")
    with np.load(p, allow_pickle=False) as z:
        assert "meta" in z.files
    u = Terrain.load(p)
    np.testing.assert_array_equal(u.elevation, t.elevation)
    np.testing.assert_array_equal(u.obstacles, t.obstacles)
    np.testing.assert_array_equal(u.uncertainty, t.uncertainty)
    assert u.hazards == t.hazards and u.resolution_m == t.resolution_m and u.origin_m == t.origin_m
    assert u.name == t.name


def test_load_errors(tmp_path):
    from adp_ti.errors import PointCloudReadError

    with pytest.raises(PointCloudReadError, match="not found"):
        Terrain.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PointCloudReadError, match="cannot read"):
        Terrain.load(bad)


def test_paper_scene_is_deterministic_and_has_its_features():
    a, b = paper_scene("low", 0), paper_scene("low", 0)
    np.testing.assert_array_equal(a.elevation, b.elevation)
    assert a.shape == (300, 200) and a.resolution_m == 0.5
    assert a.extent_m == (0.0, 100.0, 0.0, 150.0)
    hi = paper_scene("high", 0)
    lo_blocks, hi_blocks = _count_blobs(a.obstacles), _count_blobs(hi.obstacles)
    assert hi_blocks > 2 * lo_blocks  # many small vs few large
    assert a.obstacles.mean() > hi.obstacles.mean() / 3
    assert len(a.hazards) >= 3 and all(h.general_radius_m > h.lethal_radius_m for h in a.hazards)
    assert a.uncertainty.max() > 0.3
    assert not np.array_equal(paper_scene("low", 1).elevation, a.elevation)
    # features that the vehicle model must see: steep slopes and sharp bumps
    gy, gx = np.gradient(a.elevation.astype(float), 0.5)
    assert np.degrees(np.arctan(np.hypot(gx, gy))).max() > 30


def _count_blobs(mask):
    from scipy import ndimage

    return ndimage.label(mask)[1]
