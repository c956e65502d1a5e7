"""The fuzzy weight network (adp_ti.weights.fuzzy): structure, normalisation, safety of the
outputs, training, the shipped parameters, the public entry point and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adp_ti import ConfigError, DependencyError, Terrain
from adp_ti.weights import features
from adp_ti.weights import fuzzy as W
from adp_ti.model.costs import COST_INDEX, COST_NAMES, DEFAULT_WEIGHTS

torch = pytest.importorskip("torch")
REPO = Path(__file__).resolve().parents[1]

#: Tolerance of the shipped parameters against the expert table (weights sum to 11).
GRID_MAX_ABS = 0.06
RANDOM_RMS = 0.012
RANDOM_MAX_ABS = 0.25


@pytest.fixture(scope="module")
def net():
    return W.shipped_net()


@pytest.fixture(scope="module")
def rules():
    return W.load_expert_rules()


def _fig3_grid():
    return np.array([[d, u, e, h] for d in (20, 50, 80) for u in (20, 50, 80)
                     for e in (20, 100) for h in (20, 100)], dtype=float)


# ---- structure ---------------------------------------------------------------------------------


def test_shapes_and_rule_count(net):
    assert W.N_RULES == 324 == W.N_MODES * 3**4
    assert tuple(net.c.shape) == (4, 3) and tuple(net.sigma.shape) == (4, 3)
    assert tuple(net.w.shape) == (8, 324)
    modes, X = np.array([0, 1, 2, 3, 1]), np.full((5, 4), 37.0)
    assert tuple(net.firing(modes, X).shape) == (5, 324)
    assert tuple(net(modes, X).shape) == (5, 8)
    assert sum(p.numel() for p in net.parameters()) == 8 * 324 + 2 * 12


def test_rule_numbering_round_trips():
    seen = set()
    for j in range(W.N_RULES):
        mode, sets = W.rule_sets(j)
        assert j == mode * 81 + sets[0] * 27 + sets[1] * 9 + sets[2] * 3 + sets[3]
        seen.add((mode, sets))
    assert len(seen) == 324
    assert W.rule_text(0) == ("IF mode is conveying AND obstacle density is low AND ground "
                              "unevenness is low AND energy margin is low AND vehicle health is low")
    with pytest.raises(ConfigError):
        W.rule_sets(324)


def test_memberships_and_normalisation(net, rng):
    X = rng.uniform(0, 100, size=(64, 4))
    modes = rng.integers(0, 4, size=64)
    mu = net.memberships(X).detach().numpy()
    assert np.all((mu > 0) & (mu <= 1))
    centres = net.c.detach().numpy() * 100
    at_centre = net.memberships(np.clip(centres.T, -1e3, 1e3)).detach().numpy()
    for s in range(3):  # each set is 1 at its own centre
        assert np.allclose(at_centre[s, np.arange(4), s], 1.0)
    x4 = net.firing(modes, X).detach().numpy().reshape(64, 4, 3, 3, 3, 3)
    assert np.allclose(x4.sum(axis=(1, 2, 3, 4, 5)), 1.0)
    other = np.ones((64, 4), bool)
    other[np.arange(64), modes] = False
    assert np.all(x4[other] == 0.0)  # the crisp mode singleton switches other modes off
    # layer 3 is the product of memberships, layer 4 divides by the sum over all rules
    own = x4[np.arange(64), modes]
    prod = np.einsum("na,nb,nc,nd->nabcd", mu[:, 0], mu[:, 1], mu[:, 2], mu[:, 3])
    assert np.allclose(own, prod / prod.sum(axis=(1, 2, 3, 4), keepdims=True))
    # so the marginal over one input's sets is its normalised memberships, summing to 1
    marg = own.sum(axis=(2, 3, 4))
    assert np.allclose(marg, mu[:, 0] / mu[:, 0].sum(1, keepdims=True))


def _check_weights(y):
    y = np.asarray(y)
    assert np.all(np.isfinite(y))
    assert np.all(y >= W.MIN_WEIGHT - 1e-12)
    assert np.allclose(y.sum(-1), W.OUTPUT_SUM)


@settings(max_examples=60, deadline=None)
@given(mode=st.integers(0, 3),
       x=st.lists(st.sampled_from([0.0, 100.0]) | st.floats(0, 100), min_size=4, max_size=4))
def test_outputs_finite_and_nonnegative(net, mode, x):
    _check_weights(net.predict(np.array([mode]), np.array([x])))


@settings(max_examples=25, deadline=None)
@given(scale=st.sampled_from([1e-3, 1.0, 1e3, 1e6]), seed=st.integers(0, 2**16),
       sigma=st.sampled_from([1e-9, 0.02, 0.3, 50.0]),
       x=st.lists(st.sampled_from([0.0, 100.0]) | st.floats(0, 100), min_size=4, max_size=4))
def test_outputs_safe_for_extreme_parameters(scale, seed, sigma, x):
    """Even absurd parameters (huge output weights, collapsed or huge widths, centres
    far off the scale) give finite weights >= MIN_WEIGHT with the fixed sum."""
    g = torch.Generator().manual_seed(seed)
    m = W.FuzzyWeightNet(seed=seed)
    with torch.no_grad():
        m.w.copy_(scale * torch.randn(8, 324, generator=g, dtype=torch.float64))
        m.sigma.fill_(sigma)
        m.c.copy_(5.0 * torch.randn(4, 3, generator=g, dtype=torch.float64))
    _check_weights(m.predict(np.arange(4), np.array([x] * 4)))


# ---- the expert table and training ------------------------------------------------------------


def test_expert_table_is_data_with_rationale(rules):
    d = rules.raw
    assert [m["name"] for m in d["modes"]] == list(W.MODES)
    for m in d["modes"]:
        assert set(m["rationale"]) == set(COST_NAMES)  # every base number has its reason
    assert len(d["environment_rules"]) == 10
    for r in d["environment_rules"]:
        assert r["rationale"] and r["paper_meaning"] and r["factors"]
    y = rules.target(np.arange(4), np.full((4, 4), 50.0))
    _check_weights(y)
    # no Table-1 rule fires at all -> the normalised base vector
    far = W.ExpertRules.from_dict({**d, "environment_rules": []})
    assert np.allclose(far.target([1], [[50, 50, 50, 50]])[0], W.normalise_weights(far.base[1]))


def test_training_loss_falls_and_validation_stays_near():
    res = W.train(epochs=6)
    assert len(res.train_loss) == len(res.val_loss) == 7
    assert res.train_loss[-1] < 0.01 * res.train_loss[0]
    assert res.val_loss[-1] < 1.5 * res.train_loss[-1]
    assert all(np.isfinite(res.train_loss + res.val_loss))


def test_training_is_deterministic():
    a, b = W.train(epochs=2, seed=7), W.train(epochs=2, seed=7)
    assert a.train_loss == b.train_loss and a.val_loss == b.val_loss
    for k, v in a.net.state_arrays().items():
        assert np.array_equal(v, b.net.state_arrays()[k])
    c = W.train(epochs=0, seed=8)
    assert not np.array_equal(a.net.state_arrays()["w"], c.net.state_arrays()["w"])


def test_train_rejects_bad_settings():
    with pytest.raises(ConfigError, match="learning rate"):
        W.train(epochs=1, lr=1.5)
    with pytest.raises(ConfigError, match="epochs"):
        W.train(epochs=-1)


def test_shipped_parameters_reproduce_expert_table(net, rules):
    g = _fig3_grid()
    for m in range(4):
        err = net.predict(np.full(len(g), m), g) - rules.target(np.full(len(g), m), g)
        assert np.abs(err).max() <= GRID_MAX_ABS, W.MODES[m]
    modes, X, Y = rules.samples(4000, np.random.default_rng(99))
    err = net.predict(modes, X) - Y
    assert np.sqrt(np.mean(err**2)) <= RANDOM_RMS
    assert np.abs(err).max() <= RANDOM_MAX_ABS


def test_shipped_parameters_match_rule_base(rules):
    """Editing expert_rules.json without retraining (adp-ti train-weights --out
    adp_ti/data) fails here."""
    _, meta = W.load_params()
    assert meta["rules_sha256"] == rules.sha256
    assert meta["seed"] == rules.seed and meta["epochs"] == W.DEFAULT_EPOCHS


@pytest.mark.slow
def test_full_retrain_reproduces_shipped_parameters():
    arrays, _ = W.load_params()
    res = W.train()
    for k, v in res.net.state_arrays().items():
        np.testing.assert_allclose(v, arrays[k], rtol=1e-6, atol=1e-9)


def test_params_round_trip_and_bad_files(tmp_path, net):
    p = W.save_params(tmp_path / "p.npz", net.state_arrays(), {"format": W.PARAMS_FORMAT})
    other = W.load_net(p)
    x = np.array([[10.0, 90.0, 30.0, 60.0]])
    assert np.array_equal(other.predict([2], x), net.predict([2], x))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ConfigError):
        W.load_net(tmp_path / "junk.npz")
    with pytest.raises(ConfigError, match="not found"):
        W.load_net(tmp_path / "missing.npz")
    bad = {**net.state_arrays(), "w": np.full((8, 324), np.nan)}
    W.save_params(tmp_path / "nan.npz", bad, {"format": W.PARAMS_FORMAT})
    with pytest.raises(ConfigError, match="not finite"):
        W.load_net(tmp_path / "nan.npz")


# ---- cost_weights -----------------------------------------------------------------------------


def test_cost_weights_api():
    cw = W.cost_weights("reconnaissance", obstacle_density=70, unevenness=30, energy=40)
    assert cw.vector.dtype == np.float64 and cw.vector.shape == (8,)
    assert not cw.vector.flags.writeable
    _check_weights(cw.vector)
    assert cw.mode == "reconnaissance" and cw.mode_id == 2
    assert cw.inputs == {"obstacle_density": 70.0, "unevenness": 30.0, "energy": 40.0,
                         "health": 100.0}
    d = cw.as_dict()
    assert list(d["weights"]) == list(COST_NAMES)
    json.dumps(d)
    text = cw.explain()
    for part in ("reconnaissance", "obstacle density", "strongest rules", "w_theta", "IF mode"):
        assert part in text
    assert np.isclose(sum(s for _, s, _ in cw.strongest_rules(81)), 1.0)
    assert np.array_equal(W.cost_weights(2, 70, 30, 40).vector, cw.vector)
    assert np.array_equal(W.cost_weights("Take-Off Landing").vector,
                          W.cost_weights(4).vector)


def test_cost_weights_reads_the_map(rng):
    z = rng.normal(0, 0.05, size=(60, 60))
    obst = np.zeros((60, 60), bool)
    obst[20:24, 30:34] = True
    t = Terrain(elevation=z, resolution_m=0.5, obstacles=obst)
    start, goal = (3.0, 3.0, 0.0), (25.0, 25.0)
    cw = W.cost_weights(1, terrain=t, start=start, goal=goal, health=50)
    assert cw.sources == {"obstacle_density": "map", "unevenness": "map", "energy": "given",
                          "health": "given"}
    assert cw.inputs["obstacle_density"] == features.obstacle_density(t, start, goal)
    assert cw.inputs["unevenness"] == features.ground_unevenness(t, start, goal)
    given_ = W.cost_weights(1, obstacle_density=12.5, terrain=t)
    assert given_.inputs["obstacle_density"] == 12.5 and given_.sources["unevenness"] == "map"
    default = W.cost_weights(1)
    assert default.sources["obstacle_density"] == "default"
    assert default.inputs["obstacle_density"] == W.DEFAULT_FEATURE


@pytest.mark.parametrize("mode", ["flying", 0, 5, 2.5, True, None, "7"])
def test_unknown_mode_names_the_valid_ones(mode):
    with pytest.raises(ConfigError) as e:
        W.cost_weights(mode)
    assert "conveying" in str(e.value) and "takeoff_landing" in str(e.value)


@pytest.mark.parametrize("field,value", [("obstacle_density", 101), ("unevenness", -1),
                                         ("energy", float("nan")), ("health", float("inf")),
                                         ("energy", "full"), ("health", True)])
def test_out_of_range_feature_names_the_range(field, value):
    with pytest.raises(ConfigError, match=f"{field} must be .*0-100"):
        W.cost_weights("sweeping", **{field: value})


def test_mode_directions_at_default_environment():
    """The base vectors give each mode the direction the paper describes (per metre of
    length, since only ratios matter to the planner)."""
    v = {m: W.cost_weights(m).vector for m in W.MODES}
    per_l = {m: x / x[COST_INDEX["l"]] for m, x in v.items()}

    def best(name, largest=True):
        i = COST_INDEX[name]
        vals = {m: p[i] for m, p in per_l.items()}
        return (max if largest else min)(vals, key=vals.get)

    assert best("s") == best("theta") == "takeoff_landing"  # straightest
    assert best("g") == best("b") == "conveying"  # fewest shifts, least bump
    assert best("f", largest=False) == "sweeping"  # ignores firing points
    f = {m: p[COST_INDEX["f"]] for m, p in per_l.items()}
    assert f["sweeping"] < 0.05 < f["reconnaissance"] < 0.5 * f["conveying"]


def test_non_finite_output_never_returned(net):
    broken = W.FuzzyWeightNet(seed=0)
    with torch.no_grad():
        broken.w.fill_(float("nan"))
    with pytest.raises(W.AdpError, match="corrupt"):
        W.cost_weights(1, net=broken)


def test_missing_torch_gives_dependency_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(DependencyError, match="pip install torch==2.13.0"):
        W.cost_weights("conveying")


# ---- import hygiene -----------------------------------------------------------------------------


def test_importing_adp_ti_does_not_import_torch():
    code = ("import sys, adp_ti, adp_ti.weights.features, adp_ti.weights.fuzzy\n"
            "adp_ti.weights.fuzzy.load_expert_rules().target([0], [[50, 50, 50, 50]])\n"
            "assert 'torch' not in sys.modules, 'torch imported'\n"
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr


def test_default_weights_lie_in_the_output_space():
    assert np.isclose(W.OUTPUT_SUM, DEFAULT_WEIGHTS.sum())
    assert np.allclose(W.normalise_weights(DEFAULT_WEIGHTS),
                       W.MIN_WEIGHT + (W.OUTPUT_SUM - 8 * W.MIN_WEIGHT) / W.OUTPUT_SUM
                       * DEFAULT_WEIGHTS)


# ---- CLI ----------------------------------------------------------------------------------------


def test_cli_weights_and_train(tmp_path):
    from typer.testing import CliRunner

    from adp_ti.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["weights", "2", "--density", "80", "--energy", "30"])
    assert r.exit_code == 0, r.output
    assert "reconnaissance" in r.output and "w_f" in r.output
    r = runner.invoke(app, ["weights", "flying"])
    assert r.exit_code == 2 and "valid modes" in r.output
    r = runner.invoke(app, ["weights", "1", "--health", "120"])
    assert r.exit_code == 2 and "health" in r.output
    r = runner.invoke(app, ["train-weights", "--epochs", "2", "--out", str(tmp_path),
                            "--plots", str(tmp_path / "figs")])
    assert r.exit_code == 0, r.output
    assert "validation" in r.output
    assert (tmp_path / W.PARAMS_FILE).is_file()
    for name in ("fig2_predicted_vs_desired", "fig3_weight_grid", "fig4_loss"):
        assert (tmp_path / "figs" / f"{name}.png").stat().st_size > 1000
    _, meta = W.load_params(tmp_path / W.PARAMS_FILE)
    assert meta["epochs"] == 2
    r = runner.invoke(app, ["weights", "3", "--params", str(tmp_path / W.PARAMS_FILE),
                            "--json"])
    assert r.exit_code == 0 and json.loads(r.output)["mode"] == "sweeping"
