"""Task modes change the planned path in the directions of the paper (Fig. 24), on a small
fixed scene: one hazard between start and goal, two obstacles, rolling ground."""

from __future__ import annotations

import numpy as np
import pytest

from adp_ti import Hazard, Terrain
from adp_ti.errors import ConfigError
from adp_ti.planner import Planner

MODES = ("conveying", "reconnaissance", "sweeping", "takeoff_landing")


@pytest.fixture(scope="module")
def mode_metrics():
    res = 0.5
    X, Y = np.meshgrid((np.arange(100) + 0.5) * res, (np.arange(80) + 0.5) * res)
    z = 0.6 * np.sin(X / 5.0) * np.cos(Y / 6.0) + 0.3 * np.sin(X / 2.3 + 1)
    obst = ((np.abs(X - 30) < 1.5) & (np.abs(Y - 8) < 4)) | ((np.abs(X - 14) < 1.5) & (np.abs(Y - 32) < 4))
    unc = np.clip(0.8 * np.exp(-((X - 35) ** 2 + (Y - 30) ** 2) / 30), 0, 1)
    t = Terrain(elevation=z, resolution_m=res, obstacles=obst, uncertainty=unc,
                hazards=[Hazard(25.0, 20.0, 4.0, 14.0)])
    out = {}
    for mode in MODES:
        r = Planner(t, mode=mode).plan((3.0, 5.0, 0.3), (47.0, 35.0, 0.3), raise_on_failure=True)
        assert r.explanation and "rule" in r.explanation.lower()
        assert not np.allclose(r.weights, Planner(t).weights_for(None, None)[0])
        out[mode] = r.metrics
    return out


def test_takeoff_landing_is_the_straightest(mode_metrics):
    h = {m: mode_metrics[m]["total_heading_change_rad"] for m in MODES}
    assert h["takeoff_landing"] < min(h[m] for m in MODES if m != "takeoff_landing")


def test_conveying_has_the_fewest_gear_shifts_and_least_bump(mode_metrics):
    g = {m: mode_metrics[m]["gear_shifts"] for m in MODES}
    b = {m: mode_metrics[m]["bump"] for m in MODES}
    assert g["conveying"] <= min(g.values())
    assert b["conveying"] < min(b[m] for m in MODES if m != "conveying")


def test_hazard_distances_order_sweeping_reconnaissance_conveying(mode_metrics):
    d = {m: mode_metrics[m]["min_hazard_dist_m"] for m in MODES}
    # sweeping goes closest; reconnaissance may come as close (both reach the edge of
    # what the lethal radius allows, 4.75 m here, with the 16-connected cost map)
    assert d["sweeping"] <= d["reconnaissance"] < d["conveying"]
    assert d["sweeping"] < d["conveying"] - 1.0
    # reconnaissance approaches but never enters a lethal radius (nor does any mode)
    assert all(mode_metrics[m]["min_lethal_margin_m"] > 0 for m in MODES)


def test_unknown_mode_is_a_typed_error():
    t = Terrain(elevation=np.zeros((20, 20)), resolution_m=0.5)
    with pytest.raises(ConfigError, match="conveying"):
        Planner(t, mode="racing")
