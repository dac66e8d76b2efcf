"""The method registry and the typed trial records. Fast: no training."""

from __future__ import annotations

import math

import pytest

from acpstudy.errors import ConfigError
from acpstudy.methods import ABLATIONS, METHODS, TABLE_METHODS, Method, get_method
from acpstudy.objectives import GROUPS
from acpstudy.records import SeedCurve, SeedResult, TrialRecord


def test_every_variant_runs_a_pipeline_and_searches_registered_groups() -> None:
    assert set(TABLE_METHODS) == {m.value for m in Method}
    for name, variant in METHODS.items():
        assert variant.name == name and variant.color.startswith("#") and variant.label
        assert set(variant.groups) <= set(GROUPS), name
        assert variant.method.pretrained == bool(variant.pretrained)
    for name in ABLATIONS:  # an ablation is ACP with a component switched off
        assert METHODS[name].method is Method.ACP and METHODS[name].switches and METHODS[name].ablation
    with pytest.raises(ConfigError, match="unknown method 'acp-no-critic'; choose one of np, ap"):
        get_method("acp-no-critic")


def test_records_go_to_optuna_attributes_and_back() -> None:
    seed = SeedResult(seed=3, n_exp=100, n_rol=0, n_fro=0, n_fine=2048, n_tot=2148, reached=True, value=2148,
                      final_return=1000.0, wall_seconds={"fine_tune": 1.5})
    assert SeedResult.from_dict(seed.to_dict()) == seed
    curve = SeedCurve(3, (0, 1024, 2048), (10.0, 500.123456, 1000.0), (1.0, 2.0, 0.0))
    record = TrialRecord((seed, seed), (curve,), wall_seconds=12.3456, value_rule="mean")
    attrs = record.user_attrs()
    assert attrs["n_tot"] == 2148 and attrs["reached"] is True and attrs["n_reached"] == 2
    assert attrs["curves"][0]["mean"][1] == 500.1235 and attrs["wall_seconds"] == 12.346
    back = TrialRecord.from_user_attrs(attrs)
    assert back.per_seed == (seed, seed) and back.curves[0].steps == (0.0, 1024.0, 2048.0)
    assert "n_tot" not in TrialRecord().user_attrs()  # no seed finished: no summary yet


def test_a_corrupted_record_raises_what_the_reports_catch() -> None:
    good = SeedResult(seed=0, n_exp=1, n_rol=0, n_fro=0, n_fine=1, n_tot=2, reached=False).to_dict()
    for bad in ({**good, "n_tot": "many"}, {k: v for k, v in good.items() if k != "reached"}, [good]):
        with pytest.raises((KeyError, TypeError, ValueError)):
            SeedResult.from_dict(bad)
    with pytest.raises(ValueError, match="SeedResult.n_fine must be >= 0"):
        SeedResult.from_dict({**good, "n_fine": -1})
    assert math.isnan(SeedResult.from_dict({k: good[k] for k in ("n_exp", "n_rol", "n_fro", "n_fine", "n_tot",
                                                                  "reached")}).final_return)
