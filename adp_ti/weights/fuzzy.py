"""Task-mode cost weights from a fuzzy neural network (paper Section 2.1, docs/weights.md).

The only module of adp_ti that imports torch, and only when a network is built or
used: ``import adp_ti.weights.fuzzy`` itself, the expert rule base and the sample generator
need NumPy alone.

Network (:class:`FuzzyWeightNet`), five layers:

1. input: the task mode x1 (1 conveying, 2 reconnaissance, 3 sweeping, 4 take-off and
   landing) and x2..x5 = obstacle density, ground unevenness, energy margin, vehicle
   health on 0-100, scaled to 0-1;
2. fuzzification: the mode as a crisp singleton (one-hot), x2..x5 each with three
   Gaussian sets low / medium / high, ``mu = exp(-(x - c)^2 / (2 sigma^2))`` with
   learnable centre c and width sigma (``|sigma|``, at least ``SIGMA_MIN``);
3. rules: 4 x 3^4 = 324 rules, one per (mode, density set, unevenness set, energy set,
   health set); firing strength the product of the antecedent memberships (zero for
   the rules of the other modes);
4. normalisation: ``x4_j = x3_j / sum(x3)``, computed as a softmax of the log
   strengths (the same numbers, without underflow far from every centre);
5. output: ``z_i = sum_j w_ij x4_j`` for the eight weights in the order
   (u, o, l, g, s, theta, f, b), then normalised by :func:`normalise_weights`:
   ``y = softplus(z)``, ``w = MIN_WEIGHT + (OUTPUT_SUM - 8 MIN_WEIGHT) y / sum(y)``.

Why this output normalisation: the planner's argmin depends only on the ratios of the
weights, so fixing their sum loses nothing and makes the modes' vectors comparable
(``OUTPUT_SUM`` = 11, the sum of ``DEFAULT_WEIGHTS``, so the default weights are one
point of the same space); every weight is at least ``MIN_WEIGHT`` = 0.01, so w_l,
which the unit cost divides by, stays > 0, and no division by a small number can make
a weight large (fixing w_l = 1 instead would divide by softplus(z_l)).  softplus keeps
the layer close to the paper's linear output where z > 0.  Finite parameters give
finite weights: x4 is a convex combination, so |z_i| <= max_j |w_ij|.

Training (:func:`train`): E = 1/2 sum_i (y_d,i - y_i)^2 per sample, averaged over a
mini-batch, minimised by gradient descent (Adam, learning rate in (0, 1)) on w, c and
sigma.  The desired outputs come from the expert rule base in
``adp_ti/data/expert_rules.json`` (:class:`ExpertRules`).  Training is deterministic
for a seed (one CPU thread, float64).
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..model.costs import COST_LABELS, COST_NAMES, DEFAULT_WEIGHTS, N_COSTS, validate_weights
from ..errors import AdpError, ConfigError, DependencyError
from ..validation import is_integer

MODES: tuple[str, ...] = ("conveying", "reconnaissance", "sweeping", "takeoff_landing")
FEATURES: tuple[str, ...] = ("obstacle_density", "unevenness", "energy", "health")
FEATURE_LABELS: tuple[str, ...] = ("obstacle density", "ground unevenness", "energy margin",
                                   "vehicle health")
SETS: tuple[str, ...] = ("low", "medium", "high")
N_MODES, N_FEATURES, N_SETS = len(MODES), len(FEATURES), len(SETS)
RULES_PER_MODE = N_SETS**N_FEATURES  # 81
N_RULES = N_MODES * RULES_PER_MODE  # 324
#: Sum of the eight output weights (that of DEFAULT_WEIGHTS).
OUTPUT_SUM = float(DEFAULT_WEIGHTS.sum())
#: Smallest output weight (keeps w_l > 0).
MIN_WEIGHT = 0.01
#: Smallest membership width (on the 0-1 input scale).
SIGMA_MIN = 0.02
#: Density / unevenness used when neither the value nor a terrain is given.
DEFAULT_FEATURE = 50.0

#: Training defaults (the shipped parameters were trained with these).
DEFAULT_EPOCHS = 200
DEFAULT_LR = 0.1
DEFAULT_BATCH = 128
#: Learning rate of the membership centres and widths relative to that of w.
MF_LR_RATIO = 0.04
#: Both learning rates decay geometrically over the epochs to this fraction.
LR_FINAL_RATIO = 0.05

_DATA = "data"
RULES_FILE = "expert_rules.json"
PARAMS_FILE = "fuzzy_weights.npz"
PARAMS_FORMAT = "adp_ti.fuzzy_weights/1"

_MODE_ALIASES = {
    "conveying": 0, "conveyance": 0, "convey": 0,
    "reconnaissance": 1, "recon": 1,
    "sweeping": 2, "searching": 2, "search": 2,
    "takeoff_landing": 3, "take_off_landing": 3, "takeoff": 3, "landing": 3,
}


# ---- inputs ---------------------------------------------------------------------------------


def resolve_mode(mode) -> int:
    """0-based index of a task mode given by name or by number 1-4."""
    valid = ", ".join(f"{i + 1}={m}" for i, m in enumerate(MODES))
    if isinstance(mode, str):
        key = mode.strip().lower().replace("-", "_").replace(" ", "_").replace("/", "_")
        if key in _MODE_ALIASES:
            return _MODE_ALIASES[key]
        if key.isdigit():
            mode = int(key)
        else:
            raise ConfigError(f"unknown task mode {mode!r}; valid modes: {valid}")
    if not is_integer(mode):
        raise ConfigError(f"task mode must be a name or a number 1-4, got {mode!r}; "
                          f"valid modes: {valid}")
    if not 1 <= int(mode) <= N_MODES:
        raise ConfigError(f"unknown task mode {mode!r}; valid modes: {valid}")
    return int(mode) - 1


_FEATURE_SCALE = {
    "obstacle_density": "0 = no obstacles, 100 = dense",
    "unevenness": "0 = flat, 100 = rough at the vehicle's limits",
    "energy": "0 = empty, 100 = full",
    "health": "0 = failed, 100 = healthy",
}


def check_feature(name: str, value) -> float:
    """``value`` as a float in [0, 100] or :class:`ConfigError` naming the valid range."""
    from ..validation import fmt, real_number

    try:
        v = real_number(value, name)  # NumPy numbers count; bool and strings do not
    except ConfigError:
        raise ConfigError(f"{name} must be a number in 0-100, got {fmt(value)}") from None
    if not (0.0 <= v <= 100.0):
        raise ConfigError(f"{name} must be in 0-100 ({_FEATURE_SCALE.get(name, '')}), "
                          f"got {fmt(value)}")
    return v


def normalise_weights(raw: np.ndarray) -> np.ndarray:
    """The output normalisation (NumPy, float64) applied to raw >= 0 weight vectors
    (..., 8): each weight >= MIN_WEIGHT, the eight summing to OUTPUT_SUM."""
    raw = np.asarray(raw, dtype=np.float64)
    share = raw / raw.sum(axis=-1, keepdims=True)
    return MIN_WEIGHT + (OUTPUT_SUM - N_COSTS * MIN_WEIGHT) * share


# ---- the expert rule base (data, NumPy) --------------------------------------------------------


@dataclass(frozen=True)
class ExpertRules:
    """The expert rule base of ``adp_ti/data/expert_rules.json`` (see the file and
    docs/weights.md): a base vector per mode and the ten Table-1 rules as factors."""

    base: np.ndarray  # (4, 8) raw base vectors, mode order MODES
    antecedents: np.ndarray  # (10, 4) int: set index per feature, -1 = not in the rule
    factors: np.ndarray  # (10, 8) multiplicative factors (1 = unchanged)
    rule_ids: tuple[str, ...]
    rule_meanings: tuple[str, ...]
    centres: np.ndarray  # (3,) on 0-100
    sigma: float
    seed: int
    n_train: int
    n_validation: int
    sha256: str
    raw: dict = field(repr=False, compare=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict, sha256: str = "") -> "ExpertRules":
        try:
            if tuple(d["cost_names"]) != COST_NAMES:
                raise ConfigError(f"expert rules: cost_names must be {COST_NAMES}")
            modes = sorted(d["modes"], key=lambda m: m["id"])
            if [m["name"] for m in modes] != list(MODES):
                raise ConfigError(f"expert rules: modes must be {MODES} with ids 1-4")
            base = np.array([[float(m["base"][n]) for n in COST_NAMES] for m in modes])
            rules = d["environment_rules"]
            ante = np.full((len(rules), N_FEATURES), -1, dtype=np.int64)
            fac = np.ones((len(rules), N_COSTS))
            for r, rule in enumerate(rules):
                for feat, label in rule["if"].items():
                    ante[r, FEATURES.index(feat)] = SETS.index(label)
                for name, f in rule["factors"].items():
                    fac[r, COST_NAMES.index(name)] = float(f)
            ms = d["membership"]
            if tuple(ms["labels"]) != SETS:
                raise ConfigError(f"expert rules: membership labels must be {SETS}")
            smp = d["samples"]
            out = cls(
                base=base, antecedents=ante, factors=fac,
                rule_ids=tuple(r["id"] for r in rules),
                rule_meanings=tuple(r["paper_meaning"] for r in rules),
                centres=np.array(ms["centres"], dtype=np.float64), sigma=float(ms["sigma"]),
                seed=int(smp["seed"]), n_train=int(smp["n_train"]),
                n_validation=int(smp["n_validation"]), sha256=sha256, raw=d,
            )
        except ConfigError:
            raise
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise ConfigError(f"expert rules are malformed: {type(exc).__name__}: {exc}") from None
        if not (np.all(np.isfinite(base)) and np.all(base >= 0) and np.all(base.sum(1) > 0)):
            raise ConfigError("expert rules: base weights must be finite, >= 0, not all 0")
        if not (np.all(np.isfinite(fac)) and np.all(fac > 0)):
            raise ConfigError("expert rules: factors must be finite and > 0")
        if not (out.sigma > 0 and np.all(np.isfinite(out.centres))):
            raise ConfigError("expert rules: membership sigma must be > 0, centres finite")
        return out

    def memberships(self, X: np.ndarray) -> np.ndarray:
        """(N, 4, 3) expert memberships of inputs X (N, 4) on 0-100."""
        X = np.asarray(X, dtype=np.float64)
        return np.exp(-0.5 * ((X[..., None] - self.centres) / self.sigma) ** 2)

    def strengths(self, X: np.ndarray) -> np.ndarray:
        """(N, 10) firing strengths of the Table-1 rules (product of antecedents)."""
        mu = self.memberships(X)  # (N, 4, 3)
        s = np.ones((mu.shape[0], len(self.rule_ids)))
        for r, ante in enumerate(self.antecedents):
            for k, label in enumerate(ante):
                if label >= 0:
                    s[:, r] *= mu[:, k, label]
        return s

    def target(self, modes, X) -> np.ndarray:
        """(N, 8) desired weights y_d for 0-based modes (N,) and inputs X (N, 4)."""
        modes = np.asarray(modes, dtype=np.int64).reshape(-1)
        X = np.asarray(X, dtype=np.float64).reshape(-1, N_FEATURES)
        log_mult = self.strengths(X) @ np.log(self.factors)  # (N, 8)
        return normalise_weights(self.base[modes] * np.exp(log_mult))

    def samples(self, n: int, rng: np.random.Generator):
        """n samples (modes (n,), X (n, 4), y_d (n, 8)) drawn from rng."""
        modes = rng.integers(0, N_MODES, size=n)
        X = rng.uniform(0.0, 100.0, size=(n, N_FEATURES))
        return modes, X, self.target(modes, X)

    def datasets(self, seed: Optional[int] = None):
        """(train, validation), each (modes, X, y_d), from one seeded stream."""
        rng = np.random.default_rng(self.seed if seed is None else seed)
        return self.samples(self.n_train, rng), self.samples(self.n_validation, rng)


def _data_path(name: str):
    return resources.files("adp_ti").joinpath(_DATA, name)


@functools.lru_cache(maxsize=4)
def _load_rules_cached(path: Optional[str]) -> ExpertRules:
    try:
        blob = Path(path).read_bytes() if path else _data_path(RULES_FILE).read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read the expert rule base {path or RULES_FILE}: {exc}") from None
    try:
        d = json.loads(blob)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"expert rule base {path or RULES_FILE} is not JSON: {exc}") from None
    return ExpertRules.from_dict(d, sha256=hashlib.sha256(blob).hexdigest())


def load_expert_rules(path=None) -> ExpertRules:
    """The expert rule base (the shipped one by default); cached per path."""
    return _load_rules_cached(None if path is None else str(path))


# ---- torch ----------------------------------------------------------------------------------


def _torch():
    try:
        import torch
    except ImportError as exc:
        raise DependencyError(
            f"task-mode cost weights need torch ({exc}); install it with "
            "`pip install torch==2.13.0`, or give explicit weights"
        ) from None
    return torch


def rule_sets(j: int) -> tuple[int, tuple[int, ...]]:
    """(0-based mode, set index per feature) of rule j (0..323).  Rules are numbered
    mode-major: ``j = mode * 81 + density * 27 + unevenness * 9 + energy * 3 + health``."""
    if not 0 <= j < N_RULES:
        raise ConfigError(f"rule index must be in 0-{N_RULES - 1}, got {j}")
    mode, rest = divmod(int(j), RULES_PER_MODE)
    sets = []
    for k in range(N_FEATURES):
        s, rest = divmod(rest, N_SETS ** (N_FEATURES - 1 - k))
        sets.append(s)
    return mode, tuple(sets)


def _build_net_class():
    torch = _torch()
    nn = torch.nn

    class FuzzyWeightNet(nn.Module):
        """The five-layer fuzzy neural network of the paper's Section 2.1 (see the module doc).

        Parameters: ``c`` (4, 3) centres and ``sigma`` (4, 3) widths of the Gaussian
        sets of density, unevenness, energy, health on the 0-1 scale; ``w`` (8, 324)
        output weights.  ``forward(modes, x)`` takes 0-based modes (N,) and features
        (N, 4) on 0-100 and returns (N, 8) weights; float64 throughout.
        """

        n_rules = N_RULES

        def __init__(self, seed: int = 0, rules: Optional[ExpertRules] = None):
            super().__init__()
            rules = rules or load_expert_rules()
            g = torch.Generator().manual_seed(int(seed))
            dt = torch.float64
            c0 = torch.tensor(rules.centres / 100.0, dtype=dt).repeat(N_FEATURES, 1)
            s0 = torch.full((N_FEATURES, N_SETS), rules.sigma / 100.0, dtype=dt)
            self.c = nn.Parameter(c0)
            self.sigma = nn.Parameter(s0)
            # z = 1 +- 0.1: y = softplus(z) nearly uniform at the start; the seed fixes it.
            self.w = nn.Parameter(1.0 + 0.1 * torch.randn(N_COSTS, N_RULES, generator=g,
                                                          dtype=dt))

        # layer 2
        def memberships(self, x):
            """(N, 4, 3) memberships of features x (N, 4) on 0-100."""
            x = torch.as_tensor(x, dtype=torch.float64) / 100.0
            sig = self.sigma.abs().clamp_min(SIGMA_MIN)
            return torch.exp(-0.5 * ((x[..., None] - self.c) / sig) ** 2)

        def _log_memberships(self, x):
            x = torch.as_tensor(x, dtype=torch.float64) / 100.0
            sig = self.sigma.abs().clamp_min(SIGMA_MIN)
            return -0.5 * ((x[..., None] - self.c) / sig) ** 2

        # layers 3 and 4
        def firing(self, modes, x):
            """(N, 324) normalised firing strengths x4 (rows sum to 1)."""
            lm = self._log_memberships(x)  # (N, 4, 3)
            n = lm.shape[0]
            lr = (lm[:, 0, :, None, None, None] + lm[:, 1, None, :, None, None]
                  + lm[:, 2, None, None, :, None] + lm[:, 3, None, None, None, :])
            within = torch.softmax(lr.reshape(n, RULES_PER_MODE), dim=1)  # (N, 81)
            modes = torch.as_tensor(modes, dtype=torch.int64).reshape(-1)
            onehot = torch.nn.functional.one_hot(modes, N_MODES).to(torch.float64)
            return (onehot[:, :, None] * within[:, None, :]).reshape(n, N_RULES)

        # layer 5 and the output normalisation
        def forward(self, modes, x):
            z = self.firing(modes, x) @ self.w.T
            y = torch.nn.functional.softplus(z) + 1e-12
            share = y / y.sum(dim=1, keepdim=True)
            return MIN_WEIGHT + (OUTPUT_SUM - N_COSTS * MIN_WEIGHT) * share

        # ---- parameters as NumPy (safe file format) -------------------------------------
        def state_arrays(self) -> dict[str, np.ndarray]:
            return {k: v.detach().cpu().numpy().astype(np.float64).copy()
                    for k, v in (("c", self.c), ("sigma", self.sigma), ("w", self.w))}

        def load_arrays(self, arrays: dict) -> "FuzzyWeightNet":
            checked = check_params(arrays)
            with torch.no_grad():
                for k, a in checked.items():
                    getattr(self, k).copy_(torch.from_numpy(a))
            return self

        def predict(self, modes, x) -> np.ndarray:
            """(N, 8) float64 NumPy weights, no gradient."""
            with torch.no_grad():
                return self(modes, x).numpy().astype(np.float64)

    return FuzzyWeightNet


@functools.lru_cache(maxsize=1)
def _net_class():
    return _build_net_class()


def __getattr__(name):  # FuzzyWeightNet is built (and torch imported) on first access
    if name == "FuzzyWeightNet":
        return _net_class()
    raise AttributeError(f"module 'adp_ti.weights.fuzzy' has no attribute {name!r}")


# ---- training ---------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What :func:`train` returns: the network, per-epoch losses (mean E per sample on
    the training and validation sets, after each epoch; index 0 is before training),
    the datasets and the settings."""

    net: object
    train_loss: list[float]
    val_loss: list[float]
    train: tuple
    validation: tuple
    settings: dict
    seconds: float

    def save(self, path) -> Path:
        """Write the parameters and the training record to ``path`` (.npz, no pickle)."""
        return save_params(path, self.net.state_arrays(), self.meta())

    def meta(self) -> dict:
        return {**self.settings, "final_train_loss": self.train_loss[-1],
                "final_val_loss": self.val_loss[-1], "seconds": round(self.seconds, 2)}


def _loss(net, data) -> float:
    torch = _torch()
    modes, X, Y = data
    with torch.no_grad():
        d = net(modes, X) - torch.as_tensor(Y)
        return float(0.5 * (d**2).sum(1).mean())


def train(epochs: int = DEFAULT_EPOCHS, seed: Optional[int] = None, lr: float = DEFAULT_LR,
          batch_size: int = DEFAULT_BATCH, rules: Optional[ExpertRules] = None,
          lr_mf: Optional[float] = None,
          on_epoch: Optional[Callable[[int, float, float], None]] = None) -> TrainResult:
    """Train a :class:`FuzzyWeightNet` on the expert samples.

    ``seed`` (default: the rule base's) fixes the samples, the initial output weights
    and the mini-batch order, so the result is bit-for-bit the same for the same seed on
    the same machine.  ``on_epoch(epoch, train_loss, val_loss)`` is called after each."""
    torch = _torch()
    rules = rules or load_expert_rules()
    if not (is_integer(epochs) and epochs >= 0):
        raise ConfigError(f"epochs must be an integer >= 0, got {epochs!r}")
    if not (0 < lr < 1):
        raise ConfigError(f"learning rate must be in (0, 1), got {lr!r}")
    if not (is_integer(batch_size) and batch_size >= 1):
        raise ConfigError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    epochs, batch_size = int(epochs), int(batch_size)
    seed = rules.seed if seed is None else int(seed)
    train_set, val_set = rules.datasets(seed)
    threads = torch.get_num_threads()
    t0 = time.perf_counter()
    torch.set_num_threads(1)  # deterministic reductions
    try:
        net = _net_class()(seed=seed, rules=rules)
        lr_mf = lr * MF_LR_RATIO if lr_mf is None else lr_mf
        opt = torch.optim.Adam([{"params": [net.w], "lr": lr},
                                {"params": [net.c, net.sigma], "lr": lr_mf}])
        g = torch.Generator().manual_seed(seed + 1)
        modes = torch.as_tensor(train_set[0])
        X = torch.as_tensor(train_set[1])
        Y = torch.as_tensor(train_set[2])
        n = len(modes)
        # learning rates decay geometrically to LR_FINAL_RATIO of their start
        gamma = LR_FINAL_RATIO ** (1.0 / max(epochs, 1))
        sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=gamma)
        tr, va = [_loss(net, train_set)], [_loss(net, val_set)]
        for epoch in range(1, epochs + 1):
            perm = torch.randperm(n, generator=g)
            for k in range(0, n, batch_size):
                idx = perm[k:k + batch_size]
                opt.zero_grad()
                d = net(modes[idx], X[idx]) - Y[idx]
                loss = 0.5 * (d**2).sum(1).mean()
                loss.backward()
                opt.step()
            sched.step()
            tr.append(_loss(net, train_set))
            va.append(_loss(net, val_set))
            if on_epoch is not None:
                on_epoch(epoch, tr[-1], va[-1])
    finally:
        torch.set_num_threads(threads)
    settings = {"format": PARAMS_FORMAT, "seed": seed, "epochs": epochs, "lr": lr,
                "batch_size": batch_size, "optimiser": "Adam", "loss": "0.5*sum((y_d-y)^2)",
                "rules_sha256": rules.sha256, "torch": torch.__version__,
                "date": time.strftime("%Y-%m-%d")}
    return TrainResult(net, tr, va, train_set, val_set, settings, time.perf_counter() - t0)


# ---- parameters on disk -------------------------------------------------------------------------


def save_params(path, arrays: dict, meta: dict) -> Path:
    """Write parameters + a JSON record to a .npz (no pickle); atomic."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        np.savez(fh, **{k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()},
                 meta=np.array(json.dumps(meta, sort_keys=True)))
    tmp.replace(path)
    return path


#: Bounds on stored parameters (the 0-1 input scale).  Centres beyond half the scale
#: outside [0, 1] put a set where no input reaches; widths below SIGMA_MIN are where the
#: network's clamp acts (sigma = 0 is no set at all), above SIGMA_MAX a set covers the
#: whole scale flat.  |w| above W_MAX: softplus(-W_MAX) ~ 1e-13 falls under the output's
#: 1e-12 floor (the weights' ratios are lost) and 1e300 overflows.  The shipped
#: parameters: centres -0.10..1.07, widths 0.17..0.46, w -6.1..4.6.
CENTRE_RANGE = (-0.5, 1.5)
SIGMA_MAX = 2.0
W_MAX = 30.0
_PARAM_SHAPES = {"c": (N_FEATURES, N_SETS), "sigma": (N_FEATURES, N_SETS), "w": (N_COSTS, N_RULES)}


def check_params(arrays: dict, source: str = "fuzzy weight parameters") -> dict:
    """The network's parameters ``c``, ``sigma``, ``w`` as float64 arrays, or ConfigError
    naming the corrupt one: a missing array, a wrong shape, a non-finite value, centres
    outside ``CENTRE_RANGE``, widths outside ``[SIGMA_MIN, SIGMA_MAX]``, rule weights
    beyond ``W_MAX`` in size, all equal (all zero: every query would get the uniform
    vector) or none > 0 (training starts at 1 +- 0.1 and keeps z > 0 somewhere: the
    paper's output is linear and positive)."""
    out = {}
    fix = "; retrain with `adp-ti train-weights` or use the shipped parameters"
    for k, shape in _PARAM_SHAPES.items():
        if k not in arrays:
            raise ConfigError(f"{source} lack {k!r}{fix}")
        raw = arrays[k]
        kind = getattr(getattr(raw, "dtype", None), "kind", None)
        if kind is not None and kind not in "fiu":  # complex, bool, str, object ...
            raise ConfigError(f"{source}: parameter {k!r} holds {raw.dtype} values, not real "
                              f"numbers{fix}")
        try:
            a = np.array(raw, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{source}: {k!r} is not an array of numbers{fix}") from None
        if a.shape != shape:
            raise ConfigError(f"{source}: parameter {k!r} has shape {a.shape}, expected {shape}{fix}")
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"{source}: parameter {k!r} is not finite{fix}")
        out[k] = a
    c, sig, w = out["c"], out["sigma"], out["w"]
    lo, hi = CENTRE_RANGE
    if c.min() < lo or c.max() > hi:
        raise ConfigError(f"{source}: membership centres must lie in {lo:g}..{hi:g} on the 0-1 "
                          f"input scale, got {c.min():.6g}..{c.max():.6g} (corrupt){fix}")
    if sig.min() < SIGMA_MIN or sig.max() > SIGMA_MAX:
        raise ConfigError(f"{source}: membership widths sigma must lie in {SIGMA_MIN:g}..{SIGMA_MAX:g} "
                          f"on the 0-1 input scale, got {sig.min():.6g}..{sig.max():.6g} "
                          f"(corrupt){fix}")
    if np.abs(w).max() > W_MAX:
        raise ConfigError(f"{source}: rule weights must lie in -{W_MAX:g}..{W_MAX:g}, got "
                          f"{w.min():.6g}..{w.max():.6g} (corrupt){fix}")
    if w.max() == w.min():
        raise ConfigError(f"{source}: every rule weight is {w.max():.6g}: every query would get "
                          f"the same uniform weights (untrained or zeroed){fix}")
    if w.max() <= 0:
        raise ConfigError(f"{source}: no rule weight is > 0 (max {w.max():.6g}; corrupt){fix}")
    spread = _probe_spread(c, sig, w)
    if spread <= UNIFORM_SPREAD:
        raise ConfigError(f"{source}: every probed query gets the uniform weights (the rule weights "
                          f"are the same for every cost; largest spread {spread:.3g}), which no "
                          f"trained network gives (untrained or corrupt){fix}")
    return out


#: Below this spread (largest - smallest weight of an output, the largest over the probes)
#: the network gives every query the uniform weights.
UNIFORM_SPREAD = 1e-9


def _probe_spread(c, sig, w) -> float:
    """The network's output (NumPy, float64, as ``FuzzyWeightNet.forward``) at every mode
    and the features on 0, 25, ..., 100: the largest spread of an output vector."""
    levels = np.linspace(0.0, 1.0, 5)
    X = np.stack(np.meshgrid(*([levels] * N_FEATURES), indexing="ij"), -1).reshape(-1, N_FEATURES)
    s = np.maximum(np.abs(sig), SIGMA_MIN)
    lm = -0.5 * ((X[:, :, None] - c[None]) / s[None]) ** 2  # (n, 4, 3)
    lr = (lm[:, 0, :, None, None, None] + lm[:, 1, None, :, None, None]
          + lm[:, 2, None, None, :, None] + lm[:, 3, None, None, None, :]).reshape(len(X), -1)
    lr -= lr.max(axis=1, keepdims=True)
    within = np.exp(lr)
    within /= within.sum(axis=1, keepdims=True)  # (n, 81)
    spread = 0.0
    for m in range(N_MODES):
        z = within @ w[:, m * RULES_PER_MODE:(m + 1) * RULES_PER_MODE].T  # (n, 8)
        y = np.logaddexp(0.0, z) + 1e-12
        share = y / y.sum(axis=1, keepdims=True)
        out = MIN_WEIGHT + (OUTPUT_SUM - N_COSTS * MIN_WEIGHT) * share
        spread = max(spread, float(np.ptp(out, axis=1).max()))
    return spread


def load_params(path=None) -> tuple[dict, dict]:
    """(arrays, meta) from a parameters file (the shipped one by default)."""
    src = _data_path(PARAMS_FILE) if path is None else Path(path)
    try:
        with src.open("rb") as fh, np.load(fh, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ConfigError(f"fuzzy weight parameters not found: {src}; train them with "
                          "`adp-ti train-weights`") from None
    except Exception as exc:
        raise ConfigError(f"cannot read fuzzy weight parameters {src}: {exc}") from None
    if "meta" not in data:
        raise ConfigError(f"{src} is not an adp_ti fuzzy weight file (no 'meta')")
    raw = data.pop("meta")
    meta = None
    if raw.shape == () and raw.dtype.kind == "U":  # save_params writes one JSON string
        try:
            meta = json.loads(str(raw))
        except (ValueError, RecursionError):
            meta = None
    if not isinstance(meta, dict):
        raise ConfigError(f"{src} is not an adp_ti fuzzy weight file: its 'meta' is "
                          f"{raw.dtype} {raw.shape}, not the JSON object save_params writes; "
                          "retrain with `adp-ti train-weights` or use the shipped parameters")
    if meta.get("format") != PARAMS_FORMAT:
        raise ConfigError(f"{src} has format {meta.get('format')!r}, expected {PARAMS_FORMAT!r}")
    data.update(check_params(data, f"fuzzy weight parameters {src}"))
    return data, meta


def load_net(path=None):
    """A :class:`FuzzyWeightNet` with parameters from ``path`` (default: shipped)."""
    arrays, _ = load_params(path)
    return _net_class()(seed=0).load_arrays(arrays)


@functools.lru_cache(maxsize=1)
def shipped_net():
    """The network with the shipped parameters, loaded once and cached."""
    return load_net()


# ---- the public entry point -------------------------------------------------------------------


@dataclass(frozen=True)
class CostWeights:
    """Weights chosen by the fuzzy network for one query.

    ``vector`` is the (8,) float64 weight vector in the order ``COST_NAMES``;
    ``inputs`` the four features on 0-100 and ``sources`` where each came from
    ("given", "map" or "default"); ``memberships`` (4, 3) the fuzzified inputs;
    ``firing`` (324,) the normalised rule strengths."""

    mode: str
    mode_id: int
    vector: np.ndarray
    inputs: dict
    sources: dict
    memberships: np.ndarray
    firing: np.ndarray

    def as_dict(self) -> dict:
        return {
            "mode": self.mode, "mode_id": self.mode_id,
            "inputs": dict(self.inputs), "sources": dict(self.sources),
            "weights": {n: float(v) for n, v in zip(COST_NAMES, self.vector)},
        }

    def strongest_rules(self, k: int = 5) -> list[tuple[int, float, str]]:
        """The k strongest rules as (index, normalised strength, text)."""
        order = np.argsort(-self.firing, kind="stable")[:k]
        return [(int(j), float(self.firing[j]), rule_text(int(j))) for j in order]

    def explain(self, k: int = 5) -> str:
        lines = [f"task mode {self.mode_id} ({self.mode}): cost weights from the fuzzy neural "
                 f"network ({N_RULES} rules, {RULES_PER_MODE} for this mode)",
                 "inputs (memberships in low / medium / high):"]
        for i, (name, label) in enumerate(zip(FEATURES, FEATURE_LABELS)):
            mu = " / ".join(f"{m:.2f}" for m in self.memberships[i])
            src = f"({self.sources[name]})"
            lines.append(f"  {label:<18} {self.inputs[name]:6.1f}  {src:<9}  {mu}")
        lines.append("strongest rules (normalised firing strength):")
        for j, s, text in self.strongest_rules(k):
            lines.append(f"  {s:5.3f}  rule {j + 1:3d}: {text}")
        rules = load_expert_rules()
        x = np.array([[self.inputs[f] for f in FEATURES]])
        act = rules.strengths(x)[0]
        on = [(rules.rule_ids[r], act[r], rules.rule_meanings[r])
              for r in np.argsort(-act, kind="stable") if act[r] >= 0.1]
        if on:
            lines.append("Table-1 rules of the expert base active here (strength >= 0.1):")
            lines += [f"  {s:5.3f}  {rid}: {meaning}" for rid, s, meaning in on]
        lines.append("weights:")
        for n, lab, v in zip(COST_NAMES, COST_LABELS, self.vector):
            lines.append(f"  w_{n:<6} {lab:<20} {v:7.3f}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.explain()


def rule_text(j: int) -> str:
    """IF ... THEN text of rule j (0-based)."""
    mode, sets = rule_sets(j)
    parts = [f"mode is {MODES[mode]}"] + [f"{FEATURE_LABELS[k]} is {SETS[s]}"
                                          for k, s in enumerate(sets)]
    return "IF " + " AND ".join(parts)


def cost_weights(mode, obstacle_density=None, unevenness=None, energy=100, health=100,
                 terrain=None, start=None, goal=None, *, vehicle=None, net=None) -> CostWeights:
    """Cost weights for a task mode and environment (paper Section 2.1).

    ``mode``: a name (``conveying``, ``reconnaissance``, ``sweeping``,
    ``takeoff_landing``) or a number 1-4.  ``obstacle_density`` and ``unevenness``
    (0-100) are measured on ``terrain`` over the region between ``start`` and ``goal``
    (:mod:`adp_ti.weights.features`) when not given, and are 50 (medium) when there is no
    terrain either.  ``energy`` (margin) and ``health`` are 0-100, 100 = full / healthy.
    ``net``: a :class:`FuzzyWeightNet` to use instead of the shipped one.

    Raises :class:`ConfigError` for an unknown mode or an out-of-range feature and
    :class:`DependencyError` when torch is missing."""
    m = resolve_mode(mode)
    given = {"obstacle_density": obstacle_density, "unevenness": unevenness,
             "energy": energy, "health": health}
    inputs, sources = {}, {}
    for name in FEATURES:
        value = given[name]
        if value is None and name in ("obstacle_density", "unevenness"):
            if terrain is not None:
                from . import features

                fn = features.obstacle_density if name == "obstacle_density" else \
                    features.ground_unevenness
                inputs[name], sources[name] = fn(terrain, start, goal, vehicle=vehicle), "map"
            else:
                inputs[name], sources[name] = DEFAULT_FEATURE, "default"
        else:
            inputs[name], sources[name] = check_feature(name, value), "given"
    torch = _torch()
    model = shipped_net() if net is None else net
    x = np.array([[inputs[f] for f in FEATURES]], dtype=np.float64)
    with torch.no_grad():
        vec = model(np.array([m]), x).numpy().astype(np.float64)[0]
        mu = model.memberships(x).numpy().astype(np.float64)[0]
        firing = model.firing(np.array([m]), x).numpy().astype(np.float64)[0]
    try:
        vec = validate_weights(vec)
    except ConfigError as exc:
        raise AdpError(f"the fuzzy weight network gave unusable weights ({exc}); its "
                       "parameters are corrupt: retrain with `adp-ti train-weights`") from None
    vec.setflags(write=False)
    return CostWeights(MODES[m], m + 1, vec, inputs, sources, mu, firing)
