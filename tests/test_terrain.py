from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import Hazard, Terrain
from adp_ti.errors import TerrainError
from adp_ti.scenes import paper_scene, small_scene
from adp_ti.model.terrain import FAR_M, UNKNOWN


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
    with pytest.raises(PointCloudReadError, match="not a valid terrain file") as info:
        Terrain.load(bad)
    assert "pickle" not in str(info.value)  # never numpy's advice to load pickles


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


# ---- bad input: one typed error naming the cause, never a library's exception --------


def _saved(tmp_path, **arrays):
    """A zip that np.load opens, holding ``arrays`` (meta given as a JSON text)."""
    p = tmp_path / "t.npz"
    np.savez(p, **arrays)
    return p


@pytest.mark.parametrize("meta", [
    "{not json",                                    # JSONDecodeError
    '["a list"]',                                   # not an object
    '{"origin_m": [0, 0]}',                         # KeyError resolution_m
    '{"resolution_m": "x", "origin_m": [0, 0]}',    # not a number
    '{"resolution_m": 1.0, "origin_m": 5}',         # TypeError origin
    '{"resolution_m": 1.0, "origin_m": [0, 0], "metadata": 3}',
])
def test_load_rejects_a_valid_zip_with_a_bad_meta_record(tmp_path, meta):
    from adp_ti.errors import PointCloudReadError

    p = _saved(tmp_path, elevation=np.zeros((4, 4)), meta=np.array(meta))
    with pytest.raises(PointCloudReadError, match="not a valid terrain file"):
        Terrain.load(p)


def test_load_rejects_bad_layers_and_hazard_rows(tmp_path):
    from adp_ti.errors import PointCloudReadError

    meta = np.array('{"resolution_m": 1.0, "origin_m": [0, 0]}')
    p = _saved(tmp_path, elevation=np.zeros((4, 4)), meta=meta, valid=np.full((4, 4), 7))
    with pytest.raises(PointCloudReadError, match="valid"):
        Terrain.load(p)
    p = _saved(tmp_path, elevation=np.zeros((4, 4)), meta=meta, hazards=np.ones(5))
    with pytest.raises(PointCloudReadError, match="not a valid terrain file"):
        Terrain.load(p)


def test_save_onto_a_directory_is_a_typed_error_and_leaves_nothing(tmp_path):
    from adp_ti.errors import TerrainError

    t = Terrain(elevation=np.zeros((4, 4)), resolution_m=1.0)
    d = tmp_path / "out.npz"
    d.mkdir()
    with pytest.raises(TerrainError, match="directory"):
        t.save(d)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(TerrainError, match="cannot save"):
        t.save(blocker / "sub" / "t.npz")  # parent is a file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "out.npz"]
    assert not list(tmp_path.rglob("*.part"))


def test_terrain_owns_its_layers():
    """Mutating the caller's arrays afterwards changes nothing the planner sees (#5)."""
    elev, obst = np.zeros((6, 6), dtype=np.float32), np.zeros((6, 6), dtype=bool)
    unc = np.zeros((6, 6), dtype=np.float32)
    t = Terrain(elevation=elev, resolution_m=1.0, obstacles=obst, uncertainty=unc)
    blocked_before = t.blocked.copy()
    obst[2, 2], elev[1, 1], unc[0, 0] = True, 5.0, 3.0
    assert not t.obstacles.any() and t.elevation.max() == 0 and t.uncertainty.max() == 0
    np.testing.assert_array_equal(t.blocked, blocked_before)
    with pytest.raises(ValueError):  # read-only: a Terrain never changes under its caches
        t.obstacles[0, 0] = True
    u = t.replace(name="again")  # no needless copies between Terrains
    assert u.elevation is t.elevation and u.obstacles is t.obstacles


@pytest.mark.parametrize("kw, match", [
    (dict(resolution_m=True), "resolution_m must be a finite number"),
    (dict(resolution_m=1e-300), "resolution_m must lie in"),
    (dict(resolution_m="0.5"), "resolution_m must be a finite number"),
    (dict(origin_m=(1e300, 0.0)), "origin_m must lie within"),
    (dict(uncertainty=np.full((4, 4), "a")), "uncertainty must be real numbers, got strings"),
    (dict(uncertainty=np.full((4, 4), 1 + 2j)), "uncertainty must be real numbers, got complex"),
    (dict(elevation=[[0.0, 1.0], [2.0]]), "elevation must be a rectangular array"),
    (dict(elevation=np.full((4, 4), 1e39)), "float32"),
    (dict(valid=np.full((4, 4), 1.7)), "valid must hold whole numbers"),
    (dict(valid=np.full((4, 4), 3)), "valid values must lie in 0..2"),
    (dict(count=np.full((4, 4), 1e20)), "count values must lie in"),
    (dict(count=np.full((4, 4), -1)), "count values must lie in"),
    (dict(variance=np.full((4, 4), -1.0)), "variance must be >= 0"),
    (dict(hazards=[(1, 1, 1)]), r"hazards\[0\] must be a Hazard"),
    (dict(hazards=5), "hazards must be a list"),
    (dict(hazards=[(1, 1, "a", 2)]), "Hazard.lethal_radius_m must be a finite number"),
    (dict(metadata=[1]), "metadata must be a dict"),
])
def test_terrain_rejects_nonsense(kw, match):
    from adp_ti.errors import TerrainError

    args = dict(elevation=np.zeros((4, 4)), resolution_m=1.0)
    args.update(kw)
    with pytest.raises(TerrainError, match=match) as info:
        Terrain(**args)
    assert len(str(info.value)) < 300  # 1e300 prints as 1e+300, not 300 digits


def test_hazard_takes_numpy_numbers():
    h = Hazard(np.float32(1.5), np.int64(2), np.float64(0.5), np.float32(3.0))
    assert h.x_m == 1.5 and type(h.x_m) is float and h.as_row() == [1.5, 2.0, 0.5, 3.0, 0.0, np.pi]
    from adp_ti.errors import TerrainError

    for bad in (True, "1", None, float("nan")):
        with pytest.raises(TerrainError, match="finite number"):
            Hazard(bad, 0, 1, 2)
    t = Terrain(elevation=np.zeros((4, 4)), resolution_m=1.0,
                hazards=np.array([[1.0, 1.0, 0.5, 1.0]]))  # an (N, 4..6) array of rows
    assert t.hazards == (Hazard(1.0, 1.0, 0.5, 1.0),)
