"""Minari datasets as demonstrations, and acpstudy demonstrations as Minari datasets."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from acpstudy.cli import main
from acpstudy.data import Trajectories, load_trajectories
from acpstudy.errors import DataError
from acpstudy.experts import Expert
from acpstudy.minari_datasets import export_minari, load_minari
from acpstudy.tasks import TaskSpec, get_task


@pytest.fixture()
def minari_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def _collect_with_minari(env_id: str, dataset_id: str, act, episodes: int = 3) -> None:
    """A dataset made by Minari's own DataCollector, as a user of Minari would."""
    import minari

    env = minari.DataCollector(gym.make(env_id), record_infos=False)
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(act(obs))
            done = terminated or truncated
    env.create_dataset(dataset_id=dataset_id, algorithm_name="expert", description="test")


def test_a_minari_dataset_is_read_as_demonstrations(minari_path: Path, ip_expert: Expert, ip_task: TaskSpec) -> None:
    _collect_with_minari(ip_task.env_id, "acpstudy/ip-expert-v0", lambda o: ip_expert.act(o[None])[0])
    demos = load_minari("minari:acpstudy/ip-expert-v0", ip_task)
    assert demos.n_episodes == 3 and demos.source == "minari:acpstudy/ip-expert-v0"
    assert demos.final_observations is not None and demos.final_observations.shape == (3, 4)
    first, _ = gym.make(ip_task.env_id).reset(seed=0)
    np.testing.assert_allclose(demos.observations[0], first, rtol=1e-6)
    np.testing.assert_allclose(demos.actions[:5], ip_expert.act(demos.observations[:5]), rtol=1e-5, atol=1e-6)
    assert demos.terminated.sum() + demos.truncated.sum() == 3


def test_a_dataset_of_another_task_or_none_is_a_one_line_error(minari_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    _collect_with_minari("InvertedPendulum-v5", "acpstudy/ip-random-v0", lambda o: np.zeros(1, np.float32), 1)
    with pytest.raises(DataError, match="recorded on InvertedPendulum-v5, not Hopper-v5"):
        load_minari("acpstudy/ip-random-v0", get_task("Hopper-v5"))
    assert main(["run", "--task", "Hopper-v5", "--method", "ap", "--demos", "minari:acpstudy/ip-random-v0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "recorded on InvertedPendulum-v5, not Hopper-v5" in err[0]
    assert main(["run", "--task", "Hopper-v5", "--method", "ap", "--demos", "minari:acpstudy/none-v0"]) == 2
    assert "not in the local Minari data path" in capsys.readouterr().err and not (minari_path / "acpstudy" /
                                                                                   "none-v0").exists()


def test_our_demonstrations_round_trip_through_minari(minari_path: Path, ip_demos: Trajectories,
                                                      ip_task: TaskSpec) -> None:
    demos = ip_demos.head(700)  # an episode cut by the budget keeps its final observation
    folder = export_minari(demos, "acpstudy/ip-ours-v0", ip_task)
    assert folder.is_dir()
    back = load_minari("acpstudy/ip-ours-v0", ip_task)
    for name in ("observations", "actions", "rewards", "terminated", "truncated", "timesteps", "final_observations"):
        np.testing.assert_allclose(getattr(back, name), getattr(demos, name), rtol=1e-6, err_msg=name)
    with pytest.raises(DataError, match="exists already"):
        export_minari(demos, "acpstudy/ip-ours-v0", ip_task)


@pytest.mark.slow  # a study run on a Minari dataset (about 7 s here)
def test_demos_export_and_a_study_driven_by_a_minari_dataset(minari_path: Path, tmp_path: Path, ip_demos: Trajectories,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "d.npz"
    ip_demos.save(src)
    assert load_trajectories(src).final_observations is not None
    assert main(["demos", "export", "--task", "InvertedPendulum-v5", "--dataset-id", "acpstudy/ip-cli-v0",
                 "--demos", str(src)]) == 0
    assert "wrote Minari dataset acpstudy/ip-cli-v0 (1,000 steps" in capsys.readouterr().out
    storage = f"sqlite:///{tmp_path / 's.db'}"
    assert main(["study", "run", "--task", "InvertedPendulum-v5", "--method", "ap", "--storage", storage,
                 "--demos", "minari:acpstudy/ip-cli-v0", "--seeds", "1", "--budget", "512", "--n-trials", "1",
                 "--workers", "1", "--fix", "eval.every=256", "--fix", "eval.episodes=5", "--fix", "bc.epochs=5"]) == 0
    capsys.readouterr()
    import optuna

    study = optuna.load_study(study_name="InvertedPendulum-v5-ap", storage=storage)
    trial = study.best_trial
    assert trial.user_attrs["per_seed"][0]["n_exp"] == 100  # the task's n_exp of the dataset's 1,000 steps
    assert study.user_attrs["acpstudy.demonstrations"]["source"] == "minari:acpstudy/ip-cli-v0"


def test_discrete_actions_through_minari(minari_path: Path, cache_dir: Path) -> None:
    """CartPole: a dataset from Minari's own collector is read with the actions as indices; our
    demonstrations round-trip with integer actions in the dataset; Acrobot's (3 actions) is refused."""
    from acpstudy.demonstrations import collect_demonstrations
    from acpstudy.experts import get_expert
    from acpstudy.experts.record import ExpertConfig

    task = get_task("CartPole-v1")
    _collect_with_minari(task.env_id, "acpstudy/cartpole-left-right-v0", lambda o: int(o[2] > 0), episodes=2)
    demos = load_minari("acpstudy/cartpole-left-right-v0", task)
    assert demos.actions.shape == (len(demos), 1) and set(np.unique(demos.actions)) <= {0.0, 1.0}
    np.testing.assert_array_equal(demos.actions[:, 0], (demos.observations[:, 2] > 0).astype(np.float32))

    expert = get_expert(task, ExpertConfig(), cache_dir=cache_dir)  # the shipped CartPole expert
    ours = collect_demonstrations(expert, task, 300, seed=0)
    export_minari(ours, "acpstudy/cartpole-ours-v0", task)
    import minari

    stored = next(iter(minari.load_dataset("acpstudy/cartpole-ours-v0").iterate_episodes())).actions
    assert np.issubdtype(np.asarray(stored).dtype, np.integer)
    back = load_minari("acpstudy/cartpole-ours-v0", task)
    np.testing.assert_array_equal(back.actions, ours.actions)

    _collect_with_minari("Acrobot-v1", "acpstudy/acrobot-v0", lambda o: 0, episodes=1)
    with pytest.raises(DataError, match="recorded on Acrobot-v1, not CartPole-v1"):
        load_minari("acpstudy/acrobot-v0", task)
