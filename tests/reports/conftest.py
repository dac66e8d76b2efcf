"""A real storage with small real studies of all four methods on InvertedPendulum-v5 (2 seeds)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from acpstudy.objectives import search_space
from acpstudy.reports import reevaluate
from acpstudy.study import StudySpec, create_study, run_worker
from acpstudy.tasks import get_task

REEVAL = (1000, 1001)
QUICK = {"n_exp": 1000, "bc.epochs": 50, "critic.epochs": 20, "n_rol": 500, "eval.every": 512, "eval.episodes": 5}


def make_studies(url: str, cache_dir: Path, methods: tuple[str, ...], *, trials: int = 1) -> None:
    task = get_task("InvertedPendulum-v5")
    for method in methods:
        fixed = {k: v for k, v in QUICK.items() if method == "acp" or not k.startswith(("critic", "n_rol"))}
        space = search_space(method, task, fixed=fixed, grid={"ppo.learning_rate": [3e-4, 1e-3]}, groups=())
        spec = StudySpec(task=task.env_id, method=method, space=space, seeds=(0, 1), budget=8192, sampler="grid")
        create_study(f"ip-{method}", spec, storage_url=url, cache_dir=cache_dir)
        run_worker(f"ip-{method}", url, n_trials=trials, cache_dir=cache_dir)


@pytest.fixture(scope="session")
def four_method_storage(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path, ip_expert) -> Path:
    """The pristine storage (SQLite file + artifacts), best trials re-evaluated on seeds 1000 and
    1001 by real worker processes; tests work on copies of it."""
    root = tmp_path_factory.mktemp("four")
    url = f"sqlite:///{root / 's.db'}"
    make_studies(url, cache_dir, ("np", "ap", "pirl", "acp"))
    assert reevaluate(url, seeds=REEVAL, workers=2, cache_dir=cache_dir, progress=False) == []
    return root


@pytest.fixture
def storage_copy(four_method_storage: Path, tmp_path: Path) -> str:
    for item in four_method_storage.iterdir():
        dest = tmp_path / item.name
        (shutil.copytree if item.is_dir() else shutil.copy2)(item, dest)
    return f"sqlite:///{tmp_path / 's.db'}"
