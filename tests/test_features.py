"""Environment features read from the map (adp_ti.weights.features) on terrains of known
density and roughness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adp_ti import ConfigError, Terrain, Vehicle, scenes
from adp_ti.weights.features import (
    A_SAT,
    constraint_distance_m,
    ground_unevenness,
    obstacle_density,
    query_region,
    unevenness_components,
)
from adp_ti.model.terrain import UNKNOWN

RES = 0.5
VEH = Vehicle()
D0 = constraint_distance_m(VEH)


def _terrain(z, obstacles=None, **kw):
    return Terrain(elevation=np.asarray(z, dtype=float), resolution_m=RES, obstacles=obstacles,
                   **kw)


def _flat(n=80):
    return np.zeros((n, n))


# ---- obstacle density -------------------------------------------------------------------------


def test_density_empty_and_full():
    assert obstacle_density(_terrain(_flat())) == 0.0
    assert obstacle_density(_terrain(_flat(), np.ones((80, 80), bool))) == 100.0


def test_density_of_one_obstacle_is_its_constrained_disc():
    n = 200  # 100 m x 100 m, one blocked cell in the middle
    obst = np.zeros((n, n), bool)
    obst[100, 100] = True
    disc = math.pi * (D0 / RES) ** 2 / n**2  # share of cells within d0 of it
    expected = 100 * disc / A_SAT
    assert obstacle_density(_terrain(_flat(n), obst)) == pytest.approx(expected, rel=0.03)


def test_many_small_obstacles_are_denser_than_few_large():
    n = 200
    few, many = np.zeros((n, n), bool), np.zeros((n, n), bool)
    for i in (50, 150):  # 4 blocks of 5 m x 5 m
        for j in (50, 150):
            few[i - 5:i + 5, j - 5:j + 5] = True
    for i in range(10, n, 20):  # 100 blocks of 1 m x 1 m: the same 400 m^2
        for j in range(10, n, 20):
            many[i:i + 2, j:j + 2] = True
    assert few.sum() == many.sum()
    d_few = obstacle_density(_terrain(_flat(n), few))
    d_many = obstacle_density(_terrain(_flat(n), many))
    assert d_many > 2 * d_few
    assert d_many == 100.0  # every point within d0 = 5.8 m of a block 10 m apart


def test_density_monotone_in_the_number_of_obstacles(rng):
    n = 160
    obst = np.zeros((n, n), bool)
    last = -1.0
    for _ in range(6):
        for _ in range(5):
            i, j = rng.integers(0, n - 4, size=2)
            obst[i:i + 4, j:j + 4] = True
        d = obstacle_density(_terrain(_flat(n), obst.copy()))
        assert d >= last
        last = d
    assert 0 < last <= 100


def test_density_counts_only_the_query_region():
    n = 200
    obst = np.zeros((n, n), bool)
    obst[:, :40] = True  # a wall along the west 20 m
    t = _terrain(_flat(n), obst)
    assert obstacle_density(t, (80.0, 20.0), (90.0, 80.0)) == 0.0  # east half: nothing near
    assert obstacle_density(t) > 0
    near = obstacle_density(t, (26.0, 20.0), (26.0, 80.0))
    assert near > 30  # the wall lies within d0 of the region's west edge


def test_unknown_terrain_counts_as_blocked():
    valid = np.ones((80, 80), np.uint8)
    valid[:40] = UNKNOWN
    z = _flat()
    z[:40] = np.nan
    d = obstacle_density(_terrain(z, valid=valid))
    assert d > 100 * 0.5  # half unknown, plus the strip within d0 of it: saturated
    assert d == 100.0


def test_paper_high_density_scene_is_denser():
    """The reason for the constrained-area definition: the paper's high-density scene
    has a smaller occupied share (many small blocks) but is the more crowded."""
    low, high = scenes.paper_scene("low"), scenes.paper_scene("high")
    assert high.obstacles.mean() < low.obstacles.mean()
    d_low, d_high = obstacle_density(low), obstacle_density(high)
    assert d_high > d_low + 20
    assert 30 < d_low < 65 and d_high > 70


# ---- ground unevenness ------------------------------------------------------------------------


def test_flat_and_tilted_planes_are_even():
    n = 80
    yy, xx = np.mgrid[0:n, 0:n] * RES
    assert ground_unevenness(_terrain(_flat(n))) == 0.0
    tilted = 0.2 * xx - 0.1 * yy + 3.0  # an 11 deg incline is a slope, not unevenness
    assert ground_unevenness(_terrain(tilted)) < 0.1


def test_sinusoidal_undulation_matches_its_slope():
    """z = A cos(2 pi x / lam): RMS tilt sqrt(mean(atan(k |cos|)^2)) with slope amplitude
    k = 2 pi A / lam, times the gains of the 5-cell moving average and of the central
    difference at this wavelength; the short-bump part is what the average removes."""
    lam, A = 30.0, 1.2
    n = int(4 * lam / RES)  # four whole periods
    xx = (np.arange(n) + 0.5) * RES
    z = np.tile(A * np.cos(2 * np.pi * (xx - 0.5 * RES) / lam), (n, 1))  # crests at edges
    s_rms, h_rms = unevenness_components(_terrain(z))
    w = 2 * np.pi * RES / lam  # phase step per cell
    box_gain = math.sin(2.5 * w) / (5 * math.sin(0.5 * w))
    diff_gain = math.sin(w) / w
    k = 2 * np.pi * A / lam * box_gain * diff_gain
    phase = np.linspace(0, 2 * np.pi, 4001)[:-1]
    expected = math.sqrt(np.mean(np.arctan(k * np.abs(np.cos(phase))) ** 2))
    assert s_rms == pytest.approx(expected, rel=0.01)
    assert h_rms == pytest.approx(A * (1 - box_gain) / math.sqrt(2), rel=0.05)
    u = ground_unevenness(_terrain(z))
    assert u == pytest.approx(100 * math.hypot(s_rms / VEH.max_roll_rad,
                                               h_rms / VEH.ground_clearance_m), rel=1e-9)
    assert 30 < u < 60


def test_random_roughness_matches_its_height_rms(rng):
    """White-noise heights of std sigma: the part shorter than the wheelbase has RMS
    sigma * sqrt(1 - 1/k^2) for a k x k moving average."""
    k = 5  # odd(1.8 m / 0.5 m)
    for sigma in (0.02, 0.05, 0.1):
        z = rng.normal(0.0, sigma, size=(120, 120))
        _, h_rms = unevenness_components(_terrain(z))
        assert h_rms == pytest.approx(sigma * math.sqrt(1 - 1 / k**2), rel=0.05)
    us = [ground_unevenness(_terrain(rng.normal(0, s, (120, 120)))) for s in (0.02, 0.05, 0.1,
                                                                              0.5)]
    assert us == sorted(us) and us[0] < 20 and us[-1] == 100.0


def test_obstacles_do_not_count_as_rough_ground():
    z = _flat()
    obst = np.zeros((80, 80), bool)
    for i in range(5, 80, 15):
        z[i:i + 3, i:i + 3] = 2.5  # tall blocks on flat ground
        obst[i:i + 3, i:i + 3] = True
    assert ground_unevenness(_terrain(z, obst)) == 0.0
    assert ground_unevenness(_terrain(z)) > 10  # the same heights as terrain: rough


def test_unevenness_scales_with_the_vehicle(rng):
    z = rng.normal(0, 0.05, (80, 80))
    t = _terrain(z)
    tall = VEH.replace(ground_clearance_m=0.5, spring_free_length_m=0.65)
    assert ground_unevenness(t, vehicle=tall) < ground_unevenness(t)


def test_unevenness_counts_only_the_query_region(rng):
    z = np.zeros((200, 200))
    z[:, :80] = rng.normal(0, 0.4, (200, 80))  # rough west 40 m, flat east
    t = _terrain(z)
    assert ground_unevenness(t, (80.0, 20.0), (90.0, 80.0)) == 0.0
    assert ground_unevenness(t, (10.0, 20.0), (30.0, 80.0)) == 100.0
    assert 0 < ground_unevenness(t) < 100


# ---- the query region -------------------------------------------------------------------------


def test_query_region_bounds():
    t = _terrain(_flat(100))  # 50 m x 50 m
    assert query_region(t) == (slice(0, 100), slice(0, 100))
    rows, cols = query_region(t, (10.0, 20.0), (30.0, 25.0, 1.0), margin_m=2.0)
    assert (rows.start, rows.stop) == (36, 55) and (cols.start, cols.stop) == (16, 65)
    rows, cols = query_region(t, (10.0, 10.0))  # one point: +- 5 m
    assert (rows.start, rows.stop, cols.start, cols.stop) == (10, 31, 10, 31)
    rows, cols = query_region(t, (1.0, 1.0), (60.0, 49.0))  # clipped to the map
    assert (rows.start, rows.stop, cols.start, cols.stop) == (0, 100, 0, 100)
    rows, cols = query_region(t, (10.0, 10.0), margin_m=0.0)  # at least 3 x 3
    assert rows.stop - rows.start == 3 and cols.stop - cols.start == 3
    rows, cols = query_region(t, (500.0, 500.0), margin_m=0.0)  # off the map: edge cells
    assert rows.stop == 100 and rows.stop - rows.start == 3


@pytest.mark.parametrize("bad", [(1.0,), (1.0, float("nan")), "xy", (1, 2, 3, 4)])
def test_query_region_rejects_bad_points(bad):
    with pytest.raises(ConfigError, match="start"):
        obstacle_density(_terrain(_flat()), start=bad)


def test_query_region_rejects_bad_margin():
    with pytest.raises(ConfigError, match="margin_m"):
        ground_unevenness(_terrain(_flat()), (1.0, 1.0), margin_m=-1.0)
