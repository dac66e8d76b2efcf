"""Optuna objectives wrapping the pipelines, and their registered search spaces."""

from .objective import METHOD_VARIANTS, VALUE_RULE, Objective, penalised_n_tot, resolve_tau, trial_step
from .spaces import GROUPS, METHOD_GROUPS, Dimension, SearchSpace, register_group, search_space

__all__ = [
    "GROUPS",
    "METHOD_GROUPS",
    "METHOD_VARIANTS",
    "VALUE_RULE",
    "Dimension",
    "Objective",
    "SearchSpace",
    "penalised_n_tot",
    "register_group",
    "resolve_tau",
    "search_space",
    "trial_step",
]
