from __future__ import annotations

import pytest
from torch import nn

from acpstudy.errors import ConfigError
from acpstudy.zoo import parse_expression, ppo_config, schedule_value, zoo_entry


def test_policy_kwargs_strings_parse_safely() -> None:
    text = (
        "dict( log_std_init=-2, ortho_init=False, activation_fn=nn.ReLU, net_arch=dict(pi=[256, 256], vf=[256, 256]) )"
    )
    assert parse_expression(text) == {
        "log_std_init": -2,
        "ortho_init": False,
        "activation_fn": nn.ReLU,
        "net_arch": {"pi": [256, 256], "vf": [256, 256]},
    }


@pytest.mark.parametrize(
    "text",
    [
        "__import__('os').system('true')",
        "nn.Module.__subclasses__()",
        "open('x')",
        "dict(**{'a': 1})",
        "x",
        "lambda: 1",
    ],
)
def test_anything_but_literals_is_refused(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_expression(text)


def test_schedules() -> None:
    assert schedule_value("learning_rate", "lin_7.3e-4") == (7.3e-4, "linear")
    assert schedule_value("learning_rate", 3e-4) == (3e-4, "constant")
    with pytest.raises(ConfigError):
        schedule_value("learning_rate", "cos_1")


def test_entries_are_matched_by_task_name() -> None:
    assert zoo_entry("ppo", "InvertedPendulum-v5").key == "InvertedPendulum-v2"
    assert zoo_entry("tqc", "FetchReach-v4").key == "FetchReach-v1"
    assert zoo_entry("ppo", "Pusher-v5") is None
    assert zoo_entry("sac", "Pusher-v5", fallback_default=True).key == "default"


def test_ppo_config_of_hopper_is_the_zoos() -> None:
    cfg = ppo_config("Hopper-v5")
    assert (cfg.n_steps, cfg.batch_size, cfg.gamma, cfg.n_epochs) == (512, 32, 0.999, 5)
    assert cfg.learning_rate == pytest.approx(9.80828e-05)
    assert (cfg.net_pi, cfg.activation, cfg.log_std_init, cfg.ortho_init) == ((256, 256), "relu", -2.0, False)
    assert cfg.source == "rl_zoo3 hyperparams/ppo.yml:Hopper-v4"
    # the zoo asks for batch 64 of a 32-step rollout on InvertedPendulum: SB3 would use 32
    assert ppo_config("InvertedPendulum-v5").ppo_kwargs()["batch_size"] == 32
