"""The method registry: the paper's four pipelines and ACP's ablations, named in one place.

A *method* (:class:`Method`) is one of the four pipelines of :mod:`acpstudy.pipelines`. A study
runs a *variant* of one (:class:`MethodVariant`): the method itself, or ACP with one component
switched off (the paper's ablations, Sec. Evaluation). Every layer — the CLI, the search spaces,
the objective, the reports and figures — reads the variants from :data:`METHODS`; the strings
``"np"``, ``"acp-no-res"``, ... are spelled in this module only.

Importing this module imports no pipeline (torch, Stable-Baselines3): status and export read it.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from .errors import ConfigError

__all__ = [
    "ABLATIONS",
    "ABLATION_METHODS",
    "ACP",
    "ACP_NO_EXT",
    "ACP_NO_RES",
    "AP",
    "COMPARED",
    "METHODS",
    "NP",
    "PIRL",
    "TABLE_METHODS",
    "Method",
    "MethodVariant",
    "get_method",
]


class Method(str, enum.Enum):
    """The four pipelines of the paper."""

    NP = "np"
    AP = "ap"
    PIRL = "pirl"
    ACP = "acp"

    @property
    def pretrained(self) -> bool:
        return self is not Method.NP


#: Variant names, as studies, files and the CLI spell them.
NP: str = Method.NP.value
AP: str = Method.AP.value
PIRL: str = Method.PIRL.value
ACP: str = Method.ACP.value
ACP_NO_EXT = "acp-no-ext"
ACP_NO_RES = "acp-no-res"

_BASE_GROUPS = ("ppo", "bc", "expert_steps", "guards")


@dataclass(frozen=True)
class MethodVariant:
    """One study-able variant of a pipeline."""

    name: str  #: as studies, files and ``--method`` spell it
    method: Method  #: the pipeline it runs
    label: str  #: in figure legends and summaries
    color: str  #: in figures (matplotlib hex)
    pretrained: tuple[str, ...]  #: what pretraining initialises: "actor", "critic"
    groups: tuple[str, ...]  #: the search-space groups its objective searches (objectives.spaces.GROUPS)
    #: pipeline parameters the variant sets (its switched-off components), applied after the searched ones
    switches: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    ablation: str = ""  #: for an ablation: the component switched off, as the tables name it

    def __post_init__(self) -> None:
        if not self.name or self.name != self.name.lower():
            raise ValueError(f"MethodVariant.name must be a non-empty lower-case string, got {self.name!r}")
        object.__setattr__(self, "switches", MappingProxyType(dict(self.switches)))

    @property
    def is_ablation(self) -> bool:
        return bool(self.switches)


def _variants(*variants: MethodVariant) -> Mapping[str, MethodVariant]:
    return MappingProxyType({v.name: v for v in variants})


#: Every variant a study can run, by name: the four methods first, then ACP's ablations.
METHODS: Mapping[str, MethodVariant] = _variants(
    MethodVariant(NP, Method.NP, "NP", "#7f7f7f", (), ("ppo",)),
    MethodVariant(AP, Method.AP, "AP", "#1f77b4", ("actor",), _BASE_GROUPS),
    MethodVariant(PIRL, Method.PIRL, "PIRL", "#2ca02c", ("actor",), (*_BASE_GROUPS, "pirl")),
    MethodVariant(ACP, Method.ACP, "ACP", "#d62728", ("actor", "critic"),
                  (*_BASE_GROUPS, "critic", "rollouts", "extended")),
    # τ means nothing without the extended step limit: its group is not searched
    MethodVariant(ACP_NO_EXT, Method.ACP, "no extended step limit", "#ff7f0e", ("actor", "critic"),
                  (*_BASE_GROUPS, "critic", "rollouts"), {"extended_step_limit": False}, "extended step limit"),
    MethodVariant(ACP_NO_RES, Method.ACP, "no residual actor", "#9467bd", ("actor", "critic"),
                  (*_BASE_GROUPS, "critic", "rollouts", "extended"), {"residual": False}, "residual architecture"),
)

#: Table I's columns, in the paper's order.
TABLE_METHODS: tuple[str, ...] = (NP, AP, PIRL, ACP)
#: The methods ACP's sample reduction is computed against.
COMPARED: tuple[str, ...] = (NP, AP, PIRL)
#: ACP's ablations, and the methods of the ablation table (ACP first).
ABLATIONS: tuple[str, ...] = tuple(name for name, v in METHODS.items() if v.is_ablation)
ABLATION_METHODS: tuple[str, ...] = (ACP, *ABLATIONS)


def get_method(name: str) -> MethodVariant:
    """The registered variant ``name``; :class:`ConfigError` naming the choices otherwise."""
    try:
        return METHODS[name]
    except KeyError:
        raise ConfigError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}") from None
