"""Optuna objectives wrapping the pipelines, and their registered search spaces."""

from .objective import (
    MISS_VALUES,
    RESULT_ATTRS,
    RESUMED_ATTR,
    VALUE_RULE,
    Objective,
    Shortfall,
    penalised_n_tot,
    reached_within_budget,
    resolve_tau,
    trial_step,
    value_rule,
)
from .spaces import GROUPS, METHOD_GROUPS, Dimension, SearchSpace, register_group, search_space

__all__ = [
    "GROUPS",
    "METHOD_GROUPS",
    "MISS_VALUES",
    "RESULT_ATTRS",
    "RESUMED_ATTR",
    "VALUE_RULE",
    "Dimension",
    "Objective",
    "SearchSpace",
    "Shortfall",
    "penalised_n_tot",
    "reached_within_budget",
    "register_group",
    "resolve_tau",
    "search_space",
    "trial_step",
    "value_rule",
]
