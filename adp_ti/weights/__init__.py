"""Task-mode cost weights: the fuzzy neural network (:mod:`.fuzzy`) and the environment
features of a query that feed it (:mod:`.features`).

``import adp_ti.weights`` needs NumPy alone; torch is imported when a network is built
or used (first access to ``FuzzyWeightNet``)."""

from .fuzzy import (  # noqa: F401  (the public API, re-exported)
    DEFAULT_FEATURE,
    FEATURE_LABELS,
    FEATURES,
    MIN_WEIGHT,
    MODES,
    N_RULES,
    OUTPUT_SUM,
    RULES_PER_MODE,
    DEFAULT_EPOCHS,
    N_MODES,
    CostWeights,
    ExpertRules,
    TrainResult,
    check_feature,
    check_params,
    cost_weights,
    load_expert_rules,
    load_net,
    load_params,
    normalise_weights,
    resolve_mode,
    rule_sets,
    rule_text,
    save_params,
    shipped_net,
    train,
)


def __getattr__(name):  # FuzzyWeightNet is built (and torch imported) on first access
    if name == "FuzzyWeightNet":
        from . import fuzzy

        return fuzzy.FuzzyWeightNet
    raise AttributeError(f"module 'adp_ti.weights' has no attribute {name!r}")
