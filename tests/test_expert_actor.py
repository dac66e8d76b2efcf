"""The extracted actor acts exactly as the library's own deterministic predict, for every backend."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from acpstudy.envs import make_env
from acpstudy.errors import ExpertError
from acpstudy.experts import ActorNet, actor_from_model
from acpstudy.experts.recipe import algorithm_class
from acpstudy.experts.snapshots import MemorySnapshot

# one case per extraction path: SAC shares TQC's actor on both backends (latent_pi + mu, tanh)
CASES = [("sb3", "ppo"), ("sb3", "td3"), ("sb3", "tqc"), ("sbx", "td3"), ("sbx", "tqc")]
_SBX_SLOW = [pytest.param(*c, marks=pytest.mark.slow) if c[0] == "sbx" else c for c in CASES]


def _model(backend: str, algo: str, env: gym.Env | DummyVecEnv, policy: str = "MlpPolicy", **kwargs: object):
    cls = algorithm_class(algo, backend)
    extra = {"n_steps": 64, "batch_size": 32} if algo == "ppo" else {"learning_starts": 32, "batch_size": 32}
    return cls(policy, env, seed=0, device="cpu", policy_kwargs={"net_arch": [16, 8]}, **extra, **kwargs)


@pytest.mark.parametrize(("backend", "algo"), _SBX_SLOW)  # SBX: JAX compiles first (8-15 s here)
def test_the_actor_is_the_models_deterministic_policy(backend: str, algo: str, tmp_path: Path) -> None:
    # a box that is not [-1, 1]: the rescale of squashed actions is part of what is checked
    env = gym.make("Pendulum-v1")
    model = _model(backend, algo, env)
    model.learn(96)  # trained a little: weights away from their initialisation
    obs = np.random.default_rng(1).uniform(-1, 1, size=(7, 3)).astype(np.float32)
    want, _ = model.predict(obs, deterministic=True)
    actor = actor_from_model(model)
    np.testing.assert_allclose(actor(obs), want, rtol=1e-4, atol=1e-5)
    actor.save(tmp_path / "policy.npz")
    np.testing.assert_array_equal(ActorNet.load(tmp_path / "policy.npz")(obs), actor(obs))


@pytest.mark.parametrize("backend", ["sb3", pytest.param("sbx", marks=pytest.mark.slow)])
def test_a_her_actor_of_dict_observations_under_vecnormalize(backend: str) -> None:
    from stable_baselines3 import HerReplayBuffer

    venv = VecNormalize(DummyVecEnv([lambda: make_env("FetchReach-v4", flatten=False)]), norm_reward=False)
    model = _model(backend, "tqc", venv, "MultiInputPolicy", replay_buffer_class=HerReplayBuffer,
                   buffer_size=2000)
    model.learning_starts = 60  # past the first 50-step episode: HER samples whole episodes
    model.learn(120)
    venv.training = False
    obs = venv.reset()
    raw = venv.get_original_obs()
    want, _ = model.predict(venv.normalize_obs(raw), deterministic=True)
    np.testing.assert_allclose(actor_from_model(model, venv)(raw), want, rtol=1e-4, atol=1e-5)
    assert obs is not None


def test_a_ppo_actor_under_vecnormalize_acts_on_raw_observations() -> None:
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    model = _model("sb3", "ppo", venv)
    model.learn(128)
    raw = np.random.default_rng(2).uniform(-1, 1, size=(5, 3)).astype(np.float32)
    venv.training = False
    want, _ = model.predict(venv.normalize_obs(raw), deterministic=True)
    np.testing.assert_allclose(actor_from_model(model, venv)(raw), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(("backend", "algo"), [pytest.param("sbx", "tqc", marks=pytest.mark.slow), ("sb3", "tqc"),
                                              ("sb3", "ppo")])
def test_a_memory_snapshot_steps_back_exactly(backend: str, algo: str) -> None:
    model = _model(backend, algo, gym.make("Pendulum-v1"))
    model.learn(128)
    obs = np.random.default_rng(3).uniform(-1, 1, size=(4, 3)).astype(np.float32)
    before, steps = model.predict(obs, deterministic=True)[0], model.num_timesteps
    pos = getattr(getattr(model, "replay_buffer", None), "pos", None)
    snapshot = MemorySnapshot.take(model, None)
    model.learn(128, reset_num_timesteps=False)
    assert not np.allclose(model.predict(obs, deterministic=True)[0], before, atol=1e-7)
    snapshot.restore(model, None)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], before)
    assert model.num_timesteps == steps
    if pos is not None:
        assert model.replay_buffer.pos == pos


def test_damaged_actor_files_are_one_line_errors(tmp_path: Path) -> None:
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ExpertError, match="cannot read actor file"):
        ActorNet.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "foreign.npz", header=np.frombuffer(b'{"format": "x"}', dtype=np.uint8))
    with pytest.raises(ExpertError, match="is not an acpstudy actor file"):
        ActorNet.load(tmp_path / "foreign.npz")


@pytest.mark.slow  # JAX (9 s here)
def test_an_sbx_model_file_is_an_expert_for_demonstrations(tmp_path: Path) -> None:
    from acpstudy.demonstrations import collect_demonstrations
    from acpstudy.experts import load_expert
    from acpstudy.tasks import get_task

    task = get_task("Hopper-v5")
    model = _model("sbx", "tqc", make_env(task.env_id))
    model.learn(64)
    model.save(tmp_path / "mine.zip")
    expert = load_expert(tmp_path / "mine.zip", task)
    assert expert.info.algo == "tqc" and expert.info.backend == "sbx"
    obs = np.random.default_rng(4).normal(size=(3, 11)).astype(np.float32)
    np.testing.assert_allclose(expert.act(obs), model.predict(obs, deterministic=True)[0], rtol=1e-4, atol=1e-5)
    demos = collect_demonstrations(expert, task, 40, seed=0)
    assert len(demos) == 40 and demos.actions.shape == (40, 3)
