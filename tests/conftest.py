"""Shared fixtures: one thread per process, a session expert cache, a real InvertedPendulum expert.

`make test` runs the tests in two pytest-xdist processes; each trains its own session expert (about
10 s). PostgreSQL tests of both processes share ACPSTUDY_TEST_POSTGRES_URL's database, each under its
own study names; its Optuna schema is created once, before the processes start (see below)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from acpstudy.data import Trajectories
from acpstudy.demonstrations import collect_demonstrations
from acpstudy.experts import Expert, ExpertConfig, get_expert
from acpstudy.tasks import TaskSpec, get_task

torch.set_num_threads(1)
os.environ.setdefault("ACPSTUDY_TORCH_THREADS", "1")


def pytest_configure(config: pytest.Config) -> None:
    """Create the Optuna schema of the test PostgreSQL database before any xdist process runs: two
    processes creating it at once on a fresh server race on PostgreSQL's catalogue ("duplicate key
    value violates unique constraint"). Only the controlling process (or a run without xdist) does."""
    url = os.environ.get("ACPSTUDY_TEST_POSTGRES_URL")
    if url and not hasattr(config, "workerinput"):
        import optuna
        import sqlalchemy.exc

        try:
            optuna.storages.RDBStorage(url).engine.dispose()
        except sqlalchemy.exc.OperationalError as err:
            raise pytest.UsageError(f"ACPSTUDY_TEST_POSTGRES_URL={url}: no PostgreSQL server answers "
                                    f"({str(err.orig).strip().splitlines()[0]})") from None
        except (sqlalchemy.exc.ArgumentError, KeyError, ValueError) as err:  # KeyError: "{...}" in the URL
            raise pytest.UsageError(f"ACPSTUDY_TEST_POSTGRES_URL={url}: not a database URL ({err!r})") from None


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Expert cache of the session (experts are real and trained once per session)."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def ip_task() -> TaskSpec:
    return get_task("InvertedPendulum-v5")


@pytest.fixture(scope="session")
def ip_expert(ip_task: TaskSpec, cache_dir: Path) -> Expert:
    """The zoo-trained PPO expert of InvertedPendulum-v5 (about 10 s to train here)."""
    return get_expert(ip_task, ExpertConfig(seed=0), cache_dir=cache_dir)


@pytest.fixture(scope="session")
def ip_demos(ip_expert: Expert, ip_task: TaskSpec) -> Trajectories:
    return collect_demonstrations(ip_expert, ip_task, 1000, seed=0)


@pytest.fixture(scope="session")
def quick_spec(ip_task: TaskSpec):
    """A factory of small AP studies on InvertedPendulum: only ppo.learning_rate is searched."""
    from acpstudy.objectives import SearchSpace, search_space
    from acpstudy.study import StudySpec

    def make(*, seeds: tuple[int, ...] = (0,), budget: int = 1024, method: str = "ap", target: float | None = None,
             **fixed: object) -> StudySpec:
        values = {"n_exp": 300, "bc.epochs": 20, "eval.every": 256, "eval.episodes": 5, **fixed}
        space = search_space(method, ip_task, fixed=values, ranges={"ppo.learning_rate": (1e-4, 3e-4)})
        space = SearchSpace(tuple(d for d in space.dimensions if d.name == "ppo.learning_rate"), space.fixed)
        return StudySpec(task=ip_task.env_id, method=method, space=space, seeds=seeds, budget=budget, target=target)

    return make


@pytest.fixture
def user_task(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A task of the user's own: a module that registers Pendulum at a quarter of Earth's gravity with
    a 123-step limit, importable here and in worker processes (PYTHONPATH); its ``module:EnvId``."""
    (tmp_path / "acpstudy_user_tasks.py").write_text(
        "import gymnasium as gym\n"
        "gym.register('LowGravityPendulum-v0', entry_point='gymnasium.envs.classic_control.pendulum:PendulumEnv',\n"
        "             max_episode_steps=123, kwargs={'g': 2.5})\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    return "acpstudy_user_tasks:LowGravityPendulum-v0"
