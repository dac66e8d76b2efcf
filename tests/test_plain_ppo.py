"""``benchmarks/plain_ppo.py``: PPO from the zoo's YAML in Stable-Baselines3 alone (the check that
our NP is SB3's), on real CartPole runs of a few hundred steps."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import pytest
from benchmark_scripts import load_script

SCRIPT = str(Path(__file__).parents[1] / "benchmarks" / "plain_ppo.py")  # benchmarks/ is not a package


def _run(monkeypatch: pytest.MonkeyPatch, out: Path, *extra: str) -> dict:
    argv = ["plain_ppo.py", "--env", "CartPole-v1", "--zoo-key", "CartPole-v1", "--steps", "512",
            "--every", "256", "--episodes", "2", "--out", str(out), *extra]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_path(SCRIPT, run_name="__main__")  # as the command line runs it
    return json.loads(out.read_text())


def test_environment_arguments_reach_the_evaluations_and_the_record(tmp_path: Path, monkeypatch) -> None:
    """Sutton and Barto's CartPole reward (0 a step, -1 at the fall) against Gymnasium's (1 a step):
    the same runs, returns of opposite sign, so the evaluation environment got the arguments."""
    default = _run(monkeypatch, tmp_path / "default.json")
    sutton = _run(monkeypatch, tmp_path / "sutton.json", "--env-kwargs", '{"sutton_barto_reward": true}')
    assert [p["steps"] for p in sutton["curve"]] == [256, 512]
    assert all(p["return"] >= 1 for p in default["curve"])
    assert all(p["return"] <= 0 for p in sutton["curve"])
    assert sutton["env_kwargs"] == {"sutton_barto_reward": True} and default["env_kwargs"] == {}
    assert sutton["hyperparams"]["learning_rate"] == "lin_0.001"  # the YAML's text, as recorded


def test_the_zoo_recipe_is_read_as_rl_zoo3_reads_it() -> None:
    """``lin_X`` is a schedule from X down to 0, not a string handed to PPO; ``normalize`` may be the
    text of VecNormalize's arguments, whose gamma is the algorithm's."""
    plain = load_script("plain_ppo")
    split_recipe = plain.split_recipe
    hp, norm, n_envs = split_recipe(plain.zoo_hyperparams("CartPole-v1"))
    assert n_envs == 8 and norm is None and "n_timesteps" not in hp and "policy" not in hp
    assert hp["learning_rate"](1.0) == pytest.approx(1e-3) and hp["learning_rate"](0.5) == pytest.approx(5e-4)
    assert hp["clip_range"](0.25) == pytest.approx(0.05)
    hp, norm, _ = split_recipe({"normalize": "dict(norm_obs=True, norm_reward=False)", "gamma": 0.9})
    assert norm == {"norm_obs": True, "norm_reward": False, "gamma": 0.9}
    _, norm, _ = split_recipe({"normalize": True})
    assert norm == {"gamma": 0.99}


@pytest.mark.parametrize("bad, message", [("[1]", "must be a JSON object"), ("{x", "is not JSON")])
def test_bad_environment_arguments_stop_before_anything_is_written(tmp_path: Path, monkeypatch, capsys,
                                                                   bad: str, message: str) -> None:
    out = tmp_path / "run.json"
    with pytest.raises(SystemExit) as stop:
        _run(monkeypatch, out, "--env-kwargs", bad)
    assert stop.value.code == 2 and message in capsys.readouterr().err and not out.exists()


def test_a_zoo_entry_with_wrappers_is_refused(tmp_path: Path, monkeypatch) -> None:
    """Atari's entry wraps the environment and stacks frames: running it bare would be another recipe."""
    monkeypatch.setattr(sys, "argv", ["plain_ppo.py", "--env", "PongNoFrameskip-v4", "--zoo-key", "atari",
                                      "--steps", "10", "--out", str(tmp_path / "run.json")])
    with pytest.raises(SystemExit, match="uses env_wrapper, frame_stack"):
        runpy.run_path(SCRIPT, run_name="__main__")
    assert not (tmp_path / "run.json").exists()


def test_ours_splits_where_the_study_is_and_opens_no_storage_that_is_not_there(tmp_path: Path) -> None:
    """``--ours STORAGE_URL:STUDY``: a study of a user's task keeps its colon (``module:EnvId-np``;
    the split at the last colon read it as study ``EnvId-np`` of storage ``...db:module``), and the
    candidate URLs tried on the way create no SQLite file."""
    import optuna

    split_ours = load_script("plain_ppo").split_ours
    url = f"sqlite:///{tmp_path / 'ours.db'}"
    for name in ("mymod:MyEnv-v0-np", "Hopper-v5-np"):
        optuna.create_study(study_name=name, storage=url)
    assert split_ours(f"{url}:mymod:MyEnv-v0-np") == (url, "mymod:MyEnv-v0-np")
    assert split_ours(f"{url}:Hopper-v5-np") == (url, "Hopper-v5-np")
    with pytest.raises(SystemExit, match="names no study of its storage"):
        split_ours(f"{url}:nope")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours.db"]
