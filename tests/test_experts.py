from __future__ import annotations

import copy
import json
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from acpstudy.demonstrations import collect_demonstrations
from acpstudy.envs import make_env
from acpstudy.errors import ConfigError, ExpertError
from acpstudy.evaluation import Evaluation
from acpstudy.experts import (
    Expert,
    ExpertWindow,
    centre_return,
    expert_target,
    load_expert,
    random_return,
    trivial_return,
)
from acpstudy.experts.targets import confirm
from acpstudy.tasks import TaskSpec, get_task


def test_the_expert_lands_in_its_window(ip_expert: Expert, ip_task: TaskSpec) -> None:
    info = ip_expert.info
    assert info.algo == "ppo" and info.backend == "sb3" and info.in_window
    w = info.window  # R_0: the better of random and zero actions (about 25 on InvertedPendulum)
    assert 0 < w["baseline"] < 50 and info.target_return == pytest.approx(w["baseline"] + 0.65 * (950 - w["baseline"]))
    assert info.target_return <= info.achieved_return <= w["high"] and info.final_episodes >= 100
    assert 0 < info.training_steps < 1_000_000
    assert info.hyperparams == "rl_zoo3 hyperparams/ppo.yml:InvertedPendulum-v2"
    assert info.versions["stable-baselines3"]
    assert ip_expert.model_path is not None
    meta = json.loads((ip_expert.model_path.parent / "meta.json").read_text())
    assert meta["fingerprint"] == info.fingerprint and meta["env_id"] == "InvertedPendulum-v5"


def test_expert_target_below_zero_is_normalised_by_a_trivial_policy() -> None:
    reacher = get_task("Reacher-v5")  # G_tar = -3.75
    assert expert_target(reacher, 0.65, baseline=lambda: -43.75) == pytest.approx(-43.75 + 0.65 * 40.0)
    with pytest.raises(ConfigError, match="a trivial policy already reaches"):
        expert_target(reacher, 0.65, baseline=lambda: 0.0)


def test_the_reacher_expert_must_beat_zero_torques_not_only_random_actions() -> None:
    # Random actions score about -43 on Reacher, zero torques about -13: c of the way from random
    # actions (about -17) was an "expert" worse than doing nothing.
    reacher = get_task("Reacher-v5")
    g_rand, g_centre = random_return(reacher, episodes=10), centre_return(reacher, episodes=10)
    assert g_rand < -30 < -20 < g_centre
    assert trivial_return(reacher, episodes=10) == g_centre
    assert expert_target(reacher, 0.65, baseline=lambda: trivial_return(reacher, episodes=10)) > g_centre


def test_demonstrations_are_exactly_n_exp_steps(ip_expert: Expert, ip_task: TaskSpec) -> None:
    demos = collect_demonstrations(ip_expert, ip_task, 1234, seed=5)
    assert len(demos) == 1234 and demos.env_id == ip_task.env_id
    # the last step ends an episode: the expert's own fall, or else the budget's cut
    assert demos.terminated[-1] != demos.truncated[-1]
    first, _ = make_env(ip_task.env_id).reset(seed=5)
    np.testing.assert_allclose(demos.observations[0], first, rtol=1e-6)  # raw observations
    # a budget that ends in the middle of the first episode cuts it there and marks it truncated
    # (a fixed budget is no test of it: one expert of this fixture happened to fall on step 1234)
    first_end = int(np.flatnonzero(demos.terminated | demos.truncated)[0])
    cut = collect_demonstrations(ip_expert, ip_task, first_end // 2 + 1, seed=5)
    assert cut.truncated[-1] and not cut.terminated[-1] and not (cut.terminated | cut.truncated)[:-1].any()
    # deterministic expert: the same seed gives the same demonstrations, a shorter budget a prefix
    np.testing.assert_array_equal(cut.actions, demos.actions[: len(cut)])
    again = collect_demonstrations(ip_expert, ip_task, 1234, seed=5)
    np.testing.assert_array_equal(again.actions, demos.actions)


def test_an_expert_of_another_task_is_rejected(ip_expert: Expert, ip_task: TaskSpec, tmp_path: Path) -> None:
    idp = get_task("InvertedDoublePendulum-v5")
    with pytest.raises(ExpertError, match="trained on InvertedPendulum-v5, not InvertedDoublePendulum-v5"):
        load_expert(ip_expert.model_path, idp)  # type: ignore[arg-type]
    # without our metadata, the spaces give it away
    _sb3_model(ip_task).save(tmp_path / "bare.zip")
    with pytest.raises(ExpertError, match="observation space is \\(4,\\), the task's is \\(9,\\)"):
        load_expert(tmp_path / "bare.zip", idp)


def _sb3_model(task: TaskSpec):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", make_env(task.env_id), n_steps=64, seed=0, device="cpu")


def test_a_users_own_model_file_is_an_expert(ip_task: TaskSpec, tmp_path: Path) -> None:
    model = _sb3_model(ip_task)
    model.save(tmp_path / "mine.zip")
    mine = load_expert(tmp_path / "mine.zip", ip_task)
    assert mine.info.source == f"file:{tmp_path / 'mine.zip'}" and mine.info.algo == "ppo"
    obs = np.random.default_rng(0).normal(size=(3, 4)).astype(np.float32)
    np.testing.assert_allclose(mine.act(obs), model.predict(obs, deterministic=True)[0], rtol=1e-5, atol=1e-6)


def test_a_her_expert_file_loads_without_its_replay_buffer(tmp_path: Path) -> None:
    """The Fetch experts are TQC with HER, whose replay buffer SB3 cannot rebuild without the
    environment: a worker loading one from the artifact store failed before the fix."""
    from sb3_contrib import TQC
    from stable_baselines3 import HerReplayBuffer

    task = get_task("FetchReach-v4")
    env = make_env(task.env_id, flatten=False)
    model = TQC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, buffer_size=1000, seed=0,
                policy_kwargs={"net_arch": [8, 8], "n_critics": 1}, device="cpu")
    model.save(tmp_path / "fetch.zip")
    expert = load_expert(tmp_path / "fetch.zip", task)
    assert expert.info.algo == "tqc"
    obs, _ = env.reset(seed=3)
    batch = {k: v[None] for k, v in obs.items()}
    np.testing.assert_allclose(expert.act(batch), model.predict(batch, deterministic=True)[0], rtol=1e-6)
    demos = collect_demonstrations(expert, task, 60, seed=0)
    assert len(demos.actions) == 60


def test_unreadable_expert_files(ip_task: TaskSpec, tmp_path: Path) -> None:
    with pytest.raises(ExpertError, match="does not exist"):
        load_expert(tmp_path / "none.zip", ip_task)
    (tmp_path / "junk.zip").write_text("junk")
    with pytest.raises(ExpertError, match="cannot read expert file"):
        load_expert(tmp_path / "junk.zip", ip_task)


@pytest.mark.slow
def test_concurrent_workers_build_an_expert_once(tmp_path: Path) -> None:
    script = textwrap.dedent(f"""
        import logging, sys, torch
        torch.set_num_threads(1)
        logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(message)s")
        from acpstudy.experts import ExpertConfig, get_expert
        from acpstudy.tasks import get_task
        e = get_expert(get_task("InvertedPendulum-v5"), ExpertConfig(seed=7, eval_episodes=10),
                       cache_dir={str(tmp_path)!r})
        print("KEY", e.info.cache_key, e.info.training_steps)
    """)
    procs = [
        subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for _ in range(3)
    ]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert sum(out.count("training expert") for out in outs) == 1, outs
    keys = {line for out in outs for line in out.splitlines() if line.startswith("KEY")}
    assert len(keys) == 1, keys
    assert len(list((tmp_path / "experts" / "InvertedPendulum-v5").glob("ppo-*/policy.npz"))) == 1


def test_every_shipped_expert_matches_its_recipe() -> None:
    """A refactoring that renders a recipe differently (rl_zoo3's linear schedule for acpstudy's
    own, once) changes the fingerprint, and the pipelines silently train a new expert instead of
    the shipped one: every expert in the repository's bank must still match."""
    from acpstudy.experts.bank import bank_entries

    shipped = [e for e in bank_entries() if e.info is not None]
    assert len(shipped) >= 9  # the paper's six and the three discrete experts
    assert [e.task for e in shipped if not e.fingerprint_matches] == []


def test_the_heavy_fetch_recipes_are_lightened_and_say_so() -> None:
    from acpstudy.experts.recipe import recipe

    push = recipe(get_task("FetchPush-v4"), "tqc", backend="sb3")
    assert push.kwargs["batch_size"] == 256 and push.kwargs["policy_kwargs"]["net_arch"] == [256, 256]
    assert push.kwargs["policy_kwargs"]["n_critics"] == 2 and push.kwargs["her"]  # the rest is the zoo's
    assert "instead of the zoo's 3x512 and 2048" in push.source and push.budget == 1_000_000
    reach = recipe(get_task("FetchReach-v4"), "tqc", backend="sb3")  # a recipe a CPU trains: unchanged
    assert reach.kwargs["policy_kwargs"]["net_arch"] == [64, 64] and "instead" not in reach.source


def test_a_her_replay_buffer_survives_a_snapshot(tmp_path: Path) -> None:
    """FetchPush's snapshot could not be resumed: HER's per-step infos were saved as a pickle."""
    from sb3_contrib import TQC
    from stable_baselines3 import HerReplayBuffer

    from acpstudy.experts.snapshots import load_buffer, save_buffer

    def model() -> TQC:
        env = make_env("FetchReach-v4", flatten=False)
        return TQC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, buffer_size=500, seed=0,
                   learning_starts=200, policy_kwargs={"net_arch": [8, 8], "n_critics": 1}, device="cpu")

    a = model()
    a.learn(120)  # random steps: 2 episodes and a part, HER's bookkeeping included
    save_buffer(a.replay_buffer, tmp_path / "buffer.npz")
    b = model()
    load_buffer(b.replay_buffer, tmp_path / "buffer.npz")
    assert b.replay_buffer.pos == a.replay_buffer.pos == 120
    assert np.array_equal(b.replay_buffer.observations["observation"][:120],
                          a.replay_buffer.observations["observation"][:120])
    assert np.array_equal(b.replay_buffer.ep_length[:120], a.replay_buffer.ep_length[:120])
    for key, value in a.replay_buffer.next_observations.items():  # stored at episode ends only
        assert np.array_equal(b.replay_buffer.next_observations[key], value), key
    with np.load(tmp_path / "buffer.npz") as f:
        assert not any(name.startswith("next_observations") for name in f.files)
        assert len(f["__next_rows//observation"]) == 3  # two episode ends and the newest step
    b.replay_buffer.sample(16)  # HER samples virtual goals from the restored episodes


@pytest.mark.parametrize("steps", [300, 450])  # the buffer partly filled; wrapped around
def test_a_replay_buffer_snapshot_keeps_next_observations_only_at_episode_ends(tmp_path: Path, steps: int) -> None:
    """Ant's buffer (27 MB for 52k steps) is committed to resume on another machine: the next
    observations, within an episode the following step's observations, are stored once."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env

    from acpstudy.experts.snapshots import load_buffer, save_buffer

    def model() -> SAC:  # random actions end InvertedPendulum's episodes within a few steps
        return SAC("MlpPolicy", make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0), buffer_size=400,
                   learning_starts=10_000, seed=0, policy_kwargs={"net_arch": [8]}, device="cpu")

    a = model()
    a.learn(steps)
    save_buffer(a.replay_buffer, tmp_path / "buffer.npz")
    b = model()
    load_buffer(b.replay_buffer, tmp_path / "buffer.npz")
    old, new = a.replay_buffer, b.replay_buffer
    assert (new.pos, new.full) == (old.pos, old.full) == (steps // 2 % 200, steps > 400)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        assert np.array_equal(getattr(new, name), getattr(old, name)), name
    with np.load(tmp_path / "buffer.npz") as f:
        assert "next_observations" not in f.files
        episode_ends = int(old.dones[: old.buffer_size if old.full else old.pos].sum())
        assert 0 < len(f["__next_rows"]) <= episode_ends + 2  # and the newest step of each environment


def test_a_saved_expert_folder_is_readable_by_others(ip_expert: Expert, tmp_path: Path) -> None:
    from acpstudy.experts.store import save_atomically

    folder = tmp_path / "bank" / "InvertedPendulum-v5"
    save_atomically(copy.copy(ip_expert), folder)  # a copy: saving repoints the session's expert
    assert folder.stat().st_mode & 0o777 == 0o755  # not mkdtemp's 0700 (a shared bank)
    assert all(f.stat().st_mode & 0o044 for f in folder.iterdir())


def test_the_bank_judges_an_expert_against_the_task_s_current_target() -> None:
    """Pusher's G_tar moved from -28.6 to -32.9 (2026-12-17): an expert trained for the old window
    is listed with its normalised return against the new target, and out of the window."""
    from acpstudy.experts.bank import BankEntry, bank_entries
    from acpstudy.experts.record import ExpertInfo

    shipped = next(e for e in bank_entries() if e.task == "Pusher-v5")
    assert shipped.in_window and shipped.normalised == pytest.approx(shipped.info.normalised)
    d = json.loads((Path(__file__).parents[1] / "benchmarks/experts/Pusher-v5/meta.json").read_text())
    d["window"]["target"], d["achieved_return"] = -28.6, -37.69  # the expert of the old target
    old = BankEntry(**{**shipped.__dict__, "info": ExpertInfo.from_dict(d)})
    baseline = d["window"]["baseline"]
    assert old.normalised == pytest.approx((-37.69 - baseline) / (-32.9 - baseline))  # 0.78
    assert old.in_window is False and old.to_dict()["in_window"] is False


def _batches(*means: float, std: float, n: int = 100) -> Iterator[Evaluation]:
    """Evaluations of exactly ``means`` and ``std`` (returns mean ± std, half each)."""
    for m in means:
        yield Evaluation(tuple([m - std] * (n // 2) + [m + std] * (n // 2)), tuple([1000] * n))


@pytest.mark.parametrize(
    ("means", "episodes", "where"),
    [
        ((1227.0,), 100, "in"),  # in the window at once: one batch, as before pooling
        ((1000.0, 1227.0), 100, "below"),  # 2 SE (120) clear of the window: decided, not pooled
        ((1180.0, 1260.0), 200, "in"),  # 30 below, within 2 SE: a second batch, pooled mean 1,220
        ((1180.0, 1160.0, 1170.0, 1175.0, 1227.0), 400, "below"),  # undecided: stops at 400 episodes
        ((1400.0,), 100, "above"),
    ],
)
def test_a_noisy_expert_is_confirmed_on_pooled_fresh_episodes(means: tuple[float, ...], episodes: int,
                                                               where: str) -> None:
    # Ant's window is 34 wide, its episodes' std 600: one batch of 100 has a standard error of 60.
    window = ExpertWindow(target=1327.0, baseline=0.0, fraction=0.912, width=0.0256)  # about 1,210..1,244
    batches = _batches(*means, std=600.0)
    final = confirm(lambda: next(batches), window, max_episodes=400)
    assert len(final.returns) == episodes and window.position(final.mean) == where


def _bank_copy(tmp_path: Path, task: str = "InvertedPendulum-v5") -> Path:
    import shutil

    bank = tmp_path / "bank"
    shutil.copytree(Path(__file__).parents[1] / "benchmarks" / "experts" / task, bank / task)
    return bank


def test_a_recheck_scores_the_shipped_actor_on_fresh_episodes_into_its_record(tmp_path: Path) -> None:
    from acpstudy.experts.bank import bank_entries
    from acpstudy.experts.recheck import recheck_expert

    bank = _bank_copy(tmp_path)
    folder = bank / "InvertedPendulum-v5"
    actor_before, meta_before = (folder / "policy.npz").read_bytes(), json.loads((folder / "meta.json").read_text())
    rc = recheck_expert("InvertedPendulum-v5", bank, episodes=12, batch=5)
    meta = json.loads((folder / "meta.json").read_text())
    # the record gains the recheck and keeps everything else; the actor file is untouched
    assert meta == {**meta_before, "recheck": rc} and (folder / "policy.npz").read_bytes() == actor_before
    w = meta["window"]
    assert rc["episodes"] == 12 and rc["normalised"] == pytest.approx((rc["return"] - w["baseline"])
                                                                      / (w["target"] - w["baseline"]))
    assert rc["in_window"] == (w["low"] <= rc["return"] <= w["high"])
    assert rc["normalised_95"][0] < rc["normalised"] < rc["normalised_95"][1]
    # its own seed stream: not the episodes of the training's final evaluation
    assert rc["return"] != meta_before["achieved_return"]
    entry = next(e for e in bank_entries(bank) if e.task == "InvertedPendulum-v5")
    assert entry.to_dict()["recheck"] == rc
    out = subprocess.run([sys.executable, "-m", "acpstudy", "experts", "--bank", str(bank)], capture_output=True,
                         text=True, check=True).stdout
    assert f"{rc['normalised']:.3f} ± {rc['normalised_se']:.3f} (12)" in out


def test_a_recheck_refuses_a_changed_actor_and_a_corrupted_record_without_writing(tmp_path: Path) -> None:
    from acpstudy.experts.recheck import recheck_expert

    bank = _bank_copy(tmp_path)
    folder = bank / "InvertedPendulum-v5"
    meta_text = (folder / "meta.json").read_text()
    actor = bytearray((folder / "policy.npz").read_bytes())
    actor[-40] ^= 0xFF
    (folder / "policy.npz").write_bytes(bytes(actor))
    with pytest.raises(ExpertError, match="does not match the sha256"):
        recheck_expert("InvertedPendulum-v5", bank, episodes=4, batch=4)
    assert (folder / "meta.json").read_text() == meta_text
    (folder / "meta.json").write_text(meta_text[: len(meta_text) // 2])
    cli = subprocess.run([sys.executable, "-m", "acpstudy", "experts", "recheck", "--task", "InvertedPendulum-v5",
                          "--bank", str(bank)], capture_output=True, text=True)
    assert cli.returncode == 2 and cli.stderr.strip().splitlines() == [
        f"acpstudy: error: the record {str(folder / 'meta.json')!r} is corrupted (JSONDecodeError): "
        "no window to recheck against"]
    assert sorted(p.name for p in folder.iterdir()) == ["meta.json", "policy.npz"]  # no temporary left behind


def test_an_expert_of_the_user_s_own_task_is_trained_into_the_bank_and_taken_at_its_target(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """InvertedPendulum-v4 is outside the registry (its v5 is the paper's): ``experts train`` takes
    its G_tar (before: the one-line error told a user to give --target, which experts train had no
    flag for), lists it after the registry, rechecks it, and a study at that G_tar finds it."""
    from acpstudy.cli import main
    from acpstudy.experts import shipped_expert

    bank = tmp_path / "bank"
    monkeypatch.setenv("ACPSTUDY_EXPERT_BANK", str(bank))
    train = ["experts", "train", "--task", "InvertedPendulum-v4", "--bank", str(bank)]
    assert main(train) == 2  # no G_tar: refused in one line, nothing written
    assert "give its target return (--target VALUE)" in capsys.readouterr().err and not bank.exists()
    assert main([*train, "--target", "100"]) == 0  # a low G_tar: an expert within a few thousand steps
    capsys.readouterr()
    assert main(["experts", "--bank", str(bank), "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    own = listed[-1]
    assert own["task"] == "InvertedPendulum-v4" and own["status"] == "shipped" and own["target"] == 100
    assert own["in_window"] and own["recipe_matches"] and [e["task"] for e in listed].count("InvertedPendulum-v4") == 1
    assert main(["experts", "recheck", "--task", "InvertedPendulum-v4", "--bank", str(bank), "--episodes", "4",
                 "--batch", "4"]) == 0
    assert json.loads((bank / "InvertedPendulum-v4" / "meta.json").read_text())["recheck"]["episodes"] == 4
    expert = shipped_expert(get_task("InvertedPendulum-v4", target_return=100))
    assert expert is not None and expert.info.source == f"bank:{bank / 'InvertedPendulum-v4'}"
    assert shipped_expert(get_task("InvertedPendulum-v4", target_return=200)) is None  # another window
    # a module:EnvId expert whose module this process cannot import: listed as such, the rest still listed
    import shutil

    shutil.copytree(bank / "InvertedPendulum-v4", bank / "acpstudy_no_such_module:Gone-v0")
    capsys.readouterr()
    assert main(["experts", "--bank", str(bank), "--json"]) == 0
    gone = json.loads(capsys.readouterr().out)[-1]
    assert gone["task"] == "acpstudy_no_such_module:Gone-v0" and gone["status"].startswith("unavailable (")
    assert "cannot import its module" in gone["status"] and not gone["recipe_matches"]
