"""The BC cache gives exactly the weights a fit gives, keys on every input, and survives damage."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch as th

from acpstudy.bc_cache import cached_behavioural_cloning
from acpstudy.config import BCConfig
from acpstudy.data import Trajectories
from acpstudy.envs import make_vec_env
from acpstudy.normalization import Normalizer, observation_statistics, wrap_vec_normalize
from acpstudy.policies import build_policy, policy_spec
from acpstudy.pretraining import behavioural_cloning
from acpstudy.tasks import TaskSpec

CONFIG = BCConfig(epochs=5)


def _policy(task: TaskSpec, seed: int = 0):
    venv = wrap_vec_normalize(make_vec_env(task.env_id, n_envs=1, seed=0), task.ppo)
    cls, kwargs = policy_spec(task.ppo, pretrained=True, residual=True, log_std=-2.0)
    return build_policy(cls, kwargs, venv.observation_space, venv.action_space, seed=seed)


def _same_weights(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(th.equal(sa[k], sb[k]) for k in sa)


def _cached(task: TaskSpec, demos: Trajectories, norm: Normalizer, tmp_path: Path, *, seed=0, config=CONFIG, init=0):
    policy = _policy(task, seed=init)
    report, hit = cached_behavioural_cloning(policy, demos, norm, config, seed=seed, cache_dir=tmp_path)
    return policy, report, hit


def test_a_hit_gives_the_fit_s_weights_and_report(ip_task: TaskSpec, ip_demos: Trajectories, tmp_path: Path) -> None:
    norm = Normalizer(obs_rms=observation_statistics(ip_demos.observations))
    fitted = _policy(ip_task)
    expected = behavioural_cloning(fitted, ip_demos, norm, CONFIG, seed=0)

    first, report1, hit1 = _cached(ip_task, ip_demos, norm, tmp_path)
    second, report2, hit2 = _cached(ip_task, ip_demos, norm, tmp_path)
    assert (hit1, hit2) == (False, True)
    assert _same_weights(first, fitted) and _same_weights(second, fitted)
    assert report1.final_loss == report2.final_loss == expected.final_loss
    assert len(list((tmp_path / "bc").glob("*.pt"))) == 1


@pytest.mark.parametrize(
    "change",
    [
        {"seed": 1},
        {"config": BCConfig(epochs=6)},
        {"init": 1},  # another initialisation (the policy's own seed)
        {"demos": 50},  # fewer demonstrations
        {"norm": "none"},  # other observation statistics
    ],
)
def test_every_input_is_in_the_key(ip_task: TaskSpec, ip_demos: Trajectories, tmp_path: Path, change) -> None:
    norm = Normalizer(obs_rms=observation_statistics(ip_demos.observations))
    _cached(ip_task, ip_demos, norm, tmp_path)
    demos = ip_demos.head(change.pop("demos")) if "demos" in change else ip_demos
    if change.pop("norm", None):
        norm = Normalizer(obs_rms=None)
    _, _, hit = _cached(ip_task, demos, norm, tmp_path, **change)
    assert not hit
    assert len(list((tmp_path / "bc").glob("*.pt"))) == 2


def test_a_damaged_entry_is_refitted_and_replaced(
    ip_task: TaskSpec, ip_demos: Trajectories, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    norm = Normalizer(obs_rms=observation_statistics(ip_demos.observations))
    good, _, _ = _cached(ip_task, ip_demos, norm, tmp_path)
    (entry,) = (tmp_path / "bc").glob("*.pt")
    entry.write_bytes(b"not a torch file")
    with caplog.at_level(logging.WARNING, logger="acpstudy.bc_cache"):
        again, _, hit = _cached(ip_task, ip_demos, norm, tmp_path)
    assert not hit and "unreadable" in caplog.text
    assert _same_weights(again, good)
    _, _, hit = _cached(ip_task, ip_demos, norm, tmp_path)
    assert hit  # the entry was written again
