"""Bad parameters get one typed error naming the field; numbers print short."""

import math

import numpy as np
import pytest

from adp_ti import CostParams, PrimitiveTable, Terrain, Vehicle
from adp_ti.model.costs import validate_weights
from adp_ti.errors import ConfigError, VehicleError
from adp_ti.evaluation.base import check_planner_args
from adp_ti.validation import MAX_UNDERBODY_SAMPLES, fmt, real_array


def test_fmt_keeps_messages_short():
    assert fmt(1e300) == "1e+300" and fmt(0.1 + 0.2) == "0.3" and fmt(np.float32(2.5)) == "2.5"
    assert fmt(True) == "True" and len(fmt("x" * 500)) <= 60


@pytest.mark.parametrize("kw, match", [
    (dict(wheelbase_m=1e6), "wheelbase_m must be <= 100 m"),
    (dict(track_m=1e300, width_m=1e300), "track_m must be <= 100 m, got 1e\\+300"),
    (dict(max_pitch_rad=100.0), "max_pitch_rad must be below 89 degrees"),
    (dict(max_roll_rad=1e9), "max_roll_rad must be below 89 degrees"),
    (dict(max_steer_rad=2.0), "max_steer_rad must be below 89 degrees"),
    (dict(wheelbase_m=True), "wheelbase_m must be a finite number"),
    (dict(wheelbase_m="1.8"), "wheelbase_m must be a finite number"),
    (dict(wheelbase_m=-1.0), "wheelbase_m must be > 0"),
])
def test_vehicle_rejects_nonsense(kw, match):
    with pytest.raises(VehicleError, match=match) as info:
        Vehicle(**kw)
    assert len(str(info.value)) < 300


def test_vehicle_takes_numpy_numbers():
    v = Vehicle(wheelbase_m=np.float32(2.0), sprung_mass_kg=np.int64(500))
    assert v.wheelbase_m == 2.0 and type(v.wheelbase_m) is float and v.sprung_mass_kg == 500.0


def test_cost_params_types():
    assert CostParams(bump_gain=np.float32(5.0)).bump_gain == 5.0
    for bad in (True, "1", None, math.inf):
        with pytest.raises(ConfigError, match="CostParams.bump_gain must be a finite number"):
            CostParams(bump_gain=bad)


@pytest.mark.parametrize("w, match", [
    (["1"] * 8, "got strings"),
    ([1 + 0j] * 8, "got complex"),
    ([True] * 8, "got booleans"),
    ([[1, 2], [3]], "rectangular"),
    ([1.0] * 7, "shape"),
    ([1e400] * 8, "finite"),
])
def test_weights_are_numbers_not_coerced(w, match):
    with pytest.raises(ConfigError, match=match):
        validate_weights(w)
    np.testing.assert_array_equal(validate_weights(np.ones(8, dtype=np.float32)), np.ones(8))


def test_primitive_table_checks():
    with pytest.raises(ConfigError, match="got strings"):
        PrimitiveTable(["0.1"], [1])
    with pytest.raises(ConfigError, match=r"gear values must be \+1"):
        PrimitiveTable([0.1], [0.5])  # not truncated to 0
    with pytest.raises(ConfigError, match="n_sub"):
        PrimitiveTable([0.1], [1], n_sub=True)
    with pytest.raises(ConfigError, match="unknown primitive preset"):
        PrimitiveTable.preset(5)
    assert PrimitiveTable([0.1], [1], step_m=np.float32(0.5)).step_m == 0.5


def test_real_array_refuses_objects():
    with pytest.raises(ConfigError, match="objects"):
        real_array(np.array([1, "a", None], dtype=object), "x")


def test_check_planner_args():
    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0)
    check_planner_args(t, None, None, None)
    check_planner_args(t, Vehicle(), CostParams(), PrimitiveTable.preset())
    with pytest.raises(ConfigError, match="cost_params must be an adp_ti.CostParams"):
        check_planner_args(t, None, 5, None)
    with pytest.raises(ConfigError, match="primitives must be an adp_ti.PrimitiveTable"):
        check_planner_args(t, None, None, "x")
    with pytest.raises(ConfigError, match="vehicle must be an adp_ti.Vehicle"):
        check_planner_args(t, {"wheelbase_m": 2}, None, None)
    with pytest.raises(ConfigError, match="terrain must be"):
        check_planner_args(np.zeros((4, 4)), None, None, None)
    big = Vehicle(wheelbase_m=60.0, track_m=3.0, width_m=3.0)
    with pytest.raises(ConfigError, match="does not fit the map"):
        check_planner_args(t, big, None, None)
    fine = Terrain(elevation=np.zeros((40, 40)), resolution_m=0.002)  # 8 cm map, 2 mm cells
    with pytest.raises(ConfigError, match="does not fit"):
        check_planner_args(fine, None, None, None)
    fine = Terrain(elevation=np.zeros((3000, 3000)), resolution_m=0.002)  # 6 m at 2 mm
    with pytest.raises(ConfigError, match=f"at most {MAX_UNDERBODY_SAMPLES}.*resample"):
        check_planner_args(fine, None, None, None)


def test_planner_arguments_get_typed_errors():
    """Planner(...) reaches these checks through the evaluator, before any allocation."""
    from adp_ti.planner import Planner

    t = Terrain(elevation=np.zeros((40, 40)), resolution_m=1.0)
    for kw, match in ((dict(cost_params=5), "cost_params must be"),
                      (dict(primitives="x"), "primitives must be"),
                      (dict(vehicle=5), "vehicle must be"),
                      (dict(evaluator="numpy", cost_params=5), "cost_params must be")):
        with pytest.raises(ConfigError, match=match):
            Planner(t, **kw)
    from adp_ti.evaluation.base import EvaluatorBase

    with pytest.raises(ConfigError, match="underbody clearance samples .* coarser clearance_spacing_m"):
        EvaluatorBase(t, clearance_spacing_m=1e-3)
    with pytest.raises(ConfigError, match="clearance_spacing_m must be a finite number"):
        EvaluatorBase(t, clearance_spacing_m="0.1")


def test_weights_features_are_numbers_not_text():
    from adp_ti.weights.fuzzy import check_feature

    assert check_feature("energy", np.float32(50.0)) == 50.0
    for bad in ("50", True, None):
        with pytest.raises(ConfigError, match="energy must be a number in 0-100"):
            check_feature("energy", bad)
    with pytest.raises(ConfigError, match="got 1e\\+300"):
        check_feature("health", 1e300)
