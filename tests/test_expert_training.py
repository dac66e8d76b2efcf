"""Experts land inside their window, step back past overshoots, resume from snapshots, ship in a bank."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from acpstudy.cli import main
from acpstudy.errors import ExpertError
from acpstudy.experts import (
    ExpertConfig,
    bank_dir,
    expert_fingerprint,
    expert_window,
    get_expert,
    load_expert,
    train_expert,
)
from acpstudy.experts.snapshots import read_disk_snapshot
from acpstudy.tasks import DISCRETE_TASKS, PAPER_TASKS, get_task

IP = "InvertedPendulum-v5"


def test_the_window_is_normalised_between_a_trivial_return_and_the_target() -> None:
    ip = get_task(IP)  # R_0 = 0 gives the paper's c * G_tar
    w = expert_window(ip, 0.65, 0.1, baseline=lambda: 0.0)
    assert (w.low, w.high) == pytest.approx((0.65 * 950, 0.75 * 950))
    assert [w.position(r) for r in (600, 650, 800)] == ["below", "in", "above"]
    # by default R_0 is the better of random and zero actions: on Ant standing still scores about
    # 995, above c * G_tar = 863, so the paper's rule would make doing nothing the expert
    ant = get_task("Ant-v5")
    w = expert_window(ant, 0.65, 0.1, baseline=lambda: 995.0)
    assert w.low == pytest.approx(995 + 0.65 * (1327.158 - 995)) and w.position(900) == "below"
    reacher = get_task("Reacher-v5")  # G_tar = -3.75 <= 0: R_0 from the trivial policies
    w = expert_window(reacher, 0.65, 0.1, baseline=lambda: -13.0)
    assert w.low == pytest.approx(-13.0 + 0.65 * 9.25) and w.normalise(-3.75) == pytest.approx(1.0)
    with pytest.raises(Exception, match="a trivial policy already reaches G_tar"):
        expert_window(reacher, 0.65, 0.1, baseline=lambda: 0.0)
    with pytest.raises(Exception, match="expert.window"):
        expert_window(ip, 0.65, 0.5)


def test_ppo_experts_far_below_the_window_are_evaluated_every_fourth_update_at_least_every_2048_steps() -> None:
    from acpstudy.experts.recipe import recipe
    from acpstudy.experts.training import SearchSettings

    def settings(env_id: str, rollout: int) -> SearchSettings:
        return SearchSettings.for_recipe(recipe(get_task(env_id), "ppo"), rollout=rollout, eval_every=None,
                                         eval_episodes=30, final_episodes=100, snapshot_every=None)

    ant = settings("Ant-v5", 2048)  # 30 evaluation episodes of 1,000 steps per 2,048-step update
    assert (ant.eval_every, ant.eval_near, ant.eval_min) == (8192, 2048, 2048)
    ip = settings(IP, 32)  # small rollouts keep their 2,048 steps far below, every update near
    assert (ip.eval_every, ip.eval_near, ip.eval_min) == (2048, 32, 32)


@pytest.mark.slow  # a real expert training (about 27 s here)
def test_an_expert_that_jumps_past_the_window_is_stepped_back(tmp_path: Path) -> None:
    # InvertedPendulum's PPO jumps from below the window (626-719) to 1000 between two updates, so
    # the search must step back to a snapshot below and evaluate more densely (the shipped
    # expert's own training, seed 0: three jumps).
    expert = train_expert(get_task(IP), ExpertConfig(seed=0))
    info = expert.info
    # confirmed on 100 fresh episodes, and 100 more at a time while undecided, up to 400
    assert info.in_window and 0.65 <= info.normalised <= 0.75 and info.final_episodes in (100, 200, 300, 400)
    assert info.history[-1]["confirm_episodes"] == info.final_episodes
    assert info.overshoots >= 1
    history = info.history
    jumps = [i for i, h in enumerate(history) if h["where"] == "above"]
    # after a jump the next evaluation is no later on the kept path (PPO's finest step is one update)
    # while the steps spent go on growing
    assert jumps and all(history[i + 1]["step"] <= history[i]["step"] for i in jumps if i + 1 < len(history))
    assert all(a["spent"] < b["spent"] for a, b in zip(history, history[1:]))
    assert info.spent_steps > info.training_steps  # the steps of the abandoned paths are counted apart
    assert history[-1]["where"] == "in" and history[-1]["confirm"] == pytest.approx(info.achieved_return, abs=1e-3)


def test_no_expert_in_the_window_is_a_one_line_error_with_the_returns_seen() -> None:
    with pytest.raises(ExpertError, match=r"landed in the window \[6\d\d.\d, 7\d\d.\d\] \(the budget of 2,048 "
                       r"steps ran out; \d+ evaluations.*last returns: "):
        train_expert(get_task(IP), ExpertConfig(seed=0, budget=2048, eval_every=512, eval_episodes=5))


def _train_script(snapshots: Path, cache: Path) -> str:
    return textwrap.dedent(f"""
        from acpstudy.experts import ExpertConfig, train_expert
        from acpstudy.tasks import get_task
        train_expert(get_task("{IP}"), ExpertConfig(seed=0, snapshot_every=512, eval_episodes=10),
                     snapshot_dir={str(snapshots)!r})
    """)


@pytest.mark.slow  # a real expert training, killed and resumed (about 26 s here)
def test_a_killed_training_resumes_from_its_snapshot(tmp_path: Path) -> None:
    snapshots = tmp_path / "snap"
    proc = subprocess.Popen([sys.executable, "-c", _train_script(snapshots, tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    state = None
    while time.monotonic() < deadline and proc.poll() is None:  # wait for the first snapshot, then kill
        if (snapshots / "state.json").is_file():
            state = read_disk_snapshot(snapshots)
            if state and state["steps"] >= 2048:
                break
        time.sleep(0.05)
    assert proc.poll() is None, f"the training ended before it could be killed: {proc.stderr.read()}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    state = read_disk_snapshot(snapshots)
    assert state is not None and state["steps"] >= 2048
    expert = train_expert(get_task(IP), ExpertConfig(seed=0, snapshot_every=512, eval_episodes=10),
                          snapshot_dir=snapshots)
    info = expert.info
    assert info.resumed_from == [state["steps"]]  # continued from the snapshot's step, not from zero
    assert info.training_steps > state["steps"] and info.in_window
    assert [h["step"] for h in info.history[: len(state["history"])]] == [h["step"] for h in state["history"]]


@pytest.mark.slow  # a real expert training, stopped and resumed (about 30 s here)
def test_a_stopped_training_writes_a_snapshot_where_it_stopped(tmp_path: Path) -> None:
    """SIGTERM (a session's end, `kill`) mid-training: a snapshot at that step, not the last periodic one."""
    snapshots = tmp_path / "snap"
    script = textwrap.dedent(f"""
        import logging
        logging.basicConfig(level=logging.INFO)
        from acpstudy.experts import ExpertConfig, train_expert
        from acpstudy.tasks import get_task
        train_expert(get_task("{IP}"), ExpertConfig(seed=0, snapshot_every=10**9, eval_episodes=10),
                     snapshot_dir={str(snapshots)!r}, progress=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stderr is not None
    deadline, evaluations = time.monotonic() + 240, 0
    while time.monotonic() < deadline and evaluations < 2:  # two evaluations in: well past the start
        line = proc.stderr.readline()
        if not line:
            break
        evaluations += "(normalised" in line
    assert evaluations == 2 and proc.poll() is None, "the training ended before it could be stopped"
    assert not (snapshots / "state.json").exists()  # no periodic snapshot so far (snapshot_every is huge)
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0 and "snapshot written at step" in err, err
    state = read_disk_snapshot(snapshots)
    assert state is not None and state["steps"] > 0 and len(state["history"]) >= 2
    expert = train_expert(get_task(IP), ExpertConfig(seed=0, snapshot_every=10**9, eval_episodes=10),
                          snapshot_dir=snapshots)
    assert expert.info.resumed_from == [state["steps"]] and expert.info.in_window


def test_a_damaged_snapshot_is_an_error_and_is_kept(tmp_path: Path) -> None:
    snapshots = tmp_path / "snap"
    snapshots.mkdir()
    (snapshots / "state.json").write_text('{"steps": 4096, "fingerp')
    (snapshots / "model.zip").write_bytes(b"PK garbage")
    with pytest.raises(ExpertError, match="expert snapshot .* is unreadable .*delete it to train from scratch"):
        train_expert(get_task(IP), ExpertConfig(seed=0), snapshot_dir=snapshots)
    (snapshots / "state.json").write_text(json.dumps({"steps": 4096, "fingerprint": expert_fingerprint(
        get_task(IP), ExpertConfig(seed=0)), "history": [], "resumed_from": []}))
    with pytest.raises(ExpertError, match="expert snapshot .* is unreadable"):
        train_expert(get_task(IP), ExpertConfig(seed=0), snapshot_dir=snapshots)
    assert (snapshots / "model.zip").read_bytes() == b"PK garbage"  # never trained over


def test_the_shipped_expert_is_used_when_its_recipe_matches(tmp_path: Path) -> None:
    bank = bank_dir()
    assert bank is not None and (bank / IP / "policy.npz").is_file(), "the repository ships an expert bank"
    expert = get_expert(get_task(IP), ExpertConfig(seed=0), cache_dir=tmp_path)
    assert expert.info.source.startswith("bank:") and expert.info.in_window
    assert not (tmp_path / "experts").exists() or not any((tmp_path / "experts").rglob("*.npz"))  # nothing trained
    # another seed is another expert: not the shipped one
    assert expert_fingerprint(get_task(IP), ExpertConfig(seed=1)) != expert.info.fingerprint


def test_a_damaged_shipped_expert_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    bank = bank_dir()
    assert bank is not None
    shutil.copytree(bank / IP, tmp_path / IP)
    monkeypatch.setenv("ACPSTUDY_EXPERT_BANK", str(tmp_path))
    data = bytearray((tmp_path / IP / "policy.npz").read_bytes())
    data[-40] ^= 0xFF
    (tmp_path / IP / "policy.npz").write_bytes(bytes(data))
    with pytest.raises(ExpertError):
        get_expert(get_task(IP), ExpertConfig(seed=0), cache_dir=tmp_path / "cache")
    with pytest.raises(ExpertError, match="InvertedPendulum-v5, not Hopper-v5"):
        load_expert(bank / IP / "policy.npz", get_task("Hopper-v5"))


def test_the_experts_command_lists_every_paper_task() -> None:
    out = subprocess.run([sys.executable, "-m", "acpstudy", "experts", "--json"], capture_output=True, text=True,
                         check=True).stdout
    rows = json.loads(out)
    registry = [*PAPER_TASKS, *DISCRETE_TASKS]
    assert [r["task"] for r in rows][:len(registry)] == registry
    assert [r["task"] for r in rows][len(registry):] == ["Ant-v4"]  # then the bank's tasks of the user's own
    assert {"task", "algo", "return", "target", "normalised", "in_window", "sha256"} <= set(rows[0])
    ip = next(r for r in rows if r["task"] == IP)
    assert ip["status"] == "shipped" and ip["in_window"] and 0.65 <= ip["normalised"] <= 0.75 and ip["episodes"] >= 100


def test_a_snapshot_without_its_buffer_refills_with_the_policy_before_updating(tmp_path: Path) -> None:
    """A snapshot committed without its replay buffer (Ant's, 2026-12-17: refilled with uniformly
    random actions, its SAC policy fell from 1,140 to 300): the resumed run collects
    ``learning_starts`` steps with the trained policy and no updates, then updates again; a
    snapshot written meanwhile keeps the recipe's gradient steps."""
    import dataclasses

    import numpy as np

    from acpstudy.experts.recipe import algorithm_class, recipe
    from acpstudy.experts.training import SearchSettings, _Run, _WindowSearch

    task = get_task(IP)
    r = dataclasses.replace(recipe(task, "sac"), backend="sb3", budget=10_000,
                            kwargs={"learning_starts": 100, "policy_kwargs": {"net_arch": [16]}})
    window = expert_window(task, 0.65, 0.1, baseline=lambda: 0.0)
    never = SearchSettings(eval_every=10**6, eval_near=10**6, eval_min=10**6)  # no evaluations

    def run() -> _Run:
        return _Run(task, r, window, never, seed=0, snapshot_dir=tmp_path / "snap", progress=None,
                    fingerprint="test")

    first = run()
    first.build()
    first.model.learn(300, callback=_WindowSearch(first))
    first.model.learning_starts = 5_000  # as the resumes before 2026-12-17 saved it: raised past the step
    first.write_stop_snapshot()
    (tmp_path / "snap" / "buffer.npz").unlink()

    resumed = run()
    resumed.build()
    model = resumed.model
    obs = np.linspace(-0.2, 0.2, 4 * 5, dtype=np.float32).reshape(5, 4)
    before = model.predict(obs, deterministic=True)[0]
    assert model.num_timesteps == 300 and model.learning_starts == 100  # the recipe's: policy actions, not random
    model.learn(50, callback=_WindowSearch(resumed), reset_num_timesteps=False)
    assert model.replay_buffer.pos == 50 and np.array_equal(model.predict(obs, deterministic=True)[0], before)
    resumed.write_stop_snapshot()
    assert algorithm_class(r.algo, r.backend).load(tmp_path / "snap" / "model.zip").gradient_steps == 1
    assert model.gradient_steps == 0  # still collecting
    model.learn(100, callback=_WindowSearch(resumed), reset_num_timesteps=False)
    assert model.gradient_steps == 1 and not np.array_equal(model.predict(obs, deterministic=True)[0], before)


def test_a_snapshot_resumes_from_the_tail_of_its_buffer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A buffer too large to commit (Humanoid's) travels as its newest transitions: ``experts
    pack`` cuts them from a buffer that wrapped around, oldest kept first, observations as float32;
    a resume without ``buffer.npz`` loads them and updates at once (no refill), and records it."""
    import dataclasses

    import numpy as np

    from acpstudy.experts.recipe import recipe
    from acpstudy.experts.training import SearchSettings, _Run, _WindowSearch

    task = get_task(IP)
    r = dataclasses.replace(recipe(task, "sac"), backend="sb3", budget=10_000,
                            kwargs={"learning_starts": 50, "buffer_size": 200, "policy_kwargs": {"net_arch": [16]}})
    window = expert_window(task, 0.65, 0.1, baseline=lambda: 0.0)
    never = SearchSettings(eval_every=10**6, eval_near=10**6, eval_min=10**6)

    def run() -> _Run:
        return _Run(task, r, window, never, seed=0, snapshot_dir=tmp_path / "snap", progress=None,
                    fingerprint="test")

    first = run()
    first.build()
    first.model.learn(330, callback=_WindowSearch(first))  # 330 steps into 200 slots: wrapped, pos 130
    first.write_stop_snapshot()
    old = first.model.replay_buffer
    assert old.full and old.pos == 130
    order = (np.arange(200) + 130) % 200  # oldest first
    newest = order[-120:]

    out = subprocess.run([sys.executable, "-m", "acpstudy", "experts", "pack", "--task", IP, "--transitions", "120",
                          "--bank", str(tmp_path / "bank")], capture_output=True, text=True)
    assert out.returncode != 0 and out.stderr.count("\n") == 1 and "no snapshot with a replay buffer" in out.stderr
    (tmp_path / "bank" / ".snapshots").mkdir(parents=True)
    (tmp_path / "snap").rename(tmp_path / "bank" / ".snapshots" / IP)
    assert main(["experts", "pack", "--task", IP, "--transitions", "120", "--bank", str(tmp_path / "bank")]) == 0
    assert "the newest 120 of 200 transitions" in capsys.readouterr().out
    (tmp_path / "bank" / ".snapshots" / IP).rename(tmp_path / "snap")
    (tmp_path / "snap" / "buffer.npz").unlink()

    resumed = run()
    resumed.build()
    buf = resumed.model.replay_buffer
    assert buf.pos == 120 and not buf.full and resumed.model.gradient_steps == 1  # updating, not refilling
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        want = getattr(old, name)[newest]
        assert np.array_equal(getattr(buf, name)[:120], want.astype(np.float32).astype(want.dtype)), name
    assert resumed.state["tail_resumes"] == [[330, 120]] and resumed.state["resumed_from"][-1] == 330
    resumed.model.learn(20, callback=_WindowSearch(resumed), reset_num_timesteps=False)
    assert buf.pos == 140


def test_the_listing_says_whether_a_training_resumes_with_its_buffer(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from acpstudy.experts.bank import bank_entries

    for task, files in (("Hopper-v5", ["buffer-tail.npz"]), ("Walker2d-v5", []), ("Ant-v5", ["buffer.npz"]),
                        (IP, [])):
        snap = tmp_path / ".snapshots" / task
        snap.mkdir(parents=True)
        (snap / "state.json").write_text(json.dumps({"steps": 1234}))
        for name in files:
            (snap / name).write_bytes(b"")
    kinds = {e.task: e.snapshot_buffer for e in bank_entries(tmp_path) if e.status == "training"}
    assert kinds == {"Hopper-v5": "tail", "Walker2d-v5": "none", "Ant-v5": "whole", IP: None}  # IP: PPO, no buffer
    assert main(["experts", "--bank", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "training (snapshot at 1,234, buffer tail)" in out and "training (snapshot at 1,234, no buffer)" in out


def test_fresh_scores_place_their_95_percent_interval_against_the_window() -> None:
    """The holdout's rule: an actor is kept from the window only when the 95% interval of its
    fresh episodes' mean lies wholly outside it (zero torques on InvertedPendulum: about 24)."""
    import numpy as np

    from acpstudy.experts.recheck import score_fresh

    def zero(obs: np.ndarray) -> np.ndarray:
        return np.zeros((len(obs), 1), np.float32)

    def place(low: float, high: float) -> dict[str, object]:
        window = {"baseline": 0.0, "target": 1000.0, "low": low, "high": high}
        return score_fresh(zero, IP, window, episodes=20, batch=10, seed=3, flatten=True)

    inside = place(0.0, 1000.0)
    mean, se = float(inside["return"]), float(inside["se"])  # type: ignore[arg-type]
    assert inside["interval"] == "in" and inside["in_window"] and inside["episodes"] == 20 and se > 0
    assert place(mean + 3 * se, 1000.0)["interval"] == "below"
    assert place(0.0, mean - 3 * se)["interval"] == "above"
    assert place(mean + se, 1000.0)["interval"] == "in"  # outside, but not beyond doubt: not rejected
    assert not place(mean + se, 1000.0)["in_window"]


@pytest.mark.slow  # a real expert training with two holdouts (about a minute here)
def test_a_confirmation_that_its_holdout_puts_outside_the_window_is_not_accepted(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The first holdout is made to say "below" (as Reacher's recheck did of its accepted expert):
    the run goes on training, and accepts only a later actor whose own holdout, on episodes of
    another seed, does not rule the window out."""
    from acpstudy.experts import training

    real = training._Run._holdout
    seen: list[dict[str, object]] = []

    def first_below(run: training._Run, actor: object) -> dict[str, object]:
        out = real(run, actor)
        seen.append(out)
        return {**out, "interval": "below"} if len(seen) == 1 else out

    monkeypatch.setattr(training._Run, "_holdout", first_below)
    info = train_expert(get_task(IP), ExpertConfig(seed=0)).info
    held = [h for h in info.history if "holdout" in h]
    assert len(held) >= 2 and held[0]["where"] == "below" and held[-1]["where"] == "in"
    assert held[-1]["step"] > held[0]["step"] and held[-1]["holdout_episodes"] == 400
    assert info.holdout is not None and info.holdout["interval"] == "in" and info.holdout["episodes"] == 400
    assert len({s["seed"] for s in seen}) == len(seen)  # every holdout on episodes of its own
    assert info.holdout["seed"] == seen[-1]["seed"] and info.in_window
