"""Every advertised sampler and pruner works from a fresh install (issue 13: ``qmc`` and ``gp``
need scipy, which was not a dependency, so after trial 0 every trial failed)."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import optuna
import pytest

from acpstudy.study import PRUNERS, SAMPLERS, make_pruner, make_sampler
from acpstudy.study.spec import SAMPLER_PACKAGES

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


def _declared() -> set[str]:
    deps = tomllib.loads(PYPROJECT.read_text())["project"]["dependencies"]
    return {re.split(r"[\[<>=!~ ;]", d, maxsplit=1)[0].lower().replace("_", "-") for d in deps}


def test_every_package_a_sampler_needs_is_a_dependency() -> None:
    needed = {m for mods in SAMPLER_PACKAGES.values() for m in mods}
    assert needed <= _declared(), needed - _declared()


@pytest.mark.parametrize("name", sorted(SAMPLERS))
def test_each_sampler_samples_the_acpstudy_space(name: str, quick_spec, ip_task) -> None:
    from acpstudy.objectives import search_space

    space = search_space("acp", ip_task, only=("ppo.learning_rate", "ppo.n_steps", "ppo.gamma", "n_rol", "tau"))
    if name == "grid":
        space = search_space("acp", ip_task, grid={"n_rol": ["100", "300"]}, groups=())
    spec = dataclasses.replace(quick_spec(method="acp"), space=space, sampler=name)
    study = optuna.create_study(sampler=make_sampler(spec, seed=0))
    # past every sampler's start-up trials (GP: 10), where the model-based sampling begins
    n = 2 if name == "grid" else 12
    study.optimize(lambda t: float(sum(abs(hash(str(v))) % 97 for v in spec.space.sample(t).values())), n_trials=n)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * n


@pytest.mark.parametrize("name", sorted(PRUNERS))
def test_each_pruner_decides(name: str, quick_spec) -> None:
    spec = dataclasses.replace(quick_spec(), pruner=name)
    study = optuna.create_study(pruner=make_pruner(spec))
    for k in range(8):
        trial = study.ask()
        pruned = False
        for i, step in enumerate(range(0, 8 * spec.eval_every, spec.eval_every)):
            trial.report(float(k * 10 + i), step)
            if trial.should_prune():
                pruned = True
                break
        study.tell(trial, state=optuna.trial.TrialState.PRUNED) if pruned else study.tell(trial, float(k))
    assert len(study.trials) == 8


def test_workers_of_a_grid_study_run_every_point_once_whatever_their_sampler_seeds(
        tmp_path: Path, quick_spec, ip_task) -> None:
    """Each worker seeds its sampler differently (its pid, the time); a grid study's points are
    still each run once: five workers, one trial each, five distinct points of the 5-point grid."""
    from acpstudy.objectives import search_space

    grid = ["100", "200", "500", "1000", "2000"]
    space = search_space("acp", ip_task, grid={"n_rol": grid}, groups=())
    spec = dataclasses.replace(quick_spec(method="acp"), space=space, sampler="grid")
    url = f"sqlite:///{tmp_path / 's.db'}"
    optuna.create_study(study_name="sweep", storage=url)
    for seed in (11, 2024, 7, 123456, 99):  # a worker each: its own process, its own seed
        study = optuna.load_study(study_name="sweep", storage=url, sampler=make_sampler(spec, seed=seed))
        study.optimize(lambda t: float(spec.space.sample(t)["n_rol"]), n_trials=1)
    ran = [t.params["n_rol"] for t in optuna.load_study(study_name="sweep", storage=url).trials]
    assert sorted(ran) == [int(v) for v in grid]  # old code: [200, 500, 500, 500, 1000]
