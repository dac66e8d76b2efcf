"""The attribute names an acpstudy study stores (kept apart so that readers import no torch)."""

from __future__ import annotations

__all__ = ["DEMOS_ATTR", "EXPERT_ATTR", "METRIC_NAMES", "SPEC_ATTR", "SUPERSEDED_ATTR"]

SPEC_ATTR = "acpstudy.spec"
EXPERT_ATTR = "acpstudy.expert"
DEMOS_ATTR = "acpstudy.demonstrations"
#: Why a study no longer stands for its cell (a task default changed since it ran, say): it stays in
#: the storage, the export leaves it out of the tables and names it.
SUPERSEDED_ATTR = "acpstudy.superseded"
#: The objective's name, for optuna-dashboard and Optuna's plots (``Study.set_metric_names``).
METRIC_NAMES = ["n_tot"]
